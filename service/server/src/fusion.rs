//! The fusion worker: a dedicated thread (named "dem-fusion") that solves the rolling DEM's
//! MRF, off the pipeline thread and off the tokio reactor.
//!
//! The pipeline hands it a copy of the window's inputs ([`FusionInputs`]) and polls for the
//! result; at most one fusion is in flight (the pipeline does not submit while one runs, so a
//! result is never older than necessary). The thread ends when the worker is dropped (its
//! channel closes) and is joined then.
//!
//! After each successful fusion the same thread assesses the fused map for hazards and
//! landing sites ([`HazardJob`], `pinpoint_core::hazard::assess`) when the service is
//! configured to, so that the sites always belong to the DEM they come with.
//!
//! A job may also carry the regional map's inputs ([`FusionJob::regional`]): the thread fuses
//! it after the window's outcome is sent (so it never delays the sites; only the first one is
//! fused before) and keeps the newest regional map, on which the rover egress is planned
//! whenever the zoomed-in window is too small to hold the drive. Its outcome goes back with the
//! next fusion's.

use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pinpoint_core::hazard::illumination::SunDirection;
use pinpoint_core::hazard::{
    Assessment, EgressCache, EgressMap, HazardInput, LanderModel, SiteRequest,
};
use pinpoint_core::parallel::Pool;
use pinpoint_core::planning::RoverModel;
use pinpoint_core::terrain::rolling::{FusedDem, FusionInputs, RollingError};

/// What the hazard assessment after each fusion uses.
/// Threads the assessment after each fusion uses for its footprint fit and verdict (bands of
/// rows). It is on the frame -> site path, and the other core is mostly idle while it runs
/// (the estimator and ingest take a few percent of one); the layers are the same bit for bit.
pub const HAZARD_THREADS: usize = 2;

/// Heap the fusion worker faults in when it starts (`pinpoint_core::memory::prefault_heap`):
/// about what its first 512² fusion and assessment touch. Without it that first fusion, on the
/// frame -> site path, page-faulted ~75 MB in.
pub const PREFAULT_BYTES: usize = 96 << 20;

#[derive(Debug, Clone)]
pub struct HazardJob {
    pub lander: LanderModel,
    pub rover: RoverModel,
    pub top_k: usize,
    pub egress_m: f64,
    pub sun: Option<SunDirection>,
}

impl HazardJob {
    /// Whether the egress is planned on the regional map rather than on `fused`: when the
    /// window's half-side is shorter than the drive.
    pub fn needs_regional_map(&self, fused: &FusedDem) -> bool {
        let g = &fused.geometry;
        let half_side_m = g.rows.min(g.cols) as f64 * g.cell_size_m / 2.0;
        self.egress_m > 0.0 && half_side_m < self.egress_m
    }

    /// Layers and sites of one fused map, the egress planned on `regional` when the window
    /// cannot hold it ([`HazardJob::needs_regional_map`]) and a regional map exists, with the
    /// outcomes `cache` keeps for it.
    pub fn run(
        &self,
        fused: &FusedDem,
        regional: Option<&FusedDem>,
        cache: Option<&mut EgressCache>,
    ) -> Result<Assessment, String> {
        let suns: Vec<SunDirection> = self.sun.into_iter().collect();
        let request = SiteRequest {
            top_k: self.top_k,
            suns: suns.clone(),
            threads: HAZARD_THREADS,
            ..SiteRequest::default()
        };
        let egress_map = regional
            .filter(|_| self.needs_regional_map(fused))
            .map(|r| EgressMap {
                elevation_m: &r.elevation_m,
                geometry: &r.geometry,
                cache,
            });
        pinpoint_core::hazard::assess_with_egress_map(
            &HazardInput {
                elevation_m: &fused.elevation_m,
                geometry: &fused.geometry,
                // The LIDAR mean's standard error is not the map's uncertainty (most cells are
                // interpolated), so the safety probability is the margins' verdict.
                sigma_m: None,
                suns: &suns,
            },
            &self.lander,
            &self.rover,
            &request,
            self.egress_m,
            None,
            egress_map,
        )
        .map_err(|e| e.to_string())
    }
}

/// One finished hazard assessment.
#[derive(Debug)]
pub struct HazardOutcome {
    pub result: Result<Assessment, String>,
    pub time: Duration,
    /// The fused map's newest frame time.
    pub t_ns: u64,
    /// Egress checks answered from the outcomes kept for the regional map.
    pub egress_kept: usize,
}

/// One fusion to run: the window's, and with every few the regional map's. A job without a
/// window fuses the regional map alone, ahead of the first frames (its orbital prior): it
/// sends nothing back by itself; its outcome goes back with the next fusion's.
#[derive(Debug)]
pub struct FusionJob {
    pub window: Option<FusionInputs>,
    pub regional: Option<FusionInputs>,
}

