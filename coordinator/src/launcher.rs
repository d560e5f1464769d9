//! Launching a run's processes on this host, noticing when they end or fall silent, and
//! stopping them. Every child is waited for (no zombies); its output goes to a log file.
//! Processes a previous coordinator launched are adopted by pid: they are no longer our
//! children, so their end is seen from their pid disappearing or their heartbeats stopping,
//! and a pid is only signalled once `/proc` shows it still runs the same command.

use crate::role::Role;
use nix::errno::Errno;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::fs::OpenOptions;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use strata_proto::member::TOKEN_ENV;

#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error("starting {program}: {source}")]
    Spawn {
        program: String,
        source: std::io::Error,
    },
    #[error("log file {path}: {source}")]
    Log {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("waiting for pid {pid}: {source}")]
    Wait { pid: u32, source: std::io::Error },
    #[error("drawing a process secret from /dev/urandom: {0}")]
    Secret(std::io::Error),
}

/// 128 random bits in hex: the secret a launched process proves it is ours with.
pub(crate) fn new_token() -> Result<String, LaunchError> {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .map_err(LaunchError::Secret)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Compares in time independent of where the strings differ.
pub(crate) fn same_secret(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0, |acc, (x, y)| acc | (x ^ y))
            == 0
}

/// A launched process: its pid and the secret it was given (in [`TOKEN_ENV`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Launched {
    pub pid: u32,
    pub token: String,
}

/// One process of a run: a learner or an actor in its slot.
#[derive(Clone, Debug, PartialEq)]
pub struct ProcessSpec {
    pub role: Role,
    pub slot: u32,
    pub program: PathBuf,
    /// Its arguments, `--coordinator` aside.
    pub args: Vec<String>,
    /// The coordinator it reports to, as it reaches it: `--coordinator URL` after `args`.
    pub coordinator: Option<String>,
    /// Set in its environment, beside its own secret (the cluster token, TLS settings).
    pub env: Vec<(String, String)>,
    /// stdout and stderr are appended here.
    pub log: PathBuf,
}

/// How a process ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exit {
    Code(i32),
    Signal(i32),
    /// An adopted process is gone; its exit status went to its real parent.
    Gone,
    /// No heartbeat within the limit: killed.
    Silent(Duration),
    /// The worker that ran it stopped answering (its container was killed, say).
    WorkerLost,
    /// Stopped before any worker took it.
    NotStarted,
}

impl Exit {
    fn from_status(s: ExitStatus) -> Self {
        match (s.code(), s.signal()) {
            (Some(c), _) => Exit::Code(c),
            (None, Some(sig)) => Exit::Signal(sig),
            (None, None) => Exit::Code(-1),
        }
    }

    pub fn success(self) -> bool {
        self == Exit::Code(0)
    }
}

impl std::fmt::Display for Exit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Exit::Code(c) => write!(f, "exited {c}"),
            Exit::Signal(s) => write!(f, "killed by signal {s}"),
            Exit::Gone => write!(
                f,
                "ended (exit status unknown: a previous coordinator started it)"
            ),
            Exit::Silent(d) => write!(f, "no heartbeat for {} s; killed", d.as_secs()),
            Exit::WorkerLost => write!(f, "lost with its worker, which stopped answering"),
            Exit::NotStarted => write!(f, "never started: no worker took it"),
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Ended {
    pub spec: ProcessSpec,
    pub pid: u32,
    pub exit: Exit,
    /// How long it ran (since this coordinator launched or adopted it).
    pub lived: Duration,
}

struct Process {
    spec: ProcessSpec,
    pid: u32,
    token: String,
    /// None for an adopted process.
    child: Option<Child>,
    /// Ours to signal: a child, or an adopted pid that runs the command we would launch.
    ours: bool,
    since: Instant,
    heard: Option<Instant>,
}

