//! Riccati recursion for the switched LQ problem of [`crate::lq`], with exact elimination of the
//! switching times.
//!
//! # Derivation (own; checked against [`crate::dense_kkt`])
//! Inside phase `k` the time directions enter only as `δ = dD_k` (the phase-duration step) and
//! `β = dt_k` (the step of the event ending the phase). Both are constant along the phase, so the
//! recursion is an ordinary Riccati recursion on the augmented state `(dx, δ, β)`, stored as
//! ```text
//!   V_i(x, δ, β) = ½xᵀPx + sᵀx + δΨᵀx + βΦᵀx + ½ξδ² + χδβ + ½ρβ² + ηδ + ιβ    (+ const)
//! ```
//! with the costate `λ_i = ∂V_i/∂x = Px + s + Ψδ + Φβ`. At a phase boundary (backwards from the
//! first grid of phase `k` to the last of phase `k−1`) we substitute `δ_k = β_k − c`, `c = dt_{k−1}`,
//! add the phase and event terms and minimize over `β_k = dt_k` (if optimized):
//! `σ = ξ + 2χ + ρ + qtt_e + reg`, `v = Ψ + Φ`, giving the policy
//! `dt_k = −(vᵀx − (ξ+χ)c + η + ι + h_e)/σ` and the rank-one update `P ← P − vvᵀ/σ`.
//! A switching constraint is eliminated exactly inside its grid's control QP: with
//! `S = D G⁻¹ Dᵀ` and `r(x, δ, β)` the constraint value at the unconstrained minimizer, the value
//! function gains `½ rᵀS⁻¹r` and the multiplier is `ν = S⁻¹r`.
//!
//! # Safeguard
//! If `|dt0| = |η+ι+h_e|/σ > max_dts` or `σ < √ε`, `σ ← max(|σ| + |η+ι+h_e|/max_dts, √ε)`
//! (robotoc-notes §3.6, plus the floor); the step is then the exact step of a problem with extra
//! curvature on that event.

pub(crate) mod kernels;
mod structure;
use kernels::{Diag, Init, Seg};
pub use kernels::{Isa, SIMD_ENV};
use structure::ConfigRows;

use crate::lq::{EventLq, GridKind, LqError, LqGrid, LqProblem, LqSolution, PhaseLq};
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Col, ColMut, ColRef, Mat, MatMut, MatRef};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Settings of the Riccati recursion.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RiccatiSettings {
    /// Cap on the nominal switching-time step in the reduced-Hessian safeguard \[s\].
    pub max_dts: f64,
}

impl Default for RiccatiSettings {
    fn default() -> Self {
        Self { max_dts: 0.1 }
    }
}

/// Invalid Riccati settings.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RiccatiSettingsError {
    /// `max_dts` must be positive and finite.
    #[error("max_dts = {0} must be positive and finite")]
    MaxDts(f64),
}

impl RiccatiSettings {
    /// Check the settings.
    pub fn validate(&self) -> Result<(), RiccatiSettingsError> {
        if !(self.max_dts > 0.0 && self.max_dts.is_finite()) {
            return Err(RiccatiSettingsError::MaxDts(self.max_dts));
        }
        Ok(())
    }
}

/// Outcome of a factorization or solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RiccatiStatus {
    /// Success; `capped_events` switching-time eliminations had their curvature raised by the
    /// safeguard.
    Solved {
        /// Events whose step was capped.
        capped_events: usize,
    },
    /// The reduced control Hessian `G = Quu + BᵀP′B` is not positive definite at this grid.
    HessianNotPd {
        /// Grid index.
        grid: usize,
    },
    /// `Phiu·G⁻¹·Phiuᵀ` is not positive definite (constraint rows dependent) at this grid.
    ConstraintRankDeficient {
        /// Grid index.
        grid: usize,
    },
}

impl RiccatiStatus {
    /// Whether the step is usable.
    pub fn is_solved(&self) -> bool {
        matches!(self, RiccatiStatus::Solved { .. })
    }
}

/// Quadratic value function in `(x, δ, β)`.
#[derive(Clone, Debug)]
pub struct ValueFn {
    /// Hessian in x.
    pub P: Mat<f64>,
    /// Gradient in x.
    pub s: Col<f64>,
    /// Coefficient of `δ·x`.
    pub psi: Col<f64>,
    /// Coefficient of `β·x`.
    pub phi: Col<f64>,
    /// Coefficient of `½δ²`.
    pub xi: f64,
    /// Coefficient of `δβ`.
    pub chi: f64,
    /// Coefficient of `½β²`.
    pub rho: f64,
    /// Coefficient of `δ`.
    pub eta: f64,
    /// Coefficient of `β`.
    pub iota: f64,
}

impl ValueFn {
    fn new(nx: usize) -> Self {
        Self {
            P: Mat::zeros(nx, nx),
            s: Col::zeros(nx),
            psi: Col::zeros(nx),
            phi: Col::zeros(nx),
            xi: 0.0,
            chi: 0.0,
            rho: 0.0,
            eta: 0.0,
            iota: 0.0,
        }
    }
}

/// Factorization of one grid: value function and feedback policy
/// `du = K dx + k + T δ + W β`, `dν = M dx + m + mt δ + mb β`.
#[derive(Clone, Debug)]
pub struct RiccatiFactor {
    /// Value function at this grid.
    pub v: ValueFn,
    /// Feedback gain, `nu × nx`.
    pub K: Mat<f64>,
    /// Feedforward.
    pub k: Col<f64>,
    /// Sensitivity of du to the phase-duration step δ.
    pub T: Col<f64>,
    /// Sensitivity of du to the phase-end switching-time step β.
    pub W: Col<f64>,
    /// Switching-constraint multiplier feedback, `nc_max × nx`.
    pub M: Mat<f64>,
    /// Multiplier feedforward.
    pub m: Col<f64>,
    /// Multiplier sensitivity to δ.
    pub mt: Col<f64>,
    /// Multiplier sensitivity to β.
    pub mb: Col<f64>,
}

/// Switching-time policy of one event: `dt_e = dtsdxᵀ dx + dtsdc·dt_{e−1} + dts0`, with `dx` the
/// state direction at the first grid of phase `e` (grid 0 for event 0).
#[derive(Clone, Debug)]
pub struct StoPolicy {
    /// Feedback on the state.
    pub dtsdx: Col<f64>,
    /// Feedback on the previous switching-time step.
    pub dtsdc: f64,
    /// Feedforward.
    pub dts0: f64,
    /// Grid at which the policy applies.
    pub grid: usize,
}

