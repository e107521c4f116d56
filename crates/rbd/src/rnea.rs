//! Recursive Newton–Euler inverse dynamics, non-linear effects and generalized gravity.

use crate::check_sizes;
use crate::data::Data;
use crate::frames::ReferenceFrame;
use crate::kinematics::{Placements, joint_motion, joint_placements};
use crate::model::{FrameIndex, JointKind, JointModel, Model};
use crate::spatial::{Force, Motion, Vec3};

/// `Sᵀ f` written into the joint's slice of `out`.
#[inline(always)]
pub(crate) fn joint_torque(jm: &JointModel, f: &Force, out: &mut [f64]) {
    let o = &mut out[jm.idx_v..];
    match jm.kind {
        JointKind::FreeFlyer => o[..6].copy_from_slice(&f.to_array()),
        JointKind::Revolute(ax) | JointKind::RevoluteUnbounded(ax) => o[0] = ax.vec().dot(f.ang),
        JointKind::Prismatic(ax) => o[0] = ax.vec().dot(f.lin),
    }
}

/// Forward pass: placements (computed or read, as `placements` says), velocities,
/// accelerations with gravity and body forces.
#[inline(always)]
fn forward_pass<const VEL: bool, const ACC: bool>(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    v: &[f64],
    a: &[f64],
    placements: Placements,
) {
    let minus_g = -model.gravity;
    data.v[0] = Motion::ZERO;
    data.a_gf[0] = minus_g;
    for i in 1..model.njoints {
        let jm = &model.joints[i];
        let (limi, _) = joint_placements(model, data, q, i, placements);
        let p = model.parents[i];
        let mut agf = limi.act_inv_motion(&data.a_gf[p]);
        if ACC {
            agf += joint_motion(jm, a);
        }
        let y = &model.inertias[i];
        if VEL {
            let vj = joint_motion(jm, v);
            let vi = if p == 0 {
                vj
            } else {
                limi.act_inv_motion(&data.v[p]) + vj
            };
            if p != 0 {
                agf += vi.cross(&vj);
            }
            data.f[i] = y.mul_motion(&agf) + vi.cross_force(&y.mul_motion(&vi));
            data.v[i] = vi;
        } else {
            data.v[i] = Motion::ZERO;
            data.f[i] = y.mul_motion(&agf);
        }
        data.a_gf[i] = agf;
    }
}

/// Backward pass: joint torques into `out`, accumulating forces into the parents.
#[inline(always)]
fn backward_pass<const FEXT: bool>(model: &Model, data: &mut Data, which: Out) {
    for i in (1..model.njoints).rev() {
        if FEXT {
            let fe = data.fext[i];
            data.f[i] -= fe;
        }
        let fi = data.f[i];
        let jm = &model.joints[i];
        let out = match which {
            Out::Tau => &mut data.tau,
            Out::Nle => &mut data.nle,
            Out::G => &mut data.g,
        };
        joint_torque(jm, &fi, out);
        let p = model.parents[i];
        if p > 0 {
            let fp = data.limi[i].act_force(&fi);
            data.f[p] += fp;
        }
    }
}

#[derive(Clone, Copy)]
enum Out {
    Tau,
    Nle,
    G,
}

/// Inverse dynamics `τ = M(q) a + C(q, v) v + g(q)`; returns `data.tau`.
///
/// Also fills `limi, omi, v, a_gf, f`.
#[track_caller]
pub fn rnea<'d>(model: &Model, data: &'d mut Data, q: &[f64], v: &[f64], a: &[f64]) -> &'d [f64] {
    check_sizes!(model, data, q => model.nq, v => model.nv, a => model.nv);
    forward_pass::<true, true>(model, data, q, v, a, Placements::Compute);
    backward_pass::<false>(model, data, Out::Tau);
    &data.tau
}

/// RNEA with external forces `fext[i]` acting on joint i's body, local joint frame (Pinocchio's
/// `rnea(model, data, q, v, a, fext)`): `τ = ID(q, v, a) - Σ Jᵢᵀ fextᵢ`.
#[track_caller]
pub fn rnea_fext<'d>(
    model: &Model,
    data: &'d mut Data,
    q: &[f64],
    v: &[f64],
    a: &[f64],
    fext: &[Force],
) -> &'d [f64] {
    check_sizes!(model, data, q => model.nq, v => model.nv, a => model.nv, fext => model.njoints);
    data.fext.copy_from_slice(fext);
    forward_pass::<true, true>(model, data, q, v, a, Placements::Compute);
    backward_pass::<true>(model, data, Out::Tau);
    &data.tau
}

