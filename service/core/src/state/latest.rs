//! The baseline state stage: the newest measurement of each sensor, unfiltered.
//!
//! It reports what the sensors measured directly (nav fix position, star tracker attitude, gyro
//! rate) and marks everything that needs an estimator as unavailable, with the reason. It also
//! tracks per-sensor health from mission time alone: a sensor is stale when its newest frame is
//! older than its configured period allows.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Matrix3, Translation3};

use super::lander::{
    AttitudeEstimate, Estimate, HealthStatus, LanderState, SensorHealth, Unavailable,
    VectorEstimate,
};
use crate::frame::{Frame, Payload, StarTrackerFix};
use crate::frame::{ImuSample, NavFix};
use crate::sensor::{SensorId, SensorKind};

/// What the stage knows of a configured sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorSpec {
    pub id: SensorId,
    pub kind: SensorKind,
    /// A sensor is stale once its newest frame is older than this, in mission time.
    pub stale_after_ns: u64,
}

const NOT_ESTIMATED: &str =
    "not estimated by this build: the state estimator stage is not in the pipeline yet";

/// The newest frame of each sensor.
#[derive(Debug, Clone)]
pub struct LatestMeasurements {
    specs: Vec<SensorSpec>,
    last_t_ns: BTreeMap<SensorId, u64>,
    nav_fix: Option<(u64, NavFix)>,
    star_tracker: Option<(u64, StarTrackerFix)>,
    imu: Option<(u64, ImuSample)>,
    newest_t_ns: Option<u64>,
}

impl LatestMeasurements {
    pub fn new(specs: Vec<SensorSpec>) -> Self {
        LatestMeasurements {
            specs,
            last_t_ns: BTreeMap::new(),
            nav_fix: None,
            star_tracker: None,
            imu: None,
            newest_t_ns: None,
        }
    }

    /// Takes one validated frame.
    pub fn update(&mut self, frame: &Frame) {
        let t = frame.header.t_ns;
        self.last_t_ns.insert(frame.header.sensor_id.clone(), t);
        self.newest_t_ns = Some(self.newest_t_ns.map_or(t, |n| n.max(t)));
        match &frame.payload {
            Payload::NavFix(fix) => keep_newest(&mut self.nav_fix, t, fix),
            Payload::StarTracker(fix) => keep_newest(&mut self.star_tracker, t, fix),
            Payload::Imu(sample) => keep_newest(&mut self.imu, t, sample),
            _ => {}
        }
    }

    /// Newest mission time seen on any sensor.
    pub fn newest_t_ns(&self) -> Option<u64> {
        self.newest_t_ns
    }

    /// The body -> map pose from the newest star tracker attitude and nav fix position, when
    /// both are there.
    pub fn pose_body_to_map(&self) -> Estimate<Isometry3<f64>> {
        match (&self.star_tracker, &self.nav_fix) {
            (Some((_, st)), Some((_, nav))) => Ok(Isometry3::from_parts(
                Translation3::from(nav.position_map_m),
                st.attitude,
            )),
            (None, None) => Err(Unavailable::new(
                "no pose yet: needs a star tracker attitude and a nav fix",
            )),
            (None, _) => Err(Unavailable::new(
                "no pose yet: needs a star tracker attitude",
            )),
            (_, None) => Err(Unavailable::new("no pose yet: needs a nav fix")),
        }
    }

    /// Health of every configured sensor at mission time `now_t_ns`.
    pub fn health(&self, now_t_ns: u64) -> Vec<SensorHealth> {
        self.specs
            .iter()
            .map(|spec| {
                let last = self.last_t_ns.get(&spec.id).copied();
                let (status, reason) = match last {
                    None => (HealthStatus::NoData, "no frame accepted yet".to_owned()),
                    Some(t) if now_t_ns.saturating_sub(t) > spec.stale_after_ns => (
                        HealthStatus::Stale,
                        format!(
                            "newest frame is {:.3} s old (limit {:.3} s)",
                            now_t_ns.saturating_sub(t) as f64 * 1e-9,
                            spec.stale_after_ns as f64 * 1e-9
                        ),
                    ),
                    Some(_) => (HealthStatus::Ok, String::new()),
                };
                SensorHealth {
                    sensor_id: spec.id.clone(),
                    kind: spec.kind,
                    status,
                    reason,
                    last_t_ns: last,
                }
            })
            .collect()
    }

