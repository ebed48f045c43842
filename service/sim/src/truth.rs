//! Ground-truth layers of a [`Terrain`] on a map grid: what an ideal sensor would report, for
//! scoring DEM fusion, hazard maps and site selection.
//!
//! Each layer is a plain `Vec<f32>`, row-major, row 0 at the north edge, sampled at the cell
//! centres of a [`GridGeometry`] (the project's grid convention):
//!
//! - `elevation_m`: the surface height, rocks included, m ([`Terrain::elevation_m`] rounded to
//!   f32, to within 1e-6 m);
//! - `rock_height_m`: the height of the rock layer above the ground, m; 0 where there is no
//!   rock, so `> 0` is the rock mask;
//! - `slope_rad`: the true slope angle from the horizontal, **radians**, from the analytic
//!   surface normal (not a finite difference), `atan(|grad h|)`.
//!
//! Rendered a row at a time ([`Terrain::sample_row`]: the fractal's waves advance by rotation,
//! the crater and rock look-ups are bucketed), with no allocation per cell.

use pinpoint_core::terrain::GridGeometry;

use crate::terrain::{RowScratch, Terrain};

/// Smallest and largest truth cell, m.
pub const MIN_CELL_M: f64 = 0.05;
pub const MAX_CELL_M: f64 = 10.0;
/// Largest side of a truth grid, cells.
pub const MAX_SIDE: usize = 4096;

/// Why truth layers cannot be made on a grid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TruthError {
    #[error("truth grid `cell_size_m` must be in [0.05, 10] m, got {0}")]
    CellSize(f64),
    #[error("truth grid `rows` and `cols` must each be in 1..=4096, got {rows} x {cols}")]
    Extent { rows: usize, cols: usize },
    #[error("truth grid origin (`origin_east_m`, `origin_north_m`) must be finite, got ({0}, {1})")]
    Origin(f64, f64),
}

/// The truth layers on one grid.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthLayers {
    pub geometry: GridGeometry,
    /// Surface height, rocks included, m.
    pub elevation_m: Vec<f32>,
    /// Rock height above the ground, m; 0 off the rocks.
    pub rock_height_m: Vec<f32>,
    /// Slope angle from the analytic normal, rad.
    pub slope_rad: Vec<f32>,
}

impl TruthLayers {
    /// Whether the cell at row-major `index` holds a rock.
    pub fn is_rock(&self, index: usize) -> bool {
        self.rock_height_m.get(index).is_some_and(|&h| h > 0.0)
    }

    /// Fraction of the cells that hold a rock.
    pub fn rock_cover_fraction(&self) -> f64 {
        let n = self.rock_height_m.iter().filter(|&&h| h > 0.0).count();
        n as f64 / self.rock_height_m.len().max(1) as f64
    }
}

/// Checks that `geometry` suits truth layers.
pub fn check_geometry(geometry: &GridGeometry) -> Result<(), TruthError> {
    let cell = geometry.cell_size_m;
    if !(cell.is_finite() && (MIN_CELL_M..=MAX_CELL_M).contains(&cell)) {
        return Err(TruthError::CellSize(cell));
    }
    let (rows, cols) = (geometry.rows, geometry.cols);
    if rows == 0 || cols == 0 || rows > MAX_SIDE || cols > MAX_SIDE {
        return Err(TruthError::Extent { rows, cols });
    }
    if !(geometry.origin_east_m.is_finite() && geometry.origin_north_m.is_finite()) {
        return Err(TruthError::Origin(
            geometry.origin_east_m,
            geometry.origin_north_m,
        ));
    }
    Ok(())
}

/// Renders the truth layers of `terrain` on `geometry`.
pub fn render(terrain: &Terrain, geometry: &GridGeometry) -> Result<TruthLayers, TruthError> {
    check_geometry(geometry)?;
    let n = geometry.rows * geometry.cols;
    let mut elevation_m = Vec::with_capacity(n);
    let mut rock_height_m = Vec::with_capacity(n);
    let mut slope_rad = Vec::with_capacity(n);
    let mut scratch = RowScratch::default();
    let (east0, _) = geometry.cell_centre(0, 0);
    for row in 0..geometry.rows {
        let (_, north) = geometry.cell_centre(row, 0);
        terrain.sample_row(
            east0,
            north,
            geometry.cell_size_m,
            geometry.cols,
            &mut scratch,
            |_, s| {
                elevation_m.push(s.elevation_m as f32);
                rock_height_m.push(s.rock_height_m as f32);
                slope_rad.push(s.slope_rad() as f32);
            },
        );
    }
    Ok(TruthLayers {
        geometry: *geometry,
        elevation_m,
        rock_height_m,
        slope_rad,
    })
}

