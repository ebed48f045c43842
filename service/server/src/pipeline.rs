//! The pipeline thread: drains the ingest queues in time order, feeds the stage owners and
//! publishes an `Arc<Snapshot>` on a watch channel, at most `snapshot_max_rate_hz` times a
//! second (and, when configured, the snapshot's state on the iceoryx2 state topic and, when
//! it changes, the landing-site answer on the sites topic).
//!
//! Two threads share the stages. The pipeline thread runs the [`StateEstimator`] (attitude and
//! navigation filters, Doppler, altimeter, gravity, slope, optical flow and time to contact,
//! with sensor health) on every frame. It hands each LIDAR and camera frame, with the pose the
//! estimator had for it, to the terrain thread ([`TerrainStage`]: the rolling DEM, the regional
//! map, the fusion worker and the hazard assessment), through a bounded inbox, and composes each
//! snapshot from the estimator's state and the terrain thread's newest [`TerrainView`]. So a
//! camera frame's orthorectification never delays the state of the IMU frames behind it.
//!
//! Every stage is timed into [`Telemetry`] (`pinpoint_stage_seconds{stage}` on `/metrics`,
//! with a miss counted when a run exceeds its `[pipeline.deadlines]` entry): the estimator per
//! frame (`state`; `flow` for camera frames, where optical flow runs), the rolling DEM's intake
//! (`dem_lidar`, `dem_camera`), the fusion and the hazard assessment (timed on the worker, recorded when
//! collected), and the frame-to-state latency from ingest acceptance.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tokio::sync::watch;

use nalgebra::Isometry3;

use pinpoint_core::frame::{Frame, Payload};
use pinpoint_core::state::flow::FlowConfig;
use pinpoint_core::state::{StateEstimator, Unavailable};
use pinpoint_core::terrain::rolling::{PriorDem, RollingError};

use crate::api::metrics::{Stage, Telemetry};
use crate::api::shm_sites::ShmSitesPublisher;
use crate::api::shm_state::ShmStatePublisher;
use crate::config::{Config, ConfigError};
use crate::flow_worker::{FlowJob, FlowWorker};
use crate::ingest::Ingestor;
use crate::snapshot::Snapshot;
use crate::terrain_stage::{TerrainStage, TerrainView};

/// The stage owners: the state estimator (on the pipeline thread) and the terrain stage (on
/// its own thread once [`Pipeline::start`]ed; called inline when `Stages` is driven directly,
/// as the tests do).
#[derive(Debug)]
pub struct Stages {
    state: StateHalf,
    terrain: TerrainStage,
}

/// The pipeline thread's own stage: the state estimator, timed, and (once started) the
/// optical-flow worker its camera frames are tracked on.
#[derive(Debug)]
struct StateHalf {
    estimator: StateEstimator,
    flow_config: FlowConfig,
    flow_worker: Option<FlowWorker>,
    frames_processed: u64,
    telemetry: Arc<Telemetry>,
}

impl Stages {
    pub fn new(config: &Config) -> Result<Self, ConfigError> {
        let telemetry = Arc::new(Telemetry::new(&config.pipeline.deadlines));
        Ok(Stages {
            terrain: TerrainStage::new(config, telemetry.clone())?,
            state: StateHalf {
                estimator: StateEstimator::new(config.estimator_config(), config.sensor_specs())
                    .map_err(|e| ConfigError::State(e.to_string()))?,
                flow_config: config.estimator_config().flow,
                flow_worker: None,
                frames_processed: 0,
                telemetry,
            },
        })
    }

    /// Gives the regional map an orbital DEM (see [`TerrainStage::set_regional_prior`]).
    pub fn set_regional_prior(&mut self, prior: PriorDem) -> Result<(), RollingError> {
        self.terrain.set_regional_prior(prior)
    }

    /// The regional map's grid, when there is one.
    pub fn regional_geometry(&self) -> Option<pinpoint_core::terrain::grid::GridGeometry> {
        self.terrain.regional_geometry()
    }

    /// The stage timings this pipeline records (shared with every snapshot it makes).
    pub fn telemetry(&self) -> &Arc<Telemetry> {
        &self.state.telemetry
    }

    /// Feeds one frame to the stages that use it.
    pub fn process(&mut self, frame: &Frame) {
        let pose = self.state.estimate(frame, None);
        self.terrain.ingest(frame, pose, None);
    }

    /// Collects a finished fusion and hands out the next one when due (see
    /// [`TerrainStage::poll_fusion`]).
    pub fn poll_fusion(&mut self, now: Instant) -> bool {
        self.terrain.poll_fusion(now)
    }

