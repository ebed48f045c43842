//! Per-cell fits over a disc footprint: the least-squares plane (tilt), the residuals from it
//! (RMS and maximum: roughness; the maximum under the body: clearance) and an isotropic
//! quadratic term (curvature).
//!
//! # The fit
//!
//! For a centre cell, the footprint holds the cells whose centres lie within the radius
//! (`Disc`). Over a full, symmetric disc the regressors 1, dx, dy and q = dx² + dy² − mean(q)
//! are orthogonal, so the least-squares coefficients are plain moments:
//! plane value at the centre = Σz/n, gradient = (Σz·dx, Σz·dy)/Σdx², and the quadratic
//! coefficient e = Σz·q/Σq² (z ≈ … + e·(dx² + dy²); the mean curvature is 2e, 1/m, > 0 in a
//! bowl). The residual sum of squares of the plane is Σz² − n·c² − Σdx²·(gx² + gy²).
//!
//! The moments come from per-row prefix sums of z, z·col, z·col², z² and of the unknown cells:
//! a disc is a stack of row chords, so each centre costs O(radius) additions, and the loops run
//! along whole rows of centres (vectorised). The maximum residual has no such shortcut: it is a
//! direct pass over the disc for every centre, again along rows of centres so that it
//! vectorises, O(N·radius²).
//!
//! A footprint with any unknown (NaN) cell, or one that leaves the grid, is unknown: every
//! layer is NaN there.

// Every index below is a cell of the grid or of a prefix row (cols + 1 entries) inside the
// ranges the disc's reach leaves valid; none comes from input values.
#![allow(clippy::indexing_slicing)]

use crate::terrain::GridGeometry;

/// A disc of cells around a centre: the chords (row offset, half-width), north row first.
#[derive(Debug, Clone, PartialEq)]
pub struct Disc {
    chords: Vec<(isize, usize)>,
    reach: usize,
    count: usize,
}

impl Disc {
    /// The cells whose centres lie within `radius_cells` of the centre cell's centre.
    pub fn new(radius_cells: f64) -> Disc {
        let r = radius_cells.max(0.0) + 1e-9;
        let reach = r.floor() as usize;
        let mut chords = Vec::with_capacity(2 * reach + 1);
        let mut count = 0;
        for dy in -(reach as isize)..=(reach as isize) {
            let half = (r * r - (dy * dy) as f64).max(0.0).sqrt().floor() as usize;
            chords.push((dy, half));
            count += 2 * half + 1;
        }
        Disc {
            chords,
            reach,
            count,
        }
    }

    /// Row offset and half-width of each chord.
    pub fn chords(&self) -> &[(isize, usize)] {
        &self.chords
    }

    /// How far the disc reaches from its centre, cells.
    pub fn reach(&self) -> usize {
        self.reach
    }

    /// Number of cells.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Σ dx² over the disc (= Σ dy²), cells².
    pub fn sum_dx2(&self) -> f64 {
        self.chords
            .iter()
            .map(|&(_, w)| {
                let w = w as f64;
                w * (w + 1.0) * (2.0 * w + 1.0) / 3.0
            })
            .sum()
    }

    /// Σ q² with q = dx² + dy² − mean(dx² + dy²), cells⁴.
    fn sum_q2(&self) -> f64 {
        let mut s1 = 0.0;
        let mut s2 = 0.0;
        for &(dy, w) in &self.chords {
            for dx in -(w as isize)..=(w as isize) {
                let r2 = (dx * dx + dy * dy) as f64;
                s1 += r2;
                s2 += r2 * r2;
            }
        }
        let n = self.count as f64;
        s2 - s1 * s1 / n
    }

    /// Mean of dx² + dy² over the disc, cells².
    fn mean_r2(&self) -> f64 {
        2.0 * self.sum_dx2() / self.count as f64
    }
}

