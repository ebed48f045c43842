//! Recording and replay: `pinpointd --record` writes every accepted frame and the outputs to
//! MCAP; `pinpoint replay --via grpc --fast` plays the recording into a fresh pinpointd with the
//! same config.
//!
//! The accepted frames are deterministic (validation is a pure function of the frames in
//! order), so B's own recording must hold exactly A's frames, in order, whatever the config.
//!
//! With the default `dem.fusion_clock = "wall"` the fused DEM is not reproducible between a
//! live run and a replay: fusions run every `fusion_period_s` of wall time, each solve starts
//! from the previous fused map, camera frames are orthorectified over whichever fused map the
//! pipeline had at the time, and the final map depends on when the last fusion ran. So that
//! test checks the frames and the grid only (and prints how far the elevations differ). With
//! `dem.fusion_clock = "mission"` (fusions on frame time, each waited for) and queues large
//! enough that nothing is dropped, the DEM (elevations, sigma, counts: bit for bit) and the
//! ranked sites of the replay equal the live run's.

#![allow(clippy::panic, clippy::indexing_slicing, clippy::unwrap_used)]

use std::process::Command;
use std::time::{Duration, Instant};

use pinpoint_client::PerceptionClient;
use pinpoint_e2e::{Pinpointd, binary};
use pinpoint_proto::v1;
use prost::Message as _;

