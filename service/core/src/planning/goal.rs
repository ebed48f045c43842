//! Where an egress ends, and the planner's lower bound on the distance left to get there.
//!
//! Distances are between cell centres. Without an objective, a cell is a goal when it lies
//! at least `distance_m` from the start. With an objective point, a goal cell must also lie
//! within ±[`OBJECTIVE_HALF_ANGLE_DEG`] of the objective's bearing from the start; the cell
//! holding the objective is a goal too, so an objective closer than `distance_m` is reached
//! by driving to it.
//!
//! The lower bound is the straight-line distance to that set (1-Lipschitz, so with move
//! costs of at least their length it is a consistent A* heuristic): `max(0, distance_m - r)`,
//! with an objective the larger of that and the distance to the ±30° wedge, and the smaller
//! of the result and the distance to the objective's cell.
//!
//! The egress lattice gets a tighter one for the ring ([`Goal::lattice_lower_bound_m`]). Each
//! lattice move drives its length along one of the 16 lattice directions u_k (a turn's
//! displacement is its new heading's steps), so a path of length L from p ends in
//! p + L·P, P the polygon whose corners are the u_k. The farthest point of that polygon from
//! the start is a corner, so no goal is nearer than min_k t_k, t_k the straight run along
//! u_k from p out to the ring (|p + t_k u_k| = distance_m). It is the distance to the goal
//! set in the norm whose unit ball is P, so it is consistent too, and it is larger than
//! `distance_m - r` wherever p's bearing is off the lattice directions: on the 2048² bench
//! DEM the exact search expands 1.96 million states instead of 2.44 million, and the
//! weighted one (w = 1.05) 7 900 instead of 255 000.

/// Half-width of the sector of goal cells around an objective's bearing, degrees.
pub const OBJECTIVE_HALF_ANGLE_DEG: f64 = 30.0;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Objective {
    /// Unit bearing of the objective from the start (east, north), and the unit directions
    /// of the sector's two edges.
    dir: (f64, f64),
    edges: [(f64, f64); 2],
    cos_half: f64,
    /// The objective's cell, relative to the start in metres (east, north), if on the grid.
    cell_m: Option<(f64, f64)>,
}

/// An objective: its point relative to the start cell's centre (east, north, m), and its
/// cell on the grid (None when off the grid).
pub type ObjectiveSpec = ((f64, f64), Option<(usize, usize)>);

/// The goal cells of one egress request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Goal {
    start: (usize, usize),
    cell_m: f64,
    distance_m: f64,
    objective: Option<Objective>,
}

impl Goal {
    /// `objective_cell` is the objective's cell on the grid (None when off the grid);
    /// `objective_rel_m` the objective point relative to the start cell centre.
    pub fn new(
        start: (usize, usize),
        cell_m: f64,
        distance_m: f64,
        objective: Option<ObjectiveSpec>,
    ) -> Goal {
        let objective = objective.map(|(rel, cell)| {
            let norm = rel.0.hypot(rel.1);
            let dir = if norm > 0.0 {
                (rel.0 / norm, rel.1 / norm)
            } else {
                (1.0, 0.0)
            };
            let half = OBJECTIVE_HALF_ANGLE_DEG.to_radians();
            let (s, c) = half.sin_cos();
            Objective {
                dir,
                edges: [
                    (dir.0 * c - dir.1 * s, dir.0 * s + dir.1 * c),
                    (dir.0 * c + dir.1 * s, -dir.0 * s + dir.1 * c),
                ],
                cos_half: c,
                cell_m: cell.map(|(r, col)| Self::rel_of(start, cell_m, r, col)),
            }
        });
        Goal {
            start,
            cell_m,
            distance_m,
            objective,
        }
    }

    fn rel_of(start: (usize, usize), cell_m: f64, row: usize, col: usize) -> (f64, f64) {
        (
            (col as f64 - start.1 as f64) * cell_m,
            (start.0 as f64 - row as f64) * cell_m,
        )
    }

    /// Position of a cell relative to the start, (east, north) m.
    #[inline]
    pub fn rel(&self, row: usize, col: usize) -> (f64, f64) {
        Self::rel_of(self.start, self.cell_m, row, col)
    }

