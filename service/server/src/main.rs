//! pinpointd: the Pinpoint perception service.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use tracing_subscriber::EnvFilter;

use pinpoint_service::config::Config;
use pinpoint_service::server;

#[derive(Debug, Parser)]
#[command(
    name = "pinpointd",
    version,
    about = "Pinpoint: perception service for a lunar lander",
    long_about = "Pinpoint: perception service for a lunar lander.\n\n\
        Takes sensor frames over iceoryx2 shared memory and gRPC, estimates the lander state, keeps a \
        DEM, and answers over gRPC (pinpoint.v1.Perception, grpc.health.v1, reflection) and HTTP \
        (/api/v1/*, /metrics, /healthz, /readyz). Once both ports are bound it prints one line on \
        stdout: `pinpointd listening grpc=HOST:PORT http=HOST:PORT`. Logs go to stderr (RUST_LOG)."
)]
struct Args {
    /// TOML config file (unknown keys are errors). Without it the built-in defaults apply
    /// (they equal deploy/config/pinpoint.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// gRPC listen address (overrides server.grpc_listen). Port 0 picks a free port.
    #[arg(long)]
    grpc_listen: Option<SocketAddr>,
    /// HTTP listen address (overrides server.http_listen). Port 0 picks a free port.
    #[arg(long)]
    http_listen: Option<SocketAddr>,
    /// iceoryx2 service-name prefix (overrides ingest.shm_prefix).
    #[arg(long)]
    shm_prefix: Option<String>,
    /// Run with built-in simulated acquisition publishing over iceoryx2.
    #[arg(long)]
    demo: bool,
    /// Record every accepted frame, each published state and the ranked sites when they change
    /// to this MCAP file (created or truncated; finished on SIGINT/SIGTERM). Replay it with
    /// `pinpoint replay FILE.mcap --via shm|grpc`.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// Print the effective config as TOML and exit.
    #[arg(long)]
    print_config: bool,
}

fn effective_config(args: &Args) -> anyhow::Result<Config> {
    let mut config = match &args.config {
        Some(path) => Config::from_file(path)?,
        None => Config::default(),
    };
    if let Some(a) = args.grpc_listen {
        config.server.grpc_listen = a;
    }
    if let Some(a) = args.http_listen {
        config.server.http_listen = a;
    }
    if let Some(p) = &args.shm_prefix {
        config.ingest.shm_prefix = p.clone();
    }
    config.validate()?;
    Ok(config)
}

async fn termination() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = ctrl_c => {}
                    _ = term.recv() => {}
                }
            }
            Err(e) => {
                tracing::warn!("cannot listen for SIGTERM: {e}");
                let _ = ctrl_c.await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}

fn main() -> ExitCode {
    let keeps_memory = pinpoint_core::memory::keep_freed_memory();
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    if !keeps_memory {
        tracing::debug!("the allocator keeps its own policy for large buffers (not glibc)");
    }
    let config = match effective_config(&args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("pinpointd: {e:#}");
            return ExitCode::from(2);
        }
    };
    if args.print_config {
        print!("{}", config.to_toml());
        return ExitCode::SUCCESS;
    }
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("pinpointd: cannot start the async runtime: {e}");
            return ExitCode::from(1);
        }
    };
    let result = runtime.block_on(server::run(
        config,
        args.demo,
        args.record.as_deref(),
        termination(),
        |bound| {
            let mut out = std::io::stdout().lock();
            let _ = writeln!(
                out,
                "pinpointd listening grpc={} http={}",
                bound.grpc, bound.http
            );
            let _ = out.flush();
        },
    ));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pinpointd: {e:#}");
            ExitCode::from(1)
        }
    }
}
