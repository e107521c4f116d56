//! SO(3) maps used by the strapdown propagation: Exp, Log and the Γ₁, Γ₂ integrals.

use crate::math::{M3, V3};

/// Below this angle the closed forms lose precision; Taylor series are used instead.
const SMALL: f64 = 0.05;

/// sin θ/θ, (1 − cos θ)/θ², (θ − sin θ)/θ³, (θ² + 2cos θ − 2)/(2θ⁴) as functions of x = θ²,
/// by series below `SMALL` where the closed forms cancel.
fn coeffs(x: f64) -> [f64; 4] {
    if x < SMALL * SMALL {
        [
            1.0 - x / 6.0 * (1.0 - x / 20.0 * (1.0 - x / 42.0)),
            0.5 - x / 24.0 * (1.0 - x / 30.0 * (1.0 - x / 56.0)),
            1.0 / 6.0 - x / 120.0 * (1.0 - x / 42.0 * (1.0 - x / 72.0)),
            1.0 / 24.0 - x / 720.0 * (1.0 - x / 56.0 * (1.0 - x / 90.0)),
        ]
    } else {
        let th = x.sqrt();
        let (s, c) = th.sin_cos();
        [
            s / th,
            (1.0 - c) / x,
            (th - s) / (x * th),
            (x + 2.0 * c - 2.0) / (2.0 * x * x),
        ]
    }
}

/// Γ₀(φ) = Exp(φ) (Rodrigues).
pub fn exp(phi: V3) -> M3 {
    let [a, b, _, _] = coeffs(phi.dot(phi));
    let k = phi.skew();
    M3::I + k * a + (k * k) * b
}

/// Γ₁(φ) = Σ [φ]×ⁿ/(n+1)!  (the SO(3) left Jacobian).
pub fn gamma1(phi: V3) -> M3 {
    let [_, a, b, _] = coeffs(phi.dot(phi));
    let k = phi.skew();
    M3::I + k * a + (k * k) * b
}

/// Γ₂(φ) = Σ [φ]×ⁿ/(n+2)!.
pub fn gamma2(phi: V3) -> M3 {
    let [_, _, a, b] = coeffs(phi.dot(phi));
    let k = phi.skew();
    M3::I * 0.5 + k * a + (k * k) * b
}

/// Log of a rotation matrix, φ with Exp(φ) = r (|φ| ≤ π).
pub fn log(r: M3) -> V3 {
    let m = r.0;
    let c = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let th = c.acos();
    let w = V3([m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]]);
    if th < 1e-4 {
        return w * (0.5 + th * th / 12.0);
    }
    if th > core::f64::consts::PI - 1e-3 {
        // Near π the antisymmetric part vanishes: take the axis from the symmetric part.
        let d = [m[0][0], m[1][1], m[2][2]];
        let i = (0..3).max_by(|&a, &b| d[a].total_cmp(&d[b])).unwrap_or(0);
        let mut axis = V3::ZERO;
        let s = ((d[i] - c) / (1.0 - c)).max(0.0).sqrt();
        for j in 0..3 {
            axis[j] = if j == i {
                s
            } else {
                (m[i][j] + m[j][i]) * 0.5 / ((1.0 - c) * s)
            };
        }
        if axis.dot(w) < 0.0 {
            axis = -axis;
        }
        return axis * (th / axis.norm());
    }
    w * (th / (2.0 * th.sin()))
}

/// Re-orthonormalise (Gram–Schmidt on rows) to remove accumulated rounding.
pub fn orthonormalize(r: M3) -> M3 {
    let x = V3(r.0[0]);
    let x = x * (1.0 / x.norm());
    let y = V3(r.0[1]);
    let y = y - x * x.dot(y);
    let y = y * (1.0 / y.norm());
    let z = x.cross(y);
    M3([x.0, y.0, z.0])
}

