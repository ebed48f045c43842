//! Pipeline observability end to end: `pinpointd --demo` flies the simulated descent and its
//! `/metrics` carries per-stage latency histograms (state, flow, dem_lidar, dem_camera, fusion,
//! hazard)
//! with counts, the frame-to-state latency, the stage deadlines and their miss counters, the
//! per-sensor queue depths and drops, and the snapshot age.

#![allow(clippy::panic)]

use std::time::Duration;

use pinpoint_e2e::{Pinpointd, eventually};

/// The configured sensors of the default config, which the demo flies.
const SENSORS: [&str; 10] = [
    "imu0", "doppler0", "alt0", "star0", "sun0", "nav0", "lidar0", "stripe0", "stripe1", "cam0",
];

const STAGES: [&str; 6] = [
    "state",
    "flow",
    "dem_lidar",
    "dem_camera",
    "fusion",
    "hazard",
];

/// The value of one sample (`name` with its labels, exactly as rendered), when present.
fn sample(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.strip_prefix(' ')?.parse().ok())
}

fn must(text: &str, series: &str) -> f64 {
    sample(text, series).unwrap_or_else(|| panic!("no sample {series} in /metrics:\n{text}"))
}

async fn scrape(pd: &Pinpointd) -> String {
    let resp = reqwest::get(pd.http_url("/metrics"))
        .await
        .unwrap_or_else(|e| panic!("/metrics: {e}"));
    assert_eq!(resp.status().as_u16(), 200);
    resp.text()
        .await
        .unwrap_or_else(|e| panic!("/metrics body: {e}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn demo_metrics_have_stage_histograms_deadlines_queues_and_snapshot_age() {
    let pd = Pinpointd::start("metrics", &["--demo"]);
    // Until every stage has run at least once (hazard follows the first fusion) and a snapshot
    // since carries the first fusion's counters (stage timings are live, the counters come
    // with the next snapshot).
    let text = eventually(Duration::from_secs(60), "every stage timed", || async {
        let text = scrape(&pd).await;
        let timed = STAGES.iter().all(|s| {
            sample(
                &text,
                &format!("pinpoint_stage_seconds_count{{stage=\"{s}\"}}"),
            )
            .is_some_and(|n| n > 0.0)
        });
        let counted = sample(&text, "pinpoint_hazard_assessments_total").is_some_and(|n| n > 0.0);
        (timed && counted).then_some(text)
    })
    .await;

    for stage in STAGES {
        let count = must(
            &text,
            &format!("pinpoint_stage_seconds_count{{stage=\"{stage}\"}}"),
        );
        let inf = must(
            &text,
            &format!("pinpoint_stage_seconds_bucket{{stage=\"{stage}\",le=\"+Inf\"}}"),
        );
        assert_eq!(count, inf, "{stage}: _count and the +Inf bucket differ");
        let sum = must(
            &text,
            &format!("pinpoint_stage_seconds_sum{{stage=\"{stage}\"}}"),
        );
        assert!(sum > 0.0 && sum.is_finite(), "{stage}: sum {sum}");
        let deadline = must(
            &text,
            &format!("pinpoint_stage_deadline_seconds{{stage=\"{stage}\"}}"),
        );
        assert!(deadline > 0.0, "{stage}: deadline {deadline}");
        let misses = must(
            &text,
            &format!("pinpoint_stage_deadline_misses_total{{stage=\"{stage}\"}}"),
        );
        assert!(
            (0.0..=count).contains(&misses),
            "{stage}: {misses} misses of {count} runs"
        );
    }
    // The defaults from deploy/config/pinpoint.toml.
    assert_eq!(
        must(&text, "pinpoint_stage_deadline_seconds{stage=\"fusion\"}"),
        0.5
    );
    // Every frame the estimator took, timed as state or flow.
    let processed = must(&text, "pinpoint_frames_processed_total");
    let f2s = must(&text, "pinpoint_frame_to_state_seconds_count");
    assert!(f2s > 0.0, "frame-to-state count {f2s}");
    // A camera frame whose optical flow is still on the worker is counted when it is back.
    assert!(
        f2s + 1.0 >= processed,
        "{f2s} frame-to-state of {processed} frames"
    );
    // The fused maps' sites, timed from the newest frame each fusion took; the demo's frames
    // come over iceoryx2, timed from their publish stamps.
    let f2site = must(&text, "pinpoint_frame_to_site_seconds_count");
    let hazards = must(&text, "pinpoint_stage_seconds_count{stage=\"hazard\"}");
    assert!(
        f2site >= 1.0 && f2site <= hazards,
        "{f2site} frame-to-site of {hazards} assessments"
    );
    assert!(must(&text, "pinpoint_shm_ingest_seconds_count") > 0.0);
    // The regional map is fused with the first fusion, for the 500 m egress.
    assert!(must(&text, "pinpoint_regional_fusions_total") >= 1.0);
    assert_eq!(must(&text, "pinpoint_regional_fusions_failed_total"), 0.0);
    assert_eq!(must(&text, "pinpoint_terrain_frames_dropped_total"), 0.0);

    let capacity = must(&text, "pinpoint_queue_capacity");
    assert!(capacity >= 1.0, "capacity {capacity}");
    for id in SENSORS {
        let depth = must(&text, &format!("pinpoint_queue_depth{{sensor=\"{id}\"}}"));
        assert!((0.0..=capacity).contains(&depth), "{id}: depth {depth}");
        must(
            &text,
            &format!("pinpoint_queue_dropped_total{{sensor=\"{id}\"}}"),
        );
    }

    // The demo keeps the pipeline publishing: the newest snapshot is recent.
    let age = must(&text, "pinpoint_snapshot_age_seconds");
    assert!((0.0..2.0).contains(&age), "snapshot age {age} s");
}
