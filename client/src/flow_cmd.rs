//! `pinpoint flow` and `pinpoint eval flow`: pyramidal Lucas-Kanade between two grey PNG frames
//! ([`pinpoint_core::vision::lk`]), written as tracks or scored against a Middlebury `.flo`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use pinpoint_core::frame::Pixels;
use pinpoint_core::vision::features::{self, CornerParams};
use pinpoint_core::vision::lk::{self, FlowError, LkParams, Track};
use pinpoint_core::vision::{GrayImage, ImageError};
use pinpoint_sim::io::{self, IoError};

/// The tracker settings both commands share.
#[derive(Debug, Clone, clap::Args)]
pub struct TrackerArgs {
    /// Track points on a grid this many pixels apart (the first at half a step from the
    /// top-left corner). The default when --features is not given: 16.
    #[arg(long, conflicts_with = "features")]
    pub grid: Option<usize>,
    /// Track up to N Shi-Tomasi corners of the first frame instead of a grid.
    #[arg(long)]
    pub features: Option<usize>,
    /// Window side, pixels (the seed paper's 4, the usual 21).
    #[arg(long, default_value_t = 21)]
    pub window: usize,
    /// Pyramid levels, the image itself included (OpenCV's maxLevel + 1).
    #[arg(long, default_value_t = 4)]
    pub levels: usize,
    /// Gauss-Newton iterations per level at most.
    #[arg(long, default_value_t = 30)]
    pub iterations: usize,
    /// Forward-backward check: lose tracks that come back farther than this, pixels.
    #[arg(long)]
    pub fb_px: Option<f32>,
    /// Window pixel weights: a Gaussian about the centre with this sigma as a fraction of the
    /// window's side; 0 weighs every pixel the same (OpenCV's and the seed paper's).
    #[arg(long, default_value_t = 0.4)]
    pub window_sigma: f32,
    /// Blur the pyramid's finest level by a Gaussian of this sigma, pixels, before tracking
    /// (default 0: none). It takes out a camera's white noise where the texture is coarser:
    /// 0.8 on the simulated descent frames; noise-free frames with fine texture (Middlebury)
    /// track better without.
    #[arg(long, default_value_t = LkParams::default().base_sigma_px)]
    pub base_sigma: f32,
    /// Fit an affine warp of the window (zoom, rotation, shear) at the finest level once the
    /// translation has converged, or a translation alone (false: OpenCV's and the seed
    /// paper's model). It pays on wide windows where the motion changes across the window.
    #[arg(long, default_value_t = LkParams::default().affine, action = clap::ArgAction::Set)]
    pub affine: bool,
    /// Build the pyramids and track this many times; the times reported are the medians.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub repeat: u32,
}

impl TrackerArgs {
    fn params(&self) -> LkParams {
        LkParams {
            window_px: self.window,
            levels: self.levels,
            max_iterations: self.iterations,
            forward_backward_px: self.fb_px,
            window_sigma_fraction: self.window_sigma,
            base_sigma_px: self.base_sigma,
            affine: self.affine,
            ..LkParams::default()
        }
    }
}

/// `pinpoint flow` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct FlowArgs {
    /// The first frame, a grey (or colour, read as luma) PNG.
    pub frame0: PathBuf,
    /// The second frame, the same size.
    pub frame1: PathBuf,
    #[command(flatten)]
    pub tracker: TrackerArgs,
    /// The tracks to write: CSV `x,y,u,v,status`, pixels with pixel centres at integers;
    /// status 1 for a good track, 0 for a lost one (whose u and v are 0).
    #[arg(long)]
    pub out: PathBuf,
    /// Frame-to-frame motion fitted to the good tracks by RANSAC (inlier threshold 1 px), in
    /// the JSON: the 3x3 matrix taking frame0 pixels to frame1 (for registering the frames),
    /// its inliers and error, and its rotation, scale and translation at the image centre.
    #[arg(long, value_enum, default_value = "homography")]
    pub motion: MotionArg,
    /// Print a JSON summary instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The motion model `pinpoint flow` fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MotionArg {
    Homography,
    Affine,
    None,
}

