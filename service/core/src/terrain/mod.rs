//! Map grids and elevation maps.
//!
//! - [`grid`]: the geometry of a map-frame grid and index <-> coordinate math.
//! - [`cell_mean`]: the simplest real DEM, the mean of the LIDAR returns in each cell.

pub mod cell_mean;
pub mod grid;

pub use cell_mean::CellMeanDem;
pub use grid::{GridError, GridGeometry};
