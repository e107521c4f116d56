#![allow(missing_docs)]
//! The OCP solver: primal-dual interior point with Riccati Newton steps over
//! the stages of a [`TimeDiscretization`].
//!
//! One iteration: evaluate and condense every grid (stage-parallel on the
//! fixed worker pool, each grid on the thread that owns it: `solver/layout.rs`),
//! Riccati backward/forward pass (following the evaluation and the expansion
//! grid by grid: `solver/dispatch.rs`), expand the directions per grid,
//! fraction-to-boundary step sizes, optional filter line search (offline),
//! update. The KKT error is that of robotoc-notes §2.8,
//! evaluated at the iterate before its step; `solve` stops when it is below
//! `kkt_tol`, so the reported error is that of the returned iterate.

use crate::contact::ContactSequence;
use crate::grid::{GridError, StageKind, TimeDiscretization};
use crate::interpolate::{GridPoint, InterpSettings, Interpolator};
use crate::lq::{GridKind, LqDims, LqError, LqProblem, LqSolution};
use crate::riccati::{
    BackwardPass, ForwardPass, ForwardRows, LqTimes, RiccatiSettings, RiccatiSolver, RiccatiStatus,
};
use crate::robot::RobotModel;
use crate::settings::{
    BarrierMode, Evaluation, HessianMode, LineSearchMode, OcpSettings, SettingsError,
    SolverSettings,
};
use crate::stage::fast::FastScratch;
use crate::stage::{StageData, StageDirection, StageEval, StageLayout, StageModel, StageSolution};
use crate::status::{SolveStatus, SolverStats};
use crate::sto::{DwellTimes, QuadraticStoCost, StoRegSettings, SwitchingTimes};
use kairos_rt::pool::{PoolSettings, WorkerPool};
/// What a pool worker got of its real-time request (see [`OcpSolver::worker_reports`]).
pub use kairos_rt::sched::ThreadRtReport;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum SetupError {
    #[error(transparent)]
    Settings(#[from] SettingsError),
    #[error(transparent)]
    Grid(#[from] GridError),
    #[error(transparent)]
    Lq(#[from] LqError),
    #[error("worker pool: {0}")]
    Pool(String),
    #[error("initial configuration has length {len}, expected nq = {nq}")]
    InitialState { len: usize, nq: usize },
    #[error("solution interpolation: {0}")]
    Interpolation(String),
}

/// Raw pointer that may cross threads; each task touches only its own index.
struct Shared<T>(*mut T);
unsafe impl<T: Send> Sync for Shared<T> {}
unsafe impl<T: Send> Send for Shared<T> {}
impl<T> Shared<T> {
    /// # Safety
    /// No two live references to the same index.
    #[allow(clippy::mut_from_ref)]
    unsafe fn get(&self, i: usize) -> &mut T {
        unsafe { &mut *self.0.add(i) }
    }

    /// # Safety
    /// No live mutable reference to index `i`.
    unsafe fn at(&self, i: usize) -> &T {
        unsafe { &*self.0.add(i) }
    }

    /// The pointer (a method, so that closures capture the `Sync` wrapper, not the field).
    fn ptr(&self) -> *mut T {
        self.0
    }
}

/// When one grid was evaluated and when its backward step ran in the last overlapped
/// iteration (seconds from the start of its evaluation dispatch).
#[derive(Clone, Copy, Debug, Default)]
pub struct GridTimes {
    pub eval: (f64, f64),
    /// Evaluated on the caller's thread (else on a worker).
    pub on_caller: bool,
    /// The thread that owns the grid in this iteration's layout (0 = the caller).
    pub owner: usize,
    pub backward_step: (f64, f64),
}

/// Per-thread timeline of the last iteration on 2 or more threads (the evaluation with the
/// backward pass, the forward pass with the expansion), recorded after
/// [`OcpSolver::set_record_timeline`]: where the caller or a worker waits, which grids a
/// thread took over from their owner.
#[derive(Clone, Debug, Default)]
pub struct IterationTimeline {
    /// Per grid (the first `n_grids()` are valid).
    pub grids: Vec<GridTimes>,
    /// The evaluation and backward-pass dispatch returned.
    pub evaluation_end: f64,
    pub forward: (f64, f64),
    /// The expansion dispatch.
    pub expand: (f64, f64),
    on: bool,
    start: Option<Instant>,
}

impl IterationTimeline {
    fn now(&self) -> f64 {
        now_or(self.start)
    }
}

/// Seconds since `start` (0 without one).
fn now_or(start: Option<Instant>) -> f64 {
    start.map_or(0.0, |t| t.elapsed().as_secs_f64())
}

pub struct OcpSolver<R: RobotModel> {
    pub model: StageModel<R>,
    settings: SolverSettings,
    cs: ContactSequence,
    td: TimeDiscretization,
    sols: Vec<StageSolution>,
    trial: Vec<StageSolution>,
    dirs: Vec<StageDirection>,
    datas: Vec<StageData<R::Data>>,
    /// Evaluation-only scratch of the fast path, one per pool thread (thread k's is k).
    fast_scratch: Vec<std::sync::Mutex<FastScratch<R::Data>>>,
    evals: Vec<StageEval>,
    /// Which thread owns which grid.
    layout: layout::GridLayout,
    /// Per grid: (evaluation, backward step) seconds of the last iteration on 2+ threads.
    grid_costs: Vec<(f64, f64)>,
    /// Claims, recursion hand-over and readiness of the running dispatch.
    sync: dispatch::DispatchSync,
    /// The Riccati forward pass is left to the expansion (2 or more threads).
    forward_pending: bool,
    steps: Vec<(f64, f64)>,
    lq: LqProblem,
    lqsol: LqSolution,
    riccati: RiccatiSolver,
    kinds: Vec<GridKind>,
    pool: WorkerPool,
    q0: Vec<f64>,
    v0: Vec<f64>,
    tmp_q: Vec<f64>,
    tmp_v: Vec<f64>,
    /// (q, v) scratch of each grid's update (the update runs on the pool).
    update_scratch: Vec<(Vec<f64>, Vec<f64>)>,
    filter: Vec<(f64, f64)>,
    stats: SolverStats,
    /// KKT error of the previous iteration (selects the Hessian in exact mode).
    last_kkt: f64,
    /// Switching times of the events in the horizon (STO).
    times: SwitchingTimes,
    /// Minimum dwell-time constraints, one per phase (STO).
    dwell: DwellTimes,
    /// Optional cost on the switching times.
    sto_cost: Option<QuadraticStoCost>,
    /// Iterations since the last (re)initialization (STO regularization rule).
    inner_iter: usize,
    /// KKT error without the switching-time rows, of the last evaluation and
    /// of the previous iteration (they select the Hessian and the STO freeze).
    kkt_trajectory: f64,
    last_kkt_trajectory: f64,
    /// The §III-C penalty has been switched off since the last (re)initialization.
    sto_released: bool,
    /// Steps taken with frozen times after an indefinite STO Riccati pass.
    sto_frozen_steps: usize,
    /// Mesh refinement: grid points of the old mesh, interpolation scratch.
    old_points: Vec<GridPoint>,
    new_points: Vec<GridPoint>,
    needs_init: Vec<bool>,
    interp: Interpolator,
    phase_counts: Vec<usize>,
    timeline: IterationTimeline,
}

impl<R: RobotModel> OcpSolver<R>
where
    R::Data: Send,
{
    /// Preallocates the horizon for `ocp.n_grids` nominal grids and `ocp.max_events` events.
    pub fn new(
        robot: R,
        ocp: OcpSettings,
        settings: SolverSettings,
        cs: ContactSequence,
        q_init: &[f64],
    ) -> Result<Self, SetupError> {
        settings.validate()?;
        let (nq, nv, nu) = (robot.nq(), robot.nv(), robot.nu());
        ocp.validate(nq, nv, nu)?;
        if q_init.len() != nq {
            return Err(SetupError::InitialState {
                len: q_init.len(),
                nq,
            });
        }
        let max_events = ocp.max_events;
        let ocp_horizon = ocp.horizon;
        let mut td = TimeDiscretization::new(ocp.horizon, ocp.n_grids, max_events)?;
        td.discretize(&cs, 0.0)?;
        let cap = TimeDiscretization::capacity_for(ocp.n_grids, max_events);
        let n_contacts = robot.n_contacts();
        let mut model = StageModel::new(robot, ocp, settings.fd_step, settings.barrier, q_init);
        model.hessian = settings.hessian;
        model.hessian_reg = 1e-4_f64.max(settings.hessian_regularization);
        let dims = LqDims {
            nx: 2 * nv,
            nu,
            nc_max: (3 * n_contacts).min(nu),
            max_grids: cap,
            max_events,
        };
        let lq = LqProblem::new(dims)?;
        let lqsol = LqSolution::new(&dims);
        let riccati = RiccatiSolver::new(
            &lq,
            RiccatiSettings {
                max_dts: settings.max_dts,
            },
        )
        .map_err(|e| SetupError::Pool(e.to_string()))?;
        let pool = WorkerPool::new(&PoolSettings {
            n_threads: settings.n_threads,
            worker_cores: settings.worker_cores.clone(),
            fifo_priority: settings.fifo_priority,
            require_rt: settings.worker_require_rt,
            spin_us: settings.worker_spin_us,
            stack_bytes: settings.worker_stack_bytes,
            prefault_stack_bytes: settings.worker_prefault_stack_bytes,
        })
        .map_err(|e| SetupError::Pool(e.to_string()))?;
        let mk_sol = || StageSolution::new(nq, nv, nu, model.nf_max, model.ng_max);
        let mut s = Self {
            sols: (0..cap).map(|_| mk_sol()).collect(),
            trial: (0..cap).map(|_| mk_sol()).collect(),
            dirs: (0..cap)
                .map(|_| StageDirection::new(model.nz_max, nv, model.nf_max, model.ng_max))
                .collect(),
            datas: (0..cap).map(|_| model.new_data()).collect(),
            fast_scratch: (0..settings.n_threads)
                .map(|_| std::sync::Mutex::new(model.new_fast_scratch()))
                .collect(),
            evals: vec![StageEval::default(); cap],
            layout: layout::GridLayout::new(settings.n_threads, cap),
            grid_costs: vec![(0.0, 0.0); cap],
            sync: dispatch::DispatchSync::new(cap),
            forward_pending: false,
            steps: vec![(1.0, 1.0); cap],
            kinds: Vec::with_capacity(cap),
            q0: q_init.to_vec(),
            v0: vec![0.0; nv],
            tmp_q: vec![0.0; nq],
            tmp_v: vec![0.0; nv],
            update_scratch: (0..cap).map(|_| (vec![0.0; nq], vec![0.0; nv])).collect(),
            filter: Vec::with_capacity(settings.max_iter + 1),
            stats: SolverStats::with_capacity(settings.max_iter + 1),
            last_kkt: f64::INFINITY,
            times: SwitchingTimes {
                t0: 0.0,
                horizon: ocp_horizon,
                ts: Vec::with_capacity(max_events),
            },
            dwell: DwellTimes::with_capacity(max_events + 1),
            sto_cost: None,
            inner_iter: 0,
            kkt_trajectory: f64::INFINITY,
            last_kkt_trajectory: f64::INFINITY,
            sto_released: false,
            sto_frozen_steps: 0,
            old_points: Vec::with_capacity(cap),
            new_points: Vec::with_capacity(cap),
            needs_init: Vec::with_capacity(cap),
            interp: Interpolator::new(nq, nv, InterpSettings::default())
                .map_err(|e| SetupError::Interpolation(e.to_string()))?,
            phase_counts: Vec::with_capacity(max_events + 1),
            timeline: IterationTimeline {
                grids: vec![GridTimes::default(); cap],
                ..Default::default()
            },
            model,
            settings,
            cs,
            td,
            lq,
            lqsol,
            riccati,
            pool,
        };
        s.set_structure()?;
        let v0 = vec![0.0; nv];
        s.init_solution(q_init, &v0);
        Ok(s)
    }

    fn set_structure(&mut self) -> Result<(), LqError> {
        self.kinds.clear();
        let g = self.td.grids();
        for i in 0..g.len() {
            self.kinds
                .push(crate::stage::StageLayout::lq_kind(&g[i], g.get(i + 1)));
        }
        self.lq.set_structure(&self.kinds)?;
        for e in 0..self.lq.num_events() {
            self.lq.events[e].optimized = self.cs.event(e).sto;
        }
        let np = self.td.n_phases();
        let old = self.dwell.min_dwell.len();
        if old != np {
            // Within the capacity reserved by `new`: no allocation. Rows that
            // are new, or whose phase now ends at a new event, get initialized
            // by the next `init_ipm` / `mpc_warm_ipm`.
            self.dwell.resize(np, self.settings.min_dwell);
            if np > old && old > 0 {
                self.dwell.invalidate(old - 1);
            }
        }
        self.sync_times();
        Ok(())
    }

    /// Whether any event in the horizon has an optimized switching time.
    pub fn sto_enabled(&self) -> bool {
        self.lq.events[..self.lq.num_events()]
            .iter()
            .any(|e| e.optimized)
    }

    fn sync_times(&mut self) {
        self.times.t0 = self.td.t0();
        self.times.horizon = self.td.horizon();
        self.times.ts.clear();
        for e in 0..self.td.n_events() {
            self.times.ts.push(self.cs.event(e).time);
        }
    }

    /// Minimum dwell time per phase (STO; default `SolverSettings::min_dwell`).
    pub fn set_min_dwell_times(&mut self, min_dwell: &[f64]) -> Result<(), SetupError> {
        self.mpc_set_min_dwell_times(min_dwell)?;
        let mu = self.model.barrier;
        let _ = self.dwell.init(&self.times, mu);
        Ok(())
    }

    /// Cost on the switching times (STO), `None` to remove it.
    pub fn set_sto_cost(&mut self, cost: Option<QuadraticStoCost>) {
        self.sto_cost = cost;
    }

    /// Mesh refinement (paper §III-A): every phase whose step exceeds
    /// `max_dt_mesh` gets ⌈D_k / max_dt_mesh⌉ grids; the solution is
    /// interpolated onto the new grids (`interpolate`), slacks and duals are
    /// re-initialized. Returns whether the mesh changed. Allocates nothing
    /// within the capacity reserved by `new` (N + 2·max_events + 1 grids).
    pub fn refine_mesh(&mut self, max_dt_mesh: f64) -> Result<bool, SetupError> {
        if !(max_dt_mesh > 0.0 && max_dt_mesh.is_finite()) {
            return Err(SetupError::Settings(SettingsError::BadValue {
                field: "max_dt_mesh",
                value: max_dt_mesh,
                reason: "must be > 0 and finite",
            }));
        }
        let np = self.td.n_phases();
        self.phase_counts.clear();
        let mut changed = false;
        for k in 0..np {
            let nk = self.td.phase_n_grids(k);
            let d = self.td.phase_duration(k);
            let want = ((d / max_dt_mesh) - 1e-9).ceil().max(1.0) as usize;
            changed |= want > nk;
            self.phase_counts.push(want.max(nk));
        }
        if !changed {
            return Ok(false);
        }
        self.remesh(|td, cs, counts| td.set_phase_grids(cs, counts))?;
        Ok(true)
    }

    /// Re-discretizes from the nominal grid t0 + j·T/N at the current event
    /// times (robotoc's refinement): grid counts follow the phase durations,
    /// so that solves from different switching-time guesses end on the same
    /// discrete problem. The solution is interpolated, slacks and duals
    /// re-initialized. Returns whether any phase's grid count changed.
    pub fn rediscretize(&mut self) -> Result<bool, SetupError> {
        let np = self.td.n_phases();
        self.phase_counts.clear();
        for k in 0..np {
            self.phase_counts.push(self.td.phase_n_grids(k));
        }
        let t0 = self.td.t0();
        self.remesh(move |td, cs, _| td.discretize(cs, t0))?;
        let changed = (0..np).any(|k| self.td.phase_n_grids(k) != self.phase_counts[k]);
        Ok(changed)
    }

    /// Rebuilds the grids with `build` and interpolates the solution onto them.
    fn remesh(
        &mut self,
        build: impl FnOnce(&mut TimeDiscretization, &ContactSequence, &[usize]) -> Result<(), GridError>,
    ) -> Result<(), SetupError> {
        let n_old = self.td.len();
        self.old_points.clear();
        for i in 0..n_old {
            let g = self.td.grid(i);
            self.old_points
                .push(GridPoint::from_grid(g, &self.datas[i].layout));
            self.trial[i].copy_from(&self.sols[i]);
        }
        let counts = std::mem::take(&mut self.phase_counts);
        let r = build(&mut self.td, &self.cs, &counts);
        self.phase_counts = counts;
        r?;
        self.set_structure()?;
        let n = self.td.len();
        self.new_points.clear();
        for i in 0..n {
            let g = *self.td.grid(i);
            let l = self.model.layout(&g, &self.cs);
            self.datas[i].layout = l;
            self.new_points.push(GridPoint::from_grid(&g, &l));
        }
        self.needs_init.clear();
        self.needs_init.resize(n, false);
        self.interp
            .interpolate(
                &self.model.robot,
                &self.old_points,
                &self.trial[..n_old],
                &self.new_points,
                &mut self.sols[..n],
                0,
                &mut self.needs_init,
            )
            .map_err(|e| SetupError::Interpolation(e.to_string()))?;
        self.init_ipm();
        Ok(())
    }

    /// Total cost (stage, terminal and impact terms, without barrier) at the last evaluation.
    pub fn cost(&self) -> f64 {
        self.evals[..self.td.len()].iter().map(|e| e.cost).sum()
    }

    /// KKT error of the last evaluation without the switching-time rows.
    pub fn kkt_trajectory(&self) -> f64 {
        self.kkt_trajectory
    }

    /// Event times of the horizon (STO moves them).
    pub fn switching_times(&self) -> &[f64] {
        &self.times.ts
    }

    pub fn grids(&self) -> &TimeDiscretization {
        &self.td
    }
    pub fn contact_sequence(&self) -> &ContactSequence {
        &self.cs
    }
    pub fn solution(&self, i: usize) -> &StageSolution {
        &self.sols[i]
    }
    pub fn solution_mut(&mut self, i: usize) -> &mut StageSolution {
        &mut self.sols[i]
    }
    pub fn stats(&self) -> &SolverStats {
        &self.stats
    }
    pub fn settings(&self) -> &SolverSettings {
        &self.settings
    }
    pub fn lq(&self) -> &LqProblem {
        &self.lq
    }
    pub fn lq_solution(&self) -> &LqSolution {
        &self.lqsol
    }
    pub fn direction(&self, i: usize) -> &StageDirection {
        &self.dirs[i]
    }
    pub fn stage_data(&self, i: usize) -> &StageData<R::Data> {
        &self.datas[i]
    }
    pub fn n_grids(&self) -> usize {
        self.td.len()
    }
    /// Record an [`IterationTimeline`] of every iteration on 2 or more threads (off by
    /// default; a clock read per task and per backward step when on; allocates nothing).
    pub fn set_record_timeline(&mut self, on: bool) {
        self.timeline.on = on;
    }

    /// The timeline of the last iteration on 2 or more threads (after
    /// [`Self::set_record_timeline`]).
    pub fn timeline(&self) -> &IterationTimeline {
        &self.timeline
    }

    /// The thread (0 = the caller, k = pool worker k − 1) that owns each grid: evaluates,
    /// factors, expands and updates it (see `solver/layout.rs`).
    pub fn grid_owners(&self) -> &[usize] {
        self.layout.owners()
    }

    /// What each pool worker got of its pinning / SCHED_FIFO request (one per
    /// worker, `n_threads - 1`).
    pub fn worker_reports(&self) -> &[ThreadRtReport] {
        self.pool.worker_reports()
    }

    /// Constant initial guess: every grid at (q, v), forces sharing the weight
    /// equally among the active contacts, zero multipliers; IPM slacks and duals
    /// from the constraint values.
    pub fn init_solution(&mut self, q: &[f64], v: &[f64]) {
        let n = self.td.len();
        let nv = self.model.nv;
        for i in 0..n {
            let g = *self.td.grid(i);
            let l = self.model.layout(&g, &self.cs);
            let s = &mut self.sols[i];
            s.q.copy_from_slice(q);
            s.v.copy_from_slice(v);
            s.u.fill(0.0);
            s.w.fill(0.0);
            s.lam.fill(0.0);
            s.nu_eq.fill(0.0);
            s.xi.fill(0.0);
            if g.kind != StageKind::Impact {
                let nc = l.mask.count();
                if nc > 0 {
                    // Vertical weight share in the world, expressed in the LOCAL foot frames.
                    let fz = self.model.total_weight() / nc as f64;
                    let mut kin =
                        [crate::robot::ContactKinematics::default(); crate::contact::MAX_CONTACTS];
                    self.tmp_v.fill(0.0);
                    self.model.robot.contact_kinematics(
                        &mut self.datas[i].robot,
                        q,
                        &self.tmp_v,
                        &self.tmp_v,
                        l.mask,
                        &mut kin,
                    );
                    for (k, c) in l.mask.iter().enumerate() {
                        let r = &kin[c].rotation;
                        for (a, &rz) in r[2].iter().enumerate() {
                            s.w[nv + 3 * k + a] = rz * fz;
                        }
                    }
                }
            }
        }
        self.q0.copy_from_slice(q);
        self.v0.copy_from_slice(v);
        self.init_ipm();
    }

    /// Slacks and duals of grid `i` from its primal iterate.
    fn init_grid_ipm(&mut self, i: usize) {
        let g = *self.td.grid(i);
        let (a, b) = self.sols.split_at_mut(i + 1);
        let next = if g.kind == StageKind::Terminal {
            None
        } else {
            b.first()
        };
        self.model
            .init_ipm(&mut self.datas[i], &g, &self.cs, &mut a[i], next);
    }

    /// Re-initializes slacks and duals from the current primal iterate.
    pub fn init_ipm(&mut self) {
        for i in 0..self.td.len() {
            self.init_grid_ipm(i);
        }
        self.sync_times();
        let _ = self.dwell.init(&self.times, self.model.barrier);
        self.filter.clear();
        self.inner_iter = 0;
        self.sto_released = false;
    }

    /// Stage-parallel evaluation and condensing of every grid; returns the KKT error.
    pub fn evaluate(&mut self) -> Result<f64, SolveStatus> {
        self.evaluate_overlapped(None).map(|(kkt, _)| kkt)
    }

    /// [`Self::evaluate`], then [`Self::riccati`]; on 2 or more threads the backward pass
    /// follows the evaluation grid by grid on the grids' owners (`solver/dispatch.rs`), so it
    /// overlaps the evaluation instead of following it, and the forward pass is left to
    /// [`Self::expand`], which overlaps it with the expansion. Same operations on the same data
    /// in the same order as the two calls: the same bits. Returns the KKT error and when the
    /// evaluation ended.
    fn evaluate_and_riccati(&mut self) -> Result<(f64, Instant), SolveStatus> {
        if self.pool.n_threads() == 1 {
            // nothing to overlap with
            let kkt = self.evaluate()?;
            let evaluated = Instant::now();
            self.riccati()?;
            return Ok((kkt, evaluated));
        }
        let reg = self.sto_reg();
        let (kkt, backward) = self.evaluate_overlapped(Some(reg))?;
        let evaluated = Instant::now();
        let rec = self.timeline.on;
        if rec {
            self.timeline.evaluation_end = self.timeline.now();
        }
        // The dispatch took every step (or the pass failed): `finish_backward` checks it.
        let backward = backward.expect("a pass was requested");
        let status = backward.and_then(|pass| {
            self.lq.validate()?;
            Ok(self.riccati.finish_backward(pass, LqTimes::of(&self.lq)))
        });
        // The expansion runs the forward pass (a retry in `riccati_outcome` runs its own).
        self.forward_pending = matches!(&status, Ok(st) if st.is_solved());
        self.riccati_outcome(reg, status)?;
        Ok((kkt, evaluated))
    }

    /// Event and phase terms of the switching times (STO cost, dwell-time
    /// barrier) into the LQ problem; false when the dwell rows cannot be
    /// evaluated.
    fn sto_lq_terms(&mut self) -> bool {
        let mu = self.model.barrier;
        let ne = self.lq.num_events();
        self.sync_times();
        for ev in &mut self.lq.events[..ne] {
            ev.h = 0.0;
            ev.qtt = 0.0;
        }
        if let Some(c) = &self.sto_cost {
            crate::sto::sto_cost_into(c, &self.times, &mut self.lq);
        }
        for p in &mut self.lq.phases[..=ne] {
            *p = Default::default();
        }
        if self.dwell.evaluate(&self.times).is_err() {
            return false;
        }
        self.dwell.condense_into(&mut self.lq, mu);
        true
    }

    /// Squared KKT residual of the switching times after an evaluation (and
    /// [`Self::sto_lq_terms`]): per optimized event ∂L/∂t_e = Σ_phase e ∂L/∂D
    /// − Σ_phase e+1 ∂L/∂D + cost, plus the dwell-time residuals and
    /// complementarity.
    fn sto_kkt_sq(&self) -> f64 {
        let mu = self.model.barrier;
        let ne = self.lq.num_events();
        let n = self.td.len();
        let mut sq = 0.0;
        for e in 0..ne {
            if !self.lq.events[e].optimized {
                continue;
            }
            let mut r = self.lq.events[e].h;
            for i in 0..n {
                let (ph, d) = (self.lq.grids[i].phase, &self.datas[i]);
                if !d.has_sto {
                    continue;
                }
                if ph == e {
                    r += d.sto_h;
                } else if ph == e + 1 {
                    r -= d.sto_h;
                }
            }
            // Lagrangian part of the dwell rows D_k − Δ_k ≥ 0.
            r += -self.dwell.ipm.w[e] + self.dwell.ipm.w[e + 1];
            sq += r * r;
        }
        let (p, c) = self.dwell.kkt_terms(mu);
        sq + p + c
    }

    /// The §III-C penalty on the switching times for this iteration's pass.
    fn sto_reg(&self) -> f64 {
        if self.sto_enabled() && !self.sto_released {
            self.settings
                .sto_reg
                .regularization(self.inner_iter, self.last_kkt_trajectory)
        } else {
            0.0
        }
    }

    /// Riccati pass on the condensed LQ problem.
    fn riccati(&mut self) -> Result<(), SolveStatus> {
        self.forward_pending = false;
        let reg = self.sto_reg();
        let first = self.riccati.solve(&self.lq, reg, &mut self.lqsol);
        self.riccati_outcome(reg, first)
    }

    /// Accepts the pass with penalty `reg` that gave `first`, or retries it as the settings say.
    fn riccati_outcome(
        &mut self,
        reg: f64,
        first: Result<RiccatiStatus, crate::lq::LqError>,
    ) -> Result<(), SolveStatus> {
        // Once released (the iterate came near a solution), the penalty stays
        // off until the next (re)initialization.
        if self.sto_enabled() && reg == 0.0 {
            self.sto_released = true;
        }
        match first {
            Ok(st) if st.is_solved() => Ok(()),
            _ if reg == 0.0 && self.settings.sto_freeze_on_failure && self.sto_enabled() => {
                // An indefinite reduced Hessian with the times free: the iterate
                // is far from a minimum (§III-C); this step keeps the times.
                self.sto_frozen_steps += 1;
                match self
                    .riccati
                    .solve(&self.lq, self.settings.sto_reg.value, &mut self.lqsol)
                {
                    Ok(st) if st.is_solved() => Ok(()),
                    _ => Err(SolveStatus::NumericalError),
                }
            }
            _ => Err(SolveStatus::NumericalError),
        }
    }

    /// Expands the Newton direction on every grid; returns the fraction-to-boundary steps.
    fn expand(&mut self) -> (f64, f64) {
        let t = if self.timeline.on {
            self.timeline.now()
        } else {
            0.0
        };
        let steps = self.expand_grids();
        if self.timeline.on {
            self.timeline.expand = (t, self.timeline.now());
        }
        steps
    }

    fn apply(&mut self, ap: f64, ad: f64) -> Result<(), SolveStatus> {
        self.update_grids(ap, ad);
        if self.sto_enabled() {
            // Switching times move with the primal step; grids re-spread (dt_k = D_k/N_k).
            for e in 0..self.lq.num_events() {
                if self.lq.events[e].optimized {
                    let t = self.cs.event(e).time + ap * self.lqsol.dts[e];
                    self.cs
                        .set_event_time(e, t)
                        .map_err(|_| SolveStatus::NumericalError)?;
                }
            }
            self.dwell.ipm.update(ap, ad);
            self.td
                .respread(&self.cs)
                .map_err(|_| SolveStatus::NumericalError)?;
            self.sync_times();
            if self.settings.dwell_slack_reset {
                // Feasible dwell rows are linear in the times: s = g keeps them
                // feasible by construction (fraction-to-boundary on s then bounds g).
                let _ = self.dwell.reset_feasible_slacks(&self.times);
            }
        }
        Ok(())
    }

    /// Total (cost + barrier, violation) of the current iterate.
    fn merit(&mut self, trial: bool) -> (f64, f64) {
        let n = self.td.len();
        let (mut c, mut v) = (0.0, 0.0);
        for i in 0..n {
            let g = *self.td.grid(i);
            let sols = if trial { &self.trial } else { &self.sols };
            let next = if g.kind == StageKind::Terminal {
                None
            } else {
                sols.get(i + 1)
            };
            let (ci, vi) = self
                .model
                .merit(&mut self.datas[i], &g, &self.cs, &sols[i], next);
            c += ci;
            v += vi;
        }
        (c, v)
    }

    /// Filter backtracking (offline): shrink the primal step until the trial
    /// point improves cost or violation against every filter entry.
    fn line_search(&mut self, ap: f64, ad: f64) -> Option<f64> {
        let n = self.td.len();
        if self.filter.is_empty() {
            let m = self.merit(false);
            self.filter.push(m);
        }
        let margin = self.settings.filter_margin;
        let mut alpha = ap;
        loop {
            for i in 0..n {
                self.trial[i].copy_from(&self.sols[i]);
                let l = self.datas[i].layout;
                self.model.update(
                    &l,
                    &mut self.trial[i],
                    &self.dirs[i],
                    alpha,
                    ad,
                    &mut self.tmp_q,
                    &mut self.tmp_v,
                );
            }
            // Layout of the trial evaluation changes `datas[i].layout` only to the same value.
            let (c, v) = self.merit(true);
            let ok = self
                .filter
                .iter()
                .all(|&(fc, fv)| c < fc - margin * fv || v < (1.0 - margin) * fv);
            if ok {
                if self.filter.len() < self.filter.capacity() {
                    self.filter.retain(|&(fc, fv)| !(fc >= c && fv >= v));
                    self.filter.push((c, v));
                }
                return Some(alpha);
            }
            alpha *= self.settings.step_reduction;
            if alpha < self.settings.min_step {
                return None;
            }
        }
    }

    /// Evaluates and computes the Newton direction without applying it; returns
    /// (KKT error, max primal step, max dual step). For tests and studies.
    pub fn newton_direction(&mut self) -> Result<(f64, f64, f64), SolveStatus> {
        let (kkt, _) = self.evaluate_and_riccati()?;
        let (ap, ad) = self.expand();
        Ok((kkt, ap, ad))
    }

    /// The Riccati pass of [`Self::newton_direction`] on the last evaluation (benches time
    /// the parts of an iteration on their own).
    pub fn riccati_pass(&mut self) -> Result<(), SolveStatus> {
        self.riccati()
    }

    /// The expansion of [`Self::newton_direction`] after [`Self::riccati_pass`]; returns the
    /// fraction-to-boundary steps (benches).
    pub fn expand_pass(&mut self) -> (f64, f64) {
        self.expand()
    }

    /// Sets the measured initial state used by the next evaluation.
    pub fn set_initial_state(&mut self, q: &[f64], v: &[f64]) {
        self.q0.copy_from_slice(q);
        self.v0.copy_from_slice(v);
    }

    /// One Newton iteration; returns the KKT error before the step.
    pub fn iterate(&mut self) -> Result<f64, SolveStatus> {
        let t0 = Instant::now();
        let exact = self.settings.hessian == HessianMode::Exact
            && self.last_kkt_trajectory < self.settings.exact_hessian_below;
        self.model.hessian = if exact {
            HessianMode::Exact
        } else {
            HessianMode::GaussNewton
        };
        let (mut kkt, t1);
        if exact {
            kkt = self.evaluate()?;
            t1 = Instant::now();
            // Levenberg–Marquardt-like shift: grows while the exact model is
            // indefinite, shrinks after each accepted step.
            let mut ok = self.riccati().is_ok();
            let mut tries = 0;
            while !ok && tries < 6 {
                self.model.hessian_reg *= 10.0;
                tries += 1;
                kkt = self.evaluate()?;
                ok = self.riccati().is_ok();
            }
            if !ok {
                // Still indefinite: a Gauss–Newton step this iteration.
                self.model.hessian = HessianMode::GaussNewton;
                let r = self.evaluate().and_then(|k| {
                    kkt = k;
                    self.riccati()
                });
                self.model.hessian = HessianMode::Exact;
                r?;
            }
            // Shrink slowly: a shift that bounces between indefinite and
            // definite costs a re-evaluation every other iteration.
            self.model.hessian_reg =
                (self.model.hessian_reg / 3.0).max(self.settings.hessian_regularization);
        } else {
            (kkt, t1) = self.evaluate_and_riccati()?;
        }
        let t2 = Instant::now();
        let (mut ap, ad) = self.expand();
        if self.settings.line_search == LineSearchMode::Filter {
            ap = self
                .line_search(ap, ad)
                .ok_or(SolveStatus::LineSearchFailed)?;
        }
        self.apply(ap, ad)?;
        let t3 = Instant::now();
        self.stats.times.evaluation += (t1 - t0).as_secs_f64();
        self.stats.times.riccati += (t2 - t1).as_secs_f64();
        self.stats.times.step += (t3 - t2).as_secs_f64();
        self.stats.record(kkt, ap, ad);
        self.last_kkt = kkt;
        self.last_kkt_trajectory = self.kkt_trajectory;
        self.inner_iter += 1;
        Ok(kkt)
    }

    /// Solves from the current iterate with the measured state (q, v) at t = 0 of
    /// the current discretization. Allocates nothing after the first call.
    pub fn solve(&mut self, q: &[f64], v: &[f64]) -> SolveStatus {
        self.q0.copy_from_slice(q);
        self.v0.copy_from_slice(v);
        self.stats.reset();
        self.last_kkt = f64::INFINITY;
        self.last_kkt_trajectory = f64::INFINITY;
        self.inner_iter = 0;
        self.sto_released = false;
        let mut mu = self.model.barrier;
        for _ in 0..self.settings.max_iter {
            match self.iterate() {
                Ok(kkt) => {
                    self.stats.iterations += 1;
                    self.stats.kkt_error = kkt;
                    if kkt < self.settings.kkt_tol {
                        if self.settings.barrier_mode == BarrierMode::Decreasing
                            && mu > self.settings.barrier_min
                        {
                            mu = (mu * self.settings.barrier_decrease_factor)
                                .max(self.settings.barrier_min);
                            self.model.set_barrier(mu);
                            self.filter.clear();
                            continue;
                        }
                        // The step just taken was from a converged point; report that point's error.
                        self.stats.status = SolveStatus::Solved;
                        break;
                    }
                }
                Err(st) => {
                    self.stats.status = st;
                    return st;
                }
            }
        }
        // Final KKT error at the returned iterate.
        match self.evaluate() {
            Ok(kkt) => {
                self.stats.kkt_error = kkt;
                if kkt < self.settings.kkt_tol {
                    self.stats.status = SolveStatus::Solved;
                } else if self.stats.status != SolveStatus::Solved {
                    self.stats.status = SolveStatus::MaxIterations;
                }
            }
            Err(st) => self.stats.status = st,
        }
        self.stats.status
    }
}

impl<R: RobotModel> StageModel<R> {
    /// m·|g| of the robot (for the initial force guess).
    pub fn total_weight(&self) -> f64 {
        self.robot.total_mass() * 9.81
    }
}

mod dispatch;
mod layout;
mod mpc_api;
pub use mpc_api::WarmStartReport;
