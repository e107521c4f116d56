//! The per-grid work of an iteration on the worker pool, each grid on the thread that owns it
//! ([`GridLayout`](super::layout::GridLayout)): the evaluation with the Riccati backward pass
//! following it grid by grid, the forward pass with the expansion, the update.
//!
//! Every grid goes through the same operations in the same order on any number of threads and
//! under any layout (the recursions visit the grids in their order, whichever thread takes a
//! step): the same bits on 1 and 2 threads (tests/threads.rs).

use super::*;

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

/// Spins (yielding now and then, in case the awaited thread shares this core); false when a
/// task panicked.
fn wait(spins: &mut u32, abort: &AtomicBool) -> bool {
    std::hint::spin_loop();
    *spins = spins.wrapping_add(1);
    if spins.is_multiple_of(4096) {
        std::thread::yield_now();
    }
    !abort.load(Ordering::Acquire)
}

impl<R: RobotModel> OcpSolver<R>
where
    R::Data: Send,
{
    /// The evaluation; with `riccati = Some(sto_reg)` also the backward pass, each grid's
    /// step taken by its owner as soon as the recursion reaches it and the grid is evaluated
    /// (the steps left, after a failed step, are the caller's to take or not).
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
        self.backward_at.store(n, Ordering::Relaxed);
        self.abort.store(false, Ordering::Relaxed);
        let mut step_error: Option<LqError> = None;
        let fail = AtomicUsize::new(usize::MAX);
        {
            let datas = Shared(self.datas.as_mut_ptr());
            let lqg = Shared(self.lq.grids.as_mut_ptr());
            let evals = Shared(self.evals.as_mut_ptr());
            let costs = Shared(self.grid_costs.as_mut_ptr());
            let times_of = Shared(self.timeline.grids.as_mut_ptr());
            // The recursion's state: used only by the thread holding it (`backward_at`).
            let pass = Shared(match &mut backward {
                Some(Ok(p)) => p as *mut BackwardPass,
                _ => std::ptr::null_mut(),
            });
            let ricc = Shared(&mut self.riccati as *mut RiccatiSolver);
            let err = Shared(&mut step_error as *mut Option<LqError>);
            let (model, td, cs, sols) = (&self.model, &self.td, &self.cs, &self.sols);
            let (scratch, owners) = (&self.fast_scratch, self.layout.owners());
            let (at, abort) = (&self.backward_at, &self.abort);
            // The fast path covers STO and the exact Hessian too (tests/stage_fast.rs).
            let fast = self.settings.evaluation == Evaluation::Fast;
            // The phase and event terms, apart from the grids the tasks write.
            let times = LqTimes {
                phases: &self.lq.phases,
                events: &self.lq.events[..self.lq.num_events()],
            };
            // Takes the backward steps of thread k's grids the recursion has reached, down to
            // grid `low` (evaluated); with `block`, waits for the recursion to reach them.
            let take_steps = |k: usize, low: usize, lowest: usize, block: bool| {
                let mut spins = 0u32;
                loop {
                    let rem = at.load(Ordering::Acquire);
                    if rem <= lowest {
                        // the pass is done with this thread's grids (or ended)
                        return;
                    }
                    let g = rem - 1;
                    if owners[g] != k || g < low {
                        if !block || !wait(&mut spins, abort) {
                            return;
                        }
                        continue;
                    }
                    let t0 = if measure || rec { now_or(start) } else { 0.0 };
                    // SAFETY: `backward_at` hands the pass, the solver and the error slot to
                    // one thread at a time (Acquire above, Release below); grid g's task is
                    // this thread's and done.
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
                    if measure || rec {
                        let t1 = now_or(start);
                        // SAFETY: grid g's entries are this thread's.
                        unsafe {
                            costs.get(g).1 = t1 - t0;
                            if rec {
                                times_of.get(g).backward_step = (t0, t1);
                            }
                        }
                    }
                    at.store(next, Ordering::Release);
                }
            };
            let task = |k: usize| {
                let _abort = AbortOnUnwind(abort);
                // This thread's scratch (the same every iteration: warm in its cache).
                let mut slot = fast.then(|| scratch[k].lock().unwrap_or_else(|e| e.into_inner()));
                let Some(lowest) = owners.iter().position(|&o| o == k) else {
                    return;
                };
                for i in (lowest..n).rev() {
                    if owners[i] != k {
                        continue;
                    }
                    let t0 = if measure || rec { now_or(start) } else { 0.0 };
                    let g = td.grid(i);
                    let next = if g.kind == StageKind::Terminal {
                        None
                    } else {
                        sols.get(i + 1)
                    };
                    // SAFETY: grid i is this thread's alone.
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
                    if measure || rec {
                        let t1 = now_or(start);
                        // SAFETY: grid i's entries are this thread's.
                        unsafe {
                            costs.get(i).0 = t1 - t0;
                            if rec {
                                let gt = times_of.get(i);
                                gt.eval = (t0, t1);
                                gt.on_caller = k == 0;
                            }
                        }
                    }
                    if stepping {
                        take_steps(k, i, lowest, false);
                    }
                }
                if stepping {
                    take_steps(k, lowest, lowest, true);
                }
            };
            self.pool.run_on_each(&task);
        }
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
        let ready = &self.directions_ready[..n];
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
        self.forward_at.store(0, Ordering::Relaxed);
        self.abort.store(false, Ordering::Relaxed);
        {
            let (model, sols, lq, ricc) = (&self.model, &self.sols, &self.lq, &self.riccati);
            let (owners, at, abort) = (self.layout.owners(), &self.forward_at, &self.abort);
            let fw = Shared(match &mut pass {
                Some(p) => p as *mut ForwardPass,
                None => std::ptr::null_mut(),
            });
            let expand = |i: usize| {
                // SAFETY: grid i is this thread's; the directions it reads are final (its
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
            };
            // The forward step of grid i (the thread holding the pass: `forward_at` == i).
            let forward_step = |i: usize| {
                if i == 0 && rec {
                    // SAFETY: only the thread of grid 0 writes it, the caller reads it after.
                    unsafe { (*fw_times.ptr()).0 = now_or(start) };
                }
                // SAFETY: grids i and i + 1 are not ready: no task reads their entries, and
                // the thread holding the pass alone writes them.
                let rows = unsafe {
                    ForwardRows {
                        dx: dx.at(i).as_ref(),
                        dlmd: dlmd.get(i).as_mut(),
                        du: du.get(i).as_mut(),
                        dnu: dnu.get(i).as_mut(),
                        dx_next: (i + 1 < n_dx).then(|| dx.get(i + 1).as_mut()),
                    }
                };
                // SAFETY: `forward_at` hands the pass to one thread at a time.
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
                        // SAFETY: as above (the last grid's thread).
                        unsafe { (*fw_times.ptr()).1 = now_or(start) };
                    }
                }
                at.store(i + 1, Ordering::Release);
            };
            let task = |k: usize| {
                let _abort = AbortOnUnwind(abort);
                let mine_from = |i: usize| (i..n).find(|&j| owners[j] == k);
                let mut next_fw = if forward { mine_from(0) } else { None };
                let mut next_ex = mine_from(0);
                // Forward first while another thread waits for the pass beyond this grid.
                let last_other = (0..n).rev().find(|&j| owners[j] != k);
                let mut spins = 0u32;
                loop {
                    let fw_ready = next_fw.is_some_and(|i| at.load(Ordering::Acquire) == i);
                    let ex_ready = next_ex.is_some_and(|i| ready[i].load(Ordering::Acquire));
                    match (next_fw, next_ex) {
                        (Some(i), _)
                            if fw_ready && (!ex_ready || last_other.is_some_and(|o| o > i)) =>
                        {
                            forward_step(i);
                            next_fw = mine_from(i + 1);
                        }
                        (_, Some(i)) if ex_ready => {
                            expand(i);
                            next_ex = mine_from(i + 1);
                        }
                        (None, None) => break,
                        _ => {
                            if !wait(&mut spins, abort) {
                                return;
                            }
                        }
                    }
                }
            };
            self.pool.run_on_each(&task);
        }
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

    /// The primal-dual update of every grid, on its owner.
    pub(super) fn update_grids(&mut self, ap: f64, ad: f64) {
        let n = self.td.len();
        if self.layout.owners().len() != n {
            self.layout.plan(n);
        }
        let sols = Shared(self.sols.as_mut_ptr());
        let scratch = Shared(self.update_scratch.as_mut_ptr());
        let datas = Shared(self.datas.as_mut_ptr());
        let (model, dirs, owners) = (&self.model, &self.dirs, self.layout.owners());
        let task = |k: usize| {
            for i in 0..n {
                if owners[i] != k {
                    continue;
                }
                // SAFETY: grid i is this thread's alone.
                let (s, (tq, tv), d) = unsafe { (sols.get(i), scratch.get(i), datas.get(i)) };
                model.update(&d.layout, s, &dirs[i], ap, ad, tq, tv);
            }
        };
        self.pool.run_on_each(&task);
    }
}

/// Seconds since `start` (0 without one).
fn now_or(start: Option<Instant>) -> f64 {
    start.map_or(0.0, |t| t.elapsed().as_secs_f64())
}
