//! The Pinpoint wire contract.
//!
//! - [`v1`]: the protobuf messages and gRPC services of package `pinpoint.v1`
//!   (`proto/pinpoint/v1/*.proto`).
//! - [`shm`]: the `#[repr(C)]` iceoryx2 payloads carrying the same frames over shared memory.
//! - [`convert`]: validation and wire <-> domain conversion, the one place where a bad frame
//!   becomes a typed [`convert::FrameError`].
//! - [`json`]: protobuf canonical JSON for these messages (used by the CLI and the HTTP API).

pub mod convert;
pub mod json;
pub mod shm;

/// Generated protobuf code for package `pinpoint.v1`.
#[allow(
    missing_docs,
    clippy::all,
    clippy::pedantic,
    missing_debug_implementations
)]
pub mod v1 {
    tonic::include_proto!("pinpoint.v1");
}

/// The encoded `FileDescriptorSet` of the contract, for gRPC reflection and JSON mapping.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("pinpoint_descriptor");
