//! Horn 3x3 slope and gradient of a DEM, as `gdaldem slope` computes them (default options:
//! Horn's method, scale 1, degrees, no `-compute_edges`).
//!
//! With the 3x3 window around a cell (row 0 north, so `a b c` is the northern row)
//!
//! ```text
//! a b c
//! d e f
//! g h i
//! ```
//!
//! and square cells of side `s`:
//!
//! - `dz/dx` (east)  = ((c + 2f + i) − (a + 2d + g)) / (8 s)
//! - `dz/dy` (north) = ((a + 2b + c) − (g + 2h + i)) / (8 s)
//! - slope = atan(√(dz/dx² + dz/dy²)), in degrees.
//!
//! `gdaldem` writes `dz/dy` with the opposite sign (its y runs south, down the rows); the slope
//! does not depend on it. Everything is computed in f64 and stored as f32.
//!
//! GDAL (3.6 at least) adds Horn's window sums in f32, so `gdaldem slope` carries its own
//! rounding error: on a DEM far from 0 m it reaches a few thousandths of a degree (0.0019° on
//! the aristarchus_imp DEM, elevations near −1400 m on 4.8 m cells), while this module matches
//! an independent f64 Horn to the f32 output's last bit. scripts/compare_slope_gdaldem.py
//! measures both.
//!
//! A cell is NaN (unknown) where any of the 9 cells of its window is NaN or infinite (gdaldem
//! writes nodata there), and on the one-cell border of the grid (gdaldem without
//! `-compute_edges` writes nodata there too).
//!
//! # Speed
//!
//! One pass over the grid, a row at a time on three row slices; no allocation but the output
//! and three f64 rows of scratch. Horn's sums are separable, so each row first gets its column
//! sums (see `ColumnSums`), then each window takes three of them. The inner loops have no
//! branch: the window's unknown cells are detected arithmetically (`0 · x` is 0 for a finite
//! `x` and NaN otherwise) and the arctangent is a branch-free polynomial with one division
//! (`atan_non_negative`), so the compiler vectorises them.

// Indices in the kernels are in range: the buffers are checked to hold rows * cols values with
// rows, cols ≥ 3 before any is read; rows are taken only for `1..rows − 1`, and every slice a
// loop indexes is first cut to exactly the loop's length (cols, or n = cols − 2), which also
// lets the compiler drop the bounds checks.
#![allow(clippy::indexing_slicing)]

use std::f64::consts::FRAC_PI_4;

use crate::terrain::GridGeometry;

/// Why a slope or gradient cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SlopeError {
    /// The elevation buffer does not hold one value per cell.
    #[error(
        "elevation_m has {got} values, but the {rows} x {cols} grid needs rows * cols = {expected}"
    )]
    LengthMismatch {
        got: usize,
        expected: usize,
        rows: usize,
        cols: usize,
    },
    /// An output buffer handed to an `_into` function does not hold one value per cell.
    #[error("{name} has {got} values, but the {rows} x {cols} grid needs rows * cols = {expected}")]
    OutputLength {
        name: &'static str,
        got: usize,
        expected: usize,
        rows: usize,
        cols: usize,
    },
    /// Horn's window needs a cell on every side: a grid under 3 x 3 has no interior cell.
    #[error("the grid is {rows} x {cols} cells; Horn's 3x3 slope needs at least 3 x 3")]
    TooSmall { rows: usize, cols: usize },
    /// The geometry's cell size is not a positive finite length.
    #[error("cell_size_m must be finite and > 0, got {0}")]
    BadCellSize(f64),
}

/// Horn slope of `elevation_m` (row-major, `geometry.rows * geometry.cols` values, metres), in
/// degrees from horizontal; NaN where unknown and on the border. See the module docs.
pub fn horn_slope_deg(
    elevation_m: &[f32],
    geometry: &GridGeometry,
) -> Result<Vec<f32>, SlopeError> {
    let mut slope_deg = vec![f32::NAN; elevation_m.len()];
    horn_slope_deg_into(elevation_m, geometry, &mut slope_deg)?;
    Ok(slope_deg)
}

