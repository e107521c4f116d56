//! Contact-consistent forward dynamics with 3D point contacts (paper eqs. 3 and 5):
//!
//! ```text
//! [ M  Jᵀ ] [  a ]   [ τ - h              ]
//! [ J  0  ] [ -f ] = [ -(J̇v + Kv Jv + Kp (p - p_ref)) ]
//! ```
//!
//! `J` stacks the linear rows of the contact frames' LOCAL_WORLD_ALIGNED Jacobians, `f` the 3D
//! contact forces in the same axes (the force the ground applies, so `M a = τ - h + Jᵀ f`), and
//! `J̇v` the LWA classical accelerations of the frame origins at `a = 0`. Solved with the
//! tree-sparse factorization `M = Lᵀ L` and a Cholesky factorization of the Schur complement
//! `J M⁻¹ Jᵀ`.

use crate::aba::DynamicsStatus;
use crate::check_sizes;
use crate::crba::crba_from_kinematics;
use crate::data::Data;
use crate::jacobian::{update_joint_jacobians, update_joint_jacobians_time_variation};
use crate::linalg;
use crate::model::{FrameIndex, Model};
use crate::spatial::{Motion, Vec3};

/// Baumgarte gains, shared with the derivative code (`C = a + Kv v + Kp (p - p_ref)`).
pub use crate::contact_dynamics_derivatives::Baumgarte;

/// Fills the contact Jacobian rows (LWA, linear) of `frames` into `data.contact.jc` and, if
/// `drift` is set, `data.contact.rhs[3k..3k+3] = J̇v` for each contact (needs
/// `compute_joint_jacobians_time_variation`).
pub(crate) fn contact_jacobians(
    model: &Model,
    data: &mut Data,
    frames: &[FrameIndex],
    v: &[f64],
    drift: bool,
) {
    let nv = model.nv;
    let cw = &mut data.contact;
    assert!(
        frames.len() <= cw.max_contacts,
        "more contacts than Data was built for"
    );
    cw.jc[..3 * frames.len() * nv]
        .iter_mut()
        .for_each(|x| *x = 0.0);
    for (k, &fid) in frames.iter().enumerate() {
        let fr = &model.frames[fid];
        let omf = data.omi[fr.parent_joint].compose(&fr.placement);
        let p = omf.trans;
        let ov = data.ov[fr.parent_joint];
        let pdot = ov.lin + ov.ang.cross(p);
        let mut jdv = Vec3::ZERO;
        let mut i = fr.parent_joint;
        while i > 0 {
            let jm = &model.joints[i];
            for d in jm.idx_v..jm.idx_v + jm.nv() {
                let c = &data.j[d];
                let lin = c.lin + c.ang.cross(p);
                for r in 0..3 {
                    cw.jc[(3 * k + r) * nv + d] = lin.0[r];
                }
                if drift {
                    let dc: &Motion = &data.dj[d];
                    jdv += (dc.lin + dc.ang.cross(p) + c.ang.cross(pdot)) * v[d];
                }
            }
            i = model.parents[i];
        }
        if drift {
            cw.rhs[3 * k..3 * k + 3].copy_from_slice(&jdv.0);
        }
    }
}

