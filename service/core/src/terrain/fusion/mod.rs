//! Terrain fusion: sparse LIDAR elevations and a camera image into a dense DEM, by the seed
//! paper's Markov Random Field (after Diebel & Thrun).
//!
//! # The paper's energy
//!
//! Over a grid of cells `i` with elevations `y`, readings `z_i` on the cells `L` that have one,
//! and image values `x_i` (registered to the grid, scaled to [0, 1]):
//!
//! `E(y) = Σ_{i∈L} k (y_i − z_i)² + λ Σ_i Σ_{j∈N(i)} w_ij (y_i − y_j)²`
//!
//! with 4-neighbourhoods `N(i)`, the LIDAR weight `k` and the image weight `λ` (the paper's
//! Appendix D1 varies the two, summing to 1), and the pixel correlation
//! `w_ij = q_ij · exp(−c |x_i − x_j|)`. The shading coefficient `q(x) = 2 / (1 + exp(−x/p)) − 1`,
//! `p` the 5 % quantile of the image, is near 0 for shaded pixels; an edge takes the smaller
//! `q` of its two ends (`q_ij = min(q_i, q_j)`: an edge touching a shaded pixel barely
//! couples). Every `w_ij` is floored at `weight_floor` so that the system stays positive
//! definite wherever the image is dark. Without an image, `w_ij = 1` (a membrane).
//!
//! Each unordered edge appears twice in the double sum, so `∂E/∂y = 0` is the sparse SPD system
//! `(K + 2λ L_w) y = K z`: `K` diagonal (`k` times the number of readings in the cell), `L_w`
//! the graph Laplacian with edge weights `w_ij`. [`MrfSystem`] holds it with the factor `2λ`
//! folded into the edge weights.
//!
//! # Solvers
//!
//! - [`coordinate_descent`]: the paper's Gauss-Seidel sweeps, `N` of them (lexicographic
//!   order), from the paper's initialisation [`init::paper_init`].
//! - [`multigrid::solve`]: the same system solved exactly (relative residual ≤ 1e-6) by
//!   flexible conjugate gradients preconditioned with an aggregation multigrid K-cycle, cold
//!   or warm started from a previous map.
//!
//! Readings are given per cell ([`Reading`]); several in one cell are averaged (the energy is
//! the same up to a constant, with `k` times their count).

// Every array of a system is `rows * cols` long, which its constructor ensures, and every
// index below is a cell or neighbour index inside that grid; no index comes from input (the
// readings are checked first). Indexing keeps the hot loops plain; see ARCHITECTURE.md.
#![allow(clippy::indexing_slicing)]

pub mod boxmg;
pub mod delaunay;
mod dense;
pub mod init;
pub mod multigrid;
pub mod photometric;
pub mod thin_plate;

/// One LIDAR elevation on a grid cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    pub row: usize,
    pub col: usize,
    pub elevation_m: f64,
}

/// Why fusion cannot run. Names the input and what is wrong with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusionError {
    #[error("grid is {rows} x {cols}: both sides must be at least 2")]
    GridTooSmall { rows: usize, cols: usize },
    #[error("no readings on the grid: a DEM needs at least one elevation")]
    NoReadings,
    #[error("reading {index} at row {row}, col {col} is outside the {rows} x {cols} grid")]
    ReadingOutside {
        index: usize,
        row: usize,
        col: usize,
        rows: usize,
        cols: usize,
    },
    #[error("reading {index} elevation is not finite ({value})")]
    ReadingNotFinite { index: usize, value: f64 },
    #[error("image has {got} pixels, the {rows} x {cols} grid needs {expected}")]
    ImageSize {
        got: usize,
        expected: usize,
        rows: usize,
        cols: usize,
    },
    #[error("parameter {field} is {value}: {expected}")]
    Parameter {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("initial map has {got} cells, the grid has {expected}")]
    InitialSize { got: usize, expected: usize },
}

/// The paper's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperParams {
    /// `k`, the LIDAR weight.
    pub lidar_weight: f64,
    /// `λ`, the image (smoothness) weight.
    pub image_weight: f64,
    /// `c` in `exp(−c |x_i − x_j|)`, for image values in [0, 1].
    pub contrast: f64,
    /// Smallest `w_ij`.
    pub weight_floor: f64,
}

