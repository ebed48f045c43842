//! Exact Euclidean distance transform (Felzenszwalb and Huttenlocher, 2012): for every cell,
//! the distance to the nearest hazard cell, in O(N).
//!
//! The ground beyond the map is unknown, so it counts as a hazard: a cell's distance is at
//! most its distance to the first cell outside the grid. Distances run between cell centres.
//!
//! Squared distances in cells² are integers, so the whole transform runs in exact integer
//! arithmetic and only `√d² · cell` is floating point (f64, then f32, looked up in a table for
//! the smaller d²): the metres are bit for bit those of the plain algorithm. The column pass
//! runs across all columns at once, one row at a time (contiguous, vectorised), and keeps its
//! distances, as f32 bits, in the output, which the row pass then overwrites row by row, so
//! nothing else of the grid's size is allocated. The row pass builds each row's lower
//! envelope of parabolas with cross-multiplied integer comparisons instead of divisions, four
//! rows interleaved (each row's stack is one chain of dependent, hard-to-predict steps), then
//! gives each cell its parabola by counting the envelope's crossings before it. Measured at
//! 1024² (the hazard bench DEM's hazards, release, one core, AVX2): 5.4-5.6 ms, from 23-24 ms
//! for the earlier f64 version with transposes.

// Every index is a cell of the grid or of a 1-D scratch line of the grid's longest side + 2;
// none comes from input values.
#![allow(clippy::indexing_slicing)]

use crate::terrain::GridGeometry;

/// Distance from every cell to the nearest cell where `hazard` is true (or to the outside of
/// the grid), m. `hazard` is row-major on `geometry`; a wrong length gives `None`, and so does
/// a side beyond [`GridGeometry::MAX_SIDE`] (the integer arithmetic is exact up to it).
pub fn distance_to_hazard_m(hazard: &[bool], geometry: &GridGeometry) -> Option<Vec<f32>> {
    let (rows, cols) = (geometry.rows, geometry.cols);
    if hazard.len() != rows * cols || rows.max(cols) > GridGeometry::MAX_SIDE {
        return None;
    }
    if cols == 0 {
        return Some(Vec::new());
    }
    Some(transform_dispatch(hazard, cols, geometry.cell_size_m))
}

/// [`transform`] compiled for the widest vectors the CPU has ([`crate::simd`]).
fn transform_dispatch(hazard: &[bool], cols: usize, cell: f64) -> Vec<f32> {
    crate::simd::widest(Transform { hazard, cols, cell })
}

struct Transform<'a> {
    hazard: &'a [bool],
    cols: usize,
    cell: f64,
}

impl crate::simd::Kernel for Transform<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run(self) -> Vec<f32> {
        transform(self.hazard, self.cols, self.cell)
    }
}

#[inline(always)]
fn transform(hazard: &[bool], cols: usize, cell: f64) -> Vec<f32> {
    // Column pass, top down: each cell's distance to the nearest hazard above it in its
    // column (or to the outside, above row 0), in cells. Kept, as the bits of the f32s, in
    // the output, which the row pass then overwrites row by row.
    let mut out: Vec<f32> = Vec::with_capacity(hazard.len());
    let mut line = vec![0u32; cols];
    for mask in hazard.chunks_exact(cols) {
        for (d, &h) in line.iter_mut().zip(mask) {
            *d = if h { 0 } else { *d + 1 };
        }
        out.extend(line.iter().map(|&d| f32::from_bits(d)));
    }
    // Bottom up: the nearest hazard below (or the outside, below the last row) finishes the
    // column pass, one row at a time just before the row pass needs it; `line` holds the
    // finished row below. The row pass takes `LANES` rows at once (see `Envelope::build`).
    line.fill(0);
    let mut envelope = Envelope::new(cols, cell);
    for block in out.rchunks_mut(cols * LANES) {
        let count = block.len() / cols;
        for (row, f) in block
            .chunks_exact(cols)
            .rev()
            .zip(envelope.f.chunks_exact_mut(cols + 2))
        {
            for ((f, d), below) in f[1..=cols].iter_mut().zip(row).zip(line.iter_mut()) {
                let (up, own) = (*below + 1, d.to_bits());
                let g = if up < own { up } else { own };
                *below = g;
                *f = (g * g) as i32;
            }
        }
        envelope.build();
        for (lane, row) in block.chunks_exact_mut(cols).rev().enumerate().take(count) {
            envelope.emit(lane, row, cell);
        }
    }
    out
}

