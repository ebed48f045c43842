//! `pinpoint bench flow`: pyramidal Lucas-Kanade ([`pinpoint_core::vision::lk`]) on a
//! 1-megapixel simulated descent pair (1024 x 1024, [`FlowPairSpec::default`]'s textured
//! terrain and motion), one thread, with OpenCV's `calcOpticalFlowPyrLK` on the same points in
//! the same run where a Python with cv2 is found.
//!
//! Figures (medians of `runs` timed repetitions, ms):
//!
//! - `pyramid_1mp_ms`: one [`lk::pyramid_for`] of a 1024² frame;
//! - `track_1000_ms`: [`lk::track`] of 1000 points (a 40 x 25 lattice on pixel centres)
//!   between two prebuilt pyramids, 21 x 21 window, 4 levels, at most 30 iterations, a
//!   translation per window (the other settings [`LkParams::default`]'s);
//! - `frame_1000_ms`: one pyramid and the tracks, what each new frame of a sequence costs
//!   (the previous frame's pyramid is kept);
//! - `pair_1000_ms`: both pyramids and the tracks, what one `calcOpticalFlowPyrLK` call on two
//!   images does;
//! - `tracked`, `lost` (by reason), and the end-point error of the tracked points against the
//!   exact ground truth (`epe_mean_px`, `epe_median_px`; points with unknown truth left out).
//!
//! The timings are of the plain tracker (OpenCV's algorithm, so that `speed_ratio` compares
//! like with like). The tracks scored are the descent camera's setting: the finest level
//! blurred by [`lk::DESCENT_BASE_SIGMA_PX`], 0.8 px (the simulated camera's noise is white
//! and the terrain's texture coarser), which `pair_1000_blur_ms` times;
//! `epe_mean_unblurred_px` is the plain tracker's error (0.104 px against 0.090 blurred).
//!
//! The peer (scripts/compare_flow_opencv.py `--points`): the same 1000 points, frames read
//! from the PNGs this bench writes, `winSize` 21, `maxLevel` 3, criteria `COUNT|EPS, 30, 0.01`,
//! `cv2.setNumThreads(1)`, `runs` runs: `opencv_ms` (median), `opencv_epe_mean_px`, and
//! `speed_ratio = opencv_ms / pair_1000_ms` (above 1: ours is faster). `common_*` compare
//! both on the points both tracked. Without a Python with cv2 those are null and `peer` says
//! why.

use std::path::{Path, PathBuf};
use std::time::Instant;

use pinpoint_core::vision::lk::{self, LkParams, Track};
use pinpoint_core::vision::{GrayImage, ImageError};
use pinpoint_sim::flow_pair::{FlowPairSpec, flow_pair};
use pinpoint_sim::io::FlowField;
use serde_json::{Value, json};

use crate::bench::median_ms;
use crate::flow_cmd;
use crate::render_flow;

