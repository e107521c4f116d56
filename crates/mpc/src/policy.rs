//! Joint-level control policy from the MPC solution (paper §V-A): feed-forward
//! torque, desired joint positions and velocities, and joint PD gains from the
//! Riccati feedback gain.

use crate::NJ;
use serde::{Deserialize, Serialize};

/// The command for the A1 motor law τ = τ_ff + Kp(q_des − q) + Kd(dq_des − dq).
/// Joints in model order FL, FR, RL, RR × (hip, thigh, calf).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Policy {
    pub tau_ff: [f64; NJ],
    pub q_des: [f64; NJ],
    pub dq_des: [f64; NJ],
    pub kp: [f64; NJ],
    pub kd: [f64; NJ],
}

/// Where the joint gains come from.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GainSource {
    /// Diagonal joint blocks of the Riccati gain K (paper §V-A), clamped.
    Riccati,
    /// Constant gains (`fixed_kp`, `fixed_kd`).
    Fixed,
    /// Pure feed-forward torque.
    None,
}

/// Joint PD gains from the Riccati gain `K` (nu × 2nv, row-major access through
/// `k(row, col)`), whose feedback is du = K·dx with dx = [dq; dv] in tangent
/// coordinates and the joints at tangent index `nb + j` (nb = 6 for a floating base).
/// The motor law's +Kp(q_des − q) equals K's −K[j, nb+j](q − q_des), so Kp = −K[j, nb+j],
/// Kd = −K[j, nv+nb+j]; off-diagonal and base feedback are dropped (robotoc's
/// `getControlPolicy` does the same); results are clamped to [0, max].
pub fn gains_from_riccati(
    k: impl Fn(usize, usize) -> f64,
    nv: usize,
    nb: usize,
    kp_max: f64,
    kd_max: f64,
    kp: &mut [f64; NJ],
    kd: &mut [f64; NJ],
) {
    for j in 0..NJ {
        kp[j] = (-k(j, nb + j)).clamp(0.0, kp_max);
        kd[j] = (-k(j, nv + nb + j)).clamp(0.0, kd_max);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diagonal_joint_blocks_with_sign_and_clamp() {
        let nv = 18;
        // K[j][c] = −(c + 1) on the diagonal joint entries, noise elsewhere.
        let k = |r: usize, c: usize| {
            if c == 6 + r {
                -(r as f64 + 1.0)
            } else if c == nv + 6 + r {
                -0.1 * (r as f64 + 1.0)
            } else {
                1000.0
            }
        };
        let (mut kp, mut kd) = ([0.0; NJ], [0.0; NJ]);
        gains_from_riccati(k, nv, 6, 10.0, 0.5, &mut kp, &mut kd);
        for j in 0..NJ {
            assert_eq!(kp[j], (j as f64 + 1.0).min(10.0));
            assert!((kd[j] - (0.1 * (j as f64 + 1.0)).min(0.5)).abs() < 1e-15);
        }
        // A gain of the wrong sign is clamped to zero, never made negative.
        gains_from_riccati(|_, _| 5.0, nv, 6, 10.0, 1.0, &mut kp, &mut kd);
        assert!(kp.iter().chain(kd.iter()).all(|&g| g == 0.0));
    }
}
