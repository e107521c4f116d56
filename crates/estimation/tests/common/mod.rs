//! Shared helpers: error metrics against synthetic truth.
#![allow(dead_code)]

use kairos_estimation::ekf::InEkf;
use kairos_estimation::math::{M3, V3};
use kairos_estimation::so3;
use kairos_estimation::synth::Truth;

/// Right-invariant error ξ (R, v, p) and bias errors (true − estimate): X = Exp(ξ) X̂.
pub fn error15(ekf: &InEkf, tr: &Truth) -> [f64; 15] {
    let dr = tr.rot * ekf.rot.t();
    let phi = so3::log(dr);
    let jinv = so3::gamma1(phi).inverse(1e-12).unwrap();
    let ev = jinv * (tr.vel - dr * ekf.vel);
    let ep = jinv * (tr.pos - dr * ekf.pos);
    let ebg = tr.bias_gyro - ekf.bias_gyro;
    let eba = tr.bias_accel - ekf.bias_accel;
    let mut e = [0.0; 15];
    for (k, v) in [phi, ev, ep, ebg, eba].iter().enumerate() {
        e[3 * k..3 * k + 3].copy_from_slice(&v.0);
    }
    e
}

/// Indices of (R, v, p, b_g, b_a) in the 27-dim covariance.
pub const IDX15: [usize; 15] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 21, 22, 23, 24, 25, 26];

/// eᵀ P⁻¹ e over the listed indices (Cholesky).
pub fn nees(ekf: &InEkf, e: &[f64], idx: &[usize]) -> f64 {
    let n = idx.len();
    let mut a = vec![vec![0.0; n]; n];
    for i in 0..n {
        for k in 0..n {
            a[i][k] = ekf.cov[idx[i]][idx[k]];
        }
    }
    // Cholesky in place.
    for i in 0..n {
        for k in 0..=i {
            let mut s = a[i][k];
            for p in 0..k {
                s -= a[i][p] * a[k][p];
            }
            if i == k {
                assert!(s > 0.0, "covariance not positive definite at {i}");
                a[i][i] = s.sqrt();
            } else {
                a[i][k] = s / a[k][k];
            }
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        let mut s = e[i];
        for p in 0..i {
            s -= a[i][p] * y[p];
        }
        y[i] = s / a[i][i];
    }
    y.iter().map(|v| v * v).sum()
}

/// Body-frame velocity error norm (yaw-independent).
pub fn body_vel_err(ekf: &InEkf, tr: &Truth) -> V3 {
    ekf.rot.t() * ekf.vel - tr.rot.t() * tr.vel
}

/// Roll/pitch errors (rad).
pub fn tilt_err(rot: M3, tr: &Truth) -> (f64, f64) {
    let (r, p) = so3::roll_pitch(rot);
    let (rt, pt) = so3::roll_pitch(tr.rot);
    (r - rt, p - pt)
}

/// χ² quantile approximation (Wilson–Hilferty) for `k` degrees of freedom, normal quantile `z`.
pub fn chi2_quantile(k: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}
