//! The whole assessment of one DEM: hazard layers, then sites checked in rank order for a
//! feasible rover egress ([`crate::planning`]). What the tools and the service call.

use crate::hazard::LanderModel;
use crate::hazard::layers::{self, HazardError, HazardInput, HazardLayers};
use crate::hazard::sites::{self, Egress, SiteRequest, SiteSelection};
use crate::planning::{EgressError, EgressRequest, Planner, RoverModel};
use crate::terrain::grid::GridGeometry;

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

/// A map the rover egress is planned on instead of the hazard DEM: typically coarser and wider
/// (the service's regional map, which holds the whole drive where the zoomed-in hazard window
/// cannot). Sites are found on the hazard DEM; each candidate's egress starts at the egress
/// map's cell under the site.
#[derive(Debug, Clone, Copy)]
pub struct EgressMap<'a> {
    /// Row-major, row 0 north, NaN unknown.
    pub elevation_m: &'a [f32],
    pub geometry: &'a GridGeometry,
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
    assess_with_egress_map(input, lander, rover, request, egress_m, objective_m, None)
}

/// [`assess`], with the egress planned on `egress_map` when one is given.
pub fn assess_with_egress_map(
    input: &HazardInput<'_>,
    lander: &LanderModel,
    rover: &RoverModel,
    request: &SiteRequest,
    egress_m: f64,
    objective_m: Option<(f64, f64)>,
    egress_map: Option<EgressMap<'_>>,
) -> Result<Assessment, AssessError> {
    let layers = layers::compute_threads(input, lander, request.threads)?;
    let (selection, egress_checks) = select_with_egress(
        &layers,
        lander,
        rover,
        request,
        egress_m,
        objective_m,
        egress_map,
    )?;
    Ok(Assessment {
        layers,
        selection,
        egress_checks,
    })
}

/// Site selection on computed layers with the egress check (see [`assess`]), planned on
/// `egress_map` when given, else on the layers' DEM; also returns how many egress checks ran.
pub fn select_with_egress(
    layers: &HazardLayers,
    lander: &LanderModel,
    rover: &RoverModel,
    request: &SiteRequest,
    egress_m: f64,
    objective_m: Option<(f64, f64)>,
    egress_map: Option<EgressMap<'_>>,
) -> Result<(SiteSelection, usize), AssessError> {
    if egress_m == 0.0 {
        return Ok((sites::select(layers, lander, request, None), 0));
    }
    let egress_request = EgressRequest {
        distance_m: egress_m,
        objective_m,
        max_expansions: None,
    };
    let map = egress_map.unwrap_or(EgressMap {
        elevation_m: &layers.elevation_m,
        geometry: &layers.geometry,
    });
    // Checks the request once, up front, so that a bad one is an error and not a refusal.
    let mut planner = Planner::new(map.elevation_m, map.geometry, rover)?;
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
        let start = if egress_map.is_some() {
            let (east_m, north_m) = layers.geometry.cell_centre(row, col);
            match map.geometry.cell_of(east_m, north_m) {
                Some(cell) => cell,
                None => {
                    return Egress {
                        feasible: false,
                        length_m: 0.0,
                        reach_m: 0.0,
                        waypoints_m: Vec::new(),
                        reason: Some(format!(
                            "the site ({east_m:.1}, {north_m:.1}) m lies outside the egress map"
                        )),
                    };
                }
            }
        } else {
            (row, col)
        };
        match planner.plan(start, &egress_request) {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A gently undulating plain, z(e, n) in m.
    fn plain(east_m: f64, north_m: f64) -> f32 {
        (0.3 * (east_m / 40.0).sin() + 0.2 * (north_m / 55.0).cos()) as f32
    }

    fn sample(geometry: &GridGeometry) -> Vec<f32> {
        let mut z = Vec::with_capacity(geometry.len());
        for row in 0..geometry.rows {
            for col in 0..geometry.cols {
                let (e, n) = geometry.cell_centre(row, col);
                z.push(plain(e, n));
            }
        }
        z
    }

    #[test]
    fn the_egress_runs_on_the_egress_map_where_the_hazard_window_is_too_small() {
        // A 48 m hazard window cannot hold a 100 m drive; a 400 m egress map around it can.
        let window = GridGeometry::centred(0.0, 0.0, 0.5, 96, 96).unwrap();
        let wide = GridGeometry::centred(10.0, -5.0, 2.0, 200, 200).unwrap();
        let (z_window, z_wide) = (sample(&window), sample(&wide));
        let input = HazardInput {
            elevation_m: &z_window,
            geometry: &window,
            sigma_m: None,
            suns: &[],
        };
        let (lander, rover) = (LanderModel::default(), RoverModel::default());
        let request = SiteRequest {
            top_k: 1,
            ..SiteRequest::default()
        };
        let alone = assess(&input, &lander, &rover, &request, 100.0, None).unwrap();
        assert!(alone.selection.sites.is_empty(), "{:?}", alone.selection);
        let map = EgressMap {
            elevation_m: &z_wide,
            geometry: &wide,
        };
        let with_map =
            assess_with_egress_map(&input, &lander, &rover, &request, 100.0, None, Some(map))
                .unwrap();
        let site = with_map
            .selection
            .sites
            .first()
            .expect("a site with the egress map");
        let egress = site.egress.as_ref().expect("its egress");
        assert!(egress.feasible, "{egress:?}");
        assert!(egress.reach_m >= 100.0, "{egress:?}");
        // The path starts at the site (within the egress map's cell) and leaves the window.
        let first = egress.waypoints_m.first().unwrap();
        let (e, n) = (site.x_m, site.y_m);
        assert!(
            (first.0 - e).abs() <= 1.0 && (first.1 - n).abs() <= 1.0,
            "{first:?} vs ({e}, {n})"
        );
        let last = egress.waypoints_m.last().unwrap();
        assert!(window.cell_of(last.0, last.1).is_none(), "{last:?}");
        // A site outside the egress map is refused with the reason.
        let elsewhere = GridGeometry::centred(5000.0, 0.0, 2.0, 20, 20).unwrap();
        let z_elsewhere = vec![0.0f32; elsewhere.len()];
        let off = assess_with_egress_map(
            &input,
            &lander,
            &rover,
            &request,
            100.0,
            None,
            Some(EgressMap {
                elevation_m: &z_elsewhere,
                geometry: &elsewhere,
            }),
        )
        .unwrap();
        assert!(off.selection.sites.is_empty());
    }
}
