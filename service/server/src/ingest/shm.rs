//! iceoryx2 ingest: one dedicated thread owns every subscriber (iceoryx2 ports are not `Send`
//! and have no async API). It sleeps on the contract's notify event (publishers ring it after
//! each send) with a short timeout, then drains every topic into the [`Ingestor`].

use std::fmt::Debug;
use std::mem::size_of;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use pinpoint_core::frame::Frame;
use pinpoint_proto::convert::{Rejection, from_shm};
use pinpoint_proto::shm::{
    self, ShmAltimeter, ShmCameraHeader, ShmDoppler, ShmError, ShmHeader, ShmImu, ShmLidarPoint,
    ShmLidarPointsHeader, ShmNavFix, ShmRangeImageHeader, ShmStarTracker, ShmSunSensor, Topic,
};

use super::Ingestor;
use super::stats::Transport;

/// Longest sleep between two drains when no event arrives (also the shutdown latency).
const IDLE_WAIT: Duration = Duration::from_millis(20);

type FixedSub<P> = Subscriber<ipc::Service, P, ShmHeader>;
type SliceSub<T, H> = Subscriber<ipc::Service, [T], H>;

/// Every subscriber of one prefix.
struct Subscribers {
    imu: FixedSub<ShmImu>,
    doppler: FixedSub<ShmDoppler>,
    altimeter: FixedSub<ShmAltimeter>,
    star_tracker: FixedSub<ShmStarTracker>,
    sun_sensor: FixedSub<ShmSunSensor>,
    nav_fix: FixedSub<ShmNavFix>,
    lidar_points: SliceSub<ShmLidarPoint, ShmLidarPointsHeader>,
    lidar_range_image: SliceSub<f32, ShmRangeImageHeader>,
    camera: SliceSub<u8, ShmCameraHeader>,
}

fn port_error(name: &str, e: impl Debug) -> ShmError {
    ShmError::Port {
        port: "subscriber",
        name: name.to_owned(),
        detail: format!("{e:?}"),
    }
}

fn fixed<P: Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    prefix: &str,
    topic: Topic,
) -> Result<FixedSub<P>, ShmError> {
    shm::open_fixed::<P>(node, prefix, topic)?
        .subscriber_builder()
        .buffer_size(shm::SUBSCRIBER_BUFFER)
        .create()
        .map_err(|e| port_error(&shm::service_name(prefix, topic.as_str()), e))
}

fn slice<T: Debug + ZeroCopySend, H: Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    prefix: &str,
    topic: Topic,
) -> Result<SliceSub<T, H>, ShmError> {
    shm::open_slice::<T, H>(node, prefix, topic)?
        .subscriber_builder()
        .create()
        .map_err(|e| port_error(&shm::service_name(prefix, topic.as_str()), e))
}

impl Subscribers {
    fn open(node: &Node<ipc::Service>, prefix: &str) -> Result<Self, ShmError> {
        Ok(Subscribers {
            imu: fixed(node, prefix, Topic::Imu)?,
            doppler: fixed(node, prefix, Topic::Doppler)?,
            altimeter: fixed(node, prefix, Topic::Altimeter)?,
            star_tracker: fixed(node, prefix, Topic::StarTracker)?,
            sun_sensor: fixed(node, prefix, Topic::SunSensor)?,
            nav_fix: fixed(node, prefix, Topic::NavFix)?,
            lidar_points: slice(node, prefix, Topic::LidarPoints)?,
            lidar_range_image: slice(node, prefix, Topic::LidarRangeImage)?,
            camera: slice(node, prefix, Topic::Camera)?,
        })
    }

    /// Takes every waiting sample of every topic. Returns how many were taken.
    fn drain(&self, ingestor: &Ingestor) -> usize {
        let mut n = 0;
        n += drain_fixed(&self.imu, ingestor, from_shm::imu);
        n += drain_fixed(&self.doppler, ingestor, from_shm::doppler);
        n += drain_fixed(&self.altimeter, ingestor, from_shm::altimeter);
        n += drain_fixed(&self.star_tracker, ingestor, from_shm::star_tracker);
        n += drain_fixed(&self.sun_sensor, ingestor, from_shm::sun_sensor);
        n += drain_fixed(&self.nav_fix, ingestor, from_shm::nav_fix);
        n += drain_slice(
            &self.lidar_points,
            ingestor,
            |h| &h.header,
            from_shm::lidar_points,
        );
        n += drain_slice(
            &self.lidar_range_image,
            ingestor,
            |h| &h.header,
            from_shm::lidar_range_image,
        );
        n += drain_slice(&self.camera, ingestor, |h| &h.header, from_shm::camera);
        n
    }
}

