//! Validation and wire <-> domain conversion.
//!
//! This module is the one place where a bad frame becomes a typed [`FrameError`] (and where that
//! error becomes a `tonic::Status`). Both transports go through it:
//!
//! - [`wire`]: protobuf `SensorFrame` -> domain `Frame`;
//! - [`from_shm`]: iceoryx2 payloads -> domain `Frame`;
//! - [`gate`]: the checks that need configuration or history (size limit, known sensor ids,
//!   time going backwards), in front of both;
//! - [`outputs`]: domain results (state, maps) -> protobuf messages;
//! - [`shm_state`]: the lander state <-> the iceoryx2 state topic's payload;
//! - [`shm_sites`]: the ranked landing sites <-> the iceoryx2 sites topic's payload;
//! - [`to_wire`]: domain frames -> protobuf frames, for publishers;
//! - [`check`]: the field checks the others share (finite, unit, in range).

mod assemble;
pub mod check;
mod error;
pub mod from_shm;
pub mod gate;
pub mod outputs;
pub mod shm_sites;
pub mod shm_state;
pub mod to_wire;
pub mod wire;

pub use assemble::limits;
pub use error::{FrameError, Rejection};
pub use gate::{FrameGate, GateConfig};
