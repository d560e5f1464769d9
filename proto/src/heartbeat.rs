//! The heartbeat every learner and actor process sends its coordinator: it tells the
//! coordinator the process is alive (and, after a coordinator restart, who it is), and it
//! carries back the coordinator's "stop" for a process no live run knows any more.

use crate::v1::HeartbeatRequest;
use crate::v1::members_client::MembersClient;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

const EVERY: Duration = Duration::from_secs(1);

/// Sends heartbeats from a background thread until dropped. A coordinator that is down or
/// restarting costs nothing but a warning: the process carries on and keeps trying.
pub struct Heartbeats {
    quit: Arc<AtomicBool>,
}

impl Heartbeats {
    /// Start beating to `url` as `who`; `stop` is set when the coordinator says to stop.
    pub fn start(url: String, who: HeartbeatRequest, stop: Arc<AtomicBool>) -> std::io::Result<Self> {
        let quit = Arc::new(AtomicBool::new(false));
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        let q = quit.clone();
        std::thread::Builder::new().name("heartbeat".into()).spawn(move || runtime.block_on(beat(url, who, stop, q)))?;
        Ok(Self { quit })
    }
}

impl Drop for Heartbeats {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::SeqCst);
    }
}

async fn beat(url: String, who: HeartbeatRequest, stop: Arc<AtomicBool>, quit: Arc<AtomicBool>) {
    let mut client: Option<MembersClient<tonic::transport::Channel>> = None;
    let mut warned = false;
    while !quit.load(Ordering::SeqCst) {
        if client.is_none() {
            client = match tonic::transport::Endpoint::from_shared(url.clone()) {
                Ok(e) => e.connect_timeout(EVERY).timeout(EVERY * 2).connect().await.ok().map(MembersClient::new),
                Err(e) => {
                    tracing::error!(%url, error = %e, "not a coordinator URL; no heartbeats");
                    return;
                }
            };
        }
        let sent = match client.as_mut() {
            Some(c) => c.heartbeat(who.clone()).await,
            None => Err(tonic::Status::unavailable(format!("cannot reach {url}"))),
        };
        match sent {
            Ok(reply) => {
                warned = false;
                if reply.into_inner().stop {
                    tracing::warn!("the coordinator does not know this process any more; stopping");
                    stop.store(true, Ordering::SeqCst);
                }
            }
            Err(e) => {
                if !warned {
                    tracing::warn!(%url, error = %e, "heartbeat failed; retrying every second");
                    warned = true;
                }
                client = None;
            }
        }
        tokio::time::sleep(EVERY).await;
    }
}
