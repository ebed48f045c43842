//! The harness of the end-to-end tests: start the real `pinpointd` binary on port 0 with a
//! unique iceoryx2 prefix, read its listening line, talk to it, stop it with SIGTERM.
//!
//! The binaries are found next to the test executable (`target/<profile>/pinpointd`), where
//! `cargo test --workspace` builds them (pinpoint-service and pinpoint-client have integration
//! tests of their own, which makes cargo build their binaries). `PINPOINTD_BIN` and
//! `PINPOINT_BIN` override the paths.
#![allow(
    clippy::expect_used,
    clippy::panic,
    clippy::unwrap_used,
    clippy::indexing_slicing
)]

use std::io::{BufRead, BufReader, Read};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// A binary of the workspace, next to the running test executable.
pub fn binary(name: &str) -> PathBuf {
    let env_name = format!("{}_BIN", name.to_uppercase());
    if let Ok(p) = std::env::var(&env_name) {
        return PathBuf::from(p);
    }
    let exe = std::env::current_exe().expect("current_exe");
    // target/<profile>/deps/<test> -> target/<profile>/<name>
    let dir = exe.parent().and_then(|d| d.parent()).expect("target dir");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not found; run the tests with `cargo test --workspace` (which builds it) or set {env_name}",
        path.display()
    );
    path
}

