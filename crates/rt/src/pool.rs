//! Fixed worker pool for stage-parallel work (ipc-rt.md §4.4).
//!
//! Threads are created once. `run` publishes a job by bumping a generation word that also holds
//! the task count and the next task index; the caller and the workers claim indices from that
//! word with a compare-exchange, so tasks balance themselves and a late worker can never claim a
//! task of a finished dispatch. `run_on_each` instead gives thread k task k (data that stays in
//! one core's cache), admitting a worker only while the caller's own task runs. Workers spin for
//! a bounded window, then park; a dispatch unparks only parked workers. Nothing allocates or
//! locks in the steady state.

use serde::{Deserialize, Serialize};
use std::any::Any;
use std::cell::UnsafeCell;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{JoinHandle, Thread};
use std::time::{Duration, Instant};

use crate::sched::{self, RtError, StepStatus, ThreadRtReport};

/// Largest `n_tasks` of one `run` (the index field of the dispatch word is 16 bits, and its
/// largest value marks an on-each dispatch).
pub const MAX_TASKS: usize = u16::MAX as usize - 1;

/// Pool settings.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoolSettings {
    /// Threads in total, including the caller of `run`. 1 = everything on the caller.
    pub n_threads: usize,
    /// Core per worker (length 0 = no pinning, else `n_threads - 1`). Pin the caller yourself
    /// with [`sched::pin_current_thread`].
    pub worker_cores: Vec<usize>,
    /// SCHED_FIFO priority of the workers; refused without privileges (warned, reported).
    pub fifo_priority: Option<i32>,
    /// Fail `new` when pinning or FIFO is refused instead of degrading.
    pub require_rt: bool,
    /// How long an idle worker spins before it parks, in µs.
    pub spin_us: u64,
    /// Worker stack size in bytes.
    pub stack_bytes: usize,
    /// Stack bytes each worker touches at start-up so the hot path does not page-fault.
    pub prefault_stack_bytes: usize,
}

impl Default for PoolSettings {
    fn default() -> Self {
        Self {
            n_threads: 1,
            worker_cores: Vec::new(),
            fifo_priority: None,
            require_rt: false,
            spin_us: 200,
            stack_bytes: 2 << 20,
            prefault_stack_bytes: 256 << 10,
        }
    }
}

/// Errors of pool creation.
#[derive(Debug, thiserror::Error)]
pub enum PoolError {
    #[error("pool settings: n_threads must be in 1..={max}, got {0}", max = MAX_THREADS)]
    BadThreadCount(usize),
    #[error(
        "pool settings: worker_cores has {got} entries, expected 0 or n_threads - 1 = {expected}"
    )]
    BadCoreCount { got: usize, expected: usize },
    #[error("pool settings: prefault_stack_bytes {prefault} exceeds half of stack_bytes {stack}")]
    BadStack { prefault: usize, stack: usize },
    #[error("pool settings: {0}")]
    Rt(#[from] RtError),
    #[error("pool worker {index}: real time required but not achieved: {report:?}")]
    RtRequired {
        index: usize,
        report: ThreadRtReport,
    },
    #[error("pool worker {index}: spawn failed: {source}")]
    Spawn {
        index: usize,
        source: std::io::Error,
    },
}

impl PoolSettings {
    pub fn validate(&self) -> Result<(), PoolError> {
        if self.n_threads == 0 || self.n_threads > MAX_THREADS {
            return Err(PoolError::BadThreadCount(self.n_threads));
        }
        let nw = self.n_threads - 1;
        if !self.worker_cores.is_empty() && self.worker_cores.len() != nw {
            return Err(PoolError::BadCoreCount {
                got: self.worker_cores.len(),
                expected: nw,
            });
        }
        if self.prefault_stack_bytes > self.stack_bytes / 2 {
            return Err(PoolError::BadStack {
                prefault: self.prefault_stack_bytes,
                stack: self.stack_bytes,
            });
        }
        if let Some(p) = self.fifo_priority {
            sched::validate_priority(p)?;
        }
        for &c in &self.worker_cores {
            sched::validate_core(c)?;
        }
        Ok(())
    }
}

#[repr(align(128))]
struct Padded<T>(T);

