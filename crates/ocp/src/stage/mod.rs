#![allow(missing_docs)]
//! One stage type for every grid; its kind lives in the [`GridInfo`] and the
//! kind-dependent residuals are chosen in one `match` ([`residuals`]).
//!
//! Stage variables `z = [dq, dv, du, dw]` with `w = [a, f]` on intermediate and
//! lift grids (lifted contact dynamics) and `w = [δv, Λ]` on impact grids.
//! The equality block `E(z) = [inverse dynamics; contact condition]` is
//! condensed through its Jacobian in `w` (the matrix [[M, −Jᵀ],[J, 0]]), the
//! state equation is brought to `dx' = A dx + B du + defect` on the Lie group
//! by the constraint transformation `−(∂c/∂q')⁻¹` (robotoc-notes §2.3), and the
//! inequality rows are condensed by the primal-dual interior point method.
//!
//! Two linearizations of the same residual stack: the reference one here by
//! central finite differences ([`fd_jacobian`], perturbing q through ⊕), and
//! the default analytical one in [`fast`] (kairos-rbd derivatives, structured
//! condensing), tested equal in `tests/stage_fast.rs`. The Hessian is
//! Gauss–Newton unless `HessianMode::Exact` adds the multiplier curvature.

pub mod fast;
mod jacobian;
mod sto_fast;

use crate::contact::{ContactMask, ContactSequence, MAX_CONTACTS};
use crate::dense::{DMat, gemm, gemv, invert};
use crate::grid::{GridInfo, StageKind};
use crate::lq::{GridKind, LqGrid};
use crate::robot::{ContactKinematics, RobotModel};
use crate::settings::{HessianMode, OcpSettings};

/// Sizes and row offsets of one grid's stage.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageLayout {
    pub nu: usize,
    /// Force (or impulse) contacts.
    pub mask: ContactMask,
    pub nf: usize,
    pub nw: usize,
    pub ny: usize,
    pub nz: usize,
    /// Switching-constraint rows and their contacts.
    pub ns: usize,
    pub switch_mask: ContactMask,
    pub n_cost: usize,
    pub n_ineq: usize,
    pub has_dyn: bool,
    pub joint_pos: bool,
    pub joint_vel: bool,
    pub joint_torque: bool,
    pub cone: bool,
}

impl StageLayout {
    pub fn new(
        nv: usize,
        nu: usize,
        n_frames: usize,
        com: bool,
        s: &OcpSettings,
        g: &GridInfo,
        cs: &ContactSequence,
    ) -> Self {
        let c = &s.constraints;
        let mut l = StageLayout::default();
        match g.kind {
            StageKind::Intermediate | StageKind::Lift => {
                l.nu = nu;
                l.mask = cs.phase(g.phase).mask;
                l.has_dyn = true;
                l.joint_pos = c.joint_position && g.index >= 2;
                l.joint_vel = c.joint_velocity && g.index >= 1;
                l.joint_torque = c.joint_torque;
                l.cone = c.friction_cone;
            }
            StageKind::Impact => {
                l.mask = cs
                    .event(g.event.expect("impact grid has an event"))
                    .impact_mask;
                l.has_dyn = true;
                l.cone = c.impulse_friction_cone;
            }
            StageKind::Terminal => {}
        }
        l.nf = 3 * l.mask.count();
        l.nw = if g.kind == StageKind::Terminal {
            0
        } else {
            nv + l.nf
        };
        l.ny = 2 * nv + l.nu;
        l.nz = l.ny + l.nw;
        if let Some(e) = g.switching {
            l.switch_mask = cs.event(e).impact_mask;
            l.ns = 3 * l.switch_mask.count();
        }
        let extra = 3 * n_frames + if com { 3 } else { 0 };
        l.n_cost = match g.kind {
            StageKind::Intermediate | StageKind::Lift => 3 * nv + nu + l.nf,
            StageKind::Impact => 3 * nv + l.nf,
            StageKind::Terminal => 2 * nv,
        } + extra;
        let nc = l.mask.count();
        l.n_ineq = 2 * nu * (l.joint_pos as usize + l.joint_vel as usize + l.joint_torque as usize)
            + if l.cone { 5 * nc } else { 0 };
        l
    }
    #[inline]
    pub fn row_p(&self) -> usize {
        self.nw
    }
    #[inline]
    pub fn row_cost(&self) -> usize {
        self.nw + self.ns
    }
    #[inline]
    pub fn row_ineq(&self) -> usize {
        self.row_cost() + self.n_cost
    }
    #[inline]
    pub fn row_dyn(&self) -> usize {
        self.row_ineq() + self.n_ineq
    }
    #[inline]
    pub fn n_rows(&self, nv: usize) -> usize {
        self.row_dyn() + if self.has_dyn { 2 * nv } else { 0 }
    }
    pub fn lq_kind(g: &GridInfo, next: Option<&GridInfo>) -> GridKind {
        match g.kind {
            StageKind::Impact => GridKind::Impulse,
            StageKind::Terminal => GridKind::Terminal,
            _ if next.is_some_and(|n| n.kind == StageKind::Lift) => GridKind::Lift,
            _ => GridKind::Intermediate,
        }
    }
}

/// Primal and dual iterate of one grid.
#[derive(Clone, Debug)]
pub struct StageSolution {
    pub q: Vec<f64>,
    pub v: Vec<f64>,
    pub u: Vec<f64>,
    /// [a, f] or [δv, Λ]; forces stacked by the layout's mask.
    pub w: Vec<f64>,
    /// Multiplier of the state equation into this grid, in the equation's own
    /// (untransformed) form, so that it stays meaningful when the Lie-group
    /// transformation changes between iterations. Grid 0: the initial condition.
    pub lam: Vec<f64>,
    /// Multipliers of E (inverse dynamics, contact condition).
    pub nu_eq: Vec<f64>,
    /// Switching-constraint multipliers.
    pub xi: Vec<f64>,
    /// Inequality slacks and duals.
    pub slack: Vec<f64>,
    pub dual: Vec<f64>,
}

impl StageSolution {
    /// Copies `o` without allocating.
    pub fn copy_from(&mut self, o: &StageSolution) {
        self.q.copy_from_slice(&o.q);
        self.v.copy_from_slice(&o.v);
        self.u.copy_from_slice(&o.u);
        self.w.copy_from_slice(&o.w);
        self.lam.copy_from_slice(&o.lam);
        self.nu_eq.copy_from_slice(&o.nu_eq);
        self.xi.copy_from_slice(&o.xi);
        self.slack.copy_from_slice(&o.slack);
        self.dual.copy_from_slice(&o.dual);
    }

    pub fn new(nq: usize, nv: usize, nu: usize, nf_max: usize, ng_max: usize) -> Self {
        Self {
            q: vec![0.0; nq],
            v: vec![0.0; nv],
            u: vec![0.0; nu],
            w: vec![0.0; nv + nf_max],
            lam: vec![0.0; 2 * nv],
            nu_eq: vec![0.0; nv + nf_max],
            xi: vec![0.0; nf_max],
            slack: vec![1.0; ng_max],
            dual: vec![0.0; ng_max],
        }
    }
}

/// Newton direction of one grid.
#[derive(Clone, Debug)]
pub struct StageDirection {
    /// [dq, dv, du, dw].
    pub dz: Vec<f64>,
    /// Costate step of the transformed equation (what the Riccati pass returns).
    pub dlam: Vec<f64>,
    /// The same step for the untransformed multiplier `lam`.
    pub dlam_true: Vec<f64>,
    pub dnu_eq: Vec<f64>,
    pub dxi: Vec<f64>,
    pub dslack: Vec<f64>,
    pub ddual: Vec<f64>,
    /// Step of this grid's phase duration (STO; 0 otherwise).
    pub ddur: f64,
}

impl StageDirection {
    pub fn new(nz_max: usize, nv: usize, nf_max: usize, ng_max: usize) -> Self {
        Self {
            dz: vec![0.0; nz_max],
            dlam: vec![0.0; 2 * nv],
            dlam_true: vec![0.0; 2 * nv],
            dnu_eq: vec![0.0; nv + nf_max],
            dxi: vec![0.0; nf_max],
            dslack: vec![0.0; ng_max],
            ddual: vec![0.0; ng_max],
            ddur: 0.0,
        }
    }
}

/// Scalars of one stage evaluation. The barrier term −μ Σ ln s is not among
/// them: only the line search reads it, from [`StageModel::merit`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageEval {
    pub cost: f64,
    /// Squared KKT residual of this grid.
    pub kkt_sq: f64,
    /// l1 norm of the equality and inequality residuals.
    pub violation: f64,
}