fn pinpoint(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(binary("pinpoint"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The DEM and sites once the service has settled: two answers a few fusion periods apart
/// that are the same (the last fusion, of all the data, has finished).
async fn settled(pd: &Pinpointd) -> (v1::Dem, Option<v1::LandingSites>) {
    let mut client = PerceptionClient::connect(&pd.grpc_url()).await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    // Compared as encoded bytes: the DEM has NaN cells, which never compare equal.
    let mut last: Option<Vec<u8>> = None;
    loop {
        let dem = client
            .dem(Default::default())
            .await
            .inspect_err(|e| eprintln!("GetDem: {e}"))
            .ok();
        let sites = client
            .landing_sites(100)
            .await
            .inspect_err(|e| eprintln!("GetLandingSite: {e}"))
            .ok();

        // Every accepted frame processed (or dropped) first.
        let accepted = metric_sum(pd, "pinpoint_frames_accepted_total").await;
        let done = metric_sum(pd, "pinpoint_frames_processed_total").await + queue_drops(pd).await;
        if let Some(dem) = dem.filter(|_| done >= accepted) {
            let mut bytes = dem.encode_to_vec();
            bytes.extend(
                sites
                    .as_ref()
                    .map(prost::Message::encode_to_vec)
                    .unwrap_or_default(),
            );
            if last.as_ref() == Some(&bytes) {
                return (dem, sites);
            }
            last = Some(bytes);
        }
        assert!(Instant::now() < deadline, "the DEM did not settle in 60 s");
        tokio::time::sleep(Duration::from_millis(2_000)).await;
    }
}

/// The sum of a counter's series in pinpointd's `/metrics` (all labels).
async fn metric_sum(pd: &Pinpointd, name: &str) -> u64 {
    let text = reqwest::get(pd.http_url("/metrics"))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    text.lines()
        .filter(|l| {
            l.strip_prefix(name)
                .is_some_and(|r| r.starts_with('{') || r.starts_with(' '))
        })
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum::<f64>() as u64
}

/// Frames the pipeline's queues dropped (all sensors).
async fn queue_drops(pd: &Pinpointd) -> u64 {
    metric_sum(pd, "pinpoint_queue_dropped_total").await
}

/// Pairs of consecutive frames whose mission time goes back (the stream is not time-sorted).
fn inversions(frames: &[v1::SensorFrame]) -> usize {
    let t: Vec<u64> = frames
        .iter()
        .map(|f| pinpoint_proto::convert::wire::wire_header(f).map_or(0, |h| h.t_ns))
        .collect();
    t.windows(2).filter(|w| w[1] < w[0]).count()
}

struct Outcome {
    dem_a: v1::Dem,
    sites_a: Option<v1::LandingSites>,
    dem_b: v1::Dem,
    sites_b: Option<v1::LandingSites>,
    drops: (u64, u64),
}

fn topics(bytes: &[u8]) -> Vec<(String, String)> {
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    let mut t: Vec<(String, String)> = summary
        .channels
        .values()
        .map(|c| {
            (
                c.topic.clone(),
                c.schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
            )
        })
        .collect();
    t.sort();
    t
}

/// A live run into A recorded, then A's recording replayed into B (same `args`), recorded too.
/// Checks the recordings (the same accepted frames, in order; the output channels) and returns
/// both services' settled DEM and sites.
async fn live_then_replay(test: &str, args: &[&str]) -> Outcome {
    let dir = tempfile::tempdir().unwrap();
    let rec_a = dir.path().join("a.mcap");
    let rec_b = dir.path().join("b.mcap");
    let with = |rec: &std::path::Path| {
        let mut v: Vec<String> = args.iter().map(|a| (*a).to_owned()).collect();
        v.extend(["--record".to_owned(), rec.to_str().unwrap().to_owned()]);
        v
    };

    // Live run: the simulated descent into A, recorded.
    let args_a = with(&rec_a);
    let mut a = Pinpointd::start(
        &format!("{test}-a"),
        &args_a.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    let started = Instant::now();
    let (code, out, err) = pinpoint(&[
        "simulate",
        "--via",
        "grpc",
        "--server",
        &a.grpc_url(),
        "--fast",
        "--duration-s",
        "10",
        "--seed",
        "3",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("rejected 0"), "{out}");
    let (dem_a, sites_a) = settled(&a).await;
    let drops_a = queue_drops(&a).await;
    assert_eq!(metric_sum(&a, "pinpoint_record_dropped_total").await, 0);
    eprintln!(
        "{test}: live run and settle {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert!(
        a.terminate(Duration::from_secs(20))
            .is_some_and(|s| s.success())
    );
    let bytes_a = std::fs::read(&rec_a).unwrap();
    let frames_a = pinpoint_client::mcap_log::read_frames(&bytes_a).unwrap();
    assert!(frames_a.len() > 1_000, "{} frames", frames_a.len());
    eprintln!(
        "{test}: {} frames, {} time inversions",
        frames_a.len(),
        inversions(&frames_a)
    );
    let topics_a = topics(&bytes_a);
    let has = |topic: &str, schema: &str| topics_a.iter().any(|(t, s)| t == topic && s == schema);
    assert!(
        has("/pinpoint/v1/state", "pinpoint.v1.LanderState"),
        "{topics_a:?}"
    );
    assert!(
        has("/pinpoint/v1/imu0", "pinpoint.v1.SensorFrame"),
        "{topics_a:?}"
    );
    if sites_a.is_some() {
        assert!(
            has("/pinpoint/v1/sites", "pinpoint.v1.LandingSites"),
            "{topics_a:?}"
        );
    }

    // Replay into a fresh B with the same config, recorded too.
    let args_b = with(&rec_b);
    let mut b = Pinpointd::start(
        &format!("{test}-b"),
        &args_b.iter().map(String::as_str).collect::<Vec<_>>(),
    );
    let started = Instant::now();
    let (code, out, err) = pinpoint(&[
        "replay",
        rec_a.to_str().unwrap(),
        "--via",
        "grpc",
        "--fast",
        "--server",
        &b.grpc_url(),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(
        out.contains(&format!("accepted {} rejected 0", frames_a.len())),
        "{out}"
    );
    let (dem_b, sites_b) = settled(&b).await;
    let drops_b = queue_drops(&b).await;
    assert_eq!(metric_sum(&b, "pinpoint_record_dropped_total").await, 0);
    eprintln!(
        "{test}: replay and settle {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert!(
        b.terminate(Duration::from_secs(20))
            .is_some_and(|s| s.success())
    );
    let frames_b = pinpoint_client::mcap_log::read_frames(&std::fs::read(&rec_b).unwrap()).unwrap();

    // The accepted frames: exactly the same, in the same order.
    assert_eq!(frames_b.len(), frames_a.len());
    assert!(frames_a == frames_b, "the replay accepted different frames");
    assert_eq!(dem_a.geometry, dem_b.geometry);
    assert_eq!(dem_a.elevation_m.len(), dem_b.elevation_m.len());
    Outcome {
        dem_a,
        sites_a,
        dem_b,
        sites_b,
        drops: (drops_a, drops_b),
    }
}

/// Cells bit-equal, cells valid in both, the largest difference there, cells valid in one only.
fn compare(a: &[f32], b: &[f32]) -> (usize, usize, f32, usize) {
    let (mut same, mut both, mut max_diff, mut one) = (0, 0, 0f32, 0);
    for (x, y) in a.iter().zip(b) {
        if x.to_bits() == y.to_bits() {
            same += 1;
        }
        match (x.is_nan(), y.is_nan()) {
            (true, true) => {}
            (false, false) => {
                both += 1;
                max_diff = max_diff.max((x - y).abs());
            }
            _ => one += 1,
        }
    }
    (same, both, max_diff, one)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replay_accepts_the_same_frames_and_serves_the_same_grid() {
    let o = live_then_replay("replay-wall", &[]).await;
    let (same, both, max_diff, one) = compare(&o.dem_a.elevation_m, &o.dem_b.elevation_m);
    // Not asserted: with the wall-clock fusion cadence the maps differ (see the module doc).
    eprintln!(
        "replay-wall: DEM {} cells: {same} bit-equal, {both} valid in both (max |diff| {max_diff} m), {one} valid in one only; queue drops {:?}; sites {:?} / {:?}",
        o.dem_a.elevation_m.len(),
        o.drops,
        o.sites_a.as_ref().map(|s| s.sites.len()),
        o.sites_b.as_ref().map(|s| s.sites.len()),
    );
    assert!(both > 0, "no cell is valid in both maps");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_mission_clock_fusion_a_replay_gives_the_same_dem_and_sites() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("mission.toml");
    std::fs::write(
        &config,
        "[ingest]\nqueue_capacity = 1000000\n\n[dem]\nfusion_clock = \"mission\"\n\n# The 512-cell map is narrower than the default 500 m egress: check the sites without it.\n[hazard]\negress_m = 0.0\n",
    )
    .unwrap();
    let o = live_then_replay("replay-mission", &["--config", config.to_str().unwrap()]).await;
    assert_eq!(o.drops, (0, 0), "frames were dropped from the queues");
    let (same, both, max_diff, one) = compare(&o.dem_a.elevation_m, &o.dem_b.elevation_m);
    eprintln!(
        "replay-mission: DEM {} cells: {same} bit-equal, {both} valid in both (max |diff| {max_diff} m), {one} valid in one only; sites {:?} / {:?}",
        o.dem_a.elevation_m.len(),
        o.sites_a.as_ref().map(|s| s.sites.len()),
        o.sites_b.as_ref().map(|s| s.sites.len()),
    );
    assert!(both > 0, "no cell is valid in both maps");
    assert!(
        o.sites_a.is_some(),
        "the live run found no landing site to compare"
    );
    assert_eq!(same, o.dem_a.elevation_m.len(), "elevations differ");
    // Bit for bit, NaN cells included: compare the encoded messages.
    assert!(
        o.dem_a.encode_to_vec() == o.dem_b.encode_to_vec(),
        "the DEMs differ"
    );
    assert_eq!(
        o.sites_a.as_ref().map(prost::Message::encode_to_vec),
        o.sites_b.as_ref().map(prost::Message::encode_to_vec),
        "the sites differ: {:?} / {:?}",
        o.sites_a,
        o.sites_b
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_is_paced_by_mission_time_and_checks_its_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("short.mcap");
    let (code, out, err) = pinpoint(&[
        "simulate",
        "--via",
        &format!("mcap:{}", file.display()),
        "--fast",
        "--duration-s",
        "2",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let frames = pinpoint_client::mcap_log::read_frames(&std::fs::read(&file).unwrap()).unwrap();
    let pd = Pinpointd::start("replay-paced", &[]);
    let started = Instant::now();
    let (code, out, err) = pinpoint(&[
        "replay",
        file.to_str().unwrap(),
        "--via",
        "grpc",
        "--speed",
        "2",
        "--server",
        &pd.grpc_url(),
    ]);
    let took = started.elapsed().as_secs_f64();
    assert_eq!(code, 0, "{out}{err}");
    assert!(
        out.contains(&format!("accepted {} rejected 0", frames.len())),
        "{out}"
    );
    // About 2 s of mission time at twice real time.
    assert!((0.9..10.0).contains(&took), "took {took:.2} s");

    // Over iceoryx2 into a fresh service (the first has these frames' clock); paced, since an
    // unpaced burst can overrun pinpointd's subscriber buffers.
    let pd2 = Pinpointd::start("replay-shm", &[]);
    let (code, out, err) = pinpoint(&[
        "replay",
        file.to_str().unwrap(),
        "--via",
        "shm",
        "--speed",
        "4",
        "--prefix",
        &pd2.prefix,
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let deadline = Instant::now() + Duration::from_secs(20);
    while metric_sum(&pd2, "pinpoint_frames_accepted_total").await < frames.len() as u64 {
        assert!(
            Instant::now() < deadline,
            "the shm replay was not all accepted"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    let (code, _, err) = pinpoint(&[
        "replay",
        file.to_str().unwrap(),
        "--via",
        "grpc",
        "--speed=-1",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--speed"), "{err}");
}

#[test]
fn a_bad_record_path_is_a_startup_error() {
    let out = Command::new(binary("pinpointd"))
        .args([
            "--grpc-listen",
            "127.0.0.1:0",
            "--http-listen",
            "127.0.0.1:0",
            "--record",
            "/nonexistent-dir/rec.mcap",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("--record /nonexistent-dir/rec.mcap"), "{err}");
    assert!(out.stdout.is_empty(), "it must not report listening");
}
