//! How nadir-looking sensors (flash LIDAR, descent camera) are mounted on the body.
//!
//! Sensor frames use the optical convention: x right in the image, y down in the image, z along
//! the boresight. A nadir mount maps
//!
//! - sensor +z (boresight) to body -z (straight down when the lander is level),
//! - sensor +x (image right) to body -y (the lander's right),
//! - sensor +y (image down) to body -x (aft),
//!
//! so the top of the image looks forward and its right side to starboard. That rotation is a
//! half turn about the body axis `(1, -1, 0) / sqrt(2)`; the extrinsics are body <- sensor.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, UnitVector3, Vector3};

/// body <- sensor rotation of a nadir mount.
pub fn nadir_rotation() -> UnitQuaternion<f64> {
    let axis = UnitVector3::new_normalize(Vector3::new(1.0, -1.0, 0.0));
    UnitQuaternion::from_axis_angle(&axis, std::f64::consts::PI)
}

/// body <- sensor extrinsics of a nadir mount with its optical centre at `translation_body_m`.
pub fn nadir_mount(translation_body_m: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(translation_body_m), nadir_rotation())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nadir_mount_maps_the_optical_axes_as_documented() {
        let r = nadir_rotation();
        assert!((r * Vector3::z() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        assert!((r * Vector3::x() - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        assert!((r * Vector3::y() - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((r.norm() - 1.0).abs() < 1e-12);
        let m = nadir_mount(Vector3::new(0.2, 0.0, -0.5));
        let p = m * nalgebra::Point3::new(0.0, 0.0, 1.0);
        assert!((p.coords - Vector3::new(0.2, 0.0, -1.5)).norm() < 1e-12);
    }
}
