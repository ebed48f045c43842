//! `pinpoint flow`, `pinpoint eval flow` and `pinpoint render-flow` end to end: the built
//! binary on the Middlebury pairs (../shared/testdata/flow/middlebury; skipped, saying so, when
//! absent), on a small simulated descent pair that `render-flow` writes, and on bad input.

#![allow(
    clippy::panic,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use pinpoint_core::frame::Pixels;
use pinpoint_sim::io::{GrayImage, read_png, write_png};

/// Size of the simulated pair.
const SIM_W: usize = 320;
const SIM_H: usize = 240;

fn pinpoint(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_pinpoint"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("running pinpoint: {e}"));
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs pinpoint, expecting success, and returns its standard output.
fn ok(args: &[&str]) -> String {
    let (code, stdout, stderr) = pinpoint(args);
    assert_eq!(code, 0, "pinpoint {args:?} failed: {stderr}");
    stdout
}

fn json(stdout: &str) -> serde_json::Value {
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("not JSON ({e}): {stdout}"))
}

fn f64_of(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The simulated 320 x 240 pair, written once per test process by `pinpoint render-flow`.
fn sim_pair() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir =
            Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("flow-sim-{}", std::process::id()));
        let stdout = ok(&[
            "render-flow",
            "--out",
            s(&dir),
            "--width",
            &SIM_W.to_string(),
            "--height",
            &SIM_H.to_string(),
        ]);
        for name in ["frame0.png", "frame1.png", "flow.flo", "truth.json"] {
            assert!(
                dir.join(name).exists(),
                "render-flow wrote no {name}: {stdout}"
            );
        }
        dir
    })
}

fn sim(name: &str) -> String {
    sim_pair().join(name).to_str().unwrap().to_string()
}

fn middlebury(name: &str) -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/testdata/flow/middlebury")
        .join(name);
    if dir.join("flow10.flo").exists() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED: {} is absent (the shared test data is laid beside the clone)",
            dir.display()
        );
        None
    }
}

/// A tracks CSV: its rows `(x, y, u, v, status)`, checking the header, that every value is a
/// finite number and every status 0 or 1 (and a lost track's flow 0).
fn read_tracks(path: &Path) -> Vec<[f64; 5]> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("x,y,u,v,status"), "{}", path.display());
    lines
        .map(|line| {
            let values: Vec<f64> = line
                .split(',')
                .map(|v| v.parse().unwrap_or_else(|e| panic!("{line:?}: {e}")))
                .collect();
            let row: [f64; 5] = values.try_into().unwrap_or_else(|_| panic!("{line:?}"));
            assert!(row.iter().all(|v| v.is_finite()), "{line:?}");
            assert!(row[4] == 0.0 || row[4] == 1.0, "status of {line:?}");
            if row[4] == 0.0 {
                assert_eq!(
                    (row[2], row[3]),
                    (0.0, 0.0),
                    "lost track with flow: {line:?}"
                );
            }
            row
        })
        .collect()
}

fn gray8(width: usize, height: usize, pixels: Vec<u8>) -> GrayImage {
    GrayImage {
        width,
        height,
        pixels: Pixels::Gray8(pixels),
    }
}

fn eval_middlebury(name: &str, max_epe_px: f64) {
    let Some(dir) = middlebury(name) else {
        return;
    };
    let (f0, f1, gt) = (
        dir.join("frame10.png"),
        dir.join("frame11.png"),
        dir.join("flow10.flo"),
    );
    let v = json(&ok(&[
        "eval",
        "flow",
        s(&f0),
        s(&f1),
        s(&gt),
        "--grid",
        "16",
        "--window",
        "21",
        "--levels",
        "4",
        "--json",
    ]));
    println!("{name}: {v}");
    let epe = f64_of(&v, "epe_mean_px");
    assert!(
        epe < max_epe_px,
        "{name}: epe_mean_px {epe} >= {max_epe_px}"
    );
    let fraction = f64_of(&v, "tracked_fraction");
    assert!(fraction > 0.95, "{name}: tracked_fraction {fraction}");
}