/// The joint-local spatial force of a 3D force `f` applied at the origin of `frame`, expressed in
/// `rf` (`Local` or `LocalWorldAligned`). Needs `data.omi` for `LocalWorldAligned`.
///
/// # Panics
/// If `rf` is `World` (a 3D point force has no world-origin meaning here).
#[inline]
pub fn frame_force_to_joint(
    model: &Model,
    data: &Data,
    frame: FrameIndex,
    f: Vec3,
    rf: ReferenceFrame,
) -> Force {
    let fr = &model.frames[frame];
    let fl = match rf {
        ReferenceFrame::Local => f,
        ReferenceFrame::LocalWorldAligned => {
            let r = data.omi[fr.parent_joint].rot;
            fr.placement.rot.tr_mul_vec(r.tr_mul_vec(f))
        }
        ReferenceFrame::World => panic!("point forces must be given in Local or LocalWorldAligned"),
    };
    fr.placement.act_force(&Force::new(fl, Vec3::ZERO))
}

/// Fills `data.fext` from 3D forces at frame origins (`forces[k]` at `frames[k]`, in `rf`).
fn fill_fext_from_frames(
    model: &Model,
    data: &mut Data,
    frames: &[FrameIndex],
    forces: &[Vec3],
    rf: ReferenceFrame,
) {
    for f in data.fext.iter_mut() {
        *f = Force::ZERO;
    }
    for (&fid, &f) in frames.iter().zip(forces) {
        let fj = frame_force_to_joint(model, data, fid, f, rf);
        data.fext[model.frames[fid].parent_joint] += fj;
    }
}

/// RNEA with 3D point forces at frame origins: `τ = ID(q, v, a) - Σ J_kᵀ f_k` with `J_k` the
/// linear rows of frame k's Jacobian in `rf` (`Local` or `LocalWorldAligned`). Returns `data.tau`.
#[track_caller]
#[allow(clippy::too_many_arguments)]
pub fn rnea_frame_forces<'d>(
    model: &Model,
    data: &'d mut Data,
    q: &[f64],
    v: &[f64],
    a: &[f64],
    frames: &[FrameIndex],
    forces: &[Vec3],
    rf: ReferenceFrame,
) -> &'d [f64] {
    rnea_frame_forces_with_placements(
        model,
        data,
        q,
        v,
        a,
        frames,
        forces,
        rf,
        Placements::Compute,
    )
}

/// [`rnea_frame_forces`], reading the placements at q from `data` if `placements` says
/// [`Placements::InData`] (the same results).
#[track_caller]
#[allow(clippy::too_many_arguments)]
pub fn rnea_frame_forces_with_placements<'d>(
    model: &Model,
    data: &'d mut Data,
    q: &[f64],
    v: &[f64],
    a: &[f64],
    frames: &[FrameIndex],
    forces: &[Vec3],
    rf: ReferenceFrame,
    placements: Placements,
) -> &'d [f64] {
    check_sizes!(model, data, q => model.nq, v => model.nv, a => model.nv);
    assert_eq!(frames.len(), forces.len(), "one force per frame");
    forward_pass::<true, true>(model, data, q, v, a, placements);
    fill_fext_from_frames(model, data, frames, forces, rf);
    backward_pass::<true>(model, data, Out::Tau);
    &data.tau
}

/// Non-linear effects `C(q, v) v + g(q)` = RNEA(q, v, 0); returns `data.nle`.
#[doc(alias = "nonLinearEffects")]
#[track_caller]
pub fn non_linear_effects<'d>(
    model: &Model,
    data: &'d mut Data,
    q: &[f64],
    v: &[f64],
) -> &'d [f64] {
    check_sizes!(model, data, q => model.nq, v => model.nv);
    forward_pass::<true, false>(model, data, q, v, &[], Placements::Compute);
    backward_pass::<false>(model, data, Out::Nle);
    &data.nle
}

/// Generalized gravity `g(q)` = RNEA(q, 0, 0); returns `data.g`.
#[doc(alias = "computeGeneralizedGravity")]
#[track_caller]
pub fn compute_generalized_gravity<'d>(model: &Model, data: &'d mut Data, q: &[f64]) -> &'d [f64] {
    check_sizes!(model, data, q => model.nq);
    forward_pass::<false, false>(model, data, q, &[], &[], Placements::Compute);
    backward_pass::<false>(model, data, Out::G);
    &data.g
}
