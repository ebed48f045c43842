//! The service configuration: TOML (`--config FILE`, unknown keys rejected), defaults equal to
//! `deploy/config/pinpoint.toml`, flags on top.

use std::net::SocketAddr;
use std::path::Path;

use serde::{Deserialize, Serialize};

use pinpoint_core::sensor::{SensorId, SensorKind};
use pinpoint_core::state::SensorSpec;
use pinpoint_core::terrain::GridGeometry;
use pinpoint_core::terrain::fusion::PaperParams;
use pinpoint_core::terrain::rolling::RollingDemConfig;
use pinpoint_proto::convert::GateConfig;

/// Everything pinpointd can be told.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub server: ServerConfig,
    pub ingest: IngestConfig,
    pub pipeline: PipelineConfig,
    pub dem: DemConfig,
    pub hazard: HazardConfig,
    pub state: StateConfig,
    /// The sensors frames are accepted from. Frames from any other id are rejected.
    pub sensors: Vec<SensorConfig>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    pub grpc_listen: SocketAddr,
    pub http_listen: SocketAddr,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IngestConfig {
    /// Subscribe to the iceoryx2 topics.
    pub shm_enabled: bool,
    /// iceoryx2 service names are `<shm_prefix>/pinpoint/v1/<topic>` (no prefix when empty).
    pub shm_prefix: String,
    /// Frames held per sensor between ingest and the pipeline; the oldest is dropped (and
    /// counted) when full.
    pub queue_capacity: usize,
    /// Largest frame accepted, bytes (encoded protobuf, or shared-memory payload).
    pub max_frame_bytes: usize,
    /// How far a sensor's t_ns may step back before a frame is rejected, ns.
    pub time_tolerance_ns: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    /// Most snapshots published per second (queries read the newest).
    pub snapshot_max_rate_hz: f64,
    /// Publish each snapshot's lander state on the iceoryx2 topic
    /// `<ingest.shm_prefix>/pinpoint/v1/state`.
    pub shm_state_topic: bool,
    /// Publish the landing-site answer (ranked sites with the best one's egress path, or why
    /// there is none) on the iceoryx2 topic `<ingest.shm_prefix>/pinpoint/v1/sites`, each
    /// time it changes.
    pub shm_sites_topic: bool,
    /// Keep every CPU out of its idle state while pinpointd runs (one SCHED_IDLE spinner per
    /// CPU; see `threads::KeepAwake`), so that a woken ingest or pipeline thread runs at once.
    /// On a virtual machine a halted vCPU takes 30-300 us to wake; the price is that the CPUs
    /// never sleep (power). `false` lets idle CPUs sleep. Under a CPU quota no spinner starts.
    pub keep_cores_awake: bool,
    /// Per-stage deadlines (`[pipeline.deadlines]`): a stage that takes longer is counted in
    /// `pinpoint_stage_deadline_misses_total` and logged (at most once a second per stage);
    /// nothing is stopped or dropped.
    pub deadlines: StageDeadlines,
}

/// Per-stage deadlines, milliseconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StageDeadlines {
    /// The state estimator on one non-camera frame.
    pub state_ms: f64,
    /// The state estimator on one camera frame (optical flow runs there).
    pub flow_ms: f64,
    /// One LIDAR frame's returns into the rolling DEM and the regional map.
    pub dem_lidar_ms: f64,
    /// One camera frame orthorectified onto the rolling DEM.
    pub dem_camera_ms: f64,
    /// One DEM fusion (MRF solve) on the fusion worker.
    pub fusion_ms: f64,
    /// One hazard assessment (layers, sites, egress) after a fusion.
    pub hazard_ms: f64,
}

impl Default for StageDeadlines {
    fn default() -> Self {
        StageDeadlines {
            state_ms: 1.0,
            flow_ms: 50.0,
            dem_lidar_ms: 5.0,
            dem_camera_ms: 25.0,
            fusion_ms: 500.0,
            hazard_ms: 1000.0,
        }
    }
}

impl StageDeadlines {
    fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("state_ms", self.state_ms),
            ("flow_ms", self.flow_ms),
            ("dem_lidar_ms", self.dem_lidar_ms),
            ("dem_camera_ms", self.dem_camera_ms),
            ("fusion_ms", self.fusion_ms),
            ("hazard_ms", self.hazard_ms),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("pipeline.deadlines.{name} must be > 0 (got {v})"));
            }
        }
        Ok(())
    }
}