/// Everything the stages share: the robot, settings, references.
pub struct StageModel<R: RobotModel> {
    pub robot: R,
    pub settings: OcpSettings,
    pub nq: usize,
    pub nv: usize,
    pub nu: usize,
    pub nf_max: usize,
    pub ng_max: usize,
    pub nz_max: usize,
    pub m_max: usize,
    pub q_ref: Vec<f64>,
    pub v_ref: Vec<f64>,
    pub u_ref: Vec<f64>,
    pub fd_step: f64,
    pub barrier: f64,
    /// Hessian of the Newton step (see [`HessianMode`]).
    pub hessian: HessianMode,
    /// Diagonal shift of the exact stage Hessian.
    pub hessian_reg: f64,
    kp: f64,
    kv: f64,
    zeros: Vec<f64>,
}

/// Per-grid work data (own robot scratch, residual stack, Jacobians, condensing).
pub struct StageData<D> {
    /// Boxed (as `fast`): [`fast::FastScratch`] swaps it per grid, a pointer swap.
    pub robot: Box<D>,
    pub layout: StageLayout,
    /// Residual stack and its Jacobian in z.
    pub r: Vec<f64>,
    pub jac: DMat,
    /// Layout and kind whose sparsity pattern the fast path last wrote into
    /// `jac` (`None` after any other writer): entries outside it are zero.
    pub(crate) jac_pattern: Option<(StageLayout, StageKind)>,
    /// With `jac_pattern`: the column ranges of each inequality row of `jac`
    /// (zero elsewhere), so that products with those rows skip the zeros.
    pub(crate) ineq_cols: Vec<[(usize, usize); 2]>,
    /// Layout and kind of the last Gauss–Newton fast evaluation (`None` after
    /// any other writer): `h` and `h_gn` are zero outside the GN pattern then.
    pub(crate) h_pattern: Option<(StageLayout, StageKind)>,
    /// ∂c_q/∂q' (for the transformation) and its negative inverse.
    pub tq: DMat,
    /// Inverse of ∂c_q/∂q of the previous grid's equation (Fn of grid i−1), for the multiplier.
    pub fn_prev: DMat,
    pub fn_prev_inv: DMat,
    /// Gauss–Newton Hessian and Lagrangian gradient in z (barrier-condensed).
    pub h: DMat,
    /// `h` before the barrier condensation (for the uncondensed KKT oracle).
    pub h_gn: DMat,
    pub g: Vec<f64>,
    /// Lagrangian gradient without barrier condensation (for the KKT error).
    pub g_kkt: Vec<f64>,
    /// Inverse of E_w.
    pub ewinv: DMat,
    /// w = wy·y + w0.
    pub wy: DMat,
    pub w0: Vec<f64>,
    /// Transformed state-equation Jacobian in z and defect.
    pub afull: DMat,
    /// Exact mode: cross curvature ∂²(λ'ᵀc)/∂q∂q' of the state equation into
    /// the next grid (`has_cross`), substituted through the linearized dynamics.
    pub cross: DMat,
    pub has_cross: bool,
    /// STO: ∂²L/∂z∂D (uncondensed), whether this grid has STO terms, and
    /// ∂L/∂D (before condensing); both 1/N-scaled.
    pub gdt: Vec<f64>,
    pub has_sto: bool,
    pub sto_h: f64,
    hz: Vec<f64>,
    qa: Vec<f64>,
    qb: Vec<f64>,
    pub defect: Vec<f64>,
    /// Inequality residual r = g + s and complementarity s∘z − μ.
    pub ineq_res: Vec<f64>,
    pub cmpl: Vec<f64>,
    // scratch
    pq: Vec<f64>,
    pv: Vec<f64>,
    pu: Vec<f64>,
    pw: Vec<f64>,
    rp: Vec<f64>,
    rm: Vec<f64>,
    tmp_q: Vec<f64>,
    tmp_v: Vec<f64>,
    kin: [ContactKinematics; MAX_CONTACTS],
    m1: DMat,
    m3: DMat,
    v1: Vec<f64>,
    v2: Vec<f64>,
    /// Scratch of the analytical path ([`fast`]), boxed like `robot`.
    pub fast: Box<fast::FastData>,
}

/// Numerical failure in a stage (singular condensing matrix).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StageFailure {
    pub grid: usize,
}

impl<R: RobotModel> StageModel<R> {
    pub fn new(
        robot: R,
        settings: OcpSettings,
        fd_step: f64,
        barrier: f64,
        q_init: &[f64],
    ) -> Self {
        let (nq, nv, nu) = (robot.nq(), robot.nv(), robot.nu());
        let nc = robot.n_contacts();
        let nf_max = 3 * nc;
        let ng_max = 6 * nu + 5 * nc;
        let nz_max = 3 * nv + nu + nf_max;
        let n_frames = settings.cost.frames.len();
        let n_cost_max = 3 * nv + nu + nf_max + 3 * n_frames + 3;
        let m_max = nv + nf_max + nf_max + n_cost_max + ng_max + 2 * nv;
        let c = &settings.cost;
        let q_ref = if c.q_ref.is_empty() {
            q_init.to_vec()
        } else {
            c.q_ref.clone()
        };
        let v_ref = if c.v_ref.is_empty() {
            vec![0.0; nv]
        } else {
            c.v_ref.clone()
        };
        let u_ref = if c.u_ref.is_empty() {
            vec![0.0; nu]
        } else {
            c.u_ref.clone()
        };
        let (kp, kv) = settings.contact.gains();
        Self {
            robot,
            settings,
            nq,
            nv,
            nu,
            nf_max,
            ng_max,
            nz_max,
            m_max,
            q_ref,
            v_ref,
            u_ref,
            fd_step,
            barrier,
            hessian: HessianMode::GaussNewton,
            hessian_reg: 1e-4,
            kp,
            kv,
            zeros: vec![0.0; nv],
        }
    }

    pub fn layout(&self, g: &GridInfo, cs: &ContactSequence) -> StageLayout {
        StageLayout::new(
            self.nv,
            self.nu,
            self.settings.cost.frames.len(),
            self.settings.cost.com.is_some(),
            &self.settings,
            g,
            cs,
        )
    }

    pub fn new_data(&self) -> StageData<R::Data> {
        let (nv, nq, nz, m) = (self.nv, self.nq, self.nz_max, self.m_max);
        let nw = nv + self.nf_max;
        let ny = 2 * nv + self.nu;
        StageData {
            robot: Box::new(self.robot.new_data()),
            layout: StageLayout::default(),
            r: vec![0.0; m],
            jac: DMat::with_capacity(m, nz),
            jac_pattern: None,
            ineq_cols: vec![[(0, 0); 2]; self.ng_max],
            h_pattern: None,
            tq: DMat::with_capacity(nv, nv),
            fn_prev: DMat::with_capacity(nv, nv),
            fn_prev_inv: DMat::with_capacity(nv, nv),
            h: DMat::with_capacity(nz, nz),
            h_gn: DMat::with_capacity(nz, nz),
            g: vec![0.0; nz],
            g_kkt: vec![0.0; nz],
            ewinv: DMat::with_capacity(nw, nw),
            wy: DMat::with_capacity(nw, ny),
            w0: vec![0.0; nw],
            afull: DMat::with_capacity(2 * nv, nz),
            cross: DMat::with_capacity(nv, nv),
            has_cross: false,
            gdt: vec![0.0; nz],
            has_sto: false,
            sto_h: 0.0,
            hz: vec![0.0; nz],
            qa: vec![0.0; nq],
            qb: vec![0.0; nq],
            defect: vec![0.0; 2 * nv],
            ineq_res: vec![0.0; self.ng_max],
            cmpl: vec![0.0; self.ng_max],
            pq: vec![0.0; nq],
            pv: vec![0.0; nv],
            pu: vec![0.0; self.nu],
            pw: vec![0.0; nw],
            rp: vec![0.0; m],
            rm: vec![0.0; m],
            tmp_q: vec![0.0; nq],
            tmp_v: vec![0.0; nv],
            kin: [ContactKinematics::default(); MAX_CONTACTS],
            m1: DMat::with_capacity(nz.max(m), nz),
            m3: DMat::with_capacity(nz, nz),
            v1: vec![0.0; nz.max(m)],
            v2: vec![0.0; nz.max(m)],
            fast: Box::new(fast::FastData::new(nq, nv, self.nu, self.nf_max, nz, m)),
        }
    }

