//! The iceoryx2 shared-memory contract.
//!
//! One publish-subscribe service per frame type, named `<prefix>/pinpoint/v1/<topic>` (just
//! `pinpoint/v1/<topic>` when the prefix is empty), so that parallel tests and several landers on
//! one host do not meet. Every service carries [`ShmHeader`] (or a header that begins with it) as
//! its iceoryx2 user header. Fixed-size frames are `#[repr(C)]` structs; LIDAR points, range
//! images and camera pixels are slices behind a fixed header, written in place by the publisher.
//!
//! pinpointd publishes the lander state the other way, on `<prefix>/pinpoint/v1/state`
//! ([`ShmLanderState`], [`open_state`]), after every snapshot; and the ranked landing sites on
//! `<prefix>/pinpoint/v1/sites` ([`ShmLandingSites`], [`open_sites`]) when they change.
//!
//! Publishers also ring the event service `<prefix>/pinpoint/v1/notify` after each send, so a
//! subscriber can sleep until there is data instead of polling.
//!
//! All values in these payloads are unchecked wire data: `crate::convert` validates them.

// The ZeroCopySend derive expands to `unsafe impl ZeroCopySend`: the trait's contract is that the
// type is self-contained (no pointers, no heap), has a stable `#[repr(C)]` layout and the same
// layout in every process. Every payload below is `#[repr(C)]` and built only from integers,
// floats and fixed arrays of them, which is what makes each of those impls sound.
#![allow(unsafe_code)]

use std::fmt::Debug;

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use pinpoint_core::frame::MAX_DOPPLER_BEAMS;
use pinpoint_core::sensor::MAX_SENSOR_ID_LEN;

/// Bytes reserved for the sensor id in [`ShmHeader`].
pub const SENSOR_ID_BYTES: usize = MAX_SENSOR_ID_LEN + 1;

/// Samples a subscriber can hold before the oldest is overwritten. Sized for a 200 Hz IMU with
/// the subscriber thread asleep for up to 250 ms.
pub const SUBSCRIBER_BUFFER: usize = 64;

/// Publishers one topic may have (acquisition processes, replay tools, tests).
pub const MAX_PUBLISHERS: usize = 16;

/// Subscribers one topic may have.
pub const MAX_SUBSCRIBERS: usize = 8;

/// The fixed header of every frame. 64 bytes: `t_ns` at 0, `seq` at 8, `publish_mono_ns` at
/// 16, `sensor_id_len` at 24, `sensor_id` at 28, 4 bytes of padding.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmHeader")]
pub struct ShmHeader {
    pub t_ns: u64,
    pub seq: u64,
    /// When the publisher sent the sample: CLOCK_MONOTONIC nanoseconds ([`monotonic_now_ns`],
    /// the same clock in every process on the host), stamped right before the send. 0: not
    /// stamped. pinpointd measures publish -> accepted with it (`pinpoint_shm_ingest_seconds`);
    /// it is transport metadata, not part of the frame.
    pub publish_mono_ns: u64,
    /// Bytes of `sensor_id` in use.
    pub sensor_id_len: u32,
    pub sensor_id: [u8; SENSOR_ID_BYTES],
}

/// Why a header could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "sensor id {id:?} is {len} bytes, longer than the {MAX_SENSOR_ID_LEN} bytes the shared-memory header holds"
)]
pub struct SensorIdTooLong {
    pub id: String,
    pub len: usize,
}

impl ShmHeader {
    pub fn new(t_ns: u64, seq: u64, sensor_id: &str) -> Result<Self, SensorIdTooLong> {
        let bytes = sensor_id.as_bytes();
        if bytes.len() > MAX_SENSOR_ID_LEN {
            return Err(SensorIdTooLong {
                id: sensor_id.to_owned(),
                len: bytes.len(),
            });
        }
        let mut id = [0u8; SENSOR_ID_BYTES];
        for (dst, src) in id.iter_mut().zip(bytes) {
            *dst = *src;
        }
        Ok(ShmHeader {
            t_ns,
            seq,
            publish_mono_ns: 0,
            sensor_id_len: bytes.len() as u32,
            sensor_id: id,
        })
    }

    /// The id bytes as sent (checked later by `convert`).
    pub fn sensor_id_bytes(&self) -> &[u8] {
        let len = (self.sensor_id_len as usize).min(SENSOR_ID_BYTES);
        self.sensor_id.get(..len).unwrap_or(&[])
    }
}

