//! The pipeline thread: drains the ingest queues in time order, feeds the stage owners and
//! publishes an `Arc<Snapshot>` on a watch channel, at most `snapshot_max_rate_hz` times a
//! second (and, when configured, the snapshot's state on the iceoryx2 state topic and, when
//! it changes, the landing-site answer on the sites topic).
//!
//! Stages in this build: [`StateEstimator`] (attitude and navigation filters, Doppler, altimeter,
//! gravity, slope and time to contact, with sensor health) and the rolling DEM ([`RollingDem`]:
//! LIDAR returns placed with the estimator's filtered pose, camera frames orthorectified onto
//! the window with the pose at the frame, the window following the lander's position and
//! refined as it descends). Every `dem.fusion_period_s` (when new data arrived) a copy of the
//! window's inputs goes to the fusion worker thread ([`FusionWorker`]); its fused map goes into
//! the next snapshot. A fusion still running when the next is due makes that one skipped
//! (counted): the next one takes the newest data.
//!
//! Every stage is timed into [`Telemetry`] (`pinpoint_stage_seconds{stage}` on `/metrics`,
//! with a miss counted when a run exceeds its `[pipeline.deadlines]` entry): the estimator per
//! frame (`state`; `flow` for camera frames, where optical flow runs), the rolling DEM's intake
//! (`dem_ingest`), the fusion and the hazard assessment (timed on the worker, recorded when
//! collected), and the frame-to-state latency from ingest acceptance.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tokio::sync::watch;

use pinpoint_core::frame::{Frame, Payload};
use pinpoint_core::state::{StateEstimator, Unavailable};
use pinpoint_core::terrain::cell_mean::Dem;
use pinpoint_core::terrain::registration::{lidar_points_map, nominal_full_scale_dn};
use pinpoint_core::terrain::rolling::{PriorDem, RollingDem, RollingError};

use crate::api::metrics::{Stage, Telemetry};
use crate::api::shm_sites::ShmSitesPublisher;
use crate::api::shm_state::ShmStatePublisher;
use crate::config::{Config, ConfigError, FusionClock};
use crate::fusion::{FusionJob, FusionOutcome, FusionWorker, HazardJob};
use crate::ingest::Ingestor;
use crate::snapshot::{DemStats, HazardSnapshot, Snapshot};

/// The stage owners.
#[derive(Debug)]
pub struct Stages {
    estimator: StateEstimator,
    dem: RollingDem,
    /// The regional map the rover egress is planned on (`dem.regional`; None when off or
    /// when no egress is asked for), and how often it is fused (every n-th fusion).
    regional: Option<RollingDem>,
    regional_every: u64,
    /// Fusions handed out so far.
    dispatches: u64,
    /// When the newest LIDAR or camera frame was accepted, and that time for the fusion in
    /// flight (for `pinpoint_frame_to_site_seconds`).
    newest_data_accepted_at: Option<Instant>,
    in_flight_data_accepted_at: Option<Instant>,
    /// New LIDAR or camera data since the last fusion was handed out.
    dem_dirty: bool,
    /// `dem.fusion_clock = "mission"`: the period in frame time, and the period slot of the
    /// newest frame seen.
    mission_period_ns: Option<u64>,
    mission_slot: Option<u64>,
    fusion_period: Duration,
    worker: Option<FusionWorker>,
    in_flight: bool,
    last_dispatch: Option<Instant>,
    /// The newest fused map, or why there is none.
    fused: Option<Arc<Dem>>,
    last_fusion_error: Option<String>,
    /// The hazard assessment after each fusion (None: `hazard.enabled = false`).
    hazard_job: Option<HazardJob>,
    hazard: Result<Arc<HazardSnapshot>, Unavailable>,
    dem_stats: DemStats,
    frames_processed: u64,
    lidar_frames_unplaced: u64,
    last_unplaced_reason: Option<Unavailable>,
    telemetry: Arc<Telemetry>,
}