    fn weights<'a>(&self, v: &'a [f64]) -> impl Fn(usize) -> f64 + 'a {
        move |i| if v.is_empty() { 0.0 } else { v[i] }
    }

    /// The residual stack `[E | P | cost | ineq | dyn]` at a point. The only
    /// kind-dependent code is the `match` below.
    #[allow(clippy::too_many_arguments)]
    pub fn residuals(
        &self,
        d: &mut R::Data,
        kin: &mut [ContactKinematics; MAX_CONTACTS],
        tmp_q: &mut [f64],
        tmp_v: &mut [f64],
        l: &StageLayout,
        g: &GridInfo,
        cs: &ContactSequence,
        q: &[f64],
        v: &[f64],
        u: &[f64],
        w: &[f64],
        next: Option<(&[f64], &[f64])>,
        out: &mut [f64],
    ) {
        let (nv, nu) = (self.nv, self.nu);
        let rob = &self.robot;
        let nw = l.nw;
        let (acc, f) = (&w[..nv.min(nw)], &w[nv.min(nw)..nw]);
        // E and dynamics
        match g.kind {
            StageKind::Intermediate | StageKind::Lift => {
                rob.rnea(d, q, v, acc, l.mask, f, true, &mut out[..nv]);
                for j in 0..nu {
                    out[nv - nu + j] -= u[j];
                }
                rob.contact_kinematics(d, q, v, acc, l.mask, kin);
                let ph = cs.phase(g.phase);
                for (k, c) in l.mask.iter().enumerate() {
                    let kc = &kin[c];
                    for a in 0..3 {
                        out[nv + 3 * k + a] = kc.acceleration[a]
                            + self.kv * kc.velocity[a]
                            + self.kp * (kc.position[a] - ph.positions[c][a]);
                    }
                }
                let (qn, vn) = next.expect("intermediate grid has a successor");
                let rd = l.row_dyn();
                rob.difference(qn, q, &mut out[rd..rd + nv]);
                for j in 0..nv {
                    out[rd + j] += g.dt * v[j];
                    out[rd + nv + j] = v[j] + g.dt * acc[j] - vn[j];
                }
            }
            StageKind::Impact => {
                tmp_v.fill(0.0);
                rob.rnea(d, q, tmp_v, acc, l.mask, f, false, &mut out[..nv]);
                for j in 0..nv {
                    tmp_v[j] = v[j] + acc[j];
                }
                rob.contact_kinematics(d, q, tmp_v, &self.zeros, l.mask, kin);
                for (k, c) in l.mask.iter().enumerate() {
                    for a in 0..3 {
                        out[nv + 3 * k + a] = kin[c].velocity[a];
                    }
                }
                let (qn, vn) = next.expect("impact grid has a successor");
                let rd = l.row_dyn();
                rob.difference(qn, q, &mut out[rd..rd + nv]);
                for j in 0..nv {
                    out[rd + nv + j] = v[j] + acc[j] - vn[j];
                }
            }
            StageKind::Terminal => {}
        }
        // Switching constraint: touch-down feet at their targets after two steps.
        if let Some(e) = g.switching {
            let (dt1, dt2) = (g.dt, g.dt_next);
            for j in 0..nv {
                tmp_v[j] = (dt1 + dt2) * v[j] + dt1 * dt2 * acc[j];
            }
            rob.integrate(q, tmp_v, tmp_q);
            rob.contact_kinematics(d, tmp_q, &self.zeros, &self.zeros, l.switch_mask, kin);
            for (k, c) in l.switch_mask.iter().enumerate() {
                let target = cs.touchdown_position(e, c);
                for a in 0..3 {
                    out[l.row_p() + 3 * k + a] = kin[c].position[a] - target[a];
                }
            }
        }
        // Costs (unweighted residuals; weights applied in `cost_weights_into`).
        let mut r = l.row_cost();
        rob.difference(&self.q_ref, q, &mut out[r..r + nv]);
        r += nv;
        for j in 0..nv {
            out[r + j] = v[j] - self.v_ref[j];
        }
        r += nv;
        match g.kind {
            StageKind::Intermediate | StageKind::Lift => {
                out[r..r + nv].copy_from_slice(acc);
                r += nv;
                for j in 0..nu {
                    out[r + j] = u[j] - self.u_ref[j];
                }
                r += nu;
                out[r..r + l.nf].copy_from_slice(f);
                r += l.nf;
            }
            StageKind::Impact => {
                out[r..r + nv].copy_from_slice(acc);
                r += nv;
                out[r..r + l.nf].copy_from_slice(f);
                r += l.nf;
            }
            StageKind::Terminal => {}
        }
        for fc in &self.settings.cost.frames {
            let p = rob.frame_position(d, q, fc.frame);
            for a in 0..3 {
                out[r + a] = p[a] - fc.reference[a];
            }
            r += 3;
        }
        if let Some(c) = &self.settings.cost.com {
            let p = rob.com(d, q);
            for a in 0..3 {
                out[r + a] = p[a] - c.reference[a];
            }
            r += 3;
        }
        debug_assert_eq!(r, l.row_ineq());
        // Inequalities g ≤ 0.
        let nqj = self.nq - nu;
        let nvj = nv - nu;
        if l.joint_pos {
            let (lo, hi) = rob.position_limits();
            for j in 0..nu {
                out[r + j] = lo[j] - q[nqj + j];
                out[r + nu + j] = q[nqj + j] - hi[j];
            }
            r += 2 * nu;
        }
        if l.joint_vel {
            let lim = rob.velocity_limits();
            for j in 0..nu {
                out[r + j] = -lim[j] - v[nvj + j];
                out[r + nu + j] = v[nvj + j] - lim[j];
            }
            r += 2 * nu;
        }
        if l.joint_torque {
            let lim = rob.effort_limits();
            for j in 0..nu {
                out[r + j] = -lim[j] - u[j];
                out[r + nu + j] = u[j] - lim[j];
            }
            r += 2 * nu;
        }
        if l.cone {
            // Kinematics of the force contacts (E above computed them at this q;
            // the switching constraint may have overwritten other contacts only).
            if g.switching.is_some() {
                rob.contact_kinematics(d, q, &self.zeros, &self.zeros, l.mask, kin);
            }
            let ph = cs.phase(g.phase);
            for (k, c) in l.mask.iter().enumerate() {
                let mu = if g.kind == StageKind::Impact {
                    cs.phase(g.phase.saturating_sub(1)).friction[c]
                } else {
                    ph.friction[c]
                };
                let rot = &kin[c].rotation;
                let fl = &f[3 * k..3 * k + 3];
                let mut fw = [0.0; 3];
                for a in 0..3 {
                    fw[a] = rot[a][0] * fl[0] + rot[a][1] * fl[1] + rot[a][2] * fl[2];
                }
                let m = mu / std::f64::consts::SQRT_2;
                out[r] = -fw[2];
                out[r + 1] = fw[0] - m * fw[2];
                out[r + 2] = -fw[0] - m * fw[2];
                out[r + 3] = fw[1] - m * fw[2];
                out[r + 4] = -fw[1] - m * fw[2];
                r += 5;
            }
        }
        debug_assert_eq!(r, l.row_dyn());
    }

    /// The weight of every cost row (`l.n_cost`, relative to `row_cost`, incl. the dt of stage
    /// terms) into `out`, block by block.
    pub fn cost_weights_into(&self, l: &StageLayout, g: &GridInfo, out: &mut [f64]) {
        let (nv, nu) = (self.nv, self.nu);
        let c = &self.settings.cost;
        let (wq, wv) = match g.kind {
            StageKind::Terminal => (&c.q_weight_terminal, &c.v_weight_terminal),
            StageKind::Impact => (&c.q_weight_impact, &c.v_weight_impact),
            _ => (&c.q_weight, &c.v_weight),
        };
        let scale = match g.kind {
            StageKind::Intermediate | StageKind::Lift => g.dt,
            _ => 1.0,
        };
        let out = &mut out[..l.n_cost];
        let mut k = 0;
        fn fill(out: &mut [f64], k: &mut usize, n: usize, w: impl Fn(usize) -> f64) {
            for (i, o) in out[*k..*k + n].iter_mut().enumerate() {
                *o = w(i);
            }
            *k += n;
        }
        let (fq, fv) = (self.weights(wq), self.weights(wv));
        fill(out, &mut k, nv, |i| scale * fq(i));
        fill(out, &mut k, nv, |i| scale * fv(i));
        match g.kind {
            StageKind::Intermediate | StageKind::Lift => {
                let (fa, fu) = (self.weights(&c.a_weight), self.weights(&c.u_weight));
                fill(out, &mut k, nv, |i| scale * fa(i));
                fill(out, &mut k, nu, |i| scale * fu(i));
                fill(out, &mut k, l.nf, |_| scale * c.force_weight);
            }
            StageKind::Impact => {
                let fd = self.weights(&c.dv_weight_impact);
                fill(out, &mut k, nv, |i| fd(i));
                fill(out, &mut k, l.nf, |_| c.impulse_weight);
            }
            StageKind::Terminal => {}
        }
        let pick = |w: &[f64; 3], wt: &[f64; 3], wi: &[f64; 3], a: usize| match g.kind {
            StageKind::Terminal => wt[a],
            StageKind::Impact => wi[a],
            _ => scale * w[a],
        };
        for fc in &c.frames {
            fill(out, &mut k, 3, |a| {
                pick(&fc.weight, &fc.weight_terminal, &fc.weight_impact, a)
            });
        }
        if let Some(cc) = c.com.as_ref() {
            fill(out, &mut k, 3, |a| {
                pick(&cc.weight, &cc.weight_terminal, &cc.weight_impact, a)
            });
        }
        debug_assert_eq!(k, l.n_cost);
    }

    /// Writes the point `z ⊕ h·e_k` into the data's perturbation buffers.
    fn perturb(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        s: &StageSolution,
        k: usize,
        h: f64,
    ) {
        let nv = self.nv;
        dd.pq.copy_from_slice(&s.q);
        dd.pv.copy_from_slice(&s.v);
        dd.pu.copy_from_slice(&s.u);
        dd.pw[..l.nw].copy_from_slice(&s.w[..l.nw]);
        if k >= l.nz {
            return;
        }
        if k < nv {
            dd.tmp_v.fill(0.0);
            dd.tmp_v[k] = h;
            self.robot.integrate(&s.q, &dd.tmp_v, &mut dd.pq);
        } else if k < 2 * nv {
            dd.pv[k - nv] += h;
        } else if k < 2 * nv + l.nu {
            dd.pu[k - 2 * nv] += h;
        } else {
            dd.pw[k - l.ny] += h;
        }
    }

    fn eval_point(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        g: &GridInfo,
        cs: &ContactSequence,
        next: Option<(&[f64], &[f64])>,
        which: u8,
    ) {
        let StageData {
            robot,
            kin,
            tmp_q,
            tmp_v,
            pq,
            pv,
            pu,
            pw,
            r,
            rp,
            rm,
            ..
        } = dd;
        let out = match which {
            0 => r,
            1 => rp,
            _ => rm,
        };
        self.residuals(
            robot, kin, tmp_q, tmp_v, l, g, cs, pq, pv, pu, pw, next, out,
        );
    }

    /// Residual stack at the iterate and its central-difference Jacobian (reference path).
    pub fn fd_jacobian(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        g: &GridInfo,
        cs: &ContactSequence,
        s: &StageSolution,
        next: Option<(&[f64], &[f64])>,
    ) {
        let m = l.n_rows(self.nv);
        let h = self.fd_step;
        dd.jac.reshape(m, l.nz);
        dd.jac_pattern = None;
        self.perturb(dd, l, s, usize::MAX, 0.0);
        self.eval_point(dd, l, g, cs, next, 0);
        for k in 0..l.nz {
            self.perturb(dd, l, s, k, h);
            self.eval_point(dd, l, g, cs, next, 1);
            self.perturb(dd, l, s, k, -h);
            self.eval_point(dd, l, g, cs, next, 2);
            for i in 0..m {
                *dd.jac.at_mut(i, k) = (dd.rp[i] - dd.rm[i]) / (2.0 * h);
            }
        }
        // ∂c_q/∂q' for the Lie-group transformation.
        if let Some((qn, _)) = next {
            let nv = self.nv;
            dd.tq.reshape(nv, nv);
            for k in 0..nv {
                for sgn in [1.0, -1.0] {
                    dd.tmp_v.fill(0.0);
                    dd.tmp_v[k] = sgn * h;
                    self.robot.integrate(qn, &dd.tmp_v, &mut dd.tmp_q);
                    let buf = if sgn > 0.0 { &mut dd.rp } else { &mut dd.rm };
                    self.robot.difference(&dd.tmp_q, &s.q, &mut buf[..nv]);
                }
                for i in 0..nv {
                    *dd.tq.at_mut(i, k) = (dd.rp[i] - dd.rm[i]) / (2.0 * h);
                }
            }
        }
    }

    /// fn_prev = ∂(q_prev ⊖ q)/∂q at q (central differences, reference path).
    fn fn_of(&self, dd: &mut StageData<R::Data>, q_prev: &[f64], q: &[f64]) {
        let nv = self.nv;
        let h = self.fd_step;
        dd.fn_prev.reshape(nv, nv);
        for k in 0..nv {
            for sgn in [1.0, -1.0] {
                dd.tmp_v.fill(0.0);
                dd.tmp_v[k] = sgn * h;
                self.robot.integrate(q, &dd.tmp_v, &mut dd.tmp_q);
                let buf = if sgn > 0.0 { &mut dd.rp } else { &mut dd.rm };
                self.robot.difference(&dd.tmp_q, q_prev, &mut buf[..nv]);
            }
            for i in 0..nv {
                *dd.fn_prev.at_mut(i, k) = (dd.rp[i] - dd.rm[i]) / (2.0 * h);
            }
        }
    }

    /// Evaluates, linearizes and condenses grid `g` into `lq`.
    #[allow(clippy::too_many_arguments)]
    pub fn eval(
        &self,
        dd: &mut StageData<R::Data>,
        g: &GridInfo,
        cs: &ContactSequence,
        prev: Option<&StageSolution>,
        s: &StageSolution,
        next: Option<&StageSolution>,
        lq: &mut LqGrid,
    ) -> Result<StageEval, StageFailure> {
        let (nv, nu) = (self.nv, self.nu);
        let nx = 2 * nv;
        let l = self.layout(g, cs);
        dd.layout = l;
        let nxt = next.map(|n| (&n.q[..], &n.v[..]));
        self.fd_jacobian(dd, &l, g, cs, s, nxt);
        let (nz, ny, nw) = (l.nz, l.ny, l.nw);
        let mu = self.barrier;
        let mut ev = StageEval::default();

        // Gauss–Newton Hessian and Lagrangian gradient in z.
        dd.h.reshape(nz, nz);
        dd.h_pattern = None;
        dd.g[..nz].fill(0.0);
        dd.g_kkt[..nz].fill(0.0);
        let rc = l.row_cost();
        self.cost_weights_into(&l, g, &mut dd.fast.cost_w);
        for k in 0..l.n_cost {
            let wk = dd.fast.cost_w[k];
            if wk == 0.0 {
                continue;
            }
            let rk = dd.r[rc + k];
            ev.cost += 0.5 * wk * rk * rk;
            add_outer(&mut dd.h, dd.jac.row(rc + k), wk);
            axpy(&mut dd.g[..nz], wk * rk, dd.jac.row(rc + k));
        }
        self.sto_begin(dd, g, nz);
        if self.hessian == HessianMode::Exact {
            self.add_multiplier_curvature(dd, &l, g, cs, prev, s, next);
            for j in 0..nz {
                *dd.h.at_mut(j, j) += self.hessian_reg;
            }
        }
        dd.h_gn.copy_from(&dd.h);
        // Equality multipliers: E, P.
        for k in 0..nw {
            axpy(&mut dd.g[..nz], s.nu_eq[k], dd.jac.row(k));
            ev.kkt_sq += dd.r[k] * dd.r[k];
            ev.violation += dd.r[k].abs();
        }
        for k in 0..l.ns {
            axpy(&mut dd.g[..nz], s.xi[k], dd.jac.row(l.row_p() + k));
            let p = dd.r[l.row_p() + k];
            ev.kkt_sq += p * p;
            ev.violation += p.abs();
        }
        // Transformed dynamics: dx' = afull·z + defect.
        if l.has_dyn {
            let rd = l.row_dyn();
            // tq ← −(∂c_q/∂q')⁻¹
            invert(&mut dd.tq, &mut dd.m3).map_err(|_| StageFailure { grid: g.index })?;
            for x in 0..nv * nv {
                let (i, j) = (x / nv, x % nv);
                *dd.tq.at_mut(i, j) *= -1.0;
            }
            dd.afull.reshape(nx, nz);
            for i in 0..nv {
                for j in 0..nz {
                    let mut a = 0.0;
                    for k in 0..nv {
                        a += dd.tq.at(i, k) * dd.jac.at(rd + k, j);
                    }
                    *dd.afull.at_mut(i, j) = a;
                    *dd.afull.at_mut(nv + i, j) = dd.jac.at(rd + nv + i, j);
                }
                let mut b = 0.0;
                for k in 0..nv {
                    b += dd.tq.at(i, k) * dd.r[rd + k];
                }
                dd.defect[i] = b;
                dd.defect[nv + i] = dd.r[rd + nv + i];
            }
            for k in 0..nx {
                ev.kkt_sq += dd.r[rd + k] * dd.r[rd + k];
                ev.violation += dd.r[rd + k].abs();
            }
            // Untransformed multiplier of the equation into the next grid: + Jcᵀ·μ'.
            let ln = &next.expect("successor").lam;
            for k in 0..nx {
                axpy(&mut dd.g[..nz], ln[k], dd.jac.row(rd + k));
            }
        }
        // The equation into this grid: ∂c_prev/∂q = Fn_prev, ∂c_prev/∂v = −I.
        match prev {
            Some(p) => {
                self.fn_of(dd, &p.q, &s.q);
                for j in 0..nv {
                    let mut a = 0.0;
                    for k in 0..nv {
                        a += dd.fn_prev.at(k, j) * s.lam[k];
                    }
                    dd.g[j] += a;
                    dd.g[nv + j] -= s.lam[nv + j];
                }
                dd.fn_prev_inv.copy_from(&dd.fn_prev);
                invert(&mut dd.fn_prev_inv, &mut dd.m3)
                    .map_err(|_| StageFailure { grid: g.index })?;
            }
            None => {
                for j in 0..nx {
                    dd.g[j] -= s.lam[j];
                }
            }
        }
        // Inequalities: condensed barrier terms.
        let ri = l.row_ineq();
        for k in 0..l.n_ineq {
            let (sl, du) = (s.slack[k], s.dual[k]);
            let gk = dd.r[ri + k];
            let res = gk + sl;
            let cm = sl * du - mu;
            dd.ineq_res[k] = res;
            dd.cmpl[k] = cm;
            ev.kkt_sq += res * res + cm * cm;
            ev.violation += res.abs();
            axpy(&mut dd.g[..nz], du, dd.jac.row(ri + k));
        }
        dd.g_kkt[..nz].copy_from_slice(&dd.g[..nz]);
        for k in 0..l.n_ineq {
            let (sl, du) = (s.slack[k], s.dual[k]);
            add_outer(&mut dd.h, dd.jac.row(ri + k), du / sl);
            axpy(
                &mut dd.g[..nz],
                (du * dd.ineq_res[k] - dd.cmpl[k]) / sl,
                dd.jac.row(ri + k),
            );
        }
        ev.kkt_sq += dd.g_kkt[..nz].iter().map(|x| x * x).sum::<f64>();

        // Condense w: E_w·dw = −(E_y·dy + E).
        lq.clear();
        if nw > 0 {
            dd.ewinv.reshape(nw, nw);
            for i in 0..nw {
                for j in 0..nw {
                    *dd.ewinv.at_mut(i, j) = dd.jac.at(i, ny + j);
                }
            }
            dd.m3.reshape(nw, nw);
            invert(&mut dd.ewinv, &mut dd.m3).map_err(|_| StageFailure { grid: g.index })?;
            // wy = −Einv·E_y, w0 = −Einv·E
            dd.m1.reshape(nw, ny);
            for i in 0..nw {
                for j in 0..ny {
                    *dd.m1.at_mut(i, j) = dd.jac.at(i, j);
                }
            }
            dd.wy.reshape(nw, ny);
            gemm(&mut dd.wy, 0.0, -1.0, &dd.ewinv, false, &dd.m1, false);
            gemv(&mut dd.w0[..nw], 0.0, -1.0, &dd.ewinv, false, &dd.r[..nw]);
        } else {
            dd.wy.reshape(0, ny);
        }
        // T = [I; wy], t = [0; w0]. Condensed Hessian Hyy = Tᵀ H T.
        // m1 = H·T (nz × ny)
        dd.m1.reshape(nz, ny);
        for i in 0..nz {
            for j in 0..ny {
                let mut a = dd.h.at(i, j);
                for k in 0..nw {
                    a += dd.h.at(i, ny + k) * dd.wy.at(k, j);
                }
                *dd.m1.at_mut(i, j) = a;
            }
        }
        // gradient: ly = Tᵀ(g + H t)
        for i in 0..nz {
            let mut a = dd.g[i];
            for k in 0..nw {
                a += dd.h.at(i, ny + k) * dd.w0[k];
            }
            dd.v2[i] = a;
        }
        let mut set_q = |i: usize, j: usize, val: f64| {
            if i < nx && j < nx {
                lq.qxx[(i, j)] = val;
            } else if i < nx {
                lq.qxu[(i, j - nx)] = val;
            } else if j >= nx {
                lq.quu[(i - nx, j - nx)] = val;
            }
        };
        for i in 0..ny {
            for j in i..ny {
                let mut a = dd.m1.at(i, j);
                for k in 0..nw {
                    a += dd.wy.at(k, i) * dd.m1.at(ny + k, j);
                }
                set_q(i, j, a);
                set_q(j, i, a);
            }
        }
        for i in 0..ny {
            let mut a = dd.v2[i];
            for k in 0..nw {
                a += dd.wy.at(k, i) * dd.v2[ny + k];
            }
            if i < nx {
                lq.lx[i] = a;
            } else {
                lq.lu[i - nx] = a;
            }
        }
        // Condensed dynamics: [A B] = afull·T, defect += afull_w·w0.
        if l.has_dyn {
            for i in 0..nx {
                for j in 0..ny {
                    let mut a = dd.afull.at(i, j);
                    for k in 0..nw {
                        a += dd.afull.at(i, ny + k) * dd.wy.at(k, j);
                    }
                    if j < nx {
                        lq.a[(i, j)] = a;
                    } else {
                        lq.b[(i, j - nx)] = a;
                    }
                }
                let mut b = dd.defect[i];
                for k in 0..nw {
                    b += dd.afull.at(i, ny + k) * dd.w0[k];
                }
                lq.defect[i] = b;
            }
        }
        dd.has_cross = false;
        if l.has_dyn && self.hessian == HessianMode::Exact {
            self.cross_curvature(dd, s, next.expect("successor"));
            dd.has_cross = true;
            // δqᵀ C δq' with δq' = [A B]_q y + b_q: exact on the linearized dynamics;
            // the costate step is corrected by Cᵀδq afterwards (solver).
            // m1 is free once the Hessian has been condensed.
            dd.m1.reshape(nv, ny);
            for r in 0..nv {
                for c in 0..ny {
                    let mut a = 0.0;
                    for k in 0..nv {
                        let aq = if c < nx {
                            lq.a[(k, c)]
                        } else {
                            lq.b[(k, c - nx)]
                        };
                        a += dd.cross.at(r, k) * aq;
                    }
                    *dd.m1.at_mut(r, c) = a;
                }
                let mut b = 0.0;
                for k in 0..nv {
                    b += dd.cross.at(r, k) * lq.defect[k];
                }
                lq.lx[r] += b;
            }
            for i in 0..ny {
                for j in 0..ny {
                    let mut v = 0.0;
                    if i < nv {
                        v += dd.m1.at(i, j);
                    }
                    if j < nv {
                        v += dd.m1.at(j, i);
                    }
                    if v == 0.0 {
                        continue;
                    }
                    if i < nx && j < nx {
                        lq.qxx[(i, j)] += v;
                    } else if i < nx {
                        lq.qxu[(i, j - nx)] += v;
                    } else if j >= nx {
                        lq.quu[(i - nx, j - nx)] += v;
                    }
                }
            }
        }
        // Switching constraint rows.
        lq.nc = l.ns;
        for r in 0..l.ns {
            let row = l.row_p() + r;
            for j in 0..ny {
                let mut a = dd.jac.at(row, j);
                for k in 0..nw {
                    a += dd.jac.at(row, ny + k) * dd.wy.at(k, j);
                }
                if j < nx {
                    lq.sc.phix[(r, j)] = a;
                } else {
                    lq.sc.phiu[(r, j - nx)] = a;
                }
            }
            let mut b = dd.r[row];
            for k in 0..nw {
                b += dd.jac.at(row, ny + k) * dd.w0[k];
            }
            lq.sc.res[r] = b;
        }
        if dd.has_sto {
            self.sto_end(dd, &l, g, cs, s, next.expect("successor"), ev.cost, lq);
        }
        let _ = nu;
        Ok(ev)
    }

    /// STO, step 1 of 2 (any evaluation path): call right after the cost
    /// rows have been added to `dd.g` (and nothing else yet). The stage cost is
    /// dt·ℓ, so ∂/∂dt of it and of its gradient is 1/dt of them.
    pub(crate) fn sto_begin(&self, dd: &mut StageData<R::Data>, g: &GridInfo, nz: usize) {
        dd.has_sto = g.sto && matches!(g.kind, StageKind::Intermediate | StageKind::Lift);
        if dd.has_sto {
            for j in 0..nz {
                dd.gdt[j] = dd.g[j] / g.dt;
            }
        }
    }

    /// STO, step 2 of 2: after condensing (`dd.tq` = −(∂c_q/∂q')⁻¹, `wy`,
    /// `w0`, `lq` filled), if `dd.has_sto`. `cost` is the grid's cost.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn sto_end(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        g: &GridInfo,
        cs: &ContactSequence,
        s: &StageSolution,
        next: &StageSolution,
        cost: f64,
        lq: &mut LqGrid,
    ) {
        self.sto_terms(dd, l, g, cs, s, next, cost, lq);
        self.add_cross_sto(dd, lq);
    }

    /// Exact-Hessian cross term of the STO row: δq' also moves with dD, δqᵀC·ft dD.
    pub(crate) fn add_cross_sto(&self, dd: &StageData<R::Data>, lq: &mut LqGrid) {
        if !dd.has_cross {
            return;
        }
        for r in 0..self.nv {
            let mut a = 0.0;
            for k in 0..self.nv {
                a += dd.cross.at(r, k) * lq.sto.ft[k];
            }
            lq.sto.hx[r] += a;
        }
    }

    /// STO terms of an intermediate/lift grid in its phase duration D = N·dt
    /// (robotoc-notes §2.6–2.7): h = ∂L/∂D, hx/hu = ∂²L/∂D∂y (condensed),
    /// ft = ∂(transformed state equation)/∂D, Qtt, and the switching
    /// constraint's Phit (dt1 = dt2 = dt on its grid).
    #[allow(clippy::too_many_arguments)]
    fn sto_terms(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        g: &GridInfo,
        cs: &ContactSequence,
        s: &StageSolution,
        next: &StageSolution,
        cost: f64,
        lq: &mut LqGrid,
    ) {
        let nz = l.nz;
        let nk = g.n_grids_in_phase as f64;
        let mut h = self.sto_h_dynamics(dd, l, g, s, next, cost);
        let mut qtt = 0.0;
        if l.ns > 0 {
            let nxt = Some((&next.q[..], &next.v[..]));
            let e = 1e-5;
            let mut pt = [0.0; 3 * MAX_CONTACTS];
            let p0 = self.p_rows(dd, l, g, cs, s, nxt, usize::MAX, 0.0, 0.0);
            let pp = self.p_rows(dd, l, g, cs, s, nxt, usize::MAX, 0.0, e);
            let pm = self.p_rows(dd, l, g, cs, s, nxt, usize::MAX, 0.0, -e);
            let e2 = 1e-4;
            let pp2 = self.p_rows(dd, l, g, cs, s, nxt, usize::MAX, 0.0, e2);
            let pm2 = self.p_rows(dd, l, g, cs, s, nxt, usize::MAX, 0.0, -e2);
            for r in 0..l.ns {
                pt[r] = (pp[r] - pm[r]) / (2.0 * e);
                h += s.xi[r] * pt[r];
                qtt += s.xi[r] * (pp2[r] - 2.0 * p0[r] + pm2[r]) / (e2 * e2);
                lq.sc.phit[r] = pt[r] / nk;
            }
            // z-gradient of ξᵀ∂P/∂dt: a mixed second difference, whose
            // round-off grows as ε/(h_z·h_t): steps near ε^¼ (with the 1e-5
            // steps the condensed hu was off by ~1e-5 relative).
            let (hz, ht) = (1e-4, 1e-4);
            for k in 0..nz {
                let mut acc = 0.0;
                for (sz, sgn) in [(hz, 1.0), (-hz, -1.0)] {
                    let a = self.p_rows(dd, l, g, cs, s, nxt, k, sz, ht);
                    let b = self.p_rows(dd, l, g, cs, s, nxt, k, sz, -ht);
                    for r in 0..l.ns {
                        acc += sgn * s.xi[r] * (a[r] - b[r]) / (2.0 * ht);
                    }
                }
                dd.gdt[k] += acc / (2.0 * hz);
            }
        }
        self.sto_condense(dd, l, s, nk, h, qtt, lq);
    }

    /// The common start of both STO evaluations: ∂L/∂dt of the cost and the
    /// state equation. ∂c/∂dt = [v; a] (untransformed), so λ'ᵀ[v; a]; its
    /// z-gradient goes into `gdt`.
    pub(crate) fn sto_h_dynamics(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        g: &GridInfo,
        s: &StageSolution,
        next: &StageSolution,
        cost: f64,
    ) -> f64 {
        let (nv, ny) = (self.nv, l.ny);
        let ln = &next.lam;
        let mut h = cost / g.dt;
        for j in 0..nv {
            h += ln[j] * s.v[j] + ln[nv + j] * s.w[j];
            dd.gdt[nv + j] += ln[j];
            dd.gdt[ny + j] += ln[nv + j];
        }
        h
    }

    /// The common end of both STO evaluations: ft, the condensed hx/hu, h and Qtt
    /// (1/N_k scaled), from the z-gradient `gdt` of ∂L/∂dt, `h` = ∂L/∂dt and `qtt`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn sto_condense(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        s: &StageSolution,
        nk: f64,
        mut h: f64,
        qtt: f64,
        lq: &mut LqGrid,
    ) {
        let nv = self.nv;
        let (nz, ny, nw) = (l.nz, l.ny, l.nw);
        // ft = T·[v; a] / N.
        for i in 0..nv {
            let mut a = 0.0;
            for k in 0..nv {
                a += dd.tq.at(i, k) * s.v[k];
            }
            lq.sto.ft[i] = a / nk;
            lq.sto.ft[nv + i] = s.w[i] / nk;
        }
        // Condense: hy = Tᵀ gdt, h += gdt_wᵀ w0.
        let nx = 2 * nv;
        // By rows of wy (contiguous), each entry summed in the same order over k.
        let hy = &mut dd.v2[..ny];
        hy.copy_from_slice(&dd.gdt[..ny]);
        for k in 0..nw {
            let c = dd.gdt[ny + k];
            for (h, w) in hy.iter_mut().zip(dd.wy.row(k)) {
                *h += w * c;
            }
        }
        for (j, a) in hy.iter().enumerate() {
            if j < nx {
                lq.sto.hx[j] = a / nk;
            } else {
                lq.sto.hu[j - nx] = a / nk;
            }
        }
        // ∂L/∂D itself (KKT); the LQ's h adds the condensing shift gdt_wᵀw0.
        dd.sto_h = h / nk;
        for k in 0..nw {
            h += dd.gdt[ny + k] * dd.w0[k];
        }
        lq.sto.h = h / nk;
        lq.sto.qtt = qtt / (nk * nk);
        for x in &mut dd.gdt[..nz] {
            *x /= nk;
        }
    }

    /// Switching-constraint rows at z (+ `hz`·e_k) with dt and dt_next shifted by `edt`.
    #[allow(clippy::too_many_arguments)]
    fn p_rows(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        g: &GridInfo,
        cs: &ContactSequence,
        s: &StageSolution,
        next: Option<(&[f64], &[f64])>,
        k: usize,
        hz: f64,
        edt: f64,
    ) -> [f64; 3 * MAX_CONTACTS] {
        let mut gg = *g;
        gg.dt += edt;
        gg.dt_next += edt;
        self.perturb(dd, l, s, k, hz);
        self.eval_point(dd, l, &gg, cs, next, 1);
        let mut out = [0.0; 3 * MAX_CONTACTS];
        out[..l.ns].copy_from_slice(&dd.rp[l.row_p()..l.row_p() + l.ns]);
        out
    }

    /// Expands the condensed direction of a grid: `dz` from (dx, du), the
    /// equality multipliers from stationarity in w, slacks and duals; returns
    /// the fraction-to-boundary primal and dual step bounds.
    pub fn expand(
        &self,
        dd: &mut StageData<R::Data>,
        s: &StageSolution,
        dlam_next: Option<&[f64]>,
        has_prev: bool,
        dir: &mut StageDirection,
        tau: f64,
    ) -> (f64, f64) {
        #[cfg(target_arch = "x86_64")]
        if crate::riccati::Isa::detect() != crate::riccati::Isa::Portable {
            // SAFETY: AVX2 and FMA are available above the portable level.
            return unsafe { self.expand_avx2(dd, s, dlam_next, has_prev, dir, tau) };
        }
        self.expand_body(dd, s, dlam_next, has_prev, dir, tau)
    }

    /// [`Self::expand_body`] compiled for AVX2 (as `eval_fast_avx2`: wider
    /// vectors for the row loops, no FMA contraction, the same results).
    ///
    /// # Safety
    /// The CPU supports AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn expand_avx2(
        &self,
        dd: &mut StageData<R::Data>,
        s: &StageSolution,
        dlam_next: Option<&[f64]>,
        has_prev: bool,
        dir: &mut StageDirection,
        tau: f64,
    ) -> (f64, f64) {
        self.expand_body(dd, s, dlam_next, has_prev, dir, tau)
    }

    #[inline(always)]
    fn expand_body(
        &self,
        dd: &mut StageData<R::Data>,
        s: &StageSolution,
        dlam_next: Option<&[f64]>,
        has_prev: bool,
        dir: &mut StageDirection,
        tau: f64,
    ) -> (f64, f64) {
        let l = dd.layout;
        let (nz, ny, nw) = (l.nz, l.ny, l.nw);
        // Untransformed multiplier step: μ = Tᵀλ̃ with T = diag(−Fn⁻¹, I) of the previous grid.
        let nv = self.nv;
        if has_prev {
            // −Fn⁻ᵀλ̃_q by rows of Fn⁻¹ (contiguous), four per pass in the
            // order of one axpy per row (a zero coefficient adds ±0).
            let dq = &mut dir.dlam_true[..nv];
            dq.fill(0.0);
            let a = &mut dd.v1[..nv];
            for (x, l) in a.iter_mut().zip(&dir.dlam[..nv]) {
                *x = -l;
            }
            let fi = &dd.fn_prev_inv;
            fast::axpy_rows_seq(dq, a, |k| fi.row(k));
            dir.dlam_true[nv..2 * nv].copy_from_slice(&dir.dlam[nv..2 * nv]);
        } else {
            dir.dlam_true[..2 * nv].copy_from_slice(&dir.dlam[..2 * nv]);
        }
        // dw = wy·dy + w0
        let (dy, dw) = dir.dz.split_at_mut(ny);
        let dw = &mut dw[..nw];
        dots(dw, dy, |k| dd.wy.row(k));
        for (x, w) in dw.iter_mut().zip(&dd.w0[..nw]) {
            *x += w;
        }
        // dν = −E_w⁻ᵀ (H_w·dz + g_w + A_wᵀ dλ' + P_wᵀ dξ)
        if nw > 0 {
            // After a Gauss–Newton fast evaluation, H is zero outside its
            // pattern (`fast::gn_blocks`): a w row has the diagonal, and the q
            // and force columns in the force rows. The fast Jacobian's state
            // equation has a w part only in the v rows (∂c_v/∂a_k, diagonal).
            let cf = ny + nv;
            let gn_pattern = dd.h_pattern.is_some();
            let dyn_diag = dd.jac_pattern.is_some();
            for k in 0..nw {
                let mut a = dd.g[ny + k];
                let hr = dd.h.row(ny + k);
                if gn_pattern && ny + k < cf {
                    a += hr[ny + k] * dir.dz[ny + k];
                } else if gn_pattern {
                    for (h, d) in hr[..nv].iter().zip(&dir.dz[..nv]) {
                        a += h * d;
                    }
                    for (h, d) in hr[cf..nz].iter().zip(&dir.dz[cf..nz]) {
                        a += h * d;
                    }
                } else {
                    for (h, d) in hr[..nz].iter().zip(&dir.dz[..nz]) {
                        a += h * d;
                    }
                }
                match dlam_next {
                    Some(dl) if dyn_diag => {
                        if k < nv {
                            a += dd.afull.at(nv + k, ny + k) * dl[nv + k];
                        }
                    }
                    Some(dl) => {
                        for i in 0..dl.len() {
                            a += dd.afull.at(i, ny + k) * dl[i];
                        }
                    }
                    None => {}
                }
                for r in 0..l.ns {
                    a += dd.jac.at(l.row_p() + r, ny + k) * dir.dxi[r];
                }
                if dd.has_sto {
                    a += dd.gdt[ny + k] * dir.ddur;
                }
                // Negated here: dν = Σ_k (−v1_k)·row_k(E_w⁻¹) below.
                dd.v1[k] = -a;
            }
            // Four rows of E_w⁻¹ per pass over dν, each entry's terms in the
            // order of `gemv`'s row loop (whose zero terms it skipped: ±0).
            let dnu = &mut dir.dnu_eq[..nw];
            dnu.fill(0.0);
            let ew = &dd.ewinv;
            fast::axpy_rows_seq(dnu, &dd.v1[..nw], |k| &ew.row(k)[..nw]);
        }
        // Slacks and duals.
        let ri = l.row_ineq();
        let (mut ap, mut ad) = (1.0f64, 1.0f64);
        // The per-row arrays sliced once (no bounds check per row).
        let n = l.n_ineq;
        let (res, cm) = (&dd.ineq_res[..n], &dd.cmpl[..n]);
        let (du, sl) = (&s.dual[..n], &s.slack[..n]);
        let (dsl, ddu) = (&mut dir.dslack[..n], &mut dir.ddual[..n]);
        let (dzv, cols_k) = (&dir.dz[..nz], &dd.ineq_cols[..]);
        let (jdat, ld) = (dd.jac.as_slice(), dd.jac.cols());
        let pattern = dd.jac_pattern.is_some();
        for k in 0..n {
            let mut jd = 0.0;
            let row = &jdat[(ri + k) * ld..(ri + k) * ld + nz];
            if pattern {
                // Same sum without the structural zeros (a joint limit has one column).
                match cols_k[k] {
                    [(a, b), (c, d)] if b == a + 1 && c == d => jd += row[a] * dzv[a],
                    cols => {
                        for (a, b) in cols {
                            for (x, d) in row[a..b].iter().zip(&dzv[a..b]) {
                                jd += x * d;
                            }
                        }
                    }
                }
            } else {
                for (x, d) in row.iter().zip(dzv) {
                    jd += x * d;
                }
            }
            let ds = -res[k] - jd;
            let dz = -(cm[k] + du[k] * ds) / sl[k];
            dsl[k] = ds;
            ddu[k] = dz;
            if ds < 0.0 {
                ap = ap.min(-tau * sl[k] / ds);
            }
            if dz < 0.0 {
                ad = ad.min(-tau * du[k] / dz);
            }
        }
        (ap, ad)
    }

    /// Applies a step: primal and equality multipliers with `ap`, inequality duals with `ad`.
    pub fn update(
        &self,
        l: &StageLayout,
        s: &mut StageSolution,
        dir: &StageDirection,
        ap: f64,
        ad: f64,
        tmp_q: &mut [f64],
        tmp_v: &mut [f64],
    ) {
        let nv = self.nv;
        for j in 0..nv {
            tmp_v[j] = ap * dir.dz[j];
        }
        tmp_q.copy_from_slice(&s.q);
        self.robot.integrate(tmp_q, &tmp_v[..nv], &mut s.q);
        for j in 0..nv {
            s.v[j] += ap * dir.dz[nv + j];
        }
        for j in 0..l.nu {
            s.u[j] += ap * dir.dz[2 * nv + j];
        }
        for j in 0..l.nw {
            s.w[j] += ap * dir.dz[l.ny + j];
            s.nu_eq[j] += ap * dir.dnu_eq[j];
        }
        for j in 0..2 * nv {
            s.lam[j] += ap * dir.dlam_true[j];
        }
        for j in 0..l.ns {
            s.xi[j] += ap * dir.dxi[j];
        }
        for k in 0..l.n_ineq {
            s.slack[k] += ap * dir.dslack[k];
            s.dual[k] += ad * dir.ddual[k];
        }
    }
}

