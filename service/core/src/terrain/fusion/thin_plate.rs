//! The second-order (thin-plate) smoothness prior, image-weighted, and its exact solve.
//!
//! # Why a second-order prior
//!
//! The paper's membrane prior `Σ w_ij (y_i − y_j)²` is minimised by a surface that is harmonic
//! between readings: at 1 % density every reading becomes the peak (or pit) of a tent, because
//! a harmonic function has no interior extrema and a point constraint is a logarithmic
//! singularity. Penalising curvature instead of slope keeps slopes continuous through a reading,
//! and planes cost nothing: the result is a smooth spline through the readings.
//!
//! # The energy
//!
//! Over a `rows x cols` grid of elevations `y` (row `r`, column `c`, cell `i = r·cols + c`),
//! readings `z_i` on the cells `L` that have one (averaged per cell, the count folded into
//! the data weight as for [`super::MrfSystem`]):
//!
//! `E(y) = Σ_{i∈L} k n_i (y_i − z_i)² + μ Σ_i [a_i (D_cc y)_i² + b_i (D_rr y)_i²]
//!         + 2μ Σ_q c_q (D_rc y)_q² + τ Σ_{edges ij} (y_i − y_j)²`
//!
//! - `(D_cc y)_i = y_{r,c−1} − 2 y_{r,c} + y_{r,c+1}`, the second difference along the row,
//!   defined where `1 ≤ c ≤ cols − 2`;
//! - `(D_rr y)_i = y_{r−1,c} − 2 y_{r,c} + y_{r+1,c}`, along the column, `1 ≤ r ≤ rows − 2`;
//! - `(D_rc y)_q = y_{r,c} − y_{r,c+1} − y_{r+1,c} + y_{r+1,c+1}`, the mixed difference of the
//!   quad `q` whose top-left cell is `(r, c)`, `r ≤ rows − 2`, `c ≤ cols − 2`.
//!
//! This is the discrete thin-plate energy `∫ f_xx² + 2 f_xy² + f_yy²` in cell units. Terms
//! whose stencil leaves the grid are dropped (the natural boundary: the plate's edge is free,
//! so it neither bends toward nor away from anything there). With unit weights its null space
//! is exactly the planes `α + β r + γ c` (each row linear, each column linear, no twist), so a
//! plane sampled at three non-collinear cells is reproduced exactly.
//!
//! The last term is a weak membrane tension `τ` (a "thin plate under tension"). The default,
//! `3e-4` against `μ = 0.1`, keeps the free plate from overshooting past the outermost readings
//! (on aristarchus_imp it lowers the RMSE by 1–2 %; half the error there is within 15 cells of
//! the edge). With `τ = 0` the energy is the pure thin plate, which reproduces planes exactly,
//! and the tension is also what keeps the system positive definite when the readings cannot fix
//! a plane: with fewer than three non-collinear reading cells and `τ = 0`,
//! [`DEGENERATE_TENSION`] (relative to `μ`) is used instead (a documented fallback; with one
//! reading the map is flat).
//!
//! # Image weights
//!
//! Under a distant sun the image brightness is a function of the surface slope, so an image
//! edge marks a change of slope, i.e. curvature: where the image has an edge the plate should
//! be allowed to bend. As with the paper's `w_ij = q_ij exp(−c |x_i − x_j|)`, each second
//! difference gets the weight `q · exp(−γ g)`, floored at `weight_floor` (so the system stays
//! positive definite wherever the image is dark or busy):
//!
//! - `q` is the smallest shading coefficient ([`shading_coefficients`]) of the cells in the
//!   stencil (a shaded pixel says nothing about the shape, so the plate is left soft there),
//!   or 1 when `shading` is off;
//! - `g` is the largest image step `|x_i − x_j|` between 4-neighbours inside the stencil: the
//!   two steps of a row (or column) second difference, the four edges of a mixed quad.
//!
//! Without an image, `a = b = c = 1`.
//!
//! # The linear system
//!
//! `∂E/∂y = 0` is `A y = K z` with `A = K + μ D_ccᵀ W_a D_cc + μ D_rrᵀ W_b D_rr +
//! 2μ D_rcᵀ W_c D_rc + τ L`: symmetric, positive definite, and a 13-point stencil (with unit
//! weights the interior row is the biharmonic `20` at the centre, `−8` at the four
//! neighbours, `2` at the diagonals and `1` two cells away). `E(y) = yᵀ A y − 2 bᵀ y + Σ k z²`.
//!
//! # Solver
//!
//! The system is SPD but biharmonic: its condition number grows like `h⁻⁴`, so plain or
//! Jacobi-preconditioned CG needs thousands of iterations at 512². [`solve`] is conjugate
//! gradients preconditioned by one geometric multigrid V-cycle (line Gauss-Seidel smoothing,
//! bilinear transfers, rediscretised curvature and Galerkin data operators on the coarse grids;
//! see [`Multigrid`] for the design and the measurements behind each choice), started from a
//! full-multigrid pass, on the offset-free system in `y − z̄`. It reaches a relative residual
//! of 1e-6 in 5 iterations on aristarchus_imp (256 x 237) and 7–9 at 512² on a simulated world,
//! independent of the grid size (256² to 1024²).

// Every array of a system or level is `rows * cols` long, or that plus a padding of two rows
// and two cells at both ends (`padding`), which its constructor ensures; every index below is
// a cell, a stencil neighbour (inside the padding, where everything is 0) or a transfer's
// parent or child cell, all inside the grid by construction. No index comes from input:
// readings are checked by `accumulate`, the lengths of images, weights and initial maps are
// checked. Indexing keeps the stencil sweeps plain; see ARCHITECTURE.md.
#![allow(clippy::indexing_slicing)]

use super::{FusionError, Reading, accumulate, dense, dot, shading_coefficients};

/// The tension (relative to `μ`) used instead of `τ = 0` when the readings lie on one line
/// (or in one cell), where the thin-plate energy alone cannot fix a plane.
pub const DEGENERATE_TENSION: f64 = 1e-3;

/// The coarsest multigrid level has at most this many cells (solved by dense Cholesky).
const COARSEST_CELLS: usize = 256;
/// A dimension is coarsened while it has at least this many cells.
const MIN_COARSEN: usize = 5;

/// Parameters of the thin-plate energy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThinPlateParams {
    /// `k`, the weight of a reading, per m².
    pub lidar_weight: f64,
    /// `μ`, the weight of the curvature terms.
    pub curvature_weight: f64,
    /// `τ`, an optional membrane tension (0: a pure thin plate).
    pub tension_weight: f64,
    /// `γ` in `exp(−γ g)`, for image values in [0, 1]; 0 ignores the image's edges.
    pub contrast: f64,
    /// Smallest image weight, in (0, 1].
    pub weight_floor: f64,
    /// Whether the shading coefficient `q` softens the plate in dark pixels.
    pub shading: bool,
}

impl Default for ThinPlateParams {
    /// Tuned on aristarchus_imp (band 0, `pic.png`, 1 % readings, seeds 1–5, no noise and
    /// 0.5 m noise); see the module's tests and the issue-5 report for the tables.
    fn default() -> Self {
        ThinPlateParams {
            lidar_weight: 1.0,
            curvature_weight: 0.1,
            tension_weight: 3e-4,
            contrast: 4.0,
            weight_floor: 0.05,
            shading: false,
        }
    }
}

impl ThinPlateParams {
    fn check(&self) -> Result<(), FusionError> {
        for (field, value, ok, expected) in [
            (
                "lidar_weight",
                self.lidar_weight,
                self.lidar_weight > 0.0,
                "must be finite and positive",
            ),
            (
                "curvature_weight",
                self.curvature_weight,
                self.curvature_weight > 0.0,
                "must be finite and positive",
            ),
            (
                "tension_weight",
                self.tension_weight,
                self.tension_weight >= 0.0,
                "must be finite and at least 0",
            ),
            (
                "contrast",
                self.contrast,
                self.contrast >= 0.0,
                "must be finite and at least 0",
            ),
            (
                "weight_floor",
                self.weight_floor,
                self.weight_floor > 0.0 && self.weight_floor <= 1.0,
                "must be in (0, 1] (the largest image weight is 1)",
            ),
        ] {
            if !(value.is_finite() && ok) {
                return Err(FusionError::Parameter {
                    field,
                    value,
                    expected,
                });
            }
        }
        Ok(())
    }
}

/// The scalar of a stencil: `f64` for the system's operator (CG and every reported residual),
/// `f32` inside the preconditioner (half the memory traffic, twice the SIMD width; a
/// preconditioner only has to be close).
pub(super) trait Real:
    Copy
    + Default
    + PartialEq
    + std::fmt::Debug
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
{
    fn from_f64(v: f64) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
}

impl Real for f32 {
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}

/// `v[start .. start + n]`.
#[inline(always)]
fn win<T>(v: &[T], start: usize, n: usize) -> &[T] {
    &v[start..start + n]
}

/// The padding before and after the cells of a `cols`-wide grid: two rows and two cells, so
/// that every 13-point neighbour of every cell is inside the array (and 0 outside the grid).
fn padding(cols: usize) -> usize {
    2 * cols + 2
}

/// A padded grid vector of `rows * cols` cells (zeros in the padding): cell `i` is at
/// `padding(cols) + i`.
fn padded<T: Real>(rows: usize, cols: usize) -> Vec<T> {
    vec![T::default(); rows * cols + 2 * padding(cols)]
}

/// A symmetric 13-point operator on a grid, assembled: the diagonal and, for
/// each cell `i`, the coefficient of its pair with the cell one or two to the east (`e1`,
/// `e2`), one or two to the south (`s1`, `s2`), south-east (`se`) and south-west (`sw`).
///
/// Every array, and every vector the operator is applied to, is padded (see [`padding`]). A
/// pair that would leave the grid has coefficient 0 (so the wrap of `i ± 1` across a row end
/// multiplies nothing) and the padding is 0, so one branch-free loop serves every row.
#[derive(Debug, Clone, PartialEq)]
struct Stencil<T> {
    rows: usize,
    cols: usize,
    pad: usize,
    diag: Vec<T>,
    e1: Vec<T>,
    e2: Vec<T>,
    s1: Vec<T>,
    s2: Vec<T>,
    se: Vec<T>,
    sw: Vec<T>,
}

/// The 12 neighbours' coefficients and values along one row of a [`Stencil`].
struct RowView<'a, T> {
    // Coefficients: stored at the cell (east, south) and at the neighbour (west, north).
    ce1: &'a [T],
    ce2: &'a [T],
    cs1: &'a [T],
    cs2: &'a [T],
    cse: &'a [T],
    csw: &'a [T],
    cw1: &'a [T],
    cw2: &'a [T],
    cn1: &'a [T],
    cn2: &'a [T],
    cnw: &'a [T],
    cne: &'a [T],
    // Values of the neighbours.
    xe1: &'a [T],
    xe2: &'a [T],
    xs1: &'a [T],
    xs2: &'a [T],
    xse: &'a [T],
    xsw: &'a [T],
    xw1: &'a [T],
    xw2: &'a [T],
    xn1: &'a [T],
    xn2: &'a [T],
    xnw: &'a [T],
    xne: &'a [T],
}

impl<T: Real> RowView<'_, T> {
    /// The terms from the rows above and below.
    #[inline(always)]
    fn vertical(&self, j: usize) -> T {
        self.cs1[j] * self.xs1[j]
            + self.cs2[j] * self.xs2[j]
            + self.cse[j] * self.xse[j]
            + self.csw[j] * self.xsw[j]
            + self.cn1[j] * self.xn1[j]
            + self.cn2[j] * self.xn2[j]
            + self.cnw[j] * self.xnw[j]
            + self.cne[j] * self.xne[j]
    }

    #[inline(always)]
    fn east(&self, j: usize) -> T {
        self.ce1[j] * self.xe1[j] + self.ce2[j] * self.xe2[j]
    }

    #[inline(always)]
    fn west(&self, j: usize) -> T {
        self.cw1[j] * self.xw1[j] + self.cw2[j] * self.xw2[j]
    }
}

impl<T: Real> Stencil<T> {
    fn zeros(rows: usize, cols: usize) -> Stencil<T> {
        let z = || padded::<T>(rows, cols);
        Stencil {
            rows,
            cols,
            pad: padding(cols),
            diag: z(),
            e1: z(),
            e2: z(),
            s1: z(),
            s2: z(),
            se: z(),
            sw: z(),
        }
    }

    fn len(&self) -> usize {
        self.rows * self.cols
    }

