//! `pinpoint render-flow`: a simulated descent-camera frame pair with its exact ground-truth
//! optical flow ([`pinpoint_sim::flow_pair`]), written as files other tools read:
//!
//! - `frame0.png`, `frame1.png`: the two 8-bit grey frames, `dt_s` apart;
//! - `flow.flo`: Middlebury flow from frame 0 to frame 1, OpenCV convention (the value at
//!   (row, col) is the motion of point `(x, y) = (col, row)`, pixel centres at integers);
//!   unknown pixels (sky, leaving frame 1, occluded) are written as 1e10, Middlebury's unknown;
//! - `truth.json`: the camera's velocity in the map frame, its heights above the ground, the
//!   true time to contact, the intrinsics, the camera-to-map poses at both instants and the
//!   spec the pair was rendered from.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};
use pinpoint_sim::flow_pair::{FlowPair, FlowPairError, FlowPairSpec, flow_pair};
use pinpoint_sim::io::{self, FlowField, IoError};
use serde_json::json;

/// `pinpoint render-flow` arguments; every one left out takes [`FlowPairSpec::default`]'s
/// value.
#[derive(Debug, Clone, clap::Args)]
pub struct RenderFlowArgs {
    /// Output folder (created if needed).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the terrain and the camera noise (default 1).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Image width, pixels, 2 to 4096 (default 640).
    #[arg(long)]
    pub width: Option<usize>,
    /// Image height, pixels, 2 to 4096 (default 480).
    #[arg(long)]
    pub height: Option<usize>,
    /// Height of the camera above the mean terrain at t0, m (default 100).
    #[arg(long)]
    pub altitude_m: Option<f64>,
    /// Switch the camera's shot and read noise off (the frames are then the rendered DN,
    /// rounded).
    #[arg(long)]
    pub no_noise: bool,
}

impl RenderFlowArgs {
    /// The spec these arguments describe.
    pub fn spec(&self) -> FlowPairSpec {
        let d = FlowPairSpec::default();
        FlowPairSpec {
            seed: self.seed.unwrap_or(d.seed),
            width: self.width.unwrap_or(d.width),
            height: self.height.unwrap_or(d.height),
            altitude_m: self.altitude_m.unwrap_or(d.altitude_m),
            noise: d.noise && !self.no_noise,
            ..d
        }
    }
}

