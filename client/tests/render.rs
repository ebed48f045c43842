//! `pinpoint render` writes files that read back with the right georeferencing.
#![allow(
    clippy::panic,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]

use std::process::Command;

use pinpoint_sim::io;

#[test]
fn render_writes_dem_hillshade_camera_and_lidar() {
    let out = std::env::temp_dir().join(format!("pinpoint-render-{}", std::process::id()));
    let run = Command::new(env!("CARGO_BIN_EXE_pinpoint"))
        .args(["render", "--cell-size-m", "8", "--at-time", "10", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );

    let dem = io::read_geotiff(&out.join("dem.tif")).unwrap();
    assert_eq!((dem.geometry.rows, dem.geometry.cols), (100, 100));
    assert_eq!(dem.geometry.cell_size_m, 8.0);
    assert_eq!(
        (dem.geometry.origin_east_m, dem.geometry.origin_north_m),
        (-400.0, 400.0)
    );
    assert_eq!(dem.bands.len(), 3);
    assert!(
        dem.bands[0]
            .iter()
            .all(|e| e.is_finite() && e.abs() < 100.0)
    );
    assert!(dem.bands[2].iter().all(|s| (0.0..90.0).contains(s)));

    let hill = io::read_png(&out.join("hillshade.png")).unwrap();
    assert_eq!((hill.width, hill.height), (100, 100));
    let cam = io::read_png(&out.join("camera.png")).unwrap();
    assert_eq!((cam.width, cam.height), (256, 256));

    let csv = std::fs::read_to_string(out.join("lidar.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("x,y,z"));
    let points: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert!(points.len() > 3000, "{}", points.len());
    // Returns lie on the ground: within the DEM's range of heights.
    let (lo, hi) = dem.bands[0]
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &e| (a.min(e), b.max(e)));
    assert!(
        points
            .iter()
            .all(|p| p[2] > f64::from(lo) - 1.0 && p[2] < f64::from(hi) + 1.0)
    );

    // Determinism: the same seed and scenario give byte-identical files.
    let again = out.join("again");
    let run = Command::new(env!("CARGO_BIN_EXE_pinpoint"))
        .args(["render", "--cell-size-m", "8", "--at-time", "10", "--out"])
        .arg(&again)
        .output()
        .unwrap();
    assert!(run.status.success());
    for name in ["dem.tif", "hillshade.png", "camera.png", "lidar.csv"] {
        let a = std::fs::read(out.join(name)).unwrap();
        let b = std::fs::read(again.join(name)).unwrap();
        assert!(
            a == b,
            "{name} differs between two renders of the same seed"
        );
    }
    // Another seed is another world.
    let other = out.join("other");
    let run = Command::new(env!("CARGO_BIN_EXE_pinpoint"))
        .args([
            "render",
            "--seed",
            "2",
            "--cell-size-m",
            "8",
            "--at-time",
            "10",
            "--out",
        ])
        .arg(&other)
        .output()
        .unwrap();
    assert!(run.status.success());
    assert!(
        std::fs::read(out.join("dem.tif")).unwrap()
            != std::fs::read(other.join("dem.tif")).unwrap()
    );

    let bad = Command::new(env!("CARGO_BIN_EXE_pinpoint"))
        .args(["render", "--cell-size-m", "0", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("cell-size-m"));
    let _ = std::fs::remove_dir_all(out);
}
