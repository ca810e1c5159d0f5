//! Compiles the cell's gRPC API (`proto/selfcal.proto`) with protox, a protobuf compiler written
//! in Rust, so a machine needs no system `protoc`.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let descriptors = protox::compile(["selfcal.proto"], ["proto"])?;
    tonic_prost_build::configure().compile_fds(descriptors)?;
    Ok(())
}