impl Default for PaperParams {
    /// A row of the paper's Appendix D1 (LIDAR weight 0.9, image weight 0.1), with a contrast
    /// of 10 per unit of image value and a floor of 1e-3. On aristarchus_imp (1 % readings)
    /// the exact solve's RMSE is 3.1 m with the 0.5 / 0.5 row and 2.0 m with this one; with a
    /// ratio of 100 it is 1.8 m, so the readings should bind.
    fn default() -> Self {
        PaperParams {
            lidar_weight: 0.9,
            image_weight: 0.1,
            contrast: 10.0,
            weight_floor: 1e-3,
        }
    }
}

impl PaperParams {
    fn check(&self) -> Result<(), FusionError> {
        let positive = "must be finite and positive";
        for (field, value, ok) in [
            ("lidar_weight", self.lidar_weight, self.lidar_weight > 0.0),
            ("image_weight", self.image_weight, self.image_weight > 0.0),
            ("contrast", self.contrast, self.contrast >= 0.0),
            ("weight_floor", self.weight_floor, self.weight_floor > 0.0),
        ] {
            if !(value.is_finite() && ok) {
                return Err(FusionError::Parameter {
                    field,
                    value,
                    expected: positive,
                });
            }
        }
        if self.weight_floor > 1.0 {
            return Err(FusionError::Parameter {
                field: "weight_floor",
                value: self.weight_floor,
                expected: "must be at most 1 (the largest w_ij)",
            });
        }
        Ok(())
    }
}

/// The sparse SPD system `A y = b` of an MRF energy on a grid: `A = D + L`, `D` the data
/// weights, `L` the weighted graph Laplacian of the 4-neighbour edges.
#[derive(Debug, Clone, PartialEq)]
pub struct MrfSystem {
    rows: usize,
    cols: usize,
    /// Data weight per cell (0 where there is no reading).
    data_weight: Vec<f64>,
    /// Mean reading per cell (0 where there is none; unused there).
    data_target: Vec<f64>,
    /// Weight of the edge (r, c)–(r, c+1) at index `r * cols + c` (0 in the last column).
    weight_east: Vec<f64>,
    /// Weight of the edge (r, c)–(r+1, c) at index `r * cols + c` (0 in the last row).
    weight_south: Vec<f64>,
}

/// Checks the readings and returns per-cell (count, sum).
fn accumulate(
    rows: usize,
    cols: usize,
    readings: &[Reading],
) -> Result<(Vec<u32>, Vec<f64>), FusionError> {
    if rows < 2 || cols < 2 {
        return Err(FusionError::GridTooSmall { rows, cols });
    }
    if readings.is_empty() {
        return Err(FusionError::NoReadings);
    }
    let mut count = vec![0u32; rows * cols];
    let mut sum = vec![0.0; rows * cols];
    for (index, r) in readings.iter().enumerate() {
        if r.row >= rows || r.col >= cols {
            return Err(FusionError::ReadingOutside {
                index,
                row: r.row,
                col: r.col,
                rows,
                cols,
            });
        }
        if !r.elevation_m.is_finite() {
            return Err(FusionError::ReadingNotFinite {
                index,
                value: r.elevation_m,
            });
        }
        let i = r.row * cols + r.col;
        if let (Some(c), Some(s)) = (count.get_mut(i), sum.get_mut(i)) {
            *c += 1;
            *s += r.elevation_m;
        }
    }
    Ok((count, sum))
}

/// The shading coefficient of every pixel: `q = 2 / (1 + exp(−x/p)) − 1`, `p` the 5 % quantile
/// of the image, floored at 1e-6 so that a mostly black image still gives finite `q` (0 for a
/// black pixel). Non-finite pixels count as black.
pub fn shading_coefficients(image: &[f32]) -> Vec<f64> {
    shading_coefficients_split(image, false)
}

