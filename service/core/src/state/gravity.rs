//! Lunar gravity: a point-mass model in the map frame, its direction in the body frame, and an
//! accelerometer cross-check while the lander is unaccelerated.
//!
//! # Model and conventions
//!
//! - Point mass `μ = 4.9028e12 m³/s²` at the Moon's centre; mean radius `1737.4 km`. The map
//!   frame is the local east-north-up tangent frame whose origin lies on the reference sphere,
//!   so the centre is at `c = (0, 0, −R)` in map coordinates and `g(p) = −μ r / |r|³` with
//!   `r = p − c`. At the origin `|g| = μ / R² = 1.6242 m/s²` straight down; 1 km east of it the
//!   direction leans `1 km / R = 0.58 mrad` back toward the origin. The Moon's rotation
//!   (centrifugal ~1e-5 m/s²) and mascons are left out.
//! - Gravity direction `ĝ = −r̂`; its covariance from the position covariance `P_p` is
//!   `J P_p Jᵀ` with `J = −(I − r̂ r̂ᵀ) / |r|` (a 5 m position sigma gives ~3 µrad).
//! - Body frame: `ĝ_b = R_attᵀ ĝ`. The attitude error is the body-frame small angle `δθ` of
//!   `R_true = R_att exp([δθ]×)` (the attitude filter's convention), so
//!   `ĝ_b,true ≈ ĝ_b + [ĝ_b]× δθ` and `cov(ĝ_b) = R_attᵀ P_ĝ R_att + [ĝ_b]× P_θ [ĝ_b]×ᵀ`.
//! - Accelerometers measure specific force `f = a − g`; body frame `f_b = R_attᵀ (a − g)`.
//!   With no acceleration (`a = 0`: landed, or hovering on steady thrust) `f_b = −R_attᵀ g`,
//!   pointing up. [`check_specific_force`] compares the measured mean specific force over such
//!   a window with that prediction: the angle between them checks the attitude's tilt (and the
//!   gravity model), the magnitude checks the accelerometer scale. [`is_static`] decides from
//!   the window's gyro and accelerometer statistics whether the window qualifies.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::lander::{AttitudeEstimate, VectorEstimate};
use crate::frame::ImuSample;

/// Lunar gravitational parameter, m³/s².
pub const MOON_GM_M3_S2: f64 = 4.9028e12;
/// Lunar mean radius, m.
pub const MOON_MEAN_RADIUS_M: f64 = 1737.4e3;
/// Positions closer than this to the centre are rejected, m (a tenth of the radius below the
/// reference sphere is far below any terrain).
const MIN_CENTRE_DISTANCE_M: f64 = 0.9 * MOON_MEAN_RADIUS_M;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GravityError {
    #[error("{field} is not finite")]
    NonFinite { field: &'static str },
    #[error(
        "position_map_m is {distance_m:.0} m from the Moon's centre, {depth_m:.0} m below the \
         reference sphere: not a lander position"
    )]
    InsideMoon { distance_m: f64, depth_m: f64 },
    #[error(
        "mean specific force is {magnitude_m_s2:.4} m/s², below {min_m_s2} m/s²: free fall or \
         no data, gravity is not observable"
    )]
    NoSpecificForce { magnitude_m_s2: f64, min_m_s2: f64 },
    #[error("the IMU window is empty")]
    EmptyWindow,
    #[error("IMU sample {index} is not finite")]
    NonFiniteSample { index: usize },
    #[error("config {field} is {value}: expected {expected}")]
    InvalidConfig {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
}

/// The Moon's centre in map coordinates, m.
pub fn moon_centre_map_m() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -MOON_MEAN_RADIUS_M)
}

/// The vector from the Moon's centre to `position_map_m`, checked.
fn from_centre(position_map_m: &Vector3<f64>) -> Result<Vector3<f64>, GravityError> {
    if !position_map_m.iter().all(|c| c.is_finite()) {
        return Err(GravityError::NonFinite {
            field: "position_map_m",
        });
    }
    let r = position_map_m - moon_centre_map_m();
    let distance_m = r.norm();
    if distance_m < MIN_CENTRE_DISTANCE_M {
        return Err(GravityError::InsideMoon {
            distance_m,
            depth_m: MOON_MEAN_RADIUS_M - distance_m,
        });
    }
    Ok(r)
}

/// Gravitational acceleration at `position_map_m`, map frame, m/s².
pub fn gravity_map_m_s2(position_map_m: &Vector3<f64>) -> Result<Vector3<f64>, GravityError> {
    let r = from_centre(position_map_m)?;
    let d = r.norm();
    Ok(-r * (MOON_GM_M3_S2 / (d * d * d)))
}

