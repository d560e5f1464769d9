//! What a learner or actor process says to the coordinator that launched it: it registers
//! and gets its assignment, then sends a heartbeat every second, which tells the coordinator
//! it is alive (and, after a coordinator restart, who it is) and carries back the
//! coordinator's "stop" for a process no live run knows any more.

use crate::auth;
use crate::v1::members_client::MembersClient;
use crate::v1::{Assignment, HeartbeatRequest, LearnerProgress, RegisterRequest};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const EVERY: Duration = Duration::from_secs(1);

/// The environment variable a coordinator hands each process it launches its secret in (not
/// an argument: `/proc/PID/cmdline` is readable by every user, `environ` only by its owner).
pub const TOKEN_ENV: &str = "STRATA_MEMBER_TOKEN";

/// This process's secret, as its coordinator handed it over (empty when it gave none).
pub fn token_from_env() -> String {
    std::env::var(TOKEN_ENV).unwrap_or_default()
}

#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    #[error("no coordinator at {url} within {waited:?}: {last}")]
    Unreachable {
        url: String,
        waited: Duration,
        last: String,
    },
    #[error("the coordinator at {url} refused the registration: {message}")]
    Refused { url: String, message: String },
    #[error("stopped before the registration was done")]
    Stopped,
    #[error("async runtime: {0}")]
    Runtime(#[from] std::io::Error),
}

/// A client of the coordinator at `url`: INVALID_ARGUMENT for a malformed URL, UNAVAILABLE
/// when it cannot be reached within a second.
pub async fn connect(url: &str) -> Result<MembersClient<auth::Channel>, tonic::Status> {
    Ok(MembersClient::new(channel(url).await?))
}

/// A channel to the coordinator at `url`, with the cluster token and TLS settings this
/// process was started with ([`auth::ClientAuth::from_env`]).
pub(crate) async fn channel(url: &str) -> Result<auth::Channel, tonic::Status> {
    let auth =
        auth::ClientAuth::from_env().map_err(|e| tonic::Status::invalid_argument(e.to_string()))?;
    auth.connect(url, EVERY).await
}

/// Register `who` with the coordinator at `url` and return the assignment; retried for up
/// to `patience` while the coordinator cannot be reached or does not answer within 2 s (it
/// may be restarting or busy). Gives up as soon as `stop` is set.
pub fn register(
    url: &str,
    who: &RegisterRequest,
    patience: Duration,
    stop: &AtomicBool,
) -> Result<Assignment, RegisterError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let start = Instant::now();
        loop {
            if stop.load(Ordering::SeqCst) {
                return Err(RegisterError::Stopped);
            }
            let attempt = async {
                connect(url)
                    .await?
                    .register(who.clone())
                    .await
                    .map(|r| r.into_inner())
            };
            let answer = tokio::time::timeout(EVERY * 2, attempt)
                .await
                .unwrap_or_else(|_| Err(tonic::Status::unavailable("no answer within 2 s")));
            match answer {
                Ok(assignment) => return Ok(assignment),
                Err(s) if s.code() == tonic::Code::Unavailable && start.elapsed() < patience => {
                    tokio::time::sleep(EVERY / 4).await
                }
                Err(s) if s.code() == tonic::Code::Unavailable => {
                    return Err(RegisterError::Unreachable {
                        url: url.into(),
                        waited: start.elapsed(),
                        last: s.message().into(),
                    });
                }
                Err(s) => {
                    return Err(RegisterError::Refused {
                        url: url.into(),
                        message: s.message().into(),
                    });
                }
            }
        }
    })
}

/// Where an actor's learner takes transitions, as the coordinator last said.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LearnerEndpoint {
    /// Its gRPC transitions address.
    pub url: String,
    /// Its shared-memory domain ([`HeartbeatRequest::shm_domain`]).
    pub shm_domain: String,
}

/// What the heartbeat thread shares with the process.
#[derive(Default)]
struct Shared {
    /// Who beats, and what it says of itself besides its progress.
    who: Mutex<HeartbeatRequest>,
    /// From the latest reply: the learner's endpoint, once known.
    learner: Mutex<Option<LearnerEndpoint>>,
    /// The latest progress and its generation (how many reports so far).
    progress: Mutex<(Option<LearnerProgress>, u64)>,
    /// The generation the coordinator has acknowledged.
    acked: AtomicU64,
    wake: tokio::sync::Notify,
    quit: AtomicBool,
}