/// What the backward pass reads besides the grids: the phase and event terms. Apart from the
/// grids, so that a pass can run while other threads still write the grids it has not reached.
#[derive(Clone, Copy, Debug)]
pub struct LqTimes<'a> {
    /// Per-phase terms (at least `events.len() + 1`).
    pub phases: &'a [PhaseLq],
    /// The active events.
    pub events: &'a [EventLq],
}

impl<'a> LqTimes<'a> {
    /// The phase and event terms of `lq`.
    pub fn of(lq: &'a LqProblem) -> Self {
        Self {
            phases: &lq.phases,
            events: &lq.events[..lq.num_events()],
        }
    }

    /// [`LqProblem::phase_sto`] on these events.
    fn phase_sto(&self, k: usize) -> bool {
        let e = self.events;
        (k > 0 && e.get(k - 1).is_some_and(|e| e.optimized))
            || e.get(k).is_some_and(|e| e.optimized)
    }
}

/// [`RiccatiSolver::backward`] taken one grid at a time, last grid first, so that it can follow
/// an evaluation that finishes the grids in that order: the same operations in the same order
/// (the same bits) as the whole pass.
#[derive(Debug)]
pub struct BackwardPass {
    /// Grids of the problem.
    n: usize,
    /// Grids `remaining..n` are done.
    remaining: usize,
    capped: usize,
    sto_reg: f64,
    failed: Option<RiccatiStatus>,
}

impl BackwardPass {
    /// The grid the next [`RiccatiSolver::backward_step`] needs (`None` when all are done or a
    /// step failed).
    pub fn next_grid(&self) -> Option<usize> {
        (self.failed.is_none() && self.remaining > 0).then(|| self.remaining - 1)
    }
}

/// [`RiccatiSolver::forward`] taken one grid at a time, grid 0 first (the same operations in
/// the same order), so that a caller can hand each grid on as soon as its directions are known.
#[derive(Debug)]
pub struct ForwardPass {
    /// Grids `0..next` are done.
    next: usize,
    /// Step of the switching time that started the current phase, and of the one ending it.
    c: f64,
    beta: f64,
}

impl ForwardPass {
    /// The grid the next [`RiccatiSolver::forward_step`] computes (`n` when all are done).
    pub fn next_grid(&self) -> usize {
        self.next
    }
}

/// One grid's entries of an [`LqSolution`] for [`RiccatiSolver::forward_step`]: its state
/// direction (read), its costate, control and multiplier directions and the next grid's state
/// direction (written; `None` only on the terminal grid).
pub struct ForwardRows<'a> {
    /// `dx[i]`.
    pub dx: ColRef<'a, f64>,
    /// `dlmd[i]`.
    pub dlmd: ColMut<'a, f64>,
    /// `du[i]`.
    pub du: ColMut<'a, f64>,
    /// `dnu[i]`.
    pub dnu: ColMut<'a, f64>,
    /// `dx[i + 1]`.
    pub dx_next: Option<ColMut<'a, f64>>,
}

/// What a forward step gives its phase: `ddur[phase]` (the same on every grid of the phase)
/// and, on a phase's first grid, `dts[e]` of the event that ended the previous phase.
#[derive(Clone, Copy, Debug)]
pub struct ForwardPhase {
    /// The grid's phase.
    pub phase: usize,
    /// `ddur[phase]`.
    pub ddur: f64,
    /// `(e, dts[e])`.
    pub dts: Option<(usize, f64)>,
}

struct Work {
    /// `[H; G]`, `(nx+nu) × nu`; G's Cholesky factor replaces G in place.
    hg: Mat<f64>,
    e: Mat<f64>,
    s: Mat<f64>,
    rx: Mat<f64>,
    /// `[A B]ᵀ`, `(nx+nu) × nx`.
    abt: Mat<f64>,
    /// `[A B]ᵀP′`, `(nx+nu) × nx`.
    yt: Mat<f64>,
    /// `[defect ft]` and `P′[defect ft]`, `nx × 2`.
    vin: Mat<f64>,
    vout: Mat<f64>,
    /// `[pbs pf Φ′]`, `nx × 3`, and `[A B]ᵀ` times it.
    rhs: Mat<f64>,
    t3: Mat<f64>,
    /// `[H; rhs rows]·G⁻¹` (`Kᵀ` and the `k T W` rows, negated), `(nx+3) × nu`.
    kt: Mat<f64>,
    /// `[k T W]`, `nu × 3`, their right-hand sides, and `H[k T W]`, `nx × 3`.
    ktw: Mat<f64>,
    /// Right-hand sides of `[k T W]` as rows (`3 × nu`) and their solution.
    rhsut: Mat<f64>,
    /// Switching-constraint scratch: `Eᵀ` (`nc × nu`), `rxᵀ` and `Mᵀ` (`nx × nc`),
    /// `[r0 rd rb]` (`nc × 3`), its transpose, `[m mt mb]`.
    et: Mat<f64>,
    rxt: Mat<f64>,
    mtr: Mat<f64>,
    r3: Mat<f64>,
    r3t: Mat<f64>,
    m3: Mat<f64>,
    hk3: Mat<f64>,
    /// Pattern of the q rows of `[A B]` of the current grid.
    rows: ConfigRows,
    /// Detect that pattern (else always the dense products).
    exploit_rows: bool,
}

/// Riccati solver: factorization storage and scratch sized once.
pub struct RiccatiSolver {
    settings: RiccatiSettings,
    nx: usize,
    nu: usize,
    nc_max: usize,
    factors: Vec<RiccatiFactor>,
    policies: Vec<StoPolicy>,
    w: Work,
    vm: ValueFn,
    vtmp: Col<f64>,
    isa: Isa,
}

/// Dot product with 4 independent accumulators (a single chain is FMA-latency bound and does
/// not vectorize without reassociation).
fn dot_slice(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a4, b4) = (a[..n].chunks_exact(4), b[..n].chunks_exact(4));
    let (ra, rb) = (a4.remainder(), b4.remainder());
    let mut acc = [0.0f64; 4];
    for (x, y) in a4.zip(b4) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

fn dot(a: ColRef<'_, f64>, b: ColRef<'_, f64>) -> f64 {
    match (a.try_as_col_major(), b.try_as_col_major()) {
        (Some(x), Some(y)) => dot_slice(x.as_slice(), y.as_slice()),
        _ => (0..a.nrows()).map(|i| a[i] * b[i]).sum(),
    }
}

