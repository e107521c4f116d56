//! Jump foot-step planner: landing targets from the jump vector and yaw
//! (robotoc-notes §6.4, `JumpFootStepPlanner`): the stance footprint, seen in
//! the base's yaw frame, is rotated by the jump yaw and translated by the jump
//! vector rotated into the world.

use crate::pattern::JumpPattern;

/// Yaw of a unit quaternion (x, y, z, w).
pub fn yaw_of(quat: &[f64]) -> f64 {
    let (x, y, z, w) = (quat[0], quat[1], quat[2], quat[3]);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Quaternion (x, y, z, w) of a pure yaw rotation.
pub fn yaw_quat(yaw: f64) -> [f64; 4] {
    [0.0, 0.0, (0.5 * yaw).sin(), (0.5 * yaw).cos()]
}

/// Rotates (x, y) by `yaw`.
fn rot2(yaw: f64, x: f64, y: f64) -> (f64, f64) {
    let (s, c) = yaw.sin_cos();
    (c * x - s * y, s * x + c * y)
}

/// Where one jump starts and lands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JumpTarget {
    /// Landing foot positions (contact order of the OCP).
    pub feet: [[f64; 3]; 4],
    /// Base position reference after landing (height kept).
    pub base: [f64; 3],
    /// Base yaw after landing (roll and pitch zero).
    pub yaw: f64,
}

impl JumpTarget {
    /// The current stance as a "target" (start of a chain of jumps).
    pub fn from_stance(base: &[f64], quat: &[f64], feet: &[[f64; 3]; 4]) -> Self {
        Self {
            feet: *feet,
            base: [base[0], base[1], base[2]],
            yaw: yaw_of(quat),
        }
    }

    /// The landing target of a jump from this stance.
    pub fn jump(&self, p: &JumpPattern) -> Self {
        let (dx, dy) = rot2(self.yaw, p.forward, p.lateral);
        let mut feet = [[0.0; 3]; 4];
        for (i, f) in self.feet.iter().enumerate() {
            // Footprint relative to the base, rotated by the jump yaw about the base.
            let (rx, ry) = rot2(p.yaw, f[0] - self.base[0], f[1] - self.base[1]);
            feet[i] = [self.base[0] + dx + rx, self.base[1] + dy + ry, f[2]];
        }
        Self {
            feet,
            base: [self.base[0] + dx, self.base[1] + dy, self.base[2]],
            yaw: self.yaw + p.yaw,
        }
    }

    /// Configuration reference: base at the target, yaw-only orientation, given joints.
    pub fn q_ref(&self, joints: &[f64], out: &mut [f64]) {
        out[..3].copy_from_slice(&self.base);
        out[3..7].copy_from_slice(&yaw_quat(self.yaw));
        out[7..7 + joints.len()].copy_from_slice(joints);
    }
}

/// Targets of `count` successive jumps from `start`, each from the previous landing.
pub fn plan_jumps(start: &JumpTarget, p: &JumpPattern, out: &mut Vec<JumpTarget>) {
    out.clear();
    let mut cur = *start;
    for _ in 0..p.count {
        cur = cur.jump(p);
        out.push(cur);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stance() -> JumpTarget {
        JumpTarget {
            feet: [
                [0.18, 0.13, 0.0],
                [-0.18, 0.13, 0.0],
                [0.18, -0.13, 0.0],
                [-0.18, -0.13, 0.0],
            ],
            base: [0.0, 0.0, 0.3],
            yaw: 0.0,
        }
    }

    #[test]
    fn forward_jump_translates_every_foot() {
        let s = stance();
        let t = s.jump(&JumpPattern::forward(0.6));
        for i in 0..4 {
            assert!((t.feet[i][0] - s.feet[i][0] - 0.6).abs() < 1e-12);
            assert!((t.feet[i][1] - s.feet[i][1]).abs() < 1e-12);
            assert_eq!(t.feet[i][2], s.feet[i][2]);
        }
        assert!((t.base[0] - 0.6).abs() < 1e-12 && t.yaw == 0.0);
    }

    #[test]
    fn jump_vector_is_in_the_yaw_frame() {
        let mut s = stance();
        s.yaw = std::f64::consts::FRAC_PI_2;
        let t = s.jump(&JumpPattern::forward(0.5));
        // Facing +y: forward means +y in the world.
        assert!((t.base[0]).abs() < 1e-12 && (t.base[1] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn yaw_jump_rotates_the_footprint_about_the_base() {
        let s = stance();
        let yaw = 30f64.to_radians();
        let t = s.jump(&JumpPattern::rotation(0.1, yaw));
        assert!((t.yaw - yaw).abs() < 1e-12);
        for i in 0..4 {
            let (a, b) = (
                [s.feet[i][0] - s.base[0], s.feet[i][1] - s.base[1]],
                [t.feet[i][0] - t.base[0], t.feet[i][1] - t.base[1]],
            );
            // Same distance from the base, rotated by the yaw.
            let ang = b[1].atan2(b[0]) - a[1].atan2(a[0]);
            let ang = (ang + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
                - std::f64::consts::PI;
            assert!((a[0].hypot(a[1]) - b[0].hypot(b[1])).abs() < 1e-12);
            assert!((ang - yaw).abs() < 1e-12, "foot {i} turned {ang}");
        }
    }

    #[test]
    fn successive_jumps_chain_from_the_previous_landing() {
        let mut p = JumpPattern::rotation(0.2, 0.3);
        p.count = 3;
        let mut out = Vec::new();
        plan_jumps(&stance(), &p, &mut out);
        assert_eq!(out.len(), 3);
        assert_eq!(out[1], out[0].jump(&p));
        assert_eq!(out[2], out[1].jump(&p));
        assert!((out[2].yaw - 0.9).abs() < 1e-12);
    }

    #[test]
    fn yaw_roundtrip() {
        for y in [-3.0, -1.0, 0.0, 0.5, 2.5] {
            assert!((yaw_of(&yaw_quat(y)) - y).abs() < 1e-12);
        }
    }
}
