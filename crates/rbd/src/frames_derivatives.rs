//! Derivatives of frame velocities and accelerations w.r.t. q, v and a.
//!
//! Needs [`crate::compute_forward_kinematics_derivatives`] first. For a frame on joint i and a
//! supporting dof d, in the world (see `kinematics_derivatives`):
//! `∂ov/∂q_d = J_d × ov_i + ψ_d`, `∂oa/∂q_d = J_d × oa_i + φ_d + ψ_d × ov_i`,
//! `∂ov/∂v_d = J_d`, `∂oa/∂v_d = J̇_d + ψ_d + J_d × ov_i`, `∂oa/∂a_d = J_d`.
//! In `Local` the `J_d ×` terms cancel against the motion of the frame itself. In
//! `LocalWorldAligned` the derivative is the true derivative of the LWA quantity: it includes
//! the motion of the frame origin (`ω × ∂p`, `α × ∂p`). Pinocchio's LWA derivatives hold the
//! origin fixed instead; the golden test adds that term to its values.

use faer::MatMut;

use crate::data::Data;
use crate::frames::ReferenceFrame;
use crate::kinematics_derivatives::KinematicsDerivatives;
use crate::model::{FrameIndex, Model};
use crate::spatial::{Motion, SE3, Vec3};

/// Per supporting dof d: (∂v/∂q_d, ∂a/∂q_d, ∂v/∂v_d = ∂a/∂a_d, ∂a/∂v_d), expressed in `rf`.
#[inline(always)]
pub(crate) fn for_each_column(
    model: &Model,
    data: &Data,
    kd: &KinematicsDerivatives,
    frame: FrameIndex,
    rf: ReferenceFrame,
    mut sink: impl FnMut(usize, Motion, Motion, Motion, Motion),
) {
    let fr = &model.frames[frame];
    let i = fr.parent_joint;
    let omf = data.omi[i].compose(&fr.placement);
    let (ov, oa) = (kd.ov[i], kd.oa[i]);
    let lwa = SE3::new(crate::spatial::Mat3::IDENTITY, omf.trans);
    let jm = &model.joints[i];
    if i == 0 {
        return;
    }
    let mut d = jm.idx_v + jm.nv() - 1;
    loop {
        let (jd, psi) = (kd.j[d], kd.dvdq[d]);
        let a_v = kd.dj[d] + psi + jd.cross(&ov);
        match rf {
            ReferenceFrame::Local => {
                let vq = omf.act_inv_motion(&psi);
                let aq = omf.act_inv_motion(&(kd.dadq[d] + psi.cross(&ov)));
                sink(d, vq, aq, omf.act_inv_motion(&jd), omf.act_inv_motion(&a_v));
            }
            ReferenceFrame::World => {
                let vq = jd.cross(&ov) + psi;
                let aq = jd.cross(&oa) + kd.dadq[d] + psi.cross(&ov);
                sink(d, vq, aq, jd, a_v);
            }
            ReferenceFrame::LocalWorldAligned => {
                let jp = lwa.act_inv_motion(&jd);
                let mut vq = lwa.act_inv_motion(&(jd.cross(&ov) + psi));
                vq.lin += ov.ang.cross(jp.lin);
                let mut aq = lwa.act_inv_motion(&(jd.cross(&oa) + kd.dadq[d] + psi.cross(&ov)));
                aq.lin += oa.ang.cross(jp.lin);
                sink(d, vq, aq, jp, lwa.act_inv_motion(&a_v));
            }
        }
        d = model.parent_dof[d];
        if d == usize::MAX {
            break;
        }
    }
}

#[inline(always)]
fn put(out: &mut MatMut<'_, f64>, c: usize, m: &Motion) {
    for r in 0..3 {
        out[(r, c)] = m.lin.0[r];
        out[(r + 3, c)] = m.ang.0[r];
    }
}

