//! Publishing frames over iceoryx2 shared memory.
//!
//! The publisher maps each protobuf frame field by field onto the `#[repr(C)]` payloads of
//! `pinpoint_proto::shm` and leaves judging the values to pinpointd (which validates every
//! sample). Shared memory has no "absent": a missing vector or quaternion is sent as NaN, so the
//! service rejects it with the field's name. LIDAR and camera data are written in place into the
//! loaned sample. Every sample's header is stamped with the CLOCK_MONOTONIC time of its send
//! (`ShmHeader::publish_mono_ns`), right before the send, so pinpointd can measure publish ->
//! accepted.
//!
//! iceoryx2 ports are not `Send`: keep a `ShmPublisher` on the thread that made it.

use std::fmt::Debug;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;

use pinpoint_core::frame::MAX_DOPPLER_BEAMS;
use pinpoint_proto::shm::{
    self, FrameUserHeader, RAY_MODEL_PINHOLE, ShmAltimeter, ShmCameraHeader, ShmDoppler,
    ShmDopplerBeam, ShmError, ShmHeader, ShmImu, ShmLidarPoint, ShmLidarPointsHeader, ShmNavFix,
    ShmPose, ShmRangeImageHeader, ShmStarTracker, ShmSunSensor, Topic,
};
use pinpoint_proto::v1;
use pinpoint_proto::v1::sensor_frame::Frame as Wire;

/// Why a frame could not be sent.
#[derive(Debug, thiserror::Error)]
pub enum ShmPublishError {
    #[error(transparent)]
    Shm(#[from] ShmError),
    #[error("the frame cannot be carried over shared memory: {0}")]
    NotRepresentable(String),
}

type FixedPub<P> = Publisher<ipc::Service, P, ShmHeader>;
type SlicePub<T, H> = Publisher<ipc::Service, [T], H>;

/// Publishers for every topic of one prefix.
#[derive(Debug)]
pub struct ShmPublisher {
    prefix: String,
    imu: FixedPub<ShmImu>,
    doppler: FixedPub<ShmDoppler>,
    altimeter: FixedPub<ShmAltimeter>,
    star_tracker: FixedPub<ShmStarTracker>,
    sun_sensor: FixedPub<ShmSunSensor>,
    nav_fix: FixedPub<ShmNavFix>,
    lidar_points: SlicePub<ShmLidarPoint, ShmLidarPointsHeader>,
    lidar_range_image: SlicePub<f32, ShmRangeImageHeader>,
    camera: SlicePub<u8, ShmCameraHeader>,
    notifier: Notifier<ipc::Service>,
    // Declared last: ports must be dropped before their node.
    _node: Node<ipc::Service>,
}

fn port_error(prefix: &str, topic: &str, e: impl Debug) -> ShmError {
    ShmError::Port {
        port: "publisher",
        name: shm::service_name(prefix, topic),
        detail: format!("{e:?}"),
    }
}

fn send_error(prefix: &str, topic: Topic, e: impl Debug) -> ShmError {
    ShmError::Send {
        name: shm::service_name(prefix, topic.as_str()),
        detail: format!("{e:?}"),
    }
}

fn fixed<P: Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    prefix: &str,
    topic: Topic,
) -> Result<FixedPub<P>, ShmError> {
    shm::open_fixed::<P>(node, prefix, topic)?
        .publisher_builder()
        .create()
        .map_err(|e| port_error(prefix, topic.as_str(), e))
}

fn slice<T: Debug + ZeroCopySend, H: Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    prefix: &str,
    topic: Topic,
    initial_len: usize,
) -> Result<SlicePub<T, H>, ShmError> {
    shm::open_slice::<T, H>(node, prefix, topic)?
        .publisher_builder()
        .initial_max_slice_len(initial_len)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| port_error(prefix, topic.as_str(), e))
}

const NAN3: [f64; 3] = [f64::NAN; 3];
const NAN4: [f64; 4] = [f64::NAN; 4];

fn v3(v: &Option<v1::Vector3>) -> [f64; 3] {
    v.as_ref().map_or(NAN3, |v| [v.x, v.y, v.z])
}

fn q4(q: &Option<v1::Quaternion>) -> [f64; 4] {
    q.as_ref().map_or(NAN4, |q| [q.w, q.x, q.y, q.z])
}

fn pose(p: &Option<v1::Pose>) -> ShmPose {
    match p {
        Some(p) => ShmPose {
            rotation: q4(&p.rotation),
            translation_m: v3(&p.translation_m),
        },
        None => ShmPose {
            rotation: NAN4,
            translation_m: NAN3,
        },
    }
}

fn header(h: &Option<v1::FrameHeader>) -> Result<ShmHeader, ShmError> {
    match h {
        Some(h) => Ok(ShmHeader::new(h.t_ns, h.seq, &h.sensor_id)?),
        // An empty id: pinpointd rejects it as a bad sensor id.
        None => Ok(ShmHeader::default()),
    }
}

