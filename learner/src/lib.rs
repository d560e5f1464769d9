//! The learner side of strata: it holds the replay data, the discriminator and SAC,
//! computes intrinsic rewards, trains, and publishes policy weights.
//!
//! Where to look: [`sac`] (the whole SAC update), [`discriminator`] (q(z|x), or METRA's
//! phi(s)), [`reward`] (the intrinsic reward), [`metra`] (METRA's objective, its dual and
//! reward), [`density`] (CSD's controllability-aware distance for METRA), [`learner`] (one
//! epoch), [`run`] (the layers of a run, each layer's epoch loop, checkpoints and freezing),
//! [`local`] and [`remote`] (the in-process actor of `strata train`, and actor processes
//! over shared memory), [`task`] (SAC on a task's reward, flat or choosing frozen skills:
//! `strata task`).

/// `From` each error type into the variant of `$enum` that holds it boxed, so that a
/// `Result<_, $enum>` stays small (`RunError`, `TaskRunError`).
macro_rules! boxed_from {
    ($enum:ident: $($variant:ident($error:ty)),* $(,)?) => {
        $(impl From<$error> for $enum {
            fn from(e: $error) -> Self {
                $enum::$variant(Box::new(e))
            }
        })*
    };
}

pub mod adam;
pub mod alpha;
pub mod checkpoint;
pub mod composability;
pub mod density;
pub mod discriminator;
pub mod eval;
pub mod explore;
pub mod figures;
pub mod goals;
pub mod learner;
pub mod local;
pub mod metra;
pub mod metrics;
pub mod provenance;
pub mod remote;
pub mod replay;
pub mod reward;
pub mod run;
pub mod sac;
pub mod snapshot;
pub mod task;
pub mod tensorboard;

pub use learner::Learner;
pub use run::{RunOptions, RunOutcome, train};