/// [`shading_coefficients`], the pixels in two halves side by side when `parallel` (inside a
/// [`crate::parallel::Pool`]); the same values either way.
fn shading_coefficients_split(image: &[f32], parallel: bool) -> Vec<f64> {
    let p = nth_finite(image, |finite| ((finite as f64) * 0.05) as usize)
        .map_or(0.0, f64::from)
        .max(1e-6);
    let mut q = vec![0.0; image.len()];
    let mid = image.len() / 2;
    let ((first, second), (lo, hi)) = (image.split_at(mid), q.split_at_mut(mid));
    crate::parallel::join(
        parallel,
        || {
            crate::simd::widest(Shading {
                image: first,
                p,
                out: lo,
            })
        },
        || {
            crate::simd::widest(Shading {
                image: second,
                p,
                out: hi,
            })
        },
    );
    q
}

/// The value a full sort (`f32::total_cmp`) of the finite values of `values` would put at
/// `rank(number of finite values)`, or `None` when there are not that many.
fn nth_finite(values: &[f32], rank: impl FnOnce(usize) -> usize) -> Option<f32> {
    nth_in_total_order(values, |_, v| v.is_finite(), rank)
}

/// The value a full sort (`f32::total_cmp`) of the values `keep(index, value)` picks would
/// put at `rank(number picked)`, bit for bit, or `None` when there are not that many. A radix
/// selection: a histogram of the top 16 bits of each value's order-preserving key finds the
/// bucket that holds the rank, and only that bucket's values are then selected among (the
/// quantile of a 512² image in about a tenth of the time of copying and selecting it all).
pub(crate) fn nth_in_total_order(
    values: &[f32],
    keep: impl Fn(usize, f32) -> bool,
    rank: impl FnOnce(usize) -> usize,
) -> Option<f32> {
    // Keys that order as `total_cmp` does: negative floats' bits inverted, positive ones' sign
    // set.
    let key = |v: f32| {
        let b = v.to_bits();
        if b >> 31 == 1 { !b } else { b | 1 << 31 }
    };
    let picked = || {
        values
            .iter()
            .enumerate()
            .filter(|&(i, &v)| keep(i, v))
            .map(|(_, &v)| v)
    };
    let mut histogram = vec![0usize; 1 << 16];
    for v in picked() {
        if let Some(h) = histogram.get_mut((key(v) >> 16) as usize) {
            *h += 1;
        }
    }
    let rank = rank(histogram.iter().sum());
    let mut below = 0usize;
    let (bucket, _) = histogram.iter().enumerate().find(|&(_, &n)| {
        below += n;
        below > rank
    })?;
    let first = below - histogram.get(bucket).copied().unwrap_or(0);
    let mut inside: Vec<f32> = picked()
        .filter(|v| (key(*v) >> 16) as usize == bucket)
        .collect();
    let (_, v, _) = inside.select_nth_unstable_by(rank - first, f32::total_cmp);
    Some(*v)
}

/// [`shading_coefficients`] of some pixels once `p` is known, vectorised.
struct Shading<'a> {
    image: &'a [f32],
    p: f64,
    out: &'a mut [f64],
}

impl crate::simd::Kernel for Shading<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let p = self.p;
        for (q, &x) in self.out.iter_mut().zip(self.image) {
            let x = f64::from(finite_or_dark(x)).max(0.0);
            *q = 2.0 / (1.0 + crate::simd::exp(-x / p)) - 1.0;
        }
    }
}

/// A pixel's value, 0 (dark) where it is not finite.
#[inline(always)]
fn finite_or_dark(x: f32) -> f32 {
    if x.is_finite() { x } else { 0.0 }
}

/// The paper's edge weights from a registered image, vectorised: `w_ij = 2 λ_img max(min(q_i,
/// q_j) e^(−c |x_i − x_j|), floor)` to the east and south neighbours (0 on the last column and
/// row), for the rows `band`: `east` and `south` hold those rows only.
struct ImageWeights<'a> {
    rows: usize,
    cols: usize,
    band: std::ops::Range<usize>,
    image: &'a [f32],
    q: &'a [f64],
    scale: f64,
    contrast: f64,
    floor: f64,
    east: &'a mut [f64],
    south: &'a mut [f64],
}

