//! Transitions and policy weights over iceoryx2 shared memory, between the actor processes
//! and the learner of one run layer on one host.
//!
//! Each actor slot has a transition service of its own, and the learner takes from them in
//! turn: one service for all would hand the learner every batch of its first publisher
//! before any of the second's (iceoryx2 walks publishers in storage order), starving the
//! rest behind backpressure. iceoryx2's defaults are changed on purpose: a slot's service
//! admits 2 publishers (the actor and, while the dead one is cleaned up, its replacement),
//! the learner's subscriber holds `buffer_batches` batches of each (default 2) and never
//! overwrites one (safe overflow off, default on). A full learner makes actors wait
//! (backpressure, the rate limiter's "actors block when the learner is behind"), but only
//! for `send_timeout`, so a SIGKILLed learner cannot hang them. Weights are the opposite:
//! only the newest matters, so that service overwrites and keeps a history of one for actors
//! that join late.

use crate::intake::{Inbox, Intake};
use crate::wire::{BatchHeader, WeightsHeader};
use crate::{
    Peer, TransitionBatch, TransitionSink, TransportError, Weights, WeightsSink, WeightsSource,
};
use candle_core::Tensor;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSub;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use strata_core::checksum::fnv1a;

type Ipc = ipc::Service;
type TransitionService = PubSub<Ipc, [f32], BatchHeader>;
type TransitionPort = iceoryx2::port::subscriber::Subscriber<Ipc, [f32], BatchHeader>;

/// An iceoryx2 error, as iceoryx2 describes it.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2: {0}")]
struct Iceoryx(String);

fn ice<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> TransportError {
    move |e| TransportError::Channel {
        what,
        cause: Box::new(Iceoryx(format!("{e:?}"))),
    }
}

/// Where one run layer's streams live and how they are sized. Every process of the layer
/// must use the same values.
#[derive(Clone, Debug, PartialEq)]
pub struct ShmConfig {
    pub run: u64,
    pub layer: u32,
    /// Actor slots (ids `0..max_actors`), each with a transition service of its own.
    pub max_actors: usize,
    /// Batches the learner's subscriber holds before actors wait.
    pub buffer_batches: usize,
    /// The largest batch an actor sends, in transitions.
    pub max_batch: usize,
    /// How long an actor waits for a learner (absent or full) before the send fails.
    pub send_timeout: Duration,
    /// How long the learner waits for transitions before it gives up.
    pub receive_timeout: Duration,
    /// `collect.lockstep_actors` (0: not in lockstep).
    pub lockstep_actors: usize,
}

impl ShmConfig {
    pub fn new(run: u64, layer: u32) -> Self {
        Self {
            run,
            layer,
            max_actors: 16,
            buffer_batches: 16,
            max_batch: 1024,
            send_timeout: Duration::from_secs(10),
            receive_timeout: Duration::from_secs(30),
            lockstep_actors: 0,
        }
    }

    /// The streams of one layer of a run: batches of `collect.actor_batch`, and room in the
    /// learner's buffer for one epoch's worth, which bounds the policy lag to about an epoch.
    pub fn for_run(config: &strata_core::Config, run: u64, layer: u32, max_actors: usize) -> Self {
        let batch = config.collect.actor_batch;
        Self {
            max_actors,
            max_batch: batch,
            buffer_batches: config.collect.steps_per_epoch.div_ceil(batch).max(2),
            lockstep_actors: config.collect.lockstep_actors,
            ..Self::new(run, layer)
        }
    }

    /// What the learner expects of every batch: this layer's run, layer and the widths
    /// `dims` (obs, skill, action, disc).
    pub fn expected(&self, dims: (usize, usize, usize, usize)) -> BatchHeader {
        BatchHeader {
            run: self.run,
            layer: self.layer,
            obs_dim: dims.0 as u32,
            skill_dim: dims.1 as u32,
            action_dim: dims.2 as u32,
            disc_dim: dims.3 as u32,
            ..Default::default()
        }
    }

    fn service_name(&self, stream: &str) -> Result<ServiceName, TransportError> {
        format!("strata/run-{}/layer-{}/{stream}", self.run, self.layer)
            .as_str()
            .try_into()
            .map_err(ice("service name"))
    }

