//! Time to contact: how long until the lander meets the ground at its present descent rate.
//!
//! # Model
//!
//! `τ = h / v_down` for the height above ground `h` (m, positive above) and the descent rate
//! `v_down` (m/s, **positive moving down**), constant-velocity (no deceleration: guidance's
//! braking makes the real contact later, so τ is the time left if the engines stopped
//! braking now, which is what a hazard monitor wants). First order:
//! `σ_τ² = (σ_h / v)² + (h σ_v / v²)²`.
//!
//! τ is only given while descending: with `v_down` at or below `min_descent_rate_m_s` (hover,
//! climbing) the lander is not closing on the ground and τ is unavailable with that reason,
//! never a made-up large number. A height at or below zero (on the ground, or noise near
//! touchdown) is unavailable too. The descent rate is the velocity along a downward direction
//! ([`descent_rate_m_s`]: map −z, or the gravity direction).

use nalgebra::Vector3;

use super::lander::{Estimate, ScalarEstimate, Unavailable, VectorEstimate};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TtcError {
    #[error("{field} is {value}, not finite")]
    NonFinite { field: &'static str, value: f64 },
    #[error("{field} is {value}: it must be finite and non-negative")]
    InvalidSigma { field: &'static str, value: f64 },
    #[error("altitude_m is {altitude_m} m: not above the ground, no time to contact")]
    AltitudeNotPositive { altitude_m: f64 },
    #[error(
        "not descending: descent rate {descent_rate_m_s:.3} m/s is at or below \
         {min_descent_rate_m_s} m/s (hover or climb), the ground is not being approached"
    )]
    NotDescending {
        descent_rate_m_s: f64,
        min_descent_rate_m_s: f64,
    },
    #[error("down direction is not a finite unit vector")]
    InvalidDown,
    #[error("config min_descent_rate_m_s is {value}: expected finite and positive")]
    InvalidConfig { value: f64 },
}

/// Thresholds of the time to contact.
#[derive(Debug, Clone, PartialEq)]
pub struct TtcConfig {
    /// Below this descent rate the lander counts as not descending, m/s.
    pub min_descent_rate_m_s: f64,
}

impl Default for TtcConfig {
    fn default() -> Self {
        TtcConfig {
            min_descent_rate_m_s: 0.05,
        }
    }
}

/// A value with an optional one-sigma.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    pub value: f64,
    pub sigma: Option<f64>,
}

fn check(field: &'static str, sigma_field: &'static str, m: &Measured) -> Result<(), TtcError> {
    if !m.value.is_finite() {
        return Err(TtcError::NonFinite {
            field,
            value: m.value,
        });
    }
    if let Some(s) = m.sigma
        && !(s.is_finite() && s >= 0.0)
    {
        return Err(TtcError::InvalidSigma {
            field: sigma_field,
            value: s,
        });
    }
    Ok(())
}

/// `τ = h / v_down` (source "ttc"); the sigma is given when both inputs have one.
pub fn time_to_contact_s(
    altitude_m: &Measured,
    descent_rate_m_s: &Measured,
    config: &TtcConfig,
) -> Result<ScalarEstimate, TtcError> {
    let min = config.min_descent_rate_m_s;
    if !(min.is_finite() && min > 0.0) {
        return Err(TtcError::InvalidConfig { value: min });
    }
    check("altitude_m", "altitude_sigma_m", altitude_m)?;
    check(
        "descent_rate_m_s",
        "descent_rate_sigma_m_s",
        descent_rate_m_s,
    )?;
    let (h, v) = (altitude_m.value, descent_rate_m_s.value);
    if h <= 0.0 {
        return Err(TtcError::AltitudeNotPositive { altitude_m: h });
    }
    if v <= min {
        return Err(TtcError::NotDescending {
            descent_rate_m_s: v,
            min_descent_rate_m_s: min,
        });
    }
    let sigma = match (altitude_m.sigma, descent_rate_m_s.sigma) {
        (Some(sh), Some(sv)) => Some((sh / v).hypot(h * sv / (v * v))),
        _ => None,
    };
    Ok(ScalarEstimate {
        value: h / v,
        sigma,
        source: "ttc",
    })
}

/// The descent rate along the unit `down_map` (positive moving down), with its sigma from the
/// velocity covariance when there is one.
pub fn descent_rate_m_s(
    velocity_map_m_s: &VectorEstimate,
    down_map: &Vector3<f64>,
) -> Result<Measured, TtcError> {
    if !down_map.iter().all(|c| c.is_finite()) || (down_map.norm() - 1.0).abs() > 1e-6 {
        return Err(TtcError::InvalidDown);
    }
    let value = velocity_map_m_s.value.dot(down_map);
    if !value.is_finite() {
        return Err(TtcError::NonFinite {
            field: "velocity_map_m_s",
            value,
        });
    }
    let sigma = velocity_map_m_s
        .covariance
        .map(|p| down_map.dot(&(p * down_map)).max(0.0).sqrt());
    Ok(Measured { value, sigma })
}

