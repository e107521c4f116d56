//! Forward kinematics: placements, velocities and accelerations of every joint.

use crate::check_sizes;
use crate::data::Data;
use crate::model::{JointKind, JointModel, Model};
use crate::spatial::{Motion, SE3, Vec3};

/// `S · x` for the joint's slice of a tangent vector `x` (joint velocity or acceleration).
#[inline(always)]
pub(crate) fn joint_motion(jm: &JointModel, x: &[f64]) -> Motion {
    let xv = &x[jm.idx_v..];
    match jm.kind {
        JointKind::FreeFlyer => Motion::from_slice(&xv[0..6]),
        JointKind::Revolute(ax) | JointKind::RevoluteUnbounded(ax) => {
            Motion::new(Vec3::ZERO, ax.vec() * xv[0])
        }
        JointKind::Prismatic(ax) => Motion::new(ax.vec() * xv[0], Vec3::ZERO),
    }
}

/// Placements `liMi`, `oMi` of every joint.
///
/// # Panics
/// On size mismatch of `q` or `data`.
#[doc(alias = "forwardKinematics")]
#[track_caller]
pub fn forward_kinematics(model: &Model, data: &mut Data, q: &[f64]) {
    check_sizes!(model, data, q => model.nq);
    for i in 1..model.njoints {
        joint_placements(model, data, q, i, Placements::Compute);
    }
}

/// Placements and local spatial velocities `v[i]`.
#[doc(alias = "forwardKinematics")]
#[track_caller]
pub fn forward_kinematics_vel(model: &Model, data: &mut Data, q: &[f64], v: &[f64]) {
    check_sizes!(model, data, q => model.nq, v => model.nv);
    data.v[0] = Motion::ZERO;
    for i in 1..model.njoints {
        let jm = &model.joints[i];
        let (limi, _) = joint_placements(model, data, q, i, Placements::Compute);
        let p = model.parents[i];
        let vj = joint_motion(jm, v);
        data.v[i] = if p == 0 {
            vj
        } else {
            limi.act_inv_motion(&data.v[p]) + vj
        };
    }
}

/// Whether a pass computes the joint placements `data.limi, omi` from q or reads them from
/// `data`, where an earlier pass at the same q left them (the same values: every pass composes
/// them with the same arithmetic).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Placements {
    Compute,
    InData,
}

/// Joint i's placements `(liMi, oMi)`: computed from q into `data` (the parent's `oMi` must be
/// there already), or read from `data`.
#[inline(always)]
pub(crate) fn joint_placements(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    i: usize,
    placements: Placements,
) -> (SE3, SE3) {
    if placements == Placements::InData {
        return (data.limi[i], data.omi[i]);
    }
    let limi = model.joints[i].placed_transform(&model.joint_placements[i], q);
    let p = model.parents[i];
    let omi = if p == 0 {
        limi
    } else {
        data.omi[p].compose(&limi)
    };
    data.limi[i] = limi;
    data.omi[i] = omi;
    (limi, omi)
}

/// Placements, local spatial velocities `v[i]` and accelerations `a[i]` (without gravity).
#[doc(alias = "forwardKinematics")]
#[track_caller]
pub fn forward_kinematics_acc(model: &Model, data: &mut Data, q: &[f64], v: &[f64], a: &[f64]) {
    check_sizes!(model, data, q => model.nq, v => model.nv, a => model.nv);
    velocities_accelerations(model, data, q, v, a, Placements::Compute);
}

/// [`forward_kinematics_acc`] with the placements at q already in `data` (e.g. after RNEA at
/// the same q): velocities and accelerations only, the same values.
#[track_caller]
pub fn forward_kinematics_acc_from_placements(
    model: &Model,
    data: &mut Data,
    v: &[f64],
    a: &[f64],
) {
    check_sizes!(model, data, v => model.nv, a => model.nv);
    velocities_accelerations(model, data, &[], v, a, Placements::InData);
}

#[inline(always)]
fn velocities_accelerations(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    v: &[f64],
    a: &[f64],
    placements: Placements,
) {
    data.v[0] = Motion::ZERO;
    data.a[0] = Motion::ZERO;
    for i in 1..model.njoints {
        let jm = &model.joints[i];
        let p = model.parents[i];
        let (limi, _) = joint_placements(model, data, q, i, placements);
        let vj = joint_motion(jm, v);
        let aj = joint_motion(jm, a);
        if p == 0 {
            data.v[i] = vj;
            data.a[i] = aj;
        } else {
            let vi = limi.act_inv_motion(&data.v[p]) + vj;
            data.a[i] = limi.act_inv_motion(&data.a[p]) + aj + vi.cross(&vj);
            data.v[i] = vi;
        }
    }
}
