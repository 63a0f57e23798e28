//! Generates the protobuf and gRPC code and a FileDescriptorSet (MCAP stores it as
//! the schema of every recorded channel). protoc comes from `protoc-bin-vendored`,
//! handed to prost-build in its config, so a fresh machine needs nothing installed.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut config = tonic_prost_build::Config::new();
    config.protoc_executable(protoc_bin_vendored::protoc_bin_path()?);
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out_dir.join("stride_descriptor.bin"))
        .bytes(".stride.v1.Tensor.data")
        .bytes(".stride.v1.PolicyVersion.safetensors")
        .compile_with_config(
            config,
            &["proto/stride/v1/chunk.proto", "proto/stride/v1/replay.proto", "proto/stride/v1/policy.proto"],
            &["proto"],
        )?;
    println!("cargo:rerun-if-changed=proto");
    Ok(())
}
