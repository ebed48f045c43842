//! Prometheus text exposition of the ingest counters and pipeline progress, and the stage
//! telemetry behind it ([`Telemetry`]: per-stage latency histograms and deadline misses, the
//! frame-to-state latency, the live queue depths); and the iceoryx2 publish -> accepted latency
//! the ingest thread records ([`render_ingest`]).
//!
//! Rendered by hand from the service's own counters, like the rest of `/metrics` (no `metrics`
//! facade, no global recorder): the histograms are fixed-bucket atomics shared by the pipeline
//! thread and the scrape, so recording never takes a lock.

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use pinpoint_proto::v1;

use crate::config::StageDeadlines;
use crate::ingest::queues::FrameQueues;
use crate::snapshot::Snapshot;

/// Upper bounds of the latency histograms' buckets, seconds (`+Inf` is implied).
pub const BUCKETS_S: [f64; 20] = [
    1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 0.5,
    1.0, 2.5, 5.0, 10.0, 30.0,
];

/// Upper bounds of `pinpoint_shm_ingest_seconds`, seconds: iceoryx2 publish -> accepted is
/// microseconds (the target p99 is 100 us), so these resolve 5 us to 100 ms.
pub const SHM_INGEST_BUCKETS_S: [f64; 15] = [
    5e-6, 1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 0.1, 1.0,
];

/// Upper bounds of `pinpoint_frame_to_site_seconds`, seconds: fusion plus assessment is a
/// few hundred milliseconds (the target is 150 ms), so these resolve 25 ms steps there.
pub const FRAME_TO_SITE_BUCKETS_S: [f64; 17] = [
    0.01, 0.025, 0.05, 0.075, 0.1, 0.125, 0.15, 0.175, 0.2, 0.25, 0.3, 0.4, 0.5, 0.75, 1.0, 2.5,
    10.0,
];

/// A latency histogram: counts per bucket (not cumulative; the last slot is `+Inf`) and the sum.
#[derive(Debug)]
pub struct Histogram {
    /// Upper bounds, seconds, ascending.
    bounds: &'static [f64],
    /// `bounds.len() + 1` slots.
    buckets: Box<[AtomicU64]>,
    sum_ns: AtomicU64,
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram::with_bounds(&BUCKETS_S)
    }
}

impl Histogram {
    /// A histogram with these bucket upper bounds (seconds, ascending; `+Inf` is implied).
    pub fn with_bounds(bounds: &'static [f64]) -> Self {
        Histogram {
            bounds,
            buckets: (0..=bounds.len()).map(|_| AtomicU64::new(0)).collect(),
            sum_ns: AtomicU64::new(0),
        }
    }

    /// Records one observation. Never blocks.
    pub fn observe(&self, d: Duration) {
        let s = d.as_secs_f64();
        let i = self
            .bounds
            .iter()
            .position(|&b| s <= b)
            .unwrap_or(self.bounds.len());
        if let Some(b) = self.buckets.get(i) {
            b.fetch_add(1, Ordering::Relaxed);
        }
        let ns = u64::try_from(d.as_nanos()).unwrap_or(u64::MAX);
        self.sum_ns.fetch_add(ns, Ordering::Relaxed);
    }

    /// Observations so far.
    pub fn count(&self) -> u64 {
        self.buckets.iter().map(|b| b.load(Ordering::Relaxed)).sum()
    }

    /// The mean observation, s (None before the first).
    pub fn mean_s(&self) -> Option<f64> {
        let n = self.count();
        (n > 0).then(|| self.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9 / n as f64)
    }

    /// Samples `<name>_bucket`, `_sum`, `_count`; `labels` is `key="value",` or empty.
    fn render(&self, out: &mut String, name: &str, labels: &str) {
        let mut cumulative = 0;
        for (i, b) in self.buckets.iter().enumerate() {
            cumulative += b.load(Ordering::Relaxed);
            let le = self
                .bounds
                .get(i)
                .map_or("+Inf".to_owned(), |b| b.to_string());
            let _ = writeln!(out, "{name}_bucket{{{labels}le=\"{le}\"}} {cumulative}");
        }
        let sum = self.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9;
        let labels = labels.trim_end_matches(',');
        let braced = if labels.is_empty() {
            String::new()
        } else {
            format!("{{{labels}}}")
        };
        let _ = writeln!(out, "{name}_sum{braced} {sum}");
        let _ = writeln!(out, "{name}_count{braced} {cumulative}");
    }
}

