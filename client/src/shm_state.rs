//! Subscribe to pinpointd's lander state over iceoryx2 (`<prefix>/pinpoint/v1/state`), as a
//! guidance computer on the same host would. Each state is checked and returned as the
//! protobuf `LanderState`, the same message `GetState` answers.

use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use pinpoint_proto::convert::shm_state::{self, StateDecodeError};
use pinpoint_proto::shm::{self, ShmError, ShmHeader, ShmLanderState};
use pinpoint_proto::v1;

/// How often [`ShmStateSubscriber::next`] looks for a new state while it waits.
const POLL: Duration = Duration::from_millis(2);

/// Why no state could be read.
#[derive(Debug, thiserror::Error)]
pub enum ShmStateError {
    #[error(transparent)]
    Shm(#[from] ShmError),
    #[error("state received on {name:?} is malformed: {source}")]
    Malformed {
        name: String,
        source: StateDecodeError,
    },
}

/// A subscriber to the state topic of one prefix.
pub struct ShmStateSubscriber {
    // Field order is drop order: the port goes before its service and node.
    subscriber: Subscriber<ipc::Service, ShmLanderState, ShmHeader>,
    _service: shm::StateService,
    _node: Node<ipc::Service>,
    name: String,
}

impl std::fmt::Debug for ShmStateSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmStateSubscriber")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl ShmStateSubscriber {
    pub fn new(prefix: &str) -> Result<Self, ShmStateError> {
        let node = shm::node()?;
        let service = shm::open_state(&node, prefix)?;
        let name = shm::service_name(prefix, shm::STATE_TOPIC);
        let subscriber = service
            .subscriber_builder()
            .buffer_size(shm::STATE_SUBSCRIBER_BUFFER)
            .create()
            .map_err(|e| ShmError::Port {
                port: "subscriber",
                name: name.clone(),
                detail: format!("{e:?}"),
            })?;
        Ok(ShmStateSubscriber {
            subscriber,
            _service: service,
            _node: node,
            name,
        })
    }

    /// The service name subscribed to.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The newest state received, skipping older ones still queued; waits up to `timeout` for
    /// one. `Ok(None)` when none arrived in time.
    pub fn next(&self, timeout: Duration) -> Result<Option<v1::LanderState>, ShmStateError> {
        let deadline = Instant::now() + timeout;
        loop {
            let mut newest = None;
            while let Some(sample) = self.subscriber.receive().map_err(|e| ShmError::Receive {
                name: self.name.clone(),
                detail: format!("{e:?}"),
            })? {
                newest = Some(shm_state::from_shm(sample.user_header(), sample.payload()));
            }
            if let Some(decoded) = newest {
                return decoded
                    .map(Some)
                    .map_err(|source| ShmStateError::Malformed {
                        name: self.name.clone(),
                        source,
                    });
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            std::thread::sleep(POLL);
        }
    }
}
