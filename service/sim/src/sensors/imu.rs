//! Inertial measurement unit: body angular rate and specific force, white noise only.
//!
//! Specific force is what accelerometers feel: `f_body = R^T (a_map - g_map)` with `R` the
//! body -> map rotation and `g_map = (0, 0, -1.62)` m/s^2, so a hovering lander reads
//! `+1.62` m/s^2 along its up axis.

use pinpoint_core::frame::ImuSample;
use pinpoint_core::sensor::SensorId;
use rand_chacha::ChaCha8Rng;

use crate::descent::{TruthState, gravity_map_m_s2};
use crate::noise::gaussian_vector;

#[derive(Debug, Clone, PartialEq)]
pub struct ImuConfig {
    pub id: SensorId,
    pub period_ns: u64,
    /// Per-axis white noise of the angular rate, rad/s.
    pub gyro_sigma_rad_s: f64,
    /// Per-axis white noise of the specific force, m/s^2.
    pub accel_sigma_m_s2: f64,
}

impl ImuConfig {
    pub fn measure(&self, truth: &TruthState, rng: &mut ChaCha8Rng) -> ImuSample {
        let specific_force_map = truth.acceleration_map_m_s2 - gravity_map_m_s2();
        let specific_force_body = truth.attitude.inverse_transform_vector(&specific_force_map);
        ImuSample {
            angular_rate_body_rad_s: truth.angular_rate_body_rad_s
                + gaussian_vector(rng, self.gyro_sigma_rad_s),
            specific_force_body_m_s2: specific_force_body
                + gaussian_vector(rng, self.accel_sigma_m_s2),
        }
    }
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::*;
    use crate::descent::DemoDescent;
    use nalgebra::Vector3;
    use rand::SeedableRng;

    fn imu() -> ImuConfig {
        ImuConfig {
            id: SensorId::new("imu0").unwrap_or_else(|e| panic!("{e}")),
            period_ns: 5_000_000,
            gyro_sigma_rad_s: 1e-4,
            accel_sigma_m_s2: 2e-3,
        }
    }

    #[test]
    fn hovering_reads_lunar_gravity_up() {
        let d = DemoDescent::default();
        let truth = d.truth(80_000_000_000);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let s = imu().measure(&truth, &mut rng);
        let up_body = truth.attitude.inverse_transform_vector(&Vector3::z());
        assert!(
            (s.specific_force_body_m_s2 - 1.62 * up_body).norm() < 1e-2,
            "{}",
            s.specific_force_body_m_s2
        );
    }

    /// Strapdown check of the sign conventions: rotating the measured specific force into the
    /// map frame, adding gravity and integrating over the descent gives the truth's change of
    /// velocity; the residuals have the configured noise.
    #[test]
    fn specific_force_integrates_to_the_velocity_change() {
        let d = DemoDescent::default();
        let cfg = imu();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let dt_ns = cfg.period_ns;
        let steps = 60_000_000_000 / dt_ns;
        let mut dv = Vector3::zeros();
        let mut residual_sq = 0.0;
        let mut rate_residual_sq = 0.0;
        for k in 0..steps {
            // Midpoint rule over [k dt, (k + 1) dt].
            let truth = d.truth(k * dt_ns + dt_ns / 2);
            let s = cfg.measure(&truth, &mut rng);
            let a_map = truth.attitude * s.specific_force_body_m_s2 + gravity_map_m_s2();
            dv += a_map * (dt_ns as f64 * 1e-9);
            let want = truth
                .attitude
                .inverse_transform_vector(&(truth.acceleration_map_m_s2 - gravity_map_m_s2()));
            residual_sq += (s.specific_force_body_m_s2 - want).norm_squared();
            rate_residual_sq +=
                (s.angular_rate_body_rad_s - truth.angular_rate_body_rad_s).norm_squared();
        }
        let want = d.truth(60_000_000_000).velocity_map_m_s - d.truth(0).velocity_map_m_s;
        // Noise alone: sigma * dt * sqrt(steps) ~ 2e-3 * 0.005 * 110 = 1e-3 m/s per axis.
        assert!((dv - want).norm() < 6e-3, "{dv} vs {want}");
        let sigma = (residual_sq / (3.0 * steps as f64)).sqrt();
        assert!((sigma - 2e-3).abs() < 1e-4, "{sigma}");
        let rate_sigma = (rate_residual_sq / (3.0 * steps as f64)).sqrt();
        assert!((rate_sigma - 1e-4).abs() < 5e-6, "{rate_sigma}");
    }
}
