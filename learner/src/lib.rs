//! The learner side of strata: it holds the replay data, the discriminator and SAC,
//! computes intrinsic rewards, trains, and publishes policy weights.
//!
//! Where to look: [`sac`] (the whole SAC update), [`discriminator`] (q(z|x)),
//! [`reward`] (the intrinsic reward), [`learner`] (one cDIAYN epoch), [`run`] (the
//! single-machine loop behind `strata train`).

pub mod adam;
pub mod alpha;
pub mod checkpoint;
pub mod composability;
/// The run configuration lives beside the actors, which read it too.
pub use strata_actor::config;
pub mod discriminator;
pub mod eval;
pub mod figures;
pub mod learner;
pub mod local;
pub mod metrics;
pub mod remote;
pub mod replay;
pub mod reward;
pub mod run;
pub mod sac;
pub mod snapshot;
pub mod tensorboard;

pub use config::Config;
pub use learner::{EpochMetrics, Learner};
pub use run::{RunOptions, RunOutcome, Summary, train};
