//! Laser altimeter: slant range from the pulse's round trip, and height from the slant range.
//!
//! # Model and conventions
//!
//! - Slant range `R = c Δt / 2` along the beam, from the sensor (at the body origin, as in the
//!   simulator; lever arms are the caller's) to the first return.
//! - The beam is `u` in the body frame and `b = R_att u` in the map frame (`R_att` body -> map).
//!   Its angle from the downward direction `d` is the off-vertical angle `φ`, `cos φ = b · d`.
//!   Beams above the horizon (`cos φ <= 0`) and beams more than `max_off_vertical_rad` (80° by
//!   default) off vertical are rejected: at grazing incidence the return comes from far away and
//!   the projection amplifies every error.
//! - [`height_along_gravity`]: `h = R (b · d)`, the slant vector projected on the downward
//!   direction `d` (the gravity direction, see `gravity.rs`, or map -z). Over flat ground it is
//!   the height above the ground; over sloped ground it is the height above the *hit point*.
//! - [`height_above_dem`]: the height above the terrain straight below the lander (along map
//!   -z, the DEM's vertical), correcting the hit point's height with the DEM:
//!   `agl = R (b · -z) + E(hit) − E(below)`, with `hit = p + R b`, `below = (p.x, p.y)`.
//!   Only the DEM's *difference* between the two points enters, so a vertical offset of the
//!   whole DEM cancels, and the lander's map height `p.z` is not used (only its east/north
//!   position). It also gives the implied sensor elevation `E(hit) + R (b · -z)`, a
//!   terrain-relative altitude fix.
//!
//! # Uncertainty (first order)
//!
//! The attitude error is the body-frame small angle `δθ` of `R_true = R_att exp([δθ]×)` with
//! covariance `P_θ` (rad²). For `h = R (b · m)` with a fixed map vector `m`,
//! `∂h/∂R = b · m` and `∂h/∂δθ = R (u × R_attᵀ m)`, so
//! `σ_h² = (b · m)² σ_R² + R² (u × m_b)ᵀ P_θ (u × m_b)`. For the gravity height `m = d`; for
//! the DEM height `m = (∂E/∂x, ∂E/∂y, −1)` at the hit point (central differences of the DEM),
//! which adds the terrain slope's effect of moving the hit point. DEM errors themselves and the
//! gravity direction's (µrad) uncertainty are not included.

use nalgebra::{Matrix3, UnitVector3, Vector3};

use super::lander::{AttitudeEstimate, ScalarEstimate};
use crate::SPEED_OF_LIGHT_M_S;
use crate::frame::AltimeterRange;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AltimeterError {
    #[error("time_of_flight_s is {time_of_flight_s}: it must be finite and positive")]
    InvalidTimeOfFlight { time_of_flight_s: f64 },
    #[error("slant range_m is {range_m}: it must be finite and positive")]
    InvalidRange { range_m: f64 },
    #[error("{field} is {value}: it must be finite and non-negative")]
    InvalidSigma { field: &'static str, value: f64 },
    #[error("attitude is not finite")]
    NonFiniteAttitude,
    #[error("position_map_m is not finite")]
    NonFinitePosition,
    #[error(
        "beam points {off_vertical_deg:.1} deg from the downward direction: at or above the \
         horizon, no ground return"
    )]
    BeamAboveHorizon { off_vertical_deg: f64 },
    #[error(
        "beam is {off_vertical_deg:.1} deg off vertical, beyond the {limit_deg:.1} deg limit \
         (grazing incidence)"
    )]
    BeamTooOblique {
        off_vertical_deg: f64,
        limit_deg: f64,
    },
    #[error("the DEM has no elevation at the {point} ({east_m:.2} m E, {north_m:.2} m N)")]
    NoDemElevation {
        point: &'static str,
        east_m: f64,
        north_m: f64,
    },
    #[error("config {field} is {value}: expected {expected}")]
    InvalidConfig {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
}

/// Slant range, m, from the round-trip time: `R = c Δt / 2`.
pub fn slant_range_m(time_of_flight_s: f64) -> Result<f64, AltimeterError> {
    if !time_of_flight_s.is_finite() || time_of_flight_s <= 0.0 {
        return Err(AltimeterError::InvalidTimeOfFlight { time_of_flight_s });
    }
    Ok(SPEED_OF_LIGHT_M_S * time_of_flight_s / 2.0)
}

/// A checked slant range and its one-sigma noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlantRange {
    range_m: f64,
    sigma_m: f64,
}

