//! Traversability of a rover pose and of a move, from the DEM (the model is described in the
//! [module documentation](super)).
//!
//! This file holds the reference evaluation: every wheel position is computed from the
//! geometry and sampled on its own. The planner ([`super::egress`]) evaluates the same model
//! from precomputed stencils (`stencil.rs`); the brute force and the path checker use
//! this one, so they check the planner independently.

use super::lattice::{Lattice, Move, heading_rad};
use super::rover::RoverModel;

/// Why a pose or a move is not traversable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Blocked {
    /// A wheel contact lies outside the outermost cell centres of the map.
    OffMap,
    /// A wheel contact needs an unknown (NaN, or not finite) cell.
    Unknown,
    /// The climb or descent along the heading exceeds `max_pitch_deg`.
    Pitch,
    /// The side slope exceeds `max_roll_deg`.
    Roll,
    /// One wheel lies more than `max_step_m` off the plane of the other three.
    Twist,
    /// Between two poses of a move a wheel climbs or drops more than `max_step_m`.
    Step,
}

impl Blocked {
    /// Every kind, in a fixed order.
    pub const ALL: [Blocked; 6] = [
        Blocked::OffMap,
        Blocked::Unknown,
        Blocked::Pitch,
        Blocked::Roll,
        Blocked::Twist,
        Blocked::Step,
    ];

    /// A short description for reasons.
    pub fn describe(self) -> &'static str {
        match self {
            Blocked::OffMap => "footprint off the map",
            Blocked::Unknown => "unknown (nodata) cells under a wheel",
            Blocked::Pitch => "pitch over max_pitch_deg",
            Blocked::Roll => "roll over max_roll_deg",
            Blocked::Twist => "twist over max_step_m",
            Blocked::Step => "step over max_step_m",
        }
    }
}

/// The rover's limits in the form the checks use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub length_m: f64,
    pub width_m: f64,
    /// tan(max_pitch_deg), tan(max_roll_deg).
    pub tan_pitch: f64,
    pub tan_roll: f64,
    /// tan(max_pitch_deg / 2), tan(max_roll_deg / 2): slopes up to these cost nothing extra.
    pub tan_pitch_free: f64,
    pub tan_roll_free: f64,
    pub max_step_m: f64,
}

impl Limits {
    /// The limits of a validated rover.
    pub fn new(rover: &RoverModel) -> Limits {
        Limits {
            length_m: rover.length_m,
            width_m: rover.width_m,
            tan_pitch: rover.max_pitch_deg.to_radians().tan(),
            tan_roll: rover.max_roll_deg.to_radians().tan(),
            tan_pitch_free: (rover.max_pitch_deg / 2.0).to_radians().tan(),
            tan_roll_free: (rover.max_roll_deg / 2.0).to_radians().tan(),
            max_step_m: rover.max_step_m,
        }
    }

    /// Wheel offsets from the footprint centre for a heading, (east, north) m, in the order
    /// front-left, front-right, rear-left, rear-right.
    pub fn wheel_offsets_m(&self, heading_rad: f64) -> [(f64, f64); 4] {
        let (s, c) = heading_rad.sin_cos();
        let (fe, fn_) = (c * self.length_m / 2.0, s * self.length_m / 2.0);
        let (le, ln) = (-s * self.width_m / 2.0, c * self.width_m / 2.0);
        [
            (fe + le, fn_ + ln),
            (fe - le, fn_ - ln),
            (-fe + le, -fn_ + ln),
            (-fe - le, -fn_ - ln),
        ]
    }

    /// Terrain cost factor of a pose, in [1, 3]: 1 plus, for pitch and for roll, the share of
    /// the band between half the limit and the limit that the slope's tangent reaches.
    pub fn cost_factor(&self, pose: &Pose) -> f64 {
        let excess = |t: f64, free: f64, max: f64| ((t.abs() - free) / (max - free)).max(0.0);
        1.0 + excess(pose.tan_pitch, self.tan_pitch_free, self.tan_pitch)
            + excess(pose.tan_roll, self.tan_roll_free, self.tan_roll)
    }

    /// Whether a pose is within the limits.
    pub fn verdict(&self, pose: &Pose) -> Result<(), Blocked> {
        if pose.tan_pitch.abs() > self.tan_pitch {
            Err(Blocked::Pitch)
        } else if pose.tan_roll.abs() > self.tan_roll {
            Err(Blocked::Roll)
        } else if pose.twist_m > self.max_step_m {
            Err(Blocked::Twist)
        } else {
            Ok(())
        }
    }
}