/// One finished regional fusion.
#[derive(Debug)]
pub struct RegionalOutcome {
    pub result: Result<FusedDem, RollingError>,
    pub solve_time: Duration,
}

/// One finished fusion.
#[derive(Debug)]
pub struct FusionOutcome {
    pub result: Result<FusedDem, RollingError>,
    /// The regional map's fusion, when the job carried one.
    pub regional: Option<RegionalOutcome>,
    /// Wall time of the solve (system build, initialisation and multigrid CG).
    pub solve_time: Duration,
    /// The hazard assessment of the fused map (None: not configured, or the fusion failed).
    pub hazard: Option<HazardOutcome>,
}

/// Keeps the first regional solve's outcome (to go back with the next fusion's) and its map.
fn take_first(
    joined: std::thread::Result<(RegionalOutcome, Option<FusedDem>)>,
    carried: &mut Option<RegionalOutcome>,
    regional_map: &mut Option<FusedDem>,
) {
    match joined {
        Ok((outcome, map)) => {
            *carried = Some(outcome);
            *regional_map = map;
        }
        // A panic in the solver: the window's outcome still goes back, and the next regional
        // turn tries again.
        Err(_) => tracing::error!("the first regional map solve panicked"),
    }
}

/// The running worker thread.
#[derive(Debug)]
pub struct FusionWorker {
    jobs: Option<mpsc::Sender<FusionJob>>,
    results: mpsc::Receiver<FusionOutcome>,
    handle: Option<JoinHandle<()>>,
}

impl FusionWorker {
    /// Starts the thread, with a pool of `threads` threads for the solver's and the
    /// assessment's splits.
    pub fn start(hazard: Option<HazardJob>, threads: usize) -> std::io::Result<FusionWorker> {
        let (jobs, job_rx) = mpsc::channel::<FusionJob>();
        let (result_tx, results) = mpsc::channel();
        let handle = std::thread::Builder::new()
            .name("dem-fusion".into())
            .spawn(move || {
                use crate::threads::{Background, set_own_background};
                set_own_background(Background::Fusion);
                let work = move || Self::serve(hazard, &job_rx, &result_tx);
                // The loop runs on one of the pool's threads for the worker's life (its arena
                // holds the buffers), and the splits go to the others.
                match Pool::new(threads, "dem-fusion", || {
                    set_own_background(Background::Fusion);
                }) {
                    Ok(pool) => pool.run(work),
                    Err(e) => {
                        tracing::warn!("no thread pool for the fusion, one thread it is: {e}");
                        work();
                    }
                }
            })?;
        Ok(FusionWorker {
            jobs: Some(jobs),
            results,
            handle: Some(handle),
        })
    }