/// The timed pipeline stages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// `StateEstimator::process` on a non-camera frame.
    State,
    /// `StateEstimator::process` on a camera frame (optical flow runs there).
    Flow,
    /// A LIDAR frame's returns into the rolling DEM and the regional map.
    DemLidar,
    /// A camera frame orthorectified onto the rolling DEM.
    DemCamera,
    /// One MRF fusion on the fusion worker.
    Fusion,
    /// One hazard assessment after a fusion.
    Hazard,
}

impl Stage {
    pub const ALL: [Stage; 6] = [
        Stage::State,
        Stage::Flow,
        Stage::DemLidar,
        Stage::DemCamera,
        Stage::Fusion,
        Stage::Hazard,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Stage::State => "state",
            Stage::Flow => "flow",
            Stage::DemLidar => "dem_lidar",
            Stage::DemCamera => "dem_camera",
            Stage::Fusion => "fusion",
            Stage::Hazard => "hazard",
        }
    }
}

#[derive(Debug)]
struct StageMetric {
    seconds: Histogram,
    deadline: Duration,
    misses: AtomicU64,
    /// Milliseconds since [`Telemetry::started`] of the last miss logged, plus one (0: none).
    last_logged_ms: AtomicU64,
}

/// Stage timings, deadline misses, frame-to-state latency and the queues, shared (`Arc`) by
/// the pipeline thread, which records, and every snapshot, which `/metrics` renders.
#[derive(Debug)]
pub struct Telemetry {
    started: Instant,
    stages: [StageMetric; 6],
    frame_to_state: Histogram,
    frame_to_site: Histogram,
    queues: OnceLock<Arc<FrameQueues>>,
}

impl Default for Telemetry {
    fn default() -> Self {
        Telemetry::new(&StageDeadlines::default())
    }
}

impl Telemetry {
    pub fn new(deadlines: &StageDeadlines) -> Self {
        let ms = |stage| {
            let ms = match stage {
                Stage::State => deadlines.state_ms,
                Stage::Flow => deadlines.flow_ms,
                Stage::DemLidar => deadlines.dem_lidar_ms,
                Stage::DemCamera => deadlines.dem_camera_ms,
                Stage::Fusion => deadlines.fusion_ms,
                Stage::Hazard => deadlines.hazard_ms,
            };
            StageMetric {
                seconds: Histogram::default(),
                deadline: Duration::try_from_secs_f64(ms * 1e-3).unwrap_or(Duration::MAX),
                misses: AtomicU64::new(0),
                last_logged_ms: AtomicU64::new(0),
            }
        };
        Telemetry {
            started: Instant::now(),
            stages: Stage::ALL.map(ms),
            frame_to_state: Histogram::default(),
            frame_to_site: Histogram::with_bounds(&FRAME_TO_SITE_BUCKETS_S),
            queues: OnceLock::new(),
        }
    }

    fn stage(&self, stage: Stage) -> &StageMetric {
        let [state, flow, dem_lidar, dem_camera, fusion, hazard] = &self.stages;
        match stage {
            Stage::State => state,
            Stage::Flow => flow,
            Stage::DemLidar => dem_lidar,
            Stage::DemCamera => dem_camera,
            Stage::Fusion => fusion,
            Stage::Hazard => hazard,
        }
    }

    /// Records one run of `stage`; over its deadline, counts a miss and logs it (at most once
    /// a second per stage). Never blocks.
    pub fn record(&self, stage: Stage, took: Duration) {
        let m = self.stage(stage);
        m.seconds.observe(took);
        if took <= m.deadline {
            return;
        }
        let misses = m.misses.fetch_add(1, Ordering::Relaxed) + 1;
        let now_ms = u64::try_from(self.started.elapsed().as_millis())
            .unwrap_or(u64::MAX - 1)
            .saturating_add(1);
        let last = m.last_logged_ms.load(Ordering::Relaxed);
        if (last == 0 || now_ms.saturating_sub(last) >= 1000)
            && m.last_logged_ms
                .compare_exchange(last, now_ms, Ordering::Relaxed, Ordering::Relaxed)
                .is_ok()
        {
            tracing::warn!(
                stage = stage.as_str(),
                took_ms = took.as_secs_f64() * 1e3,
                deadline_ms = m.deadline.as_secs_f64() * 1e3,
                misses,
                "pipeline stage over its deadline"
            );
        }
    }

    /// Records the time from a frame's acceptance at ingest to the state estimator done with it.
    pub fn frame_to_state(&self, took: Duration) {
        self.frame_to_state.observe(took);
    }