/// The terrain under the rover at one pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Footprint centre, (east, north) m, in the caller's frame.
    pub centre_m: (f64, f64),
    /// Wheel contacts (front-left, front-right, rear-left, rear-right), (east, north) m.
    pub wheels_m: [(f64, f64); 4],
    /// Terrain height at each wheel contact, m.
    pub wheel_z_m: [f64; 4],
    /// Mean of the four heights, m: the wheels' least-squares plane at the centre.
    pub mean_z_m: f64,
    /// Gradient (d/d east, d/d north) of the wheels' least-squares plane.
    pub gradient: (f64, f64),
    /// Tangent of the pitch, + nose up: (front mean - rear mean) / length.
    pub tan_pitch: f64,
    /// Tangent of the roll, + left side up: (left mean - right mean) / width.
    pub tan_roll: f64,
    /// |FL - FR - RL + RR|: how far one wheel is off the plane of the other three, m.
    pub twist_m: f64,
}

impl Pose {
    /// The pose of a rover of heading `heading_rad` centred on `centre_m` whose wheels are at
    /// `centre_m + limits.wheel_offsets_m(heading_rad)` with heights `z`.
    pub fn from_wheels(
        limits: &Limits,
        centre_m: (f64, f64),
        heading_rad: f64,
        z: [f64; 4],
    ) -> Pose {
        let offsets = limits.wheel_offsets_m(heading_rad);
        let wheels_m = offsets.map(|(e, n)| (centre_m.0 + e, centre_m.1 + n));
        Pose::from_parts(limits, centre_m, wheels_m, heading_rad.sin_cos(), z)
    }

    /// [`Pose::from_wheels`] with the wheel positions and the heading's (sin, cos) given.
    #[inline]
    pub fn from_parts(
        limits: &Limits,
        centre_m: (f64, f64),
        wheels_m: [(f64, f64); 4],
        (s, c): (f64, f64),
        z: [f64; 4],
    ) -> Pose {
        let [fl, fr, rl, rr] = z;
        let tan_pitch = ((fl + fr) - (rl + rr)) / 2.0 / limits.length_m;
        let tan_roll = ((fl + rl) - (fr + rr)) / 2.0 / limits.width_m;
        Pose {
            centre_m,
            wheels_m,
            wheel_z_m: z,
            mean_z_m: (fl + fr + rl + rr) / 4.0,
            gradient: (tan_pitch * c - tan_roll * s, tan_pitch * s + tan_roll * c),
            tan_pitch,
            tan_roll,
            twist_m: (fl - fr - rl + rr).abs(),
        }
    }

    /// The largest height by which a wheel at `next` departs from the plane of the four
    /// contacts at `self` (the previous pose), m: the step that wheel climbs or drops.
    pub fn step_to_m(&self, next: &Pose) -> f64 {
        let mut worst = 0.0f64;
        for (w, z) in next.wheels_m.iter().zip(next.wheel_z_m) {
            let plane = self.mean_z_m
                + self.gradient.0 * (w.0 - self.centre_m.0)
                + self.gradient.1 * (w.1 - self.centre_m.1);
            worst = worst.max((z - plane).abs());
        }
        worst
    }
}

/// Rounds a fractional index onto the integer it is within 1e-9 of, so that a wheel exactly on
/// a row or column of cell centres does not read (or leave the map for) the next one.
pub fn snap(v: f64) -> f64 {
    let r = v.round();
    if (v - r).abs() < 1e-9 { r } else { v }
}

/// A DEM as the reference evaluation reads it.
#[derive(Debug, Clone, Copy)]
pub struct DemView<'a> {
    /// Elevations, row-major, row 0 north, NaN unknown.
    pub z: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub cell_m: f64,
}

