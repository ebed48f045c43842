//! `--demo`: built-in simulated acquisition. A thread runs the `pinpoint-sim` descent in real
//! time and publishes every frame over the real iceoryx2 path (the same `ShmPublisher` an
//! acquisition process uses), so the demo exercises exactly what flight ingest does.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};

use pinpoint_client::ShmPublisher;
use pinpoint_core::terrain::rolling::PriorDem;
use pinpoint_proto::convert::to_wire::frame_to_wire;
use pinpoint_sim::{DemoConfig, DemoSim};

use crate::config::Config;

/// Publishing cadence of the demo thread.
const TICK: Duration = Duration::from_millis(5);

#[derive(Debug)]
pub struct Demo {
    handle: JoinHandle<()>,
}

/// The simulated world, built and checked against the config, not yet publishing.
pub struct PreparedDemo {
    sim: DemoSim,
    prefix: String,
}

impl std::fmt::Debug for PreparedDemo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PreparedDemo")
            .field("prefix", &self.prefix)
            .finish_non_exhaustive()
    }
}

impl PreparedDemo {
    /// The simulator's orbital map of its world ([`pinpoint_sim::orbital`]), on cells of
    /// `cell_size_m`, covering the whole descent track with `margin_m` around it: what the
    /// regional map gets in place of the orbital DEM a mission would load.
    pub fn orbital_prior(&self, cell_size_m: f64, margin_m: f64) -> anyhow::Result<PriorDem> {
        let (geometry, elevation_m) = self
            .sim
            .orbital_map(cell_size_m, margin_m)
            .context("orbital map")?;
        Ok(PriorDem {
            geometry,
            elevation_m,
        })
    }

    /// Starts publishing.
    pub fn start(self, stop: Arc<AtomicBool>) -> anyhow::Result<Demo> {
        let PreparedDemo { sim, prefix } = self;
        let handle = std::thread::Builder::new()
            .name("demo-acquisition".into())
            .spawn(move || run(sim, &prefix, &stop))
            .context("cannot start the demo thread")?;
        Ok(Demo { handle })
    }
}

impl Demo {
    /// Builds the simulated world. Fails when the config does not accept the simulated
    /// sensors or shared-memory ingest is off.
    pub fn prepare(config: &Config) -> anyhow::Result<PreparedDemo> {
        if !config.ingest.shm_enabled {
            bail!("--demo publishes over iceoryx2, but ingest.shm_enabled is false");
        }
        let sim_config = DemoConfig::default();
        let sim = DemoSim::new(sim_config);
        for (id, kind, _) in sim.sensor_list() {
            if !config
                .sensors
                .iter()
                .any(|s| s.id == id.as_str() && s.kind == kind)
            {
                bail!(
                    "--demo simulates sensor {id:?} ({kind}), which the config does not list under [[sensors]]"
                );
            }
        }
        Ok(PreparedDemo {
            sim,
            prefix: config.ingest.shm_prefix.clone(),
        })
    }

    pub fn join(self) {
        let _ = self.handle.join();
    }
}

fn run(mut sim: DemoSim, prefix: &str, stop: &AtomicBool) {
    let publisher = match ShmPublisher::new(prefix) {
        Ok(p) => p,
        Err(e) => {
            tracing::error!("demo acquisition cannot open iceoryx2 publishers: {e}");
            return;
        }
    };
    tracing::info!(prefix, "demo acquisition publishing over iceoryx2");
    let start = Instant::now();
    let mut sent = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let t_ns = start.elapsed().as_nanos().min(u128::from(u64::MAX)) as u64;
        for frame in sim.frames_until(t_ns) {
            match publisher.publish(&frame_to_wire(&frame)) {
                Ok(_) => sent += 1,
                Err(e) => tracing::warn!("demo frame not sent: {e}"),
            }
        }
        std::thread::sleep(TICK);
    }
    tracing::info!(sent, "demo acquisition stopped");
}
