//! pinpoint-service: the `pinpointd` daemon.
//!
//! - [`config`]: TOML config and defaults;
//! - [`ingest`]: iceoryx2 and gRPC ingest, validation, counters, per-sensor queues;
//! - [`pipeline`]: the stage owners and the snapshot publisher;
//! - [`record`]: `--record FILE.mcap`, the MCAP writer thread;
//! - [`fusion`]: the DEM fusion worker thread;
//! - [`snapshot`]: what queries read;
//! - [`api`]: gRPC `Perception`, HTTP JSON/SSE, Prometheus;
//! - [`demo`]: built-in simulated acquisition for `--demo`;
//! - [`server`]: wiring it all together, startup and graceful shutdown.

pub mod api;
pub mod config;
pub mod demo;
pub mod flow_worker;
pub mod fusion;
pub mod ingest;
pub mod pipeline;
pub mod record;
pub mod server;
pub mod snapshot;
pub mod terrain_stage;
pub mod threads;