// OpenCV's calcOpticalFlowPyrLK on the same points (21 x 21, 4 levels): Dimetrodon 0.190 px,
// RubberWhale 0.297 px, Urban2 1.709 px (scripts/compare_flow_opencv.py, BENCHMARKS.md). Ours
// with equal window weights, the same algorithm, gives 0.190, 0.297 and 1.719; the default
// centre-weighted window 0.185, 0.291 and 1.43, so these bounds fail without it.

#[test]
fn middlebury_dimetrodon_is_more_accurate_than_opencv() {
    eval_middlebury("Dimetrodon", 0.188);
}

#[test]
fn middlebury_rubberwhale_is_more_accurate_than_opencv() {
    eval_middlebury("RubberWhale", 0.295);
}

#[test]
fn middlebury_urban2_is_more_accurate_than_opencv() {
    eval_middlebury("Urban2", 1.6);
}

#[test]
fn render_flow_writes_the_truth_of_the_pair() {
    let truth = json(&std::fs::read_to_string(sim_pair().join("truth.json")).unwrap());
    assert_eq!(truth["width"], SIM_W);
    assert_eq!(truth["height"], SIM_H);
    assert_eq!(truth["spec"]["seed"], 1);
    assert!(f64_of(&truth, "dt_s") > 0.0);
    assert!(f64_of(&truth, "ttc_s") > 0.0);
    assert!(f64_of(&truth, "height_above_ground1_m") > 0.0);
    assert_eq!(
        truth["camera_velocity_map_m_s"].as_array().unwrap().len(),
        3
    );
    for pose in ["camera_to_map0", "camera_to_map1"] {
        let q: Vec<f64> = truth[pose]["quaternion_wxyz"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-9, "{pose}: |q| = {norm}");
        assert_eq!(
            truth[pose]["translation_map_m"].as_array().unwrap().len(),
            3
        );
    }
    for k in ["fx", "fy", "cx", "cy"] {
        assert!(f64_of(&truth["intrinsics"], k) > 0.0);
    }
    let flow = pinpoint_sim::io::read_flo(&sim_pair().join("flow.flo")).unwrap();
    assert_eq!((flow.width, flow.height), (SIM_W, SIM_H));
    assert!(flow.known_count() * 10 > SIM_W * SIM_H * 9);
}

#[test]
fn sim_pair_end_point_error_is_below_a_tenth_of_a_pixel() {
    let v = json(&ok(&[
        "eval",
        "flow",
        &sim("frame0.png"),
        &sim("frame1.png"),
        &sim("flow.flo"),
        "--grid",
        "16",
        "--json",
    ]));
    println!("sim pair: {v}");
    let epe = f64_of(&v, "epe_mean_px");
    assert!(epe < 0.1, "epe_mean_px {epe}");
}

#[test]
fn flow_writes_a_clean_tracks_csv_on_the_sim_pair() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tracks.csv");
    let v = json(&ok(&[
        "flow",
        &sim("frame0.png"),
        &sim("frame1.png"),
        "--out",
        s(&out),
        "--json",
    ]));
    let rows = read_tracks(&out);
    assert_eq!(rows.len() as u64, v["points"].as_u64().unwrap());
    let tracked = rows.iter().filter(|r| r[4] == 1.0).count();
    assert_eq!(tracked as u64, v["tracked"].as_u64().unwrap());
    assert!(tracked * 10 >= rows.len() * 9, "{v}");
    // The default grid is 16 px.
    assert_eq!(rows.len(), (SIM_W / 16) * (SIM_H / 16));
    // The default motion moves the image right and down by 1 to 3 px.
    let mean_u = rows
        .iter()
        .filter(|r| r[4] == 1.0)
        .map(|r| r[2])
        .sum::<f64>()
        / tracked as f64;
    assert!((0.5..4.0).contains(&mean_u), "mean u {mean_u}");
    // The frame motion: a homography through nearly every track, a fraction of a pixel off,
    // whose translation at the centre is the mean flow's.
    let m = &v["motion"];
    assert_eq!(m["model"], "homography", "{m}");
    assert!(
        m["inliers"].as_u64().unwrap() * 10 >= tracked as u64 * 9,
        "{m}"
    );
    assert!(f64_of(m, "rms_error_px") < 0.2, "{m}");
    let tu = m["at_centre"]["translation_px"][0].as_f64().unwrap();
    assert!(
        (tu - mean_u).abs() < 0.5,
        "centre translation {tu} against mean u {mean_u}"
    );
}

