//! Doppler velocimeter: a few radar beams, each measuring the two-way Doppler shift of the
//! ground's echo.
//!
//! Beam geometry (body frame): each beam leans `off_nadir_rad` away from body -z toward the
//! azimuth `a` measured from body +x toward body +y, `u = (sin t cos a, sin t sin a, -cos t)`.
//!
//! Sign: with `v = v_body . u` the lander's speed along the beam (positive when it moves toward
//! the illuminated ground point, i.e. the range is closing), the echo comes back at the exact
//! two-way relativistic frequency `F_r = F_t (1 + v/c) / (1 - v/c)`, and the reported shift
//! `F_r - F_t` is positive while closing. The ground is fixed in the map frame; the antenna is at
//! the body origin. A beam whose ray does not reach the terrain within `max_range_m` gives no
//! echo and is left out; with no echo at all there is no frame.

use nalgebra::{Point3, UnitVector3, Vector3};
use pinpoint_core::frame::{DopplerBeam, DopplerEpoch, MAX_DOPPLER_BEAMS};
use pinpoint_core::sensor::SensorId;
use rand_chacha::ChaCha8Rng;

use crate::descent::TruthState;
use crate::noise::gaussian;
use crate::raycast::raycast;
use crate::scene::Scene;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DopplerConfig {
    pub id: SensorId,
    pub period_ns: u64,
    pub carrier_hz: f64,
    /// Angle of every beam from body -z, rad.
    pub off_nadir_rad: f64,
    /// Beam azimuths, rad from body +x toward +y (at most [`MAX_DOPPLER_BEAMS`] are used).
    pub beam_azimuths_rad: Vec<f64>,
    /// White noise of each shift, Hz.
    pub shift_sigma_hz: f64,
    /// Reported quality of every beam, in [0, 1].
    pub quality: f32,
    /// Farthest echo, m.
    pub max_range_m: f64,
}

/// The exact two-way relation and its inverse are the core's (one definition for the model
/// and the estimator); re-exported under the simulator's names.
pub use pinpoint_core::state::doppler::{
    radial_velocity_exact_m_s as along_beam_velocity_m_s, two_way_shift_hz,
};

impl DopplerConfig {
    /// Unit beam directions, body frame.
    pub fn beam_directions_body(&self) -> Vec<UnitVector3<f64>> {
        let (st, ct) = self.off_nadir_rad.sin_cos();
        self.beam_azimuths_rad
            .iter()
            .take(MAX_DOPPLER_BEAMS)
            .map(|a| {
                let (sa, ca) = a.sin_cos();
                UnitVector3::new_normalize(Vector3::new(st * ca, st * sa, -ct))
            })
            .collect()
    }

    pub fn measure(
        &self,
        scene: &Scene,
        truth: &TruthState,
        rng: &mut ChaCha8Rng,
    ) -> Option<DopplerEpoch> {
        let velocity_body = truth
            .attitude
            .inverse_transform_vector(&truth.velocity_map_m_s);
        let origin = Point3::from(truth.position_map_m);
        let mut beams = Vec::with_capacity(self.beam_azimuths_rad.len().min(MAX_DOPPLER_BEAMS));
        for direction_body in self.beam_directions_body() {
            // Drawn for every beam, echo or not, so the stream does not depend on the terrain.
            let noise_hz = gaussian(rng, self.shift_sigma_hz);
            let direction_map = truth.attitude * direction_body;
            if raycast(&scene.terrain, &origin, &direction_map, self.max_range_m).is_none() {
                continue;
            }
            let v_along = velocity_body.dot(&direction_body);
            beams.push(DopplerBeam {
                direction_body,
                carrier_hz: self.carrier_hz,
                doppler_shift_hz: two_way_shift_hz(self.carrier_hz, v_along) + noise_hz,
                quality: self.quality.clamp(0.0, 1.0),
            });
        }
        (!beams.is_empty()).then_some(DopplerEpoch { beams })
    }
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use crate::descent::DemoDescent;
    use crate::sun::Sun;
    use crate::terrain::{Terrain, TerrainParams};
    use pinpoint_core::SPEED_OF_LIGHT_M_S;
    use rand::SeedableRng;

