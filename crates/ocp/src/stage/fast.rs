//! Fast stage evaluation: the same linearization and condensing as
//! [`StageModel::eval`], with the Jacobian of the residual stack from the
//! analytical derivatives of the robot model (no finite differences) and a
//! condensing that skips the structural zeros (cost and constraint rows touch
//! a few known blocks; the state equation touches `a` only through `dt·I`).
//! Fills the same [`StageData`] fields, so the step expansion, KKT error and
//! line search are shared with the generic path.

use super::{StageData, StageEval, StageFailure, StageModel, StageSolution, axpy};
use crate::contact::{ContactSequence, MAX_CONTACTS};
use crate::dense::{DMat, invert};
use crate::grid::{GridInfo, StageKind};
use crate::lq::LqGrid;
use crate::robot::{ContactKinematics, EqLinearization, RobotModel};

/// Axes of the contact forces and impulses in the stage variables, as in
/// [`StageModel::residuals`]: LOCAL contact frames (`false`) or world-aligned.
pub const WORLD_FORCES: bool = false;

/// Scratch of the fast path (part of [`StageData`]).
pub struct FastData {
    pub eq: EqLinearization,
    dm: Vec<f64>,
    dm2: Vec<f64>,
    jl: Vec<f64>,
    ja: Vec<f64>,
    j3: Vec<f64>,
    tv: Vec<f64>,
    qp: Vec<f64>,
    idx: Vec<usize>,
    kin: [ContactKinematics; MAX_CONTACTS],
    /// ny × ny accumulator of the condensed Hessian.
    hyy: DMat,
}

impl FastData {
    pub fn new(nq: usize, nv: usize, nu: usize, nf_max: usize, nz_max: usize) -> Self {
        let ny = 2 * nv + nu;
        Self {
            eq: EqLinearization::new(nv, nf_max),
            dm: vec![0.0; nv * nv],
            dm2: vec![0.0; nv * nv],
            jl: vec![0.0; nf_max.max(3) * nv],
            ja: vec![0.0; nf_max.max(3) * nv],
            j3: vec![0.0; 3 * nv],
            tv: vec![0.0; nv],
            qp: vec![0.0; nq],
            idx: vec![0; nz_max],
            kin: [ContactKinematics::default(); MAX_CONTACTS],
            hyy: DMat::with_capacity(ny, ny),
        }
    }
}

/// h += w·rowᵀ·row over the nonzeros of `row` only.
fn add_outer_sparse(h: &mut DMat, row: &[f64], w: f64, idx: &mut [usize]) {
    let mut n = 0;
    for (j, &x) in row.iter().enumerate() {
        if x != 0.0 {
            idx[n] = j;
            n += 1;
        }
    }
    for &i in &idx[..n] {
        let ri = w * row[i];
        let hr = h.row_mut(i);
        for &j in &idx[..n] {
            hr[j] += ri * row[j];
        }
    }
}

