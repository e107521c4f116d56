#![allow(missing_docs)]
//! What the OCP needs from a rigid-body model, as a trait so that stage code
//! does not depend on one dynamics library's API (implemented for
//! `kairos_rbd` in [`crate::rbd_robot`]).
//!
//! Conventions (Pinocchio): q = [p, quat (x, y, z, w), joints] for a floating
//! base, v = [base linear, base angular (both in the base frame), joints].
//! Contact forces are 3-vectors in the LOCAL contact frame, stacked in the
//! order of the active contacts of a [`ContactMask`].

use crate::contact::ContactMask;

/// Kinematics of one contact point.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ContactKinematics {
    /// World position of the contact frame origin.
    pub position: [f64; 3],
    /// Rotation world ← contact frame (row-major).
    pub rotation: [[f64; 3]; 3],
    /// Linear velocity in the LOCAL frame.
    pub velocity: [f64; 3],
    /// Classical linear acceleration in the LOCAL frame.
    pub acceleration: [f64; 3],
}

/// Model queries used by stage evaluation. Implementations must be pure
/// functions of their arguments (the data is scratch only).
pub trait RobotModel: Sync {
    /// Per-thread scratch (kinematics buffers).
    type Data: Send;
    fn new_data(&self) -> Self::Data;
    fn nq(&self) -> usize;
    fn nv(&self) -> usize;
    /// Actuated joints (nv − 6 for a floating base).
    fn nu(&self) -> usize;
    fn floating_base(&self) -> bool;
    fn n_contacts(&self) -> usize;
    /// Total mass (kg).
    fn total_mass(&self) -> f64;
    /// out = q ⊕ v.
    fn integrate(&self, q: &[f64], v: &[f64], out: &mut [f64]);
    /// out = q1 ⊖ q0 (Pinocchio `difference(q0, q1)`).
    fn difference(&self, q0: &[f64], q1: &[f64], out: &mut [f64]);
    /// Inverse dynamics with the contact forces `f` (LOCAL, stacked by `mask`)
    /// applied at the contact points; `gravity = false` drops gravity (impulses).
    #[allow(clippy::too_many_arguments)]
    fn rnea(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        f: &[f64],
        gravity: bool,
        tau: &mut [f64],
    );
    /// Kinematics of the contacts in `mask` (others untouched) at (q, v, a).
    fn contact_kinematics(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        out: &mut [ContactKinematics],
    );
    /// Positions and rotations of the contacts in `mask` at q (the other
    /// fields untouched): [`Self::contact_kinematics`] at rest by default;
    /// models override it with position-only kinematics.
    fn contact_placements(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        mask: ContactMask,
        out: &mut [ContactKinematics],
    ) {
        let z = [0.0; 64];
        let nv = self.nv();
        assert!(nv <= z.len(), "contact_placements default: nv {nv} > 64");
        self.contact_kinematics(d, q, &z[..nv], &z[..nv], mask, out);
    }
    /// World position of a model frame (by index).
    fn frame_position(&self, d: &mut Self::Data, q: &[f64], frame: usize) -> [f64; 3];
    /// Centre of mass in the world frame.
    fn com(&self, d: &mut Self::Data, q: &[f64]) -> [f64; 3];
    /// Joint position limits of the actuated joints (lower, upper), nu each.
    fn position_limits(&self) -> (&[f64], &[f64]);
    /// Joint velocity limits (symmetric), nu.
    fn velocity_limits(&self) -> &[f64];
    /// Joint torque limits (symmetric), nu.
    fn effort_limits(&self) -> &[f64];

