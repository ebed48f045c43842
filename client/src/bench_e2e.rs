//! `pinpoint bench e2e`: the default scenario through a real `pinpointd` child, once over
//! iceoryx2 and once over gRPC: per-stage latencies (from `/metrics`), ingest throughput,
//! GetLandingSite latency under concurrent clients, and the service's peak memory.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use pinpoint_proto::convert::to_wire::frame_to_wire;
use pinpoint_sim::{DemoConfig, DemoSim};
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::simulate::{self, Pace, Sink};
use crate::{ClientError, GrpcPublisher, PerceptionClient, ShmPublisher};

/// What to run.
#[derive(Debug, Clone)]
pub struct E2eArgs {
    /// The pinpointd binary; default: next to the current executable.
    pub pinpointd: Option<PathBuf>,
    /// Mission time fed per run, s; default: the scenario's default duration.
    pub duration_s: Option<f64>,
    /// Concurrent GetLandingSite clients.
    pub clients: usize,
    /// GetLandingSite requests in total, over all clients.
    pub requests: usize,
}

/// The pinpointd binary next to the running executable.
fn default_pinpointd() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("current_exe: {e}"))?;
    let dir = exe
        .parent()
        .ok_or_else(|| "the current executable has no directory".to_owned())?;
    Ok(dir.join("pinpointd"))
}

/// A pinpointd child, killed when dropped.
#[derive(Debug)]
struct Service {
    child: Child,
    grpc: SocketAddr,
    http: SocketAddr,
}

impl Service {
    fn start(bin: &Path, prefix: &str) -> Result<Self, String> {
        let mut child = Command::new(bin)
            .args([
                "--grpc-listen",
                "127.0.0.1:0",
                "--http-listen",
                "127.0.0.1:0",
                "--shm-prefix",
                prefix,
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", bin.display()))?;
        let Some(stdout) = child.stdout.take() else {
            let _ = child.kill();
            let _ = child.wait();
            return Err("pinpointd: no stdout pipe".to_owned());
        };
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut lines = BufReader::new(stdout).lines();
            if let Some(Ok(line)) = lines.next() {
                let _ = tx.send(line);
            }
            for _ in lines {}
        });
        let line = rx.recv_timeout(Duration::from_secs(30));
        let parsed = line.as_deref().ok().and_then(parse_listening_line);
        match parsed {
            Some((grpc, http)) => Ok(Service { child, grpc, http }),
            None => {
                let _ = child.kill();
                let _ = child.wait();
                Err(format!(
                    "pinpointd printed no listening line (got {:?})",
                    line.ok()
                ))
            }
        }
    }

    fn grpc_url(&self) -> String {
        format!("http://{}", self.grpc)
    }

    /// `VmHWM` of the child, MiB.
    fn peak_rss_mb(&self) -> Option<f64> {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).ok()?;
        let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
        let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kb / 1024.0)
    }
}

