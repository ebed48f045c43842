//! Rover traversability and egress planning.
//!
//! Given a DEM (row-major `f32` elevations on a
//! [`GridGeometry`](crate::terrain::GridGeometry), NaN unknown) and a
//! [`RoverModel`], [`plan_egress`] (or a [`Planner`] kept for several starts on one DEM)
//! finds a traversable path from a landing site to the cells at least `distance_m` away, in
//! any direction or toward an objective ([`EgressRequest`]), and says why when there is none.
//!
//! # The traversability model
//!
//! - **Pose.** A state is a cell and one of 16 headings ([`lattice`]). The rover is centred
//!   on the cell centre, pointing along the heading; its four wheel contacts are the corners
//!   of a `length_m` x `width_m` rectangle rotated to the heading. The terrain height at each
//!   contact is the bilinear interpolation of the four surrounding cell centres. A contact
//!   outside the outermost cell centres ("off the map") or needing an unknown (non-finite)
//!   cell makes the pose non-traversable.
//! - **Pitch, roll, twist.** With FL, FR, RL, RR the contact heights,
//!   `tan(pitch) = ((FL + FR) - (RL + RR)) / 2 / length_m`,
//!   `tan(roll) = ((FL + RL) - (FR + RR)) / 2 / width_m`, and
//!   `twist = |FL - FR - RL + RR|`, the height by which one wheel lies off the plane of the
//!   other three (four times the contacts' least-squares plane residual). A pose is
//!   traversable when `|pitch| <= max_pitch_deg`, `|roll| <= max_roll_deg` and
//!   `twist <= max_step_m`.
//! - **Moves.** From a state the rover drives straight on or turns by one heading step, as
//!   long as the turning radius allows ([`lattice`]). A move is checked at evenly spaced poses
//!   along its segment, at most a cell (and half a wheelbase) apart, each with the move's new
//!   heading; every pose must be traversable.
//! - **Step.** Between consecutive poses of a move (the start state's pose first), no wheel
//!   may depart by more than `max_step_m` from the plane of the four contacts at the previous
//!   pose: `|z_i(next) - plane_prev(x_i(next))| <= max_step_m`. On smooth ground (a plane,
//!   also while turning) this is 0; a rock or a ledge under a wheel shows up as its height.
//! - **Cost.** A move costs its length times the mean terrain cost factor of consecutive
//!   poses (trapezoid rule). The factor of a pose is
//!   `1 + e(pitch, max_pitch_deg) + e(roll, max_roll_deg)`, with
//!   `e(a, max) = max(0, (|tan a| - tan(max / 2)) / (tan max - tan(max / 2)))`: gentle ground
//!   (up to half a limit) costs its length, as a rover drives there at its nominal speed and
//!   power; steeper ground costs up to twice as much per limit approached (slip and power
//!   grow with slope), so the factor lies in [1, 3].
//!
//! # The search
//!
//! A* over (cell, heading) states ([`egress`]): the rover may leave the start cell in any of
//! the 16 headings it can stand in. The heuristic is the straight-line distance to the goal
//! set ([`goal`]), admissible and consistent because every move costs at least its length;
//! costs are integers (1/4096 of a cell), so the path found is the cheapest on the lattice. The queue is
//! a radix heap (monotone integer keys); among equal keys the last pushed comes out first. The search stops at the first goal state it closes, when the reachable
//! states run out (infeasible, with the farthest distance reached and what blocked the
//! moves), or after `max_expansions` states.
//!
//! [`egress_exists_brute_force`] answers feasibility by plain BFS with an independent
//! evaluation of the same rules ([`traversability`]); [`check_path`] re-checks a path step by
//! step. [`isotropic`] is the heading-free relaxation on a per-cell cost grid that
//! scikit-image's MCP solves too (the peer comparison).

pub mod brute_force;
pub mod egress;
pub mod goal;
pub mod isotropic;
pub mod lattice;
mod queue;
pub mod request;
pub mod rover;
mod scratch;
mod stencil;
pub mod traversability;

#[cfg(test)]
mod tests;

pub use brute_force::egress_exists_brute_force;
pub use egress::{Planner, plan_egress};
pub use goal::OBJECTIVE_HALF_ANGLE_DEG;
pub use isotropic::{Connectivity, GridPlan, path_cost_on_grid, plan_on_cost_grid};
pub use lattice::{HEADINGS, heading_rad};
pub use request::{EgressError, EgressPlan, EgressRequest};
pub use rover::{RoverError, RoverModel};
pub use traversability::{Blocked, DemView, PathState, check_path};
