//! The landing sites on iceoryx2: `<prefix>/pinpoint/v1/sites`, one [`ShmLandingSites`] each
//! time the answer `GetLandingSite` would give changes (a new hazard assessment, or a new
//! reason there is none), for the guidance computer on the same host.
//!
//! Like the state topic's publisher, it is made and used on the pipeline thread (iceoryx2 ports
//! are not `Send`). Snapshots that carry the same assessment (the same `Arc`) or the same
//! reason are not republished: the topic keeps a history of one, so a subscriber that connects
//! late still gets the current answer. iceoryx2 hands the history to a new subscriber only when
//! the publisher updates its connections (which a send does), so the pipeline thread calls
//! [`ShmSitesPublisher::serve_new_subscribers`] on every turn of its loop, also when no frame
//! comes: a new subscriber has the answer within about 50 ms. A failure to publish is logged
//! (at most once per second of failures) and counted; it never stops the pipeline, and the
//! answer is tried again with the next snapshot.

use std::sync::Arc;
use std::time::{Duration, Instant};

use pinpoint_proto::convert::shm_sites::{self, SitesUpdate};
use pinpoint_proto::shm::{self, ShmError, ShmLandingSites};

use super::shm_out::OutTopic;

use crate::snapshot::{HazardSnapshot, Snapshot};

/// What was last published, to tell a changed answer from a repeated one.
#[derive(Debug)]
enum Published {
    Sites(Arc<HazardSnapshot>),
    Unavailable(String),
}

/// Publishes the landing-site answer when it changes.
pub struct ShmSitesPublisher {
    topic: OutTopic<ShmLandingSites>,
    last: Option<Published>,
    published: u64,
    last_connections_update: Instant,
}

/// How often [`ShmSitesPublisher::serve_new_subscribers`] looks for new subscribers at most.
const CONNECTIONS_PERIOD: Duration = Duration::from_millis(20);

impl std::fmt::Debug for ShmSitesPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmSitesPublisher")
            .field("topic", &self.topic)
            .field("published", &self.published)
            .finish_non_exhaustive()
    }
}

impl ShmSitesPublisher {
    pub fn new(prefix: &str) -> Result<Self, ShmError> {
        Ok(ShmSitesPublisher {
            topic: OutTopic::new(prefix, shm::SITES_TOPIC, shm::open_sites)?,
            last: None,
            published: 0,
            last_connections_update: Instant::now(),
        })
    }

    /// Answers sent so far.
    pub fn published(&self) -> u64 {
        self.published
    }

    /// Sends the snapshot's landing-site answer if it differs from the last one sent; a
    /// failure is logged and counted.
    pub fn publish(&mut self, snapshot: &Snapshot) {
        let answer = super::sites(snapshot);
        let unchanged = match (&self.last, &answer) {
            (Some(Published::Sites(a)), Ok(b)) => Arc::ptr_eq(a, b),
            (Some(Published::Unavailable(a)), Err(b)) => a == b,
            _ => false,
        };
        if unchanged {
            return;
        }
        match self.send(snapshot, &answer) {
            Ok(()) => {
                self.published += 1;
                self.last = Some(match answer {
                    Ok(h) => Published::Sites(h),
                    Err(reason) => Published::Unavailable(reason),
                });
            }
            Err(e) => self.topic.failed("sites", &e),
        }
    }

    /// Hands the current answer (the topic's history) to subscribers that connected since the
    /// last send or call; at most every 20 ms, so it may be called on every turn of a loop.
    pub fn serve_new_subscribers(&mut self) {
        if self.last_connections_update.elapsed() < CONNECTIONS_PERIOD {
            return;
        }
        self.last_connections_update = Instant::now();
        if let Err(e) = self.topic.update_connections() {
            self.topic.failed("sites", &e);
        }
    }

    fn send(
        &self,
        snapshot: &Snapshot,
        answer: &Result<Arc<HazardSnapshot>, String>,
    ) -> Result<(), ShmError> {
        let update = SitesUpdate {
            snapshot_seq: snapshot.seq,
            t_ns: snapshot.state.t_ns,
            answer: answer
                .as_ref()
                .map(|h| {
                    shm_sites::ranked(&h.assessment.selection.sites, &h.assessment.layers, h.t_ns)
                })
                .map_err(Clone::clone),
        };
        let (header, payload) = shm_sites::to_shm(&update);
        self.topic.send(header, payload)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::port::subscriber::Subscriber;
    use iceoryx2::prelude::*;
    use pinpoint_core::state::LanderState;
    use pinpoint_proto::shm::ShmHeader;

    fn subscriber(
        node: &Node<ipc::Service>,
        prefix: &str,
    ) -> Subscriber<ipc::Service, ShmLandingSites, ShmHeader> {
        shm::open_sites(node, prefix)
            .unwrap_or_else(|e| panic!("{e}"))
            .subscriber_builder()
            .create()
            .unwrap_or_else(|e| panic!("{e:?}"))
    }

    fn received(sub: &Subscriber<ipc::Service, ShmLandingSites, ShmHeader>) -> Vec<SitesUpdate> {
        let mut out = Vec::new();
        while let Some(s) = sub.receive().unwrap_or_else(|e| panic!("{e:?}")) {
            out.push(
                shm_sites::from_shm(s.user_header(), s.payload()).unwrap_or_else(|e| panic!("{e}")),
            );
        }
        out
    }

    #[test]
    fn an_unchanged_answer_is_sent_once() {
        let prefix = format!("pinpoint-service-sites-test-{}", std::process::id());
        let mut publisher = ShmSitesPublisher::new(&prefix).unwrap_or_else(|e| panic!("{e}"));
        let node = shm::node().unwrap_or_else(|e| panic!("{e}"));
        let sub = subscriber(&node, &prefix);
        let mut snap = Snapshot::initial(LanderState::empty("x", vec![]));
        for seq in 1..=3 {
            snap.seq = seq;
            publisher.publish(&snap);
        }
        snap.seq = 4;
        snap.hazard = Err(pinpoint_core::state::Unavailable::new(
            "hazard mapping is off",
        ));
        publisher.publish(&snap);
        publisher.publish(&snap);
        let got = received(&sub);
        assert_eq!(publisher.published(), 2);
        assert_eq!(got.len(), 2, "{got:?}");
        assert_eq!(got[0].snapshot_seq, 1);
        assert_eq!(got[0].answer, Err("no DEM has been fused yet".to_owned()));
        assert_eq!(got[1].snapshot_seq, 4);
        assert_eq!(got[1].answer, Err("hazard mapping is off".to_owned()));

        // A subscriber that comes after the last send gets the current answer once the
        // publisher serves new subscribers, with no new send.
        let late = subscriber(&node, &prefix);
        assert!(received(&late).is_empty());
        std::thread::sleep(CONNECTIONS_PERIOD);
        publisher.serve_new_subscribers();
        let got = received(&late);
        assert_eq!(got.len(), 1, "{got:?}");
        assert_eq!(got[0].snapshot_seq, 4);
        assert_eq!(publisher.published(), 2);
    }
}
