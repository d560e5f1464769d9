//! The learner's threads (the config's `learner_threads`): inside [`Threads::busy`], an
//! update's independent pieces ([`join`], [`map`]: the twin critics, the two target critics,
//! a layer's weight and input gradients, the optimisers' tensors) run side by side. Each
//! piece runs whole on one thread, doing what it does on one, so the results do not depend
//! on the count. Matrix products are never split: at a few hundred rows splitting one costs
//! more than the second core gives.
//!
//! The pieces take 0.1 to 1 ms, and waking a sleeping thread costs about 0.1 ms on these
//! virtual machines (rayon's workers sleep between pieces: two threads were slower than
//! one). So the helpers spin while the caller is inside [`Threads::busy`] and for a moment
//! after a piece, and sleep otherwise.

use std::any::Any;
use std::cell::RefCell;
use std::collections::VecDeque;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::PoisonError;
use std::time::{Duration, Instant};
use sync::{
    Arc, AtomicBool, AtomicUsize, Condvar, JoinHandle, Mutex, MutexGuard, Ordering, spin_loop,
};

/// std's primitives, or loom's where `nn/loom` model-checks this file (`--cfg loom`,
/// scripts/loom.sh): every interleaving of a caller, its helpers and their sleeps.
#[cfg(not(loom))]
mod sync {
    pub use std::hint::spin_loop;
    pub use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    pub use std::sync::{Arc, Condvar, Mutex, MutexGuard};
    pub use std::thread::{Builder, JoinHandle};
}
#[cfg(loom)]
mod sync {
    pub use loom::hint::spin_loop;
    pub use loom::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    pub use loom::sync::{Arc, Condvar, Mutex, MutexGuard};
    pub use loom::thread::{Builder, JoinHandle};
}

/// How long a helper spins after its last piece before it sleeps.
const SPIN: Duration = Duration::from_millis(1);

/// A piece handed to a helper; its borrows outlive it (see [`Team::run`]).
type Job = Box<dyn FnOnce() + Send + 'static>;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

#[derive(Default)]
struct Shared {
    queue: Mutex<VecDeque<Job>>,
    queued: AtomicUsize,
    /// Callers inside [`Threads::busy`].
    busy: AtomicUsize,
    sleepers: AtomicUsize,
    park: Mutex<()>,
    wake: Condvar,
    shutdown: AtomicBool,
}

impl Shared {
    fn pop(&self) -> Option<Job> {
        if self.queued.load(Ordering::SeqCst) == 0 {
            return None;
        }
        let job = lock(&self.queue).pop_front();
        if job.is_some() {
            self.queued.fetch_sub(1, Ordering::SeqCst);
        }
        job
    }

    fn push(&self, job: Job) {
        lock(&self.queue).push_back(job);
        self.queued.fetch_add(1, Ordering::SeqCst);
        self.wake_sleepers();
    }

    fn wake_sleepers(&self) {
        if self.sleepers.load(Ordering::SeqCst) > 0 {
            let _guard = lock(&self.park);
            self.wake.notify_all();
        }
    }

    /// Whether a helper with nothing to do spins on rather than sleeps.
    fn keep_spinning(&self, spins: u32, last: Instant) -> bool {
        // Reading the clock every spin would cost more than the spin.
        let recently = || !spins.is_multiple_of(64) || last.elapsed() < SPIN;
        // The model checker explores every schedule; a clock would make them differ.
        self.busy.load(Ordering::SeqCst) > 0 || (!cfg!(loom) && recently())
    }

    fn helper(&self) {
        let mut last = Instant::now();
        let mut spins = 0u32;
        while !self.shutdown.load(Ordering::SeqCst) {
            if let Some(job) = self.pop() {
                job();
                last = Instant::now();
                continue;
            }
            spins = spins.wrapping_add(1);
            if self.keep_spinning(spins, last) {
                spin_loop();
                continue;
            }
            let mut guard = lock(&self.park);
            self.sleepers.fetch_add(1, Ordering::SeqCst);
            while self.queued.load(Ordering::SeqCst) == 0
                && self.busy.load(Ordering::SeqCst) == 0
                && !self.shutdown.load(Ordering::SeqCst)
            {
                guard = self
                    .wake
                    .wait(guard)
                    .unwrap_or_else(PoisonError::into_inner);
            }
            self.sleepers.fetch_sub(1, Ordering::SeqCst);
            last = Instant::now();
        }
    }
}

/// A piece's completion, and its panic if it had one.
#[derive(Default)]
struct Done {
    finished: AtomicBool,
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

struct Team {
    shared: Arc<Shared>,
    helpers: Vec<JoinHandle<()>>,
}

impl Team {
    fn new(threads: usize) -> std::io::Result<Self> {
        let shared = Arc::new(Shared::default());
        let mut team = Self {
            shared: shared.clone(),
            helpers: Vec::new(),
        };
        for i in 1..threads {
            let shared = shared.clone();
            let helper = sync::Builder::new()
                .name(format!("strata-learner-{i}"))
                .spawn(move || shared.helper())?;
            team.helpers.push(helper);
        }
        Ok(team)
    }