    /// The neighbours of the row starting at padded index `p` in the padded vector `x`.
    #[inline(always)]
    fn row_view<'a>(&'a self, x: &'a [T], p: usize) -> RowView<'a, T> {
        let n = self.cols;
        RowView {
            ce1: win(&self.e1, p, n),
            ce2: win(&self.e2, p, n),
            cs1: win(&self.s1, p, n),
            cs2: win(&self.s2, p, n),
            cse: win(&self.se, p, n),
            csw: win(&self.sw, p, n),
            cw1: win(&self.e1, p - 1, n),
            cw2: win(&self.e2, p - 2, n),
            cn1: win(&self.s1, p - n, n),
            cn2: win(&self.s2, p - 2 * n, n),
            cnw: win(&self.se, p - n - 1, n),
            cne: win(&self.sw, p - n + 1, n),
            xe1: win(x, p + 1, n),
            xe2: win(x, p + 2, n),
            xs1: win(x, p + n, n),
            xs2: win(x, p + 2 * n, n),
            xse: win(x, p + n + 1, n),
            xsw: win(x, p + n - 1, n),
            xw1: win(x, p - 1, n),
            xw2: win(x, p - 2, n),
            xn1: win(x, p - n, n),
            xn2: win(x, p - 2 * n, n),
            xnw: win(x, p - n - 1, n),
            xne: win(x, p - n + 1, n),
        }
    }

    /// `out = b − A x` (padded vectors).
    fn residual(&self, b: &[T], x: &[T], out: &mut [T]) {
        let n = self.cols;
        for r in 0..self.rows {
            let p = self.pad + r * n;
            let v = self.row_view(x, p);
            let (d, xc, bc) = (win(&self.diag, p, n), win(x, p, n), win(b, p, n));
            let o = &mut out[p..p + n];
            for j in 0..n {
                o[j] = bc[j] - d[j] * xc[j] - (v.vertical(j) + v.east(j) + v.west(j));
            }
        }
    }
}

/// The `L D Lᵀ` factors of every row's block of a [`Stencil`] (the pentadiagonal coupling of
/// a row with itself: `diag`, `e1`, `e2`), for line Gauss-Seidel: `l1[j]`, `l2[j]` are the
/// unit lower factor's entries one and two left of the diagonal, `inv_d[j]` is `1 / D_j`
/// (padded like the stencil).
#[derive(Debug, Clone)]
struct RowFactors {
    l1: Vec<f32>,
    l2: Vec<f32>,
    inv_d: Vec<f32>,
}

impl RowFactors {
    /// `A_{j,j−2} = l2_j D_{j−2}`, `A_{j,j−1} = l1_j D_{j−1} + l2_j D_{j−2} l1_{j−1}`,
    /// `A_jj = D_j + l1_j² D_{j−1} + l2_j² D_{j−2}`, in `f64` (each block is SPD, being a
    /// principal block of `A`).
    fn new(op: &Operator) -> RowFactors {
        match op {
            Operator::Energy(e) => {
                let v = e.view();
                RowFactors::factor(op, |i, j| v.row_block(i, j))
            }
            Operator::Assembled(s) => RowFactors::factor(op, |i, _| (s.diag[i], s.e1[i], s.e2[i])),
        }
    }

    /// The factors from `block(i, j) = (A_ii, A_{i,i+1}, A_{i,i+2})` at padded index `i`,
    /// column `j`.
    fn factor(op: &Operator, block: impl Fn(usize, usize) -> (f32, f32, f32)) -> RowFactors {
        let (rows, n, pad) = (op.rows(), op.cols(), op.pad());
        let mut f = RowFactors {
            l1: padded(rows, n),
            l2: padded(rows, n),
            inv_d: padded(rows, n),
        };
        // Four rows at a time: the recurrences are independent, so their divisions overlap.
        const LANES: usize = 4;
        for r0 in (0..rows).step_by(LANES) {
            let lanes = LANES.min(rows - r0);
            // Per lane: D and 1 / D of the previous two cells, l1 of the previous cell, and
            // A_{j−1,j}, A_{j−2,j} (all 0 before the row starts, which zeroes l1, l2 there).
            let z = [0.0f64; LANES];
            let (mut d1, mut d2, mut i1, mut i2, mut l1p) = (z, z, z, z, z);
            let (mut e1p, mut e2p, mut e2pp) = (z, z, z);
            for j in 0..n {
                for k in 0..lanes {
                    let i = pad + (r0 + k) * n + j;
                    let (dv, e1, e2) = block(i, j);
                    let l2 = e2pp[k] * i2[k];
                    let l1 = (e1p[k] - l2 * d2[k] * l1p[k]) * i1[k];
                    let d =
                        (f64::from(dv) - l1 * l1 * d1[k] - l2 * l2 * d2[k]).max(f64::MIN_POSITIVE);
                    let inv = 1.0 / d;
                    f.l1[i] = l1 as f32;
                    f.l2[i] = l2 as f32;
                    f.inv_d[i] = inv as f32;
                    (d2[k], d1[k], i2[k], i1[k], l1p[k]) = (d1[k], d, i1[k], inv, l1);
                    (e1p[k], e2pp[k], e2p[k]) = (f64::from(e1), e2p[k], f64::from(e2));
                }
            }
        }
        f
    }
}

impl Operator {
    /// One sweep of line Gauss-Seidel: each row solved exactly (its pentadiagonal block, by
    /// the factors `f`) with the other rows held. The rows go by colour `r mod 3` (0, 1, 2
    /// forward; 2, 1, 0 backward, so that a forward and a backward sweep are adjoint and the
    /// V-cycle stays symmetric). The 13-point stencil couples rows at most two apart, so the
    /// rows of one colour are independent: they are solved two at a time, interleaving the
    /// two rows' recurrences (the substitutions are one long dependency chain per row, which
    /// is what bounds a sweep). `t` is scratch, two rows.
    fn line_gauss_seidel(
        &self,
        f: &RowFactors,
        b: &[f32],
        x: &mut [f32],
        t: &mut [f32],
        forward: bool,
    ) {
        let (n, rows, pad) = (self.cols(), self.rows(), self.pad());
        let (t0, t1) = t.split_at_mut(n);
        let t1 = &mut t1[..n];
        for c in 0..3 {
            let colour = if forward { c } else { 2 - c };
            let mut r = colour;
            while r < rows {
                let pair = r + 3 < rows;
                let rows_here = if pair { [r, r + 3] } else { [r, r] };
                // Right-hand sides: b minus the other rows' terms (none of this colour).
                self.row_rhs(b, x, rows_here[0], t0);
                if pair {
                    self.row_rhs(b, x, rows_here[1], t1);
                }
                let (pa, pb) = (pad + rows_here[0] * n, pad + rows_here[1] * n);
                let (la1, la2, ia) = (win(&f.l1, pa, n), win(&f.l2, pa, n), win(&f.inv_d, pa, n));
                let (lb1, lb2, ib) = (win(&f.l1, pb, n), win(&f.l2, pb, n), win(&f.inv_d, pb, n));
                // L w = t (in place), both rows at once.
                let (mut a1, mut a2, mut b1, mut b2) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
                for j in 0..n {
                    let wa = t0[j] - la2[j] * a2 - la1[j] * a1;
                    let wb = t1[j] - lb2[j] * b2 - lb1[j] * b1;
                    t0[j] = wa;
                    t1[j] = wb;
                    (a2, a1, b2, b1) = (a1, wa, b1, wb);
                }
                // Lᵀ x = D⁻¹ w: x_j = w_j / D_j − l1_{j+1} x_{j+1} − l2_{j+2} x_{j+2}, in
                // place; `ka1 = l1_{j+1}`, `ka2 = l2_{j+1}`, `ka3 = l2_{j+2}` of row a (kb:
                // row b).
                let (mut a1, mut a2, mut b1, mut b2) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
                let (mut ka1, mut ka2, mut ka3) = (0.0f32, 0.0f32, 0.0f32);
                let (mut kb1, mut kb2, mut kb3) = (0.0f32, 0.0f32, 0.0f32);
                for j in (0..n).rev() {
                    let va = t0[j] * ia[j] - ka3 * a2 - ka1 * a1;
                    let vb = t1[j] * ib[j] - kb3 * b2 - kb1 * b1;
                    t0[j] = va;
                    t1[j] = vb;
                    (a2, a1, b2, b1) = (a1, va, b1, vb);
                    (ka3, ka2, ka1) = (ka2, la2[j], la1[j]);
                    (kb3, kb2, kb1) = (kb2, lb2[j], lb1[j]);
                }
                x[pa..pa + n].copy_from_slice(t0);
                if pair {
                    x[pb..pb + n].copy_from_slice(t1);
                }
                r += if pair { 6 } else { 3 };
            }
        }
    }
}

impl Stencil<f64> {
    /// The dense matrix (row-major, `len²`), for the coarsest level.
    fn to_dense(&self) -> Vec<f64> {
        let (n, cols, pad) = (self.len(), self.cols, self.pad);
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            a[i * n + i] = self.diag[pad + i];
            for (coef, off) in [
                (&self.e1, 1),
                (&self.e2, 2),
                (&self.s1, cols),
                (&self.s2, 2 * cols),
                (&self.se, cols + 1),
                (&self.sw, cols - 1),
            ] {
                let j = i + off;
                let v = coef[pad + i];
                if j < n && v != 0.0 {
                    a[i * n + j] += v;
                    a[j * n + i] += v;
                }
            }
        }
        a
    }
}

/// The data term of a level as a symmetric 9-point operator (diagonal, east, south,
/// south-east, south-west pairs; not padded): diagonal on the finest grid (the off-diagonal
/// vectors are then empty), `Pᵀ K P` below.
#[derive(Debug, Clone)]
struct Data9 {
    diag: Vec<f64>,
    e1: Vec<f64>,
    s1: Vec<f64>,
    se: Vec<f64>,
    sw: Vec<f64>,
}

/// `v[i]`, or 0 for an empty vector.
#[inline(always)]
fn or_zero(v: &[f64], i: usize) -> f64 {
    v.get(i).copied().unwrap_or(0.0)
}

impl Data9 {
    fn zeros(n: usize) -> Data9 {
        Data9 {
            diag: vec![0.0; n],
            e1: vec![0.0; n],
            s1: vec![0.0; n],
            se: vec![0.0; n],
            sw: vec![0.0; n],
        }
    }

    /// Adds `v` to the coefficient of the unordered pair of cells (r0, c0), (r1, c1) of a
    /// `cols`-wide grid (the diagonal when they are one cell). Pairs farther apart than one
    /// cell in each direction do not occur in a Galerkin product of a 9-point operator with
    /// bilinear prolongation.
    fn add(&mut self, cols: usize, (r0, c0): (usize, usize), (r1, c1): (usize, usize), v: f64) {
        let ((ra, ca), (rb, cb)) = if (r0, c0) <= (r1, c1) {
            ((r0, c0), (r1, c1))
        } else {
            ((r1, c1), (r0, c0))
        };
        let i = ra * cols + ca;
        match (rb - ra, cb as isize - ca as isize) {
            (0, 0) => self.diag[i] += v,
            (0, 1) => self.e1[i] += v,
            (1, 0) => self.s1[i] += v,
            (1, 1) => self.se[i] += v,
            (1, -1) => self.sw[i] += v,
            _ => {}
        }
    }
}

/// The energy's terms on one grid level: per-term weights (already multiplied by `μ`, `2μ`
/// for the mixed term; padded like a [`Stencil`], 0 where the term does not exist), the
/// tension along rows and columns, and the data operator.
#[derive(Debug, Clone)]
struct Terms {
    rows: usize,
    cols: usize,
    pad: usize,
    /// Weight of `(D_cc y)_i²`.
    row: Vec<f64>,
    /// Weight of `(D_rr y)_i²`.
    col: Vec<f64>,
    /// Weight of `(D_rc y)_q²`.
    mixed: Vec<f64>,
    tension_x: f64,
    tension_y: f64,
    data: Data9,
}

/// The 13 coefficients of one cell of [`Terms`], by the formulas of [`Terms::assemble`].
#[derive(Debug, Clone, Copy)]
struct Coefficients {
    diag: f64,
    e1: f64,
    e2: f64,
    s1: f64,
    s2: f64,
    se: f64,
    sw: f64,
}

impl Terms {
    fn len(&self) -> usize {
        self.rows * self.cols
    }

