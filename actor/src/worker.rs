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

use crate::rollout::Collector;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use strata_nn::{Policy, WeightsError};
use strata_transport::{TransitionSink, TransportError, WeightsSource};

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

/// Collect `batch`-transition batches with the learner's newest policy until `stop` is set or
/// no learner has been there for `learner_timeout`; `on_batch` hears the batches produced so
/// far (sent or lost) after each.
#[allow(clippy::too_many_arguments)]
pub fn run(
    collector: &mut Collector,
    policy: &Policy,
    weights: &mut dyn WeightsSource,
    sink: &mut dyn TransitionSink,
    batch: usize,
    learner_timeout: Duration,
    stop: &AtomicBool,
    on_batch: &mut dyn FnMut(u64),
) -> Result<Report, WorkerError> {
    let (mut sent, mut lost) = (0u64, 0u64);
    // Act only with the learner's policy: wait for its first weights.
    let start = Instant::now();
    let mut version = loop {
        if let Some((v, w)) = weights.latest()? {
            policy.set_weights(&w)?;
            break v;
        }
        if stop.load(Ordering::SeqCst) {
            return Ok(Report {
                ended: Ended::Stopped,
                sent,
                lost,
            });
        }
        if start.elapsed() > learner_timeout {
            return Err(WorkerError::NoWeights(learner_timeout));
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let mut learner_seen = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        if let Some((v, w)) = weights.latest()? {
            policy.set_weights(&w)?;
            version = v;
        }
        let transitions = tracing::info_span!("collect")
            .in_scope(|| collector.collect(policy, batch, version))?;
        match sink.send(&transitions) {
            Ok(()) => (sent, learner_seen) = (sent + 1, Instant::now()),
            // A learner that is behind is still there.
            Err(TransportError::Undelivered { .. }) => {
                (lost, learner_seen) = (lost + 1, Instant::now())
            }
            Err(e @ TransportError::NoPeer { .. }) if learner_seen.elapsed() < learner_timeout => {
                if lost.is_multiple_of(100) {
                    tracing::warn!(error = %e, lost, sent, "batch lost");
                }
                lost += 1
            }
            Err(TransportError::NoPeer { .. }) => {
                return Ok(Report {
                    ended: Ended::LearnerGone,
                    sent,
                    lost,
                });
            }
            Err(TransportError::Aborted(_)) => break,
            Err(e) => return Err(e.into()),
        }
        on_batch(sent + lost);
    }
    Ok(Report {
        ended: Ended::Stopped,
        sent,
        lost,
    })
}
