//! The per-grid work of an iteration on the worker pool, each grid on the thread that owns it
//! ([`GridLayout`](super::layout::GridLayout)): the evaluation with the Riccati backward pass
//! following it grid by grid, the forward pass with the expansion, the update.
//!
//! Every grid goes through the same operations in the same order on any number of threads and
//! under any layout (the recursions visit the grids in their order, whichever thread takes a
//! step): the same bits on 1 and 2 threads (tests/threads.rs).

use super::*;
use std::sync::atomic::AtomicU8;
use std::time::Duration;

/// How long a thread with nothing of its own to do waits before it takes over another thread's
/// grids (evaluations, recursion steps, expansions): an owner that is preempted (a peer process
/// on its core, no real-time isolation) then delays the iteration by this much plus the grid it
/// is in, instead of until it runs again. Long enough that a balanced layout never triggers it.
const PATIENCE: Duration = Duration::from_micros(20);

const FREE: u8 = 0;
const CLAIMED: u8 = 1;
const DONE: u8 = 2;

/// Synchronization of one dispatch of the iteration's per-grid work.
pub(super) struct DispatchSync {
    /// Per grid: free, claimed or done in the running dispatch (its evaluation, expansion or
    /// update).
    state: Vec<AtomicU8>,
    /// Grids done in the running dispatch.
    done: AtomicUsize,
    /// Where the running recursion is: backward, the grids from `at` on are factored; forward,
    /// the grids before `at` are.
    at: AtomicUsize,
    /// Held while a recursion step runs (it hands the pass between threads).
    lock: AtomicBool,
    /// A task of the running dispatch panicked: the others stop waiting.
    abort: AtomicBool,
    /// Per grid: its LQ directions are final in the running expansion.
    ready: Vec<AtomicBool>,
    /// Tasks of the running dispatch a thread took over from the grid's owner.
    taken: AtomicUsize,
}

impl DispatchSync {
    pub(super) fn new(max_grids: usize) -> Self {
        Self {
            state: (0..max_grids).map(|_| AtomicU8::new(FREE)).collect(),
            done: AtomicUsize::new(0),
            at: AtomicUsize::new(0),
            lock: AtomicBool::new(false),
            abort: AtomicBool::new(false),
            ready: (0..max_grids).map(|_| AtomicBool::new(false)).collect(),
            taken: AtomicUsize::new(0),
        }
    }

    /// Resets for a dispatch over `n` grids with the recursion at `at`.
    fn reset(&self, n: usize, at: usize) {
        for s in &self.state[..n] {
            s.store(FREE, Ordering::Relaxed);
        }
        self.done.store(0, Ordering::Relaxed);
        self.at.store(at, Ordering::Relaxed);
        self.lock.store(false, Ordering::Relaxed);
        self.abort.store(false, Ordering::Relaxed);
        self.taken.store(0, Ordering::Relaxed);
    }

    /// Counts a task of thread `k` on a grid `owner` owns.
    fn count(&self, k: usize, owner: usize) {
        if k != owner {
            self.taken.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Tasks taken over in the dispatch that just ended.
    fn taken(&self) -> usize {
        self.taken.load(Ordering::Relaxed)
    }

    fn claim(&self, i: usize) -> bool {
        self.state[i]
            .compare_exchange(FREE, CLAIMED, Ordering::Relaxed, Ordering::Relaxed)
            .is_ok()
    }

    fn finish(&self, i: usize) {
        self.state[i].store(DONE, Ordering::Release);
        self.done.fetch_add(1, Ordering::AcqRel);
    }

    fn is_done(&self, i: usize) -> bool {
        self.state[i].load(Ordering::Acquire) == DONE
    }

    fn all_done(&self, n: usize) -> bool {
        self.done.load(Ordering::Acquire) == n
    }

    /// Takes the recursion when it is at `expect`; the caller runs the step and then
    /// [`Self::release`].
    fn take(&self, expect: usize) -> bool {
        if self
            .lock
            .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
            .is_err()
        {
            return false;
        }
        if self.at.load(Ordering::Acquire) != expect {
            self.lock.store(false, Ordering::Release);
            return false;
        }
        true
    }

    fn release(&self, at: usize) {
        self.at.store(at, Ordering::Release);
        self.lock.store(false, Ordering::Release);
    }
}

/// Raises `abort` when dropped during a panic, so that tasks waiting for the panicking one
/// stop waiting (the pool then re-raises the panic).
struct AbortOnUnwind<'a>(&'a AtomicBool);
impl Drop for AbortOnUnwind<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.store(true, Ordering::Release);
        }
    }
}