    /// The coefficients at cell (r, k): each is the sum over the terms that couple the pair.
    /// With `a, b, c` the row, column and mixed weights (0 where a term does not exist):
    /// `e1_i = −2 (a_i + a_{i+1}) − c_i − c_{i−cols} − τx`, `e2_i = a_{i+1}`,
    /// `s1_i = −2 (b_i + b_{i+cols}) − c_i − c_{i−1} − τy`, `s2_i = b_{i+cols}`, `se_i = c_i`,
    /// `sw_i = c_{i−1}`, and the diagonal `a_{i−1} + 4 a_i + a_{i+1} + b_{i−cols} + 4 b_i +
    /// b_{i+cols}` plus the four quads around the cell and the tension of its edges; then
    /// the data operator.
    #[inline(always)]
    fn coefficients(&self, r: usize, k: usize) -> Coefficients {
        let (rows, cols, n) = (self.rows, self.cols, self.cols);
        let (a, b, c, d) = (&self.row, &self.col, &self.mixed, &self.data);
        let (tx, ty) = (self.tension_x, self.tension_y);
        let (north, south, west, east) = (r > 0, r + 1 < rows, k > 0, k + 1 < cols);
        let i = r * cols + k;
        let p = self.pad + i;
        let edges = tx * f64::from(u8::from(east) + u8::from(west))
            + ty * f64::from(u8::from(north) + u8::from(south));
        let mut out = Coefficients {
            diag: a[p - 1]
                + 4.0 * a[p]
                + a[p + 1]
                + b[p - n]
                + 4.0 * b[p]
                + b[p + n]
                + c[p]
                + c[p - 1]
                + c[p - n]
                + c[p - n - 1]
                + edges
                + d.diag[i],
            e1: 0.0,
            e2: 0.0,
            s1: 0.0,
            s2: 0.0,
            se: 0.0,
            sw: 0.0,
        };
        if east {
            out.e1 = -2.0 * (a[p] + a[p + 1]) - c[p] - c[p - n] - tx + or_zero(&d.e1, i);
            out.e2 = a[p + 1];
        }
        if south {
            out.s1 = -2.0 * (b[p] + b[p + n]) - c[p] - c[p - 1] - ty + or_zero(&d.s1, i);
            out.s2 = b[p + n];
            out.se = c[p] + or_zero(&d.se, i);
            if west {
                out.sw = c[p - 1] + or_zero(&d.sw, i);
            }
        }
        out
    }

    /// The assembled stencil `A` in precision `T`.
    fn assemble<T: Real>(&self) -> Stencil<T> {
        let mut s = Stencil::zeros(self.rows, self.cols);
        for r in 0..self.rows {
            for k in 0..self.cols {
                let p = self.pad + r * self.cols + k;
                let co = self.coefficients(r, k);
                s.diag[p] = T::from_f64(co.diag);
                s.e1[p] = T::from_f64(co.e1);
                s.e2[p] = T::from_f64(co.e2);
                s.s1[p] = T::from_f64(co.s1);
                s.s2[p] = T::from_f64(co.s2);
                s.se[p] = T::from_f64(co.se);
                s.sw[p] = T::from_f64(co.sw);
            }
        }
        s
    }

    /// The diagonal of `A` (padded).
    fn diagonal(&self) -> Vec<f64> {
        let mut d = padded(self.rows, self.cols);
        for r in 0..self.rows {
            for k in 0..self.cols {
                d[self.pad + r * self.cols + k] = self.coefficients(r, k).diag;
            }
        }
        d
    }

    /// `out = A x` (`RESIDUAL`: `out = b − A x`) on padded `f64` vectors in energy form (see
    /// [`EnergyView`]), with `diag` the diagonal of `A`. Returns `xᵀ A x` (for `RESIDUAL`, 0),
    /// which conjugate gradients needs. Only for a level whose data operator is diagonal.
    fn apply_rows<const RESIDUAL: bool>(
        &self,
        diag: &[f64],
        b: &[f64],
        x: &[f64],
        out: &mut [f64],
    ) -> f64 {
        let view = EnergyView {
            rows: self.rows,
            cols: self.cols,
            pad: self.pad,
            a: &self.row,
            b: &self.col,
            c: &self.mixed,
            diag,
            tx: self.tension_x,
            ty: self.tension_y,
        };
        view.apply::<RESIDUAL>(b, x, out)
    }

    fn can_coarsen(&self) -> bool {
        self.len() > COARSEST_CELLS && (self.rows >= MIN_COARSEN || self.cols >= MIN_COARSEN)
    }