impl<R: RobotModel> StageModel<R> {
    /// Residual stack at the iterate and its analytical Jacobian in z (the
    /// same rows and columns as [`StageModel::fd_jacobian`]), plus `tq`.
    pub fn analytic_jacobian(
        &self,
        dd: &mut StageData<R::Data>,
        g: &GridInfo,
        cs: &ContactSequence,
        s: &StageSolution,
        next: Option<(&[f64], &[f64])>,
    ) {
        let l = self.layout(g, cs);
        dd.layout = l;
        let (nv, nu) = (self.nv, self.nu);
        let rob = &self.robot;
        let (nz, ny, nw, nf) = (l.nz, l.ny, l.nw, l.nf);
        let (cq, cv, cu, cw) = (0, nv, 2 * nv, ny);
        let acc = &s.w[..nv.min(nw)];
        let f = &s.w[nv.min(nw)..nw];
        // Values (shared definition with the generic path).
        self.residuals(
            &mut dd.robot,
            &mut dd.kin,
            &mut dd.tmp_q,
            &mut dd.tmp_v,
            &l,
            g,
            cs,
            &s.q,
            &s.v,
            &s.u,
            &s.w,
            next,
            &mut dd.r,
        );
        let m = l.n_rows(nv);
        let jac = &mut dd.jac;
        jac.reshape(m, nz);
        let fd = &mut dd.fast;
        let eq = &mut fd.eq;
        let rd = l.row_dyn();
        // E and dynamics.
        match g.kind {
            StageKind::Intermediate | StageKind::Lift | StageKind::Impact => {
                let impact = g.kind == StageKind::Impact;
                if impact {
                    rob.impulse_linearization(
                        &mut dd.robot,
                        &s.q,
                        &s.v,
                        acc,
                        l.mask,
                        f,
                        WORLD_FORCES,
                        eq,
                    );
                } else {
                    let ph = cs.phase(g.phase);
                    rob.lifted_linearization(
                        &mut dd.robot,
                        &s.q,
                        &s.v,
                        acc,
                        l.mask,
                        f,
                        self.kp,
                        self.kv,
                        &ph.positions,
                        WORLD_FORCES,
                        eq,
                    );
                }
                for i in 0..nv {
                    let row = jac.row_mut(i);
                    row[cq..cq + nv].copy_from_slice(&eq.id_dq[i * nv..(i + 1) * nv]);
                    if !impact {
                        row[cv..cv + nv].copy_from_slice(&eq.id_dv[i * nv..(i + 1) * nv]);
                    }
                    row[cw..cw + nv].copy_from_slice(&eq.m[i * nv..(i + 1) * nv]);
                    for c in 0..nf {
                        row[cw + nv + c] = -eq.jf[c * nv + i];
                    }
                }
                if !impact {
                    for j in 0..nu {
                        *jac.at_mut(nv - nu + j, cu + j) = -1.0;
                    }
                }
                for c in 0..nf {
                    let row = jac.row_mut(nv + c);
                    row[cq..cq + nv].copy_from_slice(&eq.c_dq[c * nv..(c + 1) * nv]);
                    row[cv..cv + nv].copy_from_slice(&eq.c_dv[c * nv..(c + 1) * nv]);
                    row[cw..cw + nv].copy_from_slice(&eq.jc[c * nv..(c + 1) * nv]);
                }
                let (qn, _) = next.expect("grid with dynamics has a successor");
                rob.d_difference(qn, &s.q, true, &mut fd.dm);
                for i in 0..nv {
                    let row = jac.row_mut(rd + i);
                    row[cq..cq + nv].copy_from_slice(&fd.dm[i * nv..(i + 1) * nv]);
                    if !impact {
                        row[cv + i] = g.dt;
                    }
                    let row = jac.row_mut(rd + nv + i);
                    row[cv + i] = 1.0;
                    row[cw + i] = if impact { 1.0 } else { g.dt };
                }
                // ∂c_q/∂q' for the Lie-group transformation.
                dd.tq.reshape(nv, nv);
                rob.d_difference(qn, &s.q, false, &mut fd.dm);
                for i in 0..nv {
                    dd.tq
                        .row_mut(i)
                        .copy_from_slice(&fd.dm[i * nv..(i + 1) * nv]);
                }
            }
            StageKind::Terminal => {}
        }
        // Switching constraint: p(q ⊕ ((dt1 + dt2) v + dt1 dt2 a)) − target.
        if g.switching.is_some() {
            let (dt1, dt2) = (g.dt, g.dt_next);
            for j in 0..nv {
                fd.tv[j] = (dt1 + dt2) * s.v[j] + dt1 * dt2 * acc[j];
            }
            rob.integrate(&s.q, &fd.tv, &mut fd.qp);
            rob.contact_jacobians(
                &mut dd.robot,
                &fd.qp,
                l.switch_mask,
                &mut fd.jl,
                &mut fd.ja,
                &mut fd.kin,
            );
            rob.d_integrate(&s.q, &fd.tv, false, &mut fd.dm);
            rob.d_integrate(&s.q, &fd.tv, true, &mut fd.dm2);
            for r in 0..l.ns {
                let row = jac.row_mut(l.row_p() + r);
                let jr = &fd.jl[r * nv..(r + 1) * nv];
                for j in 0..nv {
                    let (mut a, mut b) = (0.0, 0.0);
                    for k in 0..nv {
                        a += jr[k] * fd.dm[k * nv + j];
                        b += jr[k] * fd.dm2[k * nv + j];
                    }
                    row[cq + j] = a;
                    row[cv + j] = (dt1 + dt2) * b;
                    if nw > 0 {
                        row[cw + j] = dt1 * dt2 * b;
                    }
                }
            }
        }
        // Costs.
        let mut r = l.row_cost();
        rob.d_difference(&self.q_ref, &s.q, true, &mut fd.dm);
        for i in 0..nv {
            jac.row_mut(r + i)[cq..cq + nv].copy_from_slice(&fd.dm[i * nv..(i + 1) * nv]);
            *jac.at_mut(r + nv + i, cv + i) = 1.0;
        }
        r += 2 * nv;
        match g.kind {
            StageKind::Intermediate | StageKind::Lift | StageKind::Impact => {
                for i in 0..nv {
                    *jac.at_mut(r + i, cw + i) = 1.0;
                }
                r += nv;
                if g.kind != StageKind::Impact {
                    for j in 0..nu {
                        *jac.at_mut(r + j, cu + j) = 1.0;
                    }
                    r += nu;
                }
                for c in 0..nf {
                    *jac.at_mut(r + c, cw + nv + c) = 1.0;
                }
                r += nf;
            }
            StageKind::Terminal => {}
        }
        for fc in &self.settings.cost.frames {
            rob.frame_position_jacobian(&mut dd.robot, &s.q, fc.frame, &mut fd.j3);
            for a in 0..3 {
                jac.row_mut(r + a)[cq..cq + nv].copy_from_slice(&fd.j3[a * nv..(a + 1) * nv]);
            }
            r += 3;
        }
        if self.settings.cost.com.is_some() {
            rob.com_jacobian(&mut dd.robot, &s.q, &mut fd.j3);
            for a in 0..3 {
                jac.row_mut(r + a)[cq..cq + nv].copy_from_slice(&fd.j3[a * nv..(a + 1) * nv]);
            }
            r += 3;
        }
        debug_assert_eq!(r, l.row_ineq());
        // Inequalities (actuated joints are one-dof: tangent column = joint index).
        let (qj, vj) = (cq + nv - nu, cv + nv - nu);
        for (on, c0) in [(l.joint_pos, qj), (l.joint_vel, vj), (l.joint_torque, cu)] {
            if on {
                for j in 0..nu {
                    *jac.at_mut(r + j, c0 + j) = -1.0;
                    *jac.at_mut(r + nu + j, c0 + j) = 1.0;
                }
                r += 2 * nu;
            }
        }
        if l.cone {
            if !WORLD_FORCES {
                rob.contact_jacobians(
                    &mut dd.robot,
                    &s.q,
                    l.mask,
                    &mut fd.jl,
                    &mut fd.ja,
                    &mut fd.kin,
                );
            }
            for (k, c) in l.mask.iter().enumerate() {
                let mu = if g.kind == StageKind::Impact {
                    cs.phase(g.phase.saturating_sub(1)).friction[c]
                } else {
                    cs.phase(g.phase).friction[c]
                };
                let mm = mu / std::f64::consts::SQRT_2;
                let coef = [
                    [0.0, 0.0, -1.0],
                    [1.0, 0.0, -mm],
                    [-1.0, 0.0, -mm],
                    [0.0, 1.0, -mm],
                    [0.0, -1.0, -mm],
                ];
                let cf0 = cw + nv + 3 * k;
                if WORLD_FORCES {
                    // Linear in f and free of q.
                    for (i, cf) in coef.iter().enumerate() {
                        jac.row_mut(r + i)[cf0..cf0 + 3].copy_from_slice(cf);
                    }
                    r += 5;
                    continue;
                }
                // Rows coef·(R f): ∂(R f)/∂f = R, ∂(R f)/∂q = −R [f]× J_ang (LOCAL angular).
                let rot = fd.kin[c].rotation;
                let fl = [f[3 * k], f[3 * k + 1], f[3 * k + 2]];
                let ja = &fd.ja[3 * k * nv..(3 * k + 3) * nv];
                for j in 0..nv {
                    let w = [ja[j], ja[nv + j], ja[2 * nv + j]];
                    if w == [0.0; 3] {
                        continue;
                    }
                    let x = [
                        fl[1] * w[2] - fl[2] * w[1],
                        fl[2] * w[0] - fl[0] * w[2],
                        fl[0] * w[1] - fl[1] * w[0],
                    ];
                    let mut dfw = [0.0; 3];
                    for a in 0..3 {
                        dfw[a] = -(rot[a][0] * x[0] + rot[a][1] * x[1] + rot[a][2] * x[2]);
                    }
                    for (i, cf) in coef.iter().enumerate() {
                        *jac.at_mut(r + i, cq + j) =
                            cf[0] * dfw[0] + cf[1] * dfw[1] + cf[2] * dfw[2];
                    }
                }
                for (i, cf) in coef.iter().enumerate() {
                    for y in 0..3 {
                        *jac.at_mut(r + i, cf0 + y) =
                            cf[0] * rot[0][y] + cf[1] * rot[1][y] + cf[2] * rot[2][y];
                    }
                }
                r += 5;
            }
        }
        debug_assert_eq!(r, rd);
    }

