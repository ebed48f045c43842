//! Inertial measurement unit: body angular rate and specific force with white noise and biases.
//!
//! Specific force is what accelerometers feel: `f_body = R^T (a_map - g_map)` with `R` the
//! body -> map rotation and `g_map = (0, 0, -1.62)` m/s^2, so a hovering lander reads
//! `+1.62` m/s^2 along its up axis.
//!
//! Errors per axis, for both the gyro and the accelerometer:
//! - white noise of `*_sigma_*` per sample (for the gyro this is angle random walk:
//!   `ARW [rad/sqrt(s)] = gyro_sigma_rad_s * sqrt(period_s)`);
//! - a turn-on bias, constant over a run, drawn once from N(0, `*_turn_on_bias_*`^2);
//! - bias instability: a first-order Gauss-Markov process with steady-state sigma
//!   `*_bias_instability_*` and correlation time `*_bias_tau_s`,
//!   `b(t + dt) = e^(-dt/tau) b(t) + sigma sqrt(1 - e^(-2 dt/tau)) w`.
//!
//! The biases live in [`ImuBias`], which the driver keeps per sensor.

use pinpoint_core::frame::ImuSample;
use pinpoint_core::sensor::SensorId;
use rand_chacha::ChaCha8Rng;

use nalgebra::Vector3;

use crate::descent::{TruthState, gravity_map_m_s2};
use crate::noise::gaussian_vector;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuConfig {
    pub id: SensorId,
    pub period_ns: u64,
    /// Per-axis white noise of the angular rate, rad/s per sample.
    pub gyro_sigma_rad_s: f64,
    /// Per-axis white noise of the specific force, m/s^2 per sample.
    pub accel_sigma_m_s2: f64,
    /// Per-axis turn-on gyro bias sigma, rad/s.
    pub gyro_turn_on_bias_rad_s: f64,
    /// Steady-state sigma of the gyro bias instability, rad/s.
    pub gyro_bias_instability_rad_s: f64,
    pub gyro_bias_tau_s: f64,
    /// Per-axis turn-on accelerometer bias sigma, m/s^2.
    pub accel_turn_on_bias_m_s2: f64,
    /// Steady-state sigma of the accelerometer bias instability, m/s^2.
    pub accel_bias_instability_m_s2: f64,
    pub accel_bias_tau_s: f64,
}

/// The current biases of one IMU (ground truth, for estimator tests).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImuBias {
    pub gyro_rad_s: Vector3<f64>,
    pub accel_m_s2: Vector3<f64>,
    turn_on_gyro_rad_s: Vector3<f64>,
    turn_on_accel_m_s2: Vector3<f64>,
    drift_gyro_rad_s: Vector3<f64>,
    drift_accel_m_s2: Vector3<f64>,
    last_t_ns: Option<u64>,
}

/// One Gauss-Markov step of `x` over `dt_s`.
fn gauss_markov(
    x: &Vector3<f64>,
    dt_s: f64,
    tau_s: f64,
    sigma: f64,
    rng: &mut ChaCha8Rng,
) -> Vector3<f64> {
    if !(tau_s > 0.0 && sigma > 0.0) {
        return Vector3::zeros();
    }
    let phi = (-dt_s / tau_s).exp();
    x * phi + gaussian_vector(rng, sigma * (1.0 - phi * phi).max(0.0).sqrt())
}

impl ImuBias {
    /// Moves the biases to `t_ns` (the first call draws the turn-on biases and starts the
    /// drift at its steady state).
    fn advance(&mut self, cfg: &ImuConfig, t_ns: u64, rng: &mut ChaCha8Rng) {
        match self.last_t_ns {
            None => {
                self.turn_on_gyro_rad_s = gaussian_vector(rng, cfg.gyro_turn_on_bias_rad_s);
                self.turn_on_accel_m_s2 = gaussian_vector(rng, cfg.accel_turn_on_bias_m_s2);
                self.drift_gyro_rad_s = gaussian_vector(rng, cfg.gyro_bias_instability_rad_s);
                self.drift_accel_m_s2 = gaussian_vector(rng, cfg.accel_bias_instability_m_s2);
            }
            Some(last) => {
                let dt_s = t_ns.saturating_sub(last) as f64 * 1e-9;
                self.drift_gyro_rad_s = gauss_markov(
                    &self.drift_gyro_rad_s,
                    dt_s,
                    cfg.gyro_bias_tau_s,
                    cfg.gyro_bias_instability_rad_s,
                    rng,
                );
                self.drift_accel_m_s2 = gauss_markov(
                    &self.drift_accel_m_s2,
                    dt_s,
                    cfg.accel_bias_tau_s,
                    cfg.accel_bias_instability_m_s2,
                    rng,
                );
            }
        }
        self.last_t_ns = Some(t_ns);
        self.gyro_rad_s = self.turn_on_gyro_rad_s + self.drift_gyro_rad_s;
        self.accel_m_s2 = self.turn_on_accel_m_s2 + self.drift_accel_m_s2;
    }
}