/// [`horn_slope_deg`] into a caller's buffer (`geometry.rows * geometry.cols` values, every one
/// written), for per-frame loops that keep their buffers.
pub fn horn_slope_deg_into(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    slope_deg: &mut [f32],
) -> Result<(), SlopeError> {
    let cols = checked_shape(elevation_m, geometry)?;
    check_output("slope_deg", slope_deg, geometry)?;
    crate::simd::widest(HornSlope {
        elevation_m,
        geometry,
        slope_deg,
        cols,
    });
    Ok(())
}

/// [`horn_slope_deg_into`] on checked input, run with the widest vectors ([`crate::simd`]).
struct HornSlope<'a> {
    elevation_m: &'a [f32],
    geometry: &'a GridGeometry,
    slope_deg: &'a mut [f32],
    cols: usize,
}

impl crate::simd::Kernel for HornSlope<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        horn_slope_kernel(self.elevation_m, self.geometry, self.slope_deg, self.cols);
    }
}

#[inline(always)]
fn horn_slope_kernel(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    slope_deg: &mut [f32],
    cols: usize,
) {
    let inv_8s = 1.0 / (8.0 * geometry.cell_size_m);
    let n = cols - 2;
    let rows = geometry.rows;
    set_border_nan(slope_deg, rows, cols);
    let mut columns = ColumnSums::new(cols);
    let mut tan_sq = vec![0.0; n];
    for row in 1..rows - 1 {
        let (v0, v1, v2, d0, d1, d2) = columns.of_row(elevation_m, cols, row);
        // Two simple loops rather than one: the compiler schedules each better.
        let tan_sq = &mut tan_sq[..n];
        for j in 0..n {
            let w = Window::new(v0[j], v1[j], v2[j], d0[j], d1[j], d2[j]);
            let (dx, dy) = (w.east * inv_8s, w.south * inv_8s);
            // Capped so that an absurdly small cell size cannot make it infinite (the slope
            // is then 90° to within 1e-150 rad); `unknown` is added after the cap.
            tan_sq[j] = (dx * dx + dy * dy).min(MAX_TAN_SQ) + w.unknown;
        }
        let out = &mut slope_deg[row * cols + 1..row * cols + 1 + n];
        // Four cells at a time: two independent vectors in flight (a few % faster).
        let mut out4 = out.chunks_exact_mut(4);
        let mut tan_sq4 = tan_sq.chunks_exact(4);
        for (o, t) in (&mut out4).zip(&mut tan_sq4) {
            let (o, t) = (&mut o[..4], &t[..4]);
            for i in 0..4 {
                o[i] = slope_deg_of(t[i]);
            }
        }
        for (o, t) in out4.into_remainder().iter_mut().zip(tan_sq4.remainder()) {
            *o = slope_deg_of(*t);
        }
    }
}

/// Horn gradient of `elevation_m`: (`dz/dx` east, `dz/dy` north), dimensionless (m per m),
/// NaN where unknown and on the border. `atan(hypot(dz/dx, dz/dy))` is [`horn_slope_deg`] (in
/// radians); the downhill direction is `(−dz/dx, −dz/dy)`.
pub fn horn_gradient(
    elevation_m: &[f32],
    geometry: &GridGeometry,
) -> Result<(Vec<f32>, Vec<f32>), SlopeError> {
    let mut dz_dx_east = vec![f32::NAN; elevation_m.len()];
    let mut dz_dy_north = vec![f32::NAN; elevation_m.len()];
    horn_gradient_into(elevation_m, geometry, &mut dz_dx_east, &mut dz_dy_north)?;
    Ok((dz_dx_east, dz_dy_north))
}

