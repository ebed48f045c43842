//! The pipeline thread: drains the ingest queues in time order, feeds the stage owners and
//! publishes an `Arc<Snapshot>` on a watch channel, at most `snapshot_max_rate_hz` times a
//! second (and, when configured, the snapshot's state on the iceoryx2 state topic).
//!
//! Stages in this build: [`StateEstimator`] (attitude and navigation filters, Doppler, altimeter,
//! gravity, slope and time to contact, with sensor health) and [`CellMeanDem`] (LIDAR returns
//! placed with the estimator's filtered pose, averaged per cell).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::Point3;
use tokio::sync::watch;

use pinpoint_core::frame::{Frame, Payload};
use pinpoint_core::state::{StateEstimator, Unavailable};
use pinpoint_core::terrain::CellMeanDem;

use crate::api::shm_state::ShmStatePublisher;
use crate::config::Config;
use crate::ingest::Ingestor;
use crate::snapshot::Snapshot;

/// The stage owners.
#[derive(Debug)]
pub struct Stages {
    estimator: StateEstimator,
    dem: CellMeanDem,
    dem_dirty: bool,
    frames_processed: u64,
    lidar_frames_unplaced: u64,
    last_unplaced_reason: Option<Unavailable>,
}

impl Stages {
    pub fn new(config: &Config) -> Result<Self, crate::config::ConfigError> {
        Ok(Stages {
            estimator: StateEstimator::new(config.estimator_config(), config.sensor_specs())
                .map_err(|e| crate::config::ConfigError::State(e.to_string()))?,
            dem: CellMeanDem::new(config.dem_geometry()?),
            dem_dirty: false,
            frames_processed: 0,
            lidar_frames_unplaced: 0,
            last_unplaced_reason: None,
        })
    }

    /// Feeds one frame to the stages that use it.
    pub fn process(&mut self, frame: &Frame) {
        self.frames_processed += 1;
        self.estimator.process(frame);
        if let Payload::Lidar(scan) = &frame.payload {
            match self.estimator.pose_body_to_map() {
                Ok(body_to_map) => {
                    let sensor_to_map = body_to_map * scan.extrinsics;
                    let points: Vec<Point3<f64>> = scan
                        .points_sensor()
                        .iter()
                        .map(|p| sensor_to_map * p)
                        .collect();
                    if self.dem.add_points(frame.header.t_ns, &points) > 0 {
                        self.dem_dirty = true;
                    }
                }
                Err(reason) => {
                    self.lidar_frames_unplaced += 1;
                    self.last_unplaced_reason = Some(reason);
                }
            }
        }
    }

    /// The next snapshot, reusing the previous map when no LIDAR data arrived since.
    pub fn snapshot(&mut self, previous: &Snapshot) -> Snapshot {
        let dem = if self.dem_dirty {
            self.dem_dirty = false;
            match self.dem.dem() {
                Some(d) => Ok(Arc::new(d)),
                None => previous.dem.clone(),
            }
        } else {
            match (&previous.dem, &self.last_unplaced_reason) {
                (Err(_), Some(reason)) => Err(Unavailable::new(format!(
                    "no LIDAR frame has been placed on the map yet: {}",
                    reason.reason
                ))),
                _ => previous.dem.clone(),
            }
        };
        Snapshot {
            seq: previous.seq + 1,
            state: self.estimator.state(),
            dem,
            frames_processed: self.frames_processed,
            lidar_frames_unplaced: self.lidar_frames_unplaced,
        }
    }

    pub fn initial_snapshot(&self) -> Snapshot {
        Snapshot::initial(self.estimator.state())
    }
}

/// The running pipeline thread.
#[derive(Debug)]
pub struct Pipeline {
    handle: JoinHandle<()>,
}

impl Pipeline {
    /// Starts the thread. With `shm_state_prefix`, each snapshot's state is also published on
    /// that prefix's iceoryx2 state topic (set up on the thread; if that fails, the error is
    /// logged and the pipeline runs without it).
    pub fn start(
        mut stages: Stages,
        ingestor: Arc<Ingestor>,
        snapshots: watch::Sender<Arc<Snapshot>>,
        max_rate_hz: f64,
        shm_state_prefix: Option<String>,
        stop: Arc<AtomicBool>,
    ) -> std::io::Result<Self> {
        let min_interval = Duration::from_secs_f64(1.0 / max_rate_hz);
        let handle = std::thread::Builder::new()
            .name("pipeline".into())
            .spawn(move || {
                let mut state_out = shm_state_prefix.and_then(|prefix| {
                    ShmStatePublisher::new(&prefix)
                        .inspect_err(|e| {
                            tracing::error!("cannot publish the state over iceoryx2: {e}");
                        })
                        .ok()
                });
                let mut last_publish = Instant::now() - min_interval;
                let mut pending = false;
                while !stop.load(Ordering::Relaxed) {
                    let wait = if pending {
                        min_interval.saturating_sub(last_publish.elapsed())
                    } else {
                        Duration::from_millis(50)
                    };
                    let frames = ingestor.queues().drain(wait);
                    for frame in &frames {
                        stages.process(frame);
                    }
                    pending |= !frames.is_empty();
                    if pending && last_publish.elapsed() >= min_interval {
                        let previous = snapshots.borrow().clone();
                        let next = Arc::new(stages.snapshot(&previous));
                        snapshots.send_replace(next.clone());
                        if let Some(out) = state_out.as_mut() {
                            out.publish(&next);
                        }
                        last_publish = Instant::now();
                        pending = false;
                    }
                }
            })?;
        Ok(Pipeline { handle })
    }

    pub fn join(self) {
        let _ = self.handle.join();
    }
}
