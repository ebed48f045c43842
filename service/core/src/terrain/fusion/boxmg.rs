//! A structured-grid multigrid for an [`MrfSystem`] with jumping coefficients, after Dendy's
//! black-box multigrid (BoxMG): CG preconditioned by a V-cycle whose transfers and coarse
//! operators follow the fine stencil's couplings.
//!
//! # Design
//!
//! - **Grids.** Standard 2:1 vertex-centred coarsening: coarse cell `K` sits on fine cell
//!   `2K` in each dimension of at least [`MIN_COARSEN`] cells (a shorter dimension is kept,
//!   semi-coarsening the other). Levels are coarsened until at most [`COARSEST_CELLS`]
//!   remain, then solved by dense Cholesky (f64).
//! - **Interpolation (operator-dependent).** With `a_ij` the entries of a level's matrix
//!   (9-point; the finest is 5-point), a fine cell on a coarse row between two coarse cells
//!   takes the stencil collapsed onto its row: `w_W = −(a_NW + a_W + a_SW) / (a_C + a_N + a_S)`,
//!   `w_E = −(a_NE + a_E + a_SE) / (a_C + a_N + a_S)`; a cell on a coarse column likewise with
//!   rows and columns exchanged. A cell with no coarse row or column through it (odd, odd)
//!   solves its own equation with its 8 neighbours interpolated:
//!   `P_i = −(1/a_C) Σ_{j≠i} a_ij P_j`. Where an edge weight drops by orders of magnitude
//!   (a shadow's rim, the texture's steps) the interpolation stops at it, as the solution does.
//! - **Coarse operators.** Galerkin, `A_c = Pᵀ A P`, computed in f64: 9-point stencils below
//!   the finest level, symmetric positive definite by construction (the data weights are in
//!   `A`, so the coarse levels carry them too).
//! - **Smoother.** Zebra line Gauss-Seidel: every even grid row solved exactly (a tridiagonal
//!   factored once per level), then the odd rows, then (alternating) the even and odd
//!   columns. The post-smoother runs the same blocks in reverse order, so the cycle is
//!   symmetric and plain CG applies.
//! - **Cycle.** V-cycle (optionally W), [`Options::sweeps`] alternating sweeps before and
//!   after the coarse correction, in f32 (stencils and vectors); the outer CG is f64.
//! - **Start.** Without an initial map, full multigrid: the right-hand side restricted to all
//!   levels, the coarsest solved, each finer level started from the interpolated coarse
//!   solution and improved by one cycle. The solve runs on `y − z̄` (`z̄` the data-weighted
//!   mean reading; `A 1 = K 1`, so `A (y − z̄) = K (z − z̄)` exactly) and stops at the literal
//!   relative residual `‖K z − A y‖ ≤ tolerance ‖K z‖`, as [`super::multigrid::solve`] does.
//!
//! # Measured
//!
//! The simulated low-sun world (`fusion_eval::simulated_case(1, 512, 1.0)`, 1 % readings,
//! [`super::PaperParams::default`], relative residual 1e-6), release, one core of the shared
//! 2-core dev VM, minimum of 4 runs, [`super::multigrid::solve`] in the same runs
//! (2026-12-13):
//!
//! | | AMG (`multigrid`) | BoxMG (this) |
//! |---|---|---|
//! | iterations, 512² cold | 16 | 14 |
//! | setup, 512² | 42 ms | 42 ms |
//! | cold, 512² | 324 ms | 204 ms |
//! | warm after 26 more readings, 512² (new hierarchy) | 163 ms (7 it) | 116 ms (6 it) |
//! | cold, 1024² (3 runs) | 1 384 ms (14 it) | 834 ms (11 it) |
//!
//! On the criterion bench's world (`benches/fusion.rs`, its own low-sun image) in one run:
//! `exact_cold` 277 ms, `boxmg_cold` 134 ms, `boxmg_warm_after_10_readings` 106 ms,
//! `boxmg_setup` 67 ms (means; the VM was busy).
//!
//! Without an image (constant weights) it needs 3 iterations (91 ms, the AMG 9); with the
//! shading coefficient but no contrast term (`contrast = 0`) 11. What costs iterations is the
//! texture: `exp(−10 |Δx|)` makes the edge weights vary randomly by orders of magnitude from
//! edge to edge, a random medium rather than the piecewise-smooth coefficients that
//! operator-dependent interpolation is made for. Variants at 512² (iterations, cold ms, one
//! noisy run each): 2 sweeps everywhere 9 / 208–227; 2 or 3 fine sweeps 12 / 271, 10 / 231;
//! W-cycle 12 / 263; rows only (no column lines) 22 / 312, with 2 sweeps 13 / 223; no FMG
//! start 15 / 216; interpolating from the couplings alone (the data weights left out of the
//! collapsed centre, so that constants are reproduced) 20 / 290. None beats the default by more than the noise. Reusing the previous
//! system's hierarchy for the warm solve is much worse (56 iterations at 512², 122 at
//! 1024²): a new reading changes its cell's equation by more than all its couplings.
//! Time per iteration was about 11 ms at 512² and the set-up 42 ms on 2026-12-13.
//!
//! **2026-12-14, after the kernels were rewritten** (same world, same iterations, minimum of 3
//! runs, `pinpoint bench fusion`): cold 512² 132 ms (setup 10.5 ms, the FMG start about 10, 14
//! iterations of about 6.5 ms, the V-cycle about 6 of it), warm 59 ms (6 iterations), cold
//! 1024² 626 ms (11 iterations). Criterion's world: `boxmg_cold` 50.5 ms, `boxmg_warm_after_10_readings`
//! 35 ms, `boxmg_setup` 10.5 ms (were 116, 90 and 45 in the morning's run). What changed:
//!
//! - the set-up reads the stencil a cell's nine entries at a time (`Rows9`), and the Galerkin
//!   product is `A P` then `Pᵀ` fine cell by fine cell, compiled per parity class of the cell
//!   (`galerkin_cell`): 45 → 13 ms; the row factors eight rows side by side: → 10.5 ms;
//! - the line solves take their right-hand sides a row at a time over one-row slices (they
//!   vectorise), the column elimination computes every column and keeps the colour's;
//! - restriction gathers per coarse cell and prolongation goes by rows where both dimensions
//!   halve (the parent tables stay for the rest);
//! - `A x` gathers row by row, the dot products run in eight lanes, and CG takes the cycle's
//!   f32 answer as it is.
//!
//! **2026-12-14, evening.** The island search walked the grid through closures that tested
//! each edge's strength again at every visit (10 ms of a 16.6 ms set-up at 512²); the edges it
//! follows are now computed once per edge as bits (`followed_edges`), 4 ms. With
//! [`Options::threads`] ≥ 2 the finest level's factors and islands are built on a second
//! thread beside the coarse levels: 16.6 → 10.6 ms on the world of the tests (`image`), 25 →
//! 19 ms on the rolling DEM's timing world, where the coarse chain is the longer half. The
//! halved transfers run row by row without branches in the interior (`restrict_row`,
//! `prolong_row`, the same sums in the same order): at 512² a restriction 0.49 → 0.33 ms and a
//! prolongation 0.86 → 0.22 ms (fastest of 50).
//!
//! **2026-12-14, night.** On the coarse chain (the set-up's longer half), the interpolation
//! where both dimensions halve goes class by class of cell parity (`interpolation_halved`):
//! the (odd, odd) cells take their twelve neighbour terms directly instead of looping over 8
//! neighbours x 4 slots, the same weights bit for bit. In one process on the rolling DEM's
//! timing world (512², the VM at about half its speed, medians of 15 alternated calls): the
//! finest level's 5.3 → 3.0 ms, the next level's 2.0 → 1.0 ms.
//!
//! **2026-12-15.** The cycles use the threads too (`Options::threads`, in a
//! [`crate::parallel::Pool`], whose hand-over costs ~2 µs where a scoped thread cost ~100 µs):
//! each level of at least [`SPLIT_MIN_CELLS`] cells solves a colour's rows in two halves, one
//! a thread, each into its part of a buffer then stored (`row_lines_split`; 0.58 → 0.30-0.39
//! ms a pass at 512²), and splits its residual and its halved transfers by rows. The column
//! lines stay whole: split by columns, each half into a buffer of its own (they cannot write
//! `x` in place in safe Rust), they took 0.72 ms against 0.57 in place on one thread. In one
//! process, alternated (the test world, 512²): a V-cycle 11.7 → 9.1 ms, a cold solve 77.8 →
//! 66.6 ms. The answer is the same bit for bit (`two_threads_give_the_same_answer_bit_for_bit`
//! now splits its finest level).
//!
//! Tried and not kept: the V-cycle compiled for AVX2+FMA or AVX-512 through
//! [`crate::simd::widest`] (iterative, everything inlined: 53 → 57-58 ms); four rows a
//! group in the row solves (71 → 75 ms); and, again, 2 sweeps (9 iterations, 131 ms), 2 fine
//! sweeps (12, 148 ms), 2 coarse sweeps (12, 126 ms) and W-cycles (12, 141 ms) against the
//! default's 14 and 119 ms in one run. What stood between this and the issue's 40 ms cold and
//! 10 ms warm was the convergence: the FMG start and one cycle left a relative residual of
//! 3e-3, and each CG iteration then gained only a factor 0.54.
//!
//! **Islands.** The slow modes were local: after 6 CG iterations from a perturbed answer, 0.1 %
//! of the cells held 84 % of the error, all on small patches of saturated pixels (edges 0.2
//! inside, 2e-4 to the outside, no reading). Solving those patches whole in each cycle
//! (`Islands`) takes the iterations from 14 to 9. With the patches alone (strong edges only)
//! the error after 6 iterations was 7.7 times smaller but still 85 % on 1 % of the cells, the
//! patches' satellites (cells hanging on them by a 1e-3 edge, their strongest); taking in
//! every cell whose strongest edge leads into the island as well gives the same 9 iterations,
//! cheaper ones (`pinpoint bench fusion`, one run each, same conditions: cold 512² 101 → 85 ms,
//! warm 61 → 52 ms (5 iterations), 1024² 477 → 405 ms (10)). Criterion's `boxmg_cold` 47 ms,
//! `boxmg_warm_after_10_readings` 34 ms, `boxmg_setup` 13 ms (the search adds 2.4 ms). Tried:
//! joining both ends' strongest edges (components too large to solve: 14 iterations);
//! contrasts of 5, 7, 20 and 50 and limits of 24 and 128 cells (9-12 iterations, none faster
//! than 10 and 48).
//!
//! # Layout
//!
//! Every array of a level (stencil, line factors, vectors) is padded by `cols + 2` zeros at
//! both ends, and a stencil's coupling to a cell outside the grid is exactly 0, so the kernels
//! read every neighbour without a bounds test (a row's wrap-around neighbour is multiplied by
//! a zero coupling).

// Every index below is a cell of a level, a stencil neighbour inside the padding, or a
// transfer's parent, inside the grid by construction; no index comes from input.
#![allow(clippy::indexing_slicing)]

pub use super::multigrid::Solution;
use super::{FusionError, MrfSystem, dot};
use crate::parallel;

/// The coarsest level has at most this many cells.
const COARSEST_CELLS: usize = 100;
/// A dimension is halved while it has at least this many cells.
const MIN_COARSEN: usize = 3;
/// A last level above this size (coarsening stopped early) is smoothed instead of factored.
const DENSE_MAX_CELLS: usize = 1500;
/// Symmetric sweep pairs on a last level that could not be factored.
const FALLBACK_SWEEPS: usize = 50;

/// Cycle options.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Options {
    /// Smoothing sweeps before (and after) each coarse correction on the coarse levels.
    pub sweeps: usize,
    /// The same on the finest level.
    pub fine_sweeps: usize,
    /// Whether a sweep solves the columns too (else rows only).
    pub alternating: bool,
    /// W-cycle instead of V-cycle.
    pub w_cycle: bool,
    /// Start a cold solve from full multigrid (else from zero).
    pub full_multigrid: bool,
    /// Correct a warm start by one full-multigrid pass on its residual equation
    /// (`A e = b − A x₀`, then `x₀ + e`) before CG. It pays where the new data dominate the
    /// start's residual and are local, as in the rolling DEM (measured in `pinpointd --demo`,
    /// alternating fusions in one run: 2.9 → 1.2 CG iterations, the solve's iterative part
    /// 42 → 39 ms at 512²); after a small, spread update (`pinpoint bench fusion`'s warm case)
    /// it saves one iteration of five and costs more than that.
    pub warm_full_multigrid: bool,
    /// Solve the finest level's islands whole in each cycle (see `Islands`).
    pub islands: bool,
    /// Threads the set-up and the cycles may use (at least 1): with 2 or more, the set-up
    /// builds the finest level beside the coarse ones, and the cycle splits the row solves,
    /// the residual and the transfers of each level of at least [`SPLIT_MIN_CELLS`] cells in
    /// two halves. They run side by side only inside a [`crate::parallel::Pool`]. The answer
    /// does not depend on it, bit for bit.
    pub threads: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            sweeps: 1,
            fine_sweeps: 1,
            alternating: true,
            w_cycle: false,
            full_multigrid: true,
            warm_full_multigrid: false,
            islands: true,
            threads: 1,
        }
    }
}

fn pad(cols: usize) -> usize {
    cols + 2
}

/// A level's matrix in f64 during setup: `get(r, c, dr, dc)` is the entry between cell
/// `(r, c)` and `(r + dr, c + dc)` (0 outside the grid).
trait Entries {
    #[cfg(test)]
    fn rows(&self) -> usize;
    #[cfg(test)]
    fn cols(&self) -> usize;
    fn get(&self, r: usize, c: usize, dr: isize, dc: isize) -> f64;
    /// The offsets `(dr, dc)` the stencil can have entries at.
    #[cfg(test)]
    fn offsets(&self) -> &'static [(isize, isize)] {
        &NINE_POINT
    }
}

#[cfg(test)]
const NINE_POINT: [(isize, isize); 9] = [
    (-1, -1),
    (-1, 0),
    (-1, 1),
    (0, -1),
    (0, 0),
    (0, 1),
    (1, -1),
    (1, 0),
    (1, 1),
];
#[cfg(test)]
const FIVE_POINT: [(isize, isize); 5] = [(-1, 0), (0, -1), (0, 0), (0, 1), (1, 0)];

/// The finest level: the system's 5-point structure.
struct Fine<'a>(&'a MrfSystem);

