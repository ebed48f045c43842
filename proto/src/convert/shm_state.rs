//! The lander state on the iceoryx2 `state` topic: protobuf `LanderState` <-> [`ShmLanderState`].
//!
//! pinpointd builds the protobuf message once per snapshot (`outputs::lander_state`, the same
//! one gRPC and HTTP serve) and copies it into the fixed payload with [`to_shm`]; a subscriber
//! turns a received payload back into the protobuf message with [`from_shm`], which checks
//! every field, since the payload is unchecked shared memory. The two differ only where the
//! fixed layout is smaller: texts longer than [`SHM_TEXT_BYTES`] bytes are cut, and at most
//! [`MAX_STATE_SENSORS`] sensors are carried (`sensors_truncated` says when there were more).

use crate::shm::{
    MAX_STATE_SENSORS, SENSOR_ID_BYTES, SHM_TEXT_BYTES, ShmAttitudeEstimate, ShmHeader,
    ShmLanderState, ShmScalarEstimate, ShmSensorHealth, ShmSlopeEstimate, ShmText,
    ShmVectorEstimate, sensor_status, state_flags,
};
use crate::v1;

/// Why a received state payload cannot be read. Names the field and what was wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StateDecodeError {
    #[error("{field}: {what}")]
    Field { field: String, what: String },
}

fn bad(field: impl Into<String>, what: impl Into<String>) -> StateDecodeError {
    StateDecodeError::Field {
        field: field.into(),
        what: what.into(),
    }
}

fn text(field: &str, t: &ShmText) -> Result<String, StateDecodeError> {
    if t.len as usize > SHM_TEXT_BYTES {
        return Err(bad(
            field,
            format!("length {} exceeds {SHM_TEXT_BYTES} bytes", t.len),
        ));
    }
    std::str::from_utf8(t.as_bytes())
        .map(str::to_owned)
        .map_err(|e| bad(field, format!("not UTF-8: {e}")))
}

fn flags(field: &str, f: u32) -> Result<(bool, bool), StateDecodeError> {
    let known = state_flags::AVAILABLE | state_flags::HAS_UNCERTAINTY;
    if f & !known != 0 {
        return Err(bad(
            format!("{field}.flags"),
            format!("unknown bits {:#x}", f & !known),
        ));
    }
    Ok((
        f & state_flags::AVAILABLE != 0,
        f & state_flags::HAS_UNCERTAINTY != 0,
    ))
}

fn finite(field: &str, values: &[f64]) -> Result<(), StateDecodeError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(bad(field, format!("component {i} is not finite"))),
        None => Ok(()),
    }
}

fn flag_bits(available: bool, has_uncertainty: bool) -> u32 {
    (if available { state_flags::AVAILABLE } else { 0 })
        | (if has_uncertainty {
            state_flags::HAS_UNCERTAINTY
        } else {
            0
        })
}

/// The reason the protobuf message gives for `field`, if it lists one.
fn reason_of<'a>(state: &'a v1::LanderState, field: &str) -> &'a str {
    state
        .unavailable
        .iter()
        .find(|u| u.field == field)
        .map_or("", |u| u.reason.as_str())
}

fn covariance9(c: &[f64]) -> Option<[f64; 9]> {
    <[f64; 9]>::try_from(c).ok()
}

fn vector_to_shm(e: Option<&v1::Vector3Estimate>, reason: &str) -> ShmVectorEstimate {
    match e {
        Some(e) => {
            let v = e.value.unwrap_or_default();
            let cov = covariance9(&e.covariance);
            ShmVectorEstimate {
                value: [v.x, v.y, v.z],
                covariance: cov.unwrap_or_default(),
                flags: flag_bits(true, cov.is_some()),
                source: ShmText::new(&e.source),
                ..Default::default()
            }
        }
        None => ShmVectorEstimate {
            reason: ShmText::new(reason),
            ..Default::default()
        },
    }
}

fn scalar_to_shm(e: Option<&v1::ScalarEstimate>, reason: &str) -> ShmScalarEstimate {
    match e {
        Some(e) => ShmScalarEstimate {
            value: e.value,
            sigma: if e.sigma.is_finite() { e.sigma } else { 0.0 },
            flags: flag_bits(true, e.sigma.is_finite()),
            source: ShmText::new(&e.source),
            ..Default::default()
        },
        None => ShmScalarEstimate {
            reason: ShmText::new(reason),
            ..Default::default()
        },
    }
}