/// Why a pair could not be rendered or written.
#[derive(Debug, thiserror::Error)]
pub enum RenderFlowError {
    /// The spec is invalid (a bad argument): exit status 2.
    #[error("{0}")]
    Spec(#[from] FlowPairError),
    #[error("--out {path}: {source}")]
    Create {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Write(#[from] IoError),
    #[error("{path}: {source}")]
    WriteJson {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

impl RenderFlowError {
    /// The exit status: 2 for a bad argument, 1 when writing failed.
    pub fn exit_code(&self) -> u8 {
        match self {
            RenderFlowError::Spec(_) => 2,
            _ => 1,
        }
    }
}

/// The files of one written pair.
#[derive(Debug, Clone)]
pub struct PairFiles {
    pub frame0: PathBuf,
    pub frame1: PathBuf,
    pub flow: PathBuf,
    pub truth: PathBuf,
}

/// The ground truth of `pair` as a `.flo` field (unknown pixels NaN).
pub fn flow_field(pair: &FlowPair) -> FlowField {
    let (u, v) = pair
        .flow
        .iter()
        .map(|f| match f {
            Some([du, dv]) => (*du as f32, *dv as f32),
            None => (f32::NAN, f32::NAN),
        })
        .unzip();
    FlowField {
        width: pair.width(),
        height: pair.height(),
        u,
        v,
    }
}

fn vec3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// A camera-to-map pose as translation (m) and Hamilton quaternion, scalar first.
fn pose_json(pose: &Isometry3<f64>) -> serde_json::Value {
    let q = pose.rotation.quaternion();
    json!({
        "translation_map_m": vec3(&pose.translation.vector),
        "quaternion_wxyz": [q.w, q.i, q.j, q.k],
    })
}

/// The content of `truth.json`.
pub fn truth_json(pair: &FlowPair, spec: &FlowPairSpec) -> serde_json::Value {
    let k = pair.intrinsics();
    json!({
        "width": pair.width(),
        "height": pair.height(),
        "dt_s": pair.dt_s,
        "camera_velocity_map_m_s": vec3(&pair.camera_velocity_map_m_s()),
        "camera_velocity0_map_m_s": vec3(&pair.camera_velocity0_map_m_s),
        "camera_velocity1_map_m_s": vec3(&pair.camera_velocity1_map_m_s),
        "body_velocity_map_m_s": vec3(&pair.truth0.velocity_map_m_s),
        "angular_rate_body_rad_s": vec3(&pair.truth0.angular_rate_body_rad_s),
        "height_above_ground0_m": pair.height_above_ground0_m,
        "height_above_ground1_m": pair.height_above_ground1_m,
        "altitude_m": pair.altitude_m,
        "mean_terrain_elevation_m": pair.mean_terrain_elevation_m,
        "ttc_s": pair.ttc_s(),
        "intrinsics": {
            "fx": k.fx,
            "fy": k.fy,
            "cx": k.cx,
            "cy": k.cy,
            "note": "pinhole; the centre of pixel (row, col) is at (col + 0.5, row + 0.5); \
                     camera frame x right, y down, z along the boresight",
        },
        "camera_to_map0": pose_json(&pair.camera_to_map0()),
        "camera_to_map1": pose_json(&pair.camera_to_map1()),
        "known_flow_fraction": pair.known_fraction(),
        "flow_convention": "flow.flo at (row, col) is the motion of point (x, y) = (col, row) \
                            from frame0 to frame1, pixels (OpenCV); 1e10 = unknown",
        "spec": {
            "seed": spec.seed,
            "width": spec.width,
            "height": spec.height,
            "horizontal_fov_rad": spec.horizontal_fov_rad,
            "altitude_m": spec.altitude_m,
            "velocity_map_m_s": vec3(&spec.velocity_map_m_s),
            "angular_rate_body_rad_s": vec3(&spec.angular_rate_body_rad_s),
            "tilt_rad": spec.tilt_rad,
            "dt_s": spec.dt_s,
            "noise": spec.noise,
            "sun": spec.sun,
            "terrain": spec.terrain,
        },
    })
}

/// Writes `pair` (rendered from `spec`) into `out`, created if needed.
pub fn write_pair(
    pair: &FlowPair,
    spec: &FlowPairSpec,
    out: &Path,
) -> Result<PairFiles, RenderFlowError> {
    std::fs::create_dir_all(out).map_err(|source| RenderFlowError::Create {
        path: out.display().to_string(),
        source,
    })?;
    let files = PairFiles {
        frame0: out.join("frame0.png"),
        frame1: out.join("frame1.png"),
        flow: out.join("flow.flo"),
        truth: out.join("truth.json"),
    };
    for (path, frame) in [(&files.frame0, &pair.frame0), (&files.frame1, &pair.frame1)] {
        let image = io::GrayImage {
            width: frame.width,
            height: frame.height,
            pixels: frame.pixels.clone(),
        };
        io::write_png(path, &image)?;
    }
    io::write_flo(&files.flow, &flow_field(pair))?;
    let truth = truth_json(pair, spec);
    let text = serde_json::to_string_pretty(&truth).unwrap_or_else(|_| truth.to_string());
    std::fs::write(&files.truth, text + "\n").map_err(|source| RenderFlowError::WriteJson {
        path: files.truth.display().to_string(),
        source,
    })?;
    Ok(files)
}

/// `pinpoint render-flow`: renders the pair and writes it; returns the lines to print.
pub fn run(args: &RenderFlowArgs) -> Result<Vec<String>, RenderFlowError> {
    let spec = args.spec();
    let pair = flow_pair(&spec)?;
    let files = write_pair(&pair, &spec, &args.out)?;
    let ttc = pair
        .ttc_s()
        .map_or_else(|| "none".to_string(), |t| format!("{t:.2} s"));
    Ok(vec![
        files.frame0.display().to_string(),
        files.frame1.display().to_string(),
        files.flow.display().to_string(),
        files.truth.display().to_string(),
        format!(
            "{} x {} pair, {} s apart, seed {}: flow known at {:.1} % of the pixels; camera \
             {:.1} m above the ground at t1, time to contact {ttc}",
            pair.width(),
            pair.height(),
            pair.dt_s,
            spec.seed,
            100.0 * pair.known_fraction(),
            pair.height_above_ground1_m,
        ),
    ])
}