impl Entries for Fine<'_> {
    #[cfg(test)]
    fn rows(&self) -> usize {
        self.0.rows
    }
    #[cfg(test)]
    fn cols(&self) -> usize {
        self.0.cols
    }
    #[cfg(test)]
    fn offsets(&self) -> &'static [(isize, isize)] {
        &FIVE_POINT
    }
    #[inline]
    fn get(&self, r: usize, c: usize, dr: isize, dc: isize) -> f64 {
        let s = self.0;
        let cols = s.cols;
        let i = r * cols + c;
        match (dr, dc) {
            (0, 0) => {
                let mut d = s.data_weight[i] + s.weight_east[i] + s.weight_south[i];
                if c > 0 {
                    d += s.weight_east[i - 1];
                }
                if r > 0 {
                    d += s.weight_south[i - cols];
                }
                d
            }
            (0, 1) => -s.weight_east[i],
            (0, -1) if c > 0 => -s.weight_east[i - 1],
            (1, 0) => -s.weight_south[i],
            (-1, 0) if r > 0 => -s.weight_south[i - cols],
            _ => 0.0,
        }
    }
}

/// A padded 9-point stencil: centre, east, south, south-east and south-west entries per cell
/// (the others by symmetry).
#[derive(Debug, Clone)]
struct Stencil<T> {
    rows: usize,
    cols: usize,
    c: Vec<T>,
    e: Vec<T>,
    s: Vec<T>,
    se: Vec<T>,
    sw: Vec<T>,
}

impl<T: Copy + Default> Stencil<T> {
    fn zeros(rows: usize, cols: usize, nine: bool) -> Stencil<T> {
        let len = rows * cols + 2 * pad(cols);
        let z = || vec![T::default(); len];
        Stencil {
            rows,
            cols,
            c: z(),
            e: z(),
            s: z(),
            se: if nine { z() } else { Vec::new() },
            sw: if nine { z() } else { Vec::new() },
        }
    }
}

impl Entries for Stencil<f64> {
    #[cfg(test)]
    fn rows(&self) -> usize {
        self.rows
    }
    #[cfg(test)]
    fn cols(&self) -> usize {
        self.cols
    }
    #[inline]
    fn get(&self, r: usize, c: usize, dr: isize, dc: isize) -> f64 {
        let (rr, cc) = (r as isize + dr, c as isize + dc);
        if rr < 0 || cc < 0 || rr >= self.rows as isize || cc >= self.cols as isize {
            return 0.0;
        }
        let cols = self.cols;
        let k = pad(cols) + r * cols + c;
        match (dr, dc) {
            (0, 0) => self.c[k],
            (0, 1) => self.e[k],
            (0, -1) => self.e[k - 1],
            (1, 0) => self.s[k],
            (-1, 0) => self.s[k - cols],
            (1, 1) => self.se[k],
            (-1, -1) => self.se[k - cols - 1],
            (1, -1) => self.sw[k],
            (-1, 1) => self.sw[k - cols + 1],
            _ => 0.0,
        }
    }
}

/// A level's matrix in f64 during setup, a cell's nine entries at a time: entry
/// `3 (dr + 1) + dc + 1` of `row(r, c)` couples cell `(r, c)` to `(r + dr, c + dc)`, 0
/// outside the grid. The setup
/// kernels read the stencil through it without branching on its shape, and nothing is
/// written out (at 1024² that would be 75 MB).
trait Rows9 {
    fn shape(&self) -> (usize, usize);
    fn row(&self, r: usize, c: usize) -> [f64; 9];
}

/// The finest level: the system's 5-point stencil.
struct FineRows<'a> {
    system: &'a MrfSystem,
    /// The system's diagonal.
    diag: &'a [f64],
}

impl Rows9 for FineRows<'_> {
    fn shape(&self) -> (usize, usize) {
        (self.system.rows, self.system.cols)
    }

    #[inline(always)]
    fn row(&self, r: usize, c: usize) -> [f64; 9] {
        let s = self.system;
        let (rows, cols) = (s.rows, s.cols);
        let i = r * cols + c;
        let pick = |inside: bool, k: usize, w: &[f64]| if inside { -w[k] } else { 0.0 };
        [
            0.0,
            pick(r > 0, i.wrapping_sub(cols), &s.weight_south),
            0.0,
            pick(c > 0, i.wrapping_sub(1), &s.weight_east),
            self.diag[i],
            pick(c + 1 < cols, i, &s.weight_east),
            0.0,
            pick(r + 1 < rows, i, &s.weight_south),
            0.0,
        ]
    }
}

/// A coarse level's symmetric 9-point stencil.
impl Rows9 for Stencil<f64> {
    fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    #[inline(always)]
    fn row(&self, r: usize, c: usize) -> [f64; 9] {
        let (rows, cols) = (self.rows, self.cols);
        let (up, down, left, right) = (r > 0, r + 1 < rows, c > 0, c + 1 < cols);
        let k = pad(cols) + r * cols + c;
        // Inside the padding every index is valid; outside the grid the entry is 0.
        let pick = |inside: bool, v: f64| if inside { v } else { 0.0 };
        [
            pick(up && left, self.se[k - cols - 1]),
            pick(up, self.s[k - cols]),
            pick(up && right, self.sw[k - cols + 1]),
            pick(left, self.e[k - 1]),
            self.c[k],
            pick(right, self.e[k]),
            pick(down && left, self.sw[k]),
            pick(down, self.s[k]),
            pick(down && right, self.se[k]),
        ]
    }
}

/// Coarse parents of every fine index of one dimension: `(lo, hi)` (equal when the fine index
/// is a coarse one or has a single parent) and whether it is a coarse index.
#[derive(Debug, Clone)]
struct Parents {
    lo: Vec<usize>,
    hi: Vec<usize>,
    coarse: Vec<bool>,
    len: usize,
}

fn parents(n: usize, halve: bool) -> Parents {
    if !halve {
        return Parents {
            lo: (0..n).collect(),
            hi: (0..n).collect(),
            coarse: vec![true; n],
            len: n,
        };
    }
    let nc = n.div_ceil(2);
    let lo: Vec<usize> = (0..n).map(|i| i / 2).collect();
    let hi = (0..n)
        .map(|i| {
            if i % 2 == 1 && i / 2 + 1 < nc {
                i / 2 + 1
            } else {
                i / 2
            }
        })
        .collect();
    Parents {
        lo,
        hi,
        coarse: (0..n).map(|i| i % 2 == 0).collect(),
        len: nc,
    }
}

/// The prolongation from one level to the next finer: per fine cell four weights for the
/// parents `(lo, lo), (lo, hi), (hi, lo), (hi, hi)` (row, column); 0 where there is none.
#[derive(Debug, Clone)]
struct Transfer {
    rows: Parents,
    cols: Parents,
    /// Unpadded fine index.
    weight: Vec<[f32; 4]>,
}

impl Transfer {
    fn coarse_shape(&self) -> (usize, usize) {
        (self.rows.len, self.cols.len)
    }

    /// The four parents' coarse (row, col).
    #[cfg(test)]
    fn parent_cells(&self, r: usize, c: usize) -> [(usize, usize); 4] {
        let (rl, rh) = (self.rows.lo[r], self.rows.hi[r]);
        let (cl, ch) = (self.cols.lo[c], self.cols.hi[c]);
        [(rl, cl), (rl, ch), (rh, cl), (rh, ch)]
    }

    /// Whether both dimensions are halved (every level but the last few small ones): then a
    /// fine index `i` has the parent `i / 2`, and an odd one also `i / 2 + 1` (its slot 1)
    /// where that exists.
    fn halved(&self) -> bool {
        self.rows.len < self.rows.lo.len() && self.cols.len < self.cols.lo.len()
    }

    /// [`Transfer::restrict`] of a halved transfer, gathered coarse cell by coarse cell: the
    /// fine rows `2R − 1` (through its upper parent, slot 1), `2R` and `2R + 1`, each at the
    /// columns `2C − 1` (slot 1), `2C` and `2C + 1`. Row by row over slices, each coarse cell's
    /// sum taken in that order (the same sums as cell by cell), so that the interior of a row
    /// runs without branches.
    fn restrict_halved(&self, fine: &[f32], cols: usize, coarse: &mut [f32], split: bool) {
        let (crows, ccols) = self.coarse_shape();
        by_row_halves(split, coarse, ccols, crows, |coarse, at, rows| {
            self.restrict_halved_rows(fine, cols, coarse, at, rows);
        });
    }

    /// [`Transfer::restrict_halved`] of the coarse rows `coarse_rows`, into `coarse`, which
    /// holds the padded coarse values from index `coarse_at` on.
    fn restrict_halved_rows(
        &self,
        fine: &[f32],
        cols: usize,
        coarse: &mut [f32],
        coarse_at: usize,
        coarse_rows: std::ops::Range<usize>,
    ) {
        let rows = self.rows.lo.len();
        let (_, ccols) = self.coarse_shape();
        let (fp, cp) = (pad(cols), pad(ccols));
        for cr in coarse_rows {
            let at = cp + cr * ccols - coarse_at;
            let out = &mut coarse[at..at + ccols];
            out.iter_mut().for_each(|o| *o = 0.0);
            for (fr, slot) in [
                (2 * cr as isize - 1, 1),
                (2 * cr as isize, 0),
                (2 * cr as isize + 1, 0),
            ] {
                if fr < 0 || fr as usize >= rows {
                    continue;
                }
                let at = fr as usize * cols;
                let f = &fine[fp + at..fp + at + cols];
                let w = &self.weight[at..at + cols];
                restrict_row(out, f, w, slot);
            }
        }
    }

    /// [`Transfer::prolong`] of a halved transfer: fine row `r` from coarse rows `r / 2`
    /// (and `r / 2 + 1` if `r` is odd), by column pairs `2C`, `2C + 1`.
    fn prolong_halved(
        &self,
        coarse: &[f32],
        fine: &mut [f32],
        cols: usize,
        add: bool,
        split: bool,
    ) {
        let rows = self.rows.lo.len();
        by_row_halves(split, fine, cols, rows, |fine, at, rows| {
            self.prolong_halved_rows(coarse, fine, at, cols, add, rows);
        });
    }

    /// [`Transfer::prolong_halved`] of the fine rows `fine_rows`, into `fine`, which holds the
    /// padded fine values from index `fine_at` on.
    fn prolong_halved_rows(
        &self,
        coarse: &[f32],
        fine: &mut [f32],
        fine_at: usize,
        cols: usize,
        add: bool,
        fine_rows: std::ops::Range<usize>,
    ) {
        let (crows, ccols) = self.coarse_shape();
        let (fp, cp) = (pad(cols), pad(ccols));
        // Where the fine width is even, its last (odd) column has no second parent: a coarse
        // row is read one value past its end there (the next row's first value, or the
        // padding) under a weight of 0.
        let coarse_row = |cr: usize| &coarse[cp + cr * ccols..cp + cr * ccols + ccols + 1];
        for r in fine_rows {
            let lo = coarse_row(r / 2);
            let hi = (r % 2 == 1 && r / 2 + 1 < crows).then(|| coarse_row(r / 2 + 1));
            let at = fp + r * cols - fine_at;
            let out = &mut fine[at..at + cols];
            let w = &self.weight[r * cols..(r + 1) * cols];
            match (hi, add) {
                (None, false) => prolong_row::<false, false>(out, w, lo, lo),
                (None, true) => prolong_row::<false, true>(out, w, lo, lo),
                (Some(hi), false) => prolong_row::<true, false>(out, w, lo, hi),
                (Some(hi), true) => prolong_row::<true, true>(out, w, lo, hi),
            }
        }
    }

    /// `coarse = Pᵀ fine` (padded vectors); a halved transfer in two halves of rows, one a
    /// thread, when `split`.
    fn restrict(&self, fine: &[f32], fine_cols: usize, coarse: &mut [f32], split: bool) {
        if self.halved() {
            self.restrict_halved(fine, fine_cols, coarse, split);
        } else {
            self.restrict_parents(fine, fine_cols, coarse);
        }
    }

    /// [`Transfer::restrict`] through the parent tables, for any transfer.
    fn restrict_parents(&self, fine: &[f32], fine_cols: usize, coarse: &mut [f32]) {
        let (_, ccols) = self.coarse_shape();
        let (fp, cp) = (pad(fine_cols), pad(ccols));
        coarse.iter_mut().for_each(|v| *v = 0.0);
        let fine_rows = self.rows.lo.len();
        for r in 0..fine_rows {
            let (rl, rh) = (cp + self.rows.lo[r] * ccols, cp + self.rows.hi[r] * ccols);
            for c in 0..fine_cols {
                let i = r * fine_cols + c;
                let v = fine[fp + i];
                let w = &self.weight[i];
                let (cl, ch) = (self.cols.lo[c], self.cols.hi[c]);
                coarse[rl + cl] += w[0] * v;
                coarse[rl + ch] += w[1] * v;
                coarse[rh + cl] += w[2] * v;
                coarse[rh + ch] += w[3] * v;
            }
        }
    }

    /// `fine (+)= P coarse` (padded vectors); a halved transfer in two halves of rows, one a
    /// thread, when `split`.
    fn prolong(&self, coarse: &[f32], fine: &mut [f32], fine_cols: usize, add: bool, split: bool) {
        if self.halved() {
            self.prolong_halved(coarse, fine, fine_cols, add, split);
        } else {
            self.prolong_parents(coarse, fine, fine_cols, add);
        }
    }

    /// [`Transfer::prolong`] through the parent tables, for any transfer.
    fn prolong_parents(&self, coarse: &[f32], fine: &mut [f32], fine_cols: usize, add: bool) {
        let (_, ccols) = self.coarse_shape();
        let (fp, cp) = (pad(fine_cols), pad(ccols));
        let fine_rows = self.rows.lo.len();
        for r in 0..fine_rows {
            let (rl, rh) = (cp + self.rows.lo[r] * ccols, cp + self.rows.hi[r] * ccols);
            for c in 0..fine_cols {
                let i = r * fine_cols + c;
                let w = &self.weight[i];
                let (cl, ch) = (self.cols.lo[c], self.cols.hi[c]);
                let v = w[0] * coarse[rl + cl]
                    + w[1] * coarse[rl + ch]
                    + w[2] * coarse[rh + cl]
                    + w[3] * coarse[rh + ch];
                if add {
                    fine[fp + i] += v;
                } else {
                    fine[fp + i] = v;
                }
            }
        }
    }
}