    /// Whether cell (row, col) ends an egress.
    #[inline]
    pub fn contains(&self, row: usize, col: usize) -> bool {
        let p = self.rel(row, col);
        let r2 = p.0 * p.0 + p.1 * p.1;
        let far = r2 >= self.distance_m * self.distance_m;
        match &self.objective {
            None => far,
            Some(o) => {
                (far && p.0 * o.dir.0 + p.1 * o.dir.1 >= r2.sqrt() * o.cos_half)
                    || o.cell_m.is_some_and(|c| {
                        (c.0 - p.0).abs() < 0.5 * self.cell_m
                            && (c.1 - p.1).abs() < 0.5 * self.cell_m
                    })
            }
        }
    }

    /// Lower bound on the length of travel from cell (row, col) to a goal cell, m.
    #[inline]
    pub fn lower_bound_m(&self, row: usize, col: usize) -> f64 {
        let p = self.rel(row, col);
        let r = (p.0 * p.0 + p.1 * p.1).sqrt();
        let to_ring = (self.distance_m - r).max(0.0);
        self.bound_with(p, r, to_ring)
    }

    /// [`Goal::lower_bound_m`] for travel on the lattice: every move drives its length along
    /// one of the 16 lattice directions ([`super::lattice::STEPS`]), so the ring is at least as
    /// far as the nearest lattice direction's straight run out to it (see the module docs).
    #[inline]
    pub fn lattice_lower_bound_m(&self, row: usize, col: usize) -> f64 {
        let p = self.rel(row, col);
        let r2 = p.0 * p.0 + p.1 * p.1;
        let gap = self.distance_m * self.distance_m - r2;
        let to_ring = if gap > 0.0 {
            // The largest component of p along a lattice direction: by symmetry, along
            // (1, 0), (2, 1) or (1, 1) of p folded into the first octant.
            let (a, b) = (p.0.abs().max(p.1.abs()), p.0.abs().min(p.1.abs()));
            let along = a
                .max((2.0 * a + b) * (1.0 / 5f64.sqrt()))
                .max((a + b) * std::f64::consts::FRAC_1_SQRT_2);
            // The root t of |p + t u| = R, without cancellation.
            gap / ((along * along + gap).sqrt() + along)
        } else {
            0.0
        };
        let r = if self.objective.is_some() {
            r2.sqrt()
        } else {
            0.0
        };
        self.bound_with(p, r, to_ring)
    }

    /// The bound from its distance to the ring: with an objective, the larger of that and the
    /// distance to the wedge, the smaller of the result and the distance to the objective's
    /// cell. `r` is |p| (only read with an objective).
    #[inline]
    fn bound_with(&self, p: (f64, f64), r: f64, to_ring: f64) -> f64 {
        let Some(o) = &self.objective else {
            return to_ring;
        };
        let to_wedge = if p.0 * o.dir.0 + p.1 * o.dir.1 >= r * o.cos_half {
            0.0
        } else {
            o.edges
                .iter()
                .map(|u| {
                    let t = p.0 * u.0 + p.1 * u.1;
                    if t <= 0.0 {
                        r
                    } else {
                        (p.0 * u.1 - p.1 * u.0).abs()
                    }
                })
                .fold(f64::INFINITY, f64::min)
        };
        let sector = to_ring.max(to_wedge);
        match o.cell_m {
            Some(c) => sector.min(((c.0 - p.0).powi(2) + (c.1 - p.1).powi(2)).sqrt()),
            None => sector,
        }
    }

    /// False when no cell of a rows x cols grid can be a goal (a quick check before
    /// searching); true does not promise one.
    pub fn reachable_on(&self, rows: usize, cols: usize) -> bool {
        self.objective.is_some_and(|o| o.cell_m.is_some())
            || self.farthest_m(rows, cols) >= self.distance_m
    }

    /// Distance from the start to the farthest cell centre of a rows x cols grid, m.
    pub fn farthest_m(&self, rows: usize, cols: usize) -> f64 {
        let mut far = 0.0f64;
        for r in [0, rows.saturating_sub(1)] {
            for c in [0, cols.saturating_sub(1)] {
                let p = self.rel(r, c);
                far = far.max(p.0.hypot(p.1));
            }
        }
        far
    }

