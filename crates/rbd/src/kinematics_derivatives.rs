//! Forward-kinematics derivatives in the world frame (Carpentier & Mansard, RSS 2018), and the
//! world-frame helpers shared by the other `*_derivatives` files.
//!
//! Tangent convention: a derivative w.r.t. q is w.r.t. δ in `q ⊕ δ`. Perturbing the dof d of
//! joint k moves the whole subtree of k by the world twist `J_d` (the world Jacobian column), so
//! every world quantity attached to that subtree changes by `J_d ×` (motions) or `J_d ×*`
//! (forces); the derivatives below are those terms plus the parts that are not attached (the
//! parent's velocity and acceleration). With `λ` the parent of k:
//!
//! - `ψ_d = ov_λ × J_d` (`dvdq`), `∂ov_i/∂q_d = J_d × ov_i + ψ_d`,
//! - `φ_d = ov_λ × ψ_d + oa_λ × J_d` (`dadq`),
//!   `∂oa_i/∂q_d = J_d × oa_i + φ_d + ψ_d × ov_i`,
//! - `J̇_d = ov_k × J_d`, `∂oa_i/∂v_d = J̇_d + ψ_d + J_d × ov_i`.

use crate::check_sizes;
use crate::data::Data;
use crate::frames::ReferenceFrame;
use crate::kinematics::{Placements, joint_placements};
use crate::model::{Axis, JointKind, JointModel, Model};
use crate::spatial::{Force, Inertia, Mat3, Motion, SE3, Vec3};

/// A spatial inertia expressed in the world frame about the world origin, stored so that
/// subtree sums are plain sums: mass, first moment `m c` and rotational inertia about the origin.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WorldInertia {
    pub mass: f64,
    pub mc: Vec3,
    pub io: Mat3,
}

impl WorldInertia {
    pub const ZERO: WorldInertia = WorldInertia {
        mass: 0.0,
        mc: Vec3::ZERO,
        io: Mat3::ZERO,
    };

    /// The body inertia `y` (expressed in its joint frame) placed at `omi`.
    #[inline(always)]
    pub fn from_local(y: &Inertia, omi: &SE3) -> WorldInertia {
        let c = omi.act_point(y.com);
        let r = &omi.rot;
        let ic = *r * y.inertia * r.transpose();
        let m = y.mass;
        // I_o = I_c − m [c]² = I_c + m (|c|² 1 − c cᵀ).
        let cc = c.dot(c);
        let mut io = ic;
        for a in 0..3 {
            for b in 0..3 {
                io.0[a][b] -= m * c.0[a] * c.0[b];
            }
            io.0[a][a] += m * cc;
        }
        WorldInertia {
            mass: m,
            mc: c * m,
            io,
        }
    }

    /// `Y x` (spatial momentum of the motion `x`).
    #[inline(always)]
    pub fn mul_motion(&self, x: &Motion) -> Force {
        Force {
            lin: x.lin * self.mass - self.mc.cross(x.ang),
            ang: self.mc.cross(x.lin) + self.io * x.ang,
        }
    }

    #[inline(always)]
    pub fn add_assign(&mut self, o: &WorldInertia) {
        self.mass += o.mass;
        self.mc += o.mc;
        self.io += o.io;
    }
}

/// `Σ_i x_i f_i` over the entries of a 6-vector pair: the pairing `motion · force`.
#[inline(always)]
pub(crate) fn dot(m: &Motion, f: &Force) -> f64 {
    m.lin.dot(f.lin) + m.ang.dot(f.ang)
}

/// World Jacobian column of dof `k` of joint `jm` placed at `omi`.
#[inline(always)]
pub(crate) fn world_column(jm: &JointModel, omi: &SE3, k: usize) -> Motion {
    match jm.kind {
        JointKind::FreeFlyer => {
            // oMi · e_k: the columns of the action matrix.
            let r = &omi.rot;
            if k < 3 {
                Motion::new(r.col(k), Vec3::ZERO)
            } else {
                let w = r.col(k - 3);
                Motion::new(omi.trans.cross(w), w)
            }
        }
        JointKind::Revolute(ax) | JointKind::RevoluteUnbounded(ax) => {
            // R e_i is column i (the product's other terms are zeros).
            let w = match ax {
                Axis::X => omi.rot.col(0),
                Axis::Y => omi.rot.col(1),
                Axis::Z => omi.rot.col(2),
                Axis::Unaligned(u) => omi.rot * u,
            };
            Motion::new(omi.trans.cross(w), w)
        }
        JointKind::Prismatic(ax) => Motion::new(omi.rot * ax.vec(), Vec3::ZERO),
    }
}

/// World-frame kinematics and their q-derivative columns (Pinocchio's
/// `computeForwardKinematicsDerivatives` workspace). Sized once by [`KinematicsDerivatives::new`].
#[derive(Clone, Debug)]
pub struct KinematicsDerivatives {
    /// World spatial velocity of each joint.
    pub ov: Vec<Motion>,
    /// World spatial acceleration of each joint (without gravity).
    pub oa: Vec<Motion>,
    /// World Jacobian column of each dof.
    pub j: Vec<Motion>,
    /// `J̇_d = ov_k × J_d`.
    pub dj: Vec<Motion>,
    /// `ψ_d = ov_λ × J_d`.
    pub dvdq: Vec<Motion>,
    /// `φ_d = ov_λ × ψ_d + oa_λ × J_d`.
    pub dadq: Vec<Motion>,
}