/// One fine row's part of a coarse row of [`Transfer::restrict_halved`]: `out[C]` plus the
/// fine values at columns `2C − 1` (through their upper column parent), `2C` and `2C + 1`
/// times their weights, added in that order; `slot` is the row's parent (0 lower, 1 upper).
#[inline(always)]
fn restrict_row(out: &mut [f32], f: &[f32], w: &[[f32; 4]], slot: usize) {
    let cols = f.len().min(w.len());
    let ccols = out.len();
    let (a, b) = (2 * slot, 2 * slot + 1);
    let cell = |o: &mut f32, cc: usize| {
        let c = 2 * cc;
        if cc > 0 {
            *o += w[c - 1][b] * f[c - 1];
        }
        *o += w[c][a] * f[c];
        if c + 1 < cols {
            *o += w[c + 1][a] * f[c + 1];
        }
    };
    // The interior: both neighbours exist.
    let interior = 1..ccols.min(cols.saturating_sub(1) / 2).max(1);
    if let Some(o) = out.first_mut() {
        cell(o, 0);
    }
    for cc in interior.clone() {
        let c = 2 * cc;
        let o = &mut out[cc];
        *o += w[c - 1][b] * f[c - 1];
        *o += w[c][a] * f[c];
        *o += w[c + 1][a] * f[c + 1];
    }
    for (cc, o) in out.iter_mut().enumerate().skip(interior.end) {
        cell(o, cc);
    }
}

/// One fine row of [`Transfer::prolong_halved`] from its coarse rows `lo` (and `hi` with
/// `HI`), set or added (`ADD`): column `2C` takes `w0 lo[C] (+ w2 hi[C])`, column `2C + 1`
/// `w0 lo[C] + w1 lo[C + 1] (+ w2 hi[C] + w3 hi[C + 1])`, summed in that order.
#[inline(always)]
fn prolong_row<const HI: bool, const ADD: bool>(
    out: &mut [f32],
    w: &[[f32; 4]],
    lo: &[f32],
    hi: &[f32],
) {
    let put = |o: &mut f32, v: f32| {
        if ADD {
            *o += v;
        } else {
            *o = v;
        }
    };
    let pairs = out.len().min(w.len()) / 2;
    let (paired, tail) = out.split_at_mut(2 * pairs);
    for (cc, (o, w)) in paired
        .chunks_exact_mut(2)
        .zip(w.chunks_exact(2))
        .enumerate()
    {
        let mut even = w[0][0] * lo[cc];
        let mut odd = w[1][0] * lo[cc] + w[1][1] * lo[cc + 1];
        if HI {
            even += w[0][2] * hi[cc];
            odd += w[1][2] * hi[cc];
            odd += w[1][3] * hi[cc + 1];
        }
        put(&mut o[0], even);
        put(&mut o[1], odd);
    }
    // An odd width ends on an even column.
    if let (Some(o), Some(w)) = (tail.first_mut(), w.get(2 * pairs)) {
        let mut even = w[0] * lo[pairs];
        if HI {
            even += w[2] * hi[pairs];
        }
        put(o, even);
    }
}

/// The weight `−num / den` of an interpolation (0 where the collapsed centre `den` is not
/// positive).
#[inline(always)]
fn line_weight(num: f64, den: f64) -> f32 {
    if den > 0.0 { (-num / den) as f32 } else { 0.0 }
}

/// The weights of a fine cell on a coarse row (from its stencil `g`): its west and east
/// parents, slots 0 and 1.
#[inline(always)]
fn on_coarse_row(g: &[f64; 9]) -> [f32; 4] {
    let centre = g[4] + g[1] + g[7];
    let west = g[0] + g[3] + g[6];
    let east = g[2] + g[5] + g[8];
    [
        line_weight(west, centre),
        line_weight(east, centre),
        0.0,
        0.0,
    ]
}

/// The weights of a fine cell on a coarse column: its north and south parents, slots 0 and 2.
#[inline(always)]
fn on_coarse_column(g: &[f64; 9]) -> [f32; 4] {
    let centre = g[4] + g[3] + g[5];
    let north = g[0] + g[1] + g[2];
    let south = g[6] + g[7] + g[8];
    [
        line_weight(north, centre),
        0.0,
        line_weight(south, centre),
        0.0,
    ]
}

/// The operator-dependent interpolation of level `a` (see the module docs).
fn interpolation(a: &impl Rows9) -> Transfer {
    let (rows, cols) = a.shape();
    let rp = parents(rows, rows >= MIN_COARSEN);
    let cp = parents(cols, cols >= MIN_COARSEN);
    if rows >= MIN_COARSEN && cols >= MIN_COARSEN {
        return Transfer {
            weight: interpolation_halved(a),
            rows: rp,
            cols: cp,
        };
    }
    let mut weight = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            let g = a.row(r, c);
            weight.push(match (rp.coarse[r], cp.coarse[c]) {
                (true, true) => [1.0, 0.0, 0.0, 0.0],
                (true, false) => on_coarse_row(&g),
                (false, true) => on_coarse_column(&g),
                (false, false) => [0.0; 4],
            });
        }
    }
    // Cells off every coarse line: their own equation, the neighbours interpolated.
    for r in (0..rows).filter(|&r| !rp.coarse[r]) {
        for c in (0..cols).filter(|&c| !cp.coarse[c]) {
            let g = a.row(r, c);
            let centre = g[4];
            if centre <= 0.0 {
                continue;
            }
            let mut w = [0.0f64; 4];
            for (o, &aij) in g.iter().enumerate() {
                if o == 4 || aij == 0.0 {
                    continue;
                }
                let (dr, dc) = (o / 3, o % 3);
                let j = (r + dr - 1) * cols + (c + dc - 1);
                for (s, &v) in weight[j].iter().enumerate() {
                    // A neighbour across a row (column) hands its weights to the parents on
                    // its side; one in line keeps its own parent's side.
                    let tr = if dr == 1 { s / 2 } else { dr / 2 };
                    let tc = if dc == 1 { s % 2 } else { dc / 2 };
                    w[tr * 2 + tc] -= aij * f64::from(v) / centre;
                }
            }
            weight[r * cols + c] = w.map(|v| v as f32);
        }
    }
    Transfer {
        rows: rp,
        cols: cp,
        weight,
    }
}

/// [`interpolation`]'s weights where both dimensions halve: coarse cells at (even, even),
/// cells on coarse rows at (even, odd), on coarse columns at (odd, even), and the cells off
/// every coarse line at (odd, odd), each class in its own loop. An (odd, odd) cell's parents
/// are the coarse cells around it (slots 0-3: north-west, north-east, south-west, south-east);
/// each neighbour hands on its own weights (a coarse neighbour weight 1), taken off in the
/// generic loop's order, so that the weights are the same bit for bit.
fn interpolation_halved(a: &impl Rows9) -> Vec<[f32; 4]> {
    let (rows, cols) = a.shape();
    let mut weight = vec![[0.0f32; 4]; rows * cols];
    for (r, row) in weight.chunks_exact_mut(cols).enumerate() {
        if r % 2 == 0 {
            for (c, w) in row.iter_mut().enumerate() {
                *w = if c % 2 == 0 {
                    [1.0, 0.0, 0.0, 0.0]
                } else {
                    on_coarse_row(&a.row(r, c))
                };
            }
        } else {
            for (c, w) in row.iter_mut().enumerate().step_by(2) {
                *w = on_coarse_column(&a.row(r, c));
            }
        }
    }
    for r in (1..rows).step_by(2) {
        for c in (1..cols).step_by(2) {
            let g = a.row(r, c);
            let centre = g[4];
            if centre <= 0.0 {
                continue;
            }
            // A neighbour outside the grid has g = 0 and is not taken (its index may lie in
            // the next row, or past the end on the last row).
            let at = |dr: usize, dc: usize| {
                weight
                    .get((r + dr - 1) * cols + c + dc - 1)
                    .copied()
                    .unwrap_or([0.0; 4])
            };
            // Coarse-row neighbours (north, south): [west, east]; coarse-column neighbours
            // (west, east): [north, _, south].
            let (n, s) = (at(0, 1), at(2, 1));
            let (wn, e) = (at(1, 0), at(1, 2));
            let mut w = [0.0f64; 4];
            let mut take = |slot: usize, aij: f64, v: f32| {
                if aij != 0.0 {
                    w[slot] -= aij * f64::from(v) / centre;
                }
            };
            // In the generic loop's order: neighbour by neighbour, slot by slot.
            take(0, g[0], 1.0);
            take(0, g[1], n[0]);
            take(1, g[1], n[1]);
            take(1, g[2], 1.0);
            take(0, g[3], wn[0]);
            take(2, g[3], wn[2]);
            take(1, g[5], e[0]);
            take(3, g[5], e[2]);
            take(2, g[6], 1.0);
            take(2, g[7], s[0]);
            take(3, g[7], s[1]);
            take(3, g[8], 1.0);
            weight[r * cols + c] = w.map(|v| v as f32);
        }
    }
    weight
}

/// The Galerkin operator `Pᵀ A P` (9-point, f64), fine cell by fine cell: the cell's row of
/// `A P` over the 3 x 3 coarse cells it can reach, then that row scattered through the cell's
/// own interpolation weights into its parents' centre, east, south-west, south and south-east
/// entries (the rest follow by symmetry). Every index into the 3 x 3 block stays inside it
/// (a fine cell's parents and its neighbours' parents lie within one coarse cell of each
/// other).
fn galerkin(a: &impl Rows9, t: &Transfer) -> Stencil<f64> {
    if t.halved() {
        return galerkin_halved(a, t);
    }
    let (rows, cols) = a.shape();
    let (crows, ccols) = t.coarse_shape();
    let mut st = Stencil::<f64>::zeros(crows, ccols, true);
    let p = pad(ccols);
    let (rlo, clo) = (&t.rows.lo, &t.cols.lo);
    for r in 0..rows {
        // The block's first coarse row: the lowest parent of the rows r - 1 ..= r + 1.
        let br = rlo[r.max(1) - 1];
        for c in 0..cols {
            let bc = clo[c.max(1) - 1];
            let i = r * cols + c;
            let mut ap = [0.0f64; 9];
            for (o, &aij) in a.row(r, c).iter().enumerate() {
                if aij == 0.0 {
                    continue;
                }
                let (rj, cj) = (r + o / 3 - 1, c + o % 3 - 1);
                let (jr, jc) = (rlo[rj] - br, clo[cj] - bc);
                for (s, &w) in t.weight[rj * cols + cj].iter().enumerate() {
                    if w != 0.0 {
                        ap[(jr + s / 2) * 3 + jc + s % 2] += aij * f64::from(w);
                    }
                }
            }
            let (ir, ic) = (rlo[r] - br, clo[c] - bc);
            for (s, &w) in t.weight[i].iter().enumerate() {
                if w == 0.0 {
                    continue;
                }
                let w = f64::from(w);
                let (lr, lc) = (ir + s / 2, ic + s % 2);
                let k = p + (br + lr) * ccols + bc + lc;
                let at = |dr: usize, dc: usize| ap[(lr + dr) * 3 + lc + dc];
                st.c[k] += w * at(0, 0);
                st.e[k] += w * at(0, 1);
                st.s[k] += w * at(1, 0);
                st.se[k] += w * at(1, 1);
                if lc > 0 {
                    st.sw[k] += w * ap[(lr + 1) * 3 + lc - 1];
                }
            }
        }
    }
    st
}

/// [`galerkin`] where both dimensions halve. Then where everything lies in the 3 x 3 coarse
/// block follows from the parities of the fine cell's row and column alone, so each of the
/// four parity classes is compiled with its block positions and its possible interpolation
/// weights fixed (see [`galerkin_cell`]).
fn galerkin_halved(a: &impl Rows9, t: &Transfer) -> Stencil<f64> {
    let (rows, cols) = a.shape();
    let (crows, ccols) = t.coarse_shape();
    let mut st = Stencil::<f64>::zeros(crows, ccols, true);
    for r in 0..rows {
        for c in 0..cols {
            match (r % 2 == 1, c % 2 == 1) {
                (false, false) => galerkin_cell::<false, false>(a, t, &mut st, r, c),
                (false, true) => galerkin_cell::<false, true>(a, t, &mut st, r, c),
                (true, false) => galerkin_cell::<true, false>(a, t, &mut st, r, c),
                (true, true) => galerkin_cell::<true, true>(a, t, &mut st, r, c),
            }
        }
    }
    st
}

/// Block position, in one dimension, of the parents of the neighbour `d` (0, 1, 2 for
/// −1, 0, +1) of a fine index of parity `odd`, slot 0. The block starts at coarse index
/// `i / 2 − 1` for an even fine index `i` and at `i / 2` for an odd one.
const fn block_position(odd: bool, d: usize) -> usize {
    if odd {
        // 2K + 1: the neighbours 2K (parent K), 2K + 1 (K, K + 1), 2K + 2 (K + 1).
        [0, 0, 1][d]
    } else {
        // 2K: the neighbours 2K − 1 (K − 1, K), 2K (K), 2K + 1 (K, K + 1).
        [0, 1, 1][d]
    }
}

/// Whether the neighbour `d` of a fine index of parity `odd` is itself odd (and so can have
/// a second parent, slot 1).
const fn neighbour_odd(odd: bool, d: usize) -> bool {
    odd == (d == 1)
}

/// One fine cell's part of `Pᵀ A P` (a halved transfer): its row of `A P` over the 3 x 3
/// coarse block, then scattered through its own weights into its parents' entries.
#[inline(always)]
fn galerkin_cell<const ODD_R: bool, const ODD_C: bool>(
    a: &impl Rows9,
    t: &Transfer,
    st: &mut Stencil<f64>,
    r: usize,
    c: usize,
) {
    let cols = t.cols.lo.len();
    let row = a.row(r, c);
    let mut ap = [0.0f64; 9];
    for (o, &aij) in row.iter().enumerate() {
        if aij == 0.0 {
            continue;
        }
        let (dr, dc) = (o / 3, o % 3);
        let w = t.weight[(r + dr - 1) * cols + c + dc - 1];
        let (jr, jc) = (block_position(ODD_R, dr), block_position(ODD_C, dc));
        let (two_r, two_c) = (neighbour_odd(ODD_R, dr), neighbour_odd(ODD_C, dc));
        ap[jr * 3 + jc] += aij * f64::from(w[0]);
        if two_c {
            ap[jr * 3 + jc + 1] += aij * f64::from(w[1]);
        }
        if two_r {
            ap[(jr + 1) * 3 + jc] += aij * f64::from(w[2]);
            if two_c {
                ap[(jr + 1) * 3 + jc + 1] += aij * f64::from(w[3]);
            }
        }
    }
    let ccols = st.cols;
    let p = pad(ccols);
    // The cell's own parents: block position 1 (even) or 0 and 1 (odd).
    let (own_r, own_c) = (usize::from(!ODD_R), usize::from(!ODD_C));
    let wi = t.weight[r * cols + c];
    for (s, &w) in wi.iter().enumerate() {
        let (sa, sb) = (s / 2, s % 2);
        if (sa == 1 && !ODD_R) || (sb == 1 && !ODD_C) || w == 0.0 {
            continue;
        }
        let w = f64::from(w);
        let (lr, lc) = (own_r + sa, own_c + sb);
        let k = p + (r / 2 + sa) * ccols + c / 2 + sb;
        st.c[k] += w * ap[lr * 3 + lc];
        st.e[k] += w * ap[lr * 3 + lc + 1];
        st.s[k] += w * ap[(lr + 1) * 3 + lc];
        st.se[k] += w * ap[(lr + 1) * 3 + lc + 1];
        if lc > 0 {
            st.sw[k] += w * ap[(lr + 1) * 3 + lc - 1];
        }
    }
}

