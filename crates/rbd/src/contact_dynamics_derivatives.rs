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

use faer::MatRef;

use crate::check_sizes;
use crate::data::Data;
use crate::frames::ReferenceFrame;
use crate::frames_derivatives::for_each_column;
use crate::kinematics::Placements;
use crate::kinematics_derivatives::KinematicsDerivatives;
use crate::model::{FrameIndex, Model};
use crate::rnea_derivatives::{DerivativeRows, ExternalForces, RneaDerivatives};
use crate::spatial::{Motion, SE3, Vec3};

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

/// Where [`ContactDynamicsDerivatives::compute_into`] writes the derivatives in a caller's
/// row-major matrix (row stride `ld`): the nv inverse-dynamics rows from row `id_row` with
/// `∂r_ID/∂q, ∂r_ID/∂v, M` at columns `cq, cv, ca` and `∂r_ID/∂f = −Jᵀ` at `cf` (3 per
/// contact), the 3 nc contact rows from `c_row` with `∂r_C/∂q, ∂r_C/∂v, J` at `cq, cv, ca`.
/// Only entries that can be nonzero are written (dof pairs on one chain, the dofs supporting
/// each contact): the others must be zero in `buf` already (e.g. from an earlier call with
/// the same contacts).
#[derive(Debug)]
pub struct ResidualRows<'a> {
    pub buf: &'a mut [f64],
    pub ld: usize,
    pub id_row: usize,
    pub c_row: usize,
    pub cq: usize,
    pub cv: usize,
    pub ca: usize,
    pub cf: usize,
    /// A world-axes position-error gain: `world_kp · R ∂r_C/∂a` is added to `∂r_C/∂q`
    /// (`world_kp (p − p_ref)` in world axes on top of the rows, `R` the contact rotation;
    /// `∂(p)/∂q = R J`), in the same sum as adding it to the written rows afterwards. 0: none.
    pub world_kp: f64,
}

