//! Run processes as jobs of long-lived workers: the launcher of `strata up --workers`, for a
//! cluster whose learners and actors live in containers (or on hosts) of their own.
//!
//! A worker (`strata worker --role actor`) asks its coordinator for work about four times a
//! second ([`WorkerPool::work`]), saying how its job is doing. Launching a process puts a
//! job in the pool, which the next idle worker of its role takes; the process the worker
//! starts registers and beats like a forked one, with the secret its job carries. A worker
//! that stops asking for [`WORKER_TIMEOUT`] is taken for gone, and its job with it (the
//! coordinator then relaunches it: another idle worker takes it).
//!
//! ```text
//! worker:  Work(job: none)             -> START job     (the oldest waiting one of its role)
//!          Work(job: pid 8)            -> WAIT          (carry on), or TERMINATE / KILL
//!          Work(job: ended, exit 0)    -> WAIT or START (the next one)
//! ```

use crate::launcher::{Ended, Exit, LaunchError, Launched, Launcher, ProcessSpec, new_token};
use crate::role::Role;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use strata_proto::v1;
use v1::work_order::Kind;

/// A worker that has not asked for work for this long is taken for gone, with its job.
pub const WORKER_TIMEOUT: Duration = Duration::from_secs(5);
/// The longest worker name accepted.
const MAX_NAME_BYTES: usize = 256;

/// A `Work` request that is not one.
#[derive(Debug, thiserror::Error)]
#[error("{field}: {message}")]
pub struct WorkError {
    pub field: &'static str,
    pub message: String,
}

/// What a worker is to do with its job next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Signal {
    Term,
    Kill,
}

struct Job {
    /// The launcher that made it (one per run layer).
    owner: u64,
    run: i64,
    spec: ProcessSpec,
    token: String,
    /// The incarnation of the worker that took it; None while it waits for one.
    worker: Option<u64>,
    /// In the worker's process namespace; 0 until it reports one.
    pid: u32,
    /// Launched by a previous coordinator: it waits for its worker to say it still runs it.
    adopted: bool,
    /// When it was created, or taken by its worker.
    since: Instant,
    heard: Option<Instant>,
    signal: Option<Signal>,
    exit: Option<Exit>,
}

impl Job {
    fn is(&self, run: i64, role: Role, slot: u32, token: &str) -> bool {
        self.run == run
            && self.spec.role == role
            && self.spec.slot == slot
            && crate::launcher::same_secret(&self.token, token)
    }

    fn message(&self) -> v1::Job {
        v1::Job {
            run_id: self.run,
            role: v1::Role::from(self.spec.role) as i32,
            slot: self.spec.slot,
            token: self.token.clone(),
            pid: self.pid,
            ..Default::default()
        }
    }

    fn ended(&self, exit: Exit) -> Ended {
        Ended {
            spec: self.spec.clone(),
            pid: self.pid,
            exit,
            lived: self.since.elapsed(),
        }
    }
}

struct Worker {
    name: String,
    role: Role,
    seen: Instant,
}

#[derive(Default)]
struct Pool {
    /// By incarnation.
    workers: HashMap<u64, Worker>,
    /// By job number: the oldest waiting job is taken first.
    jobs: BTreeMap<u64, Job>,
    next_job: u64,
    next_launcher: u64,
}

impl Pool {
    fn alive(&self, worker: u64) -> bool {
        self.workers
            .get(&worker)
            .is_some_and(|w| w.seen.elapsed() <= WORKER_TIMEOUT)
    }
}

/// The workers of one coordinator and the jobs of all its runs.
#[derive(Clone)]
pub struct WorkerPool {
    pool: Arc<Mutex<Pool>>,
    /// Job logs are named relative to it: a worker writes them under its own data dir.
    data_root: PathBuf,
}

fn order(kind: Kind, job: v1::Job) -> v1::WorkOrder {
    v1::WorkOrder {
        kind: kind as i32,
        job: Some(job),
        ..Default::default()
    }
}

fn wait() -> v1::WorkOrder {
    v1::WorkOrder {
        kind: Kind::Wait as i32,
        ..Default::default()
    }
}

fn role_of(field: &'static str, role: i32) -> Result<Role, WorkError> {
    v1::Role::try_from(role)
        .ok()
        .and_then(|r| Role::try_from(r).ok())
        .ok_or_else(|| WorkError {
            field,
            message: format!("{role} is neither ROLE_LEARNER nor ROLE_ACTOR"),
        })
}

/// How a worker says its job ended.
fn reported_exit(job: &v1::Job) -> Exit {
    match (job.exit_code, job.signal) {
        (_, s) if s != 0 => Exit::Signal(s),
        (c, _) => Exit::Code(c),
    }
}

