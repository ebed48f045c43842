//! Navigation fix: the true position with independent Gaussian errors per map axis.

use nalgebra::Vector3;
use pinpoint_core::frame::NavFix;
use pinpoint_core::sensor::SensorId;
use rand_chacha::ChaCha8Rng;

use crate::descent::TruthState;
use crate::noise::gaussian;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NavFixConfig {
    pub id: SensorId,
    pub period_ns: u64,
    /// Per-axis error, m (also reported in the fix).
    pub sigma_m: Vector3<f64>,
}

impl NavFixConfig {
    pub fn measure(&self, truth: &TruthState, rng: &mut ChaCha8Rng) -> NavFix {
        let noise = Vector3::new(
            gaussian(rng, self.sigma_m.x),
            gaussian(rng, self.sigma_m.y),
            gaussian(rng, self.sigma_m.z),
        );
        NavFix {
            position_map_m: truth.position_map_m + noise,
            sigma_m: self.sigma_m,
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
    fn errors_are_unbiased_with_the_reported_sigma() {
        let cfg = NavFixConfig {
            id: SensorId::new("nav0").unwrap_or_else(|e| panic!("{e}")),
            period_ns: 1_000_000_000,
            sigma_m: Vector3::new(5.0, 5.0, 5.0),
        };
        let d = DemoDescent::default();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 4000;
        let mut sum = Vector3::zeros();
        let mut sum_sq = Vector3::zeros();
        for k in 0..n {
            let truth = d.truth(k * 25_000_000);
            let e = cfg.measure(&truth, &mut rng).position_map_m - truth.position_map_m;
            sum += e;
            sum_sq += e.component_mul(&e);
        }
        let mean = sum / n as f64;
        let sigma = (sum_sq / n as f64).map(f64::sqrt);
        assert!(mean.norm() < 0.5, "{mean}");
        assert!(
            (sigma - Vector3::new(5.0, 5.0, 5.0)).abs().max() < 0.3,
            "{sigma}"
        );
    }
}
