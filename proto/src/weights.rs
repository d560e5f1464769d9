//! Downloading a run's policy weights from the coordinator (`Members/FetchWeights` for a
//! run's processes, `Runs/ExportWeights` for users): the chunks are put together, checked
//! against the announced length and checksum, and a blob that does not add up is refused
//! and fetched again.

use crate::auth::Channel;
use crate::v1::members_client::MembersClient;
use crate::v1::runs_client::RunsClient;
use crate::v1::{ExportWeightsRequest, FetchWeightsRequest, WeightsChunk};
use strata_core::checksum::fnv1a;
use tonic::Streaming;

/// Chunks the coordinator sends are at most this long.
pub const CHUNK_BYTES: usize = 256 << 10;

/// Verified safetensors bytes of a policy.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyBlob {
    pub bytes: Vec<u8>,
    pub checksum: u64,
    pub policy_version: u64,
    pub epoch: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum FetchError {
    #[error("{}", .0.message())]
    Rpc(#[from] tonic::Status),
    #[error("weights stream: {0}")]
    Malformed(String),
    #[error("weights checksum {found:#018x}, announced {announced:#018x}: refused")]
    Checksum { announced: u64, found: u64 },
}

/// A request for one blob, to whichever service serves it.
#[derive(Clone, Debug)]
pub enum WeightsRequest {
    /// A run process's (`Members/FetchWeights`).
    Member(FetchWeightsRequest),
    /// A user's (`Runs/ExportWeights`).
    Export(ExportWeightsRequest),
}

impl WeightsRequest {
    async fn open(&self, channel: &Channel) -> Result<Streaming<WeightsChunk>, tonic::Status> {
        let reply = match self {
            Self::Member(r) => {
                MembersClient::new(channel.clone())
                    .fetch_weights(r.clone())
                    .await
            }
            Self::Export(r) => RunsClient::new(channel.clone()).export_weights(*r).await,
        };
        Ok(reply?.into_inner())
    }
}

/// One download, verified.
pub async fn fetch_once(
    channel: &Channel,
    request: &WeightsRequest,
) -> Result<PolicyBlob, FetchError> {
    let mut stream = request.open(channel).await?;
    let mut blob: Option<PolicyBlob> = None;
    let mut total = 0u64;
    while let Some(chunk) = stream.message().await? {
        let b = blob.get_or_insert_with(|| {
            total = chunk.total_bytes;
            PolicyBlob {
                bytes: Vec::with_capacity(chunk.total_bytes.min(1 << 30) as usize),
                checksum: chunk.checksum,
                policy_version: chunk.policy_version,
                epoch: chunk.epoch,
            }
        });
        if (chunk.total_bytes, chunk.checksum, chunk.policy_version)
            != (total, b.checksum, b.policy_version)
        {
            return Err(FetchError::Malformed(
                "a chunk announces another blob than the first".into(),
            ));
        }
        if chunk.offset != b.bytes.len() as u64
            || b.bytes.len() as u64 + chunk.data.len() as u64 > total
        {
            return Err(FetchError::Malformed(format!(
                "chunk at offset {} of {} bytes after {} of {total} bytes",
                chunk.offset,
                chunk.data.len(),
                b.bytes.len()
            )));
        }
        b.bytes.extend_from_slice(&chunk.data);
    }
    let blob = blob.ok_or_else(|| FetchError::Malformed("no chunks".into()))?;
    if blob.bytes.len() as u64 != total {
        return Err(FetchError::Malformed(format!(
            "{} of {total} bytes arrived",
            blob.bytes.len()
        )));
    }
    let found = fnv1a(&blob.bytes);
    if found != blob.checksum {
        return Err(FetchError::Checksum {
            announced: blob.checksum,
            found,
        });
    }
    Ok(blob)
}

/// Download, fetching again (up to `attempts` times in all) while what arrives is torn or
/// fails its checksum; other errors (an unknown run, say) are returned at once.
pub async fn fetch(
    channel: &Channel,
    request: &WeightsRequest,
    attempts: usize,
) -> Result<PolicyBlob, FetchError> {
    let mut tries = 0;
    loop {
        tries += 1;
        match fetch_once(channel, request).await {
            Err(e @ (FetchError::Checksum { .. } | FetchError::Malformed(_)))
                if tries < attempts =>
            {
                tracing::warn!(error = %e, tries, "weights refused; fetching again")
            }
            other => return other,
        }
    }
}

/// [`fetch`] from a synchronous caller (an actor process before it starts collecting).
pub fn fetch_blocking(
    url: &str,
    request: &WeightsRequest,
    attempts: usize,
) -> Result<PolicyBlob, FetchError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| FetchError::Malformed(format!("starting a runtime: {e}")))?;
    runtime.block_on(async { fetch(&crate::member::channel(url).await?, request, attempts).await })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::v1::members_server::{Members, MembersServer};
    use crate::v1::{
        Assignment, HeartbeatRequest, HeartbeatResponse, RegisterRequest, WeightsChunk, WorkOrder,
        WorkRequest,
    };
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use tokio_stream::wrappers::ReceiverStream;
    use tonic::{Request, Response, Status};

    /// A coordinator whose first `corrupt` transfers flip one byte (a torn transfer).
    struct Flaky {
        blob: Vec<u8>,
        corrupt: usize,
        served: Arc<AtomicUsize>,
    }

    #[tonic::async_trait]
    impl Members for Flaky {
        async fn register(
            &self,
            _: Request<RegisterRequest>,
        ) -> Result<Response<Assignment>, Status> {
            Err(Status::unimplemented(
                "this coordinator only serves weights",
            ))
        }

        async fn heartbeat(
            &self,
            _: Request<HeartbeatRequest>,
        ) -> Result<Response<HeartbeatResponse>, Status> {
            Ok(Response::new(HeartbeatResponse::default()))
        }

        async fn work(&self, _: Request<WorkRequest>) -> Result<Response<WorkOrder>, Status> {
            Err(Status::unimplemented(
                "this coordinator only serves weights",
            ))
        }

        type FetchWeightsStream = ReceiverStream<Result<WeightsChunk, Status>>;

        async fn fetch_weights(
            &self,
            request: Request<FetchWeightsRequest>,
        ) -> Result<Response<Self::FetchWeightsStream>, Status> {
            if request.into_inner().run_id != 1 {
                return Err(Status::not_found("run 2 not found"));
            }
            let n = self.served.fetch_add(1, Ordering::SeqCst);
            let mut bytes = self.blob.clone();
            if n < self.corrupt {
                bytes[1000] ^= 0x40;
            }
            let (tx, rx) = tokio::sync::mpsc::channel(64);
            let checksum = fnv1a(&self.blob);
            for (i, data) in bytes.chunks(CHUNK_BYTES).enumerate() {
                let chunk = WeightsChunk {
                    total_bytes: bytes.len() as u64,
                    offset: (i * CHUNK_BYTES) as u64,
                    data: data.to_vec(),
                    checksum,
                    policy_version: 7,
                    epoch: 3,
                };
                tx.try_send(Ok(chunk))
                    .map_err(|e| Status::internal(e.to_string()))?;
            }
            Ok(Response::new(ReceiverStream::new(rx)))
        }
    }

    fn member(run_id: i64) -> WeightsRequest {
        WeightsRequest::Member(FetchWeightsRequest {
            run_id,
            ..Default::default()
        })
    }

    async fn serve(corrupt: usize) -> (Channel, Arc<AtomicUsize>, Vec<u8>) {
        let blob: Vec<u8> = (0..600_000u32).map(|i| (i * 7 % 251) as u8).collect();
        let served = Arc::new(AtomicUsize::new(0));
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let service = MembersServer::new(Flaky {
            blob: blob.clone(),
            corrupt,
            served: served.clone(),
        });
        tokio::spawn(
            tonic::transport::Server::builder()
                .add_service(service)
                .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
        );
        let channel = crate::auth::ClientAuth::default()
            .connect(&format!("http://{addr}"), std::time::Duration::from_secs(5))
            .await
            .unwrap();
        (channel, served, blob)
    }

    #[tokio::test]
    async fn a_blob_that_fails_its_checksum_is_refused_and_fetched_again() {
        let (channel, served, blob) = serve(1).await;
        let got = fetch(&channel, &member(1), 3).await.unwrap();
        assert_eq!((got.bytes, got.policy_version, got.epoch), (blob, 7, 3));
        assert_eq!(
            served.load(Ordering::SeqCst),
            2,
            "one refused transfer, one good"
        );
    }

    #[tokio::test]
    async fn a_blob_that_never_adds_up_is_an_error_naming_the_checksums() {
        let (channel, served, _) = serve(usize::MAX).await;
        let err = fetch(&channel, &member(1), 3).await.unwrap_err();
        assert!(matches!(err, FetchError::Checksum { .. }), "{err}");
        assert!(err.to_string().contains("refused"), "{err}");
        assert_eq!(served.load(Ordering::SeqCst), 3);
        let err = fetch(&channel, &member(2), 3).await.unwrap_err();
        assert_eq!(err.to_string(), "run 2 not found", "not fetched again");
        assert_eq!(served.load(Ordering::SeqCst), 3);
    }
}
