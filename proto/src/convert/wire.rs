//! Protobuf `SensorFrame` -> domain `Frame`.

use super::assemble::{self, CameraShape, PoseValues, RangeImageShape};
use super::{FrameError, Rejection, check};
use crate::v1;
use crate::v1::sensor_frame::Frame as Wire;
use pinpoint_core::frame::Frame;

fn missing(field: &str) -> FrameError {
    FrameError::MissingField {
        field: field.to_owned(),
    }
}

fn vec3(field: &str, v: Option<&v1::Vector3>) -> Result<[f64; 3], FrameError> {
    v.map(|v| [v.x, v.y, v.z]).ok_or_else(|| missing(field))
}

fn quat(field: &str, q: Option<&v1::Quaternion>) -> Result<[f64; 4], FrameError> {
    q.map(|q| [q.w, q.x, q.y, q.z])
        .ok_or_else(|| missing(field))
}

fn pose(field: &str, p: Option<&v1::Pose>) -> Result<PoseValues, FrameError> {
    let p = p.ok_or_else(|| missing(field))?;
    Ok((
        quat(&format!("{field}.rotation"), p.rotation.as_ref())?,
        vec3(&format!("{field}.translation_m"), p.translation_m.as_ref())?,
    ))
}

/// The header of a wire frame, if it has one.
pub fn wire_header(frame: &v1::SensorFrame) -> Option<&v1::FrameHeader> {
    match frame.frame.as_ref()? {
        Wire::Imu(f) => f.header.as_ref(),
        Wire::Doppler(f) => f.header.as_ref(),
        Wire::Altimeter(f) => f.header.as_ref(),
        Wire::StarTracker(f) => f.header.as_ref(),
        Wire::SunSensor(f) => f.header.as_ref(),
        Wire::Lidar(f) => f.header.as_ref(),
        Wire::Camera(f) => f.header.as_ref(),
        Wire::NavFix(f) => f.header.as_ref(),
    }
}

/// Validates a wire frame and converts it. Only the checks that need no configuration or
/// history are made here; see [`super::FrameGate`] for the rest.
pub fn frame_from_wire(frame: &v1::SensorFrame) -> Result<Frame, Rejection> {
    let claimed = wire_header(frame).map(|h| h.sensor_id.clone());
    convert(frame).map_err(|error| Rejection {
        sensor_id: claimed,
        error,
    })
}