/// [`horn_gradient`] into a caller's buffers (each `geometry.rows * geometry.cols` values,
/// every one written).
pub fn horn_gradient_into(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    dz_dx_east: &mut [f32],
    dz_dy_north: &mut [f32],
) -> Result<(), SlopeError> {
    let cols = checked_shape(elevation_m, geometry)?;
    check_output("dz_dx_east", dz_dx_east, geometry)?;
    check_output("dz_dy_north", dz_dy_north, geometry)?;
    let inv_8s = 1.0 / (8.0 * geometry.cell_size_m);
    let n = cols - 2;
    let rows = geometry.rows;
    set_border_nan(dz_dx_east, rows, cols);
    set_border_nan(dz_dy_north, rows, cols);
    let mut columns = ColumnSums::new(cols);
    for row in 1..rows - 1 {
        let (v0, v1, v2, d0, d1, d2) = columns.of_row(elevation_m, cols, row);
        let out_x = &mut dz_dx_east[row * cols + 1..row * cols + 1 + n];
        let out_y = &mut dz_dy_north[row * cols + 1..row * cols + 1 + n];
        for j in 0..n {
            let w = Window::new(v0[j], v1[j], v2[j], d0[j], d1[j], d2[j]);
            out_x[j] = (w.east * inv_8s + w.unknown) as f32;
            out_y[j] = (-w.south * inv_8s + w.unknown) as f32;
        }
    }
    Ok(())
}

/// The column sums of the three rows around one grid row, in f64: for column j,
/// `v[j]` = top + 2 mid + bottom and `d[j]` = bottom − top. Horn's sums are separable:
/// (c + 2f + i) − (a + 2d + g) = v[j + 2] − v[j] and (g + 2h + i) − (a + 2b + c) =
/// d[j] + 2 d[j + 1] + d[j + 2] for the window centred on column j + 1. Both are exact in f64
/// for f32 elevations (f64 holds such sums without rounding), so this equals summing each
/// window directly, with a third of the work.
struct ColumnSums {
    v: Vec<f64>,
    d: Vec<f64>,
}

/// The six column-sum slices of a row: v[j], v[j+1], v[j+2], d[j], d[j+1], d[j+2] for j in
/// 0..cols − 2.
type ColumnSlices<'a> = (
    &'a [f64],
    &'a [f64],
    &'a [f64],
    &'a [f64],
    &'a [f64],
    &'a [f64],
);

impl ColumnSums {
    fn new(cols: usize) -> Self {
        ColumnSums {
            v: vec![0.0; cols],
            d: vec![0.0; cols],
        }
    }

    /// Fills the sums for grid row `row` (1 ..= rows − 2) and returns them as six slices of
    /// cols − 2 values, shifted by 0, 1 and 2 columns.
    #[inline(always)]
    fn of_row<'a>(&'a mut self, input: &[f32], cols: usize, row: usize) -> ColumnSlices<'a> {
        let (top, mid, bottom) = window_rows(input, cols, row);
        let (top, mid, bottom) = (&top[..cols], &mid[..cols], &bottom[..cols]);
        let (v, d) = (&mut self.v[..cols], &mut self.d[..cols]);
        for j in 0..cols {
            let (t, m, b) = (f64::from(top[j]), f64::from(mid[j]), f64::from(bottom[j]));
            v[j] = t + 2.0 * m + b;
            d[j] = b - t;
        }
        let n = cols - 2;
        let (v, d) = (&self.v[..cols], &self.d[..cols]);
        (
            &v[..n],
            &v[1..n + 1],
            &v[2..n + 2],
            &d[..n],
            &d[1..n + 1],
            &d[2..n + 2],
        )
    }
}

/// Horn's two weighted differences of a window, in f64, and whether it is known.
struct Window {
    /// (c + 2f + i) − (a + 2d + g): 8 s dz/dx.
    east: f64,
    /// (g + 2h + i) − (a + 2b + c): −8 s dz/dy (gdaldem's y, down the rows).
    south: f64,
    /// 0 when every cell of the window is finite, NaN otherwise: adding it to a result makes
    /// that result unknown without a branch.
    unknown: f64,
}

