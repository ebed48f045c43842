//! `pinpointd --record` also writes Foxglove-schema channels (see
//! `pinpoint_client::mcap_foxglove`), so the recording opens in Foxglove or Lichtblick: a short
//! simulated descent is recorded, and the file is read back with the mcap crate.

#![allow(clippy::panic, clippy::indexing_slicing, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::process::Command;
use std::time::{Duration, Instant};

use pinpoint_client::PerceptionClient;
use pinpoint_client::mcap_foxglove::messages::{
    FrameTransforms, Grid, PointCloud, RawImage, packed_element_field::NumericType,
};
use pinpoint_e2e::{Pinpointd, binary};
use pinpoint_proto::v1;
use pinpoint_proto::v1::sensor_frame::Frame as Wire;
use prost::Message as _;

/// A channel's schema name and encodings, and its messages (log time, data).
#[derive(Debug, Default)]
struct Channel {
    schema: String,
    schema_encoding: String,
    message_encoding: String,
    schema_bytes: usize,
    messages: Vec<(u64, Vec<u8>)>,
}

fn channels(bytes: &[u8]) -> BTreeMap<String, Channel> {
    let mut out: BTreeMap<String, Channel> = BTreeMap::new();
    for m in mcap::MessageStream::new(bytes).unwrap() {
        let m = m.unwrap();
        let c = out.entry(m.channel.topic.clone()).or_default();
        let schema = m.channel.schema.as_ref().unwrap();
        c.schema.clone_from(&schema.name);
        c.schema_encoding.clone_from(&schema.encoding);
        c.schema_bytes = schema.data.len();
        c.message_encoding.clone_from(&m.channel.message_encoding);
        c.messages.push((m.log_time, m.data.to_vec()));
    }
    out
}