impl crate::simd::Kernel for ImageWeights<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let ImageWeights {
            rows,
            cols,
            band,
            image,
            q,
            scale,
            contrast,
            floor,
            east,
            south,
        } = self;
        let w = |qi: f64, qj: f64, xi: f32, xj: f32| {
            let (xi, xj) = (f64::from(finite_or_dark(xi)), f64::from(finite_or_dark(xj)));
            scale * (qi.min(qj) * crate::simd::exp(-contrast * (xi - xj).abs())).max(floor)
        };
        let first = band.start;
        for r in band {
            let at = r * cols;
            let local = (r - first) * cols;
            let (xr, qr) = (&image[at..at + cols], &q[at..at + cols]);
            let er = &mut east[local..local + cols - 1];
            for (c, e) in er.iter_mut().enumerate() {
                *e = w(qr[c], qr[c + 1], xr[c], xr[c + 1]);
            }
            if r + 1 < rows {
                let (xs, qs) = (
                    &image[at + cols..at + 2 * cols],
                    &q[at + cols..at + 2 * cols],
                );
                let sr = &mut south[local..local + cols];
                for (c, s) in sr.iter_mut().enumerate() {
                    *s = w(qr[c], qs[c], xr[c], xs[c]);
                }
            }
        }
    }
}

impl MrfSystem {
    /// The paper's system for `readings` and, optionally, an image registered to the grid
    /// (row-major, `rows * cols` values in [0, 1]; non-finite pixels count as dark).
    pub fn paper(
        rows: usize,
        cols: usize,
        readings: &[Reading],
        image: Option<&[f32]>,
        params: &PaperParams,
    ) -> Result<MrfSystem, FusionError> {
        Self::paper_split(rows, cols, readings, image, params, false)
    }

    /// [`MrfSystem::paper`], the image's coefficients and edge weights in two halves side by
    /// side when `parallel` (inside a [`crate::parallel::Pool`]); the same system either way.
    fn paper_split(
        rows: usize,
        cols: usize,
        readings: &[Reading],
        image: Option<&[f32]>,
        params: &PaperParams,
        parallel: bool,
    ) -> Result<MrfSystem, FusionError> {
        params.check()?;
        let (count, sum) = accumulate(rows, cols, readings)?;
        let n = rows * cols;
        if let Some(img) = image
            && img.len() != n
        {
            return Err(FusionError::ImageSize {
                got: img.len(),
                expected: n,
                rows,
                cols,
            });
        }
        let data_weight: Vec<f64> = count
            .iter()
            .map(|&c| params.lidar_weight * f64::from(c))
            .collect();
        let data_target: Vec<f64> = count
            .iter()
            .zip(&sum)
            .map(|(&c, &s)| if c > 0 { s / f64::from(c) } else { 0.0 })
            .collect();
        let scale = 2.0 * params.image_weight;
        let mut weight_east = vec![0.0; n];
        let mut weight_south = vec![0.0; n];
        match image {
            None => {
                for r in 0..rows {
                    for c in 0..cols {
                        let i = r * cols + c;
                        if c + 1 < cols {
                            weight_east[i] = scale;
                        }
                        if r + 1 < rows {
                            weight_south[i] = scale;
                        }
                    }
                }
            }
            Some(img) if n > 0 => {
                let q = shading_coefficients_split(img, parallel);
                let mid = rows / 2;
                let (east_lo, east_hi) = weight_east.split_at_mut(mid * cols);
                let (south_lo, south_hi) = weight_south.split_at_mut(mid * cols);
                let band = |band, east, south| ImageWeights {
                    rows,
                    cols,
                    band,
                    image: img,
                    q: &q,
                    scale,
                    contrast: params.contrast,
                    floor: params.weight_floor,
                    east,
                    south,
                };
                let (first, second) = (
                    band(0..mid, east_lo, south_lo),
                    band(mid..rows, east_hi, south_hi),
                );
                crate::parallel::join(
                    parallel,
                    || crate::simd::widest(first),
                    || crate::simd::widest(second),
                );
            }
            Some(_) => {}
        }
        Ok(MrfSystem {
            rows,
            cols,
            data_weight,
            data_target,
            weight_east,
            weight_south,
        })
    }