    /// The state as far as raw measurements give it.
    pub fn state(&self) -> LanderState {
        let Some(now) = self.newest_t_ns else {
            return LanderState::empty("no frame accepted yet", self.health(0));
        };
        let missing = |what: &str| Unavailable::new(format!("no {what} frame accepted yet"));
        let mut state = LanderState::empty(NOT_ESTIMATED, self.health(now));
        state.t_ns = now;
        state.position_map_m = match &self.nav_fix {
            Some((_, fix)) => Ok(VectorEstimate {
                value: fix.position_map_m,
                covariance: Some(Matrix3::from_diagonal(
                    &fix.sigma_m.component_mul(&fix.sigma_m),
                )),
                source: "nav_fix",
            }),
            None => Err(missing("nav_fix")),
        };
        state.attitude = match &self.star_tracker {
            Some((_, fix)) => Ok(AttitudeEstimate {
                attitude: fix.attitude,
                covariance: Some(Matrix3::identity() * fix.sigma_rad * fix.sigma_rad),
                source: "star_tracker",
            }),
            None => Err(missing("star_tracker")),
        };
        state.angular_rate_body_rad_s = match &self.imu {
            Some((_, sample)) => Ok(VectorEstimate {
                value: sample.angular_rate_body_rad_s,
                covariance: None,
                source: "imu",
            }),
            None => Err(missing("imu")),
        };
        state
    }
}

fn keep_newest<T: Clone>(slot: &mut Option<(u64, T)>, t_ns: u64, value: &T) {
    if slot.as_ref().is_none_or(|(t, _)| *t <= t_ns) {
        *slot = Some((t_ns, value.clone()));
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{UnitQuaternion, Vector3};

    use super::*;
    use crate::frame::FrameHeader;

    fn id(s: &str) -> SensorId {
        SensorId::new(s).unwrap_or_else(|e| panic!("{e}"))
    }

    fn frame(sensor: &str, t_ns: u64, payload: Payload) -> Frame {
        Frame {
            header: FrameHeader {
                t_ns,
                sensor_id: id(sensor),
                seq: 0,
            },
            payload,
        }
    }

    #[test]
    fn reports_raw_measurements_and_why_the_rest_is_missing() {
        let mut latest = LatestMeasurements::new(vec![
            SensorSpec {
                id: id("nav0"),
                kind: SensorKind::NavFix,
                stale_after_ns: 2_000_000_000,
            },
            SensorSpec {
                id: id("st0"),
                kind: SensorKind::StarTracker,
                stale_after_ns: 1_000_000_000,
            },
        ]);
        let s = latest.state();
        assert!(s.position_map_m.is_err());
        assert_eq!(s.sensors[0].status, HealthStatus::NoData);

        latest.update(&frame(
            "nav0",
            1_000,
            Payload::NavFix(NavFix {
                position_map_m: Vector3::new(1.0, 2.0, 300.0),
                sigma_m: Vector3::new(2.0, 2.0, 3.0),
            }),
        ));
        let s = latest.state();
        let pos = s
            .position_map_m
            .clone()
            .unwrap_or_else(|u| panic!("{}", u.reason));
        assert_eq!(pos.value, Vector3::new(1.0, 2.0, 300.0));
        assert_eq!(pos.covariance.map(|c| c[(2, 2)]), Some(9.0));
        assert!(s.attitude.is_err());
        assert!(s.velocity_map_m_s.is_err());
        assert!(latest.pose_body_to_map().is_err());

        latest.update(&frame(
            "st0",
            3_000_000_000,
            Payload::StarTracker(StarTrackerFix {
                attitude: UnitQuaternion::identity(),
                sigma_rad: 1e-4,
            }),
        ));
        assert!(latest.pose_body_to_map().is_ok());
        let s = latest.state();
        assert_eq!(s.t_ns, 3_000_000_000);
        // The nav fix is now 3 s old against a 2 s limit.
        assert_eq!(s.sensors[0].status, HealthStatus::Stale);
        assert_eq!(s.sensors[1].status, HealthStatus::Ok);
    }
}