/// The fitted layers, row-major like the DEM; NaN where the footprint is unknown.
#[derive(Debug, Clone, PartialEq)]
pub struct FootprintFit {
    /// Height of the fitted plane at the centre, m.
    pub plane_m: Vec<f32>,
    /// The plane's gradient, dz/d(east) and dz/d(north), m/m.
    pub gradient_east: Vec<f32>,
    pub gradient_north: Vec<f32>,
    /// The plane's tilt from the horizontal, degrees.
    pub tilt_deg: Vec<f32>,
    /// RMS residual from the plane over the footprint, m.
    pub rms_m: Vec<f32>,
    /// Largest |residual| from the plane over the footprint, m.
    pub max_abs_residual_m: Vec<f32>,
    /// Largest residual (ground above the plane) over the inner body disc, m.
    pub body_max_residual_m: Vec<f32>,
    /// Mean curvature of the isotropic quadratic fit, 1/m (> 0: a bowl, < 0: a mound).
    pub curvature_per_m: Vec<f32>,
}

/// Why footprint layers cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FootprintError {
    #[error("the DEM has {got} values, but its grid is {rows} x {cols} = {expected}")]
    Length {
        got: usize,
        rows: usize,
        cols: usize,
        expected: usize,
    },
    #[error(
        "the footprint (radius {radius_m} m = {reach} cells) does not fit in the {rows} x {cols} map of {cell_m} m cells"
    )]
    TooLarge {
        radius_m: f64,
        reach: usize,
        rows: usize,
        cols: usize,
        cell_m: f64,
    },
    #[error("the footprint radius must be finite and > 0 m, got {0}")]
    Radius(f64),
}

/// Checks the DEM's length against its grid.
pub(crate) fn check_len(values: &[f32], geometry: &GridGeometry) -> Result<(), FootprintError> {
    let expected = geometry.rows * geometry.cols;
    if values.len() == expected {
        Ok(())
    } else {
        Err(FootprintError::Length {
            got: values.len(),
            rows: geometry.rows,
            cols: geometry.cols,
            expected,
        })
    }
}

/// The smallest fitting disc, cells: the 3 x 3 cells around the centre. A footprint smaller
/// than that on a coarse DEM is fitted over them (the DEM cannot see finer).
pub const MIN_FIT_RADIUS_CELLS: f64 = 1.5;

/// The disc of `radius_m` on `geometry` (at least [`MIN_FIT_RADIUS_CELLS`]), checked to fit.
pub(crate) fn disc_on(radius_m: f64, geometry: &GridGeometry) -> Result<Disc, FootprintError> {
    if !(radius_m.is_finite() && radius_m > 0.0) {
        return Err(FootprintError::Radius(radius_m));
    }
    let disc = Disc::new((radius_m / geometry.cell_size_m).max(MIN_FIT_RADIUS_CELLS));
    let side = 2 * disc.reach() + 1;
    if side > geometry.rows || side > geometry.cols {
        return Err(FootprintError::TooLarge {
            radius_m,
            reach: disc.reach(),
            rows: geometry.rows,
            cols: geometry.cols,
            cell_m: geometry.cell_size_m,
        });
    }
    Ok(disc)
}

/// Per-row prefix sums (cols + 1 entries a row) of the moments the fit needs.
struct Prefix {
    stride: usize,
    z: Vec<f64>,
    z_col: Vec<f64>,
    z_col2: Vec<f64>,
    z2: Vec<f64>,
    unknown: Vec<u32>,
}

impl Prefix {
    fn new(centred: &[f32], rows: usize, cols: usize) -> Prefix {
        let stride = cols + 1;
        let n = rows * stride;
        let mut p = Prefix {
            stride,
            z: vec![0.0; n],
            z_col: vec![0.0; n],
            z_col2: vec![0.0; n],
            z2: vec![0.0; n],
            unknown: vec![0; n],
        };
        for row in 0..rows {
            let src = &centred[row * cols..(row + 1) * cols];
            let base = row * stride;
            let (mut s0, mut s1, mut s2, mut sz2, mut nn) = (0.0, 0.0, 0.0, 0.0, 0u32);
            for (col, &v) in src.iter().enumerate() {
                if v.is_finite() {
                    let z = f64::from(v);
                    let c = col as f64;
                    s0 += z;
                    s1 += z * c;
                    s2 += z * c * c;
                    sz2 += z * z;
                } else {
                    nn += 1;
                }
                let at = base + col + 1;
                p.z[at] = s0;
                p.z_col[at] = s1;
                p.z_col2[at] = s2;
                p.z2[at] = sz2;
                p.unknown[at] = nn;
            }
        }
        p
    }
}

