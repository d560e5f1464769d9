// Compiles the .proto files with protox (pure Rust), so no protoc is needed anywhere, and
// keeps the descriptor set for gRPC server reflection.
use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let served = "proto/strata/v1/strata.proto";
    let files = [served, "proto/strata/v1/transitions.proto"];
    for f in files {
        println!("cargo:rerun-if-changed={f}");
    }
    // Reflection describes what the coordinator serves, and only that.
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out.join("strata_descriptor.bin"),
        protox::compile([served], ["proto"])?.encode_to_vec(),
    )?;
    tonic_prost_build::configure()
        .codec_path("crate::codec::Codec")
        .compile_fds(protox::compile(files, ["proto"])?)?;
    Ok(())
}
