//! Exact Euclidean distance transform (Felzenszwalb and Huttenlocher, 2012): for every cell,
//! the distance to the nearest hazard cell, in O(N).
//!
//! The ground beyond the map is unknown, so it counts as a hazard: a cell's distance is at
//! most its distance to the first cell outside the grid. Distances run between cell centres.

// Every index is a cell of the grid or of a 1-D scratch line of the grid's longest side + 1;
// none comes from input values.
#![allow(clippy::indexing_slicing)]

use crate::terrain::GridGeometry;

/// Distance from every cell to the nearest cell where `hazard` is true (or to the outside of
/// the grid), m. `hazard` is row-major on `geometry`; a wrong length gives `None`.
pub fn distance_to_hazard_m(hazard: &[bool], geometry: &GridGeometry) -> Option<Vec<f32>> {
    let (rows, cols) = (geometry.rows, geometry.cols);
    if hazard.len() != rows * cols {
        return None;
    }
    let side = rows.max(cols);
    // Squared distances, cells². Each pass runs along contiguous rows: the column pass works
    // on the transpose (blocked copies keep both passes cache-friendly).
    // First pass, along rows, on the binary input: two sweeps give each cell's distance to
    // the nearest hazard in its row (or the row's outside), squared.
    let mut grid = vec![0.0f64; rows * cols];
    for row in 0..rows {
        let mask = &hazard[row * cols..(row + 1) * cols];
        let out = &mut grid[row * cols..(row + 1) * cols];
        let mut last = -1isize; // the outside, left of column 0
        for (c, (&h, o)) in mask.iter().zip(out.iter_mut()).enumerate() {
            if h {
                last = c as isize;
            }
            *o = (c as isize - last) as f64;
        }
        let mut next = cols as isize; // the outside, right of the last column
        for (c, (&h, o)) in mask.iter().zip(out.iter_mut()).enumerate().rev() {
            if h {
                next = c as isize;
            }
            let d = o.min((next - c as isize) as f64);
            *o = d * d;
        }
    }
    let mut scratch = Lines::new(side);
    let mut transposed = vec![0.0f64; rows * cols];
    transpose(&grid, &mut transposed, rows, cols);
    rows_pass(&mut transposed, cols, rows, &mut scratch);
    transpose(&transposed, &mut grid, cols, rows);
    let cell = geometry.cell_size_m;
    Some(grid.iter().map(|&d2| (d2.sqrt() * cell) as f32).collect())
}

/// Scratch for the 1-D transforms: a line padded with the outside (0 at both ends).
struct Lines {
    line: Vec<f64>,
    out: Vec<f64>,
    envelope: Scratch,
}

impl Lines {
    fn new(side: usize) -> Lines {
        Lines {
            line: vec![0.0; side + 2],
            out: vec![0.0; side + 2],
            envelope: Scratch::new(side + 2),
        }
    }
}

/// The 1-D transform along every row of a `rows x cols` grid, the outside beyond both ends
/// counting as a hazard.
fn rows_pass(grid: &mut [f64], rows: usize, cols: usize, s: &mut Lines) {
    for row in 0..rows {
        let values = &mut grid[row * cols..(row + 1) * cols];
        s.line[0] = 0.0;
        s.line[1..=cols].copy_from_slice(values);
        s.line[cols + 1] = 0.0;
        transform(&s.line[..cols + 2], &mut s.out[..cols + 2], &mut s.envelope);
        values.copy_from_slice(&s.out[1..=cols]);
    }
}

/// `to` (cols x rows) = transpose of `from` (rows x cols), in 32 x 32 blocks.
fn transpose(from: &[f64], to: &mut [f64], rows: usize, cols: usize) {
    const BLOCK: usize = 32;
    for r0 in (0..rows).step_by(BLOCK) {
        for c0 in (0..cols).step_by(BLOCK) {
            for r in r0..(r0 + BLOCK).min(rows) {
                for c in c0..(c0 + BLOCK).min(cols) {
                    to[c * rows + r] = from[r * cols + c];
                }
            }
        }
    }
}

struct Scratch {
    vertex: Vec<usize>,
    bound: Vec<f64>,
}

impl Scratch {
    fn new(n: usize) -> Scratch {
        Scratch {
            vertex: vec![0; n],
            bound: vec![0.0; n + 1],
        }
    }
}

/// The 1-D squared distance transform: out[q] = min_p (q − p)² + f[p] (the lower envelope of
/// parabolas).
fn transform(f: &[f64], out: &mut [f64], s: &mut Scratch) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let mut k = 0usize;
    s.vertex[0] = 0;
    s.bound[0] = f64::NEG_INFINITY;
    s.bound[1] = f64::INFINITY;
    for q in 1..n {
        let fq = f[q] + (q * q) as f64;
        // bound[0] is -inf and every f is finite, so this stops at k = 0 at the latest.
        let cross = loop {
            let p = s.vertex[k];
            let cross = (fq - (f[p] + (p * p) as f64)) / (2.0 * (q as f64 - p as f64));
            if cross > s.bound[k] || k == 0 {
                break cross;
            }
            k -= 1;
        };
        k += 1;
        s.vertex[k] = q;
        s.bound[k] = cross;
        s.bound[k + 1] = f64::INFINITY;
    }
    let mut k = 0usize;
    for (q, o) in out.iter_mut().enumerate().take(n) {
        while s.bound[k + 1] < q as f64 {
            k += 1;
        }
        let p = s.vertex[k];
        let d = q as f64 - p as f64;
        *o = d * d + f[p];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn matches_brute_force_on_random_masks() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let rows = rng.random_range(1..30);
            let cols = rng.random_range(1..30);
            let g = GridGeometry::new(0.0, 0.0, 0.5, rows, cols).unwrap();
            let density = rng.random_range(0.0..0.2);
            let mask: Vec<bool> = (0..rows * cols).map(|_| rng.random_bool(density)).collect();
            let d = distance_to_hazard_m(&mask, &g).unwrap();
            for r in 0..rows {
                for c in 0..cols {
                    // Outside: the nearest cell beyond an edge.
                    let edge = [r + 1, rows - r, c + 1, cols - c]
                        .into_iter()
                        .min()
                        .unwrap();
                    let mut best = (edge * edge) as f64;
                    for (i, &h) in mask.iter().enumerate() {
                        if h {
                            let (dr, dc) =
                                ((i / cols) as f64 - r as f64, (i % cols) as f64 - c as f64);
                            best = best.min(dr * dr + dc * dc);
                        }
                    }
                    let want = best.sqrt() * 0.5;
                    assert!((f64::from(d[r * cols + c]) - want).abs() < 1e-5, "{r} {c}");
                }
            }
        }
    }

    #[test]
    fn a_wrong_length_is_refused() {
        let g = GridGeometry::new(0.0, 0.0, 1.0, 3, 3).unwrap();
        assert!(distance_to_hazard_m(&[false; 4], &g).is_none());
    }
}
