//! Generates the hardline.v1 code with protox (pure Rust): no system `protoc` is needed.

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto = "hardline/v1/env.proto";
    println!("cargo:rerun-if-changed={proto}");
    let fds = protox::compile([proto], ["."])?;
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    // The descriptor set feeds gRPC reflection, so grpcurl can list and call the service.
    std::fs::write(out.join("hardline_v1_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure()
        // Tensor payloads decode into `bytes::Bytes`, sharing the receive buffer.
        .bytes(".hardline.v1")
        .compile_fds(fds)?;
    Ok(())
}
