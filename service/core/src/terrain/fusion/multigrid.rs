//! The exact solve of an [`MrfSystem`]: conjugate gradients preconditioned by an aggregation
//! multigrid V-cycle.
//!
//! # Why this preconditioner
//!
//! At 1 % readings the system is a weighted Laplacian with few anchors: its smooth error modes
//! have eigenvalues near 0, which is why plain or Jacobi-preconditioned CG needs thousands of
//! iterations (../shared/STACK.md measured 0.75 s at 512² and 1 %). Multigrid removes those
//! modes on coarse grids.
//!
//! # Coarsening
//!
//! Cells are aggregated 2 × 2 (1-wide at an odd edge). With the piecewise-constant prolongation
//! `P` the Galerkin operator `Pᵀ A P` of a data-weighted graph Laplacian is again one: a
//! coarse cell's data weight is the sum of its fine cells', and the weight of a coarse edge is
//! the sum of the fine edges that cross it (edges inside an aggregate cancel). So every level
//! is the same 5-point structure, exact and SPD (each level keeps the readings' total
//! weight), down to a grid of at most 64 cells.
//!
//! # The cycle
//!
//! A forward Gauss-Seidel sweep, the coarse correction, a backward sweep. The coarse
//! correction is a K-cycle (Notay and Vassilevski): two steps of flexible CG on the coarse
//! level, preconditioned by the same cycle one level down. Unsmoothed aggregation alone
//! under-corrects smooth errors by a factor that compounds with depth (a plain V-cycle with a
//! fixed over-correction of 1.8 needed 141 outer iterations at 512²); the Krylov steps scale
//! each correction optimally (67). The coarsest grid gets symmetric sweeps until solved. The
//! preconditioner is then not a fixed matrix, so the outer iteration is flexible CG
//! (Polak-Ribière `β`).
//!
//! # Known limits
//!
//! Where the image makes the weights jump by orders of magnitude (shadows floored at
//! `weight_floor`), 2 × 2 geometric aggregation does not follow the strong couplings and the
//! iteration count grows with the grid (67 at 512², 69 at 1024² on the simulated low-sun
//! world; 12 on aristarchus_imp at 256²). Aggregating along strong couplings (as AGMG does)
//! is the next step; see BENCHMARKS.md for the times.

#![allow(clippy::indexing_slicing)]

use super::{FusionError, MrfSystem, diagonal};

/// The K-cycle takes its second step unless the first one reduced the residual below this.
const KCYCLE_TOLERANCE: f64 = 0.25;
/// The coarsest level has at most this many cells.
const COARSEST_CELLS: usize = 64;
/// Symmetric sweep pairs on the coarsest level.
const COARSEST_SWEEPS: usize = 40;

/// One grid level: the same structure as [`MrfSystem`].
#[derive(Debug, Clone)]
struct Level {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
    east: Vec<f64>,
    south: Vec<f64>,
    diag: Vec<f64>,
    inv_diag: Vec<f64>,
}

impl Level {
    fn from_system(s: &MrfSystem) -> Level {
        Level::new(
            s.rows,
            s.cols,
            s.data_weight.clone(),
            s.weight_east.clone(),
            s.weight_south.clone(),
        )
    }

    fn new(rows: usize, cols: usize, data: Vec<f64>, east: Vec<f64>, south: Vec<f64>) -> Level {
        let diag = diagonal(rows, cols, &data, &east, &south);
        Level {
            rows,
            cols,
            inv_diag: diag.iter().map(|d| 1.0 / d).collect(),
            diag,
            data,
            east,
            south,
        }
    }

    fn len(&self) -> usize {
        self.rows * self.cols
    }

    /// The Galerkin coarse level of 2 x 2 aggregates.
    fn coarsen(&self) -> Level {
        let (rows, cols) = (self.rows, self.cols);
        let (cr, cc) = (rows.div_ceil(2), cols.div_ceil(2));
        let n = cr * cc;
        let mut data = vec![0.0; n];
        let mut east = vec![0.0; n];
        let mut south = vec![0.0; n];
        for r in 0..rows {
            for c in 0..cols {
                let i = r * cols + c;
                let ci = (r / 2) * cc + c / 2;
                data[ci] += self.data[i];
                // An edge crossing to the next aggregate becomes (part of) a coarse edge.
                if c + 1 < cols && c % 2 == 1 {
                    east[ci] += self.east[i];
                }
                if r + 1 < rows && r % 2 == 1 {
                    south[ci] += self.south[i];
                }
            }
        }
        Level::new(cr, cc, data, east, south)
    }