impl WorkerPool {
    pub fn new(data_root: &Path) -> Self {
        Self {
            pool: Arc::default(),
            data_root: data_root.to_path_buf(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Pool> {
        // Every change is made whole under the lock.
        self.pool.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The launcher of run `run`'s processes.
    pub fn launcher(&self, run: i64) -> WorkerLauncher {
        let id = {
            let mut pool = self.lock();
            pool.next_launcher += 1;
            pool.next_launcher
        };
        WorkerLauncher {
            id,
            run,
            pool: self.clone(),
        }
    }

    /// (name, role) of every worker heard from within [`WORKER_TIMEOUT`].
    pub fn workers(&self) -> Vec<(String, Role)> {
        let pool = self.lock();
        let mut all: Vec<_> = pool
            .workers
            .values()
            .filter(|w| w.seen.elapsed() <= WORKER_TIMEOUT)
            .map(|w| (w.name.clone(), w.role))
            .collect();
        all.sort();
        all
    }

    /// A worker asks for work: record what it says of its job, and tell it what to do.
    pub fn work(&self, req: &v1::WorkRequest) -> Result<v1::WorkOrder, WorkError> {
        let role = role_of("role", req.role)?;
        let invalid = |field, message: &str| WorkError {
            field,
            message: message.into(),
        };
        if req.name.trim().is_empty() || req.name.len() > MAX_NAME_BYTES {
            return Err(invalid("name", "must be 1 to 256 bytes"));
        }
        if req.incarnation == 0 {
            return Err(invalid("incarnation", "must not be 0"));
        }
        let me = req.incarnation;
        let mut pool = self.lock();
        pool.workers
            .retain(|_, w| w.seen.elapsed() <= WORKER_TIMEOUT * 12);
        let worker = pool.workers.entry(me).or_insert_with(|| Worker {
            name: req.name.clone(),
            role,
            seen: Instant::now(),
        });
        if worker.role != role {
            return Err(invalid(
                "role",
                "differs from this worker's earlier requests",
            ));
        }
        worker.seen = Instant::now();
        if let Some(reported) = &req.job {
            let job_role = role_of("job.role", reported.role)?;
            let found = pool
                .jobs
                .iter_mut()
                .find(|(_, j)| j.is(reported.run_id, job_role, reported.slot, &reported.token));
            match found {
                Some((_, job)) if job.worker.is_none_or(|w| w == me) => {
                    // An adopted job is found again through its worker.
                    job.worker = Some(me);
                    job.adopted = false;
                    job.pid = reported.pid;
                    if !reported.ended {
                        let kind = match job.signal {
                            None => Kind::Wait,
                            Some(Signal::Term) => Kind::Terminate,
                            Some(Signal::Kill) => Kind::Kill,
                        };
                        return Ok(order(kind, job.message()));
                    }
                    job.exit.get_or_insert(reported_exit(reported));
                }
                // A job no run has any more (its run ended without it, or another worker
                // holds it): it must not run on.
                _ if !reported.ended => return Ok(order(Kind::Kill, reported.clone())),
                _ => {}
            }
        }
        // Idle. A job this worker took whose START it never got is sent again (or, when it
        // is being stopped, ended); else the oldest one waiting for a worker of its role.
        let mine = pool
            .jobs
            .iter()
            .find(|(_, j)| j.worker == Some(me) && j.exit.is_none())
            .map(|(n, _)| *n);
        if let Some(job) = mine.and_then(|n| pool.jobs.get_mut(&n))
            && job.signal.is_some()
        {
            job.exit = Some(Exit::NotStarted);
        }
        let next = mine
            .filter(|n| pool.jobs.get(n).is_some_and(|j| j.exit.is_none()))
            .or_else(|| {
                pool.jobs
                    .iter()
                    .find(|(_, j)| {
                        j.worker.is_none()
                            && !j.adopted
                            && j.exit.is_none()
                            && j.signal.is_none()
                            && j.spec.role == role
                    })
                    .map(|(n, _)| *n)
            });
        let Some(job) = next.and_then(|n| pool.jobs.get_mut(&n)) else {
            return Ok(wait());
        };
        job.worker = Some(me);
        job.since = Instant::now();
        tracing::info!(run = job.run, role = %job.spec.role, slot = job.spec.slot, worker = %req.name, "job taken");
        let log = job
            .spec
            .log
            .strip_prefix(&self.data_root)
            .unwrap_or(&job.spec.log)
            .display()
            .to_string();
        Ok(v1::WorkOrder {
            kind: Kind::Start as i32,
            job: Some(job.message()),
            args: job.spec.args.clone(),
            log,
        })
    }
}

/// The jobs of one run (one layer of it), as a [`Launcher`].
pub struct WorkerLauncher {
    /// Its jobs carry it.
    id: u64,
    run: i64,
    pool: WorkerPool,
}

impl WorkerLauncher {
    fn add(&mut self, spec: ProcessSpec, token: String, adopted: bool) {
        let mut pool = self.pool.lock();
        let number = pool.next_job;
        pool.next_job += 1;
        pool.jobs.insert(
            number,
            Job {
                owner: self.id,
                run: self.run,
                spec,
                token,
                worker: None,
                pid: 0,
                adopted,
                since: Instant::now(),
                heard: None,
                signal: None,
                exit: None,
            },
        );
    }

    /// Apply `f` to this run's job in (`role`, `slot`), if there is one that has not ended.
    fn with_job<T>(&self, role: Role, slot: u32, f: impl FnOnce(&mut Job) -> T) -> Option<T> {
        let mut pool = self.pool.lock();
        pool.jobs
            .values_mut()
            .find(|j| j.owner == self.id && j.spec.role == role && j.spec.slot == slot)
            .filter(|j| j.exit.is_none())
            .map(f)
    }

    fn has_jobs(&self) -> bool {
        self.pool.lock().jobs.values().any(|j| j.owner == self.id)
    }

    /// Remove and return this run's jobs that `ended` says have ended, with how.
    fn take_ended(&mut self, ended: impl Fn(&Pool, &Job) -> Option<Exit>) -> Vec<Ended> {
        let mut pool = self.pool.lock();
        let gone: Vec<(u64, Exit)> = pool
            .jobs
            .iter()
            .filter(|(_, j)| j.owner == self.id)
            .filter_map(|(n, j)| ended(&pool, j).map(|e| (*n, e)))
            .collect();
        gone.into_iter()
            .filter_map(|(n, exit)| pool.jobs.remove(&n).map(|j| j.ended(exit)))
            .collect()
    }
}

impl Launcher for WorkerLauncher {
    fn launch(&mut self, spec: ProcessSpec) -> Result<Launched, LaunchError> {
        let token = new_token()?;
        self.add(spec, token.clone(), false);
        Ok(Launched { pid: 0, token })
    }

    /// The job waits for a worker to report that it runs it; none within
    /// [`WORKER_TIMEOUT`]: gone.
    fn adopt(&mut self, spec: ProcessSpec, launched: Launched) {
        self.add(spec, launched.token, true);
    }

    fn running(&self) -> Vec<(Role, u32, u32)> {
        let pool = self.pool.lock();
        pool.jobs
            .values()
            .filter(|j| j.owner == self.id && j.exit.is_none())
            .map(|j| (j.spec.role, j.spec.slot, j.pid))
            .collect()
    }

    fn host(&self, role: Role, slot: u32) -> Option<String> {
        let pool = self.pool.lock();
        pool.jobs
            .values()
            .find(|j| j.owner == self.id && j.spec.role == role && j.spec.slot == slot)
            .map(|j| {
                j.worker
                    .and_then(|w| pool.workers.get(&w))
                    .map(|w| w.name.clone())
                    .unwrap_or_default()
            })
    }

    /// The pid a process registers with is its own, which its worker may not have reported
    /// yet: any pid matches until it has. An adopted job is a member before its worker has
    /// found it again (its heartbeats may come first).
    fn is_member(&self, role: Role, slot: u32, pid: u32, token: &str) -> bool {
        let pool = self.pool.lock();
        pool.jobs.values().any(|j| {
            j.owner == self.id
                && j.is(self.run, role, slot, token)
                && (j.worker.is_some() || j.adopted)
                && j.exit.is_none()
                && (j.pid == 0 || j.pid == pid)
        })
    }

    fn heartbeat(&mut self, role: Role, slot: u32, pid: u32, token: &str) -> bool {
        if !self.is_member(role, slot, pid, token) {
            return false;
        }
        self.with_job(role, slot, |j| j.heard = Some(Instant::now()))
            .is_some()
    }

    fn terminate(&self, role: Role, slot: u32) -> bool {
        self.with_job(role, slot, |j| {
            j.signal.get_or_insert(Signal::Term);
        })
        .is_some()
    }

    fn reap(&mut self, silence: Duration) -> Result<Vec<Ended>, LaunchError> {
        let ended = self.take_ended(|pool, j| {
            if let Some(exit) = j.exit {
                return Some(exit);
            }
            match j.worker {
                Some(w) if !pool.alive(w) => Some(Exit::WorkerLost),
                Some(_) if j.heard.unwrap_or(j.since).elapsed() > silence => {
                    Some(Exit::Silent(silence))
                }
                None if j.adopted && j.since.elapsed() > WORKER_TIMEOUT => Some(Exit::Gone),
                _ => None,
            }
        });
        // A silent job's worker hears KILL at its next request: the job is no run's any more.
        for e in &ended {
            if let Exit::Silent(_) | Exit::WorkerLost = e.exit {
                tracing::warn!(run = self.run, role = %e.spec.role, slot = e.spec.slot, exit = %e.exit, "job lost");
            }
        }
        Ok(ended)
    }

    fn stop_all(&mut self, grace: Duration) -> Result<Vec<Ended>, LaunchError> {
        let mut ended = self.take_ended(|_, j| {
            (j.worker.is_none() && j.exit.is_none()).then_some(Exit::NotStarted)
        });
        let signal_all = |s: Signal, me: &Self| {
            let mut pool = me.pool.lock();
            for j in pool.jobs.values_mut().filter(|j| j.owner == me.id) {
                j.signal = Some(s);
            }
        };
        signal_all(Signal::Term, self);
        let never = Duration::MAX;
        let start = Instant::now();
        ended.extend(self.reap(never)?);
        while self.has_jobs() && start.elapsed() < grace {
            std::thread::sleep(Duration::from_millis(20));
            ended.extend(self.reap(never)?);
        }
        // What still runs is killed; its worker reports the kill, or is lost.
        signal_all(Signal::Kill, self);
        let killed = Instant::now();
        while self.has_jobs() && killed.elapsed() < WORKER_TIMEOUT {
            std::thread::sleep(Duration::from_millis(20));
            ended.extend(self.reap(never)?);
        }
        ended.extend(self.take_ended(|_, j| Some(j.exit.unwrap_or(Exit::WorkerLost))));
        Ok(ended)
    }
}

impl Drop for WorkerLauncher {
    /// Jobs nobody follows any more: their workers are told to kill them.
    fn drop(&mut self) {
        let id = self.id;
        self.pool.lock().jobs.retain(|_, j| j.owner != id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(role: Role, slot: u32) -> ProcessSpec {
        ProcessSpec {
            role,
            slot,
            program: "strata-actor".into(),
            args: vec!["--run-id".into(), "1".into()],
            coordinator: Some("http://coordinator:1".into()),
            env: vec![("STRATA_TOKEN".into(), "cluster".into())],
            log: format!("/data/runs/1-{role}-{slot}.log").into(),
        }
    }

    fn ask(pool: &WorkerPool, worker: u64, role: Role, job: Option<v1::Job>) -> v1::WorkOrder {
        pool.work(&v1::WorkRequest {
            name: format!("w{worker}"),
            role: v1::Role::from(role) as i32,
            incarnation: worker,
            job,
        })
        .unwrap()
    }

    fn kind(o: &v1::WorkOrder) -> Kind {
        Kind::try_from(o.kind).unwrap()
    }

    /// The job of a START, as its worker reports it once it runs with `pid`.
    fn running(o: &v1::WorkOrder, pid: u32) -> v1::Job {
        v1::Job {
            pid,
            ..o.job.clone().unwrap()
        }
    }

    #[test]
    fn idle_workers_take_the_oldest_job_of_their_role_and_report_it_to_its_end() {
        let pool = WorkerPool::new(Path::new("/data"));
        let mut run = pool.launcher(1);
        let actor0 = run.launch(spec(Role::Actor, 0)).unwrap();
        run.launch(spec(Role::Actor, 1)).unwrap();
        let learner = run.launch(spec(Role::Learner, 0)).unwrap();
        assert_eq!(run.host(Role::Actor, 0).as_deref(), Some(""), "waiting");
        assert!(
            !run.is_member(Role::Actor, 0, 5, &actor0.token),
            "not a member before a worker took it"
        );

        let start = ask(&pool, 7, Role::Actor, None);
        assert_eq!(kind(&start), Kind::Start);
        let job = start.job.clone().unwrap();
        assert_eq!((job.slot, job.token.as_str()), (0, actor0.token.as_str()));
        assert_eq!(
            start.args,
            ["--run-id", "1"],
            "no cluster token, no coordinator URL"
        );
        assert_eq!(start.log, "runs/1-actor-0.log", "relative to the data dir");
        // The learner's worker gets the learner, not an actor.
        let l = ask(&pool, 8, Role::Learner, None);
        assert_eq!(l.job.as_ref().unwrap().token, learner.token);
        // A START whose reply was lost is sent again.
        assert_eq!(ask(&pool, 7, Role::Actor, None).job, start.job);

        // The process registers with its own pid before its worker reports it.
        assert!(run.is_member(Role::Actor, 0, 42, &actor0.token));
        let beat = ask(&pool, 7, Role::Actor, Some(running(&start, 42)));
        assert_eq!(kind(&beat), Kind::Wait);
        assert!(!run.is_member(Role::Actor, 0, 41, &actor0.token));
        assert!(run.heartbeat(Role::Actor, 0, 42, &actor0.token));
        assert_eq!(run.host(Role::Actor, 0).as_deref(), Some("w7"));
        assert!(run.reap(Duration::from_secs(60)).unwrap().is_empty());

        // It ends; its worker takes the next actor job at once.
        let ended = v1::Job {
            ended: true,
            exit_code: 1,
            ..running(&start, 42)
        };
        let next = ask(&pool, 7, Role::Actor, Some(ended));
        assert_eq!((kind(&next), next.job.unwrap().slot), (Kind::Start, 1));
        let gone = run.reap(Duration::from_secs(60)).unwrap();
        assert_eq!(
            gone.iter()
                .map(|e| (e.spec.slot, e.exit, e.pid))
                .collect::<Vec<_>>(),
            [(0, Exit::Code(1), 42)]
        );
    }

    #[test]
    fn a_lost_worker_loses_its_job_and_a_job_no_run_has_is_killed() {
        let pool = WorkerPool::new(Path::new("/data"));
        let mut run = pool.launcher(1);
        run.launch(spec(Role::Actor, 0)).unwrap();
        let start = ask(&pool, 7, Role::Actor, None);
        // The worker (its container) vanished: after WORKER_TIMEOUT its job is lost.
        pool.lock().workers.get_mut(&7).unwrap().seen -= WORKER_TIMEOUT + Duration::from_millis(1);
        let gone = run.reap(Duration::from_secs(60)).unwrap();
        assert_eq!(gone[0].exit, Exit::WorkerLost);
        assert!(run.running().is_empty());
        // Should it come back still running the job, it is told to kill it.
        let back = ask(&pool, 7, Role::Actor, Some(running(&start, 9)));
        assert_eq!(kind(&back), Kind::Kill);
        // A job that beats no more is killed through its worker.
        let replacement = run.launch(spec(Role::Actor, 0)).unwrap();
        let start = ask(&pool, 9, Role::Actor, None);
        assert_eq!(start.job.as_ref().unwrap().token, replacement.token);
        std::thread::sleep(Duration::from_millis(30));
        let silent = run.reap(Duration::from_millis(10)).unwrap();
        assert_eq!(silent[0].exit, Exit::Silent(Duration::from_millis(10)));
        assert_eq!(
            kind(&ask(&pool, 9, Role::Actor, Some(running(&start, 3)))),
            Kind::Kill
        );
        // Bad requests are named.
        let err = pool
            .work(&v1::WorkRequest {
                name: "w".into(),
                role: 0,
                incarnation: 1,
                job: None,
            })
            .unwrap_err();
        assert_eq!(err.field, "role");
    }

    #[test]
    fn stopping_a_run_terminates_its_jobs_and_drops_those_no_worker_took() {
        let pool = WorkerPool::new(Path::new("/data"));
        let mut run = pool.launcher(1);
        let mut other = pool.launcher(2);
        run.launch(spec(Role::Learner, 0)).unwrap();
        run.launch(spec(Role::Actor, 0)).unwrap();
        other.launch(spec(Role::Actor, 0)).unwrap();
        let start = ask(&pool, 7, Role::Learner, None);
        let worker = {
            let pool = pool.clone();
            std::thread::spawn(move || {
                // The worker: TERMINATE, then the job ends with exit 3 (checkpointed).
                let job = running(&start, 5);
                loop {
                    let o = ask(&pool, 7, Role::Learner, Some(job.clone()));
                    if kind(&o) == Kind::Terminate {
                        let ended = v1::Job {
                            ended: true,
                            exit_code: 3,
                            ..job
                        };
                        return ask(&pool, 7, Role::Learner, Some(ended));
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            })
        };
        let mut ended = run.stop_all(Duration::from_secs(5)).unwrap();
        ended.sort_by_key(|e| e.spec.role);
        assert_eq!(
            ended.iter().map(|e| e.exit).collect::<Vec<_>>(),
            [Exit::Code(3), Exit::NotStarted]
        );
        assert_eq!(kind(&worker.join().unwrap()), Kind::Wait);
        // The other run's job is untouched, and dropping a launcher removes only its own.
        drop(run);
        assert_eq!(other.running(), [(Role::Actor, 0, 0)]);
    }
}
