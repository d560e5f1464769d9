//! The learner's end of every transition stream, whatever carries it: batches arrive in
//! [`Inbox`]es (shared memory, gRPC), one queue per actor slot, and the [`Intake`] takes from
//! the slots in turn, so that every actor's data reaches the learner in proportion to what
//! it produces, over both transports at once. Each batch is validated, checked against its
//! actor's sequence (gaps and duplicates are counted, never merged) and kept until the
//! learner asks for as many transitions as it has.

use crate::wire::{BatchHeader, Rejected, decode, validate};
use crate::{Peer, TransitionBatch, TransitionSource, TransportError};
use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};
use strata_core::config::lockstep_share;

/// Where the batches of actor slots arrive.
pub trait Inbox {
    /// Hand the oldest batch waiting on `slot`, if any, to `take`. Returns whether there was
    /// one.
    fn receive(
        &mut self,
        slot: u32,
        take: &mut dyn FnMut(&BatchHeader, &[f32]),
    ) -> Result<bool, TransportError>;
    /// Called while no slot has a batch (clean-ups, connections).
    fn idle(&mut self) {}
    /// "shm" or "grpc": how the batches of this inbox travel.
    fn transport(&self) -> &'static str;
}

/// Counters of the learner's transition streams; nothing is merged silently.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StreamStats {
    pub batches: u64,
    pub transitions: u64,
    /// Batches missing from an actor's sequence.
    pub gaps: u64,
    /// Batches whose sequence number was already seen (dropped).
    pub duplicates: u64,
    /// Batches refused as malformed (wrong length or dims, NaN, bad done flags).
    pub rejected: u64,
    /// Actor processes seen (a restarted actor is a new incarnation).
    pub incarnations: u64,
}

/// A [`TransitionSource`] over inboxes: it hands out exactly the number of transitions asked
/// for and keeps the rest for the next call.
pub struct Intake {
    inboxes: Vec<Box<dyn Inbox>>,
    slots: u32,
    /// The slot to try first on the next receive.
    next_slot: u32,
    /// Batches taken from each actor slot, by transport.
    by_actor: Vec<[u64; 2]>,
    expected: BatchHeader,
    max_batch: usize,
    receive_timeout: Duration,
    /// What arrived and was not handed out yet: all slots' batches in arrival order, or in
    /// lockstep one queue per slot.
    pending: Vec<Pending>,
    /// `collect.lockstep_actors`: each call takes the shares of slots 0..N in order.
    lockstep: usize,
    /// Per actor id: (incarnation, next expected sequence).
    streams: HashMap<u32, (u64, u64)>,
    stats: StreamStats,
}

impl Intake {
    /// The streams of `slots` actor slots of the layer `expected` names (its run, layer and
    /// widths), batches of at most `max_batch`, arriving in `inboxes`.
    pub fn new(
        expected: BatchHeader,
        slots: usize,
        max_batch: usize,
        receive_timeout: Duration,
        inboxes: Vec<Box<dyn Inbox>>,
    ) -> Self {
        let (o, z, a, d) = expected.dims();
        Self {
            inboxes,
            slots: slots as u32,
            next_slot: 0,
            by_actor: vec![[0; 2]; slots],
            expected,
            max_batch,
            receive_timeout,
            pending: vec![Pending::new(TransitionBatch::new(o, z, a, d))],
            lockstep: 0,
            streams: HashMap::new(),
            stats: StreamStats::default(),
        }
    }

    /// In lockstep with `actors` actors (`collect.lockstep_actors`): every call takes
    /// slot 0's share, then slot 1's, ..., waiting for each in turn, so that what the learner
    /// gets does not depend on which actor was quicker.
    pub fn lockstep(mut self, actors: usize) -> Self {
        if actors > 0 {
            let empty = self.pending[0].batch.empty_like();
            self.pending = (0..actors)
                .map(|_| Pending::new(empty.empty_like()))
                .collect();
        }
        self.lockstep = actors;
        self
    }