/// h += w·rowᵀ·row.
fn add_outer(h: &mut DMat, row: &[f64], w: f64) {
    let n = row.len().min(h.cols());
    for i in 0..n {
        let ri = w * row[i];
        if ri != 0.0 {
            let hr = h.row_mut(i);
            for j in 0..n {
                hr[j] += ri * row[j];
            }
        }
    }
}

/// `aᵀb` with four partial sums (they vectorize; one sum is a chain of dependent adds).
#[inline] // into the AVX2 build of eval_fast
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a4, b4) = (a[..n].chunks_exact(4), b[..n].chunks_exact(4));
    let (ra, rb) = (a4.remainder(), b4.remainder());
    let mut acc = [0.0; 4];
    for (x, y) in a4.zip(b4) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// `out[k] = dot(row(k), x)` for every k, four rows per pass over x; each
/// row keeps [`dot`]'s partial sums, so the results are the same.
#[inline(always)] // into the AVX2 builds of eval_fast and expand
fn dots<'a>(out: &mut [f64], x: &[f64], row: impl Fn(usize) -> &'a [f64]) {
    let n = x.len();
    let n4 = n - n % 4;
    let mut k = 0;
    while k + 4 <= out.len() {
        let r = [
            &row(k)[..n],
            &row(k + 1)[..n],
            &row(k + 2)[..n],
            &row(k + 3)[..n],
        ];
        let mut acc = [[0.0f64; 4]; 4];
        for c in (0..n4).step_by(4) {
            for (aq, rq) in acc.iter_mut().zip(&r) {
                for l in 0..4 {
                    aq[l] += rq[c + l] * x[c + l];
                }
            }
        }
        for (q, (aq, rq)) in acc.iter().zip(&r).enumerate() {
            let mut s = (aq[0] + aq[1]) + (aq[2] + aq[3]);
            for j in n4..n {
                s += rq[j] * x[j];
            }
            out[k + q] = s;
        }
        k += 4;
    }
    for (k, o) in out.iter_mut().enumerate().skip(k) {
        *o = dot(row(k), x);
    }
}

