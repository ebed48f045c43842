//! The lander state, field by field available or not.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::sensor::{SensorId, SensorKind};

/// Why a value cannot be given. Never replaced by a made-up number.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unavailable {
    pub reason: String,
}

impl Unavailable {
    pub fn new(reason: impl Into<String>) -> Self {
        Unavailable {
            reason: reason.into(),
        }
    }
}

/// A value, or why there is none.
pub type Estimate<T> = Result<T, Unavailable>;

#[derive(Debug, Clone, PartialEq)]
pub struct VectorEstimate {
    pub value: Vector3<f64>,
    /// None when the source gives no uncertainty.
    pub covariance: Option<Matrix3<f64>>,
    pub source: &'static str,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ScalarEstimate {
    pub value: f64,
    /// None when the source gives no uncertainty.
    pub sigma: Option<f64>,
    pub source: &'static str,
}

#[derive(Debug, Clone, PartialEq)]
pub struct AttitudeEstimate {
    /// body -> map.
    pub attitude: UnitQuaternion<f64>,
    /// Small-angle error covariance, rad^2.
    pub covariance: Option<Matrix3<f64>>,
    pub source: &'static str,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SlopeEstimate {
    pub slope_rad: f64,
    pub sigma_rad: Option<f64>,
    /// Downhill azimuth, radians from east toward north.
    pub aspect_rad: f64,
    pub source: &'static str,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HealthStatus {
    Ok,
    Degraded,
    Stale,
    Failed,
    /// Configured, nothing accepted yet.
    NoData,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SensorHealth {
    pub sensor_id: SensorId,
    pub kind: SensorKind,
    pub status: HealthStatus,
    /// Empty when OK.
    pub reason: String,
    pub last_t_ns: Option<u64>,
}

/// The lander's state at mission time `t_ns`.
#[derive(Debug, Clone, PartialEq)]
pub struct LanderState {
    pub t_ns: u64,
    pub position_map_m: Estimate<VectorEstimate>,
    pub velocity_map_m_s: Estimate<VectorEstimate>,
    pub velocity_body_m_s: Estimate<VectorEstimate>,
    pub attitude: Estimate<AttitudeEstimate>,
    pub angular_rate_body_rad_s: Estimate<VectorEstimate>,
    pub altitude_agl_m: Estimate<ScalarEstimate>,
    pub gravity_direction_map: Estimate<VectorEstimate>,
    pub gravity_direction_body: Estimate<VectorEstimate>,
    pub time_to_contact_s: Estimate<ScalarEstimate>,
    pub ground_slope: Estimate<SlopeEstimate>,
    /// The camera's velocity over the newest frame pair by optical flow, map frame.
    pub flow_velocity_map_m_s: Estimate<VectorEstimate>,
    /// Time to contact by optical flow alone (scale change of the ground), at the newest
    /// camera frame.
    pub flow_time_to_contact_s: Estimate<ScalarEstimate>,
    pub sensors: Vec<SensorHealth>,
}

impl LanderState {
    /// The state before any frame: everything unavailable for `reason`.
    pub fn empty(reason: &str, sensors: Vec<SensorHealth>) -> Self {
        let u = Unavailable::new(reason);
        LanderState {
            t_ns: 0,
            position_map_m: Err(u.clone()),
            velocity_map_m_s: Err(u.clone()),
            velocity_body_m_s: Err(u.clone()),
            attitude: Err(u.clone()),
            angular_rate_body_rad_s: Err(u.clone()),
            altitude_agl_m: Err(u.clone()),
            gravity_direction_map: Err(u.clone()),
            gravity_direction_body: Err(u.clone()),
            time_to_contact_s: Err(u.clone()),
            flow_velocity_map_m_s: Err(u.clone()),
            flow_time_to_contact_s: Err(u.clone()),
            ground_slope: Err(u),
            sensors,
        }
    }
}
