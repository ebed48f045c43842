//! The HTTP API: health, JSON queries (protobuf canonical JSON, the same shapes as gRPC),
//! Prometheus `/metrics`, server-sent events and the ground-station dashboard at `/`
//! ([`dashboard`]).

use std::collections::HashMap;
use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::{Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Extension, Json};
use futures::Stream;
use serde_json::{Value, json};

use pinpoint_proto::convert::outputs;
use pinpoint_proto::{json as pjson, v1};

use super::answers::{EgressError, SiteAnswers};
use super::{ApiState, dashboard, exports, shutdown_started};

/// Most `state` events per second on `/api/v1/events`.
const EVENTS_MAX_RATE_HZ: f64 = 10.0;

pub fn router(state: ApiState) -> Router {
    router_with_answers(state, Arc::new(SiteAnswers::new()))
}

/// [`router`], sharing the site answers `answers` (e.g. with the gRPC service's).
pub fn router_with_answers(state: ApiState, answers: Arc<SiteAnswers>) -> Router {
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/api/v1/state", get(get_state))
        .route(
            "/api/v1/site",
            get(get_site).layer(Extension(answers.clone())),
        )
        .route("/api/v1/egress", get(get_egress).layer(Extension(answers)))
        .route("/api/v1/hazard", get(get_hazard))
        .route("/api/v1/dem", get(get_dem))
        .route("/api/v1/dem.tif", get(exports::dem_tif))
        .route("/api/v1/dem.png", get(exports::dem_png))
        .route("/api/v1/hazard.tif", get(exports::hazard_tif))
        .route("/api/v1/hazard.png", get(exports::hazard_png))
        .route("/api/v1/stats", get(get_stats))
        .route("/api/v1/events", get(events))
        .route("/metrics", get(metrics))
        .merge(dashboard::router())
        .fallback(not_found)
        .with_state(state)
}

pub(super) fn error(status: StatusCode, kind: &str, reason: impl Into<String>) -> Response {
    (
        status,
        Json(json!({ "error": kind, "reason": reason.into() })),
    )
        .into_response()
}

fn proto_json<M: prost::Message>(full_name: &str, message: &M) -> Response {
    match pjson::to_json(full_name, message) {
        Ok(v) => Json(v).into_response(),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string()),
    }
}

async fn not_found() -> Response {
    error(
        StatusCode::NOT_FOUND,
        "not_found",
        "no such endpoint; see / (dashboard), /api/v1/state, /api/v1/site, /api/v1/egress?rank=, /api/v1/hazard?layer=, /api/v1/dem, /api/v1/dem.tif, /api/v1/dem.png, /api/v1/hazard.tif?layer=, /api/v1/hazard.png?layer=, /api/v1/stats, /api/v1/timings, /api/v1/events, /metrics, /healthz, /readyz",
    )
}

async fn healthz() -> Json<Value> {
    Json(json!({ "status": "ok" }))
}

async fn readyz(State(s): State<ApiState>) -> Response {
    if s.is_ready() {
        Json(json!({ "ready": true })).into_response()
    } else {
        (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(json!({ "ready": false, "reason": "ingest and pipeline are still starting" })),
        )
            .into_response()
    }
}

async fn get_state(State(s): State<ApiState>) -> Response {
    let snap = s.snapshot();
    proto_json(
        "pinpoint.v1.LanderState",
        &outputs::lander_state(&snap.state, snap.seq),
    )
}

async fn get_stats(State(s): State<ApiState>) -> Response {
    proto_json("pinpoint.v1.Stats", &s.stats())
}

/// The best `top_k` (1 by default) sites, as GetLandingSite; the JSON body is serialized once
/// per assessment and `top_k` ([`SiteAnswers`]).
async fn get_site(
    State(s): State<ApiState>,
    Extension(answers): Extension<Arc<SiteAnswers>>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    let top_k = match parse_u32(&q, "top_k") {
        Ok(k) => k.unwrap_or(1).max(1) as usize,
        Err(r) => return r,
    };
    let snap = s.snapshot();
    match answers.sites(&snap).map(|a| a.top_json(top_k)) {
        // The response `Json` would give: the same body and content type.
        Ok(Ok(body)) => (
            [(
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/json"),
            )],
            body,
        )
            .into_response(),
        Ok(Err(e)) => error(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string()),
        Err(reason) => error(StatusCode::SERVICE_UNAVAILABLE, "unavailable", reason),
    }
}