/// The state field: τ from the altitude above ground and the map velocity (descent along map
/// −z), or why there is none.
pub fn time_to_contact(
    altitude_agl_m: &Estimate<ScalarEstimate>,
    velocity_map_m_s: &Estimate<VectorEstimate>,
    config: &TtcConfig,
) -> Estimate<ScalarEstimate> {
    let altitude = altitude_agl_m
        .as_ref()
        .map_err(|u| Unavailable::new(format!("no altitude: {}", u.reason)))?;
    let velocity = velocity_map_m_s
        .as_ref()
        .map_err(|u| Unavailable::new(format!("no velocity: {}", u.reason)))?;
    let to_unavailable = |e: TtcError| Unavailable::new(e.to_string());
    let rate = descent_rate_m_s(velocity, &-Vector3::z()).map_err(to_unavailable)?;
    time_to_contact_s(
        &Measured {
            value: altitude.value,
            sigma: altitude.sigma,
        },
        &rate,
        config,
    )
    .map_err(to_unavailable)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    fn m(value: f64, sigma: f64) -> Measured {
        Measured {
            value,
            sigma: Some(sigma),
        }
    }

    #[test]
    fn descending_gives_h_over_v_with_first_order_sigma() {
        // 120 m at 8 m/s: 15 s; sigma^2 = (0.5/8)^2 + (120 * 0.2 / 64)^2 = 0.0039 + 0.1406.
        let t = time_to_contact_s(&m(120.0, 0.5), &m(8.0, 0.2), &TtcConfig::default())
            .expect("descending");
        assert!((t.value - 15.0).abs() < 1e-12);
        let want = (0.0625_f64.powi(2) + 0.375_f64.powi(2)).sqrt();
        assert!((t.sigma.expect("sigma") - want).abs() < 1e-12);
        assert_eq!(t.source, "ttc");
        // Without a descent-rate sigma there is no sigma.
        let t = time_to_contact_s(
            &m(120.0, 0.5),
            &Measured {
                value: 8.0,
                sigma: None,
            },
            &TtcConfig::default(),
        )
        .expect("descending");
        assert_eq!(t.sigma, None);
    }

    #[test]
    fn sigma_matches_a_finite_difference_propagation() {
        let (h, v, sh, sv) = (300.0, 2.5, 1.0, 0.1);
        let t = |h: f64, v: f64| h / v;
        let dh = (t(h + 1e-4, v) - t(h - 1e-4, v)) / 2e-4;
        let dv = (t(h, v + 1e-6) - t(h, v - 1e-6)) / 2e-6;
        let want = (dh * sh).hypot(dv * sv);
        let got = time_to_contact_s(&m(h, sh), &m(v, sv), &TtcConfig::default())
            .expect("descending")
            .sigma
            .expect("sigma");
        assert!((got / want - 1.0).abs() < 1e-6, "{got} vs {want}");
    }

    #[test]
    fn hover_climb_and_ground_are_unavailable_with_the_reason() {
        let config = TtcConfig::default();
        for v in [0.0, 0.05, -3.0] {
            let err = time_to_contact_s(&m(50.0, 0.1), &m(v, 0.1), &config).expect_err("no ttc");
            assert!(matches!(err, TtcError::NotDescending { .. }), "{err}");
            assert!(err.to_string().starts_with("not descending"), "{err}");
        }
        let err = time_to_contact_s(&m(-0.1, 0.1), &m(1.0, 0.1), &config).expect_err("ground");
        assert_eq!(err, TtcError::AltitudeNotPositive { altitude_m: -0.1 });
        let err = time_to_contact_s(&m(f64::NAN, 0.1), &m(1.0, 0.1), &config).expect_err("nan");
        assert!(err.to_string().starts_with("altitude_m is NaN"), "{err}");
        let err = time_to_contact_s(&m(10.0, -1.0), &m(1.0, 0.1), &config).expect_err("sigma");
        assert!(
            err.to_string().starts_with("altitude_sigma_m is -1"),
            "{err}"
        );
    }

    #[test]
    fn state_field_from_altitude_and_map_velocity() {
        let altitude = Ok(ScalarEstimate {
            value: 40.0,
            sigma: Some(0.05),
            source: "altimeter",
        });
        let velocity = Ok(VectorEstimate {
            value: Vector3::new(1.0, -2.0, -4.0),
            covariance: Some(Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.04))),
            source: "doppler",
        });
        let t = time_to_contact(&altitude, &velocity, &TtcConfig::default()).expect("ttc");
        assert!((t.value - 10.0).abs() < 1e-12);
        // sigma^2 = (0.05/4)^2 + (40 * 0.2 / 16)^2.
        let want = (0.0125_f64).hypot(0.5);
        assert!((t.sigma.expect("sigma") - want).abs() < 1e-12);
        let climbing = Ok(VectorEstimate {
            value: Vector3::new(0.0, 0.0, 1.0),
            covariance: None,
            source: "doppler",
        });
        let u = time_to_contact(&altitude, &climbing, &TtcConfig::default()).expect_err("climb");
        assert!(u.reason.starts_with("not descending"), "{}", u.reason);
        let none: Estimate<VectorEstimate> = Err(Unavailable::new("no Doppler frame yet"));
        let u = time_to_contact(&altitude, &none, &TtcConfig::default()).expect_err("none");
        assert_eq!(u.reason, "no velocity: no Doppler frame yet");
    }

    #[test]
    fn descent_rate_along_a_tilted_down_direction() {
        let v = VectorEstimate {
            value: Vector3::new(3.0, 0.0, -4.0),
            covariance: Some(Matrix3::identity() * 0.04),
            source: "t",
        };
        let down = Vector3::new(0.6, 0.0, -0.8);
        let r = descent_rate_m_s(&v, &down).expect("valid");
        assert!((r.value - 5.0).abs() < 1e-12);
        assert!((r.sigma.expect("sigma") - 0.2).abs() < 1e-12);
        assert_eq!(
            descent_rate_m_s(&v, &Vector3::new(0.0, 0.0, -2.0)),
            Err(TtcError::InvalidDown)
        );
    }
}
