//! `pinpoint bench hazard`: hazard layers, site selection and rover egress on simulated
//! landing-site terrain (pinpoint-sim: craters, rocks, ridges), one thread, with the peers
//! (gdaldem slope; scikit-image's MCP) run on the same data in the same run where installed.
//!
//! - `hazard_1024_ms`: every hazard layer ([`pinpoint_core::hazard::compute`]) of a 1024²
//!   DEM at 0.25 m (the rolling DEM's finest cell), default lander, one sun;
//!   `hazard_1024_2_threads_ms` the same on two threads (the fit and the verdict in bands of
//!   rows, as `pinpointd` runs it);
//! - `sites_top5_ms`: the top 5 sites on those layers, egress not checked;
//! - `egress_2048_ms`: a 500 m egress from the centre of a 2048² DEM at 0.5 m, 16 headings,
//!   exact A*; `egress_check_2048_ms` the same with the site selector's weighted A* (the same
//!   feasibility, a path within 5 % of the cheapest);
//! - `slope_1024_ms` and, with gdal-bin, `gdaldem_ms`, `gdaldem_ratio` and the agreement;
//! - with the peer venv, the MCP path-cost comparison.

use pinpoint_core::hazard::illumination::SunDirection;
use pinpoint_core::hazard::{HazardInput, LanderModel, SiteRequest};
use pinpoint_core::planning::{EgressRequest, Planner, RoverModel};
use pinpoint_core::terrain::GridGeometry;
use pinpoint_sim::{Terrain, TerrainParams, truth};
use serde_json::json;

use crate::bench::median_ms;

/// A simulated landing-site DEM (`TerrainParams::landing_site`, rocks included) of `side`²
/// cells of `cell_m`, centred on the map origin.
pub fn landing_site_dem(
    seed: u64,
    side: usize,
    cell_m: f64,
) -> Result<(GridGeometry, Vec<f32>), String> {
    let terrain =
        Terrain::try_new(seed, TerrainParams::landing_site()).map_err(|e| e.to_string())?;
    let grid = GridGeometry::centred(0.0, 0.0, cell_m, side, side).map_err(|e| e.to_string())?;
    let layers = truth::render(&terrain, &grid).map_err(|e| e.to_string())?;
    Ok((grid, layers.elevation_m))
}