/// Sends heartbeats from a background thread until dropped. A coordinator that is down or
/// restarting costs nothing but a warning: the process carries on and keeps trying.
pub struct Heartbeats {
    shared: Arc<Shared>,
}

impl Heartbeats {
    /// Start beating to `url` as `who`; `stop` is set when the coordinator says to stop.
    pub fn start(
        url: String,
        who: HeartbeatRequest,
        stop: Arc<AtomicBool>,
    ) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            who: Mutex::new(who),
            ..Shared::default()
        });
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let s = shared.clone();
        std::thread::Builder::new()
            .name("heartbeat".into())
            .spawn(move || runtime.block_on(beat(url, stop, s)))?;
        Ok(Self { shared })
    }

    /// Carry `progress` from now on, and send it at once.
    pub fn report(&self, progress: LearnerProgress) {
        let mut p = self
            .shared
            .progress
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        *p = (Some(progress), p.1 + 1);
        self.shared.wake.notify_one();
    }

    /// Change what every heartbeat from now on says of this process (its transport, the
    /// learner's endpoint), and send it at once.
    pub fn describe(&self, f: impl FnOnce(&mut HeartbeatRequest)) {
        f(&mut self.shared.who.lock().unwrap_or_else(|e| e.into_inner()));
        self.shared.wake.notify_one();
    }

    /// The learner's endpoint, once the coordinator has named it.
    pub fn learner(&self) -> Option<LearnerEndpoint> {
        self.shared
            .learner
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Wait until the coordinator has acknowledged the last report; false after `limit`.
    pub fn flush(&self, limit: Duration) -> bool {
        let wanted = self
            .shared
            .progress
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .1;
        let start = Instant::now();
        while self.shared.acked.load(Ordering::SeqCst) < wanted {
            if start.elapsed() > limit {
                return false;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        true
    }
}

impl Drop for Heartbeats {
    fn drop(&mut self) {
        self.shared.quit.store(true, Ordering::SeqCst);
        self.shared.wake.notify_one();
    }
}

async fn beat(url: String, stop: Arc<AtomicBool>, shared: Arc<Shared>) {
    let mut client: Option<MembersClient<auth::Channel>> = None;
    let mut warned = false;
    while !shared.quit.load(Ordering::SeqCst) {
        if client.is_none() {
            client = match connect(&url).await {
                Ok(c) => Some(c),
                Err(e) if e.code() == tonic::Code::InvalidArgument => {
                    tracing::error!(%url, error = %e, "not a coordinator URL; no heartbeats");
                    return;
                }
                Err(_) => None,
            };
        }
        let mut who = shared.who.lock().unwrap_or_else(|e| e.into_inner()).clone();
        let generation = {
            let p = shared.progress.lock().unwrap_or_else(|e| e.into_inner());
            who.progress = p.0.clone();
            p.1
        };
        let sent = match client.as_mut() {
            // A coordinator that does not answer within two beats counts as away.
            Some(c) => tokio::time::timeout(EVERY * 2, c.heartbeat(who.clone()))
                .await
                .unwrap_or_else(|_| {
                    Err(tonic::Status::unavailable(format!(
                        "{url}: no answer within 2 s"
                    )))
                }),
            None => Err(tonic::Status::unavailable(format!("cannot reach {url}"))),
        };
        match sent {
            Ok(reply) => {
                warned = false;
                shared.acked.fetch_max(generation, Ordering::SeqCst);
                let reply = reply.into_inner();
                if !reply.learner_transitions_url.is_empty() {
                    *shared.learner.lock().unwrap_or_else(|e| e.into_inner()) =
                        Some(LearnerEndpoint {
                            url: reply.learner_transitions_url,
                            shm_domain: reply.learner_shm_domain,
                        });
                }
                if reply.stop {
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
        // A new report is sent at once; otherwise once a second.
        let _ = tokio::time::timeout(EVERY, shared.wake.notified()).await;
    }
}
