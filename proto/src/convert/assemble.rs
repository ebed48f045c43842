//! Checked constructors of each domain frame from plain values.
//!
//! Both transports extract plain numbers from their own encoding and call these, so a frame is
//! held to the same rules whichever way it came. Field names in errors follow the protobuf
//! field paths (`doppler.beams[2].carrier_hz`).

use nalgebra::Point3;

use super::FrameError;
use super::check::{
    finite, in_range, named_on_error, pose, positive, shape_len, unit_quat, unit3, vec3,
};
use pinpoint_core::frame::{
    AltimeterRange, CameraImage, CameraIntrinsics, DopplerBeam, DopplerEpoch, ImuSample, LidarData,
    LidarScan, MAX_DOPPLER_BEAMS, NavFix, Payload, Pixels, RayModel, StarTrackerFix, SunSighting,
};

/// Plausibility limits: values beyond these are sensor faults, not measurements.
pub mod limits {
    pub const MAX_ANGULAR_RATE_RAD_S: f64 = 50.0;
    pub const MAX_SPECIFIC_FORCE_M_S2: f64 = 1_000.0;
    pub const MIN_CARRIER_HZ: f64 = 1e6;
    pub const MAX_CARRIER_HZ: f64 = 1e12;
    /// |shift| / carrier: 2 v / c for v up to 15 km/s.
    pub const MAX_RELATIVE_DOPPLER_SHIFT: f64 = 1e-4;
    /// 1 s round trip is 150 000 km.
    pub const MAX_TIME_OF_FLIGHT_S: f64 = 1.0;
    pub const MAX_ATTITUDE_SIGMA_RAD: f64 = std::f64::consts::PI;
    pub const MAX_POSITION_M: f64 = 1e7;
    pub const MAX_POSITION_SIGMA_M: f64 = 1e6;
    pub const MAX_LIDAR_RANGE_M: f64 = 1e5;
    pub const MAX_LIDAR_POINTS: usize = 4_194_304;
    pub const MAX_IMAGE_SIDE: u64 = 16_384;
    pub const MAX_IMAGE_PIXELS: usize = 67_108_864;
}
use limits::*;

pub fn imu(rate_rad_s: [f64; 3], force_m_s2: [f64; 3]) -> Result<Payload, FrameError> {
    Ok(Payload::Imu(ImuSample {
        angular_rate_body_rad_s: vec3(
            "imu.angular_rate_rad_s",
            rate_rad_s,
            MAX_ANGULAR_RATE_RAD_S,
        )?,
        specific_force_body_m_s2: vec3(
            "imu.specific_force_m_s2",
            force_m_s2,
            MAX_SPECIFIC_FORCE_M_S2,
        )?,
    }))
}

/// One beam as plain values: direction, carrier Hz, shift Hz, quality.
pub type BeamValues = ([f64; 3], f64, f64, f32);

pub fn doppler(beams: impl ExactSizeIterator<Item = BeamValues>) -> Result<Payload, FrameError> {
    let n = beams.len();
    if n == 0 || n > MAX_DOPPLER_BEAMS {
        return Err(FrameError::OutOfRange {
            field: "doppler.beams".into(),
            value: n as f64,
            allowed: format!("1 to {MAX_DOPPLER_BEAMS} beams"),
        });
    }
    let mut out = Vec::with_capacity(n);
    for (i, (direction, carrier_hz, shift_hz, quality)) in beams.enumerate() {
        let f = |name: &str| format!("doppler.beams[{i}].{name}");
        let carrier_hz = in_range(&f("carrier_hz"), carrier_hz, MIN_CARRIER_HZ, MAX_CARRIER_HZ)?;
        let max_shift = carrier_hz * MAX_RELATIVE_DOPPLER_SHIFT;
        out.push(DopplerBeam {
            direction_body: unit3(&f("direction_body"), direction)?,
            carrier_hz,
            doppler_shift_hz: in_range(&f("doppler_shift_hz"), shift_hz, -max_shift, max_shift)?,
            quality: in_range(&f("quality"), f64::from(quality), 0.0, 1.0)? as f32,
        });
    }
    Ok(Payload::Doppler(DopplerEpoch { beams: out }))
}

