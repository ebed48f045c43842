//! `pinpoint bench e2e`: the default scenario through a real `pinpointd` child, once over
//! iceoryx2 and once over gRPC.
//!
//! Per transport, two runs, each on a fresh service:
//! - **nominal**: the descent fed in real time (as the acquisition processes would), with
//!   `GetLandingSite` asked at a steady rate by concurrent clients once sites exist; stage
//!   latencies, frame-to-state, LIDAR-to-DEM, frame-to-site and (iceoryx2) publish-to-accepted
//!   come from the service's `/metrics` histograms;
//! - **throughput**: the same frames as fast as the transport takes them.
//!
//! Then a **load** run over iceoryx2 at `load_factor` times the nominal frame rates, in real
//! time, sampling the service's resident memory each half second (growth after warm-up) and
//! its drop and loss counters.
//!
//! The service gets the simulator's orbital map of the scenario as its regional prior (a
//! GeoTIFF written to a temporary directory), as `pinpointd --demo` does, so that the default
//! 500 m egress has sites. Every frame is rendered before the runs start
//! ([`simulate::render`]) and replayed on a thread and runtime of its own: on the real lander
//! the acquisition processes pass sensor data on and render no world, so the feed takes no
//! compute from the service or the query clients on these same cores.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use pinpoint_sim::{DemoConfig, DemoSim};
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::listening::parse_listening_line;
use crate::simulate::{self, Pace, Sink};
use crate::{ClientError, GrpcPublisher, PerceptionClient, ShmPublisher};

/// The regional map's cell size and reach, as pinpointd's defaults (`dem.regional`).
const REGIONAL_CELL_M: f64 = 4.0;
const REGIONAL_HALF_SIDE_M: f64 = 384.0 * 4.0 / 2.0;
/// The load run's flash LIDAR side (16384 returns a frame).
const LOAD_LIDAR_SIDE: usize = 128;
/// The longest `--duration-s`: five runs of it in real time, the frames of each rendered
/// beforehand into memory (the load run's about 0.5 MB a second of mission time).
const MAX_DURATION_S: f64 = 600.0;

