//! The lander's structural limits, as the hazard layers and the site check use them.
//!
//! Loaded from TOML by the tools and the service (`[lander]`); every field has a documented
//! default, so an empty table is the default lander. [`LanderModel::validate`] names the field
//! that is wrong.
//!
//! Geometry: `leg_count` pads sit on a circle of `footprint_radius_m` around the lander's
//! centre, the first at the lander's yaw and the others evenly spaced counterclockwise. A pad
//! is a disc of `pad_radius_m` and rests on the highest ground under it. The body's underside
//! is a disc of `body_radius_m` at `clearance_m` above the plane of the pads.
//!
//! Yaw: the heading of the body +x axis (the first leg), degrees counterclockwise from map
//! east, as the state's attitude yaw.

/// The lander model. See the module docs for the geometry.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LanderModel {
    /// Number of legs, 3 to 8. Default 4.
    pub leg_count: usize,
    /// Radius of the circle of leg pads, m. Default 2.0 (a 4 m leg span, Nova-C class).
    pub footprint_radius_m: f64,
    /// Radius of one leg pad, m. Default 0.2.
    pub pad_radius_m: f64,
    /// Largest resting tilt on the legs, degrees. Default 10 (Apollo LM: 12; ALHAT asks to
    /// detect 5 degree slopes, which this leaves room for).
    pub max_tilt_deg: f64,
    /// Largest rock or step under a leg pad (the leg stroke), m. Default 0.2, so that 0.3 m
    /// rocks (the ALHAT and Nova-C hazard size) are hazards.
    pub max_step_m: f64,
    /// Height of the body's underside above the plane of the pads, m. Default 0.3.
    pub clearance_m: f64,
    /// Radius of the body's underside that must clear the ground, m. Default 1.2.
    pub body_radius_m: f64,
    /// Margin kept between the footprint and the nearest hazard cell, m. Default 0.5.
    pub keep_out_m: f64,
    /// The yaws the lander may touch down at, degrees counterclockwise from east. Default
    /// 0, 15, ..., 345: the legs repeat every 90 degrees (the hazard layer evaluates each
    /// distinct leg pattern once), the solar panel does not.
    pub yaw_deg: Vec<f64>,
    /// The solar panel's normal in the body frame: its azimuth from body +x, counterclockwise,
    /// degrees (default 0: the panel faces forward) ...
    pub panel_azimuth_deg: f64,
    /// ... and its elevation above the body's horizontal plane, degrees (default 20: a
    /// near-vertical panel for a low sun, as at the lunar poles).
    pub panel_elevation_deg: f64,
}

impl Default for LanderModel {
    fn default() -> Self {
        LanderModel {
            leg_count: 4,
            footprint_radius_m: 2.0,
            pad_radius_m: 0.2,
            max_tilt_deg: 10.0,
            max_step_m: 0.2,
            clearance_m: 0.3,
            body_radius_m: 1.2,
            keep_out_m: 0.5,
            yaw_deg: (0..24).map(|k| f64::from(k) * 15.0).collect(),
            panel_azimuth_deg: 0.0,
            panel_elevation_deg: 20.0,
        }
    }
}

/// A lander model field that is out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("lander `{field}`: {reason}")]
pub struct LanderModelError {
    pub field: &'static str,
    pub reason: String,
}

/// A robot model field that is out of range, as a typed error.
pub(crate) fn field_error(field: &'static str, reason: impl Into<String>) -> LanderModelError {
    LanderModelError {
        field,
        reason: reason.into(),
    }
}

fn positive(field: &'static str, value: f64) -> Result<(), LanderModelError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(field_error(
            field,
            format!("must be finite and > 0 m, got {value}"),
        ))
    }
}

