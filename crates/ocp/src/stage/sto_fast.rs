//! STO terms of the fast path: the switching-time derivatives of a grid
//! (h, its gradient, Qtt and the switching constraint's time terms), written
//! for [`StageModel::eval_fast`](super::StageModel::eval_fast).

use super::{StageData, StageLayout, StageModel, StageSolution};
use crate::contact::{ContactSequence, MAX_CONTACTS};
use crate::grid::GridInfo;
use crate::lq::LqGrid;
use crate::robot::RobotModel;

impl<R: RobotModel> StageModel<R> {
    /// [`StageModel::sto_terms`] with the switching-constraint rows evaluated
    /// alone ([`Self::p_rows_fast`]: the same arithmetic as in
    /// [`StageModel::residuals`], so the same values) instead of the whole
    /// residual stack, and without the columns P does not depend on.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn sto_terms_fast(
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
        let nv = self.nv;
        let (nz, ny) = (l.nz, l.ny);
        let nk = g.n_grids_in_phase as f64;
        let ln = &next.lam;
        // ∂c/∂dt = [v; a] (untransformed), so λ'ᵀ[v; a] and its z-gradient.
        let mut h = cost / g.dt;
        for j in 0..nv {
            h += ln[j] * s.v[j] + ln[nv + j] * s.w[j];
            dd.gdt[nv + j] += ln[j];
            dd.gdt[ny + j] += ln[nv + j];
        }
        let mut qtt = 0.0;
        if l.ns > 0 {
            let nxt = Some((&next.q[..], &next.v[..]));
            let e = 1e-5;
            let mut pt = [0.0; 3 * MAX_CONTACTS];
            let p0 = self.p_rows_fast(dd, l, g, cs, s, nxt, usize::MAX, 0.0, 0.0);
            let pp = self.p_rows_fast(dd, l, g, cs, s, nxt, usize::MAX, 0.0, e);
            let pm = self.p_rows_fast(dd, l, g, cs, s, nxt, usize::MAX, 0.0, -e);
            let e2 = 1e-4;
            let pp2 = self.p_rows_fast(dd, l, g, cs, s, nxt, usize::MAX, 0.0, e2);
            let pm2 = self.p_rows_fast(dd, l, g, cs, s, nxt, usize::MAX, 0.0, -e2);
            for r in 0..l.ns {
                pt[r] = (pp[r] - pm[r]) / (2.0 * e);
                h += s.xi[r] * pt[r];
                qtt += s.xi[r] * (pp2[r] - 2.0 * p0[r] + pm2[r]) / (e2 * e2);
                lq.sc.phit[r] = pt[r] / nk;
            }
            // z-gradient of ξᵀ∂P/∂dt.
            let hz = self.fd_step.max(1e-6);
            for k in 0..nz {
                // P depends on (q, v, a) only: the u and f columns add exact zeros there.
                if (2 * nv..ny).contains(&k) || k >= ny + nv {
                    continue;
                }
                let mut acc = 0.0;
                for (sz, sgn) in [(hz, 1.0), (-hz, -1.0)] {
                    let a = self.p_rows_fast(dd, l, g, cs, s, nxt, k, sz, e);
                    let b = self.p_rows_fast(dd, l, g, cs, s, nxt, k, sz, -e);
                    for r in 0..l.ns {
                        acc += sgn * s.xi[r] * (a[r] - b[r]) / (2.0 * e);
                    }
                }
                dd.gdt[k] += acc / (2.0 * hz);
            }
        }
        self.sto_condense(dd, l, s, nk, h, qtt, lq);
    }

    /// The switching-constraint rows of [`StageModel::residuals`] alone, at z
    /// (+ `hz`·e_k) with dt and dt_next shifted by `edt`.
    #[allow(clippy::too_many_arguments)]
    fn p_rows_fast(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        g: &GridInfo,
        cs: &ContactSequence,
        s: &StageSolution,
        _next: Option<(&[f64], &[f64])>,
        k: usize,
        hz: f64,
        edt: f64,
    ) -> [f64; 3 * MAX_CONTACTS] {
        let nv = self.nv;
        let e = g.switching.expect("grid with a switching constraint");
        self.perturb(dd, l, s, k, hz);
        let (dt1, dt2) = (g.dt + edt, g.dt_next + edt);
        let acc = &dd.pw[..nv.min(l.nw)];
        for j in 0..nv {
            dd.tmp_v[j] = (dt1 + dt2) * dd.pv[j] + dt1 * dt2 * acc[j];
        }
        self.robot.integrate(&dd.pq, &dd.tmp_v, &mut dd.tmp_q);
        self.robot
            .contact_placements(&mut dd.robot, &dd.tmp_q, l.switch_mask, &mut dd.kin);
        let mut out = [0.0; 3 * MAX_CONTACTS];
        for (i, c) in l.switch_mask.iter().enumerate() {
            let target = cs.touchdown_position(e, c);
            for a in 0..3 {
                out[3 * i + a] = dd.kin[c].position[a] - target[a];
            }
        }
        out
    }
}
