//! Validated sensor frames in domain types.
//!
//! Values of these types have passed `pinpoint_proto::convert`: every float is finite, every
//! direction is a unit vector, every slice has the length its shape says. Code that consumes
//! them need not check again.

use nalgebra::{Isometry3, Point3, UnitQuaternion, UnitVector3, Vector3};

use crate::sensor::{SensorId, SensorKind};

/// Identifies one measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameHeader {
    /// Mission time of the measurement, ns.
    pub t_ns: u64,
    pub sensor_id: SensorId,
    pub seq: u64,
}

/// A validated frame from one sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub header: FrameHeader,
    pub payload: Payload,
}

impl Frame {
    pub fn kind(&self) -> SensorKind {
        self.payload.kind()
    }
}

/// The measurement itself.
#[derive(Debug, Clone, PartialEq)]
pub enum Payload {
    Imu(ImuSample),
    Doppler(DopplerEpoch),
    Altimeter(AltimeterRange),
    StarTracker(StarTrackerFix),
    SunSensor(SunSighting),
    Lidar(LidarScan),
    Camera(CameraImage),
    NavFix(NavFix),
}

impl Payload {
    pub fn kind(&self) -> SensorKind {
        match self {
            Payload::Imu(_) => SensorKind::Imu,
            Payload::Doppler(_) => SensorKind::Doppler,
            Payload::Altimeter(_) => SensorKind::Altimeter,
            Payload::StarTracker(_) => SensorKind::StarTracker,
            Payload::SunSensor(_) => SensorKind::SunSensor,
            Payload::Lidar(_) => SensorKind::Lidar,
            Payload::Camera(_) => SensorKind::Camera,
            Payload::NavFix(_) => SensorKind::NavFix,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ImuSample {
    pub angular_rate_body_rad_s: Vector3<f64>,
    pub specific_force_body_m_s2: Vector3<f64>,
}

/// Most beams one Doppler frame may carry.
pub const MAX_DOPPLER_BEAMS: usize = 8;

#[derive(Debug, Clone, PartialEq)]
pub struct DopplerBeam {
    pub direction_body: UnitVector3<f64>,
    pub carrier_hz: f64,
    pub doppler_shift_hz: f64,
    /// In [0, 1].
    pub quality: f32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct DopplerEpoch {
    /// 1 to [`MAX_DOPPLER_BEAMS`] beams.
    pub beams: Vec<DopplerBeam>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct AltimeterRange {
    pub time_of_flight_s: f64,
    pub beam_direction_body: UnitVector3<f64>,
}

impl AltimeterRange {
    /// Slant range along the beam, R = c * dt / 2.
    pub fn slant_range_m(&self) -> f64 {
        crate::SPEED_OF_LIGHT_M_S * self.time_of_flight_s / 2.0
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct StarTrackerFix {
    /// body -> map.
    pub attitude: UnitQuaternion<f64>,
    pub sigma_rad: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SunSighting {
    pub sun_direction_body: UnitVector3<f64>,
}

/// How a range image's rays leave the sensor (sensor frame: x right, y down, z boresight).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RayModel {
    Pinhole {
        horizontal_fov_rad: f64,
        vertical_fov_rad: f64,
    },
}

impl RayModel {
    /// The unit ray through pixel (row, col) of a rows x cols image.
    pub fn ray(&self, row: usize, col: usize, rows: usize, cols: usize) -> Vector3<f64> {
        match *self {
            RayModel::Pinhole {
                horizontal_fov_rad,
                vertical_fov_rad,
            } => {
                let fx = (cols as f64 / 2.0) / (horizontal_fov_rad / 2.0).tan();
                let fy = (rows as f64 / 2.0) / (vertical_fov_rad / 2.0).tan();
                let x = (col as f64 + 0.5 - cols as f64 / 2.0) / fx;
                let y = (row as f64 + 0.5 - rows as f64 / 2.0) / fy;
                Vector3::new(x, y, 1.0).normalize()
            }
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum LidarData {
    /// Points in the sensor frame.
    Points(Vec<Point3<f32>>),
    /// Row-major ranges along the rays of `ray_model`; 0 means no return.
    RangeImage {
        rows: usize,
        cols: usize,
        ranges_m: Vec<f32>,
        ray_model: RayModel,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct LidarScan {
    /// body <- sensor.
    pub extrinsics: Isometry3<f64>,
    pub data: LidarData,
}

impl LidarScan {
    /// The returns as points in the sensor frame (range images are turned into points; rays
    /// with no return are left out).
    pub fn points_sensor(&self) -> Vec<Point3<f64>> {
        match &self.data {
            LidarData::Points(points) => points.iter().map(|p| p.cast::<f64>()).collect(),
            LidarData::RangeImage {
                rows,
                cols,
                ranges_m,
                ray_model,
            } => {
                let mut out = Vec::with_capacity(ranges_m.len());
                for (i, &range) in ranges_m.iter().enumerate() {
                    if range > 0.0 {
                        let ray = ray_model.ray(i / cols, i % cols, *rows, *cols);
                        out.push(Point3::from(ray * f64::from(range)));
                    }
                }
                out
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraIntrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Pixels {
    Gray8(Vec<u8>),
    Gray16(Vec<u16>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct CameraImage {
    pub width: usize,
    pub height: usize,
    /// width * height pixels, row-major.
    pub pixels: Pixels,
    pub intrinsics: CameraIntrinsics,
    /// body <- camera.
    pub extrinsics: Isometry3<f64>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct NavFix {
    pub position_map_m: Vector3<f64>,
    pub sigma_m: Vector3<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pinhole_centre_ray_is_boresight_and_edges_span_the_fov() {
        let model = RayModel::Pinhole {
            horizontal_fov_rad: 0.5,
            vertical_fov_rad: 0.5,
        };
        // Even grid: the four central pixels straddle the boresight symmetrically.
        let a = model.ray(63, 63, 128, 128);
        let b = model.ray(64, 64, 128, 128);
        assert!((a.x + b.x).abs() < 1e-12 && (a.y + b.y).abs() < 1e-12);
        // The outer edge of the outermost pixel is at half the fov.
        let edge = model.ray(64, 127, 128, 128);
        let half_pixel = 0.5 / 128.0 * 0.5;
        let angle = edge.x.atan2(edge.z);
        assert!((angle - (0.25 - half_pixel)).abs() < 2e-3, "{angle}");
    }

    #[test]
    fn range_image_skips_no_return_rays() {
        let scan = LidarScan {
            extrinsics: Isometry3::identity(),
            data: LidarData::RangeImage {
                rows: 2,
                cols: 2,
                ranges_m: vec![10.0, 0.0, 20.0, 0.0],
                ray_model: RayModel::Pinhole {
                    horizontal_fov_rad: 0.2,
                    vertical_fov_rad: 0.2,
                },
            },
        };
        let points = scan.points_sensor();
        assert_eq!(points.len(), 2);
        assert!((points[0].coords.norm() - 10.0).abs() < 1e-9);
        assert!((points[1].coords.norm() - 20.0).abs() < 1e-9);
    }
}
