//! Transitions and policy weights over gRPC, for actors that cannot reach their learner's
//! shared memory (another host, a container without its `/dev/shm`): one bidirectional
//! `Transitions.Stream` per actor process, served by the learner ([`GrpcInbox`]).
//!
//! Batches travel as [`crate::wire`] blocks and meet the same validation, sequence and
//! duplicate checks as shared-memory ones ([`crate::intake`]). Backpressure is credit-based,
//! as the shared-memory buffer is: the learner grants `buffer_batches` credits when a stream
//! opens and one more for every batch it takes, an actor sends only with a credit in hand and
//! waits for one at most `send_timeout` (then the batch is lost and the learner sees the gap).
//! Weights go the other way: only the newest matters, so each stream gets the newest policy
//! when it opens and whenever a new one is published. An actor whose stream breaks (its
//! learner restarted) reconnects and starts again with fresh credits.

use crate::intake::Inbox;
use crate::shm::{ShmConfig, decode_weights, serialise_weights};
use crate::wire::{BatchHeader, block_payload};
use crate::{
    Peer, TransitionBatch, TransitionSink, TransportError, Weights, WeightsSink, WeightsSource,
};
use candle_core::Tensor;
use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use strata_core::checksum::fnv1a;
use strata_proto::auth::{self, ClientAuth, Token};
use strata_proto::v1::{self, actor_message, learner_message};
use tokio::sync::mpsc;
use tokio_stream::wrappers::{ReceiverStream, UnboundedReceiverStream};
use tonic::{Request, Response, Status, Streaming};

/// The largest message either end accepts (a batch of 1024 MuJoCo transitions is ~0.5 MB).
const MAX_MESSAGE: usize = 64 << 20;

fn channel_error(what: &'static str) -> impl FnOnce(String) -> TransportError {
    move |cause| TransportError::Channel {
        what,
        cause: cause.into(),
    }
}

/// Lock, carrying on after a panic elsewhere (every change is made whole under the lock).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// One actor slot at the learner: what arrived, and the credit line of the stream on it.
#[derive(Default)]
struct Slot {
    queue: VecDeque<(BatchHeader, Vec<f32>)>,
    /// (stream number, its credit sender) of the stream that holds the slot.
    stream: Option<(u64, mpsc::UnboundedSender<u32>)>,
}

struct Shared {
    run: u64,
    layer: u32,
    buffer: usize,
    slots: Vec<Mutex<Slot>>,
    weights: tokio::sync::watch::Sender<Option<Arc<v1::PolicyWeights>>>,
    streams: AtomicU64,
}

/// The learner's gRPC [`Inbox`] and [`WeightsSink`]: a `Transitions` server on a thread of
/// its own, stopped when dropped.
pub struct GrpcInbox {
    shared: Arc<Shared>,
    addr: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl GrpcInbox {
    /// Serve the streams of the layer `config` names on `listen` (port 0 picks one), every
    /// RPC requiring `token` when there is one.
    pub fn serve(
        config: &ShmConfig,
        listen: SocketAddr,
        token: Option<Token>,
    ) -> Result<Self, TransportError> {
        let listener = std::net::TcpListener::bind(listen)
            .and_then(|l| l.set_nonblocking(true).map(|()| l))
            .map_err(|e| channel_error("gRPC transitions listener")(format!("{listen}: {e}")))?;
        let addr = listener
            .local_addr()
            .map_err(|e| channel_error("gRPC transitions listener")(e.to_string()))?;
        let (weights, _) = tokio::sync::watch::channel(None);
        let shared = Arc::new(Shared {
            run: config.run,
            layer: config.layer,
            buffer: config.buffer_batches,
            slots: (0..config.max_actors).map(|_| Mutex::default()).collect(),
            weights,
            streams: AtomicU64::new(0),
        });
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| channel_error("gRPC runtime")(e.to_string()))?;
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let service = v1::transitions_server::TransitionsServer::new(Service {
            shared: shared.clone(),
        })
        .max_decoding_message_size(MAX_MESSAGE);
        let thread = std::thread::Builder::new()
            .name("grpc-transitions".into())
            .spawn(move || {
                runtime.block_on(async move {
                    let listener = match tokio::net::TcpListener::from_std(listener) {
                        Ok(l) => l,
                        Err(e) => {
                            tracing::error!(error = %e, "gRPC transitions listener");
                            return;
                        }
                    };
                    let incoming = tokio_stream::StreamExt::map(
                        tokio_stream::wrappers::TcpListenerStream::new(listener),
                        |s| s.and_then(|s| s.set_nodelay(true).map(|()| s)),
                    );
                    let server = tonic::transport::Server::builder()
                        .layer(tonic::service::InterceptorLayer::new(auth::RequireToken(
                            token,
                        )))
                        .add_service(service)
                        .serve_with_incoming(incoming);
                    // Not a graceful shutdown: the learner is going, its streams go with it
                    // (the runtime's end drops them), and the actors reconnect elsewhere.
                    tokio::select! {
                        served = server => if let Err(e) = served {
                            tracing::error!(error = %e, "gRPC transitions server");
                        },
                        _ = stopped => {}
                    }
                })
            })
            .map_err(|e| channel_error("gRPC transitions thread")(e.to_string()))?;
        tracing::info!(%addr, "gRPC transitions served");
        Ok(Self {
            shared,
            addr,
            stop: Some(stop),
            thread: Some(thread),
        })
    }