fn drain_fixed<P: Debug + ZeroCopySend>(
    sub: &FixedSub<P>,
    ingestor: &Ingestor,
    convert: fn(&ShmHeader, &P) -> Result<Frame, Rejection>,
) -> usize {
    let mut n = 0;
    loop {
        match sub.receive() {
            Ok(Some(sample)) => {
                let header = sample.user_header();
                let accepted = ingestor.submit_with_seq(
                    convert(header, sample.payload()),
                    Transport::Shm,
                    Some(header.seq),
                );
                if accepted.is_ok() {
                    ingestor.observe_shm_ingest(header.publish_mono_ns);
                }
                n += 1;
            }
            Ok(None) => return n,
            Err(e) => {
                tracing::warn!("iceoryx2 receive failed: {e:?}");
                return n;
            }
        }
    }
}

fn drain_slice<T: Debug + ZeroCopySend, H: Debug + ZeroCopySend>(
    sub: &SliceSub<T, H>,
    ingestor: &Ingestor,
    header_of: fn(&H) -> &ShmHeader,
    convert: fn(&H, &[T]) -> Result<Frame, Rejection>,
) -> usize {
    let mut n = 0;
    loop {
        match sub.receive() {
            Ok(Some(sample)) => {
                n += 1;
                let header = sample.user_header();
                let shm_header = header_of(header);
                let bytes = size_of::<H>() + std::mem::size_of_val(sample.payload());
                if let Err(error) = ingestor.check_size(bytes) {
                    let id = std::str::from_utf8(shm_header.sensor_id_bytes())
                        .ok()
                        .map(str::to_owned);
                    ingestor.reject(
                        Rejection {
                            sensor_id: id,
                            error,
                        },
                        Some(shm_header.seq),
                    );
                    continue;
                }
                let accepted = ingestor.submit_with_seq(
                    convert(header, sample.payload()),
                    Transport::Shm,
                    Some(shm_header.seq),
                );
                if accepted.is_ok() {
                    ingestor.observe_shm_ingest(shm_header.publish_mono_ns);
                }
            }
            Ok(None) => return n,
            Err(e) => {
                tracing::warn!("iceoryx2 receive failed: {e:?}");
                return n;
            }
        }
    }
}

/// The running subscriber thread.
#[derive(Debug)]
pub struct ShmIngest {
    handle: JoinHandle<()>,
}

impl ShmIngest {
    /// Opens every topic under `prefix` and starts draining them. Returns once the subscribers
    /// exist (so a frame published after this returns is received), or with the setup error.
    pub fn start(
        prefix: String,
        ingestor: Arc<Ingestor>,
        stop: Arc<AtomicBool>,
    ) -> Result<Self, ShmError> {
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), ShmError>>();
        let handle = std::thread::Builder::new()
            .name("shm-ingest".into())
            .spawn(move || {
                crate::threads::set_own_critical();
                let setup = (|| {
                    let node = shm::node()?;
                    let subscribers = Subscribers::open(&node, &prefix)?;
                    let notify = shm::open_notify(&node, &prefix)?;
                    let listener =
                        notify
                            .listener_builder()
                            .create()
                            .map_err(|e| ShmError::Port {
                                port: "listener",
                                name: shm::service_name(&prefix, shm::NOTIFY_TOPIC),
                                detail: format!("{e:?}"),
                            })?;
                    Ok((node, subscribers, listener))
                })();
                let (_node, subscribers, listener) = match setup {
                    Ok(ports) => {
                        let _ = ready_tx.send(Ok(()));
                        ports
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                tracing::info!(prefix = %prefix, "iceoryx2 ingest running");
                while !stop.load(Ordering::Relaxed) {
                    if let Err(e) = listener.timed_wait(|_| {}, IDLE_WAIT) {
                        tracing::warn!("iceoryx2 listener wait failed: {e:?}");
                        std::thread::sleep(IDLE_WAIT);
                    }
                    subscribers.drain(&ingestor);
                }
                tracing::info!("iceoryx2 ingest stopped");
            })
            .map_err(|e| ShmError::Node(format!("cannot start the ingest thread: {e}")))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(ShmIngest { handle }),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(ShmError::Node(
                "the ingest thread ended during setup".into(),
            )),
        }
    }

    pub fn join(self) {
        let _ = self.handle.join();
    }
}
