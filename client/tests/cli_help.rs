//! The `pinpoint` CLI's own checks (the end-to-end ones against pinpointd live in tests/).
#![allow(
    clippy::panic,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]

use std::process::Command;

#[test]
fn every_command_has_help() {
    for cmd in ["state", "site", "stats", "watch", "publish", "fetch-dem"] {
        let out = Command::new(env!("CARGO_BIN_EXE_pinpoint"))
            .args([cmd, "--help"])
            .output()
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(out.status.success(), "{cmd}");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("--server"), "{cmd}: {text}");
    }
}

#[test]
fn a_missing_file_is_a_usage_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_pinpoint"))
        .args(["publish", "--via", "grpc", "/nonexistent/frames.jsonl"])
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/frames.jsonl"));
}