impl Window {
    /// From the column sums (see [`ColumnSums`]) of the window's west, centre and east
    /// columns.
    #[inline(always)]
    fn new(
        v_west: f64,
        v_centre: f64,
        v_east: f64,
        d_west: f64,
        d_centre: f64,
        d_east: f64,
    ) -> Self {
        let east = v_east - v_west;
        let south = d_west + 2.0 * d_centre + d_east;
        // A NaN cell makes its column's v NaN, an infinite one makes it infinite or NaN, and
        // 0 · x is NaN for both (and ±0 for a finite x): the west and east columns reach
        // `east`, the centre column is checked directly.
        let unknown = 0.0 * v_centre + 0.0 * east;
        Window {
            east,
            south,
            unknown,
        }
    }
}

/// Checks the shape and cell size; returns the column count.
fn checked_shape(elevation_m: &[f32], geometry: &GridGeometry) -> Result<usize, SlopeError> {
    let (rows, cols) = (geometry.rows, geometry.cols);
    let expected = rows.saturating_mul(cols);
    if elevation_m.len() != expected {
        return Err(SlopeError::LengthMismatch {
            got: elevation_m.len(),
            expected,
            rows,
            cols,
        });
    }
    if rows < 3 || cols < 3 {
        return Err(SlopeError::TooSmall { rows, cols });
    }
    let cell = geometry.cell_size_m;
    // (A subnormal cell size would make 1 / (8 s) infinite.)
    if !(cell.is_finite() && cell > 0.0 && (1.0 / (8.0 * cell)).is_finite()) {
        return Err(SlopeError::BadCellSize(cell));
    }
    Ok(cols)
}

fn check_output(
    name: &'static str,
    out: &[f32],
    geometry: &GridGeometry,
) -> Result<(), SlopeError> {
    let expected = geometry.rows.saturating_mul(geometry.cols);
    if out.len() == expected {
        Ok(())
    } else {
        Err(SlopeError::OutputLength {
            name,
            got: out.len(),
            expected,
            rows: geometry.rows,
            cols: geometry.cols,
        })
    }
}

/// Sets the first and last row and column of a rows x cols buffer to NaN.
fn set_border_nan(out: &mut [f32], rows: usize, cols: usize) {
    out[..cols].fill(f32::NAN);
    out[(rows - 1) * cols..].fill(f32::NAN);
    for row in 1..rows - 1 {
        out[row * cols] = f32::NAN;
        out[row * cols + cols - 1] = f32::NAN;
    }
}

/// Rows `row − 1`, `row` and `row + 1` of a buffer of `cols`-long rows.
#[inline(always)]
fn window_rows(input: &[f32], cols: usize, row: usize) -> (&[f32], &[f32], &[f32]) {
    (
        &input[(row - 1) * cols..row * cols],
        &input[row * cols..(row + 1) * cols],
        &input[(row + 1) * cols..(row + 2) * cols],
    )
}

/// The slope in degrees of a cell whose gradient has squared length `tan_sq`.
#[inline(always)]
fn slope_deg_of(tan_sq: f64) -> f32 {
    atan_non_negative(tan_sq.sqrt()).to_degrees() as f32
}

/// Largest squared gradient passed on to the arctangent.
const MAX_TAN_SQ: f64 = 1e300;

/// tan(π/8) and tan(3π/8): where the range reduction changes.
const TAN_PI_8: f64 = 0.414_213_562_373_095_03;
const TAN_3PI_8: f64 = 2.414_213_562_373_095;

/// atan(u) / u as a polynomial in z = u², |u| ≤ tan(π/8): a degree-8 Chebyshev fit (converted
/// to powers of z), coefficient of z⁰ first. Its error on atan is under 1e-14 rad.
const ATAN_POLY: [f64; 9] = [
    0.999_999_999_999_974,
    -0.333_333_333_308_717_23,
    0.199_999_996_131_774_8,
    -0.142_856_908_075_987_86,
    0.111_103_937_856_793_11,
    -0.090_785_002_482_481_5,
    0.075_644_457_943_506_01,
    -0.058_771_588_644_906_184,
    0.030_700_985_680_912_722,
];

