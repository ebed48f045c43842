//! pinpoint-core: the sans-IO algorithms of Pinpoint.
//!
//! No runtime, no sockets, no files, no clock: time and data come in as arguments, and every
//! function is deterministic. The service (`pinpoint-service`) owns the I/O around it.
//!
//! - [`frame`]: validated sensor frames in domain types (what `pinpoint-proto::convert` yields).
//! - [`sensor`]: sensor kinds and ids.
//! - [`state`]: the lander state and its estimators.
//! - [`terrain`]: map grids and elevation maps.
//! - [`hazard`]: hazard layers, safety and landing sites from a DEM.
//! - [`planning`]: rover traversability and egress paths.
//! - [`vision`]: optical flow, surface velocity and time to contact from the camera.
//! - [`memory`]: the allocator policy binaries set for the large per-assessment buffers.
//! - [`simd`]: the vector instructions hot kernels run with, picked at run time.
//! - `parallel`: the thread splits the hot kernels share (crate-private).

pub mod frame;
pub mod hazard;
pub mod memory;
pub mod parallel;
pub mod planning;
pub mod sensor;
pub mod simd;
pub mod state;
pub mod terrain;
pub mod vision;

/// Speed of light in vacuum, m/s.
pub const SPEED_OF_LIGHT_M_S: f64 = 299_792_458.0;
