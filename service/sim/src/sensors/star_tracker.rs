//! Star tracker: the true attitude with a small random body-frame rotation error.

use pinpoint_core::frame::StarTrackerFix;
use pinpoint_core::sensor::SensorId;
use rand_chacha::ChaCha8Rng;

use crate::descent::TruthState;
use crate::noise::small_rotation;

#[derive(Debug, Clone, PartialEq)]
pub struct StarTrackerConfig {
    pub id: SensorId,
    pub period_ns: u64,
    /// Per-axis attitude error, rad (also reported in the fix).
    pub sigma_rad: f64,
}

impl StarTrackerConfig {
    /// `q_measured = q_true * exp(delta)`, `delta ~ N(0, sigma^2 I)` in the body frame.
    pub fn measure(&self, truth: &TruthState, rng: &mut ChaCha8Rng) -> StarTrackerFix {
        StarTrackerFix {
            attitude: truth.attitude * small_rotation(rng, self.sigma_rad),
            sigma_rad: self.sigma_rad,
        }
    }
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::*;
    use crate::descent::DemoDescent;
    use rand::SeedableRng;

    #[test]
    fn error_has_the_reported_sigma() {
        let cfg = StarTrackerConfig {
            id: SensorId::new("star0").unwrap_or_else(|e| panic!("{e}")),
            period_ns: 200_000_000,
            sigma_rad: 5e-5,
        };
        let d = DemoDescent::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = 3000;
        let mut sum_sq = 0.0;
        for k in 0..n {
            let truth = d.truth(k * 20_000_000);
            let fix = cfg.measure(&truth, &mut rng);
            assert!((fix.attitude.norm() - 1.0).abs() < 1e-12);
            assert_eq!(fix.sigma_rad, 5e-5);
            sum_sq += (truth.attitude.inverse() * fix.attitude)
                .scaled_axis()
                .norm_squared();
        }
        let per_axis = (sum_sq / (3.0 * n as f64)).sqrt();
        assert!((per_axis / 5e-5 - 1.0).abs() < 0.05, "{per_axis}");
    }
}