#[inline] // into the AVX2 build of eval_fast
fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
    if a != 0.0 {
        for (yi, xi) in y.iter_mut().zip(x) {
            *yi += a * xi;
        }
    }
}

impl<R: RobotModel> StageModel<R> {
    /// Residual stack at the iterate only (no derivatives).
    pub fn eval_residuals(
        &self,
        dd: &mut StageData<R::Data>,
        g: &GridInfo,
        cs: &ContactSequence,
        s: &StageSolution,
        next: Option<&StageSolution>,
    ) {
        let l = self.layout(g, cs);
        dd.layout = l;
        self.perturb(dd, &l, s, usize::MAX, 0.0);
        let nxt = next.map(|n| (&n.q[..], &n.v[..]));
        self.eval_point(dd, &l, g, cs, nxt, 0);
    }

    /// Interior-point start: s = max(−g, √μ), z = μ/s (robotoc-notes §4.1).
    pub fn init_ipm(
        &self,
        dd: &mut StageData<R::Data>,
        g: &GridInfo,
        cs: &ContactSequence,
        s: &mut StageSolution,
        next: Option<&StageSolution>,
    ) {
        self.eval_residuals(dd, g, cs, s, next);
        let l = dd.layout;
        let ri = l.row_ineq();
        let smin = self.barrier.sqrt();
        for k in 0..l.n_ineq {
            s.slack[k] = (-dd.r[ri + k]).max(smin);
            s.dual[k] = self.barrier / s.slack[k];
        }
    }

