//! `pinpointd --record FILE.mcap`: every frame accepted at ingest, and the outputs, in an MCAP
//! file (see `pinpoint_client::mcap_log` for the layout).
//!
//! Ingest and the pipeline thread hand copies to a bounded channel ([`Recorder`]); a dedicated
//! thread ("mcap-record") converts and writes them. Nothing waits on the writer: when the channel
//! is full the newest item is dropped and counted ([`Recorder::dropped`]), and the drop is
//! logged (at most once a second). Frames go on `/pinpoint/v1/<sensor id>` as
//! `pinpoint.v1.SensorFrame` at the frame's mission time; each published snapshot's state on
//! `/pinpoint/v1/state` (`pinpoint.v1.LanderState`, at the state's mission time); the ranked
//! sites on `/pinpoint/v1/sites` (`pinpoint.v1.LandingSites`, at the DEM's newest frame time)
//! whenever a new hazard assessment arrives. [`Recorder::finish`] (at shutdown) drains the
//! channel and writes the summary and footer.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Instant;

use prost::Message as _;

use pinpoint_client::mcap_log::{McapLog, McapLogError};
use pinpoint_core::frame::Frame;
use pinpoint_proto::convert::{outputs, to_wire};

use crate::snapshot::{HazardSnapshot, Snapshot};

/// The topic of the recorded lander states.
pub const STATE_TOPIC: &str = "/pinpoint/v1/state";
/// The topic of the recorded landing sites.
pub const SITES_TOPIC: &str = "/pinpoint/v1/sites";
/// Items the channel holds before the newest are dropped.
pub const CAPACITY: usize = 4096;

enum Item {
    Frame(Box<Frame>),
    Snapshot(Arc<Snapshot>, bool),
    Finish,
}

/// The sending side, shared by ingest and the pipeline thread.
#[derive(Debug)]
pub struct Recorder {
    tx: SyncSender<Item>,
    dropped: AtomicU64,
    last_warning: Mutex<Option<Instant>>,
    handle: Mutex<Option<JoinHandle<Result<u64, McapLogError>>>>,
    path: String,
    /// The assessment last recorded (to record sites only when they change).
    last_sites: Mutex<Option<Arc<HazardSnapshot>>>,
}

impl std::fmt::Debug for Item {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Item::Frame(_) => "Frame",
            Item::Snapshot(..) => "Snapshot",
            Item::Finish => "Finish",
        })
    }
}

impl Recorder {
    /// Creates (or truncates) `path` and starts the writer thread. A path that cannot be created
    /// is an error naming it.
    pub fn create(path: &Path) -> anyhow::Result<Arc<Self>> {
        let log = McapLog::create(path)
            .map_err(|e| anyhow::anyhow!("--record {}: {e}", path.display()))?;
        let (tx, rx) = std::sync::mpsc::sync_channel(CAPACITY);
        let handle = std::thread::Builder::new()
            .name("mcap-record".into())
            .spawn(move || write_all(log, rx))
            .map_err(|e| anyhow::anyhow!("cannot start the recording thread: {e}"))?;
        Ok(Arc::new(Recorder {
            tx,
            dropped: AtomicU64::new(0),
            last_warning: Mutex::new(None),
            handle: Mutex::new(Some(handle)),
            path: path.display().to_string(),
            last_sites: Mutex::new(None),
        }))
    }

    /// Items dropped because the writer fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The `/metrics` lines of the recording (with `--record` only).
    pub fn metrics(&self) -> String {
        let name = "pinpoint_record_dropped_total";
        format!(
            "# HELP {name} Frames and snapshots not recorded because the MCAP writer fell behind.\n\
             # TYPE {name} counter\n{name} {}\n",
            self.dropped()
        )
    }

    fn offer(&self, item: Item) {
        match self.tx.try_send(item) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                let n = self.dropped.fetch_add(1, Ordering::Relaxed) + 1;
                let mut last = self
                    .last_warning
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner);
                if last.is_none_or(|t| t.elapsed().as_secs() >= 1) {
                    *last = Some(Instant::now());
                    tracing::warn!(
                        dropped = n,
                        "the recording to {} fell behind: items dropped",
                        self.path
                    );
                }
            }
        }
    }

    /// An accepted frame (called by ingest, after validation).
    pub fn frame(&self, frame: &Frame) {
        self.offer(Item::Frame(Box::new(frame.clone())));
    }

    /// A published snapshot: its state, and its sites when the assessment is new.
    pub fn snapshot(&self, snapshot: &Arc<Snapshot>) {
        let new_sites = match &snapshot.hazard {
            Ok(h) => {
                let mut last = self
                    .last_sites
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner);
                let changed = last.as_ref().is_none_or(|l| !Arc::ptr_eq(l, h));
                if changed {
                    *last = Some(h.clone());
                }
                changed
            }
            Err(_) => false,
        };
        self.offer(Item::Snapshot(snapshot.clone(), new_sites));
    }

    /// Drains the channel, writes the summary and footer and joins the thread. Later calls do
    /// nothing.
    pub fn finish(&self) {
        let Some(handle) = self
            .handle
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take()
        else {
            return;
        };
        // A blocking send: the writer drains the channel, so this returns.
        let _ = self.tx.send(Item::Finish);
        match handle.join() {
            Ok(Ok(frames)) => tracing::info!(
                frames,
                dropped = self.dropped(),
                "recording finished: {}",
                self.path
            ),
            Ok(Err(e)) => tracing::error!("recording to {} failed: {e}", self.path),
            Err(_) => tracing::error!("the recording thread panicked"),
        }
    }
}

fn write_all(
    mut log: McapLog<std::io::BufWriter<std::fs::File>>,
    rx: Receiver<Item>,
) -> Result<u64, McapLogError> {
    let mut failed = None;
    while let Ok(item) = rx.recv() {
        if failed.is_some() {
            if matches!(item, Item::Finish) {
                break;
            }
            continue;
        }
        let written = match item {
            Item::Finish => break,
            Item::Frame(frame) => log.write(&to_wire::frame_to_wire(&frame)),
            Item::Snapshot(s, new_sites) => {
                let state = outputs::lander_state(&s.state, s.seq);
                let mut r = log.write_message(
                    STATE_TOPIC,
                    "pinpoint.v1.LanderState",
                    &state.encode_to_vec(),
                    s.state.t_ns,
                );
                if new_sites
                    && r.is_ok()
                    && let Ok(h) = &s.hazard
                {
                    let sites = crate::api::landing_sites_wire(h, usize::MAX);
                    r = log.write_message(
                        SITES_TOPIC,
                        "pinpoint.v1.LandingSites",
                        &sites.encode_to_vec(),
                        h.t_ns,
                    );
                }
                r
            }
        };
        if let Err(e) = written {
            tracing::error!("cannot write the recording: {e}; later items are dropped");
            failed = Some(e);
        }
    }
    let frames = log.frames();
    let finished = log.finish().map(|_| frames);
    match failed {
        Some(e) => Err(e),
        None => finished,
    }
}
