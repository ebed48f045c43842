//! The ground-station dashboard: one page at `/`, with its script and style sheet, written
//! here and embedded in the binary (no CDN, no network beyond pinpointd itself). The page
//! reads the same HTTP API as any console: `/api/v1/events` (SSE) for the live state, stats,
//! stage timings and map changes, then `/api/v1/hazard`, `/api/v1/site` and `/api/v1/egress`
//! when a `map` event says the map changed.
//!
//! Also here: `/api/v1/timings` (the pipeline stages' wall times, with the reason where a
//! stage has none) and the payloads of the SSE `map` and `timings` events.

use axum::Json;
use axum::Router;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use serde_json::{Value, json};

use pinpoint_proto::convert::outputs;
use pinpoint_proto::json as pjson;

use crate::api::ApiState;
use crate::snapshot::Snapshot;

const INDEX_HTML: &str = include_str!("../../assets/dashboard/index.html");
const DASHBOARD_JS: &str = include_str!("../../assets/dashboard/dashboard.js");
const DASHBOARD_CSS: &str = include_str!("../../assets/dashboard/dashboard.css");

/// The dashboard's routes: the page, its assets and `/api/v1/timings`.
pub fn router() -> Router<ApiState> {
    Router::new()
        .route("/", get(index))
        .route("/dashboard.js", get(script))
        .route("/dashboard.css", get(style))
        .route("/dashboard/lander.json", get(lander))
        .route("/api/v1/timings", get(get_timings))
}

fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

async fn index() -> Response {
    asset("text/html; charset=utf-8", INDEX_HTML)
}

async fn script() -> Response {
    asset("text/javascript; charset=utf-8", DASHBOARD_JS)
}

async fn style() -> Response {
    asset("text/css; charset=utf-8", DASHBOARD_CSS)
}

/// The lander model the page draws the footprint with: the configured `[hazard.lander]`.
async fn lander(State(s): State<ApiState>) -> Json<Value> {
    let m = &s.lander;
    Json(json!({
        "legCount": m.leg_count,
        "footprintRadiusM": m.footprint_radius_m,
        "padRadiusM": m.pad_radius_m,
        "bodyRadiusM": m.body_radius_m,
        "source": "[hazard.lander] of the service's configuration",
    }))
}

async fn get_timings(State(s): State<ApiState>) -> Json<Value> {
    Json(timings(&s.snapshot()))
}

/// What identifies one map: it changes when a fusion or a hazard assessment finishes (or
/// fails), so the page refetches the layers only then.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MapKey {
    fusions: u64,
    fusions_failed: u64,
    hazards: u64,
    hazards_failed: u64,
    dem_ok: bool,
    hazard_ok: bool,
}

impl MapKey {
    pub fn of(s: &Snapshot) -> Self {
        let d = &s.dem_stats;
        MapKey {
            fusions: d.fusions_completed,
            fusions_failed: d.fusions_failed,
            hazards: d.hazards_completed,
            hazards_failed: d.hazards_failed,
            dem_ok: s.dem.is_ok(),
            hazard_ok: s.hazard.is_ok(),
        }
    }
}

/// The `map` event: what changed, small (the layers themselves are fetched on demand).
pub fn map_event(s: &Snapshot) -> Value {
    let d = &s.dem_stats;
    let dem = match &s.dem {
        Ok(dem) => json!({ "available": true, "tNs": dem.t_ns.to_string(), "method": dem.method }),
        Err(u) => json!({ "available": false, "reason": u.reason }),
    };
    let geometry = match (&s.hazard, &s.dem) {
        (Ok(h), _) => Some(outputs::grid_geometry(&h.assessment.layers.geometry)),
        (Err(_), Ok(d)) => Some(outputs::grid_geometry(&d.geometry)),
        _ => None,
    };
    let geometry = geometry.and_then(|g| pjson::to_json("pinpoint.v1.GridGeometry", &g).ok());
    let hazard = match &s.hazard {
        Ok(h) => json!({
            "available": true,
            "tNs": h.t_ns.to_string(),
            "sites": h.assessment.selection.sites.len(),
        }),
        Err(u) => json!({ "available": false, "reason": u.reason }),
    };
    json!({
        "demFusions": d.fusions_completed,
        "hazardAssessments": d.hazards_completed + d.hazards_failed,
        "dem": dem,
        "hazard": hazard,
        "geometry": geometry,
    })
}

/// One stage's figures, or why there are none.
fn stage(name: &str, label: &str, figures: Result<Value, String>) -> Value {
    match figures {
        Ok(Value::Object(mut m)) => {
            m.insert("name".into(), name.into());
            m.insert("label".into(), label.into());
            Value::Object(m)
        }
        Ok(other) => json!({ "name": name, "label": label, "value": other }),
        Err(reason) => json!({ "name": name, "label": label, "unavailable": reason }),
    }
}