/// Values and derivatives of the contact-dynamics residuals for up to `max_contacts` point
/// contacts. Matrices are row-major; contact-row blocks have `3 nc` rows.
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
    /// Kinematics derivatives at (q, v, a) (filled only if there is a contact).
    pub kd: KinematicsDerivatives,
    c_dq: Vec<f64>,
    c_dv: Vec<f64>,
    c_da: Vec<f64>,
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
        MatRef::from_row_major_slice(&self.c_dq[..3 * self.nc * self.nv], 3 * self.nc, self.nv)
    }
    /// `∂r_C/∂v`.
    pub fn contact_dv(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice(&self.c_dv[..3 * self.nc * self.nv], 3 * self.nc, self.nv)
    }
    /// `∂r_C/∂a = J` (linear rows of the contact Jacobians in `rf`); `∂r_ID/∂f = −Jᵀ`.
    pub fn contact_da(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice(&self.c_da[..3 * self.nc * self.nv], 3 * self.nc, self.nv)
    }

    /// The derivatives as row-major slices with `nv` columns, in the order
    /// `[∂r_ID/∂q, ∂r_ID/∂v, M, ∂r_C/∂q, ∂r_C/∂v, ∂r_C/∂a]` (nv or 3 nc rows).
    pub fn row_major(&self) -> [&[f64]; 6] {
        let (dq, dv) = self.rnea.dq_dv_slices();
        let n = 3 * self.nc * self.nv;
        [
            dq,
            dv,
            self.rnea.m_slice(),
            &self.c_dq[..n],
            &self.c_dv[..n],
            &self.c_da[..n],
        ]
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
        self.compute_with_placements(
            model,
            data,
            q,
            v,
            a,
            tau,
            contacts,
            forces,
            p_ref,
            gains,
            rf,
            Placements::Compute,
        );
    }

    /// [`Self::compute`], reading the placements at q from `data` if `placements` says
    /// [`Placements::InData`] (the same results). Fills `data.limi, omi`; `self.kd` holds the
    /// kinematics derivatives only if there is a contact.
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    pub fn compute_with_placements(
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
        placements: Placements,
    ) {
        self.compute_impl(
            model, data, q, v, a, tau, contacts, forces, p_ref, gains, rf, placements, None,
        );
    }

    /// [`Self::compute_with_placements`] with the derivatives written into `rows` (a caller's
    /// row-major matrix, see [`ResidualRows`]) instead of the workspace's matrices (which keep
    /// the last values computed without `rows`); `rf` must be `Local`. The residual values
    /// and [`Self::kd`] are filled as there. The same values, bit for bit.
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    pub fn compute_into(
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
        placements: Placements,
        rows: ResidualRows<'_>,
    ) {
        let nv = model.nv;
        let nc = contacts.len();
        let n_rows = (rows.id_row + nv).max(rows.c_row + 3 * nc);
        assert!(
            [rows.cq, rows.cv, rows.ca]
                .iter()
                .all(|c| c + nv <= rows.ld)
                && rows.cf + 3 * nc <= rows.ld
                && rows.buf.len() >= n_rows * rows.ld,
            "ResidualRows too small"
        );
        self.compute_impl(
            model,
            data,
            q,
            v,
            a,
            tau,
            contacts,
            forces,
            p_ref,
            gains,
            ReferenceFrame::Local,
            placements,
            Some(rows),
        );
    }

    #[inline(always)]
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    fn compute_impl(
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
        placements: Placements,
        mut rows: Option<ResidualRows<'_>>,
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
        // The kinematics derivatives come from the RNEA sweep (the same v and a).
        let kd = if nc > 0 { Some(&mut self.kd) } else { None };
        match rows.as_mut() {
            Some(r) => {
                let dr = DerivativeRows {
                    buf: &mut r.buf[r.id_row * r.ld..],
                    ld: r.ld,
                    dq: r.cq,
                    dv: r.cv,
                    m: r.ca,
                };
                self.rnea.compute_with_kinematics_into(
                    model, data, q, v, a, fx, true, kd, placements, dr,
                )
            }
            None => self
                .rnea
                .compute_with_kinematics(model, data, q, v, a, fx, true, kd, placements),
        }
        for k in 0..nv {
            self.id_residual[k] = self.rnea.tau[k] - tau[k];
        }
        self.contact_residual.clear();
        for (k, &fid) in contacts.iter().enumerate() {
            let fr = &model.frames[fid];
            let omf: SE3 = data.omi[fr.parent_joint].compose(&fr.placement);
            // Value: classical acceleration, velocity and position error in rf.
            let (vel, acl) =
                self.kd
                    .frame_velocity_classical_acceleration(fr.parent_joint, &omf, rf);
            let ew = omf.trans - p_ref[k];
            let e = match rf {
                ReferenceFrame::Local => omf.rot.tr_mul_vec(ew),
                _ => ew,
            };
            for r in 0..3 {
                self.contact_residual
                    .push(acl.0[r] + gains.kv * vel.lin.0[r] + gains.kp * e.0[r]);
            }
            if let Some(r) = rows.as_mut() {
                // Into the caller's rows (zero off the chain already); −Jᵀ into the ID rows.
                let put = RowsPut {
                    r,
                    k,
                    rot: omf.rot.0,
                };
                local_point_columns(model, &self.kd, fr.parent_joint, &omf, ew, gains, put);
                continue;
            }
            // Derivatives, row-major (3nc × nv); columns of dofs off the frame's chain are zero.
            let rows = 3 * k * nv..(3 * k + 3) * nv;
            self.c_dq[rows.clone()].fill(0.0);
            self.c_dv[rows.clone()].fill(0.0);
            self.c_da[rows].fill(0.0);
            let (kd, c_dq, c_dv, c_da) = (&self.kd, &mut self.c_dq, &mut self.c_dv, &mut self.c_da);
            let mut put = |d: usize, dq: Vec3, dv: Vec3, da: Vec3| {
                for r in 0..3 {
                    let at = (3 * k + r) * nv + d;
                    c_dq[at] = dq.0[r];
                    c_dv[at] = dv.0[r];
                    c_da[at] = da.0[r];
                }
            };
            if rf == ReferenceFrame::Local {
                local_point_columns(model, kd, fr.parent_joint, &omf, ew, gains, ClosurePut(put));
                continue;
            }
            for_each_column(model, data, kd, fid, rf, |d, vq, aq, j, av| {
                // Classical acceleration a_lin + ω × v_lin; LWA position error ∂e = Jp.
                let cq: Vec3 = aq.lin + vq.ang.cross(vel.lin) + vel.ang.cross(vq.lin);
                let cv: Vec3 = av.lin + j.ang.cross(vel.lin) + vel.ang.cross(j.lin);
                put(
                    d,
                    cq + vq.lin * gains.kv + j.lin * gains.kp,
                    cv + j.lin * gains.kv,
                    j.lin,
                );
            });
        }
    }
}

/// Where [`local_point_columns`] writes a column `(∂r_C/∂q_d, ∂r_C/∂v_d, ∂r_C/∂a_d)`.
trait PutColumn {
    fn put(&mut self, d: usize, dq: Vec3, dv: Vec3, da: Vec3);
}

/// A closure as a [`PutColumn`].
struct ClosurePut<F>(F);