impl Stages {
    pub fn new(config: &Config) -> Result<Self, ConfigError> {
        let mut dem = RollingDem::new(
            config.rolling_dem_config(),
            config.dem.centre_east_m,
            config.dem.centre_north_m,
        )
        .map_err(|e| ConfigError::Invalid(format!("dem: {e}")))?;
        dem.set_prior(config.prior_dem()?)
            .map_err(|e| ConfigError::Invalid(format!("dem.prior_geotiff: {e}")))?;
        let r = &config.dem.regional;
        let regional = if r.enabled && config.hazard.enabled && config.hazard.egress_m > 0.0 {
            let mut map = RollingDem::new(
                config.regional_dem_config(),
                config.dem.centre_east_m,
                config.dem.centre_north_m,
            )
            .map_err(|e| ConfigError::Invalid(format!("dem.regional: {e}")))?;
            map.set_prior(config.regional_prior_dem()?)
                .map_err(|e| ConfigError::Invalid(format!("dem.regional.prior_geotiff: {e}")))?;
            Some(map)
        } else {
            None
        };
        Ok(Stages {
            estimator: StateEstimator::new(config.estimator_config(), config.sensor_specs())
                .map_err(|e| ConfigError::State(e.to_string()))?,
            dem,
            regional,
            regional_every: u64::from(r.fuse_every.max(1)),
            dispatches: 0,
            newest_data_accepted_at: None,
            in_flight_data_accepted_at: None,
            dem_dirty: false,
            fusion_period: Duration::from_secs_f64(config.dem.fusion_period_s),
            mission_period_ns: (config.dem.fusion_clock == FusionClock::Mission)
                .then(|| ((config.dem.fusion_period_s * 1e9) as u64).max(1)),
            mission_slot: None,
            worker: None,
            in_flight: false,
            last_dispatch: None,
            fused: None,
            last_fusion_error: None,
            hazard_job: config.hazard.enabled.then(|| HazardJob {
                lander: config.hazard.lander.clone(),
                rover: config.hazard.rover.clone(),
                top_k: config.hazard.top_k,
                egress_m: config.hazard.egress_m,
                sun: config.hazard.sun(&config.state),
            }),
            hazard: Err(Unavailable::new(if config.hazard.enabled {
                "no DEM has been fused yet"
            } else {
                "hazard mapping is off (hazard.enabled = false)"
            })),
            dem_stats: DemStats::default(),
            frames_processed: 0,
            lidar_frames_unplaced: 0,
            last_unplaced_reason: None,
            telemetry: Arc::new(Telemetry::new(&config.pipeline.deadlines)),
        })
    }

    /// Gives the regional map an orbital DEM (`pinpointd --demo`: the simulator's), replacing
    /// any configured one. Does nothing when there is no regional map.
    pub fn set_regional_prior(&mut self, prior: PriorDem) -> Result<(), RollingError> {
        match &mut self.regional {
            Some(map) => map.set_prior(Some(prior)),
            None => Ok(()),
        }
    }

    /// The regional map's grid, when there is one.
    pub fn regional_geometry(&self) -> Option<pinpoint_core::terrain::grid::GridGeometry> {
        self.regional.as_ref().and_then(|m| m.geometry().ok())
    }

    /// The stage timings this pipeline records (shared with every snapshot it makes).
    pub fn telemetry(&self) -> &Arc<Telemetry> {
        &self.telemetry
    }

    /// Feeds one frame to the stages that use it.
    pub fn process(&mut self, frame: &Frame) {
        self.process_at(frame, None);
    }

