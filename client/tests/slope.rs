//! Horn slope on the real lunar DEMs (../shared/testdata/lunar) against their independent
//! slope bands, `pinpoint slope` end to end, its errors on bad input, and (when gdaldem is
//! installed) the agreement with `gdaldem slope`. Tests that need the shared data or gdaldem
//! skip, saying so, when it is absent.

#![allow(
    clippy::panic,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]

use std::path::{Path, PathBuf};
use std::process::Command;

use pinpoint_client::slope_cmd::compare_with_gdaldem;
use pinpoint_core::hazard::slope::horn_slope_deg;
use pinpoint_core::terrain::GridGeometry;
use pinpoint_sim::io::{read_geotiff, write_geotiff};
use rand::{Rng, SeedableRng};

fn lunar(name: &str) -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/testdata/lunar");
    let tif = dir.join(name).join("layers.tif");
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

/// A fresh folder under the temp dir for one test.
fn temp_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pinpoint-slope-{test}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Mean |a − b| over the cells where both are finite, and how many there are.
fn mean_abs_diff(a: &[f32], b: &[f32]) -> (f64, usize) {
    let (mut sum, mut n) = (0.0, 0usize);
    for (x, y) in a.iter().zip(b) {
        if x.is_finite() && y.is_finite() {
            sum += f64::from((x - y).abs());
            n += 1;
        }
    }
    (sum / n.max(1) as f64, n)
}

fn check_against_slope_band(name: &str, elevation_band: usize, slope_band: usize, max_mean: f64) {
    let Some(tif) = lunar(name) else {
        return;
    };
    let raster = read_geotiff(&tif).unwrap_or_else(|e| panic!("{e}"));
    let dem = raster.band(elevation_band).unwrap();
    let truth = raster.band(slope_band).unwrap();
    let ours = horn_slope_deg(dem, &raster.geometry).unwrap_or_else(|e| panic!("{e}"));
    let (mean, cells) = mean_abs_diff(&ours, truth);
    println!(
        "{name}: mean |horn - slope band| = {mean:.4} deg over {cells} cells ({} x {}, {} m)",
        raster.geometry.rows, raster.geometry.cols, raster.geometry.cell_size_m
    );
    // Nearly every interior cell is compared.
    let interior = (raster.geometry.rows - 2) * (raster.geometry.cols - 2);
    assert!(cells * 10 >= interior * 9, "{name}: only {cells} cells");
    assert!(
        mean <= max_mean,
        "{name}: mean abs diff {mean} deg > {max_mean}"
    );
}

#[test]
fn aristarchus_imp_matches_its_slope_band() {
    check_against_slope_band("aristarchus_imp", 0, 1, 0.05);
}

#[test]
fn herodotus_mons_matches_its_slope_band() {
    check_against_slope_band("herodotus_mons", 1, 0, 0.2);
}

#[test]
fn aristarchus_cp_matches_its_slope_band() {
    check_against_slope_band("aristarchus_cp", 2, 1, 0.2);
}

fn pinpoint(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pinpoint"))
        .arg("slope")
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{e}"))
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).to_string()
}

