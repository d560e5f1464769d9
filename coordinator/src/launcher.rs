//! Launching a run's processes on this host, noticing when they end, and stopping them.
//! Every child is waited for (no zombies); its output goes to a log file in the run directory.

use std::fs::OpenOptions;
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error("starting {program}: {source}")]
    Spawn { program: String, source: std::io::Error },
    #[error("log file {path}: {source}")]
    Log { path: PathBuf, source: std::io::Error },
    #[error("waiting for pid {pid}: {source}")]
    Wait { pid: u32, source: std::io::Error },
}

/// One process of a run: a learner or an actor in its slot.
#[derive(Clone, Debug, PartialEq)]
pub struct ProcessSpec {
    /// "learner" or "actor".
    pub role: String,
    pub slot: u32,
    pub program: PathBuf,
    pub args: Vec<String>,
    /// stdout and stderr are appended here.
    pub log: PathBuf,
}

/// How a process ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exit {
    Code(i32),
    Signal(i32),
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
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Ended {
    pub spec: ProcessSpec,
    pub pid: u32,
    pub exit: Exit,
}

#[derive(Default)]
pub struct ProcessLauncher {
    children: Vec<(ProcessSpec, Child)>,
}

impl ProcessLauncher {
    pub fn launch(&mut self, spec: ProcessSpec) -> Result<u32, LaunchError> {
        let log = OpenOptions::new().create(true).append(true).open(&spec.log).map_err(|source| LaunchError::Log { path: spec.log.clone(), source })?;
        let err = log.try_clone().map_err(|source| LaunchError::Log { path: spec.log.clone(), source })?;
        let child = Command::new(&spec.program)
            .args(&spec.args)
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err)
            .spawn()
            .map_err(|source| LaunchError::Spawn { program: spec.program.display().to_string(), source })?;
        let pid = child.id();
        tracing::info!(role = %spec.role, slot = spec.slot, pid, "launched");
        self.children.push((spec, child));
        Ok(pid)
    }

    /// (role, slot, pid) of every child still running.
    pub fn running(&self) -> Vec<(String, u32, u32)> {
        self.children.iter().map(|(s, c)| (s.role.clone(), s.slot, c.id())).collect()
    }

    /// SIGTERM the child in (`role`, `slot`), if it is running. Returns whether it was.
    pub fn terminate(&self, role: &str, slot: u32) -> bool {
        match self.children.iter().find(|(s, _)| s.role == role && s.slot == slot) {
            Some((_, child)) => {
                // SAFETY: kill(2) with a pid we spawned and have not yet waited for.
                unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
                true
            }
            None => false,
        }
    }

    /// Wait for every child that has ended and return how each ended.
    pub fn reap(&mut self) -> Result<Vec<Ended>, LaunchError> {
        let mut ended = Vec::new();
        let mut still = Vec::new();
        for (spec, mut child) in self.children.drain(..) {
            let pid = child.id();
            match child.try_wait().map_err(|source| LaunchError::Wait { pid, source })? {
                Some(status) => ended.push(Ended { spec, pid, exit: Exit::from_status(status) }),
                None => still.push((spec, child)),
            }
        }
        self.children = still;
        Ok(ended)
    }

    /// SIGTERM every child (learners checkpoint on it), SIGKILL those still running after
    /// `grace`, and wait for all of them.
    pub fn stop_all(&mut self, grace: Duration) -> Result<Vec<Ended>, LaunchError> {
        for (_, child) in &self.children {
            // SAFETY: kill(2) with a pid we spawned and have not yet waited for.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
        }
        let start = Instant::now();
        let mut ended = self.reap()?;
        while !self.children.is_empty() && start.elapsed() < grace {
            std::thread::sleep(Duration::from_millis(20));
            ended.extend(self.reap()?);
        }
        for (spec, mut child) in self.children.drain(..) {
            let pid = child.id();
            let _ = child.kill();
            let status = child.wait().map_err(|source| LaunchError::Wait { pid, source })?;
            tracing::warn!(role = %spec.role, slot = spec.slot, pid, "did not stop within {grace:?}; killed");
            ended.push(Ended { spec, pid, exit: Exit::from_status(status) });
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
        ProcessSpec { role: "actor".into(), slot, program: "sh".into(), args: vec!["-c".into(), script.into()], log: dir.join(format!("actor-{slot}.log")) }
    }

    #[test]
    fn children_are_reaped_with_how_they_ended_and_their_output_is_logged() {
        let dir = tempfile::tempdir().unwrap();
        let mut l = ProcessLauncher::default();
        l.launch(spec(dir.path(), 0, "echo hello; exit 3")).unwrap();
        l.launch(spec(dir.path(), 1, "kill -9 $$")).unwrap();
        let sleeper = l.launch(spec(dir.path(), 2, "sleep 30")).unwrap();
        let start = Instant::now();
        let mut ended = Vec::new();
        while ended.len() < 2 && start.elapsed() < Duration::from_secs(10) {
            ended.extend(l.reap().unwrap());
            std::thread::sleep(Duration::from_millis(10));
        }
        ended.sort_by_key(|e| e.spec.slot);
        let exits: Vec<String> = ended.iter().map(|e| e.exit.to_string()).collect();
        assert_eq!(exits, vec!["exited 3", "killed by signal 9"]);
        // A zombie keeps its /proc entry until it is waited for.
        assert!(ended.iter().all(|e| !std::path::Path::new(&format!("/proc/{}", e.pid)).exists()), "reaped, not zombies");
        assert_eq!(std::fs::read_to_string(dir.path().join("actor-0.log")).unwrap(), "hello\n");
        assert_eq!(l.running(), vec![("actor".to_string(), 2, sleeper)]);
    }

    #[test]
    fn stop_all_terminates_then_kills_what_ignores_sigterm() {
        let dir = tempfile::tempdir().unwrap();
        let mut l = ProcessLauncher::default();
        l.launch(spec(dir.path(), 0, "sleep 30")).unwrap();
        // Ignores SIGTERM: only the SIGKILL after the grace period ends it.
        l.launch(spec(dir.path(), 1, "trap '' TERM; while true; do sleep 0.05; done")).unwrap();
        std::thread::sleep(Duration::from_millis(200));
        let start = Instant::now();
        let mut ended = l.stop_all(Duration::from_millis(500)).unwrap();
        ended.sort_by_key(|e| e.spec.slot);
        assert_eq!(ended.iter().map(|e| e.exit).collect::<Vec<_>>(), vec![Exit::Signal(libc::SIGTERM), Exit::Signal(libc::SIGKILL)]);
        assert!(start.elapsed() >= Duration::from_millis(500) && start.elapsed() < Duration::from_secs(5));
        assert!(l.running().is_empty());
    }

    #[test]
    fn a_missing_program_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut l = ProcessLauncher::default();
        let bad = ProcessSpec { program: "/no/such/strata-actor".into(), ..spec(dir.path(), 0, "") };
        let err = l.launch(bad).unwrap_err().to_string();
        assert!(err.starts_with("starting /no/such/strata-actor:"), "{err}");
    }
}