    fn threads(&self) -> usize {
        self.helpers.len() + 1
    }

    /// Runs `local` here and each of `remote` here or on a helper; returns once all are done.
    fn run<'a, R>(
        &self,
        local: impl FnOnce() -> R,
        remote: Vec<Box<dyn FnOnce() + Send + 'a>>,
    ) -> R {
        let done: Vec<Done> = remote.iter().map(|_| Done::default()).collect();
        for (piece, done) in remote.into_iter().zip(&done) {
            let job: Box<dyn FnOnce() + Send + '_> = Box::new(move || {
                if let Err(panic) = catch_unwind(AssertUnwindSafe(piece)) {
                    *lock(&done.panic) = Some(panic);
                }
                done.finished.store(true, Ordering::Release);
            });
            // SAFETY: the job borrows `done` and what `piece` borrows, all of which outlive
            // this call, and this call does not return (nor unwind: `local` runs under
            // catch_unwind) before every job has finished, whoever ran it. The job touches
            // nothing of this frame after it sets `finished`.
            let job: Job =
                unsafe { std::mem::transmute::<Box<dyn FnOnce() + Send + '_>, Job>(job) };
            self.shared.push(job);
        }
        let local = catch_unwind(AssertUnwindSafe(local));
        for d in &done {
            while !d.finished.load(Ordering::Acquire) {
                // Run what no helper has taken yet (ours or anyone's) rather than wait for it.
                match self.shared.pop() {
                    Some(job) => job(),
                    None => spin_loop(),
                }
            }
        }
        for d in &done {
            if let Some(panic) = lock(&d.panic).take() {
                resume_unwind(panic);
            }
        }
        local.unwrap_or_else(|panic| resume_unwind(panic))
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        self.shared.shutdown.store(true, Ordering::SeqCst);
        {
            let _guard = lock(&self.shared.park);
            self.shared.wake.notify_all();
        }
        for helper in self.helpers.drain(..) {
            let _ = helper.join();
        }
    }
}

/// A learner's threads: `Threads::new(n)` starts `n - 1` helpers (none for 1), which wait
/// for the pieces of the work [`Threads::busy`] runs. Clones share them; the last one to go
/// stops them.
#[derive(Clone, Default)]
pub struct Threads {
    team: Option<Arc<Team>>,
}

impl Threads {
    pub fn new(threads: usize) -> std::io::Result<Self> {
        Ok(Self {
            team: (threads > 1)
                .then(|| Team::new(threads).map(Arc::new))
                .transpose()?,
        })
    }

    pub fn count(&self) -> usize {
        self.team.as_ref().map_or(1, |t| t.threads())
    }

    /// Runs `f` here with the helpers spinning, ready for its pieces at once: the [`join`]s
    /// and [`map`]s on this thread inside `f` use them.
    pub fn busy<R>(&self, f: impl FnOnce() -> R) -> R {
        let Some(team) = &self.team else { return f() };
        struct Leave<'a>(&'a Shared, Option<Arc<Team>>);
        impl Drop for Leave<'_> {
            fn drop(&mut self) {
                CURRENT.with(|c| *c.borrow_mut() = self.1.take());
                self.0.busy.fetch_sub(1, Ordering::SeqCst);
            }
        }
        team.shared.busy.fetch_add(1, Ordering::SeqCst);
        team.shared.wake_sleepers();
        let previous = CURRENT.with(|c| c.borrow_mut().replace(team.clone()));
        let _leave = Leave(&team.shared, previous);
        f()
    }
}

#[cfg(not(loom))]
thread_local! {
    /// The team of the [`Threads::busy`] this thread is in, if any.
    static CURRENT: RefCell<Option<Arc<Team>>> = const { RefCell::new(None) };
}
#[cfg(loom)]
loom::thread_local! {
    static CURRENT: RefCell<Option<Arc<Team>>> = RefCell::new(None);
}

fn team() -> Option<Arc<Team>> {
    CURRENT.with(|c| c.borrow().clone())
}

/// `(a(), b())`: inside [`Threads::busy`] `b` runs on a helper while `a` runs here (or here
/// after `a`, when no helper took it); elsewhere both run here.
pub fn join<A, B: Send>(a: impl FnOnce() -> A, b: impl FnOnce() -> B + Send) -> (A, B) {
    let Some(team) = team() else {
        return (a(), b());
    };
    let mut b_result = None;
    let a_result = team.run(a, vec![Box::new(|| b_result = Some(b()))]);
    (a_result, b_result.expect("the second half ran"))
}