/// atan(t) for finite t ≥ 0 (NaN for NaN), without a branch, so that loops calling it
/// vectorise (the standard library's `atan` is a scalar libm call). Error under 1e-14 rad,
/// far below the f32 the slope is stored in.
///
/// Range reduction with one division: t ≤ tan(π/8) is left as it is; up to tan(3π/8),
/// atan(t) = π/4 + atan((t − 1)/(t + 1)); beyond, atan(t) = π/2 + atan(−1/t). That is
/// u = (p t − q)/(q t + p) with (p, q) = (1, 0), (1, 1), (0, 1), and each range leaves
/// |u| ≤ tan(π/8) for the polynomial, evaluated by Estrin's scheme (a shorter dependency chain
/// than Horner's). The ranges are chosen with 0/1 factors rather than `if`, which the compiler
/// may turn into a branch and then not vectorise.
#[inline(always)]
pub(crate) fn atan_non_negative(t: f64) -> f64 {
    let q = f64::from(u8::from(t > TAN_PI_8));
    let big = f64::from(u8::from(t > TAN_3PI_8));
    let p = 1.0 - big;
    let u = (p * t - q) / (q * t + p);
    let base = FRAC_PI_4 * (q + big);
    let c = ATAN_POLY;
    let z = u * u;
    let z2 = z * z;
    let z4 = z2 * z2;
    let low = (c[0] + c[1] * z) + (c[2] + c[3] * z) * z2;
    let high = (c[4] + c[5] * z) + (c[6] + c[7] * z) * z2;
    let poly = low + high * z4 + c[8] * (z4 * z4);
    base + u * poly
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(rows: usize, cols: usize, cell: f64) -> GridGeometry {
        GridGeometry::new(1000.0, 2000.0, cell, rows, cols).unwrap_or_else(|e| panic!("{e}"))
    }

    /// z = p east + q north at the cell centres (relative to the grid's corner).
    fn plane(g: &GridGeometry, p: f64, q: f64) -> Vec<f32> {
        let mut z = Vec::with_capacity(g.len());
        for row in 0..g.rows {
            for col in 0..g.cols {
                let (east, north) = g.cell_centre(row, col);
                let (east, north) = (east - g.origin_east_m, north - g.origin_north_m);
                z.push((p * east + q * north) as f32);
            }
        }
        z
    }

    fn is_border(g: &GridGeometry, k: usize) -> bool {
        let (row, col) = (k / g.cols, k % g.cols);
        row == 0 || col == 0 || row == g.rows - 1 || col == g.cols - 1
    }

    /// Straightforward Horn slope with the standard library's atan, for comparison.
    fn reference_slope_deg(z: &[f32], g: &GridGeometry) -> Vec<f32> {
        let at = |r: usize, c: usize| f64::from(z[r * g.cols + c]);
        let mut out = vec![f32::NAN; g.len()];
        for r in 1..g.rows - 1 {
            for c in 1..g.cols - 1 {
                let window = [r - 1, r, r + 1].map(|rr| [c - 1, c, c + 1].map(|cc| at(rr, cc)));
                if window.iter().flatten().any(|v| !v.is_finite()) {
                    continue;
                }
                let [[a, b, cc], [d, _, f], [gg, h, i]] = window;
                let dx = ((cc + 2.0 * f + i) - (a + 2.0 * d + gg)) / (8.0 * g.cell_size_m);
                let dy = ((gg + 2.0 * h + i) - (a + 2.0 * b + cc)) / (8.0 * g.cell_size_m);
                out[r * g.cols + c] = (dx * dx + dy * dy).sqrt().atan().to_degrees() as f32;
            }
        }
        out
    }

    #[test]
    fn atan_matches_the_standard_library() {
        let mut worst: f64 = 0.0;
        for k in 0..=200_000 {
            // 0 .. 1e6, dense near 0 and 1.
            let t = 1e-6 * f64::from(k).powi(2) / 40.0;
            worst = worst.max((atan_non_negative(t) - t.atan()).abs());
        }
        let edges = [TAN_PI_8, TAN_3PI_8].map(|e| [e.next_down(), e, e.next_up()]);
        let others = [0.0, 1.0, 1.0 + 1e-15, 1e300, MAX_TAN_SQ.sqrt(), f64::MAX];
        for t in edges.into_iter().flatten().chain(others) {
            worst = worst.max((atan_non_negative(t) - t.atan()).abs());
        }
        assert!(worst < 1e-14, "worst error {worst:e} rad");
        assert!(atan_non_negative(f64::NAN).is_nan());
    }

    #[test]
    fn a_plane_has_its_slope_at_every_azimuth() {
        let g = grid(7, 9, 2.5);
        for slope_deg in [0.0, 0.5, 5.0, 30.0, 45.0, 60.0, 85.0] {
            for azimuth_deg in [0.0, 30.0, 45.0, 90.0, 135.0, 200.0, 270.0, 315.0] {
                // Uphill towards azimuth (clockwise from north).
                let tan = f64::tan(f64::to_radians(slope_deg));
                let az = f64::to_radians(azimuth_deg);
                let (p, q) = (tan * az.sin(), tan * az.cos());
                let z = plane(&g, p, q);
                let s = horn_slope_deg(&z, &g).unwrap_or_else(|e| panic!("{e}"));
                let (gx, gy) = horn_gradient(&z, &g).unwrap_or_else(|e| panic!("{e}"));
                for k in 0..g.len() {
                    if is_border(&g, k) {
                        assert!(s[k].is_nan() && gx[k].is_nan() && gy[k].is_nan());
                        continue;
                    }
                    let err = (f64::from(s[k]) - slope_deg).abs();
                    assert!(
                        err < 1e-4,
                        "slope {slope_deg} az {azimuth_deg}: cell {k} has {} deg",
                        s[k]
                    );
                    let tol = 1e-5 * (1.0 + tan);
                    assert!((f64::from(gx[k]) - p).abs() < tol, "dz/dx {} vs {p}", gx[k]);
                    assert!((f64::from(gy[k]) - q).abs() < tol, "dz/dy {} vs {q}", gy[k]);
                }
            }
        }
    }

    #[test]
    fn rising_north_is_a_positive_north_gradient() {
        let g = grid(5, 5, 1.0);
        // Row 0 (north) is highest.
        let z: Vec<f32> = (0..25).map(|k| (4 - k / 5) as f32).collect();
        let (gx, gy) = horn_gradient(&z, &g).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(gy[12], 1.0);
        assert_eq!(gx[12], 0.0);
        // Column 4 (east) is highest.
        let z: Vec<f32> = (0..25).map(|k| (2 * (k % 5)) as f32).collect();
        let (gx, gy) = horn_gradient(&z, &g).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((gx[12], gy[12]), (2.0, 0.0));
    }

    #[test]
    fn matches_a_straightforward_horn_on_a_rough_surface() {
        let g = grid(40, 53, 0.7);
        let z: Vec<f32> = (0..g.len())
            .map(|k| {
                let (r, c) = ((k / g.cols) as f64, (k % g.cols) as f64);
                (3.0 * (0.31 * r).sin() * (0.17 * c).cos() + 0.4 * (1.7 * r + 2.3 * c).sin()) as f32
            })
            .collect();
        let ours = horn_slope_deg(&z, &g).unwrap_or_else(|e| panic!("{e}"));
        let reference = reference_slope_deg(&z, &g);
        for (k, (a, b)) in ours.iter().zip(&reference).enumerate() {
            assert!(
                (a.is_nan() && b.is_nan()) || (a - b).abs() <= 1e-5,
                "cell {k}: {a} vs {b}"
            );
        }
    }

    #[test]
    fn an_unknown_cell_makes_its_window_unknown() {
        let g = grid(7, 9, 1.0);
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut z = plane(&g, 0.3, -0.2);
            let (r0, c0) = (3, 4);
            z[r0 * g.cols + c0] = bad;
            let s = horn_slope_deg(&z, &g).unwrap_or_else(|e| panic!("{e}"));
            let (gx, gy) = horn_gradient(&z, &g).unwrap_or_else(|e| panic!("{e}"));
            for k in 0..g.len() {
                let (r, c) = (k / g.cols, k % g.cols);
                let near = r.abs_diff(r0) <= 1 && c.abs_diff(c0) <= 1;
                let unknown = near || is_border(&g, k);
                assert_eq!(
                    s[k].is_nan(),
                    unknown,
                    "{bad}: slope at ({r}, {c}) = {}",
                    s[k]
                );
                assert_eq!(gx[k].is_nan(), unknown, "{bad}: dz/dx at ({r}, {c})");
                assert_eq!(gy[k].is_nan(), unknown, "{bad}: dz/dy at ({r}, {c})");
            }
        }
        // A NaN on a cell that dz/dx does not weigh (north of the centre) still makes it unknown.
        let mut z = plane(&g, 0.3, -0.2);
        z[2 * g.cols + 4] = f32::NAN;
        let (gx, _) = horn_gradient(&z, &g).unwrap_or_else(|e| panic!("{e}"));
        assert!(gx[3 * g.cols + 4].is_nan());
    }

    #[test]
    fn only_the_interior_of_a_3x3_grid_is_known() {
        let g = grid(3, 3, 1.0);
        let s = horn_slope_deg(&plane(&g, 1.0, 0.0), &g).unwrap_or_else(|e| panic!("{e}"));
        for (k, v) in s.iter().enumerate() {
            assert_eq!(v.is_nan(), k != 4, "cell {k}: {v}");
        }
        assert!((s[4] - 45.0).abs() < 1e-4);
    }

    #[test]
    fn into_overwrites_every_cell() {
        let g = grid(4, 5, 1.0);
        let mut out = vec![123.0; g.len()];
        horn_slope_deg_into(&plane(&g, 0.0, 0.0), &g, &mut out).unwrap_or_else(|e| panic!("{e}"));
        for (k, v) in out.iter().enumerate() {
            if is_border(&g, k) {
                assert!(v.is_nan());
            } else {
                assert_eq!(*v, 0.0);
            }
        }
    }

    #[test]
    fn bad_shapes_are_errors_that_say_why() {
        let g = grid(4, 5, 1.0);
        let err = horn_slope_deg(&[0.0; 19], &g).err();
        assert_eq!(
            err,
            Some(SlopeError::LengthMismatch {
                got: 19,
                expected: 20,
                rows: 4,
                cols: 5
            })
        );
        let message = err.map(|e| e.to_string()).unwrap_or_default();
        assert!(
            message.contains("19") && message.contains("20") && message.contains("4 x 5"),
            "{message}"
        );
        let small = grid(2, 5, 1.0);
        assert_eq!(
            horn_gradient(&[0.0; 10], &small).err(),
            Some(SlopeError::TooSmall { rows: 2, cols: 5 })
        );
        let narrow = grid(8, 2, 1.0);
        let message = horn_slope_deg(&[0.0; 16], &narrow)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            message.contains("8 x 2") && message.contains("3 x 3"),
            "{message}"
        );
        let mut bad_cell = g;
        bad_cell.cell_size_m = f64::NAN;
        assert!(matches!(
            horn_slope_deg(&[0.0; 20], &bad_cell),
            Err(SlopeError::BadCellSize(c)) if c.is_nan()
        ));
        bad_cell.cell_size_m = 1e-310;
        assert_eq!(
            horn_slope_deg(&[0.0; 20], &bad_cell).err(),
            Some(SlopeError::BadCellSize(1e-310))
        );
        let mut short = vec![0.0; 3];
        assert_eq!(
            horn_slope_deg_into(&[0.0; 20], &g, &mut short).err(),
            Some(SlopeError::OutputLength {
                name: "slope_deg",
                got: 3,
                expected: 20,
                rows: 4,
                cols: 5
            })
        );
        let mut huge = g;
        huge.rows = usize::MAX;
        assert!(matches!(
            horn_slope_deg(&[0.0; 20], &huge),
            Err(SlopeError::LengthMismatch { .. })
        ));
    }
}