pub fn altimeter(time_of_flight_s: f64, beam_direction: [f64; 3]) -> Result<Payload, FrameError> {
    Ok(Payload::Altimeter(AltimeterRange {
        time_of_flight_s: positive(
            "altimeter.time_of_flight_s",
            time_of_flight_s,
            MAX_TIME_OF_FLIGHT_S,
        )?,
        beam_direction_body: unit3("altimeter.beam_direction_body", beam_direction)?,
    }))
}

pub fn star_tracker(attitude: [f64; 4], sigma_rad: f64) -> Result<Payload, FrameError> {
    Ok(Payload::StarTracker(StarTrackerFix {
        attitude: unit_quat("star_tracker.attitude", attitude)?,
        sigma_rad: positive("star_tracker.sigma_rad", sigma_rad, MAX_ATTITUDE_SIGMA_RAD)?,
    }))
}

pub fn sun_sensor(direction: [f64; 3]) -> Result<Payload, FrameError> {
    Ok(Payload::SunSensor(SunSighting {
        sun_direction_body: unit3("sun_sensor.sun_direction_body", direction)?,
    }))
}

pub fn nav_fix(position_m: [f64; 3], sigma_m: [f64; 3]) -> Result<Payload, FrameError> {
    let sigma = vec3("nav_fix.sigma_m", sigma_m, f64::MAX)?;
    for (axis, s) in ["x", "y", "z"].iter().zip(sigma.iter()) {
        positive(&format!("nav_fix.sigma_m.{axis}"), *s, MAX_POSITION_SIGMA_M)?;
    }
    Ok(Payload::NavFix(NavFix {
        position_map_m: vec3("nav_fix.position_map_m", position_m, MAX_POSITION_M)?,
        sigma_m: sigma,
    }))
}

/// Extrinsics as plain values: rotation (w, x, y, z) and translation.
pub type PoseValues = ([f64; 4], [f64; 3]);

pub fn lidar_points(extrinsics: PoseValues, xyz_m: &[f32]) -> Result<Payload, FrameError> {
    let extrinsics = pose("lidar.extrinsics", extrinsics.0, extrinsics.1)?;
    if !xyz_m.len().is_multiple_of(3) {
        return Err(FrameError::LengthMismatch {
            field: "lidar.points.xyz_m".into(),
            expected: xyz_m.len() / 3 * 3,
            actual: xyz_m.len(),
            why: "x, y, z triples".into(),
        });
    }
    let n = xyz_m.len() / 3;
    if n > MAX_LIDAR_POINTS {
        return Err(FrameError::OutOfRange {
            field: "lidar.points.xyz_m".into(),
            value: n as f64,
            allowed: format!("at most {MAX_LIDAR_POINTS} points"),
        });
    }
    let mut points = Vec::with_capacity(n);
    for (i, p) in xyz_m.chunks_exact(3).enumerate() {
        if let [x, y, z] = *p {
            let xyz_m = [f64::from(x), f64::from(y), f64::from(z)];
            named_on_error(
                || format!("lidar.points.xyz_m[point {i}]"),
                |field| vec3(field, xyz_m, MAX_LIDAR_RANGE_M),
            )?;
            points.push(Point3::new(x, y, z));
        }
    }
    Ok(Payload::Lidar(LidarScan {
        extrinsics,
        data: LidarData::Points(points),
    }))
}

/// A range image's shape and rays: rows, cols, ray model code, horizontal and vertical fov.
#[derive(Debug, Clone, Copy)]
pub struct RangeImageShape {
    pub rows: u32,
    pub cols: u32,
    /// `RayModelKind` code; 1 = pinhole.
    pub ray_model: i32,
    pub horizontal_fov_rad: f64,
    pub vertical_fov_rad: f64,
}