    fn node(&self, role: &str) -> Result<Node<Ipc>, TransportError> {
        let name: NodeName = format!("strata-{role}-{}", std::process::id())
            .as_str()
            .try_into()
            .map_err(ice("node name"))?;
        // Ctrl-C and SIGTERM belong to the process, not to iceoryx2; and its built-in config
        // (no config file is looked for) is what the sizes above assume.
        NodeBuilder::new()
            .name(&name)
            .config(&Config::default())
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(ice("node"))
    }

    /// The transition stream of actor slot `actor`.
    fn transitions(
        &self,
        node: &Node<Ipc>,
        actor: u32,
    ) -> Result<TransitionService, TransportError> {
        if actor as usize >= self.max_actors {
            return Err(TransportError::Channel {
                what: "transition service",
                cause: format!("actor {actor} is past the {} slots", self.max_actors).into(),
            });
        }
        node.service_builder(&self.service_name(&format!("transitions-{actor}"))?)
            .publish_subscribe::<[f32]>()
            .user_header::<BatchHeader>()
            .max_publishers(2)
            .max_subscribers(1)
            .subscriber_max_buffer_size(self.buffer_batches)
            .enable_safe_overflow(false)
            .history_size(0)
            .open_or_create()
            .map_err(ice("transition service"))
    }

    fn weights(
        &self,
        node: &Node<Ipc>,
    ) -> Result<PubSub<Ipc, [u8], WeightsHeader>, TransportError> {
        node.service_builder(&self.service_name("weights")?)
            .publish_subscribe::<[u8]>()
            .user_header::<WeightsHeader>()
            .max_publishers(1)
            .max_subscribers(self.max_actors)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .history_size(1)
            .open_or_create()
            .map_err(ice("weights service"))
    }
}

/// The shared-memory domain this process is in: the ids kept in `/dev/shm` and in iceoryx2's
/// root directory, each made by the first process that looks. Two processes that see the
/// same domain reach each other's shared memory (the same host, or containers that share
/// both directories); an actor whose domain is not its learner's streams over gRPC.
pub fn domain() -> std::io::Result<String> {
    let root = Config::default().global.root_path().to_string();
    let shm = domain_id(std::path::Path::new("/dev/shm"))?;
    let iceoryx = domain_id(std::path::Path::new(&root))?;
    Ok(format!("{shm}-{iceoryx}"))
}

/// The id in `dir/strata-domain`, made if there is none: written whole under another name
/// and linked into place, so that nobody reads half of one and two makers agree.
fn domain_id(dir: &std::path::Path) -> std::io::Result<String> {
    use std::io::Read;
    std::fs::create_dir_all(dir)?;
    let path = dir.join("strata-domain");
    if let Ok(id) = std::fs::read_to_string(&path) {
        return Ok(id);
    }
    let mut bytes = [0u8; 8];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    let id: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    let draft = dir.join(format!("strata-domain.{}.{id}", std::process::id()));
    std::fs::write(&draft, &id)?;
    let linked = std::fs::hard_link(&draft, &path);
    std::fs::remove_file(&draft)?;
    match linked {
        Ok(()) => Ok(id),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => std::fs::read_to_string(&path),
        Err(e) => Err(e),
    }
}

/// Removes what processes that died left behind in shared memory, so a restart does not
/// trip over stale ports.
fn clean_up_dead_nodes(node: &Node<Ipc>) {
    let state = node.try_cleanup_dead_nodes();
    if state.cleanups > 0 || state.failed_cleanups > 0 {
        tracing::info!(
            cleaned = state.cleanups,
            failed = state.failed_cleanups,
            "iceoryx2 dead nodes"
        );
    }
}

/// The actor's end of the transition stream.
pub struct TransitionPublisher {
    node: Node<Ipc>,
    service: TransitionService,
    publisher: iceoryx2::port::publisher::Publisher<Ipc, [f32], BatchHeader>,
    header: BatchHeader,
    max_batch: usize,
    send_timeout: Duration,
    abort: Arc<AtomicBool>,
}