/// A thread's waiting: spins (yielding now and then, in case the awaited thread shares this
/// core) and tells when it has waited [`PATIENCE`]; from then on, for the rest of the
/// dispatch, it takes over at once (the other thread has shown that it is not keeping up:
/// waiting again per grid would cost more than one thread alone).
struct Idle {
    since: Option<Instant>,
    impatient: bool,
    spins: u32,
}

impl Idle {
    fn new() -> Self {
        Self {
            since: None,
            impatient: false,
            spins: 0,
        }
    }

    /// It did something: the wait ends.
    fn worked(&mut self) {
        self.since = None;
    }

    fn impatient(&mut self) -> bool {
        if !self.impatient && self.since.is_some_and(|t| t.elapsed() >= PATIENCE) {
            self.impatient = true;
        }
        self.impatient
    }

    /// One spin; false when a task panicked.
    fn wait(&mut self, abort: &AtomicBool) -> bool {
        if self.since.is_none() {
            self.since = Some(Instant::now());
        }
        std::hint::spin_loop();
        self.spins = self.spins.wrapping_add(1);
        if self.spins.is_multiple_of(4096) {
            std::thread::yield_now();
        }
        !abort.load(Ordering::Acquire)
    }
}

impl<R: RobotModel> OcpSolver<R>
where
    R::Data: Send,
{
    /// The evaluation; with `riccati = Some(sto_reg)` also the backward pass, each grid's
    /// step taken as soon as the recursion reaches it and the grid is evaluated (by its owner,
    /// or by a thread that waited [`PATIENCE`] for it).
    pub(super) fn evaluate_overlapped(
        &mut self,
        riccati: Option<f64>,
    ) -> Result<(f64, Option<Result<BackwardPass, LqError>>), SolveStatus> {
        let n = self.td.len();
        let nv = self.model.nv;
        // dx0 = [q_meas ⊖ q_0, v_meas − v_0]: exact for the initial condition.
        self.model
            .robot
            .difference(&self.sols[0].q, &self.q0, &mut self.tmp_v);
        for j in 0..nv {
            self.lq.dx0[j] = self.tmp_v[j];
            self.lq.dx0[nv + j] = self.v0[j] - self.sols[0].v[j];
        }
        let sto = self.sto_enabled();
        // The switching-time terms depend on the times only; a backward pass reads them.
        let sto_ok = !sto || self.sto_lq_terms();
        let multi = self.pool.n_threads() > 1;
        self.layout.plan(n);
        let mut backward = riccati.map(|reg| self.riccati.begin_backward(&self.lq, reg));
        let stepping = matches!(backward, Some(Ok(_)));
        let rec = self.timeline.on && backward.is_some();
        if rec {
            self.timeline.start = Some(Instant::now());
        }
        // Per-grid costs for the layout: measured on 2 or more threads in full iterations.
        let measure = multi && stepping;
        let start = if rec {
            self.timeline.start
        } else {
            measure.then(Instant::now)
        };
        let timed = measure || rec;
        self.sync.reset(n, if stepping { n } else { 0 });
        let mut step_error: Option<LqError> = None;
        let fail = AtomicUsize::new(usize::MAX);
        {
            let datas = Shared(self.datas.as_mut_ptr());
            let lqg = Shared(self.lq.grids.as_mut_ptr());
            let evals = Shared(self.evals.as_mut_ptr());
            let costs = Shared(self.grid_costs.as_mut_ptr());
            let times_of = Shared(self.timeline.grids.as_mut_ptr());
            // The recursion's state: used only by the thread holding `sync.lock`.
            let pass = Shared(match &mut backward {
                Some(Ok(p)) => p as *mut BackwardPass,
                _ => std::ptr::null_mut(),
            });
            let ricc = Shared(&mut self.riccati as *mut RiccatiSolver);
            let err = Shared(&mut step_error as *mut Option<LqError>);
            let (model, td, cs, sols) = (&self.model, &self.td, &self.cs, &self.sols);
            let (scratch, owners, sync) = (&self.fast_scratch, self.layout.owners(), &self.sync);
            // The fast path covers STO and the exact Hessian too (tests/stage_fast.rs).
            let fast = self.settings.evaluation == Evaluation::Fast;
            // The phase and event terms, apart from the grids the tasks write.
            let times = LqTimes {
                phases: &self.lq.phases,
                events: &self.lq.events[..self.lq.num_events()],
            };
            let task = |k: usize| {
                let _abort = AbortOnUnwind(&sync.abort);
                // This thread's scratch (the same every iteration: warm in its cache).
                let mut slot = fast.then(|| scratch[k].lock().unwrap_or_else(|e| e.into_inner()));
                let mut eval = |i: usize| {
                    let t0 = if timed { now_or(start) } else { 0.0 };
                    let g = td.grid(i);
                    let next = if g.kind == StageKind::Terminal {
                        None
                    } else {
                        sols.get(i + 1)
                    };
                    // SAFETY: this thread claimed grid i.
                    let (d, lg, ev) = unsafe { (datas.get(i), lqg.get(i), evals.get(i)) };
                    let prev = if i > 0 { sols.get(i - 1) } else { None };
                    let res = match slot.as_deref_mut() {
                        Some(sc) => model.eval_fast_with(d, sc, g, cs, prev, &sols[i], next, lg),
                        None => model.eval(d, g, cs, prev, &sols[i], next, lg),
                    };
                    match res {
                        Ok(e) => *ev = e,
                        Err(_) => {
                            fail.fetch_min(i, Ordering::Relaxed);
                        }
                    }
                    if timed {
                        let t1 = now_or(start);
                        // SAFETY: as above.
                        unsafe {
                            costs.get(i).0 = t1 - t0;
                            if rec {
                                let gt = times_of.get(i);
                                gt.eval = (t0, t1);
                                gt.on_caller = k == 0;
                                gt.owner = owners[i];
                            }
                        }
                    }
                    sync.count(k, owners[i]);
                    sync.finish(i);
                };
                // This thread's grids, last first.
                let mut own = (0..n).rev().filter(|&i| owners[i] == k).peekable();
                let mut idle = Idle::new();
                loop {
                    let impatient = idle.impatient();
                    let rem = sync.at.load(Ordering::Acquire);
                    // The backward step the recursion waits for.
                    if stepping && rem > 0 {
                        let g = rem - 1;
                        if (owners[g] == k || impatient) && sync.is_done(g) && sync.take(rem) {
                            let t0 = if timed { now_or(start) } else { 0.0 };
                            // SAFETY: the lock hands the pass, the solver and the error slot to
                            // one thread at a time; grid g is evaluated (Acquire in is_done).
                            let next = unsafe {
                                let p = &mut *pass.ptr();
                                match (*ricc.ptr()).backward_step(p, times, lqg.at(g)) {
                                    Ok(()) => p.next_grid().map_or(0, |j| j + 1),
                                    Err(e) => {
                                        *err.ptr() = Some(e);
                                        0
                                    }
                                }
                            };
                            if timed {
                                let t1 = now_or(start);
                                // SAFETY: the step's entries are the lock holder's.
                                unsafe {
                                    costs.get(g).1 = t1 - t0;
                                    if rec {
                                        times_of.get(g).backward_step = (t0, t1);
                                    }
                                }
                            }
                            sync.count(k, owners[g]);
                            sync.release(next);
                            idle.worked();
                            continue;
                        }
                    }
                    // The next grid of this thread's.
                    while own.next_if(|&i| !sync.claim(i)).is_some() {}
                    if let Some(i) = own.next() {
                        eval(i);
                        idle.worked();
                        continue;
                    }
                    if sync.all_done(n) && (!stepping || sync.at.load(Ordering::Acquire) == 0) {
                        break;
                    }
                    if impatient {
                        // Another thread's grid, the one the recursion needs soonest first.
                        let below = if stepping { rem.max(1) } else { n };
                        if let Some(i) = (0..below).rev().chain(below..n).find(|&i| sync.claim(i)) {
                            eval(i);
                            idle.worked();
                            continue;
                        }
                    }
                    if !idle.wait(&sync.abort) {
                        return;
                    }
                }
            };
            self.pool.run_on_each(&task);
        }
        self.stats.taken_over += self.sync.taken();
        if let Some(e) = step_error {
            backward = Some(Err(e));
        }
        if measure {
            self.layout.record(&self.grid_costs[..n]);
        }
        if fail.load(Ordering::Relaxed) != usize::MAX {
            return Err(SolveStatus::NumericalError);
        }
        let mut kkt = (0..2 * nv)
            .map(|j| self.lq.dx0[j] * self.lq.dx0[j])
            .sum::<f64>();
        for e in &self.evals[..n] {
            kkt += e.kkt_sq;
        }
        self.kkt_trajectory = kkt.sqrt();
        if sto {
            // dwell rows that cannot be evaluated make the error NaN (a numerical error)
            kkt += if sto_ok { self.sto_kkt_sq() } else { f64::NAN };
        }
        let kkt = kkt.sqrt();
        if !kkt.is_finite() {
            return Err(SolveStatus::NumericalError);
        }
        Ok((kkt, backward))
    }

    /// Expands the Newton direction on every grid (on its owner); a forward pass left by
    /// `evaluate_and_riccati` runs grid by grid on the grids' owners, each grid expanded once
    /// its directions are final. Returns the fraction-to-boundary steps.
    pub(super) fn expand_grids(&mut self) -> (f64, f64) {
        let n = self.td.len();
        let nx = 2 * self.model.nv;
        let nv = self.model.nv;
        let tau = self.settings.fraction_to_boundary;
        let forward = std::mem::take(&mut self.forward_pending);
        if self.layout.owners().len() != n {
            self.layout.plan(n);
        }
        let mut pass = forward.then(|| {
            self.riccati
                .begin_forward(&self.lq, self.lqsol.dx[0].as_mut())
        });
        let rec = self.timeline.on && forward;
        let start = self.timeline.start;
        let fw_times = Shared(&mut self.timeline.forward as *mut (f64, f64));
        let datas = Shared(self.datas.as_mut_ptr());
        let dirs = Shared(self.dirs.as_mut_ptr());
        let steps = Shared(self.steps.as_mut_ptr());
        let n_dx = self.lqsol.dx.len();
        let dx = Shared(self.lqsol.dx.as_mut_ptr());
        let dlmd = Shared(self.lqsol.dlmd.as_mut_ptr());
        let du = Shared(self.lqsol.du.as_mut_ptr());
        let dnu = Shared(self.lqsol.dnu.as_mut_ptr());
        let ddur = Shared(self.lqsol.ddur.as_mut_ptr());
        let dts = Shared(self.lqsol.dts.as_mut_ptr());
        let sync = &self.sync;
        let ready = &sync.ready[..n];
        // Grid i's directions are final: the cross term (below) on the costate of grid i + 1,
        // which the forward step of grid i + 1 wrote.
        // SAFETY (callers): the forward steps up to grid i + 1 are done, grid i is not ready yet.
        let publish = |i: usize| {
            // SAFETY: see above; no task reads grid i or the costate of grid i + 1 until the
            // flag below (Release) is set.
            let (d, x) = unsafe { (datas.at(i), dx.at(i)) };
            if d.has_cross {
                // Exact Hessian: the costate of the state equation carries the cross
                // curvature Cᵀδq that the substitution moved into the grid's model.
                let dl_next = unsafe { dlmd.get(i + 1) };
                for r in 0..nv {
                    let mut a = 0.0;
                    for k in 0..nv {
                        a += d.cross.at(k, r) * x[k];
                    }
                    dl_next[r] += a;
                }
            }
            ready[i].store(true, Ordering::Release);
        };
        for r in ready {
            r.store(false, Ordering::Relaxed);
        }
        if !forward {
            for i in 0..n {
                publish(i);
            }
        }
        sync.reset(n, if forward { 0 } else { n });
        {
            let (model, sols, lq, ricc) = (&self.model, &self.sols, &self.lq, &self.riccati);
            let owners = self.layout.owners();
            let fw = Shared(match &mut pass {
                Some(p) => p as *mut ForwardPass,
                None => std::ptr::null_mut(),
            });
            let expand = |i: usize| {
                // SAFETY: this thread claimed grid i; the directions it reads are final (its
                // flag) and nothing writes them during the dispatch.
                let (d, dir, st) = unsafe { (datas.get(i), dirs.get(i), steps.get(i)) };
                let (x, l_i, u, nu_i) = unsafe { (dx.at(i), dlmd.at(i), du.at(i), dnu.at(i)) };
                let l = d.layout;
                for j in 0..nx {
                    dir.dz[j] = x[j];
                    dir.dlam[j] = l_i[j];
                }
                for j in 0..l.nu {
                    dir.dz[nx + j] = u[j];
                }
                for j in 0..lq.grids[i].nc {
                    dir.dxi[j] = nu_i[j];
                }
                // SAFETY: the phase's entry was written before its first grid was ready.
                dir.ddur = unsafe { *ddur.at(lq.grids[i].phase) };
                let dl_next = if l.has_dyn {
                    // SAFETY: final with grid i (its flag).
                    let dl = unsafe { dlmd.at(i + 1) };
                    Some(dl.as_ref().try_as_col_major().unwrap().as_slice())
                } else {
                    None
                };
                *st = model.expand(d, &sols[i], dl_next, i > 0, dir, tau);
                sync.finish(i);
            };
            // The forward step of grid i (the thread holding the lock, the pass at i).
            let forward_step = |i: usize| {
                if i == 0 && rec {
                    // SAFETY: only the step of grid 0 writes it, the caller reads it after.
                    unsafe { (*fw_times.ptr()).0 = now_or(start) };
                }
                // SAFETY: grids i and i + 1 are not ready: no task reads their entries, and
                // the lock holder alone writes them.
                let rows = unsafe {
                    ForwardRows {
                        dx: dx.at(i).as_ref(),
                        dlmd: dlmd.get(i).as_mut(),
                        du: du.get(i).as_mut(),
                        dnu: dnu.get(i).as_mut(),
                        dx_next: (i + 1 < n_dx).then(|| dx.get(i + 1).as_mut()),
                    }
                };
                // SAFETY: the lock hands the pass to one thread at a time.
                let phase = ricc.forward_step(lq, unsafe { &mut *fw.ptr() }, rows);
                if let Some((e, t)) = phase.dts {
                    // SAFETY: no task reads the switching-time steps.
                    unsafe { *dts.get(e) = t };
                }
                if i == 0 || phase.dts.is_some() {
                    // SAFETY: the phase's first grid: no grid of it is ready yet (its value
                    // is the same on every grid of the phase, so it is written once).
                    unsafe { *ddur.get(phase.phase) = phase.ddur };
                }
                if i > 0 {
                    publish(i - 1);
                }
                if i + 1 == n {
                    publish(i);
                    if rec {
                        // SAFETY: as above (the last grid's step).
                        unsafe { (*fw_times.ptr()).1 = now_or(start) };
                    }
                }
            };
            let task = |k: usize| {
                let _abort = AbortOnUnwind(&sync.abort);
                let mut own = (0..n).filter(|&i| owners[i] == k).peekable();
                // Forward first while another thread waits for the pass beyond this grid
                // (alone, a grid is expanded as soon as it is ready: still in cache).
                let last_other = (0..n).rev().find(|&j| owners[j] != k);
                let mut idle = Idle::new();
                loop {
                    let impatient = idle.impatient();
                    while own
                        .next_if(|&i| sync.state[i].load(Ordering::Relaxed) != FREE)
                        .is_some()
                    {}
                    let own_ready = own
                        .peek()
                        .is_some_and(|&i| ready[i].load(Ordering::Acquire));
                    let f = sync.at.load(Ordering::Acquire);
                    if f < n && (owners[f] == k || impatient) {
                        let first = !own_ready || last_other.is_some_and(|o| o > f);
                        if first && sync.take(f) {
                            forward_step(f);
                            sync.count(k, owners[f]);
                            sync.release(f + 1);
                            idle.worked();
                            continue;
                        }
                    }
                    if own_ready {
                        let i = *own.peek().unwrap();
                        if sync.claim(i) {
                            own.next();
                            expand(i);
                            idle.worked();
                            continue;
                        }
                    }
                    if sync.all_done(n) {
                        break;
                    }
                    if impatient {
                        if let Some(i) =
                            (0..n).find(|&i| ready[i].load(Ordering::Acquire) && sync.claim(i))
                        {
                            sync.count(k, owners[i]);
                            expand(i);
                            idle.worked();
                            continue;
                        }
                    }
                    if !idle.wait(&sync.abort) {
                        return;
                    }
                }
            };
            self.pool.run_on_each(&task);
        }
        self.stats.taken_over += self.sync.taken();
        if forward {
            self.riccati.finish_forward(&self.lq, &mut self.lqsol);
        }
        let (mut ap, mut ad) = self.steps[..n]
            .iter()
            .fold((1.0f64, 1.0f64), |(a, b), &(p, d)| (a.min(p), b.min(d)));
        if self.sto_enabled() {
            // Dwell-time slacks and duals limit the steps too.
            let np = self.lq.num_events() + 1;
            self.dwell
                .expand(&self.lqsol.ddur[..np], self.model.barrier);
            ap = ap.min(self.dwell.ipm.max_primal_step(tau));
            ad = ad.min(self.dwell.ipm.max_dual_step(tau));
        }
        (ap, ad)
    }

    /// The primal-dual update of every grid, on its owner (a thread done with its own takes
    /// what is left after [`PATIENCE`]).
    pub(super) fn update_grids(&mut self, ap: f64, ad: f64) {
        let n = self.td.len();
        if self.layout.owners().len() != n {
            self.layout.plan(n);
        }
        let sols = Shared(self.sols.as_mut_ptr());
        let scratch = Shared(self.update_scratch.as_mut_ptr());
        let datas = Shared(self.datas.as_mut_ptr());
        let (model, dirs, owners, sync) =
            (&self.model, &self.dirs, self.layout.owners(), &self.sync);
        sync.reset(n, 0);
        let task = |k: usize| {
            let update = |i: usize| {
                sync.count(k, owners[i]);
                // SAFETY: this thread claimed grid i.
                let (s, (tq, tv), d) = unsafe { (sols.get(i), scratch.get(i), datas.get(i)) };
                model.update(&d.layout, s, &dirs[i], ap, ad, tq, tv);
            };
            for i in (0..n).filter(|&i| owners[i] == k) {
                if sync.claim(i) {
                    update(i);
                }
            }
            // The others' grids only after waiting for their owners (a grid's iterate is read
            // by its owner's next evaluation), from the far end (the owners work up).
            let mut idle = Idle::new();
            loop {
                if !(0..n).any(|i| sync.state[i].load(Ordering::Relaxed) == FREE) {
                    return;
                }
                if idle.impatient() {
                    if let Some(i) = (0..n).rev().find(|&i| sync.claim(i)) {
                        update(i);
                    }
                    continue;
                }
                if !idle.wait(&sync.abort) {
                    return;
                }
            }
        };
        self.pool.run_on_each(&task);
        self.stats.taken_over += self.sync.taken();
    }
}