    /// Fast counterpart of [`StageModel::eval`]: same outputs, analytical
    /// Jacobians, sparse-aware condensing.
    #[allow(clippy::too_many_arguments)]
    pub fn eval_fast(
        &self,
        dd: &mut StageData<R::Data>,
        g: &GridInfo,
        cs: &ContactSequence,
        prev: Option<&StageSolution>,
        s: &StageSolution,
        next: Option<&StageSolution>,
        lq: &mut LqGrid,
    ) -> Result<StageEval, StageFailure> {
        let nv = self.nv;
        let nx = 2 * nv;
        let nxt = next.map(|n| (&n.q[..], &n.v[..]));
        self.analytic_jacobian(dd, g, cs, s, nxt);
        let l = dd.layout;
        let (nz, ny, nw) = (l.nz, l.ny, l.nw);
        let mu = self.barrier;
        let fail = StageFailure { grid: g.index };
        let mut ev = StageEval::default();

        // Gauss–Newton Hessian and Lagrangian gradient in z.
        dd.h.reshape(nz, nz);
        dd.g[..nz].fill(0.0);
        let rc = l.row_cost();
        for k in 0..l.n_cost {
            let wk = self.cost_weight(&l, g, k);
            if wk == 0.0 {
                continue;
            }
            let rk = dd.r[rc + k];
            ev.cost += 0.5 * wk * rk * rk;
            add_outer_sparse(&mut dd.h, dd.jac.row(rc + k), wk, &mut dd.fast.idx);
            axpy(&mut dd.g[..nz], wk * rk, dd.jac.row(rc + k));
        }
        dd.h_gn.copy_from(&dd.h);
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
        if l.has_dyn {
            let rd = l.row_dyn();
            invert(&mut dd.tq, &mut dd.m3).map_err(|_| fail)?;
            for i in 0..nv {
                for x in dd.tq.row_mut(i) {
                    *x = -*x;
                }
            }
            // afull: q rows = tq·jac_dyn_q (only the q and v columns are nonzero), v rows copied.
            dd.afull.reshape(nx, nz);
            for i in 0..nv {
                let mut b = 0.0;
                for k in 0..nv {
                    let t = dd.tq.at(i, k);
                    if t != 0.0 {
                        let src = dd.jac.row(rd + k);
                        let dst = dd.afull.row_mut(i);
                        for j in 0..2 * nv {
                            dst[j] += t * src[j];
                        }
                        b += t * dd.r[rd + k];
                    }
                }
                dd.defect[i] = b;
                dd.defect[nv + i] = dd.r[rd + nv + i];
                let (src, dst) = (rd + nv + i, nv + i);
                for j in 0..nz {
                    let x = dd.jac.at(src, j);
                    *dd.afull.at_mut(dst, j) = x;
                }
            }
            for k in 0..nx {
                ev.kkt_sq += dd.r[rd + k] * dd.r[rd + k];
                ev.violation += dd.r[rd + k].abs();
            }
            let ln = &next.expect("successor").lam;
            for k in 0..nx {
                axpy(&mut dd.g[..nz], ln[k], dd.jac.row(rd + k));
            }
        }
        // The equation into this grid: ∂c_prev/∂q = Fn_prev, ∂c_prev/∂v = −I.
        match prev {
            Some(p) => {
                // ∂(q_prev ⊖ q)/∂q.
                self.robot.d_difference(&s.q, &p.q, false, &mut dd.fast.dm);
                dd.fn_prev.reshape(nv, nv);
                for i in 0..nv {
                    dd.fn_prev
                        .row_mut(i)
                        .copy_from_slice(&dd.fast.dm[i * nv..(i + 1) * nv]);
                }
                for j in 0..nv {
                    let mut a = 0.0;
                    for k in 0..nv {
                        a += dd.fn_prev.at(k, j) * s.lam[k];
                    }
                    dd.g[j] += a;
                    dd.g[nv + j] -= s.lam[nv + j];
                }
                dd.fn_prev_inv.copy_from(&dd.fn_prev);
                invert(&mut dd.fn_prev_inv, &mut dd.m3).map_err(|_| fail)?;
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
            let res = dd.r[ri + k] + sl;
            let cm = sl * du - mu;
            dd.ineq_res[k] = res;
            dd.cmpl[k] = cm;
            ev.barrier -= mu * sl.ln();
            ev.kkt_sq += res * res + cm * cm;
            ev.violation += res.abs();
            axpy(&mut dd.g[..nz], du, dd.jac.row(ri + k));
        }
        dd.g_kkt[..nz].copy_from_slice(&dd.g[..nz]);
        for k in 0..l.n_ineq {
            let (sl, du) = (s.slack[k], s.dual[k]);
            add_outer_sparse(&mut dd.h, dd.jac.row(ri + k), du / sl, &mut dd.fast.idx);
            axpy(
                &mut dd.g[..nz],
                (du * dd.ineq_res[k] - dd.cmpl[k]) / sl,
                dd.jac.row(ri + k),
            );
        }
        ev.kkt_sq += dd.g_kkt[..nz].iter().map(|x| x * x).sum::<f64>();

        // Condense w: wy = −E_w⁻¹ E_y, w0 = −E_w⁻¹ E.
        lq.clear();
        dd.wy.reshape(nw, ny);
        if nw > 0 {
            dd.ewinv.reshape(nw, nw);
            for i in 0..nw {
                let (src, dst) = (dd.jac.row(i), dd.ewinv.row_mut(i));
                dst.copy_from_slice(&src[ny..ny + nw]);
            }
            invert(&mut dd.ewinv, &mut dd.m3).map_err(|_| fail)?;
            for k in 0..nw {
                // E_y row k: dense in (q, v), sparse in u.
                let src = &dd.jac.row(k)[..ny];
                let mut n = 0;
                for (j, &x) in src.iter().enumerate() {
                    if x != 0.0 {
                        dd.fast.idx[n] = j;
                        n += 1;
                    }
                }
                for i in 0..nw {
                    let e = dd.ewinv.at(i, k);
                    if e != 0.0 {
                        let dst = dd.wy.row_mut(i);
                        for &j in &dd.fast.idx[..n] {
                            dst[j] -= e * src[j];
                        }
                    }
                }
            }
            for i in 0..nw {
                let er = dd.ewinv.row(i);
                let mut a = 0.0;
                for k in 0..nw {
                    a += er[k] * dd.r[k];
                }
                dd.w0[i] = -a;
            }
        }
        // m1 = H·T (nz × ny), T = [I; wy]; v2 = g + H·[0; w0].
        dd.m1.reshape(nz, ny);
        for i in 0..nz {
            let mut b = dd.g[i];
            for k in 0..nw {
                let hk = dd.h.at(i, ny + k);
                if hk != 0.0 {
                    b += hk * dd.w0[k];
                    let (src, dst) = (dd.wy.row(k), dd.m1.row_mut(i));
                    for j in 0..ny {
                        dst[j] += hk * src[j];
                    }
                }
            }
            dd.v2[i] = b;
            let (hr, dst) = (&dd.h.row(i)[..ny], dd.m1.row_mut(i));
            for j in 0..ny {
                dst[j] += hr[j];
            }
        }
        // Hyy = m1_y + wyᵀ m1_w (upper triangle accumulated, then mirrored).
        let hyy = &mut dd.fast.hyy;
        hyy.reshape(ny, ny);
        for i in 0..ny {
            hyy.row_mut(i)[i..].copy_from_slice(&dd.m1.row(i)[i..ny]);
        }
        for k in 0..nw {
            let (wr, mr) = (dd.wy.row(k), dd.m1.row(ny + k));
            for i in 0..ny {
                let c = wr[i];
                if c != 0.0 {
                    let dst = &mut hyy.row_mut(i)[i..];
                    for (d, m) in dst.iter_mut().zip(&mr[i..ny]) {
                        *d += c * m;
                    }
                }
            }
        }
        for i in 0..ny {
            for j in i..ny {
                let a = hyy.at(i, j);
                if j < nx {
                    lq.qxx[(i, j)] = a;
                    lq.qxx[(j, i)] = a;
                } else if i < nx {
                    lq.qxu[(i, j - nx)] = a;
                } else {
                    lq.quu[(i - nx, j - nx)] = a;
                    lq.quu[(j - nx, i - nx)] = a;
                }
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
        // Condensed dynamics [A B] = afull·T, defect += afull_w·w0.
        if l.has_dyn {
            for i in 0..nx {
                let mut b = dd.defect[i];
                for j in 0..ny {
                    dd.v1[j] = dd.afull.at(i, j);
                }
                for k in 0..nw {
                    let ak = dd.afull.at(i, ny + k);
                    if ak != 0.0 {
                        b += ak * dd.w0[k];
                        let src = dd.wy.row(k);
                        for j in 0..ny {
                            dd.v1[j] += ak * src[j];
                        }
                    }
                }
                for j in 0..ny {
                    if j < nx {
                        lq.a[(i, j)] = dd.v1[j];
                    } else {
                        lq.b[(i, j - nx)] = dd.v1[j];
                    }
                }
                lq.defect[i] = b;
            }
        }
        // Switching-constraint rows.
        lq.nc = l.ns;
        for r in 0..l.ns {
            let row = l.row_p() + r;
            let mut b = dd.r[row];
            dd.v1[..ny].copy_from_slice(&dd.jac.row(row)[..ny]);
            for k in 0..nw {
                let pk = dd.jac.at(row, ny + k);
                if pk != 0.0 {
                    b += pk * dd.w0[k];
                    let src = dd.wy.row(k);
                    for j in 0..ny {
                        dd.v1[j] += pk * src[j];
                    }
                }
            }
            for j in 0..ny {
                if j < nx {
                    lq.sc.phix[(r, j)] = dd.v1[j];
                } else {
                    lq.sc.phiu[(r, j - nx)] = dd.v1[j];
                }
            }
            lq.sc.res[r] = b;
        }
        Ok(ev)
    }
}
