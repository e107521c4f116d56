//! The residual stack of a grid at the iterate and its analytical Jacobian
//! in z (robot derivatives from [`RobotModel`]), for the fast path.

#![allow(clippy::needless_range_loop)] // index arithmetic over blocks reads clearer

use super::fast::WORLD_FORCES;
use super::{StageData, StageModel, StageSolution};
use crate::contact::ContactSequence;
use crate::grid::{GridInfo, StageKind};
use crate::robot::{EqRows, RobotModel};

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
        let m = l.n_rows(nv);
        // Every entry written below is written on every call with the same
        // layout and kind, so the zeros elsewhere survive from the last call:
        // re-zeroing the whole (~150 KB) Jacobian only on a new pattern.
        // The constant entries (±1 of the cost, inequality and dynamics rows) likewise survive:
        // they are written only with a new pattern (`fresh`).
        let key = (l, g.kind);
        let fresh = dd.jac_pattern != Some(key) || dd.jac.rows() != m || dd.jac.cols() != nz;
        if fresh {
            dd.jac.reshape(m, nz);
            dd.jac_pattern = Some(key);
            self.ineq_cols(&l, &mut dd.ineq_cols);
        }
        let jac = &mut dd.jac;
        let fd = &mut dd.fast;
        let eq = &mut fd.eq;
        let rd = l.row_dyn();
        // E and dynamics.
        match g.kind {
            StageKind::Intermediate | StageKind::Lift | StageKind::Impact => {
                let impact = g.kind == StageKind::Impact;
                // The E rows (ID, then contacts): written by the robot into the Jacobian.
                let rows = EqRows {
                    buf: jac.as_mut_slice(),
                    ld: nz,
                    cq,
                    cv,
                    ca: cw,
                    cf: cw + nv,
                };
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
                    let mut rows = rows;
                    rows.write(eq, false);
                } else {
                    let ph = cs.phase(g.phase);
                    rob.lifted_linearization_rows(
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
                        rows,
                    );
                    if fresh {
                        for j in 0..nu {
                            *jac.at_mut(nv - nu + j, cu + j) = -1.0;
                        }
                    }
                }
                let (qn, _) = next.expect("grid with dynamics has a successor");
                // ∂c_q/∂q into the rows, ∂c_q/∂q' (whole) into tq for the Lie-group transformation.
                dd.tq.reshape_uninit(nv, nv);
                rob.d_difference_rows(
                    qn,
                    &s.q,
                    Some(dd.tq.as_mut_slice()),
                    &mut jac.as_mut_slice()[rd * nz..],
                    nz,
                    cq,
                    &mut fd.dm,
                );
                if !impact {
                    for i in 0..nv {
                        *jac.at_mut(rd + i, cv + i) = g.dt;
                        *jac.at_mut(rd + nv + i, cw + i) = g.dt;
                    }
                }
                if fresh {
                    for i in 0..nv {
                        *jac.at_mut(rd + nv + i, cv + i) = 1.0;
                        if impact {
                            *jac.at_mut(rd + nv + i, cw + i) = 1.0;
                        }
                    }
                }
            }
            StageKind::Terminal => {}
        }
        // Values (shared definition with the generic path), after the linearization at q: its
        // robot calls read the joint placements that the linearization left in `dd.robot`.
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
        let fd = &mut dd.fast;
        let jac = &mut dd.jac;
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
                // a = jr·dm, b = jr·dm2 summed over k in order into the row; a zero jr[k] adds
                // ±0 to every sum, which leaves it unchanged, so it is skipped (the same bits).
                row[cq..cq + nv].fill(0.0);
                row[cv..cv + nv].fill(0.0);
                for k in 0..nv {
                    let x = jr[k];
                    if x == 0.0 {
                        continue;
                    }
                    let (dm, dm2) = (&fd.dm[k * nv..(k + 1) * nv], &fd.dm2[k * nv..(k + 1) * nv]);
                    for j in 0..nv {
                        row[cq + j] += x * dm[j];
                        row[cv + j] += x * dm2[j];
                    }
                }
                for j in 0..nv {
                    let b = row[cv + j];
                    row[cv + j] = (dt1 + dt2) * b;
                    if nw > 0 {
                        row[cw + j] = dt1 * dt2 * b;
                    }
                }
            }
        }
        // Costs.
        let mut r = l.row_cost();
        rob.d_difference_rows(
            &self.q_ref,
            &s.q,
            None,
            &mut jac.as_mut_slice()[r * nz..],
            nz,
            cq,
            &mut fd.dm,
        );
        if fresh {
            for i in 0..nv {
                *jac.at_mut(r + nv + i, cv + i) = 1.0;
            }
        }
        r += 2 * nv;
        match g.kind {
            StageKind::Intermediate | StageKind::Lift | StageKind::Impact => {
                if fresh {
                    for i in 0..nv {
                        *jac.at_mut(r + i, cw + i) = 1.0;
                    }
                }
                r += nv;
                if g.kind != StageKind::Impact {
                    if fresh {
                        for j in 0..nu {
                            *jac.at_mut(r + j, cu + j) = 1.0;
                        }
                    }
                    r += nu;
                }
                if fresh {
                    for c in 0..nf {
                        *jac.at_mut(r + c, cw + nv + c) = 1.0;
                    }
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
                if fresh {
                    for j in 0..nu {
                        *jac.at_mut(r + j, c0 + j) = -1.0;
                        *jac.at_mut(r + nu + j, c0 + j) = 1.0;
                    }
                }
                r += 2 * nu;
            }
        }
        if l.cone {
            if !WORLD_FORCES {
                // The rows below read the angular Jacobians only.
                rob.contact_angular_jacobians(
                    &mut dd.robot,
                    &s.q,
                    l.mask,
                    &mut fd.ja,
                    &mut fd.kin,
                    &mut fd.jl,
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
                        // Written (as zeros) so the pattern does not depend on values.
                        for i in 0..coef.len() {
                            *jac.at_mut(r + i, cq + j) = 0.0;
                        }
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
                    for (i, y) in cone_rows(mm, dfw).into_iter().enumerate() {
                        *jac.at_mut(r + i, cq + j) = y;
                    }
                }
                for y in 0..3 {
                    let col = cone_rows(mm, [rot[0][y], rot[1][y], rot[2][y]]);
                    for (i, x) in col.into_iter().enumerate() {
                        *jac.at_mut(r + i, cf0 + y) = x;
                    }
                }
                r += 5;
            }
        }
        debug_assert_eq!(r, rd);
    }
}

/// `coef · d` for the five cone rows `coef = [[0, 0, −1], [1, 0, −m], [−1, 0, −m], [0, 1, −m],
/// [0, −1, −m]]` without the products by 0 and ±1 (the same sums up to the sign of zeros).
#[inline(always)]
fn cone_rows(m: f64, d: [f64; 3]) -> [f64; 5] {
    let t = -m * d[2];
    [-d[2], d[0] + t, -d[0] + t, d[1] + t, -d[1] + t]
}
