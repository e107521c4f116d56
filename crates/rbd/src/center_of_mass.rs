//! Centre of mass: position, velocity, acceleration and Jacobian.
//!
//! As in Pinocchio, bodies welded to the universe (joint 0, fixed base) do not count.

use faer::Mat;

use crate::check_sizes;
use crate::data::Data;
use crate::jacobian::update_joint_jacobians;
use crate::kinematics::{forward_kinematics, forward_kinematics_acc, forward_kinematics_vel};
use crate::model::Model;
use crate::spatial::Vec3;

/// Subtree masses and centres of mass from `data.omi`; optionally velocity and acceleration.
fn accumulate(model: &Model, data: &mut Data, level: u8) {
    let n = model.njoints;
    data.mass[0] = 0.0;
    data.com[0] = Vec3::ZERO;
    let (mut vsum, mut asum) = (Vec3::ZERO, Vec3::ZERO);
    for i in 1..n {
        let y = &model.inertias[i];
        let omi = &data.omi[i];
        data.mass[i] = y.mass;
        data.com[i] = omi.act_point(y.com) * y.mass;
        if level >= 1 {
            let v = &data.v[i];
            let vc = v.lin + v.ang.cross(y.com);
            vsum += (omi.rot * vc) * y.mass;
            if level >= 2 {
                let a = &data.a[i];
                let ac = a.lin + a.ang.cross(y.com) + v.ang.cross(vc);
                asum += (omi.rot * ac) * y.mass;
            }
        }
    }
    for i in (1..n).rev() {
        let p = model.parents[i];
        let (m, c) = (data.mass[i], data.com[i]);
        data.mass[p] += m;
        data.com[p] += c;
        data.com[i] = if m > 0.0 {
            c * (1.0 / m)
        } else {
            data.omi[i].trans
        };
    }
    let m0 = data.mass[0];
    data.com[0] = data.com[0] * (1.0 / m0);
    data.vcom = vsum * (1.0 / m0);
    data.acom = asum * (1.0 / m0);
}

/// Centre of mass (world); fills `data.com`, `data.mass` (per subtree; index 0 = whole robot).
#[doc(alias = "centerOfMass")]
#[track_caller]
pub fn center_of_mass(model: &Model, data: &mut Data, q: &[f64]) -> Vec3 {
    check_sizes!(model, data, q => model.nq);
    forward_kinematics(model, data, q);
    accumulate(model, data, 0);
    data.com[0]
}

/// Centre of mass and its velocity `data.vcom` (world).
#[doc(alias = "centerOfMass")]
#[track_caller]
pub fn center_of_mass_vel(model: &Model, data: &mut Data, q: &[f64], v: &[f64]) -> (Vec3, Vec3) {
    forward_kinematics_vel(model, data, q, v);
    accumulate(model, data, 1);
    (data.com[0], data.vcom)
}

/// Centre of mass, its velocity and acceleration `data.acom` (world).
#[doc(alias = "centerOfMass")]
#[track_caller]
pub fn center_of_mass_acc(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    v: &[f64],
    a: &[f64],
) -> (Vec3, Vec3, Vec3) {
    forward_kinematics_acc(model, data, q, v, a);
    accumulate(model, data, 2);
    (data.com[0], data.vcom, data.acom)
}

/// Jacobian of the centre of mass (3×nv, world) into `data.jcom`; also fills `data.com`,
/// `data.mass` and `data.j`.
#[doc(alias = "jacobianCenterOfMass")]
#[track_caller]
pub fn jacobian_center_of_mass<'d>(model: &Model, data: &'d mut Data, q: &[f64]) -> &'d Mat<f64> {
    center_of_mass(model, data, q);
    update_joint_jacobians(model, data);
    let m0 = data.mass[0];
    for i in 1..model.njoints {
        let jm = &model.joints[i];
        let (ms, cs) = (data.mass[i], data.com[i]);
        for d in jm.idx_v..jm.idx_v + jm.nv() {
            // Velocity of the subtree com: J_lin + J_ang × c, weighted by the subtree mass.
            let j = &data.j[d];
            let col = (j.lin + j.ang.cross(cs)) * (ms / m0);
            for r in 0..3 {
                data.jcom[(r, d)] = col.0[r];
            }
        }
    }
    &data.jcom
}