    /// Whether a fusion is running on the worker.
    pub fn fusion_in_flight(&self) -> bool {
        self.terrain.fusion_in_flight()
    }

    /// The next snapshot.
    pub fn snapshot(&mut self, previous: &Snapshot) -> Snapshot {
        let view = self.terrain.view(&previous.dem);
        self.state.compose(previous, view)
    }

    pub fn initial_snapshot(&self) -> Snapshot {
        Snapshot {
            telemetry: self.state.telemetry.clone(),
            ..Snapshot::initial(self.state.estimator.state())
        }
    }
}

impl StateHalf {
    /// The state estimator's part of a frame (timed; `accepted_at`: when ingest accepted it,
    /// for the frame-to-state latency). Returns the pose the terrain stage places a LIDAR or
    /// camera frame with (None for other frames).
    fn estimate(
        &mut self,
        frame: &Frame,
        accepted_at: Option<Instant>,
    ) -> Option<Result<Isometry3<f64>, Unavailable>> {
        self.frames_processed += 1;
        let start = Instant::now();
        match (&self.flow_worker, &frame.payload) {
            (Some(worker), Payload::Camera(image)) => {
                // Tracked on the worker; timed and applied in `apply_flow`.
                if let Some(request) = self.estimator.defer_camera(frame) {
                    let job = FlowJob {
                        request,
                        image: image.clone(),
                        accepted_at,
                    };
                    if !worker.submit(job) {
                        tracing::error!("the optical-flow thread has stopped; flow runs inline");
                        self.flow_worker = None;
                    }
                }
            }
            _ => {
                self.estimator.process(frame);
                let done = Instant::now();
                let stage = if matches!(frame.payload, Payload::Camera(_)) {
                    Stage::Flow
                } else {
                    Stage::State
                };
                self.telemetry.record(stage, done - start);
                if let Some(at) = accepted_at {
                    self.telemetry
                        .frame_to_state(done.saturating_duration_since(at));
                }
            }
        }
        matches!(frame.payload, Payload::Lidar(_) | Payload::Camera(_))
            .then(|| self.estimator.pose_body_to_map())
    }

    /// Starts the optical-flow worker (see [`crate::flow_worker`]); on failure flow stays
    /// inline.
    fn start_flow_worker(&mut self) {
        match FlowWorker::start(self.flow_config.clone()) {
            Ok(w) => self.flow_worker = Some(w),
            Err(e) => {
                tracing::error!("cannot start the optical-flow thread ({e}); flow runs inline")
            }
        }
    }

    /// Applies every tracked frame the worker has handed back. True when one was.
    fn apply_flow(&mut self) -> bool {
        let mut applied = false;
        while let Some(done) = self.flow_worker.as_ref().and_then(FlowWorker::try_result) {
            self.estimator.finish_camera(&done.request, done.outcome);
            self.telemetry.record(Stage::Flow, done.took);
            if let Some(at) = done.accepted_at {
                self.telemetry.frame_to_state(at.elapsed());
            }
            applied = true;
        }
        applied
    }

    /// The next snapshot with the terrain stage's `view`.
    fn compose(&self, previous: &Snapshot, view: TerrainView) -> Snapshot {
        Snapshot {
            seq: previous.seq + 1,
            state: self.estimator.state(),
            dem: view.dem,
            dem_stats: view.dem_stats,
            hazard: view.hazard,
            frames_processed: self.frames_processed,
            lidar_frames_unplaced: view.lidar_frames_unplaced,
            published_at: Instant::now(),
            telemetry: self.telemetry.clone(),
        }
    }
}

/// A frame handed from the pipeline thread to the terrain thread.
struct TerrainMsg {
    frame: Frame,
    pose: Option<Result<Isometry3<f64>, Unavailable>>,
    accepted_at: Instant,
}

/// Heap the terrain thread faults in when it starts (`pinpoint_core::memory::prefault_heap`):
/// about what its first frames touch, the window rebuilt at the first pose's zoom level and the
/// first fusion's inputs. Without it the first LIDAR frame took some 20 ms (its page faults),
/// and the first fusion fused data that much older.
const TERRAIN_PREFAULT_BYTES: usize = 48 << 20;

/// Frames the terrain thread's inbox holds. With the wall fusion clock a frame that finds it
/// full is dropped and counted (`DemStats::terrain_frames_dropped`); with the mission clock the
/// pipeline thread waits, so that the maps stay a function of the frames.
const TERRAIN_INBOX: usize = 1024;

