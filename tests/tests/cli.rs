//! The `pinpoint` CLI against a real pinpointd.
#![allow(
    clippy::panic,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]

use std::process::Command;
use std::time::Duration;

use pinpoint_e2e::{Pinpointd, binary, count, eventually, sensor_stats};

const WAIT: Duration = Duration::from_secs(10);

fn pinpoint(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(binary("pinpoint"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

const GOOD: &str = r#"{"imu":{"header":{"tNs":"1000","sensorId":"imu0","seq":"1"},"angularRateRadS":{"x":0.0,"y":0.0,"z":0.01},"specificForceMS2":{"x":0.0,"y":0.0,"z":1.62}}}"#;
const BAD_VALUE: &str = r#"{"sunSensor":{"header":{"tNs":"1000","sensorId":"sun0","seq":"1"},"sunDirectionBody":{"x":0.0,"y":0.0,"z":2.0}}}"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn publish_over_grpc_and_shm_then_query() {
    let pd = Pinpointd::start("cli", &[]);
    let dir = std::env::temp_dir().join(format!("pinpoint-e2e-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();

    // A line that does not parse: named by number, nothing sent.
    let broken = dir.join("broken.jsonl");
    std::fs::write(&broken, format!("{GOOD}\n\n{{\"imu\": [}}\n")).unwrap();
    let (code, _, err) = pinpoint(&[
        "publish",
        "--via",
        "grpc",
        "--server",
        &pd.grpc_url(),
        broken.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("broken.jsonl:3:") && err.contains("nothing was sent"),
        "{err}"
    );

    // gRPC: one good frame, one the service rejects with its reason.
    let file = dir.join("frames.jsonl");
    std::fs::write(&file, format!("{GOOD}\n{BAD_VALUE}\n")).unwrap();
    let (code, out, err) = pinpoint(&[
        "publish",
        "--via",
        "grpc",
        "--server",
        &pd.grpc_url(),
        file.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{out}{err}");
    assert!(
        out.contains("accepted 1 rejected 1") && out.contains("not_unit"),
        "{out}"
    );

    // Shared memory: counted by the service.
    let shm_file = dir.join("shm.jsonl");
    std::fs::write(&shm_file, GOOD.replace("\"1000\"", "\"2000\"")).unwrap();
    let (code, out, err) = pinpoint(&[
        "publish",
        "--via",
        "shm",
        "--prefix",
        &pd.prefix,
        shm_file.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    eventually(WAIT, "shm frame from the CLI counted", || async {
        let s = pd.stats().await;
        (count(&sensor_stats(&s, "imu0")["acceptedShm"]) == 1).then_some(())
    })
    .await;

    let (code, out, err) = pinpoint(&["stats", "--server", &pd.grpc_url()]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("imu0") && out.contains("not_unit=1"), "{out}");
    let (code, out, _) = pinpoint(&["stats", "--json", "--server", &pd.grpc_url()]);
    assert_eq!(code, 0);
    let stats: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(count(&stats["acceptedTotal"]), 2);

    let (code, out, _) = pinpoint(&["state", "--server", &pd.grpc_url()]);
    assert_eq!(code, 0);
    assert!(
        out.contains("angular_rate_body_rad_s") && out.contains("unavailable:"),
        "{out}"
    );
    let (code, _, err) = pinpoint(&["site", "--server", &pd.grpc_url()]);
    assert_eq!(code, 1);
    assert!(err.contains("unavailable"), "{err}");
    // The first state of a watch comes at once; later ones on change.
    let (code, out, _) = pinpoint(&[
        "watch",
        "--count",
        "1",
        "--json",
        "--server",
        &pd.grpc_url(),
    ]);
    assert_eq!(code, 0);
    assert_eq!(out.lines().count(), 1, "{out}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn unreachable_server_is_a_clear_error() {
    // Nothing listens on port 1.
    let (code, _, err) = pinpoint(&["state", "--server", "http://127.0.0.1:1"]);
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("cannot reach pinpointd at http://127.0.0.1:1"),
        "{err}"
    );
    // Shared memory with no pinpointd under the prefix: said so, not silently lost.
    let file =
        std::env::temp_dir().join(format!("pinpoint-e2e-nobody-{}.jsonl", std::process::id()));
    std::fs::write(&file, GOOD).unwrap();
    let prefix = pinpoint_e2e::unique_prefix("nobody");
    let (code, _, err) = pinpoint(&[
        "publish",
        "--via",
        "shm",
        "--prefix",
        &prefix,
        file.to_str().unwrap(),
    ]);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("reached no subscriber"), "{err}");
    let _ = std::fs::remove_file(file);
    let (code, out, _) = pinpoint(&["publish", "--help"]);
    assert_eq!(code, 0);
    assert!(
        out.contains("--via") && out.contains("canonical JSON"),
        "{out}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulate_into_a_file_then_publish_it_and_simulate_over_grpc() {
    let pd = Pinpointd::start("simulate", &[]);
    let dir = std::env::temp_dir().join(format!("pinpoint-e2e-sim-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("descent.jsonl");
    let (code, out, err) = pinpoint(&[
        "simulate",
        "--via",
        &format!("jsonl:{}", file.display()),
        "--fast",
        "--duration-s",
        "1.5",
        "--seed",
        "7",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let lines = std::fs::read_to_string(&file).unwrap().lines().count();
    // 1.5 s of the demo suite: at least the IMU's 300 samples plus the others.
    assert!(lines > 350, "{lines} frames\n{out}");
    assert!(out.contains(&format!("{lines} frames")), "{out}");

    // Every simulated frame is valid for pinpointd.
    let (code, out, err) = pinpoint(&[
        "publish",
        "--via",
        "grpc",
        "--server",
        &pd.grpc_url(),
        file.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(
        out.contains(&format!("accepted {lines} rejected 0")),
        "{out}"
    );

    // Straight over gRPC (a second run of the same clock is rejected as going back in time,
    // so use a fresh service).
    let pd2 = Pinpointd::start("simulate2", &[]);
    let (code, out, err) = pinpoint(&[
        "simulate",
        "--via",
        "grpc",
        "--server",
        &pd2.grpc_url(),
        "--fast",
        "--duration-s",
        "0.5",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("rejected 0"), "{out}");
    let stats = pd2.stats().await;
    assert!(count(&stats["acceptedTotal"]) > 100, "{stats}");

    let (code, _, err) = pinpoint(&["simulate", "--scenario", "mars", "--via", "grpc"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("unknown scenario \"mars\"") && err.contains("demo"),
        "{err}"
    );
    let (code, _, err) = pinpoint(&["simulate", "--via", "carrier-pigeon"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("expected shm, grpc, jsonl:OUT or mcap:OUT"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(dir);
    drop(pd);
}

#[test]
fn scenario_files_drive_simulate_and_bad_ones_name_the_field() {
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/demo.toml");
    let (code, out, err) = pinpoint(&[
        "simulate",
        "--scenario",
        shipped,
        "--via",
        "jsonl:-",
        "--fast",
        "--duration-s",
        "0.2",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.lines().count() > 40, "{}", out.lines().count());
    // What --print-scenario writes, --scenario reads back.
    let (code, printed, _) =
        pinpoint(&["simulate", "--scenario", "descent_2km", "--print-scenario"]);
    assert_eq!(code, 0);
    assert_eq!(
        printed.trim(),
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/descent_2km.toml"
        ))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .collect::<Vec<_>>()
        .join("\n")
        .trim()
    );
    let bad =
        std::env::temp_dir().join(format!("pinpoint-bad-scenario-{}.toml", std::process::id()));
    std::fs::write(&bad, printed.replacen("bit_depth = 8", "bit_depth = 9", 1)).unwrap();
    let (code, _, err) = pinpoint(&[
        "simulate",
        "--scenario",
        bad.to_str().unwrap(),
        "--via",
        "jsonl:-",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("sensors.camera.bit_depth") && err.contains(bad.to_str().unwrap()),
        "{err}"
    );
    let _ = std::fs::remove_file(bad);
}

/// `bench e2e` refuses bad arguments as usage errors, and a missing pinpointd by its path,
/// before it starts anything.
#[test]
fn bench_e2e_checks_its_arguments_before_starting_anything() {
    let (code, _, err) = pinpoint(&["bench", "e2e", "--query-rate-hz", "0"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--query-rate-hz"), "{err}");
    let (code, _, err) = pinpoint(&["bench", "e2e", "--load-factor", "-1"]);
    assert_eq!(code, 2, "{err}");
    let (code, _, err) = pinpoint(&["bench", "e2e", "--duration-s", "0"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--duration-s"), "{err}");
    let (code, _, err) = pinpoint(&["bench", "e2e", "--pinpointd", "/nonexistent/pinpointd"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("/nonexistent/pinpointd not found"), "{err}");
}