    /// `Σ_j w_ij x_j` over the neighbours of cell `i` at (r, c).
    #[inline]
    fn neighbour_sum(&self, x: &[f64], r: usize, c: usize, i: usize) -> f64 {
        let cols = self.cols;
        let mut s = 0.0;
        if c > 0 {
            s += self.east[i - 1] * x[i - 1];
        }
        if c + 1 < cols {
            s += self.east[i] * x[i + 1];
        }
        if r > 0 {
            s += self.south[i - cols] * x[i - cols];
        }
        if r + 1 < self.rows {
            s += self.south[i] * x[i + cols];
        }
        s
    }

    /// `Σ_j w_ij x_j` for a cell of an interior row (0 < r < rows − 1): no bounds to test,
    /// because the east weight of a row's last cell is 0 (so the wrap to the next row counts
    /// nothing).
    #[inline]
    fn interior_sum(&self, x: &[f64], i: usize) -> f64 {
        let cols = self.cols;
        self.east[i - 1] * x[i - 1]
            + self.east[i] * x[i + 1]
            + self.south[i - cols] * x[i - cols]
            + self.south[i] * x[i + cols]
    }

    fn update_row(&self, b: &[f64], x: &mut [f64], r: usize, forward: bool) {
        let base = r * self.cols;
        let interior = r > 0 && r + 1 < self.rows;
        let mut one = |c: usize| {
            let i = base + c;
            let s = if interior {
                self.interior_sum(x, i)
            } else {
                self.neighbour_sum(x, r, c, i)
            };
            x[i] = (b[i] + s) * self.inv_diag[i];
        };
        if forward {
            (0..self.cols).for_each(&mut one);
        } else {
            (0..self.cols).rev().for_each(&mut one);
        }
    }

    fn sweep_forward(&self, b: &[f64], x: &mut [f64]) {
        for r in 0..self.rows {
            self.update_row(b, x, r, true);
        }
    }

    fn sweep_backward(&self, b: &[f64], x: &mut [f64]) {
        for r in (0..self.rows).rev() {
            self.update_row(b, x, r, false);
        }
    }

    /// Calls `f(i, Σ_j w_ij x_j)` for every cell.
    #[inline]
    fn for_each_neighbour_sum(&self, x: &[f64], mut f: impl FnMut(usize, f64)) {
        for r in 0..self.rows {
            let interior = r > 0 && r + 1 < self.rows;
            for c in 0..self.cols {
                let i = r * self.cols + c;
                let s = if interior {
                    self.interior_sum(x, i)
                } else {
                    self.neighbour_sum(x, r, c, i)
                };
                f(i, s);
            }
        }
    }

    /// `out = A x`.
    fn apply(&self, x: &[f64], out: &mut [f64]) {
        self.for_each_neighbour_sum(x, |i, s| out[i] = self.diag[i] * x[i] - s);
    }

    /// `out = b − A x`.
    fn residual(&self, b: &[f64], x: &[f64], out: &mut [f64]) {
        self.for_each_neighbour_sum(x, |i, s| out[i] = b[i] - self.diag[i] * x[i] + s);
    }
}

/// Buffers of one level for the V-cycle.
#[derive(Debug, Clone)]
struct Work {
    b: Vec<f64>,
    x: Vec<f64>,
    r: Vec<f64>,
    /// K-cycle: the level's saved right-hand side, two search directions and their images.
    kb: Vec<f64>,
    c: Vec<f64>,
    v: Vec<f64>,
    d: Vec<f64>,
    w: Vec<f64>,
}

/// The multigrid hierarchy of one system, reusable across solves of that system.
#[derive(Debug, Clone)]
pub struct Multigrid {
    levels: Vec<Level>,
    work: Vec<Work>,
}

/// A solved map.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    pub elevation_m: Vec<f64>,
    /// CG iterations.
    pub iterations: usize,
    /// `‖b − A y‖ / ‖b‖` at the end.
    pub relative_residual: f64,
    /// Whether the tolerance was reached within the iteration limit.
    pub converged: bool,
}

impl Multigrid {
    pub fn new(system: &MrfSystem) -> Multigrid {
        let mut levels = vec![Level::from_system(system)];
        while let Some(last) = levels.last() {
            if last.len() <= COARSEST_CELLS || last.rows < 2 || last.cols < 2 {
                break;
            }
            let next = last.coarsen();
            levels.push(next);
        }
        let work = levels
            .iter()
            .map(|l| Work {
                b: vec![0.0; l.len()],
                x: vec![0.0; l.len()],
                r: vec![0.0; l.len()],
                kb: vec![0.0; l.len()],
                c: vec![0.0; l.len()],
                v: vec![0.0; l.len()],
                d: vec![0.0; l.len()],
                w: vec![0.0; l.len()],
            })
            .collect();
        Multigrid { levels, work }
    }

