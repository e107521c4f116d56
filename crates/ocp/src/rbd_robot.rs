#![allow(missing_docs)]
//! [`RobotModel`] for a `kairos_rbd::Model` with a list of point-contact frames.

use crate::contact::{ContactMask, MAX_CONTACTS};
use crate::robot::{ContactKinematics, RobotModel};
use kairos_rbd::{
    Data, FrameIndex, Model, Motion, ReferenceFrame, Vec3, difference, forward_kinematics,
    forward_kinematics_acc, frame_classical_acceleration, frame_velocity, integrate,
    rnea_frame_forces, update_frame_placement,
};

/// A URDF model with its contact frames (in contact-index order).
#[derive(Clone, Debug)]
pub struct RbdRobot {
    pub model: Model,
    /// The same model without gravity (impulse dynamics).
    model_ng: Model,
    pub contact_frames: Vec<FrameIndex>,
    nu: usize,
}

/// Scratch of [`RbdRobot`].
pub struct RbdData {
    data: Data,
    frames: [FrameIndex; MAX_CONTACTS],
    forces: [Vec3; MAX_CONTACTS],
}

impl RbdRobot {
    /// # Panics
    /// If more than [`MAX_CONTACTS`] frames are given.
    pub fn new(model: Model, contact_frames: Vec<FrameIndex>) -> Self {
        assert!(contact_frames.len() <= MAX_CONTACTS);
        let mut model_ng = model.clone();
        model_ng.gravity = Motion::ZERO;
        let nu = if model.has_free_flyer() {
            model.nv - 6
        } else {
            model.nv
        };
        Self {
            model,
            model_ng,
            contact_frames,
            nu,
        }
    }

    /// Looks the contact frames up by name.
    pub fn from_names(model: Model, names: &[&str]) -> Result<Self, kairos_rbd::ModelError> {
        let ids = names
            .iter()
            .map(|n| model.frame_id(n))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self::new(model, ids))
    }
}

impl RobotModel for RbdRobot {
    type Data = RbdData;
    fn new_data(&self) -> RbdData {
        RbdData {
            data: Data::new(&self.model),
            frames: [0; MAX_CONTACTS],
            forces: [Vec3::ZERO; MAX_CONTACTS],
        }
    }
    fn nq(&self) -> usize {
        self.model.nq
    }
    fn nv(&self) -> usize {
        self.model.nv
    }
    fn nu(&self) -> usize {
        self.nu
    }
    fn floating_base(&self) -> bool {
        self.model.has_free_flyer()
    }
    fn n_contacts(&self) -> usize {
        self.contact_frames.len()
    }
    fn total_mass(&self) -> f64 {
        self.model.total_mass()
    }
    fn integrate(&self, q: &[f64], v: &[f64], out: &mut [f64]) {
        integrate(&self.model, q, v, out);
    }
    fn difference(&self, q0: &[f64], q1: &[f64], out: &mut [f64]) {
        difference(&self.model, q0, q1, out);
    }
    fn rnea(
        &self,
        d: &mut RbdData,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        f: &[f64],
        gravity: bool,
        tau: &mut [f64],
    ) {
        let mut n = 0;
        for c in mask.iter() {
            d.frames[n] = self.contact_frames[c];
            d.forces[n] = Vec3([f[3 * n], f[3 * n + 1], f[3 * n + 2]]);
            n += 1;
        }
        let m = if gravity { &self.model } else { &self.model_ng };
        let t = rnea_frame_forces(
            m,
            &mut d.data,
            q,
            v,
            a,
            &d.frames[..n],
            &d.forces[..n],
            ReferenceFrame::Local,
        );
        tau.copy_from_slice(t);
    }
    fn contact_kinematics(
        &self,
        d: &mut RbdData,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        out: &mut [ContactKinematics],
    ) {
        forward_kinematics_acc(&self.model, &mut d.data, q, v, a);
        for c in mask.iter() {
            let fid = self.contact_frames[c];
            let m = update_frame_placement(&self.model, &mut d.data, fid);
            let vel = frame_velocity(&self.model, &d.data, fid, ReferenceFrame::Local);
            let acc =
                frame_classical_acceleration(&self.model, &d.data, fid, ReferenceFrame::Local);
            let k = &mut out[c];
            k.position = m.trans.0;
            k.rotation = m.rot.0;
            k.velocity = vel.lin.0;
            k.acceleration = acc.lin.0;
        }
    }
    fn frame_position(&self, d: &mut RbdData, q: &[f64], frame: usize) -> [f64; 3] {
        forward_kinematics(&self.model, &mut d.data, q);
        update_frame_placement(&self.model, &mut d.data, frame)
            .trans
            .0
    }
    fn com(&self, d: &mut RbdData, q: &[f64]) -> [f64; 3] {
        forward_kinematics(&self.model, &mut d.data, q);
        let mut c = [0.0; 3];
        let mut m = 0.0;
        for (i, y) in self.model.inertias.iter().enumerate().skip(1) {
            let p = d.data.omi[i].act_point(y.com);
            for a in 0..3 {
                c[a] += y.mass * p.0[a];
            }
            m += y.mass;
        }
        c.map(|x| x / m)
    }
    fn position_limits(&self) -> (&[f64], &[f64]) {
        let lo = &self.model.lower_position_limit;
        let hi = &self.model.upper_position_limit;
        (&lo[lo.len() - self.nu..], &hi[hi.len() - self.nu..])
    }
    fn velocity_limits(&self) -> &[f64] {
        let v = &self.model.velocity_limit;
        &v[v.len() - self.nu..]
    }
    fn effort_limits(&self) -> &[f64] {
        let v = &self.model.effort_limit;
        &v[v.len() - self.nu..]
    }
}
