//! Compiles the cell's gRPC API (`proto/selfcal.proto`), the MCAP export's messages
//! (`proto/export.proto`), KUKA's FRI messages (`proto/kuka_fri.proto`) and the tracker
//! service (`proto/tracker.proto`) with protox, a protobuf compiler written in Rust, so a machine needs
//! no system `protoc`; and keeps their encoded descriptors in OUT_DIR: the API's for the
//! daemon's reflection service, the export's as the schema every MCAP file carries.

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    let api = protox::compile(["selfcal.proto"], ["proto"])?;
    std::fs::write(out.join("selfcal_descriptor.bin"), api.encode_to_vec())?;
    tonic_prost_build::configure().compile_fds(api)?;
    let export = protox::compile(["export.proto"], ["proto"])?;
    std::fs::write(out.join("export_descriptor.bin"), export.encode_to_vec())?;
    tonic_prost_build::configure()
        .build_client(false)
        .build_server(false)
        .compile_fds(export)?;
    // KUKA's FRI messages: prost's code is the simulated robot side's encoder and decoder,
    // and the independent check of the client's own (src/hal/kuka_fri/messages.rs).
    let fri = protox::compile(["kuka_fri.proto"], ["proto"])?;
    tonic_prost_build::configure()
        .build_client(false)
        .build_server(false)
        .compile_fds(fri)?;
    // The tracker service: its client is the tracker campaign's, its server what a bridge
    // and the tests serve.
    let tracker = protox::compile(["tracker.proto"], ["proto"])?;
    tonic_prost_build::configure().compile_fds(tracker)?;
    Ok(())
}
