//! Derivative of the centre-of-mass velocity w.r.t. q.
//!
//! `v_com = (1/m) Σ m_i v_ci` with `v_ci` the velocity of body i's centre. Perturbing dof d
//! (joint k) gives `∂(m_i v_ci) = m_i (ω_d × v_ci + ψ_d,lin + ψ_d,ang × c_i)`, so with the subtree
//! sums of mass `M_k`, first moment `MC_k` and linear momentum `P_k`:
//! `∂v_com/∂q_d = (ω_d × P_k + M_k ψ_d,lin + ψ_d,ang × MC_k) / m`. (`∂com/∂q = ∂v_com/∂v = J_com`.)

use faer::MatMut;

use crate::data::Data;
use crate::kinematics_derivatives::{KinematicsDerivatives, WorldInertia};
use crate::model::Model;
use crate::spatial::Vec3;

/// Subtree sums used by [`center_of_mass_velocity_derivatives`].
#[derive(Clone, Debug)]
pub struct CenterOfMassDerivatives {
    mass: Vec<f64>,
    mc: Vec<Vec3>,
    p: Vec<Vec3>,
}

impl CenterOfMassDerivatives {
    pub fn new(model: &Model) -> Self {
        let n = model.njoints;
        CenterOfMassDerivatives {
            mass: vec![0.0; n],
            mc: vec![Vec3::ZERO; n],
            p: vec![Vec3::ZERO; n],
        }
    }
}

/// `∂v_com/∂q` (3 × nv) after [`crate::compute_forward_kinematics_derivatives`] (Pinocchio's
/// `getCenterOfMassVelocityDerivatives`).
#[doc(alias = "getCenterOfMassVelocityDerivatives")]
pub fn center_of_mass_velocity_derivatives(
    model: &Model,
    data: &Data,
    kd: &KinematicsDerivatives,
    work: &mut CenterOfMassDerivatives,
    mut out: MatMut<'_, f64>,
) {
    assert_eq!((out.nrows(), out.ncols()), (3, model.nv));
    out.fill(0.0);
    for i in 1..model.njoints {
        let y = WorldInertia::from_local(&model.inertias[i], &data.omi[i]);
        work.mass[i] = y.mass;
        work.mc[i] = y.mc;
        work.p[i] = y.mul_motion(&kd.ov[i]).lin;
    }
    let total: f64 = work.mass[1..].iter().sum();
    for i in (1..model.njoints).rev() {
        let jm = &model.joints[i];
        let (m, mc, p) = (work.mass[i], work.mc[i], work.p[i]);
        for k in 0..jm.nv() {
            let d = jm.idx_v + k;
            let (jd, psi) = (kd.j[d], kd.dvdq[d]);
            let col = (jd.ang.cross(p) + psi.lin * m + psi.ang.cross(mc)) * (1.0 / total);
            for r in 0..3 {
                out[(r, d)] = col.0[r];
            }
        }
        let pa = model.parents[i];
        if pa > 0 {
            work.mass[pa] += m;
            work.mc[pa] += mc;
            work.p[pa] += p;
        }
    }
}
