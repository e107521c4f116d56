//! Derivatives of the lifted contact-dynamics residuals used by the OCP (paper eqs. 1 and 3):
//!
//! - inverse dynamics `r_ID(q, v, a, f) = M a + h − Σ_k J_kᵀ f_k − τ` (nv rows), with `J_k`
//!   the linear rows of contact frame k's Jacobian in `rf` and `f_k` the force in `rf`;
//! - contact acceleration with Baumgarte stabilisation, 3 rows per contact,
//!   `r_C,k = a_k + K_v v_k + K_p e_k`, where `a_k` is the classical acceleration and `v_k` the
//!   linear velocity of the frame origin in `rf`, and `e_k = p_k − p_ref,k` in world axes
//!   (`LocalWorldAligned`) or `R_kᵀ (p_k − p_ref,k)` (`Local`).
//!
//! `∂r_ID/∂a = M`, `∂r_ID/∂f_k = −J_kᵀ`, `∂r_ID/∂τ = −1`, `∂r_C/∂a = J`.

use faer::{MatMut, MatRef};

use crate::check_sizes;
use crate::data::Data;
use crate::frames::ReferenceFrame;
use crate::frames_derivatives::frame_classical_acceleration_derivatives;
use crate::kinematics_derivatives::{
    KinematicsDerivatives, compute_forward_kinematics_derivatives,
};
use crate::model::{FrameIndex, Model};
use crate::rnea_derivatives::{ExternalForces, RneaDerivatives};
use crate::spatial::{Mat3, SE3, Vec3};

/// Baumgarte gains of eq. (3): `K_v = 2α`, `K_p = β²`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Baumgarte {
    pub kp: f64,
    pub kv: f64,
}

impl Default for Baumgarte {
    /// robotoc's A1 value `baumgarte_time_step = 0.05`: `K_p = 1/Δt²`, `K_v = 2/Δt`.
    fn default() -> Self {
        Baumgarte {
            kp: 400.0,
            kv: 40.0,
        }
    }
}

impl Baumgarte {
    /// Gains from a time constant Δt (robotoc's `baumgarte_time_step`).
    pub fn from_time_step(dt: f64) -> Self {
        Baumgarte {
            kp: 1.0 / (dt * dt),
            kv: 2.0 / dt,
        }
    }
}

/// Values and derivatives of the contact-dynamics residuals for up to `max_contacts` point
/// contacts. Matrices are column-major; contact-row blocks have `3 nc` rows.
#[derive(Clone, Debug)]
pub struct ContactDynamicsDerivatives {
    nv: usize,
    nc: usize,
    max_contacts: usize,
    /// `r_ID` (nv).
    pub id_residual: Vec<f64>,
    /// `r_C` (3 nc).
    pub contact_residual: Vec<f64>,
    /// RNEA derivatives with the contact forces: `∂r_ID/∂q`, `∂r_ID/∂v`, `∂r_ID/∂a = M`.
    pub rnea: RneaDerivatives,
    /// Kinematics derivatives at (q, v, a).
    pub kd: KinematicsDerivatives,
    c_dq: Vec<f64>,
    c_dv: Vec<f64>,
    c_da: Vec<f64>,
    m3q: Vec<f64>,
    m3v: Vec<f64>,
    m3a: Vec<f64>,
}

impl ContactDynamicsDerivatives {
    pub fn new(model: &Model, max_contacts: usize) -> Self {
        let nv = model.nv;
        let m = 3 * max_contacts;
        ContactDynamicsDerivatives {
            nv,
            nc: 0,
            max_contacts,
            id_residual: vec![0.0; nv],
            contact_residual: Vec::with_capacity(m),
            rnea: RneaDerivatives::new(model),
            kd: KinematicsDerivatives::new(model),
            c_dq: vec![0.0; m * nv],
            c_dv: vec![0.0; m * nv],
            c_da: vec![0.0; m * nv],
            m3q: vec![0.0; 3 * nv],
            m3v: vec![0.0; 3 * nv],
            m3a: vec![0.0; 3 * nv],
        }
    }

