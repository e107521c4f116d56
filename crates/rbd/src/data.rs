//! Preallocated per-user workspace (Pinocchio's `Data`).

use faer::Mat;

use crate::kinematics_derivatives::WorldInertia;
use crate::model::Model;
use crate::spatial::{Force, Mat6, Motion, SE3, Vec3};

/// Default number of point contacts the contact/impulse solvers are sized for.
pub const DEFAULT_MAX_CONTACTS: usize = 8;

/// Work buffers of the KKT solves of contact and impulse dynamics.
#[derive(Clone, Debug)]
pub struct ContactWork {
    /// Maximum number of 3D point contacts.
    pub max_contacts: usize,
    /// Stacked contact Jacobian, row-major `3nc × nv` (`jc[r * nv + c]`).
    pub jc: Vec<f64>,
    /// `L⁻¹ Jᵀ`, column-major `nv × 3nc`.
    pub y: Vec<f64>,
    /// Schur complement `J M⁻¹ Jᵀ` and its Cholesky factor, column-major `3nc × 3nc`.
    pub schur: Vec<f64>,
    /// Right-hand side of the contact rows.
    pub rhs: Vec<f64>,
    /// Contact forces (or impulses), 3 per contact, in the chosen reference frame.
    pub lambda: Vec<f64>,
    /// Scratch of size nv.
    pub tmp: Vec<f64>,
}

impl ContactWork {
    fn new(nv: usize, max_contacts: usize) -> Self {
        let m = 3 * max_contacts;
        ContactWork {
            max_contacts,
            jc: vec![0.0; m * nv],
            y: vec![0.0; m * nv],
            schur: vec![0.0; m * m],
            rhs: vec![0.0; m],
            lambda: vec![0.0; m],
            tmp: vec![0.0; nv],
        }
    }
}

/// All buffers the algorithms write. Built once by [`Data::new`]; no algorithm allocates.
///
/// Joint arrays have `njoints` entries (index 0 = universe), dof arrays `nv`, frame arrays
/// `nframes`. Local quantities are expressed in the joint frame.
#[derive(Clone, Debug)]
pub struct Data {
    /// `liMi`: placement of joint i in its parent joint (forward kinematics).
    pub limi: Vec<SE3>,
    /// `oMi`: placement of joint i in the world (forward kinematics).
    pub omi: Vec<SE3>,
    /// `oMf`: placement of each frame in the world ([`crate::update_frame_placements`]).
    pub omf: Vec<SE3>,
    /// Spatial velocity of each joint, local (forward kinematics with v, RNEA, ABA).
    pub v: Vec<Motion>,
    /// Spatial acceleration of each joint, local, without gravity (forward kinematics with a;
    /// also set by RNEA and ABA).
    pub a: Vec<Motion>,
    /// Acceleration including the gravity field (`a - gravity`, local): RNEA's `a_gf`.
    pub a_gf: Vec<Motion>,
    /// Spatial force transmitted by joint i to its subtree, local (RNEA).
    pub f: Vec<Force>,
    /// External forces per joint, local (filled from frame forces by the `*_frame_forces` variants).
    pub fext: Vec<Force>,
    /// Joint torques (RNEA).
    pub tau: Vec<f64>,
    /// Non-linear effects `C(q, v) v + g(q)`.
    pub nle: Vec<f64>,
    /// Generalized gravity `g(q)`.
    pub g: Vec<f64>,
    /// Joint accelerations (ABA, contact dynamics); joint velocity jumps (impulse dynamics).
    pub ddq: Vec<f64>,
    /// Joint space inertia matrix (CRBA), full symmetric.
    pub m: Mat<f64>,
    /// Inverse of the mass matrix ([`crate::compute_minverse`]).
    pub minv: Mat<f64>,
    /// Factor of `M`, column-major `nv × nv`: tree-sparse `Lᵀ L` after contact/impulse
    /// dynamics, dense lower Cholesky after [`crate::compute_minverse`].
    pub m_chol: Vec<f64>,
    /// Reciprocal pivots of the `Lᵀ L` factor.
    pub m_diag_inv: Vec<f64>,
    /// World Jacobian columns: `J[d] = oMi.act(S_d)` for each dof d ([`crate::compute_joint_jacobians`]).
    pub j: Vec<Motion>,
    /// Time derivative of `j` ([`crate::compute_joint_jacobians_time_variation`]).
    pub dj: Vec<Motion>,
    /// Spatial velocity of each joint in the world frame (`oMi.act(v[i])`).
    pub ov: Vec<Motion>,
    /// Composite rigid-body inertia of each subtree, world frame about the world origin (CRBA).
    pub oycrb: Vec<WorldInertia>,
    /// CRBA force columns `oYcrb[i] · J[d]`, one per dof, world frame.
    pub crba_f: Vec<Force>,
    /// Articulated-body inertias, local (ABA).
    pub yaba: Vec<Mat6>,
    /// Articulated bias forces, local (ABA).
    pub pa: Vec<Force>,
    /// ABA `U = Ia S` columns, one per dof, local.
    pub u: Vec<Force>,
    /// ABA `u = τ - Sᵀ pA`, one per dof.
    pub uu: Vec<f64>,
    /// ABA `D⁻¹ = (Sᵀ U)⁻¹`, row-major 6×6 per joint (1×1 joints use entry 0).
    pub dinv: Vec<[f64; 36]>,
    /// ABA velocity-product acceleration `c = v × vJ`, local.
    pub c: Vec<Motion>,
    /// Subtree centres of mass in the world frame; `com[0]` is the whole robot's.
    pub com: Vec<Vec3>,
    /// Subtree masses; `mass[0]` is the total mass.
    pub mass: Vec<f64>,
    /// Velocity of the centre of mass (world).
    pub vcom: Vec3,
    /// Acceleration of the centre of mass (world).
    pub acom: Vec3,
    /// Centre-of-mass Jacobian, 3×nv (world).
    pub jcom: Mat<f64>,
    /// Buffers of the contact and impulse KKT solves.
    pub contact: ContactWork,
    /// Scratch of size nv.
    pub tmp_nv: Vec<f64>,
    nq: usize,
    nv: usize,
    njoints: usize,
    nframes: usize,
}

