//! Geometry of a map-frame grid.
//!
//! Row-major, row 0 at the north edge, values at cell centres. The origin is the north-west
//! (top-left) outer corner: the centre of cell (row, col) is at
//! east = origin_east + (col + 0.5) * cell, north = origin_north - (row + 0.5) * cell.

/// A grid's place and size in the map frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GridGeometry {
    pub origin_east_m: f64,
    pub origin_north_m: f64,
    pub cell_size_m: f64,
    pub rows: usize,
    pub cols: usize,
}

/// Why a grid geometry is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    #[error("cell_size_m must be finite and > 0, got {0}")]
    BadCellSize(f64),
    #[error("origin must be finite, got ({0}, {1})")]
    BadOrigin(f64, f64),
    #[error("rows and cols must be in 1..={max}, got {rows} x {cols}")]
    BadShape {
        rows: usize,
        cols: usize,
        max: usize,
    },
}

impl GridGeometry {
    /// Largest side accepted, in cells.
    pub const MAX_SIDE: usize = 8192;

    /// Checks a geometry.
    pub fn new(
        origin_east_m: f64,
        origin_north_m: f64,
        cell_size_m: f64,
        rows: usize,
        cols: usize,
    ) -> Result<Self, GridError> {
        if !(cell_size_m.is_finite() && cell_size_m > 0.0) {
            return Err(GridError::BadCellSize(cell_size_m));
        }
        if !(origin_east_m.is_finite() && origin_north_m.is_finite()) {
            return Err(GridError::BadOrigin(origin_east_m, origin_north_m));
        }
        if rows == 0 || cols == 0 || rows > Self::MAX_SIDE || cols > Self::MAX_SIDE {
            return Err(GridError::BadShape {
                rows,
                cols,
                max: Self::MAX_SIDE,
            });
        }
        Ok(GridGeometry {
            origin_east_m,
            origin_north_m,
            cell_size_m,
            rows,
            cols,
        })
    }

    /// A grid of rows x cols cells centred on map point (east, north).
    pub fn centred(
        centre_east_m: f64,
        centre_north_m: f64,
        cell_size_m: f64,
        rows: usize,
        cols: usize,
    ) -> Result<Self, GridError> {
        Self::new(
            centre_east_m - cols as f64 * cell_size_m / 2.0,
            centre_north_m + rows as f64 * cell_size_m / 2.0,
            cell_size_m,
            rows,
            cols,
        )
    }

    pub fn len(&self) -> usize {
        self.rows * self.cols
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Map (east, north) of the centre of cell (row, col).
    pub fn cell_centre(&self, row: usize, col: usize) -> (f64, f64) {
        (
            self.origin_east_m + (col as f64 + 0.5) * self.cell_size_m,
            self.origin_north_m - (row as f64 + 0.5) * self.cell_size_m,
        )
    }

    /// The cell holding map point (east, north), or None outside the grid.
    pub fn cell_of(&self, east_m: f64, north_m: f64) -> Option<(usize, usize)> {
        Some((self.row_of(north_m)?, self.col_of(east_m)?))
    }

    /// The column holding map easting `east_m`, or None outside the grid ([`Self::cell_of`]
    /// takes a column and a row independently).
    pub fn col_of(&self, east_m: f64) -> Option<usize> {
        let col = ((east_m - self.origin_east_m) / self.cell_size_m).floor();
        (col.is_finite() && col >= 0.0 && (col as usize) < self.cols).then_some(col as usize)
    }

    /// The row holding map northing `north_m`, or None outside the grid.
    pub fn row_of(&self, north_m: f64) -> Option<usize> {
        let row = ((self.origin_north_m - north_m) / self.cell_size_m).floor();
        (row.is_finite() && row >= 0.0 && (row as usize) < self.rows).then_some(row as usize)
    }

    /// Row-major index of a cell.
    pub fn index(&self, row: usize, col: usize) -> usize {
        row * self.cols + col
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn rejects_bad_geometry() {
        assert!(GridGeometry::new(0.0, 0.0, 0.0, 10, 10).is_err());
        assert!(GridGeometry::new(0.0, f64::NAN, 1.0, 10, 10).is_err());
        assert!(GridGeometry::new(0.0, 0.0, 1.0, 0, 10).is_err());
        assert!(GridGeometry::new(0.0, 0.0, 1.0, 10, 9000).is_err());
    }

    #[test]
    fn row_zero_is_north() {
        let g = GridGeometry::centred(0.0, 0.0, 1.0, 4, 4).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(g.cell_centre(0, 0), (-1.5, 1.5));
        assert_eq!(g.cell_of(-1.5, 1.5), Some((0, 0)));
        assert_eq!(g.cell_of(1.9, -1.9), Some((3, 3)));
        assert_eq!(g.cell_of(2.1, 0.0), None);
    }

    proptest! {
        #[test]
        fn cell_centre_round_trips(rows in 1usize..300, cols in 1usize..300, cell in 0.05f64..10.0,
                                   e0 in -1e4f64..1e4, n0 in -1e4f64..1e4, r in 0usize..300, c in 0usize..300) {
            let g = GridGeometry::new(e0, n0, cell, rows, cols).unwrap_or_else(|e| panic!("{e}"));
            let (r, c) = (r % rows, c % cols);
            let (e, n) = g.cell_centre(r, c);
            prop_assert_eq!(g.cell_of(e, n), Some((r, c)));
        }
    }
}