    /// Cost + barrier and l1 constraint violation at the iterate (line search).
    pub fn merit(
        &self,
        dd: &mut StageData<R::Data>,
        g: &GridInfo,
        cs: &ContactSequence,
        s: &StageSolution,
        next: Option<&StageSolution>,
    ) -> (f64, f64) {
        self.eval_residuals(dd, g, cs, s, next);
        let l = dd.layout;
        let mut cost = 0.0;
        self.cost_weights_into(&l, g, &mut dd.fast.cost_w);
        for k in 0..l.n_cost {
            let r = dd.r[l.row_cost() + k];
            cost += 0.5 * dd.fast.cost_w[k] * r * r;
        }
        let mut viol: f64 = dd.r[..l.nw + l.ns].iter().map(|x| x.abs()).sum();
        if l.has_dyn {
            viol += dd.r[l.row_dyn()..l.row_dyn() + 2 * self.nv]
                .iter()
                .map(|x| x.abs())
                .sum::<f64>();
        }
        for k in 0..l.n_ineq {
            cost -= self.barrier * s.slack[k].ln();
            viol += (dd.r[l.row_ineq() + k] + s.slack[k]).abs();
        }
        (cost, viol)
    }

    /// Sets the barrier parameter (decreasing-barrier mode).
    pub fn set_barrier(&mut self, mu: f64) {
        self.barrier = mu;
    }
}

