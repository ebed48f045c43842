//! A heading-free relaxation of the egress problem on a per-cell cost grid, the model of
//! scikit-image's `MCP_Geometric`, for comparing path costs with it (scripts/compare_egress_mcp.py).
//!
//! The cost grid holds, per cell, the smallest terrain cost factor of the headings the rover
//! can stand in there (NaN where it can stand in none). A move between the centres of cells
//! `a` and `b` along a step `v` of the neighbourhood ([`Connectivity`]: the 8 neighbours, as
//! `MCP_Geometric`, or the lattice's 16 directions) costs
//! `cell_size_m * |v| * (cost[a] + cost[b]) / 2`; NaN, infinite and negative costs are
//! impassable. The cheapest path from the start to any cell at least `distance_m` away is a
//! lower bound on what the lattice planner finds: it ignores turning, step and heading.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use super::egress::Planner;
use super::goal::Goal;
use super::lattice::{HEADINGS, STEPS};
use super::request::{EgressError, EgressRequest, check_request};
use crate::terrain::GridGeometry;

impl Planner<'_> {
    /// The isotropic cost grid of this planner's DEM and rover (see the module doc).
    pub fn cost_grid(&self) -> Vec<f32> {
        let g = *self.geometry();
        let mut out = Vec::with_capacity(g.len());
        for row in 0..g.rows {
            for col in 0..g.cols {
                let best = (0..HEADINGS)
                    .filter_map(|h| self.state_pose(row, col, h).ok())
                    .map(|p| self.limits().cost_factor(&p))
                    .fold(f64::INFINITY, f64::min);
                out.push(if best.is_finite() {
                    best as f32
                } else {
                    f32::NAN
                });
            }
        }
        out
    }
}

/// The moves of the grid search.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Connectivity {
    /// The 8 neighbours (scikit-image's `MCP_Geometric`, fully connected).
    Eight,
    /// The lattice's 16 directions: the 8 neighbours and the 8 knight moves.
    Sixteen,
}

impl Connectivity {
    /// The (east, north) steps.
    pub fn steps(self) -> Vec<(i32, i32)> {
        match self {
            Connectivity::Sixteen => STEPS.to_vec(),
            Connectivity::Eight => STEPS.iter().copied().step_by(2).collect(),
        }
    }
}

/// The cheapest path on a cost grid.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GridPlan {
    pub feasible: bool,
    /// Sum of the move costs, m.
    pub cost: f64,
    pub length_m: f64,
    /// Cells from the start to the end.
    pub cells: Vec<(usize, usize)>,
    pub expanded_cells: usize,
}

fn passable(c: f32) -> Option<f64> {
    (c.is_finite() && c >= 0.0).then_some(f64::from(c))
}

