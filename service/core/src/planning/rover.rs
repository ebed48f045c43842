//! The rover's motion limits: the model the traversability check and the planner read.

/// A small wheeled lunar rover: its footprint (the rectangle of its four wheel contacts) and
/// what terrain it can drive over. Loaded from TOML by the tools (`pinpoint plan --rover`,
/// `pinpoint site --rover`); a missing key takes its default, an unknown key is an error.
///
/// The defaults describe a rover of the size class of Yutu (about 1.5 m x 1 m) with margins
/// for loose regolith, where wheel slip, not tip-over, sets the limits:
///
/// - `length_m = 1.5`, `width_m = 1.0`: the wheelbase and track, i.e. the distances between
///   the wheel contacts along and across the direction of travel.
/// - `max_pitch_deg = 20`: wheeled rovers in regolith slip increasingly above 15 to 20
///   degrees of climb; 20 keeps a margin below the 25 to 30 degrees at which they stall.
/// - `max_roll_deg = 15`: side slopes make a rover slide sideways and load the downhill
///   wheels well before static tip-over (about 45 degrees for a centre of mass half a track
///   above the ground), so the cross-slope limit is lower than the climb limit.
/// - `max_step_m = 0.2`: a wheel of about 0.3 m diameter climbs a step of about two thirds of
///   it; 0.2 m is also the rock and ledge height such rovers are specified to cross.
/// - `min_turning_radius_m = 1.0`: about the rover's length, as for a rover with steered
///   wheels (Ackermann or double-Ackermann steering) that does not turn in place.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoverModel {
    /// Wheelbase: distance between the front and rear wheel contacts, m.
    pub length_m: f64,
    /// Track: distance between the left and right wheel contacts, m.
    pub width_m: f64,
    /// Largest climb or descent along the direction of travel, degrees.
    pub max_pitch_deg: f64,
    /// Largest side slope across the direction of travel, degrees.
    pub max_roll_deg: f64,
    /// Largest step or ledge a wheel climbs or drops, and the largest twist of the four
    /// contacts (one wheel off the plane of the other three), m.
    pub max_step_m: f64,
    /// Smallest radius the rover turns on, m (0: no limit beyond the planner's one heading
    /// step per move).
    pub min_turning_radius_m: f64,
}

impl Default for RoverModel {
    fn default() -> Self {
        RoverModel {
            length_m: 1.5,
            width_m: 1.0,
            max_pitch_deg: 20.0,
            max_roll_deg: 15.0,
            max_step_m: 0.2,
            min_turning_radius_m: 1.0,
        }
    }
}

/// Why a rover model is unusable: the field and what was wrong with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RoverError {
    #[error("rover model: {field} must be {requirement}, got {value}")]
    Invalid {
        field: &'static str,
        requirement: &'static str,
        value: f64,
    },
}

impl RoverModel {
    /// Largest length or width accepted, m: a rover, not a vehicle that spans a map.
    pub const MAX_SIZE_M: f64 = 100.0;

    /// Checks every field: lengths finite and in (0, [`Self::MAX_SIZE_M`]], angles in (0, 90)
    /// degrees, step finite and > 0, turning radius finite and >= 0 (0: no limit beyond the
    /// lattice's one heading step per move).
    pub fn validate(&self) -> Result<(), RoverError> {
        let invalid = |field, requirement, value| {
            Err(RoverError::Invalid {
                field,
                requirement,
                value,
            })
        };
        for (field, value) in [("length_m", self.length_m), ("width_m", self.width_m)] {
            if !(value.is_finite() && value > 0.0 && value <= Self::MAX_SIZE_M) {
                return invalid(field, "finite and in (0, 100] m", value);
            }
        }
        for (field, value) in [
            ("max_pitch_deg", self.max_pitch_deg),
            ("max_roll_deg", self.max_roll_deg),
        ] {
            if !(value.is_finite() && value > 0.0 && value < 90.0) {
                return invalid(field, "finite and in (0, 90) degrees", value);
            }
        }
        if !(self.max_step_m.is_finite() && self.max_step_m > 0.0) {
            return invalid("max_step_m", "finite and > 0 m", self.max_step_m);
        }
        if !(self.min_turning_radius_m.is_finite() && self.min_turning_radius_m >= 0.0) {
            return invalid(
                "min_turning_radius_m",
                "finite and >= 0 m",
                self.min_turning_radius_m,
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_valid() {
        assert_eq!(RoverModel::default().validate(), Ok(()));
    }

    #[test]
    fn validate_names_the_field() {
        type Case = (fn(&mut RoverModel), &'static str);
        let cases: [Case; 7] = [
            (|r| r.length_m = 0.0, "length_m"),
            (|r| r.width_m = f64::NAN, "width_m"),
            (|r| r.max_pitch_deg = 90.0, "max_pitch_deg"),
            (|r| r.max_roll_deg = -1.0, "max_roll_deg"),
            (|r| r.max_step_m = 0.0, "max_step_m"),
            (
                |r| r.min_turning_radius_m = f64::INFINITY,
                "min_turning_radius_m",
            ),
            (|r| r.length_m = 1e6, "length_m"),
        ];
        for (spoil, name) in cases {
            let mut rover = RoverModel::default();
            spoil(&mut rover);
            match rover.validate() {
                Err(RoverError::Invalid { field, .. }) => assert_eq!(field, name),
                Ok(()) => panic!("{rover:?} accepted"),
            }
        }
    }

    #[test]
    fn toml_takes_defaults_and_rejects_unknown_keys() {
        let rover: RoverModel =
            toml::from_str("length_m = 2.0\nmax_step_m = 0.3\n").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(rover.length_m, 2.0);
        assert_eq!(rover.max_step_m, 0.3);
        assert_eq!(rover.width_m, RoverModel::default().width_m);
        let err = toml::from_str::<RoverModel>("lenght_m = 2.0\n")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("lenght_m"), "{err}");
        let back: RoverModel =
            toml::from_str(&toml::to_string(&RoverModel::default()).unwrap_or_default())
                .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back, RoverModel::default());
    }
}
