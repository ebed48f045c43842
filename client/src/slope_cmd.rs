//! `pinpoint slope`: the Horn 3x3 slope of a DEM GeoTIFF band, as `gdaldem slope` computes it
//! (see [`pinpoint_core::hazard::slope`]), written as a float32 GeoTIFF on the same grid.
//!
//! Also [`compare_with_gdaldem`]: runs `gdaldem slope` on the same band
//! (scripts/compare_slope_gdaldem.py) and returns the agreement and the time ratio.

use std::path::{Path, PathBuf};
use std::time::Instant;

use pinpoint_core::hazard::slope::{SlopeError, horn_slope_deg};
use pinpoint_core::terrain::GridGeometry;
use pinpoint_sim::io::{self, IoError};

/// `pinpoint slope` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct SlopeArgs {
    /// The DEM: a GeoTIFF with elevation in metres, in the same unit as its cell size (its
    /// nodata cells are unknown).
    #[arg(long)]
    pub dem: PathBuf,
    /// The DEM's band holding elevation, counting from 0 (gdaldem's -b counts from 1).
    #[arg(long, default_value_t = 0)]
    pub band: usize,
    /// The slope map to write: float32 GeoTIFF, degrees, on the DEM's grid; NaN (GDAL_NODATA
    /// nan) where unknown and on the one-cell border, as `gdaldem slope` without
    /// -compute_edges.
    #[arg(long)]
    pub out: PathBuf,
    /// Print a JSON summary line instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Why `pinpoint slope` failed. Every variant is about the input or output files (the CLI's