impl SlantRange {
    pub fn new(range_m: f64, sigma_m: f64) -> Result<SlantRange, AltimeterError> {
        if !range_m.is_finite() || range_m <= 0.0 {
            return Err(AltimeterError::InvalidRange { range_m });
        }
        if !sigma_m.is_finite() || sigma_m < 0.0 {
            return Err(AltimeterError::InvalidSigma {
                field: "range_sigma_m",
                value: sigma_m,
            });
        }
        Ok(SlantRange { range_m, sigma_m })
    }

    /// From a frame, with the sensor's range noise `range_sigma_m`.
    pub fn from_frame(
        frame: &AltimeterRange,
        range_sigma_m: f64,
    ) -> Result<SlantRange, AltimeterError> {
        SlantRange::new(slant_range_m(frame.time_of_flight_s)?, range_sigma_m)
    }

    pub fn range_m(&self) -> f64 {
        self.range_m
    }

    pub fn sigma_m(&self) -> f64 {
        self.sigma_m
    }
}

/// Limits of the height models.
#[derive(Debug, Clone, PartialEq)]
pub struct AltimeterLimits {
    /// Beams farther than this from the downward direction are rejected, rad.
    pub max_off_vertical_rad: f64,
    /// Step of the central differences of the DEM's gradient, m.
    pub dem_gradient_step_m: f64,
}

impl Default for AltimeterLimits {
    fn default() -> Self {
        AltimeterLimits {
            max_off_vertical_rad: 80.0_f64.to_radians(),
            dem_gradient_step_m: 1.0,
        }
    }
}

impl AltimeterLimits {
    fn check(&self) -> Result<(), AltimeterError> {
        let m = self.max_off_vertical_rad;
        if !(m > 0.0 && m < std::f64::consts::FRAC_PI_2) {
            return Err(AltimeterError::InvalidConfig {
                field: "max_off_vertical_rad",
                value: m,
                expected: "in (0, pi/2)",
            });
        }
        let s = self.dem_gradient_step_m;
        if !(s.is_finite() && s > 0.0) {
            return Err(AltimeterError::InvalidConfig {
                field: "dem_gradient_step_m",
                value: s,
                expected: "finite and positive",
            });
        }
        Ok(())
    }
}

/// Height along the downward direction.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightAlongGravity {
    pub height_m: f64,
    pub sigma_m: f64,
    /// The beam's angle from the downward direction, rad.
    pub off_vertical_rad: f64,
    /// The beam, map frame.
    pub beam_map: Vector3<f64>,
}

impl HeightAlongGravity {
    /// As a state field (source "altimeter").
    pub fn altitude_agl(&self) -> ScalarEstimate {
        ScalarEstimate {
            value: self.height_m,
            sigma: Some(self.sigma_m),
            source: "altimeter",
        }
    }
}

/// Height above the terrain straight below, from the altimeter and a DEM.
#[derive(Debug, Clone, PartialEq)]
pub struct DemHeight {
    /// Sensor height above the DEM straight below it (along map -z), m.
    pub agl_m: f64,
    pub sigma_m: f64,
    /// Where the beam meets the ground, map frame.
    pub hit_point_map_m: Vector3<f64>,
    /// The sensor's map elevation implied by the DEM at the hit point, m.
    pub sensor_elevation_m: f64,
    /// The beam's angle from map -z, rad.
    pub off_vertical_rad: f64,
}

impl DemHeight {
    /// As a state field (source "altimeter_dem").
    pub fn altitude_agl(&self) -> ScalarEstimate {
        ScalarEstimate {
            value: self.agl_m,
            sigma: Some(self.sigma_m),
            source: "altimeter_dem",
        }
    }
}

struct Beam {
    /// body
    u: Vector3<f64>,
    /// map
    b: Vector3<f64>,
    cos_off_vertical: f64,
}

fn beam_map(
    beam_body: &UnitVector3<f64>,
    attitude: &AttitudeEstimate,
    down_map: &UnitVector3<f64>,
    limits: &AltimeterLimits,
) -> Result<Beam, AltimeterError> {
    limits.check()?;
    let finite = attitude.attitude.coords.iter().all(|c| c.is_finite())
        && attitude
            .covariance
            .is_none_or(|p| p.iter().all(|c| c.is_finite()));
    if !finite {
        return Err(AltimeterError::NonFiniteAttitude);
    }
    let u = beam_body.into_inner();
    let b = attitude.attitude * u;
    let cos_off_vertical = b.dot(down_map).clamp(-1.0, 1.0);
    let off_vertical_deg = cos_off_vertical.acos().to_degrees();
    if cos_off_vertical <= 0.0 {
        return Err(AltimeterError::BeamAboveHorizon { off_vertical_deg });
    }
    if cos_off_vertical < limits.max_off_vertical_rad.cos() {
        return Err(AltimeterError::BeamTooOblique {
            off_vertical_deg,
            limit_deg: limits.max_off_vertical_rad.to_degrees(),
        });
    }
    Ok(Beam {
        u,
        b,
        cos_off_vertical,
    })
}