impl LanderModel {
    /// Checks every field; the error names the first one that is wrong.
    pub fn validate(&self) -> Result<(), LanderModelError> {
        if !(3..=8).contains(&self.leg_count) {
            return Err(field_error(
                "leg_count",
                format!("must be 3 to 8, got {}", self.leg_count),
            ));
        }
        positive("footprint_radius_m", self.footprint_radius_m)?;
        positive("pad_radius_m", self.pad_radius_m)?;
        positive("max_step_m", self.max_step_m)?;
        positive("clearance_m", self.clearance_m)?;
        positive("body_radius_m", self.body_radius_m)?;
        if self.pad_radius_m >= self.footprint_radius_m {
            return Err(field_error(
                "pad_radius_m",
                format!(
                    "must be smaller than footprint_radius_m ({}), got {}",
                    self.footprint_radius_m, self.pad_radius_m
                ),
            ));
        }
        if self.body_radius_m > self.footprint_radius_m {
            return Err(field_error(
                "body_radius_m",
                format!(
                    "must be at most footprint_radius_m ({}), got {}",
                    self.footprint_radius_m, self.body_radius_m
                ),
            ));
        }
        if !(self.max_tilt_deg.is_finite() && self.max_tilt_deg > 0.0 && self.max_tilt_deg < 45.0) {
            return Err(field_error(
                "max_tilt_deg",
                format!("must be in (0, 45) degrees, got {}", self.max_tilt_deg),
            ));
        }
        if !(self.keep_out_m.is_finite() && self.keep_out_m >= 0.0) {
            return Err(field_error(
                "keep_out_m",
                format!("must be finite and >= 0 m, got {}", self.keep_out_m),
            ));
        }
        if self.yaw_deg.is_empty() || self.yaw_deg.len() > 360 {
            return Err(field_error(
                "yaw_deg",
                format!(
                    "must list 1 to 360 allowed yaws, got {}",
                    self.yaw_deg.len()
                ),
            ));
        }
        if let Some(bad) = self.yaw_deg.iter().find(|y| !y.is_finite()) {
            return Err(field_error(
                "yaw_deg",
                format!("every yaw must be finite, got {bad}"),
            ));
        }
        for (field, value) in [
            ("panel_azimuth_deg", self.panel_azimuth_deg),
            ("panel_elevation_deg", self.panel_elevation_deg),
        ] {
            if !(value.is_finite() && value.abs() <= 360.0) {
                return Err(field_error(
                    field,
                    format!("must be finite, within +-360 degrees, got {value}"),
                ));
            }
        }
        Ok(())
    }

    /// The map-frame offsets (east, north) of the leg pads from the centre at `yaw_rad`.
    pub fn leg_offsets_m(&self, yaw_rad: f64) -> impl Iterator<Item = (f64, f64)> + '_ {
        let step = std::f64::consts::TAU / self.leg_count as f64;
        (0..self.leg_count).map(move |k| {
            let angle = yaw_rad + step * k as f64;
            (
                self.footprint_radius_m * angle.cos(),
                self.footprint_radius_m * angle.sin(),
            )
        })
    }

    /// The tangent of the largest resting tilt.
    pub fn max_tilt_tan(&self) -> f64 {
        self.max_tilt_deg.to_radians().tan()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_is_valid_and_an_empty_table_is_the_default() {
        LanderModel::default().validate().unwrap();
        let parsed: LanderModel = toml::from_str("").unwrap();
        assert_eq!(parsed, LanderModel::default());
    }

    #[test]
    fn a_bad_field_is_named() {
        let mut m = LanderModel {
            leg_count: 2,
            ..LanderModel::default()
        };
        assert_eq!(m.validate().unwrap_err().field, "leg_count");
        m.leg_count = 4;
        m.footprint_radius_m = f64::NAN;
        assert_eq!(m.validate().unwrap_err().field, "footprint_radius_m");
        m.footprint_radius_m = 2.0;
        m.body_radius_m = 3.0;
        assert_eq!(m.validate().unwrap_err().field, "body_radius_m");
        m.body_radius_m = 1.0;
        m.yaw_deg.clear();
        assert_eq!(m.validate().unwrap_err().field, "yaw_deg");
        let err = toml::from_str::<LanderModel>("leg_cuont = 4").unwrap_err();
        assert!(err.to_string().contains("leg_cuont"), "{err}");
    }

    #[test]
    fn legs_are_on_the_footprint_circle() {
        let m = LanderModel::default();
        let legs: Vec<_> = m.leg_offsets_m(0.0).collect();
        assert_eq!(legs.len(), 4);
        assert!((legs[0].0 - 2.0).abs() < 1e-12 && legs[0].1.abs() < 1e-12);
        assert!(legs[1].0.abs() < 1e-12 && (legs[1].1 - 2.0).abs() < 1e-12);
    }
}
