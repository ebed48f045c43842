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
    #[error(
        "the frames of {duration_s} s of mission time exceed the {limit_mb} MB rendered beforehand \
         (reached at {reached_s:.1} s); use a shorter --duration-s"
    )]
    TooLong {
        duration_s: f64,
        limit_mb: u64,
        reached_s: f64,
    },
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

/// Where a run's frames come from.
#[derive(Debug)]
pub enum Frames {
    /// Rendered by the simulator as mission time reaches them (`pinpoint simulate`).
    Live(Box<DemoConfig>),
    /// Rendered beforehand by [`render`], in time order: a replay spends no time rendering, so
    /// that a benchmark's feed does not take the service's cores (see `bench_e2e`).
    Rendered(std::sync::Arc<[Rendered]>),
}

/// A frame rendered beforehand: its mission time, ns, and its wire form.
#[derive(Debug, Clone)]
pub struct Rendered {
    pub t_ns: u64,
    pub frame: v1::SensorFrame,
}

/// The most protobuf bytes [`render`] keeps: a safety net (the demo scenario's 70 s are about
/// 20 MB; `bench e2e`'s load run, at twice the rates with a 16k-return LIDAR, about 0.5 MB a
/// second of mission time, 3 times the nominal frames over the same first 20 s).
pub const RENDER_LIMIT_BYTES: u64 = 4 << 30;

/// Every frame of `config` up to `duration_s` of mission time, in time order; an error when
/// they would take more than `limit_bytes` as protobuf.
pub fn render(
    config: DemoConfig,
    duration_s: f64,
    limit_bytes: u64,
) -> Result<Vec<Rendered>, SimulateError> {
    let end_ns = end_ns(duration_s)?;
    let mut sim = DemoSim::new(config);
    let mut frames: Vec<Rendered> = Vec::new();
    let (mut bytes, mut t_ns) = (0u64, 0u64);
    // A simulated second at a time, so that a run too long for memory stops early.
    while t_ns < end_ns {
        t_ns = t_ns.saturating_add(1_000_000_000).min(end_ns);
        for f in sim.frames_until(t_ns) {
            let frame = frame_to_wire(&f);
            bytes += prost::Message::encoded_len(&frame) as u64;
            frames.push(Rendered {
                t_ns: f.header.t_ns,
                frame,
            });
        }
        if bytes > limit_bytes {
            return Err(SimulateError::TooLong {
                duration_s,
                limit_mb: limit_bytes >> 20,
                reached_s: t_ns as f64 * 1e-9,
            });
        }
    }
    // The simulator gives each step's frames channel by channel; a replay takes them by time.
    frames.sort_by_key(|r| r.t_ns);
    Ok(frames)
}

fn end_ns(duration_s: f64) -> Result<u64, SimulateError> {
    if duration_s.is_finite() && duration_s > 0.0 {
        Ok((duration_s * 1e9) as u64)
    } else {
        Err(SimulateError::BadDuration(duration_s))
    }
}

/// The frames of a run up to a mission time, as [`Frames`] gives them.
enum Source {
    Live(Box<DemoSim>),
    Rendered {
        frames: std::sync::Arc<[Rendered]>,
        next: usize,
    },
}

impl Source {
    fn until(&mut self, t_ns: u64) -> Vec<v1::SensorFrame> {
        match self {
            Source::Live(sim) => sim.frames_until(t_ns).iter().map(frame_to_wire).collect(),
            Source::Rendered { frames, next } => {
                let rest = frames.get(*next..).unwrap_or_default();
                let ready = rest.partition_point(|r| r.t_ns <= t_ns);
                *next += ready;
                rest.iter().take(ready).map(|r| r.frame.clone()).collect()
            }
        }
    }
}

/// Runs `frames` for `duration_s` of mission time into `sink`.
pub async fn run(
    frames: Frames,
    duration_s: f64,
    pace: Pace,
    sink: Sink,
) -> Result<SimulateReport, SimulateError> {
    let end_ns = end_ns(duration_s)?;
    let mut source = match frames {
        Frames::Live(config) => Source::Live(Box::new(DemoSim::new(*config))),
        Frames::Rendered(frames) => Source::Rendered { frames, next: 0 },
    };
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
        for wire in source.until(t_ns) {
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

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::panic)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    /// A JSON-lines sink whose bytes the test can read back.
    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn lines(frames: Frames, duration_s: f64) -> (SimulateReport, Vec<String>) {
        let out = Shared::default();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let report = runtime
            .block_on(run(
                frames,
                duration_s,
                Pace::Fast,
                Sink::Jsonl(Box::new(out.clone())),
            ))
            .unwrap();
        let text = String::from_utf8(out.0.lock().unwrap().clone()).unwrap();
        let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
        lines.sort();
        (report, lines)
    }

    #[test]
    fn a_rendered_replay_sends_the_frames_the_live_run_sends() {
        let config = DemoConfig::default();
        let duration_s = 1.5;
        let rendered = render(config.clone(), duration_s, RENDER_LIMIT_BYTES).unwrap();
        assert!(rendered.windows(2).all(|w| w[0].t_ns <= w[1].t_ns));
        let (live, live_lines) = lines(Frames::Live(Box::new(config)), duration_s);
        let (replay, replay_lines) = lines(Frames::Rendered(rendered.into()), duration_s);
        assert!(live.frames > 100, "{} frames", live.frames);
        assert_eq!(replay.frames, live.frames);
        assert_eq!(replay.wire_bytes, live.wire_bytes);
        assert_eq!(replay_lines, live_lines);
    }

    #[test]
    fn a_bad_duration_is_named() {
        let err = render(DemoConfig::default(), f64::NAN, RENDER_LIMIT_BYTES).unwrap_err();
        assert!(err.to_string().contains("--duration-s"), "{err}");
    }

    #[test]
    fn a_run_too_long_for_memory_stops_early_with_the_reason() {
        let err = render(DemoConfig::default(), 1e6, 1 << 20).unwrap_err();
        let SimulateError::TooLong { reached_s, .. } = &err else {
            panic!("{err}");
        };
        assert!(*reached_s < 10.0, "stopped at {reached_s} s");
        assert!(err.to_string().contains("shorter --duration-s"), "{err}");
    }
}