#[cfg(test)]
#[allow(clippy::panic, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use crate::rocks::RockParams;
    use crate::terrain::TerrainParams;

    fn grid(cell: f64, side: usize) -> GridGeometry {
        GridGeometry::centred(10.0, -20.0, cell, side, side).unwrap()
    }

    #[test]
    fn same_seed_same_layers_and_elevation_is_the_terrains() {
        let params = TerrainParams::landing_site();
        let g = grid(0.5, 96);
        let a = render(&Terrain::new(3, params.clone()), &g).unwrap();
        let b = render(&Terrain::new(3, params.clone()), &g).unwrap();
        let c = render(&Terrain::new(4, params), &g).unwrap();
        assert_eq!(a, b);
        assert_ne!(a.elevation_m, c.elevation_m);
        let t = Terrain::new(3, TerrainParams::landing_site());
        for (row, col) in [(0, 0), (0, 95), (95, 0), (40, 61)] {
            let (e, n) = g.cell_centre(row, col);
            let i = g.index(row, col);
            assert!((f64::from(a.elevation_m[i]) - t.elevation_m(e, n)).abs() < 1e-5);
            assert_eq!(a.rock_height_m[i], t.rock_height_m(e, n) as f32);
            let slope = t.sample(e, n).slope_rad();
            assert!((f64::from(a.slope_rad[i]) - slope).abs() < 1e-6);
        }
        // Row 0 is the north edge.
        let (_, n0) = g.cell_centre(0, 0);
        let (_, n1) = g.cell_centre(1, 0);
        assert!(n0 > n1);
    }

    #[test]
    fn rejects_bad_grids_naming_the_field() {
        let t = Terrain::new(1, TerrainParams::default());
        for (g, field) in [
            (
                GridGeometry {
                    cell_size_m: 0.01,
                    ..grid(1.0, 8)
                },
                "cell_size_m",
            ),
            (
                GridGeometry {
                    cell_size_m: 11.0,
                    ..grid(1.0, 8)
                },
                "cell_size_m",
            ),
            (
                GridGeometry {
                    cell_size_m: f64::NAN,
                    ..grid(1.0, 8)
                },
                "cell_size_m",
            ),
            (
                GridGeometry {
                    rows: 4097,
                    ..grid(1.0, 8)
                },
                "rows",
            ),
            (
                GridGeometry {
                    cols: 0,
                    ..grid(1.0, 8)
                },
                "cols",
            ),
            (
                GridGeometry {
                    origin_east_m: f64::INFINITY,
                    ..grid(1.0, 8)
                },
                "origin_east_m",
            ),
        ] {
            let err = render(&t, &g).unwrap_err();
            assert!(err.to_string().contains(field), "{err}");
        }
    }

    /// On a smooth, rock-free area the analytic slope agrees with a central-difference slope
    /// of the truth elevation (to the f32 rounding and the curvature over one cell); crater
    /// crests are creases where no difference agrees, so the check is on the median and the
    /// 95th percentile.
    #[test]
    fn slope_agrees_with_finite_differences_of_the_elevation() {
        let t = Terrain::new(
            5,
            TerrainParams {
                half_extent_m: 60.0,
                crater_count: 12,
                crater_diameter_min_m: 8.0,
                crater_diameter_max_m: 40.0,
                regional_slope_deg: 3.0,
                regional_slope_azimuth_deg: 120.0,
                ..TerrainParams::default()
            },
        );
        let cell = 0.2;
        let g = GridGeometry::centred(0.0, 0.0, cell, 300, 300).unwrap();
        let layers = render(&t, &g).unwrap();
        let mut errors = Vec::new();
        for row in 1..g.rows - 1 {
            for col in 1..g.cols - 1 {
                let at = |r: usize, c: usize| f64::from(layers.elevation_m[g.index(r, c)]);
                let de = (at(row, col + 1) - at(row, col - 1)) / (2.0 * cell);
                // Row index grows southward.
                let dn = (at(row - 1, col) - at(row + 1, col)) / (2.0 * cell);
                let fd = de.hypot(dn).atan();
                let truth = f64::from(layers.slope_rad[g.index(row, col)]);
                errors.push((fd - truth).abs());
            }
        }
        errors.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        let p95 = errors[errors.len() * 95 / 100];
        println!(
            "slope vs finite differences: median |err| {median:.2e} rad, 95th percentile {p95:.2e}"
        );
        assert!(median < 1e-3, "{median}");
        assert!(p95 < 5e-3, "{p95}");
        let max_slope = layers.slope_rad.iter().fold(0.0f32, |a, &b| a.max(b));
        assert!(max_slope > 0.3, "the area is not flat: {max_slope}");
    }

    #[test]
    fn rock_layer_marks_the_rocks() {
        let t = Terrain::new(
            2,
            TerrainParams {
                half_extent_m: 30.0,
                crater_count: 0,
                rocks: Some(RockParams {
                    abundance_k: 0.2,
                    ..RockParams::default()
                }),
                ..TerrainParams::default()
            },
        );
        let layers = render(&t, &grid(0.05, 400)).unwrap();
        // F(D_min) of the area is covered (less overlaps) by rocks.
        let f = RockParams {
            abundance_k: 0.2,
            ..RockParams::default()
        }
        .cumulative_area_fraction(0.1);
        let got = layers.rock_cover_fraction();
        assert!(got > 0.5 * f && got < 1.1 * f, "{got} vs {f}");
        let i = layers.rock_height_m.iter().position(|&h| h > 0.0).unwrap();
        assert!(layers.is_rock(i) && !layers.is_rock(usize::MAX));
    }

    /// `cargo test -p pinpoint-sim --release truth_timing -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn truth_timing() {
        for (name, params) in [
            ("default", TerrainParams::default()),
            ("landing_site", TerrainParams::landing_site()),
        ] {
            let t0 = std::time::Instant::now();
            let t = Terrain::new(1, params);
            let build = t0.elapsed();
            for cell in [0.78, 0.1] {
                let g = GridGeometry::centred(0.0, 0.0, cell, 1024, 1024).unwrap();
                let t1 = std::time::Instant::now();
                let layers = render(&t, &g).unwrap();
                let dt = t1.elapsed();
                println!(
                    "{name}: build {build:?} ({} craters, {} rocks); 1024^2 truth at {cell} m: {dt:?} ({:.0} ns/cell, rock cover {:.4})",
                    t.craters().len(),
                    t.rocks().len(),
                    dt.as_nanos() as f64 / (1024.0 * 1024.0),
                    layers.rock_cover_fraction()
                );
            }
        }
    }
}
