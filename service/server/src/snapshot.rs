//! The immutable snapshot the pipeline publishes and every query reads.

use std::sync::Arc;
use std::time::Instant;

use pinpoint_core::state::{LanderState, Unavailable};
use pinpoint_core::terrain::cell_mean::Dem;

use crate::api::metrics::Telemetry;

/// What the service knows at one instant. Replaced whole, never mutated.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// Increments with each published snapshot.
    pub seq: u64,
    pub state: LanderState,
    pub dem: Result<Arc<Dem>, Unavailable>,
    /// The rolling DEM's counters and the newest fusion's figures.
    pub dem_stats: DemStats,
    /// Hazard layers and landing sites of the DEM, or why there are none.
    pub hazard: Result<Arc<HazardSnapshot>, Unavailable>,
    /// Frames the pipeline has processed so far.
    pub frames_processed: u64,
    /// LIDAR frames that could not be placed on the map (no pose yet).
    pub lidar_frames_unplaced: u64,
    /// When the pipeline made this snapshot (for `pinpoint_snapshot_age_seconds`).
    pub published_at: Instant,
    /// The live stage timings, deadline misses and queues (shared by every snapshot; read at
    /// scrape time, not frozen with the snapshot).
    pub telemetry: Arc<Telemetry>,
}

/// The rolling DEM's counters (since start) and the newest fusion's figures.
/// The hazard assessment of one fused DEM.
#[derive(Debug, Clone, PartialEq)]
pub struct HazardSnapshot {
    pub assessment: pinpoint_core::hazard::Assessment,
    /// The DEM's newest frame time.
    pub t_ns: u64,
    /// Wall time of the assessment (layers, sites, egress), s.
    pub compute_s: f64,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct DemStats {
    pub fusions_completed: u64,
    /// Fusions due while the previous one was still running (that slot was skipped).
    pub fusions_skipped: u64,
    pub fusions_failed: u64,
    /// Fusions that stopped at the iteration limit above the tolerance.
    pub fusions_not_converged: u64,
    /// Wall time of the newest fusion's solve, s.
    pub last_solve_s: Option<f64>,
    /// Wall time of all fusions' solves, and the longest, s.
    pub total_solve_s: f64,
    pub max_solve_s: f64,
    pub last_iterations: Option<u64>,
    pub last_relative_residual: Option<f64>,
    /// The window's current cell size, m (0 before the first pose).
    pub cell_size_m: f64,
    /// Re-centres and zoom-in rebuilds of the window.
    pub window_moves: u64,
    pub lidar_outliers_rejected: u64,
    /// Camera frames not placed on the window (no pose, no ground elevation yet, bad image).
    pub camera_frames_unplaced: u64,
    pub last_camera_unplaced_reason: Option<String>,
    pub hazards_completed: u64,
    pub hazards_failed: u64,
    pub last_hazard_s: Option<f64>,
    pub max_hazard_s: f64,
    /// Wall time of every hazard assessment so far, s (with its count: the mean).
    pub total_hazard_s: f64,
    /// The regional map (the rover egress's): fusions done and failed, newest solve time, s.
    pub regional_fusions_completed: u64,
    pub regional_fusions_failed: u64,
    pub last_regional_solve_s: Option<f64>,
    /// The newest fusion's parts of frame → site on the terrain thread, s: the age of its
    /// newest data when it was dispatched, the inputs' preparation (the window's export, and
    /// the regional map's on its turns), and taking the outcome in (the map's acceptance and
    /// its DEM) before the sites are published.
    pub last_dispatch_data_age_s: Option<f64>,
    pub last_prepare_s: Option<f64>,
    pub last_accept_s: Option<f64>,
    /// Frames the terrain thread's full inbox could not take (wall fusion clock only).
    pub terrain_frames_dropped: u64,
}

impl Snapshot {
    pub fn initial(state: LanderState) -> Self {
        Snapshot {
            seq: 0,
            state,
            dem: Err(Unavailable::new(
                "no LIDAR frame has been placed on the map yet",
            )),
            dem_stats: DemStats::default(),
            hazard: Err(Unavailable::new("no DEM has been fused yet")),
            frames_processed: 0,
            lidar_frames_unplaced: 0,
            published_at: Instant::now(),
            telemetry: Arc::new(Telemetry::default()),
        }
    }
}