impl DemView<'_> {
    /// Bilinear sample at fractional cell-centre indices (column `x`, row `y`): the map holds
    /// the points between its outermost cell centres; a tap of zero weight is not read.
    pub fn sample(&self, x: f64, y: f64) -> Result<f64, Blocked> {
        let (x, y) = (snap(x), snap(y));
        if !(x >= 0.0 && y >= 0.0 && x <= (self.cols - 1) as f64 && y <= (self.rows - 1) as f64) {
            return Err(Blocked::OffMap);
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (c0, r0) = (x0 as usize, y0 as usize);
        let mut z = 0.0;
        for (dr, wr) in [(0, 1.0 - fy), (1, fy)] {
            for (dc, wc) in [(0, 1.0 - fx), (1, fx)] {
                let w = wr * wc;
                if w == 0.0 {
                    continue;
                }
                let v = self
                    .z
                    .get((r0 + dr) * self.cols + c0 + dc)
                    .copied()
                    .ok_or(Blocked::OffMap)?;
                if !v.is_finite() {
                    return Err(Blocked::Unknown);
                }
                z += w * f64::from(v);
            }
        }
        Ok(z)
    }

    /// The pose of the rover centred at fractional cell-centre indices (column `x`, row `y`)
    /// with heading `heading` (a lattice heading), positions in metres east = x * cell,
    /// north = -y * cell.
    pub fn pose(&self, limits: &Limits, x: f64, y: f64, heading: usize) -> Result<Pose, Blocked> {
        let psi = heading_rad(heading);
        let mut z = [0.0; 4];
        for (zi, (e, n)) in z.iter_mut().zip(limits.wheel_offsets_m(psi)) {
            *zi = self.sample(x + e / self.cell_m, y - n / self.cell_m)?;
        }
        Ok(Pose::from_wheels(
            limits,
            (x * self.cell_m, -y * self.cell_m),
            psi,
            z,
        ))
    }

    /// The pose of state (row, col, heading), within the limits, or why not.
    pub fn state_pose(
        &self,
        limits: &Limits,
        row: usize,
        col: usize,
        heading: usize,
    ) -> Result<Pose, Blocked> {
        let pose = self.pose(limits, col as f64, row as f64, heading)?;
        limits.verdict(&pose)?;
        Ok(pose)
    }

    /// Checks move `mv` from state (row, col, mv.from): every pose along it within the limits
    /// and no step between consecutive poses over `max_step_m`. Returns the move's cost (its
    /// length times the mean cost factor of consecutive poses) and the destination cell.
    pub fn check_move(
        &self,
        limits: &Limits,
        row: usize,
        col: usize,
        mv: &Move,
    ) -> Result<(f64, (usize, usize)), Blocked> {
        let (dr, dc) = mv.d_row_col();
        let (Some(r1), Some(c1)) = (row.checked_add_signed(dr), col.checked_add_signed(dc)) else {
            return Err(Blocked::OffMap);
        };
        if r1 >= self.rows || c1 >= self.cols {
            return Err(Blocked::OffMap);
        }
        let mut prev = self.state_pose(limits, row, col, mv.from)?;
        let mut prev_factor = limits.cost_factor(&prev);
        let segment_m = mv.length_m / f64::from(mv.poses);
        let mut cost = 0.0;
        for j in 1..=mv.poses {
            let (e, n) = mv.pose_offset_cells(j);
            let pose = self.pose(limits, col as f64 + e, row as f64 - n, mv.to)?;
            limits.verdict(&pose)?;
            if prev.step_to_m(&pose) > limits.max_step_m {
                return Err(Blocked::Step);
            }
            let factor = limits.cost_factor(&pose);
            cost += segment_m * (prev_factor + factor) / 2.0;
            (prev, prev_factor) = (pose, factor);
        }
        Ok((cost, (r1, c1)))
    }
}

/// One state of a planned path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PathState {
    pub row: usize,
    pub col: usize,
    /// Lattice heading, 0..16 counter-clockwise from east (see [`super::lattice::STEPS`]).
    pub heading: usize,
}