/// The terrain thread's newest view, and whether it changed since the pipeline last looked.
#[derive(Debug)]
struct SharedView {
    view: std::sync::Mutex<TerrainView>,
    changed: AtomicBool,
    dropped: std::sync::atomic::AtomicU64,
}

/// Runs the terrain stage on the current thread until the inbox closes.
fn run_terrain(
    mut terrain: TerrainStage,
    inbox: std::sync::mpsc::Receiver<TerrainMsg>,
    shared: &SharedView,
) {
    use std::sync::mpsc::RecvTimeoutError;
    terrain.fuse_regional_prior();
    // The DEM answer the last view served (first: the initial one).
    let mut dem = shared
        .view
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .dem
        .clone();
    loop {
        let mut changed = false;
        match inbox.recv_timeout(TERRAIN_POLL) {
            Ok(first) => {
                // A fusion that falls due goes out after the frame that made it due, not after
                // the frames queued behind it: at the first LIDAR frame, the range image and a
                // camera frame arrive together, and orthorectifying the image (10-25 ms) would
                // age the range image's data before its fusion.
                let mut next = Some(first);
                while let Some(msg) = next {
                    terrain.ingest(&msg.frame, msg.pose, Some(msg.accepted_at));
                    terrain.poll_fusion(Instant::now());
                    next = inbox.try_recv().ok();
                }
                changed = true;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return,
        }
        changed |= terrain.poll_fusion(Instant::now());
        if changed {
            let mut view = terrain.view(&dem);
            dem = view.dem.clone();
            view.dem_stats.terrain_frames_dropped = shared.dropped.load(Ordering::Relaxed);
            *shared
                .view
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner) = view;
            shared.changed.store(true, Ordering::Release);
        }
    }
}

/// How often the terrain thread looks for a finished fusion when no frame arrives.
const TERRAIN_POLL: Duration = Duration::from_millis(2);

/// The iceoryx2 out-topics the pipeline thread publishes, under `prefix`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ShmOutputs {
    pub prefix: String,
    /// `<prefix>/pinpoint/v1/state`: each snapshot's lander state.
    pub state: bool,
    /// `<prefix>/pinpoint/v1/sites`: the landing-site answer, when it changes.
    pub sites: bool,
}

/// The running pipeline thread.
#[derive(Debug)]
pub struct Pipeline {
    handle: JoinHandle<()>,
}

