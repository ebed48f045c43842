//! `pinpoint`: the command-line client of pinpointd.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};

use pinpoint_client::{
    DEFAULT_SERVER, GrpcPublisher, PerceptionClient, ShmPublisher, ShmSitesSubscriber,
    ShmStateSubscriber,
};
use pinpoint_proto::{json, v1};

#[derive(Debug, Parser)]
#[command(
    name = "pinpoint",
    version,
    about = "Query and feed pinpointd, the Pinpoint lunar-landing perception service",
    long_about = "Query and feed pinpointd, the Pinpoint lunar-landing perception service.\n\n\
        Queries go over gRPC (--server, default http://127.0.0.1:50051). Frames can be published over \
        gRPC or over iceoryx2 shared memory on the same host (--prefix). Exit status: 0 on success, \
        1 when the server answered with an error or rejected frames, 2 on bad usage or input, \
        3 when the server cannot be reached."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, clap::Args)]
struct ServerArgs {
    /// gRPC address of pinpointd.
    #[arg(long, default_value = DEFAULT_SERVER, env = "PINPOINT_SERVER")]
    server: String,
    /// Print protobuf canonical JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Via {
    /// iceoryx2 shared memory (same host).
    Shm,
    /// The gRPC Ingest service.
    Grpc,
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// The state estimator on seeded simulated descents against ground truth: velocity,
    /// altitude and attitude errors (1 sigma), behaviour through a 30 s star tracker outage,
    /// NEES consistency and cost. Prints JSON. Build with --release for real figures.
    State {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Seeded descents (seed, seed + 1, ...). The outage figures need tens of runs: a run's
        /// outage error is one correlated random walk, so a few runs decide nothing.
        #[arg(long, default_value_t = 40)]
        runs: usize,
        /// Also write each run's IMU, star and sun events, truth and our attitude here (the
        /// input of scripts/compare_state_peer.py).
        #[arg(long)]
        log_dir: Option<PathBuf>,
        /// Print JSON (the only format; accepted for symmetry with the other commands).
        #[arg(long)]
        json: bool,
    },
    /// The simulator: a 1024^2 ground-truth world and a 1-megapixel camera frame, one core.
    /// Prints JSON (world_1024_ms, camera_1mp_ms, ...). Build with --release for real figures.
    Sim {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Runs per figure (the median is reported).
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Also time a camera frame with cast shadows (slow: tens of seconds).
        #[arg(long)]
        shadows: bool,
        /// Print JSON (the only format; accepted for symmetry with the other commands).
        #[arg(long)]
        json: bool,
    },
    /// The default scenario through pinpointd children, over iceoryx2 and over gRPC: in real
    /// time (per-stage p50/p99, frame-to-state, frame-to-site, iceoryx2 publish-to-accepted,
    /// GetLandingSite latency at a steady rate from concurrent clients, peak memory), as fast as
    /// possible (ingest frames/s and MB/s), and at a multiple of the nominal frame rates
    /// (memory growth, drops). About 5 x --duration-s plus setup. Prints JSON. Build with
    /// --release.
    E2e {
        /// The pinpointd binary (default: the one next to this executable).
        #[arg(long, value_name = "PATH")]
        pinpointd: Option<std::path::PathBuf>,
        /// Mission time fed per run, s, at most 600 (default: the scenario's default duration).
        #[arg(long, value_name = "S")]
        duration_s: Option<f64>,
        /// Concurrent GetLandingSite clients.
        #[arg(long, default_value_t = 100)]
        clients: usize,
        /// GetLandingSite requests per second, all clients together.
        #[arg(long, value_name = "HZ", default_value_t = 1000.0)]
        query_rate_hz: f64,
        /// Frame rates of the load run, times the nominal rates (0: no load run).
        #[arg(long, value_name = "X", default_value_t = 2.0)]
        load_factor: f64,
        /// Print JSON (the only format; accepted for symmetry with the other commands).
        #[arg(long)]
        json: bool,
    },
    /// Hazard layers of a 1024^2 DEM at 0.25 m, the top 5 sites, and a 500 m rover egress on
    /// 2048^2 at 0.5 m, on simulated landing-site terrain, one thread; with gdal-bin, gdaldem
    /// slope on the same DEM (agreement and speed ratio). Prints JSON. Build with --release.
    Hazard {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 5)]
        runs: usize,
        /// Print JSON (the only format; accepted for symmetry with the other commands).
        #[arg(long)]
        json: bool,
    },
    /// Pyramidal Lucas-Kanade on a 1024^2 simulated descent pair, one thread: one pyramid,
    /// 1000 tracks (21x21 window, 4 levels, 30 iterations), a new frame, a whole pair, and the
    /// tracks' end-point error against the exact truth; with a Python with OpenCV, its
    /// calcOpticalFlowPyrLK on the same points (opencv_ms, speed_ratio). Prints JSON. Build
    /// with --release for real figures.
    Flow {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Timed runs of each figure (the median is reported).
        #[arg(long, default_value_t = 11, value_parser = clap::value_parser!(u32).range(1..=1000))]
        runs: u32,
        /// Python with OpenCV (cv2) for the peer (scripts/compare_flow_opencv.py); default:
        /// $PINPOINT_PYTHON, else the repository's .venv-peer (scripts/peer-venv.sh). Without
        /// one, the opencv_* figures are null and "peer" says why.
        #[arg(long)]
        python: Option<PathBuf>,
        /// Print JSON (the only format; accepted for symmetry with the other commands).
        #[arg(long)]
        json: bool,
    },
    /// The seed paper's Appendix D1 (image weight against LIDAR weight: error and runtime of
    /// one iteration, and of 200 and the exact solve) and D2 (descent by zoom-in: readings,
    /// error and runtime by height). Prints JSON; --write puts Markdown tables into a file
    /// (BENCHMARKS.md) between its paper-tables markers. Build with --release.
    PaperTables {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Folder with aristarchus_imp's layers.tif and pic.png (D1 also runs on it).
        #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/testdata/lunar/aristarchus_imp"))]
        aristarchus: PathBuf,
        /// Also write the tables as Markdown into this file (e.g. BENCHMARKS.md).
        #[arg(long)]
        write: Option<PathBuf>,
        /// Print JSON (the only format; accepted for symmetry with the other commands).
        #[arg(long)]
        json: bool,
    },
    /// Terrain fusion on simulated worlds (1 % readings, one core): the paper's energy solved
    /// exactly at 512^2 cold and warm-started and at 1024^2 cold, against 200 coordinate-descent
    /// iterations. Prints JSON. Build with --release for real figures.
    Fusion {
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Python with SciPy for the peer comparison (scripts/compare_fusion_scipy.py);
        /// default: $PINPOINT_PYTHON, else the repository's .venv-peer (scripts/peer-venv.sh).
        /// Without one, scipy_ratio is null and "scipy" says why.
        #[arg(long)]
        python: Option<PathBuf>,
        /// Print JSON (the only format; accepted for symmetry with the other commands).
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Subcommand)]
enum EvalCommand {
    /// Track a grid (or corners) of frame0 into frame1 by pyramidal Lucas-Kanade and score the
    /// tracks against a Middlebury .flo ground truth (unknown pixels left out). Prints JSON:
    /// epe_mean_px, epe_median_px, tracked_fraction, ms, ...
    Flow(pinpoint_client::flow_cmd::EvalFlowArgs),
    /// Sample a truth DEM sparsely (--fraction of its valid cells, Gaussian noise --noise-m),
    /// fuse the readings with the image, and score the map on every valid cell. Prints one JSON
    /// object (method, rows, cols, readings, rmse_init_m, rmse_m, mae_m, rel_err, solve_ms,
    /// iterations, ...). The image is resampled to the grid when the sizes differ.
    Fusion {
        /// Truth DEM, a GeoTIFF.
        #[arg(long)]
        truth: PathBuf,
        /// Band of the truth holding elevations (bands count from 0).
        #[arg(long, default_value_t = 0)]
        band: usize,
        /// The image of the same extent (PNG, grey or colour).
        #[arg(long)]
        image: PathBuf,
        /// Share of the truth's valid cells sampled as readings, (0, 1].
        #[arg(long, default_value_t = 0.01)]
        fraction: f64,
        /// 1-sigma Gaussian noise added to each reading, m.
        #[arg(long, default_value_t = 0.0)]
        noise_m: f64,
        /// Seed of the sampling and the noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, value_enum, default_value = "exact")]
        method: FusionMethod,
        /// Coordinate-descent sweeps of --method paper.
        #[arg(long, default_value_t = 200)]
        iterations: usize,
        #[command(flatten)]
        weights: FusionWeights,
        /// Print JSON (the only format; accepted for symmetry with the other commands).
        #[arg(long)]
        json: bool,
    },
}