/// The motion fitted to the good tracks, as JSON (`{"error": ...}` when there is none).
pub fn motion_json(
    tracks: &[Track],
    model: MotionArg,
    width: usize,
    height: usize,
) -> serde_json::Value {
    use pinpoint_core::vision::motion::{
        AffineParts, Correspondence, MotionModel, RansacParams, fit_motion,
    };
    let model = match model {
        MotionArg::None => return serde_json::Value::Null,
        MotionArg::Homography => MotionModel::Homography,
        MotionArg::Affine => MotionModel::Affine,
    };
    let matches: Vec<Correspondence> = tracks
        .iter()
        .filter(|t| t.is_tracked())
        .map(|t| Correspondence {
            from_px: [f64::from(t.from_px[0]), f64::from(t.from_px[1])],
            to_px: [f64::from(t.to_px[0]), f64::from(t.to_px[1])],
        })
        .collect();
    let params = RansacParams {
        model,
        ..RansacParams::default()
    };
    match fit_motion(&matches, &params) {
        Err(e) => serde_json::json!({ "model": model.to_string(), "error": e.to_string() }),
        Ok(fit) => {
            let centre = [width as f64 / 2.0, height as f64 / 2.0];
            let parts = fit
                .local_affine(centre)
                .and_then(|a| AffineParts::from_matrix(&a));
            // Row-major: the transpose's column-major storage.
            let transposed = fit.matrix.transpose();
            let rows: Vec<&[f64]> = transposed.as_slice().chunks(3).collect();
            serde_json::json!({
                "model": model.to_string(),
                "matrix": rows,
                "inliers": fit.inlier_count,
                "tracks": matches.len(),
                "rms_error_px": fit.rms_error_px,
                "at_centre": parts.map(|p| serde_json::json!({
                    "rotation_deg": p.rotation_rad.to_degrees(),
                    "scale": p.scale,
                    "translation_px": fit.apply(centre).map(|c| [c[0] - centre[0], c[1] - centre[1]]),
                })),
            })
        }
    }
}

/// `pinpoint eval flow` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalFlowArgs {
    /// The first frame, a grey (or colour, read as luma) PNG.
    pub frame0: PathBuf,
    /// The second frame, the same size.
    pub frame1: PathBuf,
    /// Ground truth from frame0 to frame1, Middlebury `.flo` (components above 1e9 unknown).
    pub truth: PathBuf,
    #[command(flatten)]
    pub tracker: TrackerArgs,
    /// Also write the tracks, as `pinpoint flow --out` does.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print JSON (the only format; accepted for symmetry with the other commands).
    #[arg(long)]
    pub json: bool,
}

/// Why a flow command failed. All are about the inputs (exit status 2).
#[derive(Debug, thiserror::Error)]
pub enum FlowCmdError {
    #[error("{arg}: {source}")]
    Read {
        arg: &'static str,
        #[source]
        source: IoError,
    },
    #[error("{arg} {path}: {source}")]
    Image {
        arg: &'static str,
        path: String,
        #[source]
        source: ImageError,
    },
    #[error("{0}")]
    Flow(#[from] FlowError),
    #[error("--grid 0: the grid step must be at least 1 pixel")]
    ZeroGrid,
    #[error(
        "truth {path} is {truth_w} x {truth_h} but the frames are {w} x {h}: it must be the \
         flow of these frames"
    )]
    TruthSize {
        path: String,
        truth_w: usize,
        truth_h: usize,
        w: usize,
        h: usize,
    },
    #[error("--out {path}: {source}")]
    Write {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// Tracks between two frames and how long each part took.
#[derive(Debug, Clone)]
pub struct FlowRun {
    pub width: usize,
    pub height: usize,
    pub params: LkParams,
    pub tracks: Vec<Track>,
    pub pyramid_ms: f64,
    pub track_ms: f64,
}

impl FlowRun {
    pub fn tracked(&self) -> usize {
        self.tracks.iter().filter(|t| t.is_tracked()).count()
    }

    /// Lost tracks by reason.
    pub fn lost_by_reason(&self) -> BTreeMap<&'static str, usize> {
        let mut counts = BTreeMap::new();
        for t in self.tracks.iter().filter(|t| !t.is_tracked()) {
            *counts.entry(t.status.as_str()).or_insert(0) += 1;
        }
        counts
    }
}

