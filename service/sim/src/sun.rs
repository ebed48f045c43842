//! The sun, as a direction in the map frame (far enough that it is the same everywhere).

use nalgebra::UnitVector3;
use pinpoint_core::state::estimator::direction_from_azimuth_elevation;

/// Where the sun stands in the map frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sun {
    /// Radians from map east toward north.
    pub azimuth_rad: f64,
    /// Radians above the map east-north plane.
    pub elevation_rad: f64,
}

impl Default for Sun {
    /// Low morning sun of a polar landing: azimuth 120 deg, elevation 8 deg.
    fn default() -> Self {
        Sun {
            azimuth_rad: 120.0_f64.to_radians(),
            elevation_rad: 8.0_f64.to_radians(),
        }
    }
}

impl Sun {
    /// Unit vector from the surface toward the sun, map frame.
    pub fn direction_map(&self) -> UnitVector3<f64> {
        direction_from_azimuth_elevation(self.azimuth_rad, self.elevation_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_sun_is_low_in_the_north_west() {
        let s = Sun::default().direction_map();
        assert!((s.z - 8.0_f64.to_radians().sin()).abs() < 1e-12);
        assert!(
            s.x < 0.0 && s.y > 0.0,
            "azimuth 120 deg: west of north-up, {s:?}"
        );
        assert!((s.y.atan2(s.x).to_degrees() - 120.0).abs() < 1e-9);
        assert!((s.norm() - 1.0).abs() < 1e-12);
    }
}
