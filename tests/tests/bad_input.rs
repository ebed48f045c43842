//! Malformed frames are rejected with their reason, counted, and the service keeps answering.
#![allow(
    clippy::panic,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]

use std::time::Duration;

use pinpoint_client::{ClientError, GrpcPublisher, ShmPublisher};
use pinpoint_e2e::{Pinpointd, count, eventually, frames, rejected, sensor_stats};
use pinpoint_proto::shm::{ShmHeader, ShmImu, ShmPose, ShmRangeImageHeader};
use pinpoint_proto::v1;

const WAIT: Duration = Duration::from_secs(10);

fn invalid_argument(r: Result<v1::PublishAck, ClientError>) -> String {
    match r {
        Err(ClientError::Rpc(s)) => {
            assert_eq!(s.code(), tonic::Code::InvalidArgument, "{s:?}");
            s.message().to_owned()
        }
        other => panic!("expected INVALID_ARGUMENT, got {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_grpc_frames_get_invalid_argument_with_the_reason() {
    let config =
        std::env::temp_dir().join(format!("pinpoint-e2e-small-{}.toml", std::process::id()));
    // Small frame limit, so a modest LIDAR frame is "too large".
    std::fs::write(&config, "[ingest]\nmax_frame_bytes = 4096\n").unwrap();
    let pd = Pinpointd::start("bad-grpc", &["--config", config.to_str().unwrap()]);
    let mut publisher = GrpcPublisher::connect(&pd.grpc_url()).await.unwrap();

    let msg = invalid_argument(publisher.publish_one(frames::imu(1_000, f64::NAN)).await);
    assert!(
        msg.contains("imu.angular_rate_rad_s.y") && msg.contains("not_finite"),
        "{msg}"
    );

    let mut unknown = frames::imu(1_000, 0.0);
    if let Some(v1::sensor_frame::Frame::Imu(f)) = &mut unknown.frame {
        f.header.as_mut().unwrap().sensor_id = "imu7".into();
    }
    let msg = invalid_argument(publisher.publish_one(unknown).await);
    assert!(
        msg.contains("imu7") && msg.contains("not configured"),
        "{msg}"
    );

    let mut not_unit = frames::nav_fix(1_000, 0.0, 0.0, 0.0);
    not_unit = match not_unit.frame {
        Some(v1::sensor_frame::Frame::NavFix(_)) => v1::SensorFrame {
            frame: Some(v1::sensor_frame::Frame::SunSensor(v1::SunSensorFrame {
                header: frames::header("sun0", 1_000, 0),
                sun_direction_body: frames::v(0.0, 0.5, 0.5),
            })),
        },
        _ => unreachable!(),
    };
    let msg = invalid_argument(publisher.publish_one(not_unit).await);
    assert!(
        msg.contains("sun_sensor.sun_direction_body") && msg.contains("unit"),
        "{msg}"
    );

    assert!(
        publisher
            .publish_one(frames::imu(5_000_000, 0.0))
            .await
            .is_ok()
    );
    let msg = invalid_argument(publisher.publish_one(frames::imu(1_000_000, 0.0)).await);
    assert!(msg.contains("time_backwards"), "{msg}");

    let msg = invalid_argument(
        publisher
            .publish_one(frames::lidar_down(1_000, 32, 32, 50.0))
            .await,
    );
    assert!(msg.contains("too_large") && msg.contains("4096"), "{msg}");

    let mut short = frames::lidar_down(1_000, 4, 4, 50.0);
    if let Some(v1::sensor_frame::Frame::Lidar(f)) = &mut short.frame
        && let Some(v1::lidar_frame::Data::RangeImage(img)) = &mut f.data
    {
        img.ranges_m.pop();
    }
    let msg = invalid_argument(publisher.publish_one(short).await);
    assert!(
        msg.contains("lidar.range_image.ranges_m") && msg.contains("15 values, 16 expected"),
        "{msg}"
    );

    let msg = invalid_argument(publisher.publish_one(v1::SensorFrame { frame: None }).await);
    assert!(msg.contains("empty"), "{msg}");

    // Streaming ingest lists the bad frame and keeps the good ones.
    let summary = publisher
        .publish(vec![
            frames::imu(6_000_000, 0.0),
            frames::imu(6_000_001, f64::INFINITY),
            frames::imu(6_000_002, 0.0),
        ])
        .await
        .unwrap();
    assert_eq!((summary.accepted, summary.rejected), (2, 1));
    assert_eq!(summary.rejections[0].index, 1);
    assert_eq!(summary.rejections[0].reason, "not_finite");

    // Every rejection is counted, per sensor and reason, in /api/v1/stats and /metrics.
    let stats = pd.stats().await;
    assert_eq!(rejected(&stats, "imu0", "not_finite"), 2);
    assert_eq!(rejected(&stats, "imu0", "time_backwards"), 1);
    assert_eq!(rejected(&stats, "<unknown>", "unknown_sensor"), 1);
    assert_eq!(rejected(&stats, "<unknown>", "empty"), 1);
    assert_eq!(rejected(&stats, "sun0", "not_unit"), 1);
    assert_eq!(rejected(&stats, "lidar0", "too_large"), 1);
    assert_eq!(rejected(&stats, "lidar0", "length_mismatch"), 1);
    assert_eq!(count(&stats["rejectedTotal"]), 8);
    assert_eq!(count(&sensor_stats(&stats, "imu0")["accepted"]), 3);
    let metrics = reqwest::get(pd.http_url("/metrics"))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        metrics.contains("pinpoint_frames_rejected_total{sensor=\"imu0\",reason=\"not_finite\"} 2"),
        "{metrics}"
    );

    // Still serving.
    let (status, _) = pd.get("/healthz").await;
    assert_eq!(status, 200);
    assert!(
        publisher
            .publish_one(frames::imu(7_000_000, 0.0))
            .await
            .is_ok()
    );
    let _ = std::fs::remove_file(config);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_shm_frames_are_rejected_and_counted() {
    let pd = Pinpointd::start("bad-shm", &[]);
    let shm = ShmPublisher::new(&pd.prefix).unwrap();

    // A range image whose slice does not match rows x cols.
    let header = ShmRangeImageHeader {
        header: ShmHeader::new(1_000, 0, "lidar0").unwrap(),
        extrinsics: ShmPose {
            rotation: [1.0, 0.0, 0.0, 0.0],
            translation_m: [0.0; 3],
        },
        rows: 8,
        cols: 8,
        ray_model: pinpoint_proto::shm::RAY_MODEL_PINHOLE,
        horizontal_fov_rad: 0.3,
        vertical_fov_rad: 0.3,
        ..Default::default()
    };
    shm.send_range_image(header, &[50.0; 63]).unwrap();
    // A NaN IMU sample, an unknown sensor, and a good one.
    shm.send_imu(
        ShmHeader::new(1_000, 0, "imu0").unwrap(),
        ShmImu {
            angular_rate_rad_s: [0.0, 0.0, f64::NAN],
            specific_force_m_s2: [0.0, 0.0, 1.62],
        },
    )
    .unwrap();
    shm.publish(&{
        let mut f = frames::imu(1_000, 0.0);
        if let Some(v1::sensor_frame::Frame::Imu(i)) = &mut f.frame {
            i.header.as_mut().unwrap().sensor_id = "ghost".into();
        }
        f
    })
    .unwrap();
    shm.publish(&frames::imu(2_000, 0.0)).unwrap();

    let stats = eventually(WAIT, "shm rejections counted", || async {
        let s = pd.stats().await;
        (count(&s["rejectedTotal"]) == 3 && count(&s["acceptedTotal"]) == 1).then_some(s)
    })
    .await;
    assert_eq!(rejected(&stats, "lidar0", "length_mismatch"), 1);
    assert_eq!(rejected(&stats, "imu0", "not_finite"), 1);
    assert_eq!(rejected(&stats, "<unknown>", "unknown_sensor"), 1);
    assert_eq!(count(&sensor_stats(&stats, "imu0")["acceptedShm"]), 1);
    let (status, _) = pd.get("/healthz").await;
    assert_eq!(status, 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_http_requests_get_400_404_503_with_a_reason() {
    let pd = Pinpointd::start("bad-http", &[]);
    for (path, status, needle) in [
        ("/api/v1/hazard", 400, "layer"),
        ("/api/v1/hazard?layer=lava", 400, "lava"),
        (
            "/api/v1/hazard?layer=slope",
            503,
            "no DEM has been fused yet",
        ),
        ("/api/v1/hazard?layer=elevation&stride=x", 400, "stride"),
        ("/api/v1/hazard?layer=elevation&foo=1", 400, "foo"),
        ("/api/v1/hazard?layer=elevation", 503, "LIDAR"),
        ("/api/v1/site", 503, "no DEM has been fused yet"),
        ("/api/v1/site?top_k=-1", 400, "top_k"),
        ("/api/v1/dem?stride=x", 400, "stride"),
        ("/api/v1/dem?foo=1", 400, "foo"),
        ("/api/v1/dem", 503, "LIDAR"),
        ("/api/v2/nothing", 404, "no such endpoint"),
    ] {
        let (got, body) = pd.get(path).await;
        assert_eq!(got, status, "{path}: {body}");
        let reason = body["reason"].as_str().unwrap_or_default();
        assert!(reason.contains(needle), "{path}: {body}");
    }
}