#[test]
fn features_give_at_most_the_asked_number_of_tracks() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tracks.csv");
    let v = json(&ok(&[
        "flow",
        &sim("frame0.png"),
        &sim("frame1.png"),
        "--features",
        "200",
        "--out",
        s(&out),
        "--json",
    ]));
    let rows = read_tracks(&out);
    assert!(
        !rows.is_empty() && rows.len() <= 200,
        "{} tracks",
        rows.len()
    );
    assert_eq!(rows.len() as u64, v["points"].as_u64().unwrap());
    assert!(f64_of(&v, "tracked_fraction") > 0.9, "{v}");
}

#[test]
fn a_4x4_window_tracks_most_points_of_the_sim_pair() {
    let v = json(&ok(&[
        "eval",
        "flow",
        &sim("frame0.png"),
        &sim("frame1.png"),
        &sim("flow.flo"),
        "--window",
        "4",
        "--json",
    ]));
    println!("4x4: {v}");
    assert_eq!(v["window_px"], 4);
    assert!(f64_of(&v, "tracked_fraction") > 0.8, "{v}");
    assert!(f64_of(&v, "epe_median_px") < 1.0, "{v}");
}

#[test]
fn frames_of_different_sizes_are_refused_naming_both_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let small = dir.path().join("small.png");
    write_png(&small, &gray8(160, 120, vec![100; 160 * 120])).unwrap();
    let out = dir.path().join("tracks.csv");
    let (code, _, stderr) = pinpoint(&["flow", &sim("frame0.png"), s(&small), "--out", s(&out)]);
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("320 x 240") && stderr.contains("160 x 120"),
        "{stderr}"
    );
    assert!(
        stderr.contains("frame0") && stderr.contains("frame1"),
        "{stderr}"
    );
}

#[test]
fn missing_and_empty_frames_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tracks.csv");
    let missing = dir.path().join("missing.png");
    let (code, _, stderr) = pinpoint(&["flow", &sim("frame0.png"), s(&missing), "--out", s(&out)]);
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("frame1") && stderr.contains("missing.png"),
        "{stderr}"
    );

    let empty = dir.path().join("empty.png");
    std::fs::write(&empty, b"").unwrap();
    let (code, _, stderr) = pinpoint(&["flow", s(&empty), &sim("frame1.png"), "--out", s(&out)]);
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("frame0") && stderr.contains("empty.png"),
        "{stderr}"
    );
    assert!(!out.exists(), "no tracks are written on bad input");
}

#[test]
fn a_flat_pair_loses_every_track_for_low_texture() {
    let dir = tempfile::tempdir().unwrap();
    let flat = dir.path().join("flat.png");
    write_png(&flat, &gray8(128, 96, vec![120; 128 * 96])).unwrap();
    let out = dir.path().join("tracks.csv");
    let v = json(&ok(&[
        "flow",
        s(&flat),
        s(&flat),
        "--out",
        s(&out),
        "--json",
    ]));
    let rows = read_tracks(&out);
    assert!(!rows.is_empty());
    assert!(
        rows.iter().all(|r| r[4] == 0.0),
        "a flat image has no trackable point"
    );
    assert_eq!(v["tracked"], 0);
    assert_eq!(
        v["lost"]["low_texture"].as_u64(),
        Some(rows.len() as u64),
        "{v}"
    );
}

