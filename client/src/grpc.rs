//! gRPC clients: queries ([`PerceptionClient`]) and ingest ([`GrpcPublisher`]).

use std::time::Duration;

use tonic::transport::{Channel, Endpoint};

use pinpoint_proto::v1;
use pinpoint_proto::v1::ingest_client::IngestClient;
use pinpoint_proto::v1::perception_client::PerceptionClient as RawPerception;

use crate::ClientError;

/// Where pinpointd serves gRPC by default.
pub const DEFAULT_SERVER: &str = "http://127.0.0.1:50051";

const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);

/// Connects a channel, failing fast with a clear message when nothing listens.
async fn channel(url: &str) -> Result<Channel, ClientError> {
    let endpoint = Endpoint::from_shared(url.to_owned())
        .map_err(|e| ClientError::BadUrl {
            url: url.to_owned(),
            detail: e.to_string(),
        })?
        .connect_timeout(CONNECT_TIMEOUT);
    endpoint.connect().await.map_err(|e| {
        let mut detail = e.to_string();
        let mut source = std::error::Error::source(&e);
        while let Some(s) = source {
            let text = s.to_string();
            if !detail.contains(&text) {
                detail = format!("{detail}: {text}");
            }
            source = s.source();
        }
        ClientError::Connect {
            url: url.to_owned(),
            detail,
        }
    })
}

/// Queries and streams of the `Perception` service.
#[derive(Debug, Clone)]
pub struct PerceptionClient {
    inner: RawPerception<Channel>,
}

impl PerceptionClient {
    pub async fn connect(url: &str) -> Result<Self, ClientError> {
        Ok(PerceptionClient {
            inner: RawPerception::new(channel(url).await?).max_decoding_message_size(256 << 20),
        })
    }

    pub async fn state(&mut self) -> Result<v1::LanderState, ClientError> {
        Ok(self
            .inner
            .get_state(v1::GetStateRequest {})
            .await?
            .into_inner())
    }

    pub async fn stats(&mut self) -> Result<v1::Stats, ClientError> {
        Ok(self
            .inner
            .get_stats(v1::GetStatsRequest {})
            .await?
            .into_inner())
    }

    pub async fn landing_sites(&mut self, top_k: u32) -> Result<v1::LandingSites, ClientError> {
        let req = v1::GetLandingSiteRequest { top_k };
        Ok(self.inner.get_landing_site(req).await?.into_inner())
    }

    /// The rover egress path of the site at `site_rank` (0 = best).
    pub async fn egress_path(&mut self, site_rank: u32) -> Result<v1::EgressPath, ClientError> {
        let req = v1::GetEgressPathRequest { site_rank };
        Ok(self.inner.get_egress_path(req).await?.into_inner())
    }

    /// A stream of ranked sites, one message per new hazard assessment, at most
    /// `max_rate_hz` a second.
    pub async fn watch_sites(
        &mut self,
        top_k: u32,
        max_rate_hz: f64,
    ) -> Result<tonic::Streaming<v1::LandingSites>, ClientError> {
        let req = v1::WatchSitesRequest { top_k, max_rate_hz };
        Ok(self.inner.watch_sites(req).await?.into_inner())
    }

    pub async fn dem(&mut self, request: v1::GetDemRequest) -> Result<v1::Dem, ClientError> {
        Ok(self.inner.get_dem(request).await?.into_inner())
    }

    pub async fn hazard_map(
        &mut self,
        request: v1::GetHazardMapRequest,
    ) -> Result<v1::HazardMap, ClientError> {
        Ok(self.inner.get_hazard_map(request).await?.into_inner())
    }

    /// A stream of states, at most `max_rate_hz` a second (0: every snapshot).
    pub async fn watch_state(
        &mut self,
        max_rate_hz: f64,
    ) -> Result<tonic::Streaming<v1::LanderState>, ClientError> {
        let req = v1::WatchStateRequest { max_rate_hz };
        Ok(self.inner.watch_state(req).await?.into_inner())
    }

    /// The generated client, for calls this wrapper does not cover.
    pub fn raw(&mut self) -> &mut RawPerception<Channel> {
        &mut self.inner
    }
}

/// Sends frames over the gRPC `Ingest` service.
#[derive(Debug, Clone)]
pub struct GrpcPublisher {
    inner: IngestClient<Channel>,
}

impl GrpcPublisher {
    pub async fn connect(url: &str) -> Result<Self, ClientError> {
        Ok(GrpcPublisher {
            inner: IngestClient::new(channel(url).await?).max_encoding_message_size(256 << 20),
        })
    }

    /// One frame; a bad frame comes back as `ClientError::Rpc` with INVALID_ARGUMENT and the
    /// reason.
    pub async fn publish_one(
        &mut self,
        frame: v1::SensorFrame,
    ) -> Result<v1::PublishAck, ClientError> {
        Ok(self.inner.publish_one(frame).await?.into_inner())
    }

    /// Frames as they come from a channel, in one `Publish` stream; returns when the sender is
    /// dropped.
    pub async fn publish_stream(
        &mut self,
        frames: tokio::sync::mpsc::Receiver<v1::SensorFrame>,
    ) -> Result<v1::IngestSummary, ClientError> {
        let stream = tokio_stream::wrappers::ReceiverStream::new(frames);
        Ok(self.inner.publish(stream).await?.into_inner())
    }

    /// A stream of frames; the summary counts and lists the rejected ones.
    pub async fn publish(
        &mut self,
        frames: Vec<v1::SensorFrame>,
    ) -> Result<v1::IngestSummary, ClientError> {
        let stream = tokio_stream::iter(frames);
        Ok(self.inner.publish(stream).await?.into_inner())
    }
}