fn f32_at(data: &[u8], offset: usize) -> f32 {
    f32::from_le_bytes(data[offset..offset + 4].try_into().unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recording_has_foxglove_image_cloud_tf_and_grid_channels() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec.mcap");
    let mut pd = Pinpointd::start("rec-foxglove", &["--record", rec.to_str().unwrap()]);
    let out = Command::new(binary("pinpoint"))
        .args([
            "simulate",
            "--via",
            "grpc",
            "--server",
            &pd.grpc_url(),
            "--fast",
            "--duration-s",
            "10",
            "--seed",
            "3",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // Wait for a fused DEM and, if it comes, a hazard assessment, so both are recorded.
    let mut client = PerceptionClient::connect(&pd.grpc_url()).await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let dem = client.dem(Default::default()).await.is_ok();
        let hazard = client
            .hazard_map(v1::GetHazardMapRequest {
                stride: 64,
                ..Default::default()
            })
            .await
            .is_ok();
        if dem && hazard {
            break;
        }
        if Instant::now() > deadline {
            assert!(dem, "no DEM was fused in 60 s");
            break;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    // A fusion period more, so the newest snapshot (with its DEM) reaches the recorder.
    tokio::time::sleep(Duration::from_millis(1_500)).await;
    assert!(
        pd.terminate(Duration::from_secs(20))
            .is_some_and(|s| s.success())
    );

    let bytes = std::fs::read(&rec).unwrap();
    let channels = channels(&bytes);
    let mut pinpoint_bytes = 0;
    let mut foxglove_bytes = 0;
    for (topic, c) in &channels {
        let n: usize = c.messages.iter().map(|(_, d)| d.len()).sum();
        eprintln!(
            "{topic}: {} ({}), {} messages, {n} bytes",
            c.schema,
            c.message_encoding,
            c.messages.len()
        );
        if topic.starts_with("/foxglove/") {
            foxglove_bytes += n;
        } else {
            pinpoint_bytes += n;
        }
    }
    eprintln!(
        "file {} bytes: message data {pinpoint_bytes} bytes on /pinpoint/v1/*, {foxglove_bytes} bytes on /foxglove/*",
        bytes.len()
    );

    let get = |topic: &str, schema: &str| {
        let c = channels
            .get(topic)
            .unwrap_or_else(|| panic!("no {topic}: {:?}", channels.keys().collect::<Vec<_>>()));
        assert_eq!(c.schema, schema, "{topic}");
        assert_eq!(c.schema_encoding, "protobuf", "{topic}");
        assert_eq!(c.message_encoding, "protobuf", "{topic}");
        assert!(c.schema_bytes > 0, "{topic}: empty schema data");
        assert!(!c.messages.is_empty(), "{topic}");
        c
    };

    // The sensor frames, as replay reads them, to compare against.
    let frames = pinpoint_client::mcap_log::read_frames(&bytes).unwrap();
    let camera = frames
        .iter()
        .find_map(|f| match &f.frame {
            Some(Wire::Camera(c)) => Some(c.clone()),
            _ => None,
        })
        .expect("the descent has camera frames");
    let cam_id = camera.header.as_ref().unwrap().sensor_id.clone();
    let cameras = frames
        .iter()
        .filter(|f| matches!(f.frame, Some(Wire::Camera(_))))
        .count();

    // Camera: one image per camera frame, the camera's size and bit depth.
    let images = get(&format!("/foxglove/camera/{cam_id}"), "foxglove.RawImage");
    assert_eq!(images.messages.len(), cameras);
    let (t, data) = &images.messages[0];
    let image = RawImage::decode(data.as_slice()).unwrap();
    assert_eq!((image.width, image.height), (camera.width, camera.height));
    let bpp = camera.bit_depth / 8;
    assert_eq!(
        image.encoding,
        if bpp == 1 { "mono8" } else { "mono16" },
        "bit depth {}",
        camera.bit_depth
    );
    assert_eq!(image.step, camera.width * bpp);
    assert_eq!(image.data.len(), (image.step * image.height) as usize);
    assert_eq!(image.frame_id, cam_id);
    assert_eq!(image.data.as_ref(), camera.pixels.as_slice());
    assert_eq!(*t, camera.header.as_ref().unwrap().t_ns);
    let ts = image.timestamp.unwrap();
    assert_eq!(ts.total_nanos(), *t);
    get(
        &format!("/foxglove/camera/{cam_id}/calibration"),
        "foxglove.CameraCalibration",
    );

    // LIDAR: one cloud per frame, x y z float32, with points.
    let lidar = frames
        .iter()
        .find_map(|f| match &f.frame {
            Some(Wire::Lidar(l)) => Some(l.clone()),
            _ => None,
        })
        .expect("the descent has LIDAR frames");
    let lidar_id = lidar.header.as_ref().unwrap().sensor_id.clone();
    let lidars = frames
        .iter()
        .filter(|f| match &f.frame {
            Some(Wire::Lidar(l)) => l.header.as_ref().unwrap().sensor_id == lidar_id,
            _ => false,
        })
        .count();
    let clouds = get(
        &format!("/foxglove/lidar/{lidar_id}"),
        "foxglove.PointCloud",
    );
    assert_eq!(clouds.messages.len(), lidars);
    let cloud = PointCloud::decode(clouds.messages[0].1.as_slice()).unwrap();
    assert_eq!(cloud.frame_id, lidar_id);
    assert_eq!(cloud.point_stride, 12);
    let names: Vec<(&str, u32, i32)> = cloud
        .fields
        .iter()
        .map(|f| (f.name.as_str(), f.offset, f.r#type))
        .collect();
    let f32_type = NumericType::Float32 as i32;
    assert_eq!(
        names,
        [("x", 0, f32_type), ("y", 4, f32_type), ("z", 8, f32_type)]
    );
    assert_eq!(cloud.data.len() % 12, 0);
    if let Some(v1::lidar_frame::Data::Points(p)) = &lidar.data {
        assert_eq!(cloud.data.len() / 12, p.xyz_m.len() / 3);
        if !p.xyz_m.is_empty() {
            assert_eq!(f32_at(&cloud.data, 8), p.xyz_m[2]);
        }
    }
    let points: usize = clouds
        .messages
        .iter()
        .map(|(_, d)| PointCloud::decode(d.as_slice()).unwrap().data.len() / 12)
        .sum();
    assert!(points > 0, "no LIDAR point in any cloud");

    // Transforms: map -> body from the states, body -> each sensor from the frames.
    let tf = get("/foxglove/tf", "foxglove.FrameTransforms");
    let mut pairs = std::collections::BTreeSet::new();
    let mut body_z = f64::NEG_INFINITY;
    for (t, data) in &tf.messages {
        for tr in FrameTransforms::decode(data.as_slice()).unwrap().transforms {
            assert_eq!(tr.timestamp.unwrap().total_nanos(), *t);
            let q = tr.rotation.unwrap();
            let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
            assert!((norm - 1.0).abs() < 1e-6, "{q:?}");
            if tr.child_frame_id == "body" {
                body_z = body_z.max(tr.translation.unwrap().z);
            }
            pairs.insert((tr.parent_frame_id, tr.child_frame_id));
        }
    }
    for (parent, child) in [("map", "body"), ("body", &*cam_id), ("body", &*lidar_id)] {
        assert!(
            pairs.contains(&(parent.to_owned(), child.to_owned())),
            "{parent} -> {child} missing: {pairs:?}"
        );
    }
    // The lander starts high above the map's origin plane.
    assert!(body_z > 100.0, "{body_z}");

    // The fused DEM as a grid in the map frame, with an elevation field and some known cells.
    let dems = get("/foxglove/dem", "foxglove.Grid");
    let (_, data) = dems.messages.last().unwrap();
    let grid = Grid::decode(data.as_slice()).unwrap();
    assert_eq!(grid.frame_id, "map");
    let cell = grid.cell_size.unwrap();
    assert!(cell.x > 0.0 && cell.x == cell.y, "{cell:?}");
    assert!(grid.column_count > 0);
    assert_eq!(grid.cell_stride, 4);
    assert_eq!(grid.row_stride, grid.column_count * 4);
    assert_eq!(grid.fields[0].name, "elevation");
    assert_eq!(grid.fields[0].r#type, f32_type);
    assert_eq!(grid.data.len() % grid.row_stride as usize, 0);
    let cells = grid.data.len() / 4;
    let known = (0..cells)
        .filter(|&i| f32_at(&grid.data, i * 4).is_finite())
        .count();
    assert!(known > 0, "no known cell in the recorded DEM");
    eprintln!(
        "DEM grid {} x {} cells of {} m, {known} known",
        grid.column_count,
        grid.data.len() / grid.row_stride as usize,
        cell.x
    );

    // The hazard layers come with the assessments, as the sites do (at most one grid a
    // second of mission time).
    let sites = channels
        .get("/pinpoint/v1/sites")
        .map_or(0, |c| c.messages.len());
    let hazard = channels
        .get("/foxglove/hazard")
        .map_or(0, |c| c.messages.len());
    assert!(
        hazard <= sites && (sites == 0) == (hazard == 0),
        "{sites} sites messages, {hazard} hazard grids"
    );
    if sites > 0 {
        let h = get("/foxglove/hazard", "foxglove.Grid");
        let grid = Grid::decode(h.messages[0].1.as_slice()).unwrap();
        let names: Vec<(&str, u32)> = grid
            .fields
            .iter()
            .map(|f| (f.name.as_str(), f.offset))
            .collect();
        assert_eq!(names, [("safety", 0), ("hazard", 4), ("safe", 5)]);
        assert_eq!(grid.cell_stride, 6);
        assert_eq!(grid.frame_id, "map");
        assert!(grid.cell_size.unwrap().x > 0.0);
        let cells = grid.data.len() / 6;
        let known = (0..cells)
            .filter(|&i| f32_at(&grid.data, i * 6).is_finite())
            .count();
        assert!(known > 0, "no cell with a known safety");
    } else {
        eprintln!("no hazard assessment finished in time; /foxglove/hazard not checked");
    }
}
