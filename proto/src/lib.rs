//! What strata's processes say to each other: the gRPC API ([`v1`], from
//! `proto/strata/v1/strata.proto`), the registration and heartbeats of the run processes
//! ([`member`]), the verified weights download ([`weights`]) and the shared-memory wire
//! types ([`wire`]; iceoryx2 needs the types it places in shared memory to come from one
//! crate every side links).

pub mod member;
pub mod weights;
pub mod wire;

/// The gRPC API, generated from `proto/strata/v1/strata.proto`.
pub mod v1 {
    tonic::include_proto!("strata.v1");

    /// The encoded descriptors of every strata service, for gRPC server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("strata_descriptor");
}