/// Runs the benchmark; `runs` timed repetitions of each figure (the median is reported).
pub fn run(seed: u64, runs: usize) -> Result<serde_json::Value, String> {
    let lander = LanderModel::default();
    let rover = RoverModel::default();
    let sun = SunDirection {
        azimuth_deg: 135.0,
        elevation_deg: 15.0,
    };
    let (grid, dem) = landing_site_dem(seed, 1024, 0.25)?;
    let input = HazardInput {
        elevation_m: &dem,
        geometry: &grid,
        sigma_m: None,
        suns: std::slice::from_ref(&sun),
    };
    let mut layers = None;
    let hazard_1024_ms = median_ms(runs, || {
        layers = pinpoint_core::hazard::compute(&input, &lander).ok();
    });
    let layers = layers.ok_or("hazard layers failed on the benchmark DEM")?;
    // Beside the one-thread figure: what the service's assessment takes with its two threads
    // (pinpointd's `HAZARD_THREADS`, in a pool of two as its fusion worker has), on the same DEM.
    let pool =
        pinpoint_core::parallel::Pool::new(2, "bench-hazard", || {}).map_err(|e| e.to_string())?;
    let hazard_1024_2_threads_ms = median_ms(runs, || {
        pool.run(|| {
            let _ = pinpoint_core::hazard::layers::compute_threads(&input, &lander, 2);
        });
    });
    let request = SiteRequest {
        top_k: 5,
        suns: vec![sun],
        ..SiteRequest::default()
    };
    let mut selection = None;
    let sites_top5_ms = median_ms(runs, || {
        selection = Some(pinpoint_core::hazard::select(
            &layers, &lander, &request, None,
        ));
    });
    let selection = selection.ok_or("no selection")?;
    let slope_1024_ms = median_ms(runs, || {
        let _ = pinpoint_core::hazard::slope::horn_slope_deg(&dem, &grid);
    });
    // Where the layers' time goes (each stage alone, on the same DEM).
    use pinpoint_core::hazard::{distance, footprint, illumination};
    let fit_ms = median_ms(runs, || {
        let _ = footprint::fit(&dem, &grid, lander.footprint_radius_m, lander.body_radius_m);
    });
    let pad_ms = median_ms(runs, || {
        let _ = footprint::disc_max(&dem, &grid, lander.pad_radius_m.max(grid.cell_size_m / 2.0));
    });
    let edt_ms = median_ms(runs, || {
        let _ = distance::distance_to_hazard_m(&layers.hazard, &grid);
    });
    let shadows_ms = median_ms(runs, || {
        let _ = illumination::shadows(&dem, &grid, &sun);
    });

    let (grid2, dem2) = landing_site_dem(seed, 2048, 0.5)?;
    let mut planner = Planner::new(&dem2, &grid2, &rover).map_err(|e| e.to_string())?;
    let egress_request = EgressRequest {
        distance_m: 500.0,
        ..EgressRequest::default()
    };
    let mut plan = None;
    let egress_2048_ms = median_ms(runs, || {
        plan = planner.plan((1024, 1024), &egress_request).ok();
    });
    let plan = plan.ok_or("the egress plan failed on the benchmark DEM")?;
    // The site selector's check: weighted A* (same feasibility, path within 5 %).
    planner
        .set_heuristic_weight(pinpoint_core::hazard::assess::EGRESS_HEURISTIC_WEIGHT)
        .map_err(|e| e.to_string())?;
    let mut weighted = None;
    let egress_check_2048_ms = median_ms(runs, || {
        weighted = planner.plan((1024, 1024), &egress_request).ok();
    });
    let weighted = weighted.ok_or("the weighted egress plan failed on the benchmark DEM")?;

    // gdaldem on the same 1024² DEM, where installed.
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let dem_path = dir.path().join("dem_1024.tif");
    pinpoint_sim::io::write_geotiff(&dem_path, &grid, &[&dem]).map_err(|e| e.to_string())?;
    let gdal = crate::slope_cmd::compare_with_gdaldem(&dem_path, 0, slope_1024_ms)
        .map_err(|e| e.to_string())?;

    let c = layers.counts;
    let mut out = json!({
        "seed": seed,
        "runs": runs,
        "threads": 1,
        "hazard_grid": {"rows": grid.rows, "cols": grid.cols, "cell_size_m": grid.cell_size_m},
        "lander": lander,
        "hazard_1024_ms": hazard_1024_ms,
        "hazard_1024_2_threads_ms": hazard_1024_2_threads_ms,
        "safe_fraction": c.safe as f64 / c.cells.max(1) as f64,
        "hazard_stages_ms": {
            "slope": slope_1024_ms,
            "footprint_fit": fit_ms,
            "pad_max": pad_ms,
            "distance_transform": edt_ms,
            "shadows": shadows_ms,
            "rest (steps, relief, legs, verdict)": hazard_1024_ms - slope_1024_ms - fit_ms - pad_ms - edt_ms - shadows_ms,
        },
        "sites_top5_ms": sites_top5_ms,
        "sites_found": selection.sites.len(),
        "slope_1024_ms": slope_1024_ms,
        "egress_grid": {"rows": grid2.rows, "cols": grid2.cols, "cell_size_m": grid2.cell_size_m},
        "egress_2048_ms": egress_2048_ms,
        "egress_feasible": plan.feasible,
        "egress_length_m": plan.length_m,
        "egress_expanded_states": plan.expanded_states,
        "egress_check_2048_ms": egress_check_2048_ms,
        "egress_check_heuristic_weight": pinpoint_core::hazard::assess::EGRESS_HEURISTIC_WEIGHT,
        "egress_check_feasible": weighted.feasible,
        "egress_check_length_m": weighted.length_m,
        "egress_check_cost_over_exact": weighted.cost / plan.cost,
        "egress_check_expanded_states": weighted.expanded_states,
        "targets": {"hazard_1024_ms": 50.0, "sites_top5_ms": 20.0, "egress_2048_ms": 500.0, "gdaldem_ratio": 2.0},
    });
    if let Some(map) = out.as_object_mut() {
        match gdal {
            Some(g) => {
                map.insert("gdaldem".into(), g.clone());
                if let Some(r) = g.get("gdaldem_ratio") {
                    map.insert("gdaldem_ratio".into(), r.clone());
                }
            }
            None => {
                map.insert(
                    "gdaldem".into(),
                    json!("gdal-bin is not installed (scripts/gdal-bin.sh installs it)"),
                );
            }
        }
    }
    Ok(out)
}
