//! iceoryx2 ingest observability end to end: every shared-memory sample carries its publish
//! time (`ShmHeader::publish_mono_ns`), and pinpointd measures publish -> accepted into
//! `pinpoint_shm_ingest_seconds`; frames that never arrive (a gap in a sensor's seq) are
//! counted as lost, in GetStats, /api/v1/stats and `pinpoint_frames_lost_total`.

#![allow(
    clippy::panic,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]

use std::time::Duration;

use pinpoint_client::{PerceptionClient, ShmPublisher};
use pinpoint_e2e::{Pinpointd, count, eventually, frames, rejected, sensor_stats};
use pinpoint_proto::shm::{ShmHeader, ShmImu};
use pinpoint_proto::v1;
use pinpoint_proto::v1::sensor_frame::Frame as Wire;

const WAIT: Duration = Duration::from_secs(20);

/// An IMU frame of `imu0` with its own seq.
fn imu(t_ns: u64, seq: u64) -> v1::SensorFrame {
    v1::SensorFrame {
        frame: Some(Wire::Imu(v1::ImuFrame {
            header: frames::header("imu0", t_ns, seq),
            angular_rate_rad_s: frames::v(0.0, 0.01, 0.0),
            specific_force_m_s2: frames::v(0.0, 0.0, 1.62),
        })),
    }
}

fn ms(n: u64) -> u64 {
    n * 1_000_000
}

/// The value of one sample (`name` with its labels, exactly as rendered), when present.
fn sample(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.strip_prefix(' ')?.parse().ok())
}

fn must(text: &str, series: &str) -> f64 {
    sample(text, series).unwrap_or_else(|| panic!("no sample {series} in /metrics:\n{text}"))
}

async fn scrape(pd: &Pinpointd) -> String {
    let resp = reqwest::get(pd.http_url("/metrics")).await.unwrap();
    assert_eq!(resp.status().as_u16(), 200);
    resp.text().await.unwrap()
}