fn convert(frame: &v1::SensorFrame) -> Result<Frame, FrameError> {
    let wire = frame.frame.as_ref().ok_or(FrameError::Empty)?;
    let (kind, header) = match wire {
        Wire::Imu(f) => ("imu", f.header.as_ref()),
        Wire::Doppler(f) => ("doppler", f.header.as_ref()),
        Wire::Altimeter(f) => ("altimeter", f.header.as_ref()),
        Wire::StarTracker(f) => ("star_tracker", f.header.as_ref()),
        Wire::SunSensor(f) => ("sun_sensor", f.header.as_ref()),
        Wire::Lidar(f) => ("lidar", f.header.as_ref()),
        Wire::Camera(f) => ("camera", f.header.as_ref()),
        Wire::NavFix(f) => ("nav_fix", f.header.as_ref()),
    };
    let h = header.ok_or_else(|| missing(&format!("{kind}.header")))?;
    let header = check::header(h.t_ns, &h.sensor_id, h.seq)?;
    let payload = match wire {
        Wire::Imu(f) => assemble::imu(
            vec3("imu.angular_rate_rad_s", f.angular_rate_rad_s.as_ref())?,
            vec3("imu.specific_force_m_s2", f.specific_force_m_s2.as_ref())?,
        )?,
        Wire::Doppler(f) => {
            let mut beams = Vec::with_capacity(f.beams.len());
            for (i, b) in f.beams.iter().enumerate() {
                beams.push((
                    vec3(
                        &format!("doppler.beams[{i}].direction_body"),
                        b.direction_body.as_ref(),
                    )?,
                    b.carrier_hz,
                    b.doppler_shift_hz,
                    b.quality,
                ));
            }
            assemble::doppler(beams.into_iter())?
        }
        Wire::Altimeter(f) => assemble::altimeter(
            f.time_of_flight_s,
            vec3(
                "altimeter.beam_direction_body",
                f.beam_direction_body.as_ref(),
            )?,
        )?,
        Wire::StarTracker(f) => assemble::star_tracker(
            quat("star_tracker.attitude", f.attitude.as_ref())?,
            f.sigma_rad,
        )?,
        Wire::SunSensor(f) => assemble::sun_sensor(vec3(
            "sun_sensor.sun_direction_body",
            f.sun_direction_body.as_ref(),
        )?)?,
        Wire::NavFix(f) => assemble::nav_fix(
            vec3("nav_fix.position_map_m", f.position_map_m.as_ref())?,
            vec3("nav_fix.sigma_m", f.sigma_m.as_ref())?,
        )?,
        Wire::Lidar(f) => {
            let extrinsics = pose("lidar.extrinsics", f.extrinsics.as_ref())?;
            match f.data.as_ref().ok_or_else(|| missing("lidar.data"))? {
                v1::lidar_frame::Data::Points(p) => assemble::lidar_points(extrinsics, &p.xyz_m)?,
                v1::lidar_frame::Data::RangeImage(img) => {
                    let rays = img
                        .ray_model
                        .as_ref()
                        .ok_or_else(|| missing("lidar.range_image.ray_model"))?;
                    assemble::lidar_range_image(
                        extrinsics,
                        RangeImageShape {
                            rows: img.rows,
                            cols: img.cols,
                            ray_model: rays.kind,
                            horizontal_fov_rad: rays.horizontal_fov_rad,
                            vertical_fov_rad: rays.vertical_fov_rad,
                        },
                        &img.ranges_m,
                    )?
                }
            }
        }
        Wire::Camera(f) => {
            let k = f
                .intrinsics
                .as_ref()
                .ok_or_else(|| missing("camera.intrinsics"))?;
            assemble::camera(
                pose("camera.extrinsics", f.extrinsics.as_ref())?,
                CameraShape {
                    width: f.width,
                    height: f.height,
                    bit_depth: f.bit_depth,
                    intrinsics: [k.fx, k.fy, k.cx, k.cy],
                },
                &f.pixels,
            )?
        }
    };
    Ok(Frame { header, payload })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Option<v1::FrameHeader> {
        Some(v1::FrameHeader {
            t_ns: 10,
            sensor_id: "imu0".into(),
            seq: 1,
        })
    }

    fn v(x: f64, y: f64, z: f64) -> Option<v1::Vector3> {
        Some(v1::Vector3 { x, y, z })
    }

    #[test]
    fn a_good_imu_frame_converts() {
        let frame = v1::SensorFrame {
            frame: Some(Wire::Imu(v1::ImuFrame {
                header: header(),
                angular_rate_rad_s: v(0.0, 0.1, 0.0),
                specific_force_m_s2: v(0.0, 0.0, 1.62),
            })),
        };
        let f = frame_from_wire(&frame).unwrap_or_else(|r| panic!("{}", r.error));
        assert_eq!(f.header.sensor_id.as_str(), "imu0");
    }

    #[test]
    fn nan_is_rejected_naming_the_field() {
        let frame = v1::SensorFrame {
            frame: Some(Wire::Imu(v1::ImuFrame {
                header: header(),
                angular_rate_rad_s: v(0.0, f64::NAN, 0.0),
                specific_force_m_s2: v(0.0, 0.0, 1.62),
            })),
        };
        let r = frame_from_wire(&frame)
            .err()
            .unwrap_or_else(|| panic!("accepted"));
        assert_eq!(r.sensor_id.as_deref(), Some("imu0"));
        assert_eq!(r.error.reason_code(), "not_finite");
        assert!(r.error.to_string().contains("imu.angular_rate_rad_s.y"));
    }

    #[test]
    fn range_image_length_must_match_its_shape() {
        let frame = v1::SensorFrame {
            frame: Some(Wire::Lidar(v1::LidarFrame {
                header: header(),
                extrinsics: Some(v1::Pose {
                    rotation: Some(v1::Quaternion {
                        w: 1.0,
                        x: 0.0,
                        y: 0.0,
                        z: 0.0,
                    }),
                    translation_m: v(0.0, 0.0, 0.0),
                }),
                data: Some(v1::lidar_frame::Data::RangeImage(v1::RangeImage {
                    rows: 4,
                    cols: 4,
                    ranges_m: vec![10.0; 15],
                    ray_model: Some(v1::RayModel {
                        kind: v1::RayModelKind::Pinhole as i32,
                        horizontal_fov_rad: 0.5,
                        vertical_fov_rad: 0.5,
                    }),
                })),
            })),
        };
        let r = frame_from_wire(&frame)
            .err()
            .unwrap_or_else(|| panic!("accepted"));
        assert_eq!(r.error.reason_code(), "length_mismatch");
        assert!(r.error.to_string().contains("16 expected"), "{}", r.error);
    }

    #[test]
    fn non_unit_beam_and_empty_frame_are_rejected() {
        let frame = v1::SensorFrame {
            frame: Some(Wire::Doppler(v1::DopplerFrame {
                header: header(),
                beams: vec![v1::DopplerBeam {
                    direction_body: v(0.0, 0.0, -2.0),
                    carrier_hz: 35e9,
                    doppler_shift_hz: 1000.0,
                    quality: 1.0,
                }],
            })),
        };
        let r = frame_from_wire(&frame)
            .err()
            .unwrap_or_else(|| panic!("accepted"));
        assert_eq!(r.error.reason_code(), "not_unit");
        let r = frame_from_wire(&v1::SensorFrame { frame: None })
            .err()
            .unwrap_or_else(|| panic!("accepted"));
        assert_eq!(r.error, FrameError::Empty);
    }

    #[test]
    fn negative_time_of_flight_and_zero_quaternion_are_rejected_naming_the_field() {
        let altimeter = |tof: f64| v1::SensorFrame {
            frame: Some(Wire::Altimeter(v1::AltimeterFrame {
                header: header(),
                time_of_flight_s: tof,
                beam_direction_body: v(0.0, 0.0, -1.0),
            })),
        };
        for tof in [-3e-6, 0.0] {
            let r = frame_from_wire(&altimeter(tof))
                .err()
                .unwrap_or_else(|| panic!("time of flight {tof} accepted"));
            assert!(
                r.error.to_string().contains("altimeter.time_of_flight_s"),
                "{}",
                r.error
            );
        }
        assert!(frame_from_wire(&altimeter(3e-6)).is_ok());

        let star = v1::SensorFrame {
            frame: Some(Wire::StarTracker(v1::StarTrackerFrame {
                header: header(),
                attitude: Some(v1::Quaternion {
                    w: 0.0,
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                }),
                sigma_rad: 5e-5,
            })),
        };
        let r = frame_from_wire(&star)
            .err()
            .unwrap_or_else(|| panic!("zero quaternion accepted"));
        assert_eq!(r.error.reason_code(), "not_unit");
        assert!(
            r.error.to_string().contains("star_tracker.attitude"),
            "{}",
            r.error
        );
    }
}