/// Fits the footprint disc of `radius_m` (and the inner body disc of `body_radius_m`) at every
/// cell of `elevation_m`.
pub fn fit(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    radius_m: f64,
    body_radius_m: f64,
) -> Result<FootprintFit, FootprintError> {
    check_len(elevation_m, geometry)?;
    let disc = disc_on(radius_m, geometry)?;
    if !(body_radius_m.is_finite() && body_radius_m >= 0.0 && body_radius_m <= radius_m) {
        return Err(FootprintError::Radius(body_radius_m));
    }
    let body = Disc::new(body_radius_m / geometry.cell_size_m);
    let (rows, cols) = (geometry.rows, geometry.cols);
    let cell = geometry.cell_size_m;
    let n = rows * cols;

    // Heights relative to their mean, so that the moments stay small.
    let (sum, known) = elevation_m
        .iter()
        .filter(|v| v.is_finite())
        .fold((0.0f64, 0usize), |(s, k), &v| (s + f64::from(v), k + 1));
    let offset = if known > 0 { sum / known as f64 } else { 0.0 };
    let centred: Vec<f32> = elevation_m
        .iter()
        .map(|&v| (f64::from(v) - offset) as f32)
        .collect();
    let prefix = Prefix::new(&centred, rows, cols);

    let nan = f32::NAN;
    let mut out = FootprintFit {
        plane_m: vec![nan; n],
        gradient_east: vec![nan; n],
        gradient_north: vec![nan; n],
        tilt_deg: vec![nan; n],
        rms_m: vec![nan; n],
        max_abs_residual_m: vec![nan; n],
        body_max_residual_m: vec![nan; n],
        curvature_per_m: vec![nan; n],
    };
    let reach = disc.reach();
    let count = disc.count() as f64;
    let sxx = disc.sum_dx2();
    let sqq = disc.sum_q2();
    let mean_r2 = disc.mean_r2();
    let (c0, c1) = (reach, cols - reach);
    let width = c1 - c0;

    // Per-centre-row scratch, over the columns c0..c1.
    let mut s0 = vec![0.0f64; width];
    let mut sx = vec![0.0f64; width];
    let mut sy = vec![0.0f64; width];
    let mut sz2 = vec![0.0f64; width];
    let mut sr2 = vec![0.0f64; width];
    let mut unknown = vec![0u32; width];
    // Plane per centre in cell units on the centred heights (f32 for the residual pass).
    let mut plane = vec![0.0f32; width];
    let mut gx = vec![0.0f32; width];
    let mut gy = vec![0.0f32; width];
    let mut base = vec![0.0f32; width];
    let mut hi = vec![0.0f32; width];
    let mut lo = vec![0.0f32; width];
    let mut body_hi = vec![0.0f32; width];

    for row in reach..rows - reach {
        s0.fill(0.0);
        sx.fill(0.0);
        sy.fill(0.0);
        sz2.fill(0.0);
        sr2.fill(0.0);
        unknown.fill(0);
        for &(dy, half) in disc.chords() {
            let rr = (row as isize + dy) as usize;
            let pb = rr * prefix.stride;
            let dn = -(dy as f64); // north offset, cells
            // Chord [c - half, c + half] for the centres c0..c1: prefix entries
            // [c0 - half, c1 - half) and [c0 + half + 1, c1 + half + 1) of the row.
            let (a, b) = (pb + c0 - half, pb + c0 + half + 1);
            fn seg(p: &[f64], a: usize, b: usize, width: usize) -> (&[f64], &[f64]) {
                (&p[a..a + width], &p[b..b + width])
            }
            let (z_lo, z_hi) = seg(&prefix.z, a, b, width);
            let (c1_lo, c1_hi) = seg(&prefix.z_col, a, b, width);
            let (c2_lo, c2_hi) = seg(&prefix.z_col2, a, b, width);
            let (q_lo, q_hi) = seg(&prefix.z2, a, b, width);
            for (i, cf) in (c0..c1).map(|c| c as f64).enumerate() {
                let seg0 = z_hi[i] - z_lo[i];
                let seg1 = c1_hi[i] - c1_lo[i];
                let seg2 = c2_hi[i] - c2_lo[i];
                // Σ z·dx and Σ z·dx² over the chord, dx = col − c.
                let zdx = seg1 - cf * seg0;
                let zdx2 = seg2 - 2.0 * cf * seg1 + cf * cf * seg0;
                s0[i] += seg0;
                sx[i] += zdx;
                sy[i] += dn * seg0;
                sr2[i] += zdx2 + dn * dn * seg0;
                sz2[i] += q_hi[i] - q_lo[i];
            }
            let (u_lo, u_hi) = (&prefix.unknown[a..a + width], &prefix.unknown[b..b + width]);
            for ((acc, lo), hi) in unknown.iter_mut().zip(u_lo).zip(u_hi) {
                *acc += hi - lo;
            }
        }
        let mut any_known = false;
        for i in 0..width {
            let at = row * cols + c0 + i;
            if unknown[i] > 0 {
                plane[i] = f32::NAN;
                continue;
            }
            any_known = true;
            let c = s0[i] / count;
            let (ax, ay) = (sx[i] / sxx, sy[i] / sxx); // m per cell
            let e = (sr2[i] - mean_r2 * s0[i]) / sqq; // m per cell²
            let rss = (sz2[i] - count * c * c - sxx * (ax * ax + ay * ay)).max(0.0);
            let (ge, gn) = (ax / cell, ay / cell);
            plane[i] = c as f32;
            gx[i] = ax as f32;
            gy[i] = ay as f32;
            out.plane_m[at] = (c + offset) as f32;
            out.gradient_east[at] = ge as f32;
            out.gradient_north[at] = gn as f32;
            out.tilt_deg[at] = (ge.hypot(gn)).atan().to_degrees() as f32;
            out.rms_m[at] = (rss / count).sqrt() as f32;
            out.curvature_per_m[at] = (2.0 * e / (cell * cell)) as f32;
        }
        if !any_known {
            continue;
        }

        // The residual pass: for every chord cell, across the whole row of centres.
        hi.fill(f32::NEG_INFINITY);
        lo.fill(f32::INFINITY);
        body_hi.fill(f32::NEG_INFINITY);
        let body_chords = body.chords();
        let body_reach = body.reach() as isize;
        for &(dy, half) in disc.chords() {
            let rr = (row as isize + dy) as usize;
            let zrow = &centred[rr * cols..(rr + 1) * cols];
            let dn = -(dy as f32);
            for i in 0..width {
                base[i] = plane[i] + gy[i] * dn;
            }
            let body_half = if dy.abs() <= body_reach {
                body_chords
                    .get((dy + body_reach) as usize)
                    .map(|&(_, h)| h as isize)
            } else {
                None
            };
            for dx in -(half as isize)..=(half as isize) {
                let start = (c0 as isize + dx) as usize;
                let zs = &zrow[start..start + width];
                let dxf = dx as f32;
                let in_body = body_half.is_some_and(|h| dx.abs() <= h);
                // Branch-free maxima over zipped slices, so that the loop vectorises.
                let rows_iter = zs
                    .iter()
                    .zip(&base)
                    .zip(&gx)
                    .zip(hi.iter_mut().zip(lo.iter_mut()));
                if in_body {
                    for ((((&z, &b), &g), (h, l)), bh) in rows_iter.zip(body_hi.iter_mut()) {
                        let r = z - b - g * dxf;
                        *h = if r > *h { r } else { *h };
                        *l = if r < *l { r } else { *l };
                        *bh = if r > *bh { r } else { *bh };
                    }
                } else {
                    for (((&z, &b), &g), (h, l)) in rows_iter {
                        let r = z - b - g * dxf;
                        *h = if r > *h { r } else { *h };
                        *l = if r < *l { r } else { *l };
                    }
                }
            }
        }
        for i in 0..width {
            if plane[i].is_finite() {
                let at = row * cols + c0 + i;
                out.max_abs_residual_m[at] = hi[i].max(-lo[i]);
                out.body_max_residual_m[at] = body_hi[i];
            }
        }
    }
    Ok(out)
}

