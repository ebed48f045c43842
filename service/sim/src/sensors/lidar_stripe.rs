//! Scanning 2-D LIDAR (Hokuyo URG / SICK LMS type): one fan of rays in a plane per scan, each
//! ray's range from the terrain, returned as points in the sensor frame.
//!
//! Sensor frame: the optical convention (x right, y down, z boresight); the fan lies in the
//! sensor x-z plane, ray `i` of `beams` at angle `theta_i = -fov/2 + (i + 0.5) fov / beams` from
//! the boresight toward +x: `(sin theta, 0, cos theta)`. Two such scanners tilted fore and aft
//! give the two ground stripes from which the seed paper takes the slope under the lander. Rays
//! with no return (no terrain within `max_range_m`, or a dropout) are left out of the points.

use nalgebra::{Isometry3, Point3, UnitQuaternion, UnitVector3, Vector3};
use pinpoint_core::frame::{LidarData, LidarScan};
use pinpoint_core::sensor::SensorId;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::descent::TruthState;
use crate::mounting::nadir_rotation;
use crate::noise::gaussian;
use crate::raycast::raycast;
use crate::scene::Scene;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LidarStripeConfig {
    pub id: SensorId,
    pub period_ns: u64,
    /// Rays per scan.
    pub beams: usize,
    /// Angular width of the fan, rad.
    pub fov_rad: f64,
    /// body <- sensor.
    #[serde(with = "crate::scenario::pose_wxyz")]
    pub extrinsics: Isometry3<f64>,
    pub range_sigma_m: f64,
    pub max_range_m: f64,
    /// Chance that a ray returns nothing, in [0, 1].
    pub dropout_probability: f64,
}

/// body <- sensor for a nadir scanner whose fan is tilted by `tilt_rad` about the body y axis
/// (positive: the fan leans forward), at `translation_body_m`. The fan spans the cross-track
/// direction (sensor x maps to body -y when untilted).
pub fn tilted_stripe_mount(tilt_rad: f64, translation_body_m: Vector3<f64>) -> Isometry3<f64> {
    // A positive rotation about body +y turns the down-looking boresight toward -x (aft), so
    // leaning forward is a negative one.
    let tilt = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -tilt_rad);
    Isometry3::from_parts(translation_body_m.into(), tilt * nadir_rotation())
}

impl LidarStripeConfig {
    /// The unit ray of beam `i`, sensor frame.
    pub fn ray(&self, i: usize) -> Vector3<f64> {
        let n = self.beams.max(1) as f64;
        let theta = -self.fov_rad / 2.0 + (i as f64 + 0.5) * self.fov_rad / n;
        Vector3::new(theta.sin(), 0.0, theta.cos())
    }

    pub fn measure(&self, scene: &Scene, truth: &TruthState, rng: &mut ChaCha8Rng) -> LidarScan {
        // map <- sensor.
        let pose =
            Isometry3::from_parts(truth.position_map_m.into(), truth.attitude) * self.extrinsics;
        let origin = Point3::from(pose.translation.vector);
        let mut points = Vec::with_capacity(self.beams);
        for i in 0..self.beams {
            // Two draws per ray whatever happens, so the stream does not depend on the view.
            let noise_m = gaussian(rng, self.range_sigma_m);
            let dropped = rng.random::<f64>() < self.dropout_probability;
            let ray = self.ray(i);
            let direction_map = UnitVector3::new_normalize(pose.rotation * ray);
            if let Some(r) = raycast(&scene.terrain, &origin, &direction_map, self.max_range_m)
                && !dropped
            {
                let range = (r + noise_m).clamp(0.0, self.max_range_m);
                let p = ray * range;
                points.push(Point3::new(p.x as f32, p.y as f32, p.z as f32));
            }
        }
        LidarScan {
            extrinsics: self.extrinsics,
            data: LidarData::Points(points),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::descent::DemoDescent;
    use crate::sun::Sun;
    use crate::terrain::{Terrain, TerrainParams};
    use rand::SeedableRng;

    fn stripe(tilt_deg: f64) -> LidarStripeConfig {
        LidarStripeConfig {
            id: SensorId::new("stripe0").unwrap_or_else(|e| panic!("{e}")),
            period_ns: 100_000_000,
            beams: 121,
            fov_rad: 60.0_f64.to_radians(),
            extrinsics: tilted_stripe_mount(tilt_deg.to_radians(), Vector3::new(0.0, 0.0, -0.5)),
            range_sigma_m: 0.03,
            max_range_m: 2000.0,
            dropout_probability: 0.0,
        }
    }

    #[test]
    fn forward_tilted_fan_looks_down_and_ahead() {
        let m = tilted_stripe_mount(20.0_f64.to_radians(), Vector3::zeros());
        let boresight = m.rotation * Vector3::z();
        assert!((boresight.z + 20.0_f64.to_radians().cos()).abs() < 1e-12);
        assert!(
            (boresight.x - 20.0_f64.to_radians().sin()).abs() < 1e-12,
            "{boresight}"
        );
        // The fan spans the cross-track axis.
        let across = m.rotation * Vector3::x();
        assert!((across - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn stripe_points_land_on_the_terrain() {
        let scene = Scene {
            terrain: Terrain::new(3, TerrainParams::default()),
            sun: Sun::default(),
        };
        let truth = DemoDescent::default().truth(30_000_000_000);
        let cfg = stripe(15.0);
        let scan = cfg.measure(&scene, &truth, &mut ChaCha8Rng::seed_from_u64(1));
        let LidarData::Points(points) = &scan.data else {
            panic!("points expected")
        };
        assert!(points.len() > 100, "{}", points.len());
        let sensor_to_map =
            Isometry3::from_parts(truth.position_map_m.into(), truth.attitude) * scan.extrinsics;
        let mut worst = 0.0_f64;
        for p in points {
            assert!(p.y.abs() < 1e-6, "fan plane is sensor x-z");
            let m = sensor_to_map * p.cast::<f64>();
            worst = worst.max((m.z - scene.terrain.elevation_m(m.x, m.y)).abs());
        }
        // Range noise 3 cm along rays within 30 deg + 15 deg of nadir: well under 0.2 m.
        assert!(worst < 0.2, "{worst}");
    }
}