    fn config() -> DopplerConfig {
        DopplerConfig {
            id: SensorId::new("doppler0").unwrap_or_else(|e| panic!("{e}")),
            period_ns: 50_000_000,
            carrier_hz: 35.75e9,
            off_nadir_rad: 30.0_f64.to_radians(),
            beam_azimuths_rad: [45.0_f64, 135.0, 225.0]
                .iter()
                .map(|d| d.to_radians())
                .collect(),
            shift_sigma_hz: 5.0,
            quality: 0.95,
            max_range_m: 5000.0,
        }
    }

    fn scene() -> Scene {
        Scene {
            terrain: Terrain::new(4, TerrainParams::default()),
            sun: Sun::default(),
        }
    }

    #[test]
    fn exact_relation_inverts_and_matches_first_order() {
        let f = 35.75e9;
        for v in [-300.0, -8.0, 0.0, 0.01, 11.5, 2000.0] {
            let shift = two_way_shift_hz(f, v);
            assert!(
                (along_beam_velocity_m_s(f, shift) - v).abs() < 1e-9 * (1.0 + v.abs()),
                "{v}"
            );
            let first_order = 2.0 * v * f / SPEED_OF_LIGHT_M_S;
            assert!((shift - first_order).abs() <= first_order.abs() * 1e-5 + 1e-12);
        }
        // 1 m/s closing at Ka band is about 238.5 Hz.
        assert!((two_way_shift_hz(f, 1.0) - 238.5).abs() < 0.1);
    }

    #[test]
    fn beams_are_unit_and_thirty_degrees_off_nadir() {
        let dirs = config().beam_directions_body();
        assert_eq!(dirs.len(), 3);
        for d in &dirs {
            assert!((d.norm() - 1.0).abs() < 1e-12);
            assert!(((-d.z).acos().to_degrees() - 30.0).abs() < 1e-9);
        }
        assert!(dirs[0].x > 0.0 && dirs[0].y > 0.0, "45 deg: forward left");
        assert!(dirs[1].x < 0.0 && dirs[1].y > 0.0, "135 deg: aft left");
        assert!(dirs[2].x < 0.0 && dirs[2].y < 0.0, "225 deg: aft right");
    }

    #[test]
    fn shifts_invert_to_the_true_along_beam_velocity_and_are_positive_while_descending() {
        let (cfg, scene, d) = (config(), scene(), DemoDescent::default());
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let sigma_v = cfg.shift_sigma_hz * SPEED_OF_LIGHT_M_S / (2.0 * cfg.carrier_hz);
        let mut sum_sq = 0.0;
        let mut n = 0;
        for k in 0..1200 {
            let truth = d.truth(k * cfg.period_ns);
            let epoch = cfg
                .measure(&scene, &truth, &mut rng)
                .unwrap_or_else(|| panic!("no echo at {k}"));
            assert_eq!(epoch.beams.len(), 3);
            let v_body = truth
                .attitude
                .inverse_transform_vector(&truth.velocity_map_m_s);
            for b in &epoch.beams {
                let v = along_beam_velocity_m_s(b.carrier_hz, b.doppler_shift_hz);
                let want = v_body.dot(&b.direction_body);
                assert!((v - want).abs() < 5.0 * sigma_v, "{v} vs {want}");
                sum_sq += (v - want).powi(2);
                n += 1;
                if want > 6.0 * sigma_v {
                    assert!(b.doppler_shift_hz > 0.0);
                }
            }
            if k == 0 {
                // Descending at 8 m/s: every beam's range closes.
                assert!(epoch.beams.iter().all(|b| b.doppler_shift_hz > 0.0));
            }
        }
        let rms = (sum_sq / f64::from(n)).sqrt();
        assert!((rms / sigma_v - 1.0).abs() < 0.06, "{rms} vs {sigma_v}");
    }
}