    /// The paper's system from per-cell data rather than single readings, with an optional
    /// weak prior. Cell `i` has `reading_count[i]` readings (≥ 0, may be fractional) whose
    /// mean is `reading_mean_m[i]` (unused where the count is 0): data weight `k · count`, as
    /// `paper` gives for that many readings. `prior = (values, weight)`: one elevation per
    /// cell (non-finite = no prior there) and its weight `w_p > 0`, a data term
    /// `w_p (y_i − prior_i)²` added on every cell that has a value. A cell's data weight is
    /// then `k · count + w_p` and its target the weighted mean of the two. Edge weights are
    /// exactly those of [`MrfSystem::paper`] for `image`. At least one cell must carry data.
    /// With `threads` > 1, inside a [`crate::parallel::Pool`], the image's edge weights are
    /// built in two halves side by side: the same system either way.
    #[allow(clippy::too_many_arguments)]
    pub fn paper_with_prior(
        rows: usize,
        cols: usize,
        reading_count: &[f64],
        reading_mean_m: &[f64],
        image: Option<&[f32]>,
        params: &PaperParams,
        prior: Option<(&[f64], f64)>,
        threads: usize,
    ) -> Result<MrfSystem, FusionError> {
        let n = rows.saturating_mul(cols);
        let per_cell = "must hold one value per cell";
        for (field, len) in [
            ("reading_count", reading_count.len()),
            ("reading_mean_m", reading_mean_m.len()),
            ("prior", prior.map_or(n, |p| p.0.len())),
        ] {
            if len != n {
                return Err(FusionError::Parameter {
                    field,
                    value: len as f64,
                    expected: per_cell,
                });
            }
        }
        if let Some((_, w)) = prior
            && !(w.is_finite() && w > 0.0)
        {
            return Err(FusionError::Parameter {
                field: "prior_weight",
                value: w,
                expected: "must be finite and positive",
            });
        }
        // The edges as `paper` builds them (one placeholder reading; the data is set below).
        let placeholder = [Reading {
            row: 0,
            col: 0,
            elevation_m: 0.0,
        }];
        let mut system = Self::paper_split(rows, cols, &placeholder, image, params, threads > 1)?;
        let mut any = false;
        for i in 0..n {
            let (c, m) = (reading_count[i], reading_mean_m[i]);
            if !(c.is_finite() && c >= 0.0) {
                return Err(FusionError::Parameter {
                    field: "reading_count",
                    value: c,
                    expected: "must be finite and >= 0",
                });
            }
            let mut weight = 0.0;
            let mut weighted = 0.0;
            if c > 0.0 {
                if !m.is_finite() {
                    return Err(FusionError::ReadingNotFinite { index: i, value: m });
                }
                weight += params.lidar_weight * c;
                weighted += params.lidar_weight * c * m;
            }
            if let Some((values, w)) = prior
                && values[i].is_finite()
            {
                weight += w;
                weighted += w * values[i];
            }
            system.data_weight[i] = weight;
            system.data_target[i] = if weight > 0.0 { weighted / weight } else { 0.0 };
            any |= weight > 0.0;
        }
        if !any {
            return Err(FusionError::NoReadings);
        }
        Ok(system)
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Data weight per cell (`k` times its readings; 0 where there are none).
    pub fn data_weight(&self) -> &[f64] {
        &self.data_weight
    }

    /// Mean reading per cell (0 where there is none).
    pub fn data_target(&self) -> &[f64] {
        &self.data_target
    }

    /// Weight of the edge from each cell to its east neighbour (0 in the last column).
    pub fn weight_east(&self) -> &[f64] {
        &self.weight_east
    }

    /// Weight of the edge from each cell to its south neighbour (0 in the last row).
    pub fn weight_south(&self) -> &[f64] {
        &self.weight_south
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    pub fn len(&self) -> usize {
        self.rows * self.cols
    }

    fn check_len(&self, got: usize) -> Result<(), FusionError> {
        check_len(got, self.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The right-hand side `K z`.
    pub fn rhs(&self) -> Vec<f64> {
        self.data_weight
            .iter()
            .zip(&self.data_target)
            .map(|(k, z)| k * z)
            .collect()
    }

    /// The diagonal of `A`.
    pub fn diagonal(&self) -> Vec<f64> {
        diagonal(
            self.rows,
            self.cols,
            &self.data_weight,
            &self.weight_east,
            &self.weight_south,
        )
    }

    /// `out = A x` (both `rows * cols` long).
    pub(crate) fn apply(&self, x: &[f64], out: &mut [f64]) {
        self.apply_rows(x, out, 0..self.rows);
    }

    /// Rows `rows` of `A x` into `out` (those rows only, `rows.len() * cols` long).
    pub(crate) fn apply_rows(&self, x: &[f64], out: &mut [f64], band: std::ops::Range<usize>) {
        let (rows, cols) = (self.rows, self.cols);
        if cols == 0 {
            return;
        }
        let first = band.start;
        // Row by row, each cell gathering its own couplings (no scatter into the neighbours,
        // so that every loop vectorises).
        for r in band {
            let row = r * cols..(r + 1) * cols;
            let local = (r - first) * cols..(r - first + 1) * cols;
            let (o, xr) = (&mut out[local], &x[row.clone()]);
            let (k, east) = (
                &self.data_weight[row.clone()],
                &self.weight_east[row.clone()],
            );
            for ((o, k), x) in o.iter_mut().zip(k).zip(xr) {
                *o = k * x;
            }
            // East and west neighbours.
            for (((o, w), x), xe) in o.iter_mut().zip(east).zip(xr).zip(&xr[1..]) {
                *o += w * (x - xe);
            }
            for (((o, w), x), xw) in o[1..].iter_mut().zip(east).zip(&xr[1..]).zip(xr) {
                *o += w * (x - xw);
            }
            if r + 1 < rows {
                let south = &self.weight_south[row.clone()];
                let below = &x[(r + 1) * cols..(r + 2) * cols];
                for (((o, w), x), xs) in o.iter_mut().zip(south).zip(xr).zip(below) {
                    *o += w * (x - xs);
                }
            }
            if r > 0 {
                let above = (r - 1) * cols..r * cols;
                let (north, xn) = (&self.weight_south[above.clone()], &x[above]);
                for (((o, w), x), xn) in o.iter_mut().zip(north).zip(xr).zip(xn) {
                    *o += w * (x - xn);
                }
            }
        }
    }

    /// The paper's energy `E(y)` (with the factor 2 of the double sum).
    pub fn energy(&self, y: &[f64]) -> Result<f64, FusionError> {
        self.check_len(y.len())?;
        let mut e = 0.0;
        for i in 0..self.len() {
            let k = self.data_weight[i];
            if k > 0.0 {
                e += k * (y[i] - self.data_target[i]).powi(2);
            }
            if (i % self.cols) + 1 < self.cols {
                e += self.weight_east[i] * (y[i] - y[i + 1]).powi(2);
            }
            if i + self.cols < self.len() {
                e += self.weight_south[i] * (y[i] - y[i + self.cols]).powi(2);
            }
        }
        Ok(e)
    }

    /// `‖b − A y‖ / ‖b‖`.
    pub fn relative_residual(&self, y: &[f64]) -> Result<f64, FusionError> {
        self.check_len(y.len())?;
        let b = self.rhs();
        let mut ay = vec![0.0; self.len()];
        self.apply(y, &mut ay);
        let num: f64 = b.iter().zip(&ay).map(|(b, a)| (b - a).powi(2)).sum();
        let den: f64 = b.iter().map(|b| b * b).sum();
        Ok((num / den.max(f64::MIN_POSITIVE)).sqrt())
    }
}

/// `Σ a_i b_i`.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    thin_plate::dot_lanes(&a[..n], &b[..n])
}

/// A map of `got` cells against a grid of `expected`.
pub(crate) fn check_len(got: usize, expected: usize) -> Result<(), FusionError> {
    if got == expected {
        Ok(())
    } else {
        Err(FusionError::InitialSize { got, expected })
    }
}

/// The arguments every exact solve checks: a finite positive tolerance, and an initial map
/// (when given) of `len` finite cells.
pub(crate) fn check_solve_args(
    tolerance: f64,
    len: usize,
    initial: Option<&[f64]>,
) -> Result<(), FusionError> {
    if !(tolerance.is_finite() && tolerance > 0.0) {
        return Err(FusionError::Parameter {
            field: "tolerance",
            value: tolerance,
            expected: "must be finite and positive",
        });
    }
    if let Some(x0) = initial {
        check_len(x0.len(), len)?;
        if x0.iter().any(|v| !v.is_finite()) {
            return Err(FusionError::Parameter {
                field: "initial",
                value: f64::NAN,
                expected: "every cell of the initial map must be finite",
            });
        }
    }
    Ok(())
}

/// The diagonal of a data-weighted grid Laplacian: each cell's data weight plus the weights of
/// its edges.
pub(crate) fn diagonal(
    rows: usize,
    cols: usize,
    data: &[f64],
    east: &[f64],
    south: &[f64],
) -> Vec<f64> {
    let mut d = data.to_vec();
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            let (e, s) = (east[i], south[i]);
            d[i] += e + s;
            if c + 1 < cols {
                d[i + 1] += e;
            }
            if r + 1 < rows {
                d[i + cols] += s;
            }
        }
    }
    d
}

/// The paper's coordinate descent: `iterations` lexicographic Gauss-Seidel sweeps on `y`
/// (each cell set to the minimiser of the energy with its neighbours held).
pub fn coordinate_descent(
    system: &MrfSystem,
    y: &mut [f64],
    iterations: usize,
) -> Result<(), FusionError> {
    system.check_len(y.len())?;
    let (rows, cols) = (system.rows, system.cols);
    let diag = system.diagonal();
    let b = system.rhs();
    for _ in 0..iterations {
        for r in 0..rows {
            for c in 0..cols {
                let i = r * cols + c;
                let mut s = b[i];
                if c > 0 {
                    s += system.weight_east[i - 1] * y[i - 1];
                }
                if c + 1 < cols {
                    s += system.weight_east[i] * y[i + 1];
                }
                if r > 0 {
                    s += system.weight_south[i - cols] * y[i - cols];
                }
                if r + 1 < rows {
                    s += system.weight_south[i] * y[i + cols];
                }
                y[i] = s / diag[i];
            }
        }
    }
    Ok(())
}

/// What the solvers' tests share.
#[cfg(test)]
pub(crate) mod test_support {
    use super::Reading;