/// What to run.
#[derive(Debug, Clone)]
pub struct E2eArgs {
    /// The pinpointd binary; default: next to the current executable.
    pub pinpointd: Option<PathBuf>,
    /// Mission time fed per run, s; default: the scenario's default duration.
    pub duration_s: Option<f64>,
    /// Concurrent GetLandingSite clients.
    pub clients: usize,
    /// GetLandingSite requests per second, over all clients.
    pub query_rate_hz: f64,
    /// Frame rates of the load run, times the nominal ones (0: no load run).
    pub load_factor: f64,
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
    fn start(bin: &Path, config: &Path, prefix: &str) -> Result<Self, String> {
        let mut child = Command::new(bin)
            .args([
                "--grpc-listen",
                "127.0.0.1:0",
                "--http-listen",
                "127.0.0.1:0",
                "--shm-prefix",
                prefix,
            ])
            .arg("--config")
            .arg(config)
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

    /// `VmHWM` (peak) of the child, MiB.
    fn peak_rss_mb(&self) -> Option<f64> {
        proc_status_mb(self.child.id(), "VmHWM:")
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

/// [`hist_summary`] plus how many observations exceeded `target_s` (a bucket bound) and the
/// upper bound of the highest bucket holding any (null when there are none or it is +Inf):
/// how far the tail goes past a target, which a p99 alone hides.
fn hist_summary_against(b: &[(f64, u64)], target_s: f64, key: &str) -> Value {
    let mut v = hist_summary(b);
    let total = b.last().map_or(0, |x| x.1);
    let within = b
        .iter()
        .rev()
        .find(|(le, _)| *le <= target_s * (1.0 + 1e-9))
        .map_or(0, |x| x.1);
    // The bucket where the cumulative count reaches the total.
    let max_le = b
        .iter()
        .find(|(_, n)| *n >= total && total > 0)
        .map(|x| x.0);
    if let Some(o) = v.as_object_mut() {
        o.insert(key.to_owned(), json!(total.saturating_sub(within)));
        o.insert(
            "max_bucket_ms".to_owned(),
            json!(max_le.filter(|le| le.is_finite()).map(|le| le * 1e3)),
        );
    }
    v
}

/// A `/proc/<pid>/status` field in kB, as MiB.
fn proc_status_mb(pid: u32, field: &str) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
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

/// `GetLandingSite` at `rate_hz` in all from `clients` tasks (each at `rate_hz / clients`,
/// phases spread), until `stop` is set; every answer timed and counted by kind.
async fn site_queries(
    url: &str,
    clients: usize,
    rate_hz: f64,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> Result<Value, String> {
    use std::sync::atomic::Ordering;
    let client = PerceptionClient::connect(url)
        .await
        .map_err(|e| e.to_string())?;
    let clients = clients.max(1);
    let period = Duration::from_secs_f64(clients as f64 / rate_hz.max(1e-3));
    let start = Instant::now();
    let mut tasks = Vec::new();
    for k in 0..clients {
        let mut c = client.clone();
        let stop = stop.clone();
        let phase = period.mul_f64(k as f64 / clients as f64);
        tasks.push(tokio::spawn(async move {
            let mut out: Vec<(f64, String, String)> = Vec::new();
            let mut next = tokio::time::Instant::now() + phase;
            while !stop.load(Ordering::Relaxed) {
                tokio::time::sleep_until(next).await;
                next += period;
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
    let mut lat = Vec::new();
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
        "clients": clients,
        "target_rate_hz": rate_hz,
        "requests": lat.len(),
        "achieved_rate_hz": if wall > 0.0 { json!(lat.len() as f64 / wall) } else { Value::Null },
        "answers": kinds,
        "first_error_message": messages,
        "p50_ms": ms(percentile(&lat, 0.5)),
        "p99_ms": ms(percentile(&lat, 0.99)),
        "max_ms": ms(lat.last().copied()),
    }))
}

async fn accepted_total(client: &mut PerceptionClient) -> Result<u64, String> {
    Ok(client
        .stats()
        .await
        .map_err(|e| e.to_string())?
        .accepted_total)
}

/// The frames' sink for `via`.
async fn sink(via: &str, prefix: &str, url: &str) -> Result<Sink, String> {
    if via == "shm" {
        let p = ShmPublisher::new(prefix).map_err(|e| format!("shared memory: {e}"))?;
        // Let the service's subscribers see the new publishers.
        tokio::time::sleep(Duration::from_millis(300)).await;
        Ok(Sink::Shm(Box::new(p)))
    } else {
        Ok(Sink::Grpc(
            GrpcPublisher::connect(url)
                .await
                .map_err(|e| e.to_string())?,
        ))
    }
}

/// Feeds the scenario on a thread of its own (with its own runtime), so that the simulator's
/// rendering does not hold up this runtime's tasks.
fn feed(
    frames: Arc<[simulate::Rendered]>,
    duration_s: f64,
    pace: Pace,
    via: String,
    prefix: String,
    url: String,
) -> std::thread::JoinHandle<Result<simulate::SimulateReport, String>> {
    std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| format!("feed runtime: {e}"))?;
        runtime.block_on(async move {
            let sink = sink(&via, &prefix, &url).await?;
            simulate::run(simulate::Frames::Rendered(frames), duration_s, pace, sink)
                .await
                .map_err(|e| e.to_string())
        })
    })
}

async fn join_feed(
    handle: std::thread::JoinHandle<Result<simulate::SimulateReport, String>>,
) -> Result<simulate::SimulateReport, String> {
    tokio::task::spawn_blocking(move || handle.join())
        .await
        .map_err(|e| e.to_string())?
        .map_err(|_| "the feed thread panicked".to_owned())?
}

/// Waits until the accepted count stops changing (iceoryx2: the service may still drain).
async fn settled_accepted(client: &mut PerceptionClient) -> Result<u64, String> {
    let since = Instant::now();
    let mut after = accepted_total(client).await?;
    loop {
        tokio::time::sleep(Duration::from_millis(200)).await;
        let now = accepted_total(client).await?;
        if now == after || since.elapsed() > Duration::from_secs(10) {
            return Ok(now);
        }
        after = now;
    }
}

/// Everything one run needs.
struct RunSpec<'a> {
    bin: &'a Path,
    service_config: &'a Path,
    via: &'a str,
    config: &'a DemoConfig,
    /// The scenario's frames, rendered beforehand.
    frames: &'a Arc<[simulate::Rendered]>,
    duration_s: f64,
}

/// The nominal run: real-time feed, site queries once sites exist, `/metrics` at the end.
async fn nominal_run(spec: &RunSpec<'_>, args: &E2eArgs) -> Result<Value, String> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let prefix = format!("bench-e2e-{}-{}-nominal", std::process::id(), spec.via);
    let service = Service::start(spec.bin, spec.service_config, &prefix)?;
    let url = service.grpc_url();
    let mut client = PerceptionClient::connect(&url)
        .await
        .map_err(|e| e.to_string())?;
    let feeding = feed(
        spec.frames.clone(),
        spec.duration_s,
        Pace::Realtime,
        spec.via.to_owned(),
        prefix.clone(),
        url.clone(),
    );
    // The queries start with the first site (or after half the descent without one).
    let wait_from = Instant::now();
    let mut first_site_s = None;
    while !feeding.is_finished() && wait_from.elapsed().as_secs_f64() < spec.duration_s / 2.0 {
        if client.landing_sites(1).await.is_ok() {
            first_site_s = Some(wait_from.elapsed().as_secs_f64());
            break;
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    let stop = Arc::new(AtomicBool::new(false));
    let queries = {
        let (url, stop) = (url.clone(), stop.clone());
        let (clients, rate) = (args.clients, args.query_rate_hz);
        tokio::spawn(async move { site_queries(&url, clients, rate, stop).await })
    };
    let report = join_feed(feeding).await?;
    stop.store(true, Ordering::Relaxed);
    let sites = queries.await.map_err(|e| e.to_string())??;
    settled_accepted(&mut client).await?;
    let stats = client.stats().await.map_err(|e| e.to_string())?;
    let metrics = http_get(service.http, "/metrics").await?;
    let stage = |s: &str| {
        buckets(
            &metrics,
            "pinpoint_stage_seconds",
            &format!("stage=\"{s}\""),
        )
    };
    let f2s = buckets(&metrics, "pinpoint_frame_to_state_seconds", "");
    let f2site = buckets(&metrics, "pinpoint_frame_to_site_seconds", "");
    let shm_ingest = buckets(&metrics, "pinpoint_shm_ingest_seconds", "");
    let peak = service.peak_rss_mb();
    drop(service);
    Ok(json!({
        "via": spec.via,
        "pace": "realtime",
        "frames_sent": report.frames,
        "frames_accepted": stats.accepted_total,
        "rejected_total": stats.rejected_total,
        "queue_dropped_total": stats.queue_dropped_total,
        "lost_total": stats.lost_total,
        "snapshots_published": stats.snapshots_published,
        "first_site_after_s": first_site_s,
        "frame_to_state": hist_summary(&f2s),
        "frame_to_site": hist_summary_against(&f2site, 0.150, "over_150_ms"),
        "shm_ingest": hist_summary_against(&shm_ingest, 100e-6, "over_100_us"),
        "stages": {
            "state": hist_summary(&stage("state")),
            "flow": hist_summary(&stage("flow")),
            "dem_lidar": hist_summary(&stage("dem_lidar")),
            "dem_camera": hist_summary(&stage("dem_camera")),
            "fusion": hist_summary(&stage("fusion")),
            "hazard": hist_summary(&stage("hazard")),
        },
        "site_query": sites,
        "peak_rss_mb": peak,
    }))
}

/// The throughput run: the same frames as fast as the transport takes them.
async fn throughput_run(spec: &RunSpec<'_>) -> Result<Value, String> {
    let prefix = format!("bench-e2e-{}-{}-fast", std::process::id(), spec.via);
    let service = Service::start(spec.bin, spec.service_config, &prefix)?;
    let url = service.grpc_url();
    let mut client = PerceptionClient::connect(&url)
        .await
        .map_err(|e| e.to_string())?;
    let before = accepted_total(&mut client).await?;
    let report = join_feed(feed(
        spec.frames.clone(),
        spec.duration_s,
        Pace::Fast,
        spec.via.to_owned(),
        prefix,
        url,
    ))
    .await?;
    let accepted = settled_accepted(&mut client).await?.saturating_sub(before);
    let stats = client.stats().await.map_err(|e| e.to_string())?;
    let wall = report.wall_time_s;
    let bytes_per_frame = if report.frames > 0 {
        report.wire_bytes as f64 / report.frames as f64
    } else {
        0.0
    };
    let frames_per_s = if wall > 0.0 {
        accepted as f64 / wall
    } else {
        0.0
    };
    Ok(json!({
        "via": spec.via,
        "pace": "fast",
        "frames_sent": report.frames,
        "frames_accepted": accepted,
        "lost_total": stats.lost_total,
        "queue_dropped_total": stats.queue_dropped_total,
        "wire_bytes_sent": report.wire_bytes,
        "feed_wall_s": wall,
        "ingest_frames_per_s": frames_per_s,
        "ingest_mb_per_s_est": frames_per_s * bytes_per_frame / 1e6,
    }))
}

/// The load run over iceoryx2: `factor` times the nominal rates in real time, memory sampled.
async fn load_run(spec: &RunSpec<'_>, factor: f64) -> Result<Value, String> {
    let mut config = spec.config.clone();
    config.sensors.scale_rates(factor);
    // The flash LIDAR at 128 x 128 (16384 returns a frame), for the LIDAR-to-DEM figure.
    if let Some(lidar) = &mut config.sensors.lidar {
        lidar.rows = LOAD_LIDAR_SIDE;
        lidar.cols = LOAD_LIDAR_SIDE;
    }
    let frames: Arc<[simulate::Rendered]> =
        simulate::render(config, spec.duration_s, simulate::RENDER_LIMIT_BYTES)
            .map_err(|e| e.to_string())?
            .into();
    let prefix = format!("bench-e2e-{}-load", std::process::id());
    let service = Service::start(spec.bin, spec.service_config, &prefix)?;
    let url = service.grpc_url();
    let mut client = PerceptionClient::connect(&url)
        .await
        .map_err(|e| e.to_string())?;
    let pid = service.child.id();
    let feeding = feed(
        frames,
        spec.duration_s,
        Pace::Realtime,
        "shm".to_owned(),
        prefix,
        url,
    );
    let start = Instant::now();
    let mut samples: Vec<(f64, f64)> = Vec::new();
    while !feeding.is_finished() {
        if let Some(mb) = proc_status_mb(pid, "VmRSS:") {
            samples.push((start.elapsed().as_secs_f64(), mb));
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    let report = join_feed(feeding).await?;
    settled_accepted(&mut client).await?;
    let stats = client.stats().await.map_err(|e| e.to_string())?;
    let metrics = http_get(service.http, "/metrics").await?;
    drop(service);
    // Warm-up: the first quarter of the run (the windows fill, the threads start).
    let warm_until_s = spec.duration_s / 4.0;
    let warm = samples
        .iter()
        .find(|(t, _)| *t >= warm_until_s)
        .map(|(_, mb)| *mb);
    let after_max = samples
        .iter()
        .filter(|(t, _)| *t >= warm_until_s)
        .map(|(_, mb)| *mb)
        .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))));
    let end = samples.last().map(|(_, mb)| *mb);
    let pct = |w: Option<f64>, m: Option<f64>| match (w, m) {
        (Some(w), Some(m)) if w > 0.0 => Some((m - w) / w * 100.0),
        _ => None,
    };
    let growth_pct = pct(warm, after_max);
    let end_growth_pct = pct(warm, end);
    // The series every 5 s (each the largest sample of its 5 s), to tell a plateau from growth.
    let mut every_5s: Vec<f64> = Vec::new();
    for (t, mb) in &samples {
        let slot = (*t / 5.0) as usize;
        if every_5s.len() <= slot {
            every_5s.resize(slot + 1, 0.0);
        }
        if let Some(v) = every_5s.get_mut(slot) {
            *v = v.max(*mb);
        }
    }
    let dem_lidar = buckets(&metrics, "pinpoint_stage_seconds", "stage=\"dem_lidar\"");
    let misses: u64 = metrics
        .lines()
        .filter(|l| l.starts_with("pinpoint_stage_deadline_misses_total"))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .map(|v| v as u64)
        .sum();
    Ok(json!({
        "via": "shm",
        "rate_factor": factor,
        "flash_lidar_returns_per_frame": LOAD_LIDAR_SIDE * LOAD_LIDAR_SIDE,
        "dem_lidar": hist_summary(&dem_lidar),
        "frames_sent": report.frames,
        "frames_accepted": stats.accepted_total,
        "queue_dropped_total": stats.queue_dropped_total,
        "lost_total": stats.lost_total,
        "rejected_total": stats.rejected_total,
        "deadline_misses_total": misses,
        "rss_after_warmup_mb": warm,
        "rss_max_after_warmup_mb": after_max,
        "rss_end_mb": end,
        "rss_growth_after_warmup_pct": growth_pct,
        "rss_end_growth_pct": end_growth_pct,
        "rss_max_mb_per_5s": every_5s,
        "rss_samples": samples.len(),
    }))
}

/// The simulator's orbital map of the scenario (as `pinpointd --demo` makes it) as a GeoTIFF,
/// and a pinpointd config that gives it to the regional map.
fn service_config(dir: &Path, config: &DemoConfig) -> Result<PathBuf, String> {
    let (geometry, z) = DemoSim::new(config.clone())
        .orbital_map(REGIONAL_CELL_M, REGIONAL_HALF_SIDE_M)
        .map_err(|e| format!("orbital map: {e}"))?;
    let tif = dir.join("orbital.tif");
    pinpoint_sim::io::write_geotiff(&tif, &geometry, &[&z]).map_err(|e| e.to_string())?;
    let toml_path = dir.join("pinpoint.toml");
    let text = format!(
        "[dem.regional]\nprior_geotiff = {:?}\n",
        tif.display().to_string()
    );
    std::fs::write(&toml_path, text).map_err(|e| format!("{}: {e}", toml_path.display()))?;
    Ok(toml_path)
}

fn get<'a>(v: &'a Value, path: &[&str]) -> &'a Value {
    path.iter()
        .try_fold(v, |v, k| v.get(*k))
        .unwrap_or(&Value::Null)
}