/// exit status 2).
#[derive(Debug, thiserror::Error)]
pub enum SlopeCmdError {
    /// The DEM could not be read (missing, not a GeoTIFF, bad georeferencing...).
    #[error("--dem: {0}")]
    ReadDem(#[source] IoError),
    /// The DEM has no such band.
    #[error("--band {band}: {path} has {bands} band(s); bands count from 0, so use 0 to {last}", last = bands.saturating_sub(1))]
    NoBand {
        path: String,
        band: usize,
        bands: usize,
    },
    /// The DEM's grid cannot have a slope (smaller than 3 x 3...).
    #[error("--dem {path} band {band}: {source}")]
    Slope {
        path: String,
        band: usize,
        #[source]
        source: SlopeError,
    },
    /// The slope map could not be written.
    #[error("--out: {0}")]
    WriteOut(#[source] IoError),
}

/// What `pinpoint slope` did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SlopeReport {
    pub dem: String,
    pub band: usize,
    pub rows: usize,
    pub cols: usize,
    pub cell_size_m: f64,
    pub out: String,
    /// Cells with a known slope.
    pub valid_cells: usize,
    /// Mean and largest slope over the known cells (None when there is none).
    pub mean_slope_deg: Option<f64>,
    pub max_slope_deg: Option<f64>,
    /// The slope computation alone, one thread.
    pub ms: f64,
    /// Reading the DEM and writing the slope map.
    pub read_ms: f64,
    pub write_ms: f64,
}

impl SlopeReport {
    /// One human-readable line.
    pub fn line(&self) -> String {
        let stats = match (self.mean_slope_deg, self.max_slope_deg) {
            (Some(mean), Some(max)) => format!("mean {mean:.3} deg, max {max:.3} deg"),
            _ => "no known slope".to_string(),
        };
        format!(
            "slope of {} band {} ({} x {}, {} m cells): {} known cells, {stats}; wrote {} \
             ({:.2} ms compute)",
            self.dem,
            self.band,
            self.rows,
            self.cols,
            self.cell_size_m,
            self.valid_cells,
            self.out,
            self.ms
        )
    }
}

fn elapsed_ms(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64() * 1e3
}

/// Band `band` of the GeoTIFF at `path`, with its grid.
pub fn read_dem_band(path: &Path, band: usize) -> Result<(GridGeometry, Vec<f32>), SlopeCmdError> {
    let raster = io::read_geotiff(path).map_err(SlopeCmdError::ReadDem)?;
    let bands = raster.bands.len();
    let geometry = raster.geometry;
    let values = raster
        .bands
        .into_iter()
        .nth(band)
        .ok_or(SlopeCmdError::NoBand {
            path: path.display().to_string(),
            band,
            bands,
        })?;
    Ok((geometry, values))
}

/// The slope of band `band` of the DEM at `dem`, with its grid and the compute time in ms.
fn slope_of(dem: &Path, band: usize) -> Result<(GridGeometry, Vec<f32>, f64, f64), SlopeCmdError> {
    let t0 = Instant::now();
    let (geometry, elevation_m) = read_dem_band(dem, band)?;
    let read_ms = elapsed_ms(t0);
    let t0 = Instant::now();
    let slope = horn_slope_deg(&elevation_m, &geometry).map_err(|source| SlopeCmdError::Slope {
        path: dem.display().to_string(),
        band,
        source,
    })?;
    Ok((geometry, slope, elapsed_ms(t0), read_ms))
}

/// `pinpoint slope` without the printing: reads, computes, writes and summarises.
pub fn slope_file(dem: &Path, band: usize, out: &Path) -> Result<SlopeReport, SlopeCmdError> {
    let (geometry, slope, ms, read_ms) = slope_of(dem, band)?;
    let t0 = Instant::now();
    io::write_geotiff(out, &geometry, &[&slope]).map_err(SlopeCmdError::WriteOut)?;
    let write_ms = elapsed_ms(t0);
    let (mut valid_cells, mut sum, mut max) = (0usize, 0.0f64, f64::NEG_INFINITY);
    for &v in slope.iter().filter(|v| v.is_finite()) {
        valid_cells += 1;
        sum += f64::from(v);
        max = max.max(f64::from(v));
    }
    let known = valid_cells > 0;
    Ok(SlopeReport {
        dem: dem.display().to_string(),
        band,
        rows: geometry.rows,
        cols: geometry.cols,
        cell_size_m: geometry.cell_size_m,
        out: out.display().to_string(),
        valid_cells,
        mean_slope_deg: known.then(|| sum / valid_cells as f64),
        max_slope_deg: known.then_some(max),
        ms,
        read_ms,
        write_ms,
    })
}

/// `pinpoint slope`: writes the slope map and prints the summary (one JSON line with
/// `args.json`, else one line of text).
pub fn run(args: &SlopeArgs) -> Result<(), SlopeCmdError> {
    let report = slope_file(&args.dem, args.band, &args.out)?;
    if args.json {
        println!("{}", serde_json::json!(report));
    } else {
        println!("{}", report.line());
    }
    Ok(())
}

/// Why [`compare_with_gdaldem`] failed (gdaldem itself being absent is not a failure).
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error(transparent)]
    Slope(#[from] SlopeCmdError),
    #[error("temporary folder {path}: {source}")]
    TempDir {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot run {command}: {source}")]
    Spawn {
        command: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{command} failed ({status}): {stderr}")]
    Script {
        command: String,
        status: String,
        stderr: String,
    },
    #[error("{command} printed {stdout:?}, not a JSON object: {reason}")]
    Output {
        command: String,
        stdout: String,
        reason: String,
    },
}

/// The comparison script, in the repository next to this crate.
pub fn gdaldem_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/compare_slope_gdaldem.py")
}

/// Whether `program` is an executable file on PATH.
fn on_path(program: &str) -> bool {
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|dir| dir.join(program).is_file()))
}

/// The Python that runs the comparison: `$PINPOINT_GDAL_PYTHON`, else Debian's
/// `/usr/bin/python3` (which has GDAL's Python bindings when gdal-bin is installed), else
/// `python3` on PATH. The script needs only the standard library; with the bindings it also
/// times gdaldem's computation without file IO.
fn gdal_python() -> PathBuf {
    if let Some(p) = std::env::var_os("PINPOINT_GDAL_PYTHON") {
        return p.into();
    }
    let debian = Path::new("/usr/bin/python3");
    if debian.is_file() {
        debian.to_path_buf()
    } else {
        PathBuf::from("python3")
    }
}

