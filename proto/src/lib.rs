//! What strata's processes say to each other: the gRPC API ([`v1`], from
//! `proto/strata/v1/strata.proto`) and the shared-memory wire types ([`wire`]; iceoryx2
//! needs the types it places in shared memory to come from one crate every side links).

pub mod wire;

/// The gRPC API, generated from `proto/strata/v1/strata.proto`.
pub mod v1 {
    tonic::include_proto!("strata.v1");
}