/// Relief (height above the footprint's least-squares plane, m) at every cell with a height:
/// from [`fit`]'s plane where the footprint is whole, and elsewhere (near the map's edge or a
/// hole) from a plane fitted directly over the known cells of the clipped footprint, when they
/// are at least a quarter of the disc; NaN otherwise. So that a rock near the edge of what is
/// known is still seen.
pub fn relief(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    radius_m: f64,
    plane_m: &[f32],
) -> Result<Vec<f32>, FootprintError> {
    check_len(elevation_m, geometry)?;
    let disc = disc_on(radius_m, geometry)?;
    let (rows, cols) = (geometry.rows, geometry.cols);
    let mut out: Vec<f32> = elevation_m
        .iter()
        .zip(plane_m)
        .map(|(&z, &p)| z - p)
        .collect();
    let need = disc.count().div_ceil(4).max(3);
    for row in 0..rows {
        for col in 0..cols {
            let i = row * cols + col;
            let zi = elevation_m[i];
            if !zi.is_finite() || plane_m.get(i).is_some_and(|p| p.is_finite()) {
                continue;
            }
            // Normal equations of z = c + a·dx + b·dy over the known cells, heights relative
            // to the centre's.
            let (mut n, mut sx, mut sy, mut sxx, mut syy, mut sxy) =
                (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0);
            let (mut sz, mut sxz, mut syz) = (0.0f64, 0.0, 0.0);
            for &(dy, half) in disc.chords() {
                let rr = row as isize + dy;
                if rr < 0 || rr >= rows as isize {
                    continue;
                }
                for dx in -(half as isize)..=(half as isize) {
                    let cc = col as isize + dx;
                    if cc < 0 || cc >= cols as isize {
                        continue;
                    }
                    let zj = elevation_m[rr as usize * cols + cc as usize];
                    if !zj.is_finite() {
                        continue;
                    }
                    let (x, y, z) = (dx as f64, -(dy as f64), f64::from(zj) - f64::from(zi));
                    n += 1.0;
                    sx += x;
                    sy += y;
                    sxx += x * x;
                    syy += y * y;
                    sxy += x * y;
                    sz += z;
                    sxz += x * z;
                    syz += y * z;
                }
            }
            if (n as usize) < need {
                continue;
            }
            let m = nalgebra::Matrix3::new(n, sx, sy, sx, sxx, sxy, sy, sxy, syy);
            let rhs = nalgebra::Vector3::new(sz, sxz, syz);
            if let Some(sol) = m.lu().solve(&rhs) {
                // The plane at the centre, relative to the centre's height: relief = −c.
                out[i] = (-sol[0]) as f32;
            }
        }
    }
    Ok(out)
}