    /// Feeds one frame accepted at ingest at `accepted_at` (for the frame-to-state latency).
    pub fn process_at(&mut self, frame: &Frame, accepted_at: Option<Instant>) {
        if let Some(period) = self.mission_period_ns {
            let slot = frame.header.t_ns / period;
            if self.mission_slot.is_some_and(|s| slot > s) && self.dem_dirty {
                self.fuse_and_wait();
            }
            self.mission_slot = Some(self.mission_slot.map_or(slot, |s| s.max(slot)));
        }
        self.frames_processed += 1;
        let start = Instant::now();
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
        if matches!(frame.payload, Payload::Lidar(_) | Payload::Camera(_)) && accepted_at.is_some()
        {
            self.newest_data_accepted_at = accepted_at;
        }
        match &frame.payload {
            Payload::Lidar(scan) => match self.estimator.pose_body_to_map() {
                Ok(body_to_map) => {
                    let start = Instant::now();
                    let points = lidar_points_map(scan, &body_to_map);
                    let p = body_to_map.translation.vector;
                    // Height above the returns: the zoom-in's altitude.
                    let altitude_m = (!points.is_empty()).then(|| {
                        p.z - points.iter().map(|q| q.z).sum::<f64>() / points.len() as f64
                    });
                    self.follow(p.x, p.y, altitude_m);
                    let added = self.dem.add_points(frame.header.t_ns, &points);
                    self.dem_stats.lidar_outliers_rejected += added.rejected_outliers as u64;
                    if let Some(map) = &mut self.regional {
                        if let Err(e) = map.follow(p.x, p.y, None) {
                            tracing::warn!("the regional map cannot follow the lander: {e}");
                        }
                        map.add_points(frame.header.t_ns, &points);
                    }
                    if added.accepted > 0 {
                        self.dem_dirty = true;
                    }
                    self.telemetry.record(Stage::DemIngest, start.elapsed());
                }
                Err(reason) => {
                    self.lidar_frames_unplaced += 1;
                    self.last_unplaced_reason = Some(reason);
                }
            },
            Payload::Camera(image) => match self.estimator.pose_body_to_map() {
                Ok(body_to_map) => {
                    let start = Instant::now();
                    let p = body_to_map.translation.vector;
                    self.follow(p.x, p.y, None);
                    match self.dem.add_image(
                        frame.header.t_ns,
                        image,
                        &body_to_map,
                        nominal_full_scale_dn(&image.pixels),
                    ) {
                        Ok(covered) => {
                            self.dem_dirty |= covered > 0;
                        }
                        Err(e) => self.camera_unplaced(e.to_string()),
                    }
                    self.telemetry.record(Stage::DemIngest, start.elapsed());
                }
                Err(reason) => self.camera_unplaced(reason.reason),
            },
            _ => {}
        }
    }

    fn camera_unplaced(&mut self, reason: String) {
        self.dem_stats.camera_frames_unplaced += 1;
        self.dem_stats.last_camera_unplaced_reason = Some(reason);
    }

    fn follow(&mut self, east_m: f64, north_m: f64, altitude_m: Option<f64>) {
        match self.dem.follow(east_m, north_m, altitude_m) {
            Ok(m) => {
                self.dem_stats.cell_size_m = self.dem.cell_size_m();
                if m != pinpoint_core::terrain::rolling::Motion::Stayed {
                    self.dem_stats.window_moves += 1;
                }
            }
            Err(e) => tracing::warn!("rolling DEM cannot follow the lander: {e}"),
        }
    }

    /// Collects a finished fusion and hands out the next one when it is due. Returns true when
    /// a fused map (or a fusion failure) arrived, i.e. the next snapshot changes. `now` is the
    /// pipeline's wall clock.
    pub fn poll_fusion(&mut self, now: Instant) -> bool {
        if self.mission_period_ns.is_some() {
            // Fusions run in `process_at`, on frame time.
            return false;
        }
        self.dispatch_fusion(now)
    }

    /// `dem.fusion_clock = "mission"`: fuses the data so far and waits for the outcome.
    fn fuse_and_wait(&mut self) {
        self.last_dispatch = None;
        self.dispatch_fusion(Instant::now());
        if self.in_flight {
            let outcome = self.worker.as_ref().and_then(FusionWorker::wait_result);
            self.in_flight = false;
            match outcome {
                Some(outcome) => self.finish(outcome),
                None => {
                    self.worker = None;
                    self.fail("the fusion thread stopped; restarting it".into());
                }
            }
        }
    }

