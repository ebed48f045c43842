//! Precomputed wheel samples for the planner's hot loop.
//!
//! Every pose the planner evaluates sits at a fixed offset from a state's cell (the state
//! itself, or a pose along one of its moves), and its wheels at fixed offsets from that: so
//! the bilinear taps of each wheel (flat index offsets and weights) are the same for every
//! cell and are computed once per lattice. A pose then costs 16 loads. The result is the
//! same [`Pose`] the reference evaluation ([`DemView::pose`]) computes from the geometry.

use super::lattice::{HEADINGS, Lattice, Move, heading_rad};
use super::traversability::{Blocked, Limits, Pose, snap};

/// The bilinear taps of one wheel: (flat index offset from the state's cell, weight). A tap
/// of zero weight repeats the first tap (whose weight is > 0), so it reads nothing new.
type WheelTaps = [(isize, f64); 4];

/// One pose at a fixed offset from a state's cell.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseStencil {
    taps: [WheelTaps; 4],
    /// Centre and wheel positions relative to the state's cell centre, (east, north) m.
    centre_m: (f64, f64),
    wheels_m: [(f64, f64); 4],
    sin_cos: (f64, f64),
}

/// Rows and columns (relative to the state's cell) that a set of poses reads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reach {
    pub row_min: isize,
    pub row_max: isize,
    pub col_min: isize,
    pub col_max: isize,
}

impl Reach {
    const EMPTY: Reach = Reach {
        row_min: isize::MAX,
        row_max: isize::MIN,
        col_min: isize::MAX,
        col_max: isize::MIN,
    };

    fn add(&mut self, row: isize, col: isize) {
        self.row_min = self.row_min.min(row);
        self.row_max = self.row_max.max(row);
        self.col_min = self.col_min.min(col);
        self.col_max = self.col_max.max(col);
    }

    fn union(self, other: Reach) -> Reach {
        Reach {
            row_min: self.row_min.min(other.row_min),
            row_max: self.row_max.max(other.row_max),
            col_min: self.col_min.min(other.col_min),
            col_max: self.col_max.max(other.col_max),
        }
    }

    /// Whether everything read from cell (row, col) lies on a rows x cols grid.
    #[inline]
    pub fn fits(&self, row: usize, col: usize, rows: usize, cols: usize) -> bool {
        let (r, c) = (row as isize, col as isize);
        r + self.row_min >= 0
            && c + self.col_min >= 0
            && r + self.row_max < rows as isize
            && c + self.col_max < cols as isize
    }
}

impl PoseStencil {
    /// The pose of heading `heading` centred `(dx, dy)` cells (column, row) from a state's
    /// cell, on a grid `cols` wide with cells of `cell_m`.
    fn new(
        limits: &Limits,
        heading: usize,
        dx: f64,
        dy: f64,
        cols: usize,
        cell_m: f64,
    ) -> (PoseStencil, Reach) {
        let psi = heading_rad(heading);
        let mut reach = Reach::EMPTY;
        let offsets = limits.wheel_offsets_m(psi);
        let taps = offsets.map(|(e, n)| {
            let (x, y) = (snap(dx + e / cell_m), snap(dy - n / cell_m));
            let (x0, y0) = (x.floor(), y.floor());
            let (fx, fy) = (x - x0, y - y0);
            let (c0, r0) = (x0 as isize, y0 as isize);
            let cols = cols as isize;
            let raw = [
                (r0, c0, (1.0 - fx) * (1.0 - fy)),
                (r0, c0 + 1, fx * (1.0 - fy)),
                (r0 + 1, c0, (1.0 - fx) * fy),
                (r0 + 1, c0 + 1, fx * fy),
            ];
            let first = r0 * cols + c0;
            raw.map(|(r, c, w)| {
                if w == 0.0 {
                    (first, 0.0)
                } else {
                    reach.add(r, c);
                    (r * cols + c, w)
                }
            })
        });
        let centre_m = (dx * cell_m, -dy * cell_m);
        let stencil = PoseStencil {
            taps,
            centre_m,
            wheels_m: offsets.map(|(e, n)| (centre_m.0 + e, centre_m.1 + n)),
            sin_cos: psi.sin_cos(),
        };
        (stencil, reach)
    }

    /// Brings the DEM lines this pose reads from cell `base` toward the cache (a hint: see
    /// [`crate::memory::prefetch`]): each wheel's first tap and the one a row below it.
    #[inline]
    pub fn prefetch(&self, z: &[f32], base: usize) {
        for taps in &self.taps {
            crate::memory::prefetch(z, base.wrapping_add_signed(taps[0].0));
            crate::memory::prefetch(z, base.wrapping_add_signed(taps[2].0));
        }
    }