    /// Where it listens.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// What publishes weights to its streams, apart from the inbox (which an
    /// [`crate::intake::Intake`] owns).
    pub fn publisher(&self) -> GrpcPublisher {
        GrpcPublisher {
            shared: self.shared.clone(),
        }
    }
}

/// Publishes the learner's policy to every gRPC stream of a [`GrpcInbox`].
pub struct GrpcPublisher {
    shared: Arc<Shared>,
}

impl GrpcPublisher {
    /// Hand `bytes` (safetensors, policy version `version`) to every stream, now and to the
    /// streams that open later.
    pub fn publish_bytes(&self, version: u64, bytes: Vec<u8>) {
        let weights = v1::PolicyWeights {
            version,
            checksum: fnv1a(&bytes),
            safetensors: bytes,
        };
        self.shared.weights.send_replace(Some(Arc::new(weights)));
    }
}

impl Drop for GrpcInbox {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Inbox for GrpcInbox {
    fn receive(
        &mut self,
        slot: u32,
        take: &mut dyn FnMut(&BatchHeader, &[f32]),
    ) -> Result<bool, TransportError> {
        let Some(s) = self.shared.slots.get(slot as usize) else {
            return Ok(false);
        };
        let (batch, credit) = {
            let mut s = lock(s);
            (
                s.queue.pop_front(),
                s.stream.as_ref().map(|(_, c)| c.clone()),
            )
        };
        let Some((header, payload)) = batch else {
            return Ok(false);
        };
        if let Some(credit) = credit {
            // A stream that just ended needs no more credit.
            let _ = credit.send(1);
        }
        take(&header, &payload);
        Ok(true)
    }

    fn transport(&self) -> &'static str {
        "grpc"
    }
}

impl WeightsSink for GrpcPublisher {
    fn publish(
        &mut self,
        version: u64,
        weights: &[(String, Tensor)],
    ) -> Result<(), TransportError> {
        self.publish_bytes(version, serialise_weights(weights)?);
        Ok(())
    }
}

struct Service {
    shared: Arc<Shared>,
}

type Downlink = ReceiverStream<Result<v1::LearnerMessage, Status>>;

fn credit(n: u32) -> v1::LearnerMessage {
    v1::LearnerMessage {
        kind: Some(learner_message::Kind::Credit(n)),
    }
}

#[tonic::async_trait]
impl v1::transitions_server::Transitions for Service {
    type StreamStream = Downlink;

