//! The ground-station dashboard in a real headless Chromium: `pinpointd --demo` serves `/`,
//! Debian's Chromium loads it through ChromeDriver (W3C WebDriver, spoken here over plain
//! HTTP with reqwest: no driver crate), and the test reads the page as a person would: the
//! altitude and the chosen site appear, the altitude changes, the map canvas holds terrain,
//! hazard cells, the chosen site and the egress path. It saves a screenshot to
//! `target/tmp/dashboard.png` (`CARGO_TARGET_TMPDIR`).
//!
//! Skips, saying why, when /usr/bin/chromium or /usr/bin/chromedriver is missing
//! (`scripts/chromium.sh` installs them), unless `PINPOINT_REQUIRE_CHROMIUM=1`, which turns the
//! skip into a failure. `CHROMIUM_BIN` and `CHROMEDRIVER_BIN` override the paths.

#![allow(clippy::panic, clippy::indexing_slicing, clippy::expect_used)]

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use pinpoint_e2e::Pinpointd;
use serde_json::{Value, json};

/// The flags the machine's notes ask for (no background connections on a closed network).
const CHROMIUM_FLAGS: &[&str] = &[
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
    "--window-size=1480,1100",
];

fn tool(env: &str, default: &str) -> PathBuf {
    std::env::var_os(env).map_or_else(|| PathBuf::from(default), PathBuf::from)
}

/// Chromium and ChromeDriver, or None (after saying why) when the test must skip.
fn browser() -> Option<(PathBuf, PathBuf)> {
    let chromium = tool("CHROMIUM_BIN", "/usr/bin/chromium");
    let driver = tool("CHROMEDRIVER_BIN", "/usr/bin/chromedriver");
    let missing: Vec<String> = [&chromium, &driver]
        .iter()
        .filter(|p| !p.exists())
        .map(|p| p.display().to_string())
        .collect();
    if missing.is_empty() {
        return Some((chromium, driver));
    }
    let why = format!(
        "dashboard test: {} not found; install Debian's chromium and chromium-driver \
         (scripts/chromium.sh) to run it",
        missing.join(" and ")
    );
    assert!(
        std::env::var("PINPOINT_REQUIRE_CHROMIUM").as_deref() != Ok("1"),
        "{why} (PINPOINT_REQUIRE_CHROMIUM=1)"
    );
    eprintln!("SKIPPED: {why}");
    None
}

/// A running chromedriver. On drop (a panic included) it ends the browser session first,
/// since Chromium outlives a killed chromedriver, then stops the driver.
struct Driver {
    child: Child,
    port: u16,
    base: String,
    http: reqwest::Client,
    session: Option<String>,
}