/// Rows whose envelopes are built together: each row's stack is one long chain of
/// dependent, hard-to-predict steps, and independent rows let the CPU overlap them.
const LANES: usize = 4;

/// Squared distances below this, cells², are looked up rather than computed.
const METRES_TABLE: i32 = 1 << 13;

/// A squared distance in cells², as metres.
#[inline(always)]
fn metres(d2: i32, cell: f64) -> f32 {
    (f64::from(d2).sqrt() * cell) as f32
}

/// One parabola of a row's lower envelope.
#[derive(Clone, Copy, Default)]
struct Vertex {
    /// Position p, cells from the left outside.
    at: i32,
    /// f(p) + p².
    value: i32,
    /// The crossing with the previous parabola of the envelope is at x = num / (2 den).
    num: i32,
    den: i32,
}

/// The left outside, on every envelope for good: a crossing at −∞ (den 0, num < 0) makes
/// every pop test fail.
const OUTSIDE: Vertex = Vertex {
    at: 0,
    value: 0,
    num: -1,
    den: 0,
};

/// Scratch for the row pass: the 1-D transform of a row padded with the outside (a hazard
/// just beyond each end), as the lower envelope of the parabolas `(x − p)² + f(p)`, for
/// `LANES` rows.
struct Envelope {
    /// Positions per row, cells + 2.
    n: usize,
    /// f(p) = g(p)² per row, p = 0 and n − 1 being the outside (0).
    f: Vec<i32>,
    /// Each row's envelope, left to right, from index 1 of its n + 1; index 0 is never read
    /// as a vertex.
    stack: Vec<Vertex>,
    /// Each row's envelope size.
    last: [usize; LANES],
    /// How many of the envelope's crossings fall just before each cell.
    starts: Vec<i32>,
    /// [`metres`] of the smaller squared distances.
    metres: Vec<f32>,
}

impl Envelope {
    fn new(cols: usize, cell: f64) -> Envelope {
        let n = cols + 2;
        Envelope {
            n,
            f: vec![0; n * LANES],
            stack: vec![Vertex::default(); (n + 1) * LANES],
            last: [0; LANES],
            starts: vec![0; n],
            metres: (0..METRES_TABLE).map(|d2| metres(d2, cell)).collect(),
        }
    }

    /// The lower envelope of every lane's parabolas.
    #[inline(always)]
    fn build(&mut self) {
        let n = self.n;
        let mut stacks: [&mut [Vertex]; LANES] = {
            let mut chunks = self.stack.chunks_exact_mut(n + 1);
            std::array::from_fn(|_| chunks.next().unwrap_or_default())
        };
        let f: [&[i32]; LANES] = {
            let mut chunks = self.f.chunks_exact(n);
            std::array::from_fn(|_| chunks.next().unwrap_or_default())
        };
        let mut top = [OUTSIDE; LANES];
        let mut k = [1usize; LANES];
        for s in &mut stacks {
            s[1] = OUTSIDE;
        }
        // A new parabola q pops the top p while it crosses p no later than p crossed the one
        // before: (F(q) − F(p)) / 2(q − p) ≤ num / 2 den, cross-multiplied (both
        // denominators positive).
        let pops = |fq: i32, q: i32, v: &Vertex| {
            i64::from(fq - v.value) * i64::from(v.den) <= i64::from(v.num) * i64::from(q - v.at)
        };
        // q indexes every lane's f at once.
        #[allow(clippy::needless_range_loop)]
        for q in 1..n {
            let qi = q as i32;
            for lane in 0..LANES {
                let stack = &mut *stacks[lane];
                let fq = f[lane][q] + qi * qi;
                let mut t = top[lane];
                let mut kk = k[lane];
                while pops(fq, qi, &t) {
                    kk -= 1;
                    t = stack[kk];
                }
                t = Vertex {
                    at: qi,
                    value: fq,
                    num: fq - t.value,
                    den: qi - t.at,
                };
                kk += 1;
                stack[kk] = t;
                top[lane] = t;
                k[lane] = kk;
            }
        }
        self.last = k;
    }