    /// Grid levels, finest first.
    pub fn depth(&self) -> usize {
        self.levels.len()
    }

    /// `z = M⁻¹ r`: one V-cycle from zero on the finest level.
    fn precondition(&mut self, r: &[f64], z: &mut [f64]) {
        if let Some(w) = self.work.first_mut() {
            w.b.copy_from_slice(r);
        }
        self.cycle(0);
        if let Some(w) = self.work.first() {
            z.copy_from_slice(&w.x);
        }
    }

    fn cycle(&mut self, l: usize) {
        let last = self.levels.len() - 1;
        let level = &self.levels[l];
        {
            let w = &mut self.work[l];
            w.x.iter_mut().for_each(|v| *v = 0.0);
        }
        if l == last {
            let w = &mut self.work[l];
            for _ in 0..COARSEST_SWEEPS {
                level.sweep_forward(&w.b, &mut w.x);
                level.sweep_backward(&w.b, &mut w.x);
            }
            return;
        }
        {
            let w = &mut self.work[l];
            level.sweep_forward(&w.b, &mut w.x);
            level.residual(&w.b, &w.x, &mut w.r);
        }
        // Restrict: the coarse right-hand side is the sum over each aggregate.
        let (rows, cols, cc) = (level.rows, level.cols, self.levels[l + 1].cols);
        {
            let (fine, coarse) = self.work.split_at_mut(l + 1);
            let (wf, wc) = (&fine[l], &mut coarse[0]);
            wc.b.iter_mut().for_each(|v| *v = 0.0);
            for r in 0..rows {
                let fine_row = &wf.r[r * cols..(r + 1) * cols];
                let coarse_row = &mut wc.b[(r / 2) * cc..(r / 2 + 1) * cc];
                for (c, rv) in fine_row.iter().enumerate() {
                    coarse_row[c >> 1] += rv;
                }
            }
        }
        self.kcycle(l + 1);
        let level = &self.levels[l];
        let (fine, coarse) = self.work.split_at_mut(l + 1);
        let (wf, wc) = (&mut fine[l], &coarse[0]);
        for r in 0..rows {
            let fine_row = &mut wf.x[r * cols..(r + 1) * cols];
            let coarse_row = &wc.x[(r / 2) * cc..(r / 2 + 1) * cc];
            for (c, xv) in fine_row.iter_mut().enumerate() {
                *xv += coarse_row[c >> 1];
            }
        }
        level.sweep_backward(&wf.b, &mut wf.x);
    }
}

