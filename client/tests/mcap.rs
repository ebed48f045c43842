//! `pinpoint simulate --via mcap:OUT` writes an MCAP file that holds the same frames as
//! `--via jsonl:OUT`, one protobuf channel per sensor, and `pinpoint publish` reads it back.
#![allow(
    clippy::panic,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use pinpoint_client::mcap_log;
use pinpoint_proto::{json, v1};
use prost::Message as _;

fn pinpoint(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pinpoint"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{e}"))
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pinpoint-mcap-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn simulate(via: &str) {
    let out = pinpoint(&[
        "simulate",
        "--scenario",
        "demo",
        "--seed",
        "3",
        "--via",
        via,
        "--fast",
        "--duration-s",
        "3",
    ]);
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn record(path: &Path) -> Vec<u8> {
    simulate(&format!("mcap:{}", path.display()));
    std::fs::read(path).unwrap()
}

/// The JSON lines of the same run, and the frames they parse to.
fn jsonl(path: &Path) -> (Vec<String>, Vec<v1::SensorFrame>) {
    simulate(&format!("jsonl:{}", path.display()));
    let lines: Vec<String> = std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(str::to_owned)
        .collect();
    let frames = lines
        .iter()
        .map(|l| json::from_json("pinpoint.v1.SensorFrame", l).unwrap())
        .collect();
    (lines, frames)
}

#[test]
fn mcap_holds_the_jsonl_frames_one_channel_per_sensor() {
    let d = dir("same");
    let bytes = record(&d.join("run.mcap"));
    let (lines, expected) = jsonl(&d.join("run.jsonl"));
    assert!(expected.len() > 100, "{} frames", expected.len());

    // The same frames, in the same order.
    let frames = mcap_log::read_frames(&bytes).unwrap();
    assert_eq!(frames.len(), expected.len());
    // Compared as the JSON lines were written: parsing JSON back may round the last bit of an
    // f64 (serde_json without `float_roundtrip`), while MCAP keeps the protobuf bytes.
    let as_json: Vec<String> = frames
        .iter()
        .map(|f| {
            json::to_json("pinpoint.v1.SensorFrame", f)
                .unwrap()
                .to_string()
        })
        .collect();
    for (i, (a, b)) in as_json.iter().zip(&lines).enumerate() {
        assert_eq!(
            a, b,
            "frame {i} differs between the MCAP file and the JSON lines"
        );
    }

    let header = pinpoint_proto::convert::wire::wire_header;
    for (i, (a, b)) in frames.iter().zip(&expected).enumerate() {
        assert_eq!(header(a), header(b), "frame {i}");
        assert_eq!(
            mcap_log::frame_kind(a),
            mcap_log::frame_kind(b),
            "frame {i}"
        );
    }

    // Every message: on its sensor's channel, timed by the frame's mission time.
    let messages: Vec<mcap::Message> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .collect();
    assert_eq!(messages.len(), expected.len());
    let mut kinds_by_topic: BTreeMap<String, String> = BTreeMap::new();
    for (m, f) in messages.iter().zip(&frames) {
        let header = header(f).unwrap();
        assert_eq!(
            m.channel.topic,
            format!("/pinpoint/v1/{}", header.sensor_id)
        );
        assert_eq!(m.channel.message_encoding, "protobuf");
        assert_eq!((m.log_time, m.publish_time), (header.t_ns, header.t_ns));
        assert_eq!(u64::from(m.sequence), header.seq);
        assert_eq!(m.data.as_ref(), f.encode_to_vec().as_slice());
        let kind = mcap_log::frame_kind(f).unwrap();
        assert_eq!(
            m.channel.metadata.get("kind").map(String::as_str),
            Some(kind)
        );
        kinds_by_topic.insert(m.channel.topic.clone(), kind.to_owned());
    }
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut topics: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    topics.sort_unstable();
    let sensors: Vec<&str> = kinds_by_topic.keys().map(String::as_str).collect();
    assert_eq!(topics, sensors, "one channel per sensor");
    assert!(
        ["imu", "doppler", "altimeter", "camera", "lidar"]
            .iter()
            .all(|k| kinds_by_topic.values().any(|v| v == k)),
        "{kinds_by_topic:?}"
    );
    assert_eq!(
        summary.stats.as_ref().unwrap().message_count,
        expected.len() as u64
    );

    // One schema: protobuf, with a descriptor set a viewer can decode the frames with.
    assert_eq!(summary.schemas.len(), 1);
    let schema = summary.schemas.values().next().unwrap();
    assert_eq!(schema.name, "pinpoint.v1.SensorFrame");
    assert_eq!(schema.encoding, "protobuf");
    let pool = prost_reflect::DescriptorPool::decode(schema.data.as_ref()).unwrap();
    let descriptor = pool.get_message_by_name("pinpoint.v1.SensorFrame").unwrap();
    let first =
        prost_reflect::DynamicMessage::decode(descriptor, messages[0].data.as_ref()).unwrap();
    assert_eq!(first.encode_to_vec(), frames[0].encode_to_vec());
}

#[test]
fn the_same_seed_gives_byte_identical_files() {
    let d = dir("determinism");
    let a = record(&d.join("a.mcap"));
    let b = record(&d.join("b.mcap"));
    assert!(
        a == b,
        "two runs of the same seed wrote different MCAP files"
    );
}

#[test]
fn a_corrupt_mcap_is_bad_input() {
    let d = dir("corrupt");
    let good = record(&d.join("good.mcap"));
    let mut flipped = good.clone();
    // Inside the first chunk: its CRC no longer matches.
    let middle = flipped.len() / 2;
    flipped[middle] ^= 0xff;
    let cases: [(&str, &[u8]); 4] = [
        ("truncated.mcap", &good[..good.len() / 3]),
        ("flipped.mcap", &flipped),
        ("not-mcap.mcap", b"{\"imu\":{}}\n"),
        // No .mcap name: found by its magic bytes.
        ("truncated.bin", &good[..good.len() - 20]),
    ];
    for (name, bytes) in cases {
        let path = d.join(name);
        std::fs::write(&path, bytes).unwrap();
        let path = path.display().to_string();
        let out = pinpoint(&[
            "publish",
            "--via",
            "grpc",
            "--server",
            "http://127.0.0.1:9",
            &path,
        ]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {stderr}");
        assert!(stderr.contains(&path), "{name}: {stderr}");
        assert!(stderr.contains("MCAP"), "{name}: {stderr}");
        assert!(stderr.contains("nothing was sent"), "{name}: {stderr}");
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    }
}

#[test]
fn publish_reads_an_mcap_file() {
    let d = dir("publish");
    let path = d.join("run.mcap");
    let frames = mcap_log::read_frames(&record(&path)).unwrap();
    // With no pinpointd listening, every frame is unheard: the count says all were read.
    let prefix = format!("pinpoint_mcap_test_{}_", std::process::id());
    let out = pinpoint(&[
        "publish",
        "--via",
        "shm",
        "--prefix",
        &prefix,
        &path.display().to_string(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(
        stderr.contains(&format!("{} of {} frame(s)", frames.len(), frames.len())),
        "{stderr}"
    );
}

#[test]
fn mcap_needs_a_file() {
    let out = pinpoint(&["simulate", "--via", "mcap:-", "--fast", "--duration-s", "1"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("standard output"), "{stderr}");

    let out = pinpoint(&["simulate", "--via", "mcap:", "--fast", "--duration-s", "1"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("mcap:OUT"), "{stderr}");

    let help = pinpoint(&["simulate", "--help"]);
    assert!(String::from_utf8_lossy(&help.stdout).contains("mcap:OUT"));
}
