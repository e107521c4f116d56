//! Articulated-body algorithm: forward dynamics `ddq = M⁻¹ (τ - h)`.

use crate::check_sizes;
use crate::data::Data;
use crate::kinematics::joint_motion;
use crate::linalg;
use crate::model::{Axis, JointKind, Model};
use crate::spatial::{Force, Mat6, Motion};

/// Status of a dynamics solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[must_use]
pub enum DynamicsStatus {
    Success,
    /// An articulated inertia (ABA) or the mass matrix had a non-positive pivot at this dof.
    MassMatrixNotPositiveDefinite {
        dof: usize,
    },
    /// The contact Schur complement `J M⁻¹ Jᵀ` had a non-positive pivot at this row
    /// (redundant or degenerate contacts).
    SchurNotPositiveDefinite {
        row: usize,
    },
}

impl DynamicsStatus {
    pub fn is_success(&self) -> bool {
        *self == DynamicsStatus::Success
    }
}

#[inline(always)]
fn aba_impl<const FEXT: bool>(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    v: &[f64],
    tau: &[f64],
) -> DynamicsStatus {
    let n = model.njoints;
    data.v[0] = Motion::ZERO;
    // Pass 1: kinematics, bias accelerations and bias forces.
    for i in 1..n {
        let jm = &model.joints[i];
        let limi = jm.placed_transform(&model.joint_placements[i], q);
        let p = model.parents[i];
        data.omi[i] = if p == 0 {
            limi
        } else {
            data.omi[p].compose(&limi)
        };
        let vj = joint_motion(jm, v);
        let vi = if p == 0 {
            vj
        } else {
            limi.act_inv_motion(&data.v[p]) + vj
        };
        data.c[i] = if p == 0 { Motion::ZERO } else { vi.cross(&vj) };
        let y = &model.inertias[i];
        data.yaba[i] = y.to_mat6();
        let mut pa = vi.cross_force(&y.mul_motion(&vi));
        if FEXT {
            pa -= data.fext[i];
        }
        data.pa[i] = pa;
        data.v[i] = vi;
        data.limi[i] = limi;
    }
    // Pass 2: articulated inertias, leaves to root.
    for i in (1..n).rev() {
        let jm = &model.joints[i];
        let p = model.parents[i];
        let iv = jm.idx_v;
        match jm.kind {
            JointKind::FreeFlyer => {
                // S = 1: U = Ia, D = Ia, u = τ - pA.
                let pa = data.pa[i].to_array();
                for k in 0..6 {
                    data.uu[iv + k] = tau[iv + k] - pa[k];
                }
                if let Err(k) = linalg::inverse_spd6(&data.yaba[i].0, &mut data.dinv[i]) {
                    return DynamicsStatus::MassMatrixNotPositiveDefinite { dof: iv + k };
                }
                if p > 0 {
                    // Ia - U D⁻¹ Uᵀ = 0 and pA + U D⁻¹ u = τ: only the joint's own torque passes on.
                    let fp = data.limi[i].act_force(&Force::from_slice(&tau[iv..iv + 6]));
                    data.pa[p] += fp;
                }
            }
            _ => {
                let s = model.motion_subspace[iv];
                let ia = &data.yaba[i];
                // Aligned axes: U is a column of Ia (a 6-vector read instead of a 6×6 product).
                let u = match jm.kind {
                    JointKind::Revolute(Axis::X) | JointKind::RevoluteUnbounded(Axis::X) => {
                        col6(ia, 3)
                    }
                    JointKind::Revolute(Axis::Y) | JointKind::RevoluteUnbounded(Axis::Y) => {
                        col6(ia, 4)
                    }
                    JointKind::Revolute(Axis::Z) | JointKind::RevoluteUnbounded(Axis::Z) => {
                        col6(ia, 5)
                    }
                    JointKind::Prismatic(Axis::X) => col6(ia, 0),
                    JointKind::Prismatic(Axis::Y) => col6(ia, 1),
                    JointKind::Prismatic(Axis::Z) => col6(ia, 2),
                    _ => ia.mul_motion(&s),
                };
                let d = s.dot(&u);
                if !(d > 0.0) {
                    return DynamicsStatus::MassMatrixNotPositiveDefinite { dof: iv };
                }
                let dinv = 1.0 / d;
                let uu = tau[iv] - s.dot(&data.pa[i]);
                data.u[iv] = u;
                data.uu[iv] = uu;
                data.dinv[i][0] = dinv;
                if p > 0 {
                    let ua = u.to_array();
                    let mut ia_a = *ia;
                    for r in 0..6 {
                        let ur = ua[r] * dinv;
                        for c in 0..6 {
                            ia_a.0[r][c] -= ur * ua[c];
                        }
                    }
                    let pa_a = data.pa[i] + ia_a.mul_motion(&data.c[i]) + u.scale(uu * dinv);
                    let limi = data.limi[i];
                    let y = ia_a.se3_act_symmetric(&limi);
                    add6(&mut data.yaba[p], &y);
                    let fp = limi.act_force(&pa_a);
                    data.pa[p] += fp;
                }
            }
        }
    }
    // Pass 3: accelerations, root to leaves. a_gf[0] = -gravity.
    data.a_gf[0] = -model.gravity;
    for i in 1..n {
        let jm = &model.joints[i];
        let p = model.parents[i];
        let iv = jm.idx_v;
        let a0 = data.limi[i].act_inv_motion(&data.a_gf[p]) + data.c[i];
        match jm.kind {
            JointKind::FreeFlyer => {
                // ddq = Ia⁻¹ (u - Ia a0) = Ia⁻¹ u - a0.
                let mut x = [0.0; 6];
                x.copy_from_slice(&data.uu[iv..iv + 6]);
                let dinv = &data.dinv[i];
                let a0a = a0.to_array();
                let mut ddq = [0.0; 6];
                for r in 0..6 {
                    let mut s = 0.0;
                    for c in 0..6 {
                        s += dinv[r * 6 + c] * x[c];
                    }
                    ddq[r] = s - a0a[r];
                }
                data.ddq[iv..iv + 6].copy_from_slice(&ddq);
                data.a_gf[i] = a0 + Motion::from_slice(&ddq);
            }
            _ => {
                let ddq = data.dinv[i][0] * (data.uu[iv] - a0.dot(&data.u[iv]));
                data.ddq[iv] = ddq;
                data.a_gf[i] = a0 + model.motion_subspace[iv].scale(ddq);
            }
        }
    }
    DynamicsStatus::Success
}