/// `∂v/∂q` and `∂v/∂v` (6 × nv each) of the spatial velocity of `frame` in `rf`
/// (Pinocchio's `getFrameVelocityDerivatives`, with true LWA derivatives).
#[doc(alias = "getFrameVelocityDerivatives")]
pub fn frame_velocity_derivatives(
    model: &Model,
    data: &Data,
    kd: &KinematicsDerivatives,
    frame: FrameIndex,
    rf: ReferenceFrame,
    mut dv_dq: MatMut<'_, f64>,
    mut dv_dv: MatMut<'_, f64>,
) {
    assert_eq!(
        (dv_dq.nrows(), dv_dq.ncols(), dv_dv.nrows(), dv_dv.ncols()),
        (6, model.nv, 6, model.nv)
    );
    dv_dq.fill(0.0);
    dv_dv.fill(0.0);
    for_each_column(model, data, kd, frame, rf, |d, vq, _, j, _| {
        put(&mut dv_dq, d, &vq);
        put(&mut dv_dv, d, &j);
    });
}

/// `∂a/∂q`, `∂a/∂v`, `∂a/∂a` (6 × nv each) of the spatial acceleration of `frame` in `rf`
/// (Pinocchio's `getFrameAccelerationDerivatives`; its `dv_dq` output is
/// [`frame_velocity_derivatives`]).
#[doc(alias = "getFrameAccelerationDerivatives")]
#[allow(clippy::too_many_arguments)]
pub fn frame_acceleration_derivatives(
    model: &Model,
    data: &Data,
    kd: &KinematicsDerivatives,
    frame: FrameIndex,
    rf: ReferenceFrame,
    mut da_dq: MatMut<'_, f64>,
    mut da_dv: MatMut<'_, f64>,
    mut da_da: MatMut<'_, f64>,
) {
    let nv = model.nv;
    assert_eq!(
        (da_dq.nrows(), da_dq.ncols(), da_dv.ncols(), da_da.ncols()),
        (6, nv, nv, nv)
    );
    da_dq.fill(0.0);
    da_dv.fill(0.0);
    da_da.fill(0.0);
    for_each_column(model, data, kd, frame, rf, |d, _, aq, j, av| {
        put(&mut da_dq, d, &aq);
        put(&mut da_dv, d, &av);
        put(&mut da_da, d, &j);
    });
}

/// Derivatives (3 × nv each) of the classical acceleration of the frame origin,
/// `a_lin + ω × v_lin` in `rf` (`Local` or `LocalWorldAligned`), w.r.t. q, v and a.
/// `∂/∂a` is the linear rows of the frame Jacobian in `rf`.
#[allow(clippy::too_many_arguments)]
pub fn frame_classical_acceleration_derivatives(
    model: &Model,
    data: &Data,
    kd: &KinematicsDerivatives,
    frame: FrameIndex,
    rf: ReferenceFrame,
    mut dq: MatMut<'_, f64>,
    mut dv: MatMut<'_, f64>,
    mut da: MatMut<'_, f64>,
) {
    assert!(
        rf != ReferenceFrame::World,
        "the classical acceleration of a point needs Local or LocalWorldAligned"
    );
    let nv = model.nv;
    assert_eq!(
        (dq.nrows(), dq.ncols(), dv.ncols(), da.ncols()),
        (3, nv, nv, nv)
    );
    dq.fill(0.0);
    dv.fill(0.0);
    da.fill(0.0);
    let fr = &model.frames[frame];
    let omf = data.omi[fr.parent_joint].compose(&fr.placement);
    let ov = kd.ov[fr.parent_joint];
    let vel = match rf {
        ReferenceFrame::Local => omf.act_inv_motion(&ov),
        _ => SE3::new(crate::spatial::Mat3::IDENTITY, omf.trans).act_inv_motion(&ov),
    };
    for_each_column(model, data, kd, frame, rf, |d, vq, aq, j, av| {
        let cq: Vec3 = aq.lin + vq.ang.cross(vel.lin) + vel.ang.cross(vq.lin);
        let cv: Vec3 = av.lin + j.ang.cross(vel.lin) + vel.ang.cross(j.lin);
        for r in 0..3 {
            dq[(r, d)] = cq.0[r];
            dv[(r, d)] = cv.0[r];
            da[(r, d)] = j.lin.0[r];
        }
    });
}