fn attitude_to_shm(e: Option<&v1::AttitudeEstimate>, reason: &str) -> ShmAttitudeEstimate {
    match e {
        Some(e) => {
            let q = e.attitude.unwrap_or_default();
            let cov = covariance9(&e.covariance);
            ShmAttitudeEstimate {
                attitude: [q.w, q.x, q.y, q.z],
                covariance: cov.unwrap_or_default(),
                flags: flag_bits(true, cov.is_some()),
                source: ShmText::new(&e.source),
                ..Default::default()
            }
        }
        None => ShmAttitudeEstimate {
            reason: ShmText::new(reason),
            ..Default::default()
        },
    }
}

fn slope_to_shm(e: Option<&v1::GroundSlope>, reason: &str) -> ShmSlopeEstimate {
    match e {
        Some(e) => ShmSlopeEstimate {
            slope_rad: e.slope_rad,
            sigma_rad: if e.sigma_rad.is_finite() {
                e.sigma_rad
            } else {
                0.0
            },
            aspect_rad: e.aspect_rad,
            flags: flag_bits(true, e.sigma_rad.is_finite()),
            source: ShmText::new(&e.source),
            ..Default::default()
        },
        None => ShmSlopeEstimate {
            reason: ShmText::new(reason),
            ..Default::default()
        },
    }
}

fn status_to_shm(status: i32) -> u32 {
    match v1::SensorStatus::try_from(status) {
        Ok(v1::SensorStatus::Ok) => sensor_status::OK,
        Ok(v1::SensorStatus::Degraded) => sensor_status::DEGRADED,
        Ok(v1::SensorStatus::Stale) => sensor_status::STALE,
        Ok(v1::SensorStatus::Failed) => sensor_status::FAILED,
        Ok(v1::SensorStatus::NoData) => sensor_status::NO_DATA,
        // Never produced by pinpointd; carried as "failed" rather than invented as healthy.
        Ok(v1::SensorStatus::Unspecified) | Err(_) => sensor_status::FAILED,
    }
}

fn health_to_shm(h: &v1::SensorHealth) -> ShmSensorHealth {
    let mut id = [0u8; SENSOR_ID_BYTES];
    let bytes = h.sensor_id.as_bytes();
    let n = bytes.len().min(SENSOR_ID_BYTES - 1);
    for (dst, src) in id.iter_mut().zip(bytes.iter().take(n)) {
        *dst = *src;
    }
    ShmSensorHealth {
        last_t_ns: h.last_t_ns.unwrap_or(0),
        has_last_t_ns: u32::from(h.last_t_ns.is_some()),
        status: status_to_shm(h.status),
        sensor_id_len: n as u32,
        sensor_id: id,
        kind: ShmText::new(&h.kind),
        reason: ShmText::new(&h.reason),
    }
}

/// The header and payload for the state topic.
pub fn to_shm(state: &v1::LanderState) -> (ShmHeader, ShmLanderState) {
    let r = |field: &str| reason_of(state, field);
    let mut sensors = [ShmSensorHealth::default(); MAX_STATE_SENSORS];
    for (dst, src) in sensors.iter_mut().zip(&state.sensors) {
        *dst = health_to_shm(src);
    }
    let payload = ShmLanderState {
        position_map_m: vector_to_shm(state.position_map_m.as_ref(), r("position_map_m")),
        velocity_map_m_s: vector_to_shm(state.velocity_map_m_s.as_ref(), r("velocity_map_m_s")),
        velocity_body_m_s: vector_to_shm(state.velocity_body_m_s.as_ref(), r("velocity_body_m_s")),
        attitude: attitude_to_shm(state.attitude.as_ref(), r("attitude")),
        angular_rate_body_rad_s: vector_to_shm(
            state.angular_rate_body_rad_s.as_ref(),
            r("angular_rate_body_rad_s"),
        ),
        altitude_agl_m: scalar_to_shm(state.altitude_agl_m.as_ref(), r("altitude_agl_m")),
        gravity_direction_map: vector_to_shm(
            state.gravity_direction_map.as_ref(),
            r("gravity_direction_map"),
        ),
        gravity_direction_body: vector_to_shm(
            state.gravity_direction_body.as_ref(),
            r("gravity_direction_body"),
        ),
        time_to_contact_s: scalar_to_shm(state.time_to_contact_s.as_ref(), r("time_to_contact_s")),
        ground_slope: slope_to_shm(state.ground_slope.as_ref(), r("ground_slope")),
        flow_velocity_map_m_s: vector_to_shm(
            state.flow_velocity_map_m_s.as_ref(),
            r("flow_velocity_map_m_s"),
        ),
        flow_time_to_contact_s: scalar_to_shm(
            state.flow_time_to_contact_s.as_ref(),
            r("flow_time_to_contact_s"),
        ),
        sensor_count: state.sensors.len().min(MAX_STATE_SENSORS) as u32,
        sensors_truncated: u32::from(state.sensors.len() > MAX_STATE_SENSORS),
        sensors,
    };
    // The publisher id is a constant that fits the header.
    let mut header = ShmHeader::new(0, 0, crate::shm::STATE_PUBLISHER_ID).unwrap_or_default();
    header.t_ns = state.t_ns;
    header.seq = state.snapshot_seq;
    (header, payload)
}