fn read_frame(arg: &'static str, path: &Path) -> Result<GrayImage, FlowCmdError> {
    let png = io::read_png(path).map_err(|source| FlowCmdError::Read { arg, source })?;
    let image = match &png.pixels {
        Pixels::Gray8(p) => GrayImage::from_u8(arg, png.width, png.height, p),
        Pixels::Gray16(p) => GrayImage::from_u16(arg, png.width, png.height, p),
    };
    image.map_err(|source| FlowCmdError::Image {
        arg,
        path: path.display().to_string(),
        source,
    })
}

/// Reads both frames and tracks the chosen points from the first into the second.
pub fn run_tracker(
    frame0: &Path,
    frame1: &Path,
    args: &TrackerArgs,
) -> Result<FlowRun, FlowCmdError> {
    let params = args.params();
    params.validate()?;
    let a = read_frame("frame0", frame0)?;
    let b = read_frame("frame1", frame1)?;
    a.same_size("frame0", &b, "frame1")
        .map_err(|e| FlowCmdError::Flow(e.into()))?;
    let points = match (args.features, args.grid) {
        (Some(n), _) => features::shi_tomasi(
            &a,
            &CornerParams {
                max_corners: n,
                ..CornerParams::default()
            },
        ),
        (None, Some(0)) => return Err(FlowCmdError::ZeroGrid),
        (None, step) => features::grid_points(a.width(), a.height(), step.unwrap_or(16)),
    };
    let (mut pyramid_ms, mut track_ms) = (Vec::new(), Vec::new());
    let mut tracks = Vec::new();
    for _ in 0..args.repeat {
        let start = Instant::now();
        let (pa, pb) = (lk::pyramid_for(&a, &params), lk::pyramid_for(&b, &params));
        pyramid_ms.push(start.elapsed().as_secs_f64() * 1e3);
        let start = Instant::now();
        tracks = lk::track(&pa, &pb, &points, &params)?;
        track_ms.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let (pyramid_ms, track_ms) = (median(pyramid_ms), median(track_ms));
    Ok(FlowRun {
        width: a.width(),
        height: a.height(),
        params,
        tracks,
        pyramid_ms,
        track_ms,
    })
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied().unwrap_or(0.0)
}

/// The tracks as CSV, `x,y,u,v,status`.
pub fn tracks_csv(tracks: &[Track]) -> String {
    let mut csv = String::from("x,y,u,v,status\n");
    for t in tracks {
        let [u, v] = t.flow_px().unwrap_or([0.0, 0.0]);
        let _ = writeln!(
            csv,
            "{},{},{},{},{}",
            t.from_px[0],
            t.from_px[1],
            u,
            v,
            u8::from(t.is_tracked())
        );
    }
    csv
}

fn write_tracks(path: &Path, tracks: &[Track]) -> Result<(), FlowCmdError> {
    std::fs::write(path, tracks_csv(tracks)).map_err(|source| FlowCmdError::Write {
        path: path.display().to_string(),
        source,
    })
}

/// `pinpoint flow`: returns the summary line to print.
pub fn run_flow(args: &FlowArgs) -> Result<String, FlowCmdError> {
    let run = run_tracker(&args.frame0, &args.frame1, &args.tracker)?;
    write_tracks(&args.out, &run.tracks)?;
    let points = run.tracks.len();
    let tracked = run.tracked();
    let fraction = if points == 0 {
        None
    } else {
        Some(tracked as f64 / points as f64)
    };
    if !args.json {
        return Ok(format!(
            "{tracked} of {points} points tracked ({}x{} window, {} levels) in {:.2} ms \
             (pyramids {:.2} ms); wrote {}",
            run.params.window_px,
            run.params.window_px,
            run.params.levels,
            run.track_ms,
            run.pyramid_ms,
            args.out.display()
        ));
    }
    Ok(serde_json::json!({
        "frame0": args.frame0.display().to_string(),
        "frame1": args.frame1.display().to_string(),
        "width": run.width,
        "height": run.height,
        "window_px": run.params.window_px,
        "levels": run.params.levels,
        "points": points,
        "tracked": tracked,
        "tracked_fraction": fraction,
        "lost": run.lost_by_reason(),
        "ms": run.pyramid_ms + run.track_ms,
        "pyramid_ms": run.pyramid_ms,
        "track_ms": run.track_ms,
        "out": args.out.display().to_string(),
        "motion": motion_json(&run.tracks, args.motion, run.width, run.height),
    })
    .to_string())
}

/// The score of tracks against a dense ground truth.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FlowScore {
    /// Mean and median end-point error over the tracked points with known truth, pixels
    /// (None when no such point).
    pub epe_mean_px: Option<f64>,
    pub epe_median_px: Option<f64>,
    /// Tracked share of the points with known truth.
    pub tracked_fraction: Option<f64>,
    /// Points with known truth, and how many of them were tracked.
    pub points: usize,
    pub tracked: usize,
}