    /// Every `step`-th cell of a surface as readings (staggered rows).
    pub(crate) fn sample(
        rows: usize,
        cols: usize,
        step: usize,
        f: impl Fn(f64, f64) -> f64,
    ) -> Vec<Reading> {
        let mut out = Vec::new();
        for r in (0..rows).step_by(step) {
            for c in ((r / step) % 2 * step / 2..cols).step_by(step) {
                out.push(Reading {
                    row: r,
                    col: c,
                    elevation_m: f(r as f64, c as f64),
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's weights, written out with the C library's `exp`, one edge at a time.
    fn reference(img: &[f32], rows: usize, cols: usize, params: &PaperParams) -> Vec<[f64; 2]> {
        let x = |i: usize| {
            let v = img[i];
            if v.is_finite() { f64::from(v) } else { 0.0 }
        };
        let finite: Vec<f32> = img.iter().copied().filter(|v| v.is_finite()).collect();
        let mut sorted = finite.clone();
        sorted.sort_by(f32::total_cmp);
        let p = f64::from(sorted[(finite.len() as f64 * 0.05) as usize]).max(1e-6);
        let q = |i: usize| 2.0 / (1.0 + (-x(i).max(0.0) / p).exp()) - 1.0;
        let w = |i: usize, j: usize| {
            let raw = q(i).min(q(j)) * (-params.contrast * (x(i) - x(j)).abs()).exp();
            2.0 * params.image_weight * raw.max(params.weight_floor)
        };
        (0..rows * cols)
            .map(|i| {
                let (r, c) = (i / cols, i % cols);
                [
                    if c + 1 < cols { w(i, i + 1) } else { 0.0 },
                    if r + 1 < rows { w(i, i + cols) } else { 0.0 },
                ]
            })
            .collect()
    }

    #[test]
    fn the_radix_selection_gives_the_sorted_value() {
        let mut state = 99u64;
        let mut values: Vec<f32> = (0..5000)
            .map(|i| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                let u = (state >> 40) as f32 / (1u64 << 24) as f32;
                // Clusters of equal values, negatives, a wide range and non-finite ones.
                match i % 7 {
                    0 => 0.25,
                    1 => -u * 3.0,
                    2 => u * 1e-30,
                    3 => u * 1e20,
                    _ => u,
                }
            })
            .collect();
        values.extend([f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.0, 0.0]);
        let mut sorted: Vec<f32> = values.iter().copied().filter(|v| v.is_finite()).collect();
        sorted.sort_by(f32::total_cmp);
        for rank in (0..sorted.len()).step_by(37).chain([sorted.len() - 1]) {
            assert_eq!(
                nth_finite(&values, |_| rank).map(f32::to_bits),
                Some(sorted[rank].to_bits()),
                "rank {rank}"
            );
        }
        assert_eq!(nth_finite(&values, |_| sorted.len()), None);
        assert_eq!(nth_finite(&[f32::NAN], |_| 0), None);
        // Every third value, the non-finite ones included: as `select_nth_unstable_by`.
        let keep = |i: usize, _: f32| i % 3 != 1;
        let mut picked: Vec<f32> = (0..values.len())
            .filter(|&i| keep(i, values[i]))
            .map(|i| values[i])
            .collect();
        assert!(picked.iter().any(|v| v.is_nan()));
        let n = picked.len();
        for rank in (0..n).step_by(41).chain([n / 2, n - 1]) {
            let (_, want, _) = picked.select_nth_unstable_by(rank, f32::total_cmp);
            let want = want.to_bits();
            assert_eq!(
                nth_in_total_order(&values, keep, |count| {
                    assert_eq!(count, n);
                    rank
                })
                .map(f32::to_bits),
                Some(want),
                "rank {rank}"
            );
        }
    }

    #[test]
    fn the_vectorised_edge_weights_are_the_papers() {
        let (rows, cols) = (37, 53);
        let mut state = 7u64;
        let mut img: Vec<f32> = (0..rows * cols)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                (state >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect();
        img[5] = f32::NAN;
        img[100] = f32::INFINITY;
        img[200] = -0.25;
        let params = PaperParams::default();
        let readings = [Reading {
            row: 3,
            col: 4,
            elevation_m: 1.0,
        }];
        let system = MrfSystem::paper(rows, cols, &readings, Some(&img), &params).unwrap();
        for (i, want) in reference(&img, rows, cols, &params).iter().enumerate() {
            let got = [system.weight_east()[i], system.weight_south()[i]];
            // Equal to rounding: exp is within 2 ulp, and q = 2 / (1 + e^(-x/p)) - 1 cancels
            // where x / p is small, which scales its relative error up by about p / x.
            for (g, w) in got.iter().zip(want) {
                assert!(
                    (g - w).abs() <= 1e-13 * w.abs(),
                    "cell {i}: {g} against {w}"
                );
            }
        }
        // Built on two threads in a pool (odd rows and pixels: halves of unequal size), and
        // with the per-cell data: the same system.
        let counts: Vec<f64> = (0..rows * cols)
            .map(|i| f64::from(u8::from(i % 7 == 0)))
            .collect();
        let means: Vec<f64> = (0..rows * cols).map(|i| i as f64 * 0.01).collect();
        let build = |threads| {
            MrfSystem::paper_with_prior(
                rows,
                cols,
                &counts,
                &means,
                Some(&img),
                &params,
                None,
                threads,
            )
            .unwrap()
        };
        let pool = crate::parallel::Pool::new(2, "test", || {}).unwrap();
        let one = build(1);
        assert_eq!(pool.run(|| build(2)), one);
        assert_eq!(one.weight_east(), system.weight_east());
        assert_eq!(one.weight_south(), system.weight_south());
    }
}