    /// The pose at the state whose cell has flat index `base`, or why it is blocked. The
    /// caller has checked with the stencil's [`Reach`] that every tap lies on the grid.
    #[inline]
    pub fn pose(&self, limits: &Limits, z: &[f32], base: usize) -> Result<Pose, Blocked> {
        let mut h = [0.0f64; 4];
        for (hi, taps) in h.iter_mut().zip(&self.taps) {
            let mut sum = 0.0;
            for &(offset, w) in taps {
                let v = z
                    .get(base.wrapping_add_signed(offset))
                    .copied()
                    .unwrap_or(f32::NAN);
                sum += w * f64::from(v);
            }
            *hi = sum;
        }
        if !h.iter().all(|v| v.is_finite()) {
            return Err(Blocked::Unknown);
        }
        let pose = Pose::from_parts(limits, self.centre_m, self.wheels_m, self.sin_cos, h);
        limits.verdict(&pose)?;
        Ok(pose)
    }
}

/// A move with the stencils of its poses.
#[derive(Debug, Clone, PartialEq)]
pub struct MoveStencil {
    pub mv: Move,
    /// The poses along the move, the last at the destination state.
    pub poses: Vec<PoseStencil>,
    /// What the move's poses read, including the start state's pose.
    pub reach: Reach,
    /// Flat index offset of the destination cell.
    pub dest_offset: isize,
    /// Length between consecutive poses, m.
    pub segment_m: f64,
}

impl MoveStencil {
    /// The destination cell of this move from cell (row, col) of a rows x cols grid, when
    /// everything the move reads lies on the grid.
    #[inline]
    pub fn destination(
        &self,
        row: usize,
        col: usize,
        rows: usize,
        cols: usize,
    ) -> Option<(usize, usize)> {
        self.reach.fits(row, col, rows, cols).then(|| {
            let (dr, dc) = self.mv.d_row_col();
            ((row as isize + dr) as usize, (col as isize + dc) as usize)
        })
    }
}

/// The stencils of a lattice on one grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Stencils {
    /// The pose of a state of each heading, and what it reads.
    pub state: Vec<(PoseStencil, Reach)>,
    /// The moves of each heading (turn -1, 0, +1).
    pub moves: Vec<[MoveStencil; 3]>,
}

impl Stencils {
    pub fn new(limits: &Limits, lattice: &Lattice, cols: usize, cell_m: f64) -> Stencils {
        let state: Vec<(PoseStencil, Reach)> = (0..HEADINGS)
            .map(|h| PoseStencil::new(limits, h, 0.0, 0.0, cols, cell_m))
            .collect();
        let moves = (0..HEADINGS)
            .map(|h| {
                lattice.moves(h).map(|mv| {
                    let mut reach = state.get(h).map_or(Reach::EMPTY, |s| s.1);
                    let poses = (1..=mv.poses)
                        .map(|j| {
                            let (e, n) = mv.pose_offset_cells(j);
                            let (p, r) = PoseStencil::new(limits, mv.to, e, -n, cols, cell_m);
                            reach = reach.union(r);
                            p
                        })
                        .collect();
                    let (dr, dc) = mv.d_row_col();
                    MoveStencil {
                        mv,
                        poses,
                        reach,
                        dest_offset: dr * cols as isize + dc,
                        segment_m: mv.length_m / f64::from(mv.poses),
                    }
                })
            })
            .collect();
        Stencils { state, moves }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::rover::RoverModel;
    use crate::planning::traversability::DemView;
    use rand::{Rng, SeedableRng};

    #[test]
    fn stencils_give_the_reference_poses() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for (cell, length) in [(0.5, 1.5), (4.76, 1.5), (0.25, 2.0)] {
            let (rows, cols) = (30, 31);
            let z: Vec<f32> = (0..rows * cols)
                .map(|_| rng.random_range(0.0..0.3f32))
                .collect();
            let rover = RoverModel {
                length_m: length,
                max_pitch_deg: 80.0,
                max_roll_deg: 80.0,
                max_step_m: 10.0,
                ..RoverModel::default()
            };
            let limits = Limits::new(&rover);
            let lattice = Lattice::new(&rover, cell);
            let stencils = Stencils::new(&limits, &lattice, cols, cell);
            let dem = DemView {
                z: &z,
                rows,
                cols,
                cell_m: cell,
            };
            for (row, col) in [(15, 15), (14, 16), (3, 27)] {
                for (h, moves) in stencils.moves.iter().enumerate() {
                    for ms in moves {
                        if !ms.reach.fits(row, col, rows, cols) {
                            continue;
                        }
                        for (j, p) in ms.poses.iter().enumerate() {
                            let (e, n) = ms.mv.pose_offset_cells(j as u32 + 1);
                            let fast = p.pose(&limits, &z, row * cols + col);
                            let slow = dem.pose(&limits, col as f64 + e, row as f64 - n, ms.mv.to);
                            let (Ok(fast), Ok(slow)) = (fast, slow) else {
                                panic!("{h} {j}: {fast:?} {slow:?}");
                            };
                            for k in 0..4 {
                                assert!((fast.wheel_z_m[k] - slow.wheel_z_m[k]).abs() < 1e-9);
                            }
                            let rel = (
                                slow.centre_m.0 - col as f64 * cell,
                                slow.centre_m.1 + row as f64 * cell,
                            );
                            assert!(
                                (fast.centre_m.0 - rel.0).abs() < 1e-9
                                    && (fast.centre_m.1 - rel.1).abs() < 1e-9
                            );
                        }
                    }
                }
            }
        }
    }
}