    pub fn stats(&self) -> StreamStats {
        self.stats
    }

    /// Batches taken so far from each actor slot (index: the slot), over any transport.
    pub fn batches_by_actor(&self) -> Vec<u64> {
        self.by_actor.iter().map(|t| t[0] + t[1]).collect()
    }

    /// Batches taken so far from each actor slot over (shared memory, gRPC).
    pub fn batches_by_transport(&self) -> &[[u64; 2]] {
        &self.by_actor
    }

    /// Takes `count` transitions `rounds` times and asserts that after each take no actor
    /// slot of the first `actors` is more than one batch ahead of another: with every queue
    /// full (the tests fill them first), the slots are served in turn.
    #[cfg(test)]
    pub(crate) fn assert_serves_in_turn(&mut self, actors: usize, rounds: usize, count: usize) {
        for round in 0..rounds {
            self.next_transitions_with(count, &mut || {})
                .unwrap_or_else(|e| panic!("take {round}: {e}"));
            let taken = &self.batches_by_actor()[..actors];
            let (least, most) = (taken.iter().min(), taken.iter().max());
            assert!(
                most.zip(least).is_some_and(|(m, l)| m - l <= 1),
                "after take {round}: batches by actor {taken:?}"
            );
        }
    }

    /// Take one batch, if one waits, from the first slot after the last one served that has
    /// one. Returns whether one arrived.
    fn receive_one(&mut self) -> Result<bool, TransportError> {
        for i in 0..self.slots {
            let slot = (self.next_slot + i) % self.slots;
            if self.receive_from(slot)? {
                self.next_slot = (slot + 1) % self.slots;
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Take one batch, if one waits, from `slot` (its inboxes in turn). Returns whether one
    /// arrived.
    fn receive_from(&mut self, slot: u32) -> Result<bool, TransportError> {
        for k in 0..self.inboxes.len() {
            let mut got = None;
            let arrived = self.inboxes[k].receive(slot, &mut |h, p| {
                got = Some((*h, check(h, p, slot, &self.expected, self.max_batch)));
            })?;
            if !arrived {
                continue;
            }
            let grpc = usize::from(self.inboxes[k].transport() == "grpc");
            match got {
                Some((header, Ok(batch))) => {
                    let kept = self.keep(header, batch);
                    self.by_actor[slot as usize][grpc] += u64::from(kept);
                }
                Some((header, Err(reason))) => {
                    self.stats.rejected += 1;
                    tracing::warn!(actor = header.actor, sequence = header.sequence, %reason, "transition batch rejected");
                }
                None => {}
            }
            return Ok(true);
        }
        Ok(false)
    }

    /// Count and keep a valid batch, unless it is a duplicate. Returns whether it was kept.
    fn keep(&mut self, header: BatchHeader, batch: TransitionBatch) -> bool {
        let stream = self.streams.entry(header.actor).or_insert((u64::MAX, 0));
        if stream.0 != header.incarnation {
            // A new actor process, or one that was running before this learner started:
            // its stream is counted from here.
            self.stats.incarnations += 1;
            tracing::info!(
                actor = header.actor,
                incarnation = header.incarnation,
                sequence = header.sequence,
                "actor stream starts"
            );
            *stream = (header.incarnation, header.sequence);
        }
        if header.sequence < stream.1 {
            self.stats.duplicates += 1;
            tracing::warn!(
                actor = header.actor,
                sequence = header.sequence,
                expected = stream.1,
                "duplicate transition batch dropped"
            );
            return false;
        }
        if header.sequence > stream.1 {
            self.stats.gaps += header.sequence - stream.1;
            tracing::warn!(
                actor = header.actor,
                missing = header.sequence - stream.1,
                "transition batches missing"
            );
        }
        stream.1 = header.sequence + 1;
        self.stats.batches += 1;
        self.stats.transitions += batch.len() as u64;
        // In lockstep only slots 0..N are read (`next_transitions_with`).
        let queue = if self.lockstep > 0 {
            header.actor as usize
        } else {
            0
        };
        self.pending[queue].push(&batch);
        true
    }

    /// [`TransitionSource::next_transitions`], calling `on_idle` whenever nothing is waiting.
    pub fn next_transitions_with(
        &mut self,
        count: usize,
        on_idle: &mut dyn FnMut(),
    ) -> Result<TransitionBatch, TransportError> {
        if self.lockstep == 0 {
            while self.pending[0].batch.len() < count {
                self.wait(on_idle, Peer::Actors, |intake| intake.receive_one())?;
            }
            return Ok(self.pending[0].take(count));
        }
        let n = self.lockstep;
        let mut out = self.pending[0].batch.empty_like();
        let mut oldest = u64::MAX;
        for slot in 0..n {
            let share = lockstep_share(count, n, slot);
            while self.pending[slot].batch.len() < share {
                let peer = Peer::Actor(slot as u32);
                self.wait(on_idle, peer, |intake| intake.receive_from(slot as u32))?;
            }
            let taken = self.pending[slot].take(share);
            oldest = oldest.min(taken.policy_version);
            out.append(&taken);
        }
        out.policy_version = oldest;
        Ok(out)
    }

    /// Receive with `receive` until it brings a batch, idling in between; an error once
    /// nothing came for the receive timeout.
    fn wait(
        &mut self,
        on_idle: &mut dyn FnMut(),
        peer: Peer,
        mut receive: impl FnMut(&mut Self) -> Result<bool, TransportError>,
    ) -> Result<(), TransportError> {
        let idle_since = Instant::now();
        while !receive(self)? {
            if idle_since.elapsed() > self.receive_timeout {
                return Err(TransportError::NoPeer {
                    peer,
                    waited: self.receive_timeout,
                });
            }
            on_idle();
            for inbox in &mut self.inboxes {
                inbox.idle();
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        Ok(())
    }
}

/// Transitions received and not yet handed out, with the policy version of each batch.
struct Pending {
    batch: TransitionBatch,
    /// (transitions, policy version) of each batch in `batch`, oldest first.
    versions: VecDeque<(usize, u64)>,
}

impl Pending {
    fn new(batch: TransitionBatch) -> Self {
        Self {
            batch,
            versions: VecDeque::new(),
        }
    }

    fn push(&mut self, batch: &TransitionBatch) {
        self.versions.push_back((batch.len(), batch.policy_version));
        self.batch.append(batch);
    }

    /// The oldest `count` transitions, labelled with the oldest policy version among them.
    fn take(&mut self, mut count: usize) -> TransitionBatch {
        let mut front = self.batch.split_off_front(count);
        let mut oldest = u64::MAX;
        while count > 0 {
            let Some(first) = self.versions.front_mut() else {
                break;
            };
            oldest = oldest.min(first.1);
            let taken = first.0.min(count);
            first.0 -= taken;
            count -= taken;
            if first.0 == 0 {
                self.versions.pop_front();
            }
        }
        front.policy_version = if oldest == u64::MAX { 0 } else { oldest };
        front
    }
}

/// A batch that arrived on `slot`'s stream, validated and decoded; or why it is refused.
fn check(
    header: &BatchHeader,
    payload: &[f32],
    slot: u32,
    expected: &BatchHeader,
    max_batch: usize,
) -> Result<TransitionBatch, Rejected> {
    if header.actor != slot {
        return Err(Rejected::Slot {
            actor: header.actor,
            slot,
        });
    }
    validate(header, payload, expected, max_batch)?;
    Ok(decode(header, payload))
}

impl TransitionSource for Intake {
    fn next_transitions(&mut self, count: usize) -> Result<TransitionBatch, TransportError> {
        self.next_transitions_with(count, &mut || {})
    }
}
