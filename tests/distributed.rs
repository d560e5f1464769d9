//! End-to-end runs with real processes: one `strata-learner` and several `strata-actor`s
//! talking over real iceoryx2 shared memory.

mod common;

use common::{deterministic_metrics, repo};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use strata_core::RunDir;

/// A run id no other test (or earlier test run) uses.
fn run_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("{}", (std::process::id() as u64) << 20 ^ nanos as u64)
}

/// Kills the process when dropped, so a failing test leaves nothing running.
struct Process(Child);

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn(bin: &str, args: &[&str]) -> Process {
    let child = Command::new(bin)
        .args(args)
        .current_dir(repo())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {bin}: {e}"));
    Process(child)
}

fn wait(p: &mut Process, limit: Duration) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(status) = p.0.try_wait().unwrap() {
            return status;
        }
        assert!(
            start.elapsed() < limit,
            "process still running after {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Epochs the learner has written to metrics.csv so far.
fn epochs_done(out: &Path) -> usize {
    std::fs::read_to_string(RunDir::new(out).layer(1, 1).metrics())
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

fn wait_for_epoch(out: &Path, epoch: usize, learner: &mut Process) {
    let start = Instant::now();
    while epochs_done(out) < epoch {
        assert!(
            learner.0.try_wait().unwrap().is_none(),
            "learner exited before epoch {epoch}"
        );
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no epoch {epoch} after 2 minutes"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

const COMMON: [&str; 6] = [
    "--config",
    "configs/nav2d.toml",
    "--set",
    "train.epochs=15",
    "--set",
    "checkpoint.every=1",
];

/// Actors 0 and 1 collect each epoch's two halves with that epoch's policy.
const LOCKSTEP: [&str; 2] = ["--set", "collect.lockstep_actors=2"];

struct Cluster {
    out: std::path::PathBuf,
    run: String,
    /// The config arguments learner and actors share.
    config: Vec<&'static str>,
    learner: Process,
    actors: Vec<Process>,
    /// Seconds an actor waits for a silent learner before it gives up.
    learner_timeout: &'static str,
    _tmp: tempfile::TempDir,
}

impl Cluster {
    fn start(actors: usize, extra: &[&'static str]) -> Self {
        Self::start_with(actors, extra, "15")
    }

    /// `start` with actors that wait `learner_timeout` seconds for a silent learner.
    fn start_with(actors: usize, extra: &[&'static str], learner_timeout: &'static str) -> Self {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("run");
        let run = run_id();
        let config = [&COMMON[..], extra].concat();
        let mut cluster = Cluster {
            learner: Self::learner(&out, &run, Some(&config)),
            actors: Vec::new(),
            learner_timeout,
            config,
            out,
            run,
            _tmp: tmp,
        };
        for i in 0..actors {
            let a = cluster.actor(i);
            cluster.actors.push(a);
        }
        cluster
    }

    /// A learner of `config`, or (None) one that resumes the run in `out`.
    fn learner(out: &Path, run: &str, config: Option<&[&str]>) -> Process {
        let mut args = vec![
            "--out",
            out.to_str().unwrap(),
            "--run",
            run,
            "--receive-timeout",
            "20",
        ];
        match config {
            Some(config) => args.extend_from_slice(config),
            None => args.push("--resume"),
        }
        spawn(env!("CARGO_BIN_EXE_strata-learner"), &args)
    }

    fn actor(&self, id: usize) -> Process {
        let id = id.to_string();
        let mut args = vec![
            "--run",
            &self.run,
            "--actor",
            &id,
            "--learner-timeout",
            self.learner_timeout,
        ];
        args.extend_from_slice(&self.config);
        spawn(env!("CARGO_BIN_EXE_strata-actor"), &args)
    }

    /// Wait for the learner to finish; return its summary.
    /// The run ends well, its coverage ratio at least `bar`.
    fn finish(&mut self, bar: f64) -> serde_json::Value {
        let status = wait(&mut self.learner, Duration::from_secs(300));
        assert!(status.success(), "learner: {status}");
        let summary: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(RunDir::new(&self.out).summary()).unwrap(),
        )
        .unwrap();
        let ratio = summary["coverage_ratio"].as_f64().unwrap();
        eprintln!("coverage ratio {ratio}");
        assert!(ratio >= bar, "coverage ratio {ratio}: {summary}");
        assert_eq!(
            summary["env_steps"].as_u64(),
            Some(15_000),
            "exactly M transitions per epoch, however many actors send"
        );
        assert_eq!(epochs_done(&self.out), 15);
        summary
    }

    /// With the learner gone, the actors give up after their timeout and exit cleanly.
    fn actors_exit(&mut self) {
        for a in &mut self.actors {
            assert!(wait(a, Duration::from_secs(30)).success());
        }
    }
}

/// The same bar as `strata train`'s 15-epoch test: the algorithm code is the same.
const CLEAN: f64 = 1.8;
/// A run that lost a process mid-way (and the batches in flight with it), or ran free,
/// must still learn, as the fault tests of `tests/cli.rs` hold theirs.
const FAULTS: f64 = common::FAULT_BAR;

/// In lockstep a seed fixes the run: two clusters side by side, racing each other for the
/// cores, learn the same skills to the last digit.
#[test]
fn a_learner_and_two_actor_processes_in_lockstep_learn_the_same_skills_every_time() {
    let mut a = Cluster::start(2, &LOCKSTEP);
    let mut b = Cluster::start(2, &LOCKSTEP);
    let summary = a.finish(CLEAN);
    b.finish(CLEAN);
    let (ma, mb) = (deterministic_metrics(&a.out), deterministic_metrics(&b.out));
    assert_eq!(ma.len(), 16, "header and 15 epochs");
    assert_eq!(ma, mb, "two runs of one seed in lockstep differ");
    let lag = ma[0].split(',').position(|c| c == "policy_lag").unwrap();
    assert!(
        ma[1..]
            .iter()
            .all(|row| row.split(',').nth(lag) == Some("0")),
        "in lockstep every epoch trains on its own policy's transitions"
    );
    eprintln!("lockstep summary {summary}");
    a.actors_exit();
    b.actors_exit();
}

/// Without lockstep the actors collect without pause, each batch with the newest policy.
#[test]
fn a_learner_and_two_free_running_actor_processes_learn_skills_over_shared_memory() {
    let mut c = Cluster::start(2, &[]);
    c.finish(FAULTS);
    c.actors_exit();
}

#[test]
fn a_killed_actor_is_replaced_and_the_run_finishes() {
    let mut c = Cluster::start(2, &[]);
    wait_for_epoch(&c.out, 4, &mut c.learner);
    c.actors[0].0.kill().unwrap(); // SIGKILL, mid-batch for all it knows
    c.actors[0].0.wait().unwrap();
    let replacement = c.actor(0);
    c.actors[0] = replacement;
    c.finish(FAULTS);
}

/// In lockstep the resumed learner's first policy asks the actors for the share its
/// predecessor took with it. The actors wait a minute for a silent learner, far longer than a
/// restart takes even on a loaded machine, so that what is tested is that they carry on, not
/// how fast the new learner starts.
#[test]
fn a_killed_learner_resumes_from_its_checkpoint_and_the_actors_carry_on() {
    let mut c = Cluster::start_with(2, &LOCKSTEP, "60");
    wait_for_epoch(&c.out, 6, &mut c.learner);
    c.learner.0.kill().unwrap();
    c.learner.0.wait().unwrap();
    let before = epochs_done(&c.out);
    c.learner = Cluster::learner(&c.out, &c.run, None);
    c.finish(FAULTS);
    assert!(before >= 6);
    // The same actor processes served both learners: none gave up during the restart.
    for a in &mut c.actors {
        assert!(
            a.0.try_wait().unwrap().is_none(),
            "an actor exited while the learner restarted"
        );
    }
}