/// The paper's MRF weights.
#[derive(Debug, Clone, Copy, clap::Args)]
struct FusionWeights {
    /// The paper's LIDAR weight k.
    #[arg(long, default_value_t = 0.9)]
    lidar_weight: f64,
    /// The paper's image weight.
    #[arg(long, default_value_t = 0.1)]
    image_weight: f64,
    /// c in exp(-c |x_i - x_j|), image values in [0, 1].
    #[arg(long, default_value_t = 10.0)]
    contrast: f64,
}

impl FusionWeights {
    fn params(self) -> pinpoint_core::terrain::fusion::PaperParams {
        pinpoint_core::terrain::fusion::PaperParams {
            lidar_weight: self.lidar_weight,
            image_weight: self.image_weight,
            contrast: self.contrast,
            ..Default::default()
        }
    }
}

impl FusionMethod {
    fn method(self) -> pinpoint_client::fusion_eval::Method {
        use pinpoint_client::fusion_eval::Method;
        match self {
            FusionMethod::Interp => Method::Interp,
            FusionMethod::Delaunay => Method::Delaunay,
            FusionMethod::Paper => Method::Paper,
            FusionMethod::Exact => Method::Exact,
            FusionMethod::Thinplate => Method::ThinPlate,
            FusionMethod::Best => Method::Best,
            FusionMethod::Sfs => Method::Sfs,
        }
    }
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum FusionMethod {
    /// The paper's four-direction inverse-distance initialisation alone.
    Interp,
    /// Delaunay-linear interpolation of the readings (the nearest reading outside their hull).
    Delaunay,
    /// The paper: that initialisation, then --iterations coordinate-descent sweeps.
    Paper,
    /// The paper's energy solved exactly (multigrid-preconditioned CG, relative residual 1e-6).
    Exact,
    /// A second-order (thin-plate) smoothness prior instead of the paper's membrane, no image.
    Thinplate,
    /// The thin-plate prior with curvature weights from the image (fast).
    Best,
    /// best, refined by the photometric (shape-from-shading) term with the sun estimated:
    /// more accurate where the image carries shading, seconds at 512^2.
    Sfs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Write a scenario's ground truth (DEM, rocks and slope as GeoTIFF, a hillshade PNG) and
    /// what its camera and LIDAR see at one moment (camera PNG, LIDAR points CSV) into a folder.
    Render {
        /// Built-in scenario (demo, descent_2km) or a scenario file (.toml).
        #[arg(long, default_value = "demo")]
        scenario: String,
        /// Seed (default: the scenario's).
        #[arg(long)]
        seed: Option<u64>,
        /// Mission time of the camera and LIDAR frames, seconds.
        #[arg(long, default_value_t = 30.0)]
        at_time: f64,
        /// Cell size of the ground-truth rasters, m (0.05 to 10).
        #[arg(long, default_value_t = 1.0)]
        cell_size_m: f64,
        /// Output folder (created if needed).
        #[arg(long)]
        out: PathBuf,
    },
    /// Render a simulated descent-camera frame pair with its exact ground-truth optical flow
    /// into a folder: frame0.png, frame1.png, flow.flo (Middlebury, OpenCV convention, unknown
    /// = 1e10) and truth.json (camera velocity, heights, time to contact, intrinsics, poses).
    RenderFlow(pinpoint_client::render_flow::RenderFlowArgs),
    /// Measure speed; print JSON figures.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Measure accuracy against ground truth; print JSON figures.
    #[command(subcommand)]
    Eval(EvalCommand),
    /// Fuse LIDAR points and a camera image into a DEM on the grid of a GeoTIFF (the paper's
    /// MRF). Points outside the grid are left out and counted. Prints a JSON summary.
    Fuse {
        /// The camera image of the grid's extent (PNG, grey or colour), resampled to the grid.
        #[arg(long)]
        image: PathBuf,
        /// LIDAR points: a CSV with the header x,y,z, in the grid's coordinates (metres).
        #[arg(long)]
        lidar: PathBuf,
        /// A GeoTIFF whose grid (georeferencing and size) the DEM takes; its values are not
        /// read.
        #[arg(long)]
        like: PathBuf,
        /// The DEM to write (float32 GeoTIFF, one band, on the --like grid).
        #[arg(long)]
        out: PathBuf,
        #[arg(long, value_enum, default_value = "exact")]
        method: FusionMethod,
        /// Coordinate-descent sweeps of --method paper.
        #[arg(long, default_value_t = 200)]
        iterations: usize,
        #[command(flatten)]
        weights: FusionWeights,
    },
    /// Optical flow between two grey PNG frames by iterative pyramidal Lucas-Kanade: tracks a
    /// grid (--grid) or Shi-Tomasi corners (--features) and writes x,y,u,v,status CSV.
    Flow(pinpoint_client::flow_cmd::FlowArgs),
    /// Horn 3x3 slope of a DEM GeoTIFF band, as `gdaldem slope` computes it (degrees; NaN
    /// where unknown and on the border), written as a float32 GeoTIFF on the same grid.
    Slope(pinpoint_client::slope_cmd::SlopeArgs),
    /// A rover egress path on a DEM GeoTIFF band: A* over (cell, heading) with the rover's
    /// pitch, roll, step and turning limits, from --from to a cell --distance-m away (or
    /// toward --toward). Prints JSON; an infeasible egress has "feasible": false and a reason.
    Plan(pinpoint_client::plan_cmd::PlanArgs),
    /// Hazard layers of a DEM GeoTIFF band for a lander (slope, tilt, roughness, steps, relief,
    /// curvature, clearance, hazard distance, legs, safety, illumination), written as one
    /// float32 GeoTIFF with a named band per layer. Prints a JSON summary.
    Hazard(pinpoint_client::hazard_cmd::HazardArgs),
    /// Fly a simulated descent (pinpoint-sim) and publish every frame as the acquisition
    /// processes would: over iceoryx2 (`--via shm`), over gRPC (`--via grpc`), into a
    /// JSON-lines file for `pinpoint publish` (`--via jsonl:OUT`, `-` for standard output), or
    /// into an MCAP file (`--via mcap:OUT`: one protobuf channel per sensor, topic
    /// /pinpoint/v1/<sensor id>; Foxglove Studio opens it, `pinpoint publish` replays it).
    Simulate {
        /// Built-in scenario (demo, descent_2km) or a scenario file (.toml; see scenarios/).
        #[arg(long, default_value = "demo")]
        scenario: String,
        /// Seed of the world and of every sensor's noise (default: the scenario's).
        #[arg(long)]
        seed: Option<u64>,
        /// shm, grpc, jsonl:OUT (- for standard output) or mcap:OUT (a file).
        #[arg(long, required_unless_present = "print_scenario")]
        via: Option<String>,
        /// Print the scenario as a TOML file (to edit and pass back with --scenario) and exit.
        #[arg(long)]
        print_scenario: bool,
        /// Mission time to simulate, seconds (default: the scenario's, 70 s for demo, 160 s for
        /// descent_2km).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Publish as fast as the sink takes frames instead of in real time. Over shm this can
        /// overrun pinpointd's subscriber buffers (the oldest samples are overwritten).
        #[arg(long, conflicts_with = "realtime")]
        fast: bool,
        /// Follow the wall clock (the default).
        #[arg(long)]
        realtime: bool,
        /// gRPC address of pinpointd (with --via grpc).
        #[arg(long, default_value = DEFAULT_SERVER, env = "PINPOINT_SERVER")]
        server: String,
        /// iceoryx2 service-name prefix (with --via shm).
        #[arg(long, default_value = "", env = "PINPOINT_SHM_PREFIX")]
        prefix: String,
    },
    /// Print the lander state: each field with its uncertainty, or why it is unavailable.
    State(ServerArgs),
    /// Landing sites. With --dem: from a DEM GeoTIFF band, offline: safe cells ranked by
    /// score, checked exactly at every allowed yaw, each with a rover egress of --egress-m
    /// checked in rank order; prints JSON, and with no feasible site `sites` is empty and
    /// `reasons` says why. Without --dem: the ranked sites of a running pinpointd, over gRPC
    /// GetLandingSite, or from its iceoryx2 sites topic on the same host (--via shm).
    Site {
        #[command(flatten)]
        server: ServerArgs,
        /// How many sites (--via shm: at most the 8 the topic carries).
        #[arg(long, default_value_t = 5)]
        top_k: u32,
        /// Without --dem: grpc (GetLandingSite) or shm (the <prefix>/pinpoint/v1/sites topic).
        #[arg(long, value_enum, default_value = "grpc")]
        via: Via,
        /// iceoryx2 service-name prefix (with --via shm); must match pinpointd's ingest.shm_prefix.
        #[arg(long, default_value = "", env = "PINPOINT_SHM_PREFIX")]
        prefix: String,
        /// With --via shm: how long to wait for the answer before giving up, seconds.
        #[arg(long, default_value_t = 5.0)]
        wait_s: f64,
        #[command(flatten)]
        offline: pinpoint_client::hazard_cmd::SiteArgs,
    },
    /// Print ingest counters: frames accepted, rejected (per reason), dropped, per sensor.
    Stats(ServerArgs),
    /// Download the fused DEM of a running pinpointd (gRPC GetDem) as a georeferenced float32
    /// GeoTIFF (bands `elevation` and `sigma`, NaN nodata), the same bytes as HTTP
    /// /api/v1/dem.tif; --hazard: every hazard layer as a named band (GetHazardMap, as
    /// /api/v1/hazard.tif); --png: the PNG render instead (/api/v1/dem.png, hazard.png).
    /// Prints a JSON summary.
    FetchDem {
        /// gRPC address of pinpointd.
        #[arg(long, default_value = DEFAULT_SERVER, env = "PINPOINT_SERVER")]
        server: String,
        #[command(flatten)]
        args: pinpoint_client::fetch_dem::FetchDemArgs,
    },
    /// Stream the lander state as it changes (Ctrl-C to stop): over gRPC WatchState, or from
    /// pinpointd's iceoryx2 state topic on the same host (--via shm).
    Watch {
        #[command(flatten)]
        server: ServerArgs,
        /// Most states per second (0: every snapshot).
        #[arg(long, default_value_t = 2.0)]
        rate_hz: f64,
        /// Stop after this many states.
        #[arg(long)]
        count: Option<u64>,
        /// Transport: grpc (WatchState) or shm (the <prefix>/pinpoint/v1/state topic).
        #[arg(long, value_enum, default_value = "grpc")]
        via: Via,
        /// iceoryx2 service-name prefix (with --via shm); must match pinpointd's ingest.shm_prefix.
        #[arg(long, default_value = "", env = "PINPOINT_SHM_PREFIX")]
        prefix: String,
        /// With --via shm: how long to wait for the first state before giving up, seconds.
        #[arg(long, default_value_t = 5.0)]
        wait_s: f64,
    },
    /// Publish frames from a JSON-lines file: one pinpoint.v1.SensorFrame per line in protobuf's
    /// canonical JSON mapping (blank lines are skipped), or from an MCAP file (a .mcap name or
    /// the MCAP magic bytes; as `pinpoint simulate --via mcap:OUT` writes: every message on a
    /// pinpoint.v1.SensorFrame channel, in file order). Every frame is read before anything is
    /// sent; a line or message that does not parse is reported with its number.
    Publish {
        /// The file (JSON lines or .mcap), or - for standard input.
        file: PathBuf,
        /// Transport.
        #[arg(long, value_enum)]
        via: Via,
        /// gRPC address of pinpointd (with --via grpc).
        #[arg(long, default_value = DEFAULT_SERVER, env = "PINPOINT_SERVER")]
        server: String,
        /// iceoryx2 service-name prefix (with --via shm); must match pinpointd's ingest.shm_prefix.
        #[arg(long, default_value = "", env = "PINPOINT_SHM_PREFIX")]
        prefix: String,
    },
    /// Play a recording back (an MCAP file as `pinpointd --record` or `pinpoint simulate --via
    /// mcap:OUT` writes), paced by the frames' mission time: only the pinpoint.v1.SensorFrame
    /// channels are sent (a recording's state and sites channels are skipped), in file order.
    Replay {
        /// The recording (.mcap; JSON lines are read too).
        file: PathBuf,
        /// Transport.
        #[arg(long, value_enum)]
        via: Via,
        /// Playback speed: 1 is real time, 2 twice as fast, 0 as fast as the transport takes
        /// frames (over shm an unpaced burst can overrun pinpointd's subscriber buffers).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// As fast as possible (the same as --speed 0).
        #[arg(long)]
        fast: bool,
        /// gRPC address of pinpointd (with --via grpc).
        #[arg(long, default_value = DEFAULT_SERVER, env = "PINPOINT_SERVER")]
        server: String,
        /// iceoryx2 service-name prefix (with --via shm); must match pinpointd's ingest.shm_prefix.
        #[arg(long, default_value = "", env = "PINPOINT_SHM_PREFIX")]
        prefix: String,
    },
}

/// When to send frames: `None` as fast as possible, or the playback speed (mission seconds per
/// wall second) from the first frame's mission time.
#[derive(Debug, Clone, Copy)]
struct Pacer {
    speed: Option<f64>,
    start: Option<(std::time::Instant, u64)>,
}

impl Pacer {
    fn new(speed: Option<f64>) -> Self {
        Pacer { speed, start: None }
    }

