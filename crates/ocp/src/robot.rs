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
}
