//! Ingest: frames from iceoryx2 ([`shm`]) and gRPC ([`grpc`]) pass one [`Ingestor`], which
//! validates them (`pinpoint_proto::convert`), counts them ([`stats`]) and queues them per
//! sensor ([`queues`]) for the pipeline.

pub mod grpc;
pub mod queues;
pub mod shm;
pub mod stats;

use std::sync::{Arc, Mutex, OnceLock, PoisonError};
use std::time::{Duration, Instant};

use prost::Message;

use pinpoint_core::frame::Frame;
use pinpoint_proto::convert::{FrameGate, Rejection, wire};
use pinpoint_proto::v1;

use crate::api::metrics::{Histogram, SHM_INGEST_BUCKETS_S};
use crate::config::Config;
use queues::FrameQueues;
use stats::{IngestStats, Transport};

/// The single entry point for frames, shared by every transport.
#[derive(Debug)]
pub struct Ingestor {
    gate: Mutex<FrameGate>,
    stats: Mutex<IngestStats>,
    queues: Arc<FrameQueues>,
    /// `--record`: accepted frames are copied here.
    recorder: OnceLock<Arc<crate::record::Recorder>>,
    /// iceoryx2 publish -> accepted (`pinpoint_shm_ingest_seconds`).
    shm_ingest: Histogram,
}

impl Ingestor {
    pub fn new(config: &Config) -> Self {
        Ingestor {
            gate: Mutex::new(FrameGate::new(config.gate_config())),
            stats: Mutex::new(IngestStats::new(
                config.sensors.iter().map(|s| (s.id.as_str(), s.kind)),
            )),
            queues: Arc::new(FrameQueues::with_sensors(
                config.ingest.queue_capacity,
                config.sensors.iter().map(|s| s.id.as_str()),
            )),
            recorder: OnceLock::new(),
            shm_ingest: Histogram::with_bounds(&SHM_INGEST_BUCKETS_S),
        }
    }

    /// Records the publish -> accepted time of an iceoryx2 frame accepted now, from its
    /// header's `publish_mono_ns`. Unstamped (0) and future stamps (a clock that is not the
    /// host's monotonic one) are not recorded. Never blocks.
    pub fn observe_shm_ingest(&self, publish_mono_ns: u64) {
        if publish_mono_ns == 0 {
            return;
        }
        let now = pinpoint_proto::shm::monotonic_now_ns();
        if let Some(ns) = now.checked_sub(publish_mono_ns) {
            self.shm_ingest.observe(Duration::from_nanos(ns));
        }
    }

    /// The iceoryx2 publish -> accepted histogram (for `/metrics`).
    pub fn shm_ingest_latency(&self) -> &Histogram {
        &self.shm_ingest
    }

    /// Copies every frame accepted from now on to `recorder` (once; later calls do nothing).
    pub fn record_to(&self, recorder: Arc<crate::record::Recorder>) {
        let _ = self.recorder.set(recorder);
    }

    /// The `--record` recorder, if any.
    pub fn recorder(&self) -> Option<&Arc<crate::record::Recorder>> {
        self.recorder.get()
    }

    pub fn queues(&self) -> &FrameQueues {
        &self.queues
    }

    /// The queues, shared (for the `/metrics` queue-depth gauges).
    pub fn shared_queues(&self) -> Arc<FrameQueues> {
        self.queues.clone()
    }

    pub fn max_frame_bytes(&self) -> usize {
        self.gate
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .max_frame_bytes()
    }

    /// A copy of the counters.
    pub fn stats(&self) -> IngestStats {
        self.stats
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// A protobuf frame: size check, conversion, gate, queue.
    pub fn submit_wire(
        &self,
        frame: &v1::SensorFrame,
        transport: Transport,
    ) -> Result<(), Rejection> {
        let size_check = self
            .gate
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .check_size(frame.encoded_len());
        let converted = size_check
            .map_err(|error| Rejection {
                sensor_id: wire::wire_header(frame).map(|h| h.sensor_id.clone()),
                error,
            })
            .and_then(|()| wire::frame_from_wire(frame));
        self.submit_with_seq(
            converted,
            transport,
            wire::wire_header(frame).map(|h| h.seq),
        )
    }

    /// A frame converted by the transport (or its rejection): gate, count, queue.
    pub fn submit(
        &self,
        converted: Result<Frame, Rejection>,
        transport: Transport,
    ) -> Result<(), Rejection> {
        self.submit_with_seq(converted, transport, None)
    }

    /// As [`Ingestor::submit`], with the seq the frame's header claims (read by the transport
    /// before conversion): a rejected frame's seq still counts as arrived, so it is not also
    /// counted as lost upstream.
    pub fn submit_with_seq(
        &self,
        converted: Result<Frame, Rejection>,
        transport: Transport,
        claimed_seq: Option<u64>,
    ) -> Result<(), Rejection> {
        let admitted = converted.and_then(|frame| {
            self.gate
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .admit(&frame)
                .map(|()| frame)
        });
        match admitted {
            Ok(frame) => {
                let id = frame.header.sensor_id.as_str().to_owned();
                let t_ns = frame.header.t_ns;
                let seq = frame.header.seq;
                let now = Instant::now();
                if let Some(r) = self.recorder.get() {
                    r.frame(&frame);
                }
                self.stats
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .count_accepted(&id, t_ns, seq, transport, now);
                let dropped = self.queues.push_at(frame, now);
                if dropped > 0 {
                    self.stats
                        .lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .count_dropped(&id, dropped);
                }
                Ok(())
            }
            Err(rejection) => {
                tracing::debug!(
                    sensor = rejection.sensor_id.as_deref().unwrap_or("?"),
                    reason = rejection.error.reason_code(),
                    "frame rejected: {}",
                    rejection.error
                );
                Err(self.reject(rejection, claimed_seq))
            }
        }
    }

    /// Counts a rejection (also one found before conversion, e.g. an oversized shared-memory
    /// sample), with the seq its header claims when it could be read.
    pub fn reject(&self, rejection: Rejection, claimed_seq: Option<u64>) -> Rejection {
        let mut stats = self.stats.lock().unwrap_or_else(PoisonError::into_inner);
        let id = rejection.sensor_id.as_deref();
        if let Some(seq) = claimed_seq {
            stats.count_seq(id, seq);
        }
        stats.count_rejected(id, rejection.error.reason_code());
        drop(stats);
        rejection
    }

    pub fn check_size(&self, bytes: usize) -> Result<(), pinpoint_proto::convert::FrameError> {
        self.gate
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .check_size(bytes)
    }
}
