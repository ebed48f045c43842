//! One of pinpointd's iceoryx2 out-topics (state, sites) from the publishing side: the port
//! with its service and node, and the failure count and rate-limited warning both topics keep.
//! [`super::shm_state::ShmStatePublisher`] and [`super::shm_sites::ShmSitesPublisher`] decide
//! what to send and when.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use pinpoint_proto::shm::{self, ShmError, ShmHeader};

/// Opens (or creates) an out-topic of a prefix (`shm::open_state`, `shm::open_sites`).
pub type OpenTopic<P> =
    fn(&Node<ipc::Service>, &str) -> Result<PortFactory<ipc::Service, P, ShmHeader>, ShmError>;

pub struct OutTopic<P: Debug + ZeroCopySend + 'static> {
    // Field order is drop order: the port goes before its service and node.
    publisher: Publisher<ipc::Service, P, ShmHeader>,
    _service: PortFactory<ipc::Service, P, ShmHeader>,
    _node: Node<ipc::Service>,
    name: String,
    failures: u64,
    last_warning: Option<Instant>,
}

impl<P: Debug + ZeroCopySend + 'static> Debug for OutTopic<P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OutTopic")
            .field("name", &self.name)
            .field("failures", &self.failures)
            .finish_non_exhaustive()
    }
}

impl<P: Debug + ZeroCopySend + 'static> OutTopic<P> {
    /// A publisher on `<prefix>/pinpoint/v1/<topic>`, opened by `open`.
    pub fn new(prefix: &str, topic: &str, open: OpenTopic<P>) -> Result<Self, ShmError> {
        let node = shm::node()?;
        let service = open(&node, prefix)?;
        let name = shm::service_name(prefix, topic);
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| ShmError::Port {
                port: "publisher",
                name: name.clone(),
                detail: format!("{e:?}"),
            })?;
        Ok(OutTopic {
            publisher,
            _service: service,
            _node: node,
            name,
            failures: 0,
            last_warning: None,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Failed sends so far.
    pub fn failures(&self) -> u64 {
        self.failures
    }

    /// Sends one sample.
    pub fn send(&self, header: ShmHeader, payload: P) -> Result<(), ShmError> {
        let send_error = |e: &dyn Debug| ShmError::Send {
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

    /// Hands the topic's history to subscribers that connected since the last send.
    pub fn update_connections(&self) -> Result<(), ShmError> {
        self.publisher
            .update_connections()
            .map_err(|e| ShmError::Send {
                name: self.name.clone(),
                detail: format!("cannot update connections: {e:?}"),
            })
    }

    /// Counts a failure and logs it (at most once a second); `what` names the topic.
    pub fn failed(&mut self, what: &str, e: &ShmError) {
        self.failures += 1;
        if self
            .last_warning
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
        {
            tracing::warn!(failures = self.failures, "{what} topic: {e}");
            self.last_warning = Some(Instant::now());
        }
    }
}
