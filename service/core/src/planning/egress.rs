//! The egress search: A* over (cell, heading) states from a landing site to the goal cells.

use super::goal::Goal;
use super::lattice::{HEADINGS, Lattice};
use super::queue::RadixHeap;
use super::request::{EgressError, EgressPlan, EgressRequest, Tally, check_inputs, check_request};
use super::rover::RoverModel;
use super::scratch::{CLOSED, NONE, SOURCE, StateTable};
use super::stencil::Stencils;
use super::traversability::{Blocked, Limits, PathState, Pose};
use crate::terrain::GridGeometry;

/// Cost units per cell size: costs are summed as integers (1/4096 of a cell), so the search
/// is exact and its heuristic consistent to the last unit. A `u32` holds the cost of about a
/// million cell lengths; moves past that are not searched.
const UNITS_PER_CELL: f64 = 4096.0;

/// The lower bound on the cost left that orders the search (tests compare the three).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Bound {
    /// [`Goal::lattice_lower_bound_m`]: the distance to the goal along lattice directions.
    Lattice,
    /// [`Goal::lower_bound_m`]: the straight-line distance.
    #[cfg(test)]
    Straight,
    /// None: Dijkstra's search.
    #[cfg(test)]
    Zero,
}

/// Plans egress paths on one DEM for one rover. Build it once per DEM: it checks the inputs,
/// precomputes the wheel stencils of the lattice and keeps its search memory between calls,
/// so each [`Planner::plan`] after the first allocates nothing once warm. A state's
/// traversability costs 16 DEM loads, so it is evaluated where the search needs it rather
/// than cached (a cache of 67 million states on 2048² would cost more to fill than the
/// search reads).
#[derive(Debug)]
pub struct Planner<'a> {
    z: &'a [f32],
    geometry: GridGeometry,
    rover: RoverModel,
    limits: Limits,
    lattice: Lattice,
    stencils: Stencils,
    table: StateTable,
    heap: RadixHeap<(u32, u32)>,
    heuristic_weight: f64,
    bound: Bound,
}

/// `x.ceil() as u32` (saturating, NaN to 0) without a call: the x86-64 baseline has no
/// rounding instruction, so `ceil` is the C library's, twice in each move the search checks.
#[inline]
fn ceil_units(x: f64) -> u32 {
    let t = x as u32;
    t.saturating_add(u32::from(f64::from(t) < x))
}

#[inline]
fn pack(row: usize, col: usize, heading: usize) -> u32 {
    ((row << 17) | (col << 4) | heading) as u32
}

#[inline]
fn unpack(s: u32) -> (usize, usize, usize) {
    let s = s as usize;
    (s >> 17, (s >> 4) & 0x1fff, s & 0xf)
}

impl<'a> Planner<'a> {
    /// A planner for `rover` on the DEM `elevation_m` (row-major on `geometry`, NaN unknown).
    pub fn new(
        elevation_m: &'a [f32],
        geometry: &GridGeometry,
        rover: &RoverModel,
    ) -> Result<Self, EgressError> {
        check_inputs(elevation_m, geometry, rover)?;
        let limits = Limits::new(rover);
        let lattice = Lattice::new(rover, geometry.cell_size_m);
        let stencils = Stencils::new(&limits, &lattice, geometry.cols, geometry.cell_size_m);
        Ok(Planner {
            z: elevation_m,
            geometry: *geometry,
            rover: rover.clone(),
            limits,
            lattice,
            stencils,
            table: StateTable::default(),
            heap: RadixHeap::default(),
            heuristic_weight: 1.0,
            bound: Bound::Lattice,
        })
    }

    /// Weights the heuristic by `w >= 1` (weighted A*): the search expands far fewer states
    /// where many paths cost nearly the same (rough ground), and the path found costs at most
    /// `w` times the cheapest. Feasibility is decided the same way: the search still runs
    /// until the reachable states run out before it answers "infeasible". 1 (the default) is
    /// plain A*, the cheapest path.
    pub fn set_heuristic_weight(&mut self, w: f64) -> Result<(), EgressError> {
        if !(w.is_finite() && w >= 1.0) {
            return Err(EgressError::BadHeuristicWeight(w));
        }
        self.heuristic_weight = w;
        Ok(())
    }