/// The egress path of the site of rank `rank` (0, the best, by default), as GetEgressPath.
async fn get_egress(
    State(s): State<ApiState>,
    Extension(answers): Extension<Arc<SiteAnswers>>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    if let Some(bad) = q.keys().find(|k| k.as_str() != "rank") {
        return error(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!("unknown query parameter `{bad}`; known: rank"),
        );
    }
    let rank = match parse_u32(&q, "rank") {
        Ok(r) => r.unwrap_or(0) as usize,
        Err(r) => return r,
    };
    let snap = s.snapshot();
    let sites = match answers.sites(&snap) {
        Ok(a) => a,
        Err(reason) => return error(StatusCode::SERVICE_UNAVAILABLE, "unavailable", reason),
    };
    match sites.egress_path(rank) {
        Ok(path) => proto_json("pinpoint.v1.EgressPath", &path),
        Err(EgressError::NoSuchRank { sites }) => error(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("rank {rank}: there are {sites} ranked sites (0 is the best)"),
        ),
        Err(EgressError::NotPlanned) => error(
            StatusCode::SERVICE_UNAVAILABLE,
            "unavailable",
            "the egress check is off (hazard.egress_m = 0): no path was planned",
        ),
    }
}

async fn get_hazard(
    State(s): State<ApiState>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    let Some(layer) = q.get("layer") else {
        return error(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!(
                "query parameter `layer` is required (several: `layer=a,b`); one of {}",
                super::layer_names()
            ),
        );
    };
    let (region, stride) = match region_query(&q, &["layer"]) {
        Ok(v) => v,
        Err(r) => return r,
    };
    let snap = s.snapshot();
    // `layer=a,b,c`: several layers of one assessment, in one answer.
    let names: Vec<String> = layer.split(',').map(|n| n.trim().to_owned()).collect();
    let answer = match super::hazard_layers(&snap, &names) {
        Ok(a) => a,
        Err(super::LayerError::Unknown(m)) => {
            return error(StatusCode::BAD_REQUEST, "bad_request", m);
        }
        Err(super::LayerError::Unavailable(m)) => {
            return error(StatusCode::SERVICE_UNAVAILABLE, "unavailable", m);
        }
    };
    let map = match answer {
        super::LayerAnswer::Dem(dem) => outputs::hazard_elevation(&dem, region.as_ref(), stride),
        super::LayerAnswer::Hazard(h, layers) => outputs::hazard_map(
            &h.assessment.layers,
            &layers,
            region.as_ref(),
            stride,
            h.t_ns,
        ),
    };
    match map {
        Ok(h) => proto_json("pinpoint.v1.HazardMap", &h),
        Err(e) => error(StatusCode::BAD_REQUEST, "bad_request", e.0),
    }
}

/// An optional u32 query parameter, or a 400 naming it.
#[allow(clippy::result_large_err)]
fn parse_u32(q: &HashMap<String, String>, name: &str) -> Result<Option<u32>, Response> {
    match q.get(name) {
        None => Ok(None),
        Some(v) => v.parse::<u32>().map(Some).map_err(|_| {
            error(
                StatusCode::BAD_REQUEST,
                "bad_request",
                format!("query parameter `{name}` must be a non-negative integer, got {v:?}"),
            )
        }),
    }
}

/// The DEM's region and stride from the query (`row`, `col`, `rows`, `cols`, `stride`; `extra`
/// names further parameters the caller reads itself), or the 400 response.
fn region_query(
    q: &HashMap<String, String>,
    extra: &[&str],
) -> Result<(Option<v1::GridRegion>, u32), Response> {
    let known = ["row", "col", "rows", "cols", "stride"];
    if let Some(bad) = q
        .keys()
        .find(|k| !known.contains(&k.as_str()) && !extra.contains(&k.as_str()))
    {
        let all: Vec<&str> = known.iter().chain(extra).copied().collect();
        return Err(error(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!("unknown query parameter `{bad}`; known: {}", all.join(", ")),
        ));
    }
    let mut values = [None; 5];
    for (slot, name) in values.iter_mut().zip(known) {
        *slot = parse_u32(q, name)?;
    }
    let [row, col, rows, cols, stride] = values;
    let region = match (row, col, rows, cols) {
        (None, None, None, None) => None,
        (r, c, Some(rows), Some(cols)) => Some(v1::GridRegion {
            row: r.unwrap_or(0),
            col: c.unwrap_or(0),
            rows,
            cols,
        }),
        _ => {
            return Err(error(
                StatusCode::BAD_REQUEST,
                "bad_request",
                "a region needs `rows` and `cols` (and optionally `row`, `col`)",
            ));
        }
    };
    Ok((region, stride.unwrap_or(1)))
}

