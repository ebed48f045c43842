//! pinpoint-sim: a synthetic lunar world with ground truth, and sensor models that observe it.
//!
//! This first version serves `pinpointd --demo`: [`DemoSim`] flies a lander down a smooth
//! descent ([`DemoDescent`]) over a cratered heightfield ([`Terrain`]) lit by a low sun
//! ([`Sun`]), and hands out the frames of its sensor suite ([`DemoSensors`]) as validated
//! `pinpoint_core::frame::Frame`s. The geometry is real (ray casting against the terrain, exact
//! Doppler, strapdown-consistent IMU) and every number is deterministic from the seed.
//!
//! Conventions are the project's: SI units, map frame ENU metres, body frame FLU, quaternions
//! Hamilton scalar-first rotating body -> map, sensor extrinsics body <- sensor (nadir mounts
//! in [`mounting`]).
//!
//! - [`terrain`], [`crater`]: the heightfield.
//! - [`raycast`]: ray / terrain intersection.
//! - [`descent`]: trajectory and ground truth.
//! - [`sensors`]: the sensor models; [`noise`]: their seeded noise.
//! - [`demo_sim`]: the driver.

pub mod bucket_grid;
pub mod crater;
pub mod demo_sim;
pub mod descent;
pub mod flow_pair;
pub mod fractal;
pub mod heightfield;
pub mod io;
pub mod mounting;
pub mod noise;
pub mod orbital;
pub mod raycast;
pub mod reflectance;
pub mod rocks;
pub mod scenario;
pub mod scene;
pub mod sensors;
pub mod sun;
pub mod terrain;
mod trig;
pub mod truth;

pub use demo_sim::{DemoConfig, DemoSim};
pub use descent::{DemoDescent, LUNAR_GRAVITY_M_S2, TruthState, gravity_map_m_s2};
pub use raycast::{RaycastParams, raycast, raycast_with};
pub use scene::Scene;
pub use sensors::DemoSensors;
pub use sun::Sun;
pub use terrain::{Terrain, TerrainParams};
