//! Ingest: frames from iceoryx2 ([`shm`]) and gRPC ([`grpc`]) pass one [`Ingestor`], which
//! validates them (`pinpoint_proto::convert`), counts them ([`stats`]) and queues them per
//! sensor ([`queues`]) for the pipeline.

pub mod grpc;
pub mod queues;
pub mod shm;
pub mod stats;

use std::sync::{Arc, Mutex, OnceLock, PoisonError};
use std::time::Instant;

use prost::Message;

use pinpoint_core::frame::Frame;
use pinpoint_proto::convert::{FrameGate, Rejection, wire};
use pinpoint_proto::v1;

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
        }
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
        self.submit(converted, transport)
    }

    /// A frame converted by the transport (or its rejection): gate, count, queue.
    pub fn submit(
        &self,
        converted: Result<Frame, Rejection>,
        transport: Transport,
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
                let now = Instant::now();
                if let Some(r) = self.recorder.get() {
                    r.frame(&frame);
                }
                self.stats
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .count_accepted(&id, t_ns, transport, now);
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
                self.stats
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .count_rejected(
                        rejection.sensor_id.as_deref(),
                        rejection.error.reason_code(),
                    );
                Err(rejection)
            }
        }
    }

    /// Counts a rejection found before conversion (e.g. an oversized shared-memory sample).
    pub fn reject(&self, rejection: Rejection) -> Rejection {
        self.stats
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .count_rejected(
                rejection.sensor_id.as_deref(),
                rejection.error.reason_code(),
            );
        rejection
    }

    pub fn check_size(&self, bytes: usize) -> Result<(), pinpoint_proto::convert::FrameError> {
        self.gate
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .check_size(bytes)
    }
}