    /// Records the wall time from the acceptance of the newest LIDAR or camera frame a fusion
    /// took to that fusion's landing sites being ready.
    pub fn frame_to_site(&self, took: Duration) {
        self.frame_to_site.observe(took);
    }

    /// Runs of `stage` recorded so far.
    pub fn count(&self, stage: Stage) -> u64 {
        self.stage(stage).seconds.count()
    }

    /// The mean run of `stage`, s (None before the first).
    pub fn mean_s(&self, stage: Stage) -> Option<f64> {
        self.stage(stage).seconds.mean_s()
    }

    /// The deadline of `stage`.
    pub fn deadline(&self, stage: Stage) -> Duration {
        self.stage(stage).deadline
    }

    /// Runs of `stage` over its deadline so far.
    pub fn misses(&self, stage: Stage) -> u64 {
        self.stage(stage).misses.load(Ordering::Relaxed)
    }

    /// The ingest queues whose depths `/metrics` reports (set once, by the pipeline).
    pub fn attach_queues(&self, queues: Arc<FrameQueues>) {
        let _ = self.queues.set(queues);
    }

    fn render(&self, o: &mut String, snapshot_age_s: f64) {
        let name = "pinpoint_stage_seconds";
        family(
            o,
            name,
            "histogram",
            "Wall time of one run of a pipeline stage: state (estimator, non-camera frame), flow \
             (estimator, camera frame), dem_lidar (a LIDAR frame's returns into the rolling DEM and the regional map), dem_camera (a camera frame orthorectified onto the rolling DEM), \
             fusion (MRF solve), hazard (assessment).",
        );
        for stage in Stage::ALL {
            let labels = format!("stage=\"{}\",", stage.as_str());
            self.stage(stage).seconds.render(o, name, &labels);
        }

        let name = "pinpoint_stage_deadline_seconds";
        family(o, name, "gauge", "Configured deadline of a pipeline stage.");
        for stage in Stage::ALL {
            let d = self.stage(stage).deadline.as_secs_f64();
            let _ = writeln!(o, "{name}{{stage=\"{}\"}} {d}", stage.as_str());
        }

        let name = "pinpoint_stage_deadline_misses_total";
        family(
            o,
            name,
            "counter",
            "Runs of a pipeline stage that took longer than its deadline.",
        );
        for stage in Stage::ALL {
            let n = self.misses(stage);
            let _ = writeln!(o, "{name}{{stage=\"{}\"}} {n}", stage.as_str());
        }

        let name = "pinpoint_frame_to_state_seconds";
        family(
            o,
            name,
            "histogram",
            "Wall time from a frame's acceptance at ingest to the state estimator done with it.",
        );
        self.frame_to_state.render(o, name, "");

        let name = "pinpoint_frame_to_site_seconds";
        family(
            o,
            name,
            "histogram",
            "Wall time from the acceptance of the newest LIDAR or camera frame a fusion took to its landing sites being ready.",
        );
        self.frame_to_site.render(o, name, "");

        if let Some(q) = self.queues.get() {
            let name = "pinpoint_queue_depth";
            family(
                o,
                name,
                "gauge",
                "Frames waiting in a sensor's ingest queue for the pipeline.",
            );
            for (id, depth) in q.depths() {
                let _ = writeln!(o, "{name}{{sensor=\"{}\"}} {depth}", escape(&id));
            }
            let name = "pinpoint_queue_capacity";
            family(
                o,
                name,
                "gauge",
                "Frames a sensor's ingest queue holds before dropping the oldest.",
            );
            let _ = writeln!(o, "{name} {}", q.capacity());
        }

        let name = "pinpoint_snapshot_age_seconds";
        family(
            o,
            name,
            "gauge",
            "Wall time since the newest snapshot was published.",
        );
        let _ = writeln!(o, "{name} {snapshot_age_s}");
    }
}