impl Drop for Service {
    /// SIGTERM (so the service releases its shared memory), SIGKILL after 3 s.
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Parses `pinpointd listening grpc=HOST:PORT http=HOST:PORT`.
fn parse_listening_line(line: &str) -> Option<(SocketAddr, SocketAddr)> {
    let rest = line.strip_prefix("pinpointd listening ")?;
    let mut grpc = None;
    let mut http = None;
    for part in rest.split_whitespace() {
        if let Some(a) = part.strip_prefix("grpc=") {
            grpc = a.parse().ok();
        } else if let Some(a) = part.strip_prefix("http=") {
            http = a.parse().ok();
        }
    }
    Some((grpc?, http?))
}

/// A plain HTTP/1.0 GET; the body as text.
async fn http_get(addr: SocketAddr, path: &str) -> Result<String, String> {
    let mut stream = tokio::net::TcpStream::connect(addr)
        .await
        .map_err(|e| format!("HTTP connect {addr}: {e}"))?;
    let req = format!("GET {path} HTTP/1.0\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    stream
        .write_all(req.as_bytes())
        .await
        .map_err(|e| format!("HTTP write: {e}"))?;
    let mut buf = Vec::new();
    tokio::time::timeout(Duration::from_secs(10), stream.read_to_end(&mut buf))
        .await
        .map_err(|_| format!("HTTP GET {path}: timed out"))?
        .map_err(|e| format!("HTTP read: {e}"))?;
    let text = String::from_utf8_lossy(&buf).into_owned();
    match text.split_once("\r\n\r\n") {
        Some((head, body)) if head.starts_with("HTTP/1.") && head.contains(" 200 ") => {
            Ok(body.to_owned())
        }
        _ => Err(format!(
            "HTTP GET {path}: unexpected answer {:?}",
            text.chars().take(200).collect::<String>()
        )),
    }
}

/// Cumulative buckets `(le, count)` of the histogram `name` whose labels contain `label`
/// (empty: any), in exposition order.
fn buckets(metrics: &str, name: &str, label: &str) -> Vec<(f64, u64)> {
    let prefix = format!("{name}_bucket{{");
    let mut out = Vec::new();
    for line in metrics.lines() {
        let Some(rest) = line.strip_prefix(&prefix) else {
            continue;
        };
        let Some((labels, value)) = rest.split_once("} ") else {
            continue;
        };
        if !label.is_empty() && !labels.contains(label) {
            continue;
        }
        let Some(le) = labels
            .split(',')
            .find_map(|kv| kv.strip_prefix("le=\""))
            .and_then(|v| v.strip_suffix('"'))
        else {
            continue;
        };
        let le = if le == "+Inf" {
            f64::INFINITY
        } else {
            match le.parse::<f64>() {
                Ok(v) => v,
                Err(_) => continue,
            }
        };
        if let Ok(n) = value.trim().parse::<u64>() {
            out.push((le, n));
        }
    }
    out
}

/// The upper bound of the bucket where quantile `q` falls, s; None without observations (or
/// when it falls in `+Inf`).
fn quantile(buckets: &[(f64, u64)], q: f64) -> Option<f64> {
    let total = buckets.last()?.1;
    if total == 0 {
        return None;
    }
    let rank = (q * total as f64).ceil().max(1.0) as u64;
    buckets
        .iter()
        .find(|(_, n)| *n >= rank)
        .map(|(le, _)| *le)
        .filter(|le| le.is_finite())
}

fn ms(s: Option<f64>) -> Value {
    s.map_or(Value::Null, |s| json!(s * 1e3))
}

/// p50/p99 (ms) and count of one histogram.
fn hist_summary(b: &[(f64, u64)]) -> Value {
    json!({
        "count": b.last().map_or(0, |x| x.1),
        "p50_ms": ms(quantile(b, 0.5)),
        "p99_ms": ms(quantile(b, 0.99)),
    })
}

/// Encoded protobuf bytes of the frames the scenario produces in `duration_s`.
fn scenario_bytes(config: &DemoConfig, duration_s: f64) -> (u64, u64) {
    use prost::Message;
    let end_ns = (duration_s * 1e9) as u64;
    let mut sim = DemoSim::new(config.clone());
    let (mut frames, mut bytes) = (0u64, 0u64);
    let mut t = 0u64;
    while t < end_ns {
        t = t.saturating_add(100_000_000).min(end_ns);
        for f in sim.frames_until(t) {
            frames += 1;
            bytes += frame_to_wire(&f).encoded_len() as u64;
        }
    }
    (frames, bytes)
}

fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((q * sorted.len() as f64).ceil() as usize)
        .saturating_sub(1)
        .min(sorted.len() - 1);
    sorted.get(i).copied()
}

/// `requests` GetLandingSite calls from `clients` concurrent tasks.
async fn site_queries(url: &str, clients: usize, requests: usize) -> Result<Value, String> {
    let client = PerceptionClient::connect(url)
        .await
        .map_err(|e| e.to_string())?;
    let left = Arc::new(AtomicUsize::new(requests));
    let start = Instant::now();
    let mut tasks = Vec::new();
    for _ in 0..clients.max(1) {
        let mut c = client.clone();
        let left = left.clone();
        tasks.push(tokio::spawn(async move {
            let mut out: Vec<(f64, String, String)> = Vec::new();
            while left
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1))
                .is_ok()
            {
                let t0 = Instant::now();
                let r = c.landing_sites(5).await;
                let took = t0.elapsed().as_secs_f64();
                let (kind, message) = match r {
                    Ok(_) => ("ok".to_owned(), String::new()),
                    Err(ClientError::Rpc(s)) => (format!("{:?}", s.code()), s.message().to_owned()),
                    Err(e) => ("error".to_owned(), e.to_string()),
                };
                out.push((took, kind, message));
            }
            out
        }));
    }
    let mut lat = Vec::with_capacity(requests);
    let mut kinds = serde_json::Map::new();
    let mut messages = serde_json::Map::new();
    for t in tasks {
        let rows = t.await.map_err(|e| e.to_string())?;
        for (took, kind, message) in rows {
            lat.push(took);
            if !message.is_empty() && !messages.contains_key(&kind) {
                messages.insert(kind.clone(), json!(message));
            }
            let n = kinds.get(&kind).and_then(Value::as_u64).unwrap_or(0);
            kinds.insert(kind, json!(n + 1));
        }
    }
    let wall = start.elapsed().as_secs_f64();
    lat.sort_by(f64::total_cmp);
    Ok(json!({
        "clients": clients.max(1),
        "requests": lat.len(),
        "answers": kinds,
        "first_error_message": messages,
        "p50_ms": ms(percentile(&lat, 0.5)),
        "p99_ms": ms(percentile(&lat, 0.99)),
        "max_ms": ms(lat.last().copied()),
        "requests_per_s": if wall > 0.0 { json!(lat.len() as f64 / wall) } else { Value::Null },
    }))
}

