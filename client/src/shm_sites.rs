//! Subscribe to pinpointd's landing sites over iceoryx2 (`<prefix>/pinpoint/v1/sites`), as a
//! guidance computer on the same host would. pinpointd sends the answer each time it changes;
//! the topic keeps the newest one, so a new subscriber gets the current answer at once. Each
//! answer is checked and returned as a [`SitesUpdate`]: the ranked sites as the protobuf
//! `LandingSites` that `GetLandingSite` answers (with the figures the message does not carry,
//! and the best site's egress path as `GetEgressPath(0)` gives it, its first waypoints at most),
//! or the reason there are none, the text of `GetLandingSite`'s UNAVAILABLE.

use std::time::Duration;

use pinpoint_proto::convert::shm_sites::{self, SitesDecodeError};
pub use pinpoint_proto::convert::shm_sites::{RankedSites, SiteDetail, SiteEgress, SitesUpdate};
use pinpoint_proto::shm::{self, ShmError, ShmLandingSites};

use crate::shm_newest::NewestSubscriber;

/// Why no sites could be read.
#[derive(Debug, thiserror::Error)]
pub enum ShmSitesError {
    #[error(transparent)]
    Shm(#[from] ShmError),
    #[error("sites received on {name:?} are malformed: {source}")]
    Malformed {
        name: String,
        source: SitesDecodeError,
    },
}

/// A subscriber to the sites topic of one prefix.
pub struct ShmSitesSubscriber {
    inner: NewestSubscriber<ShmLandingSites>,
}

impl std::fmt::Debug for ShmSitesSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmSitesSubscriber")
            .field("name", &self.name())
            .finish_non_exhaustive()
    }
}

impl ShmSitesSubscriber {
    pub fn new(prefix: &str) -> Result<Self, ShmSitesError> {
        Ok(ShmSitesSubscriber {
            inner: NewestSubscriber::new(
                prefix,
                shm::SITES_TOPIC,
                shm::SITES_SUBSCRIBER_BUFFER,
                shm::open_sites,
            )?,
        })
    }

    /// The service name subscribed to.
    pub fn name(&self) -> &str {
        self.inner.name()
    }

    /// The newest answer received, skipping older ones still queued; waits up to `timeout`
    /// for one. `Ok(None)` when none arrived in time.
    pub fn next(&self, timeout: Duration) -> Result<Option<SitesUpdate>, ShmSitesError> {
        match self.inner.next(timeout, shm_sites::from_shm)? {
            None => Ok(None),
            Some(decoded) => decoded
                .map(Some)
                .map_err(|source| ShmSitesError::Malformed {
                    name: self.name().to_owned(),
                    source,
                }),
        }
    }
}