impl TransitionPublisher {
    /// `incarnation` must differ between two processes that use the same `actor` id; once
    /// `abort` is set (the process is asked to stop) no send waits any longer.
    /// `dims`: (obs, skill, action, disc) widths.
    pub fn new(
        config: &ShmConfig,
        actor: u32,
        incarnation: u64,
        dims: (usize, usize, usize, usize),
        abort: Arc<AtomicBool>,
    ) -> Result<Self, TransportError> {
        let node = config.node("actor")?;
        clean_up_dead_nodes(&node);
        let service = config.transitions(&node, actor)?;
        let header = BatchHeader {
            actor,
            incarnation,
            ..config.expected(dims)
        };
        let (timeout, stop) = (config.send_timeout, abort.clone());
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(config.max_batch * header.row_len())
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                if info.elapsed_time < timeout && !stop.load(Ordering::Relaxed) {
                    BackpressureAction::Retry
                } else {
                    BackpressureAction::DiscardDataAndFail
                }
            })
            .create()
            .map_err(ice("transition publisher"))?;
        Ok(Self {
            node,
            service,
            publisher,
            header,
            max_batch: config.max_batch,
            send_timeout: config.send_timeout,
            abort,
        })
    }

    /// Block until a learner subscribes, up to the send timeout.
    fn wait_for_learner(&self) -> Result<(), TransportError> {
        let start = Instant::now();
        while self.service.dynamic_config().number_of_subscribers() == 0 {
            if self.abort.load(Ordering::Relaxed) {
                return Err(TransportError::Aborted(Peer::Learner));
            }
            if start.elapsed() > self.send_timeout {
                return Err(TransportError::NoPeer {
                    peer: Peer::Learner,
                    waited: self.send_timeout,
                });
            }
            clean_up_dead_nodes(&self.node);
            std::thread::sleep(Duration::from_millis(1));
        }
        self.publisher
            .update_connections()
            .map_err(ice("update connections"))
    }
}

impl TransitionSink for TransitionPublisher {
    /// Send one batch; waits while the learner's buffer is full (at most the send timeout).
    /// The sequence number advances even when the send fails, so the learner sees the gap.
    fn send(&mut self, batch: &TransitionBatch) -> Result<(), TransportError> {
        if batch.len() > self.max_batch {
            return Err(TransportError::TooLarge {
                count: batch.len(),
                max: self.max_batch,
            });
        }
        self.wait_for_learner()?;
        let header = BatchHeader {
            count: batch.len() as u32,
            policy_version: batch.policy_version,
            ..self.header
        };
        self.header.sequence += 1;
        let start = Instant::now();
        loop {
            let mut sample = self
                .publisher
                .loan_slice_uninit(header.payload_len())
                .map_err(ice("loan"))?;
            *sample.user_header_mut() = header;
            let mut values = batch.values();
            // write_from_fn visits the elements in order, and there are exactly payload_len
            // values.
            let sample = sample.write_from_fn(|_| values.next().unwrap_or(f32::NAN));
            match sample.send() {
                Ok(0) if self.service.dynamic_config().number_of_subscribers() == 0 => {
                    return Err(TransportError::NoPeer {
                        peer: Peer::Learner,
                        waited: self.send_timeout,
                    });
                }
                // A learner is there but took nothing: iceoryx2 0.10 drops a sample silently
                // when a full buffer frees up during the backpressure wait and the connection
                // reads as not yet connected. Delivered to nobody, it is sent again (a fresh
                // loan also takes back what the learner released), within the send timeout.
                Ok(0)
                    if start.elapsed() < self.send_timeout
                        && !self.abort.load(Ordering::Relaxed) =>
                {
                    std::thread::sleep(Duration::from_micros(500));
                    self.publisher
                        .update_connections()
                        .map_err(ice("update connections"))?;
                }
                Ok(0) => {
                    return Err(TransportError::Undelivered {
                        peer: Peer::Learner,
                        waited: self.send_timeout,
                    });
                }
                Ok(_) => return Ok(()),
                Err(_) => {
                    // A SIGKILLed learner's port stays until someone removes it.
                    clean_up_dead_nodes(&self.node);
                    return Err(TransportError::Undelivered {
                        peer: Peer::Learner,
                        waited: self.send_timeout,
                    });
                }
            }
        }
    }
}