/// Solves the KKT system with `data.m`, `data.contact.jc` (m rows), `data.tmp_nv` = top
/// right-hand side (overwritten) and `data.contact.rhs[..m]` = bottom right-hand side.
/// Writes the primal part into `data.ddq` and the multipliers into `data.contact.lambda`.
pub(crate) fn solve_kkt(model: &Model, data: &mut Data, m: usize) -> DynamicsStatus {
    let nv = model.nv;
    linalg::copy_lower(&data.m, &mut data.m_chol);
    let par = &model.parent_dof;
    // Tree-sparse M = Lᵀ L: no fill-in across legs.
    if let Err(k) = linalg::ltl_in_place(&mut data.m_chol, nv, par, &mut data.m_diag_inv) {
        return DynamicsStatus::MassMatrixNotPositiveDefinite { dof: k };
    }
    let l = &data.m_chol;
    let di = &data.m_diag_inv;
    let cw = &mut data.contact;
    // a0 = M⁻¹ top.
    let a0 = &mut data.tmp_nv;
    linalg::ltl_solve(l, nv, par, di, a0);
    // Y = L⁻ᵀ Jᵀ, column-major nv × m, so that J M⁻¹ Jᵀ = Yᵀ Y.
    for r in 0..m {
        let y = &mut cw.y[r * nv..(r + 1) * nv];
        y.copy_from_slice(&cw.jc[r * nv..(r + 1) * nv]);
        linalg::ltl_solve_lt(l, nv, par, di, y);
    }
    // S = Yᵀ Y (lower), rhs -= J a0.
    for c in 0..m {
        for r in c..m {
            let (yr, yc) = (&cw.y[r * nv..(r + 1) * nv], &cw.y[c * nv..(c + 1) * nv]);
            cw.schur[c * m + r] = yr.iter().zip(yc).map(|(a, b)| a * b).sum();
        }
        let jr = &cw.jc[c * nv..(c + 1) * nv];
        cw.rhs[c] -= jr.iter().zip(a0.iter()).map(|(a, b)| a * b).sum::<f64>();
    }
    if let Err(r) = linalg::cholesky_in_place(&mut cw.schur[..m * m], m) {
        return DynamicsStatus::SchurNotPositiveDefinite { row: r };
    }
    cw.lambda[..m].copy_from_slice(&cw.rhs[..m]);
    linalg::cholesky_solve(&cw.schur[..m * m], m, &mut cw.lambda[..m]);
    // ddq = a0 + M⁻¹ Jᵀ λ.
    let x = &mut data.ddq;
    x.iter_mut().for_each(|v| *v = 0.0);
    for r in 0..m {
        let lam = cw.lambda[r];
        for (xi, ji) in x.iter_mut().zip(&cw.jc[r * nv..(r + 1) * nv]) {
            *xi += ji * lam;
        }
    }
    linalg::ltl_solve(l, nv, par, di, x);
    for (xi, ai) in x.iter_mut().zip(a0.iter()) {
        *xi += ai;
    }
    DynamicsStatus::Success
}

/// Contact dynamics for point contacts at `frames` (`p_ref[k]`: reference position of contact
/// k, world, for the Baumgarte position term). Accelerations go to `data.ddq`, contact forces
/// (3 per contact, LWA) to `data.contact.lambda[..3 nc]`.
///
/// Also fills kinematics, Jacobians (`data.j`, `data.dj`), `data.nle`, `data.m`, and
/// `data.contact.jc` (the stacked contact Jacobian).
#[doc(alias = "forwardDynamics")]
#[track_caller]
#[allow(clippy::too_many_arguments)]
pub fn contact_dynamics(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    v: &[f64],
    tau: &[f64],
    frames: &[FrameIndex],
    p_ref: &[Vec3],
    baumgarte: &Baumgarte,
) -> DynamicsStatus {
    check_sizes!(model, data, q => model.nq, v => model.nv, tau => model.nv);
    assert_eq!(
        frames.len(),
        p_ref.len(),
        "one reference position per contact"
    );
    // NLE's forward pass leaves omi and the local velocities: reuse them for J and J̇.
    crate::rnea::non_linear_effects(model, data, q, v);
    update_joint_jacobians(model, data);
    update_joint_jacobians_time_variation(model, data);
    data.m.fill(0.0);
    crba_from_kinematics(model, data);
    contact_jacobians(model, data, frames, v, true);
    let nv = model.nv;
    let m = 3 * frames.len();
    for (k, &fid) in frames.iter().enumerate() {
        let fr = &model.frames[fid];
        let p = data.omi[fr.parent_joint].act_point(fr.placement.trans);
        for r in 0..3 {
            let jrow = &data.contact.jc[(3 * k + r) * nv..(3 * k + r + 1) * nv];
            let jv: f64 = jrow.iter().zip(v).map(|(a, b)| a * b).sum();
            let b = data.contact.rhs[3 * k + r]
                + baumgarte.kv * jv
                + baumgarte.kp * (p.0[r] - p_ref[k].0[r]);
            data.contact.rhs[3 * k + r] = -b;
        }
    }
    for i in 0..nv {
        data.tmp_nv[i] = tau[i] - data.nle[i];
    }
    solve_kkt(model, data, m)
}
