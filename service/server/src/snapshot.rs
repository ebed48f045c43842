//! The immutable snapshot the pipeline publishes and every query reads.

use std::sync::Arc;

use pinpoint_core::state::{LanderState, Unavailable};
use pinpoint_core::terrain::cell_mean::Dem;

/// What the service knows at one instant. Replaced whole, never mutated.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// Increments with each published snapshot.
    pub seq: u64,
    pub state: LanderState,
    pub dem: Result<Arc<Dem>, Unavailable>,
    /// Frames the pipeline has processed so far.
    pub frames_processed: u64,
    /// LIDAR frames that could not be placed on the map (no pose yet).
    pub lidar_frames_unplaced: u64,
}

impl Snapshot {
    pub fn initial(state: LanderState) -> Self {
        Snapshot {
            seq: 0,
            state,
            dem: Err(Unavailable::new(
                "no LIDAR frame has been placed on the map yet",
            )),
            frames_processed: 0,
            lidar_frames_unplaced: 0,
        }
    }
}
