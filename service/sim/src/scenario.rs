//! Scenario files: a whole simulated run ([`DemoConfig`]: seed, sun, terrain, trajectory and
//! every sensor with its rate, extrinsics and noise) as TOML. Unknown keys are errors, and
//! [`DemoConfig::validate`] names the field of any value that cannot be flown.
//!
//! Units are in the field names (`_m`, `_rad`, `_ns`, `_hz`). Vectors are `[x, y, z]`; sensor
//! extrinsics (body <- sensor) are `{ rotation_wxyz = [w, x, y, z], translation_m = [x, y, z] }`
//! (Hamilton, scalar first, as everywhere in Pinpoint). The shipped scenarios live in
//! `scenarios/` at the repository root.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::demo_sim::DemoConfig;

/// Sensor extrinsics in scenario files: `{ rotation_wxyz, translation_m }`.
pub mod pose_wxyz {
    use super::*;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Pose {
        rotation_wxyz: [f64; 4],
        translation_m: [f64; 3],
    }

    pub fn serialize<S: Serializer>(p: &Isometry3<f64>, s: S) -> Result<S::Ok, S::Error> {
        let q = p.rotation.quaternion();
        let t = p.translation.vector;
        Pose {
            rotation_wxyz: [q.w, q.i, q.j, q.k],
            translation_m: [t.x, t.y, t.z],
        }
        .serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Isometry3<f64>, D::Error> {
        let p = Pose::deserialize(d)?;
        let [w, x, y, z] = p.rotation_wxyz;
        let q = Quaternion::new(w, x, y, z);
        let norm = q.norm();
        if !(norm.is_finite() && (norm - 1.0).abs() < 1e-3) {
            return Err(serde::de::Error::custom(format!(
                "rotation_wxyz must be a unit quaternion, its norm is {norm}"
            )));
        }
        let [tx, ty, tz] = p.translation_m;
        // A quaternion written by `serialize` is unit to the last bit: keep it as it is, so a
        // scenario reads back identical; renormalise anything less exact.
        let rotation = if (norm - 1.0).abs() < 1e-12 {
            UnitQuaternion::new_unchecked(q)
        } else {
            UnitQuaternion::new_normalize(q)
        };
        Ok(Isometry3::from_parts(
            Translation3::new(tx, ty, tz),
            rotation,
        ))
    }
}

/// Why a scenario cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("scenario is not valid TOML for a scenario: {0}")]
    Parse(String),
    #[error("scenario `{field}`: {reason}")]
    Invalid { field: String, reason: String },
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> ScenarioError {
    ScenarioError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

fn non_negative(field: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("must be a finite number >= 0, got {v}"),
        ))
    }
}

fn positive(field: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("must be a finite number > 0, got {v}"),
        ))
    }
}

fn unit(field: &str, v: &Vector3<f64>) -> Result<(), ScenarioError> {
    let n = v.norm();
    if n.is_finite() && (n - 1.0).abs() < 1e-3 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("must be a unit vector, its norm is {n}"),
        ))
    }
}

fn fov(field: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v > 0.0 && v < std::f64::consts::PI {
        Ok(())
    } else {
        Err(invalid(field, format!("must be in (0, pi) rad, got {v}")))
    }
}

/// A nadir instrument must look below the body's horizon.
fn looks_down(field: &str, extrinsics: &Isometry3<f64>) -> Result<(), ScenarioError> {
    let boresight = extrinsics.rotation * Vector3::z();
    if boresight.z < -1e-6 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!(
                "the sensor looks away from the ground: its boresight in the body frame is ({:.3}, {:.3}, {:.3}), body z is up",
                boresight.x, boresight.y, boresight.z
            ),
        ))
    }
}

