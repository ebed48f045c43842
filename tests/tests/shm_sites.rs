//! The landing sites on iceoryx2 end to end: a real pinpointd publishes on its own prefix's
//! `sites` topic, and a real `ShmSitesSubscriber` (and `pinpoint site --via shm`) reads them.
//! Before any map the topic says why there are no sites, in GetLandingSite's words; with
//! `pinpointd --demo` and a rover egress short enough for the rolling window
//! (`hazard.egress_m = 60`, as tests/sites.rs), it carries the ranked sites GetLandingSite
//! answers and the best one's GetEgressPath, sent once per new assessment.

#![allow(clippy::panic, clippy::indexing_slicing)]

use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pinpoint_client::{ClientError, PerceptionClient, ShmSitesSubscriber, SitesUpdate};
use pinpoint_e2e::{Pinpointd, binary};
use pinpoint_proto::shm::{MAX_SHM_EGRESS_WAYPOINTS, MAX_SHM_SITES};
use pinpoint_proto::v1;
use tokio::sync::mpsc;

fn pinpoint(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(binary("pinpoint"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("pinpoint: {e}"));
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Every answer of the prefix's sites topic, from a subscriber on its own thread (iceoryx2
/// ports are not `Send`). Stops when `stop` is set or the receiver is gone.
fn subscribe(prefix: &str, stop: Arc<AtomicBool>) -> mpsc::UnboundedReceiver<SitesUpdate> {
    let (tx, rx) = mpsc::unbounded_channel();
    let prefix = prefix.to_owned();
    std::thread::spawn(move || {
        let sub = ShmSitesSubscriber::new(&prefix).unwrap_or_else(|e| panic!("subscribe: {e}"));
        while !stop.load(Ordering::Relaxed) {
            match sub.next(Duration::from_millis(50)) {
                Ok(Some(update)) => {
                    if tx.send(update).is_err() {
                        return;
                    }
                }
                Ok(None) => {}
                Err(e) => panic!("{}: {e}", sub.name()),
            }
        }
    });
    rx
}

async fn next_update(rx: &mut mpsc::UnboundedReceiver<SitesUpdate>, wait: Duration) -> SitesUpdate {
    tokio::time::timeout(wait, rx.recv())
        .await
        .unwrap_or_else(|_| panic!("no sites answer on iceoryx2 within {wait:?}"))
        .unwrap_or_else(|| panic!("the subscriber thread ended"))
}

/// GetLandingSite's UNAVAILABLE message, or None when it has sites.
async fn grpc_unavailable(client: &PerceptionClient) -> Option<String> {
    match client.clone().landing_sites(MAX_SHM_SITES as u32).await {
        Ok(_) => None,
        Err(ClientError::Rpc(s)) => {
            assert_eq!(s.code(), tonic::Code::Unavailable, "{s}");
            Some(s.message().to_owned())
        }
        Err(e) => panic!("GetLandingSite: {e}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn before_any_map_the_topic_says_why_in_get_landing_sites_words() {
    let started = Instant::now();
    let pd = Pinpointd::start("shm-sites-none", &[]);
    let client = PerceptionClient::connect(&pd.grpc_url())
        .await
        .unwrap_or_else(|e| panic!("connect: {e}"));
    let stop = Arc::new(AtomicBool::new(false));
    let mut rx = subscribe(&pd.prefix, stop.clone());
    // No frame arrives: the answer published at start is the one a late subscriber gets.
    let first = next_update(&mut rx, Duration::from_secs(10)).await;
    let reason = first
        .answer
        .clone()
        .err()
        .unwrap_or_else(|| panic!("sites without a map: {first:?}"));
    let grpc = grpc_unavailable(&client)
        .await
        .unwrap_or_else(|| panic!("GetLandingSite has sites without a map"));
    assert_eq!(reason, grpc, "the iceoryx2 reason is GetLandingSite's");
    assert_eq!(first.snapshot_seq, 0, "the initial snapshot's answer");
    // Unchanged, it is not sent again.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        rx.try_recv().is_err(),
        "an unchanged answer was republished"
    );
    stop.store(true, Ordering::Relaxed);

    let (code, _, err) = pinpoint(&["site", "--via", "shm", "--prefix", &pd.prefix]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("sites unavailable") && err.contains(&reason),
        "{err}"
    );
    let nobody = pinpoint_e2e::unique_prefix("shm-sites-nobody");
    let (code, _, err) = pinpoint(&[
        "site", "--via", "shm", "--prefix", &nobody, "--wait-s", "0.2",
    ]);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("no sites on iceoryx2 service"), "{err}");
    eprintln!(
        "unavailable: {reason:?} ({:.1} s)",
        started.elapsed().as_secs_f64()
    );
}

/// The first `n` waypoints of `a` and `b` are the same, NaN heights included.
fn same_waypoints(a: &[v1::Vector3], b: &[v1::Vector3]) -> bool {
    format!("{a:?}") == format!("{b:?}")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_topic_carries_get_landing_sites_answer_once_per_assessment() {
    let started = Instant::now();
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let config = dir.path().join("pinpoint.toml");
    std::fs::write(
        &config,
        "[hazard]\negress_m = 60.0\ntop_k = 4\nsun_azimuth_deg = 120.0\nsun_elevation_deg = 20.0\n",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let config = config.display().to_string();
    let pd = Pinpointd::start("shm-sites", &["--demo", "--config", &config]);
    let client = PerceptionClient::connect(&pd.grpc_url())
        .await
        .unwrap_or_else(|e| panic!("connect: {e}"));
    let stop = Arc::new(AtomicBool::new(false));
    let mut rx = subscribe(&pd.prefix, stop.clone());

    // Reasons first (no DEM yet, then perhaps no site on the first maps), then sites.
    let mut updates = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let u = next_update(&mut rx, left.max(Duration::from_millis(1))).await;
        let available = u.answer.is_ok();
        updates.push(u);
        if available {
            break;
        }
    }
    let first_sites_s = started.elapsed().as_secs_f64();
    for pair in updates.windows(2) {
        assert!(pair[1].snapshot_seq > pair[0].snapshot_seq, "{updates:?}");
        if let (Err(a), Err(b)) = (&pair[0].answer, &pair[1].answer) {
            assert_ne!(a, b, "the same reason was sent twice");
        }
    }
    for u in &updates[..updates.len() - 1] {
        let reason = u.answer.as_ref().err().map_or("", String::as_str);
        assert!(!reason.is_empty(), "{u:?}");
    }

    // The newest answer against GetLandingSite and GetEgressPath of the same assessment (the
    // map's t_ns says which). Retried: the map may move on between the calls.
    let mut newest = updates.last().cloned().unwrap_or_else(|| panic!("none"));
    let mut seen = updates.len();
    let (shm, grpc, path) = loop {
        while let Ok(u) = rx.try_recv() {
            newest = u;
            seen += 1;
        }
        let mut c = client.clone();
        let before = c.landing_sites(MAX_SHM_SITES as u32).await;
        let path = c.egress_path(0).await;
        let after = c.landing_sites(MAX_SHM_SITES as u32).await;
        if let (Ok(shm), Ok(before), Ok(path), Ok(after)) = (&newest.answer, before, path, after)
            && before == after
            && before.t_ns == shm.sites.t_ns
        {
            break (shm.clone(), before, path);
        }
        assert!(
            Instant::now() < deadline + Duration::from_secs(30),
            "the iceoryx2 sites never met GetLandingSite's assessment"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(
        shm.sites, grpc,
        "ranks, positions, yaw, scores, egress lengths"
    );
    assert!(!shm.sites.sites.is_empty() && shm.sites.sites.len() <= 4);
    assert!(
        !shm.sites_truncated,
        "top_k 4 fits the topic's {MAX_SHM_SITES}"
    );
    assert_eq!(shm.details.len(), shm.sites.sites.len());
    for d in &shm.details {
        let e = d
            .egress
            .unwrap_or_else(|| panic!("egress unchecked: {d:?}"));
        assert!(e.feasible && e.reach_m >= 60.0 - 1e-6, "{d:?}");
        assert!(
            d.hazard_distance_m >= 0.0 && (0.0..=1.0).contains(&d.safety),
            "{d:?}"
        );
        assert!(d.clearance_m > 0.0, "{d:?}");
        assert!(d.solar_power.is_some(), "a sun is configured: {d:?}");
    }
    let carried = shm
        .egress_path
        .as_ref()
        .unwrap_or_else(|| panic!("no egress path on the topic"));
    let n = carried.waypoints_map_m.len();
    assert_eq!(shm.egress_waypoints_total, path.waypoints_map_m.len());
    assert_eq!(n, path.waypoints_map_m.len().min(MAX_SHM_EGRESS_WAYPOINTS));
    assert_eq!(shm.egress_truncated(), path.waypoints_map_m.len() > n);
    assert!(same_waypoints(
        &carried.waypoints_map_m,
        &path.waypoints_map_m[..n]
    ));
    assert_eq!(
        (carried.length_m, carried.reach_m),
        (path.length_m, path.reach_m)
    );

    // Sent once per assessment, not with every 50 Hz state snapshot.
    let window = Instant::now();
    let mut fresh = vec![newest.clone()];
    while window.elapsed() < Duration::from_secs(3) {
        if let Ok(Some(u)) = tokio::time::timeout(Duration::from_millis(200), rx.recv()).await {
            fresh.push(u);
        }
    }
    stop.store(true, Ordering::Relaxed);
    seen += fresh.len() - 1;
    let seqs = fresh.last().map_or(0, |u| u.snapshot_seq) - fresh[0].snapshot_seq;
    for pair in fresh.windows(2) {
        if let (Ok(a), Ok(b)) = (&pair[0].answer, &pair[1].answer) {
            assert!(b.sites.t_ns > a.sites.t_ns, "an assessment sent twice");
        }
    }
    assert!(
        ((fresh.len() - 1) as u64) * 4 < seqs.max(1),
        "{} answers over {seqs} snapshots",
        fresh.len() - 1
    );

    // The CLI reads the same topic.
    let (code, out, err) = pinpoint(&[
        "site", "--via", "shm", "--prefix", &pd.prefix, "--top-k", "2", "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let json: serde_json::Value =
        serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    let listed = json["sites"].as_array().map_or(0, Vec::len);
    assert!((1..=2).contains(&listed), "{out}");
    let (code, out, err) = pinpoint(&["site", "--via", "shm", "--prefix", &pd.prefix]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.starts_with("#0 at (") && out.contains("egress of #0:"),
        "{out}"
    );

    eprintln!(
        "shm sites: first after {first_sites_s:.1} s ({} reasons before), {} ranked, best at \
         {:?} yaw {:.0} deg, egress {:.1} m in {} waypoints ({n} carried); {seen} answers in \
         {:.1} s; {} answers over {seqs} snapshots in the 3 s window",
        updates.len() - 1,
        shm.sites.sites.len(),
        shm.sites.sites[0].position_map_m,
        shm.sites.sites[0].yaw_rad.to_degrees(),
        path.length_m,
        path.waypoints_map_m.len(),
        started.elapsed().as_secs_f64(),
        fresh.len() - 1,
    );
}