#[test]
fn pinpoint_slope_writes_the_slope_on_the_dem_grid() {
    let Some(tif) = lunar("aristarchus_imp") else {
        return;
    };
    let dir = temp_dir("e2e");
    let out_path = dir.join("slope.tif");
    let out = pinpoint(&[
        "--dem",
        tif.to_str().unwrap(),
        "--out",
        out_path.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(stdout.lines().count(), 1, "{stdout}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(report["band"], 0);
    assert_eq!(report["rows"], 237);
    assert_eq!(report["cols"], 256);
    assert_eq!(report["out"], out_path.display().to_string());
    assert!(
        report["ms"].as_f64().is_some_and(|ms| ms >= 0.0),
        "{report}"
    );

    let input = read_geotiff(&tif).unwrap();
    let written = read_geotiff(&out_path).unwrap();
    assert_eq!(written.geometry, input.geometry);
    assert_eq!(written.bands.len(), 1);
    let slope = written.band(0).unwrap();
    // Exactly what the library computes, and close to the file's own slope band.
    let ours = horn_slope_deg(input.band(0).unwrap(), &input.geometry).unwrap();
    assert!(
        slope
            .iter()
            .zip(&ours)
            .all(|(a, b)| a == b || (a.is_nan() && b.is_nan()))
    );
    let (mean, cells) = mean_abs_diff(slope, input.band(1).unwrap());
    assert!(mean <= 0.05, "mean abs diff {mean} over {cells} cells");
    let valid = slope.iter().filter(|v| v.is_finite()).count();
    assert_eq!(report["valid_cells"], valid);
    let max = slope
        .iter()
        .filter(|v| v.is_finite())
        .fold(0.0f32, |m, &v| m.max(v));
    assert_eq!(report["max_slope_deg"].as_f64(), Some(f64::from(max)));
    // The border is unknown.
    assert!(slope[..256].iter().all(|v| v.is_nan()));

    // Without --json: one line of text.
    let out = pinpoint(&[
        "--dem",
        tif.to_str().unwrap(),
        "--band",
        "0",
        "--out",
        out_path.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("237 x 256") && text.contains("mean"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_band_out_of_range_is_a_usage_error_that_counts_the_bands() {
    let Some(tif) = lunar("aristarchus_imp") else {
        return;
    };
    let dir = temp_dir("band");
    let out_path = dir.join("slope.tif");
    let out = pinpoint(&[
        "--dem",
        tif.to_str().unwrap(),
        "--band",
        "7",
        "--out",
        out_path.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let message = stderr(&out);
    assert!(
        message.contains("--band 7") && message.contains("has 3 band(s)"),
        "{message}"
    );
    assert!(!out_path.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_files_are_usage_errors_that_name_the_flag() {
    let dir = temp_dir("bad");
    let out_path = dir.join("slope.tif");
    let out_arg = out_path.to_str().unwrap();

    let missing = dir.join("missing.tif");
    let out = pinpoint(&["--dem", missing.to_str().unwrap(), "--out", out_arg]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("--dem") && stderr(&out).contains("missing.tif"),
        "{}",
        stderr(&out)
    );

    let not_tiff = dir.join("not.tif");
    std::fs::write(&not_tiff, b"this is not a TIFF").unwrap();
    let out = pinpoint(&["--dem", not_tiff.to_str().unwrap(), "--out", out_arg]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("--dem") && stderr(&out).contains("not.tif"),
        "{}",
        stderr(&out)
    );

    let small = dir.join("small.tif");
    let geometry = GridGeometry::new(0.0, 0.0, 1.0, 2, 5).unwrap();
    write_geotiff(&small, &geometry, &[&[1.0; 10]]).unwrap();
    let out = pinpoint(&["--dem", small.to_str().unwrap(), "--out", out_arg]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("2 x 5") && stderr(&out).contains("3 x 3"),
        "{}",
        stderr(&out)
    );
    assert!(!out_path.exists());

    let ok = dir.join("ok.tif");
    let geometry = GridGeometry::new(0.0, 0.0, 1.0, 4, 4).unwrap();
    write_geotiff(&ok, &geometry, &[&[1.0; 16]]).unwrap();
    let unwritable = dir.join("no-such-folder/slope.tif");
    let out = pinpoint(&[
        "--dem",
        ok.to_str().unwrap(),
        "--out",
        unwritable.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--out"), "{}", stderr(&out));

    let out = pinpoint(&["--dem", ok.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "clap: --out is required");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A smooth seeded random surface (sum of sinusoids, metres) with a few unknown cells.
fn synthetic_dem(rows: usize, cols: usize, seed: u64) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let modes: Vec<[f64; 4]> = (0..16)
        .map(|_| {
            let wavelength = rng.random_range(20.0..400.0);
            let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let k = std::f64::consts::TAU / wavelength;
            let amplitude = rng.random_range(0.5..4.0) * wavelength / 100.0;
            [
                k * angle.cos(),
                k * angle.sin(),
                amplitude,
                rng.random_range(0.0..6.3),
            ]
        })
        .collect();
    let mut z = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            let (x, y) = (c as f64, r as f64);
            let v: f64 = modes
                .iter()
                .map(|[kx, ky, a, phase]| a * (kx * x + ky * y + phase).sin())
                .sum();
            z.push((1500.0 + v) as f32);
        }
    }
    for _ in 0..(rows * cols / 1000) {
        let k = rng.random_range(0..rows * cols);
        z[k] = f32::NAN;
    }
    z
}

/// Writes the 1024 x 1024 synthetic DEM for the gdaldem comparison by hand:
/// `PINPOINT_SLOPE_SYNTHETIC_DEM=/tmp/synthetic_1024.tif cargo test -p pinpoint-client
/// --test slope -- --ignored write_synthetic_dem`.
#[test]
#[ignore = "writes a file for scripts/compare_slope_gdaldem.py; run by hand"]
fn write_synthetic_dem() {
    let path = std::env::var_os("PINPOINT_SLOPE_SYNTHETIC_DEM")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("pinpoint_synthetic_dem_1024.tif"));
    let geometry = GridGeometry::new(500_000.0, 1_200_000.0, 2.0, 1024, 1024).unwrap();
    write_geotiff(&path, &geometry, &[&synthetic_dem(1024, 1024, 7)]).unwrap();
    println!("wrote {}", path.display());
}

fn gdaldem_figures(dem: &Path, band: usize) -> Option<serde_json::Value> {
    let figures = compare_with_gdaldem(dem, band, 1.0).unwrap_or_else(|e| panic!("{e}"));
    if figures.is_none() {
        eprintln!("SKIPPED: gdaldem is not installed (scripts/gdal-bin.sh installs it)");
    }
    figures
}

/// An upper bound on how far GDAL's float32 window sums move its slope from the float64 one,
/// in degrees: each of Horn's two sums of differences errs by at most 4 ulp(4 max|z|) in
/// float32, the gradient's length by √2 times that over 8 cell sizes, the angle by no more.
fn f32_sums_bound_deg(dem: &Path, band: usize) -> f64 {
    let raster = read_geotiff(dem).unwrap();
    let z = raster.band(band).unwrap();
    let big = z
        .iter()
        .filter(|v| v.is_finite())
        .fold(0.0f32, |m, v| m.max(v.abs()));
    let four = 4.0 * big;
    let ulp = f64::from(f32::from_bits(four.to_bits() + 1) - four);
    (std::f64::consts::SQRT_2 * 4.0 * ulp / (8.0 * raster.geometry.cell_size_m)).to_degrees()
}

/// gdaldem (3.6 and later) adds Horn's sums in float32; we add them in float64. So we agree
/// to 1e-3 deg plus gdaldem's own float32 rounding, and (where the script could check it
/// with numpy) we match an independent float64 Horn to 1e-4 deg and gdaldem matches an
/// emulation of its float32 sums to 1e-4 deg.
fn assert_agrees(figures: &serde_json::Value, dem: &Path, band: usize) {
    println!("gdaldem: {figures}");
    assert!(
        figures["compared_cells"].as_u64().unwrap_or(0) > 0,
        "{figures}"
    );
    assert_eq!(figures["nodata_mismatch_cells"], 0, "{figures}");
    let bound = f32_sums_bound_deg(dem, band);
    let max = figures["max_abs_diff_deg"].as_f64().unwrap_or(f64::NAN);
    println!(
        "gdaldem max |diff| {max:.5} deg, mean {:.6} deg; float32-sum bound {bound:.5} deg",
        figures["mean_abs_diff_deg"].as_f64().unwrap_or(f64::NAN)
    );
    assert!(max <= 1e-3 + bound, "{figures}");
    for key in [
        "f64_ours_max_abs_diff_deg",
        "f32_sums_gdaldem_max_abs_diff_deg",
    ] {
        if let Some(v) = figures.get(key).and_then(serde_json::Value::as_f64) {
            assert!(v <= 1e-4, "{key}: {figures}");
        }
    }
    assert!(figures["gdaldem_ratio"].as_f64().is_some(), "{figures}");
}

#[test]
fn agrees_with_gdaldem_on_aristarchus() {
    let Some(tif) = lunar("aristarchus_imp") else {
        return;
    };
    if let Some(figures) = gdaldem_figures(&tif, 0) {
        assert_agrees(&figures, &tif, 0);
    }
}

#[test]
fn agrees_with_gdaldem_on_a_synthetic_dem_with_holes() {
    let dir = temp_dir("gdaldem");
    let dem = dir.join("dem.tif");
    let geometry = GridGeometry::new(500_000.0, 1_200_000.0, 2.0, 200, 170).unwrap();
    write_geotiff(&dem, &geometry, &[&synthetic_dem(200, 170, 3)]).unwrap();
    if let Some(figures) = gdaldem_figures(&dem, 0) {
        assert_agrees(&figures, &dem, 0);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
