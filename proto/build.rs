//! Compiles the wire contract with a vendored protoc, so the build needs no system protoc.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    if std::env::var_os("PROTOC").is_none() {
        let protoc = protoc_bin_vendored::protoc_bin_path()?;
        // SAFETY: build scripts are single-threaded; nothing else reads the environment here.
        #[allow(unsafe_code)]
        unsafe {
            std::env::set_var("PROTOC", protoc);
        }
    }
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    let protos = [
        "pinpoint/v1/common.proto",
        "pinpoint/v1/frames.proto",
        "pinpoint/v1/state.proto",
        "pinpoint/v1/maps.proto",
        "pinpoint/v1/services.proto",
    ];
    tonic_prost_build::configure()
        .file_descriptor_set_path(out_dir.join("pinpoint_descriptor.bin"))
        .compile_protos(&protos, &["."])?;
    Ok(())
}
