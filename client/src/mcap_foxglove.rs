//! Foxglove-schema channels in a Pinpoint MCAP recording, so that Foxglove and Lichtblick show
//! the camera, the LIDAR returns, the lander's pose and the maps without a Pinpoint plugin.
//!
//! `pinpointd --record` writes these beside the `/pinpoint/v1/...` channels (which stay the
//! recording's content of record: replay reads only those, and [`crate::mcap_log::read_frames`]
//! skips the channels here). Every message is protobuf-encoded with the schema the `foxglove`
//! crate ships (schema encoding and message encoding `protobuf`), logged at the mission time of
//! what it shows, like the Pinpoint channels.
//!
//! | topic | schema | from |
//! |---|---|---|
//! | `/foxglove/camera/<id>` | `foxglove.RawImage` (`mono8` / `mono16`, frame `<id>`) | each camera frame |
//! | `/foxglove/camera/<id>/calibration` | `foxglove.CameraCalibration` (pinhole, no distortion) | each camera frame |
//! | `/foxglove/lidar/<id>` | `foxglove.PointCloud` (`x`, `y`, `z` float32, frame `<id>`) | each LIDAR frame; range images are turned into points (rays with no return left out) |
//! | `/foxglove/tf` | `foxglove.FrameTransforms` | `map` → `body` from each recorded lander state (when both position and attitude are available); `body` → `<id>` from each camera and LIDAR frame's extrinsics |
//! | `/foxglove/dem` | `foxglove.Grid`, frame `map`, field `elevation` (float32, m, NaN unknown) | each new fused DEM |
//! | `/foxglove/hazard` | `foxglove.Grid`, frame `map`, fields `safety` (float32, NaN unknown), `hazard` and `safe` (uint8 0/1) | each new hazard assessment |
//!
//! Frames: `map` is the ENU map frame; `body` the lander body; each camera and LIDAR sensor
//! frame is named by its sensor id (x right, y down, z along the boresight, as Foxglove expects
//! of a camera). Pinpoint grids have row 0 at the north edge; Foxglove grids grow toward +y
//! (north) from the corner at `pose`, so the rows are written south first and the pose is the
//! south-west corner. The other sensors (IMU, Doppler, altimeter, star tracker, sun sensor,
//! navigation fix) have no Foxglove counterpart and are only on their Pinpoint channels.

use nalgebra::Isometry3;
use pinpoint_core::frame::{CameraImage, Frame, LidarData, LidarScan, Payload, Pixels};
use pinpoint_core::hazard::HazardLayers;
use pinpoint_core::state::LanderState;
use pinpoint_core::terrain::GridGeometry;
use pinpoint_core::terrain::cell_mean::Dem;

use foxglove::bytes::Bytes;
/// The Foxglove message types (re-exported, so readers can decode the channels; the crate's
/// older name for this module, `foxglove::schemas`, is deprecated in 0.30).
pub use foxglove::messages;
use messages::packed_element_field::NumericType;
use messages::{
    CameraCalibration, FrameTransform, FrameTransforms, Grid, PackedElementField, PointCloud, Pose,
    Quaternion, RawImage, Timestamp, Vector2, Vector3,
};

use crate::mcap_log::{McapLog, McapLogError};

/// The map (ENU) frame id.
pub const MAP_FRAME: &str = "map";
/// The lander body frame id.
pub const BODY_FRAME: &str = "body";
/// The transforms' topic.
pub const TF_TOPIC: &str = "/foxglove/tf";
/// The fused DEM's topic.
pub const DEM_TOPIC: &str = "/foxglove/dem";
/// The hazard layers' topic.
pub const HAZARD_TOPIC: &str = "/foxglove/hazard";

/// The topic of a camera's images.
pub fn camera_topic(sensor_id: &str) -> String {
    format!("/foxglove/camera/{sensor_id}")
}

/// The topic of a camera's calibration.
pub fn calibration_topic(sensor_id: &str) -> String {
    format!("/foxglove/camera/{sensor_id}/calibration")
}

/// The topic of a LIDAR's point clouds.
pub fn lidar_topic(sensor_id: &str) -> String {
    format!("/foxglove/lidar/{sensor_id}")
}