/// Re-checks a path state by state with the reference evaluation: the first state stands
/// within the limits, and each next state is reached from the previous one by a lattice move
/// that passes [`DemView::check_move`]. Returns the path's cost, or what is wrong.
pub fn check_path(dem: &DemView, rover: &RoverModel, path: &[PathState]) -> Result<f64, String> {
    let limits = Limits::new(rover);
    let lattice = Lattice::new(rover, dem.cell_m);
    let Some(first) = path.first() else {
        return Err("empty path".into());
    };
    dem.state_pose(&limits, first.row, first.col, first.heading)
        .map_err(|b| format!("start {first:?}: {}", b.describe()))?;
    let mut cost = 0.0;
    for (i, pair) in path.windows(2).enumerate() {
        let [a, b] = [pair.first(), pair.get(1)].map(|s| s.copied().unwrap_or(*first));
        let mv = lattice
            .moves(a.heading)
            .iter()
            .find(|m| {
                let (dr, dc) = m.d_row_col();
                m.to == b.heading
                    && a.row.checked_add_signed(dr) == Some(b.row)
                    && a.col.checked_add_signed(dc) == Some(b.col)
            })
            .ok_or(format!("step {i}: no lattice move from {a:?} to {b:?}"))?;
        let (c, _) = dem
            .check_move(&limits, a.row, a.col, mv)
            .map_err(|x| format!("step {i} from {a:?} to {b:?}: {}", x.describe()))?;
        cost += c;
    }
    Ok(cost)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(rows: usize, cols: usize, cell: f64, ge: f64, gn: f64) -> Vec<f32> {
        let mut z = Vec::with_capacity(rows * cols);
        for r in 0..rows {
            for c in 0..cols {
                z.push((ge * c as f64 * cell - gn * r as f64 * cell) as f32);
            }
        }
        z
    }

    #[test]
    fn a_pose_on_a_plane_has_its_slope_and_no_twist() {
        let z = plane(20, 20, 0.5, 0.2, -0.1);
        let dem = DemView {
            z: &z,
            rows: 20,
            cols: 20,
            cell_m: 0.5,
        };
        let limits = Limits::new(&RoverModel::default());
        for h in 0..16 {
            let pose = dem
                .pose(&limits, 10.0, 10.0, h)
                .unwrap_or_else(|b| panic!("{b:?}"));
            let psi = heading_rad(h);
            let along = 0.2 * psi.cos() - 0.1 * psi.sin();
            let across = -0.2 * psi.sin() - 0.1 * psi.cos();
            assert!((pose.tan_pitch - along).abs() < 1e-6, "{h}: {pose:?}");
            assert!((pose.tan_roll - across).abs() < 1e-6, "{h}: {pose:?}");
            assert!(pose.twist_m < 1e-5);
            assert!((pose.gradient.0 - 0.2).abs() < 1e-6 && (pose.gradient.1 + 0.1).abs() < 1e-6);
            let next = dem
                .pose(&limits, 11.0, 9.0, (h + 1) % 16)
                .unwrap_or_else(|b| panic!("{b:?}"));
            assert!(
                pose.step_to_m(&next) < 1e-5,
                "turning on a plane is no step"
            );
        }
    }

    #[test]
    fn limits_block_steep_twisted_unknown_and_off_map_poses() {
        let limits = Limits::new(&RoverModel::default());
        let steep = plane(20, 20, 0.5, 0.5, 0.0);
        let dem = DemView {
            z: &steep,
            rows: 20,
            cols: 20,
            cell_m: 0.5,
        };
        assert_eq!(
            dem.state_pose(&limits, 10, 10, 0).err(),
            Some(Blocked::Pitch)
        );
        assert_eq!(
            dem.state_pose(&limits, 10, 10, 4).err(),
            Some(Blocked::Roll)
        );
        assert_eq!(
            dem.state_pose(&limits, 0, 10, 0).err(),
            Some(Blocked::OffMap)
        );
        let mut holed = plane(20, 20, 0.5, 0.0, 0.0);
        holed[9 * 20 + 12] = f32::NAN;
        let dem = DemView {
            z: &holed,
            rows: 20,
            cols: 20,
            cell_m: 0.5,
        };
        assert_eq!(
            dem.state_pose(&limits, 10, 10, 0).err(),
            Some(Blocked::Unknown)
        );
        assert!(dem.state_pose(&limits, 5, 5, 0).is_ok());
        let mut rock = plane(20, 20, 0.5, 0.0, 0.0);
        // The front-left wheel of heading 0 at (10, 10) is at (+0.75 m, +0.5 m): column 11.5,
        // row 9: raising both cells it straddles lifts it by their height.
        rock[9 * 20 + 11] = 0.3;
        rock[9 * 20 + 12] = 0.3;
        let dem = DemView {
            z: &rock,
            rows: 20,
            cols: 20,
            cell_m: 0.5,
        };
        assert_eq!(
            dem.state_pose(&limits, 10, 10, 0).err(),
            Some(Blocked::Twist)
        );
    }

    #[test]
    fn the_cost_factor_is_one_on_gentle_ground_and_grows_to_the_limit() {
        let limits = Limits::new(&RoverModel::default());
        let pose = |tp: f64, tr: f64| Pose {
            tan_pitch: tp,
            tan_roll: tr,
            ..Pose::from_wheels(&limits, (0.0, 0.0), 0.0, [0.0; 4])
        };
        assert_eq!(limits.cost_factor(&pose(0.1, 0.1)), 1.0);
        assert!((limits.cost_factor(&pose(limits.tan_pitch, 0.0)) - 2.0).abs() < 1e-12);
        assert!(
            (limits.cost_factor(&pose(-limits.tan_pitch, limits.tan_roll)) - 3.0).abs() < 1e-12
        );
    }
}
