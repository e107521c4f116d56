//! Leg kinematics seen by the estimator: foot position, foot Jacobian and quasi-static joint
//! torques, all in the base frame, per leg (3 joints each).

use crate::math::{M3, V3};

/// Number of legs, in the model's order FL, FR, RL, RR (joint index = 3·leg + {hip, thigh, calf}),
/// as the URDF model, the simulator and the IPC messages use.
pub const NUM_LEGS: usize = 4;

/// What the filter needs from a leg model. Implemented analytically for the A1 ([`A1Legs`]) and
/// by any other model (e.g. a URDF-based one) that gives the same quantities.
pub trait LegKinematics {
    /// Foot-sphere centre in the base frame and its Jacobian w.r.t. the leg's three joints.
    fn foot(&self, leg: usize, q_leg: [f64; 3]) -> (V3, M3);

    /// Joint torques that hold the leg still under the apparent gravity `g_base` (base frame,
    /// m/s²) with no foot force: τ = −Σ mₖ J_cₖᵀ g. Zero by default (massless legs).
    fn gravity_torque(&self, _leg: usize, _q_leg: [f64; 3], _g_base: V3) -> V3 {
        V3::ZERO
    }
}

/// Analytic A1 leg model. Geometry, masses and centres of mass are those of
/// `configs/a1/a1.urdf` (hip at (±0.1805, ±0.047, 0), thigh offset ±0.0838, thigh and calf 0.2 m).
#[derive(Clone, Debug)]
pub struct A1Legs {
    pub hip_x: f64,
    pub hip_y: f64,
    pub thigh_offset: f64,
    pub thigh_length: f64,
    pub calf_length: f64,
    /// Masses of hip, thigh, calf, foot.
    pub masses: [f64; 4],
    /// Centres of mass of hip, thigh, calf in their link frames, for the FR leg.
    pub com_fr: [V3; 3],
}

impl Default for A1Legs {
    fn default() -> Self {
        Self {
            hip_x: 0.1805,
            hip_y: 0.047,
            thigh_offset: 0.0838,
            thigh_length: 0.2,
            calf_length: 0.2,
            masses: [0.696, 1.013, 0.166, 0.06],
            com_fr: [
                V3::new(-0.003311, -0.000635, 3.1e-05),
                V3::new(-0.003237, 0.022327, -0.027326),
                V3::new(0.006435, 0.0, -0.107388),
            ],
        }
    }
}