async fn accepted_total(client: &mut PerceptionClient) -> Result<u64, String> {
    Ok(client
        .stats()
        .await
        .map_err(|e| e.to_string())?
        .accepted_total)
}

/// One run over `via` ("shm" or "grpc").
async fn one_run(
    bin: &Path,
    via: &str,
    config: &DemoConfig,
    duration_s: f64,
    est: (u64, u64),
    args: &E2eArgs,
) -> Result<Value, String> {
    let prefix = format!("bench-e2e-{}-{via}", std::process::id());
    let service = Service::start(bin, &prefix)?;
    let url = service.grpc_url();
    let mut client = PerceptionClient::connect(&url)
        .await
        .map_err(|e| e.to_string())?;
    let sink = if via == "shm" {
        let p = ShmPublisher::new(&prefix).map_err(|e| format!("shared memory: {e}"))?;
        // Let the service's subscribers see the new publishers.
        tokio::time::sleep(Duration::from_millis(300)).await;
        Sink::Shm(Box::new(p))
    } else {
        Sink::Grpc(
            GrpcPublisher::connect(&url)
                .await
                .map_err(|e| e.to_string())?,
        )
    };
    let before = accepted_total(&mut client).await?;
    let report = simulate::run(config.clone(), duration_s, Pace::Fast, sink)
        .await
        .map_err(|e| e.to_string())?;
    let fed_at = Instant::now();
    // Shared memory: the service may still be draining; wait until the count settles.
    let mut after = accepted_total(&mut client).await?;
    loop {
        tokio::time::sleep(Duration::from_millis(200)).await;
        let now = accepted_total(&mut client).await?;
        if now == after || fed_at.elapsed() > Duration::from_secs(10) {
            after = now;
            break;
        }
        after = now;
    }
    let stats = client.stats().await.map_err(|e| e.to_string())?;
    let accepted = after.saturating_sub(before);
    let wall = report.wall_time_s;
    let (est_frames, est_bytes) = est;
    let bytes_per_frame = if est_frames > 0 {
        est_bytes as f64 / est_frames as f64
    } else {
        0.0
    };
    let frames_per_s = if wall > 0.0 {
        accepted as f64 / wall
    } else {
        0.0
    };
    let metrics = http_get(service.http, "/metrics").await?;
    let stage = |s: &str| {
        buckets(
            &metrics,
            "pinpoint_stage_seconds",
            &format!("stage=\"{s}\""),
        )
    };
    let f2s = buckets(&metrics, "pinpoint_frame_to_state_seconds", "");
    let fusion = stage("fusion");
    let hazard = stage("hazard");
    let frame_to_site = match (quantile(&fusion, 0.99), quantile(&hazard, 0.99)) {
        (Some(a), Some(b)) => Some(a + b),
        _ => None,
    };
    let sites = site_queries(&url, args.clients, args.requests).await?;
    let peak = service.peak_rss_mb();
    drop(service);
    Ok(json!({
        "via": via,
        "frames_sent": report.frames,
        "frames_unheard": report.unheard,
        "frames_accepted": accepted,
        "rejected_total": stats.rejected_total,
        "queue_dropped_total": stats.queue_dropped_total,
        "snapshots_published": stats.snapshots_published,
        "sim_time_s": report.sim_time_s,
        "feed_wall_s": wall,
        "ingest_frames_per_s": frames_per_s,
        "ingest_mb_per_s_est": frames_per_s * bytes_per_frame / 1e6,
        "frame_to_state": hist_summary(&f2s),
        "stages": {
            "state": hist_summary(&stage("state")),
            "flow": hist_summary(&stage("flow")),
            "dem_ingest": hist_summary(&stage("dem_ingest")),
            "fusion": hist_summary(&fusion),
            "hazard": hist_summary(&hazard),
        },
        "state_update_p99_ms": ms(quantile(&f2s, 0.99)),
        "lidar_to_dem_p99_ms": ms(quantile(&stage("dem_ingest"), 0.99)),
        "frame_to_site_p99_ms_upper_bound": ms(frame_to_site),
        "site_query": sites,
        "peak_rss_mb": peak,
    }))
}