    fn dispatch_fusion(&mut self, now: Instant) -> bool {
        let mut changed = false;
        if self.in_flight
            && let Some(outcome) = self.worker.as_ref().and_then(FusionWorker::try_result)
        {
            self.in_flight = false;
            self.finish(outcome);
            changed = true;
        }
        let due = self
            .last_dispatch
            .is_none_or(|t| now.duration_since(t) >= self.fusion_period);
        if !(self.dem_dirty && due) {
            return changed;
        }
        if self.in_flight {
            // This slot is skipped; the next one takes the newest data.
            self.dem_stats.fusions_skipped += 1;
            self.last_dispatch = Some(now);
            return changed;
        }
        let inputs = match self.dem.fusion_inputs() {
            Ok(inputs) => inputs,
            Err(RollingError::NoReadings) => {
                // A camera frame before any LIDAR reading: nothing to fuse yet.
                self.dem_dirty = false;
                return changed;
            }
            Err(e) => {
                self.fail(e.to_string());
                self.dem_dirty = false;
                return true;
            }
        };
        if self.worker.is_none() {
            match FusionWorker::start(self.hazard_job.clone()) {
                Ok(w) => self.worker = Some(w),
                Err(e) => {
                    self.fail(format!("cannot start the fusion thread: {e}"));
                    self.last_dispatch = Some(now);
                    return true;
                }
            }
        }
        // The regional map with every n-th fusion (from the first), when it has readings.
        let regional = self
            .regional
            .as_ref()
            .filter(|_| self.dispatches.is_multiple_of(self.regional_every))
            .and_then(|map| match map.fusion_inputs() {
                Ok(inputs) => Some(inputs),
                Err(RollingError::NoReadings) => None,
                Err(e) => {
                    tracing::warn!("the regional map cannot be fused: {e}");
                    None
                }
            });
        let job = FusionJob {
            window: inputs,
            regional,
        };
        if self.worker.as_ref().is_some_and(|w| w.submit(job)) {
            self.dispatches += 1;
            self.in_flight_data_accepted_at = self.newest_data_accepted_at;
            self.in_flight = true;
            self.dem_dirty = false;
            self.last_dispatch = Some(now);
        } else {
            // The thread has gone (a panic in the solver): start a new one next time.
            self.worker = None;
            self.fail("the fusion thread stopped; restarting it".into());
            self.last_dispatch = Some(now);
            changed = true;
        }
        changed
    }

    /// Whether a fusion is running on the worker.
    pub fn fusion_in_flight(&self) -> bool {
        self.in_flight
    }

    fn finish(&mut self, outcome: FusionOutcome) {
        self.telemetry.record(Stage::Fusion, outcome.solve_time);
        if let Some(r) = &outcome.regional {
            let s = &mut self.dem_stats;
            s.last_regional_solve_s = Some(r.solve_time.as_secs_f64());
            match &r.result {
                Ok(fused) => {
                    s.regional_fusions_completed += 1;
                    if let Some(map) = &mut self.regional {
                        map.accept(fused);
                    }
                }
                Err(e) => {
                    s.regional_fusions_failed += 1;
                    tracing::warn!("regional map fusion failed: {e}");
                }
            }
        }
        if let Some(h) = &outcome.hazard {
            self.telemetry.record(Stage::Hazard, h.time);
        }
        let s = &mut self.dem_stats;
        let solve_s = outcome.solve_time.as_secs_f64();
        s.last_solve_s = Some(solve_s);
        s.total_solve_s += solve_s;
        s.max_solve_s = s.max_solve_s.max(solve_s);
        match outcome.result {
            Ok(fused) => {
                s.fusions_completed += 1;
                s.last_iterations = Some(fused.iterations as u64);
                s.last_relative_residual = Some(fused.relative_residual);
                if !fused.converged {
                    s.fusions_not_converged += 1;
                }
                tracing::debug!(
                    iterations = fused.iterations,
                    solve_ms = outcome.solve_time.as_secs_f64() * 1e3,
                    cell_m = fused.geometry.cell_size_m,
                    "DEM fused"
                );
                self.dem.accept(&fused);
                self.fused = Some(Arc::new(fused.to_dem()));
                self.last_fusion_error = None;
            }
            Err(e) => self.fail(e.to_string()),
        }
        if let Some(h) = outcome.hazard {
            let s = &mut self.dem_stats;
            let secs = h.time.as_secs_f64();
            s.last_hazard_s = Some(secs);
            s.max_hazard_s = s.max_hazard_s.max(secs);
            match h.result {
                Ok(assessment) => {
                    s.hazards_completed += 1;
                    if let Some(at) = self.in_flight_data_accepted_at.take() {
                        self.telemetry.frame_to_site(at.elapsed());
                    }
                    self.hazard = Ok(Arc::new(HazardSnapshot {
                        assessment,
                        t_ns: h.t_ns,
                        compute_s: secs,
                    }));
                }
                Err(e) => {
                    s.hazards_failed += 1;
                    tracing::warn!("hazard assessment failed: {e}");
                    self.hazard = Err(Unavailable::new(format!(
                        "the hazard assessment of the newest DEM failed: {e}"
                    )));
                }
            }
        }
    }