/// `f` of every item, the items split evenly over the threads inside [`Threads::busy`], the
/// results in order.
pub fn map<T: Send, R: Send>(items: Vec<T>, f: impl Fn(T) -> R + Sync) -> Vec<R> {
    let team = match team() {
        Some(team) if items.len() > 1 => team,
        _ => return items.into_iter().map(f).collect(),
    };
    let per = items.len().div_ceil(team.threads());
    let mut chunks: Vec<Vec<T>> = Vec::new();
    let mut items = items.into_iter().peekable();
    while items.peek().is_some() {
        chunks.push(items.by_ref().take(per).collect());
    }
    // At least two items, so at least one chunk: the first runs here.
    let first = chunks.remove(0);
    let f = &f;
    let mut rest: Vec<Vec<R>> = chunks.iter().map(|_| Vec::new()).collect();
    let remote: Vec<Box<dyn FnOnce() + Send + '_>> = chunks
        .into_iter()
        .zip(rest.iter_mut())
        .map(|(chunk, out)| {
            Box::new(move || *out = chunk.into_iter().map(f).collect())
                as Box<dyn FnOnce() + Send + '_>
        })
        .collect();
    let mut results: Vec<R> = team.run(|| first.into_iter().map(f).collect(), remote);
    results.extend(rest.into_iter().flatten());
    results
}

#[cfg(all(test, not(loom)))]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_order_for_any_count() {
        for count in [1, 2, 3] {
            let threads = Threads::new(count).unwrap();
            assert_eq!(threads.count(), count);
            for len in [0, 1, 2, 5, 100] {
                let squares = threads.busy(|| map((0..len).collect(), |i: u64| i * i));
                assert_eq!(squares, (0..len).map(|i| i * i).collect::<Vec<_>>());
            }
            assert_eq!(threads.busy(|| join(|| 1, || "two")), (1, "two"));
        }
    }

    #[test]
    fn the_second_half_runs_on_a_helper_inside_busy_only() {
        let threads = Threads::new(2).unwrap();
        let here = std::thread::current().id();
        let elsewhere = |wait: bool| {
            // The first half waits until the second has been taken, so a spinning helper
            // takes it (the caller would run it only after its own half).
            let taken = AtomicBool::new(false);
            let (_, id) = join(
                || {
                    let until = Instant::now() + Duration::from_secs(10);
                    while wait && !taken.load(Ordering::SeqCst) && Instant::now() < until {
                        std::hint::spin_loop();
                    }
                },
                || {
                    taken.store(true, Ordering::SeqCst);
                    std::thread::current().id()
                },
            );
            id != here
        };
        assert!(threads.busy(|| elsewhere(true)));
        assert!(!elsewhere(false), "outside busy everything runs here");
    }

    #[test]
    fn a_panic_in_either_half_reaches_the_caller() {
        let threads = Threads::new(2).unwrap();
        for second in [false, true] {
            let caught = catch_unwind(AssertUnwindSafe(|| {
                threads.busy(|| {
                    join(
                        || assert!(second, "first half"),
                        || assert!(!second, "second half"),
                    )
                })
            }));
            assert!(caught.is_err());
        }
        // The team still works after a panic.
        assert_eq!(threads.busy(|| join(|| 1, || 2)), (1, 2));
    }
}

/// Run by scripts/loom.sh: loom runs each body once per interleaving of its threads' atomic
/// operations and locks (up to `PREEMPTIONS` forced switches), so an order in which a caller
/// returns before a helper has finished with its borrows, a lost wake-up, or a helper that
/// never stops would show up as a failed assertion, a deadlock or a leak.
#[cfg(all(test, loom))]
mod model {
    use super::*;

    const PREEMPTIONS: usize = 3;

    fn check(body: impl Fn() + Sync + Send + 'static) {
        let mut model = loom::model::Builder::new();
        model.preemption_bound = Some(PREEMPTIONS);
        model.check(body);
    }

    #[test]
    fn both_halves_of_a_join_run_once_and_are_done_when_it_returns() {
        check(|| {
            let threads = Threads::new(2).unwrap();
            // Atomics, so that the checker can switch threads inside each half too.
            let (a, b) = (AtomicUsize::new(0), AtomicUsize::new(0));
            let add = |n: &AtomicUsize| n.fetch_add(1, Ordering::SeqCst);
            let out = threads.busy(|| join(|| add(&a), || add(&b)));
            let now = (a.load(Ordering::SeqCst), b.load(Ordering::SeqCst));
            assert_eq!((out, now), ((0, 0), (1, 1)));
        });
    }

    #[test]
    fn a_map_over_a_team_gives_every_result_in_order() {
        check(|| {
            let threads = Threads::new(2).unwrap();
            let squares = threads.busy(|| map(vec![1u32, 2, 3], |i| i * i));
            assert_eq!(squares, [1, 4, 9]);
        });
    }

    #[test]
    fn a_helper_asleep_between_two_calls_wakes_for_the_second() {
        check(|| {
            let threads = Threads::new(2).unwrap();
            assert_eq!(threads.busy(|| join(|| 1, || 2)), (1, 2));
            assert_eq!(threads.busy(|| join(|| 3, || 4)), (3, 4));
        });
    }
}