/// σ of `h = R (b · m)` (see the module notes).
fn projected_sigma(
    range: &SlantRange,
    beam: &Beam,
    m_map: &Vector3<f64>,
    attitude: &AttitudeEstimate,
) -> f64 {
    let d_range = beam.b.dot(m_map);
    let mut var = (d_range * range.sigma_m).powi(2);
    if let Some(p_theta) = attitude.covariance {
        let m_body = attitude.attitude.inverse_transform_vector(m_map);
        let j = beam.u.cross(&m_body) * range.range_m;
        var += j.dot(&(p_theta * j));
    }
    var.max(0.0).sqrt()
}

/// Height along `down_map` (unit, map frame): `h = R (b · d)`, the height above the hit point.
pub fn height_along_gravity(
    range: &SlantRange,
    beam_body: &UnitVector3<f64>,
    attitude: &AttitudeEstimate,
    down_map: &UnitVector3<f64>,
    limits: &AltimeterLimits,
) -> Result<HeightAlongGravity, AltimeterError> {
    let beam = beam_map(beam_body, attitude, down_map, limits)?;
    Ok(HeightAlongGravity {
        height_m: range.range_m * beam.cos_off_vertical,
        sigma_m: projected_sigma(range, &beam, &down_map.into_inner(), attitude),
        off_vertical_rad: beam.cos_off_vertical.acos(),
        beam_map: beam.b,
    })
}

/// Height above the DEM straight below the lander (see the module notes). `dem(east_m,
/// north_m)` gives the terrain elevation, None where unknown; `position_map_m` is the sensor's
/// map position (its z is not used).
pub fn height_above_dem<F>(
    range: &SlantRange,
    beam_body: &UnitVector3<f64>,
    attitude: &AttitudeEstimate,
    position_map_m: &Vector3<f64>,
    dem: F,
    limits: &AltimeterLimits,
) -> Result<DemHeight, AltimeterError>
where
    F: Fn(f64, f64) -> Option<f64>,
{
    if !position_map_m.iter().all(|c| c.is_finite()) {
        return Err(AltimeterError::NonFinitePosition);
    }
    let down = -Vector3::z_axis();
    let beam = beam_map(beam_body, attitude, &down, limits)?;
    let hit = position_map_m + beam.b * range.range_m;
    let sample = |point, east_m: f64, north_m: f64| {
        dem(east_m, north_m)
            .filter(|e| e.is_finite())
            .ok_or(AltimeterError::NoDemElevation {
                point,
                east_m,
                north_m,
            })
    };
    let at_hit = sample("hit point", hit.x, hit.y)?;
    let below = sample("point below the lander", position_map_m.x, position_map_m.y)?;
    let drop_m = range.range_m * beam.cos_off_vertical;
    let step = limits.dem_gradient_step_m;
    let slope = |dx: f64, dy: f64| {
        let ahead = dem(hit.x + dx * step, hit.y + dy * step).filter(|e| e.is_finite());
        let behind = dem(hit.x - dx * step, hit.y - dy * step).filter(|e| e.is_finite());
        match (ahead, behind) {
            (Some(a), Some(b)) => (a - b) / (2.0 * step),
            (Some(a), None) => (a - at_hit) / step,
            (None, Some(b)) => (at_hit - b) / step,
            (None, None) => 0.0,
        }
    };
    let m = Vector3::new(slope(1.0, 0.0), slope(0.0, 1.0), -1.0);
    Ok(DemHeight {
        agl_m: drop_m + at_hit - below,
        sigma_m: projected_sigma(range, &beam, &m, attitude),
        hit_point_map_m: hit,
        sensor_elevation_m: at_hit + drop_m,
        off_vertical_rad: beam.cos_off_vertical.acos(),
    })
}