    fn fail(&mut self, reason: String) {
        self.dem_stats.fusions_failed += 1;
        tracing::warn!("DEM fusion failed: {reason}");
        self.last_fusion_error = Some(reason);
    }

    /// The DEM the next snapshot serves: the newest fused map, or why there is none.
    fn dem_answer(&self, previous: &Snapshot) -> Result<Arc<Dem>, Unavailable> {
        if let Some(d) = &self.fused {
            return Ok(d.clone());
        }
        if let Some(e) = &self.last_fusion_error {
            return Err(Unavailable::new(format!("the DEM fusion failed: {e}")));
        }
        if self.dem.covered_cells() > 0 {
            return Err(Unavailable::new(
                "LIDAR data is on the map; the first DEM fusion has not finished yet",
            ));
        }
        match (&previous.dem, &self.last_unplaced_reason) {
            (Err(_), Some(reason)) => Err(Unavailable::new(format!(
                "no LIDAR frame has been placed on the map yet: {}",
                reason.reason
            ))),
            _ => previous.dem.clone(),
        }
    }

    /// The next snapshot.
    pub fn snapshot(&mut self, previous: &Snapshot) -> Snapshot {
        Snapshot {
            seq: previous.seq + 1,
            state: self.estimator.state(),
            dem: self.dem_answer(previous),
            dem_stats: self.dem_stats.clone(),
            hazard: self.hazard.clone(),
            frames_processed: self.frames_processed,
            lidar_frames_unplaced: self.lidar_frames_unplaced,
            published_at: Instant::now(),
            telemetry: self.telemetry.clone(),
        }
    }

    pub fn initial_snapshot(&self) -> Snapshot {
        Snapshot {
            telemetry: self.telemetry.clone(),
            ..Snapshot::initial(self.estimator.state())
        }
    }
}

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
        mut stages: Stages,
        ingestor: Arc<Ingestor>,
        snapshots: watch::Sender<Arc<Snapshot>>,
        max_rate_hz: f64,
        shm: ShmOutputs,
        stop: Arc<AtomicBool>,
    ) -> std::io::Result<Self> {
        let min_interval = Duration::from_secs_f64(1.0 / max_rate_hz);
        stages.telemetry().attach_queues(ingestor.shared_queues());
        let handle = std::thread::Builder::new()
            .name("pipeline".into())
            .spawn(move || {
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
                        Duration::from_millis(50)
                    };
                    let frames = ingestor.queues().drain(wait);
                    if let Some(out) = sites_out.as_mut() {
                        out.serve_new_subscribers();
                    }
                    for (frame, accepted_at) in &frames {
                        stages.process_at(frame, Some(*accepted_at));
                    }
                    pending |= !frames.is_empty();
                    pending |= stages.poll_fusion(Instant::now());
                    if pending && last_publish.elapsed() >= min_interval {
                        let previous = snapshots.borrow().clone();
                        let next = Arc::new(stages.snapshot(&previous));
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
    use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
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

    #[test]
    fn with_the_mission_clock_a_fusion_runs_before_the_first_frame_of_the_next_period() {
        let mut config = Config::default();
        config.dem.rows = 64;
        config.dem.cols = 64;
        config.dem.fusion_clock = FusionClock::Mission;
        config.dem.fusion_period_s = 0.5;
        let mut stages = Stages::new(&config).unwrap_or_else(|e| panic!("{e}"));
        let initial = stages.initial_snapshot();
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
        // Level body 100 m above flat ground at 2 m: a square of returns under it.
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