impl Drop for Driver {
    fn drop(&mut self) {
        if let Some(id) = self.session.take() {
            delete_session_blocking(self.port, &id);
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `DELETE /session/{id}` over a plain TCP stream (Drop cannot await), bounded in time.
fn delete_session_blocking(port: u16, id: &str) {
    use std::io::{Read, Write};
    let Ok(mut stream) = std::net::TcpStream::connect(("127.0.0.1", port)) else {
        return;
    };
    let _ = stream.set_read_timeout(Some(Duration::from_secs(10)));
    let request = format!(
        "DELETE /session/{id} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
    );
    if stream.write_all(request.as_bytes()).is_ok() {
        // The answer comes once the browser has quit; its first bytes are enough.
        let mut answer = [0u8; 256];
        let _ = stream.read(&mut answer);
    }
}

impl Driver {
    async fn start(path: &Path) -> Self {
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port())
            .unwrap_or_else(|e| panic!("no free port: {e}"));
        let child = Command::new(path)
            .arg(format!("--port={port}"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {}: {e}", path.display()));
        let d = Driver {
            child,
            port,
            base: format!("http://127.0.0.1:{port}"),
            http: reqwest::Client::new(),
            session: None,
        };
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Ok(r) = d.http.get(format!("{}/status", d.base)).send().await
                && let Ok(v) = r.json::<Value>().await
                && v["value"]["ready"] == true
            {
                return d;
            }
            assert!(Instant::now() < deadline, "chromedriver did not get ready");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// One WebDriver command; the answer's `value`, or a panic with the driver's error.
    async fn call(&self, method: reqwest::Method, path: &str, body: Option<Value>) -> Value {
        let mut req = self.http.request(method, format!("{}{path}", self.base));
        if let Some(b) = body {
            req = req.json(&b);
        }
        let resp = req
            .send()
            .await
            .unwrap_or_else(|e| panic!("WebDriver {path}: {e}"));
        let status = resp.status();
        let v: Value = resp
            .json()
            .await
            .unwrap_or_else(|e| panic!("WebDriver {path}: {e}"));
        assert!(status.is_success(), "WebDriver {path}: {status} {v}");
        v["value"].clone()
    }
}

/// Runs `script` (a function body) in the page and returns its value.
async fn exec(d: &Driver, session: &str, script: &str) -> Value {
    d.call(
        reqwest::Method::POST,
        &format!("/session/{session}/execute/sync"),
        Some(json!({ "script": script, "args": [] })),
    )
    .await
}

/// What a person reads off the page, and what the map canvas holds.
const READ_PAGE: &str = r##"
const text = (id) => document.getElementById(id).textContent;
const c = document.getElementById("map");
const px = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
let terrain = 0, hazard = 0, site = 0, path = 0, track = 0;
for (let i = 0; i < px.length; i += 4) {
  const r = px[i], g = px[i + 1], b = px[i + 2];
  if (r > 200 && g < 90 && b < 90) hazard++;
  else if (r < 110 && g > 220 && b > 100 && b < 170) site++;
  else if (r < 60 && g > 200 && b > 220) path++;
  else if (r > 230 && g < 110 && b > 190) track++;
  else if (Math.abs(r - g) < 40 && r > 35 && b > 40) terrain++;
}
const h = window.pinpointDashboard || {};
return {
  altitude: text("altitude"), mission: text("mission-t"), site: text("site-chosen"),
  ttc: text("ttc"), attitude: text("att"), sensors: document.querySelectorAll("#sensors tbody tr").length,
  timings: text("timings"), stateEvents: h.stateEvents || 0, mapRenders: h.mapRenders || 0,
  sitesShown: h.sitesShown || 0, errors: h.errors || [],
  pixels: { terrain, hazard, site, path, track, total: px.length / 4 },
};
"##;

fn altitude_m(page: &Value) -> Option<f64> {
    page["altitude"]
        .as_str()?
        .strip_suffix(" m")?
        .trim()
        .parse()
        .ok()
}

fn decode_base64(text: &str) -> Vec<u8> {
    let mut out = Vec::with_capacity(text.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0u32);
    for b in text.bytes() {
        let v = match b {
            b'A'..=b'Z' => b - b'A',
            b'a'..=b'z' => b - b'a' + 26,
            b'0'..=b'9' => b - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => continue, // padding, line breaks
        };
        acc = (acc << 6) | u32::from(v);
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_shows_the_descent_live_in_headless_chromium() {
    let Some((chromium, driver_path)) = browser() else {
        return;
    };
    let started = Instant::now();
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    // The default 500 m rover egress (planned on the regional map), five ranked sites.
    let config = dir.path().join("pinpoint.toml");
    std::fs::write(&config, "[hazard]\ntop_k = 5\n").unwrap_or_else(|e| panic!("{e}"));
    let config = config.display().to_string();
    let pd = Pinpointd::start("dashboard", &["--demo", "--config", &config]);

    let mut driver = Driver::start(&driver_path).await;
    let profile = dir.path().join("chromium-profile");
    let mut args: Vec<String> = CHROMIUM_FLAGS.iter().map(|s| (*s).to_owned()).collect();
    args.push(format!("--user-data-dir={}", profile.display()));
    let session = driver
        .call(
            reqwest::Method::POST,
            "/session",
            Some(json!({ "capabilities": { "alwaysMatch": {
                "browserName": "chrome",
                "goog:chromeOptions": { "binary": chromium.display().to_string(), "args": args },
            }}})),
        )
        .await;
    let session = session["sessionId"]
        .as_str()
        .unwrap_or_else(|| panic!("no session id in {session}"))
        .to_owned();
    driver.session = Some(session.clone());
    driver
        .call(
            reqwest::Method::POST,
            &format!("/session/{session}/url"),
            Some(json!({ "url": pd.http_url("/") })),
        )
        .await;
    let title = driver
        .call(
            reqwest::Method::GET,
            &format!("/session/{session}/title"),
            None,
        )
        .await;
    assert_eq!(title, "Pinpoint ground station");

    // The state and the chosen site appear, and the map is drawn with its layers.
    let deadline = Instant::now() + Duration::from_secs(45);
    let first = loop {
        let page = exec(&driver, &session, READ_PAGE).await;
        let px = &page["pixels"];
        let drawn = ["terrain", "hazard", "site", "path"]
            .iter()
            .all(|k| px[*k].as_u64().unwrap_or(0) > 20);
        let timed = page["timings"]
            .as_str()
            .is_some_and(|t| t.contains("DEM fusion"));
        if altitude_m(&page).is_some() && page["sitesShown"].as_u64() > Some(0) && drawn && timed {
            break page;
        }
        assert!(
            Instant::now() < deadline,
            "the dashboard did not show the state, a site and the map within 45 s: {page}\n{}",
            pd.stderr()
        );
        tokio::time::sleep(Duration::from_millis(250)).await;
    };
    let site = first["site"].as_str().unwrap_or_default();
    assert!(site.starts_with("chosen #1 at E"), "{site}");
    assert!(site.contains("yaw") && site.contains("egress"), "{site}");
    assert!(first["sensors"].as_u64() >= Some(8), "{first}");
    assert_eq!(first["errors"], json!([]), "{first}");

    // It updates: the altitude and the mission time move on.
    let alt0 = altitude_m(&first).unwrap_or(f64::NAN);
    let deadline = Instant::now() + Duration::from_secs(15);
    let later = loop {
        tokio::time::sleep(Duration::from_millis(500)).await;
        let page = exec(&driver, &session, READ_PAGE).await;
        if altitude_m(&page).is_some_and(|a| a != alt0) && page["mission"] != first["mission"] {
            break page;
        }
        assert!(
            Instant::now() < deadline,
            "the altitude did not change: {first} then {page}"
        );
    };
    assert!(later["stateEvents"].as_u64() > first["stateEvents"].as_u64());

    // Give the map one more refresh with a longer ground track (PINPOINT_DASHBOARD_SETTLE_S
    // to watch more of the descent first), then the screenshot.
    let settle_s = std::env::var("PINPOINT_DASHBOARD_SETTLE_S")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0)
        .unwrap_or(4.0);
    tokio::time::sleep(Duration::from_secs_f64(settle_s)).await;
    let shot = driver
        .call(
            reqwest::Method::GET,
            &format!("/session/{session}/screenshot"),
            None,
        )
        .await;
    let png = decode_base64(shot.as_str().unwrap_or_default());
    assert!(
        png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 50_000,
        "not a screenshot: {} bytes",
        png.len()
    );
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard.png");
    std::fs::write(&out, &png).unwrap_or_else(|e| panic!("write {}: {e}", out.display()));
    let last = exec(&driver, &session, READ_PAGE).await;
    eprintln!(
        "dashboard screenshot: {} ({} bytes, {:.1} s); page: altitude {} -> {}, {}",
        out.display(),
        png.len(),
        started.elapsed().as_secs_f64(),
        first["altitude"],
        last["altitude"],
        last["pixels"]
    );
    driver.session = None;
    driver
        .call(
            reqwest::Method::DELETE,
            &format!("/session/{session}"),
            None,
        )
        .await;
}

/// The routes the page uses, without a browser (so they are checked where Chromium is not
/// installed too): the page and its assets, `map` and `timings` events on the SSE stream,
/// several hazard layers in one answer, the egress path and its bad requests.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_routes_answer_without_a_browser() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let config = dir.path().join("pinpoint.toml");
    // A lander of its own, so that the footprint the page draws is seen to be the configured.
    std::fs::write(
        &config,
        "[hazard]\negress_m = 60.0\ntop_k = 3\n[hazard.lander]\nfootprint_radius_m = 2.25\n",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let config = config.display().to_string();
    let pd = Pinpointd::start("dashboard-routes", &["--demo", "--config", &config]);
    let lander: serde_json::Value = reqwest::get(pd.http_url("/dashboard/lander.json"))
        .await
        .unwrap_or_else(|e| panic!("lander.json: {e}"))
        .json()
        .await
        .unwrap_or_else(|e| panic!("lander.json body: {e}"));
    assert_eq!(lander["footprintRadiusM"].as_f64(), Some(2.25), "{lander}");
    assert_eq!(lander["legCount"].as_u64(), Some(4), "{lander}");

    for (path, content_type, needle) in [
        ("/", "text/html", "/dashboard.js"),
        ("/dashboard.js", "text/javascript", "EventSource"),
        ("/dashboard.css", "text/css", "canvas"),
    ] {
        let resp = reqwest::get(pd.http_url(path))
            .await
            .unwrap_or_else(|e| panic!("GET {path}: {e}"));
        assert_eq!(resp.status(), 200, "{path}");
        let ct = resp
            .headers()
            .get("content-type")
            .and_then(|v| v.to_str().ok())
            .unwrap_or_default()
            .to_owned();
        assert!(ct.starts_with(content_type), "{path}: {ct}");
        let body = resp.text().await.unwrap_or_default();
        assert!(body.contains(needle), "{path} lacks {needle:?}");
    }

    // The stream: a state first, then a map event; stats and timings within a second or two.
    let mut sse = reqwest::get(pd.http_url("/api/v1/events"))
        .await
        .unwrap_or_else(|e| panic!("SSE: {e}"));
    let mut text = String::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while !(text.contains("event: map") && text.contains("event: timings")) {
        assert!(Instant::now() < deadline, "no map / timings events: {text}");
        match tokio::time::timeout(Duration::from_secs(5), sse.chunk()).await {
            Ok(Ok(Some(chunk))) => text.push_str(&String::from_utf8_lossy(&chunk)),
            other => panic!("SSE ended: {other:?}\n{text}"),
        }
    }
    assert!(
        text.starts_with("event: state"),
        "{}",
        text.chars().take(80).collect::<String>()
    );
    drop(sse);

    let egress = pinpoint_e2e::eventually(Duration::from_secs(45), "an egress path", || async {
        let (status, body) = pd.get("/api/v1/egress?rank=0").await;
        (status == 200).then_some(body)
    })
    .await;
    let waypoints = egress["waypointsMapM"].as_array().map_or(0, Vec::len);
    assert!(waypoints >= 2, "{egress}");
    assert!(egress["reachM"].as_f64() >= Some(60.0 - 1e-6), "{egress}");
    let (status, body) = pd.get("/api/v1/egress?rank=99").await;
    assert_eq!(status, 404, "{body}");
    assert!(
        body["reason"]
            .as_str()
            .is_some_and(|r| r.contains("rank 99")),
        "{body}"
    );
    for bad in ["/api/v1/egress?rank=first", "/api/v1/egress?site=0"] {
        let (status, body) = pd.get(bad).await;
        assert_eq!(status, 400, "{bad}: {body}");
    }

    let (status, body) = pd
        .get("/api/v1/hazard?layer=elevation,hazard,safe&stride=4")
        .await;
    assert_eq!(status, 200, "{body}");
    let names: Vec<&str> = body["layers"]
        .as_array()
        .map(|ls| ls.iter().filter_map(|l| l["name"].as_str()).collect())
        .unwrap_or_default();
    assert_eq!(names, ["elevation", "hazard", "safe"]);
    let (status, body) = pd.get("/api/v1/hazard?layer=elevation,nope").await;
    assert_eq!(status, 400, "{body}");

    let (status, t) = pd.get("/api/v1/timings").await;
    assert_eq!(status, 200, "{t}");
    let stages = t["stages"].as_array().cloned().unwrap_or_default();
    let fusion = stages
        .iter()
        .find(|s| s["name"] == "dem_fusion")
        .unwrap_or_else(|| panic!("{t}"));
    assert!(fusion["lastS"].as_f64().is_some_and(|s| s > 0.0), "{t}");
    assert!(
        stages.iter().all(|s| s["lastS"].is_number()
            || s["meanS"].is_number()
            || s["unavailable"].is_string()),
        "every stage has a figure or a reason: {t}"
    );
}