fn rot_x(a: f64) -> M3 {
    let (s, c) = a.sin_cos();
    M3([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
}

fn rot_y(a: f64) -> M3 {
    let (s, c) = a.sin_cos();
    M3([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
}

/// Joint frames of one leg: origins, axes and link rotations (base frame).
struct Chain {
    o: [V3; 3],
    axis: [V3; 3],
    rot: [M3; 3],
    foot: V3,
}

impl A1Legs {
    /// (front sign, left sign) of a leg: FL = (+, +), FR = (+, −), RL = (−, +), RR = (−, −).
    fn signs(leg: usize) -> (f64, f64) {
        let sx = if leg < 2 { 1.0 } else { -1.0 };
        let sy = if leg % 2 == 0 { 1.0 } else { -1.0 };
        (sx, sy)
    }

    fn chain(&self, leg: usize, q: [f64; 3]) -> Chain {
        let (sx, sy) = Self::signs(leg);
        let o0 = V3::new(sx * self.hip_x, sy * self.hip_y, 0.0);
        let r0 = rot_x(q[0]);
        let o1 = o0 + r0 * V3::new(0.0, sy * self.thigh_offset, 0.0);
        let r1 = r0 * rot_y(q[1]);
        let o2 = o1 + r1 * V3::new(0.0, 0.0, -self.thigh_length);
        let r2 = r1 * rot_y(q[2]);
        let foot = o2 + r2 * V3::new(0.0, 0.0, -self.calf_length);
        let ey = r0 * V3::new(0.0, 1.0, 0.0);
        Chain {
            o: [o0, o1, o2],
            axis: [V3::new(1.0, 0.0, 0.0), ey, ey],
            rot: [r0, r1, r2],
            foot,
        }
    }

    /// Link centres of mass of `leg`, mirrored from FR: hip x flips front/rear, hip and thigh y
    /// flip left/right.
    fn coms(&self, leg: usize) -> [V3; 3] {
        let (sx, sy) = Self::signs(leg);
        let [h, t, k] = self.com_fr;
        [
            V3::new(sx * h[0], -sy * h[1], h[2]),
            V3::new(t[0], -sy * t[1], t[2]),
            k,
        ]
    }

    /// Jacobian of a point attached to link `link` (0 hip, 1 thigh, 2 calf).
    fn point_jacobian(c: &Chain, link: usize, x: V3) -> M3 {
        let mut cols = [V3::ZERO; 3];
        for (i, col) in cols.iter_mut().enumerate().take(link + 1) {
            *col = c.axis[i].cross(x - c.o[i]);
        }
        M3::from_cols(cols[0], cols[1], cols[2])
    }
}

impl LegKinematics for A1Legs {
    fn foot(&self, leg: usize, q_leg: [f64; 3]) -> (V3, M3) {
        let c = self.chain(leg, q_leg);
        (c.foot, Self::point_jacobian(&c, 2, c.foot))
    }

    fn gravity_torque(&self, leg: usize, q_leg: [f64; 3], g_base: V3) -> V3 {
        let c = self.chain(leg, q_leg);
        let com = self.coms(leg);
        let mut tau = V3::ZERO;
        for link in 0..3 {
            let x = c.o[link] + c.rot[link] * com[link];
            tau -= Self::point_jacobian(&c, link, x).t() * g_base * self.masses[link];
        }
        tau -= Self::point_jacobian(&c, 2, c.foot).t() * g_base * self.masses[3];
        tau
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nominal_stand_matches_design_note() {
        // estimator.md §4: stand (0, 0.67, −1.3) puts the front foot centres near (0.174, ±0.131,
        // −0.318); the rear ones sit at −0.1805 − 0.0063 (the same backward shift of the foot).
        let legs = A1Legs::default();
        for leg in 0..4 {
            let (p, _) = legs.foot(leg, [0.0, 0.67, -1.3]);
            let (sx, sy) = A1Legs::signs(leg);
            let x = if sx > 0.0 { 0.174 } else { -0.1868 };
            assert!((p[0] - x).abs() < 0.001, "leg {leg} x {p:?}");
            assert!((p[1] - sy * 0.131).abs() < 0.001, "leg {leg} y {p:?}");
            assert!((p[2] + 0.318).abs() < 0.005, "leg {leg} z {p:?}");
        }
    }

    #[test]
    fn mirrored_centres_of_mass_match_urdf() {
        let legs = A1Legs::default();
        // FL hip (−0.003311, 0.000635), RR hip x +0.003311, FL thigh y −0.022327 (a1.urdf).
        assert_eq!(legs.coms(0)[0], V3::new(-0.003311, 0.000635, 3.1e-05));
        assert_eq!(legs.coms(3)[0], V3::new(0.003311, -0.000635, 3.1e-05));
        assert_eq!(legs.coms(1)[0], V3::new(-0.003311, -0.000635, 3.1e-05));
        assert_eq!(legs.coms(0)[1][1], -0.022327);
        assert_eq!(legs.coms(3)[1][1], 0.022327);
    }

    #[test]
    fn foot_jacobian_matches_finite_differences() {
        let legs = A1Legs::default();
        let q = [0.2, 0.8, -1.5];
        for leg in 0..4 {
            let (_, j) = legs.foot(leg, q);
            for k in 0..3 {
                let h = 1e-6;
                let mut qp = q;
                let mut qm = q;
                qp[k] += h;
                qm[k] -= h;
                let d = (legs.foot(leg, qp).0 - legs.foot(leg, qm).0) * (0.5 / h);
                assert!((d - j.col(k)).norm() < 1e-8, "leg {leg} col {k}");
            }
        }
    }

    #[test]
    fn gravity_torque_is_gradient_of_potential() {
        // τ_g = ∂V/∂q with V = −Σ m gᵀ c(q); check against a finite difference of V.
        let legs = A1Legs::default();
        let g = V3::new(0.5, -1.0, -9.7);
        let potential = |leg: usize, q: [f64; 3]| {
            let c = legs.chain(leg, q);
            let com = legs.coms(leg);
            let mut v = -g.dot(c.foot) * legs.masses[3];
            for l in 0..3 {
                v -= g.dot(c.o[l] + c.rot[l] * com[l]) * legs.masses[l];
            }
            v
        };
        let q = [0.1, 0.7, -1.4];
        for leg in 0..4 {
            let tau = legs.gravity_torque(leg, q, g);
            for k in 0..3 {
                let h = 1e-6;
                let mut qp = q;
                let mut qm = q;
                qp[k] += h;
                qm[k] -= h;
                let d = (potential(leg, qp) - potential(leg, qm)) / (2.0 * h);
                assert!(
                    (d - tau[k]).abs() < 1e-7,
                    "leg {leg} joint {k}: {d} vs {}",
                    tau[k]
                );
            }
        }
    }
}