/// The operator-dependent interpolation through [`Entries`] (the form [`interpolation`] was
/// first written in, for its test).
#[cfg(test)]
fn interpolation_entries(a: &impl Entries) -> Transfer {
    let (rows, cols) = (a.rows(), a.cols());
    let rp = parents(rows, rows >= MIN_COARSEN);
    let cp = parents(cols, cols >= MIN_COARSEN);
    let mut weight = vec![[0.0f32; 4]; rows * cols];
    let safe = |num: f64, den: f64| if den > 0.0 { (-num / den) as f32 } else { 0.0 };
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            let g = |dr, dc| a.get(r, c, dr, dc);
            weight[i] = match (rp.coarse[r], cp.coarse[c]) {
                (true, true) => [1.0, 0.0, 0.0, 0.0],
                (true, false) => {
                    let centre = g(0, 0) + g(-1, 0) + g(1, 0);
                    let west = g(-1, -1) + g(0, -1) + g(1, -1);
                    let east = g(-1, 1) + g(0, 1) + g(1, 1);
                    [safe(west, centre), safe(east, centre), 0.0, 0.0]
                }
                (false, true) => {
                    let centre = g(0, 0) + g(0, -1) + g(0, 1);
                    let north = g(-1, -1) + g(-1, 0) + g(-1, 1);
                    let south = g(1, -1) + g(1, 0) + g(1, 1);
                    [safe(north, centre), 0.0, safe(south, centre), 0.0]
                }
                (false, false) => [0.0; 4],
            };
        }
    }
    // Cells off every coarse line: their own equation, the neighbours interpolated.
    for r in (0..rows).filter(|&r| !rp.coarse[r]) {
        for c in (0..cols).filter(|&c| !cp.coarse[c]) {
            let centre = a.get(r, c, 0, 0);
            if centre <= 0.0 {
                continue;
            }
            let mut w = [0.0f64; 4];
            for dr in -1isize..=1 {
                for dc in -1isize..=1 {
                    if dr == 0 && dc == 0 {
                        continue;
                    }
                    let aij = a.get(r, c, dr, dc);
                    if aij == 0.0 {
                        continue;
                    }
                    let j = (r as isize + dr) as usize * cols + (c as isize + dc) as usize;
                    let wj = weight[j];
                    for (s, &v) in wj.iter().enumerate() {
                        let (nr, nc) = (s / 2, s % 2);
                        let tr = match dr {
                            -1 => 0,
                            1 => 1,
                            _ => nr,
                        };
                        let tc = match dc {
                            -1 => 0,
                            1 => 1,
                            _ => nc,
                        };
                        w[tr * 2 + tc] -= aij * f64::from(v) / centre;
                    }
                }
            }
            weight[r * cols + c] = w.map(|v| v as f32);
        }
    }
    Transfer {
        rows: rp,
        cols: cp,
        weight,
    }
}

/// `Pᵀ A P` by scattering every fine product (the plain form of [`galerkin`], for its test).
#[cfg(test)]
fn galerkin_scatter(a: &impl Entries, t: &Transfer) -> Stencil<f64> {
    let (rows, cols) = (a.rows(), a.cols());
    let (crows, ccols) = t.coarse_shape();
    let mut acc = vec![[0.0f64; 9]; crows * ccols];
    for r in 0..rows {
        for c in 0..cols {
            let wi = t.weight[r * cols + c];
            let pi = t.parent_cells(r, c);
            for &(dr, dc) in a.offsets() {
                let aij = a.get(r, c, dr, dc);
                if aij == 0.0 {
                    continue;
                }
                let (rj, cj) = ((r as isize + dr) as usize, (c as isize + dc) as usize);
                let wj = t.weight[rj * cols + cj];
                let pj = t.parent_cells(rj, cj);
                for (k, &wk) in wi.iter().enumerate() {
                    if wk == 0.0 {
                        continue;
                    }
                    let (kr, kc) = pi[k];
                    let v = f64::from(wk) * aij;
                    let row = &mut acc[kr * ccols + kc];
                    for (l, &wl) in wj.iter().enumerate() {
                        if wl == 0.0 {
                            continue;
                        }
                        let (lr, lc) = pj[l];
                        let off = (lr + 1 - kr) * 3 + (lc + 1 - kc);
                        row[off] += v * f64::from(wl);
                    }
                }
            }
        }
    }
    let mut st = Stencil::<f64>::zeros(crows, ccols, true);
    let p = pad(ccols);
    for (i, row) in acc.iter().enumerate() {
        st.c[p + i] = row[4];
        st.e[p + i] = row[5];
        st.s[p + i] = row[7];
        st.se[p + i] = row[8];
        st.sw[p + i] = row[6];
    }
    st
}

/// The fine level's stencil, padded.
fn fine_stencil(system: &MrfSystem, diag: &[f64]) -> Stencil<f32> {
    let (rows, cols) = (system.rows, system.cols);
    let mut st = Stencil::<f32>::zeros(rows, cols, false);
    let p = pad(cols);
    for (i, d) in diag.iter().enumerate() {
        st.c[p + i] = *d as f32;
        st.e[p + i] = -system.weight_east[i] as f32;
        st.s[p + i] = -system.weight_south[i] as f32;
    }
    st
}

fn to_f32(st: &Stencil<f64>) -> Stencil<f32> {
    let f = |v: &Vec<f64>| v.iter().map(|&x| x as f32).collect();
    Stencil {
        rows: st.rows,
        cols: st.cols,
        c: f(&st.c),
        e: f(&st.e),
        s: f(&st.s),
        se: f(&st.se),
        sw: f(&st.sw),
    }
}

/// Thomas factors of the tridiagonal blocks of one direction: `inv` the inverse pivots, `up`
/// the eliminated super-diagonal.
#[derive(Debug, Clone)]
struct LineFactors {
    inv: Vec<f32>,
    up: Vec<f32>,
}

/// Factors of the row blocks (`rows_dir`) or column blocks, in f64 from an f32 stencil.
fn line_factors(st: &Stencil<f32>, rows_dir: bool) -> LineFactors {
    let (rows, cols) = (st.rows, st.cols);
    let p = pad(cols);
    let mut inv = vec![0.0f32; st.c.len()];
    let mut up = vec![0.0f32; st.c.len()];
    let mut step = |k: usize, sub: f32, prev_up: f32, sup: f32| {
        let m = f64::from(st.c[k]) - f64::from(sub) * f64::from(prev_up);
        let iv = if m > 0.0 { 1.0 / m } else { 0.0 };
        inv[k] = iv as f32;
        up[k] = (f64::from(sup) * iv) as f32;
        up[k]
    };
    if rows_dir {
        // Eight rows side by side: each row's recurrence is one chain of dependent divisions,
        // and independent chains overlap.
        const BLOCK: usize = 8;
        for first in (0..rows).step_by(BLOCK) {
            let block = first..(first + BLOCK).min(rows);
            let mut prev = [0.0f32; BLOCK];
            for c in 0..cols {
                for (pv, r) in prev.iter_mut().zip(block.clone()) {
                    let k = p + r * cols + c;
                    *pv = step(k, st.e[k - 1], *pv, st.e[k]);
                }
            }
        }
    } else {
        let mut prev = vec![0.0f32; cols];
        for r in 0..rows {
            for (c, pv) in prev.iter_mut().enumerate() {
                let k = p + r * cols + c;
                *pv = step(k, st.s[k - cols], *pv, st.s[k]);
            }
        }
    }
    LineFactors { inv, up }
}

/// One level of the hierarchy (f32, padded).
#[derive(Debug, Clone)]
struct Level {
    st: Stencil<f32>,
    nine: bool,
    xlines: LineFactors,
    ylines: LineFactors,
    b: Vec<f32>,
    x: Vec<f32>,
    r: Vec<f32>,
    /// [`ROW_GROUP`] rows of scratch for the line solves.
    lines: Vec<f32>,
    /// A split row pass's lines (see [`Level::splits`]); empty until the first.
    split_lines: Vec<f32>,
}

impl Level {
    fn new(st: Stencil<f32>, nine: bool) -> Level {
        let z = vec![0.0f32; st.c.len()];
        Level {
            xlines: line_factors(&st, true),
            ylines: line_factors(&st, false),
            nine,
            b: z.clone(),
            x: z.clone(),
            r: z,
            lines: vec![0.0; ROW_GROUP * st.cols],
            split_lines: Vec::new(),
            st,
        }
    }

    fn len(&self) -> usize {
        self.st.rows * self.st.cols
    }

    /// Whether this level's passes go in two halves on two threads, given the threads the
    /// options allow: only where a pass is long enough for the hand-over to pay.
    fn splits(&self, threads: usize) -> bool {
        threads > 1 && self.len() >= SPLIT_MIN_CELLS && self.st.rows >= 4 && self.st.cols >= 4
    }

    fn residual(&mut self, split: bool) {
        let Level { st, b, x, r, .. } = self;
        if self.nine {
            residual::<true>(st, b, x, r, split);
        } else {
            residual::<false>(st, b, x, r, split);
        }
    }

    /// One smoothing sweep: rows (even, odd) then columns (even, odd), or the reverse; each
    /// pass in two halves on two threads when `split` (the same answer, bit for bit).
    fn smooth(&mut self, forward: bool, alternating: bool, split: bool) {
        // (rows, colour) blocks in order; the reverse sweep runs them backwards.
        let order: &[(bool, usize)] = match (forward, alternating) {
            (true, true) => &[(true, 0), (true, 1), (false, 0), (false, 1)],
            (true, false) => &[(true, 0), (true, 1)],
            (false, true) => &[(false, 1), (false, 0), (true, 1), (true, 0)],
            (false, false) => &[(true, 1), (true, 0)],
        };
        if split && self.split_lines.len() < self.len() {
            self.split_lines = vec![0.0; self.len()];
        }
        for &(rows, colour) in order {
            self.solve_lines(rows, colour, split);
        }
    }

    /// Solves the rows (`rows`) or the columns of one colour exactly.
    fn solve_lines(&mut self, rows: bool, colour: usize, split: bool) {
        let Level {
            st,
            nine,
            xlines,
            ylines,
            b,
            x,
            lines,
            split_lines: out,
            ..
        } = self;
        match (rows, *nine, split) {
            (true, true, false) => row_lines::<true>(st, xlines, b, x, colour, lines),
            (true, false, false) => row_lines::<false>(st, xlines, b, x, colour, lines),
            (true, true, true) => row_lines_split::<true>(st, xlines, b, x, colour, out),
            (true, false, true) => row_lines_split::<false>(st, xlines, b, x, colour, out),
            // Split by columns, each half into a buffer of its own, the column lines took
            // longer on two threads than in place on one (0.72 against 0.57 ms at 512²):
            // they run whole.
            (false, true, _) => column_lines::<true>(st, ylines, b, x, colour, lines),
            (false, false, _) => column_lines::<false>(st, ylines, b, x, colour, lines),
        }
    }
}

/// Levels of at least this many cells split each pass of a cycle (the line solves, the
/// residual, the transfers) in two halves, one a thread, when the options give two: below it a
/// pass takes a few tens of microseconds and the hand-over (2-5 µs) would not pay.
const SPLIT_MIN_CELLS: usize = 128 * 128;

/// `v` (a padded level's values) cut before row `row`: the rows above it (and the leading
/// padding), and the rest.
fn split_at_row(v: &mut [f32], cols: usize, row: usize) -> (&mut [f32], &mut [f32]) {
    v.split_at_mut(pad(cols) + row * cols)
}

/// `work(part, part_at, rows)` writing the rows `0..rows` of `out` (a padded level of `cols`
/// values a row): in two halves of rows, one a thread, when `split`, else whole. `part` holds
/// `out` from index `part_at` on.
fn by_row_halves(
    split: bool,
    out: &mut [f32],
    cols: usize,
    rows: usize,
    work: impl Fn(&mut [f32], usize, std::ops::Range<usize>) + Sync,
) {
    if !split {
        return work(out, 0, 0..rows);
    }
    let half = rows / 2;
    let (top, bottom) = split_at_row(out, cols, half);
    let bottom_at = top.len();
    parallel::join(
        true,
        || work(top, 0, 0..half),
        || work(bottom, bottom_at, half..rows),
    );
}

/// `out = b − A x` on a padded level, in two halves of rows when `split`.
fn residual<const NINE: bool>(
    st: &Stencil<f32>,
    b: &[f32],
    x: &[f32],
    out: &mut [f32],
    split: bool,
) {
    by_row_halves(split, out, st.cols, st.rows, |out, out_at, rows| {
        residual_rows::<NINE>(st, b, x, out, out_at, rows);
    });
}

/// [`residual`] on the rows `rows`, into `out`, which holds the padded level's values from
/// index `out_at` on.
fn residual_rows<const NINE: bool>(
    st: &Stencil<f32>,
    b: &[f32],
    x: &[f32],
    out: &mut [f32],
    out_at: usize,
    rows: std::ops::Range<usize>,
) {
    let cols = st.cols;
    let p = pad(cols);
    for k in p + rows.start * cols..p + rows.end * cols {
        let mut ax = st.c[k] * x[k]
            + st.e[k] * x[k + 1]
            + st.e[k - 1] * x[k - 1]
            + st.s[k] * x[k + cols]
            + st.s[k - cols] * x[k - cols];
        if NINE {
            ax += st.se[k] * x[k + cols + 1]
                + st.se[k - cols - 1] * x[k - cols - 1]
                + st.sw[k] * x[k + cols - 1]
                + st.sw[k - cols + 1] * x[k - cols + 1];
        }
        out[k - out_at] = b[k] - ax;
    }
}

/// The `cols` values of `v` from `start`: one row of a padded array, or its neighbours'.
#[inline(always)]
fn window(v: &[f32], start: usize, cols: usize) -> &[f32] {
    &v[start..start + cols]
}