/// Sensor noise and the sun, for the state estimator (the filters' IMU models are those of
/// `pinpoint_core::state::EstimatorConfig::default`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StateConfig {
    /// Sun azimuth, degrees from map east toward north.
    pub sun_azimuth_deg: f64,
    /// Sun elevation above the map east-north plane, degrees.
    pub sun_elevation_deg: f64,
    /// 1-sigma of the sun sensor, rad.
    pub sun_sensor_sigma_rad: f64,
    /// 1-sigma of one Doppler shift, Hz.
    pub doppler_shift_sigma_hz: f64,
    /// 1-sigma of one altimeter slant range, m.
    pub altimeter_range_sigma_m: f64,
    /// Optical flow on camera frames (`[state.flow]`).
    pub flow: FlowSettings,
}

/// Optical flow on camera frames: a second source of velocity and time to contact
/// (`pinpoint_core::state::flow`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlowSettings {
    pub enabled: bool,
    /// Points tracked: a grid this many pixels apart.
    pub grid_step_px: usize,
    /// Lucas-Kanade window side, pixels.
    pub window_px: usize,
    /// Pyramid levels, the image included.
    pub levels: usize,
    /// Tracks that do not come back within this many pixels are dropped; 0 turns it off.
    pub forward_backward_px: f32,
    /// Camera frames further apart than this are not paired, s.
    pub max_gap_s: f64,
}

impl Default for FlowSettings {
    fn default() -> Self {
        let core = pinpoint_core::state::flow::FlowConfig::default();
        FlowSettings {
            enabled: core.enabled,
            grid_step_px: core.grid_step_px,
            window_px: core.lk.window_px,
            levels: core.lk.levels,
            forward_backward_px: core.lk.forward_backward_px.unwrap_or(0.0),
            max_gap_s: core.max_gap_s,
        }
    }
}

impl FlowSettings {
    /// The core's flow configuration.
    pub fn flow_config(&self) -> pinpoint_core::state::flow::FlowConfig {
        let core = pinpoint_core::state::flow::FlowConfig::default();
        pinpoint_core::state::flow::FlowConfig {
            enabled: self.enabled,
            grid_step_px: self.grid_step_px,
            lk: pinpoint_core::vision::LkParams {
                window_px: self.window_px,
                levels: self.levels,
                forward_backward_px: (self.forward_backward_px > 0.0)
                    .then_some(self.forward_backward_px),
                ..core.lk
            },
            max_gap_s: self.max_gap_s,
            ..core
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if self.grid_step_px == 0 {
            return bad("state.flow.grid_step_px must be at least 1".into());
        }
        if !(self.max_gap_s.is_finite() && self.max_gap_s > 0.0) {
            return bad(format!(
                "state.flow.max_gap_s must be finite and positive, got {}",
                self.max_gap_s
            ));
        }
        if !(self.forward_backward_px.is_finite() && self.forward_backward_px >= 0.0) {
            return bad(format!(
                "state.flow.forward_backward_px must be finite and not negative, got {}",
                self.forward_backward_px
            ));
        }
        self.flow_config()
            .lk
            .validate()
            .map_err(|e| ConfigError::Invalid(format!("state.flow: {e}")))
    }
}

impl Default for StateConfig {
    fn default() -> Self {
        StateConfig {
            sun_azimuth_deg: 120.0,
            sun_elevation_deg: 8.0,
            sun_sensor_sigma_rad: 2e-4,
            doppler_shift_sigma_hz: 5.0,
            altimeter_range_sigma_m: 0.05,
            flow: FlowSettings::default(),
        }
    }
}

/// What `dem.fusion_period_s` counts (see [`DemConfig::fusion_clock`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FusionClock {
    #[default]
    Wall,
    Mission,
}

/// The rolling DEM (`pinpoint_core::terrain::rolling`): a `rows x cols` window that starts
/// centred on a map point and then follows the lander, refined as it descends, fused by the
/// paper's MRF on a worker thread every `fusion_period_s`.
/// Hazard layers and landing sites, computed on the fusion thread after each fusion
/// (`pinpoint_core::hazard`). `[hazard.lander]` and `[hazard.rover]` are the models (every key
/// optional; see their docs for the defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HazardConfig {
    /// Whether hazards and sites are computed at all.
    pub enabled: bool,
    /// Sites kept in the snapshot (GetLandingSite's top_k may ask for up to this many).
    pub top_k: usize,
    /// The rover must be able to drive this far (straight line) from a site on the map, m;
    /// 0 skips the egress check.
    pub egress_m: f64,
    /// The sun for shadows and the panel yaw, as in `[state]`: azimuth in degrees from map
    /// east toward north, elevation above the horizon (both or neither). Neither: the
    /// `[state]` sun.
    pub sun_azimuth_deg: Option<f64>,
    pub sun_elevation_deg: Option<f64>,
    pub lander: pinpoint_core::hazard::LanderModel,
    pub rover: pinpoint_core::planning::RoverModel,
}

