//! Star tracker: the true attitude with a small random body-frame rotation error, and outages:
//! no fix while the sun or the Earth stands within its exclusion angle of the boresight.

use nalgebra::UnitVector3;
use pinpoint_core::frame::StarTrackerFix;
use pinpoint_core::sensor::SensorId;
use rand_chacha::ChaCha8Rng;

use crate::descent::TruthState;
use crate::noise::small_rotation;
use crate::scene::Scene;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StarTrackerConfig {
    pub id: SensorId,
    pub period_ns: u64,
    /// Per-axis attitude error, rad (also reported in the fix).
    pub sigma_rad: f64,
    /// Optical axis in the body frame.
    pub boresight_body: UnitVector3<f64>,
    /// The sun blinds the tracker within this angle of the boresight, rad.
    pub sun_exclusion_rad: f64,
    /// Direction of the Earth in the map frame, if it is above the horizon.
    pub earth_direction_map: Option<UnitVector3<f64>>,
    /// The Earth blinds the tracker within this angle of the boresight, rad.
    pub earth_exclusion_rad: f64,
}

/// Why the tracker gives no fix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Blinded {
    Sun,
    Earth,
}

impl StarTrackerConfig {
    /// Whether a bright body blinds the tracker at this attitude.
    pub fn blinded(&self, scene: &Scene, truth: &TruthState) -> Option<Blinded> {
        let boresight_map = truth.attitude * self.boresight_body;
        let angle = |d: &UnitVector3<f64>| boresight_map.dot(d).clamp(-1.0, 1.0).acos();
        if angle(&scene.sun.direction_map()) < self.sun_exclusion_rad {
            return Some(Blinded::Sun);
        }
        match &self.earth_direction_map {
            Some(earth) if angle(earth) < self.earth_exclusion_rad => Some(Blinded::Earth),
            _ => None,
        }
    }

    /// `q_measured = q_true * exp(delta)`, `delta ~ N(0, sigma^2 I)` in the body frame, or None
    /// while blinded. The noise is drawn either way, so an outage does not shift later noise.
    pub fn measure(
        &self,
        scene: &Scene,
        truth: &TruthState,
        rng: &mut ChaCha8Rng,
    ) -> Option<StarTrackerFix> {
        let error = small_rotation(rng, self.sigma_rad);
        self.blinded(scene, truth)
            .is_none()
            .then(|| StarTrackerFix {
                attitude: truth.attitude * error,
                sigma_rad: self.sigma_rad,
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

    fn scene() -> Scene {
        Scene {
            terrain: Terrain::new(1, TerrainParams::default()),
            sun: Sun::default(),
        }
    }

    fn tracker() -> StarTrackerConfig {
        StarTrackerConfig {
            id: SensorId::new("star0").unwrap_or_else(|e| panic!("{e}")),
            period_ns: 200_000_000,
            sigma_rad: 5e-5,
            boresight_body: UnitVector3::new_normalize(Vector3::new(0.0, 0.5, 0.866)),
            sun_exclusion_rad: 35.0_f64.to_radians(),
            earth_direction_map: None,
            earth_exclusion_rad: 20.0_f64.to_radians(),
        }
    }

    #[test]
    fn no_fix_while_the_sun_or_the_earth_is_in_view() {
        let scene = scene();
        let truth = DemoDescent::default().truth(0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert!(tracker().measure(&scene, &truth, &mut rng).is_some());
        // Point the boresight at the sun: blinded.
        let sun_body = truth.attitude.inverse() * scene.sun.direction_map();
        let at_sun = StarTrackerConfig {
            boresight_body: sun_body,
            ..tracker()
        };
        assert_eq!(at_sun.blinded(&scene, &truth), Some(Blinded::Sun));
        assert!(at_sun.measure(&scene, &truth, &mut rng).is_none());
        // 40 deg away from the sun: outside the 35 deg exclusion.
        let off = UnitVector3::new_normalize(
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 40.0_f64.to_radians())
                * (truth.attitude * sun_body).into_inner(),
        );
        let near = StarTrackerConfig {
            boresight_body: truth.attitude.inverse() * off,
            ..tracker()
        };
        assert_eq!(near.blinded(&scene, &truth), None);
        // The Earth in the boresight.
        let earth = StarTrackerConfig {
            earth_direction_map: Some(truth.attitude * tracker().boresight_body),
            ..tracker()
        };
        assert_eq!(earth.blinded(&scene, &truth), Some(Blinded::Earth));
    }

    #[test]
    fn error_has_the_reported_sigma() {
        let cfg = tracker();
        let scene = scene();
        let d = DemoDescent::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = 3000;
        let mut sum_sq = 0.0;
        for k in 0..n {
            let truth = d.truth(k * 20_000_000);
            let fix = cfg
                .measure(&scene, &truth, &mut rng)
                .unwrap_or_else(|| panic!("blinded at {k}"));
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
