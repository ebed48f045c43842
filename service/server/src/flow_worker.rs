//! The optical-flow worker: a thread ("optical-flow") that tracks each camera frame against the
//! previous one ([`FlowStage::process`]), so that the 5-25 ms of tracking do not hold up the
//! frames behind a camera frame on the pipeline thread. The pipeline thread takes each camera
//! frame with [`StateEstimator::defer_camera`], hands the request and the image here, and
//! applies the outcome with [`StateEstimator::finish_camera`] when it is back.
//!
//! Used with the wall fusion clock only: with the mission clock the flow runs inline, so that
//! the filter (and the poses the maps are built with) stay a function of the frames.
//!
//! [`StateEstimator::defer_camera`]: pinpoint_core::state::StateEstimator::defer_camera
//! [`StateEstimator::finish_camera`]: pinpoint_core::state::StateEstimator::finish_camera

use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pinpoint_core::frame::CameraImage;
use pinpoint_core::state::FlowRequest;
use pinpoint_core::state::flow::{FlowConfig, FlowOutcome, FlowStage};

/// One camera frame to track.
#[derive(Debug)]
pub struct FlowJob {
    pub request: FlowRequest,
    pub image: CameraImage,
    /// When ingest accepted the frame (for the frame-to-state latency).
    pub accepted_at: Option<Instant>,
}

/// One tracked frame.
#[derive(Debug)]
pub struct FlowDone {
    pub request: FlowRequest,
    pub outcome: FlowOutcome,
    /// Wall time of the tracking.
    pub took: Duration,
    pub accepted_at: Option<Instant>,
}

/// The running worker; the thread ends when this is dropped.
#[derive(Debug)]
pub struct FlowWorker {
    jobs: Option<mpsc::Sender<FlowJob>>,
    results: mpsc::Receiver<FlowDone>,
    handle: Option<JoinHandle<()>>,
}

impl FlowWorker {
    pub fn start(config: FlowConfig) -> std::io::Result<FlowWorker> {
        let (jobs, job_rx) = mpsc::channel::<FlowJob>();
        let (done_tx, results) = mpsc::channel();
        let handle = std::thread::Builder::new()
            .name("optical-flow".into())
            .spawn(move || {
                crate::threads::set_own_background(crate::threads::Background::Flow);
                let mut stage = FlowStage::new(config);
                while let Ok(job) = job_rx.recv() {
                    let start = Instant::now();
                    let r = &job.request;
                    let outcome = stage.process(
                        r.t_ns,
                        &r.sensor,
                        &job.image,
                        r.body_to_map.as_ref(),
                        r.height,
                        &r.down_map,
                    );
                    let done = FlowDone {
                        took: start.elapsed(),
                        request: job.request,
                        outcome,
                        accepted_at: job.accepted_at,
                    };
                    if done_tx.send(done).is_err() {
                        break;
                    }
                }
            })?;
        Ok(FlowWorker {
            jobs: Some(jobs),
            results,
            handle: Some(handle),
        })
    }

    /// Hands a frame to the thread; false when the thread has gone.
    pub fn submit(&self, job: FlowJob) -> bool {
        self.jobs.as_ref().is_some_and(|j| j.send(job).is_ok())
    }

    /// A tracked frame, if one is ready.
    pub fn try_result(&self) -> Option<FlowDone> {
        self.results.try_recv().ok()
    }
}

impl Drop for FlowWorker {
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
