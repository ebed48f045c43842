//! Bounded per-sensor frame queues between ingest and the pipeline.
//!
//! Drop policy: when a sensor's queue is full the oldest frame of that sensor is dropped (and
//! counted by the caller), so a burst from one sensor never delays or evicts another's frames.
//! Memory stays bounded: at most `capacity` frames per sensor id, and only admitted frames
//! (configured ids) are queued.
//!
//! Each frame is queued with the instant it was accepted, so the pipeline can measure the
//! frame-to-state latency (`pinpoint_frame_to_state_seconds`).

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, PoisonError};
use std::time::{Duration, Instant};

use pinpoint_core::frame::Frame;

/// A queued frame, the instant it was accepted and its push order.
type Queued = (Frame, Instant, u64);

#[derive(Debug)]
pub struct FrameQueues {
    capacity: usize,
    /// Each frame with its acceptance instant and its push order (across sensors).
    queues: Mutex<BTreeMap<String, VecDeque<Queued>>>,
    /// The next push order number (taken under the `queues` lock).
    pushed: AtomicU64,
    ready: Condvar,
}

impl FrameQueues {
    pub fn new(capacity: usize) -> Self {
        Self::with_sensors(capacity, [])
    }

    /// Queues with an (empty) entry for each of `sensors` from the start, so every configured
    /// sensor has a depth to report before its first frame.
    pub fn with_sensors<'a>(capacity: usize, sensors: impl IntoIterator<Item = &'a str>) -> Self {
        FrameQueues {
            capacity: capacity.max(1),
            queues: Mutex::new(
                sensors
                    .into_iter()
                    .map(|id| (id.to_owned(), VecDeque::new()))
                    .collect(),
            ),
            pushed: AtomicU64::new(0),
            ready: Condvar::new(),
        }
    }

    /// Frames held per sensor at most.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Frames waiting now, per sensor id.
    pub fn depths(&self) -> Vec<(String, usize)> {
        let queues = self.queues.lock().unwrap_or_else(PoisonError::into_inner);
        queues.iter().map(|(id, q)| (id.clone(), q.len())).collect()
    }

    /// Queues a frame accepted now; returns how many old frames of its sensor were dropped to
    /// make room.
    pub fn push(&self, frame: Frame) -> u64 {
        self.push_at(frame, Instant::now())
    }

    /// Queues a frame accepted at `accepted_at`; returns how many old frames of its sensor were
    /// dropped to make room.
    pub fn push_at(&self, frame: Frame, accepted_at: Instant) -> u64 {
        let mut queues = self.queues.lock().unwrap_or_else(PoisonError::into_inner);
        let q = queues
            .entry(frame.header.sensor_id.as_str().to_owned())
            .or_default();
        let mut dropped = 0;
        while q.len() >= self.capacity {
            q.pop_front();
            dropped += 1;
        }
        let order = self.pushed.fetch_add(1, Ordering::Relaxed);
        q.push_back((frame, accepted_at, order));
        drop(queues);
        self.ready.notify_one();
        dropped
    }

    /// Waits up to `timeout` for frames, then takes everything queued, merged in time order,
    /// each with the instant it was accepted.
    pub fn drain(&self, timeout: Duration) -> Vec<(Frame, Instant)> {
        let queues = self.queues.lock().unwrap_or_else(PoisonError::into_inner);
        let (mut queues, _) = self
            .ready
            .wait_timeout_while(queues, timeout, |q| q.values().all(VecDeque::is_empty))
            .unwrap_or_else(PoisonError::into_inner);
        let mut out: Vec<Queued> = queues.values_mut().flat_map(|q| q.drain(..)).collect();
        drop(queues);
        // Frames of equal time keep their arrival order (also across sensors), so a time-ordered
        // stream is processed in the same order however it is split into drains.
        out.sort_by_key(|(f, _, order)| (f.header.t_ns, *order));
        out.into_iter().map(|(f, at, _)| (f, at)).collect()
    }

    /// Wakes a waiting [`FrameQueues::drain`] (used at shutdown).
    pub fn wake(&self) {
        self.ready.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use pinpoint_core::frame::{FrameHeader, ImuSample, Payload};
    use pinpoint_core::sensor::SensorId;

    fn frame(id: &str, t_ns: u64) -> Frame {
        Frame {
            header: FrameHeader {
                t_ns,
                sensor_id: SensorId::new(id).unwrap_or_else(|e| panic!("{e}")),
                seq: t_ns,
            },
            payload: Payload::Imu(ImuSample {
                angular_rate_body_rad_s: Vector3::zeros(),
                specific_force_body_m_s2: Vector3::zeros(),
            }),
        }
    }

    #[test]
    fn full_queue_drops_the_oldest_of_that_sensor_only() {
        let q = FrameQueues::with_sensors(2, ["a", "c"]);
        assert_eq!(q.depths(), [("a".into(), 0), ("c".into(), 0)]);
        assert_eq!(q.push(frame("a", 1)), 0);
        assert_eq!(q.push(frame("a", 2)), 0);
        assert_eq!(q.push(frame("b", 0)), 0);
        assert_eq!(q.push(frame("a", 3)), 1);
        assert_eq!(
            q.depths(),
            [("a".into(), 2), ("b".into(), 1), ("c".into(), 0)]
        );
        let out = q.drain(Duration::ZERO);
        assert_eq!(q.depths()[0], ("a".into(), 0));
        let times: Vec<(String, u64)> = out
            .iter()
            .map(|(f, _)| (f.header.sensor_id.to_string(), f.header.t_ns))
            .collect();
        assert_eq!(times, [("b".into(), 0), ("a".into(), 2), ("a".into(), 3)]);
        assert!(q.drain(Duration::from_millis(1)).is_empty());
    }
}