    // Analytical derivative queries for the fast stage evaluation (`stage::fast`).
    // Matrices are row-major slices with `nv` columns; q is perturbed as `q ⊕ δ`.
    /// `∂(q1 ⊖ q0)/∂q0` (`wrt_q1 = false`) or `/∂q1`, nv × nv (every entry written).
    fn d_difference(&self, q0: &[f64], q1: &[f64], wrt_q1: bool, out: &mut [f64]);
    /// [`Self::d_difference`] w.r.t. q0 into `dq0` and w.r.t. q1 into `dq1` (the same values);
    /// models share the work of the two.
    fn d_difference_both(&self, q0: &[f64], q1: &[f64], dq0: &mut [f64], dq1: &mut [f64]) {
        self.d_difference(q0, q1, false, dq0);
        self.d_difference(q0, q1, true, dq1);
    }
    /// `∂(q1 ⊖ q0)/∂q1` into rows `i < nv` of a row-major matrix (`rows[i * ld + col..][..nv]`)
    /// and, if given, `∂/∂q0` into `dq0` (nv × nv, every entry written). Entries that are zero
    /// for every argument may be left unwritten in `rows`, which must hold zeros there (e.g. a
    /// matrix zeroed for its layout and written there by this method only). `scratch`: nv × nv.
    /// By default [`Self::d_difference_both`] or [`Self::d_difference`] into `scratch`, copied.
    #[allow(clippy::too_many_arguments)]
    fn d_difference_rows(
        &self,
        q0: &[f64],
        q1: &[f64],
        dq0: Option<&mut [f64]>,
        rows: &mut [f64],
        ld: usize,
        col: usize,
        scratch: &mut [f64],
    ) {
        let nv = self.nv();
        match dq0 {
            Some(dq0) => self.d_difference_both(q0, q1, dq0, scratch),
            None => self.d_difference(q0, q1, true, scratch),
        }
        for i in 0..nv {
            rows[i * ld + col..i * ld + col + nv].copy_from_slice(&scratch[i * nv..(i + 1) * nv]);
        }
    }
    /// [`Self::lifted_linearization`] with the derivative blocks written straight into a stage
    /// Jacobian's rows (see [`EqRows`]). Entries that are zero for every argument with this
    /// mask may be left unwritten: `rows` must hold zeros there (a matrix zeroed for its layout
    /// and written there by this method only). `out` receives `nf` and the values `id`, `c`;
    /// its matrices are scratch. By default [`Self::lifted_linearization`] into `out`, copied
    /// by [`EqRows::write`].
    #[allow(clippy::too_many_arguments)]
    fn lifted_linearization_rows(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        f: &[f64],
        kp: f64,
        kv: f64,
        p_ref: &[[f64; 3]],
        world_forces: bool,
        out: &mut EqLinearization,
        mut rows: EqRows<'_>,
    ) {
        self.lifted_linearization(d, q, v, a, mask, f, kp, kv, p_ref, world_forces, out);
        rows.write(out, true);
    }
    /// `∂(q ⊕ v)/∂q` (`wrt_v = false`) or `/∂v`, nv × nv (in the tangent space at q ⊕ v).
    fn d_integrate(&self, q: &[f64], v: &[f64], wrt_v: bool, out: &mut [f64]);
    /// Lifted contact dynamics `E` and its derivatives (see [`EqLinearization`]); `p_ref` indexed
    /// by contact.
    #[allow(clippy::too_many_arguments)]
    fn lifted_linearization(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        f: &[f64],
        kp: f64,
        kv: f64,
        p_ref: &[[f64; 3]],
        world_forces: bool,
        out: &mut EqLinearization,
    );
    /// Impulse dynamics `E` and its derivatives (see [`EqLinearization`]).
    #[allow(clippy::too_many_arguments)]
    fn impulse_linearization(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        v: &[f64],
        dv: &[f64],
        mask: ContactMask,
        lam: &[f64],
        world_forces: bool,
        out: &mut EqLinearization,
    );
    /// Contact frames in `mask` at q: world linear Jacobians `∂p/∂q` and LOCAL angular Jacobians
    /// (3 × nv each, stacked by mask), positions and rotations into `kin[c]`.
    fn contact_jacobians(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        mask: ContactMask,
        lin_world: &mut [f64],
        ang_local: &mut [f64],
        kin: &mut [ContactKinematics],
    );
    /// [`Self::contact_jacobians`] without the linear rows (the angular ones, positions and
    /// rotations only); `lin_scratch` (3 × nv per contact) is the default's buffer for them.
    fn contact_angular_jacobians(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        mask: ContactMask,
        ang_local: &mut [f64],
        kin: &mut [ContactKinematics],
        lin_scratch: &mut [f64],
    ) {
        self.contact_jacobians(d, q, mask, lin_scratch, ang_local, kin);
    }
    /// World position of a frame and `∂p/∂q` (3 × nv).
    fn frame_position_jacobian(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        frame: usize,
        out: &mut [f64],
    ) -> [f64; 3];
    /// Centre of mass and its Jacobian (3 × nv).
    fn com_jacobian(&self, d: &mut Self::Data, q: &[f64], out: &mut [f64]) -> [f64; 3];
}

