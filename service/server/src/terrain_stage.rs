//! The terrain stage: the rolling DEM ([`RollingDem`]: LIDAR returns placed with the
//! estimator's filtered pose, camera frames orthorectified onto the window with the pose at the
//! frame, the window following the lander and refined as it descends), the regional map the
//! rover egress is planned on, and the fusion worker ([`FusionWorker`]) with its hazard
//! assessment.
//!
//! It runs on its own thread ("terrain", see [`crate::pipeline`]), fed each LIDAR and camera
//! frame with the pose the state estimator had for it, and the time of every other frame (for
//! the mission fusion clock). So the orthorectification of a camera frame or a burst of LIDAR
//! returns never delays the state estimator. What it knows goes into each snapshot as a
//! [`TerrainView`].

use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::Isometry3;

use pinpoint_core::frame::{Frame, Payload};
use pinpoint_core::state::Unavailable;
use pinpoint_core::terrain::cell_mean::Dem;
use pinpoint_core::terrain::registration::{lidar_points_map, nominal_full_scale_dn};
use pinpoint_core::terrain::rolling::{PriorDem, RollingDem, RollingError};

use crate::api::metrics::{Stage, Telemetry};
use crate::config::{Config, ConfigError, FusionClock};
use crate::fusion::{FusionJob, FusionOutcome, FusionWorker, HAZARD_THREADS, HazardJob};
use crate::snapshot::{DemStats, HazardSnapshot};

/// The longest a due fusion waits for a fresh LIDAR or camera frame, in fusion periods, and at
/// most (a long period must not hold stale data for long), s.
const FUSION_HOLD_PERIODS: f64 = 0.25;
const FUSION_HOLD_MAX_S: f64 = 0.25;

/// What the terrain stage contributes to a snapshot.
#[derive(Debug, Clone)]
pub struct TerrainView {
    pub dem: Result<Arc<Dem>, Unavailable>,
    pub dem_stats: DemStats,
    pub hazard: Result<Arc<HazardSnapshot>, Unavailable>,
    pub lidar_frames_unplaced: u64,
}

/// The DEM, the regional map, the fusion worker and the hazard assessment.
#[derive(Debug)]
pub struct TerrainStage {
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
    /// How long a due fusion may wait for fresh data (see [`Self::dispatch_fusion`]).
    fusion_hold: Duration,
    worker: Option<FusionWorker>,
    in_flight: bool,
    last_dispatch: Option<Instant>,
    /// The newest fused map, or why there is none.
    fused: Option<Arc<Dem>>,
    last_fusion_error: Option<String>,
    /// The hazard assessment after each fusion (None: `hazard.enabled = false`).
    hazard_job: Option<HazardJob>,
    /// The fusion worker's pool (the solver's threads, at least the assessment's).
    worker_threads: usize,
    hazard: Result<Arc<HazardSnapshot>, Unavailable>,
    dem_stats: DemStats,
    lidar_frames_unplaced: u64,
    last_unplaced_reason: Option<Unavailable>,
    telemetry: Arc<Telemetry>,
}

