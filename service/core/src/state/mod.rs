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
pub mod flow;
pub mod gravity;
pub mod lander;
pub mod latest;
pub mod nav;
pub mod slope;
pub mod ttc;

/// The first `(field, value)` that is not finite and positive (configuration checks).
pub(crate) fn first_not_positive(fields: &[(&'static str, f64)]) -> Option<(&'static str, f64)> {
    fields
        .iter()
        .copied()
        .find(|(_, value)| !(value.is_finite() && *value > 0.0))
}

/// Gaussian noise for the seeded tests (Box-Muller on one `ChaCha8Rng`).
#[cfg(test)]
pub(crate) fn test_gaussian(rng: &mut rand_chacha::ChaCha8Rng, sigma: f64) -> f64 {
    use rand::Rng;
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

pub use estimator::{EstimatorConfig, EstimatorConfigError, FlowRequest, StateEstimator};
pub use lander::{
    AttitudeEstimate, Estimate, HealthStatus, LanderState, ScalarEstimate, SensorHealth,
    SlopeEstimate, Unavailable, VectorEstimate,
};
pub use latest::{LatestMeasurements, SensorSpec};