impl<F: FnMut(usize, Vec3, Vec3, Vec3)> PutColumn for ClosurePut<F> {
    #[inline(always)]
    fn put(&mut self, d: usize, dq: Vec3, dv: Vec3, da: Vec3) {
        (self.0)(d, dq, dv, da)
    }
}

/// Contact k's columns into [`ResidualRows`] (with the world kp term; `rot` the contact's
/// rotation), `−J` into the inverse-dynamics rows.
struct RowsPut<'a, 'b> {
    r: &'a mut ResidualRows<'b>,
    k: usize,
    rot: [[f64; 3]; 3],
}

impl PutColumn for RowsPut<'_, '_> {
    #[inline(always)]
    fn put(&mut self, d: usize, dq: Vec3, dv: Vec3, da: Vec3) {
        let ResidualRows {
            buf,
            ld,
            id_row,
            c_row,
            cq,
            cv,
            ca,
            cf,
            world_kp,
        } = &mut *self.r;
        let (ld, id_row, c_row) = (*ld, *id_row, *c_row);
        let (cq, cv, ca, cf, wk) = (*cq, *cv, *ca, *cf, *world_kp);
        let (k, rot) = (self.k, &self.rot);
        for x in 0..3 {
            let at = (c_row + 3 * k + x) * ld;
            let j = da.0;
            buf[at + cq + d] = if wk != 0.0 {
                dq.0[x] + wk * (rot[x][0] * j[0] + rot[x][1] * j[1] + rot[x][2] * j[2])
            } else {
                dq.0[x]
            };
            buf[at + cv + d] = dv.0[x];
            buf[at + ca + d] = j[x];
            buf[(id_row + d) * ld + cf + 3 * k + x] = -j[x];
        }
    }
}

/// The `Local` contact-row columns `(∂r_C/∂q_d, ∂r_C/∂v_d, ∂r_C/∂a_d)` of the point at `omf`
/// on `joint`, for every dof d supporting it. The `Local` rows are `Rᵀ` times the same
/// expressions in world axes at the point (`R` commutes with cross products), and there only
/// linear parts are needed. With `x̄ = x_lin − p × x_ang` (a motion's linear part at p) and
/// `ω = ov_ang`, the `ψ × ov` and `ω × ∂v` terms of the classical acceleration cancel pairwise:
/// `∂(a + ω × v)/∂q_d = φ̄_d + 2 ψ_ang × ōv` and `/∂v_d = J̄̇_d + ψ̄_d + 2 J_ang × ōv`;
/// `∂v/∂q_d = ψ̄_d`, `∂v/∂v_d = J̄_d`; `∂(Rᵀ e)/∂q_d = Rᵀ (J̄_d + e × J_ang)` with `e` the
/// world position error.
#[inline(always)]
fn local_point_columns(
    model: &Model,
    kd: &KinematicsDerivatives,
    joint: usize,
    omf: &SE3,
    ew: Vec3,
    gains: Baumgarte,
    mut put: impl PutColumn,
) {
    if joint == 0 {
        return;
    }
    let p = omf.trans;
    let at_point = |m: &Motion| m.lin - p.cross(m.ang);
    let ov_lin2 = at_point(&kd.ov[joint]) * 2.0;
    let rt = |x: Vec3| omf.rot.tr_mul_vec(x);
    let jm = &model.joints[joint];
    // The dofs of the chain's root joint move off the universe (at rest, and kd's accelerations
    // are without gravity): ψ = φ = 0 there, so those terms are left out.
    let mut root = joint;
    while model.parents[root] != 0 {
        root = model.parents[root];
    }
    let rm = &model.joints[root];
    let off_rest = rm.idx_v..rm.idx_v + rm.nv();
    let mut d = jm.idx_v + jm.nv() - 1;
    loop {
        let jd = kd.j[d];
        if off_rest.contains(&d) {
            let jl = at_point(&jd);
            let cv = at_point(&kd.dj[d]) + jd.ang.cross(ov_lin2);
            let de = jl + ew.cross(jd.ang);
            put.put(d, rt(de * gains.kp), rt(cv + jl * gains.kv), rt(jl));
            d = model.parent_dof[d];
            if d == usize::MAX {
                break;
            }
            continue;
        }
        let psi = kd.dvdq[d];
        let (jl, pl) = (at_point(&jd), at_point(&psi));
        let cq = at_point(&kd.dadq[d]) + psi.ang.cross(ov_lin2);
        let cv = at_point(&kd.dj[d]) + pl + jd.ang.cross(ov_lin2);
        let de = jl + ew.cross(jd.ang);
        put.put(
            d,
            rt(cq + pl * gains.kv + de * gains.kp),
            rt(cv + jl * gains.kv),
            rt(jl),
        );
        d = model.parent_dof[d];
        if d == usize::MAX {
            break;
        }
    }
}
