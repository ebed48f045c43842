//! pinpoint-client: talk to `pinpointd` from other programs.
//!
//! - [`PerceptionClient`]: typed gRPC queries and streams (the guidance computer's view).
//! - [`GrpcPublisher`]: send frames over the gRPC `Ingest` service.
//! - [`ShmPublisher`]: send frames over iceoryx2 shared memory, as the acquisition processes do.
//! - [`ShmStateSubscriber`]: receive the lander state over iceoryx2 shared memory.
//! - [`ShmSitesSubscriber`]: receive the ranked landing sites over iceoryx2 shared memory.
//! - [`simulate`]: fly a simulated descent into any of those (or a JSON-lines or MCAP file).
//! - [`mcap_log`]: sensor frames in an MCAP file (written by `simulate`, read by `publish`).
//!
//! The `pinpoint` CLI (src/bin/pinpoint.rs) is built on these.

pub mod bench;
pub mod bench_e2e;
pub mod bench_flow;
pub mod bench_hazard;
pub mod bench_state;
mod error;
pub mod fetch_dem;
pub mod flow_cmd;
pub mod fuse;
pub mod fusion_eval;
mod grpc;
pub mod hazard_cmd;
pub mod listening;
pub mod mcap_foxglove;
pub mod mcap_log;
pub mod paper_tables;
pub mod plan_cmd;
pub mod render;
pub mod render_flow;
mod shm_newest;
mod shm_publisher;
mod shm_sites;
mod shm_state;
pub mod simulate;
pub mod slope_cmd;

pub use error::ClientError;
pub use grpc::{DEFAULT_SERVER, GrpcPublisher, PerceptionClient};
pub use shm_publisher::{ShmPublishError, ShmPublisher};
pub use shm_sites::{
    RankedSites, ShmSitesError, ShmSitesSubscriber, SiteDetail, SiteEgress, SitesUpdate,
};
pub use shm_state::{ShmStateError, ShmStateSubscriber};