impl Multigrid {
    /// The K-cycle's coarse solve on level `m`: `x ≈ A⁻¹ b` by two steps of flexible CG
    /// preconditioned by [`Multigrid::cycle`] (Notay and Vassilevski's K-cycle; the Krylov
    /// step scales each coarse correction optimally, which unsmoothed aggregation needs).
    fn kcycle(&mut self, m: usize) {
        if m + 1 == self.levels.len() {
            self.cycle(m);
            return;
        }
        {
            let w = &mut self.work[m];
            w.kb.copy_from_slice(&w.b);
        }
        self.cycle(m);
        let level = &self.levels[m];
        let w = &mut self.work[m];
        w.c.copy_from_slice(&w.x);
        level.apply(&w.c, &mut w.v);
        let rho1 = dot(&w.c, &w.v);
        let alpha1 = dot(&w.c, &w.kb);
        if rho1.is_nan() || rho1 <= 0.0 {
            return;
        }
        let a1 = alpha1 / rho1;
        for i in 0..w.b.len() {
            w.b[i] = w.kb[i] - a1 * w.v[i];
        }
        let (r2, r0) = (dot(&w.b, &w.b), dot(&w.kb, &w.kb));
        if r2 <= KCYCLE_TOLERANCE * KCYCLE_TOLERANCE * r0 {
            for i in 0..w.x.len() {
                w.x[i] = a1 * w.c[i];
            }
            return;
        }
        self.cycle(m);
        let level = &self.levels[m];
        let w = &mut self.work[m];
        w.d.copy_from_slice(&w.x);
        level.apply(&w.d, &mut w.w);
        let gamma = dot(&w.d, &w.v);
        let beta = dot(&w.d, &w.w);
        let alpha2 = dot(&w.d, &w.b);
        let rho2 = beta - gamma * gamma / rho1;
        if rho2.is_nan() || rho2 <= 0.0 {
            for i in 0..w.x.len() {
                w.x[i] = a1 * w.c[i];
            }
            return;
        }
        let (ac, ad) = (a1 - gamma * alpha2 / (rho1 * rho2), alpha2 / rho2);
        for i in 0..w.x.len() {
            w.x[i] = ac * w.c[i] + ad * w.d[i];
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solves `system` to `‖b − A y‖ ≤ tolerance ‖b‖` (at most `max_iterations` CG steps), from
/// `initial` (a previous map: a warm start) or from the paper's initialisation's absence, zero.
pub fn solve(
    system: &MrfSystem,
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
    system: &MrfSystem,
    initial: Option<&[f64]>,
    tolerance: f64,
    max_iterations: usize,
) -> Result<Solution, FusionError> {
    if !(tolerance.is_finite() && tolerance > 0.0) {
        return Err(FusionError::Parameter {
            field: "tolerance",
            value: tolerance,
            expected: "must be finite and positive",
        });
    }
    let n = system.len();
    let mut x = match initial {
        Some(x0) => {
            system.check_len(x0.len())?;
            if x0.iter().any(|v| !v.is_finite()) {
                return Err(FusionError::Parameter {
                    field: "initial",
                    value: f64::NAN,
                    expected: "every cell of the initial map must be finite",
                });
            }
            x0.to_vec()
        }
        None => vec![0.0; n],
    };
    let b = system.rhs();
    let b_norm = dot(&b, &b).sqrt().max(f64::MIN_POSITIVE);
    let mut r = vec![0.0; n];
    system.apply(&x, &mut r);
    for (ri, bi) in r.iter_mut().zip(&b) {
        *ri = bi - *ri;
    }
    let mut z = vec![0.0; n];
    let mut ap = vec![0.0; n];
    let mut residual = dot(&r, &r).sqrt() / b_norm;
    let mut iterations = 0;
    if residual > tolerance {
        mg.precondition(&r, &mut z);
        let mut p = z.clone();
        let mut rz = dot(&r, &z);
        let mut r_prev = r.clone();
        while iterations < max_iterations {
            iterations += 1;
            system.apply(&p, &mut ap);
            let pap = dot(&p, &ap);
            if pap.is_nan() || pap <= 0.0 {
                break;
            }
            let alpha = rz / pap;
            r_prev.copy_from_slice(&r);
            for i in 0..n {
                x[i] += alpha * p[i];
                r[i] -= alpha * ap[i];
            }
            residual = dot(&r, &r).sqrt() / b_norm;
            if residual <= tolerance {
                break;
            }
            mg.precondition(&r, &mut z);
            // Flexible CG (Polak-Ribière): the K-cycle preconditioner is not a fixed matrix.
            let rz_next = dot(&r, &z);
            let z_dr: f64 = z
                .iter()
                .zip(r.iter().zip(&r_prev))
                .map(|(z, (r, q))| z * (r - q))
                .sum();
            let beta = z_dr / rz;
            rz = rz_next;
            for i in 0..n {
                p[i] = z[i] + beta * p[i];
            }
        }
    }
    Ok(Solution {
        converged: residual <= tolerance,
        elevation_m: x,
        iterations,
        relative_residual: residual,
    })
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::super::{PaperParams, Reading, coordinate_descent, init::paper_init};
    use super::*;

    /// Every `step`-th cell of a surface as readings.
    fn sample(rows: usize, cols: usize, step: usize, f: impl Fn(f64, f64) -> f64) -> Vec<Reading> {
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

    #[test]
    fn the_exact_solve_equals_converged_coordinate_descent() {
        let (rows, cols) = (40, 50);
        let readings = sample(rows, cols, 6, |r, c| {
            3.0 + 0.2 * r - 0.1 * c + (0.3 * c).sin()
        });
        let image: Vec<f32> = (0..rows * cols)
            .map(|i| 0.2 + 0.6 * (((i % cols) as f32 * 0.21).sin() * 0.5 + 0.5))
            .collect();
        let system = MrfSystem::paper(rows, cols, &readings, Some(&image), &PaperParams::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let exact = solve(&system, None, 1e-10, 500).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            exact.converged,
            "{} after {}",
            exact.relative_residual, exact.iterations
        );
        let mut y = paper_init(rows, cols, &readings).unwrap_or_else(|e| panic!("{e}"));
        coordinate_descent(&system, &mut y, 20_000).unwrap_or_else(|e| panic!("{e}"));
        let diff = y
            .iter()
            .zip(&exact.elevation_m)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(diff < 1e-3, "max difference {diff} m");
        // And the exact solution has the lower energy.
        let e_exact = system
            .energy(&exact.elevation_m)
            .unwrap_or_else(|e| panic!("{e}"));
        let e_cd = system.energy(&y).unwrap_or_else(|e| panic!("{e}"));
        assert!(e_exact <= e_cd * (1.0 + 1e-9), "{e_exact} > {e_cd}");
    }

    /// Readings that bind (k = 100 against a unit membrane).
    fn binding() -> PaperParams {
        PaperParams {
            lidar_weight: 100.0,
            image_weight: 1.0,
            ..PaperParams::default()
        }
    }

    #[test]
    fn a_sparsely_sampled_plane_is_recovered() {
        let (rows, cols) = (64, 80);
        let plane = |r: f64, c: f64| 100.0 + 0.5 * r - 0.25 * c;
        let readings = sample(rows, cols, 10, plane);
        let system = MrfSystem::paper(rows, cols, &readings, None, &binding())
            .unwrap_or_else(|e| panic!("{e}"));
        let s = solve(&system, None, 1e-8, 200).unwrap_or_else(|e| panic!("{e}"));
        // A membrane interpolates a plane exactly only where readings surround it; inside the
        // sampled hull the error is small against the 30 m relief.
        let mut worst: f64 = 0.0;
        for r in 10..rows - 10 {
            for c in 10..cols - 10 {
                worst = worst.max((s.elevation_m[r * cols + c] - plane(r as f64, c as f64)).abs());
            }
        }
        assert!(worst < 1.5, "worst interior error {worst} m");
    }

    #[test]
    fn a_sparsely_sampled_paraboloid_is_recovered() {
        let (rows, cols) = (60, 60);
        let bowl = |r: f64, c: f64| 0.01 * ((r - 30.0).powi(2) + (c - 30.0).powi(2));
        let readings = sample(rows, cols, 4, bowl);
        let system = MrfSystem::paper(rows, cols, &readings, None, &binding())
            .unwrap_or_else(|e| panic!("{e}"));
        let s = solve(&system, None, 1e-8, 200).unwrap_or_else(|e| panic!("{e}"));
        // Inside the sampled area (a free edge bends a membrane toward flat).
        let mut sq = Vec::new();
        for r in 6..rows - 6 {
            for c in 6..cols - 6 {
                sq.push((s.elevation_m[r * cols + c] - bowl(r as f64, c as f64)).powi(2));
            }
        }
        let rmse = (sq.iter().sum::<f64>() / sq.len() as f64).sqrt();
        // The membrane leaves tents between readings (the thin-plate prior removes them).
        assert!(rmse < 0.25, "interior rmse {rmse} m on an 18 m deep bowl");
    }

    #[test]
    fn a_warm_start_from_the_answer_takes_no_iterations_and_a_near_one_few() {
        let (rows, cols) = (64, 64);
        let readings = sample(rows, cols, 8, |r, c| (r * 0.1).sin() * 5.0 + c * 0.05);
        let system = MrfSystem::paper(rows, cols, &readings, None, &PaperParams::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let cold = solve(&system, None, 1e-6, 200).unwrap_or_else(|e| panic!("{e}"));
        let again =
            solve(&system, Some(&cold.elevation_m), 1e-6, 200).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(again.iterations, 0);
        let mut near = cold.elevation_m.clone();
        near[100] += 0.5;
        let warm = solve(&system, Some(&near), 1e-6, 200).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            warm.converged && warm.iterations < cold.iterations,
            "{} vs {}",
            warm.iterations,
            cold.iterations
        );
    }

    #[test]
    fn an_all_dark_image_still_gives_a_finite_map() {
        let (rows, cols) = (32, 32);
        let readings = sample(rows, cols, 5, |r, c| r + c);
        let dark = vec![0.0f32; rows * cols];
        let system = MrfSystem::paper(rows, cols, &readings, Some(&dark), &PaperParams::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let s = solve(&system, None, 1e-6, 500).unwrap_or_else(|e| panic!("{e}"));
        assert!(s.converged);
        assert!(s.elevation_m.iter().all(|v| v.is_finite()));
        let wrong = vec![0.5f32; 10];
        assert!(matches!(
            MrfSystem::paper(rows, cols, &readings, Some(&wrong), &PaperParams::default()),
            Err(FusionError::ImageSize { got: 10, .. })
        ));
    }
}