#[test]
fn tracks_leaving_the_image_are_lost() {
    const SHIFT: usize = 30;
    let frame0 = read_png(Path::new(&sim("frame0.png"))).unwrap();
    let Pixels::Gray8(p0) = &frame0.pixels else {
        panic!("8-bit frames expected");
    };
    let (w, h) = (frame0.width, frame0.height);
    // frame1(x, y) = frame0(x - 30, y): everything moves 30 px to the right; the strip on the
    // left that nothing moves into keeps frame0's own pixels.
    let p1: Vec<u8> = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if x >= SHIFT {
                p0[y * w + x - SHIFT]
            } else {
                p0[i]
            }
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let shifted = dir.path().join("shifted.png");
    write_png(&shifted, &gray8(w, h, p1)).unwrap();
    let track = |extra: &[&str]| {
        let (f0, out) = (sim("frame0.png"), dir.path().join("tracks.csv"));
        let mut args = vec![
            "flow",
            &f0,
            s(&shifted),
            "--grid",
            "8",
            "--out",
            s(&out),
            "--json",
        ];
        args.extend_from_slice(extra);
        let v = json(&ok(&args));
        println!("shifted by {SHIFT} px {extra:?}: {v}");
        (v, read_tracks(&out))
    };
    let right_edge = (w - 1) as f64;
    let leaves = |x: f64| x + SHIFT as f64 > right_edge;
    // Inside with its whole 21 x 21 window, before and after the shift.
    let inner = |x: f64, y: f64| {
        x >= 12.0 && x + SHIFT as f64 <= right_edge - 12.0 && y >= 12.0 && y <= (h - 13) as f64
    };

    // Plain: the points that leave the image are lost as left_image, but for the odd one
    // whose true position is just past the edge and which is pulled back onto it (OpenCV
    // keeps about ten times as many); none farther out than half a window is kept.
    let (v, rows) = track(&[]);
    let gone: Vec<_> = rows.iter().filter(|r| leaves(r[0])).collect();
    let kept: Vec<_> = gone.iter().filter(|r| r[4] == 1.0).collect();
    assert!(!gone.is_empty());
    assert!(
        kept.len() * 20 <= gone.len(),
        "{} of {} kept: {kept:?}",
        kept.len(),
        gone.len()
    );
    assert!(
        kept.iter()
            .all(|r| r[0] + SHIFT as f64 <= right_edge + 10.0),
        "{kept:?}"
    );
    let left_image = v["lost"]["left_image"].as_u64().unwrap() as usize;
    assert!(left_image >= gone.len() - kept.len(), "{v}");
    let inside: Vec<_> = rows.iter().filter(|r| inner(r[0], r[1])).collect();
    let good = inside
        .iter()
        .filter(|r| r[4] == 1.0 && (r[2] - SHIFT as f64).abs() < 0.5 && r[3].abs() < 0.5)
        .count();
    // About 12 % of these are lost too, near the top edge (OpenCV loses the same points: a
    // 30 px shift is at the limit of 4 levels on a 320 x 240 image).
    assert!(
        good * 10 >= inside.len() * 8,
        "{good} of {} inner points",
        inside.len()
    );

    // With the forward-backward check every kept track is right: 30 px; in the strip on the
    // left that did not move, whose content frame1 shows twice (in place and 30 px on), 0 or
    // 30 px; windows across the strip's edge see both motions and are not judged.
    let (v, rows) = track(&["--fb-px", "0.5"]);
    for r in &rows {
        if r[4] == 1.0 {
            assert!(!leaves(r[0]), "kept a point that left the image: {r:?}");
            let shifted = (r[2] - SHIFT as f64).abs() < 0.5 && r[3].abs() < 0.5;
            if r[0] + 10.0 < SHIFT as f64 {
                assert!(shifted || (r[2].abs() < 0.5 && r[3].abs() < 0.5), "{r:?}");
            } else if r[0] - 10.0 > SHIFT as f64 {
                assert!(shifted, "{r:?}");
            }
        }
    }
    assert!(f64_of(&v, "tracked_fraction") > 0.7, "{v}");
}

#[test]
fn a_zero_grid_step_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tracks.csv");
    let (code, _, stderr) = pinpoint(&[
        "flow",
        &sim("frame0.png"),
        &sim("frame1.png"),
        "--grid",
        "0",
        "--out",
        s(&out),
    ]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("--grid 0"), "{stderr}");
}

#[test]
fn a_one_pixel_window_is_refused_naming_window_px() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tracks.csv");
    let (code, _, stderr) = pinpoint(&[
        "flow",
        &sim("frame0.png"),
        &sim("frame1.png"),
        "--window",
        "1",
        "--out",
        s(&out),
    ]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("window_px"), "{stderr}");
}

#[test]
fn render_flow_refuses_a_bad_size() {
    let dir = tempfile::tempdir().unwrap();
    let (code, _, stderr) = pinpoint(&["render-flow", "--out", s(dir.path()), "--width", "1"]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("width"), "{stderr}");
}