impl Process {
    fn is(&self, role: Role, slot: u32, pid: u32, token: &str) -> bool {
        self.spec.role == role
            && self.spec.slot == slot
            && self.pid == pid
            && same_secret(&self.token, token)
    }

    /// Only ever a pid that is ours (see `ours`): never a recycled one.
    fn signal(&self, sig: Signal) {
        if self.ours {
            // It may have ended already; `reap` sees that.
            let _ = kill(pid(self.pid), sig);
        }
    }
}

fn pid(pid: u32) -> Pid {
    Pid::from_raw(pid as i32)
}

impl ProcessSpec {
    /// Every argument it is started with.
    fn command_line(&self) -> Vec<&str> {
        let mut args: Vec<&str> = self.args.iter().map(String::as_str).collect();
        if let Some(url) = &self.coordinator {
            args.extend(["--coordinator", url]);
        }
        args
    }
}

/// Whether `pid` runs the program of `spec` with its arguments, whatever `--coordinator`
/// address it was given (a coordinator may come back on another one).
fn runs_spec(pid: u32, spec: &ProcessSpec) -> bool {
    let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
        return false;
    };
    let mut argv = cmdline
        .strip_suffix(&[0])
        .unwrap_or(&cmdline)
        .split(|&b| b == 0);
    let program = spec.program.file_name().map(|n| n.as_encoded_bytes());
    let same_program = argv
        .next()
        .is_some_and(|a| program.is_some_and(|p| a.ends_with(p)));
    same_program && without_coordinator(argv).eq(spec.args.iter().map(|a| a.as_bytes()))
}

/// The arguments with `--coordinator` and its value left out.
fn without_coordinator<'a>(args: impl Iterator<Item = &'a [u8]>) -> impl Iterator<Item = &'a [u8]> {
    let mut after_flag = false;
    args.filter(move |a| {
        let flag = *a == b"--coordinator";
        !std::mem::replace(&mut after_flag, flag) && !flag
    })
}

fn pid_exists(p: u32) -> bool {
    // No signal: only whether the process exists (EPERM: it does, as someone else's).
    matches!(kill(pid(p), None), Ok(()) | Err(Errno::EPERM))
}

/// How the coordinator starts, follows and stops the processes of one run, wherever they
/// run: forked on this host ([`ProcessLauncher`]) or taken as jobs by long-lived workers
/// ([`crate::workers::WorkerLauncher`]).
pub trait Launcher: Send {
    /// Start the process `spec` describes, with a fresh secret.
    fn launch(&mut self, spec: ProcessSpec) -> Result<Launched, LaunchError>;
    /// Follow a process that a previous coordinator launched.
    fn adopt(&mut self, spec: ProcessSpec, launched: Launched);
    /// (role, slot, pid) of every process not known to have ended (pid 0: not started yet).
    fn running(&self) -> Vec<(Role, u32, u32)>;
    /// Where the process in (`role`, `slot`) runs, if it does ("" while it waits to start).
    fn host(&self, role: Role, slot: u32) -> Option<String>;
    /// Whether the process in (`role`, `slot`) has that pid and was given that secret.
    fn is_member(&self, role: Role, slot: u32, pid: u32, token: &str) -> bool;
    /// Record a heartbeat. False when no process of ours has that role, slot, pid and secret.
    fn heartbeat(&mut self, role: Role, slot: u32, pid: u32, token: &str) -> bool;
    /// SIGTERM the process in (`role`, `slot`), if it is running. Returns whether it was.
    fn terminate(&self, role: Role, slot: u32) -> bool;
    /// Every process that has ended, with how it ended; and every process silent for longer
    /// than `silence` (since its last heartbeat, or since it started when it never sent
    /// one), which is killed.
    fn reap(&mut self, silence: Duration) -> Result<Vec<Ended>, LaunchError>;
    /// SIGTERM every process (learners checkpoint on it), SIGKILL those still running after
    /// `grace`, and wait for all of them.
    fn stop_all(&mut self, grace: Duration) -> Result<Vec<Ended>, LaunchError>;
}

