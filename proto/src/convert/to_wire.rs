//! Domain frames -> protobuf `SensorFrame` (for publishers: the simulator, replay, tools).

use nalgebra::{Isometry3, UnitVector3};

use crate::v1;
use crate::v1::sensor_frame::Frame as Wire;
use pinpoint_core::frame::{Frame, LidarData, Payload, Pixels, RayModel};

use super::outputs::vector3;

fn unit(v: &UnitVector3<f64>) -> Option<v1::Vector3> {
    Some(vector3(v))
}

fn pose(p: &Isometry3<f64>) -> Option<v1::Pose> {
    let q = p.rotation.quaternion();
    Some(v1::Pose {
        rotation: Some(v1::Quaternion {
            w: q.w,
            x: q.i,
            y: q.j,
            z: q.k,
        }),
        translation_m: Some(vector3(&p.translation.vector)),
    })
}

/// The protobuf form of a domain frame.
pub fn frame_to_wire(frame: &Frame) -> v1::SensorFrame {
    let header = Some(v1::FrameHeader {
        t_ns: frame.header.t_ns,
        sensor_id: frame.header.sensor_id.as_str().to_owned(),
        seq: frame.header.seq,
    });
    let wire = match &frame.payload {
        Payload::Imu(s) => Wire::Imu(v1::ImuFrame {
            header,
            angular_rate_rad_s: Some(vector3(&s.angular_rate_body_rad_s)),
            specific_force_m_s2: Some(vector3(&s.specific_force_body_m_s2)),
        }),
        Payload::Doppler(d) => Wire::Doppler(v1::DopplerFrame {
            header,
            beams: d
                .beams
                .iter()
                .map(|b| v1::DopplerBeam {
                    direction_body: unit(&b.direction_body),
                    carrier_hz: b.carrier_hz,
                    doppler_shift_hz: b.doppler_shift_hz,
                    quality: b.quality,
                })
                .collect(),
        }),
        Payload::Altimeter(a) => Wire::Altimeter(v1::AltimeterFrame {
            header,
            time_of_flight_s: a.time_of_flight_s,
            beam_direction_body: unit(&a.beam_direction_body),
        }),
        Payload::StarTracker(s) => {
            let q = s.attitude.quaternion();
            Wire::StarTracker(v1::StarTrackerFrame {
                header,
                attitude: Some(v1::Quaternion {
                    w: q.w,
                    x: q.i,
                    y: q.j,
                    z: q.k,
                }),
                sigma_rad: s.sigma_rad,
            })
        }
        Payload::SunSensor(s) => Wire::SunSensor(v1::SunSensorFrame {
            header,
            sun_direction_body: unit(&s.sun_direction_body),
        }),
        Payload::NavFix(n) => Wire::NavFix(v1::NavFixFrame {
            header,
            position_map_m: Some(vector3(&n.position_map_m)),
            sigma_m: Some(vector3(&n.sigma_m)),
        }),
        Payload::Lidar(scan) => Wire::Lidar(v1::LidarFrame {
            header,
            extrinsics: pose(&scan.extrinsics),
            data: Some(match &scan.data {
                LidarData::Points(points) => v1::lidar_frame::Data::Points(v1::LidarPoints {
                    xyz_m: points.iter().flat_map(|p| [p.x, p.y, p.z]).collect(),
                }),
                LidarData::RangeImage {
                    rows,
                    cols,
                    ranges_m,
                    ray_model,
                } => {
                    let RayModel::Pinhole {
                        horizontal_fov_rad,
                        vertical_fov_rad,
                    } = *ray_model;
                    v1::lidar_frame::Data::RangeImage(v1::RangeImage {
                        rows: *rows as u32,
                        cols: *cols as u32,
                        ranges_m: ranges_m.clone(),
                        ray_model: Some(v1::RayModel {
                            kind: v1::RayModelKind::Pinhole as i32,
                            horizontal_fov_rad,
                            vertical_fov_rad,
                        }),
                    })
                }
            }),
        }),
        Payload::Camera(img) => {
            let (bit_depth, pixels) = match &img.pixels {
                Pixels::Gray8(p) => (8, p.clone()),
                Pixels::Gray16(p) => (16, p.iter().flat_map(|v| v.to_le_bytes()).collect()),
            };
            Wire::Camera(v1::CameraFrame {
                header,
                width: img.width as u32,
                height: img.height as u32,
                bit_depth,
                pixels,
                intrinsics: Some(v1::CameraIntrinsics {
                    fx: img.intrinsics.fx,
                    fy: img.intrinsics.fy,
                    cx: img.intrinsics.cx,
                    cy: img.intrinsics.cy,
                }),
                extrinsics: pose(&img.extrinsics),
            })
        }
    };
    v1::SensorFrame { frame: Some(wire) }
}

#[cfg(test)]
mod tests {
    use nalgebra::{UnitQuaternion, Vector3};

    use super::*;
    use crate::convert::wire::frame_from_wire;
    use pinpoint_core::frame::{
        CameraImage, CameraIntrinsics, DopplerBeam, DopplerEpoch, FrameHeader, StarTrackerFix,
    };
    use pinpoint_core::sensor::SensorId;

    fn header(id: &str) -> FrameHeader {
        FrameHeader {
            t_ns: 42,
            sensor_id: SensorId::new(id).unwrap_or_else(|e| panic!("{e}")),
            seq: 7,
        }
    }

    #[test]
    fn domain_wire_domain_is_identity() {
        let frames = [
            Frame {
                header: header("dop0"),
                payload: Payload::Doppler(DopplerEpoch {
                    beams: vec![DopplerBeam {
                        direction_body: UnitVector3::new_normalize(Vector3::new(0.3, 0.2, -1.0)),
                        carrier_hz: 35.75e9,
                        doppler_shift_hz: 1234.5,
                        quality: 0.75,
                    }],
                }),
            },
            Frame {
                header: header("st0"),
                payload: Payload::StarTracker(StarTrackerFix {
                    attitude: UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
                    sigma_rad: 1e-4,
                }),
            },
            Frame {
                header: header("cam0"),
                payload: Payload::Camera(CameraImage {
                    width: 2,
                    height: 1,
                    pixels: Pixels::Gray16(vec![1, 65535]),
                    intrinsics: CameraIntrinsics {
                        fx: 10.0,
                        fy: 10.0,
                        cx: 1.0,
                        cy: 0.5,
                    },
                    extrinsics: Isometry3::identity(),
                }),
            },
        ];
        for f in frames {
            let back =
                frame_from_wire(&frame_to_wire(&f)).unwrap_or_else(|r| panic!("{}", r.error));
            assert_eq!(back.header, f.header);
            match (&back.payload, &f.payload) {
                (Payload::StarTracker(a), Payload::StarTracker(b)) => {
                    assert!(a.attitude.angle_to(&b.attitude) < 1e-12);
                }
                (a, b) => assert_eq!(a, b),
            }
        }
    }
}
