//! Impulse dynamics at a touch-down (paper eq. 10):
//!
//! ```text
//! [ M  Jᵀ ] [ δv ]   [  0  ]
//! [ J  0  ] [ -Λ ] = [ -J v ]
//! ```
//!
//! i.e. `M δv = Jᵀ Λ` and `J (v + δv) = 0`, with the LWA point-contact Jacobian rows of
//! `frames`.

use crate::aba::DynamicsStatus;
use crate::check_sizes;
use crate::contact_dynamics::{contact_jacobians, solve_kkt};
use crate::crba::crba_from_kinematics;
use crate::data::Data;
use crate::jacobian::update_joint_jacobians;
use crate::kinematics::forward_kinematics;
use crate::model::{FrameIndex, Model};

/// Velocity jump `δv` into `data.ddq` and impulses `Λ` (3 per contact, LWA) into
/// `data.contact.lambda[..3 nc]`. Also fills kinematics, `data.j`, `data.m`, `data.contact.jc`.
#[doc(alias = "impulseDynamics")]
#[track_caller]
pub fn impulse_dynamics(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    v: &[f64],
    frames: &[FrameIndex],
) -> DynamicsStatus {
    check_sizes!(model, data, q => model.nq, v => model.nv);
    forward_kinematics(model, data, q);
    update_joint_jacobians(model, data);
    data.m.fill(0.0);
    crba_from_kinematics(model, data);
    contact_jacobians(model, data, frames, v, false);
    let nv = model.nv;
    let m = 3 * frames.len();
    for r in 0..m {
        let jrow = &data.contact.jc[r * nv..(r + 1) * nv];
        data.contact.rhs[r] = -jrow.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
    }
    data.tmp_nv.iter_mut().for_each(|x| *x = 0.0);
    solve_kkt(model, data, m)
}
