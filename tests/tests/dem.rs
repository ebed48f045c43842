//! The rolling, fused DEM end to end: `pinpointd --demo` flies the simulated descent, LIDAR
//! and camera frames travel over iceoryx2 into the pipeline's rolling DEM, the fusion worker
//! solves the paper's MRF, and the map `GetDem` serves is compared with the simulator's terrain
//! (its ground truth) at every cell centre.

#![allow(clippy::panic, clippy::indexing_slicing)]

use std::time::Duration;

use pinpoint_client::PerceptionClient;
use pinpoint_e2e::{Pinpointd, eventually};
use pinpoint_proto::v1;
use pinpoint_sim::{DemoConfig, DemoSim};

/// Mission time of the map that is scored, s: the filters have settled (the state test's 6 s)
/// and the window has seen several LIDAR and camera frames.
const SCORED_AFTER_S: f64 = 12.0;

/// A number from the `/metrics` text, NaN when absent.
fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap_or(f64::NAN)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_fused_dem_of_the_demo_descent_matches_the_terrain() {
    let pd = Pinpointd::start("dem", &["--demo"]);
    let client = PerceptionClient::connect(&pd.grpc_url())
        .await
        .unwrap_or_else(|e| panic!("connect: {e}"));
    let dem = eventually(Duration::from_secs(60), "a fused DEM", || {
        let mut client = client.clone();
        async move {
            let d = client.dem(Default::default()).await.ok()?;
            (d.t_ns as f64 * 1e-9 >= SCORED_AFTER_S).then_some(d)
        }
    })
    .await;
    assert_eq!(dem.method, "mrf_paper_exact");
    let g = dem
        .geometry
        .as_ref()
        .unwrap_or_else(|| panic!("the DEM has no geometry"));
    let (rows, cols) = (g.rows as usize, g.cols as usize);
    assert_eq!(dem.elevation_m.len(), rows * cols);
    assert_eq!(dem.sample_count.len(), rows * cols);

    // GetHazardMap's elevation layer serves the same map.
    let hazard = client
        .clone()
        .hazard_map(v1::GetHazardMapRequest {
            layers: vec!["elevation".into()],
            ..Default::default()
        })
        .await
        .unwrap_or_else(|e| panic!("GetHazardMap elevation: {e}"));
    assert_eq!(hazard.geometry.as_ref(), Some(g));
    assert_eq!(hazard.layers.len(), 1);
    assert_eq!(
        (
            hazard.layers[0].name.as_str(),
            hazard.layers[0].unit.as_str()
        ),
        ("elevation", "m")
    );
    assert_eq!(hazard.layers[0].values.len(), rows * cols);
    // After each fusion the fusion thread assesses the map: the hazard layers come with it.
    // The slope layer is the Horn slope of the elevation layer of the same assessment.
    let both = eventually(Duration::from_secs(30), "hazard layers", || {
        let mut client = client.clone();
        async move {
            client
                .hazard_map(v1::GetHazardMapRequest {
                    layers: vec!["elevation".into(), "slope".into(), "safe".into()],
                    ..Default::default()
                })
                .await
                .ok()
        }
    })
    .await;
    let hg = both
        .geometry
        .as_ref()
        .unwrap_or_else(|| panic!("the hazard map has no geometry"));
    let grid = pinpoint_core::terrain::GridGeometry::new(
        hg.origin_east_m,
        hg.origin_north_m,
        hg.cell_size_m,
        hg.rows as usize,
        hg.cols as usize,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let names: Vec<&str> = both.layers.iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["elevation", "slope", "safe"]);
    let horn = pinpoint_core::hazard::slope::horn_slope_deg(&both.layers[0].values, &grid)
        .unwrap_or_else(|e| panic!("{e}"));
    let served = &both.layers[1].values;
    assert_eq!(served.len(), horn.len());
    let finite = served.iter().filter(|v| v.is_finite()).count();
    assert!(finite > 1000, "only {finite} cells have a slope");
    for (a, b) in served.iter().zip(&horn) {
        assert!(
            a == b || (a.is_nan() && b.is_nan()),
            "served {a} vs Horn {b}"
        );
    }
    // Sites: ranked ones, or "no feasible landing site" with the selection's reasons; never the
    // reason that no DEM exists (a DEM was served above).
    let sites = client.clone().landing_sites(3).await;
    match &sites {
        Ok(s) => {
            assert!(!s.sites.is_empty());
            for site in &s.sites {
                let p = site
                    .position_map_m
                    .as_ref()
                    .unwrap_or_else(|| panic!("no position"));
                assert!(grid.cell_of(p.x, p.y).is_some(), "site off the map: {p:?}");
                assert!(site.slope_rad.to_degrees() <= 10.0 + 1e-9);
            }
        }
        Err(e) => assert!(e.to_string().contains("no feasible landing site"), "{e}"),
    }
    eprintln!(
        "hazard: {} safe cells of {}; GetLandingSite: {}",
        both.layers[2].values.iter().filter(|&&v| v == 1.0).count(),
        served.len(),
        match &sites {
            Ok(s) => format!(
                "{} sites, best score {:.3}",
                s.sites.len(),
                s.sites[0].score
            ),
            Err(e) => e.to_string(),
        }
    );

    let sim = DemoSim::new(DemoConfig::default());
    let terrain = sim.terrain();
    let (mut sq, mut sum, mut n) = (0.0, 0.0, 0usize);
    let (mut sq_lidar, mut n_lidar) = (0.0, 0usize);
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            let y = dem.elevation_m[i];
            // No NaN where the window has been seen by the LIDAR.
            if dem.sample_count[i] > 0 {
                assert!(
                    y.is_finite(),
                    "cell ({r}, {c}) has readings but no elevation"
                );
            }
            if !y.is_finite() {
                continue;
            }
            let e = g.origin_east_m + (c as f64 + 0.5) * g.cell_size_m;
            let north = g.origin_north_m - (r as f64 + 0.5) * g.cell_size_m;
            let err = f64::from(y) - terrain.elevation_m(e, north);
            sq += err * err;
            sum += err;
            n += 1;
            if dem.sample_count[i] > 0 {
                sq_lidar += err * err;
                n_lidar += 1;
            }
        }
    }
    assert!(n > 10_000, "only {n} cells have an elevation");
    let rmse = (sq / n as f64).sqrt();
    let bias = sum / n as f64;
    let rmse_lidar = (sq_lidar / n_lidar.max(1) as f64).sqrt();
    // The map inherits the navigation filter's position error: measure it at the same time.
    let state = client
        .clone()
        .state()
        .await
        .unwrap_or_else(|e| panic!("GetState: {e}"));
    let pos_err = state
        .position_map_m
        .as_ref()
        .and_then(|p| p.value.as_ref())
        .map(|p| {
            let t = sim.truth(state.t_ns).position_map_m;
            (p.x - t.x, p.y - t.y, p.z - t.z)
        });
    eprintln!(
        "navigation position error at t = {:.1} s: {pos_err:?} m",
        state.t_ns as f64 * 1e-9
    );
    let metrics = reqwest::get(pd.http_url("/metrics"))
        .await
        .unwrap_or_else(|e| panic!("/metrics: {e}"))
        .text()
        .await
        .unwrap_or_else(|e| panic!("/metrics: {e}"));
    eprintln!(
        "fused DEM at t = {:.1} s: {rows} x {cols} cells of {} m, {n} with an elevation \
         ({n_lidar} with LIDAR): rmse {rmse:.3} m (bias {bias:+.3} m), LIDAR cells {rmse_lidar:.3} m; \
         fusions {} (skipped {}, failed {}), solve mean {:.1} ms, max {:.1} ms, last {:.1} ms in {} iterations",
        dem.t_ns as f64 * 1e-9,
        g.cell_size_m,
        metric(&metrics, "pinpoint_dem_fusions_total"),
        metric(&metrics, "pinpoint_dem_fusions_skipped_total"),
        metric(&metrics, "pinpoint_dem_fusions_failed_total"),
        metric(&metrics, "pinpoint_dem_fusion_seconds_total") * 1e3
            / metric(&metrics, "pinpoint_dem_fusions_total"),
        metric(&metrics, "pinpoint_dem_fusion_max_seconds") * 1e3,
        metric(&metrics, "pinpoint_dem_fusion_last_seconds") * 1e3,
        metric(&metrics, "pinpoint_dem_fusion_last_iterations"),
    );
    assert!(
        rmse < RMSE_BOUND_M,
        "fused DEM rmse {rmse} m against the terrain"
    );
    let spread = (rmse * rmse - bias * bias).max(0.0).sqrt();
    assert!(
        spread < SD_BOUND_M,
        "fused DEM error spread {spread} m (bias {bias} m removed) against the terrain"
    );
    assert!(
        rmse_lidar < RMSE_LIDAR_BOUND_M,
        "LIDAR cells' rmse {rmse_lidar} m against the terrain"
    );
    assert_eq!(metric(&metrics, "pinpoint_dem_fusions_failed_total"), 0.0);
    assert!(metric(&metrics, "pinpoint_hazard_assessments_total") >= 1.0);
    assert_eq!(
        metric(&metrics, "pinpoint_hazard_assessments_failed_total"),
        0.0
    );
}

/// Bounds on the error against the simulator's terrain. The map is placed with the navigation
/// filter's pose, whose position error from the 5 m nav fixes is ~2.5 m east, ~1 m north and
/// ~0.5-0.8 m up at this time (printed above); on sloped terrain that offset alone gives most
/// of the error: measured rmse 1.97-1.99 m with a bias of +1.7 m, spread 0.97 m, LIDAR cells
/// 1.68-1.75 m (three runs); shifting the truth by (3.5, 2.0) m cut the LIDAR cells' spread to
/// 0.56 m. The bounds leave ~50 % over what was measured; they test the fusion and its
/// placement, not the navigation filter's accuracy.
const RMSE_BOUND_M: f64 = 3.0;
const SD_BOUND_M: f64 = 1.5;
const RMSE_LIDAR_BOUND_M: f64 = 2.75;