/// Mission time as a Foxglove timestamp (saturated past `u32::MAX` seconds).
pub fn timestamp(t_ns: u64) -> Timestamp {
    let sec = u32::try_from(t_ns / 1_000_000_000).unwrap_or(u32::MAX);
    // The remainder is below 1e9, so it fits and needs no normalising.
    let nsec = u32::try_from(t_ns % 1_000_000_000).unwrap_or(0);
    Timestamp::new_checked(sec, nsec).unwrap_or(Timestamp::MAX)
}

fn u32_of(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

/// A camera frame as a `mono8` or `mono16` (little-endian) image in the camera's frame.
pub fn raw_image(t_ns: u64, sensor_id: &str, image: &CameraImage) -> RawImage {
    let (encoding, bytes_per_pixel, data) = match &image.pixels {
        Pixels::Gray8(p) => ("mono8", 1, p.clone()),
        Pixels::Gray16(p) => (
            "mono16",
            2,
            p.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ),
    };
    RawImage {
        timestamp: Some(timestamp(t_ns)),
        frame_id: sensor_id.to_owned(),
        width: u32_of(image.width),
        height: u32_of(image.height),
        encoding: encoding.to_owned(),
        step: u32_of(image.width * bytes_per_pixel),
        data: Bytes::from(data),
    }
}

/// A camera's pinhole calibration (no distortion), so the 3D panel can place its images.
pub fn camera_calibration(t_ns: u64, sensor_id: &str, image: &CameraImage) -> CameraCalibration {
    let k = image.intrinsics;
    CameraCalibration {
        timestamp: Some(timestamp(t_ns)),
        frame_id: sensor_id.to_owned(),
        width: u32_of(image.width),
        height: u32_of(image.height),
        distortion_model: "plumb_bob".to_owned(),
        d: vec![0.0; 5],
        k: vec![k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

fn field(name: &str, offset: u32, kind: NumericType) -> PackedElementField {
    PackedElementField {
        name: name.to_owned(),
        offset,
        r#type: kind as i32,
    }
}

fn identity_pose() -> Pose {
    Pose {
        position: Some(Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

/// A LIDAR frame's returns as `x`, `y`, `z` float32 points in the sensor's frame (a range
/// image's rays with no return are left out).
pub fn point_cloud(t_ns: u64, sensor_id: &str, scan: &LidarScan) -> PointCloud {
    let mut data = Vec::new();
    match &scan.data {
        LidarData::Points(points) => {
            data.reserve(points.len() * 12);
            for p in points {
                for v in [p.x, p.y, p.z] {
                    data.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        LidarData::RangeImage { .. } => {
            let points = scan.points_sensor();
            data.reserve(points.len() * 12);
            for p in points {
                for v in [p.x, p.y, p.z] {
                    data.extend_from_slice(&(v as f32).to_le_bytes());
                }
            }
        }
    }
    PointCloud {
        timestamp: Some(timestamp(t_ns)),
        frame_id: sensor_id.to_owned(),
        pose: Some(identity_pose()),
        point_stride: 12,
        fields: vec![
            field("x", 0, NumericType::Float32),
            field("y", 4, NumericType::Float32),
            field("z", 8, NumericType::Float32),
        ],
        data: Bytes::from(data),
    }
}

/// The transform `parent <- child` (the child frame's pose in the parent frame).
pub fn transform(t_ns: u64, parent: &str, child: &str, pose: &Isometry3<f64>) -> FrameTransform {
    let t = pose.translation.vector;
    let q = pose.rotation;
    FrameTransform {
        timestamp: Some(timestamp(t_ns)),
        parent_frame_id: parent.to_owned(),
        child_frame_id: child.to_owned(),
        translation: Some(Vector3 {
            x: t.x,
            y: t.y,
            z: t.z,
        }),
        rotation: Some(Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }),
    }
}

/// `map` -> `body` at the state's time, or None while its position or attitude is unavailable.
pub fn body_in_map(state: &LanderState) -> Option<FrameTransform> {
    let position = state.position_map_m.as_ref().ok()?.value;
    let attitude = state.attitude.as_ref().ok()?.attitude;
    let pose = Isometry3::from_parts(position.into(), attitude);
    Some(transform(state.t_ns, MAP_FRAME, BODY_FRAME, &pose))
}

/// One field of a grid: its name and its values, row-major in Pinpoint's order (row 0 north).
#[derive(Debug, Clone, Copy)]
pub enum GridField<'a> {
    F32(&'a str, &'a [f32]),
    U8(&'a str, &'a [u8]),
}

impl GridField<'_> {
    fn len(&self) -> usize {
        match self {
            GridField::F32(_, v) => v.len(),
            GridField::U8(_, v) => v.len(),
        }
    }

    fn size(&self) -> u32 {
        match self {
            GridField::F32(..) => 4,
            GridField::U8(..) => 1,
        }
    }
}

/// A map-frame grid with `fields` interleaved per cell, or None when a field's length is not
/// the geometry's cell count.
pub fn grid(t_ns: u64, geometry: &GridGeometry, fields: &[GridField<'_>]) -> Option<Grid> {
    let (rows, cols) = (geometry.rows, geometry.cols);
    if fields.iter().any(|f| f.len() != rows * cols) {
        return None;
    }
    let mut packed = Vec::with_capacity(fields.len());
    let mut cell_stride = 0;
    for f in fields {
        let (name, kind) = match f {
            GridField::F32(name, _) => (*name, NumericType::Float32),
            GridField::U8(name, _) => (*name, NumericType::Uint8),
        };
        packed.push(field(name, cell_stride, kind));
        cell_stride += f.size();
    }
    let mut data = Vec::with_capacity(rows * cols * cell_stride as usize);
    // Foxglove's row 0 is the south edge (y grows north): Pinpoint's last row.
    for row in (0..rows).rev() {
        for col in 0..cols {
            let i = row * cols + col;
            for f in fields {
                match f {
                    GridField::F32(_, v) => {
                        let x = v.get(i).copied().unwrap_or(f32::NAN);
                        data.extend_from_slice(&x.to_le_bytes());
                    }
                    GridField::U8(_, v) => data.push(v.get(i).copied().unwrap_or(0)),
                }
            }
        }
    }
    let cell = geometry.cell_size_m;
    Some(Grid {
        timestamp: Some(timestamp(t_ns)),
        frame_id: MAP_FRAME.to_owned(),
        pose: Some(Pose {
            position: Some(Vector3 {
                x: geometry.origin_east_m,
                y: geometry.origin_north_m - rows as f64 * cell,
                z: 0.0,
            }),
            orientation: Some(Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        column_count: u32_of(cols),
        cell_size: Some(Vector2 { x: cell, y: cell }),
        row_stride: u32_of(cols).saturating_mul(cell_stride),
        cell_stride,
        fields: packed,
        data: Bytes::from(data),
    })
}

/// The fused DEM: field `elevation` (m, NaN where unknown) at the DEM's newest frame time.
pub fn dem_grid(dem: &Dem) -> Option<Grid> {
    grid(
        dem.t_ns,
        &dem.geometry,
        &[GridField::F32("elevation", &dem.elevation_m)],
    )
}

/// The hazard layers: `safety`, `hazard` and `safe` (0/1) at `t_ns` (6 bytes a cell: the other
/// layers are left out to keep recordings small).
pub fn hazard_grid(t_ns: u64, layers: &HazardLayers) -> Option<Grid> {
    let mask = |v: &[bool]| v.iter().map(|&b| u8::from(b)).collect::<Vec<u8>>();
    let (hazard, safe) = (mask(&layers.hazard), mask(&layers.safe));
    grid(
        t_ns,
        &layers.geometry,
        &[
            GridField::F32("safety", &layers.safety),
            GridField::U8("hazard", &hazard),
            GridField::U8("safe", &safe),
        ],
    )
}

/// Writes the Foxglove messages of one accepted frame: a camera's image, calibration and
/// `body` -> camera transform; a LIDAR's point cloud and `body` -> LIDAR transform. Other kinds
/// write nothing.
pub fn write_frame<W: std::io::Write + std::io::Seek>(
    log: &mut McapLog<W>,
    frame: &Frame,
) -> Result<(), McapLogError> {
    let t_ns = frame.header.t_ns;
    let id = frame.header.sensor_id.as_str();
    let extrinsics = match &frame.payload {
        Payload::Camera(image) => {
            log.write_foxglove(&camera_topic(id), &raw_image(t_ns, id, image), t_ns)?;
            log.write_foxglove(
                &calibration_topic(id),
                &camera_calibration(t_ns, id, image),
                t_ns,
            )?;
            &image.extrinsics
        }
        Payload::Lidar(scan) => {
            log.write_foxglove(&lidar_topic(id), &point_cloud(t_ns, id, scan), t_ns)?;
            &scan.extrinsics
        }
        _ => return Ok(()),
    };
    let tf = FrameTransforms {
        transforms: vec![transform(t_ns, BODY_FRAME, id, extrinsics)],
    };
    log.write_foxglove(TF_TOPIC, &tf, t_ns)
}

/// Writes `map` -> `body` of a lander state (nothing while its pose is unavailable).
pub fn write_state<W: std::io::Write + std::io::Seek>(
    log: &mut McapLog<W>,
    state: &LanderState,
) -> Result<(), McapLogError> {
    match body_in_map(state) {
        Some(tf) => log.write_foxglove(
            TF_TOPIC,
            &FrameTransforms {
                transforms: vec![tf],
            },
            state.t_ns,
        ),
        None => Ok(()),
    }
}

/// Writes a fused DEM on [`DEM_TOPIC`].
pub fn write_dem<W: std::io::Write + std::io::Seek>(
    log: &mut McapLog<W>,
    dem: &Dem,
) -> Result<(), McapLogError> {
    match dem_grid(dem) {
        Some(g) => log.write_foxglove(DEM_TOPIC, &g, dem.t_ns),
        None => Ok(()),
    }
}

/// Writes a hazard assessment's layers on [`HAZARD_TOPIC`].
pub fn write_hazard<W: std::io::Write + std::io::Seek>(
    log: &mut McapLog<W>,
    t_ns: u64,
    layers: &HazardLayers,
) -> Result<(), McapLogError> {
    match hazard_grid(t_ns, layers) {
        Some(g) => log.write_foxglove(HAZARD_TOPIC, &g, t_ns),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use pinpoint_core::frame::{CameraIntrinsics, FrameHeader, RayModel};
    use pinpoint_core::sensor::SensorId;
    use prost::Message as _;

    fn camera(pixels: Pixels) -> CameraImage {
        CameraImage {
            width: 3,
            height: 2,
            pixels,
            intrinsics: CameraIntrinsics {
                fx: 100.0,
                fy: 101.0,
                cx: 1.5,
                cy: 1.0,
            },
            extrinsics: Isometry3::identity(),
        }
    }

    #[test]
    fn timestamps_split_mission_time() {
        let t = timestamp(12_345_678_901);
        assert_eq!((t.sec(), t.nsec()), (12, 345_678_901));
        assert_eq!(timestamp(u64::MAX).sec(), u32::MAX);
    }

    #[test]
    fn images_keep_their_bit_depth() {
        let img = raw_image(5, "cam0", &camera(Pixels::Gray8(vec![1, 2, 3, 4, 5, 6])));
        assert_eq!((img.width, img.height, img.step), (3, 2, 3));
        assert_eq!(img.encoding, "mono8");
        assert_eq!(img.frame_id, "cam0");
        assert_eq!(img.data.as_ref(), [1, 2, 3, 4, 5, 6]);
        let img = raw_image(
            5,
            "cam0",
            &camera(Pixels::Gray16(vec![0x0102, 2, 3, 4, 5, 0xff00])),
        );
        assert_eq!((img.encoding.as_str(), img.step), ("mono16", 6));
        assert_eq!(img.data.len(), 12);
        assert_eq!(&img.data[..2], [0x02, 0x01]);
        assert_eq!(&img.data[10..], [0x00, 0xff]);
    }

    #[test]
    fn range_images_become_points_without_the_empty_rays() {
        let scan = LidarScan {
            extrinsics: Isometry3::identity(),
            data: LidarData::RangeImage {
                rows: 1,
                cols: 2,
                ranges_m: vec![10.0, 0.0],
                ray_model: RayModel::Pinhole {
                    horizontal_fov_rad: 0.2,
                    vertical_fov_rad: 0.1,
                },
            },
        };
        let cloud = point_cloud(1, "lidar0", &scan);
        assert_eq!(cloud.data.len(), 12);
        let z = f32::from_le_bytes([cloud.data[8], cloud.data[9], cloud.data[10], cloud.data[11]]);
        assert!(z > 9.9 && z < 10.0, "{z}");
    }

    #[test]
    fn grids_are_written_south_row_first_from_the_south_west_corner() {
        let geometry = GridGeometry {
            origin_east_m: 100.0,
            origin_north_m: 50.0,
            cell_size_m: 2.0,
            rows: 2,
            cols: 3,
        };
        // Row 0 (north): 0 1 2; row 1 (south): 3 4 5.
        let values = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let mask = [0, 0, 0, 1, 1, 1];
        let g = grid(
            7,
            &geometry,
            &[GridField::F32("v", &values), GridField::U8("m", &mask)],
        )
        .unwrap();
        assert_eq!((g.column_count, g.cell_stride, g.row_stride), (3, 5, 15));
        let p = g.pose.unwrap().position.unwrap();
        assert_eq!((p.x, p.y), (100.0, 46.0));
        assert_eq!(g.fields[1].offset, 4);
        let cell = |i: usize| {
            let b = &g.data[i * 5..i * 5 + 5];
            (f32::from_le_bytes([b[0], b[1], b[2], b[3]]), b[4])
        };
        assert_eq!(cell(0), (3.0, 1));
        assert_eq!(cell(5), (2.0, 0));
        assert!(grid(7, &geometry, &[GridField::F32("v", &values[..5])]).is_none());
    }

    #[test]
    fn frames_write_their_schemas_and_decode_back() {
        let mut log = McapLog::new(std::io::Cursor::new(Vec::new())).unwrap();
        let extrinsics = Isometry3::from_parts(
            Translation3::new(0.5, 0.0, -1.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3),
        );
        let mut image = camera(Pixels::Gray8(vec![0; 6]));
        image.extrinsics = extrinsics;
        let frame = Frame {
            header: FrameHeader {
                t_ns: 2_000_000_000,
                sensor_id: SensorId::new("cam0").unwrap(),
                seq: 1,
            },
            payload: Payload::Camera(image),
        };
        write_frame(&mut log, &frame).unwrap();
        let bytes = log.finish().unwrap().into_inner();
        let messages: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        let names: Vec<(&str, &str)> = messages
            .iter()
            .map(|m| {
                (
                    m.channel.topic.as_str(),
                    m.channel.schema.as_ref().unwrap().name.as_str(),
                )
            })
            .collect();
        assert_eq!(
            names,
            [
                ("/foxglove/camera/cam0", "foxglove.RawImage"),
                (
                    "/foxglove/camera/cam0/calibration",
                    "foxglove.CameraCalibration"
                ),
                ("/foxglove/tf", "foxglove.FrameTransforms"),
            ]
        );
        for m in &messages {
            assert_eq!(m.channel.message_encoding, "protobuf");
            assert_eq!(m.channel.schema.as_ref().unwrap().encoding, "protobuf");
            assert_eq!(m.log_time, 2_000_000_000);
        }
        let tf = FrameTransforms::decode(messages[2].data.as_ref()).unwrap();
        let t = &tf.transforms[0];
        assert_eq!(
            (t.parent_frame_id.as_str(), t.child_frame_id.as_str()),
            ("body", "cam0")
        );
        assert_eq!(t.translation.unwrap().x, 0.5);
        assert!((t.rotation.unwrap().z - (0.15f64).sin()).abs() < 1e-12);
        // Not sensor frames.
        assert!(crate::mcap_log::read_frames(&bytes).unwrap().is_empty());
    }
}