impl TerrainStage {
    pub fn new(config: &Config, telemetry: Arc<Telemetry>) -> Result<Self, ConfigError> {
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
        let hazard_job = config.hazard.enabled.then(|| HazardJob {
            lander: config.hazard.lander.clone(),
            rover: config.hazard.rover.clone(),
            top_k: config.hazard.top_k,
            egress_m: config.hazard.egress_m,
            sun: config.hazard.sun(&config.state),
        });
        // Started now rather than at the first fusion, so that its start (and its heap's
        // page faults, `fusion::PREFAULT_BYTES`) is not on the first fusion's frame -> site.
        // If it cannot start, the first dispatch tries again and reports why.
        let worker_threads = config.dem.fusion_threads.max(HAZARD_THREADS);
        let worker = match FusionWorker::start(hazard_job.clone(), worker_threads) {
            Ok(w) => Some(w),
            Err(e) => {
                tracing::warn!("cannot start the fusion thread yet: {e}");
                None
            }
        };
        Ok(TerrainStage {
            dem,
            regional,
            regional_every: u64::from(r.fuse_every.max(1)),
            dispatches: 0,
            newest_data_accepted_at: None,
            in_flight_data_accepted_at: None,
            dem_dirty: false,
            fusion_period: Duration::from_secs_f64(config.dem.fusion_period_s),
            fusion_hold: Duration::from_secs_f64(
                (config.dem.fusion_period_s * FUSION_HOLD_PERIODS).min(FUSION_HOLD_MAX_S),
            ),
            mission_period_ns: (config.dem.fusion_clock == FusionClock::Mission)
                .then(|| ((config.dem.fusion_period_s * 1e9) as u64).max(1)),
            mission_slot: None,
            worker,
            in_flight: false,
            last_dispatch: None,
            fused: None,
            last_fusion_error: None,
            hazard_job,
            worker_threads,
            hazard: Err(Unavailable::new(if config.hazard.enabled {
                "no DEM has been fused yet"
            } else {
                "hazard mapping is off (hazard.enabled = false)"
            })),
            dem_stats: DemStats::default(),
            lidar_frames_unplaced: 0,
            last_unplaced_reason: None,
            telemetry,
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

    /// Fuses the regional map from its prior alone, ahead of the first frame, when it has one
    /// (an orbital DEM): the first fusions' egress is then planned on that map at once. The
    /// first fusion would otherwise solve it beside its own window, on the frame -> site path
    /// (the two shared the cores: 112-135 ms where the next fusions took 78-84). Nothing is
    /// sent without a prior, and a map that cannot be fused is only logged: the first fusion
    /// then fuses it as before.
    pub fn fuse_regional_prior(&mut self) {
        let Some(map) = &self.regional else {
            return;
        };
        let inputs = match map.prior_fusion_inputs() {
            Ok(inputs) => inputs,
            Err(RollingError::NoReadings) => return,
            Err(e) => {
                tracing::warn!("the regional map's prior cannot be fused: {e}");
                return;
            }
        };
        let job = FusionJob {
            window: None,
            regional: Some(inputs),
        };
        if !self.worker.as_ref().is_some_and(|w| w.submit(job)) {
            tracing::warn!("the fusion thread did not take the regional map's prior");
        }
    }

    /// The regional map's grid, when there is one.
    pub fn regional_geometry(&self) -> Option<pinpoint_core::terrain::grid::GridGeometry> {
        self.regional.as_ref().and_then(|m| m.geometry().ok())
    }

    /// Whether fusions follow the mission clock (`dem.fusion_clock = "mission"`).
    pub fn mission_clock(&self) -> bool {
        self.mission_period_ns.is_some()
    }

    /// Takes one frame: LIDAR and camera frames go onto the maps with `pose` (the estimator's
    /// body -> map pose at the frame, or why there is none); every frame advances the mission
    /// fusion clock. `accepted_at`: when ingest accepted it (for the frame-to-site latency).
    pub fn ingest(
        &mut self,
        frame: &Frame,
        pose: Option<Result<Isometry3<f64>, Unavailable>>,
        accepted_at: Option<Instant>,
    ) {
        if let Some(period) = self.mission_period_ns {
            let slot = frame.header.t_ns / period;
            if self.mission_slot.is_some_and(|s| slot > s) && self.dem_dirty {
                self.fuse_and_wait();
            }
            self.mission_slot = Some(self.mission_slot.map_or(slot, |s| s.max(slot)));
        }
        let Some(pose) = pose else {
            return;
        };
        let pose = pose.as_ref().map_err(Clone::clone);
        if matches!(frame.payload, Payload::Lidar(_) | Payload::Camera(_)) && accepted_at.is_some()
        {
            self.newest_data_accepted_at = accepted_at;
        }
        match &frame.payload {
            Payload::Lidar(scan) => match pose {
                Ok(body_to_map) => {
                    let start = Instant::now();
                    let points = lidar_points_map(scan, body_to_map);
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
                    self.telemetry.record(Stage::DemLidar, start.elapsed());
                }
                Err(reason) => {
                    self.lidar_frames_unplaced += 1;
                    self.last_unplaced_reason = Some(reason);
                }
            },
            Payload::Camera(image) => match pose {
                Ok(body_to_map) => {
                    let start = Instant::now();
                    let p = body_to_map.translation.vector;
                    self.follow(p.x, p.y, None);
                    match self.dem.add_image(
                        frame.header.t_ns,
                        image,
                        body_to_map,
                        nominal_full_scale_dn(&image.pixels),
                    ) {
                        Ok(covered) => {
                            self.dem_dirty |= covered > 0;
                        }
                        Err(e) => self.camera_unplaced(e.to_string()),
                    }
                    self.telemetry.record(Stage::DemCamera, start.elapsed());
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
        let due_at = self.last_dispatch.map(|t| t + self.fusion_period);
        if !(self.dem_dirty && due_at.is_none_or(|d| now >= d)) {
            return changed;
        }
        // Phase lock: a slot's fusion waits (at most `fusion_hold`) for the first LIDAR or
        // camera frame after the slot opens, so that it fuses data fresh rather than up to a
        // frame period old, which would add to frame -> site. The slots keep their cadence.
        if let Some(d) = due_at
            && self.newest_data_accepted_at.is_some_and(|t| t < d)
            && now < d + self.fusion_hold
        {
            return changed;
        }
        // The slot's own time, unless the stage fell a whole period behind.
        let slot = due_at
            .filter(|d| now.duration_since(*d) < self.fusion_period)
            .unwrap_or(now);
        if self.in_flight {
            // This slot is skipped; the next one takes the newest data.
            self.dem_stats.fusions_skipped += 1;
            self.last_dispatch = Some(slot);
            return changed;
        }
        let prepare_start = Instant::now();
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
            match FusionWorker::start(self.hazard_job.clone(), self.worker_threads) {
                Ok(w) => self.worker = Some(w),
                Err(e) => {
                    self.fail(format!("cannot start the fusion thread: {e}"));
                    self.last_dispatch = Some(slot);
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
            window: Some(inputs),
            regional,
        };
        let prepare_s = prepare_start.elapsed().as_secs_f64();
        if self.worker.as_ref().is_some_and(|w| w.submit(job)) {
            let s = &mut self.dem_stats;
            s.last_prepare_s = Some(prepare_s);
            s.last_dispatch_data_age_s = self
                .newest_data_accepted_at
                .map(|t| prepare_start.saturating_duration_since(t).as_secs_f64());
            self.dispatches += 1;
            self.in_flight_data_accepted_at = self.newest_data_accepted_at;
            self.in_flight = true;
            self.dem_dirty = false;
            self.last_dispatch = Some(slot);
        } else {
            // The thread has gone (a panic in the solver): start a new one next time.
            self.worker = None;
            self.fail("the fusion thread stopped; restarting it".into());
            self.last_dispatch = Some(slot);
            changed = true;
        }
        changed
    }

    /// Whether a fusion is running on the worker.
    pub fn fusion_in_flight(&self) -> bool {
        self.in_flight
    }

    fn finish(&mut self, outcome: FusionOutcome) {
        let accept_start = Instant::now();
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
            s.total_hazard_s += secs;
            match h.result {
                Ok(assessment) => {
                    s.hazards_completed += 1;
                    s.last_accept_s = Some(accept_start.elapsed().as_secs_f64());
                    if let Some(at) = self.in_flight_data_accepted_at.take() {
                        let frame_to_site = at.elapsed();
                        self.telemetry.frame_to_site(frame_to_site);
                        tracing::debug!(
                            frame_to_site_ms = frame_to_site.as_secs_f64() * 1e3,
                            data_age_ms = s.last_dispatch_data_age_s.unwrap_or(f64::NAN) * 1e3,
                            prepare_ms = s.last_prepare_s.unwrap_or(f64::NAN) * 1e3,
                            solve_ms = solve_s * 1e3,
                            hazard_ms = secs * 1e3,
                            egress_checks = assessment.egress_checks,
                            egress_kept = h.egress_kept,
                            "sites ready"
                        );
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
    fn dem_answer(
        &self,
        previous: &Result<Arc<Dem>, Unavailable>,
    ) -> Result<Arc<Dem>, Unavailable> {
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
        match (previous, &self.last_unplaced_reason) {
            (Err(_), Some(reason)) => Err(Unavailable::new(format!(
                "no LIDAR frame has been placed on the map yet: {}",
                reason.reason
            ))),
            _ => previous.clone(),
        }
    }

    /// What the next snapshot shows; `previous` is the DEM answer the last one served.
    pub fn view(&self, previous: &Result<Arc<Dem>, Unavailable>) -> TerrainView {
        TerrainView {
            dem: self.dem_answer(previous),
            dem_stats: self.dem_stats.clone(),
            hazard: self.hazard.clone(),
            lidar_frames_unplaced: self.lidar_frames_unplaced,
        }
    }
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3};
    use pinpoint_core::frame::{FrameHeader, LidarData, LidarScan};
    use pinpoint_core::sensor::SensorId;

    /// A LIDAR frame of 400 returns from 100 m above flat ground at 2 m.
    fn lidar(t_ns: u64) -> Frame {
        let points: Vec<Point3<f32>> = (0..400)
            .map(|i| Point3::new((i % 20) as f32 - 10.0, (i / 20) as f32 - 10.0, -98.0))
            .collect();
        Frame {
            header: FrameHeader {
                t_ns,
                sensor_id: SensorId::new("lidar0").unwrap_or_else(|e| panic!("{e}")),
                seq: t_ns,
            },
            payload: Payload::Lidar(LidarScan {
                extrinsics: Isometry3::identity(),
                data: LidarData::Points(points),
            }),
        }
    }

    fn pose() -> Option<Result<Isometry3<f64>, Unavailable>> {
        Some(Ok(Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 100.0),
            nalgebra::UnitQuaternion::identity(),
        )))
    }

    /// Polls at `now` until the fusion in flight is back.
    fn finish_in_flight(stage: &mut TerrainStage, now: Instant) {
        let start = Instant::now();
        while stage.fusion_in_flight() {
            stage.poll_fusion(now);
            assert!(start.elapsed() < Duration::from_secs(30), "no fused map");
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    #[test]
    fn a_due_fusion_waits_for_fresh_data_and_keeps_its_cadence() {
        let mut config = Config::default();
        config.dem.rows = 64;
        config.dem.cols = 64;
        config.dem.fusion_period_s = 0.5;
        let telemetry = Arc::new(Telemetry::new(&config.pipeline.deadlines));
        let mut stage = TerrainStage::new(&config, telemetry).unwrap_or_else(|e| panic!("{e}"));
        let t0 = Instant::now();
        let at = |s: f64| t0 + Duration::from_secs_f64(s);
        stage.ingest(&lidar(1), pose(), Some(t0));
        // The first fusion goes at once.
        stage.poll_fusion(t0);
        assert_eq!(stage.dispatches, 1);
        finish_in_flight(&mut stage, at(0.1));
        // Data from before the next slot opens (at 0.5 s): due, but it waits for fresh data.
        stage.ingest(&lidar(2), pose(), Some(at(0.3)));
        stage.poll_fusion(at(0.5));
        stage.poll_fusion(at(0.6));
        assert_eq!(stage.dispatches, 1, "held for fresh data");
        // A frame after the slot opened goes out with everything before it.
        stage.ingest(&lidar(3), pose(), Some(at(0.61)));
        stage.poll_fusion(at(0.61));
        assert_eq!(stage.dispatches, 2);
        assert!(
            stage
                .dem_stats
                .last_dispatch_data_age_s
                .is_some_and(|a| a < 0.1),
            "{:?}",
            stage.dem_stats.last_dispatch_data_age_s
        );
        finish_in_flight(&mut stage, at(0.7));
        // The slots keep their cadence: the next one opens at 1.0 s, not 0.61 + 0.5 s. With no
        // fresh frame it goes once the hold (a quarter period) is over.
        stage.ingest(&lidar(4), pose(), Some(at(0.8)));
        stage.poll_fusion(at(1.0));
        stage.poll_fusion(at(1.1));
        assert_eq!(stage.dispatches, 2, "held");
        stage.poll_fusion(at(1.13));
        assert_eq!(stage.dispatches, 3, "the hold is over");
        finish_in_flight(&mut stage, at(1.3));
        // A frame without an acceptance time leaves the newest one as it was: the slot at
        // 1.5 s waits out its hold.
        stage.ingest(&lidar(5), pose(), None);
        stage.poll_fusion(at(1.5));
        assert_eq!(stage.dispatches, 3);
        stage.poll_fusion(at(1.63));
        assert_eq!(stage.dispatches, 4);
    }
}