/// Stamps an unstamped header with now, after the payload is written and right before the send
/// (a header the caller stamped itself is left as it is).
fn stamp(header: &mut impl FrameUserHeader) {
    let h = header.shm_header_mut();
    if h.publish_mono_ns == 0 {
        h.publish_mono_ns = shm::monotonic_now_ns();
    }
}

impl ShmPublisher {
    /// Opens (or creates) every topic under `prefix`.
    pub fn new(prefix: &str) -> Result<Self, ShmError> {
        let node = shm::node()?;
        let notify = shm::open_notify(&node, prefix)?;
        Ok(ShmPublisher {
            prefix: prefix.to_owned(),
            imu: fixed(&node, prefix, Topic::Imu)?,
            doppler: fixed(&node, prefix, Topic::Doppler)?,
            altimeter: fixed(&node, prefix, Topic::Altimeter)?,
            star_tracker: fixed(&node, prefix, Topic::StarTracker)?,
            sun_sensor: fixed(&node, prefix, Topic::SunSensor)?,
            nav_fix: fixed(&node, prefix, Topic::NavFix)?,
            lidar_points: slice(&node, prefix, Topic::LidarPoints, 16_384)?,
            lidar_range_image: slice(&node, prefix, Topic::LidarRangeImage, 16_384)?,
            camera: slice(&node, prefix, Topic::Camera, 1 << 20)?,
            notifier: notify
                .notifier_builder()
                .create()
                .map_err(|e| port_error(prefix, shm::NOTIFY_TOPIC, e))?,
            _node: node,
        })
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn ring(&self) {
        // A missed wake-up only delays delivery until the subscriber's next idle poll.
        let _ = self.notifier.notify();
    }

    /// Sends a fixed-size payload with its header as is (also for tests that need to send
    /// values a protobuf frame could not carry), except that a `publish_mono_ns` of 0 is
    /// stamped with the time of the send.
    pub fn send_fixed<P: Debug + ZeroCopySend>(
        &self,
        publisher: &FixedPub<P>,
        topic: Topic,
        header: ShmHeader,
        payload: P,
    ) -> Result<usize, ShmError> {
        let mut sample = publisher
            .loan_uninit()
            .map_err(|e| send_error(&self.prefix, topic, e))?;
        *sample.user_header_mut() = header;
        let mut sample = sample.write_payload(payload);
        stamp(sample.user_header_mut());
        let reached = sample
            .send()
            .map_err(|e| send_error(&self.prefix, topic, e))?;
        self.ring();
        Ok(reached)
    }

    fn send_slice<
        T: Debug + Copy + ZeroCopySend,
        H: Debug + Default + ZeroCopySend + FrameUserHeader,
    >(
        &self,
        publisher: &SlicePub<T, H>,
        topic: Topic,
        header: H,
        data: &[T],
    ) -> Result<usize, ShmError> {
        let mut sample = publisher
            .loan_slice_uninit(data.len())
            .map_err(|e| send_error(&self.prefix, topic, e))?;
        *sample.user_header_mut() = header;
        let mut sample = sample.write_from_slice(data);
        stamp(sample.user_header_mut());
        let reached = sample
            .send()
            .map_err(|e| send_error(&self.prefix, topic, e))?;
        self.ring();
        Ok(reached)
    }

    /// Raw IMU payload (for tests and tools; `publish_mono_ns` as in [`Self::send_fixed`]).
    pub fn send_imu(&self, header: ShmHeader, payload: ShmImu) -> Result<usize, ShmError> {
        self.send_fixed(&self.imu, Topic::Imu, header, payload)
    }

    /// Raw range image (for tests and tools; `publish_mono_ns` as in [`Self::send_fixed`]).
    pub fn send_range_image(
        &self,
        header: ShmRangeImageHeader,
        ranges_m: &[f32],
    ) -> Result<usize, ShmError> {
        self.send_slice(
            &self.lidar_range_image,
            Topic::LidarRangeImage,
            header,
            ranges_m,
        )
    }

    /// Keeps the ports open for `grace` after the last send, waking the subscribers.
    ///
    /// A subscriber maps a publisher's memory when it next looks at its topic (pinpointd does
    /// within 20 ms of a notification). A process that sends and exits at once can vanish before
    /// that, and its samples with it; short-lived publishers (the CLI, tools) linger first.
    /// Long-running acquisition processes need not.
    pub fn linger(&self, grace: std::time::Duration) {
        self.ring();
        std::thread::sleep(grace);
    }

    /// Sends one protobuf frame over its topic. Returns how many subscribers it reached (0: no
    /// pinpointd listens under this prefix).
    pub fn publish(&self, frame: &v1::SensorFrame) -> Result<usize, ShmPublishError> {
        let wire = frame.frame.as_ref().ok_or_else(|| {
            ShmPublishError::NotRepresentable("the SensorFrame oneof is empty".into())
        })?;
        let reached = match wire {
            Wire::Imu(f) => self.send_fixed(
                &self.imu,
                Topic::Imu,
                header(&f.header)?,
                ShmImu {
                    angular_rate_rad_s: v3(&f.angular_rate_rad_s),
                    specific_force_m_s2: v3(&f.specific_force_m_s2),
                },
            )?,
            Wire::Doppler(f) => {
                let mut p = ShmDoppler {
                    beam_count: f.beams.len().min(u32::MAX as usize) as u32,
                    ..Default::default()
                };
                for (dst, b) in p
                    .beams
                    .iter_mut()
                    .zip(f.beams.iter().take(MAX_DOPPLER_BEAMS))
                {
                    *dst = ShmDopplerBeam {
                        direction_body: v3(&b.direction_body),
                        carrier_hz: b.carrier_hz,
                        doppler_shift_hz: b.doppler_shift_hz,
                        quality: b.quality,
                        _reserved: 0,
                    };
                }
                self.send_fixed(&self.doppler, Topic::Doppler, header(&f.header)?, p)?
            }
            Wire::Altimeter(f) => self.send_fixed(
                &self.altimeter,
                Topic::Altimeter,
                header(&f.header)?,
                ShmAltimeter {
                    time_of_flight_s: f.time_of_flight_s,
                    beam_direction_body: v3(&f.beam_direction_body),
                },
            )?,
            Wire::StarTracker(f) => self.send_fixed(
                &self.star_tracker,
                Topic::StarTracker,
                header(&f.header)?,
                ShmStarTracker {
                    attitude: q4(&f.attitude),
                    sigma_rad: f.sigma_rad,
                },
            )?,
            Wire::SunSensor(f) => self.send_fixed(
                &self.sun_sensor,
                Topic::SunSensor,
                header(&f.header)?,
                ShmSunSensor {
                    sun_direction_body: v3(&f.sun_direction_body),
                },
            )?,
            Wire::NavFix(f) => self.send_fixed(
                &self.nav_fix,
                Topic::NavFix,
                header(&f.header)?,
                ShmNavFix {
                    position_map_m: v3(&f.position_map_m),
                    sigma_m: v3(&f.sigma_m),
                },
            )?,
            Wire::Lidar(f) => {
                let h = header(&f.header)?;
                let extrinsics = pose(&f.extrinsics);
                match &f.data {
                    None => {
                        return Err(ShmPublishError::NotRepresentable(
                            "lidar.data is missing (points or range_image)".into(),
                        ));
                    }
                    Some(v1::lidar_frame::Data::Points(p)) => {
                        if !p.xyz_m.len().is_multiple_of(3) {
                            return Err(ShmPublishError::NotRepresentable(format!(
                                "lidar.points.xyz_m has {} values, not x, y, z triples",
                                p.xyz_m.len()
                            )));
                        }
                        let points: Vec<ShmLidarPoint> = p
                            .xyz_m
                            .chunks_exact(3)
                            .map(|c| ShmLidarPoint {
                                xyz_m: [c.first(), c.get(1), c.get(2)]
                                    .map(|v| v.copied().unwrap_or(f32::NAN)),
                            })
                            .collect();
                        self.send_slice(
                            &self.lidar_points,
                            Topic::LidarPoints,
                            ShmLidarPointsHeader {
                                header: h,
                                extrinsics,
                            },
                            &points,
                        )?
                    }
                    Some(v1::lidar_frame::Data::RangeImage(img)) => {
                        let rays = img.ray_model.unwrap_or_default();
                        let ray_model = match v1::RayModelKind::try_from(rays.kind) {
                            Ok(v1::RayModelKind::Pinhole) => RAY_MODEL_PINHOLE,
                            _ => rays.kind.max(0) as u32,
                        };
                        self.send_range_image(
                            ShmRangeImageHeader {
                                header: h,
                                extrinsics,
                                rows: img.rows,
                                cols: img.cols,
                                ray_model,
                                _reserved: 0,
                                horizontal_fov_rad: rays.horizontal_fov_rad,
                                vertical_fov_rad: rays.vertical_fov_rad,
                            },
                            &img.ranges_m,
                        )?
                    }
                }
            }
            Wire::Camera(f) => {
                let k = f.intrinsics.unwrap_or(v1::CameraIntrinsics {
                    fx: f64::NAN,
                    fy: f64::NAN,
                    cx: f64::NAN,
                    cy: f64::NAN,
                });
                self.send_slice(
                    &self.camera,
                    Topic::Camera,
                    ShmCameraHeader {
                        header: header(&f.header)?,
                        width: f.width,
                        height: f.height,
                        bit_depth: f.bit_depth,
                        _reserved: 0,
                        intrinsics: [k.fx, k.fy, k.cx, k.cy],
                        extrinsics: pose(&f.extrinsics),
                    },
                    &f.pixels,
                )?
            }
        };
        Ok(reached)
    }
}