    /// The straight-line distance of cell (row, col) from the start, m.
    pub fn distance_from_start_m(&self, row: usize, col: usize) -> f64 {
        let p = self.rel(row, col);
        (p.0 * p.0 + p.1 * p.1).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lower_bound_is_zero_on_goals_and_never_exceeds_the_distance_to_one() {
        let start = (50, 50);
        let goals = [
            Goal::new(start, 1.0, 30.0, None),
            Goal::new(start, 1.0, 30.0, Some(((40.0, 10.0), Some((40, 90))))),
            Goal::new(start, 1.0, 30.0, Some(((-10.0, 5.0), Some((45, 40))))),
            Goal::new(start, 1.0, 30.0, Some(((0.0, -200.0), None))),
        ];
        for goal in goals {
            let cells: Vec<(usize, usize)> = (0..100)
                .flat_map(|r| (0..100).map(move |c| (r, c)))
                .filter(|&(r, c)| goal.contains(r, c))
                .collect();
            assert!(!cells.is_empty());
            for r in (0..100).step_by(7) {
                for c in (0..100).step_by(3) {
                    let lb = goal.lower_bound_m(r, c);
                    if goal.contains(r, c) {
                        assert_eq!(lb, 0.0, "{r} {c}");
                    }
                    let p = goal.rel(r, c);
                    let nearest = cells
                        .iter()
                        .map(|&(gr, gc)| {
                            let q = goal.rel(gr, gc);
                            (q.0 - p.0).hypot(q.1 - p.1)
                        })
                        .fold(f64::INFINITY, f64::min);
                    assert!(lb <= nearest + 1e-9, "{r} {c}: {lb} > {nearest}");
                }
            }
        }
    }

    /// The length of the shortest lattice path with displacement `d` (east, north), m, when
    /// moves may drive any length along the 16 lattice directions: `d` split between the two
    /// neighbouring directions that span it.
    fn lattice_norm_m(d: (f64, f64)) -> f64 {
        let units: Vec<(f64, f64)> = super::super::lattice::STEPS
            .iter()
            .map(|&(e, n)| {
                let l = f64::from(e * e + n * n).sqrt();
                (f64::from(e) / l, f64::from(n) / l)
            })
            .collect();
        let mut best = f64::INFINITY;
        for k in 0..units.len() {
            let (u, v) = (units[k], units[(k + 1) % units.len()]);
            let det = u.0 * v.1 - u.1 * v.0;
            let a = (d.0 * v.1 - d.1 * v.0) / det;
            let b = (u.0 * d.1 - u.1 * d.0) / det;
            if a >= -1e-12 && b >= -1e-12 {
                best = best.min(a + b);
            }
        }
        best
    }

    #[test]
    fn the_lattice_bound_lies_between_the_straight_one_and_the_lattice_distance_to_a_goal() {
        let start = (60, 60);
        let goals = [
            Goal::new(start, 0.5, 25.0, None),
            Goal::new(start, 0.5, 25.0, Some(((20.0, 5.0), Some((50, 100))))),
            Goal::new(start, 0.5, 25.0, Some(((-3.0, 2.0), Some((56, 54))))),
        ];
        let mut tighter = 0;
        for goal in goals {
            let cells: Vec<(f64, f64)> = (0..121)
                .flat_map(|r| (0..121).map(move |c| (r, c)))
                .filter(|&(r, c)| goal.contains(r, c))
                .map(|(r, c)| goal.rel(r, c))
                .collect();
            for r in (0..121).step_by(5) {
                for c in (0..121).step_by(3) {
                    let (lattice, straight) =
                        (goal.lattice_lower_bound_m(r, c), goal.lower_bound_m(r, c));
                    let p = goal.rel(r, c);
                    let nearest = cells
                        .iter()
                        .map(|q| lattice_norm_m((q.0 - p.0, q.1 - p.1)))
                        .fold(f64::INFINITY, f64::min);
                    assert!(lattice <= nearest + 1e-9, "{r} {c}: {lattice} > {nearest}");
                    assert!(
                        lattice >= straight - 1e-9,
                        "{r} {c}: {lattice} < {straight}"
                    );
                    if goal.contains(r, c) {
                        assert_eq!(lattice, 0.0);
                    }
                    tighter += usize::from(lattice > straight + 0.01);
                }
            }
        }
        // Off the lattice directions it is the larger (the test is not vacuous).
        assert!(tighter > 300, "{tighter}");
    }
}