    /// The worker's loop: each job's fusion and assessment, until the job channel closes or
    /// the results can no longer be sent.
    fn serve(
        hazard: Option<HazardJob>,
        job_rx: &mpsc::Receiver<FusionJob>,
        result_tx: &mpsc::Sender<FusionOutcome>,
    ) {
        pinpoint_core::memory::prefault_heap(PREFAULT_BYTES);
        // The newest regional map, kept for the egress of later fusions, and the
        // outcome of a regional solve not yet handed back.
        let mut regional_map: Option<FusedDem> = None;
        let mut carried: Option<RegionalOutcome> = None;
        // Egress outcomes on the regional map, which changes with every few fusions.
        let mut egress_cache = EgressCache::new();
        // A job that arrived while the egress was being prepared.
        let mut pending: Option<FusionJob> = None;
        loop {
            let job = match pending.take() {
                Some(job) => job,
                None => match job_rx.recv() {
                    Ok(job) => job,
                    Err(_) => break,
                },
            };
            let solve_regional = |inputs: FusionInputs, map: &mut Option<FusedDem>| {
                let start = Instant::now();
                let result = inputs.solve();
                if let Ok(fused) = &result {
                    *map = Some(fused.clone());
                }
                RegionalOutcome {
                    result,
                    solve_time: start.elapsed(),
                }
            };
            let timed_window = |window: FusionInputs| {
                let start = Instant::now();
                let result = window.solve();
                (result, start.elapsed())
            };
            let assess = |result: &Result<FusedDem, RollingError>,
                          regional_map: Option<&FusedDem>,
                          cache: &mut EgressCache| {
                match (&hazard, result) {
                    (Some(job), Ok(fused)) => {
                        let start = Instant::now();
                        let hits = cache.hits;
                        let result = job.run(fused, regional_map, Some(&mut *cache));
                        Some(HazardOutcome {
                            result,
                            time: start.elapsed(),
                            t_ns: fused.t_ns,
                            egress_kept: cache.hits - hits,
                        })
                    }
                    _ => None,
                }
            };
            let Some(window) = job.window else {
                if let Some(inputs) = job.regional {
                    carried = Some(solve_regional(inputs, &mut regional_map));
                }
                continue;
            };
            // The regional map is solved after the window's sites are sent (they use the
            // one before), so that it never delays them. The very first one is solved
            // beside the window's, on a second thread (the other core is mostly idle);
            // the sites wait for it only when their egress needs it (the window too
            // small for the drive, see `HazardJob::needs_regional_map`). A regional
            // outcome goes back with the fusion after it is done.
            let regional = carried.take();
            let mut later = None;
            let sent = std::thread::scope(|scope| {
                let mut first = match job.regional {
                    Some(inputs) if regional_map.is_none() => Some(scope.spawn(|| {
                        let mut map = None;
                        let outcome = solve_regional(inputs, &mut map);
                        (outcome, map)
                    })),
                    other => {
                        later = other;
                        None
                    }
                };
                let (result, solve_time) = timed_window(window);
                let needs_first = match (&hazard, &result) {
                    (Some(h), Ok(fused)) => h.needs_regional_map(fused),
                    _ => false,
                };
                if needs_first && let Some(f) = first.take() {
                    take_first(f.join(), &mut carried, &mut regional_map);
                }
                let hazard = assess(&result, regional_map.as_ref(), &mut egress_cache);
                let outcome = FusionOutcome {
                    result,
                    regional: regional.or_else(|| carried.take()),
                    solve_time,
                    hazard,
                };
                let sent = result_tx.send(outcome).is_ok();
                if let Some(f) = first {
                    take_first(f.join(), &mut carried, &mut regional_map);
                }
                sent
            });
            if !sent {
                break;
            }
            if let Some(inputs) = later {
                carried = Some(solve_regional(inputs, &mut regional_map));
                // The last assessment's egress starts planned on the new map now, in
                // the time before the next fusion, rather than on its path.
                if let (Some(job), Some(map)) = (&hazard, &regional_map) {
                    let start = Instant::now();
                    // It gives way as soon as the next fusion is submitted.
                    let planned = egress_cache.prepare(
                        &map.elevation_m,
                        &map.geometry,
                        &job.rover,
                        (job.egress_m, None),
                        || {
                            if pending.is_none() {
                                pending = job_rx.try_recv().ok();
                            }
                            pending.is_some()
                        },
                    );
                    tracing::debug!(
                        planned = ?planned,
                        prepare_ms = start.elapsed().as_secs_f64() * 1e3,
                        "egress planned on the new regional map"
                    );
                }
            }
        }
    }

    /// Hands a fusion to the thread. False when the thread has gone (it is not restarted).
    pub fn submit(&self, job: FusionJob) -> bool {
        self.jobs.as_ref().is_some_and(|j| j.send(job).is_ok())
    }

    /// A finished fusion, if one is ready.
    pub fn try_result(&self) -> Option<FusionOutcome> {
        self.results.try_recv().ok()
    }

    /// Waits for the running fusion's outcome; `None` when the thread has gone.
    pub fn wait_result(&self) -> Option<FusionOutcome> {
        self.results.recv().ok()
    }
}

impl Drop for FusionWorker {
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use pinpoint_core::terrain::rolling::{RollingDem, RollingDemConfig};