/// A prefix no other test (or test run) uses.
pub fn unique_prefix(test: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "e2e-{test}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// A running pinpointd.
#[derive(Debug)]
pub struct Pinpointd {
    child: Option<Child>,
    pub grpc: SocketAddr,
    pub http: SocketAddr,
    pub prefix: String,
    stderr: Arc<Mutex<String>>,
}

impl Pinpointd {
    /// Starts pinpointd with `args` on port 0 and a unique prefix, and waits for its
    /// listening line.
    pub fn start(test: &str, args: &[&str]) -> Self {
        let prefix = unique_prefix(test);
        let mut child = Command::new(binary("pinpointd"))
            .args([
                "--grpc-listen",
                "127.0.0.1:0",
                "--http-listen",
                "127.0.0.1:0",
                "--shm-prefix",
                &prefix,
            ])
            .args(args)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn pinpointd");
        let stderr = Arc::new(Mutex::new(String::new()));
        let mut err_pipe = child.stderr.take().expect("stderr");
        let sink = stderr.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = err_pipe.read(&mut buf) {
                if n == 0 {
                    break;
                }
                sink.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        let stdout = child.stdout.take().expect("stdout");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut lines = BufReader::new(stdout).lines();
            if let Some(Ok(line)) = lines.next() {
                let _ = tx.send(line);
            }
            for _ in lines {}
        });
        let line = match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(line) => line,
            Err(_) => {
                let _ = child.kill();
                panic!(
                    "pinpointd printed no listening line; stderr:\n{}",
                    stderr.lock().unwrap()
                );
            }
        };
        let (grpc, http) = parse_listening_line(&line)
            .unwrap_or_else(|| panic!("unexpected first line from pinpointd: {line:?}"));
        Pinpointd {
            child: Some(child),
            grpc,
            http,
            prefix,
            stderr,
        }
    }

    pub fn grpc_url(&self) -> String {
        format!("http://{}", self.grpc)
    }

    pub fn http_url(&self, path: &str) -> String {
        format!("http://{}{path}", self.http)
    }

    /// GET a path; returns the status and the body parsed as JSON (or as a JSON string).
    pub async fn get(&self, path: &str) -> (u16, serde_json::Value) {
        let resp = reqwest::get(self.http_url(path)).await.expect("HTTP GET");
        let status = resp.status().as_u16();
        let text = resp.text().await.expect("body");
        let body = serde_json::from_str(&text).unwrap_or(serde_json::Value::String(text));
        (status, body)
    }

    /// The stats as JSON (from /api/v1/stats).
    pub async fn stats(&self) -> serde_json::Value {
        let (status, body) = self.get("/api/v1/stats").await;
        assert_eq!(status, 200, "{body}");
        body
    }

    pub fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// Sends SIGTERM and waits for the exit (at most `timeout`).
    pub fn terminate(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let mut child = self.child.take()?;
        let _ = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status();
        let deadline = Instant::now() + timeout;
        loop {
            if let Ok(Some(status)) = child.try_wait() {
                return Some(status);
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                let _ = child.wait();
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Pinpointd {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

pub use pinpoint_client::listening::parse_listening_line;

/// The stats row of one sensor.
pub fn sensor_stats<'a>(stats: &'a serde_json::Value, sensor_id: &str) -> &'a serde_json::Value {
    stats["sensors"]
        .as_array()
        .and_then(|a| a.iter().find(|s| s["sensorId"] == sensor_id))
        .unwrap_or_else(|| panic!("no stats row for {sensor_id} in {stats}"))
}

/// A u64 counter in canonical JSON (a string) or plain number.
pub fn count(v: &serde_json::Value) -> u64 {
    match v {
        serde_json::Value::String(s) => s.parse().unwrap_or(0),
        serde_json::Value::Number(n) => n.as_u64().unwrap_or(0),
        _ => 0,
    }
}

/// How many frames of `reason` were rejected for `sensor_id`.
pub fn rejected(stats: &serde_json::Value, sensor_id: &str, reason: &str) -> u64 {
    sensor_stats(stats, sensor_id)["rejected"]
        .as_array()
        .and_then(|a| a.iter().find(|r| r["reason"] == reason))
        .map_or(0, |r| count(&r["count"]))
}

/// Polls `check` until it returns Some, or panics after `timeout` with `what`.
pub async fn eventually<T, F, Fut>(timeout: Duration, what: &str, mut check: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = check().await {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Protobuf frames for the tests, from the default config's sensors.
pub mod frames {
    use pinpoint_proto::v1;
    use pinpoint_proto::v1::sensor_frame::Frame as Wire;

    pub fn header(sensor_id: &str, t_ns: u64, seq: u64) -> Option<v1::FrameHeader> {
        Some(v1::FrameHeader {
            t_ns,
            sensor_id: sensor_id.into(),
            seq,
        })
    }

    pub fn v(x: f64, y: f64, z: f64) -> Option<v1::Vector3> {
        Some(v1::Vector3 { x, y, z })
    }

    pub fn identity_pose() -> Option<v1::Pose> {
        Some(v1::Pose {
            rotation: Some(v1::Quaternion {
                w: 1.0,
                x: 0.0,
                y: 0.0,
                z: 0.0,
            }),
            translation_m: v(0.0, 0.0, 0.0),
        })
    }

    pub fn imu(t_ns: u64, rate_y: f64) -> v1::SensorFrame {
        v1::SensorFrame {
            frame: Some(Wire::Imu(v1::ImuFrame {
                header: header("imu0", t_ns, t_ns),
                angular_rate_rad_s: v(0.0, rate_y, 0.0),
                specific_force_m_s2: v(0.0, 0.0, 1.62),
            })),
        }
    }

    pub fn nav_fix(t_ns: u64, east: f64, north: f64, up: f64) -> v1::SensorFrame {
        v1::SensorFrame {
            frame: Some(Wire::NavFix(v1::NavFixFrame {
                header: header("nav0", t_ns, 0),
                position_map_m: v(east, north, up),
                sigma_m: v(1.0, 1.0, 2.0),
            })),
        }
    }

    /// Star tracker: body frame aligned with the map frame.
    pub fn star_level(t_ns: u64) -> v1::SensorFrame {
        v1::SensorFrame {
            frame: Some(Wire::StarTracker(v1::StarTrackerFrame {
                header: header("star0", t_ns, 0),
                attitude: Some(v1::Quaternion {
                    w: 1.0,
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                }),
                sigma_rad: 1e-4,
            })),
        }
    }

    /// A range image looking straight down (sensor z -> body -z) at flat ground `range_m` below.
    /// Extrinsics: a half turn about body x maps sensor +z onto body -z.
    pub fn lidar_down(t_ns: u64, rows: u32, cols: u32, range_m: f32) -> v1::SensorFrame {
        let fov = 0.3_f64;
        let mut ranges = Vec::with_capacity((rows * cols) as usize);
        for r in 0..rows {
            for c in 0..cols {
                // Range along each pinhole ray to a plane at distance range_m on the boresight.
                let x = (f64::from(c) + 0.5 - f64::from(cols) / 2.0) / (f64::from(cols) / 2.0)
                    * (fov / 2.0).tan();
                let y = (f64::from(r) + 0.5 - f64::from(rows) / 2.0) / (f64::from(rows) / 2.0)
                    * (fov / 2.0).tan();
                ranges.push((f64::from(range_m) * (1.0 + x * x + y * y).sqrt()) as f32);
            }
        }
        v1::SensorFrame {
            frame: Some(Wire::Lidar(v1::LidarFrame {
                header: header("lidar0", t_ns, 0),
                extrinsics: Some(v1::Pose {
                    rotation: Some(v1::Quaternion {
                        w: 0.0,
                        x: 1.0,
                        y: 0.0,
                        z: 0.0,
                    }),
                    translation_m: v(0.0, 0.0, 0.0),
                }),
                data: Some(v1::lidar_frame::Data::RangeImage(v1::RangeImage {
                    rows,
                    cols,
                    ranges_m: ranges,
                    ray_model: Some(v1::RayModel {
                        kind: v1::RayModelKind::Pinhole as i32,
                        horizontal_fov_rad: fov,
                        vertical_fov_rad: fov,
                    }),
                })),
            })),
        }
    }
}