/// One estimate read back: `Ok(Some(..))` when available, `Ok(None)` with the reason pushed to
/// `unavailable` otherwise.
fn read_estimate<T>(
    field: &str,
    flags_value: u32,
    reason: &ShmText,
    unavailable: &mut Vec<v1::Unavailable>,
    read: impl FnOnce(bool) -> Result<T, StateDecodeError>,
) -> Result<Option<T>, StateDecodeError> {
    let (available, has_uncertainty) = flags(field, flags_value)?;
    if available {
        read(has_uncertainty).map(Some)
    } else {
        unavailable.push(v1::Unavailable {
            field: field.to_owned(),
            reason: text(&format!("{field}.reason"), reason)?,
        });
        Ok(None)
    }
}

fn covariance_from_shm(field: &str, c: &[f64; 9], has: bool) -> Result<Vec<f64>, StateDecodeError> {
    if !has {
        return Ok(Vec::new());
    }
    finite(&format!("{field}.covariance"), c)?;
    Ok(c.to_vec())
}

fn vector_from_shm(
    field: &str,
    e: &ShmVectorEstimate,
    un: &mut Vec<v1::Unavailable>,
) -> Result<Option<v1::Vector3Estimate>, StateDecodeError> {
    read_estimate(field, e.flags, &e.reason, un, |has| {
        finite(&format!("{field}.value"), &e.value)?;
        Ok(v1::Vector3Estimate {
            value: Some(v1::Vector3 {
                x: e.value[0],
                y: e.value[1],
                z: e.value[2],
            }),
            covariance: covariance_from_shm(field, &e.covariance, has)?,
            source: text(&format!("{field}.source"), &e.source)?,
        })
    })
}

fn scalar_from_shm(
    field: &str,
    e: &ShmScalarEstimate,
    un: &mut Vec<v1::Unavailable>,
) -> Result<Option<v1::ScalarEstimate>, StateDecodeError> {
    read_estimate(field, e.flags, &e.reason, un, |has| {
        finite(&format!("{field}.value"), &[e.value])?;
        if has {
            finite(&format!("{field}.sigma"), &[e.sigma])?;
        }
        Ok(v1::ScalarEstimate {
            value: e.value,
            sigma: if has { e.sigma } else { f64::NAN },
            source: text(&format!("{field}.source"), &e.source)?,
        })
    })
}

fn attitude_from_shm(
    field: &str,
    e: &ShmAttitudeEstimate,
    un: &mut Vec<v1::Unavailable>,
) -> Result<Option<v1::AttitudeEstimate>, StateDecodeError> {
    read_estimate(field, e.flags, &e.reason, un, |has| {
        finite(&format!("{field}.attitude"), &e.attitude)?;
        let norm = e.attitude.iter().map(|v| v * v).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > 1e-6 {
            return Err(bad(
                format!("{field}.attitude"),
                format!("quaternion norm {norm} is not 1"),
            ));
        }
        let [w, x, y, z] = e.attitude;
        Ok(v1::AttitudeEstimate {
            attitude: Some(v1::Quaternion { w, x, y, z }),
            covariance: covariance_from_shm(field, &e.covariance, has)?,
            source: text(&format!("{field}.source"), &e.source)?,
        })
    })
}

fn slope_from_shm(
    field: &str,
    e: &ShmSlopeEstimate,
    un: &mut Vec<v1::Unavailable>,
) -> Result<Option<v1::GroundSlope>, StateDecodeError> {
    read_estimate(field, e.flags, &e.reason, un, |has| {
        finite(&format!("{field}.value"), &[e.slope_rad, e.aspect_rad])?;
        if has {
            finite(&format!("{field}.sigma_rad"), &[e.sigma_rad])?;
        }
        Ok(v1::GroundSlope {
            slope_rad: e.slope_rad,
            sigma_rad: if has { e.sigma_rad } else { f64::NAN },
            aspect_rad: e.aspect_rad,
            source: text(&format!("{field}.source"), &e.source)?,
        })
    })
}

