//! The lander state and its estimators.
//!
//! - [`lander`]: [`LanderState`], the estimate the guidance computer flies on, field by field
//!   available or not, with the reason.
//! - [`latest`]: the baseline stage: the newest measurement of each sensor, passed through
//!   unfiltered, and per-sensor health.

pub mod altimeter;
pub mod attitude;
pub mod doppler;
pub mod estimator;
pub mod gravity;
pub mod lander;
pub mod latest;
pub mod nav;
pub mod slope;
pub mod ttc;

pub use estimator::{EstimatorConfig, EstimatorConfigError, StateEstimator};
pub use lander::{
    AttitudeEstimate, Estimate, HealthStatus, LanderState, ScalarEstimate, SensorHealth,
    SlopeEstimate, Unavailable, VectorEstimate,
};
pub use latest::{LatestMeasurements, SensorSpec};