/// The smallest bucket bound holding at least `q` of the observations of a histogram.
fn quantile_bucket(text: &str, name: &str, q: f64) -> String {
    let total = must(text, &format!("{name}_count"));
    let prefix = format!("{name}_bucket{{le=\"");
    text.lines()
        .filter_map(|l| {
            let rest = l.strip_prefix(&prefix)?;
            let (le, n) = rest.split_once("\"} ")?;
            Some((le.to_owned(), n.parse::<f64>().ok()?))
        })
        .find(|(_, n)| *n >= q * total)
        .map_or("none".into(), |(le, _)| le)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shm_frames_are_timed_and_seq_gaps_are_counted_as_lost() {
    let pd = Pinpointd::start("shm_latency", &[]);
    let shm = ShmPublisher::new(&pd.prefix).unwrap();

    // seq 1..=10, then 11, 12, 13 never sent, then 14..=20: 3 lost.
    for seq in (1..=10).chain(14..=20) {
        shm.publish(&imu(ms(seq), seq)).unwrap();
    }
    // Stamped in the future (not this host's clock): accepted, but not timed.
    let mut future = ShmHeader::new(ms(21), 21, "imu0").unwrap();
    future.publish_mono_ns = u64::MAX;
    let payload = ShmImu {
        angular_rate_rad_s: [0.0, 0.01, 0.0],
        specific_force_m_s2: [0.0, 0.0, 1.62],
    };
    shm.send_imu(future, payload).unwrap();
    // A rejected frame arrived: rejected, not lost.
    let nan = ShmImu {
        angular_rate_rad_s: [f64::NAN, 0.0, 0.0],
        ..payload
    };
    shm.send_imu(ShmHeader::new(ms(22), 22, "imu0").unwrap(), nan)
        .unwrap();
    shm.publish(&imu(ms(23), 23)).unwrap();
    // The publisher restarts at seq 0: a reset, not a gap.
    shm.publish(&imu(ms(24), 0)).unwrap();
    shm.publish(&imu(ms(25), 1)).unwrap();
    // A repeat is not a loss either; then one more gap (2 missing: 2 and 3).
    shm.publish(&imu(ms(26), 1)).unwrap();
    shm.publish(&imu(ms(27), 4)).unwrap();

    let accepted = 17 + 1 + 1 + 4;
    let stats = eventually(WAIT, "every IMU frame counted", || async {
        let s = pd.stats().await;
        let imu = sensor_stats(&s, "imu0");
        (count(&imu["acceptedShm"]) == accepted && rejected(&s, "imu0", "not_finite") == 1)
            .then_some(s)
    })
    .await;
    assert_eq!(count(&sensor_stats(&stats, "imu0")["lost"]), 5, "{stats}");
    assert_eq!(count(&stats["lostTotal"]), 5, "{stats}");

    // GetStats says the same.
    let mut client = PerceptionClient::connect(&pd.grpc_url()).await.unwrap();
    let wire = client.stats().await.unwrap();
    assert_eq!(wire.lost_total, 5);
    let row = wire.sensors.iter().find(|s| s.sensor_id == "imu0").unwrap();
    assert_eq!((row.lost, row.accepted_shm), (5, accepted));
    assert!(
        wire.sensors
            .iter()
            .filter(|s| s.sensor_id != "imu0")
            .all(|s| s.lost == 0)
    );

    // /metrics: the loss per sensor, and one publish -> accepted time per stamped frame
    // accepted (not the future-stamped one, not the rejected one).
    let text = scrape(&pd).await;
    assert_eq!(
        must(&text, "pinpoint_frames_lost_total{sensor=\"imu0\"}"),
        5.0
    );
    assert_eq!(
        must(&text, "pinpoint_frames_lost_total{sensor=\"alt0\"}"),
        0.0
    );
    let n = must(&text, "pinpoint_shm_ingest_seconds_count");
    assert_eq!(n, (accepted - 1) as f64, "{text}");
    assert!(text.contains("# TYPE pinpoint_shm_ingest_seconds histogram"));
    let within_1s = must(&text, "pinpoint_shm_ingest_seconds_bucket{le=\"1\"}");
    assert_eq!(
        within_1s, n,
        "a shm frame took over a second to be accepted"
    );
    let sum = must(&text, "pinpoint_shm_ingest_seconds_sum");
    assert!(sum > 0.0 && sum < n, "sum {sum} s over {n} frames");
    eprintln!(
        "shm ingest: {n} frames, mean {:.1} us, p50 <= {} s, p99 <= {} s",
        sum / n * 1e6,
        quantile_bucket(&text, "pinpoint_shm_ingest_seconds", 0.5),
        quantile_bucket(&text, "pinpoint_shm_ingest_seconds", 0.99),
    );
}

/// Under overload (a burst far faster than the ingest thread drains, more than a subscriber
/// buffer holds) every frame sent is either accepted or counted as lost: none vanishes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_burst_over_shm_accounts_for_every_frame() {
    let pd = Pinpointd::start("shm_burst", &[]);
    let shm = ShmPublisher::new(&pd.prefix).unwrap();
    // The stream is running: pinpointd has seen seq 1 (what a publisher sent before the first
    // frame pinpointd saw is not known to be lost).
    shm.publish(&imu(10_000, 1)).unwrap();
    eventually(WAIT, "the first frame", || async {
        (count(&sensor_stats(&pd.stats().await, "imu0")["acceptedShm"]) == 1).then_some(())
    })
    .await;
    const SENT: u64 = 5_000;
    for seq in 2..=SENT {
        shm.publish(&imu(seq * 10_000, seq)).unwrap();
    }
    let stats = eventually(WAIT, "the last frame of the burst", || async {
        let s = pd.stats().await;
        (count(&sensor_stats(&s, "imu0")["lastTNs"]) == SENT * 10_000).then_some(s)
    })
    .await;
    let imu0 = sensor_stats(&stats, "imu0");
    let (accepted, lost) = (count(&imu0["acceptedShm"]), count(&imu0["lost"]));
    assert_eq!(count(&stats["rejectedTotal"]), 0, "{stats}");
    assert_eq!(accepted + lost, SENT, "accepted {accepted} + lost {lost}");
    let text = scrape(&pd).await;
    assert_eq!(
        must(&text, "pinpoint_shm_ingest_seconds_count"),
        accepted as f64
    );
    eprintln!(
        "burst of {SENT}: accepted {accepted}, lost {lost}; shm ingest p50 <= {} s, p99 <= {} s",
        quantile_bucket(&text, "pinpoint_shm_ingest_seconds", 0.5),
        quantile_bucket(&text, "pinpoint_shm_ingest_seconds", 0.99),
    );
}