/// `h = b − (the couplings of the row starting at padded index `k0` to the rows above and
/// below) x`, the right-hand side of that row's block. The rows above and below are of the
/// other colour, not changed while the row is solved. Slices of exactly one row, so that it
/// vectorises.
#[inline(always)]
fn vertical_rhs<const NINE: bool>(
    st: &Stencil<f32>,
    b: &[f32],
    x: &[f32],
    k0: usize,
    h: &mut [f32],
) {
    let n = st.cols;
    let w = |v, at| window(v, at, n);
    let (bb, s, sn) = (w(b, k0), w(&st.s, k0), w(&st.s, k0 - n));
    let (xs, xn) = (w(x, k0 + n), w(x, k0 - n));
    let h = &mut h[..n];
    for c in 0..n {
        h[c] = bb[c] - s[c] * xs[c] - sn[c] * xn[c];
    }
    if NINE {
        let [se, sen, sw, swn, xse, xnw, xsw, xne] = corners(st, x, k0);
        for c in 0..n {
            h[c] -= se[c] * xse[c] + sen[c] * xnw[c] + sw[c] * xsw[c] + swn[c] * xne[c];
        }
    }
}

/// The diagonal couplings of the row starting at `k0` (a nine-point level) and the values they
/// couple to, each a row of `cols`: the cell's south-east weight, its north-west neighbour's
/// south-east weight, the cell's south-west weight, its north-east neighbour's south-west
/// weight, then x to the south-east, north-west, south-west and north-east.
#[inline(always)]
fn corners<'a>(st: &'a Stencil<f32>, x: &'a [f32], k0: usize) -> [&'a [f32]; 8] {
    let n = st.cols;
    let w = |v, at| window(v, at, n);
    [
        w(&st.se, k0),
        w(&st.se, k0 - n - 1),
        w(&st.sw, k0),
        w(&st.sw, k0 - n + 1),
        w(x, k0 + n + 1),
        w(x, k0 - n - 1),
        w(x, k0 + n - 1),
        w(x, k0 - n + 1),
    ]
}

/// Rows of one colour solved together: their Thomas recurrences are latency-bound, and
/// independent chains overlap. At 512² a level's row passes (both colours) took 1.00 ms with
/// 2, 0.64 ms with 4 and 0.59 ms with 8 rows at a time (the same answer). Compiling the sweep
/// for AVX-512 (`simd::widest`) made it slower (1.49 against 1.39 ms): it is bound by memory and
/// by the recurrences, not by the lanes.
const ROW_GROUP: usize = 8;

/// Solves the rows `colour, colour + 2, ...` exactly, the other rows held: [`ROW_GROUP`] rows
/// of the colour at a time, the last few one by one.
fn row_lines<const NINE: bool>(
    st: &Stencil<f32>,
    f: &LineFactors,
    b: &[f32],
    x: &mut [f32],
    colour: usize,
    h: &mut [f32],
) {
    let mut r = colour;
    while r < st.rows {
        let g = if r + 2 * (ROW_GROUP - 1) < st.rows {
            row_group::<NINE, ROW_GROUP>(st, f, b, x, r, h);
            ROW_GROUP
        } else {
            row_group::<NINE, 1>(st, f, b, x, r, h);
            1
        };
        store_rows(x, 0, h, r, g, st.cols);
        r += 2 * g;
    }
}

/// Writes the first `g` rows of `h` into the rows `r, r + 2, ...` of `x`, which holds a padded
/// level's values from index `x_at` on.
fn store_rows(x: &mut [f32], x_at: usize, h: &[f32], r: usize, g: usize, cols: usize) {
    let p = pad(cols);
    for (j, row) in h.chunks_exact(cols).take(g).enumerate() {
        let k0 = p + (r + 2 * j) * cols - x_at;
        x[k0..k0 + cols].copy_from_slice(row);
    }
}

/// [`row_lines`] with the colour's rows in two halves, one a thread: each half's rows solved
/// into its part of `out` (the other colour, all they read, is not written meanwhile), then
/// stored, again a half a thread.
fn row_lines_split<const NINE: bool>(
    st: &Stencil<f32>,
    f: &LineFactors,
    b: &[f32],
    x: &mut [f32],
    colour: usize,
    out: &mut [f32],
) {
    let (rows, cols) = (st.rows, st.cols);
    // The colour's rows are colour, colour + 2, ...: `count` of them.
    let count = (rows + 1).saturating_sub(colour) / 2;
    let half = count / 2;
    let (top, bottom) = out[..count * cols].split_at_mut(half * cols);
    {
        let x = &*x;
        parallel::join(
            true,
            || rows_into::<NINE>(st, f, b, x, colour, 0..half, top),
            || rows_into::<NINE>(st, f, b, x, colour + 2 * half, half..count, bottom),
        );
    }
    let first_below = colour + 2 * half;
    let (x_top, x_bottom) = split_at_row(x, cols, first_below);
    let bottom_at = x_top.len();
    parallel::join(
        true,
        || store_rows(x_top, 0, top, colour, half, cols),
        || store_rows(x_bottom, bottom_at, bottom, first_below, count - half, cols),
    );
}

/// Solves the colour's rows `first, first + 2, ...` (`lines.len()` of them; `lines` only
/// counts them) into consecutive rows of `out`, [`ROW_GROUP`] at a time, the last few one by
/// one.
fn rows_into<const NINE: bool>(
    st: &Stencil<f32>,
    f: &LineFactors,
    b: &[f32],
    x: &[f32],
    first: usize,
    lines: std::ops::Range<usize>,
    out: &mut [f32],
) {
    let cols = st.cols;
    let count = lines.len();
    let mut done = 0;
    while done < count {
        let h = &mut out[done * cols..];
        let r = first + 2 * done;
        done += if done + ROW_GROUP <= count {
            row_group::<NINE, ROW_GROUP>(st, f, b, x, r, h);
            ROW_GROUP
        } else {
            row_group::<NINE, 1>(st, f, b, x, r, h);
            1
        };
    }
}

/// Solves the rows `r, r + 2, ..., r + 2 (G − 1)` into the first `G` rows of `h`: each row's
/// right-hand side first (vectorised), then the `G` forward and backward recurrences side by
/// side.
#[inline(always)]
fn row_group<const NINE: bool, const G: usize>(
    st: &Stencil<f32>,
    f: &LineFactors,
    b: &[f32],
    x: &[f32],
    r: usize,
    h: &mut [f32],
) {
    let cols = st.cols;
    let p = pad(cols);
    let start: [usize; G] = std::array::from_fn(|j| p + (r + 2 * j) * cols);
    let mut hs: [&mut [f32]; G] = split_rows(h, cols);
    for (hj, &k0) in hs.iter_mut().zip(&start) {
        vertical_rhs::<NINE>(st, b, x, k0, hj);
    }
    let west: [&[f32]; G] = start.map(|k0| window(&st.e, k0 - 1, cols));
    let inv: [&[f32]; G] = start.map(|k0| window(&f.inv, k0, cols));
    let mut chain = [0.0f32; G];
    for c in 0..cols {
        for j in 0..G {
            chain[j] = (hs[j][c] - west[j][c] * chain[j]) * inv[j][c];
            hs[j][c] = chain[j];
        }
    }
    let up: [&[f32]; G] = start.map(|k0| window(&f.up, k0, cols));
    let mut chain = [0.0f32; G];
    for c in (0..cols).rev() {
        for j in 0..G {
            chain[j] = hs[j][c] - up[j][c] * chain[j];
            hs[j][c] = chain[j];
        }
    }
}

/// The first `G` rows of `cols` values of `h` (which holds at least that many).
#[inline(always)]
fn split_rows<const G: usize>(h: &mut [f32], cols: usize) -> [&mut [f32]; G] {
    let mut rest = h;
    std::array::from_fn(|_| {
        let (row, tail) = std::mem::take(&mut rest).split_at_mut(cols);
        rest = tail;
        row
    })
}

/// Solves the columns `colour, colour + 2, ...` exactly, the other columns held: the forward
/// elimination row by row, each row computed for every column (vectorised, into `h`; the
/// other colour's values are discarded) and the colour's cells taken, then the back
/// substitution.
fn column_lines<const NINE: bool>(
    st: &Stencil<f32>,
    f: &LineFactors,
    b: &[f32],
    x: &mut [f32],
    colour: usize,
    h: &mut [f32],
) {
    let (rows, cols) = (st.rows, st.cols);
    let p = pad(cols);
    let n = cols;
    let h = &mut h[..n];
    for r in 0..rows {
        let k0 = p + r * cols;
        {
            let w = |v, at| window(v, at, n);
            let (bb, e, ew, s, inv) = (
                w(b, k0),
                w(&st.e, k0),
                w(&st.e, k0 - 1),
                w(&st.s, k0 - n),
                w(&f.inv, k0),
            );
            let (xe, xw, xn) = (w(x, k0 + 1), w(x, k0 - 1), w(x, k0 - n));
            if NINE {
                let [se, sen, sw, swn, xse, xnw, xsw, xne] = corners(st, x, k0);
                for c in 0..n {
                    let rhs = bb[c]
                        - e[c] * xe[c]
                        - ew[c] * xw[c]
                        - (se[c] * xse[c] + sen[c] * xnw[c] + sw[c] * xsw[c] + swn[c] * xne[c]);
                    h[c] = (rhs - s[c] * xn[c]) * inv[c];
                }
            } else {
                for c in 0..n {
                    let rhs = bb[c] - e[c] * xe[c] - ew[c] * xw[c];
                    h[c] = (rhs - s[c] * xn[c]) * inv[c];
                }
            }
        }
        let row = &mut x[k0..k0 + n];
        for c in (colour..n).step_by(2) {
            row[c] = h[c];
        }
    }
    for r in (0..rows).rev() {
        let k0 = p + r * cols;
        let (head, tail) = x.split_at_mut(k0 + n);
        let (row, below) = (&mut head[k0..], &tail[..n]);
        let up = window(&f.up, k0, n);
        for c in (colour..n).step_by(2) {
            row[c] -= up[c] * below[c];
        }
    }
}

/// The level assembled densely and factored (`dense::cholesky`), or `None` if not positive
/// definite.
fn cholesky(a: &Stencil<f64>) -> Option<Vec<f64>> {
    let (rows, cols) = (a.rows, a.cols);
    let n = rows * cols;
    let mut m = vec![0.0; n * n];
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            for dr in -1isize..=1 {
                for dc in -1isize..=1 {
                    let v = a.get(r, c, dr, dc);
                    if v != 0.0 {
                        let j = (r as isize + dr) as usize * cols + (c as isize + dc) as usize;
                        m[i * n + j] = v;
                    }
                }
            }
        }
    }
    super::dense::cholesky(m, n)
}

/// The levels below the finest, each with the transfer from it to the one above, and the
/// coarsest operator in f64 (`None` when the finest is already the coarsest).
fn coarse_levels(
    system: &MrfSystem,
    diag: &[f64],
) -> (Vec<Level>, Vec<Transfer>, Option<Stencil<f64>>) {
    let mut levels = Vec::new();
    let mut transfers = Vec::new();
    let mut current: Option<Stencil<f64>> = None;
    loop {
        let (rows, cols) = current
            .as_ref()
            .map_or((system.rows, system.cols), |s| (s.rows, s.cols));
        if rows * cols <= COARSEST_CELLS || (rows < MIN_COARSEN && cols < MIN_COARSEN) {
            break;
        }
        let (t, next) = match &current {
            None => {
                let fine = FineRows { system, diag };
                let t = interpolation(&fine);
                let next = galerkin(&fine, &t);
                (t, next)
            }
            Some(a) => {
                let t = interpolation(a);
                let next = galerkin(a, &t);
                (t, next)
            }
        };
        levels.push(Level::new(to_f32(&next), true));
        transfers.push(t);
        current = Some(next);
    }
    (levels, transfers, current)
}

/// The BoxMG hierarchy of one system, reusable across solves of that system.
#[derive(Debug, Clone)]
pub struct Multigrid {
    levels: Vec<Level>,
    /// `transfers[l]`: from level `l + 1` to level `l`.
    transfers: Vec<Transfer>,
    coarsest: Option<Vec<f64>>,
    coarse_rhs: Vec<f64>,
    /// The finest level's islands, solved whole after its pre-smoothing and before its
    /// post-smoothing.
    islands: Islands,
    options: Options,
}

impl Multigrid {
    pub fn new(system: &MrfSystem) -> Multigrid {
        Multigrid::with_options(system, Options::default())
    }

    pub fn with_options(system: &MrfSystem, options: Options) -> Multigrid {
        let options = Options {
            sweeps: options.sweeps.max(1),
            fine_sweeps: options.fine_sweeps.max(1),
            threads: options.threads.max(1),
            ..options
        };
        let diag = system.diagonal();
        // The finest level's line factors and islands, and the coarse levels, each need only
        // the system: on two threads they are built side by side, the longer half (the coarse
        // chain) here, so that this thread does not wait on the other's.
        let ((coarse, transfers, current), (fine, islands)) = parallel::join(
            options.threads > 1,
            || coarse_levels(system, &diag),
            || {
                let islands = if options.islands {
                    Islands::find(system, &diag)
                } else {
                    Islands::default()
                };
                (Level::new(fine_stencil(system, &diag), false), islands)
            },
        );
        let mut levels = vec![fine];
        levels.extend(coarse);
        let last_len = levels.last().map_or(0, Level::len);
        let coarsest = if last_len <= DENSE_MAX_CELLS {
            match &current {
                Some(a) => cholesky(a),
                None => {
                    // No coarse level: factor the fine one.
                    let (rows, cols) = (system.rows, system.cols);
                    let mut st = Stencil::<f64>::zeros(rows, cols, true);
                    let p = pad(cols);
                    let f = Fine(system);
                    for r in 0..rows {
                        for c in 0..cols {
                            let k = p + r * cols + c;
                            st.c[k] = f.get(r, c, 0, 0);
                            st.e[k] = f.get(r, c, 0, 1);
                            st.s[k] = f.get(r, c, 1, 0);
                        }
                    }
                    cholesky(&st)
                }
            }
        } else {
            None
        };
        Multigrid {
            levels,
            transfers,
            coarsest,
            coarse_rhs: vec![0.0; last_len],
            islands,
            options,
        }
    }

    /// Grid levels, finest first.
    pub fn depth(&self) -> usize {
        self.levels.len()
    }