    fn window(side: usize) -> RollingDem {
        let config = RollingDemConfig {
            rows: side,
            cols: side,
            max_cell_size_m: 1.0,
            min_cell_size_m: 1.0,
            recentre_margin_cells: 4,
            ..RollingDemConfig::default()
        };
        RollingDem::new(config, 0.0, 0.0).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Points on about 1 % of the window's cells (a pseudo-random pattern).
    fn readings(d: &RollingDem, salt: u64) -> Vec<Point3<f64>> {
        let g = d.geometry().unwrap_or_else(|e| panic!("{e}"));
        let mut out = Vec::new();
        for r in 0..g.rows {
            for c in 0..g.cols {
                let h = (r as u64 * 7919 + c as u64 * 104_729 + salt).wrapping_mul(2_654_435_761);
                if h.is_multiple_of(100) {
                    let (e, n) = g.cell_centre(r, c);
                    let z = 10.0 * (e * 0.02).sin() + 5.0 * (n * 0.03).cos() + 0.01 * e * n / 50.0;
                    out.push(Point3::new(e, n, z));
                }
            }
        }
        out
    }

    #[test]
    fn the_worker_solves_and_hands_the_result_back() {
        let mut d = window(64);
        d.add_points(5, &readings(&d, 0));
        let worker = FusionWorker::start(None, 2).unwrap_or_else(|e| panic!("{e}"));
        let inputs = d.fusion_inputs().unwrap_or_else(|e| panic!("{e}"));
        assert!(worker.submit(FusionJob {
            window: Some(inputs),
            regional: None,
        }));
        let start = Instant::now();
        let outcome = loop {
            if let Some(o) = worker.try_result() {
                break o;
            }
            assert!(start.elapsed() < Duration::from_secs(30), "no result");
            std::thread::sleep(Duration::from_millis(5));
        };
        let fused = outcome.result.unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(fused.t_ns, 5);
        assert!(fused.converged);
        drop(worker); // joins the thread
    }

    #[test]
    fn a_regional_map_fused_ahead_goes_back_with_the_next_fusion() {
        let mut regional = window(48);
        let g = regional.geometry().unwrap_or_else(|e| panic!("{e}"));
        regional
            .set_prior(Some(pinpoint_core::terrain::rolling::PriorDem {
                geometry: g,
                elevation_m: vec![7.0; g.len()],
            }))
            .unwrap_or_else(|e| panic!("{e}"));
        let mut d = window(64);
        d.add_points(5, &readings(&d, 0));
        let worker = FusionWorker::start(None, 2).unwrap_or_else(|e| panic!("{e}"));
        let ahead = regional
            .prior_fusion_inputs()
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(worker.submit(FusionJob {
            window: None,
            regional: Some(ahead),
        }));
        // Nothing comes back for the regional map alone.
        std::thread::sleep(Duration::from_millis(200));
        assert!(worker.try_result().is_none());
        let inputs = d.fusion_inputs().unwrap_or_else(|e| panic!("{e}"));
        assert!(worker.submit(FusionJob {
            window: Some(inputs),
            regional: None,
        }));
        let outcome = worker.wait_result().unwrap_or_else(|| panic!("no result"));
        assert_eq!(outcome.result.map(|f| f.t_ns), Ok(5));
        let map = outcome
            .regional
            .unwrap_or_else(|| panic!("the regional outcome did not come back"))
            .result
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(map.elevation_m.iter().all(|&v| (v - 7.0).abs() < 1e-3));
    }

    /// Solve times of the rolling DEM's fusion (cold, then warm after a shift) at the window
    /// sizes the service may run; `cargo test -p pinpoint-service fusion_timing -- --ignored
    /// --nocapture`.
    #[test]
    #[ignore = "timing; run by hand"]
    fn fusion_timing() {
        for side in [256, 512] {
            let mut d = window(side);
            d.add_points(1, &readings(&d, 0));
            let t = Instant::now();
            let cold = d.fuse().unwrap_or_else(|e| panic!("{e}"));
            let cold_ms = t.elapsed().as_secs_f64() * 1e3;
            d.follow(8.0, 0.0, None).unwrap_or_else(|e| panic!("{e}"));
            d.add_points(2, &readings(&d, 1));
            let inputs = d.fusion_inputs().unwrap_or_else(|e| panic!("{e}"));
            let t = Instant::now();
            let warm = inputs.solve().unwrap_or_else(|e| panic!("{e}"));
            let warm_ms = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            let copy_inputs = d.fusion_inputs().unwrap_or_else(|e| panic!("{e}"));
            let copy_ms = t.elapsed().as_secs_f64() * 1e3;
            // Where the time goes.
            let g = copy_inputs.geometry;
            let counts: Vec<f64> = copy_inputs.count.iter().map(|&c| f64::from(c)).collect();
            let t = Instant::now();
            let system = pinpoint_core::terrain::fusion::MrfSystem::paper_with_prior(
                g.rows,
                g.cols,
                &counts,
                &copy_inputs.mean_m,
                None,
                &copy_inputs.params,
                None,
                1,
            )
            .unwrap_or_else(|e| panic!("{e}"));
            let build_ms = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            let mut mg = pinpoint_core::terrain::fusion::multigrid::Multigrid::new(&system);
            let setup_ms = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            let s = pinpoint_core::terrain::fusion::multigrid::solve_with(
                &mut mg, &system, None, 1e-6, 300,
            )
            .unwrap_or_else(|e| panic!("{e}"));
            let cg_ms = t.elapsed().as_secs_f64() * 1e3;
            eprintln!(
                "{side}^2 parts: system {build_ms:.1} ms, multigrid setup {setup_ms:.1} ms, CG from zero {cg_ms:.1} ms ({} it)",
                s.iterations
            );
            drop(copy_inputs);
            eprintln!(
                "{side}^2: cold {cold_ms:.1} ms ({} it), warm after an 8-cell shift {warm_ms:.1} ms ({} it), copying the inputs {copy_ms:.1} ms",
                cold.iterations, warm.iterations
            );
        }
    }
}