impl Default for HazardConfig {
    fn default() -> Self {
        HazardConfig {
            enabled: true,
            top_k: 5,
            egress_m: 500.0,
            sun_azimuth_deg: None,
            sun_elevation_deg: None,
            lander: pinpoint_core::hazard::LanderModel::default(),
            rover: pinpoint_core::planning::RoverModel::default(),
        }
    }
}

impl HazardConfig {
    /// The sun the hazard layers use: `[hazard]`'s, else `[state]`'s; as a
    /// [`SunDirection`](pinpoint_core::hazard::illumination::SunDirection) (azimuth clockwise
    /// from north). None when neither is above the horizon.
    pub fn sun(
        &self,
        state: &StateConfig,
    ) -> Option<pinpoint_core::hazard::illumination::SunDirection> {
        let (az_from_east, elevation_deg) = match (self.sun_azimuth_deg, self.sun_elevation_deg) {
            (Some(a), Some(e)) => (a, e),
            _ => (state.sun_azimuth_deg, state.sun_elevation_deg),
        };
        let sun = pinpoint_core::hazard::illumination::SunDirection {
            azimuth_deg: (90.0 - az_from_east).rem_euclid(360.0),
            elevation_deg,
        };
        sun.validate().is_ok().then_some(sun)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        self.lander
            .validate()
            .or_else(|e| bad(format!("hazard.lander: {e}")))?;
        self.rover
            .validate()
            .or_else(|e| bad(format!("hazard.rover: {e}")))?;
        if !(1..=100).contains(&self.top_k) {
            return bad(format!("hazard.top_k must be 1 to 100, got {}", self.top_k));
        }
        if !(self.egress_m.is_finite() && self.egress_m >= 0.0) {
            return bad(format!(
                "hazard.egress_m must be finite and >= 0 m, got {}",
                self.egress_m
            ));
        }
        match (self.sun_azimuth_deg, self.sun_elevation_deg) {
            (None, None) => Ok(()),
            (Some(azimuth_deg), Some(elevation_deg)) => {
                pinpoint_core::hazard::illumination::SunDirection {
                    azimuth_deg,
                    elevation_deg,
                }
                .validate()
                .or_else(|e| bad(format!("hazard: {e}")))
            }
            _ => bad("hazard.sun_azimuth_deg and hazard.sun_elevation_deg go together: set both or neither".into()),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DemConfig {
    /// Where the window starts, until the first pose.
    pub centre_east_m: f64,
    pub centre_north_m: f64,
    /// The coarsest (and first) cell size, m.
    pub cell_size_m: f64,
    /// The finest cell size, m; levels are `cell_size_m / 2^k` down to this.
    pub min_cell_size_m: f64,
    /// Zoom-in: the target cell size is the altitude divided by this.
    pub altitude_per_cell: f64,
    pub rows: usize,
    pub cols: usize,
    /// The window re-centres on the lander when it is farther than this from the centre, cells.
    pub recentre_margin_cells: usize,
    /// A LIDAR return farther than max(outlier_sigma * sigma, outlier_floor_m) from its cell's
    /// mean is rejected once the cell has 3 returns.
    pub outlier_sigma: f64,
    pub outlier_floor_m: f64,
    /// The MRF's LIDAR weight k (per return) and image weight.
    pub lidar_weight: f64,
    pub image_weight: f64,
    /// Seconds between fusions (each runs on the fusion worker thread).
    pub fusion_period_s: f64,
    /// What `fusion_period_s` counts: `wall` (the default: wall-clock seconds, the pipeline
    /// never waits for a fusion) or `mission` (frame time: a fusion of the data before each
    /// multiple of the period, run before the first frame at or past it, and waited for). With
    /// `mission` the DEM and sites are a function of the frames alone, so a replay of a
    /// recording gives the same map as the live run (no skipped slots; the pipeline stalls for
    /// each solve, so ingest queues need room).
    pub fusion_clock: FusionClock,
    /// Most CG iterations of one fusion (the solve stops at a relative residual of 1e-6).
    pub fusion_max_iterations: usize,
    /// Threads one fusion's solve uses (1 to 16; the map is the same bit for bit with any).
    pub fusion_threads: usize,
    /// An orbital DEM (GeoTIFF, in the map frame: its georeferencing east/north in metres)
    /// used as a weak prior where it has a value; none by default.
    pub prior_geotiff: Option<std::path::PathBuf>,
    /// The prior GeoTIFF's elevation band (bands count from 0).
    pub prior_band: usize,
    /// The prior's data weight per cell, against `lidar_weight` per LIDAR return.
    pub prior_weight: f64,
    /// The regional map the rover egress is planned on.
    pub regional: RegionalConfig,
}

/// The regional map: a second rolling DEM at one coarse cell size that never zooms in, fed the
/// same LIDAR returns as the hazard window and, where configured, an orbital DEM. The rover
/// egress (`hazard.egress_m`, hundreds of metres) is planned on it whenever the zoomed-in
/// hazard window is too small to hold the drive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegionalConfig {
    pub enabled: bool,
    pub cell_size_m: f64,
    pub rows: usize,
    pub cols: usize,
    /// The regional map is fused with every `fuse_every`-th fusion of the hazard window.
    pub fuse_every: u32,
    /// An orbital DEM (GeoTIFF in the map frame) for this map, weighted `prior_weight` per
    /// cell; none by default (`pinpointd --demo` then uses the simulator's orbital map).
    pub prior_geotiff: Option<std::path::PathBuf>,
    pub prior_band: usize,
    pub prior_weight: f64,
}

impl Default for RegionalConfig {
    fn default() -> Self {
        RegionalConfig {
            enabled: true,
            cell_size_m: 4.0,
            rows: 384,
            cols: 384,
            fuse_every: 4,
            prior_geotiff: None,
            prior_band: 0,
            prior_weight: 0.5,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    pub id: String,
    pub kind: SensorKind,
    /// The sensor is reported stale when its newest frame is older than this (mission time).
    pub stale_after_s: f64,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            grpc_listen: SocketAddr::from(([127, 0, 0, 1], 50051)),
            http_listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
        }
    }
}

impl Default for IngestConfig {
    fn default() -> Self {
        IngestConfig {
            shm_enabled: true,
            shm_prefix: String::new(),
            queue_capacity: 256,
            max_frame_bytes: 16 * 1024 * 1024,
            time_tolerance_ns: 1_000_000,
        }
    }
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            snapshot_max_rate_hz: 50.0,
            shm_state_topic: true,
            shm_sites_topic: true,
            keep_cores_awake: true,
            deadlines: StageDeadlines::default(),
        }
    }
}

