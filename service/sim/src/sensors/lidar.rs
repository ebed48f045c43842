//! Flash LIDAR: a range image over a pinhole grid of rays, each ray's range from the terrain.
//!
//! Rays follow [`RayModel::Pinhole`] in the sensor frame (x right, y down, z boresight) and the
//! sensor sits on the body with `extrinsics` (body <- sensor; by default a nadir mount, see
//! [`crate::mounting`], 0.5 m below the body origin). The ranges are measured from the sensor
//! origin along each ray, with Gaussian noise; 0.0 marks no return: no terrain within
//! `max_range_m`, or a random dropout. The flash is instantaneous (no motion during the frame).

use nalgebra::{Isometry3, Point3, UnitVector3};
use pinpoint_core::frame::{LidarData, LidarScan, RayModel};
use pinpoint_core::sensor::SensorId;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::descent::TruthState;
use crate::noise::gaussian;
use crate::raycast::raycast;
use crate::scene::Scene;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LidarConfig {
    pub id: SensorId,
    pub period_ns: u64,
    pub rows: usize,
    pub cols: usize,
    pub horizontal_fov_rad: f64,
    pub vertical_fov_rad: f64,
    /// body <- sensor.
    #[serde(with = "crate::scenario::pose_wxyz")]
    pub extrinsics: Isometry3<f64>,
    /// White noise of each range, m.
    pub range_sigma_m: f64,
    /// Farthest return, m.
    pub max_range_m: f64,
    /// Chance that a ray returns nothing, in [0, 1].
    pub dropout_probability: f64,
}

impl LidarConfig {
    pub fn ray_model(&self) -> RayModel {
        RayModel::Pinhole {
            horizontal_fov_rad: self.horizontal_fov_rad,
            vertical_fov_rad: self.vertical_fov_rad,
        }
    }

    pub fn measure(&self, scene: &Scene, truth: &TruthState, rng: &mut ChaCha8Rng) -> LidarScan {
        let ray_model = self.ray_model();
        // map <- sensor.
        let pose =
            Isometry3::from_parts(truth.position_map_m.into(), truth.attitude) * self.extrinsics;
        let origin = Point3::from(pose.translation.vector);
        let mut ranges_m = Vec::with_capacity(self.rows * self.cols);
        for row in 0..self.rows {
            for col in 0..self.cols {
                let noise_m = gaussian(rng, self.range_sigma_m);
                let dropped = rng.random::<f64>() < self.dropout_probability;
                let ray_sensor = ray_model.ray(row, col, self.rows, self.cols);
                let direction_map = UnitVector3::new_normalize(pose.rotation * ray_sensor);
                let range = match raycast(&scene.terrain, &origin, &direction_map, self.max_range_m)
                {
                    Some(r) if !dropped => (r + noise_m).clamp(0.0, self.max_range_m),
                    _ => 0.0,
                };
                ranges_m.push(range as f32);
            }
        }
        LidarScan {
            extrinsics: self.extrinsics,
            data: LidarData::RangeImage {
                rows: self.rows,
                cols: self.cols,
                ranges_m,
                ray_model,
            },
        }
    }
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::*;
    use crate::descent::DemoDescent;
    use crate::mounting::nadir_mount;
    use crate::sun::Sun;
    use crate::terrain::{Terrain, TerrainParams};
    use nalgebra::Vector3;
    use rand::SeedableRng;

    fn config() -> LidarConfig {
        LidarConfig {
            id: SensorId::new("lidar0").unwrap_or_else(|e| panic!("{e}")),
            period_ns: 500_000_000,
            rows: 64,
            cols: 64,
            horizontal_fov_rad: 20.0_f64.to_radians(),
            vertical_fov_rad: 20.0_f64.to_radians(),
            extrinsics: nadir_mount(Vector3::new(0.0, 0.0, -0.5)),
            range_sigma_m: 0.05,
            max_range_m: 1500.0,
            dropout_probability: 0.01,
        }
    }

    /// Returns turned into map points through the extrinsics and the true pose lie on the
    /// terrain: their offset along the ray (height off the surface over the rate at which the
    /// ray's height changes) has the range noise.
    #[test]
    fn points_land_on_the_terrain_within_the_noise() {
        let cfg = config();
        let scene = Scene {
            terrain: Terrain::new(8, TerrainParams::default()),
            sun: Sun::default(),
        };
        let d = DemoDescent::default();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for t_s in [0u64, 30, 55] {
            let truth = d.truth(t_s * 1_000_000_000);
            let scan = cfg.measure(&scene, &truth, &mut rng);
            let body_to_map = Isometry3::from_parts(truth.position_map_m.into(), truth.attitude);
            let sensor_origin = (body_to_map * cfg.extrinsics).translation.vector;
            let points = scan.points_sensor();
            let total = cfg.rows * cfg.cols;
            let dropped = total - points.len();
            assert!(
                dropped > 10 && dropped < 90,
                "about 1 % dropouts: {dropped} at {t_s} s"
            );
            let mut offsets: Vec<f64> = points
                .iter()
                .map(|p| {
                    let m = body_to_map * (cfg.extrinsics * p);
                    let dir = (m.coords - sensor_origin).normalize();
                    let h = m.z - scene.terrain.elevation_m(m.x, m.y);
                    let n = scene.terrain.normal(m.x, m.y);
                    // dh/dt along the ray is dir . n / n.z (negative going into the ground).
                    let rate = dir.dot(&n) / n.z;
                    h / rate
                })
                .collect();
            let within = offsets
                .iter()
                .filter(|o| o.abs() < 3.0 * cfg.range_sigma_m)
                .count();
            assert!(
                within as f64 > 0.985 * offsets.len() as f64,
                "{within} of {} at {t_s} s",
                offsets.len()
            );
            offsets.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
            let median = offsets
                .get(offsets.len() / 2)
                .copied()
                .unwrap_or(f64::NAN)
                .abs();
            assert!(
                (median / (0.6745 * cfg.range_sigma_m) - 1.0).abs() < 0.1,
                "median {median} at {t_s} s"
            );
        }
    }

    #[test]
    fn out_of_range_rays_are_zero() {
        let cfg = LidarConfig {
            max_range_m: 100.0,
            ..config()
        };
        let scene = Scene {
            terrain: Terrain::new(8, TerrainParams::default()),
            sun: Sun::default(),
        };
        let truth = DemoDescent::default().truth(0);
        let scan = cfg.measure(&scene, &truth, &mut ChaCha8Rng::seed_from_u64(1));
        assert!(scan.points_sensor().is_empty(), "500 m up, 100 m range");
    }
}