/// The pipeline stages' wall times, seconds, from the snapshot's counters: the figures that
/// pinpointd measures, and for every other stage the reason it has none.
pub fn timings(s: &Snapshot) -> Value {
    let d = &s.dem_stats;
    let fusion = match d.last_solve_s {
        Some(last) => Ok(json!({
            "lastS": last,
            "maxS": d.max_solve_s,
            "meanS": if d.fusions_completed > 0 {
                Some(d.total_solve_s / d.fusions_completed as f64)
            } else {
                None
            },
            "count": d.fusions_completed,
            "skipped": d.fusions_skipped,
            "failed": d.fusions_failed,
            "notConverged": d.fusions_not_converged,
            "lastIterations": d.last_iterations,
        })),
        None => Err(if d.fusions_failed > 0 {
            format!("all {} DEM fusions so far failed", d.fusions_failed)
        } else {
            "no DEM fusion has finished yet".to_owned()
        }),
    };
    let assessed = d.hazards_completed + d.hazards_failed;
    let hazard_mean_s = (assessed > 0).then(|| d.total_hazard_s / assessed as f64);
    let hazard = match d.last_hazard_s {
        Some(last) => Ok(json!({
            "lastS": last,
            "maxS": d.max_hazard_s,
            "meanS": hazard_mean_s,
            "count": d.hazards_completed,
            "failed": d.hazards_failed,
        })),
        None => Err(match &s.hazard {
            Err(u) => u.reason.clone(),
            Ok(_) => "no hazard assessment has finished yet".to_owned(),
        }),
    };
    let per_frame = |stage: super::metrics::Stage, what: &str| {
        let t = &s.telemetry;
        match t.mean_s(stage) {
            Some(mean) => Ok(json!({
                "meanS": mean,
                "count": t.count(stage),
                "deadlineS": t.deadline(stage).as_secs_f64(),
                "deadlineMisses": t.misses(stage),
            })),
            None => Err(format!("no {what} processed yet")),
        }
    };
    json!({
        "snapshotSeq": s.seq.to_string(),
        "framesProcessed": s.frames_processed,
        "stages": [
            stage("dem_fusion", "DEM fusion (MRF solve)", fusion),
            stage("hazard", "Hazard layers + sites + egress", hazard),
            stage(
                "state",
                "State estimator (per frame)",
                per_frame(super::metrics::Stage::State, "frame"),
            ),
            stage(
                "optical_flow",
                "State estimator with optical flow (per camera frame)",
                per_frame(super::metrics::Stage::Flow, "camera frame"),
            ),
        ],
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::indexing_slicing)]

    use super::*;
    use pinpoint_core::state::LanderState;

    #[test]
    fn timings_say_why_a_stage_has_no_figure() {
        let s = Snapshot::initial(LanderState::empty("x", vec![]));
        let t = timings(&s);
        let stages = t["stages"].as_array().cloned().unwrap_or_default();
        assert_eq!(stages.len(), 4);
        for st in &stages {
            assert!(st["unavailable"].is_string(), "{st}");
        }
        assert_eq!(stages[0]["unavailable"], "no DEM fusion has finished yet");
    }

    #[test]
    fn timings_report_measured_stages() {
        let mut s = Snapshot::initial(LanderState::empty("x", vec![]));
        s.dem_stats.fusions_completed = 2;
        s.dem_stats.last_solve_s = Some(0.1);
        s.dem_stats.total_solve_s = 0.3;
        s.dem_stats.max_solve_s = 0.2;
        let t = timings(&s);
        let f = &t["stages"][0];
        assert_eq!(f["name"], "dem_fusion");
        assert_eq!(f["lastS"], 0.1);
        assert_eq!(f["meanS"], 0.15);
        assert_eq!(f["count"], 2);
        // The assessment's mean is over every assessment, failed ones too.
        s.dem_stats.hazards_completed = 3;
        s.dem_stats.hazards_failed = 1;
        s.dem_stats.last_hazard_s = Some(0.02);
        s.dem_stats.total_hazard_s = 0.1;
        s.dem_stats.max_hazard_s = 0.04;
        let t = timings(&s);
        let h = &t["stages"][1];
        assert_eq!(h["name"], "hazard");
        assert_eq!(h["meanS"], 0.025);
    }

    #[test]
    fn the_map_key_moves_with_a_fusion() {
        let mut s = Snapshot::initial(LanderState::empty("x", vec![]));
        let before = MapKey::of(&s);
        s.dem_stats.fusions_completed += 1;
        assert_ne!(before, MapKey::of(&s));
        assert_eq!(map_event(&s)["dem"]["available"], false);
    }

    #[test]
    fn the_page_refers_only_to_its_own_assets() {
        assert!(INDEX_HTML.contains("/dashboard.js") && INDEX_HTML.contains("/dashboard.css"));
        for text in [INDEX_HTML, DASHBOARD_JS, DASHBOARD_CSS] {
            assert!(!text.contains("http://") && !text.contains("https://"));
        }
    }
}