/// The largest value within a disc of `radius_m` around every cell (NaN where the disc holds
/// an unknown cell or leaves the grid): the height a leg pad of that radius rests at.
pub fn disc_max(
    values: &[f32],
    geometry: &GridGeometry,
    radius_m: f64,
) -> Result<Vec<f32>, FootprintError> {
    check_len(values, geometry)?;
    if !(radius_m.is_finite() && radius_m > 0.0) {
        return Err(FootprintError::Radius(radius_m));
    }
    let disc = Disc::new(radius_m / geometry.cell_size_m);
    let (rows, cols) = (geometry.rows, geometry.cols);
    let reach = disc.reach();
    if 2 * reach + 1 > rows || 2 * reach + 1 > cols {
        return Err(FootprintError::TooLarge {
            radius_m,
            reach,
            rows,
            cols,
            cell_m: geometry.cell_size_m,
        });
    }
    let (c0, c1) = (reach, cols - reach);
    let width = c1 - c0;
    let mut out = vec![f32::NAN; rows * cols];
    let mut acc = vec![0.0f32; width];
    for row in reach..rows - reach {
        acc.fill(f32::NEG_INFINITY);
        for &(dy, half) in disc.chords() {
            let rr = (row as isize + dy) as usize;
            let zrow = &values[rr * cols..(rr + 1) * cols];
            for dx in -(half as isize)..=(half as isize) {
                let start = (c0 as isize + dx) as usize;
                let zs = &zrow[start..start + width];
                // NaN is sticky: once an unknown cell is seen the maximum stays NaN.
                for i in 0..width {
                    let v = zs[i];
                    acc[i] = if v > acc[i] || v.is_nan() { v } else { acc[i] };
                }
            }
        }
        out[row * cols + c0..row * cols + c1].copy_from_slice(&acc);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(rows: usize, cols: usize, cell: f64) -> GridGeometry {
        GridGeometry::new(0.0, 0.0, cell, rows, cols).unwrap()
    }

    /// Brute-force least squares over the disc at one centre: (plane, ge, gn, rms, maxabs).
    fn brute(z: &[f32], g: &GridGeometry, row: usize, col: usize, radius_m: f64) -> [f64; 5] {
        let disc = Disc::new(radius_m / g.cell_size_m);
        let mut pts = Vec::new();
        for &(dy, half) in disc.chords() {
            for dx in -(half as isize)..=(half as isize) {
                let (r, c) = ((row as isize + dy) as usize, (col as isize + dx) as usize);
                pts.push((
                    dx as f64 * g.cell_size_m,
                    -dy as f64 * g.cell_size_m,
                    f64::from(z[r * g.cols + c]),
                ));
            }
        }
        let a = nalgebra::DMatrix::from_fn(pts.len(), 3, |i, j| match j {
            0 => 1.0,
            1 => pts[i].0,
            _ => pts[i].1,
        });
        let b = nalgebra::DVector::from_iterator(pts.len(), pts.iter().map(|p| p.2));
        let x = (a.transpose() * &a)
            .lu()
            .solve(&(a.transpose() * &b))
            .unwrap();
        let res: Vec<f64> = pts
            .iter()
            .map(|p| p.2 - (x[0] + x[1] * p.0 + x[2] * p.1))
            .collect();
        let rms = (res.iter().map(|r| r * r).sum::<f64>() / res.len() as f64).sqrt();
        let maxabs = res.iter().fold(0.0f64, |m, r| m.max(r.abs()));
        [x[0], x[1], x[2], rms, maxabs]
    }

    #[test]
    fn a_plane_is_fitted_exactly() {
        let g = grid(40, 50, 0.25);
        let z: Vec<f32> = (0..g.len())
            .map(|i| {
                let (e, n) = g.cell_centre(i / g.cols, i % g.cols);
                (100.0 + 0.1 * e - 0.05 * n) as f32
            })
            .collect();
        let f = fit(&z, &g, 2.0, 1.2).unwrap();
        let at = 20 * g.cols + 25;
        assert!(
            (f.gradient_east[at] - 0.1).abs() < 1e-5,
            "{}",
            f.gradient_east[at]
        );
        assert!((f.gradient_north[at] + 0.05).abs() < 1e-5);
        let tilt = (0.1f64.hypot(0.05)).atan().to_degrees() as f32;
        assert!((f.tilt_deg[at] - tilt).abs() < 1e-3);
        assert!(f.rms_m[at] < 1e-3 && f.max_abs_residual_m[at] < 1e-3);
        assert!(f.curvature_per_m[at].abs() < 1e-4);
        // The disc leaves the grid near the edge: unknown.
        assert!(f.tilt_deg[2 * g.cols + 25].is_nan());
    }

    #[test]
    fn rough_terrain_matches_brute_force_least_squares() {
        let g = grid(30, 34, 0.5);
        let z: Vec<f32> = (0..g.len())
            .map(|i| {
                let (r, c) = ((i / g.cols) as f64, (i % g.cols) as f64);
                (1700.0 + (0.7 * r).sin() * 0.4 + (0.3 * c).cos() * 0.8 + 0.02 * r * c) as f32
            })
            .collect();
        let f = fit(&z, &g, 3.0, 1.5).unwrap();
        for &(row, col) in &[(10, 10), (15, 20), (20, 27)] {
            let [c, ge, gn, rms, maxabs] = brute(&z, &g, row, col, 3.0);
            let at = row * g.cols + col;
            assert!((f64::from(f.plane_m[at]) - c).abs() < 1e-3, "plane");
            assert!((f64::from(f.gradient_east[at]) - ge).abs() < 1e-5, "ge");
            assert!((f64::from(f.gradient_north[at]) - gn).abs() < 1e-5, "gn");
            assert!((f64::from(f.rms_m[at]) - rms).abs() < 1e-3, "rms");
            assert!(
                (f64::from(f.max_abs_residual_m[at]) - maxabs).abs() < 1e-3,
                "max"
            );
        }
    }

    #[test]
    fn a_bowl_has_positive_curvature_and_a_rock_shows_in_the_residuals() {
        let g = grid(41, 41, 0.1);
        // z = 0.5 (x² + y²): mean curvature 1 /m.
        let mut z: Vec<f32> = (0..g.len())
            .map(|i| {
                let (r, c) = ((i / g.cols) as f64 - 20.0, (i % g.cols) as f64 - 20.0);
                (0.5 * (r * r + c * c) * 0.01) as f32
            })
            .collect();
        let f = fit(&z, &g, 1.0, 0.5).unwrap();
        let at = 20 * g.cols + 20;
        assert!(
            (f.curvature_per_m[at] - 1.0).abs() < 1e-3,
            "{}",
            f.curvature_per_m[at]
        );
        // A 0.3 m spike under the body of flat ground.
        z.fill(2.0);
        z[at + 2] += 0.3;
        let f = fit(&z, &g, 1.0, 0.5).unwrap();
        assert!(
            f.body_max_residual_m[at] > 0.25,
            "{}",
            f.body_max_residual_m[at]
        );
        assert!(f.max_abs_residual_m[at] > 0.25);
    }

    #[test]
    fn an_unknown_cell_spoils_every_footprint_that_holds_it() {
        let g = grid(30, 30, 0.25);
        let mut z = vec![5.0f32; g.len()];
        z[15 * 30 + 15] = f32::NAN;
        let f = fit(&z, &g, 1.0, 0.5).unwrap();
        assert!(f.tilt_deg[15 * 30 + 15].is_nan());
        assert!(f.tilt_deg[15 * 30 + 18].is_nan()); // 0.75 m away: inside the disc
        assert_eq!(f.tilt_deg[15 * 30 + 20], 0.0); // 1.25 m away
        let m = disc_max(&z, &g, 0.5).unwrap();
        assert!(m[15 * 30 + 16].is_nan());
        assert_eq!(m[15 * 30 + 18], 5.0);
    }

    #[test]
    fn relief_near_the_edge_comes_from_the_clipped_footprint() {
        let g = grid(40, 40, 0.1);
        let mut z: Vec<f32> = (0..g.len()).map(|i| ((i % 40) as f32) * 0.01).collect();
        z[2 * 40 + 20] += 0.3; // a spike two cells from the north edge
        z[20 * 40 + 20] += 0.3; // and one in the middle
        let f = fit(&z, &g, 1.0, 0.5).unwrap();
        assert!(f.plane_m[2 * 40 + 20].is_nan());
        let r = relief(&z, &g, 1.0, &f.plane_m).unwrap();
        assert!(r[2 * 40 + 20] > 0.28, "{}", r[2 * 40 + 20]);
        assert!((r[20 * 40 + 20] - (z[20 * 40 + 20] - f.plane_m[20 * 40 + 20])).abs() < 1e-6);
        assert!(
            r[2 * 40 + 5].abs() < 1e-4,
            "a plane has no relief: {}",
            r[2 * 40 + 5]
        );
    }

    #[test]
    fn bad_input_is_an_error() {
        let g = grid(10, 10, 1.0);
        assert!(matches!(
            fit(&[0.0; 5], &g, 2.0, 1.0),
            Err(FootprintError::Length { .. })
        ));
        assert!(matches!(
            fit(&[0.0; 100], &g, 6.0, 1.0),
            Err(FootprintError::TooLarge { .. })
        ));
        assert!(matches!(
            fit(&[0.0; 100], &g, f64::NAN, 1.0),
            Err(FootprintError::Radius(_))
        ));
    }
}