    /// How long to wait before sending a frame of mission time `t_ns`.
    fn delay(&mut self, t_ns: u64) -> std::time::Duration {
        let Some(speed) = self.speed else {
            return std::time::Duration::ZERO;
        };
        let (start, t0) = *self.start.get_or_insert((std::time::Instant::now(), t_ns));
        let mission_s = t_ns.saturating_sub(t0) as f64 * 1e-9 / speed;
        let due = start + std::time::Duration::from_secs_f64(mission_s);
        due.saturating_duration_since(std::time::Instant::now())
    }
}

fn frame_t_ns(f: &v1::SensorFrame) -> u64 {
    pinpoint_proto::convert::wire::wire_header(f).map_or(0, |h| h.t_ns)
}

/// `publish` and `replay` over gRPC: one `Publish` stream, paced by `pacer`.
async fn send_grpc(
    server: &str,
    frames: Vec<v1::SensorFrame>,
    mut pacer: Pacer,
) -> Result<(), Failure> {
    let mut publisher = GrpcPublisher::connect(server).await?;
    let summary = if pacer.speed.is_none() {
        publisher.publish(frames).await?
    } else {
        let (tx, rx) = tokio::sync::mpsc::channel(64);
        let feeder = tokio::spawn(async move {
            for f in frames {
                tokio::time::sleep(pacer.delay(frame_t_ns(&f))).await;
                if tx.send(f).await.is_err() {
                    break;
                }
            }
        });
        let summary = publisher.publish_stream(rx).await;
        feeder.abort();
        summary?
    };
    print_summary(&summary);
    if summary.rejected > 0 {
        return Err(fail(
            1,
            format!("{} frame(s) rejected by pinpointd", summary.rejected),
        ));
    }
    Ok(())
}

/// `publish` and `replay` over iceoryx2, paced by `pacer`.
fn send_shm(prefix: &str, frames: &[v1::SensorFrame], mut pacer: Pacer) -> Result<(), Failure> {
    let publisher = ShmPublisher::new(prefix).map_err(|e| fail(3, e.to_string()))?;
    let mut unheard = 0usize;
    for (i, f) in frames.iter().enumerate() {
        std::thread::sleep(pacer.delay(frame_t_ns(f)));
        let reached = publisher
            .publish(f)
            .map_err(|e| fail(2, format!("frame {i}: {e}")))?;
        if reached == 0 {
            unheard += 1;
        }
    }
    // Stay until pinpointd has mapped this process's samples.
    publisher.linger(SHM_LINGER);
    if unheard > 0 {
        return Err(fail(
            3,
            format!(
                "{unheard} of {} frame(s) reached no subscriber: is pinpointd running with ingest.shm_prefix = {prefix:?}?",
                frames.len()
            ),
        ));
    }
    // pinpointd validates shared-memory frames itself; see `pinpoint stats`.
    println!(
        "sent {} frame(s) over iceoryx2 (prefix {prefix:?}); pinpointd counts accepted and rejected frames in `pinpoint stats`",
        frames.len()
    );
    Ok(())
}

/// `watch --via shm`: the newest state at most `rate_hz` times a second.
fn watch_shm(
    prefix: &str,
    json_out: bool,
    rate_hz: f64,
    count: Option<u64>,
    wait_s: f64,
) -> Result<(), Failure> {
    if !(wait_s.is_finite() && wait_s > 0.0) {
        return Err(fail(
            2,
            format!("--wait-s must be a positive number, got {wait_s}"),
        ));
    }
    if !(rate_hz.is_finite() && rate_hz >= 0.0) {
        return Err(fail(
            2,
            format!("--rate-hz must be 0 or more, got {rate_hz}"),
        ));
    }
    let subscriber = ShmStateSubscriber::new(prefix).map_err(|e| fail(3, e.to_string()))?;
    let first_wait = std::time::Duration::from_secs_f64(wait_s);
    let period = (rate_hz > 0.0).then(|| std::time::Duration::from_secs_f64(1.0 / rate_hz));
    let mut n = 0u64;
    loop {
        let wait = if n == 0 {
            first_wait
        } else {
            std::time::Duration::from_secs(3600)
        };
        let Some(state) = subscriber.next(wait).map_err(|e| fail(1, e.to_string()))? else {
            if n == 0 {
                return Err(fail(
                    3,
                    format!(
                        "no state on iceoryx2 service {:?} within {wait_s} s (is pinpointd running \
                         with pipeline.shm_state_topic and the same --prefix?)",
                        subscriber.name()
                    ),
                ));
            }
            continue;
        };
        if json_out {
            print_json("pinpoint.v1.LanderState", &state)?;
        } else {
            print_state(&state);
        }
        n += 1;
        if count.is_some_and(|c| n >= c) {
            return Ok(());
        }
        if let Some(p) = period {
            std::thread::sleep(p);
        }
    }
}

/// `site --via shm`: the current answer of the sites topic (the topic keeps the newest one).
fn site_shm(prefix: &str, json_out: bool, top_k: u32, wait_s: f64) -> Result<(), Failure> {
    if !(wait_s.is_finite() && wait_s > 0.0) {
        return Err(fail(
            2,
            format!("--wait-s must be a positive number, got {wait_s}"),
        ));
    }
    let subscriber = ShmSitesSubscriber::new(prefix).map_err(|e| fail(3, e.to_string()))?;
    let Some(update) = subscriber
        .next(std::time::Duration::from_secs_f64(wait_s))
        .map_err(|e| fail(1, e.to_string()))?
    else {
        return Err(fail(
            3,
            format!(
                "no sites on iceoryx2 service {:?} within {wait_s} s (is pinpointd running \
                 with pipeline.shm_sites_topic and the same --prefix?)",
                subscriber.name()
            ),
        ));
    };
    let mut ranked = update.answer.map_err(|reason| {
        fail(
            1,
            format!(
                "sites unavailable (snapshot {}): {reason}",
                update.snapshot_seq
            ),
        )
    })?;
    ranked.sites.sites.truncate(top_k.max(1) as usize);
    if json_out {
        return print_json("pinpoint.v1.LandingSites", &ranked.sites);
    }
    print_sites(&ranked.sites);
    if let Some(p) = &ranked.egress_path {
        println!(
            "egress of #0: {:.1} m, reach {:.1} m, {} waypoints{}",
            p.length_m,
            p.reach_m,
            ranked.egress_waypoints_total,
            if ranked.egress_truncated() {
                format!(" (the topic carries the first {})", p.waypoints_map_m.len())
            } else {
                String::new()
            }
        );
    }
    Ok(())
}

fn print_sites(sites: &v1::LandingSites) {
    for (rank, s) in sites.sites.iter().enumerate() {
        println!(
            "#{rank} at {} score {:.3} slope {:.2} deg roughness {:.2} m yaw {:.1} deg egress {:.0} m",
            fmt_vec(&s.position_map_m),
            s.score,
            s.slope_rad.to_degrees(),
            s.roughness_m,
            s.yaw_rad.to_degrees(),
            s.egress_length_m
        );
    }
}

/// How long `publish --via shm` keeps its ports open after the last frame.
const SHM_LINGER: std::time::Duration = std::time::Duration::from_millis(100);

/// A failure with its exit status.
struct Failure {
    code: u8,
    message: String,
}

fn fail(code: u8, message: impl Into<String>) -> Failure {
    Failure {
        code,
        message: message.into(),
    }
}

impl From<pinpoint_client::ClientError> for Failure {
    fn from(e: pinpoint_client::ClientError) -> Self {
        let code = match e {
            pinpoint_client::ClientError::Connect { .. } => 3,
            pinpoint_client::ClientError::BadUrl { .. } => 2,
            pinpoint_client::ClientError::Rpc(_) => 1,
        };
        fail(code, e.to_string())
    }
}

fn print_json<M: prost::Message>(name: &str, m: &M) -> Result<(), Failure> {
    let v = json::to_json(name, m).map_err(|e| fail(1, e.to_string()))?;
    println!("{v}");
    Ok(())
}

fn fmt_vec(v: &Option<v1::Vector3>) -> String {
    v.as_ref().map_or("-".into(), |v| {
        format!("({:.3}, {:.3}, {:.3})", v.x, v.y, v.z)
    })
}

/// A number with three decimals, or in scientific notation when that would show only zeros.
fn num(x: f64) -> String {
    if x != 0.0 && x.abs() < 0.01 {
        format!("{x:.2e}")
    } else {
        format!("{x:.3}")
    }
}

fn sigma_of(cov: &[f64]) -> String {
    if cov.len() == 9 {
        let s: Vec<String> = [0, 4, 8]
            .iter()
            .map(|&i| num(cov.get(i).copied().unwrap_or(f64::NAN).sqrt()))
            .collect();
        format!(" ± ({})", s.join(", "))
    } else {
        String::new()
    }
}

fn print_state(s: &v1::LanderState) {
    println!(
        "t = {:.3} s (snapshot {})",
        s.t_ns as f64 * 1e-9,
        s.snapshot_seq
    );
    let vec_fields: [(&str, &Option<v1::Vector3Estimate>); 7] = [
        ("position_map_m", &s.position_map_m),
        ("velocity_map_m_s", &s.velocity_map_m_s),
        ("velocity_body_m_s", &s.velocity_body_m_s),
        ("angular_rate_body_rad_s", &s.angular_rate_body_rad_s),
        ("gravity_direction_map", &s.gravity_direction_map),
        ("gravity_direction_body", &s.gravity_direction_body),
        ("flow_velocity_map_m_s", &s.flow_velocity_map_m_s),
    ];
    for (name, e) in vec_fields {
        if let Some(e) = e {
            println!(
                "  {name:<24} {}{}  [{}]",
                fmt_vec(&e.value),
                sigma_of(&e.covariance),
                e.source
            );
        }
    }
    if let Some(a) = &s.attitude {
        let q = a.attitude.unwrap_or_default();
        println!(
            "  {:<24} (w {:.5}, x {:.5}, y {:.5}, z {:.5}){}  [{}]",
            "attitude",
            q.w,
            q.x,
            q.y,
            q.z,
            sigma_of(&a.covariance),
            a.source
        );
    }
    for (name, e) in [
        ("altitude_agl_m", &s.altitude_agl_m),
        ("time_to_contact_s", &s.time_to_contact_s),
        ("flow_time_to_contact_s", &s.flow_time_to_contact_s),
    ] {
        if let Some(e) = e {
            println!(
                "  {name:<24} {:.3} ± {:.3}  [{}]",
                e.value, e.sigma, e.source
            );
        }
    }
    if let Some(g) = &s.ground_slope {
        println!(
            "  {:<24} {:.2} deg  [{}]",
            "ground_slope",
            g.slope_rad.to_degrees(),
            g.source
        );
    }
    for u in &s.unavailable {
        println!("  {:<24} unavailable: {}", u.field, u.reason);
    }
    println!("  sensors:");
    for h in &s.sensors {
        let status = v1::SensorStatus::try_from(h.status)
            .map(|st| {
                st.as_str_name()
                    .trim_start_matches("SENSOR_STATUS_")
                    .to_lowercase()
            })
            .unwrap_or_else(|_| "?".into());
        let reason = if h.reason.is_empty() {
            String::new()
        } else {
            format!(" ({})", h.reason)
        };
        println!("    {:<10} {:<13} {status}{reason}", h.sensor_id, h.kind);
    }
}

fn print_stats(s: &v1::Stats) {
    println!(
        "accepted {}  rejected {}  queue-dropped {}  snapshots {}  uptime {:.1} s",
        s.accepted_total,
        s.rejected_total,
        s.queue_dropped_total,
        s.snapshots_published,
        s.uptime_s
    );
    println!(
        "  {:<12} {:<13} {:>9} {:>9} {:>9} {:>8}  rejected by reason",
        "sensor", "kind", "accepted", "shm", "grpc", "dropped"
    );
    for x in &s.sensors {
        let reasons: Vec<String> = x
            .rejected
            .iter()
            .map(|r| format!("{}={}", r.reason, r.count))
            .collect();
        println!(
            "  {:<12} {:<13} {:>9} {:>9} {:>9} {:>8}  {}",
            x.sensor_id,
            x.kind,
            x.accepted,
            x.accepted_shm,
            x.accepted_grpc,
            x.queue_dropped,
            reasons.join(" ")
        );
    }
}

/// An ingest summary: the counts, then each listed rejection.
fn print_summary(s: &v1::IngestSummary) {
    println!("accepted {} rejected {}", s.accepted, s.rejected);
    for r in &s.rejections {
        println!(
            "  frame {} ({}): {}: {}",
            r.index, r.sensor_id, r.reason, r.message
        );
    }
}

/// The frames of a JSON-lines or MCAP file (a `.mcap` name or the MCAP magic bytes).
fn read_frames(file: &Path) -> Result<Vec<v1::SensorFrame>, Failure> {
    let name = file.display().to_string();
    let bytes = if name == "-" {
        let mut bytes = Vec::new();
        std::io::Read::read_to_end(&mut std::io::stdin(), &mut bytes)
            .map_err(|e| fail(2, format!("cannot read standard input: {e}")))?;
        bytes
    } else {
        std::fs::read(file).map_err(|e| fail(2, format!("cannot read {name}: {e}")))?
    };
    let mcap_name = file
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    if mcap_name || pinpoint_client::mcap_log::is_mcap(&bytes) {
        return pinpoint_client::mcap_log::read_frames(&bytes)
            .map_err(|e| fail(2, format!("{name}: {e}\nnothing was sent")));
    }
    let text = String::from_utf8(bytes).map_err(|e| {
        fail(
            2,
            format!("{name}: neither JSON lines (not UTF-8: {e}) nor an MCAP file"),
        )
    })?;
    let mut frames = Vec::new();
    let mut errors = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match json::from_json::<v1::SensorFrame>("pinpoint.v1.SensorFrame", line) {
            Ok(f) => frames.push(f),
            Err(e) => errors.push(format!("{name}:{}: {e}", i + 1)),
        }
    }
    if !errors.is_empty() {
        return Err(fail(
            2,
            format!(
                "{}\nnothing was sent: {} of the lines do not parse",
                errors.join("\n"),
                errors.len()
            ),
        ));
    }
    Ok(frames)
}

