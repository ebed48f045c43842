//! Sensor kinds and sensor ids.

use std::fmt;

/// The kinds of sensor Pinpoint takes frames from.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum SensorKind {
    Imu,
    Doppler,
    Altimeter,
    StarTracker,
    SunSensor,
    Lidar,
    Camera,
    NavFix,
}

impl SensorKind {
    /// Every kind, in wire order.
    pub const ALL: [SensorKind; 8] = [
        SensorKind::Imu,
        SensorKind::Doppler,
        SensorKind::Altimeter,
        SensorKind::StarTracker,
        SensorKind::SunSensor,
        SensorKind::Lidar,
        SensorKind::Camera,
        SensorKind::NavFix,
    ];

    /// The snake_case name used in configs, topics, metrics and the API.
    pub fn as_str(self) -> &'static str {
        match self {
            SensorKind::Imu => "imu",
            SensorKind::Doppler => "doppler",
            SensorKind::Altimeter => "altimeter",
            SensorKind::StarTracker => "star_tracker",
            SensorKind::SunSensor => "sun_sensor",
            SensorKind::Lidar => "lidar",
            SensorKind::Camera => "camera",
            SensorKind::NavFix => "nav_fix",
        }
    }
}

impl fmt::Display for SensorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Longest sensor id, in bytes (it must fit the fixed shared-memory header).
pub const MAX_SENSOR_ID_LEN: usize = 31;

/// A sensor id: 1 to [`MAX_SENSOR_ID_LEN`] bytes of ASCII letters, digits, `_`, `-` or `.`.
/// Serialises as its string; deserialising checks it.
#[derive(
    Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(try_from = "String", into = "String")]
pub struct SensorId(String);

impl TryFrom<String> for SensorId {
    type Error = SensorIdError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        SensorId::new(&s)
    }
}

impl From<SensorId> for String {
    fn from(id: SensorId) -> Self {
        id.0
    }
}

/// Why a string is not a valid [`SensorId`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SensorIdError {
    #[error("sensor id is empty")]
    Empty,
    #[error("sensor id is {len} bytes long, the limit is {MAX_SENSOR_ID_LEN}")]
    TooLong { len: usize },
    #[error("sensor id {id:?} has a character other than ASCII letters, digits, '_', '-' or '.'")]
    BadCharacter { id: String },
}

impl SensorId {
    /// Checks and wraps an id.
    pub fn new(id: &str) -> Result<Self, SensorIdError> {
        if id.is_empty() {
            return Err(SensorIdError::Empty);
        }
        if id.len() > MAX_SENSOR_ID_LEN {
            return Err(SensorIdError::TooLong { len: id.len() });
        }
        if !id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
        {
            return Err(SensorIdError::BadCharacter { id: id.to_owned() });
        }
        Ok(SensorId(id.to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for SensorId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensor_ids_are_checked() {
        assert!(SensorId::new("imu0").is_ok());
        assert!(SensorId::new("lidar.flash-1_a").is_ok());
        assert_eq!(SensorId::new(""), Err(SensorIdError::Empty));
        assert!(matches!(
            SensorId::new(&"x".repeat(32)),
            Err(SensorIdError::TooLong { len: 32 })
        ));
        assert!(matches!(
            SensorId::new("a b"),
            Err(SensorIdError::BadCharacter { .. })
        ));
    }
}