/// Scores `tracks` (starting on pixel centres) against `truth`.
pub fn score(tracks: &[Track], truth: &io::FlowField) -> FlowScore {
    let mut errors = Vec::new();
    let mut points = 0;
    for t in tracks {
        let (x, y) = (t.from_px[0].round(), t.from_px[1].round());
        if x < 0.0 || y < 0.0 || x >= truth.width as f32 || y >= truth.height as f32 {
            continue;
        }
        let index = y as usize * truth.width + x as usize;
        let (Some(&gu), Some(&gv)) = (truth.u.get(index), truth.v.get(index)) else {
            continue;
        };
        if !truth.is_known(index) {
            continue;
        }
        points += 1;
        if let Some([u, v]) = t.flow_px() {
            errors.push((f64::from(u) - f64::from(gu)).hypot(f64::from(v) - f64::from(gv)));
        }
    }
    let tracked = errors.len();
    let mean = (!errors.is_empty()).then(|| errors.iter().sum::<f64>() / errors.len() as f64);
    errors.sort_by(f64::total_cmp);
    let median = (!errors.is_empty()).then(|| {
        let n = errors.len();
        let (lo, hi) = (errors.get((n - 1) / 2), errors.get(n / 2));
        match (lo, hi) {
            (Some(a), Some(b)) => 0.5 * (a + b),
            _ => f64::NAN,
        }
    });
    FlowScore {
        epe_mean_px: mean,
        epe_median_px: median,
        tracked_fraction: (points > 0).then(|| tracked as f64 / points as f64),
        points,
        tracked,
    }
}

/// `pinpoint eval flow`: returns the JSON line to print.
pub fn run_eval_flow(args: &EvalFlowArgs) -> Result<String, FlowCmdError> {
    let truth = io::read_flo(&args.truth).map_err(|source| FlowCmdError::Read {
        arg: "truth",
        source,
    })?;
    let run = run_tracker(&args.frame0, &args.frame1, &args.tracker)?;
    if (truth.width, truth.height) != (run.width, run.height) {
        return Err(FlowCmdError::TruthSize {
            path: args.truth.display().to_string(),
            truth_w: truth.width,
            truth_h: truth.height,
            w: run.width,
            h: run.height,
        });
    }
    if let Some(out) = &args.out {
        write_tracks(out, &run.tracks)?;
    }
    let s = score(&run.tracks, &truth);
    Ok(serde_json::json!({
        "epe_mean_px": s.epe_mean_px,
        "epe_median_px": s.epe_median_px,
        "tracked_fraction": s.tracked_fraction,
        "ms": run.pyramid_ms + run.track_ms,
        "pyramid_ms": run.pyramid_ms,
        "track_ms": run.track_ms,
        "points": s.points,
        "tracked": s.tracked,
        "lost": run.lost_by_reason(),
        "window_px": run.params.window_px,
        "levels": run.params.levels,
    })
    .to_string())
}
