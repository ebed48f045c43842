//! A plain breadth-first search over every (cell, heading) state, with the reference
//! traversability evaluation: the independent answer to "is there any feasible egress?" that
//! the tests hold the planner to. O(states x moves): for small grids only.

use std::collections::VecDeque;

use super::lattice::{HEADINGS, Lattice};
use super::request::{EgressError, EgressRequest, check_inputs, check_request};
use super::rover::RoverModel;
use super::traversability::{DemView, Limits};
use crate::terrain::GridGeometry;

/// Whether a traversable path from `start` reaches a goal cell of `request` (ignores
/// `max_expansions`). The same inputs are errors as for [`super::plan_egress`].
pub fn egress_exists_brute_force(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    rover: &RoverModel,
    start: (usize, usize),
    request: &EgressRequest,
) -> Result<bool, EgressError> {
    check_inputs(elevation_m, geometry, rover)?;
    let goal = check_request(elevation_m, geometry, start, request)?;
    if request.distance_m == 0.0 {
        return Ok(true);
    }
    let (rows, cols) = (geometry.rows, geometry.cols);
    let dem = DemView {
        z: elevation_m,
        rows,
        cols,
        cell_m: geometry.cell_size_m,
    };
    let limits = Limits::new(rover);
    let lattice = Lattice::new(rover, geometry.cell_size_m);
    let mut seen = vec![false; rows * cols * HEADINGS];
    let mut queue = VecDeque::new();
    let id = |r: usize, c: usize, h: usize| (r * cols + c) * HEADINGS + h;
    for h in 0..HEADINGS {
        if dem.state_pose(&limits, start.0, start.1, h).is_ok() {
            if let Some(s) = seen.get_mut(id(start.0, start.1, h)) {
                *s = true;
            }
            queue.push_back((start.0, start.1, h));
        }
    }
    while let Some((r, c, h)) = queue.pop_front() {
        if goal.contains(r, c) {
            return Ok(true);
        }
        for mv in lattice.moves(h) {
            if let Ok((_, (r1, c1))) = dem.check_move(&limits, r, c, mv)
                && let Some(s) = seen.get_mut(id(r1, c1, mv.to))
                && !*s
            {
                *s = true;
                queue.push_back((r1, c1, mv.to));
            }
        }
    }
    Ok(false)
}
