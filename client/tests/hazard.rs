//! `pinpoint hazard` and `pinpoint site` end to end: the built binary on synthetic GeoTIFFs
//! (always) and on the real Aristarchus DEM (skipped, saying so, when the shared test data is
//! absent); and their answers to bad input.

#![allow(clippy::panic, clippy::indexing_slicing)]

use std::path::{Path, PathBuf};
use std::process::Command;

use pinpoint_core::terrain::GridGeometry;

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

fn json(stdout: &str) -> serde_json::Value {
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("not JSON ({e}): {stdout}"))
}

/// A GeoTIFF DEM of `rows x cols` cells from `f(east, north)`.
fn write_dem(path: &Path, cell: f64, rows: usize, cols: usize, f: impl Fn(f64, f64) -> f64) {
    let g = GridGeometry::new(1000.0, 2000.0, cell, rows, cols).unwrap_or_else(|e| panic!("{e}"));
    let z: Vec<f32> = (0..g.len())
        .map(|i| {
            let (e, n) = g.cell_centre(i / cols, i % cols);
            f(e, n) as f32
        })
        .collect();
    pinpoint_sim::io::write_geotiff(path, &g, &[&z]).unwrap_or_else(|e| panic!("{e}"));
}

fn path(dir: &tempfile::TempDir, name: &str) -> String {
    dir.path().join(name).display().to_string()
}

#[test]
fn hazard_writes_named_layers_on_the_dem_grid() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let (dem, out) = (path(&dir, "dem.tif"), path(&dir, "hazard.tif"));
    // A 5 degree plane with a 0.4 m block in it, at 0.1 m cells.
    write_dem(Path::new(&dem), 0.1, 120, 160, |e, n| {
        let block = if (e - 1008.0).abs() < 0.25 && (n - 1994.0).abs() < 0.25 {
            0.4
        } else {
            0.0
        };
        0.0875 * e + block
    });
    let (code, stdout, stderr) =
        pinpoint(&["hazard", "--dem", &dem, "--out", &out, "--sun", "90,30"]);
    assert_eq!(code, 0, "{stderr}");
    let summary = json(&stdout);
    let raster = pinpoint_sim::io::read_geotiff(Path::new(&out)).unwrap_or_else(|e| panic!("{e}"));
    let names: Vec<&str> = summary["bands"]
        .as_array()
        .unwrap_or_else(|| panic!("no bands"))
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    assert_eq!(raster.bands.len(), names.len());
    assert!(names.contains(&"slope") && names.contains(&"safe") && names.contains(&"illumination"));
    assert_eq!((raster.geometry.rows, raster.geometry.cols), (120, 160));
    let band = |name: &str| &raster.bands[names.iter().position(|n| *n == name).unwrap_or(0)];
    // The plane's slope, and the block is a hazard with no safe cell near it.
    let slope = band("slope");
    let centre = 60 * 160 + 40;
    assert!((slope[centre] - 5.0).abs() < 0.01, "{}", slope[centre]);
    let (block_row, block_col) = (60usize, 80usize);
    assert_eq!(band("hazard")[block_row * 160 + block_col], 1.0);
    let safe = band("safe");
    for r in 0..120usize {
        for c in 0..160usize {
            let d = ((r as f64 - block_row as f64).hypot(c as f64 - block_col as f64)) * 0.1;
            if d < 2.0 {
                assert_eq!(
                    safe[r * 160 + c],
                    0.0,
                    "safe next to the block at ({r}, {c})"
                );
            }
        }
    }
    assert!(summary["cells"]["safe"].as_u64().unwrap_or(0) > 0);
}

