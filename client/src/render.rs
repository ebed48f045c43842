//! `pinpoint render`: write a scenario's ground truth and what its sensors see, as files a person
//! (and GDAL, QGIS, an image viewer, a spreadsheet) can open:
//!
//! - `dem.tif`: float32 GeoTIFF, band 1 elevation (m, rocks included), band 2 rock height (m),
//!   band 3 slope (degrees), over the scenario's terrain extent at `cell_size_m`;
//! - `hillshade.png`: 8-bit Lambert shading of that DEM under the scenario's sun (no cast
//!   shadows), for a quick look at the relief;
//! - `camera.png`: the descent camera's frame at `--at-time`, rendered with cast shadows;
//! - `lidar.csv`: the flash LIDAR's returns at `--at-time` as `x,y,z` in the map frame (m).

use std::io::Write;
use std::path::Path;

use nalgebra::{Isometry3, Vector3};

use pinpoint_core::frame::Pixels;
use pinpoint_core::terrain::GridGeometry;
use pinpoint_sim::io::{self, GrayImage};
use pinpoint_sim::sensors::CameraConfig;
use pinpoint_sim::{DemoConfig, DemoSim, Scene, Terrain, truth};

/// Why rendering failed.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("--at-time must be >= 0 s, got {0}")]
    BadTime(f64),
    #[error("--cell-size-m: {0}")]
    Grid(String),
    #[error("cannot create {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Io(#[from] io::IoError),
    #[error("ground truth: {0}")]
    Truth(String),
}

/// The files written, with one line each on what they hold.
pub fn render(
    config: DemoConfig,
    at_time_s: f64,
    cell_size_m: f64,
    out: &Path,
) -> Result<Vec<String>, RenderError> {
    if !(at_time_s.is_finite() && at_time_s >= 0.0) {
        return Err(RenderError::BadTime(at_time_s));
    }
    std::fs::create_dir_all(out).map_err(|source| RenderError::Create {
        path: out.display().to_string(),
        source,
    })?;
    let mut written = Vec::new();
    let sim = DemoSim::new(config.clone());
    let terrain = sim.terrain();

    // Ground truth over the terrain's extent.
    let cells = (2.0 * config.terrain.half_extent_m / cell_size_m).ceil();
    if !(cells.is_finite() && (1.0..=4096.0).contains(&cells)) {
        return Err(RenderError::Grid(format!(
            "{cell_size_m} m cells over the {} m terrain need {cells} cells a side; the range is 1 to 4096",
            2.0 * config.terrain.half_extent_m
        )));
    }
    let side = cells as usize;
    let grid = GridGeometry::centred(0.0, 0.0, cell_size_m, side, side)
        .map_err(|e| RenderError::Grid(e.to_string()))?;
    let layers = truth::render(terrain, &grid).map_err(|e| RenderError::Truth(e.to_string()))?;
    let slope_deg: Vec<f32> = layers.slope_rad.iter().map(|s| s.to_degrees()).collect();
    let dem_path = out.join("dem.tif");
    io::write_geotiff(
        &dem_path,
        &grid,
        &[&layers.elevation_m, &layers.rock_height_m, &slope_deg],
    )?;
    written.push(format!(
        "{}: {side} x {side} cells of {cell_size_m} m; bands elevation_m, rock_height_m, slope_deg",
        dem_path.display()
    ));

    let hill_path = out.join("hillshade.png");
    io::write_png(&hill_path, &hillshade(terrain, &grid, &sim))?;
    written.push(format!(
        "{}: Lambert hillshade of the DEM",
        hill_path.display()
    ));

    // What the sensors see at the requested time.
    let t_ns = (at_time_s * 1e9) as u64;
    let state = sim.truth(t_ns);
    let scene = Scene {
        terrain: Terrain::new(config.seed, config.terrain.clone()),
        sun: config.sun,
    };
    if let Some(camera) = &config.sensors.camera {
        let camera = CameraConfig {
            cast_shadows: true,
            ..camera.clone()
        };
        let mut rng = pinpoint_sim::noise::sensor_rng(config.seed, &camera.id);
        let frame = camera.measure(&scene, &state, &mut rng);
        let path = out.join("camera.png");
        io::write_png(
            &path,
            &GrayImage {
                width: frame.width,
                height: frame.height,
                pixels: frame.pixels,
            },
        )?;
        written.push(format!(
            "{}: {} x {} camera frame at t = {at_time_s} s from {:.0} m, cast shadows",
            path.display(),
            frame.width,
            frame.height,
            state.position_map_m.z
        ));
    }
    if let Some(lidar) = &config.sensors.lidar {
        let mut rng = pinpoint_sim::noise::sensor_rng(config.seed, &lidar.id);
        let scan = lidar.measure(&scene, &state, &mut rng);
        let sensor_to_map =
            Isometry3::from_parts(state.position_map_m.into(), state.attitude) * scan.extrinsics;
        let path = out.join("lidar.csv");
        let file = std::fs::File::create(&path).map_err(|source| RenderError::Create {
            path: path.display().to_string(),
            source,
        })?;
        let mut w = std::io::BufWriter::new(file);
        let io_err = |source| RenderError::Create {
            path: path.display().to_string(),
            source,
        };
        writeln!(w, "x,y,z").map_err(io_err)?;
        let points = scan.points_sensor();
        for p in &points {
            let m = sensor_to_map * p;
            writeln!(w, "{:.3},{:.3},{:.3}", m.x, m.y, m.z).map_err(io_err)?;
        }
        w.flush().map_err(io_err)?;
        written.push(format!(
            "{}: {} LIDAR returns at t = {at_time_s} s, map frame",
            path.display(),
            points.len()
        ));
    }
    Ok(written)
}

/// Lambert shading of the grid's terrain under the scenario's sun, 8-bit.
fn hillshade(terrain: &Terrain, grid: &GridGeometry, sim: &DemoSim) -> GrayImage {
    let sun = sim.sun().direction_map();
    let mut pixels = Vec::with_capacity(grid.len());
    for row in 0..grid.rows {
        for col in 0..grid.cols {
            let (e, n) = grid.cell_centre(row, col);
            let normal: Vector3<f64> = terrain.normal(e, n);
            // Scaled so level ground under a low sun is mid-grey.
            let v = (normal.dot(&sun).max(0.0) * 255.0 / 0.3).min(255.0);
            pixels.push(v as u8);
        }
    }
    GrayImage {
        width: grid.cols,
        height: grid.rows,
        pixels: Pixels::Gray8(pixels),
    }
}