    fn load_rhs(&mut self, r: &[f64]) {
        if let Some(l) = self.levels.first_mut() {
            let p = pad(l.st.cols);
            for (b, r) in l.b[p..].iter_mut().zip(r) {
                *b = *r as f32;
            }
        }
    }

    fn store_x(&self, z: &mut [f64]) {
        if let Some(l) = self.levels.first() {
            let p = pad(l.st.cols);
            for (z, x) in z.iter_mut().zip(&l.x[p..]) {
                *z = f64::from(*x);
            }
        }
    }

    /// `z = M⁻¹ r` for the `r` in the finest level's `b` (see [`Multigrid::load_rhs`]): one
    /// cycle from zero; `z` is then [`Multigrid::preconditioned`].
    fn precondition(&mut self) {
        self.cycle(0, true);
    }

    /// The last [`Multigrid::precondition`]'s `z` (f32, the finest level's cells).
    fn preconditioned(&self) -> &[f32] {
        match self.levels.first() {
            Some(l) => {
                let p = pad(l.st.cols);
                &l.x[p..p + l.len()]
            }
            None => &[],
        }
    }

    /// The finest level's right-hand side (f32, its cells), to be written before
    /// [`Multigrid::precondition`].
    fn rhs_mut(&mut self) -> &mut [f32] {
        match self.levels.first_mut() {
            Some(l) => {
                let (p, n) = (pad(l.st.cols), l.len());
                &mut l.b[p..p + n]
            }
            None => &mut [],
        }
    }

    /// Full multigrid for `b`, into `x`.
    fn full_multigrid(&mut self, b: &[f64], x: &mut [f64]) {
        self.load_rhs(b);
        let threads = self.options.threads;
        for l in 0..self.transfers.len() {
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            let f = &fine[l];
            let split = coarse[0].splits(threads);
            self.transfers[l].restrict(&f.b, f.st.cols, &mut coarse[0].b, split);
        }
        let last = self.levels.len() - 1;
        self.cycle(last, true);
        for l in (0..last).rev() {
            {
                let (fine, coarse) = self.levels.split_at_mut(l + 1);
                let f = &mut fine[l];
                let (cols, split) = (f.st.cols, f.splits(threads));
                self.transfers[l].prolong(&coarse[0].x, &mut f.x, cols, false, split);
            }
            self.cycle(l, false);
        }
        self.store_x(x);
    }

    /// One cycle on level `l` for its `b`, from zero or from its current `x`.
    fn cycle(&mut self, l: usize, zero: bool) {
        let last = self.levels.len() - 1;
        let opts = self.options;
        let sweeps = if l == 0 {
            opts.fine_sweeps
        } else {
            opts.sweeps
        };
        if l == last {
            let level = &mut self.levels[l];
            let p = pad(level.st.cols);
            let n = level.len();
            match &self.coarsest {
                Some(f) => {
                    for (d, s) in self.coarse_rhs.iter_mut().zip(&level.b[p..p + n]) {
                        *d = f64::from(*s);
                    }
                    super::dense::cholesky_solve(f, n, &mut self.coarse_rhs);
                    for (d, s) in level.x[p..p + n].iter_mut().zip(&self.coarse_rhs) {
                        *d = *s as f32;
                    }
                }
                None => {
                    if zero {
                        level.x.iter_mut().for_each(|v| *v = 0.0);
                    }
                    let split = level.splits(opts.threads);
                    for _ in 0..FALLBACK_SWEEPS {
                        level.smooth(true, true, split);
                        level.smooth(false, true, split);
                    }
                }
            }
            return;
        }
        {
            let level = &mut self.levels[l];
            let split = level.splits(opts.threads);
            if zero {
                level.x.iter_mut().for_each(|v| *v = 0.0);
            }
            for _ in 0..sweeps {
                level.smooth(true, opts.alternating, split);
            }
            if l == 0 {
                self.islands.solve(level, true);
            }
            level.residual(split);
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            let f = &fine[l];
            let coarse_split = coarse[0].splits(opts.threads);
            self.transfers[l].restrict(&f.r, f.st.cols, &mut coarse[0].b, coarse_split);
        }
        self.cycle(l + 1, true);
        if opts.w_cycle && l + 1 < last {
            self.cycle(l + 1, false);
        }
        let (fine, coarse) = self.levels.split_at_mut(l + 1);
        let f = &mut fine[l];
        let (cols, split) = (f.st.cols, f.splits(opts.threads));
        self.transfers[l].prolong(&coarse[0].x, &mut f.x, cols, true, split);
        if l == 0 {
            self.islands.solve(f, false);
        }
        for _ in 0..sweeps {
            f.smooth(false, opts.alternating, split);
        }
    }
}

/// Cells of the finest level coupled this much more strongly to each other than to the rest
/// form an island (see [`Islands`]).
const ISLAND_CONTRAST: f64 = 10.0;
/// The largest island solved whole.
const ISLAND_MAX_CELLS: usize = 48;

/// The edges an island grows along, per cell: bit 0 east, 1 west, 2 south, 3 north (the
/// order [`Islands::find`] visits them in). From cell `i` the edge of weight `w` to `j` is
/// followed when it is strong (`w > 0` and at least 1 / [`ISLAND_CONTRAST`] of the stronger of
/// the two cells' strongest edges) or when it is `j`'s strongest. Computed once per edge, so that
/// the search itself only tests bits: most of the grid is one large component it must walk.
fn followed_edges(rows: usize, cols: usize, east: &[f64], south: &[f64]) -> Vec<u8> {
    let n = rows * cols;
    if n == 0 {
        return Vec::new();
    }
    let last = cols - 1;
    // Row by row over slices, gathering (no scatter), so that the loops vectorise.
    let mut strongest = vec![0.0f64; n];
    for (r, s) in strongest.chunks_exact_mut(cols).enumerate() {
        let row = r * cols..(r + 1) * cols;
        let e = &east[row.start..row.start + last];
        for (s, &w) in s[..last].iter_mut().zip(e) {
            *s = s.max(w);
        }
        for (s, &w) in s[1..].iter_mut().zip(e) {
            *s = s.max(w);
        }
        if r + 1 < rows {
            for (s, &w) in s.iter_mut().zip(&south[row.clone()]) {
                *s = s.max(w);
            }
        }
        if r > 0 {
            for (s, &w) in s.iter_mut().zip(&south[row.start - cols..row.start]) {
                *s = s.max(w);
            }
        }
    }
    // Whether the edge of weight `w` between cells of strongest edges `a` and `b` is followed
    // from the first to the second, and back.
    let follow = |w: f64, a: f64, b: f64| {
        let strong = w > 0.0 && w * ISLAND_CONTRAST >= a.max(b);
        (u8::from(strong || w >= b), u8::from(strong || w >= a))
    };
    let mut out = vec![0u8; n];
    for r in 0..rows {
        let at = r * cols;
        let (e, s) = (&east[at..at + last], &strongest[at..at + cols]);
        let o = &mut out[at..at + cols];
        for (c, (o, &w)) in o[..last].iter_mut().zip(e).enumerate() {
            *o |= follow(w, s[c], s[c + 1]).0;
        }
        for (c, (o, &w)) in o[1..].iter_mut().zip(e).enumerate() {
            *o |= follow(w, s[c], s[c + 1]).1 << 1;
        }
        if r + 1 < rows {
            let (w, below) = (&south[at..at + cols], &strongest[at + cols..at + 2 * cols]);
            let (here, next) = out[at..at + 2 * cols].split_at_mut(cols);
            for c in 0..cols {
                let (down, up) = follow(w[c], s[c], below[c]);
                here[c] |= down << 2;
                next[c] |= up << 3;
            }
        }
    }
    out
}

/// Small groups of cells strongly coupled to each other and weakly to everything else, with
/// their blocks of `A` factored: on the texture's saturated patches (edge weights 0.2 inside,
/// 2e-4 to the outside), a handful of cells with no reading hangs on edges a thousand times
/// weaker than its own. Their common level is a mode of almost zero energy that line
/// relaxation barely moves (a 2 x 2 patch spans two lines) and that is too small for the
/// coarse grids to represent: measured on the simulated 512² world, 0.1 % of the cells held
/// 84 % of the error after 6 CG iterations, all on such patches. Solving each island exactly,
/// as one block of a block Gauss-Seidel step, removes those modes. In the cycle it runs after
/// the finest level's pre-smoothing and (in reverse order) before its post-smoothing, so the
/// cycle stays symmetric.
///
/// An island is a connected component, of 2 to [`ISLAND_MAX_CELLS`] cells, of the edges whose
/// weight is at least 1 / [`ISLAND_CONTRAST`] of the stronger of its two cells' strongest
/// edges, together with the edges that are the strongest of the cell they lead to (so that a
/// satellite hanging on the island by its strongest edge is solved with it).
#[derive(Debug, Clone, Default)]
struct Islands {
    /// Every island's cells (padded indices of the finest level), one island after another.
    cells: Vec<usize>,
    /// Island `i` is `cells[start[i]..start[i + 1]]`.
    start: Vec<usize>,
    /// Island `i`'s Cholesky factor (`n x n`, f64) starts at `factor_at[i]`.
    factors: Vec<f64>,
    factor_at: Vec<usize>,
    /// The couplings of cell `cells[c]` to cells outside its island (padded index, entry of
    /// `A`): `outside[outside_at[c]..outside_at[c + 1]]`.
    outside: Vec<(usize, f32)>,
    outside_at: Vec<usize>,
    /// Scratch for one island's right-hand side.
    rhs: Vec<f64>,
}

impl Islands {
    /// The islands of `system`, whose diagonal is `diag`.
    fn find(system: &MrfSystem, diag: &[f64]) -> Islands {
        let (rows, cols) = (system.rows, system.cols);
        let n = rows * cols;
        let p = pad(cols);
        let (we, ws) = (&system.weight_east, &system.weight_south);
        // The edges of cell i: (neighbour, weight), east, west, south, north.
        let edges = |i: usize| {
            let (r, c) = (i / cols, i % cols);
            [
                (c + 1 < cols).then(|| (i + 1, we[i])),
                (c > 0).then(|| (i - 1, we[i.wrapping_sub(1)])),
                (r + 1 < rows).then(|| (i + cols, ws[i])),
                (r > 0).then(|| (i - cols, ws[i.wrapping_sub(cols)])),
            ]
            .into_iter()
            .flatten()
        };
        let follow = followed_edges(rows, cols, we, ws);
        let mut islands = Islands {
            start: vec![0],
            outside_at: vec![0],
            rhs: vec![0.0; ISLAND_MAX_CELLS],
            ..Islands::default()
        };
        let mut seen = vec![false; n];
        let mut component = Vec::new();
        for first in 0..n {
            if seen[first] {
                continue;
            }
            // What `first` reaches over the edges followed, given up once it is too large.
            component.clear();
            component.push(first);
            seen[first] = true;
            let mut next = 0;
            while next < component.len() {
                let i = component[next];
                next += 1;
                let out = follow[i];
                let neighbours = [i + 1, i.wrapping_sub(1), i + cols, i.wrapping_sub(cols)];
                for (d, j) in neighbours.into_iter().enumerate() {
                    if out & (1 << d) != 0 && !seen[j] {
                        seen[j] = true;
                        component.push(j);
                    }
                }
            }
            let m = component.len();
            if !(2..=ISLAND_MAX_CELLS).contains(&m) {
                continue;
            }
            let local = |j: usize| component.iter().position(|&c| c == j);
            let mut a = vec![0.0; m * m];
            let mut outside = Vec::new();
            let mut outside_at = Vec::with_capacity(m);
            for (li, &i) in component.iter().enumerate() {
                a[li * m + li] = diag[i];
                for (j, w) in edges(i) {
                    match local(j) {
                        Some(lj) => a[li * m + lj] = -w,
                        None => outside.push((p + j, -w as f32)),
                    }
                }
                outside_at.push(outside.len());
            }
            let Some(factor) = super::dense::cholesky(a, m) else {
                continue;
            };
            islands.cells.extend(component.iter().map(|&i| p + i));
            islands.start.push(islands.cells.len());
            islands.factor_at.push(islands.factors.len());
            islands.factors.extend_from_slice(&factor);
            let base = islands.outside.len();
            islands.outside.extend_from_slice(&outside);
            islands
                .outside_at
                .extend(outside_at.iter().map(|&e| base + e));
        }
        islands
    }

    fn count(&self) -> usize {
        self.factor_at.len()
    }

    /// One block Gauss-Seidel step over the islands of the finest `level`: each island's
    /// cells solved together, the rest held; in order or in reverse.
    fn solve(&mut self, level: &mut Level, forward: bool) {
        let (b, x) = (&level.b, &mut level.x);
        let count = self.count();
        for step in 0..count {
            let i = if forward { step } else { count - 1 - step };
            let (c0, c1) = (self.start[i], self.start[i + 1]);
            let m = c1 - c0;
            let rhs = &mut self.rhs[..m];
            for (r, c) in rhs.iter_mut().zip(c0..c1) {
                let k = self.cells[c];
                let mut v = f64::from(b[k]);
                for &(j, a) in &self.outside[self.outside_at[c]..self.outside_at[c + 1]] {
                    v -= f64::from(a) * f64::from(x[j]);
                }
                *r = v;
            }
            let at = self.factor_at[i];
            super::dense::cholesky_solve(&self.factors[at..at + m * m], m, rhs);
            for (&k, &v) in self.cells[c0..c1].iter().zip(rhs.iter()) {
                x[k] = v as f32;
            }
        }
    }
}

/// Partial sums of the vector loops below: eight, so that they vectorise.
const LANES: usize = 8;

