//! Laser altimeter: the round-trip time of a pulse along a fixed body direction (straight down,
//! body -z, by default), from the beam's true slant range to the terrain.

use nalgebra::{Point3, UnitVector3};
use pinpoint_core::SPEED_OF_LIGHT_M_S;
use pinpoint_core::frame::AltimeterRange;
use pinpoint_core::sensor::SensorId;
use rand_chacha::ChaCha8Rng;

use crate::descent::TruthState;
use crate::noise::gaussian;
use crate::raycast::raycast;
use crate::scene::Scene;
use crate::terrain::Terrain;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AltimeterConfig {
    pub id: SensorId,
    pub period_ns: u64,
    pub beam_direction_body: UnitVector3<f64>,
    /// White noise of the slant range, m (reported as time of flight, `2 sigma / c`).
    pub range_sigma_m: f64,
    /// Farthest return, m.
    pub max_range_m: f64,
}

impl AltimeterConfig {
    /// The true height along gravity (map -z) above the point the beam hits, m: what this
    /// altimeter measures without noise and without a DEM. None without a return.
    pub fn true_height_m(&self, terrain: &Terrain, truth: &TruthState) -> Option<f64> {
        let beam = truth.attitude * self.beam_direction_body;
        let origin = Point3::from(truth.position_map_m);
        raycast(terrain, &origin, &beam, self.max_range_m).map(|range| range * -beam.z)
    }

    /// None when the beam has no return within range (the frame is then skipped).
    pub fn measure(
        &self,
        scene: &Scene,
        truth: &TruthState,
        rng: &mut ChaCha8Rng,
    ) -> Option<AltimeterRange> {
        let noise_m = gaussian(rng, self.range_sigma_m);
        let origin = Point3::from(truth.position_map_m);
        let direction_map = truth.attitude * self.beam_direction_body;
        let range_m = raycast(&scene.terrain, &origin, &direction_map, self.max_range_m)?;
        // Time of flight stays positive even for a (physically odd) near-zero range.
        let time_of_flight_s = (2.0 * (range_m + noise_m) / SPEED_OF_LIGHT_M_S).max(1e-12);
        Some(AltimeterRange {
            time_of_flight_s,
            beam_direction_body: self.beam_direction_body,
        })
    }
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::*;
    use crate::descent::DemoDescent;
    use crate::sun::Sun;
    use crate::terrain::{Terrain, TerrainParams};
    use nalgebra::Vector3;
    use rand::SeedableRng;

    #[test]
    fn slant_range_is_the_distance_to_the_terrain_below() {
        let cfg = AltimeterConfig {
            id: SensorId::new("alt0").unwrap_or_else(|e| panic!("{e}")),
            period_ns: 50_000_000,
            beam_direction_body: UnitVector3::new_normalize(Vector3::new(0.0, 0.0, -1.0)),
            range_sigma_m: 0.05,
            max_range_m: 2000.0,
        };
        let scene = Scene {
            terrain: Terrain::new(5, TerrainParams::default()),
            sun: Sun::default(),
        };
        let d = DemoDescent::default();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut sum_sq = 0.0;
        let n = 400;
        for k in 0..n {
            let truth = d.truth(k * 150_000_000);
            let m = cfg
                .measure(&scene, &truth, &mut rng)
                .unwrap_or_else(|| panic!("no return"));
            let p = truth.position_map_m;
            let beam = truth.attitude * Vector3::new(0.0, 0.0, -1.0);
            // Near-level lander over gentle terrain: close to the height above the point below.
            let height = p.z - scene.terrain.elevation_m(p.x, p.y);
            let r = m.slant_range_m();
            let hit = p + beam * r;
            let off_surface = hit.z - scene.terrain.elevation_m(hit.x, hit.y);
            assert!(off_surface.abs() < 0.3, "{off_surface}");
            sum_sq += off_surface.powi(2);
            assert!((r - height).abs() < 0.05 * height + 1.0, "{r} vs {height}");
        }
        // The hit is off the surface by the noise projected on the (near vertical) beam.
        let rms = (sum_sq / n as f64).sqrt();
        assert!((rms - 0.05).abs() < 0.01, "{rms}");
        let none = cfg.measure(
            &scene,
            &TruthState {
                position_map_m: Vector3::new(0.0, 0.0, 5000.0),
                ..d.truth(0)
            },
            &mut rng,
        );
        assert!(none.is_none(), "beyond the maximum range");
    }
}