#[inline(always)]
fn col6(a: &Mat6, c: usize) -> Force {
    let m = &a.0;
    Force::from_slice(&[m[0][c], m[1][c], m[2][c], m[3][c], m[4][c], m[5][c]])
}

#[inline(always)]
fn add6(a: &mut Mat6, b: &Mat6) {
    for r in 0..6 {
        for c in 0..6 {
            a.0[r][c] += b.0[r][c];
        }
    }
}

/// Forward dynamics by ABA; the result is in `data.ddq`.
///
/// Also fills `limi, omi, v, c, yaba, pa, u, uu, dinv` and `a_gf` (accelerations including
/// the gravity field, local).
#[track_caller]
pub fn aba(model: &Model, data: &mut Data, q: &[f64], v: &[f64], tau: &[f64]) -> DynamicsStatus {
    check_sizes!(model, data, q => model.nq, v => model.nv, tau => model.nv);
    aba_impl::<false>(model, data, q, v, tau)
}

/// ABA with external forces `fext[i]` on joint i's body, local joint frame.
#[track_caller]
pub fn aba_fext(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    v: &[f64],
    tau: &[f64],
    fext: &[Force],
) -> DynamicsStatus {
    check_sizes!(model, data, q => model.nq, v => model.nv, tau => model.nv, fext => model.njoints);
    data.fext.copy_from_slice(fext);
    aba_impl::<true>(model, data, q, v, tau)
}