    async fn stream(
        &self,
        request: Request<Streaming<v1::ActorMessage>>,
    ) -> Result<Response<Downlink>, Status> {
        let mut incoming = request.into_inner();
        let hello = match incoming.message().await? {
            Some(v1::ActorMessage {
                kind: Some(actor_message::Kind::Hello(h)),
            }) => h,
            _ => return Err(Status::invalid_argument("a stream opens with a hello")),
        };
        let shared = self.shared.clone();
        if (hello.run, hello.layer) != (shared.run, shared.layer) {
            return Err(Status::failed_precondition(format!(
                "run {} layer {} is not this learner's (run {} layer {})",
                hello.run, hello.layer, shared.run, shared.layer
            )));
        }
        let Some(slot) = shared.slots.get(hello.actor as usize) else {
            return Err(Status::invalid_argument(format!(
                "actor {} is past the {} slots",
                hello.actor,
                shared.slots.len()
            )));
        };
        let number = shared.streams.fetch_add(1, Ordering::Relaxed);
        let (credits, mut credit_rx) = mpsc::unbounded_channel();
        // A replacement takes the slot over; what its predecessor sent stays queued.
        lock(slot).stream = Some((number, credits.clone()));
        let _ = credits.send(shared.buffer as u32);
        drop(credits);
        tracing::info!(
            actor = hello.actor,
            incarnation = hello.incarnation,
            "gRPC actor stream opens"
        );
        let (out, out_rx) = mpsc::channel(16);
        // Down: credits, coalesced, and the newest weights.
        let mut weights = shared.weights.subscribe();
        weights.mark_changed();
        let down = out.clone();
        tokio::spawn(async move {
            loop {
                let message = tokio::select! {
                    granted = credit_rx.recv() => match granted {
                        Some(mut n) => {
                            while let Ok(more) = credit_rx.try_recv() {
                                n += more;
                            }
                            credit(n)
                        }
                        None => return,
                    },
                    changed = weights.changed() => {
                        if changed.is_err() {
                            return;
                        }
                        let newest = weights.borrow_and_update().clone();
                        match newest {
                            Some(w) => v1::LearnerMessage {
                                kind: Some(learner_message::Kind::Weights((*w).clone())),
                            },
                            None => continue,
                        }
                    }
                };
                if down.send(Ok(message)).await.is_err() {
                    return;
                }
            }
        });
        // Up: batches, into the slot's queue, never past what was ever granted.
        let limit = 2 * shared.buffer.max(1);
        let actor = hello.actor;
        tokio::spawn(async move {
            let slot = &shared.slots[actor as usize];
            loop {
                let block = match incoming.message().await {
                    Ok(Some(v1::ActorMessage {
                        kind: Some(actor_message::Kind::Block(b)),
                    })) => b,
                    Ok(Some(_)) => {
                        let _ = out
                            .send(Err(Status::invalid_argument("only one hello per stream")))
                            .await;
                        break;
                    }
                    Ok(None) | Err(_) => break,
                };
                let header = BatchHeader::from(&block);
                let payload = block_payload(&block);
                let overrun = {
                    let mut s = lock(slot);
                    let overrun = s.queue.len() >= limit;
                    if !overrun {
                        s.queue.push_back((header, payload));
                    }
                    overrun
                };
                if overrun {
                    let _ = out
                        .send(Err(Status::resource_exhausted(
                            "batches sent past the credit granted",
                        )))
                        .await;
                    break;
                }
            }
            let mut s = lock(slot);
            if s.stream.as_ref().is_some_and(|(n, _)| *n == number) {
                s.stream = None;
            }
            tracing::info!(actor, "gRPC actor stream ends");
        });
        Ok(Response::new(ReceiverStream::new(out_rx)))
    }
}

/// What the actor's two ends share with the connection thread.
#[derive(Default)]
struct LinkState {
    /// The open stream's sender; None while not connected.
    out: Option<mpsc::UnboundedSender<v1::ActorMessage>>,
    credits: u64,
    /// The newest weights not yet read: (version, safetensors bytes).
    weights: Option<(u64, Vec<u8>)>,
    /// Weights refused for a bad checksum.
    rejected: u64,
    quit: bool,
}

struct Link {
    state: Mutex<LinkState>,
    changed: Condvar,
}

impl Link {
    fn update(&self, f: impl FnOnce(&mut LinkState)) {
        f(&mut lock(&self.state));
        self.changed.notify_all();
    }
}

/// The actor's end of a gRPC stream: a [`TransitionSink`] ([`GrpcSink`]) and a
/// [`WeightsSource`] ([`GrpcWeights`]) over one connection, which a thread keeps open.
pub struct GrpcSink {
    link: Arc<Link>,
    header: BatchHeader,
    max_batch: usize,
    send_timeout: Duration,
    abort: Arc<AtomicBool>,
    /// Hears the connection thread end.
    ended: std::sync::mpsc::Receiver<()>,
}

/// How long dropping a sink waits for what it sent to go out.
const FLUSH: Duration = Duration::from_secs(5);

pub struct GrpcWeights {
    link: Arc<Link>,
}

