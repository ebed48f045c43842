//! The typed error of a rejected frame.

use pinpoint_core::sensor::SensorKind;

/// What was wrong with a frame, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("{field} is missing")]
    MissingField { field: String },
    #[error("{field} is {value}, not a finite number")]
    NotFinite { field: String, value: f64 },
    #[error("{field} must be a unit vector, its norm is {norm}")]
    NotUnit { field: String, norm: f64 },
    #[error("{field} has {actual} values, {expected} expected ({why})")]
    LengthMismatch {
        field: String,
        expected: usize,
        actual: usize,
        why: String,
    },
    #[error("{field} = {value} is out of range: {allowed}")]
    OutOfRange {
        field: String,
        value: f64,
        allowed: String,
    },
    #[error("header.sensor_id is invalid: {detail}")]
    BadSensorId { detail: String },
    #[error("sensor {sensor_id:?} is not configured (known sensors: {known})")]
    UnknownSensor { sensor_id: String, known: String },
    #[error("sensor {sensor_id:?} is configured as {configured}, but sent a {sent} frame")]
    WrongKind {
        sensor_id: String,
        configured: SensorKind,
        sent: SensorKind,
    },
    #[error(
        "header.t_ns {t_ns} of sensor {sensor_id:?} is {behind_ns} ns before its previous frame ({last_t_ns}); the tolerance is {tolerance_ns} ns"
    )]
    TimeBackwards {
        sensor_id: String,
        t_ns: u64,
        last_t_ns: u64,
        behind_ns: u64,
        tolerance_ns: u64,
    },
    #[error("frame is {bytes} bytes, over the configured limit of {limit} bytes")]
    TooLarge { bytes: usize, limit: usize },
    #[error("frame carries no sensor data (the SensorFrame oneof is empty)")]
    Empty,
}

impl FrameError {
    /// A short machine-readable reason, used as the label of rejection counters.
    pub fn reason_code(&self) -> &'static str {
        match self {
            FrameError::MissingField { .. } => "missing_field",
            FrameError::NotFinite { .. } => "not_finite",
            FrameError::NotUnit { .. } => "not_unit",
            FrameError::LengthMismatch { .. } => "length_mismatch",
            FrameError::OutOfRange { .. } => "out_of_range",
            FrameError::BadSensorId { .. } => "bad_sensor_id",
            FrameError::UnknownSensor { .. } => "unknown_sensor",
            FrameError::WrongKind { .. } => "wrong_kind",
            FrameError::TimeBackwards { .. } => "time_backwards",
            FrameError::TooLarge { .. } => "too_large",
            FrameError::Empty => "empty",
        }
    }
}

impl From<FrameError> for tonic::Status {
    fn from(e: FrameError) -> Self {
        tonic::Status::invalid_argument(format!("frame rejected ({}): {e}", e.reason_code()))
    }
}

/// A rejected frame: the error, and the sensor it claimed to come from (when it said).
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    /// The sensor id from the header, if the header had a usable one.
    pub sensor_id: Option<String>,
    pub error: FrameError,
}

impl From<Rejection> for tonic::Status {
    fn from(r: Rejection) -> Self {
        r.error.into()
    }
}