impl Default for DemConfig {
    fn default() -> Self {
        DemConfig {
            centre_east_m: 0.0,
            centre_north_m: 0.0,
            cell_size_m: 2.0,
            min_cell_size_m: 0.25,
            altitude_per_cell: 256.0,
            rows: 512,
            cols: 512,
            recentre_margin_cells: 64,
            outlier_sigma: 3.0,
            outlier_floor_m: 0.5,
            lidar_weight: 0.9,
            image_weight: 0.1,
            fusion_period_s: 0.5,
            fusion_clock: FusionClock::Wall,
            fusion_max_iterations: 300,
            fusion_threads: 2,
            prior_geotiff: None,
            prior_band: 0,
            prior_weight: 0.01,
            regional: RegionalConfig::default(),
        }
    }
}

/// A prior DEM GeoTIFF's band, nodata as NaN; errors name `section`'s keys.
fn read_prior(
    path: &std::path::Path,
    band_index: usize,
    section: &str,
) -> Result<pinpoint_core::terrain::rolling::PriorDem, ConfigError> {
    let raster = pinpoint_sim::io::read_geotiff(path)
        .map_err(|e| ConfigError::Invalid(format!("{section}.prior_geotiff: {e}")))?;
    let bands = raster.bands.len();
    let band = raster.band(band_index).ok_or_else(|| {
        ConfigError::Invalid(format!(
            "{section}.prior_band: {} has no band {band_index} (it has {bands}; bands count from 0)",
            path.display(),
        ))
    })?;
    let nodata = raster.nodata;
    let elevation_m = band
        .iter()
        .map(|&v| {
            if nodata.is_some_and(|n| f64::from(v) == n) {
                f32::NAN
            } else {
                v
            }
        })
        .collect();
    Ok(pinpoint_core::terrain::rolling::PriorDem {
        geometry: raster.geometry,
        elevation_m,
    })
}

