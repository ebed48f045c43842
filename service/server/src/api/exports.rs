//! File exports over HTTP: the fused DEM and the hazard layers as georeferenced float32
//! GeoTIFF, and their PNG renders. The encoders are `pinpoint_client::fetch_dem`'s, applied to
//! the same wire messages GetDem and GetHazardMap answer, so `pinpoint fetch-dem` writes the
//! same bytes.
//!
//! - `GET /api/v1/dem.tif`: bands `elevation` (m) and `sigma` (m), NaN nodata.
//! - `GET /api/v1/hazard.tif[?layer=a,b]`: every computed hazard layer (or the named ones), one
//!   named band each.
//! - `GET /api/v1/dem.png`: hillshade, 8-bit grey, 0 = nodata (black).
//! - `GET /api/v1/hazard.png?layer=NAME`: the layer as a grey ramp, 0 = nodata; the ramp's range
//!   in `X-Pinpoint-Range: MIN,MAX` (absent when the layer has no finite value) and its unit in
//!   `X-Pinpoint-Unit`.
//!
//! Every answer carries the map's mission time in `X-Pinpoint-T-Ns` and a
//! `Content-Disposition: attachment`. No DEM (or no assessment) yet: 503 with the reason; an
//! unknown layer or query parameter: 400 naming the valid ones.

use std::collections::HashMap;

use axum::extract::{Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use pinpoint_client::fetch_dem;
use pinpoint_proto::convert::outputs;
use pinpoint_proto::v1;

use super::http::error;
use super::{ApiState, LayerAnswer, LayerError};

const TIFF: &str = "image/tiff";
const PNG: &str = "image/png";

/// A file answer with its type, download name and extra headers.
fn file(
    content_type: &'static str,
    filename: &str,
    t_ns: u64,
    extra: Vec<(&'static str, String)>,
    body: Vec<u8>,
) -> Response {
    let mut r = (StatusCode::OK, body).into_response();
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{filename}\"")) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    h.insert("x-pinpoint-t-ns", HeaderValue::from(t_ns));
    for (name, value) in extra {
        if let Ok(v) = HeaderValue::from_str(&value) {
            h.insert(name, v);
        }
    }
    r
}

fn internal(reason: String) -> Response {
    error(StatusCode::INTERNAL_SERVER_ERROR, "internal", reason)
}

/// A 400 for query parameters other than `known`.
#[allow(clippy::result_large_err)]
fn only(q: &HashMap<String, String>, known: &[&str]) -> Result<(), Response> {
    match q.keys().find(|k| !known.contains(&k.as_str())) {
        None => Ok(()),
        Some(bad) => Err(error(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!(
                "unknown query parameter `{bad}`; known: {}",
                if known.is_empty() {
                    "none".to_owned()
                } else {
                    known.join(", ")
                }
            ),
        )),
    }
}

/// The snapshot's DEM on the wire (whole grid), or the 503.
#[allow(clippy::result_large_err)]
fn wire_dem(s: &ApiState) -> Result<v1::Dem, Response> {
    let dem = match &s.snapshot().dem {
        Ok(d) => d.clone(),
        Err(u) => {
            return Err(error(
                StatusCode::SERVICE_UNAVAILABLE,
                "unavailable",
                u.reason.clone(),
            ));
        }
    };
    outputs::dem(&dem, None, 1).map_err(|e| internal(e.0))
}

/// The named hazard layers (empty: every computed one) on the wire, or the 400 / 503.
#[allow(clippy::result_large_err)]
fn wire_hazard(s: &ApiState, names: &[String]) -> Result<v1::HazardMap, Response> {
    let snap = s.snapshot();
    let answer = match super::hazard_layers(&snap, names) {
        Ok(a) => a,
        Err(LayerError::Unknown(m)) => {
            return Err(error(StatusCode::BAD_REQUEST, "bad_request", m));
        }
        Err(LayerError::Unavailable(m)) => {
            return Err(error(StatusCode::SERVICE_UNAVAILABLE, "unavailable", m));
        }
    };
    match answer {
        LayerAnswer::Dem(dem) => outputs::hazard_elevation(&dem, None, 1),
        LayerAnswer::Hazard(h, layers) => {
            outputs::hazard_map(&h.assessment.layers, &layers, None, 1, h.t_ns)
        }
    }
    .map_err(|e| internal(e.0))
}

/// `layer=a,b` as names (absent: none).
fn layer_list(q: &HashMap<String, String>) -> Vec<String> {
    q.get("layer")
        .map(|l| l.split(',').map(|n| n.trim().to_owned()).collect())
        .unwrap_or_default()
}

pub async fn dem_tif(
    State(s): State<ApiState>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    dem_file(&s, &q, TIFF, "dem.tif", fetch_dem::dem_geotiff)
}

pub async fn dem_png(
    State(s): State<ApiState>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    dem_file(&s, &q, PNG, "dem.png", fetch_dem::dem_png)
}

/// The newest DEM (no query parameters) encoded by `encode` as the file `name`.
fn dem_file(
    s: &ApiState,
    q: &HashMap<String, String>,
    content_type: &'static str,
    name: &str,
    encode: fn(&v1::Dem) -> Result<Vec<u8>, String>,
) -> Response {
    if let Err(r) = only(q, &[]) {
        return r;
    }
    let dem = match wire_dem(s) {
        Ok(d) => d,
        Err(r) => return r,
    };
    match encode(&dem) {
        Ok(bytes) => file(content_type, name, dem.t_ns, vec![], bytes),
        Err(e) => internal(e),
    }
}

pub async fn hazard_tif(
    State(s): State<ApiState>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    if let Err(r) = only(&q, &["layer"]) {
        return r;
    }
    let map = match wire_hazard(&s, &layer_list(&q)) {
        Ok(m) => m,
        Err(r) => return r,
    };
    match fetch_dem::hazard_geotiff(&map) {
        Ok(bytes) => file(TIFF, "hazard.tif", map.t_ns, vec![], bytes),
        Err(e) => internal(e),
    }
}

pub async fn hazard_png(
    State(s): State<ApiState>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    if let Err(r) = only(&q, &["layer"]) {
        return r;
    }
    let names = layer_list(&q);
    let [name] = names.as_slice() else {
        return error(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!(
                "query parameter `layer` must name one layer; one of {}",
                super::layer_names()
            ),
        );
    };
    let map = match wire_hazard(&s, std::slice::from_ref(name)) {
        Ok(m) => m,
        Err(r) => return r,
    };
    let Some(layer) = map.layers.first() else {
        return internal(format!("layer {name:?} came back empty"));
    };
    let rendered = fetch_dem::geometry_of(map.geometry.as_ref())
        .and_then(|g| fetch_dem::layer_png(&g, &layer.values));
    match rendered {
        Ok((bytes, ramp)) => {
            let mut extra = vec![("x-pinpoint-unit", layer.unit.clone())];
            if let Some(r) = ramp {
                extra.push(("x-pinpoint-range", r.header()));
            }
            file(PNG, &format!("hazard-{name}.png"), map.t_ns, extra, bytes)
        }
        Err(e) => internal(e),
    }
}