/// Unit gravity direction at `position_map_m`, map frame (source "gravity_model"), with its
/// covariance from the position covariance (m²) when given.
pub fn gravity_direction_map(
    position_map_m: &Vector3<f64>,
    position_covariance: Option<&Matrix3<f64>>,
) -> Result<VectorEstimate, GravityError> {
    let r = from_centre(position_map_m)?;
    let d = r.norm();
    let r_hat = r / d;
    let covariance = match position_covariance {
        Some(p) if !p.iter().all(|c| c.is_finite()) => {
            return Err(GravityError::NonFinite {
                field: "position_covariance",
            });
        }
        Some(p) => {
            let j = -(Matrix3::identity() - r_hat * r_hat.transpose()) / d;
            Some(j * p * j.transpose())
        }
        None => None,
    };
    Ok(VectorEstimate {
        value: -r_hat,
        covariance,
        source: "gravity_model",
    })
}

/// The map-frame gravity direction in the body frame through the body -> map attitude (see the
/// module notes for the covariance). The covariance is given when either input has one.
pub fn gravity_direction_body(
    direction_map: &VectorEstimate,
    attitude: &AttitudeEstimate,
) -> Result<VectorEstimate, GravityError> {
    if !attitude.attitude.coords.iter().all(|c| c.is_finite()) {
        return Err(GravityError::NonFinite { field: "attitude" });
    }
    if !direction_map.value.iter().all(|c| c.is_finite()) {
        return Err(GravityError::NonFinite {
            field: "direction_map",
        });
    }
    let r = attitude.attitude.to_rotation_matrix().into_inner();
    let g_b = r.transpose() * direction_map.value;
    let from_map = direction_map.covariance.map(|p| r.transpose() * p * r);
    let from_attitude = attitude.covariance.map(|p_theta| {
        let x = g_b.cross_matrix();
        x * p_theta * x.transpose()
    });
    let covariance = match (from_map, from_attitude) {
        (Some(a), Some(b)) => Some(a + b),
        (a, b) => a.or(b),
    };
    if covariance.is_some_and(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(GravityError::NonFinite {
            field: "covariance",
        });
    }
    Ok(VectorEstimate {
        value: g_b,
        covariance,
        source: direction_map.source,
    })
}

/// Statistics of an IMU window.
#[derive(Debug, Clone, PartialEq)]
pub struct ImuWindowStats {
    pub samples: usize,
    pub mean_rate_body_rad_s: Vector3<f64>,
    /// Per-axis sample variance, (rad/s)².
    pub rate_variance_rad2_s2: Vector3<f64>,
    pub mean_specific_force_body_m_s2: Vector3<f64>,
    /// Per-axis sample variance, (m/s²)².
    pub specific_force_variance_m2_s4: Vector3<f64>,
}

impl ImuWindowStats {
    /// Means and per-axis variances (Welford) of the samples; rejects an empty window and
    /// non-finite samples by index.
    pub fn from_samples(samples: &[ImuSample]) -> Result<ImuWindowStats, GravityError> {
        if samples.is_empty() {
            return Err(GravityError::EmptyWindow);
        }
        let (mut mw, mut sw) = (Vector3::zeros(), Vector3::zeros());
        let (mut mf, mut sf) = (Vector3::zeros(), Vector3::zeros());
        for (index, s) in samples.iter().enumerate() {
            let w = &s.angular_rate_body_rad_s;
            let f = &s.specific_force_body_m_s2;
            if !w.iter().chain(f.iter()).all(|c| c.is_finite()) {
                return Err(GravityError::NonFiniteSample { index });
            }
            let n = (index + 1) as f64;
            let dw = w - mw;
            mw += dw / n;
            sw += dw.component_mul(&(w - mw));
            let df = f - mf;
            mf += df / n;
            sf += df.component_mul(&(f - mf));
        }
        let dof = samples.len().saturating_sub(1).max(1) as f64;
        Ok(ImuWindowStats {
            samples: samples.len(),
            mean_rate_body_rad_s: mw,
            rate_variance_rad2_s2: sw / dof,
            mean_specific_force_body_m_s2: mf,
            specific_force_variance_m2_s4: sf / dof,
        })
    }
}

/// When a window counts as unaccelerated.
#[derive(Debug, Clone, PartialEq)]
pub struct StaticLimits {
    pub min_samples: usize,
    /// Largest mean rotation rate, rad/s.
    pub max_mean_rate_rad_s: f64,
    /// Largest per-axis standard deviation of the rate, rad/s.
    pub max_rate_std_rad_s: f64,
    /// Largest per-axis standard deviation of the specific force, m/s².
    pub max_specific_force_std_m_s2: f64,
}

