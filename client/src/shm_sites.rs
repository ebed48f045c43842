//! Subscribe to pinpointd's landing sites over iceoryx2 (`<prefix>/pinpoint/v1/sites`), as a
//! guidance computer on the same host would. pinpointd sends the answer each time it changes;
//! the topic keeps the newest one, so a new subscriber gets the current answer at once. Each
//! answer is checked and returned as a [`SitesUpdate`]: the ranked sites as the protobuf
//! `LandingSites` that `GetLandingSite` answers (with the figures the message does not carry,
//! and the best site's egress path as `GetEgressPath(0)` gives it, its first waypoints at most),
//! or the reason there are none, the text of `GetLandingSite`'s UNAVAILABLE.

use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use pinpoint_proto::convert::shm_sites::{self, SitesDecodeError};
pub use pinpoint_proto::convert::shm_sites::{RankedSites, SiteDetail, SiteEgress, SitesUpdate};
use pinpoint_proto::shm::{self, ShmError, ShmHeader, ShmLandingSites};

/// How often [`ShmSitesSubscriber::next`] looks for a new answer while it waits.
const POLL: Duration = Duration::from_millis(2);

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
    // Field order is drop order: the port goes before its service and node.
    subscriber: Subscriber<ipc::Service, ShmLandingSites, ShmHeader>,
    _service: shm::SitesService,
    _node: Node<ipc::Service>,
    name: String,
}

impl std::fmt::Debug for ShmSitesSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmSitesSubscriber")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl ShmSitesSubscriber {
    pub fn new(prefix: &str) -> Result<Self, ShmSitesError> {
        let node = shm::node()?;
        let service = shm::open_sites(&node, prefix)?;
        let name = shm::service_name(prefix, shm::SITES_TOPIC);
        let subscriber = service
            .subscriber_builder()
            .buffer_size(shm::SITES_SUBSCRIBER_BUFFER)
            .create()
            .map_err(|e| ShmError::Port {
                port: "subscriber",
                name: name.clone(),
                detail: format!("{e:?}"),
            })?;
        Ok(ShmSitesSubscriber {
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

    /// The newest answer received, skipping older ones still queued; waits up to `timeout`
    /// for one. `Ok(None)` when none arrived in time.
    pub fn next(&self, timeout: Duration) -> Result<Option<SitesUpdate>, ShmSitesError> {
        let deadline = Instant::now() + timeout;
        loop {
            let mut newest = None;
            while let Some(sample) = self.subscriber.receive().map_err(|e| ShmError::Receive {
                name: self.name.clone(),
                detail: format!("{e:?}"),
            })? {
                newest = Some(shm_sites::from_shm(sample.user_header(), sample.payload()));
            }
            if let Some(decoded) = newest {
                return decoded
                    .map(Some)
                    .map_err(|source| ShmSitesError::Malformed {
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