fn axpy(y: ColMut<'_, f64>, alpha: f64, x: ColRef<'_, f64>) {
    let mut y = y;
    assert_eq!(y.nrows(), x.nrows());
    if let (Some(ys), Some(xs)) = (y.rb_mut().try_as_col_major_mut(), x.try_as_col_major()) {
        for (a, b) in ys.as_slice_mut().iter_mut().zip(xs.as_slice()) {
            *a += alpha * b;
        }
        return;
    }
    for i in 0..x.nrows() {
        y[i] += alpha * x[i];
    }
}

fn symmetrize(m: MatMut<'_, f64>) {
    let mut m = m;
    let n = m.nrows();
    for j in 0..n {
        for i in (j + 1)..n {
            let a = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = a;
            m[(j, i)] = a;
        }
    }
}

impl RiccatiSolver {
    /// Allocate for the dimensions of `lq`.
    pub fn new(lq: &LqProblem, settings: RiccatiSettings) -> Result<Self, RiccatiSettingsError> {
        settings.validate()?;
        let d = lq.dims;
        let (nx, nu, nc) = (d.nx, d.nu, d.nc_max);
        let factors = (0..d.max_grids)
            .map(|_| RiccatiFactor {
                v: ValueFn::new(nx),
                K: Mat::zeros(nu, nx),
                k: Col::zeros(nu),
                T: Col::zeros(nu),
                W: Col::zeros(nu),
                M: Mat::zeros(nc, nx),
                m: Col::zeros(nc),
                mt: Col::zeros(nc),
                mb: Col::zeros(nc),
            })
            .collect();
        let policies = (0..d.max_events)
            .map(|_| StoPolicy {
                dtsdx: Col::zeros(nx),
                dtsdc: 0.0,
                dts0: 0.0,
                grid: 0,
            })
            .collect();
        let w = Work {
            hg: Mat::zeros(nx + nu, nu),
            e: Mat::zeros(nu, nc),
            s: Mat::zeros(nc, nc),
            rx: Mat::zeros(nc, nx),
            abt: Mat::zeros(nx + nu, nx),
            yt: Mat::zeros(nx + nu, nx),
            vin: Mat::zeros(nx, 2),
            vout: Mat::zeros(nx, 2),
            rhs: Mat::zeros(nx, 3),
            t3: Mat::zeros(nx + nu, 3),
            kt: Mat::zeros(nx + 3, nu),
            ktw: Mat::zeros(nu, 3),
            rhsut: Mat::zeros(3, nu),
            et: Mat::zeros(nc, nu),
            rxt: Mat::zeros(nx, nc),
            mtr: Mat::zeros(nx, nc),
            r3: Mat::zeros(nc, 3),
            r3t: Mat::zeros(3, nc),
            m3: Mat::zeros(nc, 3),
            hk3: Mat::zeros(nx, 3),
            rows: ConfigRows::new(nx),
            exploit_rows: true,
        };
        Ok(Self {
            settings,
            nx,
            nu,
            nc_max: nc,
            factors,
            policies,
            w,
            vm: ValueFn::new(nx),
            vtmp: Col::zeros(nx),
            isa: Isa::detect(),
        })
    }

    /// Settings in use.
    pub fn settings(&self) -> &RiccatiSettings {
        &self.settings
    }

    /// Kernel instruction set in use (detected at construction).
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Force a kernel level (e.g. to test each one); requesting a SIMD set the CPU lacks keeps
    /// the portable one.
    pub fn set_isa(&mut self, isa: Isa) {
        self.isa = if isa.supported() { isa } else { Isa::Portable };
    }

    /// Whether the backward pass skips the structural zeros of the configuration rows of the
    /// state equation when a grid has them (default; `false`: dense products everywhere, the
    /// oracle of the structured ones).
    pub fn set_exploit_structure(&mut self, on: bool) {
        self.w.exploit_rows = on;
    }

    /// Per-grid factorizations (valid after [`RiccatiSolver::backward`]).
    pub fn factors(&self) -> &[RiccatiFactor] {
        &self.factors
    }

    /// Per-event switching-time policies (valid for optimized events after the backward pass).
    pub fn policies(&self) -> &[StoPolicy] {
        &self.policies
    }

    fn check_dims(&self, lq: &LqProblem) -> Result<(), LqError> {
        let d = lq.dims;
        if d.nx != self.nx || d.nu != self.nu || d.nc_max != self.nc_max {
            return Err(LqError::Dims("LQ problem dims differ from the solver's"));
        }
        if d.max_grids > self.factors.len() || d.max_events > self.policies.len() {
            return Err(LqError::Dims("LQ problem capacities exceed the solver's"));
        }
        Ok(())
    }

    /// Backward pass. `sto_reg` is added to the curvature of every optimized switching time (the
    /// heuristic large STO penalty of paper §III-C; 0 for the exact Newton step). Allocates nothing.
    pub fn backward(&mut self, lq: &LqProblem, sto_reg: f64) -> Result<RiccatiStatus, LqError> {
        let mut pass = self.begin_backward(lq, sto_reg)?;
        lq.validate()?;
        let times = LqTimes::of(lq);
        while let Some(i) = pass.next_grid() {
            self.backward_step(&mut pass, times, &lq.grids[i])?;
        }
        Ok(self.finish_backward(pass, times))
    }

    /// Starts a [`BackwardPass`] over the grids of `lq` (checks its dimensions only: run
    /// [`LqProblem::validate`] before trusting the result).
    pub fn begin_backward(&self, lq: &LqProblem, sto_reg: f64) -> Result<BackwardPass, LqError> {
        self.check_dims(lq)?;
        let n = lq.num_grids();
        if n < 2 {
            return Err(LqError::Structure {
                grid: 0,
                reason: "need at least one stage and a terminal grid",
            });
        }
        Ok(BackwardPass {
            n,
            remaining: n,
            capped: 0,
            sto_reg,
            failed: None,
        })
    }