fn health_from_shm(i: usize, h: &ShmSensorHealth) -> Result<v1::SensorHealth, StateDecodeError> {
    let field = format!("sensors[{i}]");
    let len = h.sensor_id_len as usize;
    let id = h.sensor_id.get(..len).ok_or_else(|| {
        bad(
            format!("{field}.sensor_id"),
            format!("length {len} too long"),
        )
    })?;
    let sensor_id = std::str::from_utf8(id)
        .map_err(|e| bad(format!("{field}.sensor_id"), format!("not UTF-8: {e}")))?
        .to_owned();
    let status = match h.status {
        sensor_status::OK => v1::SensorStatus::Ok,
        sensor_status::DEGRADED => v1::SensorStatus::Degraded,
        sensor_status::STALE => v1::SensorStatus::Stale,
        sensor_status::FAILED => v1::SensorStatus::Failed,
        sensor_status::NO_DATA => v1::SensorStatus::NoData,
        other => {
            return Err(bad(
                format!("{field}.status"),
                format!("unknown code {other}"),
            ));
        }
    };
    let last_t_ns = match h.has_last_t_ns {
        0 => None,
        1 => Some(h.last_t_ns),
        other => {
            return Err(bad(
                format!("{field}.has_last_t_ns"),
                format!("must be 0 or 1, got {other}"),
            ));
        }
    };
    Ok(v1::SensorHealth {
        sensor_id,
        kind: text(&format!("{field}.kind"), &h.kind)?,
        status: status as i32,
        reason: text(&format!("{field}.reason"), &h.reason)?,
        last_t_ns,
    })
}