/// Runs both transports; one JSON object.
pub async fn run(args: &E2eArgs) -> Result<Value, String> {
    let bin = match &args.pinpointd {
        Some(p) => p.clone(),
        None => default_pinpointd()?,
    };
    if !bin.exists() {
        return Err(format!(
            "{} not found (build it: cargo build --release -p pinpoint-service, or pass --pinpointd)",
            bin.display()
        ));
    }
    let config = simulate::scenario("demo", None).map_err(|e| e.to_string())?;
    let duration_s = args
        .duration_s
        .unwrap_or_else(|| simulate::default_duration_s(&config));
    let est = scenario_bytes(&config, duration_s);
    let shm = one_run(&bin, "shm", &config, duration_s, est, args).await?;
    let grpc = one_run(&bin, "grpc", &config, duration_s, est, args).await?;
    let peak = [&shm, &grpc]
        .iter()
        .filter_map(|r| r.get("peak_rss_mb").and_then(Value::as_f64))
        .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))));
    let pick = |r: &Value, k: &str| r.get(k).cloned().unwrap_or(Value::Null);
    let site = |k: &str| {
        shm.get("site_query")
            .and_then(|s| s.get(k))
            .cloned()
            .unwrap_or(Value::Null)
    };
    Ok(json!({
        "scenario": "demo",
        "pace": "fast",
        "duration_s": duration_s,
        "clients": args.clients,
        "requests": args.requests,
        "state_update_p99_ms": pick(&shm, "state_update_p99_ms"),
        "lidar_to_dem_p99_ms": pick(&shm, "lidar_to_dem_p99_ms"),
        "frame_to_site_p99_ms": pick(&shm, "frame_to_site_p99_ms_upper_bound"),
        "shm_ingest_p99_us": Value::Null,
        "shm_ingest_frames_per_s": pick(&shm, "ingest_frames_per_s"),
        "grpc_ingest_frames_per_s": pick(&grpc, "ingest_frames_per_s"),
        "grpc_ingest_mb_per_s_est": pick(&grpc, "ingest_mb_per_s_est"),
        "site_query_p50_ms": site("p50_ms"),
        "site_query_p99_ms": site("p99_ms"),
        "peak_rss_mb": peak,
        "est_frames": est.0,
        "est_bytes": est.1,
        "shm": shm,
        "grpc": grpc,
        "notes": [
            "Latency quantiles from /metrics are the upper bound of the cumulative histogram bucket where the quantile falls (buckets 10us..30s, coarse: 1-2.5-5 steps); null when no observations or the quantile is in +Inf.",
            "state_update_p99_ms = pinpoint_frame_to_state_seconds p99 (frame accepted -> state updated); lidar_to_dem_p99_ms = stage dem_ingest p99. Top-level latency figures come from the shm run; site_query_* from the shm run too.",
            "frame_to_site_p99_ms is not measured directly: it is an upper-bound estimate, the sum of the fusion and hazard stage p99 bucket bounds (it omits the wait for the next fusion period).",
            "shm_ingest_p99_us is null: pinpointd measures no publish -> accepted latency (frame_to_state starts at acceptance), so it cannot be derived.",
            "Frames are fed at fast pace (as fast as the transport takes them); ingest frames/s = accepted frames (GetStats accepted_total delta) / wall time of the feed. For shm the count is read after the service drained (up to 10 s).",
            "MB/s is an estimate: the stats count no bytes, so it uses the mean protobuf-encoded size of the scenario's frames (est_bytes / est_frames) times the accepted frames/s; the shm wire layout differs from protobuf.",
            "peak_rss_mb = VmHWM of the pinpointd child, read before it is killed (top level: max of both runs).",
            "site_query: N concurrent tokio tasks sharing one gRPC channel, GetLandingSite(top_k 5) after the feed; answers counted by kind (UNAVAILABLE etc. when no site exists), all timed."
        ],
    }))
}
