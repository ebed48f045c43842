//! `--demo`: built-in simulated acquisition. A thread runs the `pinpoint-sim` descent in real
//! time and publishes every frame over the real iceoryx2 path (the same `ShmPublisher` an
//! acquisition process uses), so the demo exercises exactly what flight ingest does.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};

use pinpoint_client::ShmPublisher;
use pinpoint_proto::convert::to_wire::frame_to_wire;
use pinpoint_sim::{DemoConfig, DemoSim};

use crate::config::Config;

/// Publishing cadence of the demo thread.
const TICK: Duration = Duration::from_millis(5);

#[derive(Debug)]
pub struct Demo {
    handle: JoinHandle<()>,
}

impl Demo {
    /// Starts the simulated acquisition. Fails when the config does not accept the simulated
    /// sensors or shared-memory ingest is off.
    pub fn start(config: &Config, stop: Arc<AtomicBool>) -> anyhow::Result<Self> {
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
        let prefix = config.ingest.shm_prefix.clone();
        let handle = std::thread::Builder::new()
            .name("demo-acquisition".into())
            .spawn(move || run(sim, &prefix, &stop))
            .context("cannot start the demo thread")?;
        Ok(Demo { handle })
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