pub fn lidar_range_image(
    extrinsics: PoseValues,
    shape: RangeImageShape,
    ranges_m: &[f32],
) -> Result<Payload, FrameError> {
    let extrinsics = pose("lidar.extrinsics", extrinsics.0, extrinsics.1)?;
    let n = shape_len(
        "lidar.range_image.rows * cols",
        u64::from(shape.rows),
        u64::from(shape.cols),
        MAX_LIDAR_POINTS,
    )?;
    if ranges_m.len() != n {
        return Err(FrameError::LengthMismatch {
            field: "lidar.range_image.ranges_m".into(),
            expected: n,
            actual: ranges_m.len(),
            why: format!("rows x cols = {} x {}", shape.rows, shape.cols),
        });
    }
    let ray_model = match shape.ray_model {
        1 => RayModel::Pinhole {
            horizontal_fov_rad: positive(
                "lidar.range_image.ray_model.horizontal_fov_rad",
                shape.horizontal_fov_rad,
                3.0,
            )?,
            vertical_fov_rad: positive(
                "lidar.range_image.ray_model.vertical_fov_rad",
                shape.vertical_fov_rad,
                3.0,
            )?,
        },
        other => {
            return Err(FrameError::OutOfRange {
                field: "lidar.range_image.ray_model.kind".into(),
                value: f64::from(other),
                allowed: "RAY_MODEL_KIND_PINHOLE (1)".into(),
            });
        }
    };
    for (i, &r) in ranges_m.iter().enumerate() {
        named_on_error(
            || format!("lidar.range_image.ranges_m[{i}]"),
            |field| in_range(field, f64::from(r), 0.0, MAX_LIDAR_RANGE_M),
        )?;
    }
    Ok(Payload::Lidar(LidarScan {
        extrinsics,
        data: LidarData::RangeImage {
            rows: shape.rows as usize,
            cols: shape.cols as usize,
            ranges_m: ranges_m.to_vec(),
            ray_model,
        },
    }))
}

/// A camera image's shape and optics.
#[derive(Debug, Clone, Copy)]
pub struct CameraShape {
    pub width: u32,
    pub height: u32,
    pub bit_depth: u32,
    /// fx, fy, cx, cy.
    pub intrinsics: [f64; 4],
}

pub fn camera(
    extrinsics: PoseValues,
    shape: CameraShape,
    pixels: &[u8],
) -> Result<Payload, FrameError> {
    let extrinsics = pose("camera.extrinsics", extrinsics.0, extrinsics.1)?;
    for (name, side) in [
        ("camera.width", shape.width),
        ("camera.height", shape.height),
    ] {
        in_range(name, f64::from(side), 1.0, MAX_IMAGE_SIDE as f64)?;
    }
    let n = shape_len(
        "camera.width * height",
        u64::from(shape.width),
        u64::from(shape.height),
        MAX_IMAGE_PIXELS,
    )?;
    let bytes_per_pixel = match shape.bit_depth {
        8 => 1,
        16 => 2,
        other => {
            return Err(FrameError::OutOfRange {
                field: "camera.bit_depth".into(),
                value: f64::from(other),
                allowed: "8 or 16".into(),
            });
        }
    };
    if pixels.len() != n * bytes_per_pixel {
        return Err(FrameError::LengthMismatch {
            field: "camera.pixels".into(),
            expected: n * bytes_per_pixel,
            actual: pixels.len(),
            why: format!(
                "width x height x bytes per pixel = {} x {} x {bytes_per_pixel}",
                shape.width, shape.height
            ),
        });
    }
    let [fx, fy, cx, cy] = shape.intrinsics;
    let intrinsics = CameraIntrinsics {
        fx: positive("camera.intrinsics.fx", fx, 1e7)?,
        fy: positive("camera.intrinsics.fy", fy, 1e7)?,
        cx: finite("camera.intrinsics.cx", cx)?,
        cy: finite("camera.intrinsics.cy", cy)?,
    };
    let pixels = if bytes_per_pixel == 1 {
        Pixels::Gray8(pixels.to_vec())
    } else {
        Pixels::Gray16(
            pixels
                .chunks_exact(2)
                .map(|b| match *b {
                    [lo, hi] => u16::from_le_bytes([lo, hi]),
                    _ => 0,
                })
                .collect(),
        )
    };
    Ok(Payload::Camera(CameraImage {
        width: shape.width as usize,
        height: shape.height as usize,
        pixels,
        intrinsics,
        extrinsics,
    }))
}