#[test]
fn site_answers_with_sites_or_reasons_and_refuses_bad_input() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let dem = path(&dir, "flat.tif");
    write_dem(Path::new(&dem), 0.5, 200, 200, |e, _| 0.02 * e);
    let (code, stdout, stderr) = pinpoint(&[
        "site",
        "--dem",
        &dem,
        "--top-k",
        "3",
        "--egress-m",
        "30",
        "--json",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let v = json(&stdout);
    let sites = v["sites"]
        .as_array()
        .unwrap_or_else(|| panic!("no sites: {v}"));
    assert_eq!(sites.len(), 3, "{v}");
    for s in sites {
        assert!(s["egress"]["feasible"].as_bool() == Some(true), "{s}");
        assert!(s["egress"]["length_m"].as_f64().unwrap_or(0.0) >= 30.0);
        let x = s["x_m"].as_f64().unwrap_or(f64::NAN);
        assert!(
            (1000.0..1100.0).contains(&x),
            "x_m in the grid's coordinates: {x}"
        );
        assert!(s["tilt_deg"].as_f64().unwrap_or(f64::NAN) < 1.5);
    }
    for key in [
        "footprint_radius_m",
        "max_tilt_deg",
        "max_step_m",
        "clearance_m",
    ] {
        assert!(v["lander"][key].is_number(), "lander.{key}");
    }
    assert_eq!(v["egress_m"].as_f64(), Some(30.0));

    // Too steep everywhere: no site, and the reasons say why.
    let steep = path(&dir, "steep.tif");
    write_dem(Path::new(&steep), 0.5, 60, 60, |e, _| 0.3 * e);
    let (code, stdout, _) = pinpoint(&["site", "--dem", &steep, "--egress-m", "0"]);
    assert_eq!(code, 0);
    let v = json(&stdout);
    assert_eq!(v["sites"].as_array().map(Vec::len), Some(0));
    assert!(v["reasons"].to_string().contains("tilt"), "{v}");

    // A rover that cannot climb anything: no feasible site, with the egress reason.
    let rover = path(&dir, "rover.toml");
    std::fs::write(&rover, "max_pitch_deg = 0.5\nmax_roll_deg = 0.5\n")
        .unwrap_or_else(|e| panic!("{e}"));
    let (code, stdout, stderr) =
        pinpoint(&["site", "--dem", &dem, "--egress-m", "30", "--rover", &rover]);
    assert_eq!(code, 0, "{stderr}");
    let v = json(&stdout);
    assert_eq!(v["sites"].as_array().map(Vec::len), Some(0), "{v}");
    assert!(v["reasons"].to_string().contains("egress"), "{v}");

    // Bad input: exit 2 and a message naming what was wrong.
    let small = path(&dir, "small.tif");
    write_dem(Path::new(&small), 0.5, 6, 6, |_, _| 0.0);
    for (args, needle) in [
        (vec!["site", "--dem", small.as_str()], "footprint"),
        (vec!["site", "--dem", dem.as_str(), "--band", "4"], "--band"),
        (
            vec!["site", "--dem", dem.as_str(), "--target", "1"],
            "--target",
        ),
        (
            vec!["site", "--dem", dem.as_str(), "--egress-m=-5"],
            "--egress-m",
        ),
        (
            vec!["site", "--dem", dem.as_str(), "--lander", rover.as_str()],
            "max_pitch_deg",
        ),
        (
            vec!["site", "--dem", dem.as_str(), "--sun=10,-5"],
            "elevation",
        ),
        (
            vec!["hazard", "--dem", "/nonexistent.tif", "--out", "/tmp/x.tif"],
            "--dem",
        ),
    ] {
        let (code, _, stderr) = pinpoint(&args);
        assert_eq!(code, 2, "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
}

#[test]
fn site_on_aristarchus_finds_safe_sites_with_a_300_m_egress() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/testdata/lunar/aristarchus_imp");
    let tif = dir.join("layers.tif");
    if !tif.exists() {
        eprintln!("SKIPPED: {} is absent", tif.display());
        return;
    }
    let tif = tif.display().to_string();
    let (code, stdout, stderr) = pinpoint(&[
        "site",
        "--dem",
        &tif,
        "--egress-m",
        "300",
        "--sun",
        "135,20",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let v = json(&stdout);
    let sites = v["sites"].as_array().unwrap_or_else(|| panic!("{v}"));
    assert!(!sites.is_empty(), "{v}");
    let slope = pinpoint_sim::io::read_geotiff(Path::new(&tif)).unwrap_or_else(|e| panic!("{e}"));
    for s in sites {
        let (r, c) = (
            s["row"].as_u64().unwrap_or(0) as usize,
            s["col"].as_u64().unwrap_or(0) as usize,
        );
        // The file's independent slope band agrees that the site is gentle.
        let independent = slope.bands[1][r * slope.geometry.cols + c];
        assert!(
            independent < 10.0,
            "independent slope {independent} at ({r}, {c})"
        );
        assert!(s["egress"]["length_m"].as_f64().unwrap_or(0.0) >= 300.0);
        assert!(s["solar_power"].as_f64().unwrap_or(-1.0) >= 0.0);
    }
    eprintln!("aristarchus: {} sites, best {}", sites.len(), sites[0]);
}
