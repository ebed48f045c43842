//! The motion lattice: 16 headings and the moves between (cell, heading) states.
//!
//! A heading is one of the 16 directions of the 16-connected neighbourhood (the 8 neighbours
//! and the 8 knight moves), counter-clockwise from east: 0°, 26.57°, 45°, 63.43°, 90°, ...
//! They are within 4.07° of a uniform 22.5° spacing, and a rover of heading `h` drives along
//! [`STEPS`]`[h]` exactly, so its footprint and its travel agree.
//!
//! From a state of heading `h` there are three moves: straight on (one lattice step along
//! `h`), and a turn to `h ± 1` that drives along the new heading. A turn of Δψ radians
//! (26.57° or 18.43°) needs an arc of `min_turning_radius_m · Δψ`, so a turning move takes as
//! many lattice steps of the new heading as that arc needs (one at 0.5 m cells and a 1 m
//! radius). The rover does not turn in place.
//!
//! Each move is checked at poses spaced at most [`Lattice::spacing_m`] apart along it: the
//! cell size, or half the wheelbase when that is shorter (at most 16 poses a cell), so no
//! wheel skips a DEM cell nor half a wheelbase between checks. The last pose is the
//! destination state.

use super::rover::RoverModel;

/// Number of headings.
pub const HEADINGS: usize = 16;

/// The lattice step of each heading, (east, north) in cells, counter-clockwise from east.
pub const STEPS: [(i32, i32); HEADINGS] = [
    (1, 0),
    (2, 1),
    (1, 1),
    (1, 2),
    (0, 1),
    (-1, 2),
    (-1, 1),
    (-2, 1),
    (-1, 0),
    (-2, -1),
    (-1, -1),
    (-1, -2),
    (0, -1),
    (1, -2),
    (1, -1),
    (2, -1),
];

/// Direction of heading `h` (taken modulo 16), radians counter-clockwise from east.
pub fn heading_rad(h: usize) -> f64 {
    let (e, n) = step(h);
    f64::from(n).atan2(f64::from(e))
}

/// The lattice step of heading `h` (modulo 16), (east, north) in cells.
pub fn step(h: usize) -> (i32, i32) {
    STEPS.get(h % HEADINGS).copied().unwrap_or((1, 0))
}

/// Length of one lattice step of heading `h`, in cells (1, √2 or √5).
pub fn step_length_cells(h: usize) -> f64 {
    let (e, n) = step(h);
    f64::from(e * e + n * n).sqrt()
}

/// The heading nearest a direction (radians counter-clockwise from east).
pub fn nearest_heading(angle_rad: f64) -> usize {
    let mut best = (0, f64::INFINITY);
    for h in 0..HEADINGS {
        let d = angle_between(angle_rad, heading_rad(h));
        if d < best.1 {
            best = (h, d);
        }
    }
    best.0
}

/// Unsigned angle between two directions, radians in [0, π].
pub fn angle_between(a_rad: f64, b_rad: f64) -> f64 {
    let d = (a_rad - b_rad).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

/// One move from a state of heading `from` to a state of heading `to`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Move {
    pub from: usize,
    pub to: usize,
    /// -1 (clockwise), 0 or +1 (counter-clockwise) heading steps.
    pub turn: i8,
    /// Displacement, cells east and north (`steps` lattice steps of `to`).
    pub d_east: i32,
    pub d_north: i32,
    /// Lattice steps of heading `to`.
    pub steps: u32,
    /// Length driven, m.
    pub length_m: f64,
    /// Poses checked along the move, evenly spaced; the last is the destination.
    pub poses: u32,
}

impl Move {
    /// Row and column displacement (rows grow southward).
    pub fn d_row_col(&self) -> (isize, isize) {
        (-(self.d_north as isize), self.d_east as isize)
    }

    /// Position of pose `j` (1 ..= poses) relative to the start cell, (east, north) in cells.
    pub fn pose_offset_cells(&self, j: u32) -> (f64, f64) {
        let t = f64::from(j) / f64::from(self.poses);
        (t * f64::from(self.d_east), t * f64::from(self.d_north))
    }