fn escape(label: &str) -> String {
    label
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

fn family(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
}

/// Appends the ingest thread's own metrics: `pinpoint_shm_ingest_seconds`, the time from an
/// iceoryx2 publisher's send (`ShmHeader::publish_mono_ns`) to the frame accepted and queued.
pub fn render_ingest(out: &mut String, shm_ingest: &Histogram) {
    let name = "pinpoint_shm_ingest_seconds";
    family(
        out,
        name,
        "histogram",
        "Time from an iceoryx2 publisher's send (CLOCK_MONOTONIC stamp in the shared-memory \
         header) to the frame accepted and queued by pinpointd. Unstamped samples are not counted.",
    );
    shm_ingest.render(out, name, "");
}

/// Renders `/metrics`. Every name starts with `pinpoint_`.
pub fn render(stats: &v1::Stats, snapshot: &Snapshot) -> String {
    let mut out = String::with_capacity(4096);
    let o = &mut out;

    let name = "pinpoint_frames_accepted_total";
    family(
        o,
        name,
        "counter",
        "Frames accepted, per sensor and transport.",
    );
    for s in &stats.sensors {
        let id = escape(&s.sensor_id);
        for (transport, n) in [("shm", s.accepted_shm), ("grpc", s.accepted_grpc)] {
            let _ = writeln!(o, "{name}{{sensor=\"{id}\",transport=\"{transport}\"}} {n}");
        }
    }

    let name = "pinpoint_frames_rejected_total";
    family(
        o,
        name,
        "counter",
        "Frames rejected, per sensor and reason.",
    );
    for s in &stats.sensors {
        let id = escape(&s.sensor_id);
        for r in &s.rejected {
            let reason = escape(&r.reason);
            let _ = writeln!(
                o,
                "{name}{{sensor=\"{id}\",reason=\"{reason}\"}} {}",
                r.count
            );
        }
    }

    let name = "pinpoint_queue_dropped_total";
    family(
        o,
        name,
        "counter",
        "Accepted frames dropped from a full per-sensor queue (oldest first).",
    );
    for s in &stats.sensors {
        let _ = writeln!(
            o,
            "{name}{{sensor=\"{}\"}} {}",
            escape(&s.sensor_id),
            s.queue_dropped
        );
    }

    let name = "pinpoint_frames_lost_total";
    family(
        o,
        name,
        "counter",
        "Frames that never reached the service (e.g. an iceoryx2 subscriber buffer overflow), \
         per sensor, from gaps in the frames' seq.",
    );
    for s in &stats.sensors {
        let _ = writeln!(
            o,
            "{name}{{sensor=\"{}\"}} {}",
            escape(&s.sensor_id),
            s.lost
        );
    }

    let name = "pinpoint_last_frame_t_seconds";
    family(
        o,
        name,
        "gauge",
        "Mission time of the newest accepted frame, per sensor, seconds.",
    );
    for s in &stats.sensors {
        if let Some(t) = s.last_t_ns {
            let _ = writeln!(
                o,
                "{name}{{sensor=\"{}\"}} {}",
                escape(&s.sensor_id),
                t as f64 * 1e-9
            );
        }
    }

    let name = "pinpoint_last_frame_age_seconds";
    family(
        o,
        name,
        "gauge",
        "Service-clock seconds since the newest accepted frame, per sensor.",
    );
    for s in &stats.sensors {
        if let Some(a) = s.last_frame_age_s {
            let _ = writeln!(o, "{name}{{sensor=\"{}\"}} {a}", escape(&s.sensor_id));
        }
    }

    for (name, kind, help, value) in [
        (
            "pinpoint_snapshots_published_total",
            "counter",
            "Snapshots published by the pipeline.",
            snapshot.seq as f64,
        ),
        (
            "pinpoint_frames_processed_total",
            "counter",
            "Frames processed by the pipeline stages.",
            snapshot.frames_processed as f64,
        ),
        (
            "pinpoint_lidar_frames_unplaced_total",
            "counter",
            "LIDAR frames that could not be placed on the map for lack of a pose.",
            snapshot.lidar_frames_unplaced as f64,
        ),
        (
            "pinpoint_dem_fusions_total",
            "counter",
            "DEM fusions completed by the fusion worker.",
            snapshot.dem_stats.fusions_completed as f64,
        ),
        (
            "pinpoint_dem_fusions_skipped_total",
            "counter",
            "DEM fusions due while the previous one was still running (skipped).",
            snapshot.dem_stats.fusions_skipped as f64,
        ),
        (
            "pinpoint_dem_window_moves_total",
            "counter",
            "Times the rolling DEM window moved with the lander (shifted by whole cells or rebuilt at a new cell size).",
            snapshot.dem_stats.window_moves as f64,
        ),
        (
            "pinpoint_terrain_frames_dropped_total",
            "counter",
            "LIDAR and camera frames the terrain thread's full inbox could not take (dropped).",
            snapshot.dem_stats.terrain_frames_dropped as f64,
        ),
        (
            "pinpoint_regional_fusions_total",
            "counter",
            "Fusions of the regional map (the rover egress's) completed.",
            snapshot.dem_stats.regional_fusions_completed as f64,
        ),
        (
            "pinpoint_regional_fusions_failed_total",
            "counter",
            "Fusions of the regional map that failed.",
            snapshot.dem_stats.regional_fusions_failed as f64,
        ),
        (
            "pinpoint_regional_fusion_last_seconds",
            "gauge",
            "Wall time of the newest regional map fusion's solve (NaN before the first).",
            snapshot.dem_stats.last_regional_solve_s.unwrap_or(f64::NAN),
        ),
        (
            "pinpoint_dem_fusions_failed_total",
            "counter",
            "DEM fusions that failed.",
            snapshot.dem_stats.fusions_failed as f64,
        ),
        (
            "pinpoint_dem_fusion_last_seconds",
            "gauge",
            "Wall time of the newest DEM fusion's solve (NaN before the first).",
            snapshot.dem_stats.last_solve_s.unwrap_or(f64::NAN),
        ),
        (
            "pinpoint_dem_fusion_seconds_total",
            "counter",
            "Wall time of all DEM fusions' solves.",
            snapshot.dem_stats.total_solve_s,
        ),
        (
            "pinpoint_dem_fusion_max_seconds",
            "gauge",
            "Wall time of the longest DEM fusion's solve so far.",
            snapshot.dem_stats.max_solve_s,
        ),
        (
            "pinpoint_dem_fusion_last_iterations",
            "gauge",
            "CG iterations of the newest DEM fusion (NaN before the first).",
            snapshot
                .dem_stats
                .last_iterations
                .map_or(f64::NAN, |i| i as f64),
        ),
        (
            "pinpoint_dem_cell_size_meters",
            "gauge",
            "Cell size of the rolling DEM window (zoom-in level).",
            snapshot.dem_stats.cell_size_m,
        ),
        (
            "pinpoint_lidar_outliers_rejected_total",
            "counter",
            "LIDAR returns rejected as outliers of their DEM cell.",
            snapshot.dem_stats.lidar_outliers_rejected as f64,
        ),
        (
            "pinpoint_camera_frames_unplaced_total",
            "counter",
            "Camera frames not placed on the DEM window (no pose or ground yet, bad image).",
            snapshot.dem_stats.camera_frames_unplaced as f64,
        ),
        (
            "pinpoint_hazard_assessments_total",
            "counter",
            "Hazard assessments (layers, sites, egress) completed after a fusion.",
            snapshot.dem_stats.hazards_completed as f64,
        ),
        (
            "pinpoint_hazard_assessments_failed_total",
            "counter",
            "Hazard assessments that failed.",
            snapshot.dem_stats.hazards_failed as f64,
        ),
        (
            "pinpoint_hazard_last_seconds",
            "gauge",
            "Wall time of the newest hazard assessment (NaN before the first).",
            snapshot.dem_stats.last_hazard_s.unwrap_or(f64::NAN),
        ),
        (
            "pinpoint_dem_fusion_data_age_at_dispatch_seconds",
            "gauge",
            "Age of the newest data in the newest fusion when it was dispatched (part of frame to site; NaN before the first).",
            snapshot
                .dem_stats
                .last_dispatch_data_age_s
                .unwrap_or(f64::NAN),
        ),
        (
            "pinpoint_dem_fusion_prepare_last_seconds",
            "gauge",
            "Terrain-thread time to prepare the newest fusion's inputs (part of frame to site; NaN before the first).",
            snapshot.dem_stats.last_prepare_s.unwrap_or(f64::NAN),
        ),
        (
            "pinpoint_dem_fusion_accept_last_seconds",
            "gauge",
            "Terrain-thread time to take the newest fusion's outcome in before its sites are published (part of frame to site; NaN before the first).",
            snapshot.dem_stats.last_accept_s.unwrap_or(f64::NAN),
        ),
        (
            "pinpoint_hazard_max_seconds",
            "gauge",
            "Wall time of the longest hazard assessment so far.",
            snapshot.dem_stats.max_hazard_s,
        ),
        (
            "pinpoint_landing_sites",
            "gauge",
            "Ranked landing sites with a feasible egress on the newest DEM.",
            snapshot
                .hazard
                .as_ref()
                .map_or(0.0, |h| h.assessment.selection.sites.len() as f64),
        ),
        (
            "pinpoint_uptime_seconds",
            "gauge",
            "Seconds since the service started.",
            stats.uptime_s,
        ),
    ] {
        family(o, name, kind, help);
        let _ = writeln!(o, "{name} {value}");
    }
    let age_s = snapshot.published_at.elapsed().as_secs_f64();
    snapshot.telemetry.render(o, age_s);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use pinpoint_core::state::LanderState;

    #[test]
    fn every_sample_follows_its_type_line() {
        let stats = v1::Stats {
            sensors: vec![v1::SensorStats {
                sensor_id: "imu0".into(),
                accepted_shm: 3,
                rejected: vec![v1::RejectionCount {
                    reason: "not_finite".into(),
                    count: 2,
                }],
                last_t_ns: Some(1_500_000_000),
                lost: 4,
                ..Default::default()
            }],
            ..Default::default()
        };
        let snapshot = Snapshot::initial(LanderState::empty("x", vec![]));
        snapshot
            .telemetry
            .attach_queues(Arc::new(FrameQueues::with_sensors(4, ["imu0"])));
        snapshot
            .telemetry
            .record(Stage::State, Duration::from_micros(30));
        snapshot
            .telemetry
            .record(Stage::Fusion, Duration::from_secs(2));
        let mut text = render(&stats, &snapshot);
        let shm_ingest = Histogram::with_bounds(&SHM_INGEST_BUCKETS_S);
        shm_ingest.observe(Duration::from_micros(7));
        shm_ingest.observe(Duration::from_micros(70));
        shm_ingest.observe(Duration::from_secs(3));
        render_ingest(&mut text, &shm_ingest);
        assert!(text.contains("pinpoint_shm_ingest_seconds_bucket{le=\"0.000005\"} 0"));
        assert!(text.contains("pinpoint_shm_ingest_seconds_bucket{le=\"0.00001\"} 1"));
        assert!(text.contains("pinpoint_shm_ingest_seconds_bucket{le=\"0.0001\"} 2"));
        assert!(text.contains("pinpoint_shm_ingest_seconds_bucket{le=\"1\"} 2"));
        assert!(text.contains("pinpoint_shm_ingest_seconds_bucket{le=\"+Inf\"} 3"));
        assert!(text.contains("pinpoint_shm_ingest_seconds_count 3"));
        assert!(text.contains("pinpoint_frames_lost_total{sensor=\"imu0\"} 4"));
        assert!(text.contains("pinpoint_stage_seconds_bucket{stage=\"state\",le=\"0.00005\"} 1"));
        assert!(text.contains("pinpoint_stage_seconds_bucket{stage=\"state\",le=\"+Inf\"} 1"));
        assert!(text.contains("pinpoint_stage_seconds_count{stage=\"fusion\"} 1"));
        assert!(text.contains("pinpoint_stage_seconds_sum{stage=\"fusion\"} 2"));
        assert!(text.contains("pinpoint_stage_deadline_misses_total{stage=\"fusion\"} 1"));
        assert!(text.contains("pinpoint_stage_deadline_misses_total{stage=\"state\"} 0"));
        assert!(text.contains("pinpoint_frame_to_state_seconds_count 0"));
        assert!(text.contains("pinpoint_queue_depth{sensor=\"imu0\"} 0"));
        assert!(text.contains("pinpoint_queue_capacity 4"));
        assert!(text.contains("pinpoint_snapshot_age_seconds "));
        assert!(
            text.contains("pinpoint_frames_accepted_total{sensor=\"imu0\",transport=\"shm\"} 3")
        );
        assert!(
            text.contains(
                "pinpoint_frames_rejected_total{sensor=\"imu0\",reason=\"not_finite\"} 2"
            )
        );
        assert!(text.contains("pinpoint_last_frame_t_seconds{sensor=\"imu0\"} 1.5"));
        let mut typed = std::collections::HashSet::new();
        for line in text.lines() {
            if let Some(rest) = line.strip_prefix("# TYPE ") {
                let name = rest.split(' ').next().unwrap_or_default();
                assert!(typed.insert(name.to_owned()), "two TYPE lines for {name}");
            } else if !line.starts_with('#') {
                let name = line.split(['{', ' ']).next().unwrap_or_default();
                assert!(name.starts_with("pinpoint_"), "{line}");
                let family = ["_bucket", "_sum", "_count"]
                    .iter()
                    .find_map(|suffix| name.strip_suffix(suffix).filter(|f| typed.contains(*f)))
                    .unwrap_or(name);
                assert!(typed.contains(family), "sample before its TYPE: {line}");
            }
        }
    }
}
