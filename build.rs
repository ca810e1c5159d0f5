//! Compiles the cell's gRPC API (`proto/selfcal.proto`) with protox, a protobuf compiler written
//! in Rust, so a machine needs no system `protoc`; and keeps its encoded descriptors for the
//! daemon's reflection service (`selfcal_descriptor.bin` in OUT_DIR).

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let descriptors = protox::compile(["selfcal.proto"], ["proto"])?;
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out.join("selfcal_descriptor.bin"),
        descriptors.encode_to_vec(),
    )?;
    tonic_prost_build::configure().compile_fds(descriptors)?;
    Ok(())
}