/// Checks the arguments (a bad one is a usage error).
pub fn check(args: &E2eArgs) -> Result<(), String> {
    if !(args.query_rate_hz.is_finite() && args.query_rate_hz > 0.0) {
        return Err(format!(
            "--query-rate-hz must be a positive number, got {}",
            args.query_rate_hz
        ));
    }
    if !(args.load_factor.is_finite() && args.load_factor >= 0.0) {
        return Err(format!(
            "--load-factor must be 0 (no load run) or more, got {}",
            args.load_factor
        ));
    }
    if let Some(d) = args.duration_s
        && !(d.is_finite() && d > 0.0 && d <= MAX_DURATION_S)
    {
        return Err(format!(
            "--duration-s must be a positive number of seconds up to {MAX_DURATION_S} (each of \
             the five runs feeds it in real time, from frames rendered beforehand in memory), \
             got {d}"
        ));
    }
    Ok(())
}

/// Runs both transports and the load run; one JSON object.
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
    check(args)?;
    let config = simulate::scenario("demo", None).map_err(|e| e.to_string())?;
    let duration_s = args
        .duration_s
        .unwrap_or_else(|| simulate::default_duration_s(&config));
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(format!(
            "--duration-s must be a positive number of seconds, got {duration_s}"
        ));
    }
    let dir = tempfile::tempdir().map_err(|e| format!("temporary directory: {e}"))?;
    let service_config = service_config(dir.path(), &config)?;
    let frames: Arc<[simulate::Rendered]> =
        simulate::render(config.clone(), duration_s, simulate::RENDER_LIMIT_BYTES)
            .map_err(|e| e.to_string())?
            .into();
    let spec = |via| RunSpec {
        bin: &bin,
        service_config: &service_config,
        via,
        config: &config,
        frames: &frames,
        duration_s,
    };
    let before_ms = crate::bench::yardstick_ms();
    let shm = nominal_run(&spec("shm"), args).await?;
    let between_ms = crate::bench::yardstick_ms();
    let grpc = nominal_run(&spec("grpc"), args).await?;
    let after_ms = crate::bench::yardstick_ms();
    let shm_fast = throughput_run(&spec("shm")).await?;
    let grpc_fast = throughput_run(&spec("grpc")).await?;
    let load = if args.load_factor > 0.0 {
        load_run(&spec("shm"), args.load_factor).await?
    } else {
        Value::Null
    };
    let peak = [&shm, &grpc]
        .iter()
        .filter_map(|r| r.get("peak_rss_mb").and_then(Value::as_f64))
        .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))));
    let us = |v: &Value| v.as_f64().map_or(Value::Null, |ms| json!(ms * 1e3));
    Ok(json!({
        "scenario": "demo",
        "duration_s": duration_s,
        "clients": args.clients,
        "query_rate_hz": args.query_rate_hz,
        "state_update_p99_ms": get(&shm, &["frame_to_state", "p99_ms"]),
        "lidar_to_dem_p99_ms": get(&shm, &["stages", "dem_lidar", "p99_ms"]),
        "frame_to_site_p99_ms": get(&shm, &["frame_to_site", "p99_ms"]),
        "shm_ingest_p99_us": us(get(&shm, &["shm_ingest", "p99_ms"])),
        "shm_ingest_frames_per_s": get(&shm_fast, &["ingest_frames_per_s"]),
        "grpc_ingest_frames_per_s": get(&grpc_fast, &["ingest_frames_per_s"]),
        "grpc_ingest_mb_per_s_est": get(&grpc_fast, &["ingest_mb_per_s_est"]),
        "site_query_p50_ms": get(&shm, &["site_query", "p50_ms"]),
        "site_query_p99_ms": get(&shm, &["site_query", "p99_ms"]),
        "peak_rss_mb": peak,
        "load_rss_growth_pct": get(&load, &["rss_growth_after_warmup_pct"]),
        "lidar_16k_to_dem_p99_ms": get(&load, &["dem_lidar", "p99_ms"]),
        "shm": shm,
        "grpc": grpc,
        "shm_fast": shm_fast,
        "grpc_fast": grpc_fast,
        "load": load,
        "vm_yardstick": {
            "what": crate::bench::YARDSTICK,
            "before_shm_ms": before_ms,
            "between_ms": between_ms,
            "after_grpc_ms": after_ms,
        },
        "notes": [
            "Latency quantiles from /metrics are the upper bound of the cumulative histogram bucket where the quantile falls; null without observations or when it falls in +Inf.",
            "Top-level latencies and site queries come from the nominal iceoryx2 run (real-time feed): state_update = pinpoint_frame_to_state_seconds (accepted -> state updated), lidar_to_dem = stage dem_lidar (one LIDAR frame's returns into the rolling DEM and the regional map; the demo's frames have 121 or 4096 returns), frame_to_site = pinpoint_frame_to_site_seconds (the newest frame a fusion took -> its sites published), shm_ingest = pinpoint_shm_ingest_seconds (iceoryx2 publish stamp -> accepted).",
            "Throughput: accepted frames (GetStats) / feed wall time at fast pace; MB/s = accepted frames/s times the mean protobuf-encoded size of the frames sent (the service counts no bytes; the shm layout differs).",
            "Site queries: N tasks sharing one gRPC channel, together at query_rate_hz, from the first site until the feed ends; every answer timed.",
            "The load run flies the flash LIDAR at 128 x 128 (16384 returns a frame; the demo's is 64 x 64): lidar_16k_to_dem_p99_ms is its dem_lidar p99 (stripe frames of 121 returns are in the same histogram).",
            "peak_rss_mb = VmHWM of the nominal runs' pinpointd. The load run samples VmRSS every 0.5 s; growth = (max after warm-up - value at warm-up) / value at warm-up, end growth the same with the last sample, warm-up = the first quarter of the run; rss_max_mb_per_5s is the series.",
            "vm_yardstick: fixed work timed in this process with no pinpointd running, on every core at once (one value per core), before the iceoryx2 nominal run, between it and the gRPC one, and after that: the machine's speed around each run, to read the figures against (on the 2-core dev VM a core took about 4 ms in a quiet phase and up to twice that in slow ones).",
            "The simulated acquisition's frames are rendered before the runs and replayed by this process on the same 2 cores as pinpointd and the query clients (until 2026-12-14 they were rendered live, at about 0.1 core on average and in bursts)."
        ],
    }))
}