/// Covariance of an isotropic attitude error of `sigma_rad` per axis.
pub fn isotropic_attitude_covariance(sigma_rad: f64) -> Matrix3<f64> {
    Matrix3::identity() * sigma_rad * sigma_rad
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn nadir() -> UnitVector3<f64> {
        -Vector3::z_axis()
    }

    fn level(sigma_rad: Option<f64>) -> AttitudeEstimate {
        tilted(0.0, sigma_rad)
    }

    /// Pitched by `deg` about body y (nose down for positive).
    fn tilted(deg: f64, sigma_rad: Option<f64>) -> AttitudeEstimate {
        AttitudeEstimate {
            attitude: UnitQuaternion::from_axis_angle(&Vector3::y_axis(), deg.to_radians()),
            covariance: sigma_rad.map(isotropic_attitude_covariance),
            source: "test",
        }
    }

    #[test]
    fn slant_range_is_half_the_round_trip_and_rejects_bad_times() {
        // 1 us round trip: 149.896229 m.
        let r = slant_range_m(1e-6).expect("valid");
        assert!((r - 149.896_229).abs() < 1e-9);
        for bad in [0.0, -1e-6, f64::NAN, f64::INFINITY] {
            let err = slant_range_m(bad).expect_err("invalid");
            assert!(err.to_string().starts_with("time_of_flight_s is"), "{err}");
        }
        let frame = AltimeterRange {
            time_of_flight_s: 2.0 * 100.0 / SPEED_OF_LIGHT_M_S,
            beam_direction_body: nadir(),
        };
        let range = SlantRange::from_frame(&frame, 0.05).expect("valid");
        assert!((range.range_m() - 100.0).abs() < 1e-9);
        assert!(SlantRange::new(100.0, -1.0).is_err());
    }

    #[test]
    fn level_nadir_beam_height_is_the_range() {
        let range = SlantRange::new(250.0, 0.05).expect("valid");
        let h = height_along_gravity(
            &range,
            &nadir(),
            &level(Some(1e-3)),
            &nadir(),
            &Default::default(),
        )
        .expect("valid");
        assert!((h.height_m - 250.0).abs() < 1e-12);
        // Attitude error is second order at nadir: sigma is the range sigma.
        assert!((h.sigma_m - 0.05).abs() < 1e-12);
        assert_eq!(h.altitude_agl().source, "altimeter");
    }

    #[test]
    fn tilted_beam_is_projected_with_first_order_sigma() {
        // Pitched 30 deg: the nadir beam leans 30 deg; h = R cos 30.
        let range = SlantRange::new(200.0, 0.1).expect("valid");
        let h = height_along_gravity(
            &range,
            &nadir(),
            &tilted(30.0, Some(1e-3)),
            &nadir(),
            &Default::default(),
        )
        .expect("valid");
        let c = 30.0_f64.to_radians().cos();
        assert!((h.height_m - 200.0 * c).abs() < 1e-9);
        assert!((h.off_vertical_rad - 30.0_f64.to_radians()).abs() < 1e-12);
        // sigma^2 = (cos 30 * 0.1)^2 + (R sin 30 * 1e-3)^2 (only the pitch axis matters).
        let want = ((c * 0.1).powi(2) + (200.0 * 0.5 * 1e-3_f64).powi(2)).sqrt();
        assert!((h.sigma_m - want).abs() < 1e-12, "{} vs {want}", h.sigma_m);
        // Numerical check of the attitude term: perturb pitch by 1e-6 rad.
        let h2 = height_along_gravity(
            &range,
            &nadir(),
            &AttitudeEstimate {
                attitude: tilted(30.0, None).attitude
                    * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 1e-6),
                covariance: None,
                source: "test",
            },
            &nadir(),
            &Default::default(),
        )
        .expect("valid");
        let slope = (h2.height_m - h.height_m) / 1e-6;
        assert!((slope.abs() - 200.0 * 0.5).abs() < 1e-3, "{slope}");
    }

    #[test]
    fn grazing_and_upward_beams_are_rejected() {
        let range = SlantRange::new(200.0, 0.1).expect("valid");
        let err = height_along_gravity(
            &range,
            &nadir(),
            &tilted(85.0, None),
            &nadir(),
            &Default::default(),
        )
        .expect_err("grazing");
        assert!(
            matches!(err, AltimeterError::BeamTooOblique { off_vertical_deg, .. }
                if (off_vertical_deg - 85.0).abs() < 1e-9),
            "{err}"
        );
        assert!(err.to_string().contains("80.0 deg limit"), "{err}");
        let err = height_along_gravity(
            &range,
            &nadir(),
            &tilted(120.0, None),
            &nadir(),
            &Default::default(),
        )
        .expect_err("upward");
        assert!(
            matches!(err, AltimeterError::BeamAboveHorizon { .. }),
            "{err}"
        );
    }

    #[test]
    fn dem_height_uses_the_terrain_straight_below() {
        // A plane rising 0.1 m per m east, with an offset of 1000 m: E = 1000 + 0.1 x.
        let dem = |x: f64, _y: f64| Some(1000.0 + 0.1 * x);
        // Sensor at x = 0, 1100 m elevation: 100 m above the terrain below.
        let position = Vector3::new(0.0, 0.0, 1100.0);
        // Pitched 20 deg nose down: the nadir beam tilts toward +x? Find where it meets the
        // plane: p + R b, b = R_att (0, 0, -1).
        let att = tilted(20.0, Some(1e-3));
        let b = att.attitude * Vector3::new(0.0, 0.0, -1.0);
        // Solve 1100 + R b.z = 1000 + 0.1 R b.x.
        let r_true = 100.0 / (0.1 * b.x - b.z);
        let range = SlantRange::new(r_true, 0.05).expect("valid");
        let h = height_above_dem(&range, &nadir(), &att, &position, dem, &Default::default())
            .expect("valid");
        assert!((h.agl_m - 100.0).abs() < 1e-9, "{}", h.agl_m);
        assert!((h.sensor_elevation_m - 1100.0).abs() < 1e-9);
        assert!((h.hit_point_map_m.z - dem(h.hit_point_map_m.x, 0.0).unwrap_or(0.0)).abs() < 1e-9);
        // The plain projection is the height above the hit point, not the point below.
        let g = height_along_gravity(&range, &nadir(), &att, &nadir(), &Default::default())
            .expect("valid");
        assert!((g.height_m - (1100.0 - h.hit_point_map_m.z)).abs() < 1e-9);
        assert!((g.height_m - h.agl_m).abs() > 1.0);
        // sigma against finite differences of agl in range and pitch.
        let agl = |r: f64, pitch: f64| {
            let a = AttitudeEstimate {
                attitude: att.attitude * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch),
                covariance: None,
                source: "test",
            };
            height_above_dem(
                &SlantRange::new(r, 0.0).expect("valid"),
                &nadir(),
                &a,
                &position,
                dem,
                &Default::default(),
            )
            .expect("valid")
            .agl_m
        };
        let d_r = (agl(r_true + 1e-3, 0.0) - agl(r_true - 1e-3, 0.0)) / 2e-3;
        let d_p = (agl(r_true, 1e-6) - agl(r_true, -1e-6)) / 2e-6;
        let want = ((d_r * 0.05).powi(2) + (d_p * 1e-3).powi(2)).sqrt();
        assert!(
            (h.sigma_m / want - 1.0).abs() < 1e-4,
            "{} vs {want}",
            h.sigma_m
        );
        assert_eq!(h.altitude_agl().source, "altimeter_dem");
    }

    #[test]
    fn dem_offset_cancels_and_missing_cells_are_named() {
        let position = Vector3::new(10.0, -5.0, 7.0);
        let range = SlantRange::new(50.0, 0.05).expect("valid");
        let att = tilted(10.0, None);
        let a = height_above_dem(
            &range,
            &nadir(),
            &att,
            &position,
            |x, y| Some(0.02 * x - 0.01 * y),
            &Default::default(),
        )
        .expect("valid");
        let b = height_above_dem(
            &range,
            &nadir(),
            &att,
            &position,
            |x, y| Some(0.02 * x - 0.01 * y + 300.0),
            &Default::default(),
        )
        .expect("valid");
        assert!((a.agl_m - b.agl_m).abs() < 1e-9);
        assert!((b.sensor_elevation_m - a.sensor_elevation_m - 300.0).abs() < 1e-9);
        let err = height_above_dem(
            &range,
            &nadir(),
            &att,
            &position,
            |x, _| (x < 9.0).then_some(0.0),
            &Default::default(),
        )
        .expect_err("no elevation below");
        assert!(err.to_string().contains("point below the lander"), "{err}");
        let err = height_above_dem(
            &range,
            &nadir(),
            &att,
            &position,
            |_, _| Some(f64::NAN),
            &Default::default(),
        )
        .expect_err("no elevation");
        assert!(err.to_string().contains("hit point"), "{err}");
        let err = height_above_dem(
            &range,
            &nadir(),
            &att,
            &Vector3::new(f64::NAN, 0.0, 0.0),
            |_, _| Some(0.0),
            &Default::default(),
        )
        .expect_err("nan position");
        assert_eq!(err, AltimeterError::NonFinitePosition);
    }
}