    /// Writes into `out` the distance of each cell of lane `lane`'s row to the nearest
    /// hazard, m.
    #[inline(always)]
    fn emit(&mut self, lane: usize, out: &mut [f32], cell: f64) {
        let n = self.n;
        let stack = &self.stack[lane * (n + 1)..(lane + 1) * (n + 1)];
        // Cell q takes the vertex k whose stretch holds it: k − 1 = how many crossings after
        // the first lie before q. Mark the first cell after each crossing, then count.
        let top = (n - 1) as f64;
        for v in &stack[2..=self.last[lane]] {
            // Exact: a crossing that is not a whole number is at least 1 / 2 den from one,
            // far above the rounding of the quotient.
            let x = f64::from(v.num) / f64::from(2 * v.den);
            let first = (x.floor() + 1.0).clamp(1.0, top) as usize;
            self.starts[first] += 1;
        }
        let starts = &mut self.starts[1..=out.len()];
        let table = &self.metres[..];
        let mut k = 1usize;
        for (i, o) in out.iter_mut().enumerate() {
            k += starts[i] as usize;
            starts[i] = 0;
            let v = stack[k];
            let q = i as i32 + 1;
            let d2 = q * (q - 2 * v.at) + v.value;
            *o = match table.get(d2 as usize) {
                Some(&m) => m,
                None => metres(d2, cell),
            };
        }
        self.starts[n - 1] = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Distances by brute force, m: the nearest hazard cell or cell beyond an edge.
    fn brute_force(mask: &[bool], g: &GridGeometry) -> Vec<f32> {
        let (rows, cols) = (g.rows, g.cols);
        let hazards: Vec<(i64, i64)> = (0..mask.len())
            .filter(|&i| mask[i])
            .map(|i| ((i / cols) as i64, (i % cols) as i64))
            .collect();
        (0..rows * cols)
            .map(|i| {
                let (r, c) = (i / cols, i % cols);
                let edge = [r + 1, rows - r, c + 1, cols - c]
                    .into_iter()
                    .min()
                    .unwrap_or(0) as i64;
                let mut best = edge * edge;
                for &(hr, hc) in &hazards {
                    let (dr, dc) = (hr - r as i64, hc - c as i64);
                    best = best.min(dr * dr + dc * dc);
                }
                ((best as f64).sqrt() * g.cell_size_m) as f32
            })
            .collect()
    }

    #[test]
    fn matches_brute_force_on_random_masks() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let rows = rng.random_range(1..40);
            let cols = rng.random_range(1..40);
            let cell = rng.random_range(0.05..2.0);
            let g = GridGeometry::new(0.0, 0.0, cell, rows, cols).unwrap();
            let density = if rng.random_bool(0.2) {
                rng.random_range(0.5..1.0)
            } else {
                rng.random_range(0.0..0.2)
            };
            let mask: Vec<bool> = (0..rows * cols).map(|_| rng.random_bool(density)).collect();
            let d = distance_to_hazard_m(&mask, &g).unwrap();
            // Squared distances are exact integers, so the metres are bit for bit the same.
            assert_eq!(d, brute_force(&mask, &g), "{rows} x {cols}");
            // The build without AVX2 (what the dispatch falls back to) as well.
            assert_eq!(transform(&mask, cols, cell), d, "{rows} x {cols}");
        }
    }

    #[test]
    fn a_single_hazard_in_a_large_grid_matches_brute_force() {
        // Long rows and columns: many parabolas on each row's envelope.
        let g = GridGeometry::new(0.0, 0.0, 0.25, 70, 300).unwrap();
        let mut mask = vec![false; g.len()];
        mask[33 * 300 + 151] = true;
        mask[10 * 300 + 20] = true;
        assert_eq!(
            distance_to_hazard_m(&mask, &g).unwrap(),
            brute_force(&mask, &g)
        );
    }

    #[test]
    fn distances_beyond_the_lookup_table_match_brute_force() {
        // No hazard inside: up to ~100 cells from the outside, d² well past the table.
        let g = GridGeometry::new(0.0, 0.0, 0.3, 230, 190).unwrap();
        let mut mask = vec![false; g.len()];
        mask[7 * 190 + 5] = true;
        let d = distance_to_hazard_m(&mask, &g).unwrap();
        assert!(
            d.iter()
                .any(|&m| m > 0.3 * f64::from(METRES_TABLE).sqrt() as f32)
        );
        assert_eq!(d, brute_force(&mask, &g));
    }

    #[test]
    fn a_wrong_length_is_refused() {
        let g = GridGeometry::new(0.0, 0.0, 1.0, 3, 3).unwrap();
        assert!(distance_to_hazard_m(&[false; 4], &g).is_none());
    }
}
