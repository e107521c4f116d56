//! Composite rigid-body algorithm: the joint-space inertia matrix `M(q)`.

use crate::check_sizes;
use crate::data::Data;
use crate::jacobian::update_joint_jacobians;
use crate::kinematics::forward_kinematics;
use crate::kinematics_derivatives::WorldInertia;
use crate::linalg;
use crate::model::{JointKind, Model};
use crate::spatial::{Inertia, Mat3, SE3};
use faer::Mat;

/// CRBA on already computed kinematics (`data.omi` and `data.j`). Fills `data.oycrb`,
/// `data.crba_f` and the full symmetric `data.m`.
pub fn crba_from_kinematics(model: &Model, data: &mut Data) {
    let n = model.njoints;
    for i in 1..n {
        data.oycrb[i] = world_inertia(&model.inertias[i], &data.omi[i]);
    }
    let nv = model.nv;
    let cs = data.m.col_stride();
    assert!(data.m.nrows() == nv && data.m.ncols() == nv && cs >= nv as isize);
    let cs = cs as usize;
    let mp = data.m.as_ptr_mut();
    for i in (1..n).rev() {
        let jm = &model.joints[i];
        let y = data.oycrb[i];
        for d in jm.idx_v..jm.idx_v + jm.nv() {
            // World-frame CRBA: M[e, d] = J[e]ᵀ (oYcrb[i] J[d]) for every dof e supporting i.
            let f = y.mul_motion(&data.j[d]);
            data.crba_f[d] = f;
            let mut k = i;
            while k > 0 {
                let jk = &model.joints[k];
                let e0 = jk.idx_v;
                if jk.kind == JointKind::FreeFlyer {
                    // Free-flyer columns are oMk·e_r: Jᵀ f = [Rᵀ f_lin; Rᵀ (f_ang - p × f_lin)].
                    let om = &data.omi[k];
                    let fl = om.rot.tr_mul_vec(f.lin);
                    let fa = om.rot.tr_mul_vec(f.ang - om.trans.cross(f.lin));
                    for r in 0..3 {
                        // SAFETY: e0 + 5 < nv, d < nv, nv × nv matrix with column stride cs.
                        unsafe {
                            *mp.add(e0 + r + d * cs) = fl.0[r];
                            *mp.add(d + (e0 + r) * cs) = fl.0[r];
                            *mp.add(e0 + 3 + r + d * cs) = fa.0[r];
                            *mp.add(d + (e0 + 3 + r) * cs) = fa.0[r];
                        }
                    }
                } else {
                    for e in e0..e0 + jk.nv() {
                        let x = data.j[e].dot(&f);
                        // SAFETY: e, d < nv and the matrix is nv × nv with column stride cs.
                        unsafe {
                            *mp.add(e + d * cs) = x;
                            *mp.add(d + e * cs) = x;
                        }
                    }
                }
                k = model.parents[k];
            }
        }
        let p = model.parents[i];
        if p > 0 {
            let mut yp = data.oycrb[p];
            yp.add_assign(&y);
            data.oycrb[p] = yp;
        }
    }
}

/// The body inertia `y` (joint frame) placed at `omi`, about the world origin. Exploits the
/// symmetry of `R I Rᵀ` (45 instead of 54 products).
#[inline(always)]
fn world_inertia(y: &Inertia, omi: &SE3) -> WorldInertia {
    let r = &omi.rot.0;
    let ic = &y.inertia.0;
    let mut t = [[0.0; 3]; 3];
    for a in 0..3 {
        for b in 0..3 {
            t[a][b] = r[a][0] * ic[0][b] + r[a][1] * ic[1][b] + r[a][2] * ic[2][b];
        }
    }
    let m = y.mass;
    let c = omi.act_point(y.com);
    let cc = c.dot(c);
    let mut io = Mat3::ZERO;
    for a in 0..3 {
        for b in a..3 {
            let x = t[a][0] * r[b][0] + t[a][1] * r[b][1] + t[a][2] * r[b][2] - m * c.0[a] * c.0[b];
            io.0[a][b] = x;
            io.0[b][a] = x;
        }
        io.0[a][a] += m * cc;
    }
    WorldInertia {
        mass: m,
        mc: c * m,
        io,
    }
}

/// Joint-space inertia matrix `M(q)`, full symmetric; returns `data.m`.
///
/// Also fills `limi, omi, j, oycrb, crba_f`. Entries of dofs on different branches are zero.
#[track_caller]
pub fn crba<'d>(model: &Model, data: &'d mut Data, q: &[f64]) -> &'d Mat<f64> {
    check_sizes!(model, data, q => model.nq);
    forward_kinematics(model, data, q);
    update_joint_jacobians(model, data);
    // Off-support entries are never written, so clear them once per call.
    data.m.fill(0.0);
    crba_from_kinematics(model, data);
    &data.m
}

/// Inverse of the mass matrix into `data.minv` (via CRBA and a Cholesky factorization).
/// Returns `Err(index)` if `M` is not positive definite at pivot `index`.
#[doc(alias = "computeMinverse")]
#[track_caller]
pub fn compute_minverse<'d>(
    model: &Model,
    data: &'d mut Data,
    q: &[f64],
) -> Result<&'d Mat<f64>, usize> {
    crba(model, data, q);
    let nv = model.nv;
    linalg::copy_lower(&data.m, &mut data.m_chol);
    linalg::cholesky_in_place(&mut data.m_chol, nv)?;
    for c in 0..nv {
        let x = &mut data.tmp_nv;
        x.iter_mut().for_each(|v| *v = 0.0);
        x[c] = 1.0;
        linalg::cholesky_solve(&data.m_chol, nv, x);
        for r in 0..nv {
            data.minv[(r, c)] = x[r];
        }
    }
    Ok(&data.minv)
}
