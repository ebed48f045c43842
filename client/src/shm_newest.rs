//! A subscriber to one of pinpointd's iceoryx2 out-topics (state, sites) that wants only the
//! newest sample: [`crate::ShmStateSubscriber`] and [`crate::ShmSitesSubscriber`] decode what
//! this hands them.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use pinpoint_proto::shm::{self, ShmError, ShmHeader};

/// How often [`NewestSubscriber::next`] looks for a new sample while it waits.
const POLL: Duration = Duration::from_millis(2);

/// Opens (or creates) an out-topic of a prefix (`shm::open_state`, `shm::open_sites`).
pub(crate) type OpenTopic<P> =
    fn(&Node<ipc::Service>, &str) -> Result<PortFactory<ipc::Service, P, ShmHeader>, ShmError>;

pub(crate) struct NewestSubscriber<P: Debug + ZeroCopySend + 'static> {
    // Field order is drop order: the port goes before its service and node.
    subscriber: Subscriber<ipc::Service, P, ShmHeader>,
    _service: PortFactory<ipc::Service, P, ShmHeader>,
    _node: Node<ipc::Service>,
    name: String,
}

impl<P: Debug + ZeroCopySend + 'static> NewestSubscriber<P> {
    /// Subscribes to `<prefix>/pinpoint/v1/<topic>`, opened by `open`, with a queue of
    /// `buffer` samples.
    pub(crate) fn new(
        prefix: &str,
        topic: &str,
        buffer: usize,
        open: OpenTopic<P>,
    ) -> Result<Self, ShmError> {
        let node = shm::node()?;
        let service = open(&node, prefix)?;
        let name = shm::service_name(prefix, topic);
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| ShmError::Port {
                port: "subscriber",
                name: name.clone(),
                detail: format!("{e:?}"),
            })?;
        Ok(NewestSubscriber {
            subscriber,
            _service: service,
            _node: node,
            name,
        })
    }

    /// The service name subscribed to.
    pub(crate) fn name(&self) -> &str {
        &self.name
    }

    /// The newest sample received, decoded by `decode`, skipping older ones still queued;
    /// waits up to `timeout` for one. `Ok(None)` when none arrived in time.
    pub(crate) fn next<T, E>(
        &self,
        timeout: Duration,
        decode: impl Fn(&ShmHeader, &P) -> Result<T, E>,
    ) -> Result<Option<Result<T, E>>, ShmError> {
        let deadline = Instant::now() + timeout;
        loop {
            let mut newest = None;
            while let Some(sample) = self.subscriber.receive().map_err(|e| ShmError::Receive {
                name: self.name.clone(),
                detail: format!("{e:?}"),
            })? {
                newest = Some(decode(sample.user_header(), sample.payload()));
            }
            if newest.is_some() {
                return Ok(newest);
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            std::thread::sleep(POLL);
        }
    }
}