/// The learner's shared-memory [`Inbox`]: a subscriber on every actor slot's service.
pub struct ShmInbox {
    node: Node<Ipc>,
    /// One per actor slot: (its service, the learner's subscriber).
    slots: Vec<(TransitionService, TransitionPort)>,
}

impl ShmInbox {
    pub fn new(config: &ShmConfig) -> Result<Self, TransportError> {
        let node = config.node("learner")?;
        clean_up_dead_nodes(&node);
        let slots = (0..config.max_actors as u32)
            .map(|actor| {
                let service = config.transitions(&node, actor)?;
                let subscriber = service
                    .subscriber_builder()
                    .buffer_size(config.buffer_batches)
                    .create()
                    .map_err(ice("transition subscriber"))?;
                Ok((service, subscriber))
            })
            .collect::<Result<Vec<_>, TransportError>>()?;
        Ok(Self { node, slots })
    }
}

impl Inbox for ShmInbox {
    fn receive(
        &mut self,
        slot: u32,
        take: &mut dyn FnMut(&BatchHeader, &[f32]),
    ) -> Result<bool, TransportError> {
        let Some((_, port)) = self.slots.get(slot as usize) else {
            return Ok(false);
        };
        match port.receive().map_err(ice("receive"))? {
            Some(sample) => {
                take(sample.user_header(), sample.payload());
                Ok(true)
            }
            None => Ok(false),
        }
    }

    fn idle(&mut self) {
        clean_up_dead_nodes(&self.node);
    }

    fn transport(&self) -> &'static str {
        "shm"
    }
}

/// The learner's end of a layer's transition streams when they all come over shared memory.
pub fn subscriber(
    config: &ShmConfig,
    dims: (usize, usize, usize, usize),
) -> Result<Intake, TransportError> {
    Ok(Intake::new(
        config.expected(dims),
        config.max_actors,
        config.max_batch,
        config.receive_timeout,
        vec![Box::new(ShmInbox::new(config)?)],
    ))
}

/// The learner's end of the weights stream.
pub struct WeightsPublisher {
    _node: Node<Ipc>,
    _service: PubSub<Ipc, [u8], WeightsHeader>,
    publisher: iceoryx2::port::publisher::Publisher<Ipc, [u8], WeightsHeader>,
    header: WeightsHeader,
}

impl WeightsPublisher {
    /// `max_bytes`: the size of one serialised policy (the slice grows if it is exceeded).
    pub fn new(config: &ShmConfig, max_bytes: usize) -> Result<Self, TransportError> {
        let node = config.node("weights")?;
        clean_up_dead_nodes(&node);
        let service = config.weights(&node)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_bytes)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .create()
            .map_err(ice("weights publisher"))?;
        Ok(Self {
            _node: node,
            _service: service,
            publisher,
            header: WeightsHeader {
                run: config.run,
                layer: config.layer,
                ..Default::default()
            },
        })
    }
}

/// Weights from their safetensors bytes, sorted by name.
pub fn decode_weights(bytes: &[u8]) -> Result<Weights, TransportError> {
    let tensors = candle_core::safetensors::load_buffer(bytes, &candle_core::Device::Cpu)
        .map_err(|e| TransportError::Weights(Box::new(e)))?;
    let mut named: Vec<(String, Tensor)> = tensors.into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(named)
}

/// Policy weights as safetensors bytes.
pub fn serialise_weights(weights: &[(String, Tensor)]) -> Result<Vec<u8>, TransportError> {
    safetensors::serialize(weights.iter().map(|(n, t)| (n.as_str(), t)), None)
        .map_err(|e| TransportError::Weights(Box::new(e)))
}

impl WeightsPublisher {
    /// Connect subscribers that arrived since the last publish and hand them the newest
    /// weights (iceoryx2 delivers history only here or on a send).
    pub fn update_connections(&self) -> Result<(), TransportError> {
        self.publisher
            .update_connections()
            .map_err(ice("update connections"))
    }
}

impl WeightsPublisher {
    /// Publish policy version `version` as safetensors `bytes`.
    pub fn publish_bytes(&mut self, version: u64, bytes: &[u8]) -> Result<(), TransportError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(bytes.len())
            .map_err(ice("loan weights"))?;
        *sample.user_header_mut() = WeightsHeader {
            version,
            checksum: fnv1a(bytes),
            ..self.header
        };
        sample
            .write_from_slice(bytes)
            .send()
            .map_err(ice("send weights"))?;
        Ok(())
    }
}