/// The snapshot's DEM, or the 503 response with the reason.
fn snapshot_dem(
    s: &ApiState,
) -> Result<std::sync::Arc<pinpoint_core::terrain::cell_mean::Dem>, Response> {
    match &s.snapshot().dem {
        Ok(d) => Ok(d.clone()),
        Err(u) => Err(error(
            StatusCode::SERVICE_UNAVAILABLE,
            "unavailable",
            u.reason.clone(),
        )),
    }
}

async fn get_dem(State(s): State<ApiState>, Query(q): Query<HashMap<String, String>>) -> Response {
    let (region, stride) = match region_query(&q, &[]) {
        Ok(v) => v,
        Err(r) => return r,
    };
    let dem = match snapshot_dem(&s) {
        Ok(d) => d,
        Err(r) => return r,
    };
    match outputs::dem(&dem, region.as_ref(), stride) {
        Ok(d) => proto_json("pinpoint.v1.Dem", &d),
        Err(e) => error(StatusCode::BAD_REQUEST, "bad_request", e.0),
    }
}

async fn metrics(State(s): State<ApiState>) -> Response {
    let mut body = super::metrics::render(&s.stats(), &s.snapshot());
    super::metrics::render_ingest(&mut body, s.ingestor.shm_ingest_latency());
    if let Some(r) = s.ingestor.recorder() {
        body.push_str(&r.metrics());
    }
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], body).into_response()
}

/// `state` events (LanderState JSON) on new snapshots, at most 10 a second; a `map` event
/// (see [`dashboard::map_event`]) first and whenever a DEM fusion or hazard assessment
/// finishes; and every second a `stats` event followed by a `timings` event
/// ([`dashboard::timings`]). The first event is always a `state`. The stream ends when the
/// service shuts down.
async fn events(State(s): State<ApiState>) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let min_interval = Duration::from_secs_f64(1.0 / EVENTS_MAX_RATE_HZ);
    let shutdown = s.shutdown.clone();
    let json_event = |name: &str, v: Result<Value, pjson::JsonError>| match v {
        Ok(v) => Event::default().event(name).data(v.to_string()),
        Err(e) => Event::default().event("error").data(e.to_string()),
    };
    let stream = futures::stream::unfold(
        (s, tokio::time::Instant::now(), None),
        move |(mut s, mut last_stats, last_map)| async move {
            if last_map.is_some() {
                tokio::time::sleep(min_interval).await;
                let next_stats = last_stats + Duration::from_secs(1);
                tokio::select! {
                    changed = s.snapshots.changed() => changed.ok()?,
                    () = tokio::time::sleep_until(next_stats) => {}
                }
            }
            let mut events = Vec::with_capacity(2);
            let mut sent_map = last_map;
            if last_map.is_none() || last_stats.elapsed() < Duration::from_secs(1) {
                let snap = s.snapshots.borrow_and_update().clone();
                let state = outputs::lander_state(&snap.state, snap.seq);
                events.push(json_event(
                    "state",
                    pjson::to_json("pinpoint.v1.LanderState", &state),
                ));
                let key = dashboard::MapKey::of(&snap);
                if last_map != Some(key) {
                    events.push(json_event("map", Ok(dashboard::map_event(&snap))));
                    sent_map = Some(key);
                }
            } else {
                last_stats = tokio::time::Instant::now();
                // Not marked seen: the next state event still carries this snapshot.
                let snap = s.snapshots.borrow().clone();
                events.push(json_event(
                    "stats",
                    pjson::to_json("pinpoint.v1.Stats", &s.stats()),
                ));
                events.push(json_event("timings", Ok(dashboard::timings(&snap))));
            }
            Some((events, (s, last_stats, sent_map)))
        },
    );
    let stream = futures::StreamExt::flat_map(stream, |events| {
        futures::stream::iter(events.into_iter().map(Ok))
    });
    let stream = futures::StreamExt::take_until(stream, shutdown_started(shutdown));
    Sse::new(stream).keep_alive(KeepAlive::default())
}