    /// Backward step of grid [`BackwardPass::next_grid`], whose data is `g` (a no-op once the
    /// pass failed or is complete). Allocates nothing.
    pub fn backward_step(
        &mut self,
        pass: &mut BackwardPass,
        times: LqTimes<'_>,
        g: &LqGrid,
    ) -> Result<(), LqError> {
        let Some(i) = pass.next_grid() else {
            return Ok(());
        };
        if g.nc > self.nc_max {
            return Err(LqError::Structure {
                grid: i,
                reason: "nc exceeds nc_max",
            });
        }
        pass.remaining = i;
        if i + 1 == pass.n {
            // terminal
            let f = &mut self.factors[i];
            f.v.P.copy_from(&g.qxx);
            symmetrize(f.v.P.as_mut());
            f.v.s.copy_from(&g.lx);
            zero_sto(&mut f.v);
            return Ok(());
        }
        let ne = times.events.len();
        let k = g.phase;
        let sto = times.phase_sto(k);
        let stob = k < ne && times.events[k].optimized;
        let (head, tail) = self.factors.split_at_mut(i + 1);
        let f = &mut head[i];
        let next_is_vm = g.kind.ends_phase();
        if next_is_vm {
            let k1 = k + 1;
            let end_opt = k1 < ne && times.events[k1].optimized;
            let ev = if k1 < ne {
                times.events[k1]
            } else {
                EventLq::default()
            };
            let pol = if end_opt {
                Some(&mut self.policies[k1])
            } else {
                None
            };
            let c = transition(
                &tail[0].v,
                times.phases[k1],
                times.phase_sto(k1),
                end_opt,
                stob,
                ev,
                pass.sto_reg,
                self.settings.max_dts,
                &mut self.vm,
                &mut self.vtmp,
                pol,
                self.isa,
            );
            if end_opt {
                self.policies[k1].grid = i + 1;
            }
            pass.capped += c as usize;
        }
        let vn = if next_is_vm { &self.vm } else { &tail[0].v };
        pass.failed = step(g, vn, f, &mut self.w, sto, stob, i, self.isa);
        Ok(())
    }

    /// Ends a pass whose grids are all done: eliminates the first switching time at grid 0
    /// (phase 0 starts at the fixed horizon start).
    ///
    /// # Panics
    /// If grids remain (see [`BackwardPass::next_grid`]).
    pub fn finish_backward(&mut self, pass: BackwardPass, times: LqTimes<'_>) -> RiccatiStatus {
        if let Some(s) = pass.failed {
            return s;
        }
        assert!(pass.remaining == 0, "finish_backward: grids remain");
        let mut capped = pass.capped;
        let end_opt = !times.events.is_empty() && times.events[0].optimized;
        if times.phase_sto(0) && end_opt {
            let c = transition(
                &self.factors[0].v,
                times.phases[0],
                true,
                true,
                false,
                times.events[0],
                pass.sto_reg,
                self.settings.max_dts,
                &mut self.vm,
                &mut self.vtmp,
                Some(&mut self.policies[0]),
                self.isa,
            );
            self.policies[0].grid = 0;
            capped += c as usize;
        }
        RiccatiStatus::Solved {
            capped_events: capped,
        }
    }

    /// Forward pass after a successful [`RiccatiSolver::backward`]: fills `sol`. Allocates nothing.
    pub fn forward(&self, lq: &LqProblem, sol: &mut LqSolution) {
        let n = lq.num_grids();
        let mut pass = self.begin_forward(lq, sol.dx[0].as_mut());
        // (a terminal grid ends the pass)
        while pass.next_grid() < n {
            let i = pass.next_grid();
            let (dx, rest) = sol.dx.split_at_mut(i + 1);
            let rows = ForwardRows {
                dx: dx[i].as_ref(),
                dlmd: sol.dlmd[i].as_mut(),
                du: sol.du[i].as_mut(),
                dnu: sol.dnu[i].as_mut(),
                dx_next: rest.first_mut().map(|x| x.as_mut()),
            };
            let phase = self.forward_step(lq, &mut pass, rows);
            sol.ddur[phase.phase] = phase.ddur;
            if let Some((e, dt)) = phase.dts {
                sol.dts[e] = dt;
            }
        }
        self.finish_forward(lq, sol);
    }

    /// Starts [`RiccatiSolver::forward`] grid by grid: `dx0` (grid 0's state direction) from
    /// the problem.
    pub fn begin_forward(&self, lq: &LqProblem, dx0: ColMut<'_, f64>) -> ForwardPass {
        let mut dx0 = dx0;
        dx0.copy_from(&lq.dx0);
        let beta = if lq.num_events() > 0 && lq.events[0].optimized {
            let p = &self.policies[0];
            dot(p.dtsdx.as_ref(), dx0.rb()) + p.dts0
        } else {
            0.0
        };
        ForwardPass {
            next: 0,
            c: 0.0,
            beta,
        }
    }

    /// The forward step of grid [`ForwardPass::next_grid`]: its costate, control and
    /// multiplier directions and the next grid's state direction (the same operations as
    /// [`RiccatiSolver::forward`]); returns its phase terms.
    ///
    /// # Panics
    /// If every grid is done, or `rows.dx_next` is `None` on a grid that is not terminal.
    pub fn forward_step(
        &self,
        lq: &LqProblem,
        pass: &mut ForwardPass,
        rows: ForwardRows<'_>,
    ) -> ForwardPhase {
        let i = pass.next;
        assert!(i < lq.num_grids(), "forward_step: every grid is done");
        pass.next += 1;
        let ne = lq.num_events();
        let g = &lq.grids[i];
        let k = g.phase;
        let mut dts = None;
        if i > 0 && lq.grids[i - 1].kind.ends_phase() {
            dts = Some((k - 1, pass.beta));
            pass.c = pass.beta;
            pass.beta = if k < ne && lq.events[k].optimized {
                let p = &self.policies[k];
                dot(p.dtsdx.as_ref(), rows.dx) + p.dtsdc * pass.c + p.dts0
            } else {
                0.0
            };
        }
        let (c, beta) = (pass.c, pass.beta);
        let delta = if lq.phase_sto(k) { beta - c } else { 0.0 };
        let phase = ForwardPhase {
            phase: k,
            ddur: delta,
            dts,
        };
        let f = &self.factors[i];
        let x = rows.dx;
        {
            let mut l = rows.dlmd;
            copy_col(l.rb_mut(), f.v.s.as_ref());
            gv(self.isa, l.rb_mut(), true, f.v.P.as_ref(), x, 1.0);
            axpy(l.rb_mut(), delta, f.v.psi.as_ref());
            axpy(l.rb_mut(), beta, f.v.phi.as_ref());
        }
        if g.kind == GridKind::Terminal {
            pass.next = lq.num_grids();
            return phase;
        }
        let nu = g.nu();
        let mut u = rows.du;
        u.fill(0.0);
        let mut u = u.subrows_mut(0, nu);
        if nu > 0 {
            copy_col(u.rb_mut(), f.k.as_ref().subrows(0, nu));
            gv(
                self.isa,
                u.rb_mut(),
                true,
                f.K.as_ref().subrows(0, nu),
                x,
                1.0,
            );
            axpy(u.rb_mut(), delta, f.T.as_ref().subrows(0, nu));
            axpy(u.rb_mut(), beta, f.W.as_ref().subrows(0, nu));
        }
        if g.nc > 0 {
            let nc = g.nc;
            let mut nv = rows.dnu.subrows_mut(0, nc);
            nv.copy_from(f.m.as_ref().subrows(0, nc));
            gv(
                self.isa,
                nv.rb_mut(),
                true,
                f.M.as_ref().subrows(0, nc),
                x,
                1.0,
            );
            axpy(nv.rb_mut(), delta, f.mt.as_ref().subrows(0, nc));
            axpy(nv.rb_mut(), beta, f.mb.as_ref().subrows(0, nc));
        }
        let mut xn = rows
            .dx_next
            .expect("forward_step: a grid that is not terminal needs the next state");
        copy_col(xn.rb_mut(), g.defect.as_ref());
        gv(self.isa, xn.rb_mut(), true, g.a.as_ref(), x, 1.0);
        if nu > 0 {
            gv(self.isa, xn.rb_mut(), true, g.b_act(), u.rb(), 1.0);
        }
        axpy(xn.rb_mut(), delta, g.sto.ft.as_ref());
        phase
    }