impl WeightsSink for WeightsPublisher {
    fn publish(
        &mut self,
        version: u64,
        weights: &[(String, Tensor)],
    ) -> Result<(), TransportError> {
        self.publish_bytes(version, &serialise_weights(weights)?)
    }
}

/// The actor's end of the weights stream.
pub struct WeightsSubscriber {
    _node: Node<Ipc>,
    _service: PubSub<Ipc, [u8], WeightsHeader>,
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, [u8], WeightsHeader>,
    layer: (u64, u32),
    /// Samples refused for a bad checksum or foreign run.
    pub rejected: u64,
}

impl WeightsSubscriber {
    pub fn new(config: &ShmConfig) -> Result<Self, TransportError> {
        let node = config.node("weights-reader")?;
        clean_up_dead_nodes(&node);
        let service = config.weights(&node)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(1)
            .history_request(1)
            .create()
            .map_err(ice("weights subscriber"))?;
        Ok(Self {
            _node: node,
            _service: service,
            subscriber,
            layer: (config.run, config.layer),
            rejected: 0,
        })
    }
}

impl WeightsSource for WeightsSubscriber {
    fn latest(&mut self) -> Result<Option<(u64, Weights)>, TransportError> {
        let mut newest = None;
        while let Some(sample) = self.subscriber.receive().map_err(ice("receive weights"))? {
            let h = *sample.user_header();
            if (h.run, h.layer) != self.layer || fnv1a(sample.payload()) != h.checksum {
                self.rejected += 1;
                tracing::warn!(
                    version = h.version,
                    "weights sample refused: checksum or run mismatch"
                );
                continue;
            }
            newest = Some((h.version, decode_weights(sample.payload())?));
        }
        Ok(newest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::TransitionSource;

    /// A run id of its own for every test, so parallel tests never share a service.
    fn config(test: u64) -> ShmConfig {
        let run = (std::process::id() as u64) << 16 | test;
        ShmConfig {
            buffer_batches: 4,
            max_batch: 64,
            send_timeout: Duration::from_millis(300),
            receive_timeout: Duration::from_millis(300),
            ..ShmConfig::new(run, 1)
        }
    }

    fn batch(n: usize, first: usize, version: u64) -> TransitionBatch {
        let mut b = TransitionBatch::new(2, 1, 1, 1);
        for i in first..first + n {
            let v = i as f32;
            b.push(
                &[v, -v],
                &[0.5],
                &[0.1],
                &[v + 1.0, -v - 1.0],
                [&[v], &[v + 1.0]],
                1 + i % 3,
            );
        }
        b.policy_version = version;
        b
    }

    #[test]
    fn batches_arrive_whole_in_order_and_the_rest_waits_for_the_next_call() {
        let c = config(1);
        let mut learner = subscriber(&c, (2, 1, 1, 1)).unwrap();
        let mut actor =
            TransitionPublisher::new(&c, 7, 1, (2, 1, 1, 1), Default::default()).unwrap();
        for k in 0..3 {
            actor.send(&batch(10, 10 * k, 5 + k as u64)).unwrap();
        }
        let first = learner.next_transitions(25).unwrap();
        assert_eq!(first.len(), 25);
        assert_eq!(first.policy_version, 5, "the oldest policy in the batch");
        let mut expected = batch(10, 0, 5);
        expected.append(&batch(10, 10, 6));
        expected.append(&batch(5, 20, 7));
        assert_eq!(first, expected);
        let rest = learner.next_transitions(5).unwrap();
        assert_eq!(rest.obs[..2], [25.0, -25.0]);
        assert_eq!(
            rest.policy_version, 7,
            "the rest came from the third batch only"
        );
        assert_eq!(
            learner.stats(),
            crate::intake::StreamStats {
                batches: 3,
                transitions: 30,
                incarnations: 1,
                ..Default::default()
            }
        );
        // Nothing more comes: the learner gives up after its timeout with an error, not a hang.
        assert!(matches!(
            learner.next_transitions(1),
            Err(TransportError::NoPeer { .. })
        ));
    }

    #[test]
    fn in_lockstep_the_learner_takes_each_actors_share_in_actor_order_whoever_came_first() {
        let c = config(11);
        let mut learner = subscriber(&c, (2, 1, 1, 1)).unwrap().lockstep(2);
        let mut actors: Vec<_> = (0..2u32)
            .map(|a| TransitionPublisher::new(&c, a, 1, (2, 1, 1, 1), Default::default()))
            .collect::<Result<_, _>>()
            .unwrap();
        // Actor 1 is the quicker: its batches arrive first.
        actors[1].send(&batch(10, 100, 4)).unwrap();
        actors[1].send(&batch(10, 110, 4)).unwrap();
        actors[0].send(&batch(10, 0, 3)).unwrap();
        actors[0].send(&batch(10, 10, 3)).unwrap();
        let first = learner.next_transitions(31).unwrap();
        let mut expected = batch(16, 0, 3);
        expected.append(&batch(15, 100, 4));
        assert_eq!(first, expected, "16 of actor 0, then 15 of actor 1");
        assert_eq!(first.policy_version, 3);
        let rest = learner.next_transitions(8).unwrap();
        let mut expected = batch(4, 16, 3);
        expected.append(&batch(4, 115, 4));
        assert_eq!(rest, expected);
        // Actor 1 has more to give, but actor 0 is owed first: the learner waits for it and
        // names it.
        actors[1].send(&batch(10, 120, 5)).unwrap();
        let err = learner.next_transitions(2).unwrap_err();
        assert!(
            matches!(
                err,
                TransportError::NoPeer {
                    peer: Peer::Actor(0),
                    ..
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn every_actor_gets_its_share_when_the_learner_is_the_bottleneck() {
        // Every queue full when the learner takes: with one service for both, the learner
        // took the first publisher's queue whole before the second's, every time.
        let c = config(5);
        let mut learner = subscriber(&c, (2, 1, 1, 1)).unwrap();
        let mut actors: Vec<_> = (0..3u32)
            .map(|a| TransitionPublisher::new(&c, a, 1, (2, 1, 1, 1), Default::default()))
            .collect::<Result<_, _>>()
            .unwrap();
        for actor in &mut actors {
            for k in 0..c.buffer_batches {
                actor.send(&batch(10, 10 * k, 0)).unwrap();
            }
        }
        // Two batches a take: 12 batches in 6 takes, each slot at most one batch ahead.
        learner.assert_serves_in_turn(3, 6, 20);
        assert_eq!(learner.batches_by_actor()[..3], [4, 4, 4]);
    }

    #[test]
    fn malformed_batches_gaps_and_duplicates_are_counted_not_merged() {
        let c = ShmConfig {
            buffer_batches: 8,
            ..config(2)
        };
        let mut learner = subscriber(&c, (2, 1, 1, 1)).unwrap();
        let node = c.node("raw").unwrap();
        let service = c.transitions(&node, 3).unwrap();
        let raw = service
            .publisher_builder()
            .initial_max_slice_len(1024)
            .create()
            .unwrap();
        let good = batch(4, 0, 0);
        let good_payload: Vec<f32> = good.values().collect();
        let header = BatchHeader {
            run: c.run,
            layer: c.layer,
            actor: 3,
            incarnation: 9,
            count: 4,
            obs_dim: 2,
            skill_dim: 1,
            action_dim: 1,
            disc_dim: 1,
            ..Default::default()
        };
        let send = |h: BatchHeader, payload: &[f32]| {
            let mut s = raw.loan_slice_uninit(payload.len()).unwrap();
            *s.user_header_mut() = h;
            s.write_from_slice(payload).send().unwrap();
        };
        let mut nan = good_payload.clone();
        nan[3] = f32::NAN;
        let mut bad_done = good_payload.clone();
        let last = bad_done.len() - 5;
        bad_done[last] = 0.5;
        send(header, &good_payload); // sequence 0
        send(
            BatchHeader {
                sequence: 1,
                ..header
            },
            &nan,
        );
        send(
            BatchHeader {
                sequence: 2,
                ..header
            },
            &good_payload[..good_payload.len() - 1],
        );
        send(
            BatchHeader {
                sequence: 3,
                obs_dim: 3,
                ..header
            },
            &good_payload,
        );
        send(
            BatchHeader {
                sequence: 4,
                ..header
            },
            &bad_done,
        );
        let got = learner.next_transitions(4).unwrap();
        assert_eq!(got, good);
        send(
            BatchHeader {
                sequence: 0,
                ..header
            },
            &good_payload,
        ); // a duplicate
        send(
            BatchHeader {
                sequence: 7,
                ..header
            },
            &good_payload,
        ); // 1..=6 never arrived whole
        assert_eq!(learner.next_transitions(4).unwrap().len(), 4);
        let s = learner.stats();
        assert_eq!(
            (s.rejected, s.duplicates, s.gaps, s.batches),
            (4, 1, 6, 2),
            "{s:?}"
        );
    }

    #[test]
    fn a_full_or_absent_learner_makes_the_actor_wait_then_fail_instead_of_overwriting() {
        let c = config(3);
        let mut alone =
            TransitionPublisher::new(&c, 1, 1, (2, 1, 1, 1), Default::default()).unwrap();
        let start = Instant::now();
        assert!(matches!(
            alone.send(&batch(2, 0, 0)),
            Err(TransportError::NoPeer { .. })
        ));
        assert!(start.elapsed() >= c.send_timeout);
        let mut learner = subscriber(&c, (2, 1, 1, 1)).unwrap();
        for k in 0..c.buffer_batches {
            alone.send(&batch(2, 2 * k, 0)).unwrap();
        }
        // The buffer is full and nobody reads: the next send waits its timeout and fails.
        assert!(matches!(
            alone.send(&batch(2, 100, 0)),
            Err(TransportError::Undelivered { .. })
        ));
        // Nothing was overwritten: the learner gets the first batches, and sees the failed one as a gap.
        let got = learner.next_transitions(2 * c.buffer_batches).unwrap();
        assert_eq!(got.obs[..2], [0.0, 0.0]);
        alone.send(&batch(2, 200, 0)).unwrap();
        learner.next_transitions(2).unwrap();
        // The send that found no learner consumed no sequence number; the one into the full buffer did.
        assert_eq!(learner.stats().gaps, 1);
        assert!(matches!(
            alone.send(&batch(65, 0, 0)),
            Err(TransportError::TooLarge { .. })
        ));
    }

    #[test]
    fn late_subscribers_get_the_newest_weights_and_torn_ones_are_refused() {
        let c = config(4);
        let w = |v: f32| {
            vec![(
                "actor.fc1.weight".to_string(),
                Tensor::new(&[[v, 2.0 * v]], &candle_core::Device::Cpu).unwrap(),
            )]
        };
        let mut publisher = WeightsPublisher::new(&c, 64).unwrap();
        publisher.publish(1, &w(1.0)).unwrap();
        publisher.publish(2, &w(3.0)).unwrap();
        let mut actor = WeightsSubscriber::new(&c).unwrap();
        assert!(
            actor.latest().unwrap().is_none(),
            "history is delivered when the publisher updates its connections"
        );
        publisher.update_connections().unwrap();
        let (version, got) = actor
            .latest()
            .unwrap()
            .expect("history delivers the newest weights");
        assert_eq!(version, 2);
        assert_eq!(got[0].1.to_vec2::<f32>().unwrap(), vec![vec![3.0, 6.0]]);
        assert!(actor.latest().unwrap().is_none());
        // Grows past the initial slice size.
        let big = vec![(
            "big".to_string(),
            Tensor::zeros((64, 64), candle_core::DType::F32, &candle_core::Device::Cpu).unwrap(),
        )];
        publisher.publish(3, &big).unwrap();
        assert_eq!(actor.latest().unwrap().unwrap().0, 3);
        // A sample whose checksum does not match its bytes is refused.
        let bytes = serialise_weights(&w(5.0)).unwrap();
        let mut s = publisher.publisher.loan_slice_uninit(bytes.len()).unwrap();
        *s.user_header_mut() = WeightsHeader {
            version: 4,
            checksum: fnv1a(&bytes) ^ 1,
            ..publisher.header
        };
        s.write_from_slice(&bytes).send().unwrap();
        assert!(actor.latest().unwrap().is_none());
        assert_eq!(actor.rejected, 1);
    }
}