/// Connect actor slot `actor` of the layer `config` names to the learner at `url`, as
/// [`crate::shm::TransitionPublisher::new`] does over shared memory (`incarnation`, `dims`
/// and `abort` mean the same). The cluster token and TLS settings come from the environment
/// ([`ClientAuth::from_env`]).
pub fn connect(
    url: &str,
    config: &ShmConfig,
    actor: u32,
    incarnation: u64,
    dims: (usize, usize, usize, usize),
    abort: Arc<AtomicBool>,
) -> Result<(GrpcSink, GrpcWeights), TransportError> {
    let auth = ClientAuth::from_env().map_err(|e| channel_error("gRPC client")(e.to_string()))?;
    let link = Arc::new(Link {
        state: Mutex::default(),
        changed: Condvar::new(),
    });
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| channel_error("gRPC runtime")(e.to_string()))?;
    let hello = v1::StreamHello {
        run: config.run,
        layer: config.layer,
        actor,
        incarnation,
    };
    let (l, url) = (link.clone(), url.to_string());
    let (done, ended) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("grpc-link".into())
        .spawn(move || {
            runtime.block_on(keep_connected(url, auth, hello, l));
            let _ = done.send(());
        })
        .map_err(|e| channel_error("gRPC link thread")(e.to_string()))?;
    let header = BatchHeader {
        actor,
        incarnation,
        ..config.expected(dims)
    };
    Ok((
        GrpcSink {
            link: link.clone(),
            header,
            max_batch: config.max_batch,
            send_timeout: config.send_timeout,
            abort,
            ended,
        },
        GrpcWeights { link },
    ))
}