    pub fn heuristic_weight(&self) -> f64 {
        self.heuristic_weight
    }

    /// Orders the search by another lower bound (tests: every bound gives the same cost).
    #[cfg(test)]
    pub(super) fn set_bound(&mut self, bound: Bound) {
        self.bound = bound;
    }

    /// The bound in use on the travel left from cell (row, col), m.
    #[inline]
    fn bound_m(&self, goal: &Goal, row: usize, col: usize) -> f64 {
        match self.bound {
            Bound::Lattice => goal.lattice_lower_bound_m(row, col),
            #[cfg(test)]
            Bound::Straight => goal.lower_bound_m(row, col),
            #[cfg(test)]
            Bound::Zero => 0.0,
        }
    }

    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }

    pub fn rover(&self) -> &RoverModel {
        &self.rover
    }

    pub fn lattice(&self) -> &Lattice {
        &self.lattice
    }

    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The pose of state (row, col, heading) if the rover can stand there, else why not.
    /// Pose positions are relative to the cell's centre.
    pub fn state_pose(&self, row: usize, col: usize, heading: usize) -> Result<Pose, Blocked> {
        let (stencil, reach) = self.stencils.state.get(heading).ok_or(Blocked::OffMap)?;
        if row >= self.geometry.rows
            || col >= self.geometry.cols
            || !reach.fits(row, col, self.geometry.rows, self.geometry.cols)
        {
            return Err(Blocked::OffMap);
        }
        stencil.pose(&self.limits, self.z, self.geometry.index(row, col))
    }

    /// Plans an egress from cell `start` (row, col). The rover may leave the start in any of
    /// the 16 headings it can stand in.
    pub fn plan(
        &mut self,
        start: (usize, usize),
        request: &EgressRequest,
    ) -> Result<EgressPlan, EgressError> {
        let goal = check_request(self.z, &self.geometry, start, request)?;
        let (rows, cols) = (self.geometry.rows, self.geometry.cols);
        if request.distance_m == 0.0 {
            return Ok(EgressPlan {
                feasible: true,
                length_m: 0.0,
                cost: 0.0,
                waypoints_m: vec![self.geometry.cell_centre(start.0, start.1)],
                path: Vec::new(),
                end_distance_m: 0.0,
                expanded_states: 0,
                reason: None,
            });
        }
        if !goal.reachable_on(rows, cols) {
            return Ok(EgressPlan::infeasible(
                0,
                format!(
                    "no cell of the {rows} x {cols} map lies {:.1} m from the start (the farthest \
                     is {:.1} m away)",
                    request.distance_m,
                    goal.farthest_m(rows, cols)
                ),
            ));
        }
        self.table.reset(rows, cols);
        self.heap.clear();
        let units_per_m = UNITS_PER_CELL / self.geometry.cell_size_m;
        let h_per_m = units_per_m * self.heuristic_weight;
        let h_units = (self.bound_m(&goal, start.0, start.1) * h_per_m) as u64;
        let mut standing = Tally::default();
        for heading in 0..HEADINGS {
            match self.state_pose(start.0, start.1, heading) {
                Ok(_) => {
                    self.table.set(start.0, start.1, heading, 0, SOURCE);
                    self.heap
                        .push(h_units, (0, pack(start.0, start.1, heading)));
                }
                Err(b) => standing.add(b),
            }
        }
        if self.heap.is_empty() {
            return Ok(EgressPlan::infeasible(
                0,
                format!(
                    "the rover cannot stand on the start cell in any of the {HEADINGS} headings: {}",
                    standing.describe()
                ),
            ));
        }
        let budget = request.max_expansions.unwrap_or(usize::MAX);
        let mut expanded = 0usize;
        let mut farthest_m = 0.0f64;
        let mut blocked = Tally::default();
        while let Some((_, (g, s))) = self.heap.pop() {
            let (row, col, heading) = unpack(s);
            let (g_now, link) = self.table.get(row, col, heading);
            if link & CLOSED != 0 || g_now != g {
                continue;
            }
            if expanded >= budget {
                return Ok(EgressPlan::infeasible(
                    expanded,
                    format!(
                        "stopped after max_expansions = {budget} states, {farthest_m:.1} m from \
                         the start at most"
                    ),
                ));
            }
            self.table.close(row, col, heading);
            expanded += 1;
            farthest_m = farthest_m.max(goal.distance_from_start_m(row, col));
            if goal.contains(row, col) {
                return Ok(self.found(&goal, (row, col, heading), g, expanded));
            }
            self.prefetch_next();
            self.expand(
                row,
                col,
                heading,
                g,
                &goal,
                (units_per_m, h_per_m),
                &mut blocked,
            );
        }
        Ok(EgressPlan::infeasible(
            expanded,
            format!(
                "no traversable path reaches {:.1} m from the start: the rover reaches {farthest_m:.1} \
                 m at most ({expanded} states searched; moves blocked by {})",
                request.distance_m,
                blocked.describe()
            ),
        ))
    }

    /// Starts the cache misses of the state the heap gives next (when it is known cheaply):
    /// its own word, its moves' destinations and its pose's DEM lines, so that they overlap
    /// the current state's expansion rather than follow it.
    #[inline]
    fn prefetch_next(&self) {
        let Some(&(_, s)) = self.heap.peek_cheap() else {
            return;
        };
        let (row, col, heading) = unpack(s);
        let (rows, cols) = (self.geometry.rows, self.geometry.cols);
        self.table.prefetch(row, col, heading);
        if let Some(moves) = self.stencils.moves.get(heading) {
            for ms in moves {
                if let Some((r1, c1)) = ms.destination(row, col, rows, cols) {
                    self.table.prefetch(r1, c1, ms.mv.to);
                }
            }
        }
        if let Some((here, reach)) = self.stencils.state.get(heading)
            && reach.fits(row, col, rows, cols)
        {
            here.prefetch(self.z, row * cols + col);
        }
    }

    /// Relaxes the moves out of a closed state.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn expand(
        &mut self,
        row: usize,
        col: usize,
        heading: usize,
        g: u32,
        goal: &Goal,
        (units_per_m, h_per_m): (f64, f64),
        blocked: &mut Tally,
    ) {
        let (rows, cols) = (self.geometry.rows, self.geometry.cols);
        let base = row * cols + col;
        let Some(moves) = self.stencils.moves.get(heading) else {
            return;
        };
        // The destinations' table words first: three independent loads, so their cache
        // misses overlap (with each other and with the start pose below).
        let mut dest = [None; 3];
        for (d, ms) in dest.iter_mut().zip(moves) {
            match ms.destination(row, col, rows, cols) {
                Some((r1, c1)) => *d = Some((r1, c1, self.table.get(r1, c1, ms.mv.to))),
                None => blocked.add(Blocked::OffMap),
            }
        }
        let Some((here, _)) = self.stencils.state.get(heading) else {
            return;
        };
        // The state's own pose, evaluated when the first move needs it (in a search where
        // many paths cost nearly the same, often none does: every destination is closed or
        // already reached more cheaply).
        let mut start: Option<(Pose, f64)> = None;
        for (ms, d) in moves.iter().zip(dest) {
            let Some((r1, c1, (g1, link1))) = d else {
                continue;
            };
            if link1 & CLOSED != 0 {
                continue;
            }
            let least_units = ceil_units(ms.mv.length_m * units_per_m);
            let Some(least) = g.checked_add(least_units).filter(|&l| l < g1) else {
                continue;
            };
            let (mut prev, mut prev_factor) = match start {
                Some(s) => s,
                None => match here.pose(&self.limits, self.z, base) {
                    Ok(pose) => *start.insert((pose, self.limits.cost_factor(&pose))),
                    // The rover cannot stand here, so no move leaves (not reached: a state is
                    // queued only once its pose has passed, as a start or a move's last pose).
                    Err(_) => return,
                },
            };
            let mut cost_m = 0.0;
            let mut ok = true;
            for stencil in &ms.poses {
                let pose = match stencil.pose(&self.limits, self.z, base) {
                    Ok(p) => p,
                    Err(b) => {
                        blocked.add(b);
                        ok = false;
                        break;
                    }
                };
                if prev.step_to_m(&pose) > self.limits.max_step_m {
                    blocked.add(Blocked::Step);
                    ok = false;
                    break;
                }
                let factor = self.limits.cost_factor(&pose);
                cost_m += ms.segment_m * (prev_factor + factor) / 2.0;
                (prev, prev_factor) = (pose, factor);
            }
            if !ok {
                continue;
            }
            let units = ceil_units(cost_m * units_per_m).max(least_units);
            let g_new = g.saturating_add(units).max(least);
            if g_new < g1 {
                self.table.set(r1, c1, ms.mv.to, g_new, ms.mv.id() as u8);
                let f = u64::from(g_new) + (self.bound_m(goal, r1, c1) * h_per_m) as u64;
                self.heap.push(f, (g_new, pack(r1, c1, ms.mv.to)));
            }
        }
    }

    /// The plan ending at a goal state.
    fn found(
        &self,
        goal: &Goal,
        end: (usize, usize, usize),
        g: u32,
        expanded: usize,
    ) -> EgressPlan {
        let mut path = vec![PathState {
            row: end.0,
            col: end.1,
            heading: end.2,
        }];
        let mut length_m = 0.0;
        let (mut row, mut col, mut heading) = end;
        // Each step goes back one move; a path has at most one state per (cell, heading).
        for _ in 0..self.geometry.len() * HEADINGS {
            let (_, link) = self.table.get(row, col, heading);
            let id = link & !CLOSED;
            if id == SOURCE || id == NONE {
                break;
            }
            let Some(mv) = self.lattice.by_id(id as usize) else {
                break;
            };
            let (dr, dc) = mv.d_row_col();
            length_m += mv.length_m;
            (row, col, heading) = (
                (row as isize - dr) as usize,
                (col as isize - dc) as usize,
                mv.from,
            );
            path.push(PathState { row, col, heading });
        }
        path.reverse();
        let mut waypoints_m = Vec::new();
        for (i, s) in path.iter().enumerate() {
            let turns_here = path
                .get(i + 1)
                .is_some_and(|next| next.heading != s.heading);
            if i == 0 || i + 1 == path.len() || turns_here {
                waypoints_m.push(self.geometry.cell_centre(s.row, s.col));
            }
        }
        EgressPlan {
            feasible: true,
            length_m,
            cost: f64::from(g) * self.geometry.cell_size_m / UNITS_PER_CELL,
            waypoints_m,
            end_distance_m: goal.distance_from_start_m(end.0, end.1),
            path,
            expanded_states: expanded,
            reason: None,
        }
    }
}

/// Plans one egress (builds a [`Planner`]; keep one to plan several starts on one DEM).
pub fn plan_egress(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    rover: &RoverModel,
    start: (usize, usize),
    request: &EgressRequest,
) -> Result<EgressPlan, EgressError> {
    Planner::new(elevation_m, geometry, rover)?.plan(start, request)
}

#[cfg(test)]
mod tests {
    use super::ceil_units;

    #[test]
    fn ceil_units_is_the_saturating_ceiling() {
        for x in [
            0.0,
            0.25,
            1.0,
            1.0000001,
            7.5,
            4096.0,
            1e9,
            4294967295.0,
            4294967295.5,
            1e12,
        ] {
            assert_eq!(ceil_units(x), x.ceil() as u32, "{x}");
        }
        for x in [-3.5, -0.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(ceil_units(x), x.ceil() as u32, "{x}");
        }
    }
}
