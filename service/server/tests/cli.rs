//! pinpointd's command line: help, config printing and config errors.
#![allow(
    clippy::panic,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]

use std::process::Command;

fn pinpointd(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_pinpointd"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn print_config_shows_flags_over_defaults() {
    let (code, out, err) = pinpointd(&[
        "--print-config",
        "--grpc-listen",
        "127.0.0.1:5",
        "--shm-prefix",
        "lander-a",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("grpc_listen = \"127.0.0.1:5\""), "{out}");
    assert!(out.contains("shm_prefix = \"lander-a\""), "{out}");
    assert!(out.contains("id = \"imu0\""), "{out}");
}

#[test]
fn bad_config_is_rejected_with_the_key() {
    let path = std::env::temp_dir().join(format!("pinpointd-bad-{}.toml", std::process::id()));
    std::fs::write(&path, "[ingest]\nqueue_capacty = 3\n").unwrap_or_else(|e| panic!("{e}"));
    let (code, _, err) = pinpointd(&[
        "--config",
        path.to_str().unwrap_or_default(),
        "--print-config",
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("queue_capacty"), "{err}");
    let (code, _, err) = pinpointd(&["--config", "/nonexistent/pinpoint.toml"]);
    assert_eq!(code, 2);
    assert!(err.contains("/nonexistent/pinpoint.toml"), "{err}");
    let _ = std::fs::remove_file(path);
}

#[test]
fn help_describes_the_listening_line() {
    let (code, out, _) = pinpointd(&["--help"]);
    assert_eq!(code, 0);
    assert!(
        out.contains("--demo") && out.contains("pinpointd listening grpc="),
        "{out}"
    );
}
