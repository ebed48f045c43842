//! The checks that need configuration or history: frame size, known sensor ids, and time going
//! backwards. One gate sits in front of both transports.

use std::collections::HashMap;

use super::{FrameError, Rejection};
use pinpoint_core::frame::Frame;
use pinpoint_core::sensor::{SensorId, SensorKind};

/// What the gate enforces.
#[derive(Debug, Clone, PartialEq)]
pub struct GateConfig {
    /// The configured sensors and their kinds.
    pub sensors: Vec<(SensorId, SensorKind)>,
    /// Largest encoded frame accepted, bytes.
    pub max_frame_bytes: usize,
    /// How far a sensor's t_ns may step back before its frame is rejected, ns.
    pub time_tolerance_ns: u64,
}

/// Admits or rejects frames, and remembers each sensor's newest time.
#[derive(Debug, Clone)]
pub struct FrameGate {
    kinds: HashMap<SensorId, SensorKind>,
    known: String,
    max_frame_bytes: usize,
    time_tolerance_ns: u64,
    last_t_ns: HashMap<SensorId, u64>,
}

impl FrameGate {
    pub fn new(config: GateConfig) -> Self {
        let mut names: Vec<&str> = config.sensors.iter().map(|(id, _)| id.as_str()).collect();
        names.sort_unstable();
        FrameGate {
            known: names.join(", "),
            kinds: config.sensors.into_iter().collect(),
            max_frame_bytes: config.max_frame_bytes,
            time_tolerance_ns: config.time_tolerance_ns,
            last_t_ns: HashMap::new(),
        }
    }

    pub fn max_frame_bytes(&self) -> usize {
        self.max_frame_bytes
    }

    /// The size check, made before a frame is decoded or converted.
    pub fn check_size(&self, bytes: usize) -> Result<(), FrameError> {
        if bytes > self.max_frame_bytes {
            return Err(FrameError::TooLarge {
                bytes,
                limit: self.max_frame_bytes,
            });
        }
        Ok(())
    }

    /// The configured kind of a sensor id.
    pub fn kind_of(&self, id: &str) -> Option<SensorKind> {
        SensorId::new(id)
            .ok()
            .and_then(|id| self.kinds.get(&id).copied())
    }

    /// Admits a converted frame: its sensor must be configured with this kind, and its time
    /// must not go back beyond the tolerance. An admitted frame advances the sensor's clock.
    pub fn admit(&mut self, frame: &Frame) -> Result<(), Rejection> {
        let id = &frame.header.sensor_id;
        let reject = |error| Rejection {
            sensor_id: Some(id.as_str().to_owned()),
            error,
        };
        let configured = self.kinds.get(id).copied().ok_or_else(|| {
            reject(FrameError::UnknownSensor {
                sensor_id: id.as_str().to_owned(),
                known: self.known.clone(),
            })
        })?;
        if configured != frame.kind() {
            return Err(reject(FrameError::WrongKind {
                sensor_id: id.as_str().to_owned(),
                configured,
                sent: frame.kind(),
            }));
        }
        let t = frame.header.t_ns;
        if let Some(&last) = self.last_t_ns.get(id) {
            let behind = last.saturating_sub(t);
            if behind > self.time_tolerance_ns {
                return Err(reject(FrameError::TimeBackwards {
                    sensor_id: id.as_str().to_owned(),
                    t_ns: t,
                    last_t_ns: last,
                    behind_ns: behind,
                    tolerance_ns: self.time_tolerance_ns,
                }));
            }
        }
        let newest = self.last_t_ns.entry(id.clone()).or_insert(t);
        *newest = (*newest).max(t);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use pinpoint_core::frame::{FrameHeader, ImuSample, Payload};

    fn id(s: &str) -> SensorId {
        SensorId::new(s).unwrap_or_else(|e| panic!("{e}"))
    }

    fn imu(sensor: &str, t_ns: u64) -> Frame {
        Frame {
            header: FrameHeader {
                t_ns,
                sensor_id: id(sensor),
                seq: 0,
            },
            payload: Payload::Imu(ImuSample {
                angular_rate_body_rad_s: Vector3::zeros(),
                specific_force_body_m_s2: Vector3::zeros(),
            }),
        }
    }

    fn gate() -> FrameGate {
        FrameGate::new(GateConfig {
            sensors: vec![
                (id("imu0"), SensorKind::Imu),
                (id("cam0"), SensorKind::Camera),
            ],
            max_frame_bytes: 1000,
            time_tolerance_ns: 100,
        })
    }

    #[test]
    fn unknown_sensor_and_wrong_kind_are_rejected() {
        let mut g = gate();
        let r = g
            .admit(&imu("imu9", 1))
            .err()
            .unwrap_or_else(|| panic!("admitted"));
        assert_eq!(r.error.reason_code(), "unknown_sensor");
        assert!(r.error.to_string().contains("cam0, imu0"));
        let r = g
            .admit(&imu("cam0", 1))
            .err()
            .unwrap_or_else(|| panic!("admitted"));
        assert_eq!(r.error.reason_code(), "wrong_kind");
    }

    #[test]
    fn time_may_jitter_within_tolerance_but_not_go_back() {
        let mut g = gate();
        assert!(g.admit(&imu("imu0", 1_000)).is_ok());
        assert!(g.admit(&imu("imu0", 950)).is_ok());
        let r = g
            .admit(&imu("imu0", 800))
            .err()
            .unwrap_or_else(|| panic!("admitted"));
        assert_eq!(r.error.reason_code(), "time_backwards");
        assert!(g.admit(&imu("imu0", 1_001)).is_ok());
    }

    #[test]
    fn size_limit() {
        let g = gate();
        assert!(g.check_size(1000).is_ok());
        assert_eq!(
            g.check_size(1001).err().map(|e| e.reason_code()),
            Some("too_large")
        );
    }
}
