//! What every strata process shares, and nothing that needs MuJoCo, candle or shared memory:
//! the run configuration ([`config`]) and a task's ([`task`]), what each environment is ([`env`]: its settings,
//! shapes and named parts, known without building it), the skill prior ([`skill`]), the
//! seedable random streams ([`rng`]), the run directory's layout ([`run_dir`]) and the files
//! in it ([`metrics`], [`summary`], [`frozen`]), and the checksum strata's blobs carry
//! ([`checksum`]), and bounded reads of files a user may have named ([`fs`]). The coordinator and every API client can depend on it cheaply.

pub mod checksum;
pub mod config;
pub mod env;
pub mod frozen;
pub mod fs;
pub mod metrics;
pub mod rng;
pub mod run_dir;
pub mod skill;
pub mod summary;
pub mod task;

pub use config::{Config, ConfigError};
pub use env::{EnvConfig, EnvKind};
pub use metrics::EpochMetrics;
pub use rng::Rng;
pub use run_dir::{LayerDir, RunDir};
pub use skill::{SkillPath, SkillPrior};
pub use summary::{LayerSummary, Summary};

/// Exit codes of `strata` and the run processes: scripts and the coordinator tell a finished
/// run from one stopped on request (resumable) and from a failure.
pub mod exit_code {
    /// Finished: every layer trained (or the command did what it was asked).
    pub const FINISHED: i32 = 0;
    /// Failed; the message on stderr says why.
    pub const FAILED: i32 = 1;
    /// The command line was wrong (clap's code).
    pub const USAGE: i32 = 2;
    /// Stopped on request (Ctrl-C, SIGTERM, `--stop-after`) after a checkpoint: resumable.
    pub const STOPPED: i32 = 3;
}