impl DemoConfig {
    /// Reads a scenario file's text and validates it.
    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        let config: DemoConfig =
            toml::from_str(text).map_err(|e| ScenarioError::Parse(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// The scenario as TOML (what [`DemoConfig::from_toml`] reads back).
    pub fn to_toml(&self) -> Result<String, ScenarioError> {
        toml::to_string_pretty(self).map_err(|e| ScenarioError::Parse(e.to_string()))
    }

    /// Checks every value, naming the field of the first one that cannot be flown.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        self.terrain
            .validate()
            .map_err(|e| invalid("terrain", e.to_string()))?;
        if !(self.sun.elevation_rad.is_finite() && self.sun.azimuth_rad.is_finite()) {
            return Err(invalid(
                "sun",
                "azimuth_rad and elevation_rad must be finite",
            ));
        }
        let d = &self.descent;
        let mut last_t = f64::NEG_INFINITY;
        for (i, w) in d.waypoints.iter().enumerate() {
            let f = |name: &str| format!("descent.waypoints[{i}].{name}");
            if !(w.t_s.is_finite() && w.t_s > last_t) {
                return Err(invalid(
                    f("t_s"),
                    format!("times must increase, got {} after {last_t}", w.t_s),
                ));
            }
            last_t = w.t_s;
            if !(w.position_map_m.iter().all(|v| v.is_finite())
                && w.velocity_map_m_s.iter().all(|v| v.is_finite()))
            {
                return Err(invalid(
                    f("position_map_m"),
                    "position and velocity must be finite",
                ));
            }
        }
        if d.waypoints.len() == 1 {
            return Err(invalid("descent.waypoints", "give none or at least two"));
        }
        let s = &self.sensors;
        if let Some(c) = &s.imu {
            non_negative("sensors.imu.gyro_sigma_rad_s", c.gyro_sigma_rad_s)?;
            non_negative("sensors.imu.accel_sigma_m_s2", c.accel_sigma_m_s2)?;
            non_negative(
                "sensors.imu.gyro_turn_on_bias_rad_s",
                c.gyro_turn_on_bias_rad_s,
            )?;
            non_negative(
                "sensors.imu.gyro_bias_instability_rad_s",
                c.gyro_bias_instability_rad_s,
            )?;
            positive("sensors.imu.gyro_bias_tau_s", c.gyro_bias_tau_s)?;
            non_negative(
                "sensors.imu.accel_turn_on_bias_m_s2",
                c.accel_turn_on_bias_m_s2,
            )?;
            non_negative(
                "sensors.imu.accel_bias_instability_m_s2",
                c.accel_bias_instability_m_s2,
            )?;
            positive("sensors.imu.accel_bias_tau_s", c.accel_bias_tau_s)?;
        }
        if let Some(c) = &s.doppler {
            positive("sensors.doppler.carrier_hz", c.carrier_hz)?;
            fov("sensors.doppler.off_nadir_rad", 2.0 * c.off_nadir_rad)?;
            if c.beam_azimuths_rad.is_empty() || c.beam_azimuths_rad.len() > 8 {
                return Err(invalid("sensors.doppler.beam_azimuths_rad", "1 to 8 beams"));
            }
            non_negative("sensors.doppler.shift_sigma_hz", c.shift_sigma_hz)?;
            positive("sensors.doppler.max_range_m", c.max_range_m)?;
            if !(0.0..=1.0).contains(&c.quality) {
                return Err(invalid("sensors.doppler.quality", "must be in [0, 1]"));
            }
        }
        if let Some(c) = &s.altimeter {
            unit(
                "sensors.altimeter.beam_direction_body",
                &c.beam_direction_body,
            )?;
            non_negative("sensors.altimeter.range_sigma_m", c.range_sigma_m)?;
            positive("sensors.altimeter.max_range_m", c.max_range_m)?;
        }
        if let Some(c) = &s.star_tracker {
            non_negative("sensors.star_tracker.sigma_rad", c.sigma_rad)?;
            unit("sensors.star_tracker.boresight_body", &c.boresight_body)?;
            if let Some(e) = &c.earth_direction_map {
                unit("sensors.star_tracker.earth_direction_map", e)?;
            }
        }
        if let Some(c) = &s.sun_sensor {
            non_negative("sensors.sun_sensor.sigma_rad", c.sigma_rad)?;
        }
        if let Some(c) = &s.nav_fix {
            for v in c.sigma_m.iter() {
                positive("sensors.nav_fix.sigma_m", *v)?;
            }
        }
        if let Some(c) = &s.lidar {
            if c.rows == 0 || c.cols == 0 || c.rows > 4096 || c.cols > 4096 {
                return Err(invalid(
                    "sensors.lidar.rows",
                    "rows and cols must be in 1..=4096",
                ));
            }
            fov("sensors.lidar.horizontal_fov_rad", c.horizontal_fov_rad)?;
            fov("sensors.lidar.vertical_fov_rad", c.vertical_fov_rad)?;
            looks_down("sensors.lidar.extrinsics", &c.extrinsics)?;
            non_negative("sensors.lidar.range_sigma_m", c.range_sigma_m)?;
            positive("sensors.lidar.max_range_m", c.max_range_m)?;
            if !(0.0..=1.0).contains(&c.dropout_probability) {
                return Err(invalid(
                    "sensors.lidar.dropout_probability",
                    "must be in [0, 1]",
                ));
            }
        }
        for (i, c) in s.lidar_stripes.iter().enumerate() {
            let f = |name: &str| format!("sensors.lidar_stripes[{i}].{name}");
            if c.beams == 0 || c.beams > 10_000 {
                return Err(invalid(f("beams"), "must be in 1..=10000"));
            }
            fov(&f("fov_rad"), c.fov_rad)?;
            looks_down(&f("extrinsics"), &c.extrinsics)?;
            non_negative(&f("range_sigma_m"), c.range_sigma_m)?;
            positive(&f("max_range_m"), c.max_range_m)?;
        }
        if let Some(c) = &s.camera {
            if c.width == 0 || c.height == 0 || c.width > 8192 || c.height > 8192 {
                return Err(invalid(
                    "sensors.camera.width",
                    "width and height must be in 1..=8192",
                ));
            }
            fov("sensors.camera.horizontal_fov_rad", c.horizontal_fov_rad)?;
            looks_down("sensors.camera.extrinsics", &c.extrinsics)?;
            non_negative("sensors.camera.gain_dn", c.gain_dn)?;
            positive("sensors.camera.electrons_per_dn", c.electrons_per_dn)?;
            non_negative("sensors.camera.read_noise_dn", c.read_noise_dn)?;
            positive("sensors.camera.max_range_m", c.max_range_m)?;
            if c.bit_depth != 8 && c.bit_depth != 12 {
                return Err(invalid(
                    "sensors.camera.bit_depth",
                    format!("must be 8 or 12, got {}", c.bit_depth),
                ));
            }
        }
        let mut ids = std::collections::BTreeSet::new();
        for m in s.models() {
            if !ids.insert(m.id().as_str().to_owned()) {
                return Err(invalid(
                    "sensors",
                    format!("sensor id {:?} is used twice", m.id().as_str()),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> String {
        let path = format!("{}/../../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
    }

    #[test]
    fn shipped_scenarios_are_the_presets() {
        assert_eq!(
            DemoConfig::from_toml(&shipped("demo")).unwrap(),
            DemoConfig::default()
        );
        assert_eq!(
            DemoConfig::from_toml(&shipped("descent_2km")).unwrap(),
            DemoConfig::descent_2km(1)
        );
    }

    #[test]
    fn written_scenarios_read_back() {
        let c = DemoConfig::descent_2km(9);
        assert_eq!(DemoConfig::from_toml(&c.to_toml().unwrap()).unwrap(), c);
    }

    #[test]
    fn bad_values_name_the_field() {
        let text = shipped("demo");
        let cases = [
            (
                "bit_depth = 8",
                "bit_depth = 10",
                "sensors.camera.bit_depth",
            ),
            (
                "reflectance = \"lunar_lambert\"",
                "reflectance = \"mirror\"",
                "mirror",
            ),
            (
                "half_extent_m = 400.0",
                "half_extent_m = -5.0",
                "half_extent_m",
            ),
            (
                "range_sigma_m = 0.05",
                "range_sigma_m = -0.05",
                "range_sigma_m",
            ),
            ("gain_dn = 2500.0", "gane_dn = 2500.0", "gane_dn"),
        ];
        for (from, to, needle) in cases {
            assert!(text.contains(from), "the demo scenario has no {from:?}");
            let e = DemoConfig::from_toml(&text.replacen(from, to, 1))
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle), "{to}: {e}");
        }
        // A camera turned to look up.
        let mut c = DemoConfig::default();
        if let Some(cam) = &mut c.sensors.camera {
            cam.extrinsics = Isometry3::identity();
        }
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("sensors.camera.extrinsics") && e.contains("looks away from the ground"),
            "{e}"
        );
    }
}
