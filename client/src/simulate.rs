//! `pinpoint simulate`: fly a simulated descent and publish its frames the way acquisition
//! processes do (iceoryx2 or gRPC), or record them (JSON lines or MCAP) for `pinpoint publish`.

use std::io::Write;
use std::time::{Duration, Instant};

use pinpoint_proto::convert::to_wire::frame_to_wire;
use pinpoint_proto::{json, v1};
use pinpoint_sim::{DemoConfig, DemoSim};

use crate::mcap_log::{McapLog, McapLogError};
use crate::{ClientError, GrpcPublisher, ShmPublisher};

/// The built-in scenarios: `demo` (500 m to a 30 m hover in 60 s, the `pinpointd --demo`
/// flight) and `descent_2km` (approach from 2 km, hover, divert, terminal descent, touchdown at
/// 150 s, over rocky terrain).
pub const SCENARIOS: [&str; 2] = ["demo", "descent_2km"];

/// Where the frames go.
pub enum Sink {
    Shm(Box<ShmPublisher>),
    Grpc(GrpcPublisher),
    Jsonl(Box<dyn Write>),
    /// An MCAP file (one channel per sensor; see [`crate::mcap_log`]), finished at the end of
    /// the run.
    Mcap(Box<McapLog>),
}

impl std::fmt::Debug for Sink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Sink::Shm(p) => write!(f, "Sink::Shm(prefix {:?})", p.prefix()),
            Sink::Grpc(_) => f.write_str("Sink::Grpc"),
            Sink::Jsonl(_) => f.write_str("Sink::Jsonl"),
            Sink::Mcap(log) => write!(f, "Sink::Mcap({log:?})"),
        }
    }
}

/// How simulated time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// Mission time follows the wall clock.
    Realtime,
    /// As fast as the sink takes frames.
    Fast,
}

/// What a simulation run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimulateReport {
    pub frames: u64,
    /// Protobuf-encoded bytes of those frames.
    pub wire_bytes: u64,
    /// Frames that reached no shared-memory subscriber.
    pub unheard: u64,
    /// gRPC only: the server's summary.
    pub ingest: Option<v1::IngestSummary>,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    #[error("unknown scenario {0:?}; built-in scenarios: {known}, or a scenario file (.toml)", known = SCENARIOS.join(", "))]
    UnknownScenario(String),
    #[error("scenario file {file}: {detail}")]
    Scenario { file: String, detail: String },
    #[error("--duration-s must be a positive number of seconds, got {0}")]
    BadDuration(f64),
    #[error(transparent)]
    Client(#[from] ClientError),
    #[error("shared memory: {0}")]
    Shm(#[from] crate::ShmPublishError),
    #[error("cannot write frames: {0}")]
    Write(#[from] std::io::Error),
    #[error("cannot encode a frame as JSON: {0}")]
    Json(#[from] json::JsonError),
    #[error(transparent)]
    Mcap(#[from] McapLogError),
}

/// The scenario's configuration: a built-in name, or a scenario file (TOML, see
/// `pinpoint_sim::scenario`; the shipped ones are in `scenarios/`). `seed` replaces the seed of
/// a built-in scenario; a file keeps its own unless `seed` is given.
pub fn scenario(name_or_file: &str, seed: Option<u64>) -> Result<DemoConfig, SimulateError> {
    let mut config = match name_or_file {
        "demo" => DemoConfig::default(),
        "descent_2km" => DemoConfig::descent_2km(seed.unwrap_or(1)),
        other if other.ends_with(".toml") || std::path::Path::new(other).is_file() => {
            let text = std::fs::read_to_string(other).map_err(|e| SimulateError::Scenario {
                file: other.to_owned(),
                detail: e.to_string(),
            })?;
            DemoConfig::from_toml(&text).map_err(|e| SimulateError::Scenario {
                file: other.to_owned(),
                detail: e.to_string(),
            })?
        }
        other => return Err(SimulateError::UnknownScenario(other.to_owned())),
    };
    if let Some(seed) = seed {
        config.seed = seed;
    }
    Ok(config)
}

/// How long a scenario flies by default, s: 10 s past its last waypoint, or 70 s.
pub fn default_duration_s(config: &DemoConfig) -> f64 {
    config
        .descent
        .waypoints
        .last()
        .map_or(70.0, |w| w.t_s + 10.0)
}

/// Simulated time advanced per step in fast mode.
const FAST_STEP_NS: u64 = 10_000_000;
/// Wall-clock tick in real-time mode.
const REALTIME_TICK: Duration = Duration::from_millis(5);

/// Runs `config` for `duration_s` of mission time into `sink`.
pub async fn run(
    config: DemoConfig,
    duration_s: f64,
    pace: Pace,
    sink: Sink,
) -> Result<SimulateReport, SimulateError> {
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(SimulateError::BadDuration(duration_s));
    }
    let end_ns = (duration_s * 1e9) as u64;
    let mut sim = DemoSim::new(config);
    let start = Instant::now();
    let mut report = SimulateReport::default();
    let (grpc_tx, grpc_task) = match &sink {
        Sink::Grpc(p) => {
            let (tx, rx) = tokio::sync::mpsc::channel::<v1::SensorFrame>(1024);
            let mut p = p.clone();
            let task = tokio::spawn(async move { p.publish_stream(rx).await });
            (Some(tx), Some(task))
        }
        _ => (None, None),
    };
    let mut sink = sink;
    let mut t_ns = 0u64;
    loop {
        t_ns = match pace {
            Pace::Realtime => {
                (start.elapsed().as_nanos().min(u128::from(u64::MAX)) as u64).min(end_ns)
            }
            Pace::Fast => t_ns.saturating_add(FAST_STEP_NS).min(end_ns),
        };
        for frame in sim.frames_until(t_ns) {
            let wire = frame_to_wire(&frame);
            report.frames += 1;
            report.wire_bytes += prost::Message::encoded_len(&wire) as u64;
            match &mut sink {
                Sink::Shm(p) => {
                    if p.publish(&wire)? == 0 {
                        report.unheard += 1;
                    }
                }
                Sink::Grpc(_) => {
                    if let Some(tx) = &grpc_tx
                        && tx.send(wire).await.is_err()
                    {
                        // The stream ended early: the task's result says why.
                        break;
                    }
                }
                Sink::Jsonl(w) => {
                    let line = json::to_json("pinpoint.v1.SensorFrame", &wire)?;
                    writeln!(w, "{line}")?;
                }
                Sink::Mcap(log) => log.write(&wire)?,
            }
        }
        if t_ns >= end_ns {
            break;
        }
        if pace == Pace::Realtime {
            tokio::time::sleep(REALTIME_TICK).await;
        }
    }
    drop(grpc_tx);
    if let Some(task) = grpc_task {
        match task.await {
            Ok(summary) => report.ingest = Some(summary?),
            Err(e) => return Err(SimulateError::Write(std::io::Error::other(e.to_string()))),
        }
    }
    match sink {
        Sink::Shm(p) => p.linger(Duration::from_millis(100)),
        Sink::Jsonl(mut w) => w.flush()?,
        Sink::Mcap(log) => {
            log.finish()?;
        }
        Sink::Grpc(_) => {}
    }
    report.sim_time_s = t_ns as f64 * 1e-9;
    report.wall_time_s = start.elapsed().as_secs_f64();
    Ok(report)
}
