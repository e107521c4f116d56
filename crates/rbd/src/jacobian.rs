//! Joint and frame Jacobians and their time derivatives.
//!
//! Outputs are written into caller-provided faer views with 6 rows (`[lin; ang]`) or 3 rows
//! (linear part only) and `nv` columns. Columns outside the support of the joint are zeroed.

use faer::MatMut;

use crate::data::Data;
use crate::frames::ReferenceFrame;
use crate::kinematics::{forward_kinematics, forward_kinematics_vel};
use crate::kinematics_derivatives::world_column;
use crate::model::{FrameIndex, JointIndex, Model};
use crate::spatial::{Motion, SE3};

/// Fills `data.j` (world Jacobian columns) from `data.omi`.
pub fn update_joint_jacobians(model: &Model, data: &mut Data) {
    for i in 1..model.njoints {
        let jm = &model.joints[i];
        let omi = data.omi[i];
        for k in 0..jm.nv() {
            let d = jm.idx_v + k;
            data.j[d] = world_column(jm, &omi, k);
        }
    }
}

/// Forward kinematics and all world Jacobian columns `data.j`.
#[doc(alias = "computeJointJacobians")]
#[track_caller]
pub fn compute_joint_jacobians(model: &Model, data: &mut Data, q: &[f64]) {
    forward_kinematics(model, data, q);
    update_joint_jacobians(model, data);
}

/// Forward kinematics with v, `data.j`, `data.ov` and `data.dj` (time derivative of `data.j`).
#[doc(alias = "computeJointJacobiansTimeVariation")]
#[track_caller]
pub fn compute_joint_jacobians_time_variation(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    v: &[f64],
) {
    forward_kinematics_vel(model, data, q, v);
    update_joint_jacobians(model, data);
    update_joint_jacobians_time_variation(model, data);
}

/// Fills `data.ov` and `data.dj` from `data.omi`, `data.v` and `data.j` (after a forward
/// kinematics with v, or RNEA, and [`update_joint_jacobians`]).
pub fn update_joint_jacobians_time_variation(model: &Model, data: &mut Data) {
    data.ov[0] = Motion::ZERO;
    for i in 1..model.njoints {
        let jm = &model.joints[i];
        let ov = data.omi[i].act_motion(&data.v[i]);
        data.ov[i] = ov;
        for d in jm.idx_v..jm.idx_v + jm.nv() {
            data.dj[d] = ov.cross(&data.j[d]);
        }
    }
}

#[inline(always)]
fn write_col(out: &mut MatMut<'_, f64>, c: usize, m: &Motion) {
    if out.nrows() == 6 {
        for r in 0..3 {
            out[(r, c)] = m.lin.0[r];
            out[(r + 3, c)] = m.ang.0[r];
        }
    } else {
        for r in 0..3 {
            out[(r, c)] = m.lin.0[r];
        }
    }
}

#[track_caller]
fn check_out(model: &Model, out: &MatMut<'_, f64>) {
    assert!(
        out.nrows() == 6 || out.nrows() == 3,
        "Jacobian output must have 3 or 6 rows"
    );
    assert_eq!(
        out.ncols(),
        model.nv,
        "Jacobian output must have nv columns"
    );
}

/// Writes the Jacobian of a point rigidly attached to `joint` with world placement `omf`.
fn placed_jacobian(
    model: &Model,
    data: &Data,
    joint: JointIndex,
    omf: &SE3,
    rf: ReferenceFrame,
    out: &mut MatMut<'_, f64>,
) {
    check_out(model, out);
    out.fill(0.0);
    let mut i = joint;
    while i > 0 {
        let jm = &model.joints[i];
        for d in jm.idx_v..jm.idx_v + jm.nv() {
            let c = &data.j[d];
            let m = match rf {
                ReferenceFrame::World => *c,
                ReferenceFrame::Local => omf.act_inv_motion(c),
                ReferenceFrame::LocalWorldAligned => {
                    Motion::new(c.lin + c.ang.cross(omf.trans), c.ang)
                }
            };
            write_col(out, d, &m);
        }
        i = model.parents[i];
    }
}

