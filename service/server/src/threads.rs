//! Thread priorities. The fusion worker, the terrain thread and the optical-flow worker do heavy background work (an
//! MRF solve is a few hundred milliseconds of one core); on a small flight computer they must
//! not delay ingest and the state estimator, which answer in microseconds. Each lowers its own
//! priority (a higher nice value, which needs no privilege) when it starts.

/// Nice value of the fusion worker ("dem-fusion").
pub const FUSION_NICE: i32 = 10;
/// Nice value of the terrain thread ("terrain": LIDAR and camera onto the maps).
pub const TERRAIN_NICE: i32 = 5;
/// Nice value of the optical-flow worker ("optical-flow": 5-25 ms a camera frame; its velocity
/// reaches the filter a few milliseconds later either way).
pub const FLOW_NICE: i32 = 5;

/// Nice value the latency-critical threads ask for: the pipeline thread (the state estimator)
/// and the iceoryx2 ingest thread. Raising a priority needs CAP_SYS_NICE (or root); without it
/// they stay at the default, which is logged once per thread. A flight build would run these
/// two SCHED_FIFO; a nice value is what works unprivileged-or-not on any Linux.
pub const CRITICAL_NICE: i32 = -10;

/// Sets the calling thread's nice value to `nice` (Linux: per thread). A failure is logged and
/// otherwise ignored: the thread runs at the default priority.
pub fn set_own_nice(nice: i32) {
    let tid = rustix::thread::gettid();
    if let Err(e) = rustix::process::setpriority_process(Some(tid), nice) {
        let name = std::thread::current().name().unwrap_or("?").to_owned();
        if nice < 0 {
            tracing::info!(
                thread = name,
                "runs at the default priority: nice {nice} needs CAP_SYS_NICE ({e})"
            );
        } else {
            tracing::debug!(
                thread = name,
                "cannot set this thread's nice value to {nice}: {e}"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_lowers_only_its_own_priority() {
        let before = rustix::process::getpriority_process(None).unwrap();
        let inside = std::thread::spawn(|| {
            set_own_nice(FUSION_NICE);
            rustix::process::getpriority_process(Some(rustix::thread::gettid())).unwrap()
        })
        .join()
        .unwrap();
        assert_eq!(inside, FUSION_NICE.max(before));
        let after = rustix::process::getpriority_process(Some(rustix::thread::gettid())).unwrap();
        assert_eq!(after, before);
    }
}
