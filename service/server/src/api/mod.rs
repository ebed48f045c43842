//! The query side: gRPC `Perception` ([`grpc`]), HTTP JSON + SSE ([`http`]) and Prometheus
//! text ([`metrics`]); and the push outputs, the iceoryx2 state topic ([`shm_state`]) and
//! sites topic ([`shm_sites`]). Every handler reads the newest snapshot or copies the ingest
//! counters; none waits on the pipeline. The site answers are converted once per assessment
//! and shared ([`answers`]).

pub mod answers;
pub mod dashboard;
pub mod exports;
pub mod grpc;
pub mod http;
pub mod metrics;
pub mod shm_out;
pub mod shm_sites;
pub mod shm_state;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use tokio::sync::watch;

use crate::ingest::Ingestor;
use pinpoint_core::hazard::layers::LAYERS;
use pinpoint_proto::convert::outputs::ELEVATION_LAYER;

use crate::snapshot::{HazardSnapshot, Snapshot};

/// Why a hazard-layer request cannot be answered.
#[derive(Debug, Clone, PartialEq)]
pub enum LayerError {
    /// A layer name nobody knows (400 / INVALID_ARGUMENT).
    Unknown(String),
    /// Known, but not computed now (503 / UNAVAILABLE), with the reason.
    Unavailable(String),
}

/// The layers to serve: the fused DEM alone (the elevation layer, also before any hazard
/// assessment), or the named layers of the newest assessment.
#[derive(Debug, Clone)]
pub enum LayerAnswer {
    Dem(Arc<pinpoint_core::terrain::cell_mean::Dem>),
    Hazard(
        Arc<HazardSnapshot>,
        Vec<(&'static str, &'static str, Vec<f32>)>,
    ),
}

/// Every layer name the API knows, comma-separated.
pub fn layer_names() -> String {
    LAYERS
        .iter()
        .map(|(n, _)| *n)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Resolves a request for hazard layers (`names` empty: every layer computed).
pub fn hazard_layers(s: &Snapshot, names: &[String]) -> Result<LayerAnswer, LayerError> {
    if let Some(bad) = names
        .iter()
        .find(|n| !LAYERS.iter().any(|(known, _)| known == n))
    {
        return Err(LayerError::Unknown(format!(
            "unknown hazard layer {bad:?}; known layers: {}",
            layer_names()
        )));
    }
    let only_elevation = !names.is_empty() && names.iter().all(|n| n == ELEVATION_LAYER);
    let hazard = match &s.hazard {
        Ok(h) => h.clone(),
        Err(u) => {
            if only_elevation {
                let dem = s
                    .dem
                    .as_ref()
                    .map_err(|d| LayerError::Unavailable(d.reason.clone()))?;
                return Ok(LayerAnswer::Dem(dem.clone()));
            }
            return Err(LayerError::Unavailable(u.reason.clone()));
        }
    };
    let wanted: Vec<(&'static str, &'static str)> = LAYERS
        .iter()
        .filter(|(n, _)| names.is_empty() || names.iter().any(|w| w == n))
        .copied()
        .collect();
    let mut out = Vec::new();
    for (name, unit) in wanted {
        match hazard.assessment.layers.layer(name) {
            Some(values) => out.push((name, unit, values)),
            None if names.is_empty() => {}
            None => {
                return Err(LayerError::Unavailable(format!(
                    "layer {name:?} is not computed: no sun is configured (hazard.sun_azimuth_deg, hazard.sun_elevation_deg)"
                )));
            }
        }
    }
    Ok(LayerAnswer::Hazard(hazard, out))
}

/// The best `top_k` sites of an assessment, on the wire.
pub fn landing_sites_wire(h: &HazardSnapshot, top_k: usize) -> pinpoint_proto::v1::LandingSites {
    pinpoint_proto::v1::LandingSites {
        sites: h
            .assessment
            .selection
            .sites
            .iter()
            .take(top_k)
            .map(pinpoint_proto::convert::outputs::landing_site)
            .collect(),
        t_ns: h.t_ns,
    }
}

/// The newest assessment when it has at least one site; otherwise why there is none.
pub fn sites(s: &Snapshot) -> Result<Arc<HazardSnapshot>, String> {
    let h = s.hazard.as_ref().map_err(|u| u.reason.clone())?;
    match no_site_reason(h) {
        Some(reason) => Err(reason),
        None => Ok(h.clone()),
    }
}

/// Why an assessment has no site (None when it has at least one).
pub fn no_site_reason(h: &HazardSnapshot) -> Option<String> {
    if !h.assessment.selection.sites.is_empty() {
        return None;
    }
    let reasons = &h.assessment.selection.reasons;
    Some(format!(
        "no feasible landing site on the newest DEM: {}",
        if reasons.is_empty() {
            "no reason recorded".to_owned()
        } else {
            reasons.join("; ")
        }
    ))
}

/// What every handler may read.
#[derive(Debug, Clone)]
pub struct ApiState {
    pub ingestor: Arc<Ingestor>,
    pub snapshots: watch::Receiver<Arc<Snapshot>>,
    /// Flips to true when shutdown starts; streams end on it.
    pub shutdown: watch::Receiver<bool>,
    pub ready: Arc<AtomicBool>,
    /// The configured lander (`[hazard.lander]`), which the dashboard draws the footprint of.
    pub lander: Arc<pinpoint_core::hazard::LanderModel>,
}

impl ApiState {
    pub fn snapshot(&self) -> Arc<Snapshot> {
        self.snapshots.borrow().clone()
    }

    pub fn is_ready(&self) -> bool {
        self.ready.load(Ordering::Relaxed)
    }

    pub fn stats(&self) -> pinpoint_proto::v1::Stats {
        let snapshot = self.snapshot();
        self.ingestor
            .stats()
            .to_wire(std::time::Instant::now(), snapshot.seq)
    }
}

/// Resolves when shutdown starts.
pub async fn shutdown_started(mut rx: watch::Receiver<bool>) {
    let _ = rx.wait_for(|stopping| *stopping).await;
}