    /// The next level down and the transfer to it (see [`Multigrid`]).
    fn coarsen(&self) -> (Terms, Transfer) {
        let (py, ry) = parents(self.rows);
        let (px, rx) = parents(self.cols);
        let cr = if ry == 2 {
            self.rows / 2 + 1
        } else {
            self.rows
        };
        let cc = if rx == 2 {
            self.cols / 2 + 1
        } else {
            self.cols
        };
        let (fr, fc) = (self.rows, self.cols);
        let n = cr * cc;
        let (fpad, cpad) = (self.pad, padding(cc));
        // Each coarse term's weight: the mean of the fine terms of its kind that exist in its
        // window (full weighting for the row and column terms, the fine quads inside a coarse
        // quad for the mixed one), scaled to the coarse spacing.
        let (rxf, ryf) = (rx as f64, ry as f64);
        let cy: Vec<_> = (0..cr).map(|r| full_weighting(ry, r, fr)).collect();
        let cx: Vec<_> = (0..cc).map(|c| full_weighting(rx, c, fc)).collect();
        let qy: Vec<_> = (0..cr).map(|r| quads(ry, r, fr)).collect();
        let qx: Vec<_> = (0..cc).map(|c| quads(rx, c, fc)).collect();
        // Where a term exists along one dimension of `len` cells: everywhere, away from both
        // ends (a second difference), or before the last cell (a quad).
        let every = |len: usize| vec![true; len];
        let inner = |len: usize| (0..len).map(|k| k >= 1 && k + 1 < len).collect::<Vec<_>>();
        let quad = |len: usize| (0..len).map(|k| k + 1 < len).collect::<Vec<_>>();
        let fine = Grid {
            rows: fr,
            cols: fc,
            pad: fpad,
        };
        let coarse = Grid {
            rows: cr,
            cols: cc,
            pad: cpad,
        };
        let row = masked_mean(
            &self.row,
            fine,
            coarse,
            (&every(fr), &inner(fc)),
            (&every(cr), &inner(cc)),
            (&cy, &cx),
            ryf / (rxf * rxf * rxf),
        );
        let col = masked_mean(
            &self.col,
            fine,
            coarse,
            (&inner(fr), &every(fc)),
            (&inner(cr), &every(cc)),
            (&cy, &cx),
            rxf / (ryf * ryf * ryf),
        );
        let mixed = masked_mean(
            &self.mixed,
            fine,
            coarse,
            (&quad(fr), &quad(fc)),
            (&quad(cr), &quad(cc)),
            (&qy, &qx),
            1.0 / (rxf * ryf),
        );
        // Galerkin data operator Pᵀ D P: each stored fine pair (i, j, v) adds
        // p_iI v p_jJ to the coarse pairs (I, J) of their parents.
        let mut data = Data9::zeros(n);
        let d = &self.data;
        // On the finest level the data operator is diagonal (and sparse): only its nonzero
        // cells contribute.
        let diagonal_only = d.e1.is_empty();
        for r in 0..fr {
            for c in 0..fc {
                let i = r * fc + c;
                if diagonal_only && d.diag[i] == 0.0 {
                    continue;
                }
                // (neighbour cell, coefficient) pairs stored at i, the diagonal first.
                let pairs = [
                    ((r, c), d.diag[i]),
                    ((r, c + 1), or_zero(&d.e1, i)),
                    ((r + 1, c), or_zero(&d.s1, i)),
                    ((r + 1, c + 1), or_zero(&d.se, i)),
                    ((r + 1, c.wrapping_sub(1)), or_zero(&d.sw, i)),
                ];
                for (k, ((rj, cj), v)) in pairs.into_iter().enumerate() {
                    // A pair leaving the grid has coefficient 0 (and `cj` may have wrapped).
                    if v == 0.0 || rj >= fr || cj >= fc {
                        continue;
                    }
                    for &(ra, wa) in &py[r] {
                        for &(ca, wb) in &px[c] {
                            for &(rb, wc) in &py[rj] {
                                for &(cb, wd) in &px[cj] {
                                    let u = wa * wb * v * wc * wd;
                                    if u == 0.0 {
                                        continue;
                                    }
                                    if k == 0 {
                                        // A fine diagonal: each unordered coarse pair once.
                                        if (ra, ca) <= (rb, cb) {
                                            data.add(cc, (ra, ca), (rb, cb), u);
                                        }
                                    } else if (ra, ca) == (rb, cb) {
                                        data.add(cc, (ra, ca), (rb, cb), 2.0 * u);
                                    } else {
                                        data.add(cc, (ra, ca), (rb, cb), u);
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        let f32s = |v: &[(usize, f64); 3]| v.map(|(i, w)| (i, w as f32));
        let p32 = |v: &Parents| v.map(|(i, w)| (i, w as f32));
        let transfer = Transfer {
            fine_rows: fr,
            fine_cols: fc,
            coarse_rows: cr,
            coarse_cols: cc,
            py: py.iter().map(p32).collect(),
            px: px.iter().map(p32).collect(),
            cy: cy.iter().map(f32s).collect(),
            cx: cx.iter().map(f32s).collect(),
        };
        let coarse = Terms {
            rows: cr,
            cols: cc,
            pad: cpad,
            row,
            col,
            mixed,
            tension_x: self.tension_x * ryf / rxf,
            tension_y: self.tension_y * rxf / ryf,
            data,
        };
        (coarse, transfer)
    }
}

/// Fine cells (index, weight) feeding one coarse cell along one dimension.
type Window<const N: usize> = [(usize, f64); N];

/// A grid's shape and padding.
#[derive(Debug, Clone, Copy)]
struct Grid {
    rows: usize,
    cols: usize,
    pad: usize,
}

/// The coarse weights of one kind of term: at each coarse cell where the term exists, the
/// weighted mean of the fine terms that exist in its window, times `scale`. Fine terms exist
/// on the product of `fine_ok.0` (rows) and `fine_ok.1` (columns), so the masked mean is
/// separable: a gather along each fine row (`windows.1`), then along the columns
/// (`windows.0`), divided by the product of the masked weight sums.
fn masked_mean<const N: usize>(
    values: &[f64],
    fine: Grid,
    coarse: Grid,
    fine_ok: (&[bool], &[bool]),
    coarse_ok: (&[bool], &[bool]),
    windows: (&[Window<N>], &[Window<N>]),
    scale: f64,
) -> Vec<f64> {
    let mut out = padded(coarse.rows, coarse.cols);
    let mask = |w: &[Window<N>], ok: &[bool]| -> Vec<Window<N>> {
        w.iter()
            .map(|w| w.map(|(k, v)| (k, if ok[k] { v } else { 0.0 })))
            .collect()
    };
    let wy = mask(windows.0, fine_ok.0);
    let wx = mask(windows.1, fine_ok.1);
    let sx: Vec<f64> = wx.iter().map(|w| w.iter().map(|(_, v)| v).sum()).collect();
    let mut line = vec![0.0; coarse.cols];
    for (r, w) in wy.iter().enumerate() {
        if !coarse_ok.0[r] {
            continue;
        }
        line.iter_mut().for_each(|v| *v = 0.0);
        let mut sy = 0.0;
        for &(f, v) in w {
            if v == 0.0 {
                continue;
            }
            sy += v;
            let src = win(values, fine.pad + f * fine.cols, fine.cols);
            for (l, m) in line.iter_mut().zip(&wx) {
                *l += v * m.iter().map(|(k, u)| u * src[*k]).sum::<f64>();
            }
        }
        let dst = &mut out[coarse.pad + r * coarse.cols..coarse.pad + (r + 1) * coarse.cols];
        for (c, d) in dst.iter_mut().enumerate() {
            let t = sy * sx[c];
            if coarse_ok.1[c] && t > 0.0 {
                *d = line[c] / t * scale;
            }
        }
    }
    out
}

/// A level's operator in energy form: the term weights `a, b, c` (padded, 0 where a term does
/// not exist), the tension and the diagonal of `A`, for a level whose data operator is
/// diagonal (the finest). The off-diagonal coefficients are formed on the fly by the formulas
/// of [`Terms::coefficients`], so a pass reads four arrays instead of an assembled stencil's
/// seven.
#[derive(Debug, Clone, Copy)]
struct EnergyView<'a, T> {
    rows: usize,
    cols: usize,
    pad: usize,
    a: &'a [T],
    b: &'a [T],
    c: &'a [T],
    diag: &'a [T],
    tx: T,
    ty: T,
}

impl<T: Real> EnergyView<'_, T> {
    /// `out = A x` (`RESIDUAL`: `out = b − A x`) on padded vectors; returns `xᵀ A x` (for
    /// `RESIDUAL`, 0).
    fn apply<const RESIDUAL: bool>(&self, b: &[T], x: &[T], out: &mut [T]) -> T {
        let (rows, n, pad) = (self.rows, self.cols, self.pad);
        let zero = T::default();
        let two = T::from_f64(2.0);
        // The tension of a row's east and west pairs (none past the row's ends).
        let east_t: Vec<T> = (0..n)
            .map(|j| if j + 1 < n { self.tx } else { zero })
            .collect();
        let west_t: Vec<T> = (0..n).map(|j| if j > 0 { self.tx } else { zero }).collect();
        let (east_t, west_t) = (&east_t[..n], &west_t[..n]);
        let mut xax = zero;
        for r in 0..rows {
            let p = pad + r * n;
            let ty_s = if r + 1 < rows { self.ty } else { zero };
            let ty_n = if r > 0 { self.ty } else { zero };
            let (a_w, a0, a_e) = (
                win(self.a, p - 1, n),
                win(self.a, p, n),
                win(self.a, p + 1, n),
            );
            let (b_n, b0, b_s) = (
                win(self.b, p - n, n),
                win(self.b, p, n),
                win(self.b, p + n, n),
            );
            let (c0, c_w, c_n, c_nw) = (
                win(self.c, p, n),
                win(self.c, p - 1, n),
                win(self.c, p - n, n),
                win(self.c, p - n - 1, n),
            );
            let d = win(self.diag, p, n);
            let x0 = win(x, p, n);
            let (xe1, xe2, xw1, xw2) = (
                win(x, p + 1, n),
                win(x, p + 2, n),
                win(x, p - 1, n),
                win(x, p - 2, n),
            );
            let (xs1, xs2, xn1, xn2) = (
                win(x, p + n, n),
                win(x, p + 2 * n, n),
                win(x, p - n, n),
                win(x, p - 2 * n, n),
            );
            let (xse, xsw, xnw, xne) = (
                win(x, p + n + 1, n),
                win(x, p + n - 1, n),
                win(x, p - n - 1, n),
                win(x, p - n + 1, n),
            );
            let bc = win(b, p, n);
            let o = &mut out[p..p + n];
            for j in 0..n {
                let e1 = zero - two * (a0[j] + a_e[j]) - c0[j] - c_n[j] - east_t[j];
                let w1 = zero - two * (a_w[j] + a0[j]) - c_w[j] - c_nw[j] - west_t[j];
                let s1 = zero - two * (b0[j] + b_s[j]) - c0[j] - c_w[j] - ty_s;
                let n1 = zero - two * (b_n[j] + b0[j]) - c_n[j] - c_nw[j] - ty_n;
                let ax = d[j] * x0[j]
                    + e1 * xe1[j]
                    + w1 * xw1[j]
                    + a_e[j] * xe2[j]
                    + a_w[j] * xw2[j]
                    + s1 * xs1[j]
                    + n1 * xn1[j]
                    + b_s[j] * xs2[j]
                    + b_n[j] * xn2[j]
                    + c0[j] * xse[j]
                    + c_w[j] * xsw[j]
                    + c_nw[j] * xnw[j]
                    + c_n[j] * xne[j];
                o[j] = if RESIDUAL { bc[j] - ax } else { ax };
            }
            if !RESIDUAL {
                // After the row, not inside it: a reduction in the loop would keep it scalar.
                xax = xax + dot_lanes(x0, o);
            }
        }
        xax
    }

    /// `t = b − (the terms of row r's neighbours in other rows)`, for the line smoother.
    fn row_rhs(&self, b: &[T], x: &[T], r: usize, t: &mut [T]) {
        let (rows, n) = (self.rows, self.cols);
        let p = self.pad + r * n;
        let zero = T::default();
        let two = T::from_f64(2.0);
        let ty_s = if r + 1 < rows { self.ty } else { zero };
        let ty_n = if r > 0 { self.ty } else { zero };
        let (b_n, b0, b_s) = (
            win(self.b, p - n, n),
            win(self.b, p, n),
            win(self.b, p + n, n),
        );
        let (c0, c_w, c_n, c_nw) = (
            win(self.c, p, n),
            win(self.c, p - 1, n),
            win(self.c, p - n, n),
            win(self.c, p - n - 1, n),
        );
        let (xs1, xs2, xn1, xn2) = (
            win(x, p + n, n),
            win(x, p + 2 * n, n),
            win(x, p - n, n),
            win(x, p - 2 * n, n),
        );
        let (xse, xsw, xnw, xne) = (
            win(x, p + n + 1, n),
            win(x, p + n - 1, n),
            win(x, p - n - 1, n),
            win(x, p - n + 1, n),
        );
        let bc = win(b, p, n);
        let t = &mut t[..n];
        for j in 0..n {
            let s1 = zero - two * (b0[j] + b_s[j]) - c0[j] - c_w[j] - ty_s;
            let n1 = zero - two * (b_n[j] + b0[j]) - c_n[j] - c_nw[j] - ty_n;
            let v = s1 * xs1[j]
                + n1 * xn1[j]
                + b_s[j] * xs2[j]
                + b_n[j] * xn2[j]
                + c0[j] * xse[j]
                + c_w[j] * xsw[j]
                + c_nw[j] * xnw[j]
                + c_n[j] * xne[j];
            t[j] = bc[j] - v;
        }
    }

    /// The coupling of padded cell `i` (in column `j`) with itself and with the next one and
    /// two cells of its row: `(A_ii, A_{i,i+1}, A_{i,i+2})`.
    #[inline(always)]
    fn row_block(&self, i: usize, j: usize) -> (T, T, T) {
        let n = self.cols;
        let tx = if j + 1 < n { self.tx } else { T::default() };
        let e1 = T::default()
            - T::from_f64(2.0) * (self.a[i] + self.a[i + 1])
            - self.c[i]
            - self.c[i - n]
            - tx;
        (self.diag[i], e1, self.a[i + 1])
    }
}

/// The finest level's operator in energy form, `f32` (see [`EnergyView`]).
#[derive(Debug, Clone)]
struct Energy32 {
    rows: usize,
    cols: usize,
    pad: usize,
    a: Vec<f32>,
    b: Vec<f32>,
    c: Vec<f32>,
    diag: Vec<f32>,
    tx: f32,
    ty: f32,
}

impl Energy32 {
    fn new(t: &Terms, diag: &[f64]) -> Energy32 {
        let f = |v: &[f64]| v.iter().map(|x| *x as f32).collect();
        Energy32 {
            rows: t.rows,
            cols: t.cols,
            pad: t.pad,
            a: f(&t.row),
            b: f(&t.col),
            c: f(&t.mixed),
            diag: f(diag),
            tx: t.tension_x as f32,
            ty: t.tension_y as f32,
        }
    }

    fn view(&self) -> EnergyView<'_, f32> {
        EnergyView {
            rows: self.rows,
            cols: self.cols,
            pad: self.pad,
            a: &self.a,
            b: &self.b,
            c: &self.c,
            diag: &self.diag,
            tx: self.tx,
            ty: self.ty,
        }
    }
}

/// A level's operator for the V-cycle: in energy form on the finest level, assembled below
/// (where the Galerkin data term is a 9-point operator).
#[derive(Debug, Clone)]
enum Operator {
    Energy(Energy32),
    Assembled(Stencil<f32>),
}

impl Operator {
    fn rows(&self) -> usize {
        match self {
            Operator::Energy(e) => e.rows,
            Operator::Assembled(s) => s.rows,
        }
    }

    fn cols(&self) -> usize {
        match self {
            Operator::Energy(e) => e.cols,
            Operator::Assembled(s) => s.cols,
        }
    }

    fn pad(&self) -> usize {
        padding(self.cols())
    }

    fn len(&self) -> usize {
        self.rows() * self.cols()
    }

    /// `out = b − A x` (padded vectors).
    fn residual(&self, b: &[f32], x: &[f32], out: &mut [f32]) {
        match self {
            Operator::Energy(e) => {
                let _ = e.view().apply::<true>(b, x, out);
            }
            Operator::Assembled(s) => s.residual(b, x, out),
        }
    }

    /// `t = b − (row r's terms in other rows)`.
    fn row_rhs(&self, b: &[f32], x: &[f32], r: usize, t: &mut [f32]) {
        match self {
            Operator::Energy(e) => e.view().row_rhs(b, x, r, t),
            Operator::Assembled(s) => {
                let n = s.cols;
                let p = s.pad + r * n;
                let v = s.row_view(x, p);
                let bc = win(b, p, n);
                let t = &mut t[..n];
                for j in 0..n {
                    t[j] = bc[j] - v.vertical(j);
                }
            }
        }
    }
}

/// The full-weighting window of coarse index `k` along a dimension of `len` fine cells:
/// fine cells `2k − 1, 2k, 2k + 1` with weights `½, 1, ½` (weight 0 for those outside), or
/// `k` alone when the dimension is not coarsened. It is also the coarse cell's column of `P`
/// (its children), so restriction `Pᵀ` gathers through it.
fn full_weighting(ratio: usize, k: usize, len: usize) -> [(usize, f64); 3] {
    if ratio == 1 {
        return [(k, 1.0), (k, 0.0), (k, 0.0)];
    }
    let c = 2 * k;
    let mut w = [(0, 0.0); 3];
    if c < len {
        w[0] = (c, 1.0);
    }
    if c >= 1 && c - 1 < len {
        w[1] = (c - 1, 0.5);
    }
    if c + 1 < len {
        w[2] = (c + 1, 0.5);
    }
    w
}

/// The fine quads (by their first row or column) inside coarse quad `k`, weight 1 each.
fn quads(ratio: usize, k: usize, len: usize) -> [(usize, f64); 2] {
    let mut w = [(0, 0.0); 2];
    for (slot, f) in (k * ratio..k * ratio + ratio).enumerate() {
        if f + 1 < len {
            w[slot] = (f, 1.0);
        }
    }
    w
}

/// The two parents of a fine index (coarse index, weight); a second weight 0 where there is
/// one parent.
type Parents = [(usize, f64); 2];

/// Linear-interpolation parents along one dimension of `len` cells, and the ratio (2 if it is
/// coarsened, 1 if it is kept). Coarse cell `k` sits on fine cell `2k`, and an odd fine cell
/// is the mean of its two neighbours. There are `len / 2 + 1` coarse cells: when `len` is
/// even the last one sits one cell past the grid's edge (it only feeds the last fine cell),
/// which keeps every coarse grid uniform, so the rediscretised coarse terms match the fine
/// ones up to the edge. (Extrapolating the last fine cell from inside instead leaves a
/// mismatch at the edge that took 24 iterations at 512² against 15 at 513².) `P` maps coarse
/// planes to fine planes.
fn parents(len: usize) -> (Vec<Parents>, usize) {
    if len < MIN_COARSEN {
        return ((0..len).map(|f| [(f, 1.0), (f, 0.0)]).collect(), 1);
    }
    let p = (0..len)
        .map(|f| {
            if f % 2 == 0 {
                [(f / 2, 1.0), (f / 2, 0.0)]
            } else {
                [(f / 2, 0.5), (f / 2 + 1, 0.5)]
            }
        })
        .collect();
    (p, 2)
}

/// Prolongation `P` (tensor product of the two 1-D interpolations) and restriction `Pᵀ`, on
/// padded `f32` vectors.
#[derive(Debug, Clone)]
struct Transfer {
    fine_rows: usize,
    fine_cols: usize,
    coarse_rows: usize,
    coarse_cols: usize,
    /// Parents of each fine row and column.
    py: Vec<[(usize, f32); 2]>,
    px: Vec<[(usize, f32); 2]>,
    /// Children of each coarse row and column.
    cy: Vec<[(usize, f32); 3]>,
    cx: Vec<[(usize, f32); 3]>,
}

impl Transfer {
    /// `coarse = Pᵀ fine`, gathering each coarse cell from its children; `row` (coarse-width)
    /// is scratch.
    fn restrict(&self, fine: &[f32], coarse: &mut [f32], row: &mut [f32]) {
        let (fc, cc) = (self.fine_cols, self.coarse_cols);
        let (fp, cp) = (padding(fc), padding(cc));
        let row = &mut row[..cc];
        for (r, children) in self.cy.iter().enumerate().take(self.coarse_rows) {
            let dst = &mut coarse[cp + r * cc..cp + (r + 1) * cc];
            dst.iter_mut().for_each(|v| *v = 0.0);
            for &(fr, wr) in children {
                if wr == 0.0 {
                    continue;
                }
                let f = win(fine, fp + fr * fc, fc);
                for (d, ch) in row.iter_mut().zip(&self.cx) {
                    *d = ch[0].1 * f[ch[0].0] + ch[1].1 * f[ch[1].0] + ch[2].1 * f[ch[2].0];
                }
                for (d, s) in dst.iter_mut().zip(row.iter()) {
                    *d += wr * s;
                }
            }
        }
    }

    /// `fine = P coarse` (`add`: `fine += P coarse`); `row` (coarse-width) is scratch.
    fn prolong(&self, coarse: &[f32], fine: &mut [f32], row: &mut [f32], add: bool) {
        let (fc, cc) = (self.fine_cols, self.coarse_cols);
        let (fp, cp) = (padding(fc), padding(cc));
        let row = &mut row[..cc];
        for r in 0..self.fine_rows {
            let [(a, wa), (b, wb)] = self.py[r];
            let ra = win(coarse, cp + a * cc, cc);
            let rb = win(coarse, cp + b * cc, cc);
            for ((d, &x), &y) in row.iter_mut().zip(ra).zip(rb) {
                *d = wa * x + wb * y;
            }
            let f = &mut fine[fp + r * fc..fp + (r + 1) * fc];
            for (v, &[(a, wa), (b, wb)]) in f.iter_mut().zip(&self.px) {
                let p = wa * row[a] + wb * row[b];
                *v = if add { *v + p } else { p };
            }
        }
    }
}

/// Per-term curvature weights in `[weight_floor, 1]`: `row[i]` of `(D_cc y)_i²`, `col[i]` of
/// `(D_rr y)_i²`, `mixed[q]` of `(D_rc y)_q²` (a quad by its top-left cell).
#[derive(Debug, Clone, PartialEq)]
pub struct CurvatureWeights {
    pub row: Vec<f64>,
    pub col: Vec<f64>,
    pub mixed: Vec<f64>,
}

/// Where a system's curvature weights come from.
#[derive(Debug, Clone, Copy)]
enum WeightSource<'a> {
    Unit,
    Image(&'a [f32]),
    Explicit(&'a CurvatureWeights),
}

/// The thin-plate system `A y = K z` of the module's energy.
#[derive(Debug, Clone)]
pub struct ThinPlateSystem {
    terms: Terms,
    /// Mean reading per cell (0 where there is none).
    data_target: Vec<f64>,
    /// The diagonal of `A` (padded).
    diag: Vec<f64>,
}

/// Whether the reading cells fix a plane: three of them not on one line.
fn fixes_a_plane(cols: usize, count: &[u32]) -> bool {
    let mut cells = count
        .iter()
        .enumerate()
        .filter(|(_, c)| **c > 0)
        .map(|(i, _)| ((i / cols) as i64, (i % cols) as i64));
    let Some(p0) = cells.next() else {
        return false;
    };
    let Some(p1) = cells.next() else {
        return false;
    };
    let (dr, dc) = (p1.0 - p0.0, p1.1 - p0.1);
    cells.any(|p| dr * (p.1 - p0.1) - dc * (p.0 - p0.0) != 0)
}

impl ThinPlateSystem {
    /// The system for `readings` and, optionally, an image registered to the grid (row-major,
    /// `rows * cols` values in [0, 1]; non-finite pixels count as dark).
    pub fn new(
        rows: usize,
        cols: usize,
        readings: &[Reading],
        image: Option<&[f32]>,
        params: &ThinPlateParams,
    ) -> Result<ThinPlateSystem, FusionError> {
        let source = image.map_or(WeightSource::Unit, WeightSource::Image);
        ThinPlateSystem::build(rows, cols, readings, source, params)
    }

    /// The system with explicit curvature weights `a, b, c` (each `rows * cols` long, indexed
    /// like the terms; values outside the grid's terms are ignored), for instance from another
    /// source than the image. Each weight is floored at `params.weight_floor` and capped at 1;
    /// a non-finite weight counts as the floor.
    pub fn with_weights(
        rows: usize,
        cols: usize,
        readings: &[Reading],
        weights: &CurvatureWeights,
        params: &ThinPlateParams,
    ) -> Result<ThinPlateSystem, FusionError> {
        ThinPlateSystem::build(
            rows,
            cols,
            readings,
            WeightSource::Explicit(weights),
            params,
        )
    }

    fn build(
        rows: usize,
        cols: usize,
        readings: &[Reading],
        source: WeightSource<'_>,
        params: &ThinPlateParams,
    ) -> Result<ThinPlateSystem, FusionError> {
        params.check()?;
        let (count, sum) = accumulate(rows, cols, readings)?;
        let n = rows * cols;
        let lengths: &[usize] = match source {
            WeightSource::Unit => &[],
            WeightSource::Image(img) => &[img.len()],
            WeightSource::Explicit(w) => &[w.row.len(), w.col.len(), w.mixed.len()],
        };
        if let Some(&got) = lengths.iter().find(|&&l| l != n) {
            return Err(FusionError::ImageSize {
                got,
                expected: n,
                rows,
                cols,
            });
        }
        let (row, col, mixed) = curvature_terms(rows, cols, source, params);
        let diag: Vec<f64> = count
            .iter()
            .map(|&c| params.lidar_weight * f64::from(c))
            .collect();
        let mut data_target = sum;
        for (t, &c) in data_target.iter_mut().zip(&count) {
            *t = if c > 0 { *t / f64::from(c) } else { 0.0 };
        }
        let tension = if params.tension_weight == 0.0 && !fixes_a_plane(cols, &count) {
            DEGENERATE_TENSION * params.curvature_weight
        } else {
            params.tension_weight
        };
        let terms = Terms {
            rows,
            cols,
            pad: padding(cols),
            row,
            col,
            mixed,
            tension_x: tension,
            tension_y: tension,
            data: Data9 {
                diag,
                e1: Vec::new(),
                s1: Vec::new(),
                se: Vec::new(),
                sw: Vec::new(),
            },
        };
        Ok(ThinPlateSystem {
            diag: terms.diagonal(),
            terms,
            data_target,
        })
    }

    pub fn rows(&self) -> usize {
        self.terms.rows
    }

    pub fn cols(&self) -> usize {
        self.terms.cols
    }

    pub fn len(&self) -> usize {
        self.terms.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn check_len(&self, got: usize) -> Result<(), FusionError> {
        super::check_len(got, self.len())
    }

    /// The right-hand side `K z`.
    pub fn rhs(&self) -> Vec<f64> {
        self.terms
            .data
            .diag
            .iter()
            .zip(&self.data_target)
            .map(|(k, z)| k * z)
            .collect()
    }

    /// `out = A x` (both `rows * cols` long): the matrix-free 13-point stencil.
    pub fn apply(&self, x: &[f64], out: &mut [f64]) -> Result<(), FusionError> {
        self.check_len(x.len())?;
        self.check_len(out.len())?;
        let xp = self.to_padded(x);
        let mut op = padded(self.rows(), self.cols());
        let _ = self
            .terms
            .apply_rows::<false>(&self.diag, &xp, &xp, &mut op);
        out.copy_from_slice(self.cells(&op));
        Ok(())
    }

    /// A cell vector in the padded layout of [`Stencil`].
    fn to_padded(&self, x: &[f64]) -> Vec<f64> {
        let mut p = padded(self.rows(), self.cols());
        let pad = self.terms.pad;
        p[pad..pad + x.len()].copy_from_slice(x);
        p
    }

    /// The cells of a padded vector.
    fn cells<'a>(&self, p: &'a [f64]) -> &'a [f64] {
        win(p, self.terms.pad, self.len())
    }

    /// The module's energy `E(y)`, term by term.
    pub fn energy(&self, y: &[f64]) -> Result<f64, FusionError> {
        self.check_len(y.len())?;
        let t = &self.terms;
        let (rows, cols) = (t.rows, t.cols);
        let mut e = 0.0;
        for r in 0..rows {
            for c in 0..cols {
                let i = r * cols + c;
                let k = t.data.diag[i];
                if k > 0.0 {
                    e += k * (y[i] - self.data_target[i]).powi(2);
                }
                let p = t.pad + i;
                if c >= 1 && c + 1 < cols {
                    e += t.row[p] * (y[i - 1] - 2.0 * y[i] + y[i + 1]).powi(2);
                }
                if r >= 1 && r + 1 < rows {
                    e += t.col[p] * (y[i - cols] - 2.0 * y[i] + y[i + cols]).powi(2);
                }
                if r + 1 < rows && c + 1 < cols {
                    let d = y[i] - y[i + 1] - y[i + cols] + y[i + cols + 1];
                    e += t.mixed[p] * d * d;
                }
                if c + 1 < cols {
                    e += t.tension_x * (y[i] - y[i + 1]).powi(2);
                }
                if r + 1 < rows {
                    e += t.tension_y * (y[i] - y[i + cols]).powi(2);
                }
            }
        }
        Ok(e)
    }

    /// `‖b − A y‖ / ‖b‖`.
    pub fn relative_residual(&self, y: &[f64]) -> Result<f64, FusionError> {
        self.check_len(y.len())?;
        let b = self.to_padded(&self.rhs());
        let yp = self.to_padded(y);
        let mut r = padded(self.rows(), self.cols());
        let _ = self.terms.apply_rows::<true>(&self.diag, &b, &yp, &mut r);
        Ok((dot(&r, &r) / dot(&b, &b).max(f64::MIN_POSITIVE)).sqrt())
    }

    /// The offset `z̄ = Σ k² z / Σ k²` that minimises `‖K (z − z̄)‖`. A constant costs nothing
    /// in the curvature (and tension) terms, so `A 1 = K 1` and the system in `y − z̄` has the
    /// right-hand side `K (z − z̄)`, no larger than `K z`.
    fn offset(&self) -> f64 {
        let d = &self.terms.data.diag;
        let num: f64 = d
            .iter()
            .zip(&self.data_target)
            .map(|(k, z)| k * k * z)
            .sum();
        let den: f64 = d.iter().map(|k| k * k).sum();
        if den > 0.0 { num / den } else { 0.0 }
    }
}

/// The padded row, column and mixed term weights (`μ a`, `μ b`, `2μ c`, 0 where a term does
/// not exist) from `source`, whose lengths are checked.
fn curvature_terms(
    rows: usize,
    cols: usize,
    source: WeightSource<'_>,
    params: &ThinPlateParams,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mu = params.curvature_weight;
    let pad = padding(cols);
    let mut row = padded(rows, cols);
    let mut col = padded(rows, cols);
    let mut mixed = padded(rows, cols);
    let floor = params.weight_floor;
    let clamp = |w: f64| {
        if w.is_finite() {
            w.clamp(floor, 1.0)
        } else {
            floor
        }
    };
    // Shading coefficients (only when asked for) and image values.
    let shading = match source {
        WeightSource::Image(img) if params.shading => Some(shading_coefficients(img)),
        _ => None,
    };
    let q = |i: usize| shading.as_ref().map_or(1.0, |q| q[i]);
    let gamma = params.contrast;
    let x = |img: &[f32], i: usize| {
        let v = img[i];
        if v.is_finite() { f64::from(v) } else { 0.0 }
    };
    for r in 0..rows {
        for k in 0..cols {
            let i = r * cols + k;
            let p = pad + i;
            let has_row = k >= 1 && k + 1 < cols;
            let has_col = r >= 1 && r + 1 < rows;
            let has_mixed = r + 1 < rows && k + 1 < cols;
            let (a, b, c) = match source {
                WeightSource::Unit => (1.0, 1.0, 1.0),
                WeightSource::Explicit(w) => (clamp(w.row[i]), clamp(w.col[i]), clamp(w.mixed[i])),
                WeightSource::Image(img) => {
                    // q · exp(−γ · the largest image step in the stencil), floored; exp is
                    // monotone, so one exp per term.
                    let step = |u: usize, v: usize| (x(img, u) - x(img, v)).abs();
                    let weight = |qs: f64, g: f64| (qs * (-gamma * g).exp()).max(floor);
                    let a = if has_row {
                        let qs = q(i - 1).min(q(i)).min(q(i + 1));
                        weight(qs, step(i - 1, i).max(step(i, i + 1)))
                    } else {
                        0.0
                    };
                    let b = if has_col {
                        let qs = q(i - cols).min(q(i)).min(q(i + cols));
                        weight(qs, step(i - cols, i).max(step(i, i + cols)))
                    } else {
                        0.0
                    };
                    let c = if has_mixed {
                        let (e, s, se) = (i + 1, i + cols, i + cols + 1);
                        let qs = q(i).min(q(e)).min(q(s)).min(q(se));
                        let g = step(i, e).max(step(s, se)).max(step(i, s)).max(step(e, se));
                        weight(qs, g)
                    } else {
                        0.0
                    };
                    (a, b, c)
                }
            };
            if has_row {
                row[p] = mu * a;
            }
            if has_col {
                col[p] = mu * b;
            }
            if has_mixed {
                mixed[p] = 2.0 * mu * c;
            }
        }
    }
    (row, col, mixed)
}

/// The image weights `(a, b, c)` of the row, column and mixed terms (see the module docs),
/// indexed like the terms (a quad by its top-left cell; 0 where a term does not exist).
pub fn image_weights(
    rows: usize,
    cols: usize,
    img: &[f32],
    params: &ThinPlateParams,
) -> Result<CurvatureWeights, FusionError> {
    params.check()?;
    let n = rows * cols;
    if img.len() != n {
        return Err(FusionError::ImageSize {
            got: img.len(),
            expected: n,
            rows,
            cols,
        });
    }
    let unit = ThinPlateParams {
        curvature_weight: 1.0,
        ..*params
    };
    let (row, col, mixed) = curvature_terms(rows, cols, WeightSource::Image(img), &unit);
    let pad = padding(cols);
    Ok(CurvatureWeights {
        row: win(&row, pad, n).to_vec(),
        col: win(&col, pad, n).to_vec(),
        mixed: win(&mixed, pad, n).iter().map(|v| v / 2.0).collect(),
    })
}

/// `Σ a_i b_i` with eight partial sums, so that it vectorises (a single running sum is one
/// dependency chain, which strict floating point may not reorder).
pub(super) fn dot_lanes<T: Real>(a: &[T], b: &[T]) -> T {
    const LANES: usize = 8;
    let mut acc = [T::default(); LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..LANES {
            acc[k] = acc[k] + x[k] * y[k];
        }
    }
    let mut s = T::default();
    for (x, y) in ra.iter().zip(rb) {
        s = s + *x * *y;
    }
    acc.iter().fold(s, |t, v| t + *v)
}

/// One level of the hierarchy and its buffers (padded, `f32`).
#[derive(Debug, Clone)]
struct Level {
    op: Operator,
    /// The row blocks' factors, for the line smoother.
    lines: RowFactors,
    b: Vec<f32>,
    x: Vec<f32>,
    r: Vec<f32>,
    /// Two rows of scratch.
    row: Vec<f32>,
}

impl Level {
    fn new(op: Operator) -> Level {
        let z = || padded::<f32>(op.rows(), op.cols());
        Level {
            b: z(),
            x: z(),
            r: z(),
            row: vec![0.0; 2 * op.cols()],
            lines: RowFactors::new(&op),
            op,
        }
    }
}

/// Symmetric sweeps on the coarsest level when its dense factor fails (it should not: the
/// coarse operator is SPD).
const COARSEST_FALLBACK_SWEEPS: usize = 50;

/// Line Gauss-Seidel sweeps before (and after) each coarse correction.
pub const DEFAULT_SWEEPS: usize = 2;

/// The geometric multigrid V-cycle for a [`ThinPlateSystem`], used as the CG preconditioner.
///
/// - **Grids.** A dimension of at least 5 cells is halved: coarse cell `k` sits on fine cell
///   `2k` (vertex-centred), and the prolongation `P` is bilinear (the tensor product of 1-D
///   linear interpolation), so `P` maps coarse planes to fine planes, the null space of the
///   curvature terms. Restriction is `Pᵀ` (full weighting), which keeps the preconditioner
///   symmetric. An even-length dimension gets `len / 2 + 1` coarse cells, the last one just
///   past the edge, so that every coarse grid stays uniform (see `parents`).
/// - **Coarse operators.** The curvature terms are rediscretised on the coarse grid: each
///   coarse term's weight is the full-weighting average of the fine ones around it, scaled to
///   the coarse spacing (`∫ f_xx²` over a coarse cell: `ry / rx³` for the row term, `rx / ry³`
///   for the column term, `1 / (rx ry)` for the mixed one, `ry / rx` and `rx / ry` for the
///   tension; `rx, ry ∈ {1, 2}`). The Galerkin product `Pᵀ A P` is *not* used for them:
///   bilinear interpolation puts all the curvature of a coarse quadratic into the even fine
///   cells, doubling its thin-plate energy, so Galerkin coarse operators are twice too stiff
///   and the under-correction compounds level by level. The data term *is* Galerkin
///   (`Pᵀ K P`, a 9-point operator below the finest level): it dominates the coarse levels
///   (the curvature weight falls 4× per level while a reading's weight stays), and lumping it
///   onto the diagonal took 23 iterations instead of 15 at 512². (Cubic transfers, which the
///   order rule for fourth-order operators asks for, were worse still, 56: the bilinear-
///   Galerkin data operator no longer matches a cubic correction at the readings.)
/// - **Smoother.** Line Gauss-Seidel: each grid row solved exactly (its pentadiagonal block,
///   factored once per level), rows in three colours (see `Stencil::line_gauss_seidel`).
///   Point Gauss-Seidel smooths a fourth-order operator poorly (more sweeps helped less and
///   less): on the simulated low-sun world at 512² with image weights it needed 13 CG
///   iterations, x-lines 9, for 1.4x (lexicographic) and then 0.8x (coloured, two rows
///   interleaved) the cost of a point sweep.
/// - **Cycle.** `ν = 2` forward sweeps, the coarse correction, `ν` backward sweeps: a
///   symmetric cycle, so plain CG applies (a W-cycle or more sweeps cut iterations but not
///   time). The coarsest level (at most 256 cells) is solved by dense Cholesky. The whole
///   cycle runs in `f32` (stencils and vectors): it only has to approximate `A⁻¹`, and the
///   outer CG in `f64` measures the true residual.
/// - **Memory.** The finest level keeps its operator in energy form (`a, b, c` and the
///   diagonal, see `EnergyView`) rather than an assembled stencil, and CG's `f64` operator is
///   the same kernel on the system's own arrays: four streams instead of eight per pass, and
///   no 13-point copy of a 512² grid to allocate (first touching fresh memory costs about
///   0.5 ms per MB on the development VM, which made the first version's set-up 50 ms).
/// - **Start.** Without an initial map, [`solve`] starts from full multigrid (the right-hand
///   side restricted to every level, the coarsest solved, each finer level started from the
///   coarser solution and corrected by one V-cycle): a relative residual of about 2e-4
///   (aristarchus_imp) to 2e-3 (simulated, 512²) for 1.5 V-cycles, already within 3 % of the
///   converged RMSE, which saves 5–6 CG iterations against a constant or
///   [`super::init::paper_init`] start. (A cubic interpolation for this start, as FMG usually
///   has, saved no iteration.)
#[derive(Debug, Clone)]
pub struct Multigrid {
    levels: Vec<Level>,
    transfers: Vec<Transfer>,
    /// Dense Cholesky factor of the coarsest level (`f64`).
    coarsest: Option<Vec<f64>>,
    /// The coarsest level's right-hand side and solution in `f64`.
    coarse_rhs: Vec<f64>,
    sweeps: usize,
}

impl Multigrid {
    pub fn new(system: &ThinPlateSystem) -> Multigrid {
        Multigrid::with_sweeps(system, DEFAULT_SWEEPS)
    }

    /// A hierarchy with `sweeps` (at least 1) pre- and post-smoothing sweeps.
    pub fn with_sweeps(system: &ThinPlateSystem, sweeps: usize) -> Multigrid {
        let mut levels = vec![Level::new(Operator::Energy(Energy32::new(
            &system.terms,
            &system.diag,
        )))];
        let mut transfers = Vec::new();
        let mut coarse: Option<Terms> = None;
        loop {
            let current = coarse.as_ref().unwrap_or(&system.terms);
            if !current.can_coarsen() {
                break;
            }
            let (next, transfer) = current.coarsen();
            levels.push(Level::new(Operator::Assembled(next.assemble())));
            transfers.push(transfer);
            coarse = Some(next);
        }
        let last = coarse.as_ref().unwrap_or(&system.terms);
        let coarsest = (last.len() <= 4 * COARSEST_CELLS)
            .then(|| dense::cholesky(last.assemble::<f64>().to_dense(), last.len()))
            .flatten();
        let coarse_rhs = vec![0.0; last.len()];
        Multigrid {
            levels,
            transfers,
            coarsest,
            coarse_rhs,
            sweeps: sweeps.max(1),
        }
    }

    /// Grid levels, finest first.
    pub fn depth(&self) -> usize {
        self.levels.len()
    }

    /// Puts `r` (padded `f64`) into the finest level's right-hand side, for [`Multigrid::cycle`].
    fn load_rhs(&mut self, r: &[f64]) {
        if let Some(l) = self.levels.first_mut() {
            for (b, r) in l.b.iter_mut().zip(r) {
                *b = *r as f32;
            }
        }
    }

    /// `z ≈ A⁻¹ r` for cell vectors (`rows * cols`, row-major, not padded): one V-cycle from
    /// zero. A preconditioner for systems close to this one (the photometric term's steps).
    pub fn precondition_cells(&mut self, r: &[f64], z: &mut [f64]) {
        let Some((rows, cols)) = self.levels.first().map(|l| (l.op.rows(), l.op.cols())) else {
            return;
        };
        let (n, pad) = (rows * cols, padding(cols));
        let mut rp: Vec<f64> = padded(rows, cols);
        let mut zp: Vec<f64> = padded(rows, cols);
        let len = n.min(r.len()).min(z.len());
        rp[pad..pad + len].copy_from_slice(&r[..len]);
        self.precondition(&rp, &mut zp);
        z[..len].copy_from_slice(&zp[pad..pad + len]);
    }

    /// `z = M⁻¹ r`: one V-cycle from zero (padded `f64` vectors).
    fn precondition(&mut self, r: &[f64], z: &mut [f64]) {
        self.load_rhs(r);
        self.cycle(0);
        if let Some(l) = self.levels.first() {
            for (z, x) in z.iter_mut().zip(&l.x) {
                *z = f64::from(*x);
            }
        }
    }

    /// Full multigrid: the right-hand side restricted to every level, the coarsest solved, and
    /// on the way up each level started from the prolongated coarse solution and corrected by
    /// one V-cycle. Returns the finest level's map (padded `f64`).
    fn full_multigrid(&mut self, b: &[f64]) -> Vec<f64> {
        self.load_rhs(b);
        for l in 0..self.transfers.len() {
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            let c = &mut coarse[0];
            self.transfers[l].restrict(&fine[l].b, &mut c.b, &mut c.row);
        }
        let last = self.levels.len() - 1;
        self.cycle(last);
        for l in (0..last).rev() {
            {
                let (fine, coarse) = self.levels.split_at_mut(l + 1);
                let f = &mut fine[l];
                self.transfers[l].prolong(&coarse[0].x, &mut f.x, &mut coarse[0].row, false);
            }
            self.cycle_from(l, false);
        }
        self.levels
            .first()
            .map(|l| l.x.iter().map(|v| f64::from(*v)).collect())
            .unwrap_or_default()
    }

    /// One V-cycle on level `l`: `x ≈ A⁻¹ b` from zero.
    fn cycle(&mut self, l: usize) {
        self.cycle_from(l, true);
    }

    /// One V-cycle on level `l` from zero (`zero`) or from the level's current `x`.
    fn cycle_from(&mut self, l: usize, zero: bool) {
        let last = self.levels.len() - 1;
        if l == last {
            let level = &mut self.levels[l];
            match &self.coarsest {
                Some(f) => {
                    let pad = level.op.pad();
                    let n = level.op.len();
                    for (d, s) in self.coarse_rhs.iter_mut().zip(&level.b[pad..pad + n]) {
                        *d = f64::from(*s);
                    }
                    dense::cholesky_solve(f, n, &mut self.coarse_rhs);
                    for (d, s) in level.x[pad..pad + n].iter_mut().zip(&self.coarse_rhs) {
                        *d = *s as f32;
                    }
                }
                None => {
                    level.x.iter_mut().for_each(|v| *v = 0.0);
                    for _ in 0..COARSEST_FALLBACK_SWEEPS {
                        level.op.line_gauss_seidel(
                            &level.lines,
                            &level.b,
                            &mut level.x,
                            &mut level.row,
                            true,
                        );
                        level.op.line_gauss_seidel(
                            &level.lines,
                            &level.b,
                            &mut level.x,
                            &mut level.row,
                            false,
                        );
                    }
                }
            }
            return;
        }
        {
            let level = &mut self.levels[l];
            if zero {
                level.x.iter_mut().for_each(|v| *v = 0.0);
            }
            for _ in 0..self.sweeps {
                let (b, x, t) = (&level.b, &mut level.x, &mut level.row);
                level.op.line_gauss_seidel(&level.lines, b, x, t, true);
            }
            level.op.residual(&level.b, &level.x, &mut level.r);
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            let c = &mut coarse[0];
            self.transfers[l].restrict(&fine[l].r, &mut c.b, &mut c.row);
        }
        self.cycle(l + 1);
        let (fine, coarse) = self.levels.split_at_mut(l + 1);
        let level = &mut fine[l];
        self.transfers[l].prolong(&coarse[0].x, &mut level.x, &mut coarse[0].row, true);
        for _ in 0..self.sweeps {
            let (b, x, t) = (&level.b, &mut level.x, &mut level.row);
            level.op.line_gauss_seidel(&level.lines, b, x, t, false);
        }
    }
}

/// A solved map.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    pub elevation_m: Vec<f64>,
    /// CG iterations.
    pub iterations: usize,
    /// `‖b − A y‖ / ‖b‖` at the end (recomputed, not the recurrence's).
    pub relative_residual: f64,
    /// `‖b − A y‖ / ‖K (z − z̄)‖`, the residual against the offset-free right-hand side (see
    /// [`solve`]); at least `relative_residual`.
    pub offset_free_residual: f64,
    /// Whether `offset_free_residual ≤ tolerance` within the iteration limit.
    pub converged: bool,
}

/// Solves `system` (at most `max_iterations` CG steps) from `initial` (a previous map, or any
/// start such as [`super::init::paper_init`]) or, without one, from a full-multigrid pass.
///
/// The solve runs on `y − z̄` (`z̄` the reading offset, see `ThinPlateSystem::offset`) and
/// stops when `‖b − A y‖ ≤ tolerance ‖K (z − z̄)‖`. That implies the literal
/// `‖b − A y‖ ≤ tolerance ‖b‖` and is stricter where the elevations carry a large datum: on
/// aristarchus_imp (about −1350 m, 100 m of relief) the literal 1e-6 stopped early enough to
/// leave 0.5 m of RMSE on the table for a weak curvature weight (`μ = 0.002`: 1.25 m against
/// 0.74 m converged).
pub fn solve(
    system: &ThinPlateSystem,
    initial: Option<&[f64]>,
    tolerance: f64,
    max_iterations: usize,
) -> Result<Solution, FusionError> {
    let mut mg = Multigrid::new(system);
    solve_with(&mut mg, system, initial, tolerance, max_iterations)
}

/// [`solve`] with a hierarchy built before (for the same system).
pub fn solve_with(
    mg: &mut Multigrid,
    system: &ThinPlateSystem,
    initial: Option<&[f64]>,
    tolerance: f64,
    max_iterations: usize,
) -> Result<Solution, FusionError> {
    super::check_solve_args(tolerance, system.len(), initial)?;
    let (rows, cols) = (system.rows(), system.cols());
    let fine = mg
        .levels
        .first()
        .map_or((0, 0), |l| (l.op.rows(), l.op.cols()));
    if fine != (rows, cols) {
        return Err(FusionError::InitialSize {
            got: fine.0 * fine.1,
            expected: system.len(),
        });
    }
    let (terms, diag) = (&system.terms, &system.diag);
    let offset = system.offset();
    let b_norm = system
        .rhs()
        .iter()
        .map(|v| v * v)
        .sum::<f64>()
        .sqrt()
        .max(f64::MIN_POSITIVE);
    // The offset-free right-hand side K (z − z̄), on the readings only.
    let shifted: Vec<f64> = system
        .terms
        .data
        .diag
        .iter()
        .zip(&system.data_target)
        .map(|(k, z)| if *k > 0.0 { k * (z - offset) } else { 0.0 })
        .collect();
    let b = system.to_padded(&shifted);
    let scale = dot(&b, &b).sqrt().max(f64::EPSILON * b_norm);
    let mut x = match initial {
        Some(x0) => system.to_padded(&x0.iter().map(|v| v - offset).collect::<Vec<_>>()),
        None => mg.full_multigrid(&b),
    };
    let mut r = padded(rows, cols);
    let _ = terms.apply_rows::<true>(diag, &b, &x, &mut r);
    let mut rnorm = dot(&r, &r).sqrt();
    let mut iterations = 0;
    if rnorm > tolerance * scale {
        // Preconditioned CG. The V-cycle reads `r` from the finest level's `b` (f32, written
        // as `r` is updated) and leaves `z` in its `x`; `p·Ap` comes out of the apply.
        let mut ap = padded(rows, cols);
        let mut p = padded::<f64>(rows, cols);
        mg.load_rhs(&r);
        mg.cycle(0);
        if let Some(l0) = mg.levels.first() {
            for (p, z) in p.iter_mut().zip(&l0.x) {
                *p = f64::from(*z);
            }
        }
        let mut rz = dot(&r, &p);
        while iterations < max_iterations {
            iterations += 1;
            let pap = terms.apply_rows::<false>(diag, &p, &p, &mut ap);
            if !(pap.is_finite() && pap > 0.0) {
                break;
            }
            let alpha = rz / pap;
            let Some(l0) = mg.levels.first_mut() else {
                break;
            };
            for (((x, r), (p, ap)), b32) in x
                .iter_mut()
                .zip(r.iter_mut())
                .zip(p.iter().zip(&ap))
                .zip(l0.b.iter_mut())
            {
                *x += alpha * p;
                *r -= alpha * ap;
                *b32 = *r as f32;
            }
            rnorm = dot(&r, &r).sqrt();
            if rnorm <= tolerance * scale {
                break;
            }
            mg.cycle(0);
            let Some(l0) = mg.levels.first() else {
                break;
            };
            // z (f32) into `ap`, which the next apply overwrites, for the lane-split dot.
            for (d, z) in ap.iter_mut().zip(&l0.x) {
                *d = f64::from(*z);
            }
            let rz_next = dot(&r, &ap);
            let beta = rz_next / rz;
            rz = rz_next;
            for (p, z) in p.iter_mut().zip(&ap) {
                *p = z + beta * *p;
            }
        }
        // The recurrence drifts from the true residual; report the true one.
        let _ = terms.apply_rows::<true>(diag, &b, &x, &mut r);
        rnorm = dot(&r, &r).sqrt();
    }
    let elevation_m = system.cells(&x).iter().map(|v| v + offset).collect();
    Ok(Solution {
        converged: rnorm <= tolerance * scale,
        elevation_m,
        iterations,
        relative_residual: rnorm / b_norm,
        offset_free_residual: rnorm / scale,
    })
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::super::test_support::sample;
    use super::super::{MrfSystem, PaperParams, init::paper_init, multigrid};
    use super::*;

    fn system(
        rows: usize,
        cols: usize,
        readings: &[Reading],
        image: Option<&[f32]>,
    ) -> ThinPlateSystem {
        ThinPlateSystem::new(rows, cols, readings, image, &ThinPlateParams::default())
            .unwrap_or_else(|e| panic!("{e}"))
    }

    fn solved(s: &ThinPlateSystem, tolerance: f64) -> Solution {
        let out = solve(s, None, tolerance, 200).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            out.converged,
            "{} after {} iterations",
            out.relative_residual, out.iterations
        );
        out
    }

    /// A test image: smooth shading with a sharp step.
    fn image(rows: usize, cols: usize) -> Vec<f32> {
        (0..rows * cols)
            .map(|i| {
                let (r, c) = ((i / cols) as f32, (i % cols) as f32);
                let step = if c > 0.6 * cols as f32 { 0.3 } else { 0.0 };
                0.2 + 0.4 * (0.5 + 0.5 * (0.15 * r + 0.07 * c).sin()) + step
            })
            .collect()
    }

    #[test]
    fn the_stencil_is_the_energys_hessian() {
        // E(y) = yᵀAy − 2bᵀy + Σ k z² for any y, with and without an image, on a grid small
        // enough that every row is a border row and large enough to have interior rows.
        for (rows, cols) in [(4, 5), (9, 7)] {
            let readings = sample(rows, cols, 2, |r, c| r * 0.7 - c * c * 0.1);
            let img = image(rows, cols);
            for im in [None, Some(img.as_slice())] {
                let s = system(rows, cols, &readings, im);
                let y: Vec<f64> = (0..rows * cols)
                    .map(|i| ((i * 7919) % 97) as f64 * 0.1 - 3.0)
                    .collect();
                let mut ay = vec![0.0; y.len()];
                s.apply(&y, &mut ay).unwrap_or_else(|e| panic!("{e}"));
                let b = s.rhs();
                let kzz: f64 = s
                    .terms
                    .data
                    .diag
                    .iter()
                    .zip(&s.data_target)
                    .map(|(k, z)| k * z * z)
                    .sum();
                let quadratic = dot(&y, &ay) - 2.0 * dot(&b, &y) + kzz;
                let e = s.energy(&y).unwrap_or_else(|e| panic!("{e}"));
                assert!(
                    (quadratic - e).abs() <= 1e-9 * e.abs().max(1.0),
                    "{quadratic} vs {e}"
                );
            }
        }
    }

    #[test]
    fn the_interior_stencil_is_the_biharmonic() {
        let (rows, cols) = (9, 9);
        let readings = [Reading {
            row: 0,
            col: 0,
            elevation_m: 0.0,
        }];
        let params = ThinPlateParams {
            curvature_weight: 1.0,
            tension_weight: 1e-9,
            ..ThinPlateParams::default()
        };
        let s = ThinPlateSystem::new(rows, cols, &readings, None, &params)
            .unwrap_or_else(|e| panic!("{e}"));
        let mut unit = vec![0.0; rows * cols];
        let centre = 4 * cols + 4;
        unit[centre] = 1.0;
        let mut col = vec![0.0; rows * cols];
        s.apply(&unit, &mut col).unwrap_or_else(|e| panic!("{e}"));
        let at = |dr: isize, dc: isize| col[(centre as isize + dr * cols as isize + dc) as usize];
        assert!((at(0, 0) - 20.0).abs() < 1e-6, "{}", at(0, 0));
        for (dr, dc, v) in [
            (0, 1, -8.0),
            (1, 0, -8.0),
            (0, -1, -8.0),
            (-1, 0, -8.0),
            (1, 1, 2.0),
            (1, -1, 2.0),
            (-1, 1, 2.0),
            (-1, -1, 2.0),
            (0, 2, 1.0),
            (2, 0, 1.0),
            (0, -2, 1.0),
            (-2, 0, 1.0),
        ] {
            assert!(
                (at(dr, dc) - v).abs() < 1e-6,
                "({dr}, {dc}): {}",
                at(dr, dc)
            );
        }
    }

    #[test]
    fn a_sparsely_sampled_plane_is_reproduced_everywhere() {
        let (rows, cols) = (70, 90);
        let plane = |r: f64, c: f64| 100.0 + 0.5 * r - 0.25 * c;
        let readings = sample(rows, cols, 10, plane);
        // A pure thin plate (no tension): planes cost nothing.
        let params = ThinPlateParams {
            tension_weight: 0.0,
            ..ThinPlateParams::default()
        };
        for im in [None, Some(image(rows, cols))] {
            let s = ThinPlateSystem::new(rows, cols, &readings, im.as_deref(), &params)
                .unwrap_or_else(|e| panic!("{e}"));
            let out = solved(&s, 1e-10);
            let worst = out
                .elevation_m
                .iter()
                .enumerate()
                .map(|(i, y)| (y - plane((i / cols) as f64, (i % cols) as f64)).abs())
                .fold(0.0, f64::max);
            // Everywhere, the corners outside the readings' hull included.
            assert!(worst < 1e-5, "worst error {worst} m");
        }
    }

    /// RMSE against `f` over the cells at least `margin` from the edge.
    fn interior_rmse(
        y: &[f64],
        rows: usize,
        cols: usize,
        margin: usize,
        f: impl Fn(f64, f64) -> f64,
    ) -> f64 {
        let mut sq = Vec::new();
        for r in margin..rows - margin {
            for c in margin..cols - margin {
                sq.push((y[r * cols + c] - f(r as f64, c as f64)).powi(2));
            }
        }
        (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
    }

    #[test]
    fn a_paraboloid_is_recovered_better_than_by_the_membrane() {
        let (rows, cols) = (60, 60);
        let bowl = |r: f64, c: f64| 0.01 * ((r - 30.0).powi(2) + (c - 30.0).powi(2));
        let readings = sample(rows, cols, 6, bowl);
        let tp = solved(&system(rows, cols, &readings, None), 1e-8);
        let mrf = MrfSystem::paper(
            rows,
            cols,
            &readings,
            None,
            &PaperParams {
                lidar_weight: 100.0,
                image_weight: 1.0,
                ..PaperParams::default()
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let membrane = multigrid::solve(&mrf, None, 1e-8, 200).unwrap_or_else(|e| panic!("{e}"));
        assert!(membrane.converged);
        let e_tp = interior_rmse(&tp.elevation_m, rows, cols, 6, bowl);
        let e_mrf = interior_rmse(&membrane.elevation_m, rows, cols, 6, bowl);
        let e_all = interior_rmse(&tp.elevation_m, rows, cols, 0, bowl);
        // A quadratic has constant curvature, which the plate pays for between readings; the
        // residual is far below the membrane's tents.
        assert!(
            e_tp < 0.02,
            "thin-plate interior rmse {e_tp} m on an 18 m bowl"
        );
        assert!(
            e_tp < 0.25 * e_mrf,
            "thin plate {e_tp} m vs membrane {e_mrf} m"
        );
        // With the edges, where the default tension pulls the free plate slightly flat.
        assert!(e_all < 0.2, "thin-plate rmse {e_all} m with the edges");
    }

    #[test]
    fn the_solve_reaches_its_tolerance_and_lowers_the_energy_below_the_initial_maps() {
        let (rows, cols) = (97, 130);
        let f = |r: f64, c: f64| 20.0 * (0.05 * r).sin() * (0.04 * c).cos() + 0.1 * c;
        let readings = sample(rows, cols, 9, f);
        let img = image(rows, cols);
        let s = system(rows, cols, &readings, Some(&img));
        let init = paper_init(rows, cols, &readings).unwrap_or_else(|e| panic!("{e}"));
        let warm = solve(&s, Some(&init), 1e-6, 100).unwrap_or_else(|e| panic!("{e}"));
        let cold = solve(&s, None, 1e-6, 100).unwrap_or_else(|e| panic!("{e}"));
        for out in [&warm, &cold] {
            assert!(out.converged && out.relative_residual <= 1e-6, "{out:?}");
            assert!(out.iterations < 30, "{} iterations", out.iterations);
            let rr = s
                .relative_residual(&out.elevation_m)
                .unwrap_or_else(|e| panic!("{e}"));
            assert!((rr - out.relative_residual).abs() < 1e-12);
        }
        let e_init = s.energy(&init).unwrap_or_else(|e| panic!("{e}"));
        let e_warm = s
            .energy(&warm.elevation_m)
            .unwrap_or_else(|e| panic!("{e}"));
        let e_cold = s
            .energy(&cold.elevation_m)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(
            e_warm < e_init && e_cold < e_init,
            "{e_warm} {e_cold} vs {e_init}"
        );
        // Both are the minimiser: equal to the tolerance.
        let diff = warm
            .elevation_m
            .iter()
            .zip(&cold.elevation_m)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(diff < 1e-2, "warm and cold differ by {diff} m");
        // Starting at the answer costs nothing.
        let again = solve(&s, Some(&cold.elevation_m), 1e-6, 100).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(again.iterations, 0);
    }

    #[test]
    fn an_all_dark_image_gives_a_finite_map() {
        let (rows, cols) = (40, 33);
        let readings = sample(rows, cols, 5, |r, c| r + 0.5 * c);
        let dark = vec![0.0f32; rows * cols];
        let mut nan = image(rows, cols);
        nan[17] = f32::NAN;
        nan[400] = f32::INFINITY;
        for img in [&dark, &nan] {
            for shading in [false, true] {
                let params = ThinPlateParams {
                    shading,
                    ..ThinPlateParams::default()
                };
                let s = ThinPlateSystem::new(rows, cols, &readings, Some(img), &params)
                    .unwrap_or_else(|e| panic!("{e}"));
                let out = solved(&s, 1e-6);
                assert!(out.elevation_m.iter().all(|v| v.is_finite()));
            }
        }
    }

    #[test]
    fn degenerate_readings_fall_back_to_a_weak_tension() {
        let (rows, cols) = (20, 30);
        // A pure thin plate: without the fallback these systems would be singular.
        let pure = ThinPlateParams {
            tension_weight: 0.0,
            ..ThinPlateParams::default()
        };
        let system = |rows, cols, readings: &[Reading], image: Option<&[f32]>| {
            ThinPlateSystem::new(rows, cols, readings, image, &pure)
                .unwrap_or_else(|e| panic!("{e}"))
        };
        // One reading: flat at it.
        let one = [Reading {
            row: 5,
            col: 7,
            elevation_m: 12.5,
        }];
        let out = solved(&system(rows, cols, &one, None), 1e-8);
        assert!(
            out.elevation_m.iter().all(|v| (v - 12.5).abs() < 1e-4),
            "{out:?}"
        );
        // Readings on one line (and two in one cell): finite, through the readings.
        let line: Vec<Reading> = (0..5)
            .map(|k| Reading {
                row: 2 + 3 * k,
                col: 4 + 3 * k,
                elevation_m: k as f64,
            })
            .chain([Reading {
                row: 2,
                col: 4,
                elevation_m: 0.0,
            }])
            .collect();
        let s = system(rows, cols, &line, None);
        assert_eq!(
            s.terms.tension_x,
            DEGENERATE_TENSION * pure.curvature_weight
        );
        // Three non-collinear readings fix a plane: no tension.
        let tri = [
            line[0],
            line[1],
            Reading {
                row: 2,
                col: 10,
                elevation_m: 1.0,
            },
        ];
        assert_eq!(system(rows, cols, &tri, None).terms.tension_x, 0.0);
        let out = solved(&s, 1e-8);
        assert!(out.elevation_m.iter().all(|v| v.is_finite()));
        assert!((out.elevation_m[2 * cols + 4]).abs() < 0.05);
        // A tiny grid: only one mixed term.
        let tiny = [Reading {
            row: 1,
            col: 1,
            elevation_m: -3.0,
        }];
        let out = solved(&system(2, 2, &tiny, None), 1e-8);
        assert!(
            out.elevation_m.iter().all(|v| (v + 3.0).abs() < 1e-4),
            "{out:?}"
        );
    }

    #[test]
    fn thin_and_tiny_grids_converge() {
        for (rows, cols) in [(3, 200), (200, 3), (4, 4), (5, 300), (2, 9), (37, 6)] {
            let readings = sample(rows, cols, 2, |r, c| 3.0 * r - 0.2 * c + (0.3 * c).sin());
            let img = image(rows, cols);
            let s = system(rows, cols, &readings, Some(&img));
            let out = solved(&s, 1e-8);
            assert!(
                out.elevation_m.iter().all(|v| v.is_finite()),
                "{rows} x {cols}"
            );
        }
    }

    #[test]
    fn explicit_weights_match_the_image_weights() {
        let (rows, cols) = (30, 40);
        let readings = sample(rows, cols, 5, |r, c| (0.2 * r).sin() * 4.0 + 0.1 * c);
        let img = image(rows, cols);
        let p = ThinPlateParams::default();
        let w = image_weights(rows, cols, &img, &p).unwrap_or_else(|e| panic!("{e}"));
        for (k, v) in w.row.iter().enumerate() {
            let c = k % cols;
            if c >= 1 && c + 1 < cols {
                assert!((p.weight_floor..=1.0).contains(v), "{v}");
            }
        }
        let from_image = solved(&system(rows, cols, &readings, Some(&img)), 1e-9);
        let explicit = ThinPlateSystem::with_weights(rows, cols, &readings, &w, &p)
            .unwrap_or_else(|e| panic!("{e}"));
        let from_weights = solved(&explicit, 1e-9);
        let diff = from_image
            .elevation_m
            .iter()
            .zip(&from_weights.elevation_m)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(diff < 1e-6, "{diff}");
        let short = CurvatureWeights {
            row: vec![1.0; 3],
            ..w
        };
        assert!(matches!(
            ThinPlateSystem::with_weights(rows, cols, &readings, &short, &p),
            Err(FusionError::ImageSize { got: 3, .. })
        ));
    }

    #[test]
    fn the_preconditioner_is_symmetric() {
        // CG needs M⁻¹ symmetric: uᵀ M⁻¹ v = vᵀ M⁻¹ u (to f32 rounding).
        let (rows, cols) = (45, 38);
        let readings = sample(rows, cols, 4, |r, c| r * c * 0.01);
        let img = image(rows, cols);
        let s = system(rows, cols, &readings, Some(&img));
        let mut mg = Multigrid::new(&s);
        assert!(mg.depth() >= 2);
        let u = s.to_padded(
            &(0..rows * cols)
                .map(|i| ((i * 37) % 11) as f64 - 5.0)
                .collect::<Vec<_>>(),
        );
        let v = s.to_padded(
            &(0..rows * cols)
                .map(|i| ((i * 53) % 7) as f64 - 3.0)
                .collect::<Vec<_>>(),
        );
        let (mut mu, mut mv) = (padded::<f64>(rows, cols), padded::<f64>(rows, cols));
        mg.precondition(&u, &mut mu);
        mg.precondition(&v, &mut mv);
        let (a, b) = (dot(&v, &mu), dot(&u, &mv));
        assert!((a - b).abs() <= 1e-5 * a.abs().max(b.abs()), "{a} vs {b}");
        // And positive.
        assert!(dot(&u, &mu) > 0.0 && dot(&v, &mv) > 0.0);
    }

    #[test]
    fn a_hierarchy_for_another_grid_is_refused() {
        let a = system(20, 20, &sample(20, 20, 4, |r, c| r + c), None);
        let b = system(20, 21, &sample(20, 21, 4, |r, c| r + c), None);
        let mut mg = Multigrid::new(&a);
        assert!(matches!(
            solve_with(&mut mg, &b, None, 1e-6, 10),
            Err(FusionError::InitialSize { .. })
        ));
    }

    #[test]
    fn bad_inputs_are_named() {
        let (rows, cols) = (16, 16);
        let ok = sample(rows, cols, 4, |r, c| r - c);
        let p = ThinPlateParams::default();
        let outside = [Reading {
            row: 16,
            col: 0,
            elevation_m: 1.0,
        }];
        assert!(matches!(
            ThinPlateSystem::new(rows, cols, &outside, None, &p),
            Err(FusionError::ReadingOutside { index: 0, .. })
        ));
        let nan = [Reading {
            row: 1,
            col: 1,
            elevation_m: f64::NAN,
        }];
        assert!(matches!(
            ThinPlateSystem::new(rows, cols, &nan, None, &p),
            Err(FusionError::ReadingNotFinite { index: 0, .. })
        ));
        assert!(matches!(
            ThinPlateSystem::new(rows, cols, &[], None, &p),
            Err(FusionError::NoReadings)
        ));
        assert!(matches!(
            ThinPlateSystem::new(1, cols, &ok, None, &p),
            Err(FusionError::GridTooSmall { .. })
        ));
        let wrong = vec![0.5f32; 10];
        assert!(matches!(
            ThinPlateSystem::new(rows, cols, &ok, Some(&wrong), &p),
            Err(FusionError::ImageSize { got: 10, .. })
        ));
        for bad in [
            ThinPlateParams {
                lidar_weight: 0.0,
                ..p
            },
            ThinPlateParams {
                curvature_weight: f64::NAN,
                ..p
            },
            ThinPlateParams {
                tension_weight: -1.0,
                ..p
            },
            ThinPlateParams {
                weight_floor: 0.0,
                ..p
            },
            ThinPlateParams {
                weight_floor: 2.0,
                ..p
            },
        ] {
            assert!(matches!(
                ThinPlateSystem::new(rows, cols, &ok, None, &bad),
                Err(FusionError::Parameter { .. })
            ));
        }
        let s = system(rows, cols, &ok, None);
        assert!(matches!(
            solve(&s, Some(&[0.0; 3]), 1e-6, 10),
            Err(FusionError::InitialSize { got: 3, .. })
        ));
        let mut inf = vec![0.0; rows * cols];
        inf[3] = f64::INFINITY;
        assert!(matches!(
            solve(&s, Some(&inf), 1e-6, 10),
            Err(FusionError::Parameter {
                field: "initial",
                ..
            })
        ));
        assert!(matches!(
            solve(&s, None, 0.0, 10),
            Err(FusionError::Parameter {
                field: "tolerance",
                ..
            })
        ));
        assert!(matches!(
            s.energy(&[1.0]),
            Err(FusionError::InitialSize { .. })
        ));
        let mut out = vec![0.0; 5];
        assert!(s.apply(&inf, &mut out).is_err());
    }
}
