//! Landing sites end to end: `pinpointd --demo` with the default 500 m rover egress, planned
//! on the regional map (the demo gives it the simulator's orbital map) because the zoomed-in
//! hazard window is too small to hold the drive; over real gRPC and HTTP: ranked sites, their
//! egress paths, WatchSites, and the bad requests.

#![allow(clippy::panic, clippy::indexing_slicing)]

use std::time::Duration;

use futures::StreamExt;
use pinpoint_client::PerceptionClient;
use pinpoint_e2e::{Pinpointd, eventually};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sites_egress_paths_and_the_stream_come_from_the_fused_map() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let config = dir.path().join("pinpoint.toml");
    std::fs::write(
        &config,
        "[hazard]\ntop_k = 3\nsun_azimuth_deg = 120.0\nsun_elevation_deg = 20.0\n",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let config = config.display().to_string();
    let pd = Pinpointd::start("sites", &["--demo", "--config", &config]);
    let client = PerceptionClient::connect(&pd.grpc_url())
        .await
        .unwrap_or_else(|e| panic!("connect: {e}"));
    let sites = eventually(Duration::from_secs(60), "ranked landing sites", || {
        let mut client = client.clone();
        async move { client.landing_sites(3).await.ok() }
    })
    .await;
    assert!(!sites.sites.is_empty() && sites.sites.len() <= 3);
    for pair in sites.sites.windows(2) {
        assert!(pair[0].score >= pair[1].score, "ranked by score");
    }
    let hazard = client
        .clone()
        .hazard_map(pinpoint_proto::v1::GetHazardMapRequest {
            layers: vec!["safe".into(), "illumination".into()],
            ..Default::default()
        })
        .await
        .unwrap_or_else(|e| panic!("GetHazardMap: {e}"));
    let g = hazard
        .geometry
        .as_ref()
        .unwrap_or_else(|| panic!("no geometry"));
    for s in &sites.sites {
        assert!(s.slope_rad.to_degrees() <= 10.0);
        assert!(s.egress_length_m >= 500.0, "egress {} m", s.egress_length_m);
        let p = s
            .position_map_m
            .as_ref()
            .unwrap_or_else(|| panic!("no position"));
        assert!(p.x.is_finite() && p.y.is_finite() && p.z.is_finite());
        // Inside the map (the newest assessment may be a newer map than `sites`: check loosely).
        let (w, h) = (g.cols as f64 * g.cell_size_m, g.rows as f64 * g.cell_size_m);
        assert!((p.x - (g.origin_east_m + w / 2.0)).abs() < w, "{p:?}");
        assert!((p.y - (g.origin_north_m - h / 2.0)).abs() < h, "{p:?}");
    }
    let path = client
        .clone()
        .egress_path(0)
        .await
        .unwrap_or_else(|e| panic!("GetEgressPath 0: {e}"));
    assert!(path.waypoints_map_m.len() >= 2);
    assert!(path.reach_m >= 500.0 - 1e-6 && path.length_m >= path.reach_m - 1e-6);
    let err = client
        .clone()
        .egress_path(99)
        .await
        .err()
        .unwrap_or_else(|| panic!("rank 99 answered"));
    assert!(err.to_string().contains("site_rank 99"), "{err}");

    // The stream sends the current sites at once, then one message per new assessment.
    let mut stream = client
        .clone()
        .watch_sites(2, 5.0)
        .await
        .unwrap_or_else(|e| panic!("WatchSites: {e}"));
    let first = tokio::time::timeout(Duration::from_secs(30), stream.next())
        .await
        .unwrap_or_else(|_| panic!("no first WatchSites message"))
        .unwrap_or_else(|| panic!("stream ended"))
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!first.sites.is_empty() && first.sites.len() <= 2);
    let second = tokio::time::timeout(Duration::from_secs(30), stream.next())
        .await
        .unwrap_or_else(|_| panic!("no second WatchSites message"))
        .unwrap_or_else(|| panic!("stream ended"))
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(second.t_ns > first.t_ns, "a newer assessment");

    // HTTP answers the same shapes; bad requests are 400.
    let (code, body) = pd.get("/api/v1/site?top_k=2").await;
    assert_eq!(code, 200, "{body}");
    assert!(
        body["sites"].as_array().is_some_and(|s| !s.is_empty()),
        "{body}"
    );
    let (code, body) = pd
        .get("/api/v1/hazard?layer=hazard_distance&stride=4")
        .await;
    assert_eq!(code, 200, "{body}");
    assert_eq!(body["layers"][0]["unit"], "m");
    let (code, body) = pd.get("/api/v1/hazard?layer=lava").await;
    assert_eq!(code, 400, "{body}");
    eprintln!(
        "sites: {} ranked, best score {:.3} at {:?}, yaw {:.0} deg, egress {:.1} m in {} waypoints",
        sites.sites.len(),
        sites.sites[0].score,
        sites.sites[0].position_map_m,
        sites.sites[0].yaw_rad.to_degrees(),
        path.length_m,
        path.waypoints_map_m.len()
    );
}
