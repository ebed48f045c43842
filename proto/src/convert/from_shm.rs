//! iceoryx2 payloads -> domain `Frame`.
//!
//! Every function takes the sample's header and payload as received and runs the same checks as
//! the protobuf path ([`super::wire`]).

use super::assemble::{self, CameraShape, RangeImageShape};
use super::{FrameError, Rejection, check};
use crate::shm::{
    ShmAltimeter, ShmCameraHeader, ShmDoppler, ShmHeader, ShmImu, ShmLidarPoint,
    ShmLidarPointsHeader, ShmNavFix, ShmPose, ShmRangeImageHeader, ShmStarTracker, ShmSunSensor,
};
use pinpoint_core::frame::{Frame, MAX_DOPPLER_BEAMS, Payload};

fn finish(
    h: &ShmHeader,
    payload: impl FnOnce() -> Result<Payload, FrameError>,
) -> Result<Frame, Rejection> {
    let id = std::str::from_utf8(h.sensor_id_bytes());
    let claimed = id.ok().map(str::to_owned);
    let result = (|| {
        let id = id.map_err(|_| FrameError::BadSensorId {
            detail: "sensor id bytes are not UTF-8".into(),
        })?;
        let header = check::header(h.t_ns, id, h.seq)?;
        Ok(Frame {
            header,
            payload: payload()?,
        })
    })();
    result.map_err(|error| Rejection {
        sensor_id: claimed,
        error,
    })
}

fn pose(p: &ShmPose) -> assemble::PoseValues {
    (p.rotation, p.translation_m)
}

pub fn imu(h: &ShmHeader, p: &ShmImu) -> Result<Frame, Rejection> {
    finish(h, || {
        assemble::imu(p.angular_rate_rad_s, p.specific_force_m_s2)
    })
}

pub fn doppler(h: &ShmHeader, p: &ShmDoppler) -> Result<Frame, Rejection> {
    finish(h, || {
        let n = p.beam_count as usize;
        if n == 0 || n > MAX_DOPPLER_BEAMS {
            return Err(FrameError::OutOfRange {
                field: "doppler.beam_count".into(),
                value: f64::from(p.beam_count),
                allowed: format!("1 to {MAX_DOPPLER_BEAMS}"),
            });
        }
        let beams = p.beams.iter().take(n).map(|b| {
            (
                b.direction_body,
                b.carrier_hz,
                b.doppler_shift_hz,
                b.quality,
            )
        });
        assemble::doppler(beams)
    })
}

pub fn altimeter(h: &ShmHeader, p: &ShmAltimeter) -> Result<Frame, Rejection> {
    finish(h, || {
        assemble::altimeter(p.time_of_flight_s, p.beam_direction_body)
    })
}

pub fn star_tracker(h: &ShmHeader, p: &ShmStarTracker) -> Result<Frame, Rejection> {
    finish(h, || assemble::star_tracker(p.attitude, p.sigma_rad))
}

pub fn sun_sensor(h: &ShmHeader, p: &ShmSunSensor) -> Result<Frame, Rejection> {
    finish(h, || assemble::sun_sensor(p.sun_direction_body))
}

pub fn nav_fix(h: &ShmHeader, p: &ShmNavFix) -> Result<Frame, Rejection> {
    finish(h, || assemble::nav_fix(p.position_map_m, p.sigma_m))
}

pub fn lidar_points(
    h: &ShmLidarPointsHeader,
    points: &[ShmLidarPoint],
) -> Result<Frame, Rejection> {
    finish(&h.header, || {
        let xyz: Vec<f32> = points.iter().flat_map(|p| p.xyz_m).collect();
        assemble::lidar_points(pose(&h.extrinsics), &xyz)
    })
}

pub fn lidar_range_image(h: &ShmRangeImageHeader, ranges_m: &[f32]) -> Result<Frame, Rejection> {
    finish(&h.header, || {
        assemble::lidar_range_image(
            pose(&h.extrinsics),
            RangeImageShape {
                rows: h.rows,
                cols: h.cols,
                ray_model: h.ray_model as i32,
                horizontal_fov_rad: h.horizontal_fov_rad,
                vertical_fov_rad: h.vertical_fov_rad,
            },
            ranges_m,
        )
    })
}

pub fn camera(h: &ShmCameraHeader, pixels: &[u8]) -> Result<Frame, Rejection> {
    finish(&h.header, || {
        assemble::camera(
            pose(&h.extrinsics),
            CameraShape {
                width: h.width,
                height: h.height,
                bit_depth: h.bit_depth,
                intrinsics: h.intrinsics,
            },
            pixels,
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shm_frames_meet_the_same_rules() {
        let h = ShmHeader::new(5, 1, "dop0").unwrap_or_else(|e| panic!("{e}"));
        let mut p = ShmDoppler {
            beam_count: 9,
            ..Default::default()
        };
        let r = doppler(&h, &p).err().unwrap_or_else(|| panic!("accepted"));
        assert_eq!(r.error.reason_code(), "out_of_range");
        assert_eq!(r.sensor_id.as_deref(), Some("dop0"));
        p.beam_count = 1;
        p.beams[0].direction_body = [0.0, 0.0, -1.0];
        p.beams[0].carrier_hz = 35.75e9;
        p.beams[0].doppler_shift_hz = 1e4;
        p.beams[0].quality = 0.9;
        assert!(doppler(&h, &p).is_ok());

        let cam = ShmCameraHeader {
            header: h,
            width: 4,
            height: 4,
            bit_depth: 8,
            intrinsics: [100.0, 100.0, 2.0, 2.0],
            extrinsics: ShmPose {
                rotation: [1.0, 0.0, 0.0, 0.0],
                translation_m: [0.0; 3],
            },
            ..Default::default()
        };
        assert!(camera(&cam, &[0u8; 16]).is_ok());
        let r = camera(&cam, &[0u8; 15])
            .err()
            .unwrap_or_else(|| panic!("accepted"));
        assert_eq!(r.error.reason_code(), "length_mismatch");
    }
}
