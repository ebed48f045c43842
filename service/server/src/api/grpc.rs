//! The gRPC `Perception` service.

use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use futures::Stream;
use tonic::{Request, Response, Status};

use pinpoint_proto::convert::outputs;
use pinpoint_proto::v1;
use pinpoint_proto::v1::perception_server::Perception;

use super::answers::{EgressError, SiteAnswers};
use super::{ApiState, shutdown_started};

#[derive(Debug, Clone)]
pub struct PerceptionService {
    state: ApiState,
    /// The site answers, converted once per assessment.
    answers: Arc<SiteAnswers>,
}

impl PerceptionService {
    pub fn new(state: ApiState) -> Self {
        Self::with_answers(state, Arc::new(SiteAnswers::new()))
    }

    /// A service sharing `answers` (e.g. with the HTTP API's).
    pub fn with_answers(state: ApiState, answers: Arc<SiteAnswers>) -> Self {
        PerceptionService { state, answers }
    }
}

type WatchStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

fn min_interval(max_rate_hz: f64) -> Result<Duration, Status> {
    if !max_rate_hz.is_finite() || max_rate_hz < 0.0 {
        return Err(Status::invalid_argument(format!(
            "max_rate_hz must be >= 0 (0 = every snapshot), got {max_rate_hz}"
        )));
    }
    Ok(if max_rate_hz == 0.0 {
        Duration::ZERO
    } else {
        Duration::from_secs_f64(1.0 / max_rate_hz)
    })
}

#[tonic::async_trait]
impl Perception for PerceptionService {
    async fn get_state(
        &self,
        _request: Request<v1::GetStateRequest>,
    ) -> Result<Response<v1::LanderState>, Status> {
        let s = self.state.snapshot();
        Ok(Response::new(outputs::lander_state(&s.state, s.seq)))
    }

    async fn get_dem(
        &self,
        request: Request<v1::GetDemRequest>,
    ) -> Result<Response<v1::Dem>, Status> {
        let req = request.into_inner();
        let s = self.state.snapshot();
        let dem = s
            .dem
            .as_ref()
            .map_err(|u| Status::unavailable(u.reason.clone()))?;
        Ok(Response::new(outputs::dem(
            dem,
            req.region.as_ref(),
            req.stride,
        )?))
    }

    async fn get_hazard_map(
        &self,
        request: Request<v1::GetHazardMapRequest>,
    ) -> Result<Response<v1::HazardMap>, Status> {
        let req = request.into_inner();
        let s = self.state.snapshot();
        let answer = super::hazard_layers(&s, &req.layers).map_err(|e| match e {
            super::LayerError::Unknown(m) => Status::invalid_argument(m),
            super::LayerError::Unavailable(m) => Status::unavailable(m),
        })?;
        let map = match answer {
            super::LayerAnswer::Dem(dem) => {
                outputs::hazard_elevation(&dem, req.region.as_ref(), req.stride)?
            }
            super::LayerAnswer::Hazard(h, layers) => outputs::hazard_map(
                &h.assessment.layers,
                &layers,
                req.region.as_ref(),
                req.stride,
                h.t_ns,
            )?,
        };
        Ok(Response::new(map))
    }

    async fn get_landing_site(
        &self,
        request: Request<v1::GetLandingSiteRequest>,
    ) -> Result<Response<v1::LandingSites>, Status> {
        let top_k = request.into_inner().top_k.max(1) as usize;
        let s = self.state.snapshot();
        let sites = self.answers.sites(&s).map_err(Status::unavailable)?;
        Ok(Response::new(sites.top(top_k)))
    }

    async fn get_egress_path(
        &self,
        request: Request<v1::GetEgressPathRequest>,
    ) -> Result<Response<v1::EgressPath>, Status> {
        let rank = request.into_inner().site_rank as usize;
        let s = self.state.snapshot();
        let sites = self.answers.sites(&s).map_err(Status::unavailable)?;
        match sites.egress_path(rank) {
            Ok(path) => Ok(Response::new(path)),
            Err(EgressError::NoSuchRank { sites }) => Err(Status::not_found(format!(
                "site_rank {rank}: there are {sites} ranked sites (0 is the best)"
            ))),
            Err(EgressError::NotPlanned) => Err(Status::unavailable(
                "the egress check is off (hazard.egress_m = 0): no path was planned",
            )),
        }
    }

    type WatchStateStream = WatchStream<v1::LanderState>;

    async fn watch_state(
        &self,
        request: Request<v1::WatchStateRequest>,
    ) -> Result<Response<Self::WatchStateStream>, Status> {
        let interval = min_interval(request.into_inner().max_rate_hz)?;
        let rx = self.state.snapshots.clone();
        let shutdown = self.state.shutdown.clone();
        let stream = futures::stream::unfold((rx, true), move |(mut rx, first)| async move {
            if !first {
                tokio::time::sleep(interval).await;
                rx.changed().await.ok()?;
            }
            let s = rx.borrow_and_update().clone();
            Some((Ok(outputs::lander_state(&s.state, s.seq)), (rx, false)))
        });
        let stream = futures::StreamExt::take_until(stream, shutdown_started(shutdown));
        Ok(Response::new(Box::pin(stream)))
    }

    type WatchSitesStream = WatchStream<v1::LandingSites>;

    async fn watch_sites(
        &self,
        request: Request<v1::WatchSitesRequest>,
    ) -> Result<Response<Self::WatchSitesStream>, Status> {
        let req = request.into_inner();
        let interval = min_interval(req.max_rate_hz)?;
        let top_k = req.top_k.max(1) as usize;
        let rx = self.state.snapshots.clone();
        let shutdown = self.state.shutdown.clone();
        let answers = self.answers.clone();
        // One message per new assessment (by its DEM time), at most max_rate_hz.
        let stream = futures::stream::unfold((rx, None::<u64>), move |(mut rx, last)| {
            let answers = answers.clone();
            async move {
                loop {
                    let answer = {
                        let s = rx.borrow_and_update().clone();
                        answers.sites(&s).ok().filter(|a| Some(a.t_ns()) != last)
                    };
                    if let Some(a) = answer {
                        return Some((Ok(a.top(top_k)), (rx, Some(a.t_ns()))));
                    }
                    rx.changed().await.ok()?;
                    tokio::time::sleep(interval).await;
                }
            }
        });
        let stream = futures::StreamExt::take_until(stream, shutdown_started(shutdown));
        Ok(Response::new(Box::pin(stream)))
    }

    async fn get_stats(
        &self,
        _request: Request<v1::GetStatsRequest>,
    ) -> Result<Response<v1::Stats>, Status> {
        Ok(Response::new(self.state.stats()))
    }
}