impl KinematicsDerivatives {
    pub fn new(model: &Model) -> Self {
        let (nj, nv) = (model.njoints, model.nv);
        KinematicsDerivatives {
            ov: vec![Motion::ZERO; nj],
            oa: vec![Motion::ZERO; nj],
            j: vec![Motion::ZERO; nv],
            dj: vec![Motion::ZERO; nv],
            dvdq: vec![Motion::ZERO; nv],
            dadq: vec![Motion::ZERO; nv],
        }
    }
}

impl KinematicsDerivatives {
    /// Spatial velocity at the origin of a frame placed at `omf` on `joint` (axes of `rf`:
    /// `Local` or `LocalWorldAligned`) and the classical linear acceleration of that origin,
    /// from [`Self::ov`], [`Self::oa`]. The one definition of these values for the contact
    /// residuals and the contact kinematics built on this pass.
    #[inline(always)]
    pub fn frame_velocity_classical_acceleration(
        &self,
        joint: usize,
        omf: &SE3,
        rf: ReferenceFrame,
    ) -> (Motion, Vec3) {
        let (ov, oa) = (self.ov[joint], self.oa[joint]);
        let (vel, acc) = match rf {
            ReferenceFrame::Local => (omf.act_inv_motion(&ov), omf.act_inv_motion(&oa)),
            _ => {
                let origin = SE3::new(Mat3::IDENTITY, omf.trans);
                (origin.act_inv_motion(&ov), origin.act_inv_motion(&oa))
            }
        };
        (vel, acc.lin + vel.ang.cross(vel.lin))
    }
}

/// Forward kinematics with (q, v, a) plus the world columns needed by the kinematic
/// derivatives. Also fills `data.limi, omi, v, a` (local, as [`crate::forward_kinematics_acc`]).
#[doc(alias = "computeForwardKinematicsDerivatives")]
#[track_caller]
pub fn compute_forward_kinematics_derivatives(
    model: &Model,
    data: &mut Data,
    kd: &mut KinematicsDerivatives,
    q: &[f64],
    v: &[f64],
    a: &[f64],
) {
    kinematics_derivatives_pass(model, data, kd, q, v, a, Placements::Compute, true);
}

/// The world-frame part of [`compute_forward_kinematics_derivatives`] (`kd` only, `data.v, a`
/// untouched), with the placements computed or read from `data` as `placements` says.
#[track_caller]
pub fn compute_world_kinematics_derivatives(
    model: &Model,
    data: &mut Data,
    kd: &mut KinematicsDerivatives,
    q: &[f64],
    v: &[f64],
    a: &[f64],
    placements: Placements,
) {
    kinematics_derivatives_pass(model, data, kd, q, v, a, placements, false);
}

#[inline(always)]
#[track_caller]
#[allow(clippy::too_many_arguments)]
fn kinematics_derivatives_pass(
    model: &Model,
    data: &mut Data,
    kd: &mut KinematicsDerivatives,
    q: &[f64],
    v: &[f64],
    a: &[f64],
    placements: Placements,
    local: bool,
) {
    check_sizes!(model, data, q => model.nq, v => model.nv, a => model.nv);
    assert_eq!(
        kd.j.len(),
        model.nv,
        "KinematicsDerivatives built for another model"
    );
    kd.ov[0] = Motion::ZERO;
    kd.oa[0] = Motion::ZERO;
    if local {
        data.v[0] = Motion::ZERO;
        data.a[0] = Motion::ZERO;
    }
    for i in 1..model.njoints {
        let jm = &model.joints[i];
        let p = model.parents[i];
        let (_, omi) = joint_placements(model, data, q, i, placements);
        let (ovp, oap) = (kd.ov[p], kd.oa[p]);
        let mut ov = ovp;
        let mut oa = oap;
        let iv = jm.idx_v;
        for k in 0..jm.nv() {
            let jc = world_column(jm, &omi, k);
            kd.j[iv + k] = jc;
            ov += jc.scale(v[iv + k]);
            oa += jc.scale(a[iv + k]);
        }
        for k in 0..jm.nv() {
            let d = iv + k;
            let jc = kd.j[d];
            let psi = ovp.cross(&jc);
            kd.dvdq[d] = psi;
            kd.dadq[d] = ovp.cross(&psi) + oap.cross(&jc);
            let dj = ov.cross(&jc);
            kd.dj[d] = dj;
            oa += dj.scale(v[d]);
        }
        kd.ov[i] = ov;
        kd.oa[i] = oa;
        if local {
            data.v[i] = omi.act_inv_motion(&ov);
            data.a[i] = omi.act_inv_motion(&oa);
        }
    }
}
