//! STO terms of the fast path: the switching-time derivatives of a grid
//! (h, its gradient, Qtt and the switching constraint's time terms), written
//! for [`StageModel::eval_fast`](super::StageModel::eval_fast).
//!
//! The switching constraint is P = p(q ⊕ ξ) − target with
//! ξ = (dt1 + dt2)·v + dt1·dt2·a, and dt1, dt2 both move with dt. Its time
//! terms come from the analytical Jacobian ∂p/∂ξ (no finite differences of
//! kinematics): ∂P/∂dt = ∂p/∂ξ·(2v + (dt1 + dt2)·a) exactly, and the second
//! order (Qtt and ∂²(ξᵀP)/∂z∂dt) as a central difference in dt of those
//! exact first derivatives, two Jacobian evaluations per iteration.

use super::fast::FastData;
use super::{StageData, StageLayout, StageModel, StageSolution};
use crate::contact::{ContactSequence, MAX_CONTACTS};
use crate::grid::GridInfo;
use crate::lq::LqGrid;
use crate::robot::RobotModel;

/// Step in dt of the central difference of the exact first time derivatives
/// (truncation ∝ step², round-off ∝ ε/step): at 1e-6 s the A1's terms agree
/// with fourth-order differences of P to ~1e-10 relative (`tests/sto_terms.rs`).
const DT_STEP: f64 = 1e-6;

impl<R: RobotModel> StageModel<R> {
    /// [`StageModel::sto_terms`] with the switching constraint's time terms
    /// from the Jacobian rows `analytic_jacobian` wrote into `dd.jac`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn sto_terms_fast(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        g: &GridInfo,
        _cs: &ContactSequence,
        s: &StageSolution,
        next: &StageSolution,
        cost: f64,
        lq: &mut LqGrid,
    ) {
        let nv = self.nv;
        let nk = g.n_grids_in_phase as f64;
        let mut h = self.sto_h_dynamics(dd, l, g, s, next, cost);
        let mut qtt = 0.0;
        if l.ns > 0 {
            let (dt1, dt2) = (g.dt, g.dt_next);
            // The v columns of the P rows are (dt1 + dt2)·∂p/∂ξ, so
            // ∂P/∂dt = row_v·(2v/(dt1 + dt2) + a).
            for r in 0..l.ns {
                let row_v = &dd.jac.row(l.row_p() + r)[nv..2 * nv];
                let pt: f64 = (row_v.iter().zip(&s.v).zip(&s.w))
                    .map(|((p, v), a)| p * (2.0 * v / (dt1 + dt2) + a))
                    .sum();
                h += s.xi[r] * pt;
                lq.sc.phit[r] = pt / nk;
            }
            let e = DT_STEP;
            let w = 1.0 / (2.0 * e);
            let pp = self.switch_time_terms(dd, l, s, dt1 + e, dt2 + e, w);
            let pm = self.switch_time_terms(dd, l, s, dt1 - e, dt2 - e, -w);
            for r in 0..l.ns {
                qtt += s.xi[r] * (pp[r] - pm[r]) * w;
            }
        }
        self.sto_condense(dd, l, s, nk, h, qtt, lq);
    }

    /// At the steps (dt1, dt2): returns ∂P/∂dt and adds `weight`·ξᵀ∂P/∂z to
    /// `dd.gdt` (P depends on the q, v and a columns only), with the same
    /// robot queries as the P rows of `analytic_jacobian`.
    fn switch_time_terms(
        &self,
        dd: &mut StageData<R::Data>,
        l: &StageLayout,
        s: &StageSolution,
        dt1: f64,
        dt2: f64,
        weight: f64,
    ) -> [f64; 3 * MAX_CONTACTS] {
        let nv = self.nv;
        let ny = l.ny;
        let rob = &self.robot;
        let FastData {
            jl,
            ja,
            dm,
            dm2,
            tv,
            qp,
            kin,
            j3,
            ..
        } = &mut *dd.fast;
        let acc = &s.w[..nv];
        for j in 0..nv {
            tv[j] = (dt1 + dt2) * s.v[j] + dt1 * dt2 * acc[j];
        }
        rob.integrate(&s.q, tv, qp);
        rob.contact_jacobians(&mut dd.robot, qp, l.switch_mask, jl, ja, kin);
        rob.d_integrate(&s.q, tv, false, dm);
        rob.d_integrate(&s.q, tv, true, dm2);
        // ∂ξ/∂dt, then its image in the tangent space at q ⊕ ξ (dm2·∂ξ/∂dt).
        for j in 0..nv {
            tv[j] = 2.0 * s.v[j] + (dt1 + dt2) * acc[j];
        }
        let mut pt = [0.0; 3 * MAX_CONTACTS];
        for k in 0..nv {
            let dk = &dm2[k * nv..(k + 1) * nv];
            let tk: f64 = dk.iter().zip(&tv[..nv]).map(|(a, b)| a * b).sum();
            for r in 0..l.ns {
                pt[r] += jl[r * nv + k] * tk;
            }
        }
        // ξᵀ J_lin (the multiplier-weighted rows), then through dm and dm2.
        let xj = &mut j3[..nv];
        xj.fill(0.0);
        for r in 0..l.ns {
            let x = s.xi[r];
            for k in 0..nv {
                xj[k] += x * jl[r * nv + k];
            }
        }
        let (sv, sa) = (weight * (dt1 + dt2), weight * dt1 * dt2);
        for k in 0..nv {
            let x = xj[k];
            if x == 0.0 {
                continue;
            }
            let (rq, rb) = (&dm[k * nv..(k + 1) * nv], &dm2[k * nv..(k + 1) * nv]);
            for j in 0..nv {
                dd.gdt[j] += weight * x * rq[j];
                dd.gdt[nv + j] += sv * x * rb[j];
                dd.gdt[ny + j] += sa * x * rb[j];
            }
        }
        pt
    }
}