/// Jacobian of joint `joint` in `rf` (needs [`compute_joint_jacobians`]).
#[doc(alias = "getJointJacobian")]
#[track_caller]
pub fn joint_jacobian(
    model: &Model,
    data: &Data,
    joint: JointIndex,
    rf: ReferenceFrame,
    mut out: MatMut<'_, f64>,
) {
    let omi = data.omi[joint];
    placed_jacobian(model, data, joint, &omi, rf, &mut out);
}

/// Jacobian of frame `frame` in `rf` (needs [`compute_joint_jacobians`]).
#[doc(alias = "getFrameJacobian")]
#[track_caller]
pub fn frame_jacobian(
    model: &Model,
    data: &Data,
    frame: FrameIndex,
    rf: ReferenceFrame,
    mut out: MatMut<'_, f64>,
) {
    let fr = &model.frames[frame];
    let omf = data.omi[fr.parent_joint].compose(&fr.placement);
    placed_jacobian(model, data, fr.parent_joint, &omf, rf, &mut out);
}

/// Forward kinematics, the Jacobian columns of the frame's support only, and the frame Jacobian.
/// Cheaper than [`compute_joint_jacobians`] for one frame; updates `data.omf[frame]`.
#[doc(alias = "computeFrameJacobian")]
#[track_caller]
pub fn compute_frame_jacobian(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    frame: FrameIndex,
    rf: ReferenceFrame,
    mut out: MatMut<'_, f64>,
) {
    forward_kinematics(model, data, q);
    let fr = &model.frames[frame];
    let mut i = fr.parent_joint;
    while i > 0 {
        let jm = &model.joints[i];
        for k in 0..jm.nv() {
            let d = jm.idx_v + k;
            data.j[d] = world_column(jm, &data.omi[i], k);
        }
        i = model.parents[i];
    }
    let omf = data.omi[fr.parent_joint].compose(&fr.placement);
    data.omf[frame] = omf;
    placed_jacobian(model, data, fr.parent_joint, &omf, rf, &mut out);
}

fn placed_jacobian_time_variation(
    model: &Model,
    data: &Data,
    joint: JointIndex,
    omf: &SE3,
    rf: ReferenceFrame,
    out: &mut MatMut<'_, f64>,
) {
    check_out(model, out);
    out.fill(0.0);
    let ov = data.ov[joint];
    // Velocity of the frame origin in the world.
    let pdot = ov.lin + ov.ang.cross(omf.trans);
    let mut i = joint;
    while i > 0 {
        let jm = &model.joints[i];
        for d in jm.idx_v..jm.idx_v + jm.nv() {
            let (c, dc) = (&data.j[d], &data.dj[d]);
            let m = match rf {
                ReferenceFrame::World => *dc,
                // d/dt (X_fo J) = X_fo (dJ - ov × J).
                ReferenceFrame::Local => omf.act_inv_motion(&(*dc - ov.cross(c))),
                // d/dt (J_lin + J_ang × p) = dJ_lin + dJ_ang × p + J_ang × ṗ.
                ReferenceFrame::LocalWorldAligned => {
                    Motion::new(dc.lin + dc.ang.cross(omf.trans) + c.ang.cross(pdot), dc.ang)
                }
            };
            write_col(out, d, &m);
        }
        i = model.parents[i];
    }
}

/// Time derivative of the frame Jacobian (needs [`compute_joint_jacobians_time_variation`]).
#[doc(alias = "getFrameJacobianTimeVariation")]
pub fn frame_jacobian_time_variation(
    model: &Model,
    data: &Data,
    frame: FrameIndex,
    rf: ReferenceFrame,
    mut out: MatMut<'_, f64>,
) {
    let fr = &model.frames[frame];
    let omf = data.omi[fr.parent_joint].compose(&fr.placement);
    placed_jacobian_time_variation(model, data, fr.parent_joint, &omf, rf, &mut out);
}

/// Time derivative of the joint Jacobian (needs [`compute_joint_jacobians_time_variation`]).
#[doc(alias = "getJointJacobianTimeVariation")]
pub fn joint_jacobian_time_variation(
    model: &Model,
    data: &Data,
    joint: JointIndex,
    rf: ReferenceFrame,
    mut out: MatMut<'_, f64>,
) {
    let omi = data.omi[joint];
    placed_jacobian_time_variation(model, data, joint, &omi, rf, &mut out);
}