impl Data {
    /// Allocates everything the algorithms need for `model`.
    pub fn new(model: &Model) -> Self {
        Self::with_max_contacts(model, DEFAULT_MAX_CONTACTS)
    }

    /// Like [`Data::new`], with room for `max_contacts` point contacts.
    pub fn with_max_contacts(model: &Model, max_contacts: usize) -> Self {
        let (nj, nv, nf) = (model.njoints, model.nv, model.nframes());
        Data {
            limi: vec![SE3::IDENTITY; nj],
            omi: vec![SE3::IDENTITY; nj],
            omf: vec![SE3::IDENTITY; nf],
            v: vec![Motion::ZERO; nj],
            a: vec![Motion::ZERO; nj],
            a_gf: vec![Motion::ZERO; nj],
            f: vec![Force::ZERO; nj],
            fext: vec![Force::ZERO; nj],
            tau: vec![0.0; nv],
            nle: vec![0.0; nv],
            g: vec![0.0; nv],
            ddq: vec![0.0; nv],
            m: Mat::zeros(nv, nv),
            minv: Mat::zeros(nv, nv),
            m_chol: vec![0.0; nv * nv],
            m_diag_inv: vec![0.0; nv],
            j: vec![Motion::ZERO; nv],
            dj: vec![Motion::ZERO; nv],
            ov: vec![Motion::ZERO; nj],
            oycrb: vec![WorldInertia::ZERO; nj],
            crba_f: vec![Force::ZERO; nv],
            yaba: vec![Mat6::ZERO; nj],
            pa: vec![Force::ZERO; nj],
            u: vec![Force::ZERO; nv],
            uu: vec![0.0; nv],
            dinv: vec![[0.0; 36]; nj],
            c: vec![Motion::ZERO; nj],
            com: vec![Vec3::ZERO; nj],
            mass: vec![0.0; nj],
            vcom: Vec3::ZERO,
            acom: Vec3::ZERO,
            jcom: Mat::zeros(3, nv),
            contact: ContactWork::new(nv, max_contacts),
            tmp_nv: vec![0.0; nv],
            nq: model.nq,
            nv,
            njoints: nj,
            nframes: nf,
        }
    }

    /// Whether this `Data` was built for a model of the same dimensions.
    pub fn is_compatible(&self, model: &Model) -> bool {
        self.nq == model.nq
            && self.nv == model.nv
            && self.njoints == model.njoints
            && self.nframes == model.nframes()
    }
}

/// Asserts the sizes of a model/data pair and of input vectors.
#[macro_export]
#[doc(hidden)]
macro_rules! check_sizes {
    ($model:expr, $data:expr $(, $v:expr => $n:expr)*) => {
        assert!($data.is_compatible($model), "data is not consistent with model");
        $(assert_eq!($v.len(), $n, concat!("wrong size of `", stringify!($v), "`"));)*
    };
}
