//! The gRPC `Ingest` service.

use std::sync::Arc;

use tokio_stream::StreamExt;
use tonic::{Request, Response, Status, Streaming};

use pinpoint_proto::convert::wire;
use pinpoint_proto::v1;
use pinpoint_proto::v1::ingest_server::Ingest;

use super::Ingestor;
use super::stats::Transport;

/// Rejections listed in an `IngestSummary` (the rest are only counted).
const MAX_LISTED_REJECTIONS: usize = 100;

#[derive(Debug, Clone)]
pub struct IngestService {
    ingestor: Arc<Ingestor>,
}

impl IngestService {
    pub fn new(ingestor: Arc<Ingestor>) -> Self {
        IngestService { ingestor }
    }
}

#[tonic::async_trait]
impl Ingest for IngestService {
    async fn publish(
        &self,
        request: Request<Streaming<v1::SensorFrame>>,
    ) -> Result<Response<v1::IngestSummary>, Status> {
        let mut stream = request.into_inner();
        let mut summary = v1::IngestSummary::default();
        let mut index = 0u64;
        while let Some(item) = stream.next().await {
            let frame = item?;
            match self.ingestor.submit_wire(&frame, Transport::Grpc) {
                Ok(()) => summary.accepted += 1,
                Err(r) => {
                    summary.rejected += 1;
                    if summary.rejections.len() < MAX_LISTED_REJECTIONS {
                        summary.rejections.push(v1::FrameRejection {
                            index,
                            sensor_id: r.sensor_id.unwrap_or_default(),
                            reason: r.error.reason_code().to_owned(),
                            message: r.error.to_string(),
                        });
                    }
                }
            }
            index += 1;
        }
        Ok(Response::new(summary))
    }

    async fn publish_one(
        &self,
        request: Request<v1::SensorFrame>,
    ) -> Result<Response<v1::PublishAck>, Status> {
        let frame = request.into_inner();
        self.ingestor.submit_wire(&frame, Transport::Grpc)?;
        let header = wire::wire_header(&frame);
        Ok(Response::new(v1::PublishAck {
            sensor_id: header.map(|h| h.sensor_id.clone()).unwrap_or_default(),
            seq: header.map_or(0, |h| h.seq),
        }))
    }
}
