//! Ingest counters: accepted per sensor and transport, rejected per sensor and reason, queue
//! drops, frames lost upstream (seq gaps, [`SeqTracker`]), newest frame time. Read by
//! /api/v1/stats, /metrics and GetStats.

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
    /// Frames that never reached the service, from gaps in the sensor's seq.
    pub lost: u64,
    pub seq: SeqTracker,
    pub rejected: BTreeMap<&'static str, u64>,
    pub last_t_ns: Option<u64>,
    pub last_accepted_at: Option<Instant>,
}

/// Counts the frames a sensor's publisher sent that never arrived, from its per-sensor `seq`
/// (consecutive from every publisher of the contract).
///
/// After seq N, a frame with seq N + 1 + k means k frames were lost on the way (an iceoryx2
/// subscriber buffer that overflowed, a dropped connection). A seq that repeats counts nothing;
/// one that goes back is a publisher restart (or a second publisher) and restarts the count
/// from there, so a restart at 0 never counts as a gap of billions. The first frame counts
/// nothing: what was sent before the service started is not lost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqTracker {
    last: Option<u64>,
}

impl SeqTracker {
    /// Notes a frame's seq; returns how many frames went missing just before it.
    pub fn observe(&mut self, seq: u64) -> u64 {
        let lost = match self.last {
            Some(last) if seq > last => seq - last - 1,
            // First frame, a repeat, or a reset.
            _ => 0,
        };
        self.last = Some(seq);
        lost
    }

    /// The newest seq seen.
    pub fn last(&self) -> Option<u64> {
        self.last
    }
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
        seq: u64,
        transport: Transport,
        now: Instant,
    ) {
        self.count_seq(Some(sensor_id), seq);
        let c = self.entry(Some(sensor_id));
        match transport {
            Transport::Shm => c.accepted_shm += 1,
            Transport::Grpc => c.accepted_grpc += 1,
        }
        c.last_t_ns = Some(c.last_t_ns.map_or(t_ns, |t| t.max(t_ns)));
        c.last_accepted_at = Some(now);
    }

    /// Notes the seq of a frame of `sensor_id` that arrived (accepted, or rejected with a seq
    /// that could be read), counting the gap before it as lost. Ids that are not configured
    /// share one row, whose seqs mean nothing together: they are not tracked.
    pub fn count_seq(&mut self, sensor_id: Option<&str>, seq: u64) {
        let c = self.entry(sensor_id);
        if c.kind.is_none() {
            return;
        }
        c.lost += c.seq.observe(seq);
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

    pub fn lost_total(&self) -> u64 {
        self.sensors.values().map(|c| c.lost).sum()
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
                    lost: c.lost,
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
            lost_total: self.lost_total(),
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
        s.count_accepted("imu0", 5, 1, Transport::Shm, Instant::now());
        s.count_accepted("imu0", 3, 2, Transport::Grpc, Instant::now());
        assert_eq!(s.sensors["imu0"].accepted(), 2);
        assert_eq!(s.sensors["imu0"].last_t_ns, Some(5));
    }

    #[test]
    fn seq_gaps_count_as_lost_repeats_and_resets_do_not() {
        let mut t = SeqTracker::default();
        assert_eq!(t.observe(100), 0, "the first frame counts nothing");
        assert_eq!(t.observe(101), 0);
        assert_eq!(t.observe(105), 3, "102, 103, 104 missing");
        assert_eq!(t.observe(105), 0, "a repeat");
        assert_eq!(t.observe(106), 0, "a repeat does not hide the next frame");
        assert_eq!(t.observe(0), 0, "a publisher restart at 0");
        assert_eq!(t.last(), Some(0));
        assert_eq!(t.observe(1), 0);
        assert_eq!(t.observe(3), 1, "counting restarts from the reset");
        assert_eq!(t.observe(u64::MAX), u64::MAX - 4, "no overflow at the top");
    }

    #[test]
    fn lost_frames_are_counted_per_sensor_and_in_the_wire_form() {
        let mut s = IngestStats::new([("imu0", SensorKind::Imu), ("alt0", SensorKind::Altimeter)]);
        let now = Instant::now();
        for seq in [1, 2, 5, 6, 6, 0, 1, 2] {
            s.count_accepted("imu0", seq, seq, Transport::Shm, now);
        }
        s.count_accepted("alt0", 1, 7, Transport::Grpc, now);
        // A rejected frame that arrived fills its seq: it is rejected, not lost.
        s.count_seq(Some("alt0"), 8);
        s.count_rejected(Some("alt0"), "not_finite");
        s.count_accepted("alt0", 2, 10, Transport::Grpc, now);
        // Unconfigured ids share a row whose seqs are not compared.
        s.count_seq(Some("ghost"), 1);
        s.count_seq(Some("ghost2"), 1000);
        assert_eq!(s.sensors["imu0"].lost, 2);
        assert_eq!(s.sensors["alt0"].lost, 1);
        assert_eq!(s.sensors[UNKNOWN_SENSOR].lost, 0);
        assert_eq!(s.lost_total(), 3);
        let wire = s.to_wire(now, 0);
        assert_eq!(wire.lost_total, 3);
        let imu = wire.sensors.iter().find(|x| x.sensor_id == "imu0");
        assert_eq!(imu.map(|x| x.lost), Some(2));
    }
}