/// Keep a stream to the learner open until told to quit: reconnect whenever it breaks.
async fn keep_connected(url: String, auth: ClientAuth, hello: v1::StreamHello, link: Arc<Link>) {
    let mut warned = false;
    while !lock(&link.state).quit {
        match stream_once(&url, &auth, &hello, &link).await {
            Ok(()) => warned = false,
            Err(e) if !warned => {
                tracing::warn!(%url, error = %e, "gRPC stream to the learner; retrying");
                warned = true;
            }
            Err(_) => {}
        }
        link.update(|s| {
            s.out = None;
            s.credits = 0;
        });
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// One stream, from its hello to its end.
async fn stream_once(
    url: &str,
    auth: &ClientAuth,
    hello: &v1::StreamHello,
    link: &Link,
) -> Result<(), Status> {
    let channel = auth.connect(url, Duration::from_secs(2)).await?;
    let mut client = v1::transitions_client::TransitionsClient::new(channel)
        .max_decoding_message_size(MAX_MESSAGE)
        .max_encoding_message_size(MAX_MESSAGE);
    let (out, rx) = mpsc::unbounded_channel();
    let _ = out.send(v1::ActorMessage {
        kind: Some(actor_message::Kind::Hello(*hello)),
    });
    let mut down = client
        .stream(UnboundedReceiverStream::new(rx))
        .await?
        .into_inner();
    link.update(|s| s.out = Some(out));
    while let Some(message) = down.message().await? {
        match message.kind {
            Some(learner_message::Kind::Credit(n)) => link.update(|s| s.credits += n as u64),
            Some(learner_message::Kind::Weights(w)) => link.update(|s| {
                if fnv1a(&w.safetensors) == w.checksum {
                    s.weights = Some((w.version, w.safetensors));
                } else {
                    s.rejected += 1;
                    tracing::warn!(version = w.version, "weights refused: checksum mismatch");
                }
            }),
            None => {}
        }
    }
    // The actor dropped its end: the stream ended once the learner had every batch sent.
    Ok(())
}

impl GrpcSink {
    /// Wait until `ready` holds of the link, at most the send timeout. False on timeout.
    fn wait(&self, ready: impl Fn(&LinkState) -> bool) -> Result<bool, TransportError> {
        let start = Instant::now();
        let mut state = lock(&self.link.state);
        while !ready(&state) {
            if self.abort.load(Ordering::Relaxed) {
                return Err(TransportError::Aborted(Peer::Learner));
            }
            let left = self.send_timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Ok(false);
            }
            let step = left.min(Duration::from_millis(50));
            state = self
                .link
                .changed
                .wait_timeout(state, step)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        Ok(true)
    }
}

impl TransitionSink for GrpcSink {
    /// As over shared memory: no learner within the send timeout is `NoPeer` (no sequence
    /// number used); no credit within it is `Undelivered` (the learner sees the gap).
    fn send(&mut self, batch: &TransitionBatch) -> Result<(), TransportError> {
        if batch.len() > self.max_batch {
            return Err(TransportError::TooLarge {
                count: batch.len(),
                max: self.max_batch,
            });
        }
        let waited = self.send_timeout;
        if !self.wait(|s| s.out.is_some())? {
            return Err(TransportError::NoPeer {
                peer: Peer::Learner,
                waited,
            });
        }
        let header = self.header;
        self.header.sequence += 1;
        let undelivered = TransportError::Undelivered {
            peer: Peer::Learner,
            waited,
        };
        if !self.wait(|s| s.out.is_some() && s.credits > 0)? {
            return Err(undelivered);
        }
        let block = header.to_block(batch);
        let mut state = lock(&self.link.state);
        state.credits -= 1;
        let sent = state.out.as_ref().is_some_and(|out| {
            out.send(v1::ActorMessage {
                kind: Some(actor_message::Kind::Block(block)),
            })
            .is_ok()
        });
        if sent { Ok(()) } else { Err(undelivered) }
    }
}

impl Drop for GrpcSink {
    /// Ends the stream once what was sent has gone out, and waits for that up to [`FLUSH`]
    /// (a learner that does not answer must not hold the actor up for longer).
    fn drop(&mut self) {
        self.link.update(|s| {
            s.quit = true;
            s.out = None;
        });
        let _ = self.ended.recv_timeout(FLUSH);
    }
}

impl GrpcWeights {
    /// Weights samples refused for a bad checksum.
    pub fn rejected(&self) -> u64 {
        lock(&self.link.state).rejected
    }
}

impl WeightsSource for GrpcWeights {
    fn latest(&mut self) -> Result<Option<(u64, Weights)>, TransportError> {
        let newest = lock(&self.link.state).weights.take();
        newest
            .map(|(version, bytes)| Ok((version, decode_weights(&bytes)?)))
            .transpose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::TransitionSource;
    use crate::intake::Intake;
    use crate::shm::{ShmInbox, TransitionPublisher};

    fn config(test: u64) -> ShmConfig {
        let run = (std::process::id() as u64) << 16 | 0x100 | test;
        ShmConfig {
            max_actors: 4,
            buffer_batches: 4,
            max_batch: 64,
            send_timeout: Duration::from_millis(300),
            receive_timeout: Duration::from_millis(2000),
            ..ShmConfig::new(run, 1)
        }
    }

    const DIMS: (usize, usize, usize, usize) = (2, 1, 1, 1);

    fn batch(n: usize, first: usize) -> TransitionBatch {
        let mut b = TransitionBatch::new(2, 1, 1, 1);
        for i in first..first + n {
            let v = i as f32;
            b.push(
                &[v, -v],
                &[0.5],
                &[0.1],
                &[v + 1.0, -v],
                [&[v], &[v + 1.0]],
                1 + i % 3,
            );
        }
        b
    }

    fn serve(c: &ShmConfig) -> (GrpcInbox, String) {
        let inbox = GrpcInbox::serve(c, "127.0.0.1:0".parse().unwrap(), None).unwrap();
        let url = format!("http://{}", inbox.local_addr());
        (inbox, url)
    }

    fn intake(c: &ShmConfig, inboxes: Vec<Box<dyn Inbox>>) -> Intake {
        Intake::new(
            c.expected(DIMS),
            c.max_actors,
            c.max_batch,
            c.receive_timeout,
            inboxes,
        )
    }

    #[test]
    fn batches_arrive_in_order_and_an_actor_without_credit_waits_then_loses_the_batch() {
        // Time enough for the first batches' credit on a loaded machine: only the send past
        // the buffer is meant to time out.
        let c = ShmConfig {
            send_timeout: Duration::from_secs(2),
            ..config(1)
        };
        let (inbox, url) = serve(&c);
        let stop = Arc::new(AtomicBool::new(false));
        let (mut actor, _) = connect(&url, &c, 2, 9, DIMS, stop).unwrap();
        // The learner reads nothing yet: the buffer's worth goes out, the next send waits
        // its timeout and fails.
        for k in 0..c.buffer_batches {
            actor.send(&batch(3, 3 * k)).unwrap();
        }
        let start = Instant::now();
        assert!(matches!(
            actor.send(&batch(3, 100)),
            Err(TransportError::Undelivered { .. })
        ));
        assert!(start.elapsed() >= c.send_timeout);
        let mut learner = intake(&c, vec![Box::new(inbox)]);
        let got = learner.next_transitions(3 * c.buffer_batches).unwrap();
        let mut expected = TransitionBatch::new(2, 1, 1, 1);
        for k in 0..c.buffer_batches {
            expected.append(&batch(3, 3 * k));
        }
        assert_eq!(got, expected);
        // Taking them granted new credit: the next batch goes, after the lost one's gap.
        actor.send(&batch(3, 200)).unwrap();
        assert_eq!(
            learner.next_transitions(3).unwrap().obs[..2],
            [200.0, -200.0]
        );
        let s = learner.stats();
        assert_eq!((s.batches, s.gaps, s.rejected), (5, 1, 0), "{s:?}");
        assert_eq!(learner.batches_by_transport()[2], [0, 5]);
        assert!(matches!(
            actor.send(&batch(65, 0)),
            Err(TransportError::TooLarge { .. })
        ));
    }

    #[test]
    fn no_learner_is_no_peer_and_a_foreign_stream_is_refused() {
        let c = config(2);
        let stop = Arc::new(AtomicBool::new(false));
        // Nothing listens there.
        let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("http://{}", free.local_addr().unwrap());
        drop(free);
        let (mut alone, _) = connect(&url, &c, 0, 1, DIMS, stop.clone()).unwrap();
        assert!(matches!(
            alone.send(&batch(2, 0)),
            Err(TransportError::NoPeer { .. })
        ));
        // A learner of another layer refuses the stream: the actor never gets through.
        let (_inbox, url) = serve(&ShmConfig {
            layer: 2,
            ..c.clone()
        });
        let (mut wrong, _) = connect(&url, &c, 0, 1, DIMS, stop).unwrap();
        assert!(matches!(
            wrong.send(&batch(2, 0)),
            Err(TransportError::NoPeer { .. })
        ));
    }

    #[test]
    fn every_stream_gets_the_newest_weights_and_late_ones_too() {
        let c = config(3);
        let (inbox, url) = serve(&c);
        let mut inbox = inbox.publisher();
        let w = |v: f32| {
            vec![(
                "actor.fc1.weight".to_string(),
                Tensor::new(&[[v, 2.0 * v]], &candle_core::Device::Cpu).unwrap(),
            )]
        };
        inbox.publish(1, &w(1.0)).unwrap();
        inbox.publish(2, &w(3.0)).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let (_sink, mut weights) = connect(&url, &c, 1, 1, DIMS, stop).unwrap();
        let newest = |weights: &mut GrpcWeights| {
            let start = Instant::now();
            loop {
                if let Some(got) = weights.latest().unwrap() {
                    return got;
                }
                assert!(start.elapsed() < Duration::from_secs(5), "no weights");
                std::thread::sleep(Duration::from_millis(5));
            }
        };
        let (version, got) = newest(&mut weights);
        assert_eq!(version, 2);
        assert_eq!(got[0].1.to_vec2::<f32>().unwrap(), vec![vec![3.0, 6.0]]);
        inbox.publish(3, &w(5.0)).unwrap();
        assert_eq!(newest(&mut weights).0, 3);
        assert!(weights.latest().unwrap().is_none());
        assert_eq!(weights.rejected(), 0);
    }

    #[test]
    fn actors_on_both_transports_get_their_share_when_the_learner_is_the_bottleneck() {
        // Two actors over shared memory and two over gRPC, every queue full when the learner
        // takes.
        let c = config(4);
        let (inbox, url) = serve(&c);
        let grpc = inbox.shared.clone();
        let mut learner = intake(
            &c,
            vec![Box::new(ShmInbox::new(&c).unwrap()), Box::new(inbox)],
        );
        let stop = Arc::new(AtomicBool::new(false));
        let mut actors: Vec<Box<dyn TransitionSink>> = (0..4u32)
            .map(|a| -> Box<dyn TransitionSink> {
                if a < 2 {
                    Box::new(TransitionPublisher::new(&c, a, 1, DIMS, stop.clone()).unwrap())
                } else {
                    Box::new(connect(&url, &c, a, 1, DIMS, stop.clone()).unwrap().0)
                }
            })
            .collect();
        for actor in &mut actors {
            for k in 0..c.buffer_batches {
                actor.send(&batch(10, 10 * k)).unwrap();
            }
        }
        // A gRPC batch is sent once it is on the stream: wait until the server has queued
        // every one.
        let start = Instant::now();
        while (2..4).any(|slot| lock(&grpc.slots[slot]).queue.len() < c.buffer_batches) {
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "gRPC batches never arrived"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        learner.assert_serves_in_turn(4, 8, 20);
        assert_eq!(learner.batches_by_actor(), [4, 4, 4, 4]);
        let by = learner.batches_by_transport();
        assert!(by[0][1] == 0 && by[3][0] == 0, "{by:?}");
    }
}