/// The cheapest path on `cost` (row-major on `geometry`) from `start` to a cell at least
/// `distance_m` away (A* with `min(cost) * max(0, distance_m - r)`). A start on an
/// impassable cell is an error, as a start on a nodata cell is for the planner.
pub fn plan_on_cost_grid(
    cost: &[f32],
    geometry: &GridGeometry,
    start: (usize, usize),
    distance_m: f64,
    connectivity: Connectivity,
) -> Result<GridPlan, EgressError> {
    if cost.len() != geometry.len() {
        return Err(EgressError::DemLength {
            expected: geometry.len(),
            got: cost.len(),
        });
    }
    let request = EgressRequest {
        distance_m,
        ..EgressRequest::default()
    };
    let goal: Goal = check_request(cost, geometry, start, &request)?;
    let (rows, cols) = (geometry.rows, geometry.cols);
    let floor = cost
        .iter()
        .filter_map(|&c| passable(c))
        .fold(f64::INFINITY, f64::min);
    let floor = if floor.is_finite() { floor } else { 0.0 };
    let mut dist = vec![f64::INFINITY; rows * cols];
    let mut from = vec![u8::MAX; rows * cols];
    let mut closed = vec![false; rows * cols];
    let mut heap = BinaryHeap::new();
    let start_index = geometry.index(start.0, start.1);
    if let Some(d) = dist.get_mut(start_index) {
        *d = 0.0;
    }
    heap.push(Reverse((0u64, start_index)));
    let steps = connectivity.steps();
    let lengths: Vec<f64> = steps
        .iter()
        .map(|&(e, n)| f64::from(e * e + n * n).sqrt() * geometry.cell_size_m)
        .collect();
    let mut expanded = 0;
    while let Some(Reverse((_, i))) = heap.pop() {
        if closed.get(i).copied().unwrap_or(true) {
            continue;
        }
        if let Some(c) = closed.get_mut(i) {
            *c = true;
        }
        expanded += 1;
        let (row, col) = (i / cols, i % cols);
        let g = dist.get(i).copied().unwrap_or(f64::INFINITY);
        if goal.contains(row, col) {
            let mut cells = vec![(row, col)];
            let mut length_m = 0.0;
            let mut at = i;
            while let Some(&k) = from.get(at) {
                let Some(&(e, n)) = steps.get(k as usize) else {
                    break;
                };
                let (r, c) = (at / cols, at % cols);
                at = geometry.index(
                    (r as isize + n as isize) as usize,
                    (c as isize - e as isize) as usize,
                );
                length_m += lengths.get(k as usize).copied().unwrap_or(0.0);
                cells.push((at / cols, at % cols));
            }
            cells.reverse();
            return Ok(GridPlan {
                feasible: true,
                cost: g,
                length_m,
                cells,
                expanded_cells: expanded,
            });
        }
        let Some(here) = cost.get(i).copied().and_then(passable) else {
            continue;
        };
        for (k, (&(e, n), len)) in steps.iter().zip(&lengths).enumerate() {
            let (r1, c1) = (row as isize - n as isize, col as isize + e as isize);
            if r1 < 0 || c1 < 0 || r1 >= rows as isize || c1 >= cols as isize {
                continue;
            }
            let j = geometry.index(r1 as usize, c1 as usize);
            let Some(there) = cost.get(j).copied().and_then(passable) else {
                continue;
            };
            let g1 = g + len * (here + there) / 2.0;
            if dist.get(j).is_some_and(|&d| g1 < d) && !closed.get(j).copied().unwrap_or(true) {
                if let (Some(d), Some(f)) = (dist.get_mut(j), from.get_mut(j)) {
                    *d = g1;
                    *f = k as u8;
                }
                let fkey = g1 + floor * goal.lower_bound_m(r1 as usize, c1 as usize);
                heap.push(Reverse((fkey.to_bits(), j)));
            }
        }
    }
    Ok(GridPlan {
        feasible: false,
        cost: 0.0,
        length_m: 0.0,
        cells: Vec::new(),
        expanded_cells: expanded,
    })
}

/// The cost of a path of cells on a cost grid, by the same move rule; None when two
/// consecutive cells are not a lattice step apart or a cell is impassable.
pub fn path_cost_on_grid(
    cost: &[f32],
    geometry: &GridGeometry,
    cells: &[(usize, usize)],
) -> Option<f64> {
    let mut total = 0.0;
    for pair in cells.windows(2) {
        let (&a, &b) = (pair.first()?, pair.get(1)?);
        let (e, n) = (b.1 as i64 - a.1 as i64, a.0 as i64 - b.0 as i64);
        if !STEPS
            .iter()
            .any(|&(se, sn)| i64::from(se) == e && i64::from(sn) == n)
        {
            return None;
        }
        let ca = passable(*cost.get(geometry.index(a.0, a.1))?)?;
        let cb = passable(*cost.get(geometry.index(b.0, b.1))?)?;
        total += ((e * e + n * n) as f64).sqrt() * geometry.cell_size_m * (ca + cb) / 2.0;
    }
    Some(total)
}