impl<R: RobotModel> StageModel<R> {
    /// Exact mode: adds to `dd.h` the Hessian in z of the multiplier terms of
    /// the stage Lagrangian, νᵀE + ξᵀP + zᵀg + λ'ᵀc + λᵀc_prev, by central
    /// second differences (q through ⊕). Only pairs that can be nonzero are
    /// evaluated: u enters linearly everywhere, forces only with q.
    #[allow(clippy::too_many_arguments)]
    fn add_multiplier_curvature(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        g: &GridInfo,
        cs: &ContactSequence,
        prev: Option<&StageSolution>,
        s: &StageSolution,
        next: Option<&StageSolution>,
    ) {
        let nv = self.nv;
        let (nz, ny) = (l.nz, l.ny);
        let na = ny + nv.min(l.nw);
        let class = |k: usize| {
            if k < nv {
                0 // q
            } else if k < 2 * nv || (k >= ny && k < na) {
                1 // v, a (δv)
            } else if k >= na {
                2 // f (Λ)
            } else {
                3 // u
            }
        };
        let h = 5e-4;
        for j in 0..nz {
            for k in j..nz {
                let (cj, ck) = (class(j), class(k));
                let pair = matches!((cj.min(ck), cj.max(ck)), (0, 0) | (0, 1) | (1, 1) | (0, 2));
                if !pair {
                    continue;
                }
                let mut acc = 0.0;
                for (sj, sk, w) in [
                    (1.0, 1.0, 1.0),
                    (1.0, -1.0, -1.0),
                    (-1.0, 1.0, -1.0),
                    (-1.0, -1.0, 1.0),
                ] {
                    dd.hz[..nz].fill(0.0);
                    dd.hz[j] += sj * h;
                    dd.hz[k] += sk * h;
                    acc += w * self.multiplier_terms(dd, l, g, cs, prev, s, next);
                }
                let v = acc / (4.0 * h * h);
                *dd.h.at_mut(j, k) += v;
                if k != j {
                    *dd.h.at_mut(k, j) += v;
                }
            }
        }
    }