impl Pipeline {
    /// Starts the thread. With `shm.state`, each snapshot's state is also published on the
    /// prefix's iceoryx2 state topic; with `shm.sites`, the landing-site answer on the sites
    /// topic, at once (the current snapshot's) and then whenever it changes. Both are set up on
    /// the thread; if that fails, the error is logged and the pipeline runs without it.
    pub fn start(
        stages: Stages,
        ingestor: Arc<Ingestor>,
        snapshots: watch::Sender<Arc<Snapshot>>,
        max_rate_hz: f64,
        shm: ShmOutputs,
        stop: Arc<AtomicBool>,
    ) -> std::io::Result<Self> {
        let min_interval = Duration::from_secs_f64(1.0 / max_rate_hz);
        stages.telemetry().attach_queues(ingestor.shared_queues());
        let Stages { mut state, terrain } = stages;
        let mission_clock = terrain.mission_clock();
        if !mission_clock {
            state.start_flow_worker();
        }
        let shared = Arc::new(SharedView {
            view: std::sync::Mutex::new(terrain.view(&snapshots.borrow().dem)),
            changed: AtomicBool::new(false),
            dropped: std::sync::atomic::AtomicU64::new(0),
        });
        let (terrain_tx, terrain_rx) = std::sync::mpsc::sync_channel::<TerrainMsg>(TERRAIN_INBOX);
        let terrain_handle = {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name("terrain".into())
                .spawn(move || {
                    crate::threads::set_own_background(crate::threads::Background::Terrain);
                    pinpoint_core::memory::prefault_heap(TERRAIN_PREFAULT_BYTES);
                    run_terrain(terrain, terrain_rx, &shared)
                })?
        };
        let handle = std::thread::Builder::new()
            .name("pipeline".into())
            .spawn(move || {
                crate::threads::set_own_critical();
                let mut state_out = shm
                    .state
                    .then(|| ShmStatePublisher::new(&shm.prefix))
                    .and_then(|made| {
                        made.inspect_err(|e| {
                            tracing::error!("cannot publish the state over iceoryx2: {e}");
                        })
                        .ok()
                    });
                let mut sites_out = shm
                    .sites
                    .then(|| ShmSitesPublisher::new(&shm.prefix))
                    .and_then(|made| {
                        made.inspect_err(|e| {
                            tracing::error!("cannot publish the landing sites over iceoryx2: {e}");
                        })
                        .ok()
                    });
                if let Some(out) = sites_out.as_mut() {
                    // The answer before any frame ("no DEM yet"), for early subscribers.
                    let current = snapshots.borrow().clone();
                    out.publish(&current);
                }
                let mut last_publish = Instant::now() - min_interval;
                let mut pending = false;
                while !stop.load(Ordering::Relaxed) {
                    let wait = if pending {
                        min_interval.saturating_sub(last_publish.elapsed())
                    } else {
                        // Short, so that a new fused map is published soon after it is ready.
                        Duration::from_millis(5)
                    };
                    let frames = ingestor.queues().drain(wait);
                    if let Some(out) = sites_out.as_mut() {
                        out.serve_new_subscribers();
                    }
                    pending |= !frames.is_empty();
                    pending |= state.apply_flow();
                    for (frame, accepted_at) in frames {
                        let pose = state.estimate(&frame, Some(accepted_at));
                        // Other frames only matter to the terrain stage for the mission clock.
                        if pose.is_none() && !mission_clock {
                            continue;
                        }
                        let msg = TerrainMsg {
                            frame,
                            pose,
                            accepted_at,
                        };
                        let sent = if mission_clock {
                            terrain_tx.send(msg).is_ok()
                        } else {
                            match terrain_tx.try_send(msg) {
                                Ok(()) => true,
                                Err(std::sync::mpsc::TrySendError::Full(_)) => {
                                    shared.dropped.fetch_add(1, Ordering::Relaxed);
                                    true
                                }
                                Err(std::sync::mpsc::TrySendError::Disconnected(_)) => false,
                            }
                        };
                        if !sent {
                            tracing::error!("the terrain thread has stopped");
                        }
                    }
                    pending |= state.apply_flow();
                    pending |= shared.changed.swap(false, Ordering::Acquire);
                    if pending && last_publish.elapsed() >= min_interval {
                        let previous = snapshots.borrow().clone();
                        let view = shared
                            .view
                            .lock()
                            .unwrap_or_else(std::sync::PoisonError::into_inner)
                            .clone();
                        let next = Arc::new(state.compose(&previous, view));
                        snapshots.send_replace(next.clone());
                        if let Some(r) = ingestor.recorder() {
                            r.snapshot(&next);
                        }
                        if let Some(out) = state_out.as_mut() {
                            out.publish(&next);
                        }
                        if let Some(out) = sites_out.as_mut() {
                            out.publish(&next);
                        }
                        last_publish = Instant::now();
                        pending = false;
                    }
                }
                drop(terrain_tx);
                let _ = terrain_handle.join();
            })?;
        Ok(Pipeline { handle })
    }