impl ImuConfig {
    /// A sample at `truth.t_ns`; `bias` carries the biases from one sample to the next.
    pub fn measure(
        &self,
        truth: &TruthState,
        bias: &mut ImuBias,
        rng: &mut ChaCha8Rng,
    ) -> ImuSample {
        bias.advance(self, truth.t_ns, rng);
        let specific_force_map = truth.acceleration_map_m_s2 - gravity_map_m_s2();
        let specific_force_body = truth.attitude.inverse_transform_vector(&specific_force_map);
        ImuSample {
            angular_rate_body_rad_s: truth.angular_rate_body_rad_s
                + bias.gyro_rad_s
                + gaussian_vector(rng, self.gyro_sigma_rad_s),
            specific_force_body_m_s2: specific_force_body
                + bias.accel_m_s2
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
            gyro_turn_on_bias_rad_s: 0.0,
            gyro_bias_instability_rad_s: 0.0,
            gyro_bias_tau_s: 300.0,
            accel_turn_on_bias_m_s2: 0.0,
            accel_bias_instability_m_s2: 0.0,
            accel_bias_tau_s: 300.0,
        }
    }

    #[test]
    fn hovering_reads_lunar_gravity_up() {
        let d = DemoDescent::default();
        let truth = d.truth(80_000_000_000);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let s = imu().measure(&truth, &mut ImuBias::default(), &mut rng);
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
        let mut bias = ImuBias::default();
        for k in 0..steps {
            // Midpoint rule over [k dt, (k + 1) dt].
            let truth = d.truth(k * dt_ns + dt_ns / 2);
            let s = cfg.measure(&truth, &mut bias, &mut rng);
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

    #[test]
    fn biases_have_their_configured_size_and_correlation() {
        let cfg = ImuConfig {
            gyro_turn_on_bias_rad_s: 1e-3,
            gyro_bias_instability_rad_s: 2e-4,
            gyro_bias_tau_s: 10.0,
            accel_turn_on_bias_m_s2: 1e-2,
            accel_bias_instability_m_s2: 0.0,
            ..imu()
        };
        let d = DemoDescent::default();
        // Turn-on biases over many seeded runs: per-axis sigma as configured.
        let runs = 400;
        let mut turn_on_sq = 0.0;
        for seed in 0..runs {
            let mut bias = ImuBias::default();
            cfg.measure(&d.truth(0), &mut bias, &mut ChaCha8Rng::seed_from_u64(seed));
            turn_on_sq += bias.accel_m_s2.norm_squared();
        }
        let sigma = (turn_on_sq / (3.0 * runs as f64)).sqrt();
        assert!((sigma / 1e-2 - 1.0).abs() < 0.1, "{sigma}");
        // Within one run the gyro drift decorrelates over tau: lag-1 s correlation ~ e^(-0.1).
        let mut bias = ImuBias::default();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut drift = Vec::new();
        for k in 0..20_000u64 {
            cfg.measure(&d.truth(k * 100_000_000), &mut bias, &mut rng);
            drift.push(bias.drift_gyro_rad_s.x);
        }
        let var = drift.iter().map(|x| x * x).sum::<f64>() / drift.len() as f64;
        let lag10 =
            drift.windows(11).map(|w| w[0] * w[10]).sum::<f64>() / (drift.len() - 10) as f64;
        assert!((var.sqrt() / 2e-4 - 1.0).abs() < 0.15, "{}", var.sqrt());
        assert!(
            (lag10 / var - (-0.1_f64).exp()).abs() < 0.05,
            "{}",
            lag10 / var
        );
        // The measured rate carries the bias.
        let truth = d.truth(20_000 * 100_000_000);
        let s = cfg.measure(&truth, &mut bias, &mut rng);
        let err = s.angular_rate_body_rad_s - truth.angular_rate_body_rad_s - bias.gyro_rad_s;
        assert!(err.norm() < 6.0 * 1e-4);
    }
}