#[derive(Default)]
pub struct ProcessLauncher {
    processes: Vec<Process>,
}

impl ProcessLauncher {
    /// SIGKILL the process in (`role`, `slot`), if it is running; [`Launcher::reap`] sees it end.
    pub fn kill(&self, role: Role, slot: u32) {
        for p in self
            .processes
            .iter()
            .filter(|p| p.spec.role == role && p.spec.slot == slot)
        {
            p.signal(Signal::SIGKILL);
        }
    }

    /// Start `spec` with the secret `token` (a worker runs the jobs of its coordinator).
    pub fn launch_with(&mut self, spec: ProcessSpec, token: String) -> Result<u32, LaunchError> {
        let log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&spec.log)
            .map_err(|source| LaunchError::Log {
                path: spec.log.clone(),
                source,
            })?;
        let err = log.try_clone().map_err(|source| LaunchError::Log {
            path: spec.log.clone(),
            source,
        })?;
        let child = Command::new(&spec.program)
            .args(spec.command_line())
            .envs(spec.env.iter().map(|(k, v)| (k, v)))
            .env(TOKEN_ENV, &token)
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err)
            // Its own process group: a Ctrl-C at the coordinator's terminal reaches only the
            // coordinator, which then stops its children in order.
            .process_group(0)
            .spawn()
            .map_err(|source| LaunchError::Spawn {
                program: spec.program.display().to_string(),
                source,
            })?;
        let pid = child.id();
        tracing::info!(role = %spec.role, slot = spec.slot, pid, "launched");
        self.processes.push(Process {
            spec,
            pid,
            token,
            child: Some(child),
            ours: true,
            since: Instant::now(),
            heard: None,
        });
        Ok(pid)
    }
}

impl Launcher for ProcessLauncher {
    fn launch(&mut self, spec: ProcessSpec) -> Result<Launched, LaunchError> {
        let token = new_token()?;
        let pid = self.launch_with(spec, token.clone())?;
        Ok(Launched { pid, token })
    }

    /// A pid that no longer runs `spec`'s command is taken as gone at the next
    /// [`reap`](Self::reap).
    fn adopt(&mut self, spec: ProcessSpec, launched: Launched) {
        let Launched { pid, token } = launched;
        let ours = runs_spec(pid, &spec);
        tracing::info!(role = %spec.role, slot = spec.slot, pid, ours, "adopted");
        self.processes.push(Process {
            spec,
            pid,
            token,
            child: None,
            ours,
            since: Instant::now(),
            heard: None,
        });
    }

    fn running(&self) -> Vec<(Role, u32, u32)> {
        self.processes
            .iter()
            .map(|p| (p.spec.role, p.spec.slot, p.pid))
            .collect()
    }

    /// Whether the process in (`role`, `slot`) has that pid and was given that secret.
    fn host(&self, role: Role, slot: u32) -> Option<String> {
        self.processes
            .iter()
            .any(|p| p.spec.role == role && p.spec.slot == slot)
            .then(|| "local".into())
    }

    fn is_member(&self, role: Role, slot: u32, pid: u32, token: &str) -> bool {
        self.processes.iter().any(|p| p.is(role, slot, pid, token))
    }

    /// Record a heartbeat. False when no process of ours has that role, slot, pid and secret.
    fn heartbeat(&mut self, role: Role, slot: u32, pid: u32, token: &str) -> bool {
        match self
            .processes
            .iter_mut()
            .find(|p| p.is(role, slot, pid, token))
        {
            Some(p) => {
                p.heard = Some(Instant::now());
                true
            }
            None => false,
        }
    }

    /// SIGTERM the process in (`role`, `slot`), if it is running. Returns whether it was.
    fn terminate(&self, role: Role, slot: u32) -> bool {
        match self
            .processes
            .iter()
            .find(|p| p.spec.role == role && p.spec.slot == slot)
        {
            Some(p) => {
                p.signal(Signal::SIGTERM);
                true
            }
            None => false,
        }
    }