    pub fn join(self) {
        let _ = self.handle.join();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::FusionClock;
    use nalgebra::{Point3, UnitQuaternion, Vector3};
    use pinpoint_core::frame::{
        CameraImage, CameraIntrinsics, FrameHeader, LidarData, LidarScan, NavFix, Pixels,
        StarTrackerFix,
    };
    use pinpoint_core::sensor::SensorId;

    fn frame(id: &str, t_ns: u64, payload: Payload) -> Frame {
        Frame {
            header: FrameHeader {
                t_ns,
                sensor_id: SensorId::new(id).unwrap_or_else(|e| panic!("{e}")),
                seq: 0,
            },
            payload,
        }
    }

    fn camera(t_ns: u64) -> Frame {
        frame(
            "cam0",
            t_ns,
            Payload::Camera(CameraImage {
                width: 8,
                height: 8,
                pixels: Pixels::Gray8(vec![100; 64]),
                intrinsics: CameraIntrinsics {
                    fx: 8.0,
                    fy: 8.0,
                    cx: 4.0,
                    cy: 4.0,
                },
                extrinsics: Isometry3::identity(),
            }),
        )
    }

    /// An attitude (star tracker) and a position at 1 ms, then at 2 ms a LIDAR frame of 400
    /// returns from a level body 100 m above flat ground at 2 m: a square of returns under it.
    fn place_lidar_frame(stages: &mut Stages) {
        stages.process(&frame(
            "star0",
            1_000_000,
            Payload::StarTracker(StarTrackerFix {
                attitude: UnitQuaternion::identity(),
                sigma_rad: 1e-4,
            }),
        ));
        stages.process(&frame(
            "nav0",
            1_000_000,
            Payload::NavFix(NavFix {
                position_map_m: Vector3::new(3.0, -4.0, 100.0),
                sigma_m: Vector3::new(1.0, 1.0, 1.0),
            }),
        ));
        let points: Vec<Point3<f32>> = (0..400)
            .map(|i| Point3::new((i % 20) as f32 - 10.0, (i / 20) as f32 - 10.0, -98.0))
            .collect();
        stages.process(&frame(
            "lidar0",
            2_000_000,
            Payload::Lidar(LidarScan {
                extrinsics: Isometry3::identity(),
                data: LidarData::Points(points),
            }),
        ));
    }

    #[test]
    fn with_the_mission_clock_a_fusion_runs_before_the_first_frame_of_the_next_period() {
        let mut config = Config::default();
        config.dem.rows = 64;
        config.dem.cols = 64;
        config.dem.fusion_clock = FusionClock::Mission;
        config.dem.fusion_period_s = 0.5;
        let mut stages = Stages::new(&config).unwrap_or_else(|e| panic!("{e}"));
        let initial = stages.initial_snapshot();
        place_lidar_frame(&mut stages);
        // The wall clock never fuses in this mode.
        assert!(!stages.poll_fusion(Instant::now() + Duration::from_secs(10)));
        assert!(stages.snapshot(&initial).dem.is_err());
        // A frame in the same period: still no fusion.
        stages.process(&frame(
            "star0",
            400_000_000,
            Payload::StarTracker(StarTrackerFix {
                attitude: UnitQuaternion::identity(),
                sigma_rad: 1e-4,
            }),
        ));
        assert_eq!(stages.snapshot(&initial).dem_stats.fusions_completed, 0);
        // The first frame of the next period: the fusion has run, and was waited for.
        stages.process(&frame(
            "star0",
            500_000_000,
            Payload::StarTracker(StarTrackerFix {
                attitude: UnitQuaternion::identity(),
                sigma_rad: 1e-4,
            }),
        ));
        let s = stages.snapshot(&initial);
        assert_eq!(s.dem_stats.fusions_completed, 1);
        assert!(!stages.fusion_in_flight());
        let dem = s.dem.unwrap_or_else(|e| panic!("{}", e.reason));
        assert_eq!(dem.t_ns, 2_000_000);
    }

    #[test]
    fn lidar_frames_are_fused_off_the_pipeline_thread_into_the_snapshot() {
        let mut config = Config::default();
        config.dem.rows = 64;
        config.dem.cols = 64;
        let mut stages = Stages::new(&config).unwrap_or_else(|e| panic!("{e}"));
        let initial = stages.initial_snapshot();
        // A camera frame before any pose: counted, with the reason.
        stages.process(&camera(500_000));
        let s = stages.snapshot(&initial);
        assert_eq!(s.dem_stats.camera_frames_unplaced, 1);
        assert!(s.dem.is_err());

        place_lidar_frame(&mut stages);
        let s = stages.snapshot(&initial);
        let reason = s
            .dem
            .err()
            .unwrap_or_else(|| panic!("no fusion has run yet"));
        assert!(reason.reason.contains("fusion"), "{}", reason.reason);

        let start = Instant::now();
        let mut now = start;
        while stages.snapshot(&initial).dem_stats.fusions_completed == 0 {
            stages.poll_fusion(now);
            assert!(start.elapsed() < Duration::from_secs(30), "no fused map");
            std::thread::sleep(Duration::from_millis(2));
            now = Instant::now();
        }
        let s = stages.snapshot(&initial);
        let dem = s.dem.unwrap_or_else(|e| panic!("{}", e.reason));
        assert_eq!(dem.method, "mrf_paper_exact");
        assert_eq!(dem.t_ns, 2_000_000);
        // 100 m up: 0.25 m cells (zoom-in), the window around the lander.
        assert_eq!(dem.geometry.cell_size_m, 0.25);
        assert_eq!(s.dem_stats.cell_size_m, 0.25);
        let sampled: Vec<usize> = (0..dem.sample_count.len())
            .filter(|&i| dem.sample_count[i] > 0)
            .collect();
        assert!(!sampled.is_empty());
        for &i in &sampled {
            assert!(
                (dem.elevation_m[i] - 2.0).abs() < 1e-3,
                "{}",
                dem.elevation_m[i]
            );
        }
        assert_eq!(s.dem_stats.fusions_failed, 0);
        // Nothing new: no further fusion is handed out.
        assert!(!stages.poll_fusion(now + Duration::from_secs(5)));
        assert!(!stages.fusion_in_flight());
    }
}
