//! Prometheus text exposition of the ingest counters and pipeline progress.

use std::fmt::Write;

use pinpoint_proto::v1;

use crate::snapshot::Snapshot;

fn escape(label: &str) -> String {
    label
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

fn family(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
}

/// Renders `/metrics`. Every name starts with `pinpoint_`.
pub fn render(stats: &v1::Stats, snapshot: &Snapshot) -> String {
    let mut out = String::with_capacity(4096);
    let o = &mut out;

    let name = "pinpoint_frames_accepted_total";
    family(
        o,
        name,
        "counter",
        "Frames accepted, per sensor and transport.",
    );
    for s in &stats.sensors {
        let id = escape(&s.sensor_id);
        for (transport, n) in [("shm", s.accepted_shm), ("grpc", s.accepted_grpc)] {
            let _ = writeln!(o, "{name}{{sensor=\"{id}\",transport=\"{transport}\"}} {n}");
        }
    }

    let name = "pinpoint_frames_rejected_total";
    family(
        o,
        name,
        "counter",
        "Frames rejected, per sensor and reason.",
    );
    for s in &stats.sensors {
        let id = escape(&s.sensor_id);
        for r in &s.rejected {
            let reason = escape(&r.reason);
            let _ = writeln!(
                o,
                "{name}{{sensor=\"{id}\",reason=\"{reason}\"}} {}",
                r.count
            );
        }
    }

    let name = "pinpoint_queue_dropped_total";
    family(
        o,
        name,
        "counter",
        "Accepted frames dropped from a full per-sensor queue (oldest first).",
    );
    for s in &stats.sensors {
        let _ = writeln!(
            o,
            "{name}{{sensor=\"{}\"}} {}",
            escape(&s.sensor_id),
            s.queue_dropped
        );
    }

    let name = "pinpoint_last_frame_t_seconds";
    family(
        o,
        name,
        "gauge",
        "Mission time of the newest accepted frame, per sensor, seconds.",
    );
    for s in &stats.sensors {
        if let Some(t) = s.last_t_ns {
            let _ = writeln!(
                o,
                "{name}{{sensor=\"{}\"}} {}",
                escape(&s.sensor_id),
                t as f64 * 1e-9
            );
        }
    }

    let name = "pinpoint_last_frame_age_seconds";
    family(
        o,
        name,
        "gauge",
        "Service-clock seconds since the newest accepted frame, per sensor.",
    );
    for s in &stats.sensors {
        if let Some(a) = s.last_frame_age_s {
            let _ = writeln!(o, "{name}{{sensor=\"{}\"}} {a}", escape(&s.sensor_id));
        }
    }

    for (name, kind, help, value) in [
        (
            "pinpoint_snapshots_published_total",
            "counter",
            "Snapshots published by the pipeline.",
            snapshot.seq as f64,
        ),
        (
            "pinpoint_frames_processed_total",
            "counter",
            "Frames processed by the pipeline stages.",
            snapshot.frames_processed as f64,
        ),
        (
            "pinpoint_lidar_frames_unplaced_total",
            "counter",
            "LIDAR frames that could not be placed on the map for lack of a pose.",
            snapshot.lidar_frames_unplaced as f64,
        ),
        (
            "pinpoint_dem_fusions_total",
            "counter",
            "DEM fusions completed by the fusion worker.",
            snapshot.dem_stats.fusions_completed as f64,
        ),
        (
            "pinpoint_dem_fusions_skipped_total",
            "counter",
            "DEM fusions due while the previous one was still running (skipped).",
            snapshot.dem_stats.fusions_skipped as f64,
        ),
        (
            "pinpoint_dem_fusions_failed_total",
            "counter",
            "DEM fusions that failed.",
            snapshot.dem_stats.fusions_failed as f64,
        ),
        (
            "pinpoint_dem_fusion_last_seconds",
            "gauge",
            "Wall time of the newest DEM fusion's solve (NaN before the first).",
            snapshot.dem_stats.last_solve_s.unwrap_or(f64::NAN),
        ),
        (
            "pinpoint_dem_fusion_seconds_total",
            "counter",
            "Wall time of all DEM fusions' solves.",
            snapshot.dem_stats.total_solve_s,
        ),
        (
            "pinpoint_dem_fusion_max_seconds",
            "gauge",
            "Wall time of the longest DEM fusion's solve so far.",
            snapshot.dem_stats.max_solve_s,
        ),
        (
            "pinpoint_dem_fusion_last_iterations",
            "gauge",
            "CG iterations of the newest DEM fusion (NaN before the first).",
            snapshot
                .dem_stats
                .last_iterations
                .map_or(f64::NAN, |i| i as f64),
        ),
        (
            "pinpoint_dem_cell_size_meters",
            "gauge",
            "Cell size of the rolling DEM window (zoom-in level).",
            snapshot.dem_stats.cell_size_m,
        ),
        (
            "pinpoint_lidar_outliers_rejected_total",
            "counter",
            "LIDAR returns rejected as outliers of their DEM cell.",
            snapshot.dem_stats.lidar_outliers_rejected as f64,
        ),
        (
            "pinpoint_camera_frames_unplaced_total",
            "counter",
            "Camera frames not placed on the DEM window (no pose or ground yet, bad image).",
            snapshot.dem_stats.camera_frames_unplaced as f64,
        ),
        (
            "pinpoint_hazard_assessments_total",
            "counter",
            "Hazard assessments (layers, sites, egress) completed after a fusion.",
            snapshot.dem_stats.hazards_completed as f64,
        ),
        (
            "pinpoint_hazard_assessments_failed_total",
            "counter",
            "Hazard assessments that failed.",
            snapshot.dem_stats.hazards_failed as f64,
        ),
        (
            "pinpoint_hazard_last_seconds",
            "gauge",
            "Wall time of the newest hazard assessment (NaN before the first).",
            snapshot.dem_stats.last_hazard_s.unwrap_or(f64::NAN),
        ),
        (
            "pinpoint_hazard_max_seconds",
            "gauge",
            "Wall time of the longest hazard assessment so far.",
            snapshot.dem_stats.max_hazard_s,
        ),
        (
            "pinpoint_landing_sites",
            "gauge",
            "Ranked landing sites with a feasible egress on the newest DEM.",
            snapshot
                .hazard
                .as_ref()
                .map_or(0.0, |h| h.assessment.selection.sites.len() as f64),
        ),
        (
            "pinpoint_uptime_seconds",
            "gauge",
            "Seconds since the service started.",
            stats.uptime_s,
        ),
    ] {
        family(o, name, kind, help);
        let _ = writeln!(o, "{name} {value}");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use pinpoint_core::state::LanderState;

    #[test]
    fn every_sample_follows_its_type_line() {
        let stats = v1::Stats {
            sensors: vec![v1::SensorStats {
                sensor_id: "imu0".into(),
                accepted_shm: 3,
                rejected: vec![v1::RejectionCount {
                    reason: "not_finite".into(),
                    count: 2,
                }],
                last_t_ns: Some(1_500_000_000),
                ..Default::default()
            }],
            ..Default::default()
        };
        let text = render(&stats, &Snapshot::initial(LanderState::empty("x", vec![])));
        assert!(
            text.contains("pinpoint_frames_accepted_total{sensor=\"imu0\",transport=\"shm\"} 3")
        );
        assert!(
            text.contains(
                "pinpoint_frames_rejected_total{sensor=\"imu0\",reason=\"not_finite\"} 2"
            )
        );
        assert!(text.contains("pinpoint_last_frame_t_seconds{sensor=\"imu0\"} 1.5"));
        let mut typed = std::collections::HashSet::new();
        for line in text.lines() {
            if let Some(rest) = line.strip_prefix("# TYPE ") {
                let name = rest.split(' ').next().unwrap_or_default();
                assert!(typed.insert(name.to_owned()), "two TYPE lines for {name}");
            } else if !line.starts_with('#') {
                let name = line.split(['{', ' ']).next().unwrap_or_default();
                assert!(name.starts_with("pinpoint_"), "{line}");
                assert!(typed.contains(name), "sample before its TYPE: {line}");
            }
        }
    }
}