/// CLOCK_MONOTONIC now, nanoseconds: the clock of [`ShmHeader::publish_mono_ns`]. One clock for
/// every process on the host (unlike `std::time::Instant`, whose value cannot be shared), so a
/// subscriber can subtract a publisher's stamp from its own reading.
pub fn monotonic_now_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    let secs = u64::try_from(t.tv_sec).unwrap_or(0);
    let nanos = u64::try_from(t.tv_nsec).unwrap_or(0);
    secs.saturating_mul(1_000_000_000).saturating_add(nanos)
}

/// A user header that is, or begins with, [`ShmHeader`] (so a publisher can stamp
/// `publish_mono_ns` after writing the payload, whatever the topic).
pub trait FrameUserHeader {
    fn shm_header(&self) -> &ShmHeader;
    fn shm_header_mut(&mut self) -> &mut ShmHeader;
}

impl FrameUserHeader for ShmHeader {
    fn shm_header(&self) -> &ShmHeader {
        self
    }
    fn shm_header_mut(&mut self) -> &mut ShmHeader {
        self
    }
}

macro_rules! frame_user_header {
    ($($t:ty),*) => {$(
        impl FrameUserHeader for $t {
            fn shm_header(&self) -> &ShmHeader {
                &self.header
            }
            fn shm_header_mut(&mut self) -> &mut ShmHeader {
                &mut self.header
            }
        }
    )*};
}

frame_user_header!(ShmLidarPointsHeader, ShmRangeImageHeader, ShmCameraHeader);

/// A 3-vector in a `#[repr(C)]` payload.
pub type ShmVec3 = [f64; 3];

/// A quaternion, scalar first (w, x, y, z).
pub type ShmQuat = [f64; 4];

/// A rigid transform parent <- child.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmPose")]
pub struct ShmPose {
    pub rotation: ShmQuat,
    pub translation_m: ShmVec3,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmImu")]
pub struct ShmImu {
    pub angular_rate_rad_s: ShmVec3,
    pub specific_force_m_s2: ShmVec3,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmDopplerBeam")]
pub struct ShmDopplerBeam {
    pub direction_body: ShmVec3,
    pub carrier_hz: f64,
    pub doppler_shift_hz: f64,
    pub quality: f32,
    pub _reserved: u32,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmDoppler")]
pub struct ShmDoppler {
    /// Beams in use, 1..=8.
    pub beam_count: u32,
    pub _reserved: u32,
    pub beams: [ShmDopplerBeam; MAX_DOPPLER_BEAMS],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmAltimeter")]
pub struct ShmAltimeter {
    pub time_of_flight_s: f64,
    pub beam_direction_body: ShmVec3,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmStarTracker")]
pub struct ShmStarTracker {
    pub attitude: ShmQuat,
    pub sigma_rad: f64,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmSunSensor")]
pub struct ShmSunSensor {
    pub sun_direction_body: ShmVec3,
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmNavFix")]
pub struct ShmNavFix {
    pub position_map_m: ShmVec3,
    pub sigma_m: ShmVec3,
}

/// One LIDAR return in the sensor frame, metres.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmLidarPoint")]
pub struct ShmLidarPoint {
    pub xyz_m: [f32; 3],
}

/// User header of the `lidar_points` topic; the payload is `[ShmLidarPoint]`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmLidarPointsHeader")]
pub struct ShmLidarPointsHeader {
    pub header: ShmHeader,
    /// body <- sensor.
    pub extrinsics: ShmPose,
}

/// Ray model codes of [`ShmRangeImageHeader::ray_model`] (as `RayModelKind` in the proto).
pub const RAY_MODEL_PINHOLE: u32 = 1;

/// User header of the `lidar_range_image` topic; the payload is `[f32]` ranges, row-major,
/// 0 = no return.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmRangeImageHeader")]
pub struct ShmRangeImageHeader {
    pub header: ShmHeader,
    pub extrinsics: ShmPose,
    pub rows: u32,
    pub cols: u32,
    pub ray_model: u32,
    pub _reserved: u32,
    pub horizontal_fov_rad: f64,
    pub vertical_fov_rad: f64,
}

/// User header of the `camera` topic; the payload is the pixel bytes (16-bit: little-endian).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmCameraHeader")]
pub struct ShmCameraHeader {
    pub header: ShmHeader,
    pub width: u32,
    pub height: u32,
    pub bit_depth: u32,
    pub _reserved: u32,
    /// fx, fy, cx, cy in pixels.
    pub intrinsics: [f64; 4],
    /// body <- camera.
    pub extrinsics: ShmPose,
}

/// A short UTF-8 text in a `#[repr(C)]` payload (a source name, a reason). Longer texts are
/// cut at a character boundary.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmText")]
pub struct ShmText {
    /// Bytes of `bytes` in use.
    pub len: u32,
    pub bytes: [u8; SHM_TEXT_BYTES],
}

/// Bytes a [`ShmText`] holds.
pub const SHM_TEXT_BYTES: usize = 124;

impl Default for ShmText {
    fn default() -> Self {
        ShmText {
            len: 0,
            bytes: [0; SHM_TEXT_BYTES],
        }
    }
}

impl ShmText {
    /// `text`, cut to the last character boundary that fits.
    pub fn new(text: &str) -> Self {
        let mut end = text.len().min(SHM_TEXT_BYTES);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut out = ShmText::default();
        let kept = text.as_bytes().get(..end).unwrap_or(&[]);
        for (dst, src) in out.bytes.iter_mut().zip(kept) {
            *dst = *src;
        }
        out.len = end as u32;
        out
    }

