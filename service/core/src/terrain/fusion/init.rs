//! Initial maps for the MRF solvers.
//!
//! [`paper_init`] is the seed paper's: each cell is the average of the nearest reading in each
//! of the four grid directions (along its row to the west and east, along its column to the
//! north and south), weighted by the inverse of the distance in cells; a cell with a reading
//! takes it. Where no direction has a reading (a row and a column without any), the cell takes
//! the value of the nearest cell that has one, by 4-connected grid distance (a breadth-first
//! fill), so nothing is ever filled with 0.

#![allow(clippy::indexing_slicing)]

use std::collections::VecDeque;

use super::{FusionError, Reading, accumulate};

/// The paper's four-direction inverse-distance initialisation.
pub fn paper_init(rows: usize, cols: usize, readings: &[Reading]) -> Result<Vec<f64>, FusionError> {
    let (count, sum) = accumulate(rows, cols, readings)?;
    let n = rows * cols;
    let value: Vec<Option<f64>> = count
        .iter()
        .zip(&sum)
        .map(|(&c, &s)| (c > 0).then(|| s / f64::from(c)))
        .collect();
    // Weighted sums of the nearest reading in each direction.
    let mut num = vec![0.0; n];
    let mut den = vec![0.0; n];
    let mut add = |i: usize, v: f64, d: usize| {
        let w = 1.0 / d as f64;
        num[i] += w * v;
        den[i] += w;
    };
    for r in 0..rows {
        let mut last: Option<(usize, f64)> = None;
        for c in 0..cols {
            let i = r * cols + c;
            if let Some(v) = value[i] {
                last = Some((c, v));
            } else if let Some((lc, v)) = last {
                add(i, v, c - lc);
            }
        }
        let mut last: Option<(usize, f64)> = None;
        for c in (0..cols).rev() {
            let i = r * cols + c;
            if let Some(v) = value[i] {
                last = Some((c, v));
            } else if let Some((lc, v)) = last {
                add(i, v, lc - c);
            }
        }
    }
    // The columns, row by row (every column's nearest reading so far carried along), so
    // that memory is read in order.
    let mut last: Vec<Option<(usize, f64)>> = vec![None; cols];
    for r in 0..rows {
        for (c, l) in last.iter_mut().enumerate() {
            let i = r * cols + c;
            if let Some(v) = value[i] {
                *l = Some((r, v));
            } else if let Some((lr, v)) = *l {
                add(i, v, r - lr);
            }
        }
    }
    let mut last: Vec<Option<(usize, f64)>> = vec![None; cols];
    for r in (0..rows).rev() {
        for (c, l) in last.iter_mut().enumerate() {
            let i = r * cols + c;
            if let Some(v) = value[i] {
                *l = Some((r, v));
            } else if let Some((lr, v)) = *l {
                add(i, v, lr - r);
            }
        }
    }
    let mut out: Vec<Option<f64>> = (0..n)
        .map(|i| value[i].or_else(|| (den[i] > 0.0).then(|| num[i] / den[i])))
        .collect();
    if out.iter().all(Option::is_some) {
        return Ok(out.into_iter().map(|v| v.unwrap_or(0.0)).collect());
    }
    // Cells no direction reaches: the nearest filled cell, breadth first.
    let mut queue: VecDeque<usize> = (0..n).filter(|&i| out[i].is_some()).collect();
    while let Some(i) = queue.pop_front() {
        let Some(v) = out[i] else { continue };
        let (r, c) = (i / cols, i % cols);
        let neighbours = [
            (c > 0).then(|| i - 1),
            (c + 1 < cols).then(|| i + 1),
            (r > 0).then(|| i - cols),
            (r + 1 < rows).then(|| i + cols),
        ];
        for j in neighbours.into_iter().flatten() {
            if out[j].is_none() {
                out[j] = Some(v);
                queue.push_back(j);
            }
        }
    }
    // Every cell is reached: the grid is connected and has at least one reading.
    Ok(out.into_iter().map(|v| v.unwrap_or(0.0)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cell_between_readings_is_their_inverse_distance_average() {
        let readings = [
            Reading {
                row: 2,
                col: 0,
                elevation_m: 10.0,
            },
            Reading {
                row: 2,
                col: 3,
                elevation_m: 40.0,
            },
        ];
        let y = paper_init(5, 4, &readings).unwrap_or_else(|e| panic!("{e}"));
        // (2, 1): 10 at distance 1, 40 at distance 2 -> (10 + 20) / 1.5 = 20.
        assert!((y[2 * 4 + 1] - 20.0).abs() < 1e-12);
        assert_eq!(y[2 * 4], 10.0);
        // Row 0 has no reading; column 0 has one two cells south.
        assert_eq!(y[0], 10.0);
        assert!(y.iter().all(|v| v.is_finite() && *v >= 10.0 && *v <= 40.0));
    }

    #[test]
    fn cells_no_direction_reaches_take_the_nearest_value_never_zero() {
        let readings = [Reading {
            row: 0,
            col: 0,
            elevation_m: -5.0,
        }];
        let y = paper_init(6, 7, &readings).unwrap_or_else(|e| panic!("{e}"));
        assert!(y.iter().all(|&v| v == -5.0), "{y:?}");
    }

    #[test]
    fn bad_readings_are_named() {
        let outside = [Reading {
            row: 9,
            col: 0,
            elevation_m: 1.0,
        }];
        assert!(matches!(
            paper_init(4, 4, &outside),
            Err(FusionError::ReadingOutside { index: 0, .. })
        ));
        let nan = [Reading {
            row: 1,
            col: 1,
            elevation_m: f64::NAN,
        }];
        assert!(matches!(
            paper_init(4, 4, &nan),
            Err(FusionError::ReadingNotFinite { index: 0, .. })
        ));
        assert_eq!(paper_init(4, 4, &[]), Err(FusionError::NoReadings));
    }
}
