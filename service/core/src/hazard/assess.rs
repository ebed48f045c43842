//! The whole assessment of one DEM: hazard layers, then sites checked in rank order for a
//! feasible rover egress ([`crate::planning`]). What the tools and the service call.

use std::collections::HashMap;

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
#[derive(Debug)]
pub struct EgressMap<'a> {
    /// Row-major, row 0 north, NaN unknown.
    pub elevation_m: &'a [f32],
    pub geometry: &'a GridGeometry,
    /// Outcomes kept from earlier assessments on the same map (see [`EgressCache`]).
    pub cache: Option<&'a mut EgressCache>,
}

/// The request every egress check makes.
fn egress_request(egress_m: f64, objective_m: Option<(f64, f64)>) -> EgressRequest {
    EgressRequest {
        distance_m: egress_m,
        objective_m,
        max_expansions: None,
    }
}

/// The most outcomes an [`EgressCache`] keeps for one map; past it, it starts again.
const EGRESS_CACHE_MAX: usize = 256;

/// Egress outcomes kept between assessments, by start cell. A plan depends only on the egress
/// map, the rover, the request and the start, so an outcome is reused only while the map (bit
/// for bit), the rover and the request are those it was planned with; the selection is then
/// the same as without the cache. The service keeps one for its regional map, which changes
/// with every few fusions only, and plans the last assessment's starts again on each new map
/// in the time between fusions ([`EgressCache::prepare`]), so that the checks on the frame ->
/// site path find them. Planner errors are not kept.
#[derive(Debug, Default)]
pub struct EgressCache {
    key: Option<EgressKey>,
    outcomes: HashMap<(usize, usize), Egress>,
    /// Map positions (east, north) of the starts the latest assessment checked, in order.
    recent_m: Vec<(f64, f64)>,
    /// Checks answered from the cache, and planned, since it was made.
    pub hits: usize,
    pub misses: usize,
}

/// What an [`EgressCache`]'s outcomes were planned with.
#[derive(Debug, PartialEq)]
struct EgressKey {
    elevation_bits: Vec<u32>,
    geometry: GridGeometry,
    rover: RoverModel,
    request: EgressRequest,
}

impl EgressCache {
    pub fn new() -> EgressCache {
        EgressCache::default()
    }

    /// Makes the outcomes those of `elevation_m` on `geometry` for `rover` and `request`: kept
    /// when they are, else dropped.
    fn bind(
        &mut self,
        elevation_m: &[f32],
        geometry: &GridGeometry,
        rover: &RoverModel,
        request: &EgressRequest,
    ) {
        let same = self.key.as_ref().is_some_and(|k| {
            k.geometry == *geometry
                && k.rover == *rover
                && k.request == *request
                && k.elevation_bits.len() == elevation_m.len()
                && k.elevation_bits
                    .iter()
                    .zip(elevation_m)
                    .all(|(b, v)| *b == v.to_bits())
        });
        if !same || self.outcomes.len() >= EGRESS_CACHE_MAX {
            self.outcomes.clear();
            self.key = Some(EgressKey {
                elevation_bits: elevation_m.iter().map(|v| v.to_bits()).collect(),
                geometry: *geometry,
                rover: rover.clone(),
                request: request.clone(),
            });
        }
    }

    /// Plans, on `map` (its own cache is not used), the starts under the positions the latest
    /// assessment checked and the cells around them (a site moves by a cell or so between
    /// fusions), those it does not hold yet: run when the egress map changes, so that the
    /// next assessment's checks are answered at once. It stops before any plan for which
    /// `stop` says so (work waiting: what it has not planned is planned when checked). Returns
    /// how many it planned.
    pub fn prepare(
        &mut self,
        elevation_m: &[f32],
        geometry: &GridGeometry,
        rover: &RoverModel,
        (egress_m, objective_m): (f64, Option<(f64, f64)>),
        mut stop: impl FnMut() -> bool,
    ) -> Result<usize, EgressError> {
        let request = egress_request(egress_m, objective_m);
        let mut planner = Planner::new(elevation_m, geometry, rover)?;
        planner.set_heuristic_weight(EGRESS_HEURISTIC_WEIGHT)?;
        self.bind(elevation_m, geometry, rover, &request);
        let mut planned = 0;
        // The checked cells first, then their neighbours.
        let checked: Vec<(usize, usize)> = self
            .recent_m
            .iter()
            .filter_map(|&(east_m, north_m)| geometry.cell_of(east_m, north_m))
            .collect();
        let around = checked.iter().flat_map(|&(row, col)| {
            NEIGHBOURS.iter().filter_map(move |&(dr, dc)| {
                let (r, c) = (row.checked_add_signed(dr)?, col.checked_add_signed(dc)?);
                (r < geometry.rows && c < geometry.cols).then_some((r, c))
            })
        });
        for start in checked.iter().copied().chain(around) {
            if self.outcomes.contains_key(&start) || self.outcomes.len() >= EGRESS_CACHE_MAX {
                continue;
            }
            if stop() {
                break;
            }
            if let Ok(plan) = planner.plan(start, &request) {
                self.outcomes.insert(start, planned_egress(plan));
                planned += 1;
            }
        }
        Ok(planned)
    }
}