    /// νᵀE + ξᵀP + zᵀg + λ'ᵀc + λᵀc_prev at z ⊕ `dd.hz`.
    #[allow(clippy::too_many_arguments)]
    fn multiplier_terms(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        g: &GridInfo,
        cs: &ContactSequence,
        prev: Option<&StageSolution>,
        s: &StageSolution,
        next: Option<&StageSolution>,
    ) -> f64 {
        let nv = self.nv;
        self.robot.integrate(&s.q, &dd.hz[..nv], &mut dd.pq);
        for j in 0..nv {
            dd.pv[j] = s.v[j] + dd.hz[nv + j];
        }
        for j in 0..l.nu {
            dd.pu[j] = s.u[j] + dd.hz[2 * nv + j];
        }
        for j in 0..l.nw {
            dd.pw[j] = s.w[j] + dd.hz[l.ny + j];
        }
        let nxt = next.map(|n| (&n.q[..], &n.v[..]));
        self.eval_point(dd, l, g, cs, nxt, 1);
        let r = &dd.rp;
        let mut f = 0.0;
        for k in 0..l.nw {
            f += s.nu_eq[k] * r[k];
        }
        for k in 0..l.ns {
            f += s.xi[k] * r[l.row_p() + k];
        }
        for k in 0..l.n_ineq {
            f += s.dual[k] * r[l.row_ineq() + k];
        }
        if let Some(n) = next.filter(|_| l.has_dyn) {
            for k in 0..nv {
                f += n.lam[k] * r[l.row_dyn() + k];
            }
        }
        if let Some(p) = prev {
            self.robot.difference(&dd.pq, &p.q, &mut dd.tmp_v);
            for k in 0..nv {
                f += s.lam[k] * dd.tmp_v[k];
            }
        }
        f
    }

    /// C = ∂²(λ'_qᵀ(q ⊖ q'))/∂q∂q' by central differences.
    fn cross_curvature(&self, dd: &mut StageData<R::Data>, s: &StageSolution, n: &StageSolution) {
        let nv = self.nv;
        let h = 5e-4;
        dd.cross.reshape(nv, nv);
        for j in 0..nv {
            for k in 0..nv {
                let mut acc = 0.0;
                for (sj, sk, w) in [
                    (1.0, 1.0, 1.0),
                    (1.0, -1.0, -1.0),
                    (-1.0, 1.0, -1.0),
                    (-1.0, -1.0, 1.0),
                ] {
                    dd.tmp_v.fill(0.0);
                    dd.tmp_v[j] = sj * h;
                    self.robot.integrate(&s.q, &dd.tmp_v, &mut dd.qa);
                    dd.tmp_v.fill(0.0);
                    dd.tmp_v[k] = sk * h;
                    self.robot.integrate(&n.q, &dd.tmp_v, &mut dd.qb);
                    self.robot.difference(&dd.qb, &dd.qa, &mut dd.tmp_v);
                    let mut f = 0.0;
                    for x in 0..nv {
                        f += n.lam[x] * dd.tmp_v[x];
                    }
                    acc += w * f;
                }
                *dd.cross.at_mut(j, k) = acc / (4.0 * h * h);
            }
        }
    }
}
