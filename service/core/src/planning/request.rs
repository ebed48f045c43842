//! What an egress request asks, what the planner answers, and the checks of its input.

use super::goal::Goal;
use super::rover::{RoverError, RoverModel};
use super::traversability::{Blocked, PathState};
use crate::terrain::{GridError, GridGeometry};

/// What an egress must achieve.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EgressRequest {
    /// Straight-line distance from the start that the path must reach, m (0: no egress
    /// needed, trivially feasible).
    pub distance_m: f64,
    /// An objective point (east, north) in the map frame: the path must end within ±30° of
    /// its bearing, or at it when it is closer (see [`super::goal`]).
    pub objective_m: Option<(f64, f64)>,
    /// Stop after expanding this many states (infeasible, with the reason saying so).
    pub max_expansions: Option<usize>,
}

impl Default for EgressRequest {
    fn default() -> Self {
        EgressRequest {
            distance_m: 500.0,
            objective_m: None,
            max_expansions: None,
        }
    }
}

/// The answer to an egress request.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EgressPlan {
    /// Whether a traversable path reaches a goal cell.
    pub feasible: bool,
    /// Length driven, m (0 when infeasible).
    pub length_m: f64,
    /// Cost: length times the terrain cost factor, summed over the path's poses, m.
    pub cost: f64,
    /// Map-frame (east, north) of the path's start, the cells where it changes direction,
    /// and its end, m.
    pub waypoints_m: Vec<(f64, f64)>,
    /// Every state of the path, start first.
    pub path: Vec<PathState>,
    /// Straight-line distance from the start to the path's end, m.
    pub end_distance_m: f64,
    /// States expanded by the search.
    pub expanded_states: usize,
    /// Why the egress is infeasible (None when feasible).
    pub reason: Option<String>,
}

impl EgressPlan {
    pub(super) fn infeasible(expanded_states: usize, reason: String) -> EgressPlan {
        EgressPlan {
            feasible: false,
            length_m: 0.0,
            cost: 0.0,
            waypoints_m: Vec::new(),
            path: Vec::new(),
            end_distance_m: 0.0,
            expanded_states,
            reason: Some(reason),
        }
    }
}

/// Why an egress request cannot be planned (bad input; an impossible egress is an
/// [`EgressPlan`] with `feasible == false`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EgressError {
    #[error(transparent)]
    Rover(#[from] RoverError),
    #[error("grid: {0}")]
    Grid(#[from] GridError),
    #[error("the DEM has {got} values, expected rows * cols = {expected}")]
    DemLength { expected: usize, got: usize },
    #[error("start cell ({row}, {col}) is off the {rows} x {cols} grid")]
    StartOffGrid {
        row: usize,
        col: usize,
        rows: usize,
        cols: usize,
    },
    #[error("start cell ({row}, {col}) has no elevation (nodata)")]
    StartUnknown { row: usize, col: usize },
    #[error("distance_m must be finite and >= 0, got {0}")]
    BadDistance(f64),
    #[error("objective_m must be finite, got ({0}, {1})")]
    BadObjective(f64, f64),
    #[error("heuristic weight must be finite and >= 1, got {0}")]
    BadHeuristicWeight(f64),
}

/// Checks a DEM, its grid and a rover.
pub(super) fn check_inputs(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    rover: &RoverModel,
) -> Result<(), EgressError> {
    rover.validate()?;
    GridGeometry::new(
        geometry.origin_east_m,
        geometry.origin_north_m,
        geometry.cell_size_m,
        geometry.rows,
        geometry.cols,
    )?;
    if elevation_m.len() != geometry.len() {
        return Err(EgressError::DemLength {
            expected: geometry.len(),
            got: elevation_m.len(),
        });
    }
    Ok(())
}

/// Checks a start and a request on a checked DEM; returns the goal.
pub(super) fn check_request(
    elevation_m: &[f32],
    geometry: &GridGeometry,
    start: (usize, usize),
    request: &EgressRequest,
) -> Result<Goal, EgressError> {
    let (row, col) = start;
    if row >= geometry.rows || col >= geometry.cols {
        return Err(EgressError::StartOffGrid {
            row,
            col,
            rows: geometry.rows,
            cols: geometry.cols,
        });
    }
    if !elevation_m
        .get(geometry.index(row, col))
        .is_some_and(|z| z.is_finite())
    {
        return Err(EgressError::StartUnknown { row, col });
    }
    if !(request.distance_m.is_finite() && request.distance_m >= 0.0) {
        return Err(EgressError::BadDistance(request.distance_m));
    }
    let objective = match request.objective_m {
        Some((e, n)) if !(e.is_finite() && n.is_finite()) => {
            return Err(EgressError::BadObjective(e, n));
        }
        Some((e, n)) => {
            let (e0, n0) = geometry.cell_centre(row, col);
            Some(((e - e0, n - n0), geometry.cell_of(e, n)))
        }
        None => None,
    };
    Ok(Goal::new(
        start,
        geometry.cell_size_m,
        request.distance_m,
        objective,
    ))
}

/// How many moves each kind of block stopped, for the reasons.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Tally([usize; 6]);

impl Tally {
    pub(super) fn add(&mut self, b: Blocked) {
        if let Some(n) = self.0.get_mut(b as usize) {
            *n += 1;
        }
    }

    /// "pitch over max_pitch_deg (12), step over max_step_m (3)", largest first.
    pub(super) fn describe(&self) -> String {
        let mut kinds: Vec<(usize, Blocked)> = Blocked::ALL
            .iter()
            .zip(self.0)
            .filter(|(_, n)| *n > 0)
            .map(|(b, n)| (n, *b))
            .collect();
        kinds.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
        let parts: Vec<String> = kinds
            .iter()
            .map(|(n, b)| format!("{} ({n})", b.describe()))
            .collect();
        if parts.is_empty() {
            "nothing".into()
        } else {
            parts.join(", ")
        }
    }
}
