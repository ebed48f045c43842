//! The whole assessment of one DEM: hazard layers, then sites checked in rank order for a
//! feasible rover egress ([`crate::planning`]). What the tools and the service call.

use crate::hazard::LanderModel;
use crate::hazard::layers::{self, HazardError, HazardInput, HazardLayers};
use crate::hazard::sites::{self, Egress, SiteRequest, SiteSelection};
use crate::planning::{EgressError, EgressRequest, Planner, RoverModel};

/// Heuristic weight of the egress checks (see [`crate::planning::Planner::set_heuristic_weight`]).
pub const EGRESS_HEURISTIC_WEIGHT: f64 = 1.05;

/// Why a DEM cannot be assessed.
#[derive(Debug, thiserror::Error)]
pub enum AssessError {
    #[error(transparent)]
    Hazard(#[from] HazardError),
    #[error("rover egress: {0}")]
    Egress(#[from] EgressError),
}

/// Layers and sites of one DEM.
#[derive(Debug, Clone, PartialEq)]
pub struct Assessment {
    pub layers: HazardLayers,
    pub selection: SiteSelection,
    /// How many egress checks ran.
    pub egress_checks: usize,
}

/// Computes the layers of `input` and selects sites; with `egress_m > 0`, every candidate in
/// rank order is checked for a rover path that ends at least `egress_m` away (toward
/// `objective_m` when given).
pub fn assess(
    input: &HazardInput<'_>,
    lander: &LanderModel,
    rover: &RoverModel,
    request: &SiteRequest,
    egress_m: f64,
    objective_m: Option<(f64, f64)>,
) -> Result<Assessment, AssessError> {
    let layers = layers::compute(input, lander)?;
    let (selection, egress_checks) =
        select_with_egress(&layers, lander, rover, request, egress_m, objective_m)?;
    Ok(Assessment {
        layers,
        selection,
        egress_checks,
    })
}

/// Site selection on computed layers with the egress check (see [`assess`]); also returns how
/// many egress checks ran.
pub fn select_with_egress(
    layers: &HazardLayers,
    lander: &LanderModel,
    rover: &RoverModel,
    request: &SiteRequest,
    egress_m: f64,
    objective_m: Option<(f64, f64)>,
) -> Result<(SiteSelection, usize), AssessError> {
    if egress_m == 0.0 {
        return Ok((sites::select(layers, lander, request, None), 0));
    }
    let egress_request = EgressRequest {
        distance_m: egress_m,
        objective_m,
        max_expansions: None,
    };
    // Checks the request once, up front, so that a bad one is an error and not a refusal.
    let mut planner = Planner::new(&layers.elevation_m, &layers.geometry, rover)?;
    // The check decides feasibility, which weighted A* decides exactly as plain A* does, with
    // a path at most EGRESS_HEURISTIC_WEIGHT times the cheapest and far fewer states on rough
    // ground.
    planner.set_heuristic_weight(EGRESS_HEURISTIC_WEIGHT)?;
    if !(egress_m.is_finite() && egress_m > 0.0) {
        return Err(EgressError::BadDistance(egress_m).into());
    }
    let mut checks = 0usize;
    let mut failure: Option<EgressError> = None;
    let mut check = |row: usize, col: usize| -> Egress {
        checks += 1;
        match planner.plan((row, col), &egress_request) {
            Ok(plan) => Egress {
                feasible: plan.feasible,
                length_m: plan.length_m,
                reach_m: plan.end_distance_m,
                waypoints_m: plan.waypoints_m,
                reason: plan.reason,
            },
            Err(e) => {
                let reason = e.to_string();
                failure.get_or_insert(e);
                Egress {
                    feasible: false,
                    length_m: 0.0,
                    reach_m: 0.0,
                    waypoints_m: Vec::new(),
                    reason: Some(reason),
                }
            }
        }
    };
    let selection = sites::select(layers, lander, request, Some(&mut check));
    if let Some(e) = failure
        && selection.sites.is_empty()
        && !matches!(e, EgressError::StartUnknown { .. })
    {
        return Err(e.into());
    }
    Ok((selection, checks))
}
