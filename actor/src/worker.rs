//! What an actor process does once it has its layer: wait for the learner's first policy,
//! then collect batches with the newest policy and send them, until it is asked to stop or no
//! learner has been there for `learner_timeout`.
//!
//! ```text
//! policy <- weights.latest()            // wait for the first
//! loop {
//!     policy <- weights.latest()        // newer, if any
//!     sink.send(collector.collect(policy))
//! }
//! ```
//!
//! In lockstep (`collect.lockstep_actors`) each policy gets exactly the actor's share:
//!
//! ```text
//! policy <- weights.latest()            // wait for the first
//! loop {
//!     for batch in share: sink.send(collector.collect(policy))
//!     policy <- weights.latest()        // wait for the next epoch's
//! }
//! ```

use crate::rollout::Collector;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use strata_nn::{Policy, WeightsError};
use strata_transport::{TransitionBatch, TransitionSink, TransportError, WeightsSource};

#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error("collecting transitions: {0}")]
    Collect(#[from] candle_core::Error),
    #[error("no policy weights from a learner within {0:?}")]
    NoWeights(Duration),
}

/// Why the actor stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ended {
    /// Asked to (a signal, or the coordinator).
    Stopped,
    /// No learner took a batch for `learner_timeout`.
    LearnerGone,
}

/// What an actor did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Report {
    pub ended: Ended,
    /// Batches the learner took.
    pub sent: u64,
    /// Batches no learner took (it was behind for too long, or absent).
    pub lost: u64,
}

/// How an actor paces its collection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pace {
    /// Without pause, each batch with the newest policy.
    Free,
    /// `collect.lockstep_actors`: this many transitions for each policy the learner
    /// publishes (one per epoch), then wait for the next.
    Lockstep { share: usize },
}

/// What became of one batch.
enum Delivery {
    /// Sent, or lost to a learner that is behind or away for less than `learner_timeout`.
    Done,
    /// No learner for `learner_timeout`.
    Gone,
    /// The sink was asked to stop.
    Aborted,
}

/// Collect `batch`-transition batches with the learner's newest policy, paced by `pace`,
/// until `stop` is set or no learner has been there for `learner_timeout`; `on_batch` hears
/// the batches produced so far (sent or lost) after each.
#[allow(clippy::too_many_arguments)]
pub fn run(
    collector: &mut Collector,
    policy: &Policy,
    weights: &mut dyn WeightsSource,
    sink: &mut dyn TransitionSink,
    batch: usize,
    pace: Pace,
    learner_timeout: Duration,
    stop: &AtomicBool,
    on_batch: &mut dyn FnMut(u64),
) -> Result<Report, WorkerError> {
    let (mut sent, mut lost) = (0u64, 0u64);
    // Act only with the learner's policy: wait for its first weights.
    let mut version = match next_policy(weights, policy, learner_timeout, stop)? {
        Next::Policy(v) => v,
        Next::Stopped => {
            return Ok(Report {
                ended: Ended::Stopped,
                sent,
                lost,
            });
        }
        Next::TimedOut => return Err(WorkerError::NoWeights(learner_timeout)),
    };
    let mut learner_seen = Instant::now();
    let mut deliver = |transitions: TransitionBatch| -> Result<Delivery, WorkerError> {
        loop {
            match sink.send(&transitions) {
                Ok(()) => (sent, learner_seen) = (sent + 1, Instant::now()),
                // A learner that is behind is still there. In lockstep it counts on every
                // batch of the share: send it again.
                Err(TransportError::Undelivered { .. }) => {
                    learner_seen = Instant::now();
                    if matches!(pace, Pace::Lockstep { .. }) && !stop.load(Ordering::SeqCst) {
                        continue;
                    }
                    lost += 1;
                }
                Err(e @ TransportError::NoPeer { .. })
                    if learner_seen.elapsed() < learner_timeout =>
                {
                    if lost.is_multiple_of(100) {
                        tracing::warn!(error = %e, lost, sent, "batch lost");
                    }
                    lost += 1;
                }
                Err(TransportError::NoPeer { .. }) => return Ok(Delivery::Gone),
                Err(TransportError::Aborted(_)) => return Ok(Delivery::Aborted),
                Err(e) => return Err(e.into()),
            }
            on_batch(sent + lost);
            return Ok(Delivery::Done);
        }
    };
    while !stop.load(Ordering::SeqCst) {
        let outcome = match pace {
            Pace::Free => {
                if let Some((v, w)) = weights.latest()? {
                    policy.set_weights(&w)?;
                    version = v;
                }
                let transitions = tracing::info_span!("collect")
                    .in_scope(|| collector.collect(policy, batch, version))?;
                deliver(transitions)?
            }
            Pace::Lockstep { share } => {
                let mut outcome = Delivery::Done;
                let mut left = share;
                while left > 0 && matches!(outcome, Delivery::Done) {
                    let n = left.min(batch);
                    let transitions = tracing::info_span!("collect")
                        .in_scope(|| collector.collect(policy, n, version))?;
                    outcome = deliver(transitions)?;
                    left -= n;
                }
                if matches!(outcome, Delivery::Done) {
                    // The next epoch's policy; a learner resumed from a checkpoint publishes
                    // one too, so a share it lost with its predecessor is collected again.
                    match next_policy(weights, policy, learner_timeout, stop)? {
                        Next::Policy(v) => version = v,
                        Next::Stopped => outcome = Delivery::Aborted,
                        Next::TimedOut => outcome = Delivery::Gone,
                    }
                }
                outcome
            }
        };
        let ended = match outcome {
            Delivery::Done => continue,
            Delivery::Gone => Ended::LearnerGone,
            Delivery::Aborted => Ended::Stopped,
        };
        return Ok(Report { ended, sent, lost });
    }
    Ok(Report {
        ended: Ended::Stopped,
        sent,
        lost,
    })
}

/// How a wait for the learner's next policy ended.
enum Next {
    /// Acting with it now; its version.
    Policy(u64),
    /// Asked to stop first.
    Stopped,
    /// None within `learner_timeout`.
    TimedOut,
}

/// Wait for the next policy the learner publishes and act with it.
fn next_policy(
    weights: &mut dyn WeightsSource,
    policy: &Policy,
    learner_timeout: Duration,
    stop: &AtomicBool,
) -> Result<Next, WorkerError> {
    let start = Instant::now();
    loop {
        if let Some((v, w)) = weights.latest()? {
            policy.set_weights(&w)?;
            return Ok(Next::Policy(v));
        }
        if stop.load(Ordering::SeqCst) {
            return Ok(Next::Stopped);
        }
        if start.elapsed() > learner_timeout {
            return Ok(Next::TimedOut);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}
