//! The lander state on iceoryx2: `<prefix>/pinpoint/v1/state`, one [`ShmLanderState`] per
//! snapshot, for the guidance computer on the same host.
//!
//! iceoryx2 ports are not `Send`, so the publisher is made and used on the pipeline thread,
//! right where each snapshot is made. A failure to publish is logged (at most once per second
//! of failures) and counted; it never stops the pipeline.

use pinpoint_proto::convert::{outputs, shm_state};
use pinpoint_proto::shm::{self, ShmError, ShmLanderState};

use super::shm_out::OutTopic;
use crate::snapshot::Snapshot;

/// Publishes each snapshot's state.
#[derive(Debug)]
pub struct ShmStatePublisher {
    topic: OutTopic<ShmLanderState>,
}

impl ShmStatePublisher {
    pub fn new(prefix: &str) -> Result<Self, ShmError> {
        Ok(ShmStatePublisher {
            topic: OutTopic::new(prefix, shm::STATE_TOPIC, shm::open_state)?,
        })
    }

    /// Sends the snapshot's state; a failure is logged and counted.
    pub fn publish(&mut self, snapshot: &Snapshot) {
        let state = outputs::lander_state(&snapshot.state, snapshot.seq);
        let (header, payload) = shm_state::to_shm(&state);
        if let Err(e) = self.topic.send(header, payload) {
            self.topic.failed("state", &e);
        }
    }
}