impl Default for StaticLimits {
    /// For the demo IMU (white noise 1e-4 rad/s and 2e-3 m/s² per sample), with margin.
    fn default() -> Self {
        StaticLimits {
            min_samples: 50,
            max_mean_rate_rad_s: 1e-3,
            max_rate_std_rad_s: 5e-4,
            max_specific_force_std_m_s2: 1e-2,
        }
    }
}

/// Whether the window looks unaccelerated: enough samples, a small mean rate, and gyro and
/// accelerometer scatter within the noise. Steady hover counts (it is unaccelerated too).
pub fn is_static(stats: &ImuWindowStats, limits: &StaticLimits) -> bool {
    let max_std = |v: &Vector3<f64>| v.iter().fold(0.0_f64, |m, x| m.max(x.max(0.0).sqrt()));
    stats.samples >= limits.min_samples
        && stats.mean_rate_body_rad_s.norm() <= limits.max_mean_rate_rad_s
        && max_std(&stats.rate_variance_rad2_s2) <= limits.max_rate_std_rad_s
        && max_std(&stats.specific_force_variance_m2_s4) <= limits.max_specific_force_std_m_s2
}

/// Thresholds of [`check_specific_force`].
#[derive(Debug, Clone, PartialEq)]
pub struct GravityCheckLimits {
    /// Largest angle between measured and predicted specific force, rad.
    pub max_angle_rad: f64,
    /// Largest relative magnitude error.
    pub max_magnitude_error: f64,
    /// Below this mean specific force there is nothing to compare, m/s².
    pub min_specific_force_m_s2: f64,
}

impl Default for GravityCheckLimits {
    fn default() -> Self {
        GravityCheckLimits {
            max_angle_rad: 5e-3,
            max_magnitude_error: 0.02,
            min_specific_force_m_s2: 0.1,
        }
    }
}

/// The outcome of [`check_specific_force`].
#[derive(Debug, Clone, PartialEq)]
pub struct GravityCheck {
    /// `−R_attᵀ g`, m/s².
    pub predicted_specific_force_body_m_s2: Vector3<f64>,
    /// Angle between measured and predicted specific force, rad.
    pub angle_rad: f64,
    pub measured_magnitude_m_s2: f64,
    pub predicted_magnitude_m_s2: f64,
    /// Angle and magnitude within the limits.
    pub passes: bool,
}