    /// Ends the grid-by-grid forward pass: the switching-time steps past the active events are 0.
    pub fn finish_forward(&self, lq: &LqProblem, sol: &mut LqSolution) {
        for e in sol.dts.iter_mut().skip(lq.num_events()) {
            *e = 0.0;
        }
    }

    /// Feedback gain of grid 0 for the MPC: `du_0 = gain·dx_0 + const` after a successful
    /// [`RiccatiSolver::backward`], `gain` being `nu × nx` in the tangent coordinates of `dx0`
    /// (`dx_0 = [x_meas ⊖ x_plan]`, `dq` through the model's `difference`). It is the factor's
    /// `K` plus, when the first switching time is optimized, the switching-time feedback
    /// folded in: `K + (T + W)·dtsdxᵀ` (the step of `dt_0` moves with the state). Rows past the
    /// grid's control dimension (an impulse grid 0 has none) are zero. Allocates nothing.
    ///
    /// # Panics
    /// If `gain` is not `nu × nx`.
    pub fn initial_feedback_gain(&self, lq: &LqProblem, gain: MatMut<'_, f64>) {
        let mut gain = gain;
        assert!(
            gain.nrows() == self.nu && gain.ncols() == self.nx,
            "gain must be nu × nx"
        );
        gain.fill(0.0);
        let g = &lq.grids[0];
        let nu = g.nu();
        if nu == 0 {
            return;
        }
        let f = &self.factors[0];
        gain.rb_mut()
            .subrows_mut(0, nu)
            .copy_from(f.K.as_ref().subrows(0, nu));
        if lq.num_events() > 0 && lq.events[0].optimized && lq.phase_sto(0) {
            // phase 0 starts at the fixed horizon start: δ = β = dt_0 = dtsdxᵀ dx + …
            let p = &self.policies[0];
            for j in 0..self.nx {
                let c = p.dtsdx[j];
                for r in 0..nu {
                    gain[(r, j)] += (f.T[r] + f.W[r]) * c;
                }
            }
        }
    }

    /// Backward and forward pass. Allocates nothing.
    pub fn solve(
        &mut self,
        lq: &LqProblem,
        sto_reg: f64,
        sol: &mut LqSolution,
    ) -> Result<RiccatiStatus, LqError> {
        let st = self.backward(lq, sto_reg)?;
        if st.is_solved() {
            self.forward(lq, sol);
        }
        Ok(st)
    }
}

fn zero_sto(v: &mut ValueFn) {
    v.psi.fill(0.0);
    v.phi.fill(0.0);
    v.xi = 0.0;
    v.chi = 0.0;
    v.rho = 0.0;
    v.eta = 0.0;
    v.iota = 0.0;
}

/// Re-express the value function at the first grid of phase `k` in the coordinates of phase
/// `k−1`, eliminating `dt_k` if it is optimized. Returns whether the safeguard acted.
#[allow(clippy::too_many_arguments)]
fn transition(
    vn: &ValueFn,
    phase: PhaseLq,
    sto_k: bool,
    end_opt: bool,
    start_opt: bool,
    ev: EventLq,
    reg: f64,
    max_dts: f64,
    out: &mut ValueFn,
    v: &mut Col<f64>,
    pol: Option<&mut StoPolicy>,
    isa: Isa,
) -> bool {
    kernels::copy_into(isa, out.P.as_mut(), vn.P.as_ref());
    out.s.copy_from(&vn.s);
    zero_sto(out);
    if !sto_k {
        return false;
    }
    let xi = vn.xi + phase.qtt;
    let eta = vn.eta + phase.h;
    let mut capped = false;
    if end_opt {
        v.copy_from(&vn.psi);
        *v += &vn.phi;
        let mut sigma = xi + 2.0 * vn.chi + vn.rho + ev.qtt + reg;
        let num = eta + vn.iota + ev.h;
        let coef = xi + vn.chi;
        if sigma * max_dts < num.abs() || sigma < f64::EPSILON.sqrt() {
            // floor: a flat reduced Hessian with zero gradient must not divide by ~0
            sigma = (sigma.abs() + num.abs() / max_dts).max(f64::EPSILON.sqrt());
            capped = true;
        }
        let inv = 1.0 / sigma;
        // P ← P − vvᵀ/σ
        for j in 0..v.nrows() {
            axpy(out.P.as_mut().col_mut(j), -inv * v[j], v.as_ref());
        }
        axpy(out.s.as_mut(), -num * inv, v.as_ref());
        if start_opt {
            out.phi.copy_from(v.as_ref());
            out.phi *= faer::Scale(coef * inv);
            axpy(out.phi.as_mut(), -1.0, vn.psi.as_ref());
            out.rho = xi - coef * coef * inv;
            out.iota = -eta + coef * num * inv;
        }
        if let Some(p) = pol {
            p.dtsdx.copy_from(v.as_ref());
            p.dtsdx *= faer::Scale(-inv);
            p.dtsdc = if start_opt { coef * inv } else { 0.0 };
            p.dts0 = -num * inv;
        }
    } else if start_opt {
        out.phi.copy_from(&vn.psi);
        out.phi *= faer::Scale(-1.0);
        out.rho = xi;
        out.iota = -eta;
    }
    capped
}

/// `dst (=|+=) alpha·lhs·v` through the blocked kernel.
fn gv(
    isa: Isa,
    dst: ColMut<'_, f64>,
    acc: bool,
    lhs: MatRef<'_, f64>,
    v: ColRef<'_, f64>,
    alpha: f64,
) {
    let init = if acc { Init::Acc } else { Init::Zero };
    kernels::gemm(isa, dst.as_mat_mut(), init, lhs, v.as_mat(), alpha, false);
}

