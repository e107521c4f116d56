//! Derivatives of the impulse residuals used by the OCP (paper eqs. 7 and 9):
//!
//! - `r_I(q, δv, Λ) = M(q) δv − Σ_k J_kᵀ Λ_k` (nv rows): RNEA with v = 0, a = δv, no gravity
//!   and the impulses as external forces;
//! - `r_V,k(q, v, δv) = J_k(q) (v + δv)`: the linear velocity of contact frame k after the
//!   impulse, in `rf` (3 rows per contact).
//!
//! `∂r_I/∂δv = M`, `∂r_I/∂Λ = −Jᵀ`, `∂r_V/∂v = ∂r_V/∂δv = J`.

use faer::MatRef;

use crate::check_sizes;
use crate::data::Data;
use crate::frames::ReferenceFrame;
use crate::frames_derivatives::for_each_column;
use crate::kinematics::Placements;
use crate::kinematics_derivatives::{KinematicsDerivatives, compute_world_kinematics_derivatives};
use crate::model::{FrameIndex, Model};
use crate::rnea_derivatives::{ExternalForces, RneaDerivatives};
use crate::spatial::{Mat3, SE3, Vec3};

/// Values and derivatives of the impulse residuals; matrices row-major.
#[derive(Clone, Debug)]
pub struct ImpulseDynamicsDerivatives {
    nv: usize,
    nc: usize,
    max_contacts: usize,
    /// `r_I` (nv).
    pub impulse_residual: Vec<f64>,
    /// `r_V` (3 nc).
    pub velocity_residual: Vec<f64>,
    /// Gravity-free RNEA derivatives at (q, 0, δv, Λ): `∂r_I/∂q`, and `M` as `∂r_I/∂δv`.
    pub rnea: RneaDerivatives,
    /// Kinematics derivatives at (q, v + δv, 0).
    pub kd: KinematicsDerivatives,
    v_dq: Vec<f64>,
    v_dv: Vec<f64>,
    zeros: Vec<f64>,
    vplus: Vec<f64>,
}

impl ImpulseDynamicsDerivatives {
    pub fn new(model: &Model, max_contacts: usize) -> Self {
        let nv = model.nv;
        let m = 3 * max_contacts;
        ImpulseDynamicsDerivatives {
            nv,
            nc: 0,
            max_contacts,
            impulse_residual: vec![0.0; nv],
            velocity_residual: Vec::with_capacity(m),
            rnea: RneaDerivatives::new(model),
            kd: KinematicsDerivatives::new(model),
            v_dq: vec![0.0; m * nv],
            v_dv: vec![0.0; m * nv],
            zeros: vec![0.0; nv],
            vplus: vec![0.0; nv],
        }
    }
    /// `∂r_I/∂q`.
    pub fn impulse_dq(&self) -> MatRef<'_, f64> {
        self.rnea.dtau_dq()
    }
    /// `∂r_I/∂δv = M`.
    pub fn impulse_ddv(&self) -> MatRef<'_, f64> {
        self.rnea.dtau_da()
    }
    /// `∂r_V/∂q` (3nc × nv).
    pub fn velocity_dq(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice(&self.v_dq[..3 * self.nc * self.nv], 3 * self.nc, self.nv)
    }
    /// `∂r_V/∂v = ∂r_V/∂δv = J`; `∂r_I/∂Λ = −Jᵀ`.
    pub fn velocity_dv(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice(&self.v_dv[..3 * self.nc * self.nv], 3 * self.nc, self.nv)
    }

    /// Residual values and derivatives at (q, v, δv, Λ); `impulses[k]` acts at `contacts[k]`
    /// in `rf` (`Local` or `LocalWorldAligned`).
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    pub fn compute(
        &mut self,
        model: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        dv: &[f64],
        contacts: &[FrameIndex],
        impulses: &[Vec3],
        rf: ReferenceFrame,
    ) {
        check_sizes!(model, data, q => model.nq, v => model.nv, dv => model.nv);
        let nc = contacts.len();
        assert!(
            nc <= self.max_contacts,
            "more contacts than the workspace was built for"
        );
        assert_eq!(impulses.len(), nc, "one impulse per contact");
        assert!(
            rf != ReferenceFrame::World,
            "contacts are expressed in Local or LocalWorldAligned"
        );
        let nv = self.nv;
        self.nc = nc;
        let fx = ExternalForces::Frames {
            frames: contacts,
            forces: impulses,
            rf,
        };
        self.rnea
            .compute_with(model, data, q, &self.zeros, dv, fx, false);
        self.impulse_residual.copy_from_slice(&self.rnea.tau);
        for k in 0..nv {
            self.vplus[k] = v[k] + dv[k];
        }
        // The RNEA sweep left the placements at q in `data`.
        compute_world_kinematics_derivatives(
            model,
            data,
            &mut self.kd,
            q,
            &self.vplus,
            &self.zeros,
            Placements::InData,
        );
        self.velocity_residual.clear();
        for (k, &fid) in contacts.iter().enumerate() {
            let fr = &model.frames[fid];
            let omf = data.omi[fr.parent_joint].compose(&fr.placement);
            let ov = self.kd.ov[fr.parent_joint];
            let vel = match rf {
                ReferenceFrame::Local => omf.act_inv_motion(&ov),
                _ => SE3::new(Mat3::IDENTITY, omf.trans).act_inv_motion(&ov),
            };
            self.velocity_residual.extend_from_slice(&vel.lin.0);
            // Row-major (3nc × nv); columns of dofs off the frame's chain are zero.
            let rows = 3 * k * nv..(3 * k + 3) * nv;
            self.v_dq[rows.clone()].fill(0.0);
            self.v_dv[rows].fill(0.0);
            let (v_dq, v_dv) = (&mut self.v_dq, &mut self.v_dv);
            for_each_column(model, data, &self.kd, fid, rf, |d, vq, _, j, _| {
                for r in 0..3 {
                    v_dq[(3 * k + r) * nv + d] = vq.lin.0[r];
                    v_dv[(3 * k + r) * nv + d] = j.lin.0[r];
                }
            });
        }
    }
}