/// A received state as the protobuf message, every field checked.
pub fn from_shm(
    header: &ShmHeader,
    s: &ShmLanderState,
) -> Result<v1::LanderState, StateDecodeError> {
    let count = s.sensor_count as usize;
    if count > MAX_STATE_SENSORS {
        return Err(bad(
            "sensor_count",
            format!("{count} exceeds {MAX_STATE_SENSORS}"),
        ));
    }
    let mut un = Vec::new();
    let state = v1::LanderState {
        t_ns: header.t_ns,
        position_map_m: vector_from_shm("position_map_m", &s.position_map_m, &mut un)?,
        velocity_map_m_s: vector_from_shm("velocity_map_m_s", &s.velocity_map_m_s, &mut un)?,
        velocity_body_m_s: vector_from_shm("velocity_body_m_s", &s.velocity_body_m_s, &mut un)?,
        attitude: attitude_from_shm("attitude", &s.attitude, &mut un)?,
        angular_rate_body_rad_s: vector_from_shm(
            "angular_rate_body_rad_s",
            &s.angular_rate_body_rad_s,
            &mut un,
        )?,
        altitude_agl_m: scalar_from_shm("altitude_agl_m", &s.altitude_agl_m, &mut un)?,
        gravity_direction_map: vector_from_shm(
            "gravity_direction_map",
            &s.gravity_direction_map,
            &mut un,
        )?,
        gravity_direction_body: vector_from_shm(
            "gravity_direction_body",
            &s.gravity_direction_body,
            &mut un,
        )?,
        time_to_contact_s: scalar_from_shm("time_to_contact_s", &s.time_to_contact_s, &mut un)?,
        ground_slope: slope_from_shm("ground_slope", &s.ground_slope, &mut un)?,
        flow_velocity_map_m_s: vector_from_shm(
            "flow_velocity_map_m_s",
            &s.flow_velocity_map_m_s,
            &mut un,
        )?,
        flow_time_to_contact_s: scalar_from_shm(
            "flow_time_to_contact_s",
            &s.flow_time_to_contact_s,
            &mut un,
        )?,
        sensors: s
            .sensors
            .iter()
            .take(count)
            .enumerate()
            .map(|(i, h)| health_from_shm(i, h))
            .collect::<Result<_, _>>()?,
        unavailable: un,
        snapshot_seq: header.seq,
    };
    Ok(state)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_state() -> v1::LanderState {
        v1::LanderState {
            t_ns: 12_000_000_000,
            position_map_m: Some(v1::Vector3Estimate {
                value: Some(v1::Vector3 {
                    x: 1.0,
                    y: -2.0,
                    z: 300.0,
                }),
                covariance: (0..9).map(f64::from).collect(),
                source: "nav_filter".into(),
            }),
            attitude: Some(v1::AttitudeEstimate {
                attitude: Some(v1::Quaternion {
                    w: 0.6,
                    x: 0.8,
                    y: 0.0,
                    z: 0.0,
                }),
                covariance: vec![1e-9; 9],
                source: "mekf".into(),
            }),
            altitude_agl_m: Some(v1::ScalarEstimate {
                value: 299.5,
                sigma: f64::NAN,
                source: "altimeter".into(),
            }),
            ground_slope: Some(v1::GroundSlope {
                slope_rad: 0.1,
                sigma_rad: 0.01,
                aspect_rad: 2.0,
                source: "lidar_stripes".into(),
            }),
            flow_velocity_map_m_s: Some(v1::Vector3Estimate {
                value: Some(v1::Vector3 {
                    x: 3.0,
                    y: -1.0,
                    z: -10.0,
                }),
                covariance: vec![1e-4; 9],
                source: "optical_flow".into(),
            }),
            sensors: vec![
                v1::SensorHealth {
                    sensor_id: "imu0".into(),
                    kind: "imu".into(),
                    status: v1::SensorStatus::Ok as i32,
                    reason: String::new(),
                    last_t_ns: Some(11_995_000_000),
                },
                v1::SensorHealth {
                    sensor_id: "star0".into(),
                    kind: "star_tracker".into(),
                    status: v1::SensorStatus::NoData as i32,
                    reason: "nothing accepted yet".into(),
                    last_t_ns: None,
                },
            ],
            unavailable: [
                "velocity_map_m_s",
                "velocity_body_m_s",
                "angular_rate_body_rad_s",
                "gravity_direction_map",
                "gravity_direction_body",
                "time_to_contact_s",
                "flow_time_to_contact_s",
            ]
            .iter()
            .map(|f| v1::Unavailable {
                field: (*f).into(),
                reason: format!("no {f} yet"),
            })
            .collect(),
            snapshot_seq: 42,
            ..Default::default()
        }
    }

    /// Equal, with NaN sigmas equal to each other.
    fn same(a: &v1::LanderState, b: &v1::LanderState) -> bool {
        format!("{a:?}") == format!("{b:?}")
    }

    #[test]
    fn a_state_round_trips() {
        let state = sample_state();
        let (header, payload) = to_shm(&state);
        assert_eq!(header.sensor_id_bytes(), b"pinpointd");
        let back = from_shm(&header, &payload).unwrap_or_else(|e| panic!("{e}"));
        assert!(same(&state, &back), "{state:?}\n!=\n{back:?}");
    }

    #[test]
    fn long_texts_are_cut_at_a_character_boundary() {
        let long = "é".repeat(100);
        let t = ShmText::new(&long);
        assert_eq!(t.len as usize, SHM_TEXT_BYTES);
        assert!(std::str::from_utf8(t.as_bytes()).is_ok());
    }

    #[test]
    fn bad_payloads_name_the_field() {
        let (header, payload) = to_shm(&sample_state());
        type Damage = Box<dyn Fn(&mut ShmLanderState)>;
        let cases: Vec<(Damage, &str)> = vec![
            (
                Box::new(|s| s.position_map_m.value[1] = f64::NAN),
                "position_map_m.value",
            ),
            (
                Box::new(|s| s.attitude.attitude = [0.0; 4]),
                "attitude.attitude",
            ),
            (
                Box::new(|s| s.altitude_agl_m.flags = 0x10),
                "altitude_agl_m.flags",
            ),
            (Box::new(|s| s.sensors[0].status = 9), "sensors[0].status"),
            (Box::new(|s| s.sensor_count = 99), "sensor_count"),
            (
                Box::new(|s| {
                    s.velocity_map_m_s.reason.len = 2;
                    s.velocity_map_m_s.reason.bytes[0] = 0xff;
                }),
                "velocity_map_m_s.reason",
            ),
        ];
        for (damage, field) in cases {
            let mut p = payload;
            damage(&mut p);
            match from_shm(&header, &p) {
                Err(StateDecodeError::Field { field: f, .. }) => assert_eq!(f, field),
                Ok(_) => panic!("{field}: damaged payload accepted"),
            }
        }
    }

    #[test]
    fn more_sensors_than_fit_are_flagged() {
        let mut state = sample_state();
        state.sensors = (0..20)
            .map(|i| v1::SensorHealth {
                sensor_id: format!("s{i}"),
                kind: "imu".into(),
                status: v1::SensorStatus::Ok as i32,
                ..Default::default()
            })
            .collect();
        let (_, payload) = to_shm(&state);
        assert_eq!(payload.sensor_count as usize, MAX_STATE_SENSORS);
        assert_eq!(payload.sensors_truncated, 1);
    }
}
