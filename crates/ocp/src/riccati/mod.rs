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

mod kernels;
use kernels::Init;
pub use kernels::Isa;

use crate::lq::{EventLq, GridKind, LqError, LqGrid, LqProblem, LqSolution, PhaseLq};
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt;
use faer::linalg::matmul::matmul;
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Accum, Col, ColMut, ColRef, Conj, Mat, MatMut, MatRef, Par};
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
    /// Cholesky factor (lower) of `G`.
    llt: Mat<f64>,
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

struct Work {
    h: Mat<f64>,
    e: Mat<f64>,
    s: Mat<f64>,
    rx: Mat<f64>,
    r0: Col<f64>,
    rd: Col<f64>,
    rb: Col<f64>,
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
    /// `Kᵀ` during its solve, `nx × nu`.
    kt: Mat<f64>,
    /// `[k T W]`, `nu × 3`, their right-hand sides, and `H[k T W]`, `nx × 3`.
    ktw: Mat<f64>,
    /// Right-hand sides of `[k T W]` as rows (`3 × nu`) and their solution.
    rhsut: Mat<f64>,
    kwt: Mat<f64>,
    hk3: Mat<f64>,
    mem: MemBuffer,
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

fn mm(dst: MatMut<'_, f64>, acc: Accum, lhs: MatRef<'_, f64>, rhs: MatRef<'_, f64>, alpha: f64) {
    matmul(dst, acc, lhs, rhs, alpha, Par::Seq);
}

/// dst (=|+=) alpha·lhs·v for a column. Hand loops over contiguous columns: faer's GEMM
/// dispatch costs more than the work for 36-long vectors.
fn mv(dst: ColMut<'_, f64>, acc: Accum, lhs: MatRef<'_, f64>, v: ColRef<'_, f64>, alpha: f64) {
    let mut dst = dst;
    if matches!(acc, Accum::Replace) {
        dst.fill(0.0);
    }
    let (m, n) = (lhs.nrows(), lhs.ncols());
    if m == 0 || n == 0 {
        return;
    }
    let vs = v.try_as_col_major();
    let ds = dst.rb_mut().try_as_col_major_mut();
    match (vs, ds) {
        (Some(vs), Some(ds)) if lhs.row_stride() == 1 => {
            let (vs, ds) = (vs.as_slice(), ds.as_slice_mut());
            for (j, &vj) in vs.iter().enumerate().take(n) {
                let c = lhs.col(j).try_as_col_major().unwrap().as_slice();
                let a = alpha * vj;
                for (d, x) in ds.iter_mut().zip(c) {
                    *d += a * x;
                }
            }
        }
        (Some(vs), Some(ds)) if lhs.col_stride() == 1 => {
            // lhs = Xᵀ with X column-major: dst_i = Σ_k X[k, i] v_k
            let (vs, ds) = (vs.as_slice(), ds.as_slice_mut());
            let x = lhs.transpose();
            for (i, d) in ds.iter_mut().enumerate() {
                let c = x.col(i).try_as_col_major().unwrap().as_slice();
                *d += alpha * dot_slice(c, vs);
            }
        }
        _ => matmul(
            dst.as_mat_mut(),
            Accum::Add,
            lhs,
            v.as_mat(),
            alpha,
            Par::Seq,
        ),
    }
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

/// In-place Cholesky (lower); `false` if not positive definite.
fn chol(a: MatMut<'_, f64>, stack: &mut MemStack) -> bool {
    let mut params: faer::Spec<llt::factor::LltParams, f64> = Default::default();
    params.recursion_threshold = 16;
    params.block_size = 16;
    llt::factor::cholesky_in_place(a, Default::default(), Par::Seq, stack, params).is_ok()
}

/// Solve `L Lᵀ X = B` in place.
fn chol_solve(l: MatRef<'_, f64>, b: MatMut<'_, f64>, stack: &mut MemStack) {
    llt::solve::solve_in_place_with_conj(l, Conj::No, b, Par::Seq, stack);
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
                llt: Mat::zeros(nu, nu),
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
        let p = Default::default();
        let req = StackReq::any_of(&[
            llt::factor::cholesky_in_place_scratch::<f64>(nu.max(nc).max(1), Par::Seq, p),
            llt::solve::solve_in_place_scratch::<f64>(nu.max(nc).max(1), nx.max(1), Par::Seq),
        ]);
        let w = Work {
            h: Mat::zeros(nx, nu),
            e: Mat::zeros(nu, nc),
            s: Mat::zeros(nc, nc),
            rx: Mat::zeros(nc, nx),
            r0: Col::zeros(nc),
            rd: Col::zeros(nc),
            rb: Col::zeros(nc),
            abt: Mat::zeros(nx + nu, nx),
            yt: Mat::zeros(nx + nu, nx),
            vin: Mat::zeros(nx, 2),
            vout: Mat::zeros(nx, 2),
            rhs: Mat::zeros(nx, 3),
            t3: Mat::zeros(nx + nu, 3),
            kt: Mat::zeros(nx, nu),
            ktw: Mat::zeros(nu, 3),
            rhsut: Mat::zeros(3, nu),
            kwt: Mat::zeros(3, nu),
            hk3: Mat::zeros(nx, 3),
            mem: MemBuffer::new(req),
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

    /// Use the portable kernels (`Isa::Portable`), e.g. to test them; requesting a SIMD set the
    /// CPU lacks keeps the portable one.
    pub fn set_isa(&mut self, isa: Isa) {
        self.isa = if isa == Isa::detect() {
            isa
        } else {
            Isa::Portable
        };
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
        self.check_dims(lq)?;
        lq.validate()?;
        let n = lq.num_grids();
        let ne = lq.num_events();
        let max_dts = self.settings.max_dts;
        let mut capped = 0;
        let w = &mut self.w;
        // terminal
        {
            let g = &lq.grids[n - 1];
            let f = &mut self.factors[n - 1];
            f.v.P.copy_from(&g.qxx);
            symmetrize(f.v.P.as_mut());
            f.v.s.copy_from(&g.lx);
            zero_sto(&mut f.v);
        }
        for i in (0..n - 1).rev() {
            let g = &lq.grids[i];
            let k = g.phase;
            let sto = lq.phase_sto(k);
            let stob = k < ne && lq.events[k].optimized;
            let (head, tail) = self.factors.split_at_mut(i + 1);
            let f = &mut head[i];
            let next_is_vm = g.kind.ends_phase();
            if next_is_vm {
                let k1 = k + 1;
                let end_opt = k1 < ne && lq.events[k1].optimized;
                let ev = if k1 < ne {
                    lq.events[k1]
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
                    lq.phases[k1],
                    lq.phase_sto(k1),
                    end_opt,
                    stob,
                    ev,
                    sto_reg,
                    max_dts,
                    &mut self.vm,
                    &mut self.vtmp,
                    pol,
                );
                if end_opt {
                    self.policies[k1].grid = i + 1;
                }
                capped += c as usize;
            }
            let vn = if next_is_vm { &self.vm } else { &tail[0].v };
            let status = step(g, vn, f, w, sto, stob, i, self.isa);
            if let Some(s) = status {
                return Ok(s);
            }
        }
        // eliminate the first switching time at grid 0 (phase 0 starts at the fixed horizon start)
        let end_opt = ne > 0 && lq.events[0].optimized;
        if lq.phase_sto(0) && end_opt {
            let c = transition(
                &self.factors[0].v,
                lq.phases[0],
                true,
                true,
                false,
                lq.events[0],
                sto_reg,
                max_dts,
                &mut self.vm,
                &mut self.vtmp,
                Some(&mut self.policies[0]),
            );
            self.policies[0].grid = 0;
            capped += c as usize;
        }
        Ok(RiccatiStatus::Solved {
            capped_events: capped,
        })
    }

    /// Forward pass after a successful [`RiccatiSolver::backward`]: fills `sol`. Allocates nothing.
    pub fn forward(&self, lq: &LqProblem, sol: &mut LqSolution) {
        let n = lq.num_grids();
        let ne = lq.num_events();
        sol.dx[0].copy_from(&lq.dx0);
        let mut c = 0.0; // dt of the event starting the current phase
        let mut beta = if ne > 0 && lq.events[0].optimized {
            let p = &self.policies[0];
            dot(p.dtsdx.as_ref(), sol.dx[0].as_ref()) + p.dts0
        } else {
            0.0
        };
        for i in 0..n {
            let g = &lq.grids[i];
            let k = g.phase;
            if i > 0 && lq.grids[i - 1].kind.ends_phase() {
                sol.dts[k - 1] = beta;
                c = beta;
                beta = if k < ne && lq.events[k].optimized {
                    let p = &self.policies[k];
                    dot(p.dtsdx.as_ref(), sol.dx[i].as_ref()) + p.dtsdc * c + p.dts0
                } else {
                    0.0
                };
            }
            let delta = if lq.phase_sto(k) { beta - c } else { 0.0 };
            sol.ddur[k] = delta;
            let f = &self.factors[i];
            let (dx, rest) = sol.dx.split_at_mut(i + 1);
            let x = dx[i].as_ref();
            {
                let mut l = sol.dlmd[i].as_mut();
                l.copy_from(&f.v.s);
                gv(self.isa, l.rb_mut(), true, f.v.P.as_ref(), x, 1.0);
                axpy(l.rb_mut(), delta, f.v.psi.as_ref());
                axpy(l.rb_mut(), beta, f.v.phi.as_ref());
            }
            if g.kind == GridKind::Terminal {
                break;
            }
            let nu = g.nu();
            let mut u = sol.du[i].as_mut();
            u.fill(0.0);
            let mut u = u.subrows_mut(0, nu);
            if nu > 0 {
                u.copy_from(f.k.as_ref().subrows(0, nu));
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
                let mut nv = sol.dnu[i].as_mut().subrows_mut(0, nc);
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
            let mut xn = rest[0].as_mut();
            xn.copy_from(&g.defect);
            gv(self.isa, xn.rb_mut(), true, g.a.as_ref(), x, 1.0);
            if nu > 0 {
                gv(self.isa, xn.rb_mut(), true, g.b_act(), u.rb(), 1.0);
            }
            axpy(xn.rb_mut(), delta, g.sto.ft.as_ref());
        }
        for e in sol.dts.iter_mut().skip(ne) {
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
) -> bool {
    out.P.copy_from(&vn.P);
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
        let n = v.nrows();
        for j in 0..n {
            let c = -inv * v[j];
            let mut pj = out.P.as_mut().col_mut(j);
            for i in 0..n {
                pj[i] += c * v[i];
            }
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
    let mut y = y;
    for i in 0..x.nrows() {
        y[i] += x[i];
    }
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
    // [A B]ᵀ and Yᵀ = [A B]ᵀ P′
    kernels::transpose_into(isa, w.abt.as_mut().subrows_mut(0, nx), a);
    if nu > 0 {
        kernels::transpose_into(isa, w.abt.as_mut().subrows_mut(nx, nu), b);
    }
    let abt = w.abt.as_ref().subrows(0, nab);
    kernels::gemm(
        isa,
        w.yt.as_mut().subrows_mut(0, nab),
        Init::Zero,
        abt,
        pn,
        1.0,
        false,
    );
    let yt = w.yt.as_ref().subrows(0, nab);
    // P = Qxx + AᵀP′A (lower)
    let qxx = Init::From(g.qxx.as_ref());
    kernels::gemm(isa, f.v.P.as_mut(), qxx, yt.subrows(0, nx), a, 1.0, true);
    // P′[d ft]; rhs = [pbs pf φ′] with pbs = P′d + s′, pf = P′ft + Ψ′
    let nv = 1 + sto as usize;
    w.vin.col_mut(0).copy_from(&g.defect);
    if sto {
        w.vin.col_mut(1).copy_from(&g.sto.ft);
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
        r.rb_mut().col_mut(0).copy_from(vo.col(0));
        add_to(r.rb_mut().col_mut(0), vn.s.as_ref());
        if sto {
            r.rb_mut().col_mut(1).copy_from(vo.col(1));
            add_to(r.rb_mut().col_mut(1), vn.psi.as_ref());
        }
        if stob {
            r.rb_mut().col_mut(2).copy_from(&vn.phi);
        }
    }
    kernels::gemm(
        isa,
        w.t3.as_mut().submatrix_mut(0, 0, nab, ncol),
        Init::Zero,
        abt,
        w.rhs.as_ref().subcols(0, ncol),
        1.0,
        false,
    );
    let pbs = w.rhs.as_ref().col(0);
    let pf = w.rhs.as_ref().col(1);
    let t3 = w.t3.as_ref();
    // s = lx + Aᵀpbs
    f.v.s.copy_from(&g.lx);
    add_to(f.v.s.as_mut(), t3.col(0).subrows(0, nx));
    zero_sto(&mut f.v);
    f.T.fill(0.0);
    f.W.fill(0.0);
    let ft = g.sto.ft.as_ref();
    if sto {
        // Ψ = hx + Aᵀpf (+ H T)
        f.v.psi.copy_from(&g.sto.hx);
        add_to(f.v.psi.as_mut(), t3.col(1).subrows(0, nx));
        f.v.xi = g.sto.qtt + dot(ft, pf) + dot(vn.psi.as_ref(), ft) + vn.xi;
        f.v.eta = g.sto.h + dot(ft, pbs) + dot(vn.psi.as_ref(), g.defect.as_ref()) + vn.eta;
    }
    if stob {
        // Φ = AᵀΦ′ (+ H W)
        f.v.phi.copy_from(t3.col(2).subrows(0, nx));
        f.v.chi = dot(vn.phi.as_ref(), ft) + vn.chi;
        f.v.rho = vn.rho;
        f.v.iota = vn.iota + dot(vn.phi.as_ref(), g.defect.as_ref());
    }
    if nu > 0 {
        // H = Qxu + AᵀP′B, G = Quu + BᵀP′B (lower), G = LLᵀ (substitution, not an explicit
        // inverse: G is ill-conditioned when P′ ≫ Quu)
        let qxu = Init::From(g.qxu_act());
        kernels::gemm(
            isa,
            w.h.as_mut().subcols_mut(0, nu),
            qxu,
            yt.subrows(0, nx),
            b,
            1.0,
            false,
        );
        let mut l = f.llt.as_mut().submatrix_mut(0, 0, nu, nu);
        let quu = Init::From(g.quu_act());
        kernels::gemm(isa, l.rb_mut(), quu, yt.subrows(nx, nu), b, 1.0, true);
        if !kernels::chol_lower(l.rb_mut()) {
            return Some(RiccatiStatus::HessianNotPd { grid });
        }
        let l = f.llt.as_ref().submatrix(0, 0, nu, nu);
        let h = w.h.as_ref().subcols(0, nu);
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
            w.kwt
                .as_mut()
                .submatrix_mut(0, 0, ncol, nu)
                .copy_from(r.rb().submatrix(0, 0, ncol, nu));
        }
        kernels::chol_solve_right(isa, l, w.kwt.as_mut().submatrix_mut(0, 0, ncol, nu));
        {
            let (kwt, rhs) = (w.kwt.as_ref(), w.rhsut.as_ref());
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
        // Kᵀ = −H G⁻¹ by column operations, then K
        let mut kt = w.kt.as_mut().subcols_mut(0, nu);
        kt.copy_from(h);
        kernels::chol_solve_right(isa, l, kt.rb_mut());
        let mut kk = f.K.as_mut().subrows_mut(0, nu);
        kernels::transpose_into(isa, kk.rb_mut(), kt.rb());
        kk *= faer::Scale(-1.0);
        // P += H K (lower); [s Ψ Φ] += H [k T W]
        kernels::gemm(
            isa,
            f.v.P.as_mut(),
            Init::Acc,
            h,
            f.K.as_ref().subrows(0, nu),
            1.0,
            true,
        );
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
        f.k.as_mut()
            .subrows_mut(0, nu)
            .copy_from(w.ktw.col(0).subrows(0, nu));
        if sto {
            add_to(f.v.psi.as_mut(), w.hk3.col(1));
            f.T.as_mut()
                .subrows_mut(0, nu)
                .copy_from(w.ktw.col(1).subrows(0, nu));
        }
        if stob {
            add_to(f.v.phi.as_mut(), w.hk3.col(2));
            f.W.as_mut()
                .subrows_mut(0, nu)
                .copy_from(w.ktw.col(2).subrows(0, nu));
        }
    }
    let l = f.llt.as_ref().submatrix(0, 0, nu, nu);
    let stack = MemStack::new(&mut w.mem);
    if nc > 0 {
        let d = g.phiu_act();
        // E = G⁻¹Dᵀ, S = D E
        let mut e = w.e.as_mut().submatrix_mut(0, 0, nu, nc);
        e.copy_from(d.transpose());
        chol_solve(l, e.rb_mut(), stack);
        let mut s = w.s.as_mut().submatrix_mut(0, 0, nc, nc);
        mm(s.rb_mut(), Accum::Replace, d, e.rb(), 1.0);
        symmetrize(s.rb_mut());
        if !chol(s.rb_mut(), stack) {
            return Some(RiccatiStatus::ConstraintRankDeficient { grid });
        }
        let ls = w.s.as_ref().submatrix(0, 0, nc, nc);
        let kk = f.K.as_ref().subrows(0, nu);
        let k = f.k.as_ref().subrows(0, nu);
        // r = constraint at the unconstrained minimizer, affine in (x, δ, β)
        let mut rx = w.rx.as_mut().subrows_mut(0, nc);
        rx.copy_from(g.phix_act());
        mm(rx.rb_mut(), Accum::Add, d, kk, 1.0);
        let mut r0 = w.r0.as_mut().subrows_mut(0, nc);
        r0.copy_from(g.sc_res_act());
        mv(r0.rb_mut(), Accum::Add, d, k, 1.0);
        let mut rd = w.rd.as_mut().subrows_mut(0, nc);
        rd.fill(0.0);
        let mut rb = w.rb.as_mut().subrows_mut(0, nc);
        rb.fill(0.0);
        if sto {
            rd.copy_from(g.phit_act());
            mv(rd.rb_mut(), Accum::Add, d, f.T.as_ref().subrows(0, nu), 1.0);
        }
        if stob {
            mv(
                rb.rb_mut(),
                Accum::Replace,
                d,
                f.W.as_ref().subrows(0, nu),
                1.0,
            );
        }
        // ν = S⁻¹ r
        let mut mmat = f.M.as_mut().subrows_mut(0, nc);
        mmat.copy_from(rx.rb());
        chol_solve(ls, mmat.rb_mut(), stack);
        let mut m = f.m.as_mut().subrows_mut(0, nc);
        m.copy_from(r0.rb());
        chol_solve(ls, m.rb_mut().as_mat_mut(), stack);
        let mut mt = f.mt.as_mut().subrows_mut(0, nc);
        mt.copy_from(rd.rb());
        chol_solve(ls, mt.rb_mut().as_mat_mut(), stack);
        let mut mb = f.mb.as_mut().subrows_mut(0, nc);
        mb.copy_from(rb.rb());
        chol_solve(ls, mb.rb_mut().as_mat_mut(), stack);
        // V += ½ rᵀS⁻¹r
        let (mmat, m, mt, mb) = (mmat.rb(), m.rb(), mt.rb(), mb.rb());
        mm(f.v.P.as_mut(), Accum::Add, rx.rb().transpose(), mmat, 1.0);
        mv(f.v.s.as_mut(), Accum::Add, rx.rb().transpose(), m, 1.0);
        if sto {
            mv(f.v.psi.as_mut(), Accum::Add, rx.rb().transpose(), mt, 1.0);
            f.v.xi += dot(rd.rb(), mt);
            f.v.eta += dot(rd.rb(), m);
        }
        if stob {
            mv(f.v.phi.as_mut(), Accum::Add, rx.rb().transpose(), mb, 1.0);
            f.v.chi += dot(rd.rb(), mb);
            f.v.rho += dot(rb.rb(), mb);
            f.v.iota += dot(rb.rb(), m);
        }
        // du −= E ν
        let e = w.e.as_ref().submatrix(0, 0, nu, nc);
        mm(f.K.as_mut().subrows_mut(0, nu), Accum::Add, e, mmat, -1.0);
        mv(f.k.as_mut().subrows_mut(0, nu), Accum::Add, e, m, -1.0);
        mv(f.T.as_mut().subrows_mut(0, nu), Accum::Add, e, mt, -1.0);
        mv(f.W.as_mut().subrows_mut(0, nu), Accum::Add, e, mb, -1.0);
    }
    // P was built in its lower triangle (the constraint terms are symmetric)
    kernels::fill_upper(f.v.P.as_mut());
    None
}