fn sensor(id: &str, kind: SensorKind, stale_after_s: f64) -> SensorConfig {
    SensorConfig {
        id: id.to_owned(),
        kind,
        stale_after_s,
    }
}

impl Default for Config {
    fn default() -> Self {
        Config {
            server: ServerConfig::default(),
            ingest: IngestConfig::default(),
            pipeline: PipelineConfig::default(),
            dem: DemConfig::default(),
            hazard: HazardConfig::default(),
            state: StateConfig::default(),
            sensors: vec![
                sensor("imu0", SensorKind::Imu, 0.1),
                sensor("doppler0", SensorKind::Doppler, 0.5),
                sensor("alt0", SensorKind::Altimeter, 0.5),
                sensor("star0", SensorKind::StarTracker, 1.0),
                sensor("sun0", SensorKind::SunSensor, 1.0),
                sensor("nav0", SensorKind::NavFix, 3.0),
                sensor("lidar0", SensorKind::Lidar, 2.0),
                sensor("stripe0", SensorKind::Lidar, 0.5),
                sensor("stripe1", SensorKind::Lidar, 0.5),
                sensor("cam0", SensorKind::Camera, 2.0),
            ],
        }
    }
}

/// A configuration that cannot be used, and why.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("config file {path} is not valid: {detail}")]
    Parse { path: String, detail: String },
    #[error("config: {0}")]
    Invalid(String),
    #[error("config [state]: {0}")]
    State(String),
}