    /// Index of this move among the moves of the lattice, `from * 3 + turn + 1`.
    pub fn id(&self) -> usize {
        self.from * 3 + (self.turn + 1) as usize
    }
}

/// The moves of every heading for one rover on one cell size.
#[derive(Debug, Clone, PartialEq)]
pub struct Lattice {
    moves: [[Move; 3]; HEADINGS],
    spacing_m: f64,
}

/// Most poses checked per cell of travel.
const MAX_POSES_PER_CELL: f64 = 16.0;

impl Lattice {
    /// The lattice of `rover` on cells of `cell_size_m` (both already validated).
    pub fn new(rover: &RoverModel, cell_size_m: f64) -> Lattice {
        let per_cell = (cell_size_m / (rover.length_m / 2.0))
            .ceil()
            .clamp(1.0, MAX_POSES_PER_CELL);
        let spacing_m = cell_size_m / per_cell;
        let moves = std::array::from_fn(|from| {
            [-1i8, 0, 1].map(|turn| {
                let to = (from + HEADINGS).wrapping_add_signed(isize::from(turn)) % HEADINGS;
                let one_m = step_length_cells(to) * cell_size_m;
                let steps = if turn == 0 {
                    1
                } else {
                    let arc_m = rover.min_turning_radius_m
                        * angle_between(heading_rad(from), heading_rad(to));
                    ((arc_m / one_m - 1e-9).ceil()).max(1.0) as u32
                };
                let length_m = f64::from(steps) * one_m;
                let poses = ((length_m / spacing_m - 1e-9).ceil()).max(1.0) as u32;
                let (e, n) = step(to);
                Move {
                    from,
                    to,
                    turn,
                    d_east: e * steps as i32,
                    d_north: n * steps as i32,
                    steps,
                    length_m,
                    poses,
                }
            })
        });
        Lattice { moves, spacing_m }
    }

    /// The three moves (turn -1, 0, +1) from heading `from` (modulo 16).
    pub fn moves(&self, from: usize) -> &[Move; 3] {
        self.moves.get(from % HEADINGS).unwrap_or(&self.moves[0])
    }

    /// The move with [`Move::id`] `id`, if there is one.
    pub fn by_id(&self, id: usize) -> Option<&Move> {
        self.moves.get(id / 3).and_then(|m| m.get(id % 3))
    }

    /// Largest spacing of the poses checked along a move, m.
    pub fn spacing_m(&self) -> f64 {
        self.spacing_m
    }

    /// Every move.
    pub fn all(&self) -> impl Iterator<Item = &Move> {
        self.moves.iter().flatten()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headings_are_sixteen_distinct_directions_near_22_5_degrees() {
        for h in 0..HEADINGS {
            let uniform = (h as f64 * 22.5).to_radians();
            assert!(angle_between(heading_rad(h), uniform) < 4.1f64.to_radians());
            assert_eq!(nearest_heading(heading_rad(h)), h);
            let next = angle_between(heading_rad(h), heading_rad(h + 1));
            assert!(next > 18.0f64.to_radians() && next < 27.0f64.to_radians());
        }
    }

    #[test]
    fn turning_moves_honour_the_turning_radius() {
        for (cell, radius) in [(0.5, 1.0), (0.1, 1.0), (4.76, 3.0), (0.5, 0.0)] {
            let rover = RoverModel {
                min_turning_radius_m: radius,
                ..RoverModel::default()
            };
            let lattice = Lattice::new(&rover, cell);
            for m in lattice.all() {
                let turn = angle_between(heading_rad(m.from), heading_rad(m.to));
                assert!(m.length_m + 1e-9 >= radius * turn, "{m:?}");
                assert!(m.length_m / f64::from(m.poses) <= lattice.spacing_m() + 1e-9);
                assert_eq!(lattice.by_id(m.id()), Some(m));
                if m.turn == 0 {
                    assert_eq!((m.steps, m.to), (1, m.from));
                }
            }
        }
        let lattice = Lattice::new(&RoverModel::default(), 0.5);
        assert!(lattice.all().all(|m| m.steps == 1));
        assert_eq!(lattice.spacing_m(), 0.5);
    }
}