/// Unit quaternion [x, y, z, w] of a rotation matrix (w ≥ 0).
pub fn to_quat_xyzw(r: M3) -> [f64; 4] {
    let m = r.0;
    let t = r.trace();
    let (x, y, z, w);
    if t > 0.0 {
        let s = (t + 1.0).sqrt() * 2.0;
        w = 0.25 * s;
        x = (m[2][1] - m[1][2]) / s;
        y = (m[0][2] - m[2][0]) / s;
        z = (m[1][0] - m[0][1]) / s;
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        w = (m[2][1] - m[1][2]) / s;
        x = 0.25 * s;
        y = (m[0][1] + m[1][0]) / s;
        z = (m[0][2] + m[2][0]) / s;
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        w = (m[0][2] - m[2][0]) / s;
        x = (m[0][1] + m[1][0]) / s;
        y = 0.25 * s;
        z = (m[1][2] + m[2][1]) / s;
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        w = (m[1][0] - m[0][1]) / s;
        x = (m[0][2] + m[2][0]) / s;
        y = (m[1][2] + m[2][1]) / s;
        z = 0.25 * s;
    }
    let n = (x * x + y * y + z * z + w * w).sqrt();
    let sg = if w < 0.0 { -1.0 / n } else { 1.0 / n };
    [x * sg, y * sg, z * sg, w * sg]
}

/// Rotation matrix of a quaternion [x, y, z, w] (normalised here).
pub fn from_quat_xyzw(q: [f64; 4]) -> M3 {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let [x, y, z, w] = q.map(|c| c / n);
    M3([
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ])
}

/// R = Rz(yaw) Ry(pitch) Rx(roll).
pub fn from_rpy(rpy: V3) -> M3 {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    M3([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])
}

/// Roll and pitch of R = Rz Ry Rx (yaw-independent tilt angles).
pub fn roll_pitch(r: M3) -> (f64, f64) {
    let m = r.0;
    (m[2][1].atan2(m[2][2]), (-m[2][0]).clamp(-1.0, 1.0).asin())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: M3, b: M3, tol: f64) -> bool {
        (0..3).all(|i| (0..3).all(|j| (a.0[i][j] - b.0[i][j]).abs() <= tol))
    }

    /// Truncated series Σ kⁿ/(n+s)! for the Γ checks.
    fn series(phi: V3, shift: usize) -> M3 {
        let k = phi.skew();
        let mut term = M3::I;
        let mut fact = (1..=shift).product::<usize>() as f64;
        let mut sum = M3::I * (1.0 / fact);
        for n in 1..40 {
            term = term * k;
            fact *= (n + shift) as f64;
            sum = sum + term * (1.0 / fact);
        }
        sum
    }

    #[test]
    fn gammas_match_series_including_small_angles() {
        for &s in &[0.0, 1e-9, 3e-5, 1e-4, 2e-4, 0.049, 0.051, 0.3, 1.0, 2.5] {
            let phi = V3::new(0.3, -0.5, 0.8) * s;
            assert!(close(exp(phi), series(phi, 0), 1e-12), "exp at {s}");
            assert!(close(gamma1(phi), series(phi, 1), 1e-12), "gamma1 at {s}");
            assert!(close(gamma2(phi), series(phi, 2), 1e-12), "gamma2 at {s}");
        }
    }

    #[test]
    fn log_inverts_exp_up_to_pi() {
        for &s in &[0.0, 1e-7, 1e-3, 0.7, 2.0, 3.1, 3.14159] {
            let axis = V3::new(0.2, 0.9, -0.4);
            let phi = axis * (s / axis.norm());
            let back = log(exp(phi));
            assert!((back - phi).norm() < 1e-8, "s={s} back={back:?}");
        }
    }

    #[test]
    fn quaternion_round_trip() {
        let r = from_rpy(V3::new(0.3, -1.2, 2.9));
        let q = to_quat_xyzw(r);
        assert!(close(from_quat_xyzw(q), r, 1e-12));
        let (roll, pitch) = roll_pitch(r);
        assert!((roll - 0.3).abs() < 1e-12 && (pitch + 1.2).abs() < 1e-12);
    }
}