/// `Σ a_i b_i` for an f32 `b`, in f64.
fn dot_f32(a: &[f64], b: &[f32]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * f64::from(*y))
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..LANES {
            acc[k] += x[k] * f64::from(y[k]);
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// `r -= alpha ap`, `rhs = r` (as f32), and returns `Σ r_i²`.
fn step_residual(r: &mut [f64], ap: &[f64], alpha: f64, rhs: &mut [f32]) -> f64 {
    let n = r.len().min(ap.len()).min(rhs.len());
    let (r, ap, rhs) = (&mut r[..n], &ap[..n], &mut rhs[..n]);
    let mut acc = [0.0f64; LANES];
    let mut cr = r.chunks_exact_mut(LANES);
    let mut ca = ap.chunks_exact(LANES);
    let mut cb = rhs.chunks_exact_mut(LANES);
    for ((r, ap), b) in (&mut cr).zip(&mut ca).zip(&mut cb) {
        for k in 0..LANES {
            r[k] -= alpha * ap[k];
            b[k] = r[k] as f32;
            acc[k] += r[k] * r[k];
        }
    }
    let mut tail = 0.0;
    for ((r, ap), b) in cr
        .into_remainder()
        .iter_mut()
        .zip(ca.remainder())
        .zip(cb.into_remainder())
    {
        *r -= alpha * ap;
        *b = *r as f32;
        tail += *r * *r;
    }
    acc.iter().sum::<f64>() + tail
}

/// Solves `system` to `‖b − A y‖ ≤ tolerance ‖b‖` (at most `max_iterations` CG steps), from
/// `initial` (a previous map: a warm start) or, without one, from full multigrid.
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
    super::check_solve_args(tolerance, system.len(), initial)?;
    let fine = mg.levels.first().map_or((0, 0), |l| (l.st.rows, l.st.cols));
    if fine != (system.rows, system.cols) {
        return Err(FusionError::InitialSize {
            got: fine.0 * fine.1,
            expected: system.len(),
        });
    }
    let n = system.len();
    let (k, z) = (&system.data_weight, &system.data_target);
    let k_sum: f64 = k.iter().sum();
    let offset = if k_sum > 0.0 {
        k.iter().zip(z).map(|(k, z)| k * z).sum::<f64>() / k_sum
    } else {
        0.0
    };
    let b_norm = system
        .rhs()
        .iter()
        .map(|v| v * v)
        .sum::<f64>()
        .sqrt()
        .max(f64::MIN_POSITIVE);
    // The offset-free right-hand side K (z − z̄).
    let b: Vec<f64> = k
        .iter()
        .zip(z)
        .map(|(k, z)| if *k > 0.0 { k * (z - offset) } else { 0.0 })
        .collect();
    let mut x = vec![0.0; n];
    let mut r = vec![0.0; n];
    // The CG's vector work (the products with A, the updates and the sums) goes in two
    // halves side by side on two threads (see `Halves`).
    let halves = Halves {
        parallel: mg.options.threads > 1,
    };
    match initial {
        Some(x0) => {
            for (x, v) in x.iter_mut().zip(x0) {
                *x = v - offset;
            }
            if mg.options.warm_full_multigrid {
                correct_by_full_multigrid(mg, system, &b, &mut x, &mut r, halves);
            }
        }
        None if mg.options.full_multigrid => mg.full_multigrid(&b, &mut x),
        None => {}
    }
    halves.residual(system, &x, &b, &mut r);
    let goal = tolerance * b_norm;
    let mut rnorm = halves.dot(&r, &r).sqrt();
    let mut iterations = 0;
    if rnorm > goal {
        let mut ap = vec![0.0; n];
        mg.load_rhs(&r);
        mg.precondition();
        let mut p: Vec<f64> = mg.preconditioned().iter().map(|&v| f64::from(v)).collect();
        let mut rz = halves.dot_f32(&r, mg.preconditioned());
        while iterations < max_iterations {
            iterations += 1;
            halves.apply(system, &p, &mut ap);
            let pap = halves.dot(&p, &ap);
            if !(pap.is_finite() && pap > 0.0) {
                break;
            }
            let alpha = rz / pap;
            halves.axpy(&mut x, alpha, &p);
            // r -= α A p, its norm, and r loaded as the cycle's right-hand side, in one pass.
            rnorm = halves
                .step_residual(&mut r, &ap, alpha, mg.rhs_mut())
                .sqrt();
            if rnorm <= goal {
                break;
            }
            mg.precondition();
            let z = mg.preconditioned();
            let rz_next = halves.dot_f32(&r, z);
            let beta = rz_next / rz;
            rz = rz_next;
            halves.new_direction(&mut p, z, beta);
        }
        // The true residual, not the recurrence's.
        halves.residual(system, &x, &b, &mut r);
        rnorm = halves.dot(&r, &r).sqrt();
    }
    Ok(Solution {
        converged: rnorm <= goal,
        elevation_m: x.iter().map(|v| v + offset).collect(),
        iterations,
        relative_residual: rnorm / b_norm,
    })
}

/// The CG's vector operations, each in two fixed halves (the products with `A` by rows, the
/// rest by cells), run side by side on two threads when `parallel` (inside a
/// [`crate::parallel::Pool`]). A sum is the first half's plus the second's with one thread or
/// two, so the solve gives the same answer bit for bit either way.
#[derive(Debug, Clone, Copy)]
struct Halves {
    parallel: bool,
}

impl Halves {
    /// Where vectors of `n` cells split: the middle, rounded down to whole lanes.
    fn mid(n: usize) -> usize {
        n / 2 / LANES * LANES
    }

    /// `out = A x`.
    fn apply(self, system: &MrfSystem, x: &[f64], out: &mut [f64]) {
        let (rows, cols) = (system.rows(), system.cols());
        let mid = rows / 2;
        let (lo, hi) = out.split_at_mut((mid * cols).min(out.len()));
        parallel::join(
            self.parallel,
            || system.apply_rows(x, lo, 0..mid),
            || system.apply_rows(x, hi, mid..rows),
        );
    }

    /// `r = b − A x`.
    fn residual(self, system: &MrfSystem, x: &[f64], b: &[f64], r: &mut [f64]) {
        let (rows, cols) = (system.rows(), system.cols());
        let mid = rows / 2;
        let at = (mid * cols).min(r.len());
        let (lo, hi) = r.split_at_mut(at);
        let (b_lo, b_hi) = b.split_at(at.min(b.len()));
        let band = |out: &mut [f64], b: &[f64], band| {
            system.apply_rows(x, out, band);
            for (ri, bi) in out.iter_mut().zip(b) {
                *ri = bi - *ri;
            }
        };
        parallel::join(
            self.parallel,
            || band(lo, b_lo, 0..mid),
            || band(hi, b_hi, mid..rows),
        );
    }

    /// `Σ a_i b_i`.
    fn dot(self, a: &[f64], b: &[f64]) -> f64 {
        self.sum(a, b, dot)
    }

    /// `Σ a_i b_i` with `b` in f32.
    fn dot_f32(self, a: &[f64], b: &[f32]) -> f64 {
        self.sum(a, b, dot_f32)
    }

    /// `part(a's half, b's half)` of both halves, summed.
    fn sum<T: Sync>(self, a: &[f64], b: &[T], part: fn(&[f64], &[T]) -> f64) -> f64 {
        let m = Self::mid(a.len().min(b.len()));
        let (first, second) = parallel::join(
            self.parallel,
            || part(&a[..m], &b[..m]),
            || part(&a[m..], &b[m..]),
        );
        first + second
    }

    /// `x += alpha p`.
    fn axpy(self, x: &mut [f64], alpha: f64, p: &[f64]) {
        self.each(x, p, |x, p| *x += alpha * p);
    }

    /// `p = z + beta p`.
    fn new_direction(self, p: &mut [f64], z: &[f32], beta: f64) {
        self.each(p, z, |p, z| *p = f64::from(*z) + beta * *p);
    }

    /// `update(out_i, v_i)` for every cell, in halves.
    fn each<T: Sync>(self, out: &mut [f64], v: &[T], update: impl Fn(&mut f64, &T) + Sync) {
        let m = Self::mid(out.len().min(v.len()));
        let (lo, hi) = out.split_at_mut(m);
        let (v_lo, v_hi) = v.split_at(m);
        let half = |out: &mut [f64], v: &[T]| {
            for (o, v) in out.iter_mut().zip(v) {
                update(o, v);
            }
        };
        parallel::join(self.parallel, || half(lo, v_lo), || half(hi, v_hi));
    }

    /// [`step_residual`] in halves; the sum of squares of both.
    fn step_residual(self, r: &mut [f64], ap: &[f64], alpha: f64, rhs: &mut [f32]) -> f64 {
        let m = Self::mid(r.len().min(ap.len()).min(rhs.len()));
        let (r_lo, r_hi) = r.split_at_mut(m);
        let (ap_lo, ap_hi) = ap.split_at(m);
        let (b_lo, b_hi) = rhs.split_at_mut(m);
        let (first, second) = parallel::join(
            self.parallel,
            || step_residual(r_lo, ap_lo, alpha, b_lo),
            || step_residual(r_hi, ap_hi, alpha, b_hi),
        );
        first + second
    }
}