    /// The bytes as sent (checked by the reader).
    pub fn as_bytes(&self) -> &[u8] {
        let len = (self.len as usize).min(SHM_TEXT_BYTES);
        self.bytes.get(..len).unwrap_or(&[])
    }
}

/// Bits of the `flags` of the estimates in [`ShmLanderState`].
pub mod state_flags {
    /// The value is present. Without it the estimate's `reason` says why not and the numbers are
    /// zero, not data.
    pub const AVAILABLE: u32 = 1;
    /// The covariance (or sigma) is present.
    pub const HAS_UNCERTAINTY: u32 = 2;
}

/// A 3-vector estimate of the state topic.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmVectorEstimate")]
pub struct ShmVectorEstimate {
    pub value: ShmVec3,
    /// 3x3, row-major, in the unit of `value` squared.
    pub covariance: [f64; 9],
    pub flags: u32,
    pub _reserved: u32,
    pub source: ShmText,
    /// Why the value is unavailable (empty when available).
    pub reason: ShmText,
}

/// A scalar estimate of the state topic.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmScalarEstimate")]
pub struct ShmScalarEstimate {
    pub value: f64,
    pub sigma: f64,
    pub flags: u32,
    pub _reserved: u32,
    pub source: ShmText,
    pub reason: ShmText,
}

/// The attitude estimate of the state topic.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmAttitudeEstimate")]
pub struct ShmAttitudeEstimate {
    /// body -> map.
    pub attitude: ShmQuat,
    /// Small-angle error covariance, rad^2, row-major.
    pub covariance: [f64; 9],
    pub flags: u32,
    pub _reserved: u32,
    pub source: ShmText,
    pub reason: ShmText,
}

/// The ground slope estimate of the state topic.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmSlopeEstimate")]
pub struct ShmSlopeEstimate {
    pub slope_rad: f64,
    pub sigma_rad: f64,
    /// Downhill azimuth, radians from east toward north.
    pub aspect_rad: f64,
    pub flags: u32,
    pub _reserved: u32,
    pub source: ShmText,
    pub reason: ShmText,
}

/// Sensor status codes of [`ShmSensorHealth::status`] (the values of `SensorStatus` in the
/// proto).
pub mod sensor_status {
    pub const OK: u32 = 1;
    pub const DEGRADED: u32 = 2;
    pub const STALE: u32 = 3;
    pub const FAILED: u32 = 4;
    pub const NO_DATA: u32 = 5;
}

/// The health of one sensor on the state topic.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmSensorHealth")]
pub struct ShmSensorHealth {
    /// Mission time of the newest accepted frame; meaningful when `has_last_t_ns` is 1.
    pub last_t_ns: u64,
    pub has_last_t_ns: u32,
    /// One of [`sensor_status`].
    pub status: u32,
    pub sensor_id_len: u32,
    pub sensor_id: [u8; SENSOR_ID_BYTES],
    pub kind: ShmText,
    pub reason: ShmText,
}

/// Sensors the state topic reports; a state with more reports the first ones and says so in
/// `sensors_truncated`.
pub const MAX_STATE_SENSORS: usize = 16;

/// The payload of the `state` topic that pinpointd publishes (with [`ShmHeader`]: `t_ns` the
/// state's mission time, `seq` the snapshot number, sensor id `pinpointd`). The same fields as
/// the protobuf `LanderState`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmLanderState")]
pub struct ShmLanderState {
    pub position_map_m: ShmVectorEstimate,
    pub velocity_map_m_s: ShmVectorEstimate,
    pub velocity_body_m_s: ShmVectorEstimate,
    pub attitude: ShmAttitudeEstimate,
    pub angular_rate_body_rad_s: ShmVectorEstimate,
    pub altitude_agl_m: ShmScalarEstimate,
    pub gravity_direction_map: ShmVectorEstimate,
    pub gravity_direction_body: ShmVectorEstimate,
    pub time_to_contact_s: ShmScalarEstimate,
    pub ground_slope: ShmSlopeEstimate,
    pub flow_velocity_map_m_s: ShmVectorEstimate,
    pub flow_time_to_contact_s: ShmScalarEstimate,
    /// Entries of `sensors` in use.
    pub sensor_count: u32,
    /// 1 when the state had more than [`MAX_STATE_SENSORS`] sensors.
    pub sensors_truncated: u32,
    pub sensors: [ShmSensorHealth; MAX_STATE_SENSORS],
}

/// The sensor id pinpointd puts in the header of what it publishes.
pub const STATE_PUBLISHER_ID: &str = "pinpointd";

/// The name of the lander state topic (an output: pinpointd publishes, guidance subscribes).
pub const STATE_TOPIC: &str = "state";

/// States a state subscriber holds; a late subscriber receives the newest one at once.
pub const STATE_SUBSCRIBER_BUFFER: usize = 8;

/// Bits of [`ShmLandingSite::flags`].
pub mod site_flags {
    /// The rover egress was checked for this site (`egress_length_m`, `egress_reach_m` and
    /// [`EGRESS_FEASIBLE`] mean something). Without it the egress check is off.
    pub const EGRESS_CHECKED: u32 = 1;
    /// The checked egress reaches the required distance.
    pub const EGRESS_FEASIBLE: u32 = 2;
    /// `solar_power` is present (a sun is configured).
    pub const HAS_SOLAR_POWER: u32 = 4;
}

/// One ranked landing site on the sites topic: the fields of the protobuf `LandingSite`, then
/// what the hazard assessment knows of it beyond those. 128 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmLandingSite")]
pub struct ShmLandingSite {
    /// Map frame: east, north, and the resting plane's height under the centre, m.
    pub position_map_m: ShmVec3,
    pub score: f64,
    /// Resting tilt on the legs at `yaw_rad`.
    pub slope_rad: f64,
    /// RMS roughness over the footprint, m.
    pub roughness_m: f64,
    /// Recommended yaw at touchdown, radians from east toward north.
    pub yaw_rad: f64,
    /// Length of the rover egress path, m (0 when the egress check is off).
    pub egress_length_m: f64,
    /// Straight-line distance from the site to the egress path's end, m.
    pub egress_reach_m: f64,
    /// Body clearance over the resting plane, m.
    pub clearance_m: f64,
    /// Distance to the nearest hazard cell, m.
    pub hazard_distance_m: f64,
    pub leg_strain: f64,
    /// Safety probability, 0 to 1.
    pub safety: f64,
    /// Mean panel power per unit of sunlight at the yaw (with [`site_flags::HAS_SOLAR_POWER`]).
    pub solar_power: f64,
    /// The centre cell on the assessed map.
    pub row: u32,
    pub col: u32,
    /// [`site_flags`].
    pub flags: u32,
    pub _reserved: u32,
}

/// Sites the sites topic carries; an assessment that ranked more carries the best ones and
/// says so in `sites_truncated`.
pub const MAX_SHM_SITES: usize = 8;

/// Waypoints of the best site's egress path the sites topic carries; a longer path carries
/// its first ones and says so in `waypoints_truncated` (the whole path: `GetEgressPath`).
pub const MAX_SHM_EGRESS_WAYPOINTS: usize = 128;

/// The best site's rover egress path, as the protobuf `EgressPath`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmEgressPath")]
pub struct ShmEgressPath {
    /// Length of the whole path, m.
    pub length_m: f64,
    /// Straight-line distance from the site to the path's end, m.
    pub reach_m: f64,
    /// Entries of `waypoints_map_m` in use.
    pub waypoint_count: u32,
    /// Waypoints of the whole path (more than `waypoint_count` when truncated).
    pub waypoint_total: u32,
    /// 1 when the path had more than [`MAX_SHM_EGRESS_WAYPOINTS`] waypoints.
    pub waypoints_truncated: u32,
    pub _reserved: u32,
    /// East, north, and the DEM's height at the waypoint (NaN off the map), m.
    pub waypoints_map_m: [ShmVec3; MAX_SHM_EGRESS_WAYPOINTS],
}

impl Default for ShmEgressPath {
    fn default() -> Self {
        ShmEgressPath {
            length_m: 0.0,
            reach_m: 0.0,
            waypoint_count: 0,
            waypoint_total: 0,
            waypoints_truncated: 0,
            _reserved: 0,
            waypoints_map_m: [[0.0; 3]; MAX_SHM_EGRESS_WAYPOINTS],
        }
    }
}

/// The payload of the `sites` topic that pinpointd publishes when the landing-site answer
/// changes (with [`ShmHeader`]: `t_ns` the snapshot's mission time, `seq` the snapshot number,
/// sensor id `pinpointd`). Either ranked sites as `GetLandingSite` answers them, with the best
/// one's egress path as `GetEgressPath(0)` answers it, or the reason there are none (the text
/// `GetLandingSite`'s UNAVAILABLE carries).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("pinpoint.v1.ShmLandingSites")]
pub struct ShmLandingSites {
    /// Mission time of the newest data of the assessed map (`LandingSites.t_ns`); 0 when
    /// unavailable.
    pub map_t_ns: u64,
    /// 1: `sites` holds at least one site; 0: `reason` says why there is none.
    pub available: u32,
    /// Entries of `sites` in use.
    pub site_count: u32,
    /// 1 when the assessment ranked more than [`MAX_SHM_SITES`] sites.
    pub sites_truncated: u32,
    /// 1 when `egress_path` is the best site's path; 0 when the egress check is off.
    pub has_egress_path: u32,
    /// Why there are no sites (empty when available).
    pub reason: ShmText,
    /// Best first.
    pub sites: [ShmLandingSite; MAX_SHM_SITES],
    pub egress_path: ShmEgressPath,
}

/// The name of the landing sites topic (an output: pinpointd publishes, guidance subscribes).
pub const SITES_TOPIC: &str = "sites";

/// Site answers a sites subscriber holds; a late subscriber receives the newest one at once.
pub const SITES_SUBSCRIBER_BUFFER: usize = 4;

/// The topics of the contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    Imu,
    Doppler,
    Altimeter,
    StarTracker,
    SunSensor,
    NavFix,
    LidarPoints,
    LidarRangeImage,
    Camera,
}

impl Topic {
    pub const ALL: [Topic; 9] = [
        Topic::Imu,
        Topic::Doppler,
        Topic::Altimeter,
        Topic::StarTracker,
        Topic::SunSensor,
        Topic::NavFix,
        Topic::LidarPoints,
        Topic::LidarRangeImage,
        Topic::Camera,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Topic::Imu => "imu",
            Topic::Doppler => "doppler",
            Topic::Altimeter => "altimeter",
            Topic::StarTracker => "star_tracker",
            Topic::SunSensor => "sun_sensor",
            Topic::NavFix => "nav_fix",
            Topic::LidarPoints => "lidar_points",
            Topic::LidarRangeImage => "lidar_range_image",
            Topic::Camera => "camera",
        }
    }
}

/// The name of the event service publishers ring after each send.
pub const NOTIFY_TOPIC: &str = "notify";

/// Full iceoryx2 service name of a topic under a prefix.
pub fn service_name(prefix: &str, topic: &str) -> String {
    let prefix = prefix.trim_matches('/');
    if prefix.is_empty() {
        format!("pinpoint/v1/{topic}")
    } else {
        format!("{prefix}/pinpoint/v1/{topic}")
    }
}

/// Why a shared-memory port could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum ShmError {
    #[error("invalid iceoryx2 service name {name:?}: {detail}")]
    ServiceName { name: String, detail: String },
    #[error("cannot open or create iceoryx2 service {name:?}: {detail}")]
    Service { name: String, detail: String },
    #[error("cannot create iceoryx2 node: {0}")]
    Node(String),
    #[error("cannot create a {port} port on {name:?}: {detail}")]
    Port {
        port: &'static str,
        name: String,
        detail: String,
    },
    #[error("cannot send on {name:?}: {detail}")]
    Send { name: String, detail: String },
    #[error("cannot receive on {name:?}: {detail}")]
    Receive { name: String, detail: String },
    #[error(transparent)]
    SensorId(#[from] SensorIdTooLong),
}

/// A node for Pinpoint ports. Signal handling is left to the application (tokio in pinpointd).
/// iceoryx2's own log is kept to errors unless `IOX2_LOG_LEVEL` says otherwise (its warnings
/// are multi-kilobyte dumps of internal state).
pub fn node() -> Result<Node<ipc::Service>, ShmError> {
    set_log_level_from_env_or(LogLevel::Error);
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| ShmError::Node(format!("{e:?}")))
}

fn parse_name(name: &str) -> Result<ServiceName, ShmError> {
    ServiceName::new(name).map_err(|e| ShmError::ServiceName {
        name: name.to_owned(),
        detail: format!("{e:?}"),
    })
}

/// Port factory of a fixed-size topic.
pub type FixedService<P> = publish_subscribe::PortFactory<ipc::Service, P, ShmHeader>;
/// Port factory of a slice topic.
pub type SliceService<T, H> = publish_subscribe::PortFactory<ipc::Service, [T], H>;

/// Opens (or creates) a fixed-size topic with the contract's quality of service. Publishers and
/// subscribers call the same function, so both sides ask for the same settings.
pub fn open_fixed<P: Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    prefix: &str,
    topic: Topic,
) -> Result<FixedService<P>, ShmError> {
    let name = service_name(prefix, topic.as_str());
    node.service_builder(&parse_name(&name)?)
        .publish_subscribe::<P>()
        .user_header::<ShmHeader>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .open_or_create()
        .map_err(|e| ShmError::Service {
            name,
            detail: format!("{e:?}"),
        })
}

/// Opens (or creates) a slice topic (LIDAR, camera) with header `H`.
pub fn open_slice<T: Debug + ZeroCopySend, H: Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    prefix: &str,
    topic: Topic,
) -> Result<SliceService<T, H>, ShmError> {
    let name = service_name(prefix, topic.as_str());
    node.service_builder(&parse_name(&name)?)
        .publish_subscribe::<[T]>()
        .user_header::<H>()
        .enable_safe_overflow(true)
        // Big frames: a short queue keeps shared memory small; the newest frame wins.
        .subscriber_max_buffer_size(4)
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .open_or_create()
        .map_err(|e| ShmError::Service {
            name,
            detail: format!("{e:?}"),
        })
}

/// Port factory of the state topic.
pub type StateService = publish_subscribe::PortFactory<ipc::Service, ShmLanderState, ShmHeader>;

/// Opens (or creates) the lander state topic. History 1: a subscriber that connects late gets
/// the newest state without waiting for the next one.
pub fn open_state(node: &Node<ipc::Service>, prefix: &str) -> Result<StateService, ShmError> {
    open_newest::<ShmLanderState>(node, prefix, STATE_TOPIC, STATE_SUBSCRIBER_BUFFER)
}

/// Port factory of the sites topic.
pub type SitesService = publish_subscribe::PortFactory<ipc::Service, ShmLandingSites, ShmHeader>;

/// Opens (or creates) the landing sites topic. History 1: sites are published only when the
/// answer changes, so a subscriber that connects late gets the current answer at once.
pub fn open_sites(node: &Node<ipc::Service>, prefix: &str) -> Result<SitesService, ShmError> {
    open_newest::<ShmLandingSites>(node, prefix, SITES_TOPIC, SITES_SUBSCRIBER_BUFFER)
}

/// An out-topic whose subscribers want the newest sample: safe overflow, history 1, a short
/// subscriber queue.
fn open_newest<P: std::fmt::Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    prefix: &str,
    topic: &str,
    subscriber_buffer: usize,
) -> Result<publish_subscribe::PortFactory<ipc::Service, P, ShmHeader>, ShmError> {
    let name = service_name(prefix, topic);
    node.service_builder(&parse_name(&name)?)
        .publish_subscribe::<P>()
        .user_header::<ShmHeader>()
        .enable_safe_overflow(true)
        .history_size(1)
        .subscriber_max_buffer_size(subscriber_buffer)
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .open_or_create()
        .map_err(|e| ShmError::Service {
            name,
            detail: format!("{e:?}"),
        })
}

/// Opens (or creates) the wake-up event service of a prefix.
pub fn open_notify(
    node: &Node<ipc::Service>,
    prefix: &str,
) -> Result<event::PortFactory<ipc::Service>, ShmError> {
    let name = service_name(prefix, NOTIFY_TOPIC);
    node.service_builder(&parse_name(&name)?)
        .event()
        .max_notifiers(MAX_PUBLISHERS * Topic::ALL.len())
        .max_listeners(MAX_SUBSCRIBERS)
        .open_or_create()
        .map_err(|e| ShmError::Service {
            name,
            detail: format!("{e:?}"),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_live_under_the_prefix() {
        assert_eq!(service_name("", "imu"), "pinpoint/v1/imu");
        assert_eq!(service_name("lander-2/", "imu"), "lander-2/pinpoint/v1/imu");
    }

    #[test]
    fn header_keeps_the_sensor_id() {
        let h = ShmHeader::new(1, 2, "camera0").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(h.sensor_id_bytes(), b"camera0");
        assert!(ShmHeader::new(1, 2, &"x".repeat(40)).is_err());
    }

    #[test]
    fn header_layout_is_fixed() {
        use std::mem::{align_of, offset_of, size_of};
        assert_eq!(SENSOR_ID_BYTES, 32);
        assert_eq!(size_of::<ShmHeader>(), 64);
        assert_eq!(align_of::<ShmHeader>(), 8);
        assert_eq!(offset_of!(ShmHeader, t_ns), 0);
        assert_eq!(offset_of!(ShmHeader, seq), 8);
        assert_eq!(offset_of!(ShmHeader, publish_mono_ns), 16);
        assert_eq!(offset_of!(ShmHeader, sensor_id_len), 24);
        assert_eq!(offset_of!(ShmHeader, sensor_id), 28);
        // The slice topics' headers begin with it.
        assert_eq!(offset_of!(ShmLidarPointsHeader, header), 0);
        assert_eq!(offset_of!(ShmRangeImageHeader, header), 0);
        assert_eq!(offset_of!(ShmCameraHeader, header), 0);
        let h = ShmHeader::new(1, 2, "imu0").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(h.publish_mono_ns, 0, "a new header is not stamped");
    }

    #[test]
    fn the_monotonic_clock_moves_forward() {
        let a = monotonic_now_ns();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = monotonic_now_ns();
        assert!(a > 0);
        assert!(b >= a + 2_000_000, "{a} -> {b}");
    }

    #[test]
    fn a_sample_crosses_a_real_iceoryx2_service() {
        let prefix = format!("pinpoint-proto-test-{}", std::process::id());
        let node = node().unwrap_or_else(|e| panic!("{e}"));
        let service =
            open_fixed::<ShmImu>(&node, &prefix, Topic::Imu).unwrap_or_else(|e| panic!("{e}"));
        let subscriber = service
            .subscriber_builder()
            .create()
            .unwrap_or_else(|e| panic!("{e:?}"));
        let publisher = service
            .publisher_builder()
            .create()
            .unwrap_or_else(|e| panic!("{e:?}"));
        let mut sample = publisher.loan_uninit().unwrap_or_else(|e| panic!("{e:?}"));
        *sample.user_header_mut() = ShmHeader::new(7, 1, "imu0").unwrap_or_else(|e| panic!("{e}"));
        let sample = sample.write_payload(ShmImu {
            angular_rate_rad_s: [0.1, 0.2, 0.3],
            specific_force_m_s2: [0.0, 0.0, 1.62],
        });
        sample.send().unwrap_or_else(|e| panic!("{e:?}"));
        let got = subscriber
            .receive()
            .unwrap_or_else(|e| panic!("{e:?}"))
            .unwrap_or_else(|| panic!("no sample"));
        assert_eq!(got.user_header().t_ns, 7);
        assert_eq!(got.payload().specific_force_m_s2[2], 1.62);
    }
}