    fn reap(&mut self, silence: Duration) -> Result<Vec<Ended>, LaunchError> {
        let mut ended = Vec::new();
        let mut still = Vec::new();
        for mut p in self.processes.drain(..) {
            let exit = match &mut p.child {
                Some(child) => child
                    .try_wait()
                    .map_err(|source| LaunchError::Wait { pid: p.pid, source })?
                    .map(Exit::from_status),
                None => (!p.ours || !pid_exists(p.pid)).then_some(Exit::Gone),
            };
            let quiet = p.heard.unwrap_or(p.since).elapsed();
            match exit {
                Some(exit) => ended.push(Ended {
                    lived: p.since.elapsed(),
                    spec: p.spec,
                    pid: p.pid,
                    exit,
                }),
                None if quiet > silence => {
                    tracing::warn!(role = %p.spec.role, slot = p.spec.slot, pid = p.pid, "no heartbeat for {quiet:?}");
                    p.signal(Signal::SIGKILL);
                    match &mut p.child {
                        Some(child) => drop(
                            child
                                .wait()
                                .map_err(|source| LaunchError::Wait { pid: p.pid, source })?,
                        ),
                        // Not ours to wait for: give its parent a moment to reap it, so that a
                        // replacement does not meet it.
                        None => {
                            let start = Instant::now();
                            while pid_exists(p.pid) && start.elapsed() < Duration::from_secs(2) {
                                std::thread::sleep(Duration::from_millis(10));
                            }
                        }
                    }
                    ended.push(Ended {
                        lived: p.since.elapsed(),
                        spec: p.spec,
                        pid: p.pid,
                        exit: Exit::Silent(silence),
                    });
                }
                None => still.push(p),
            }
        }
        self.processes = still;
        Ok(ended)
    }

    /// SIGTERM every process (learners checkpoint on it), SIGKILL those still running after
    /// `grace`, and wait for all of them.
    fn stop_all(&mut self, grace: Duration) -> Result<Vec<Ended>, LaunchError> {
        for p in &self.processes {
            p.signal(Signal::SIGTERM);
        }
        let start = Instant::now();
        let never = Duration::MAX;
        let mut ended = self.reap(never)?;
        while !self.processes.is_empty() && start.elapsed() < grace {
            std::thread::sleep(Duration::from_millis(20));
            ended.extend(self.reap(never)?);
        }
        for mut p in self.processes.drain(..) {
            p.signal(Signal::SIGKILL);
            let exit = match &mut p.child {
                Some(child) => Exit::from_status(
                    child
                        .wait()
                        .map_err(|source| LaunchError::Wait { pid: p.pid, source })?,
                ),
                None => Exit::Gone,
            };
            tracing::warn!(role = %p.spec.role, slot = p.spec.slot, pid = p.pid, "did not stop within {grace:?}; killed");
            ended.push(Ended {
                lived: p.since.elapsed(),
                spec: p.spec,
                pid: p.pid,
                exit,
            });
        }
        Ok(ended)
    }
}