impl Config {
    /// Reads a TOML file; keys it does not set keep their defaults, unknown keys are errors.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text).map_err(|e| match e {
            ConfigError::Parse { detail, .. } => ConfigError::Parse {
                path: path.display().to_string(),
                detail,
            },
            other => other,
        })
    }

    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: "<text>".into(),
            detail: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot render config: {e}\n"))
    }

    /// Checks what serde cannot: ids, limits and the grid.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        if self.ingest.queue_capacity == 0 {
            return bad("ingest.queue_capacity must be at least 1".into());
        }
        if self.ingest.max_frame_bytes < 1024 {
            return bad(format!(
                "ingest.max_frame_bytes = {} is below the 1024-byte minimum",
                self.ingest.max_frame_bytes
            ));
        }
        if !(self.pipeline.snapshot_max_rate_hz.is_finite()
            && self.pipeline.snapshot_max_rate_hz > 0.0)
        {
            return bad("pipeline.snapshot_max_rate_hz must be > 0".into());
        }
        if let Err(e) = self.pipeline.deadlines.validate() {
            return bad(e);
        }
        self.dem_geometry()?;
        self.hazard.validate()?;
        self.state.flow.validate()?;
        let d = &self.dem;
        if !(d.fusion_period_s.is_finite() && (0.01..=3600.0).contains(&d.fusion_period_s)) {
            return bad(format!(
                "dem.fusion_period_s must be in [0.01, 3600] s, got {}",
                d.fusion_period_s
            ));
        }
        if !(1..=16).contains(&d.fusion_threads) {
            return bad(format!(
                "dem.fusion_threads must be in [1, 16], got {}",
                d.fusion_threads
            ));
        }
        if d.rows < 2 || d.cols < 2 {
            return bad(format!(
                "dem.rows and dem.cols must be at least 2, got {} x {}",
                d.rows, d.cols
            ));
        }
        if !(d.prior_weight.is_finite() && d.prior_weight > 0.0) {
            return bad(format!(
                "dem.prior_weight must be a finite number > 0, got {}",
                d.prior_weight
            ));
        }
        pinpoint_core::terrain::rolling::RollingDem::new(
            self.rolling_dem_config(),
            d.centre_east_m,
            d.centre_north_m,
        )
        .map_err(|e| ConfigError::Invalid(format!("dem: {e}")))?;
        self.prior_dem()?;
        let r = &d.regional;
        if r.enabled {
            if r.fuse_every == 0 {
                return bad("dem.regional.fuse_every must be at least 1".into());
            }
            if !(r.prior_weight.is_finite() && r.prior_weight > 0.0) {
                return bad(format!(
                    "dem.regional.prior_weight must be a finite number > 0, got {}",
                    r.prior_weight
                ));
            }
            if r.rows < 2 || r.cols < 2 {
                return bad(format!(
                    "dem.regional.rows and dem.regional.cols must be at least 2, got {} x {}",
                    r.rows, r.cols
                ));
            }
            pinpoint_core::terrain::rolling::RollingDem::new(
                self.regional_dem_config(),
                d.centre_east_m,
                d.centre_north_m,
            )
            .map_err(|e| ConfigError::Invalid(format!("dem.regional: {e}")))?;
            self.regional_prior_dem()?;
        }
        let st = &self.state;
        for (field, value) in [
            ("sun_azimuth_deg", st.sun_azimuth_deg),
            ("sun_elevation_deg", st.sun_elevation_deg),
        ] {
            if !value.is_finite() {
                return bad(format!(
                    "state.{field} must be a finite number, got {value}"
                ));
            }
        }
        if !(-90.0..=90.0).contains(&st.sun_elevation_deg) {
            return bad(format!(
                "state.sun_elevation_deg must be in [-90, 90], got {}",
                st.sun_elevation_deg
            ));
        }
        for (field, value) in [
            ("sun_sensor_sigma_rad", st.sun_sensor_sigma_rad),
            ("doppler_shift_sigma_hz", st.doppler_shift_sigma_hz),
            ("altimeter_range_sigma_m", st.altimeter_range_sigma_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return bad(format!("state.{field} must be finite and > 0, got {value}"));
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        for (i, s) in self.sensors.iter().enumerate() {
            SensorId::new(&s.id)
                .map_err(|e| ConfigError::Invalid(format!("sensors[{i}].id: {e}")))?;
            if !seen.insert(s.id.as_str()) {
                return bad(format!("sensors[{i}].id {:?} appears twice", s.id));
            }
            if !(s.stale_after_s.is_finite() && s.stale_after_s > 0.0) {
                return bad(format!("sensors[{i}].stale_after_s must be > 0"));
            }
        }
        Ok(())
    }

    /// The state estimator's configuration: the defaults with `[state]` applied.
    pub fn estimator_config(&self) -> pinpoint_core::state::EstimatorConfig {
        let s = &self.state;
        pinpoint_core::state::EstimatorConfig {
            sun_direction_map: pinpoint_core::state::estimator::direction_from_azimuth_elevation(
                s.sun_azimuth_deg.to_radians(),
                s.sun_elevation_deg.to_radians(),
            ),
            sun_sensor_sigma_rad: s.sun_sensor_sigma_rad,
            doppler_shift_sigma_hz: s.doppler_shift_sigma_hz,
            altimeter_range_sigma_m: s.altimeter_range_sigma_m,
            flow: s.flow.flow_config(),
            ..Default::default()
        }
    }

    /// The rolling DEM's configuration from `[dem]` (the rest at the core's defaults).
    pub fn rolling_dem_config(&self) -> RollingDemConfig {
        let d = &self.dem;
        let defaults = RollingDemConfig::default();
        RollingDemConfig {
            rows: d.rows,
            cols: d.cols,
            max_cell_size_m: d.cell_size_m,
            min_cell_size_m: d.min_cell_size_m,
            altitude_per_cell: d.altitude_per_cell,
            recentre_margin_cells: d.recentre_margin_cells,
            outlier_sigma: d.outlier_sigma,
            outlier_floor_m: d.outlier_floor_m,
            params: PaperParams {
                lidar_weight: d.lidar_weight,
                image_weight: d.image_weight,
                ..defaults.params
            },
            max_iterations: d.fusion_max_iterations,
            solver_threads: d.fusion_threads,
            prior_weight: d.prior_weight,
            ..defaults
        }
    }

    /// The regional map's rolling-DEM config: one cell size (no zoom-in), the hazard
    /// window's MRF weights and outlier rejection.
    pub fn regional_dem_config(&self) -> RollingDemConfig {
        let r = &self.dem.regional;
        RollingDemConfig {
            rows: r.rows,
            cols: r.cols,
            max_cell_size_m: r.cell_size_m,
            min_cell_size_m: r.cell_size_m,
            recentre_margin_cells: (r.rows.min(r.cols) / 8).max(1),
            prior_weight: r.prior_weight,
            ..self.rolling_dem_config()
        }
    }

    /// The prior DEM of `dem.prior_geotiff`, read and checked; `None` when none is configured.
    pub fn prior_dem(
        &self,
    ) -> Result<Option<pinpoint_core::terrain::rolling::PriorDem>, ConfigError> {
        let d = &self.dem;
        match &d.prior_geotiff {
            Some(path) => read_prior(path, d.prior_band, "dem").map(Some),
            None => Ok(None),
        }
    }

    /// The orbital DEM of `dem.regional.prior_geotiff`; `None` when none is configured.
    pub fn regional_prior_dem(
        &self,
    ) -> Result<Option<pinpoint_core::terrain::rolling::PriorDem>, ConfigError> {
        let r = &self.dem.regional;
        match &r.prior_geotiff {
            Some(path) => read_prior(path, r.prior_band, "dem.regional").map(Some),
            None => Ok(None),
        }
    }
    /// The window's first grid (coarsest level, centred on the configured point).
    pub fn dem_geometry(&self) -> Result<GridGeometry, ConfigError> {
        let d = &self.dem;
        GridGeometry::centred(
            d.centre_east_m,
            d.centre_north_m,
            d.cell_size_m,
            d.rows,
            d.cols,
        )
        .map_err(|e| ConfigError::Invalid(format!("dem: {e}")))
    }

    fn sensor_ids(&self) -> impl Iterator<Item = (SensorId, &SensorConfig)> {
        self.sensors
            .iter()
            .filter_map(|s| SensorId::new(&s.id).ok().map(|id| (id, s)))
    }

    pub fn gate_config(&self) -> GateConfig {
        GateConfig {
            sensors: self.sensor_ids().map(|(id, s)| (id, s.kind)).collect(),
            max_frame_bytes: self.ingest.max_frame_bytes,
            time_tolerance_ns: self.ingest.time_tolerance_ns,
        }
    }

    pub fn sensor_specs(&self) -> Vec<SensorSpec> {
        self.sensor_ids()
            .map(|(id, s)| SensorSpec {
                id,
                kind: s.kind,
                stale_after_ns: (s.stale_after_s * 1e9) as u64,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_example_config_is_the_default() {
        let text = include_str!("../../../deploy/config/pinpoint.toml");
        let parsed = Config::from_toml(text).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(parsed, Config::default());
    }

    #[test]
    fn the_hazard_table_is_checked_and_takes_the_state_sun() {
        let c = Config::default();
        // [state]'s sun: 120 degrees from east toward north is 330 clockwise from north.
        let sun = c.hazard.sun(&c.state).unwrap_or_else(|| panic!("no sun"));
        assert!((sun.azimuth_deg - 330.0).abs() < 1e-9 && sun.elevation_deg == 8.0);
        let own = Config::from_toml("[hazard]\nsun_azimuth_deg = 0.0\nsun_elevation_deg = 30.0\n")
            .unwrap_or_else(|e| panic!("{e}"));
        let sun = own
            .hazard
            .sun(&own.state)
            .unwrap_or_else(|| panic!("no sun"));
        assert!(
            (sun.azimuth_deg - 90.0).abs() < 1e-9,
            "east is 90 clockwise from north"
        );
        for (text, needle) in [
            ("[hazard]\nsun_azimuth_deg = 10.0\n", "go together"),
            (
                "[hazard]\nsun_azimuth_deg = 10.0\nsun_elevation_deg = -3.0\n",
                "elevation",
            ),
            ("[hazard]\negress_m = -1.0\n", "hazard.egress_m"),
            ("[hazard]\ntop_k = 0\n", "hazard.top_k"),
            ("[hazard.lander]\nleg_count = 2\n", "leg_count"),
            ("[hazard.rover]\nmax_pitch_deg = 95.0\n", "max_pitch_deg"),
            ("[hazard.lander]\nlegs = 4\n", "legs"),
        ] {
            let e = Config::from_toml(text)
                .err()
                .unwrap_or_else(|| panic!("accepted {text:?}"));
            assert!(e.to_string().contains(needle), "{text:?}: {e}");
        }
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let e = Config::from_toml("[server]\ngrpc_listn = \"127.0.0.1:1\"\n")
            .err()
            .unwrap_or_else(|| panic!("accepted"));
        assert!(e.to_string().contains("grpc_listn"), "{e}");
    }

    #[test]
    fn printed_config_parses_back() {
        let c = Config::default();
        assert_eq!(
            Config::from_toml(&c.to_toml()).unwrap_or_else(|e| panic!("{e}")),
            c
        );
    }

    #[test]
    fn bad_dem_settings_are_rejected() {
        for text in [
            "[dem]\nfusion_period_s = 0.0\n",
            "[dem]\nfusion_period_s = nan\n",
            "[dem]\nmin_cell_size_m = 4.0\n",
            "[dem]\nlidar_weight = -1.0\n",
            "[dem]\nrows = 1\n",
            "[dem]\nfusion_max_iterations = 0\n",
            "[dem]\nfusion_threads = 0\n",
            "[dem]\nfusion_threads = 17\n",
            "[dem]\noutlier_floor_m = 0.0\n",
            "[dem]\nprior_weight = 0.0\n",
            "[dem]\nprior_geotiff = \"/nonexistent/prior.tif\"\n",
        ] {
            let e = Config::from_toml(text)
                .err()
                .unwrap_or_else(|| panic!("accepted {text}"));
            assert!(e.to_string().contains("dem"), "{text}: {e}");
        }
        // The regional map's keys are named as such.
        for (text, key) in [
            (
                "[dem.regional]\nprior_geotiff = \"/nonexistent/orbital.tif\"\n",
                "dem.regional.prior_geotiff",
            ),
            (
                "[dem.regional]\nprior_weight = -1.0\n",
                "dem.regional.prior_weight",
            ),
            (
                "[dem.regional]\nfuse_every = 0\n",
                "dem.regional.fuse_every",
            ),
            ("[dem.regional]\nrows = 1\n", "dem.regional.rows"),
            ("[dem.regional]\ncell_size_m = 0.0\n", "dem.regional"),
            ("[dem.regional]\nspacing = 3\n", "spacing"),
        ] {
            let e = Config::from_toml(text)
                .err()
                .unwrap_or_else(|| panic!("accepted {text}"));
            assert!(e.to_string().contains(key), "{text}: {e}");
        }
        // Off, its settings are not checked.
        assert!(Config::from_toml("[dem.regional]\nenabled = false\nfuse_every = 0\n").is_ok());
    }

    #[test]
    fn bad_stage_deadlines_are_rejected() {
        for text in [
            "[pipeline.deadlines]\nstate_ms = 0.0\n",
            "[pipeline.deadlines]\nfusion_ms = -1.0\n",
            "[pipeline.deadlines]\nhazard_ms = nan\n",
        ] {
            let e = Config::from_toml(text)
                .err()
                .unwrap_or_else(|| panic!("accepted {text}"));
            assert!(e.to_string().contains("pipeline.deadlines"), "{text}: {e}");
        }
        let c = Config::from_toml("[pipeline.deadlines]\nflow_ms = 20.0\n")
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.pipeline.deadlines.flow_ms, 20.0);
        assert_eq!(c.pipeline.deadlines.state_ms, 1.0);
    }

    #[test]
    fn a_prior_geotiff_is_read_with_its_band_and_nodata() {
        let dir = std::env::temp_dir().join(format!("pinpoint-prior-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let path = dir.join("prior.tif");
        let grid = GridGeometry::centred(10.0, -5.0, 4.0, 3, 4).unwrap_or_else(|e| panic!("{e}"));
        let band0: Vec<f32> = (0..12).map(|i| i as f32).collect();
        let band1 = vec![7.0f32; 12];
        pinpoint_sim::io::write_geotiff(&path, &grid, &[&band0, &band1])
            .unwrap_or_else(|e| panic!("{e}"));
        let text = format!("[dem]\nprior_geotiff = {:?}\nprior_band = 1\n", path);
        let config = Config::from_toml(&text).unwrap_or_else(|e| panic!("{e}"));
        let prior = config
            .prior_dem()
            .unwrap_or_else(|e| panic!("{e}"))
            .unwrap_or_else(|| panic!("no prior"));
        assert_eq!(prior.geometry, grid);
        assert!(prior.elevation_m.iter().all(|&v| v == 7.0));
        let bad = format!("[dem]\nprior_geotiff = {:?}\nprior_band = 2\n", path);
        let e = Config::from_toml(&bad)
            .err()
            .unwrap_or_else(|| panic!("band 2 accepted"));
        assert!(e.to_string().contains("dem.prior_band"), "{e}");
        assert!(
            Config::default()
                .prior_dem()
                .unwrap_or_else(|e| panic!("{e}"))
                .is_none()
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn duplicate_sensor_ids_are_rejected() {
        let text = "[[sensors]]\nid = \"a\"\nkind = \"imu\"\nstale_after_s = 1.0\n[[sensors]]\nid = \"a\"\nkind = \"camera\"\nstale_after_s = 1.0\n";
        assert!(Config::from_toml(text).is_err());
    }
}
