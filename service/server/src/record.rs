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
//!
//! Beside those, the same thread writes Foxglove-schema channels so the file opens in Foxglove
//! or Lichtblick (`pinpoint_client::mcap_foxglove`): each camera frame as a `foxglove.RawImage`
//! (and its `foxglove.CameraCalibration`), each LIDAR frame as a `foxglove.PointCloud`, on
//! `/foxglove/tf` the `map` -> `body` pose of each recorded state and the `body` -> sensor
//! extrinsics of each camera and LIDAR frame (`foxglove.FrameTransforms`), each new fused DEM
//! on `/foxglove/dem` and each new hazard assessment on `/foxglove/hazard` (`foxglove.Grid`, at
//! most once per fusion and once per [`GRID_PERIOD_NS`] of mission time). Replay reads only the
//! `/pinpoint/v1/` channels.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Instant;

use prost::Message as _;

use pinpoint_client::mcap_foxglove;
use pinpoint_client::mcap_log::{McapLog, McapLogError};
use pinpoint_core::frame::Frame;
use pinpoint_core::terrain::cell_mean::Dem;
use pinpoint_proto::convert::{outputs, to_wire};

use crate::snapshot::{HazardSnapshot, Snapshot};

/// The topic of the recorded lander states.
pub const STATE_TOPIC: &str = "/pinpoint/v1/state";
/// The topic of the recorded landing sites.
pub const SITES_TOPIC: &str = "/pinpoint/v1/sites";
/// Items the channel holds before the newest are dropped.
pub const CAPACITY: usize = 4096;
/// Mission time between two recorded `/foxglove/dem` grids, and between two `/foxglove/hazard`
/// grids, ns: a 512 x 512 DEM is 1 MiB and its hazard grid 1.5 MiB, and fusions may run twice
/// a second, so a new map is recorded as a grid only once its newest data is this much newer
/// than the last one recorded (the `/pinpoint/v1/sites` channel still gets every assessment).
pub const GRID_PERIOD_NS: u64 = 1_000_000_000;

enum Item {
    Frame(Box<Frame>),
    Snapshot(Arc<Snapshot>, Changed),
    Finish,
}

/// What a snapshot brings that the recording does not have yet.
#[derive(Debug, Clone, Copy)]
struct Changed {
    /// A new hazard assessment (sites and hazard layers).
    hazard: bool,
    /// A new fused DEM.
    dem: bool,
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
    /// The DEM last recorded (to record it only when a fusion makes a new one).
    last_dem: Mutex<Option<Arc<Dem>>>,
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
            last_dem: Mutex::new(None),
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

    /// A published snapshot: its state, its sites and hazard layers when the assessment is
    /// new, and its DEM when a fusion made a new one.
    pub fn snapshot(&self, snapshot: &Arc<Snapshot>) {
        let changed = Changed {
            hazard: is_new(&self.last_sites, snapshot.hazard.as_ref().ok()),
            dem: is_new(&self.last_dem, snapshot.dem.as_ref().ok()),
        };
        self.offer(Item::Snapshot(snapshot.clone(), changed));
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

/// Whether `current` is another `Arc` than the one last seen (and remembers it).
fn is_new<T>(last: &Mutex<Option<Arc<T>>>, current: Option<&Arc<T>>) -> bool {
    let Some(current) = current else {
        return false;
    };
    let mut last = last.lock().unwrap_or_else(PoisonError::into_inner);
    let changed = last.as_ref().is_none_or(|l| !Arc::ptr_eq(l, current));
    if changed {
        *last = Some(current.clone());
    }
    changed
}

fn write_all(
    mut log: McapLog<std::io::BufWriter<std::fs::File>>,
    rx: Receiver<Item>,
) -> Result<u64, McapLogError> {
    let mut failed = None;
    let mut grids = GridTimes::default();
    while let Ok(item) = rx.recv() {
        if failed.is_some() {
            if matches!(item, Item::Finish) {
                break;
            }
            continue;
        }
        let written = match item {
            Item::Finish => break,
            Item::Frame(frame) => log
                .write(&to_wire::frame_to_wire(&frame))
                .and_then(|()| mcap_foxglove::write_frame(&mut log, &frame)),
            Item::Snapshot(s, changed) => write_snapshot(&mut log, &s, changed, &mut grids),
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

/// The newest-data times of the last DEM and hazard grids recorded.
#[derive(Debug, Default)]
struct GridTimes {
    dem: Option<u64>,
    hazard: Option<u64>,
}

/// Whether a grid of data up to `t_ns` is due after the one of `last` (and remembers it).
fn grid_due(last: &mut Option<u64>, t_ns: u64) -> bool {
    if last.is_some_and(|l| t_ns < l.saturating_add(GRID_PERIOD_NS)) {
        return false;
    }
    *last = Some(t_ns);
    true
}

/// A snapshot's state, and what `changed` says is new: sites and hazard layers, the DEM.
fn write_snapshot<W: std::io::Write + std::io::Seek>(
    log: &mut McapLog<W>,
    s: &Snapshot,
    changed: Changed,
    grids: &mut GridTimes,
) -> Result<(), McapLogError> {
    let state = outputs::lander_state(&s.state, s.seq);
    log.write_message(
        STATE_TOPIC,
        "pinpoint.v1.LanderState",
        &state.encode_to_vec(),
        s.state.t_ns,
    )?;
    mcap_foxglove::write_state(log, &s.state)?;
    if changed.dem
        && let Ok(dem) = &s.dem
        && grid_due(&mut grids.dem, dem.t_ns)
    {
        mcap_foxglove::write_dem(log, dem)?;
    }
    if changed.hazard
        && let Ok(h) = &s.hazard
    {
        let sites = crate::api::landing_sites_wire(h, usize::MAX);
        log.write_message(
            SITES_TOPIC,
            "pinpoint.v1.LandingSites",
            &sites.encode_to_vec(),
            h.t_ns,
        )?;
        if grid_due(&mut grids.hazard, h.t_ns) {
            mcap_foxglove::write_hazard(log, h.t_ns, &h.assessment.layers)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grids_are_recorded_at_most_once_a_grid_period() {
        let mut last = None;
        assert!(grid_due(&mut last, 5));
        assert!(!grid_due(&mut last, 5));
        assert!(!grid_due(&mut last, 5 + GRID_PERIOD_NS - 1));
        assert!(grid_due(&mut last, 5 + GRID_PERIOD_NS));
        assert_eq!(last, Some(5 + GRID_PERIOD_NS));
    }
}