type Job = *const (dyn Fn(usize) + Sync + 'static);

// Dispatch word: generation (32 bits) | n_tasks (16) | next index (16).
fn pack(generation: u32, n: usize, next: usize) -> u64 {
    ((generation as u64) << 32) | ((n as u64) << 16) | next as u64
}
fn generation_of(w: u64) -> u32 {
    (w >> 32) as u32
}
/// Next-index value of a dispatch in which thread k runs task k (see [`WorkerPool::run_on_each`]):
/// no claim can succeed on it.
const ON_EACH: usize = u16::MAX as usize;
/// Members bit: the caller no longer admits workers to the on-each dispatch.
const CLOSED: u64 = 1 << 31;
/// Most workers an on-each dispatch can take (one members bit each).
const MAX_ON_EACH_WORKERS: usize = 31;
/// Most threads of a pool, the caller included (see [`WorkerPool::run_on_each`]).
pub const MAX_THREADS: usize = MAX_ON_EACH_WORKERS + 1;
fn is_on_each(w: u64) -> bool {
    (w & 0xffff) as usize == ON_EACH
}

struct Shared {
    word: Padded<AtomicU64>,
    completed: Padded<AtomicUsize>,
    /// Of the running on-each dispatch: generation (32 bits) | closed (bit 31) | the workers
    /// that joined it (bits 0..31).
    members: Padded<AtomicU64>,
    /// Written by the caller before the word is published; read only after a successful claim,
    /// which proves the dispatch that wrote it is still running.
    job: UnsafeCell<Option<Job>>,
    panicked: AtomicBool,
    panic_payload: Mutex<Option<Box<dyn Any + Send>>>,
    shutdown: AtomicBool,
    parked: Box<[Padded<AtomicBool>]>,
    spin: Duration,
}

// SAFETY: `job` is only written by the single active caller while no claim of the previous
// dispatch can succeed (see `run`), and only read after a successful claim.
unsafe impl Sync for Shared {}
// SAFETY: as above; the raw job pointer is only dereferenced during its dispatch.
unsafe impl Send for Shared {}

impl Shared {
    fn claim(&self, generation: u32) -> Option<usize> {
        let mut w = self.word.0.load(Ordering::Acquire);
        loop {
            let n = ((w >> 16) & 0xffff) as usize;
            let i = (w & 0xffff) as usize;
            if generation_of(w) != generation || i >= n {
                return None;
            }
            match self
                .word
                .0
                .compare_exchange_weak(w, w + 1, Ordering::AcqRel, Ordering::Acquire)
            {
                Ok(_) => return Some(i),
                Err(cur) => w = cur,
            }
        }
    }

    fn work(&self, generation: u32) {
        while self.work_one(generation) {}
    }

    /// Worker `k` joins the on-each dispatch `generation`; false when the caller has closed it
    /// (its own task is done and it no longer waits for workers that have not started).
    fn join_on_each(&self, generation: u32, k: usize) -> bool {
        let mut m = self.members.0.load(Ordering::Acquire);
        loop {
            if (m >> 32) as u32 != generation || m & CLOSED != 0 {
                return false;
            }
            match self.members.0.compare_exchange_weak(
                m,
                m | (1 << k),
                Ordering::AcqRel,
                Ordering::Acquire,
            ) {
                Ok(_) => return true,
                Err(cur) => m = cur,
            }
        }
    }

    /// Runs task `i` of an on-each dispatch its worker joined.
    fn work_on_each(&self, i: usize) {
        // SAFETY: the worker joined before the caller closed the dispatch, and the caller
        // waits for every worker that joined, so the job stored for it is alive.
        let job = unsafe { (*self.job.get()).unwrap_unchecked() };
        // SAFETY: see above.
        let r = catch_unwind(AssertUnwindSafe(|| unsafe { (*job)(i) }));
        if let Err(p) = r {
            self.record_panic(p);
        }
        self.completed.0.fetch_add(1, Ordering::Release);
    }

    /// Claims and runs one task of `generation`; false when none is left.
    fn work_one(&self, generation: u32) -> bool {
        let Some(i) = self.claim(generation) else {
            return false;
        };
        // SAFETY: the claim succeeded, so the dispatch that stored this job is still running
        // and its closure is alive (the caller waits for `completed`).
        let job = unsafe { (*self.job.get()).unwrap_unchecked() };
        // SAFETY: see above.
        let r = catch_unwind(AssertUnwindSafe(|| unsafe { (*job)(i) }));
        if let Err(p) = r {
            self.record_panic(p);
        }
        self.completed.0.fetch_add(1, Ordering::Release);
        true
    }

    #[cold]
    fn record_panic(&self, p: Box<dyn Any + Send>) {
        let mut slot = self.panic_payload.lock().unwrap_or_else(|e| e.into_inner());
        if slot.is_none() {
            *slot = Some(p);
        }
        self.panicked.store(true, Ordering::Release);
    }
}

fn worker_loop(sh: &Shared, k: usize) {
    // The word starts at generation 0 and `run` can only be called after this worker reported
    // in, so 0 is the last generation it has seen. (Reading the word here instead would race
    // with a first `run` and make this worker skip that dispatch.)
    let mut seen = 0u32;
    loop {
        let mut t0 = Instant::now();
        let mut spins = 0u32;
        let word = loop {
            if sh.shutdown.load(Ordering::Acquire) {
                return;
            }
            let w = sh.word.0.load(Ordering::Acquire);
            let g = generation_of(w);
            if g != seen {
                seen = g;
                break w;
            }
            std::hint::spin_loop();
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(64) && t0.elapsed() >= sh.spin {
                // Dekker pairing with `run`: flag first, then re-check the word (both SeqCst).
                sh.parked[k].0.store(true, Ordering::SeqCst);
                if generation_of(sh.word.0.load(Ordering::SeqCst)) == seen
                    && !sh.shutdown.load(Ordering::SeqCst)
                {
                    std::thread::park();
                }
                sh.parked[k].0.store(false, Ordering::SeqCst);
                t0 = Instant::now();
            }
        };
        if is_on_each(word) {
            if sh.join_on_each(seen, k) {
                sh.work_on_each(k + 1);
            }
        } else {
            sh.work(seen);
        }
    }
}

/// A fixed pool of worker threads; the caller of [`WorkerPool::run`] takes part in the work.
pub struct WorkerPool {
    shared: Arc<Shared>,
    threads: Vec<Thread>,
    handles: Vec<JoinHandle<()>>,
    reports: Vec<ThreadRtReport>,
    busy: AtomicBool,
}

impl WorkerPool {
    /// Creates `n_threads - 1` workers; each pins itself, raises its priority, pre-faults its
    /// stack and reports back before `new` returns (a blocking handshake, so a pinned FIFO
    /// parent cannot starve them).
    pub fn new(settings: &PoolSettings) -> Result<Self, PoolError> {
        settings.validate()?;
        let nw = settings.n_threads - 1;
        let shared = Arc::new(Shared {
            word: Padded(AtomicU64::new(0)),
            completed: Padded(AtomicUsize::new(0)),
            members: Padded(AtomicU64::new(0)),
            job: UnsafeCell::new(None),
            panicked: AtomicBool::new(false),
            panic_payload: Mutex::new(None),
            shutdown: AtomicBool::new(false),
            parked: (0..nw).map(|_| Padded(AtomicBool::new(false))).collect(),
            spin: Duration::from_micros(settings.spin_us),
        });
        let (tx, rx) = std::sync::mpsc::channel::<(usize, ThreadRtReport)>();
        let mut pool = WorkerPool {
            shared: shared.clone(),
            threads: Vec::with_capacity(nw),
            handles: Vec::with_capacity(nw),
            reports: Vec::with_capacity(nw),
            busy: AtomicBool::new(false),
        };
        for k in 0..nw {
            let sh = shared.clone();
            let tx = tx.clone();
            let core = settings.worker_cores.get(k).copied();
            let prio = settings.fifo_priority;
            let prefault = settings.prefault_stack_bytes;
            let h = std::thread::Builder::new()
                .name(format!("kairos-pool-{k}"))
                .stack_size(settings.stack_bytes)
                .spawn(move || {
                    let report = sched::setup_current_thread(core, prio);
                    sched::prefault_stack(prefault);
                    let _ = tx.send((k, report));
                    drop(tx);
                    worker_loop(&sh, k);
                })
                .map_err(|source| PoolError::Spawn { index: k, source })?;
            pool.threads.push(h.thread().clone());
            pool.handles.push(h);
        }
        drop(tx);
        let mut reports = vec![None; nw];
        for _ in 0..nw {
            let (k, r) = rx.recv().expect("pool worker died during start-up");
            reports[k] = Some(r);
        }
        pool.reports = reports
            .into_iter()
            .map(|r| r.expect("every worker reported"))
            .collect();
        if settings.require_rt {
            for (index, r) in pool.reports.iter().enumerate() {
                if r.pin.is_shortfall() || r.fifo.is_shortfall() {
                    return Err(PoolError::RtRequired { index, report: *r });
                }
            }
        }
        Ok(pool)
    }

    /// Threads in total, including the caller.
    pub fn n_threads(&self) -> usize {
        self.threads.len() + 1
    }

    /// What each worker achieved of its pinning / FIFO request.
    pub fn worker_reports(&self) -> &[ThreadRtReport] {
        &self.reports
    }

    /// True when every requested pin / FIFO step was applied on every worker.
    pub fn fully_real_time(&self) -> bool {
        self.reports
            .iter()
            .all(|r| r.pin == StepStatus::Applied || r.pin == StepStatus::NotRequested)
            && self
                .reports
                .iter()
                .all(|r| r.fifo == StepStatus::Applied || r.fifo == StepStatus::NotRequested)
    }

    /// Unparks parked workers so they spin again; call it when a new control cycle starts, so
    /// the wake-up overlaps the caller's sequential prologue instead of the first `run`.
    pub fn prewake(&self) {
        for (k, t) in self.threads.iter().enumerate() {
            if self.shared.parked[k].0.swap(false, Ordering::SeqCst) {
                t.unpark();
            }
        }
    }

    /// Runs `f(i)` for `i in 0..n_tasks` across the caller and the workers; returns when all
    /// are done. Each index runs exactly once. A panic in `f` is re-raised here after every
    /// task has finished.
    ///
    /// # Panics
    /// If `n_tasks > MAX_TASKS`, if `f` panicked, or if called concurrently or re-entrantly.
    pub fn run(&self, n_tasks: usize, f: &(dyn Fn(usize) + Sync)) {
        self.run_with(n_tasks, f, &mut || {});
    }

    /// [`Self::run`], with the caller also running `between()` after each task it ran and while
    /// it waits for the workers' last tasks: caller-side work that depends on finished tasks
    /// (e.g. a serial recursion over their results) overlaps the rest. With workers, `between`
    /// also runs once before the caller claims its first task, so tasks may wait for work that
    /// `between` does (e.g. a serial recursion the tasks consume). `between` should return
    /// quickly when it has nothing to do; it runs on the caller's thread only.
    ///
    /// # Panics
    /// As [`Self::run`]; a panic in `between` propagates after the workers' tasks finished.
    pub fn run_with(&self, n_tasks: usize, f: &(dyn Fn(usize) + Sync), between: &mut dyn FnMut()) {
        if n_tasks == 0 {
            return;
        }
        if self.threads.is_empty() {
            for i in 0..n_tasks {
                f(i);
                between();
            }
            return;
        }
        assert!(
            n_tasks <= MAX_TASKS,
            "WorkerPool::run: n_tasks {n_tasks} > {MAX_TASKS}"
        );
        let generation = self.publish(f, n_tasks, 0);
        let sh = &*self.shared;

        // `between` may panic: finish the dispatch first (the workers still use `f`).
        let mut between_panic = None;
        let mut call_between = || {
            if between_panic.is_none() {
                between_panic = catch_unwind(AssertUnwindSafe(&mut *between)).err();
            }
        };
        call_between();
        while sh.work_one(generation) {
            call_between();
        }
        let mut spins = 0u32;
        while sh.completed.0.load(Ordering::Acquire) < n_tasks {
            call_between();
            std::hint::spin_loop();
            spins = spins.wrapping_add(1);
            // Let a worker that shares this core run (e.g. more threads than cores).
            if spins.is_multiple_of(4096) {
                std::thread::yield_now();
            }
        }
        self.finish();
        if let Some(p) = between_panic {
            resume_unwind(p);
        }
    }

    /// Runs `f(k)` on each thread `k` that starts in time: the caller runs `f(0)`, worker `j`
    /// runs `f(j + 1)` (the core it was pinned to, see [`PoolSettings::worker_cores`]) if it
    /// starts before `f(0)` returns; a worker that starts later skips its task, and `run_on_each`
    /// returns once `f(0)` and the workers' tasks that started are done. For work whose data
    /// should stay in one core's cache from call to call (the same `k` always on the same
    /// thread). `f` must be written so that `f(0)` alone does all of it (the workers' tasks
    /// share it out, by claims, when they run) and `f(0)` must not wait for a worker's task
    /// that may never run: a worker that is parked, preempted or slow to wake then costs its
    /// share of the parallelism, never the call.
    ///
    /// # Panics
    /// As [`Self::run`]; with more than 31 workers. A task that waits for another must also
    /// stop waiting when that one panicked (the pool cannot interrupt it).
    pub fn run_on_each(&self, f: &(dyn Fn(usize) + Sync)) {
        let n = self.n_threads();
        if n == 1 {
            f(0);
            return;
        }
        assert!(
            n - 1 <= MAX_ON_EACH_WORKERS,
            "WorkerPool::run_on_each: {} workers > {MAX_ON_EACH_WORKERS}",
            n - 1
        );
        self.publish(f, n, ON_EACH);
        let sh = &*self.shared;
        let r = catch_unwind(AssertUnwindSafe(|| f(0)));
        if let Err(p) = r {
            sh.record_panic(p);
        }
        // No worker joins from now on; wait for those that did.
        let joined = (sh.members.0.fetch_or(CLOSED, Ordering::AcqRel) & (CLOSED - 1)).count_ones();
        let mut spins = 0u32;
        while sh.completed.0.load(Ordering::Acquire) < joined as usize {
            std::hint::spin_loop();
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(4096) {
                std::thread::yield_now();
            }
        }
        self.finish();
    }

    /// Stores the job and publishes a dispatch of `n_tasks` starting at index `next`; returns
    /// its generation.
    fn publish(&self, f: &(dyn Fn(usize) + Sync), n_tasks: usize, next: usize) -> u32 {
        assert!(
            !self.busy.swap(true, Ordering::Acquire),
            "WorkerPool::run called concurrently or from inside a task"
        );
        let sh = &*self.shared;
        sh.completed.0.store(0, Ordering::Relaxed);
        // SAFETY: lifetime erased; the pointer is only dereferenced by tasks of this dispatch,
        // all of which finish before the dispatching call returns.
        let job: Job = unsafe {
            std::mem::transmute::<*const (dyn Fn(usize) + Sync + '_), Job>(
                f as *const (dyn Fn(usize) + Sync),
            )
        };
        // SAFETY: no claim can succeed now (previous dispatch fully claimed and completed).
        unsafe { *sh.job.get() = Some(job) };
        let generation = generation_of(sh.word.0.load(Ordering::Relaxed)).wrapping_add(1);
        // Admission to an on-each dispatch of this generation (workers read it after the word).
        sh.members
            .0
            .store((generation as u64) << 32, Ordering::Release);
        sh.word
            .0
            .store(pack(generation, n_tasks, next), Ordering::SeqCst);
        self.prewake();
        generation
    }

    /// Ends a dispatch whose tasks all completed: re-raises a task's panic.
    fn finish(&self) {
        let sh = &*self.shared;
        self.busy.store(false, Ordering::Release);
        if sh.panicked.swap(false, Ordering::Acquire) {
            let p = sh
                .panic_payload
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .take();
            resume_unwind(p.unwrap_or_else(|| Box::new("WorkerPool task panicked")));
        }
    }
}

impl Drop for WorkerPool {
    fn drop(&mut self) {
        self.shared.shutdown.store(true, Ordering::SeqCst);
        for t in &self.threads {
            t.unpark();
        }
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

impl std::fmt::Debug for WorkerPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorkerPool")
            .field("n_threads", &self.n_threads())
            .field("workers", &self.reports)
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_validation_names_the_field() {
        let s = PoolSettings {
            n_threads: 0,
            ..Default::default()
        };
        assert!(matches!(s.validate(), Err(PoolError::BadThreadCount(0))));
        let s = PoolSettings {
            n_threads: MAX_THREADS + 1,
            ..Default::default()
        };
        assert!(matches!(s.validate(), Err(PoolError::BadThreadCount(33))));
        let s = PoolSettings {
            n_threads: 3,
            worker_cores: vec![0],
            ..Default::default()
        };
        assert!(matches!(
            s.validate(),
            Err(PoolError::BadCoreCount {
                got: 1,
                expected: 2
            })
        ));
        let s = PoolSettings {
            n_threads: 2,
            fifo_priority: Some(0),
            ..Default::default()
        };
        assert!(matches!(
            s.validate(),
            Err(PoolError::Rt(RtError::BadPriority(0)))
        ));
    }

    #[test]
    fn pool_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<WorkerPool>();
    }

    #[test]
    fn pack_roundtrip() {
        let w = pack(7, 23, 5);
        assert_eq!(generation_of(w), 7);
        assert_eq!((w >> 16) & 0xffff, 23);
        assert_eq!(w & 0xffff, 5);
    }
}