/// Compares the mean specific force of an unaccelerated window (check with [`is_static`]) with
/// `−R_attᵀ g` for the map-frame gravity `gravity_map_m_s2` and the body -> map `attitude`.
pub fn check_specific_force(
    mean_specific_force_body_m_s2: &Vector3<f64>,
    attitude: &UnitQuaternion<f64>,
    gravity_map_m_s2: &Vector3<f64>,
    limits: &GravityCheckLimits,
) -> Result<GravityCheck, GravityError> {
    for (field, value, ok) in [
        (
            "max_angle_rad",
            limits.max_angle_rad,
            limits.max_angle_rad > 0.0,
        ),
        (
            "max_magnitude_error",
            limits.max_magnitude_error,
            limits.max_magnitude_error > 0.0,
        ),
        (
            "min_specific_force_m_s2",
            limits.min_specific_force_m_s2,
            limits.min_specific_force_m_s2 > 0.0,
        ),
    ] {
        if !(ok && value.is_finite()) {
            return Err(GravityError::InvalidConfig {
                field,
                value,
                expected: "finite and positive",
            });
        }
    }
    let checks: [(&'static str, bool); 3] = [
        (
            "mean_specific_force_body_m_s2",
            mean_specific_force_body_m_s2.iter().all(|c| c.is_finite()),
        ),
        ("attitude", attitude.coords.iter().all(|c| c.is_finite())),
        (
            "gravity_map_m_s2",
            gravity_map_m_s2.iter().all(|c| c.is_finite()),
        ),
    ];
    if let Some((field, _)) = checks.iter().find(|(_, ok)| !ok) {
        return Err(GravityError::NonFinite { field });
    }
    let measured = mean_specific_force_body_m_s2.norm();
    if measured < limits.min_specific_force_m_s2 {
        return Err(GravityError::NoSpecificForce {
            magnitude_m_s2: measured,
            min_m_s2: limits.min_specific_force_m_s2,
        });
    }
    let predicted = -attitude.inverse_transform_vector(gravity_map_m_s2);
    let predicted_magnitude = predicted.norm();
    if predicted_magnitude < limits.min_specific_force_m_s2 {
        return Err(GravityError::NoSpecificForce {
            magnitude_m_s2: predicted_magnitude,
            min_m_s2: limits.min_specific_force_m_s2,
        });
    }
    let angle_rad = mean_specific_force_body_m_s2
        .cross(&predicted)
        .norm()
        .atan2(mean_specific_force_body_m_s2.dot(&predicted));
    let magnitude_error = (measured / predicted_magnitude - 1.0).abs();
    Ok(GravityCheck {
        predicted_specific_force_body_m_s2: predicted,
        angle_rad,
        measured_magnitude_m_s2: measured,
        predicted_magnitude_m_s2: predicted_magnitude,
        passes: angle_rad <= limits.max_angle_rad && magnitude_error <= limits.max_magnitude_error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::super::test_gaussian as gaussian;

    #[test]
    fn surface_gravity_is_mu_over_r_squared_straight_down() {
        let g = gravity_map_m_s2(&Vector3::zeros()).expect("valid");
        // 4.9028e12 / 1737.4e3^2 = 1.624219 m/s^2.
        assert!((g.z + 1.624_219).abs() < 1e-6, "{g}");
        assert!(g.x == 0.0 && g.y == 0.0);
        // 2 km up: scales as (R / (R + h))^2.
        let up = gravity_map_m_s2(&Vector3::new(0.0, 0.0, 2000.0)).expect("valid");
        let ratio = (MOON_MEAN_RADIUS_M / (MOON_MEAN_RADIUS_M + 2000.0)).powi(2);
        assert!((up.norm() / g.norm() - ratio).abs() < 1e-12);
    }

    #[test]
    fn direction_leans_toward_the_origin_away_from_it() {
        // 1 km east: the centre is west and below; the lean is atan(1000 / R) rad.
        let d = gravity_direction_map(&Vector3::new(1000.0, 0.0, 0.0), None).expect("valid");
        assert!((d.value.norm() - 1.0).abs() < 1e-15);
        let lean = (-d.value.x).atan2(-d.value.z);
        assert!(
            (lean - (1000.0 / MOON_MEAN_RADIUS_M).atan()).abs() < 1e-15,
            "{lean}"
        );
        assert_eq!(d.source, "gravity_model");
        assert_eq!(d.covariance, None);
    }

    #[test]
    fn direction_covariance_from_position_is_transverse_over_r() {
        let p = Matrix3::identity() * 25.0;
        let d = gravity_direction_map(&Vector3::zeros(), Some(&p)).expect("valid");
        let c = d.covariance.expect("covariance");
        // sigma 5 m across the radius R: 5 / R rad on x and y, nothing along the radius.
        let want = (5.0 / MOON_MEAN_RADIUS_M).powi(2);
        assert!((c.m11 / want - 1.0).abs() < 1e-9 && (c.m22 / want - 1.0).abs() < 1e-9);
        assert!(c.m33.abs() < 1e-24);
    }

    #[test]
    fn inside_moon_and_non_finite_positions_are_rejected() {
        let err = gravity_map_m_s2(&Vector3::new(0.0, 0.0, -1.0e6)).expect_err("inside");
        assert!(matches!(err, GravityError::InsideMoon { .. }));
        assert!(
            err.to_string().contains("below the reference sphere"),
            "{err}"
        );
        let err = gravity_map_m_s2(&Vector3::new(f64::NAN, 0.0, 0.0)).expect_err("nan");
        assert_eq!(err.to_string(), "position_map_m is not finite");
    }

    #[test]
    fn body_direction_rotates_and_adds_attitude_covariance() {
        let d = gravity_direction_map(&Vector3::zeros(), None).expect("valid");
        // Rolled 90 deg about body x: body y is map up, so map down is body -y.
        let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
        let att = AttitudeEstimate {
            attitude: q,
            covariance: Some(Matrix3::from_diagonal(&Vector3::new(1e-6, 4e-6, 9e-6))),
            source: "test",
        };
        let b = gravity_direction_body(&d, &att).expect("valid");
        assert!(
            (b.value - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12,
            "{}",
            b.value
        );
        // [g x] P [g x]^T for g = -y: variance on x from theta_z, on z from theta_x.
        let c = b.covariance.expect("covariance");
        assert!(
            (c.m11 - 9e-6).abs() < 1e-18 && (c.m33 - 1e-6).abs() < 1e-18,
            "{c}"
        );
        assert!(c.m22.abs() < 1e-18);
        // Level and exact: straight down the body -z.
        let level = AttitudeEstimate {
            attitude: UnitQuaternion::identity(),
            covariance: None,
            source: "test",
        };
        let b = gravity_direction_body(&d, &level).expect("valid");
        assert!((b.value + Vector3::z()).norm() < 1e-15);
        assert_eq!(b.covariance, None);
    }

    fn window(rng: &mut ChaCha8Rng, f_body: Vector3<f64>, rate: Vector3<f64>) -> Vec<ImuSample> {
        (0..200)
            .map(|_| ImuSample {
                angular_rate_body_rad_s: rate + Vector3::from_fn(|_, _| gaussian(rng, 1e-4)),
                specific_force_body_m_s2: f_body + Vector3::from_fn(|_, _| gaussian(rng, 2e-3)),
            })
            .collect()
    }

    #[test]
    fn static_window_passes_the_gravity_check_and_a_tilt_error_fails_it() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let g = gravity_map_m_s2(&Vector3::zeros()).expect("valid");
        // Landed with a 5 deg roll: specific force is -R^T g (up in the map).
        let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 5.0_f64.to_radians());
        let f_true = -q.inverse_transform_vector(&g);
        let samples = window(&mut rng, f_true, Vector3::zeros());
        let stats = ImuWindowStats::from_samples(&samples).expect("valid");
        assert_eq!(stats.samples, 200);
        // Sample std about 1e-4 and 2e-3.
        assert!((stats.rate_variance_rad2_s2.x.sqrt() / 1e-4 - 1.0).abs() < 0.15);
        assert!((stats.specific_force_variance_m2_s4.z.sqrt() / 2e-3 - 1.0).abs() < 0.15);
        assert!(is_static(&stats, &StaticLimits::default()));
        let limits = GravityCheckLimits::default();
        let check = check_specific_force(&stats.mean_specific_force_body_m_s2, &q, &g, &limits)
            .expect("valid");
        // The mean of 200 samples at 2e-3 is good to ~1.4e-4 m/s^2: ~1e-4 rad.
        assert!(check.passes && check.angle_rad < 5e-4, "{check:?}");
        assert!((check.predicted_magnitude_m_s2 - 1.624_219).abs() < 1e-6);
        // An attitude 1 deg off in roll shows as a 1 deg angle.
        let wrong = q * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 1.0_f64.to_radians());
        let check = check_specific_force(&stats.mean_specific_force_body_m_s2, &wrong, &g, &limits)
            .expect("valid");
        assert!(!check.passes);
        assert!(
            (check.angle_rad - 1.0_f64.to_radians()).abs() < 5e-4,
            "{}",
            check.angle_rad
        );
    }

    #[test]
    fn turning_or_vibrating_windows_are_not_static() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let f = Vector3::new(0.0, 0.0, 1.62);
        let turning = window(&mut rng, f, Vector3::new(0.0, 0.0, 0.01));
        let stats = ImuWindowStats::from_samples(&turning).expect("valid");
        assert!(!is_static(&stats, &StaticLimits::default()));
        let mut shaking = window(&mut rng, f, Vector3::zeros());
        for (i, s) in shaking.iter_mut().enumerate() {
            s.specific_force_body_m_s2.x += if i % 2 == 0 { 0.05 } else { -0.05 };
        }
        let stats = ImuWindowStats::from_samples(&shaking).expect("valid");
        assert!(!is_static(&stats, &StaticLimits::default()));
        let short = ImuWindowStats::from_samples(&shaking[..10]).expect("valid");
        assert!(!is_static(&short, &StaticLimits::default()));
        assert_eq!(
            ImuWindowStats::from_samples(&[]),
            Err(GravityError::EmptyWindow)
        );
        shaking[7].angular_rate_body_rad_s.y = f64::NAN;
        assert_eq!(
            ImuWindowStats::from_samples(&shaking),
            Err(GravityError::NonFiniteSample { index: 7 })
        );
    }

    #[test]
    fn free_fall_has_nothing_to_check() {
        let g = gravity_map_m_s2(&Vector3::zeros()).expect("valid");
        let err = check_specific_force(
            &Vector3::new(0.0, 0.0, 0.01),
            &UnitQuaternion::identity(),
            &g,
            &GravityCheckLimits::default(),
        )
        .expect_err("free fall");
        assert!(matches!(err, GravityError::NoSpecificForce { .. }), "{err}");
        let err = check_specific_force(
            &Vector3::new(0.0, f64::INFINITY, 1.6),
            &UnitQuaternion::identity(),
            &g,
            &GravityCheckLimits::default(),
        )
        .expect_err("inf");
        assert_eq!(
            err.to_string(),
            "mean_specific_force_body_m_s2 is not finite"
        );
    }
}
