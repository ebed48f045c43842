//! The lander state on iceoryx2: `<prefix>/pinpoint/v1/state`, one [`ShmLanderState`] per
//! snapshot, for the guidance computer on the same host.
//!
//! iceoryx2 ports are not `Send`, so the publisher is made and used on the pipeline thread,
//! right where each snapshot is made. A failure to publish is logged (at most once per second
//! of failures) and counted; it never stops the pipeline.

use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;

use pinpoint_proto::convert::{outputs, shm_state};
use pinpoint_proto::shm::{self, ShmError, ShmHeader, ShmLanderState};

use crate::snapshot::Snapshot;

/// Publishes each snapshot's state.
pub struct ShmStatePublisher {
    // Field order is drop order: the port goes before its service and node.
    publisher: Publisher<ipc::Service, ShmLanderState, ShmHeader>,
    _service: shm::StateService,
    _node: Node<ipc::Service>,
    name: String,
    failures: u64,
    last_warning: Option<Instant>,
}

impl std::fmt::Debug for ShmStatePublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmStatePublisher")
            .field("name", &self.name)
            .field("failures", &self.failures)
            .finish_non_exhaustive()
    }
}

impl ShmStatePublisher {
    pub fn new(prefix: &str) -> Result<Self, ShmError> {
        let node = shm::node()?;
        let service = shm::open_state(&node, prefix)?;
        let name = shm::service_name(prefix, shm::STATE_TOPIC);
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| ShmError::Port {
                port: "publisher",
                name: name.clone(),
                detail: format!("{e:?}"),
            })?;
        Ok(ShmStatePublisher {
            publisher,
            _service: service,
            _node: node,
            name,
            failures: 0,
            last_warning: None,
        })
    }

    /// Sends the snapshot's state; a failure is logged and counted.
    pub fn publish(&mut self, snapshot: &Snapshot) {
        if let Err(e) = self.send(snapshot) {
            self.failures += 1;
            if self
                .last_warning
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
            {
                tracing::warn!(failures = self.failures, "state topic: {e}");
                self.last_warning = Some(Instant::now());
            }
        }
    }

    fn send(&self, snapshot: &Snapshot) -> Result<(), ShmError> {
        let state = outputs::lander_state(&snapshot.state, snapshot.seq);
        let (header, payload) = shm_state::to_shm(&state);
        let send_error = |e: &dyn std::fmt::Debug| ShmError::Send {
            name: self.name.clone(),
            detail: format!("{e:?}"),
        };
        let mut sample = self.publisher.loan_uninit().map_err(|e| send_error(&e))?;
        *sample.user_header_mut() = header;
        sample
            .write_payload(payload)
            .send()
            .map_err(|e| send_error(&e))?;
        Ok(())
    }
}
