//! Startup and graceful shutdown of pinpointd.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use axum::serve::ListenerExt;
use tokio::net::TcpListener;
use tokio::sync::watch;

use pinpoint_proto::v1::ingest_server::IngestServer;
use pinpoint_proto::v1::perception_server::PerceptionServer;

use crate::api::grpc::PerceptionService;
use crate::api::{ApiState, http, shutdown_started};
use crate::config::Config;
use crate::demo::Demo;
use crate::ingest::Ingestor;
use crate::ingest::grpc::IngestService;
use crate::ingest::shm::ShmIngest;
use crate::pipeline::{Pipeline, ShmOutputs, Stages};
use crate::record::Recorder;

/// How long shutdown waits for the servers to finish in-flight requests.
const DRAIN_TIMEOUT: Duration = Duration::from_secs(5);

/// Where the servers ended up listening.
#[derive(Debug, Clone, Copy)]
pub struct Bound {
    pub grpc: SocketAddr,
    pub http: SocketAddr,
}

/// Runs pinpointd until `stop` resolves. `on_bound` is called once both ports are bound and
/// the service is ready. With `record`, accepted frames and the outputs are recorded there
/// (MCAP; see [`crate::record`]); the file is finished on shutdown.
pub async fn run(
    config: Config,
    demo: bool,
    record: Option<&std::path::Path>,
    stop: impl Future<Output = ()>,
    on_bound: impl FnOnce(Bound),
) -> anyhow::Result<()> {
    config.validate()?;
    let _awake = config.pipeline.keep_cores_awake.then(|| {
        let awake = crate::threads::KeepAwake::start();
        tracing::info!(
            cpus = awake.spinners(),
            "keeping the cores awake (pipeline.keep_cores_awake)"
        );
        awake
    });
    let ingestor = Arc::new(Ingestor::new(&config));
    let recorder = match record {
        Some(path) => {
            let r = Recorder::create(path)?;
            ingestor.record_to(r.clone());
            tracing::info!("recording to {}", path.display());
            Some(r)
        }
        None => None,
    };
    let mut stages = Stages::new(&config)?;
    let demo = if demo {
        let prepared = Demo::prepare(&config).context("cannot prepare the demo")?;
        if config.dem.regional.prior_geotiff.is_none()
            && let Some(g) = stages.regional_geometry()
        {
            // The regional window's reach from the track, plus room for the drive.
            let margin_m = g.rows.max(g.cols) as f64 * g.cell_size_m / 2.0;
            let started = std::time::Instant::now();
            let prior = prepared.orbital_prior(g.cell_size_m, margin_m)?;
            tracing::info!(
                rows = prior.geometry.rows,
                cols = prior.geometry.cols,
                cell_m = prior.geometry.cell_size_m,
                ms = started.elapsed().as_secs_f64() * 1e3,
                "demo: the simulator's orbital map is the regional map's prior"
            );
            stages
                .set_regional_prior(prior)
                .context("the demo's orbital map")?;
        }
        Some(prepared)
    } else {
        None
    };
    let (snapshot_tx, snapshot_rx) = watch::channel(Arc::new(stages.initial_snapshot()));
    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    let threads_stop = Arc::new(AtomicBool::new(false));
    let ready = Arc::new(AtomicBool::new(false));

    let pipeline = Pipeline::start(
        stages,
        ingestor.clone(),
        snapshot_tx,
        config.pipeline.snapshot_max_rate_hz,
        ShmOutputs {
            prefix: config.ingest.shm_prefix.clone(),
            state: config.pipeline.shm_state_topic,
            sites: config.pipeline.shm_sites_topic,
        },
        threads_stop.clone(),
    )
    .context("cannot start the pipeline thread")?;

    let shm_ingest = if config.ingest.shm_enabled {
        let prefix = config.ingest.shm_prefix.clone();
        let (ing, stop) = (ingestor.clone(), threads_stop.clone());
        Some(
            tokio::task::spawn_blocking(move || ShmIngest::start(prefix, ing, stop))
                .await
                .context("iceoryx2 ingest setup panicked")?
                .context("cannot start iceoryx2 ingest")?,
        )
    } else {
        None
    };

    let grpc_listener = TcpListener::bind(config.server.grpc_listen)
        .await
        .with_context(|| format!("cannot bind gRPC on {}", config.server.grpc_listen))?;
    let http_listener = TcpListener::bind(config.server.http_listen)
        .await
        .with_context(|| format!("cannot bind HTTP on {}", config.server.http_listen))?;
    let bound = Bound {
        grpc: grpc_listener.local_addr()?,
        http: http_listener.local_addr()?,
    };

    // The converted landing-site answers of the newest assessment, shared by gRPC and HTTP.
    let answers = Arc::new(crate::api::answers::SiteAnswers::default());
    let api = ApiState {
        ingestor: ingestor.clone(),
        snapshots: snapshot_rx,
        shutdown: shutdown_rx.clone(),
        ready: ready.clone(),
        lander: Arc::new(config.hazard.lander.clone()),
    };

    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<PerceptionServer<PerceptionService>>()
        .await;
    health_reporter
        .set_serving::<IngestServer<IngestService>>()
        .await;
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pinpoint_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .context("cannot build gRPC reflection v1")?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pinpoint_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()
        .context("cannot build gRPC reflection v1alpha")?;
    // Frames up to twice the limit still decode, so they are rejected with our reason and
    // counted; beyond that tonic answers RESOURCE_EXHAUSTED itself.
    let decode_limit = config.ingest.max_frame_bytes.saturating_mul(2);
    let grpc = tonic::transport::Server::builder()
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(PerceptionServer::new(PerceptionService::with_answers(
            api.clone(),
            answers.clone(),
        )))
        .add_service(
            IngestServer::new(IngestService::new(ingestor.clone()))
                .max_decoding_message_size(decode_limit),
        )
        // TCP_NODELAY: tonic's builder setting does not reach a listener passed in, and with
        // Nagle on every small answer waits for the peer's delayed ACK (GetLandingSite p50
        // 1.3 ms -> 0.26 ms with it off).
        .serve_with_incoming_shutdown(
            tonic::transport::server::TcpIncoming::from(grpc_listener).with_nodelay(Some(true)),
            shutdown_started(shutdown_rx.clone()),
        );
    let grpc_task = tokio::spawn(grpc);

    let http_app = http::router_with_answers(api.clone(), answers);
    let http_shutdown = shutdown_started(shutdown_rx.clone());
    let http_task = tokio::spawn(async move {
        axum::serve(
            http_listener.tap_io(|tcp| {
                if let Err(e) = tcp.set_nodelay(true) {
                    tracing::debug!("HTTP connection without TCP_NODELAY: {e}");
                }
            }),
            http_app,
        )
        .with_graceful_shutdown(http_shutdown)
        .await
    });

    ready.store(true, Ordering::Relaxed);
    tracing::info!(grpc = %bound.grpc, http = %bound.http, "pinpointd ready");
    on_bound(bound);

    let demo = match demo {
        Some(prepared) => Some(
            prepared
                .start(threads_stop.clone())
                .context("cannot start the demo acquisition")?,
        ),
        None => None,
    };

    stop.await;
    tracing::info!("shutting down");
    ready.store(false, Ordering::Relaxed);
    health_reporter
        .set_not_serving::<PerceptionServer<PerceptionService>>()
        .await;
    health_reporter
        .set_not_serving::<IngestServer<IngestService>>()
        .await;
    let _ = shutdown_tx.send(true);
    threads_stop.store(true, Ordering::Relaxed);
    ingestor.queues().wake();

    match tokio::time::timeout(DRAIN_TIMEOUT, async { (grpc_task.await, http_task.await) }).await {
        Ok((g, h)) => {
            if let Ok(Err(e)) = g {
                tracing::warn!("gRPC server ended with an error: {e}");
            }
            if let Ok(Err(e)) = h {
                tracing::warn!("HTTP server ended with an error: {e}");
            }
        }
        Err(_) => tracing::warn!("servers did not drain within {DRAIN_TIMEOUT:?}"),
    }
    tokio::task::spawn_blocking(move || {
        if let Some(d) = demo {
            d.join();
        }
        if let Some(s) = shm_ingest {
            s.join();
        }
        pipeline.join();
        if let Some(r) = recorder {
            r.finish();
        }
    })
    .await
    .context("joining worker threads")?;
    tracing::info!("stopped");
    Ok(())
}