/// Side of the benchmark frames, pixels.
pub const SIDE_PX: usize = 1024;
/// Points tracked: a lattice of this many columns and rows.
const LATTICE: (usize, usize) = (40, 25);

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchFlowError {
    #[error("rendering the pair: {0}")]
    Render(#[from] render_flow::RenderFlowError),
    #[error("the rendered frames: {0}")]
    Image(#[from] ImageError),
    #[error("tracking: {0}")]
    Flow(#[from] lk::FlowError),
    #[error("temporary folder: {0}")]
    Temp(std::io::Error),
    #[error("writing the points: {0}")]
    Points(std::io::Error),
}

/// `cols x rows` points on pixel centres, evenly spread over a `width x height` image, row by
/// row (the centre of each cell of that lattice, rounded).
pub fn lattice_points(width: usize, height: usize, cols: usize, rows: usize) -> Vec<[f32; 2]> {
    let at = |i: usize, n: usize, side: usize| ((i as f64 + 0.5) * side as f64 / n as f64).floor();
    (0..rows)
        .flat_map(|r| {
            (0..cols).map(move |c| [at(c, cols, width) as f32, at(r, rows, height) as f32])
        })
        .collect()
}

fn points_csv(points: &[[f32; 2]]) -> String {
    let mut csv = String::from("x,y\n");
    for [x, y] in points {
        csv.push_str(&format!("{x},{y}\n"));
    }
    csv
}

/// The repository's peer script.
fn opencv_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/compare_flow_opencv.py")
}

/// What the OpenCV peer answered.
struct OpencvRun {
    /// The script's JSON (opencv_ms, opencv_epe_mean_px, ...).
    summary: Value,
    /// Its flow per point, None where it lost the point.
    flows: Vec<Option<[f32; 2]>>,
}

/// Runs the OpenCV peer on the written pair and points.
fn opencv_peer(
    python: Option<&Path>,
    files: &render_flow::PairFiles,
    points: &Path,
    params: &LkParams,
    runs: usize,
) -> Result<OpencvRun, String> {
    let python = crate::fusion_eval::peer_python(python).ok_or(
        "no Python with OpenCV: run scripts/peer-venv.sh, or pass --python or set PINPOINT_PYTHON",
    )?;
    let tracks = points.with_file_name("opencv_tracks.csv");
    let out = std::process::Command::new(&python)
        .arg(opencv_script())
        .arg("--points")
        .arg(points)
        .arg("--pair")
        .args([&files.frame0, &files.frame1, &files.flow])
        .args(["--window", &params.window_px.to_string()])
        .args(["--levels", &params.levels.to_string()])
        .args(["--iterations", &params.max_iterations.to_string()])
        .args(["--runs", &runs.to_string()])
        .arg("--out")
        .arg(&tracks)
        .output()
        .map_err(|e| format!("{}: {e}", python.display()))?;
    if !out.status.success() {
        return Err(format!(
            "{} {}: {} ({})",
            python.display(),
            opencv_script().display(),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let summary: Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("the OpenCV peer's output is not JSON: {e}"))?;
    let text =
        std::fs::read_to_string(&tracks).map_err(|e| format!("{}: {e}", tracks.display()))?;
    let flows = text
        .lines()
        .skip(1)
        .map(|line| {
            let f: Vec<f32> = line
                .split(',')
                .filter_map(|s| s.trim().parse().ok())
                .collect();
            match f.as_slice() {
                [_, _, u, v, s] if *s == 1.0 => Some([*u, *v]),
                _ => None,
            }
        })
        .collect();
    Ok(OpencvRun { summary, flows })
}

/// End-point error of `flow` at point `p` against `truth`, where the truth is known.
fn epe_at(truth: &FlowField, p: [f32; 2], flow: [f32; 2]) -> Option<f64> {
    let (x, y) = (p[0].round(), p[1].round());
    if x < 0.0 || y < 0.0 || x >= truth.width as f32 || y >= truth.height as f32 {
        return None;
    }
    let i = y as usize * truth.width + x as usize;
    if !truth.is_known(i) {
        return None;
    }
    let (gu, gv) = (truth.u.get(i)?, truth.v.get(i)?);
    Some((f64::from(flow[0]) - f64::from(*gu)).hypot(f64::from(flow[1]) - f64::from(*gv)))
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Both trackers on the points both tracked (and whose truth is known).
fn common(truth: &FlowField, ours: &[Track], theirs: &[Option<[f32; 2]>]) -> Value {
    let (mut e_ours, mut e_theirs, mut diff) = (Vec::new(), Vec::new(), Vec::new());
    for (t, cv) in ours.iter().zip(theirs) {
        let (Some(a), Some(b)) = (t.flow_px(), cv) else {
            continue;
        };
        let (Some(ea), Some(eb)) = (epe_at(truth, t.from_px, a), epe_at(truth, t.from_px, *b))
        else {
            continue;
        };
        e_ours.push(ea);
        e_theirs.push(eb);
        diff.push(f64::from(a[0] - b[0]).hypot(f64::from(a[1] - b[1])));
    }
    json!({
        "common_points": e_ours.len(),
        "common_pinpoint_epe_mean_px": mean(&e_ours),
        "common_opencv_epe_mean_px": mean(&e_theirs),
        "pinpoint_minus_opencv_flow_mean_px": mean(&diff),
    })
}

/// Runs the benchmark: `runs` timed repetitions of each figure (the median is reported).
pub fn run(seed: u64, runs: usize, python: Option<&Path>) -> Result<Value, BenchFlowError> {
    let runs = runs.max(1);
    let spec = FlowPairSpec {
        seed,
        width: SIDE_PX,
        height: SIDE_PX,
        ..FlowPairSpec::default()
    };
    let start = Instant::now();
    let pair = flow_pair(&spec).map_err(render_flow::RenderFlowError::from)?;
    let render_ms = start.elapsed().as_secs_f64() * 1e3;
    let dir = tempfile::tempdir().map_err(BenchFlowError::Temp)?;
    let files = render_flow::write_pair(&pair, &spec, dir.path())?;
    let truth = render_flow::flow_field(&pair);

    let a = GrayImage::from_camera("frame0", &pair.frame0)?;
    let b = GrayImage::from_camera("frame1", &pair.frame1)?;
    // The timings (and the speed ratio) are of the plain tracker, OpenCV's algorithm; the
    // error is of the descent camera's setting, the finest level blurred, and of the plain one.
    let plain = LkParams {
        window_px: 21,
        levels: 4,
        max_iterations: 30,
        ..LkParams::default()
    };
    let params = LkParams {
        base_sigma_px: lk::DESCENT_BASE_SIGMA_PX,
        ..plain.clone()
    };
    params.validate()?;
    let points = lattice_points(a.width(), a.height(), LATTICE.0, LATTICE.1);
    let points_path = dir.path().join("points.csv");
    std::fs::write(&points_path, points_csv(&points)).map_err(BenchFlowError::Points)?;

    let pyramid_1mp_ms = median_ms(runs, || {
        std::hint::black_box(lk::pyramid_for(&a, &plain));
    });
    let (pa, pb) = (lk::pyramid_for(&a, &plain), lk::pyramid_for(&b, &plain));
    let plain_tracks = lk::track(&pa, &pb, &points, &plain)?;
    let mut failed = None;
    let track_1000_ms = median_ms(runs, || {
        if let Err(e) = lk::track(&pa, &pb, &points, &plain) {
            failed = Some(e);
        }
    });
    let frame_1000_ms = median_ms(runs, || {
        let next = lk::pyramid_for(&b, &plain);
        if let Err(e) = lk::track(&pa, &next, &points, &plain) {
            failed = Some(e);
        }
    });
    let time_pair = |p: &LkParams, failed: &mut Option<lk::FlowError>| {
        median_ms(runs, || {
            let (prev, next) = (lk::pyramid_for(&a, p), lk::pyramid_for(&b, p));
            if let Err(e) = lk::track(&prev, &next, &points, p) {
                *failed = Some(e);
            }
        })
    };
    let pair_1000_ms = time_pair(&plain, &mut failed);
    let pair_1000_blur_ms = time_pair(&params, &mut failed);
    if let Some(e) = failed {
        return Err(e.into());
    }
    let tracks = lk::track(
        &lk::pyramid_for(&a, &params),
        &lk::pyramid_for(&b, &params),
        &points,
        &params,
    )?;
    let plain_score = flow_cmd::score(&plain_tracks, &truth);
    let tracked = tracks.iter().filter(|t| t.is_tracked()).count();
    let mut lost = std::collections::BTreeMap::new();
    for t in tracks.iter().filter(|t| !t.is_tracked()) {
        *lost.entry(t.status.as_str()).or_insert(0usize) += 1;
    }
    let score = flow_cmd::score(&tracks, &truth);

    let mut out = json!({
        "bench": "flow",
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
        "seed": seed,
        "runs": runs,
        "threads": 1,
        "width": a.width(),
        "height": a.height(),
        "sim_render_ms": render_ms,
        "known_flow_fraction": pair.known_fraction(),
        "window_px": params.window_px,
        "levels": params.levels,
        "max_iterations": params.max_iterations,
        "base_sigma_px": params.base_sigma_px,
        "affine": params.affine,
        "points": points.len(),
        "pyramid_1mp_ms": pyramid_1mp_ms,
        "track_1000_ms": track_1000_ms,
        "frame_1000_ms": frame_1000_ms,
        "pair_1000_ms": pair_1000_ms,
        "pair_1000_blur_ms": pair_1000_blur_ms,
        "epe_mean_unblurred_px": plain_score.epe_mean_px,
        "tracked": tracked,
        "lost": lost,
        "scored_points": score.points,
        "epe_mean_px": score.epe_mean_px,
        "epe_median_px": score.epe_median_px,
        "tracked_fraction": score.tracked_fraction,
        "opencv_ms": null,
        "opencv_epe_mean_px": null,
        "opencv_tracked": null,
        "speed_ratio": null,
        "common_points": null,
        "common_pinpoint_epe_mean_px": null,
        "common_opencv_epe_mean_px": null,
        "pinpoint_minus_opencv_flow_mean_px": null,
    });
    let peer = match opencv_peer(python, &files, &points_path, &params, runs) {
        Ok(OpencvRun {
            summary,
            flows: cv_flows,
        }) => {
            let opencv_ms = summary.get("opencv_ms").and_then(Value::as_f64);
            if let Some(map) = out.as_object_mut() {
                map.insert("opencv_ms".into(), json!(opencv_ms));
                for key in ["opencv_epe_mean_px", "opencv_tracked"] {
                    map.insert(key.into(), summary.get(key).cloned().unwrap_or(Value::Null));
                }
                map.insert(
                    "speed_ratio".into(),
                    json!(opencv_ms.map(|ms| ms / pair_1000_ms)),
                );
                if let Value::Object(c) = common(&truth, &tracks, &cv_flows) {
                    map.extend(c);
                }
            }
            let version = summary
                .get("opencv_version")
                .and_then(Value::as_str)
                .unwrap_or("?");
            json!(format!("OpenCV {version}, calcOpticalFlowPyrLK, 1 thread"))
        }
        Err(reason) => json!(reason),
    };
    if let Some(map) = out.as_object_mut() {
        map.insert("peer".into(), peer);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lattice_has_the_asked_points_inside_the_image() {
        let p = lattice_points(1024, 1024, 40, 25);
        assert_eq!(p.len(), 1000);
        assert!(
            p.iter()
                .all(|[x, y]| (0.0..1024.0).contains(x) && (0.0..1024.0).contains(y))
        );
        assert_eq!(p.first(), Some(&[12.0, 20.0]));
        assert!(p.iter().all(|[x, y]| x.fract() == 0.0 && y.fract() == 0.0));
    }
}
