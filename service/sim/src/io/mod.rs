//! Readers and writers for real data at the file boundary: float32 GeoTIFF rasters
//! ([`geotiff`]), grey PNG images ([`png`]) and Middlebury optical flow ([`flo`]).
//!
//! Inside the service an unknown value is NaN; nodata sentinels (GDAL_NODATA, the `.flo`
//! "unknown" marker) exist only in files and are translated here, both ways.
//!
//! Every reader has a `*_from_bytes` twin and every writer a `*_to_bytes` twin, so tests and
//! tools can work in memory. Bad input (truncated, garbage, inconsistent) is an [`IoError`] that
//! names the file and what was wrong; it never panics.

pub mod flo;
pub mod geotiff;
pub mod png;

use std::path::{Path, PathBuf};

pub use flo::{FlowField, read_flo, read_flo_from_bytes, write_flo, write_flo_to_bytes};
pub use geotiff::{
    GeoRaster, geotiff_from_bytes, geotiff_to_bytes, geotiff_to_bytes_named, read_geotiff,
    write_geotiff, write_geotiff_named,
};
pub use png::{GrayImage, png_from_bytes, png_to_bytes, read_png, write_png};

/// The name used in errors for data read from or written to memory.
pub const MEMORY: &str = "<memory>";

/// Why reading or writing a data file failed. Every variant names the file (or [`MEMORY`]).
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The operating system refused (missing file, permissions, disk full...).
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The TIFF decoder or encoder failed (not a TIFF, truncated, unsupported layout...).
    #[error("{}: TIFF: {source}", path.display())]
    Tiff {
        path: PathBuf,
        #[source]
        source: tiff::TiffError,
    },
    /// A TIFF that is not a usable GeoTIFF raster (missing or inconsistent georeferencing tag,
    /// unsupported sample type...).
    #[error("{}: GeoTIFF: {reason}", path.display())]
    GeoTiff { path: PathBuf, reason: String },
    /// The raster's size or cell size is not a valid grid.
    #[error("{}: grid: {source}", path.display())]
    Grid {
        path: PathBuf,
        #[source]
        source: pinpoint_core::terrain::GridError,
    },
    /// A band handed to a writer does not hold rows * cols values.
    #[error("{}: band {band} has {got} values, expected rows * cols = {expected}", path.display())]
    BandLength {
        path: PathBuf,
        band: usize,
        expected: usize,
        got: usize,
    },
    /// The PNG decoder or encoder failed.
    #[error("{}: PNG: {source}", path.display())]
    Png {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    /// A PNG or image buffer that cannot be used (unsupported pixel type, wrong pixel count...).
    #[error("{}: image: {reason}", path.display())]
    Image { path: PathBuf, reason: String },
    /// A malformed Middlebury `.flo` file or flow field.
    #[error("{}: .flo: {reason}", path.display())]
    Flo { path: PathBuf, reason: String },
}

impl IoError {
    /// The file the error is about ([`MEMORY`] for in-memory data).
    pub fn path(&self) -> &Path {
        match self {
            IoError::Io { path, .. }
            | IoError::Tiff { path, .. }
            | IoError::GeoTiff { path, .. }
            | IoError::Grid { path, .. }
            | IoError::BandLength { path, .. }
            | IoError::Png { path, .. }
            | IoError::Image { path, .. }
            | IoError::Flo { path, .. } => path,
        }
    }

    /// Replaces the path an error names (used when bytes read from a file were parsed in memory).
    pub(crate) fn at(mut self, new_path: &Path) -> Self {
        match &mut self {
            IoError::Io { path, .. }
            | IoError::Tiff { path, .. }
            | IoError::GeoTiff { path, .. }
            | IoError::Grid { path, .. }
            | IoError::BandLength { path, .. }
            | IoError::Png { path, .. }
            | IoError::Image { path, .. }
            | IoError::Flo { path, .. } => *path = new_path.to_path_buf(),
        }
        self
    }
}

pub(crate) fn memory() -> PathBuf {
    PathBuf::from(MEMORY)
}

/// Reads a whole file, naming it in the error.
pub(crate) fn read_all(path: &Path) -> Result<Vec<u8>, IoError> {
    std::fs::read(path).map_err(|source| IoError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes a whole file, naming it in the error.
pub(crate) fn write_all(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    std::fs::write(path, bytes).map_err(|source| IoError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Shared test data (`../shared/testdata` beside the workspace), or None (with a message saying
/// why the caller's test is skipped) when it is absent.
#[cfg(test)]
pub(crate) fn testdata(what: &str) -> Option<PathBuf> {
    let root = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/testdata"
    ));
    if root.is_dir() {
        Some(root)
    } else {
        eprintln!(
            "SKIPPED {what}: real test data not found at {} (see shared/testdata/README.md)",
            root.display()
        );
        None
    }
}