    /// `∂r_ID/∂q`.
    pub fn id_dq(&self) -> MatRef<'_, f64> {
        self.rnea.dtau_dq()
    }
    /// `∂r_ID/∂v`.
    pub fn id_dv(&self) -> MatRef<'_, f64> {
        self.rnea.dtau_dv()
    }
    /// `∂r_ID/∂a = M`.
    pub fn id_da(&self) -> MatRef<'_, f64> {
        self.rnea.dtau_da()
    }
    /// `∂r_ID/∂f = −Jᵀ` is the negated transpose of [`Self::contact_da`].
    /// `∂r_C/∂q` (3nc × nv).
    pub fn contact_dq(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.c_dq[..3 * self.nc * self.nv], 3 * self.nc, self.nv)
    }
    /// `∂r_C/∂v`.
    pub fn contact_dv(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.c_dv[..3 * self.nc * self.nv], 3 * self.nc, self.nv)
    }
    /// `∂r_C/∂a = J` (linear rows of the contact Jacobians in `rf`); `∂r_ID/∂f = −Jᵀ`.
    pub fn contact_da(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.c_da[..3 * self.nc * self.nv], 3 * self.nc, self.nv)
    }

    /// Residual values and all derivatives at (q, v, a, f, τ). `forces[k]` and `p_ref[k]` belong to
    /// `contacts[k]`; `rf` is `Local` or `LocalWorldAligned`.
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    pub fn compute(
        &mut self,
        model: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        tau: &[f64],
        contacts: &[FrameIndex],
        forces: &[Vec3],
        p_ref: &[Vec3],
        gains: Baumgarte,
        rf: ReferenceFrame,
    ) {
        check_sizes!(model, data, q => model.nq, v => model.nv, a => model.nv, tau => model.nv);
        let nc = contacts.len();
        assert!(
            nc <= self.max_contacts,
            "more contacts than the workspace was built for"
        );
        assert!(
            forces.len() == nc && p_ref.len() == nc,
            "one force and one reference per contact"
        );
        assert!(
            rf != ReferenceFrame::World,
            "contacts are expressed in Local or LocalWorldAligned"
        );
        let nv = self.nv;
        self.nc = nc;
        let fx = ExternalForces::Frames {
            frames: contacts,
            forces,
            rf,
        };
        self.rnea.compute_with(model, data, q, v, a, fx, true);
        for k in 0..nv {
            self.id_residual[k] = self.rnea.tau[k] - tau[k];
        }
        compute_forward_kinematics_derivatives(model, data, &mut self.kd, q, v, a);
        self.contact_residual.clear();
        let rows = 3 * nc;
        for (k, &fid) in contacts.iter().enumerate() {
            let fr = &model.frames[fid];
            let omf: SE3 = data.omi[fr.parent_joint].compose(&fr.placement);
            frame_classical_acceleration_derivatives(
                model,
                data,
                &self.kd,
                fid,
                rf,
                MatMut::from_column_major_slice_mut(&mut self.m3q, 3, nv),
                MatMut::from_column_major_slice_mut(&mut self.m3v, 3, nv),
                MatMut::from_column_major_slice_mut(&mut self.m3a, 3, nv),
            );
            // Value: classical acceleration, velocity and position error in rf.
            let ov = self.kd.ov[fr.parent_joint];
            let oa = self.kd.oa[fr.parent_joint];
            let (vel, acc) = match rf {
                ReferenceFrame::Local => (omf.act_inv_motion(&ov), omf.act_inv_motion(&oa)),
                _ => {
                    let t = SE3::new(Mat3::IDENTITY, omf.trans);
                    (t.act_inv_motion(&ov), t.act_inv_motion(&oa))
                }
            };
            let acl = acc.lin + vel.ang.cross(vel.lin);
            let ew = omf.trans - p_ref[k];
            let e = match rf {
                ReferenceFrame::Local => omf.rot.tr_mul_vec(ew),
                _ => ew,
            };
            for r in 0..3 {
                self.contact_residual
                    .push(acl.0[r] + gains.kv * vel.lin.0[r] + gains.kp * e.0[r]);
            }
            // Derivatives: ∂v_lin/∂q is the linear rows of the velocity derivative; ∂v_lin/∂v = J.
            for d in 0..nv {
                let jd = self.kd.j[d];
                let col = d * rows + 3 * k;
                let Some((jl, dvq)) =
                    jacobian_and_velocity_dq(model, &self.kd, fid, &omf, rf, d, jd)
                else {
                    for r in 0..3 {
                        self.c_dq[col + r] = 0.0;
                        self.c_dv[col + r] = 0.0;
                        self.c_da[col + r] = 0.0;
                    }
                    continue;
                };
                // Position error: LWA ∂e = Jp; Local ∂(Rᵀ e_w) = Rᵀ (Jp + e_w × ω_d).
                let de = match rf {
                    ReferenceFrame::Local => omf.rot.tr_mul_vec(jl.1 + ew.cross(jd.ang)),
                    _ => jl.1,
                };
                for r in 0..3 {
                    self.c_dq[col + r] =
                        self.m3q[d * 3 + r] + gains.kv * dvq.0[r] + gains.kp * de.0[r];
                    self.c_dv[col + r] = self.m3v[d * 3 + r] + gains.kv * self.m3a[d * 3 + r];
                    self.c_da[col + r] = self.m3a[d * 3 + r];
                }
            }
        }
    }
}

/// For dof d and contact frame `fid`: ((J_lin in rf, world point Jacobian Jp), ∂v_lin/∂q_d in rf).
/// `None` if d does not support the frame.
#[inline]
fn jacobian_and_velocity_dq(
    model: &Model,
    kd: &KinematicsDerivatives,
    fid: FrameIndex,
    omf: &SE3,
    rf: ReferenceFrame,
    d: usize,
    jd: crate::spatial::Motion,
) -> Option<((Vec3, Vec3), Vec3)> {
    let i = model.frames[fid].parent_joint;
    let k = model.joint_of_dof[d];
    if i == 0 || !model.supports(k, i) {
        return None;
    }
    let ov = kd.ov[i];
    let t = SE3::new(Mat3::IDENTITY, omf.trans);
    let jp = t.act_inv_motion(&jd).lin;
    let psi = kd.dvdq[d];
    match rf {
        ReferenceFrame::Local => {
            let jl = omf.act_inv_motion(&jd).lin;
            Some(((jl, jp), omf.act_inv_motion(&psi).lin))
        }
        _ => {
            let vq = t.act_inv_motion(&(jd.cross(&ov) + psi)).lin + ov.ang.cross(jp);
            Some(((jp, jp), vq))
        }
    }
}
