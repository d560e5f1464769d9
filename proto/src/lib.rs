//! strata's gRPC API: the `Runs` service users call and the `Members` service the run
//! processes call ([`v1`], from `proto/strata/v1/strata.proto`), the registration and
//! heartbeats of the run processes ([`member`]), the verified weights download ([`weights`]),
//! conversions between the API's messages and `strata-core`'s types ([`convert`]) and JSON
//! ([`json`]), the codec that answers malformed messages INVALID_ARGUMENT ([`codec`]), and
//! the bearer token and TLS of clients and servers ([`auth`]).
//! A client links this and `strata-core`: no shared memory, candle or MuJoCo.

pub mod auth;
pub mod codec;
pub mod convert;
pub mod json;
pub mod member;
pub mod weights;

/// The gRPC API, generated from `proto/strata/v1/strata.proto` (and `transitions.proto`).
pub mod v1 {
    tonic::include_proto!("strata.v1");

    /// The encoded descriptors of every strata service, for gRPC server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("strata_descriptor");
}