impl Drop for ProcessLauncher {
    fn drop(&mut self) {
        let _ = self.stop_all(Duration::from_secs(2));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(dir: &std::path::Path, slot: u32, script: &str) -> ProcessSpec {
        ProcessSpec {
            role: Role::Actor,
            slot,
            program: "sh".into(),
            args: vec!["-c".into(), script.into()],
            coordinator: None,
            env: Vec::new(),
            log: dir.join(format!("actor-{slot}.log")),
        }
    }

    #[test]
    fn children_are_reaped_with_how_they_ended_and_their_output_is_logged() {
        let dir = tempfile::tempdir().unwrap();
        let mut l = ProcessLauncher::default();
        l.launch(spec(dir.path(), 0, "echo hello; exit 3")).unwrap();
        l.launch(spec(dir.path(), 1, "kill -9 $$")).unwrap();
        let sleeper = l.launch(spec(dir.path(), 2, "sleep 30")).unwrap().pid;
        let start = Instant::now();
        let mut ended = Vec::new();
        while ended.len() < 2 && start.elapsed() < Duration::from_secs(10) {
            ended.extend(l.reap(Duration::from_secs(60)).unwrap());
            std::thread::sleep(Duration::from_millis(10));
        }
        ended.sort_by_key(|e| e.spec.slot);
        let exits: Vec<String> = ended.iter().map(|e| e.exit.to_string()).collect();
        assert_eq!(exits, vec!["exited 3", "killed by signal 9"]);
        // A zombie keeps its /proc entry until it is waited for.
        assert!(
            ended
                .iter()
                .all(|e| !std::path::Path::new(&format!("/proc/{}", e.pid)).exists()),
            "reaped, not zombies"
        );
        assert_eq!(
            std::fs::read_to_string(dir.path().join("actor-0.log")).unwrap(),
            "hello\n"
        );
        assert_eq!(l.running(), vec![(Role::Actor, 2, sleeper)]);
    }

    #[test]
    fn stop_all_terminates_then_kills_what_ignores_sigterm() {
        let dir = tempfile::tempdir().unwrap();
        let mut l = ProcessLauncher::default();
        l.launch(spec(dir.path(), 0, "sleep 30")).unwrap();
        // Ignores SIGTERM: only the SIGKILL after the grace period ends it.
        l.launch(spec(
            dir.path(),
            1,
            "trap '' TERM; echo trapped; while true; do sleep 0.05; done",
        ))
        .unwrap();
        // Signalled before its trap is in place, the shell would die of SIGTERM.
        let log = dir.path().join("actor-1.log");
        let waiting = Instant::now();
        while std::fs::read_to_string(&log).unwrap_or_default() != "trapped\n" {
            assert!(waiting.elapsed() < Duration::from_secs(60), "no trap");
            std::thread::sleep(Duration::from_millis(10));
        }
        let start = Instant::now();
        let mut ended = l.stop_all(Duration::from_millis(500)).unwrap();
        ended.sort_by_key(|e| e.spec.slot);
        assert_eq!(
            ended.iter().map(|e| e.exit).collect::<Vec<_>>(),
            vec![
                Exit::Signal(Signal::SIGTERM as i32),
                Exit::Signal(Signal::SIGKILL as i32)
            ]
        );
        // At least the grace period; the upper bound only catches a stop that never ends.
        assert!(
            start.elapsed() >= Duration::from_millis(500)
                && start.elapsed() < Duration::from_secs(60)
        );
        assert!(l.running().is_empty());
    }

    #[test]
    fn a_silent_process_is_killed_and_one_that_beats_is_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        let mut l = ProcessLauncher::default();
        let silent = l.launch(spec(dir.path(), 0, "sleep 30")).unwrap().pid;
        let beating = l.launch(spec(dir.path(), 1, "sleep 30")).unwrap();
        // The beating one beats right before each reap: only a stall of the whole silence
        // limit (2 s) between two adjacent calls could make it look silent.
        let silence = Duration::from_secs(2);
        let start = Instant::now();
        let mut ended = Vec::new();
        while ended.is_empty() {
            assert!(l.heartbeat(Role::Actor, 1, beating.pid, &beating.token));
            ended = l.reap(silence).unwrap();
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(start.elapsed() >= silence);
        assert_eq!(
            (ended[0].pid, ended[0].exit),
            (silent, Exit::Silent(silence))
        );
        assert_eq!(l.running(), vec![(Role::Actor, 1, beating.pid)]);
        assert!(
            !l.heartbeat(Role::Actor, 1, beating.pid + 1, &beating.token),
            "a pid that is not the slot's is not a member"
        );
        assert!(
            !l.heartbeat(Role::Actor, 1, beating.pid, "")
                && !l.is_member(Role::Actor, 1, beating.pid, &"0".repeat(32)),
            "nor is the right pid without its secret"
        );
        assert!(l.is_member(Role::Actor, 1, beating.pid, &beating.token));
    }

    #[test]
    fn an_adopted_process_is_signalled_only_if_it_runs_the_same_command() {
        let dir = tempfile::tempdir().unwrap();
        // As a previous coordinator would have started it; this test is its parent.
        let ready = dir.path().join("ready");
        let script = format!(
            "trap 'exit 0' TERM; touch {}; while true; do sleep 0.05; done",
            ready.display()
        );
        let s = ProcessSpec {
            args: vec!["-c".into(), script.clone(), "--run".into(), "7".into()],
            coordinator: Some("http://old:1".into()),
            ..spec(dir.path(), 0, "")
        };
        // Killed when the test ends, passed or not.
        struct Guard(Child);
        impl Drop for Guard {
            fn drop(&mut self) {
                let _ = self.0.kill();
                let _ = self.0.wait();
            }
        }
        let mut guard = Guard(Command::new("sh").args(s.command_line()).spawn().unwrap());
        let other = &mut guard.0;
        while !ready.exists() {
            std::thread::sleep(Duration::from_millis(5));
        }
        // Its coordinator came back on another address: still the same command.
        let mut l = ProcessLauncher::default();
        let mut moved = s.clone();
        moved.coordinator = Some("http://new:2".into());
        let as_launched = |pid| Launched {
            pid,
            token: "t".into(),
        };
        l.adopt(moved, as_launched(other.id()));
        // The same pid, but another command (another run's): not ours, so taken as gone and
        // never signalled.
        let mut wrong = ProcessLauncher::default();
        let elsewhere = ProcessSpec {
            args: vec!["-c".into(), script, "--run".into(), "8".into()],
            ..s
        };
        wrong.adopt(elsewhere, as_launched(other.id()));
        assert_eq!(
            wrong.reap(Duration::from_secs(60)).unwrap()[0].exit,
            Exit::Gone
        );
        drop(wrong);
        assert!(other.try_wait().unwrap().is_none(), "left alone");

        assert!(
            l.reap(Duration::from_secs(60)).unwrap().is_empty(),
            "still running"
        );
        assert!(l.terminate(Role::Actor, 0));
        let status = other.wait().unwrap();
        assert!(status.success(), "it got our SIGTERM: {status}");
        assert_eq!(l.reap(Duration::from_secs(60)).unwrap()[0].exit, Exit::Gone);
    }

    #[test]
    fn each_process_gets_its_own_secret_in_its_environment_only() {
        let dir = tempfile::tempdir().unwrap();
        let mut l = ProcessLauncher::default();
        let script = format!("echo \"${TOKEN_ENV}\"; echo \"$0 $*\"");
        let a = l.launch(spec(dir.path(), 0, &script)).unwrap();
        let b = l.launch(spec(dir.path(), 1, &script)).unwrap();
        assert_eq!(a.token.len(), 32);
        assert_ne!(a.token, b.token);
        let start = Instant::now();
        let mut ended = 0;
        while ended < 2 && start.elapsed() < Duration::from_secs(10) {
            ended += l.reap(Duration::from_secs(60)).unwrap().len();
            std::thread::sleep(Duration::from_millis(10));
        }
        let log = std::fs::read_to_string(dir.path().join("actor-0.log")).unwrap();
        let mut lines = log.lines();
        assert_eq!(lines.next(), Some(a.token.as_str()));
        assert!(!lines.next().unwrap().contains(&a.token), "not in argv");
    }

    #[test]
    fn a_missing_program_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut l = ProcessLauncher::default();
        let bad = ProcessSpec {
            program: "/no/such/strata-actor".into(),
            ..spec(dir.path(), 0, "")
        };
        let err = l.launch(bad).unwrap_err().to_string();
        assert!(err.starts_with("starting /no/such/strata-actor:"), "{err}");
    }
}
