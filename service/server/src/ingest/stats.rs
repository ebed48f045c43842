//! Ingest counters: accepted per sensor and transport, rejected per sensor and reason, queue
//! drops, newest frame time. Read by /api/v1/stats, /metrics and GetStats.

use std::collections::BTreeMap;
use std::time::Instant;

use pinpoint_core::sensor::SensorKind;
use pinpoint_proto::v1;

/// The label rejections are counted under when the sensor id is missing or not configured.
pub const UNKNOWN_SENSOR: &str = "<unknown>";

/// Which way a frame came in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    Shm,
    Grpc,
}

#[derive(Debug, Clone, Default)]
pub struct SensorCounters {
    pub kind: Option<SensorKind>,
    pub accepted_shm: u64,
    pub accepted_grpc: u64,
    pub queue_dropped: u64,
    pub rejected: BTreeMap<&'static str, u64>,
    pub last_t_ns: Option<u64>,
    pub last_accepted_at: Option<Instant>,
}

impl SensorCounters {
    pub fn accepted(&self) -> u64 {
        self.accepted_shm + self.accepted_grpc
    }
}

/// All counters, keyed by sensor id (configured ids, plus [`UNKNOWN_SENSOR`]).
#[derive(Debug, Clone)]
pub struct IngestStats {
    pub sensors: BTreeMap<String, SensorCounters>,
    pub started: Instant,
}

impl IngestStats {
    pub fn new<'a>(configured: impl IntoIterator<Item = (&'a str, SensorKind)>) -> Self {
        let mut sensors: BTreeMap<String, SensorCounters> = configured
            .into_iter()
            .map(|(id, kind)| {
                (
                    id.to_owned(),
                    SensorCounters {
                        kind: Some(kind),
                        ..Default::default()
                    },
                )
            })
            .collect();
        sensors.insert(UNKNOWN_SENSOR.to_owned(), SensorCounters::default());
        IngestStats {
            sensors,
            started: Instant::now(),
        }
    }

    /// The counters of a sensor id; ids that are not configured share [`UNKNOWN_SENSOR`], so a
    /// flood of made-up ids cannot grow the table.
    fn entry(&mut self, sensor_id: Option<&str>) -> &mut SensorCounters {
        let key = match sensor_id {
            Some(id) if self.sensors.contains_key(id) && id != UNKNOWN_SENSOR => id.to_owned(),
            _ => UNKNOWN_SENSOR.to_owned(),
        };
        self.sensors.entry(key).or_default()
    }

    pub fn count_accepted(
        &mut self,
        sensor_id: &str,
        t_ns: u64,
        transport: Transport,
        now: Instant,
    ) {
        let c = self.entry(Some(sensor_id));
        match transport {
            Transport::Shm => c.accepted_shm += 1,
            Transport::Grpc => c.accepted_grpc += 1,
        }
        c.last_t_ns = Some(c.last_t_ns.map_or(t_ns, |t| t.max(t_ns)));
        c.last_accepted_at = Some(now);
    }

    pub fn count_rejected(&mut self, sensor_id: Option<&str>, reason: &'static str) {
        *self.entry(sensor_id).rejected.entry(reason).or_insert(0) += 1;
    }

    pub fn count_dropped(&mut self, sensor_id: &str, n: u64) {
        self.entry(Some(sensor_id)).queue_dropped += n;
    }

    pub fn accepted_total(&self) -> u64 {
        self.sensors.values().map(SensorCounters::accepted).sum()
    }

    pub fn rejected_total(&self) -> u64 {
        self.sensors
            .values()
            .flat_map(|c| c.rejected.values())
            .sum()
    }

    pub fn dropped_total(&self) -> u64 {
        self.sensors.values().map(|c| c.queue_dropped).sum()
    }

    /// The wire form, with ages measured at `now`.
    pub fn to_wire(&self, now: Instant, snapshots_published: u64) -> v1::Stats {
        v1::Stats {
            sensors: self
                .sensors
                .iter()
                .map(|(id, c)| v1::SensorStats {
                    sensor_id: id.clone(),
                    kind: c.kind.map(|k| k.as_str().to_owned()).unwrap_or_default(),
                    accepted: c.accepted(),
                    accepted_shm: c.accepted_shm,
                    accepted_grpc: c.accepted_grpc,
                    queue_dropped: c.queue_dropped,
                    rejected: c
                        .rejected
                        .iter()
                        .map(|(reason, count)| v1::RejectionCount {
                            reason: (*reason).to_owned(),
                            count: *count,
                        })
                        .collect(),
                    last_t_ns: c.last_t_ns,
                    last_frame_age_s: c
                        .last_accepted_at
                        .map(|t| now.saturating_duration_since(t).as_secs_f64()),
                })
                .collect(),
            accepted_total: self.accepted_total(),
            rejected_total: self.rejected_total(),
            queue_dropped_total: self.dropped_total(),
            snapshots_published,
            uptime_s: now.saturating_duration_since(self.started).as_secs_f64(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unconfigured_ids_share_one_row() {
        let mut s = IngestStats::new([("imu0", SensorKind::Imu)]);
        s.count_rejected(Some("imu0"), "not_finite");
        s.count_rejected(Some("ghost1"), "unknown_sensor");
        s.count_rejected(Some("ghost2"), "unknown_sensor");
        s.count_rejected(None, "empty");
        assert_eq!(s.sensors.len(), 2);
        assert_eq!(s.sensors[UNKNOWN_SENSOR].rejected["unknown_sensor"], 2);
        assert_eq!(s.rejected_total(), 4);
        s.count_accepted("imu0", 5, Transport::Shm, Instant::now());
        s.count_accepted("imu0", 3, Transport::Grpc, Instant::now());
        assert_eq!(s.sensors["imu0"].accepted(), 2);
        assert_eq!(s.sensors["imu0"].last_t_ns, Some(5));
    }
}