#[cfg(test)]
#[allow(clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn a_summary_against_a_target_counts_what_exceeds_it() {
        // Cumulative counts, as /metrics has them.
        let b = [
            (0.1, 5),
            (0.15, 8),
            (0.2, 9),
            (0.25, 10),
            (0.3, 10),
            (f64::INFINITY, 10),
        ];
        let v = hist_summary_against(&b, 0.150, "over_150_ms");
        assert_eq!(v["count"], 10);
        assert_eq!(v["over_150_ms"], 2);
        assert_eq!(v["max_bucket_ms"], 250.0);
        assert_eq!(v["p99_ms"], 250.0);
        let empty = [(0.1, 0), (f64::INFINITY, 0)];
        let v = hist_summary_against(&empty, 0.1, "over");
        assert_eq!(v["over"], 0);
        assert!(v["max_bucket_ms"].is_null());
    }

    #[test]
    fn a_duration_beyond_what_is_rendered_beforehand_is_refused() {
        let args = |d: f64| E2eArgs {
            pinpointd: None,
            duration_s: Some(d),
            clients: 1,
            query_rate_hz: 10.0,
            load_factor: 0.0,
        };
        assert!(check(&args(MAX_DURATION_S)).is_ok());
        for d in [MAX_DURATION_S + 1.0, 0.0, f64::NAN, f64::INFINITY] {
            let err = check(&args(d))
                .err()
                .unwrap_or_else(|| panic!("{d} accepted"));
            assert!(err.contains("--duration-s"), "{err}");
        }
    }
}