/// Linearization of the equality block `E = [inverse dynamics; contact condition]` of one
/// stage, row-major with `nv` columns, contacts stacked by mask; forces and impulses are given in
/// the LOCAL contact frames or in world-aligned axes (`world_forces`). Lifted stage: `E = [ID(q, v, a, f); a_c + kv v_c + kp (p − p_ref)]`
/// (classical acceleration and velocity LOCAL, position error in the world). Impulse stage:
/// `E = [M δv − JᵀΛ; J (v + δv)]` (no gravity, velocity LOCAL).
#[derive(Clone, Debug)]
pub struct EqLinearization {
    pub nv: usize,
    /// Rows of the contact block (3 per contact).
    pub nf: usize,
    /// Values: inverse dynamics (without −u) and contact condition.
    pub id: Vec<f64>,
    pub c: Vec<f64>,
    /// ∂ID/∂q, ∂ID/∂v (zero for impulses), ∂ID/∂a = M (nv × nv).
    pub id_dq: Vec<f64>,
    pub id_dv: Vec<f64>,
    pub m: Vec<f64>,
    /// LOCAL linear contact Jacobian (nf × nv): ∂c/∂a (∂c/∂δv).
    pub jc: Vec<f64>,
    /// Linear contact Jacobian in the axes of the forces (nf × nv): ∂ID/∂f = −jfᵀ.
    pub jf: Vec<f64>,
    /// ∂c/∂q, ∂c/∂v (nf × nv).
    pub c_dq: Vec<f64>,
    pub c_dv: Vec<f64>,
}

/// The rows of a stage Jacobian (row-major, row stride `ld`) that hold `E`'s derivatives: the
/// nv inverse-dynamics rows from row 0 of `buf` with `[∂ID/∂q, ∂ID/∂v, M, ∂ID/∂f = −jfᵀ]` at
/// columns `cq, cv, ca, cf`, then the nf contact rows with `[∂c/∂q, ∂c/∂v, jc]` at `cq, cv, ca`.
#[derive(Debug)]
pub struct EqRows<'a> {
    pub buf: &'a mut [f64],
    pub ld: usize,
    pub cq: usize,
    pub cv: usize,
    pub ca: usize,
    pub cf: usize,
}

impl EqRows<'_> {
    /// Copies `eq`'s blocks into the rows (every entry of them; `∂ID/∂v` only if `dv`).
    pub fn write(&mut self, eq: &EqLinearization, dv: bool) {
        let (nv, nf, ld) = (eq.nv, eq.nf, self.ld);
        let (cq, cv, ca, cf) = (self.cq, self.cv, self.ca, self.cf);
        for i in 0..nv {
            let row = &mut self.buf[i * ld..(i + 1) * ld];
            row[cq..cq + nv].copy_from_slice(&eq.id_dq[i * nv..(i + 1) * nv]);
            if dv {
                row[cv..cv + nv].copy_from_slice(&eq.id_dv[i * nv..(i + 1) * nv]);
            }
            row[ca..ca + nv].copy_from_slice(&eq.m[i * nv..(i + 1) * nv]);
            for c in 0..nf {
                row[cf + c] = -eq.jf[c * nv + i];
            }
        }
        for c in 0..nf {
            let row = &mut self.buf[(nv + c) * ld..(nv + c + 1) * ld];
            row[cq..cq + nv].copy_from_slice(&eq.c_dq[c * nv..(c + 1) * nv]);
            row[cv..cv + nv].copy_from_slice(&eq.c_dv[c * nv..(c + 1) * nv]);
            row[ca..ca + nv].copy_from_slice(&eq.jc[c * nv..(c + 1) * nv]);
        }
    }
}

impl EqLinearization {
    pub fn new(nv: usize, nf_max: usize) -> Self {
        Self {
            nv,
            nf: 0,
            id: vec![0.0; nv],
            c: vec![0.0; nf_max],
            id_dq: vec![0.0; nv * nv],
            id_dv: vec![0.0; nv * nv],
            m: vec![0.0; nv * nv],
            jc: vec![0.0; nf_max * nv],
            jf: vec![0.0; nf_max * nv],
            c_dq: vec![0.0; nf_max * nv],
            c_dv: vec![0.0; nf_max * nv],
        }
    }
}
