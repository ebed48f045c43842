//! Subscribe to pinpointd's lander state over iceoryx2 (`<prefix>/pinpoint/v1/state`), as a
//! guidance computer on the same host would. Each state is checked and returned as the
//! protobuf `LanderState`, the same message `GetState` answers.

use std::time::Duration;

use pinpoint_proto::convert::shm_state::{self, StateDecodeError};
use pinpoint_proto::shm::{self, ShmError, ShmLanderState};
use pinpoint_proto::v1;

use crate::shm_newest::NewestSubscriber;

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
    inner: NewestSubscriber<ShmLanderState>,
}

impl std::fmt::Debug for ShmStateSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmStateSubscriber")
            .field("name", &self.name())
            .finish_non_exhaustive()
    }
}

impl ShmStateSubscriber {
    pub fn new(prefix: &str) -> Result<Self, ShmStateError> {
        Ok(ShmStateSubscriber {
            inner: NewestSubscriber::new(
                prefix,
                shm::STATE_TOPIC,
                shm::STATE_SUBSCRIBER_BUFFER,
                shm::open_state,
            )?,
        })
    }

    /// The service name subscribed to.
    pub fn name(&self) -> &str {
        self.inner.name()
    }

    /// The newest state received, skipping older ones still queued; waits up to `timeout` for
    /// one. `Ok(None)` when none arrived in time.
    pub fn next(&self, timeout: Duration) -> Result<Option<v1::LanderState>, ShmStateError> {
        match self.inner.next(timeout, shm_state::from_shm)? {
            None => Ok(None),
            Some(decoded) => decoded
                .map(Some)
                .map_err(|source| ShmStateError::Malformed {
                    name: self.name().to_owned(),
                    source,
                }),
        }
    }
}