/// Runs `gdaldem slope` on band `band` (counting from 0) of `dem_path` and compares it with
/// our slope of the same band, through scripts/compare_slope_gdaldem.py. `None` when gdaldem
/// is not installed (scripts/gdal-bin.sh installs it).
///
/// Returns the script's figures (`gdaldem_ms`: median wall time of the `gdaldem` process,
/// file IO and start-up included; `gdaldem_compute_ms`: GDAL's slope from memory to memory,
/// when GDAL's Python bindings are there, else null; `max_abs_diff_deg`, `mean_abs_diff_deg`,
/// `compared_cells`, `nodata_mismatch_cells`, ...) plus
/// - `gdaldem_ratio` = `gdaldem_ms / ours_ms` (as asked for; when `ours_ms` is a compute-only
///   time this flatters us by gdaldem's IO),
/// - `gdaldem_compute_ratio` = `gdaldem_compute_ms / ours_ms` (compute against compute),
/// - `ours_file_ms`: our read + slope + write of the same band, timed here, and
///   `gdaldem_file_ratio` = `gdaldem_ms / ours_file_ms` (both with file IO; ours without a
///   process start).
pub fn compare_with_gdaldem(
    dem_path: &Path,
    band: usize,
    ours_ms: f64,
) -> Result<Option<serde_json::Value>, CompareError> {
    if !on_path("gdaldem") {
        return Ok(None);
    }
    let dir = std::env::temp_dir().join(format!(
        "pinpoint-slope-gdaldem-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or_default()
    ));
    std::fs::create_dir_all(&dir).map_err(|source| CompareError::TempDir {
        path: dir.display().to_string(),
        source,
    })?;
    let result = compare_in(&dir, dem_path, band, ours_ms);
    let _ = std::fs::remove_dir_all(&dir);
    result.map(Some)
}

fn compare_in(
    dir: &Path,
    dem_path: &Path,
    band: usize,
    ours_ms: f64,
) -> Result<serde_json::Value, CompareError> {
    let ours = dir.join("ours.tif");
    let t0 = Instant::now();
    slope_file(dem_path, band, &ours)?;
    let ours_file_ms = elapsed_ms(t0);

    let python = gdal_python();
    let script = gdaldem_script();
    let command = format!("{} {}", python.display(), script.display());
    let out = std::process::Command::new(&python)
        .arg(&script)
        .arg("--dem")
        .arg(dem_path)
        .arg("--band")
        .arg(band.to_string())
        .arg("--ours")
        .arg(&ours)
        .arg("--work-dir")
        .arg(dir)
        .output()
        .map_err(|source| CompareError::Spawn {
            command: command.clone(),
            source,
        })?;
    if !out.status.success() {
        return Err(CompareError::Script {
            command,
            status: out.status.to_string(),
            stderr: String::from_utf8_lossy(&out.stderr).trim().to_string(),
        });
    }
    let stdout = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let output_error = |reason: String| CompareError::Output {
        command: command.clone(),
        stdout: stdout.clone(),
        reason,
    };
    let mut figures: serde_json::Value =
        serde_json::from_str(&stdout).map_err(|e| output_error(e.to_string()))?;
    let object = figures
        .as_object_mut()
        .ok_or_else(|| output_error("not an object".to_string()))?;
    let ratio = |key: &str, ms: f64| {
        object
            .get(key)
            .and_then(serde_json::Value::as_f64)
            .filter(|_| ms > 0.0)
            .map(|peer_ms| peer_ms / ms)
    };
    let gdaldem_ratio = ratio("gdaldem_ms", ours_ms);
    let gdaldem_compute_ratio = ratio("gdaldem_compute_ms", ours_ms);
    let gdaldem_file_ratio = ratio("gdaldem_ms", ours_file_ms);
    object.insert("ours_ms".into(), ours_ms.into());
    object.insert("gdaldem_ratio".into(), gdaldem_ratio.into());
    object.insert("gdaldem_compute_ratio".into(), gdaldem_compute_ratio.into());
    object.insert("ours_file_ms".into(), ours_file_ms.into());
    object.insert("gdaldem_file_ratio".into(), gdaldem_file_ratio.into());
    Ok(figures)
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn a_band_out_of_range_says_how_many_there_are() {
        let e = SlopeCmdError::NoBand {
            path: "dem.tif".into(),
            band: 3,
            bands: 2,
        };
        assert_eq!(
            e.to_string(),
            "--band 3: dem.tif has 2 band(s); bands count from 0, so use 0 to 1"
        );
    }

    #[test]
    fn the_script_is_in_the_repository() {
        assert!(gdaldem_script().is_file(), "{}", gdaldem_script().display());
    }
}