/// `x += e` with `e` the full-multigrid answer of `A e = b − A x` (see
/// [`Options::warm_full_multigrid`]); `r` is scratch.
fn correct_by_full_multigrid(
    mg: &mut Multigrid,
    system: &MrfSystem,
    b: &[f64],
    x: &mut [f64],
    r: &mut [f64],
    halves: Halves,
) {
    halves.residual(system, x, b, r);
    let mut e = vec![0.0; x.len()];
    mg.full_multigrid(r, &mut e);
    halves.axpy(x, 1.0, &e);
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::super::test_support::sample;
    use super::super::{PaperParams, Reading, multigrid};
    use super::*;

    /// A textured image: smooth shading times per-pixel noise, some of it dark.
    fn image(rows: usize, cols: usize) -> Vec<f32> {
        let mut state = 12345u64;
        (0..rows * cols)
            .map(|i| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let noise = (state >> 40) as f32 / (1u64 << 24) as f32;
                let (r, c) = ((i / cols) as f32, (i % cols) as f32);
                let shade = 0.5 + 0.5 * (0.13 * c).sin() * (0.09 * r).cos();
                (shade * (0.7 + 0.6 * noise)).clamp(0.0, 1.0)
            })
            .collect()
    }

    fn max_diff32(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    fn max_diff(a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn it_equals_the_algebraic_multigrid_on_an_image_weighted_grid() {
        let (rows, cols) = (70, 90);
        let readings = sample(rows, cols, 7, |r, c| {
            1000.0 + 0.2 * r - 0.1 * c + 3.0 * (0.3 * c).sin()
        });
        let img = image(rows, cols);
        let system = MrfSystem::paper(rows, cols, &readings, Some(&img), &PaperParams::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let amg = multigrid::solve(&system, None, 1e-12, 500).unwrap_or_else(|e| panic!("{e}"));
        let bmg = solve(&system, None, 1e-12, 500).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            bmg.converged,
            "{} after {}",
            bmg.relative_residual, bmg.iterations
        );
        let literal = system
            .relative_residual(&bmg.elevation_m)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(literal < 1e-10, "literal residual {literal}");
        let diff = max_diff(&amg.elevation_m, &bmg.elevation_m);
        assert!(diff < 1e-3, "max difference {diff} m");
        // At the working tolerance too.
        let loose = solve(&system, None, 1e-6, 500).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            loose.converged && loose.iterations < 30,
            "{}",
            loose.iterations
        );
    }

    #[test]
    fn a_sparsely_sampled_plane_is_recovered_as_by_the_algebraic_multigrid() {
        let (rows, cols) = (64, 80);
        let plane = |r: f64, c: f64| 100.0 + 0.5 * r - 0.25 * c;
        let readings = sample(rows, cols, 10, plane);
        let params = PaperParams {
            lidar_weight: 100.0,
            image_weight: 1.0,
            ..PaperParams::default()
        };
        let system = MrfSystem::paper(rows, cols, &readings, None, &params)
            .unwrap_or_else(|e| panic!("{e}"));
        let s = solve(&system, None, 1e-8, 200).unwrap_or_else(|e| panic!("{e}"));
        let amg = multigrid::solve(&system, None, 1e-8, 200).unwrap_or_else(|e| panic!("{e}"));
        assert!(s.converged);
        let mut worst: f64 = 0.0;
        for r in 10..rows - 10 {
            for c in 10..cols - 10 {
                worst = worst.max((s.elevation_m[r * cols + c] - plane(r as f64, c as f64)).abs());
            }
        }
        // The membrane's tents: as in multigrid's test, small against the 30 m relief.
        assert!(worst < 1.5, "worst interior error {worst} m");
        let diff = max_diff(&amg.elevation_m, &s.elevation_m);
        assert!(diff < 1e-3, "max difference to the AMG {diff} m");
    }

    #[test]
    fn an_all_dark_image_converges() {
        let (rows, cols) = (48, 40);
        let readings = sample(rows, cols, 5, |r, c| r + c);
        let dark = vec![0.0f32; rows * cols];
        let system = MrfSystem::paper(rows, cols, &readings, Some(&dark), &PaperParams::default())
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(system.weight_east()[0] > 0.0);
        let s = solve(&system, None, 1e-6, 500).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            s.converged,
            "{} after {}",
            s.relative_residual, s.iterations
        );
        assert!(s.elevation_m.iter().all(|v| v.is_finite()));
        let amg = multigrid::solve(&system, None, 1e-10, 500).unwrap_or_else(|e| panic!("{e}"));
        let tight = solve(&system, None, 1e-10, 500).unwrap_or_else(|e| panic!("{e}"));
        assert!(max_diff(&amg.elevation_m, &tight.elevation_m) < 1e-3);
    }

    #[test]
    fn a_full_multigrid_correction_of_a_warm_start_saves_iterations_after_a_new_stripe() {
        let (rows, cols) = (128, 128);
        let surface = |r: f64, c: f64| (r * 0.1).sin() * 5.0 + c * 0.05;
        let readings = sample(rows, cols, 9, surface);
        let img = image(rows, cols);
        let params = PaperParams::default();
        let system = MrfSystem::paper(rows, cols, &readings, Some(&img), &params)
            .unwrap_or_else(|e| panic!("{e}"));
        let before = solve(&system, None, 1e-6, 200).unwrap_or_else(|e| panic!("{e}"));
        // A scan across the map: a stripe of new readings, 0.3 m above the old surface.
        let mut more = readings.clone();
        for c in (0..cols).step_by(2) {
            for r in 60..64 {
                more.push(Reading {
                    row: r,
                    col: c,
                    elevation_m: surface(r as f64, c as f64) + 0.3,
                });
            }
        }
        let system = MrfSystem::paper(rows, cols, &more, Some(&img), &params)
            .unwrap_or_else(|e| panic!("{e}"));
        let warm = |correct: bool| {
            let options = Options {
                warm_full_multigrid: correct,
                ..Options::default()
            };
            let mut mg = Multigrid::with_options(&system, options);
            solve_with(&mut mg, &system, Some(&before.elevation_m), 1e-6, 200)
                .unwrap_or_else(|e| panic!("{e}"))
        };
        let (plain, corrected) = (warm(false), warm(true));
        assert!(plain.converged && corrected.converged);
        assert!(
            corrected.iterations < plain.iterations,
            "{} iterations with the correction, {} without",
            corrected.iterations,
            plain.iterations
        );
        let tight = solve(&system, None, 1e-10, 500).unwrap_or_else(|e| panic!("{e}"));
        assert!(max_diff(&corrected.elevation_m, &tight.elevation_m) < 1e-3);
        assert!(max_diff(&plain.elevation_m, &tight.elevation_m) < 1e-3);
    }

    #[test]
    fn a_warm_start_from_the_answer_takes_no_iterations() {
        let (rows, cols) = (64, 64);
        let readings = sample(rows, cols, 8, |r, c| (r * 0.1).sin() * 5.0 + c * 0.05);
        let img = image(rows, cols);
        let system = MrfSystem::paper(rows, cols, &readings, Some(&img), &PaperParams::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let mut mg = Multigrid::new(&system);
        let cold = solve_with(&mut mg, &system, None, 1e-6, 200).unwrap_or_else(|e| panic!("{e}"));
        assert!(cold.converged);
        let again = solve_with(&mut mg, &system, Some(&cold.elevation_m), 1e-6, 200)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(again.iterations, 0);
        let mut near = cold.elevation_m.clone();
        near[100] += 0.5;
        let warm =
            solve_with(&mut mg, &system, Some(&near), 1e-6, 200).unwrap_or_else(|e| panic!("{e}"));
        assert!(warm.converged && warm.iterations <= cold.iterations.max(1));
    }

    #[test]
    fn odd_thin_and_tiny_grids_converge() {
        for (rows, cols) in [
            (2, 2),
            (2, 3),
            (3, 3),
            (5, 7),
            (2, 300),
            (257, 3),
            (33, 65),
            (31, 64),
            (101, 99),
        ] {
            let readings = sample(rows, cols, 3, |r, c| 50.0 + r - 0.5 * c);
            let img = image(rows, cols);
            let system =
                MrfSystem::paper(rows, cols, &readings, Some(&img), &PaperParams::default())
                    .unwrap_or_else(|e| panic!("{e}"));
            let s = solve(&system, None, 1e-9, 300).unwrap_or_else(|e| panic!("{e}"));
            assert!(
                s.converged,
                "{rows} x {cols}: {} after {}",
                s.relative_residual, s.iterations
            );
            let amg = multigrid::solve(&system, None, 1e-11, 500).unwrap_or_else(|e| panic!("{e}"));
            let diff = max_diff(&amg.elevation_m, &s.elevation_m);
            assert!(diff < 1e-3, "{rows} x {cols}: {diff} m");
        }
    }

    /// The island search's definition, edge by edge through closures: the grid is walked
    /// from each cell not yet taken, in index order, over the edges followed from the cell
    /// reached (east, west, south, north).
    fn reference_islands(system: &MrfSystem) -> Vec<Vec<usize>> {
        let (rows, cols) = (system.rows, system.cols);
        let n = rows * cols;
        let (we, ws) = (&system.weight_east, &system.weight_south);
        let edges = |i: usize| {
            let (r, c) = (i / cols, i % cols);
            [
                (c + 1 < cols).then(|| (i + 1, we[i])),
                (c > 0).then(|| (i - 1, we[i.wrapping_sub(1)])),
                (r + 1 < rows).then(|| (i + cols, ws[i])),
                (r > 0).then(|| (i - cols, ws[i.wrapping_sub(cols)])),
            ]
            .into_iter()
            .flatten()
        };
        let strongest: Vec<f64> = (0..n)
            .map(|i| edges(i).map(|(_, w)| w).fold(0.0, f64::max))
            .collect();
        let strong = |i: usize, j: usize, w: f64| {
            w > 0.0 && w * ISLAND_CONTRAST >= strongest[i].max(strongest[j])
        };
        let mut seen = vec![false; n];
        let mut out = Vec::new();
        for first in 0..n {
            if seen[first] {
                continue;
            }
            let mut component = vec![first];
            seen[first] = true;
            let mut next = 0;
            while next < component.len() {
                let i = component[next];
                next += 1;
                for (j, w) in edges(i) {
                    if !seen[j] && (strong(i, j, w) || w >= strongest[j]) {
                        seen[j] = true;
                        component.push(j);
                    }
                }
            }
            if (2..=ISLAND_MAX_CELLS).contains(&component.len()) {
                out.push(component);
            }
        }
        out
    }

    #[test]
    fn the_island_search_follows_its_definition() {
        // A textured image with saturated patches of every size and dark holes.
        for (rows, cols, seed) in [(61, 47, 3u64), (40, 90, 11), (2, 30, 5)] {
            let mut state = seed;
            let mut img = image(rows, cols);
            for _ in 0..rows * cols / 30 {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let at = (state >> 33) as usize % (rows * cols);
                let (value, size) = (if state & 1 == 0 { 1.0 } else { 0.0 }, (state >> 8) % 4);
                for k in 0..=size as usize {
                    if let Some(v) = img.get_mut(at + k) {
                        *v = value;
                    }
                }
            }
            let readings = sample(rows, cols, 9, |r, c| 0.1 * r + 0.05 * c);
            let system =
                MrfSystem::paper(rows, cols, &readings, Some(&img), &PaperParams::default())
                    .unwrap_or_else(|e| panic!("{e}"));
            let islands = Islands::find(&system, &system.diagonal());
            let found: Vec<Vec<usize>> = (0..islands.count())
                .map(|i| {
                    islands.cells[islands.start[i]..islands.start[i + 1]]
                        .iter()
                        .map(|&k| k - pad(cols))
                        .collect()
                })
                .collect();
            let expected = reference_islands(&system);
            assert!(
                rows < 3 || expected.len() > 2,
                "{rows} x {cols}: too few islands to test"
            );
            assert_eq!(found, expected, "{rows} x {cols}");
        }
    }

    #[test]
    fn two_threads_give_the_same_answer_bit_for_bit() {
        // Large enough that the finest level's passes split (`SPLIT_MIN_CELLS`); odd rows, so
        // that the colours' halves differ in size.
        let (rows, cols) = (131, 150);
        assert!(rows * cols >= SPLIT_MIN_CELLS);
        let readings = sample(rows, cols, 8, |r, c| {
            50.0 + 0.3 * r - 0.2 * c + (0.2 * c).sin()
        });
        let img = image(rows, cols);
        let system = MrfSystem::paper(rows, cols, &readings, Some(&img), &PaperParams::default())
            .unwrap_or_else(|e| panic!("{e}"));
        // Cold, and warm from a start with a bump in it (the rolling DEM's way: corrected by
        // full multigrid first).
        let bumped: Vec<f64> = (0..rows * cols)
            .map(|i| {
                if (i / cols) % 40 < 6 && (i % cols) % 33 < 5 {
                    51.0
                } else {
                    50.0
                }
            })
            .collect();
        let solve = |threads, initial: Option<&[f64]>| {
            let options = Options {
                threads,
                warm_full_multigrid: true,
                ..Options::default()
            };
            let mut mg = Multigrid::with_options(&system, options);
            solve_with(&mut mg, &system, initial, 1e-9, 200).unwrap_or_else(|e| panic!("{e}"))
        };
        // In a pool of two the halves run side by side; outside one, one after the other.
        let pool = crate::parallel::Pool::new(2, "test", || {}).unwrap_or_else(|e| panic!("{e}"));
        for initial in [None, Some(bumped.as_slice())] {
            let one = solve(1, initial);
            assert!(one.converged && one.iterations > 3, "{}", one.iterations);
            for (threads, in_pool) in [(2, true), (5, true), (2, false)] {
                let many = if in_pool {
                    pool.run(|| solve(threads, initial))
                } else {
                    solve(threads, initial)
                };
                assert_eq!(many.iterations, one.iterations, "{threads} threads");
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert!(
                    bits(&many.elevation_m) == bits(&one.elevation_m),
                    "{threads} threads, in a pool: {in_pool}, warm: {}",
                    initial.is_some()
                );
            }
        }
    }

    #[test]
    fn a_patch_of_saturated_pixels_is_an_island_and_solved_whole() {
        let (rows, cols) = (24, 26);
        // Sparse readings (one in 49 cells), none on the patch.
        let readings: Vec<Reading> = sample(rows, cols, 7, |r, c| 0.3 * r - 0.2 * c)
            .into_iter()
            .filter(|r| !(9..=12).contains(&r.row))
            .collect();
        let mut img = vec![0.3f32; rows * cols];
        let patch = [(10, 10), (10, 11), (11, 10), (11, 11), (11, 12)];
        for &(r, c) in &patch {
            img[r * cols + c] = 1.0;
        }
        let system = MrfSystem::paper(rows, cols, &readings, Some(&img), &PaperParams::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let islands = Islands::find(&system, &system.diagonal());
        assert_eq!(islands.count(), 1);
        let mut cells = islands.cells.clone();
        cells.sort_unstable();
        let expected: Vec<usize> = patch
            .iter()
            .map(|&(r, c)| pad(cols) + r * cols + c)
            .collect();
        assert_eq!(cells, expected);
        // Its couplings to the outside: the 10 edges from the patch to the grey around it.
        assert_eq!(islands.outside.len(), 10);
        // The same answer with and without, in no more iterations with.
        let solve = |islands| {
            let options = Options {
                islands,
                ..Options::default()
            };
            let mut mg = Multigrid::with_options(&system, options);
            solve_with(&mut mg, &system, None, 1e-9, 200).unwrap_or_else(|e| panic!("{e}"))
        };
        let (with, without) = (solve(true), solve(false));
        assert!(with.converged && without.converged);
        assert!(
            with.iterations <= without.iterations,
            "{} > {}",
            with.iterations,
            without.iterations
        );
        assert!(max_diff(&with.elevation_m, &without.elevation_m) < 1e-4);
    }

    #[test]
    fn the_halved_transfers_equal_the_parent_tables_and_are_adjoint() {
        for (rows, cols) in [(20, 23), (17, 16), (16, 16), (9, 11)] {
            let readings = sample(rows, cols, 3, |r, c| r - c);
            let img = image(rows, cols);
            let system =
                MrfSystem::paper(rows, cols, &readings, Some(&img), &PaperParams::default())
                    .unwrap_or_else(|e| panic!("{e}"));
            let diag = system.diagonal();
            let t = interpolation(&FineRows {
                system: &system,
                diag: &diag,
            });
            assert!(t.halved());
            let (crows, ccols) = t.coarse_shape();
            let padded = |n: usize, w: usize, f: &dyn Fn(usize) -> f32| {
                let mut v = vec![0.0f32; n + 2 * pad(w)];
                for i in 0..n {
                    v[pad(w) + i] = f(i);
                }
                v
            };
            let fine = padded(rows * cols, cols, &|i| ((i * 37) % 11) as f32 - 5.0);
            let coarse = padded(crows * ccols, ccols, &|i| ((i * 13) % 7) as f32 - 3.0);
            let (mut r1, mut r2) = (coarse.clone(), coarse.clone());
            t.restrict_halved(&fine, cols, &mut r1, false);
            t.restrict_parents(&fine, cols, &mut r2);
            assert!(max_diff32(&r1, &r2) < 1e-5, "{rows} x {cols}: restrict");
            let (mut p1, mut p2) = (fine.clone(), fine.clone());
            t.prolong_halved(&coarse, &mut p1, cols, true, false);
            t.prolong_parents(&coarse, &mut p2, cols, true);
            assert!(p1 == p2, "{rows} x {cols}: prolong");
            // In two halves of rows, on two threads: the same values.
            let pool =
                crate::parallel::Pool::new(2, "test", || {}).unwrap_or_else(|e| panic!("{e}"));
            let (mut r3, mut p3) = (coarse.clone(), fine.clone());
            pool.run(|| {
                t.restrict_halved(&fine, cols, &mut r3, true);
                t.prolong_halved(&coarse, &mut p3, cols, true, true);
            });
            assert!(r3 == r1 && p3 == p1, "{rows} x {cols}: split");
            // <R f, c> = <f, P c>.
            let mut pc = vec![0.0f32; fine.len()];
            t.prolong(&coarse, &mut pc, cols, false, false);
            let dot32 = |a: &[f32], b: &[f32]| -> f64 {
                a.iter()
                    .zip(b)
                    .map(|(x, y)| f64::from(*x) * f64::from(*y))
                    .sum()
            };
            let (lhs, rhs) = (dot32(&r1, &coarse), dot32(&fine, &pc));
            assert!((lhs - rhs).abs() < 1e-6 * lhs.abs().max(1.0), "{lhs} {rhs}");
        }
    }

    #[test]
    fn the_coarse_operators_are_the_galerkin_products() {
        for (rows, cols) in [(20, 23), (9, 2), (16, 16)] {
            let readings = sample(rows, cols, 3, |r, c| r - c);
            let img = image(rows, cols);
            let system =
                MrfSystem::paper(rows, cols, &readings, Some(&img), &PaperParams::default())
                    .unwrap_or_else(|e| panic!("{e}"));
            let diag = system.diagonal();
            let fine = FineRows {
                system: &system,
                diag: &diag,
            };
            let t = interpolation(&fine);
            assert_eq!(t.weight, interpolation_entries(&Fine(&system)).weight);
            let (a, b) = (galerkin(&fine, &t), galerkin_scatter(&Fine(&system), &t));
            let t2 = interpolation(&a);
            assert_eq!(t2.weight, interpolation_entries(&a).weight);
            let (a2, b2) = (galerkin(&a, &t2), galerkin_scatter(&a, &t2));
            for (x, y) in [(&a, &b), (&a2, &b2)] {
                for (u, v) in [
                    (&x.c, &y.c),
                    (&x.e, &y.e),
                    (&x.s, &y.s),
                    (&x.se, &y.se),
                    (&x.sw, &y.sw),
                ] {
                    let d = max_diff(u, v);
                    assert!(d < 1e-12, "{rows} x {cols}: {d}");
                }
                // Symmetric positive definite (the row sums may dip below 0 next to a
                // reading, where the interpolation of a constant dips).
                if x.rows * x.cols <= 400 {
                    assert!(cholesky(x).is_some(), "{rows} x {cols}: not SPD");
                }
            }
        }
    }

    #[test]
    fn bad_inputs_are_named() {
        let readings = sample(10, 10, 3, |r, c| r + c);
        let system = MrfSystem::paper(10, 10, &readings, None, &PaperParams::default())
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(matches!(
            solve(&system, Some(&[0.0; 3]), 1e-6, 10),
            Err(FusionError::InitialSize { got: 3, .. })
        ));
        assert!(matches!(
            solve(&system, None, 0.0, 10),
            Err(FusionError::Parameter { .. })
        ));
        let other = MrfSystem::paper(12, 10, &readings, None, &PaperParams::default())
            .unwrap_or_else(|e| panic!("{e}"));
        let mut mg = Multigrid::new(&other);
        assert!(solve_with(&mut mg, &system, None, 1e-6, 10).is_err());
    }
}