/// The 8 cells around a cell.
const NEIGHBOURS: [(isize, isize); 8] = [
    (-1, -1),
    (-1, 0),
    (-1, 1),
    (0, -1),
    (0, 1),
    (1, -1),
    (1, 0),
    (1, 1),
];

/// A plan as a site's egress.
fn planned_egress(plan: crate::planning::EgressPlan) -> Egress {
    Egress {
        feasible: plan.feasible,
        length_m: plan.length_m,
        reach_m: plan.end_distance_m,
        waypoints_m: plan.waypoints_m,
        reason: plan.reason,
    }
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
    let egress_request = egress_request(egress_m, objective_m);
    let on_egress_map = egress_map.is_some();
    let map = egress_map.unwrap_or(EgressMap {
        elevation_m: &layers.elevation_m,
        geometry: &layers.geometry,
        cache: None,
    });
    let EgressMap {
        elevation_m: map_elevation_m,
        geometry: map_geometry,
        mut cache,
    } = map;
    // The check decides feasibility, which weighted A* decides exactly as plain A* does, with
    // a path at most EGRESS_HEURISTIC_WEIGHT times the cheapest and far fewer states on rough
    // ground.
    let new_planner = || {
        let mut planner = Planner::new(map_elevation_m, map_geometry, rover)?;
        planner.set_heuristic_weight(EGRESS_HEURISTIC_WEIGHT)?;
        Ok::<_, EgressError>(planner)
    };
    // Checks the request once, up front, so that a bad one is an error and not a refusal.
    let mut planner = new_planner()?;
    if !(egress_m.is_finite() && egress_m > 0.0) {
        return Err(EgressError::BadDistance(egress_m).into());
    }
    if let Some(c) = cache.as_deref_mut() {
        c.bind(map_elevation_m, map_geometry, rover, &egress_request);
        c.recent_m.clear();
    }
    let mut checks = 0usize;
    let mut failure: Option<EgressError> = None;
    let split = request.threads > 1;
    let mut check = |candidates: &[(usize, usize)]| -> Vec<Egress> {
        checks += candidates.len();
        // Where each check starts on the egress map, and the outcomes the cache keeps.
        let mut outcomes: Vec<Option<Egress>> = Vec::with_capacity(candidates.len());
        let mut to_plan: Vec<(usize, (usize, usize))> = Vec::new();
        for &(row, col) in candidates {
            let start = if on_egress_map {
                let (east_m, north_m) = layers.geometry.cell_centre(row, col);
                match map_geometry.cell_of(east_m, north_m) {
                    Some(cell) => cell,
                    None => {
                        outcomes.push(Some(refused(format!(
                            "the site ({east_m:.1}, {north_m:.1}) m lies outside the egress map"
                        ))));
                        continue;
                    }
                }
            } else {
                (row, col)
            };
            if let Some(c) = cache.as_deref_mut() {
                c.recent_m.push(map_geometry.cell_centre(start.0, start.1));
                if let Some(kept) = c.outcomes.get(&start) {
                    c.hits += 1;
                    outcomes.push(Some(kept.clone()));
                    continue;
                }
                c.misses += 1;
            }
            to_plan.push((outcomes.len(), start));
            outcomes.push(None);
        }
        // The searches are independent: in two halves, one a thread, where there are.
        let plan_all =
            |starts: Vec<(usize, (usize, usize))>, planner: &mut Planner<'_>| -> Vec<Planned> {
                starts
                    .into_iter()
                    .map(|(at, start)| {
                        let planned = planner.plan(start, &egress_request).map(planned_egress);
                        (at, start, planned)
                    })
                    .collect()
            };
        let planned = if split && to_plan.len() > 1 {
            // The second half on a planner of its own.
            let second = to_plan.split_off(to_plan.len() / 2);
            let (mut first, second) = crate::parallel::join(
                true,
                || plan_all(to_plan, &mut planner),
                || match new_planner() {
                    Ok(mut other) => plan_all(second, &mut other),
                    Err(e) => second
                        .into_iter()
                        .map(|(at, start)| (at, start, Err(e.clone())))
                        .collect(),
                },
            );
            first.extend(second);
            first
        } else {
            plan_all(to_plan, &mut planner)
        };
        for (at, start, result) in planned {
            let egress = match result {
                Ok(egress) => {
                    if let Some(c) = cache.as_deref_mut()
                        && c.outcomes.len() < EGRESS_CACHE_MAX
                    {
                        c.outcomes.insert(start, egress.clone());
                    }
                    egress
                }
                Err(e) => {
                    let reason = e.to_string();
                    failure.get_or_insert(e);
                    refused(reason)
                }
            };
            if let Some(slot) = outcomes.get_mut(at) {
                *slot = Some(egress);
            }
        }
        outcomes
            .into_iter()
            .map(|o| o.unwrap_or_else(|| refused("the egress check was not run".into())))
            .collect()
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

/// One planned egress check: its place among the checks asked for, its start on the egress
/// map, and the planner's answer.
type Planned = (usize, (usize, usize), Result<Egress, EgressError>);

/// An egress refused for `reason`.
fn refused(reason: String) -> Egress {
    Egress {
        feasible: false,
        length_m: 0.0,
        reach_m: 0.0,
        waypoints_m: Vec::new(),
        reason: Some(reason),
    }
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

    /// The hazard input of `z` on `geometry`, with no variance and no sun.
    fn unlit<'a>(z: &'a [f32], geometry: &'a GridGeometry) -> HazardInput<'a> {
        HazardInput {
            elevation_m: z,
            geometry,
            sigma_m: None,
            suns: &[],
        }
    }

    /// A 48 m hazard window, and a 400 m egress map around it.
    fn window_and_wide() -> (GridGeometry, GridGeometry) {
        (
            GridGeometry::centred(0.0, 0.0, 0.5, 96, 96).unwrap(),
            GridGeometry::centred(10.0, -5.0, 2.0, 200, 200).unwrap(),
        )
    }

    #[test]
    fn the_egress_runs_on_the_egress_map_where_the_hazard_window_is_too_small() {
        // A 48 m hazard window cannot hold a 100 m drive; a 400 m egress map around it can.
        let (window, wide) = window_and_wide();
        let (z_window, z_wide) = (sample(&window), sample(&wide));
        let input = unlit(&z_window, &window);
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
            cache: None,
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
                cache: None,
            }),
        )
        .unwrap();
        assert!(off.selection.sites.is_empty());
    }

    #[test]
    fn egress_checks_side_by_side_give_the_same_sites() {
        let (window, wide) = window_and_wide();
        let (z_window, z_wide) = (sample(&window), sample(&wide));
        let input = unlit(&z_window, &window);
        let (lander, rover) = (LanderModel::default(), RoverModel::default());
        let run = |threads: usize| {
            let request = SiteRequest {
                top_k: 4,
                threads,
                ..SiteRequest::default()
            };
            let map = EgressMap {
                elevation_m: &z_wide,
                geometry: &wide,
                cache: None,
            };
            assess_with_egress_map(&input, &lander, &rover, &request, 100.0, None, Some(map))
                .unwrap()
        };
        let one = run(1);
        assert_eq!(one.selection.sites.len(), 4, "{:?}", one.selection);
        let pool = crate::parallel::Pool::new(2, "test", || {}).unwrap();
        let two = pool.run(|| run(2));
        assert_eq!(two.selection, one.selection);
        assert_eq!(two.egress_checks, one.egress_checks);
    }

    #[test]
    fn kept_egress_outcomes_give_the_same_sites_and_a_new_map_replans() {
        let (window, wide) = window_and_wide();
        let (z_window, z_wide) = (sample(&window), sample(&wide));
        let input = unlit(&z_window, &window);
        let (lander, rover) = (LanderModel::default(), RoverModel::default());
        let request = SiteRequest {
            top_k: 3,
            ..SiteRequest::default()
        };
        let run = |z: &[f32], cache: Option<&mut EgressCache>| {
            let map = EgressMap {
                elevation_m: z,
                geometry: &wide,
                cache,
            };
            assess_with_egress_map(&input, &lander, &rover, &request, 100.0, None, Some(map))
                .unwrap()
        };
        let plain = run(&z_wide, None);
        assert_eq!(plain.selection.sites.len(), 3, "{:?}", plain.selection);
        let mut cache = EgressCache::new();
        let first = run(&z_wide, Some(&mut cache));
        assert_eq!(first.selection, plain.selection);
        assert_eq!((cache.hits, cache.misses), (0, first.egress_checks));
        // The same map again: every check answered from the cache, the same sites.
        let again = run(&z_wide, Some(&mut cache));
        assert_eq!(again.selection, plain.selection);
        assert_eq!(cache.hits, again.egress_checks);
        // One cell changed: nothing is reused.
        let mut changed = z_wide.clone();
        changed[0] += 0.5;
        let (hits, misses) = (cache.hits, cache.misses);
        let moved = run(&changed, Some(&mut cache));
        assert_eq!(cache.hits, hits);
        assert_eq!(cache.misses, misses + moved.egress_checks);
        // Prepared on a new map, the next assessment's checks are all answered.
        let mut newer = z_wide.clone();
        newer[1] -= 0.25;
        // Stopped at once, it plans nothing.
        let none = cache.prepare(&newer, &wide, &rover, (100.0, None), || true);
        assert_eq!(none.unwrap(), 0);
        let planned = cache
            .prepare(&newer, &wide, &rover, (100.0, None), || false)
            .unwrap();
        // The checked starts and the cells around them.
        assert!(planned > moved.egress_checks, "{planned}");
        let hits = cache.hits;
        let prepared = run(&newer, Some(&mut cache));
        assert_eq!(cache.hits, hits + prepared.egress_checks);
        assert_eq!(prepared.selection, run(&newer, None).selection);
    }
}