/// `y += x` on columns.
fn add_to(y: ColMut<'_, f64>, x: ColRef<'_, f64>) {
    axpy(y, 1.0, x);
}

/// `y = x` on columns, as a slice copy when both are contiguous (faer's `copy_from` costs
/// several times the copy of 36 entries).
fn copy_col(y: ColMut<'_, f64>, x: ColRef<'_, f64>) {
    let mut y = y;
    if let (Some(ys), Some(xs)) = (y.rb_mut().try_as_col_major_mut(), x.try_as_col_major()) {
        ys.as_slice_mut().copy_from_slice(xs.as_slice());
        return;
    }
    y.copy_from(x);
}

/// Backward step of one non-terminal grid; `Some(status)` on failure.
///
/// With `[A B]ᵀ` transposed once, every product is a unit-stride `A·B` for the blocked kernel:
/// `Yᵀ = [A B]ᵀP′`, `P = Qxx + (AᵀP′)A` (lower triangle only), `H = Qxu + (AᵀP′)B`,
/// `G = Quu + (BᵀP′)B`; the vector terms of all sensitivities go through one product each
/// (`P′[d ft]`, `[A B]ᵀ[pbs pf φ′]`, `H[k T W]`), and `K = −G⁻¹Hᵀ` by column operations on H.
#[allow(clippy::too_many_arguments)]
fn step(
    g: &LqGrid,
    vn: &ValueFn,
    f: &mut RiccatiFactor,
    w: &mut Work,
    sto: bool,
    stob: bool,
    grid: usize,
    isa: Isa,
) -> Option<RiccatiStatus> {
    let nx = g.a.nrows();
    let nu = g.nu();
    let nc = g.nc;
    let nab = nx + nu;
    let a = g.a.as_ref();
    let b = g.b_act();
    let pn = vn.P.as_ref();
    debug_assert!(
        !stob || sto,
        "an optimized phase-end event moves the phase duration"
    );
    // Rows r0.. of [A B] go through the dense kernel: all, or only the v rows when the q rows
    // have the pattern of `structure` (their part is added by `rows`).
    let rows = w.exploit_rows && w.rows.detect(a, b);
    let r0 = if rows { w.rows.dense_rows() } else { 0 };
    let nd = nx - r0;
    // [A B]ᵀ (those rows as columns; the rows of A's leading block too) and Yᵀ = [A B]ᵀ P′
    let nb = if rows { w.rows.block() } else { 0 };
    // whole 4-row tiles where they fit (rows 0..8 and 16.. for the A1: the extra columns of
    // [A B]ᵀ are read by no product; partial tiles need masked moves)
    let t0 = r0 & !3;
    let tb = if nb.next_multiple_of(4) <= t0 {
        nb.next_multiple_of(4)
    } else {
        nb
    };
    let t0 = if tb <= t0 { t0 } else { r0 };
    kernels::transpose_into(
        isa,
        w.abt.as_mut().submatrix_mut(0, 0, nx, tb),
        a.subrows(0, tb),
    );
    kernels::transpose_into(
        isa,
        w.abt.as_mut().submatrix_mut(0, t0, nx, nx - t0),
        a.subrows(t0, nx - t0),
    );
    if nu > 0 {
        kernels::transpose_into(
            isa,
            w.abt.as_mut().submatrix_mut(nx, t0, nu, nx - t0),
            b.subrows(t0, nx - t0),
        );
    }
    let abt = w.abt.as_ref().submatrix(0, r0, nab, nd);
    // Yᵀ: the A rows in full, the B rows only in the columns r0.. that [H; G] reads (B's q rows
    // are zero when `rows`)
    kernels::gemm(
        isa,
        w.yt.as_mut().subrows_mut(0, nx),
        Init::Zero,
        abt.subrows(0, nx),
        pn.subrows(r0, nd),
        1.0,
        false,
    );
    kernels::gemm(
        isa,
        w.yt.as_mut().submatrix_mut(nx, r0, nu, nd),
        Init::Zero,
        abt.subrows(nx, nu),
        pn.submatrix(r0, r0, nd, nd),
        1.0,
        false,
    );
    if rows {
        let at = w.abt.as_ref();
        w.rows
            .add_transposed_product(isa, at, w.yt.as_mut().subrows_mut(0, nx), pn);
    }
    let yt = w.yt.as_ref().subrows(0, nab);
    // P′[d ft]; rhs = [pbs pf φ′] with pbs = P′d + s′, pf = P′ft + Ψ′
    let nv = 1 + sto as usize;
    copy_col(w.vin.col_mut(0), g.defect.as_ref());
    if sto {
        copy_col(w.vin.col_mut(1), g.sto.ft.as_ref());
    }
    kernels::gemm(
        isa,
        w.vout.as_mut().subcols_mut(0, nv),
        Init::Zero,
        pn,
        w.vin.as_ref().subcols(0, nv),
        1.0,
        false,
    );
    let ncol = nv + stob as usize;
    {
        let (mut r, vo) = (w.rhs.as_mut(), w.vout.as_ref());
        copy_col(r.rb_mut().col_mut(0), vo.col(0));
        add_to(r.rb_mut().col_mut(0), vn.s.as_ref());
        if sto {
            copy_col(r.rb_mut().col_mut(1), vo.col(1));
            add_to(r.rb_mut().col_mut(1), vn.psi.as_ref());
        }
        if stob {
            copy_col(r.rb_mut().col_mut(2), vn.phi.as_ref());
        }
    }
    kernels::gemm(
        isa,
        w.t3.as_mut().submatrix_mut(0, 0, nab, ncol),
        Init::Zero,
        abt,
        w.rhs.as_ref().submatrix(r0, 0, nd, ncol),
        1.0,
        false,
    );
    if rows {
        w.rows.add_transposed_product(
            isa,
            w.abt.as_ref(),
            w.t3.as_mut().submatrix_mut(0, 0, nx, ncol),
            w.rhs.as_ref().subcols(0, ncol),
        );
    }
    let pbs = w.rhs.as_ref().col(0);
    let pf = w.rhs.as_ref().col(1);
    let t3 = w.t3.as_ref();
    // s = lx + Aᵀpbs
    copy_col(f.v.s.as_mut(), g.lx.as_ref());
    add_to(f.v.s.as_mut(), t3.col(0).subrows(0, nx));
    zero_sto(&mut f.v);
    f.T.fill(0.0);
    f.W.fill(0.0);
    let ft = g.sto.ft.as_ref();
    if sto {
        // Ψ = hx + Aᵀpf (+ H T)
        copy_col(f.v.psi.as_mut(), g.sto.hx.as_ref());
        add_to(f.v.psi.as_mut(), t3.col(1).subrows(0, nx));
        f.v.xi = g.sto.qtt + dot(ft, pf) + dot(vn.psi.as_ref(), ft) + vn.xi;
        f.v.eta = g.sto.h + dot(ft, pbs) + dot(vn.psi.as_ref(), g.defect.as_ref()) + vn.eta;
    }
    if stob {
        // Φ = AᵀΦ′ (+ H W)
        copy_col(f.v.phi.as_mut(), t3.col(2).subrows(0, nx));
        f.v.chi = dot(vn.phi.as_ref(), ft) + vn.chi;
        f.v.rho = vn.rho;
        f.v.iota = vn.iota + dot(vn.phi.as_ref(), g.defect.as_ref());
    }
    if nu > 0 {
        // H = Qxu + AᵀP′B, G = Quu + BᵀP′B (lower), G = LLᵀ (substitution, not an explicit
        // inverse: G is ill-conditioned when P′ ≫ Quu)
        // into the stacked [H; G], from Qxu and Quu (B's q rows are zero when `rows`)
        let mut hg = w.hg.as_mut().subcols_mut(0, nu);
        let ytd = yt.subcols(r0, nd);
        for (r0h, nh, q) in [(0, nx, g.qxu_act()), (nx, nu, g.quu_act())] {
            kernels::gemm(
                isa,
                hg.rb_mut().subrows_mut(r0h, nh),
                Init::From(q),
                ytd.subrows(r0h, nh),
                b.subrows(r0, nd),
                1.0,
                false,
            );
        }
        if !kernels::chol_lower(hg.rb_mut().subrows_mut(nx, nu)) {
            return Some(RiccatiStatus::HessianNotPd { grid });
        }
        let l = w.hg.as_ref().submatrix(nx, 0, nu, nu);
        let h = w.hg.as_ref().submatrix(0, 0, nx, nu);
        // [k T W] = −G⁻¹[lu + Bᵀpbs, hu + Bᵀpf, BᵀΦ′], solved as rows of their transpose
        let tb = t3.subrows(nx, nu);
        {
            let mut r = w.rhsut.as_mut();
            for i in 0..nu {
                r[(0, i)] = g.lu[i] + tb[(i, 0)];
            }
            if sto {
                for i in 0..nu {
                    r[(1, i)] = g.sto.hu[i] + tb[(i, 1)];
                }
            }
            if stob {
                for i in 0..nu {
                    r[(2, i)] = tb[(i, 2)];
                }
            }
        }
        // one right-side solve for [Kᵀ; k T W rows]: [H; rhs rows]·G⁻¹ (the 3 extra rows ride in
        // the masked lanes of the 36-row pass)
        {
            let mut x = w.kt.as_mut().subcols_mut(0, nu);
            kernels::copy_into(isa, x.rb_mut().subrows_mut(0, nx), h);
            kernels::copy_into(
                isa,
                x.rb_mut().subrows_mut(nx, ncol),
                w.rhsut.as_ref().submatrix(0, 0, ncol, nu),
            );
            kernels::chol_solve_right(isa, l, x.subrows_mut(0, nx + ncol));
        }
        {
            let (kwt, rhs) = (w.kt.as_ref().subrows(nx, 3), w.rhsut.as_ref());
            let mut ktw = w.ktw.as_mut();
            for c in 0..ncol {
                for i in 0..nu {
                    ktw[(i, c)] = -kwt[(c, i)];
                }
            }
            let rowdot =
                |a: usize, b: usize| -> f64 { (0..nu).map(|i| kwt[(a, i)] * rhs[(b, i)]).sum() };
            // T·psiu, psiu·k, W·phiu, phiu·k, T·phiu (k, T, W are minus the solved rows)
            if sto {
                f.v.xi -= rowdot(1, 1);
                f.v.eta -= rowdot(0, 1);
            }
            if stob {
                f.v.rho -= rowdot(2, 2);
                f.v.iota -= rowdot(0, 2);
                f.v.chi -= rowdot(1, 2);
            }
        }
        // K = −(H G⁻¹)ᵀ
        let kt = w.kt.as_ref().submatrix(0, 0, nx, nu);
        kernels::transpose_scaled(isa, f.K.as_mut().subrows_mut(0, nu), kt, -1.0);
        // [s Ψ Φ] += H [k T W]
        kernels::gemm(
            isa,
            w.hk3.as_mut().subcols_mut(0, ncol),
            Init::Zero,
            h,
            w.ktw.as_ref().submatrix(0, 0, nu, ncol),
            1.0,
            false,
        );
        add_to(f.v.s.as_mut(), w.hk3.col(0));
        copy_col(f.k.as_mut().subrows_mut(0, nu), w.ktw.col(0).subrows(0, nu));
        if sto {
            add_to(f.v.psi.as_mut(), w.hk3.col(1));
            copy_col(f.T.as_mut().subrows_mut(0, nu), w.ktw.col(1).subrows(0, nu));
        }
        if stob {
            add_to(f.v.phi.as_mut(), w.hk3.col(2));
            copy_col(f.W.as_mut().subrows_mut(0, nu), w.ktw.col(2).subrows(0, nu));
        }
    }
    // P = Qxx + AᵀP′A + HK (lower) in one product: the v rows of A, with `rows` A's block
    // rows (on the block's columns) and the q diagonal (P's column c gains Yᵀ's column
    // c mod nv scaled), and HK
    {
        let qxx = Init::From(g.qxx.as_ref());
        let ytd = yt.submatrix(0, r0, nx, nd);
        let h = w.hg.as_ref().submatrix(0, 0, nx, nu);
        let hk = Seg::all(h, f.K.as_ref().subrows(0, nu));
        let pm = f.v.P.as_mut();
        if rows {
            let blk = Seg {
                a: yt.submatrix(0, 0, nx, nb),
                b: a.subrows(0, nb),
                cols: w.rows.block_cols(),
            };
            let segs = [Seg::all(ytd, a.subrows(r0, nd)), blk, hk];
            let diag = Diag::Cols {
                d: w.rows.drow(),
                s: yt.submatrix(0, 0, nx, r0),
            };
            let ns = if nu > 0 { 3 } else { 2 };
            kernels::gemm_ext(isa, pm, qxx, &segs[..ns], diag, 1.0, true);
        } else {
            let segs = [Seg::all(ytd, a.subrows(r0, nd)), hk];
            let ns = if nu > 0 { 2 } else { 1 };
            kernels::gemm_ext(isa, pm, qxx, &segs[..ns], Diag::None, 1.0, true);
        }
    }
    // Cholesky factor of G (lower), stacked under H
    let l = w.hg.as_ref().submatrix(nx, 0, nu, nu);
    if nc > 0 {
        let d = g.phiu_act();
        // Eᵀ = D G⁻¹ (rows), E = G⁻¹Dᵀ, S = D E
        let mut et = w.et.as_mut().submatrix_mut(0, 0, nc, nu);
        et.copy_from(d);
        kernels::chol_solve_right(isa, l, et.rb_mut());
        let mut e = w.e.as_mut().submatrix_mut(0, 0, nu, nc);
        kernels::transpose_into(isa, e.rb_mut(), et.rb());
        let mut sm = w.s.as_mut().submatrix_mut(0, 0, nc, nc);
        kernels::gemm(isa, sm.rb_mut(), Init::Zero, d, e.rb(), 1.0, true);
        if !kernels::chol_lower(sm.rb_mut()) {
            return Some(RiccatiStatus::ConstraintRankDeficient { grid });
        }
        let ls = w.s.as_ref().submatrix(0, 0, nc, nc);
        // r = constraint at the unconstrained minimizer, affine in (x, δ, β):
        // rx = Phix + D K, [r0 rd rb] = [res + D k, Phit + D T, D W]
        let mut rx = w.rx.as_mut().subrows_mut(0, nc);
        let phix = Init::From(g.phix_act());
        kernels::gemm(
            isa,
            rx.rb_mut(),
            phix,
            d,
            f.K.as_ref().subrows(0, nu),
            1.0,
            false,
        );
        {
            let mut ktw = w.ktw.as_mut();
            ktw.rb_mut()
                .col_mut(0)
                .subrows_mut(0, nu)
                .copy_from(f.k.as_ref().subrows(0, nu));
            ktw.rb_mut()
                .col_mut(1)
                .subrows_mut(0, nu)
                .copy_from(f.T.as_ref().subrows(0, nu));
            ktw.rb_mut()
                .col_mut(2)
                .subrows_mut(0, nu)
                .copy_from(f.W.as_ref().subrows(0, nu));
        }
        let mut r3 = w.r3.as_mut().submatrix_mut(0, 0, nc, 3);
        kernels::gemm(
            isa,
            r3.rb_mut(),
            Init::Zero,
            d,
            w.ktw.as_ref().subrows(0, nu),
            1.0,
            false,
        );
        for i in 0..nc {
            r3[(i, 0)] += g.sc.res[i];
            r3[(i, 1)] = if sto { r3[(i, 1)] + g.sc.phit[i] } else { 0.0 };
            if !stob {
                r3[(i, 2)] = 0.0;
            }
        }
        // ν = S⁻¹ r: Mᵀ = rxᵀS⁻¹, [m mt mb]ᵀ = [r0 rd rb]ᵀS⁻¹ (row solves)
        let mut rxt = w.rxt.as_mut().subcols_mut(0, nc);
        kernels::transpose_into(isa, rxt.rb_mut(), rx.rb());
        let mut mtr = w.mtr.as_mut().subcols_mut(0, nc);
        mtr.copy_from(rxt.rb());
        kernels::chol_solve_right(isa, ls, mtr.rb_mut());
        kernels::transpose_into(isa, f.M.as_mut().subrows_mut(0, nc), mtr.rb());
        let mut r3t = w.r3t.as_mut().submatrix_mut(0, 0, 3, nc);
        kernels::transpose_into(isa, r3t.rb_mut(), w.r3.as_ref().submatrix(0, 0, nc, 3));
        kernels::chol_solve_right(isa, ls, r3t.rb_mut());
        let mut m3 = w.m3.as_mut().submatrix_mut(0, 0, nc, 3);
        kernels::transpose_into(isa, m3.rb_mut(), r3t.rb());
        f.m.as_mut().subrows_mut(0, nc).copy_from(m3.rb().col(0));
        f.mt.as_mut().subrows_mut(0, nc).copy_from(m3.rb().col(1));
        f.mb.as_mut().subrows_mut(0, nc).copy_from(m3.rb().col(2));
        // V += ½ rᵀS⁻¹r: P += rxᵀM (lower), [s Ψ Φ] += rxᵀ[m mt mb]
        let rxt = w.rxt.as_ref().subcols(0, nc);
        kernels::gemm(
            isa,
            f.v.P.as_mut(),
            Init::Acc,
            rxt,
            f.M.as_ref().subrows(0, nc),
            1.0,
            true,
        );
        let m3 = w.m3.as_ref().submatrix(0, 0, nc, 3);
        kernels::gemm(isa, w.hk3.as_mut(), Init::Zero, rxt, m3, 1.0, false);
        add_to(f.v.s.as_mut(), w.hk3.col(0));
        let r3 = w.r3.as_ref().submatrix(0, 0, nc, 3);
        let cdot = |a: usize, b: usize| -> f64 { (0..nc).map(|i| r3[(i, a)] * m3[(i, b)]).sum() };
        if sto {
            add_to(f.v.psi.as_mut(), w.hk3.col(1));
            f.v.xi += cdot(1, 1);
            f.v.eta += cdot(1, 0);
        }
        if stob {
            add_to(f.v.phi.as_mut(), w.hk3.col(2));
            f.v.chi += cdot(1, 2);
            f.v.rho += cdot(2, 2);
            f.v.iota += cdot(2, 0);
        }
        // du −= E ν
        let e = w.e.as_ref().submatrix(0, 0, nu, nc);
        kernels::gemm(
            isa,
            f.K.as_mut().subrows_mut(0, nu),
            Init::Acc,
            e,
            f.M.as_ref().subrows(0, nc),
            -1.0,
            false,
        );
        kernels::gemm(
            isa,
            w.ktw.as_mut().subrows_mut(0, nu),
            Init::Acc,
            e,
            m3,
            -1.0,
            false,
        );
        f.k.as_mut()
            .subrows_mut(0, nu)
            .copy_from(w.ktw.col(0).subrows(0, nu));
        if sto {
            f.T.as_mut()
                .subrows_mut(0, nu)
                .copy_from(w.ktw.col(1).subrows(0, nu));
        }
        if stob {
            f.W.as_mut()
                .subrows_mut(0, nu)
                .copy_from(w.ktw.col(2).subrows(0, nu));
        }
    }
    // P was built in its lower triangle (the constraint terms are symmetric)
    kernels::fill_upper(isa, f.v.P.as_mut());
    None
}
