//! Sun sensor: the sun's direction in the body frame, `R^T s`, with a small angular error.

use nalgebra::UnitVector3;
use pinpoint_core::frame::SunSighting;
use pinpoint_core::sensor::SensorId;
use rand_chacha::ChaCha8Rng;

use crate::descent::TruthState;
use crate::noise::gaussian_vector;
use crate::scene::Scene;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SunSensorConfig {
    pub id: SensorId,
    pub period_ns: u64,
    /// Per-axis noise added to the unit vector before renormalising (about the angular error
    /// per axis), rad.
    pub sigma_rad: f64,
}

impl SunSensorConfig {
    pub fn measure(&self, scene: &Scene, truth: &TruthState, rng: &mut ChaCha8Rng) -> SunSighting {
        let body = truth
            .attitude
            .inverse_transform_vector(&scene.sun.direction_map());
        SunSighting {
            sun_direction_body: UnitVector3::new_normalize(
                body + gaussian_vector(rng, self.sigma_rad),
            ),
        }
    }
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::*;
    use crate::descent::DemoDescent;
    use crate::sun::Sun;
    use crate::terrain::{Terrain, TerrainParams};
    use rand::SeedableRng;

    #[test]
    fn sighting_rotated_back_is_the_sun() {
        let cfg = SunSensorConfig {
            id: SensorId::new("sun0").unwrap_or_else(|e| panic!("{e}")),
            period_ns: 200_000_000,
            sigma_rad: 1e-4,
        };
        let scene = Scene {
            terrain: Terrain::new(
                1,
                TerrainParams {
                    crater_count: 0,
                    ..TerrainParams::default()
                },
            ),
            sun: Sun::default(),
        };
        let d = DemoDescent::default();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for k in 0..500 {
            let truth = d.truth(k * 200_000_000);
            let s = cfg.measure(&scene, &truth, &mut rng);
            assert!((s.sun_direction_body.norm() - 1.0).abs() < 1e-12);
            let back = truth.attitude * s.sun_direction_body;
            let angle = back.dot(&scene.sun.direction_map()).clamp(-1.0, 1.0).acos();
            assert!(angle < 6e-4, "{angle}");
            // Body z is near up: the sun stays about 8 deg above the body's horizon.
            assert!((s.sun_direction_body.z.asin().to_degrees() - 8.0).abs() < 2.5);
        }
    }
}
