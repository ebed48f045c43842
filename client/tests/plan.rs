//! `pinpoint plan` end to end: the built binary on the real Aristarchus DEM
//! (../shared/testdata; skipped, saying so, when absent) and on small synthetic GeoTIFFs, and
//! its answers to bad input. An ignored test runs the MCP comparison on the 2048² benchmark
//! DEM (release build and the peer venv needed):
//! `cargo test -p pinpoint-client --release --test plan -- --ignored --nocapture`.

#![allow(clippy::panic, clippy::indexing_slicing)]

use std::path::{Path, PathBuf};
use std::process::Command;

use pinpoint_core::terrain::GridGeometry;

fn pinpoint() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pinpoint"))
}

fn aristarchus() -> Option<PathBuf> {
    let tif = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/testdata/lunar/aristarchus_imp/layers.tif");
    if tif.exists() {
        Some(tif)
    } else {
        eprintln!(
            "SKIPPED: {} is absent (the shared test data is laid beside the clone)",
            tif.display()
        );
        None
    }
}

/// A scratch folder for this test process.
fn scratch(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("pinpoint-plan-test-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    dir
}

/// Runs `pinpoint plan ARGS --json`; returns (exit code, stdout JSON or Null, stderr).
fn plan(args: &[&str]) -> (i32, serde_json::Value, String) {
    let out = pinpoint()
        .arg("plan")
        .args(args)
        .arg("--json")
        .output()
        .unwrap_or_else(|e| panic!("cannot run pinpoint: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{stderr}");
    let json = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (out.status.code().unwrap_or(-1), json, stderr)
}

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number {key} in {v}"))
}

#[test]
fn plans_a_300_m_egress_on_the_aristarchus_dem() {
    let Some(tif) = aristarchus() else {
        return;
    };
    let tif = tif.display().to_string();
    let (code, v, stderr) = plan(&[
        "--dem",
        &tif,
        "--band",
        "0",
        "--from",
        "118,128",
        "--distance-m",
        "300",
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(v["rover"]["length_m"], 1.5);
    assert_eq!(v["rover"]["max_pitch_deg"], 20.0);
    assert_eq!(
        (v["from"]["row"].as_u64(), v["from"]["col"].as_u64()),
        (Some(118), Some(128))
    );
    assert_eq!(num(&v, "distance_m"), 300.0);
    assert_eq!(v["feasible"], true, "{v}");
    assert!(v["reason"].is_null());
    assert!(
        num(&v, "length_m") >= 300.0 && num(&v, "length_m") < 330.0,
        "{v}"
    );
    assert!(num(&v, "end_distance_m") >= 300.0);
    assert!(v["expanded_states"].as_u64().is_some_and(|n| n > 0));
    assert!(num(&v, "ms") >= 0.0);
    let waypoints = v["waypoints"].as_array().cloned().unwrap_or_default();
    assert!(waypoints.len() >= 2, "{v}");
    let point = |w: &serde_json::Value| {
        (
            w[0].as_f64().unwrap_or(f64::NAN),
            w[1].as_f64().unwrap_or(f64::NAN),
        )
    };
    let (x0, y0) = point(&waypoints[0]);
    assert_eq!((x0, y0), (num(&v["from"], "x_m"), num(&v["from"], "y_m")));
    let (x1, y1) = point(&waypoints[waypoints.len() - 1]);
    assert!((x1 - x0).hypot(y1 - y0) >= 300.0 - 1e-6);
    // The grid is the GeoTIFF's (4.76 m cells): the start's centre.
    let raster = pinpoint_sim::io::read_geotiff(Path::new(&tif)).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((x0, y0), raster.geometry.cell_centre(118, 128));

    // Toward an objective to the west: the path ends within ±30° of its bearing.
    let (code, v, stderr) = plan(&[
        "--dem",
        &tif,
        "--from",
        "118,128",
        "--distance-m",
        "300",
        "--toward",
        &format!("{},{}", x0 - 1000.0, y0),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let waypoints = v["waypoints"].as_array().cloned().unwrap_or_default();
    let (x1, y1) = waypoints.last().map(point).unwrap_or((f64::NAN, f64::NAN));
    let bearing = (y1 - y0).atan2(x1 - x0).to_degrees();
    assert!(bearing.abs() >= 150.0, "{bearing} degrees: {v}");
    assert!((x1 - x0).hypot(y1 - y0) >= 300.0 - 1e-6);

    // A rover that cannot climb the plateau's slopes is refused with the reason.
    let dir = scratch("aristarchus");
    let rover = dir.join("timid.toml");
    std::fs::write(&rover, "max_pitch_deg = 2.0\nmax_roll_deg = 2.0\n")
        .unwrap_or_else(|e| panic!("{e}"));
    let rover = rover.display().to_string();
    let (code, v, stderr) = plan(&[
        "--dem",
        &tif,
        "--from",
        "118,128",
        "--distance-m",
        "300",
        "--rover",
        &rover,
    ]);
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(v["feasible"], false, "{v}");
    assert_eq!(v["rover"]["max_pitch_deg"], 2.0);
    assert!(
        v["reason"]
            .as_str()
            .is_some_and(|r| r.contains("max_pitch_deg")),
        "{v}"
    );
}

/// A 60 x 60 DEM at 0.5 m: a bowl around (30, 30) whose walls are too steep, with a nodata
/// cell at (5, 5).
fn write_bowl(dir: &Path) -> PathBuf {
    let g = GridGeometry::centred(100.0, 200.0, 0.5, 60, 60).unwrap_or_else(|e| panic!("{e}"));
    let mut z = Vec::with_capacity(g.len());
    for r in 0..60 {
        for c in 0..60 {
            let d = ((r as f64 - 30.0).hypot(c as f64 - 30.0) * 0.5).clamp(3.0, 8.0);
            z.push(if (r, c) == (5, 5) {
                f32::NAN
            } else {
                ((d - 3.0) * 0.9) as f32
            });
        }
    }
    let path = dir.join("bowl.tif");
    pinpoint_sim::io::write_geotiff(&path, &g, &[&z]).unwrap_or_else(|e| panic!("{e}"));
    path
}

#[test]
fn a_steep_bowl_is_refused_and_bad_input_gets_a_clear_error() {
    let dir = scratch("bowl");
    let tif = write_bowl(&dir).display().to_string();
    let (code, v, stderr) = plan(&["--dem", &tif, "--from", "30,30", "--distance-m", "12"]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(v["feasible"], false, "{v}");
    assert!(
        v["reason"].as_str().is_some_and(|r| r.contains("pitch")),
        "{v}"
    );
    assert_eq!(v["waypoints"].as_array().map(Vec::len), Some(0));
    // Outside the bowl the rover leaves easily.
    let (code, v, _) = plan(&["--dem", &tif, "--from", "2,30", "--distance-m", "5"]);
    assert_eq!(
        (code, &v["feasible"]),
        (0, &serde_json::Value::Bool(true)),
        "{v}"
    );

    let unknown = dir.join("unknown.toml");
    std::fs::write(&unknown, "length_m = 1.2\nwheel_count = 6\n").unwrap_or_else(|e| panic!("{e}"));
    let unknown = unknown.display().to_string();
    let bad_value = dir.join("bad.toml");
    std::fs::write(&bad_value, "max_roll_deg = 120\n").unwrap_or_else(|e| panic!("{e}"));
    let bad_value = bad_value.display().to_string();
    let missing = dir.join("missing.tif").display().to_string();
    let cases: Vec<(Vec<&str>, &[&str])> = vec![
        (vec!["--from", "30"], &["--from", "ROW,COL"]),
        (vec!["--from", "a,b"], &["--from", "ROW,COL"]),
        (vec!["--from", "60,3"], &["--from", "off the 60 x 60 grid"]),
        (vec!["--from", "5,5"], &["--from", "nodata"]),
        (vec!["--from", "2,30", "--band", "1"], &["--band", "1 band"]),
        (
            vec!["--from", "2,30", "--distance-m", "-5"],
            &["--distance-m"],
        ),
        (
            vec!["--from", "2,30", "--rover", &unknown],
            &["--rover", "wheel_count", "line 2"],
        ),
        (
            vec!["--from", "2,30", "--rover", &bad_value],
            &["--rover", "max_roll_deg"],
        ),
        (vec!["--from", "2,30", "--toward", "1"], &["--toward"]),
        (vec!["--from", "-1,30"], &["--from", "ROW,COL"]),
        (
            vec!["--from", "2,30", "--heuristic-weight", "0.5"],
            &["--heuristic-weight"],
        ),
    ];
    for (args, expected) in cases {
        let mut all = vec!["--dem", tif.as_str()];
        all.extend(&args);
        let (code, _, stderr) = plan(&all);
        assert_eq!(code, 2, "{args:?}: {stderr}");
        for e in expected {
            assert!(stderr.contains(e), "{args:?}: {stderr:?} lacks {e:?}");
        }
    }
    let (code, _, stderr) = plan(&["--dem", &missing, "--from", "1,1"]);
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("--dem") && stderr.contains("missing.tif"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The generator of service/core/benches/egress.rs (`rolling_dem`), which a test cannot
/// import: keep the two in step.
mod bench_dem {
    use pinpoint_core::terrain::GridGeometry;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    pub const SIDE: usize = 2048;
    pub const CELL_M: f64 = 0.5;

    pub fn rolling_dem(seed: u64, relief: f64) -> (Vec<f32>, GridGeometry) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let geometry =
            GridGeometry::centred(0.0, 0.0, CELL_M, SIDE, SIDE).unwrap_or_else(|e| panic!("{e}"));
        let half = SIDE as f64 * CELL_M / 2.0;
        let waves: Vec<(f64, f64, (f64, f64), f64)> = [
            (3.0, 300.0),
            (0.8, 100.0),
            (0.25, 50.0),
            (0.1, 30.0),
            (0.025, 15.0),
        ]
        .iter()
        .flat_map(|&(a, wavelength)| {
            let k = std::f64::consts::TAU / wavelength;
            (0..2)
                .map(|_| {
                    let dir = rng.random_range(0.0..std::f64::consts::TAU);
                    let phase = rng.random_range(0.0..std::f64::consts::TAU);
                    (relief * a / 2.0, k, dir.sin_cos(), phase)
                })
                .collect::<Vec<_>>()
        })
        .collect();
        let clear_of_start = |rng: &mut ChaCha8Rng, keep_m: f64| loop {
            let (x, y) = (rng.random_range(-half..half), rng.random_range(-half..half));
            if x.hypot(y) > keep_m {
                return (x, y);
            }
        };
        let craters: Vec<(f64, f64, f64)> = (0..60)
            .map(|_| {
                let r = rng.random_range(5.0..40.0);
                let (x, y) = clear_of_start(&mut rng, r * 1.5 + 20.0);
                (x, y, r)
            })
            .collect();
        let rocks: Vec<(f64, f64, f64, f64)> = (0..4000)
            .map(|_| {
                let (x, y) = clear_of_start(&mut rng, 5.0);
                (
                    x,
                    y,
                    rng.random_range(0.15..0.6),
                    rng.random_range(0.3..1.0),
                )
            })
            .collect();
        let holes: Vec<(f64, f64, f64)> = (0..8)
            .map(|_| {
                let (x, y) = clear_of_start(&mut rng, 60.0);
                (x, y, rng.random_range(5.0..20.0))
            })
            .collect();
        let mut z = vec![0.0f32; SIDE * SIDE];
        for (row, line) in z.chunks_mut(SIDE).enumerate() {
            for (col, v) in line.iter_mut().enumerate() {
                let (x, y) = geometry.cell_centre(row, col);
                let mut h = 0.0;
                for &(a, k, (s, c), phase) in &waves {
                    h += a * (k * (x * c + y * s) + phase).sin();
                }
                *v = h as f32;
            }
        }
        let cell_range = |centre: f64, reach: f64, origin: f64, sign: f64| {
            let a = ((sign * (centre - origin) - reach) / CELL_M)
                .floor()
                .max(0.0) as usize;
            let b = ((sign * (centre - origin) + reach) / CELL_M)
                .ceil()
                .max(0.0) as usize;
            a.min(SIDE)..b.min(SIDE)
        };
        let mut stamp = |x: f64, y: f64, reach: f64, f: &dyn Fn(f64) -> Option<f64>| {
            for row in cell_range(y, reach, geometry.origin_north_m, -1.0) {
                for col in cell_range(x, reach, geometry.origin_east_m, 1.0) {
                    let (e, n) = geometry.cell_centre(row, col);
                    if let Some(v) = z.get_mut(row * SIDE + col) {
                        *v = match f((e - x).hypot(n - y)) {
                            Some(dz) => *v + dz as f32,
                            None => f32::NAN,
                        };
                    }
                }
            }
        };
        for &(x, y, r) in &craters {
            let depth = 0.4 * r;
            stamp(x, y, 2.0 * r, &|d| {
                Some(if d < r {
                    depth * ((d / r).powi(2) - 1.0) + 0.1 * r
                } else {
                    0.1 * r * (-(d - r) / (0.3 * r)).exp()
                })
            });
        }
        for &(x, y, h, radius) in &rocks {
            stamp(x, y, 3.0 * radius, &|d| {
                Some(h * (-(d / radius).powi(2)).exp())
            });
        }
        for &(x, y, r) in &holes {
            stamp(x, y, r, &|d| if d < r { None } else { Some(0.0) });
        }
        (z, geometry)
    }
}

#[test]
#[ignore = "a figure, not a check: the MCP comparison on the 2048² benchmark DEM (release, venv)"]
fn mcp_comparison_on_the_benchmark_dem() {
    for relief in [1.0, 2.0, 3.0] {
        let (z, g) = bench_dem::rolling_dem(1, relief);
        let dir = scratch(&format!("bench-{relief}"));
        let tif = dir.join("bench.tif");
        pinpoint_sim::io::write_geotiff(&tif, &g, &[&z]).unwrap_or_else(|e| panic!("{e}"));
        let tif = tif.display().to_string();
        let from = format!("{},{}", bench_dem::SIDE / 2, bench_dem::SIDE / 2);
        let (code, v, stderr) = plan(&[
            "--dem",
            &tif,
            "--from",
            &from,
            "--distance-m",
            "500",
            "--mcp",
        ]);
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(code, 0, "{stderr}");
        let mut v = v;
        if let Some(m) = v.as_object_mut() {
            m.remove("waypoints");
        }
        println!("relief {relief}: {v}");
    }
}