#[allow(clippy::too_many_arguments)]
async fn simulate(
    scenario: &str,
    seed: Option<u64>,
    via: Option<&str>,
    print_scenario: bool,
    duration_s: Option<f64>,
    fast: bool,
    server: &str,
    prefix: &str,
) -> Result<(), Failure> {
    use pinpoint_client::mcap_log::{McapLog, WriteSeek};
    use pinpoint_client::simulate::{self, Pace, SimulateError, Sink};
    let config = simulate::scenario(scenario, seed).map_err(|e| fail(2, e.to_string()))?;
    if print_scenario {
        print!("{}", config.to_toml().map_err(|e| fail(1, e.to_string()))?);
        return Ok(());
    }
    let Some(via) = via else {
        return Err(fail(
            2,
            "--via is required (shm, grpc, jsonl:OUT or mcap:OUT)",
        ));
    };
    let seed = config.seed;
    let duration_s = duration_s.unwrap_or_else(|| simulate::default_duration_s(&config));
    let sink = match via {
        "shm" => Sink::Shm(Box::new(
            ShmPublisher::new(prefix).map_err(|e| fail(3, e.to_string()))?,
        )),
        "grpc" => Sink::Grpc(GrpcPublisher::connect(server).await?),
        "jsonl:-" => Sink::Jsonl(Box::new(std::io::BufWriter::new(std::io::stdout()))),
        "mcap:-" => {
            return Err(fail(
                2,
                "--via mcap:-: an MCAP file cannot go to standard output (its writer seeks back \
                 to finish it); give a file path, e.g. --via mcap:descent.mcap",
            ));
        }
        other => match (other.strip_prefix("jsonl:"), other.strip_prefix("mcap:")) {
            (Some(path), _) if !path.is_empty() => Sink::Jsonl(Box::new(std::io::BufWriter::new(
                std::fs::File::create(path)
                    .map_err(|e| fail(2, format!("cannot create {path}: {e}")))?,
            ))),
            (_, Some(path)) if !path.is_empty() => {
                let file = std::fs::File::create(path)
                    .map_err(|e| fail(2, format!("cannot create {path}: {e}")))?;
                let out: Box<dyn WriteSeek> = Box::new(std::io::BufWriter::new(file));
                Sink::Mcap(Box::new(
                    McapLog::new(out).map_err(|e| fail(1, format!("{path}: {e}")))?,
                ))
            }
            _ => {
                return Err(fail(
                    2,
                    format!("--via {other:?}: expected shm, grpc, jsonl:OUT or mcap:OUT"),
                ));
            }
        },
    };
    let to_stdout = via == "jsonl:-";
    let pace = if fast { Pace::Fast } else { Pace::Realtime };
    let report = simulate::run(
        simulate::Frames::Live(Box::new(config)),
        duration_s,
        pace,
        sink,
    )
    .await
    .map_err(|e| match e {
        SimulateError::Client(c) => Failure::from(c),
        SimulateError::BadDuration(_) | SimulateError::UnknownScenario(_) => fail(2, e.to_string()),
        other => fail(1, other.to_string()),
    })?;
    let summary = format!(
        "simulated {:.1} s of {scenario} (seed {seed}) in {:.1} s: {} frames",
        report.sim_time_s, report.wall_time_s, report.frames
    );
    if to_stdout {
        eprintln!("{summary}");
    } else {
        println!("{summary}");
    }
    if let Some(s) = &report.ingest {
        print!("pinpointd ");
        print_summary(s);
    }
    if report.unheard > 0 {
        return Err(fail(
            3,
            format!(
                "{} frame(s) reached no subscriber: is pinpointd running with ingest.shm_prefix = {prefix:?}?",
                report.unheard
            ),
        ));
    }
    Ok(())
}

async fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Render {
            scenario,
            seed,
            at_time,
            cell_size_m,
            out,
        } => {
            let config = pinpoint_client::simulate::scenario(&scenario, seed)
                .map_err(|e| fail(2, e.to_string()))?;
            let written = pinpoint_client::render::render(config, at_time, cell_size_m, &out)
                .map_err(|e| {
                    let code = match e {
                        pinpoint_client::render::RenderError::BadTime(_)
                        | pinpoint_client::render::RenderError::Grid(_) => 2,
                        _ => 1,
                    };
                    fail(code, e.to_string())
                })?;
            for line in written {
                println!("{line}");
            }
        }
        Command::RenderFlow(args) => {
            let written = pinpoint_client::render_flow::run(&args)
                .map_err(|e| fail(e.exit_code(), e.to_string()))?;
            for line in written {
                println!("{line}");
            }
        }
        Command::Bench(BenchCommand::Flow {
            seed,
            runs,
            python,
            json: _,
        }) => {
            let figures = pinpoint_client::bench_flow::run(seed, runs as usize, python.as_deref())
                .map_err(|e| fail(1, e.to_string()))?;
            println!("{figures}");
        }
        Command::Bench(BenchCommand::State {
            seed,
            runs,
            log_dir,
            json: _,
        }) => {
            let figures = pinpoint_client::bench_state::state(seed, runs, log_dir.as_deref())
                .map_err(|e| fail(1, e.to_string()))?;
            println!("{figures}");
        }
        Command::Bench(BenchCommand::PaperTables {
            seed,
            aristarchus,
            write,
            json: _,
        }) => {
            use pinpoint_client::paper_tables;
            let tables = paper_tables::paper_tables(seed, Some(&aristarchus))
                .map_err(|e| fail(1, e.to_string()))?;
            if let Some(path) = write {
                paper_tables::write_into(&path, &paper_tables::markdown(&tables))
                    .map_err(|e| fail(2, e.to_string()))?;
            }
            println!("{tables}");
        }
        Command::Bench(BenchCommand::Fusion {
            seed,
            python,
            json: _,
        }) => {
            let figures = pinpoint_client::fusion_eval::bench_fusion(seed, python.as_deref())
                .map_err(|e| fail(1, e.to_string()))?;
            println!("{figures}");
        }
        Command::Eval(EvalCommand::Fusion {
            truth,
            band,
            image,
            fraction,
            noise_m,
            seed,
            method,
            iterations,
            weights,
            json: _,
        }) => {
            use pinpoint_client::fusion_eval::{EvalError, eval_fusion};
            let (method, params) = (method.method(), weights.params());
            let figures = eval_fusion(
                &truth, band, &image, fraction, noise_m, seed, method, iterations, &params,
            )
            .map_err(|e| match e {
                EvalError::Fusion(_) => fail(1, e.to_string()),
                _ => fail(2, e.to_string()),
            })?;
            println!("{figures}");
        }
        Command::Fuse {
            image,
            lidar,
            like,
            out,
            method,
            iterations,
            weights,
        } => {
            use pinpoint_client::fusion_eval::EvalError;
            let summary = pinpoint_client::fuse::fuse_files(&pinpoint_client::fuse::FuseRequest {
                image: &image,
                lidar: &lidar,
                like: &like,
                out: &out,
                method: method.method(),
                iterations,
                params: weights.params(),
            })
            .map_err(|e| match e {
                EvalError::Fusion(_) => fail(1, e.to_string()),
                _ => fail(2, e.to_string()),
            })?;
            println!("{summary}");
        }
        Command::Hazard(args) => {
            let summary = pinpoint_client::hazard_cmd::run_hazard(&args).map_err(|e| fail(2, e))?;
            println!("{summary}");
        }
        Command::Flow(args) => {
            let summary =
                pinpoint_client::flow_cmd::run_flow(&args).map_err(|e| fail(2, e.to_string()))?;
            println!("{summary}");
        }
        Command::Eval(EvalCommand::Flow(args)) => {
            let figures = pinpoint_client::flow_cmd::run_eval_flow(&args)
                .map_err(|e| fail(2, e.to_string()))?;
            println!("{figures}");
        }
        Command::Slope(args) => {
            pinpoint_client::slope_cmd::run(&args).map_err(|e| fail(2, e.to_string()))?;
        }
        Command::Plan(args) => {
            let answer = pinpoint_client::plan_cmd::run(&args)
                .map_err(|e| fail(e.exit_code(), e.to_string()))?;
            println!("{answer}");
        }
        Command::Bench(BenchCommand::E2e {
            pinpointd,
            duration_s,
            clients,
            query_rate_hz,
            load_factor,
            json: _,
        }) => {
            let args = pinpoint_client::bench_e2e::E2eArgs {
                pinpointd,
                duration_s,
                clients,
                query_rate_hz,
                load_factor,
            };
            pinpoint_client::bench_e2e::check(&args).map_err(|e| fail(2, e))?;
            let figures = pinpoint_client::bench_e2e::run(&args)
                .await
                .map_err(|e| fail(1, e))?;
            println!("{figures:#}");
        }
        Command::Bench(BenchCommand::Hazard {
            seed,
            runs,
            json: _,
        }) => {
            let figures = pinpoint_client::bench_hazard::run(seed, runs).map_err(|e| fail(1, e))?;
            println!("{figures}");
        }
        Command::Bench(BenchCommand::Sim {
            seed,
            runs,
            shadows,
            json: _,
        }) => {
            let figures = pinpoint_client::bench::sim(seed, runs, shadows)
                .map_err(|e| fail(1, e.to_string()))?;
            println!("{figures}");
        }
        Command::Simulate {
            scenario,
            seed,
            via,
            print_scenario,
            duration_s,
            fast,
            realtime: _,
            server,
            prefix,
        } => {
            simulate(
                &scenario,
                seed,
                via.as_deref(),
                print_scenario,
                duration_s,
                fast,
                &server,
                &prefix,
            )
            .await?
        }
        Command::State(a) => {
            let s = PerceptionClient::connect(&a.server).await?.state().await?;
            if a.json {
                print_json("pinpoint.v1.LanderState", &s)?;
            } else {
                print_state(&s);
            }
        }
        Command::FetchDem { server, args } => {
            use pinpoint_client::fetch_dem::{FetchError, run_fetch_dem};
            let summary = run_fetch_dem(&server, &args).await.map_err(|e| match e {
                FetchError::Usage(m) => fail(2, m),
                FetchError::Client(c) => Failure::from(c),
                FetchError::Output(m) => fail(1, m),
            })?;
            println!("{summary}");
        }
        Command::Stats(a) => {
            let s = PerceptionClient::connect(&a.server).await?.stats().await?;
            if a.json {
                print_json("pinpoint.v1.Stats", &s)?;
            } else {
                print_stats(&s);
            }
        }
        Command::Site {
            offline:
                ref offline @ pinpoint_client::hazard_cmd::SiteArgs {
                    dem: Some(ref dem), ..
                },
            top_k,
            ..
        } => {
            let answer = pinpoint_client::hazard_cmd::run_site(dem, offline, top_k as usize)
                .map_err(|e| fail(2, e))?;
            println!("{answer}");
        }
        Command::Site {
            server,
            top_k,
            via: Via::Shm,
            prefix,
            wait_s,
            ..
        } => site_shm(&prefix, server.json, top_k, wait_s)?,
        Command::Site { server, top_k, .. } => {
            let sites = PerceptionClient::connect(&server.server)
                .await?
                .landing_sites(top_k)
                .await?;
            if server.json {
                print_json("pinpoint.v1.LandingSites", &sites)?;
            } else {
                print_sites(&sites);
            }
        }
        Command::Watch {
            server,
            rate_hz,
            count,
            via: Via::Shm,
            prefix,
            wait_s,
        } => watch_shm(&prefix, server.json, rate_hz, count, wait_s)?,
        Command::Watch {
            server,
            rate_hz,
            count,
            via: Via::Grpc,
            ..
        } => {
            let mut client = PerceptionClient::connect(&server.server).await?;
            let mut stream = client.watch_state(rate_hz).await?;
            let mut n = 0u64;
            while let Some(state) = stream
                .message()
                .await
                .map_err(|s| Failure::from(pinpoint_client::ClientError::Rpc(s)))?
            {
                if server.json {
                    print_json("pinpoint.v1.LanderState", &state)?;
                } else {
                    print_state(&state);
                }
                n += 1;
                if count.is_some_and(|c| n >= c) {
                    break;
                }
            }
        }
        Command::Publish {
            file,
            via,
            server,
            prefix,
        } => {
            let frames = read_frames(&file)?;
            match via {
                Via::Grpc => send_grpc(&server, frames, Pacer::new(None)).await?,
                Via::Shm => send_shm(&prefix, &frames, Pacer::new(None))?,
            }
        }
        Command::Replay {
            file,
            via,
            speed,
            fast,
            server,
            prefix,
        } => {
            if !(speed.is_finite() && speed >= 0.0) {
                return Err(fail(
                    2,
                    format!(
                        "--speed must be 0 (as fast as possible) or a positive factor, got {speed}"
                    ),
                ));
            }
            let pacer = Pacer::new((!fast && speed > 0.0).then_some(speed));
            let frames = read_frames(&file)?;
            match via {
                Via::Grpc => send_grpc(&server, frames, pacer).await?,
                Via::Shm => send_shm(&prefix, &frames, pacer)?,
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    pinpoint_core::memory::keep_freed_memory();
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("pinpoint: cannot start the async runtime: {e}");
            return ExitCode::from(1);
        }
    };
    match runtime.block_on(run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("pinpoint: {}", f.message);
            ExitCode::from(f.code)
        }
    }
}
