//! InEKF building blocks: exact propagation, Jacobians against finite differences, slots.

mod common;

use kairos_estimation::ekf::{DIM, InEkf, InitSigma, ProcessNoise, UpdateStatus, idx_foot};
use kairos_estimation::math::{M3, V3};
use kairos_estimation::so3;

fn noise() -> ProcessNoise {
    ProcessNoise {
        gyro: 0.01,
        accel: 0.1,
        gyro_bias: 1e-4,
        accel_bias: 1e-3,
        foot: 0.05,
    }
}

fn sig() -> InitSigma {
    InitSigma {
        rot: [0.05, 0.05, 0.02],
        vel: 0.1,
        pos: 0.01,
        gyro_bias: 0.005,
        accel_bias: 0.05,
    }
}

fn filter() -> InEkf {
    let mut f = InEkf::new(noise(), 9.81);
    f.init(
        so3::from_rpy(V3::new(0.2, -0.1, 0.7)),
        V3::new(0.3, -0.2, 0.5),
        V3::new(0.1, 0.2, 0.3),
        V3::new(0.01, -0.02, 0.005),
        V3::new(0.1, 0.05, -0.08),
        sig(),
    );
    f.augment(0, V3::new(0.2, -0.1, -0.3), M3::I * 1e-4);
    f.augment(2, V3::new(-0.2, -0.1, -0.3), M3::I * 1e-4);
    f
}

#[test]
fn propagation_is_exact_for_constant_body_rate_and_acceleration() {
    let mut f = filter();
    let (r0, v0, p0) = (f.rot, f.vel, f.pos);
    let w = V3::new(0.7, -1.1, 2.3);
    let a = V3::new(1.0, -2.0, 12.0);
    let (bg, ba) = (f.bias_gyro, f.bias_accel);
    let (n, dt) = (500, 1e-3);
    for _ in 0..n {
        f.propagate(w + bg, a + ba, dt, [1.0; 4]);
    }
    let t = n as f64 * dt;
    let g = V3::new(0.0, 0.0, -9.81);
    let phi = w * t;
    let r = r0 * so3::exp(phi);
    let v = v0 + (r0 * (so3::gamma1(phi) * a) + g) * t;
    let p = p0 + v0 * t + (r0 * (so3::gamma2(phi) * a) + g * 0.5) * (t * t);
    assert!(so3::log(r * f.rot.t()).norm() < 1e-12);
    assert!((v - f.vel).norm() < 1e-11, "{:?}", v - f.vel);
    assert!((p - f.pos).norm() < 1e-11, "{:?}", p - f.pos);
}

#[test]
fn ballistic_flight_with_spin() {
    let mut f = filter();
    let (r0, v0, p0) = (f.rot, f.vel, f.pos);
    let w = V3::new(0.0, 3.0, 0.5);
    for _ in 0..300 {
        f.propagate(w + f.bias_gyro, f.bias_accel, 1e-3, [1.0; 4]);
    }
    let t = 0.3;
    let p = p0 + v0 * t + V3::new(0.0, 0.0, -0.5 * 9.81 * t * t);
    assert!((f.pos - p).norm() < 1e-12);
    assert!((f.vel - (v0 + V3::new(0.0, 0.0, -9.81 * t))).norm() < 1e-12);
    assert!(so3::log((r0 * so3::exp(w * t)) * f.rot.t()).norm() < 1e-12);
}

/// ξ with X = Exp(ξ)·X̂ for two filters' states (R, v, p, active feet, biases).
fn error27(a: &InEkf, b: &InEkf) -> [f64; DIM] {
    let dr = a.rot * b.rot.t();
    let phi = so3::log(dr);
    let jinv = so3::gamma1(phi).inverse(1e-12).unwrap();
    let mut e = [0.0; DIM];
    let mut put = |i: usize, v: V3| e[i..i + 3].copy_from_slice(&v.0);
    put(0, phi);
    put(3, jinv * (a.vel - dr * b.vel));
    put(6, jinv * (a.pos - dr * b.pos));
    for j in 0..4 {
        if b.active[j] {
            put(idx_foot(j), jinv * (a.feet[j] - dr * b.feet[j]));
        }
    }
    put(21, a.bias_gyro - b.bias_gyro);
    put(24, a.bias_accel - b.bias_accel);
    e
}

#[test]
fn transition_matrix_matches_finite_differences() {
    // The state columns are exact; the bias columns are first order in dt, so their error must
    // shrink like dt² (10·dt² bound with |a| ≈ 10 m/s²).
    for dt in [1e-3, 1e-4] {
        let base = filter();
        let phi = base.transition_matrix(dt);
        let (w, a) = (V3::new(0.4, -0.9, 1.7), V3::new(0.5, 1.0, 9.0));
        let mut nominal = base.clone();
        nominal.propagate(w, a, dt, [1.0; 4]);
        let eps = 1e-6;
        for i in 0..DIM {
            if (9..21).contains(&i) && !base.active[(i - 9) / 3] {
                continue;
            }
            let mut d = [0.0; DIM];
            d[i] = eps;
            let mut pert = base.clone();
            pert.retract(&d);
            pert.propagate(w, a, dt, [1.0; 4]);
            let e = error27(&pert, &nominal);
            for r in 0..DIM {
                let fd = e[r] / eps;
                let tol = if i >= 21 { 10.0 * dt * dt } else { 1e-7 };
                assert!(
                    (fd - phi[r][i]).abs() < tol,
                    "dt {dt}: Φ[{r}][{i}] = {} vs fd {fd}",
                    phi[r][i]
                );
            }
        }
    }
}

#[test]
fn measurement_jacobians_match_finite_differences() {
    let est = filter();
    let eps = 1e-6;
    // Kinematic measurement: z = R̂ y − (d̂ − p̂) with y = h(X) of the perturbed truth; H has −I at p
    // and +I at the foot.
    for i in 0..DIM {
        let mut d = [0.0; DIM];
        d[i] = eps;
        let mut truth = est.clone();
        truth.retract(&d);
        let y = truth.predicted_foot_base(0);
        let z = est.rot * y - (est.feet[0] - est.pos);
        for k in 0..3 {
            let h = if i == 6 + k {
                -1.0
            } else if i == idx_foot(0) + k {
                1.0
            } else {
                0.0
            };
            assert!((z[k] / eps - h).abs() < 1e-6, "H[{k}][{i}]");
        }
        // Height: d_z of the truth minus the estimate; H = e_zᵀ(−[d̂]× at R, I at d).
        let dz = (truth.feet[0][2] - est.feet[0][2]) / eps;
        let sk = -est.feet[0].skew();
        let h = if i < 3 {
            sk.0[2][i]
        } else if i == idx_foot(0) + 2 {
            1.0
        } else {
            0.0
        };
        assert!((dz - h).abs() < 1e-6, "H_z[{i}]: {dz} vs {h}");
    }
}

#[test]
fn marginalising_undoes_augmenting_and_slots_are_interchangeable() {
    let mut f = filter();
    let before = f.cov;
    f.augment(3, V3::new(-0.2, 0.1, -0.3), M3::I * 1e-4);
    assert!(f.active[3]);
    // Augmented block: P_dd = P_pp + R Σ Rᵀ, cross terms copy the position rows.
    for a in 0..3 {
        for c in 0..DIM {
            if !(idx_foot(3)..idx_foot(3) + 3).contains(&c) {
                assert_eq!(f.cov[idx_foot(3) + a][c], f.cov[6 + a][c]);
            }
        }
        assert!(
            (f.cov[idx_foot(3) + a][idx_foot(3) + a] - f.cov[6 + a][6 + a] - 1e-4).abs() < 1e-15
        );
    }
    f.marginalize(3);
    assert_eq!(f.cov, before);

    // The same foot in slot 1 or slot 3 gives the same base estimate after a correction.
    let y = V3::new(-0.2, 0.1, -0.3);
    let (mut a, mut b) = (filter(), filter());
    a.augment(1, y, M3::I * 1e-4);
    b.augment(3, y, M3::I * 1e-4);
    for k in 0..50 {
        let w = V3::new(0.1, 0.2, -0.1);
        let acc = V3::new(0.2, 0.0, 9.9);
        a.propagate(w, acc, 1e-3, [1.0; 4]);
        b.propagate(w, acc, 1e-3, [1.0; 4]);
        let m = y + V3::new(0.001 * k as f64, 0.0, 0.0);
        assert!(matches!(
            a.correct_foot(1, m, M3::I * 1e-5, f64::INFINITY),
            UpdateStatus::Applied { .. }
        ));
        assert!(matches!(
            b.correct_foot(3, m, M3::I * 1e-5, f64::INFINITY),
            UpdateStatus::Applied { .. }
        ));
    }
    assert!((a.pos - b.pos).norm() < 1e-12 && (a.vel - b.vel).norm() < 1e-12);
    assert!((a.bias_accel - b.bias_accel).norm() < 1e-12);
}

#[test]
fn chi2_gate_rejects_outliers_and_keeps_state() {
    let mut f = filter();
    let y = f.predicted_foot_base(0);
    let before = f.clone();
    let st = f.correct_foot(0, y + V3::new(0.2, 0.0, 0.0), M3::I * 1e-4, 16.3);
    assert!(matches!(st, UpdateStatus::Gated { nis } if nis > 16.3));
    assert_eq!(f.pos, before.pos);
    assert_eq!(f.cov, before.cov);
    let st = f.correct_foot(0, y + V3::new(0.001, 0.0, 0.0), M3::I * 1e-4, 16.3);
    assert!(matches!(st, UpdateStatus::Applied { .. }));
    // Non-finite input never reaches the state.
    let st = f.correct_foot(0, V3::new(f64::NAN, 0.0, 0.0), M3::I * 1e-4, 16.3);
    assert_eq!(st, UpdateStatus::Numerical);
    assert!(f.is_healthy());
}

/// Dense Kalman update (3 rows, Joseph form) for checking the filter's structured ones.
fn dense_update(
    p: &[[f64; DIM]; DIM],
    h: &[[f64; DIM]; 3],
    z: [f64; 3],
    var: f64,
) -> ([[f64; DIM]; DIM], [f64; DIM]) {
    let mut pht = [[0.0; 3]; DIM];
    for i in 0..DIM {
        for k in 0..3 {
            pht[i][k] = (0..DIM).map(|c| p[i][c] * h[k][c]).sum();
        }
    }
    let mut s = M3::ZERO;
    for a in 0..3 {
        for b in 0..3 {
            s.0[a][b] =
                (0..DIM).map(|c| h[a][c] * pht[c][b]).sum::<f64>() + if a == b { var } else { 0.0 };
        }
    }
    let si = s.inverse(1e-15).unwrap();
    let mut kg = [[0.0; 3]; DIM];
    for i in 0..DIM {
        for b in 0..3 {
            kg[i][b] = (0..3).map(|a| pht[i][a] * si.0[a][b]).sum();
        }
    }
    let delta: [f64; DIM] = std::array::from_fn(|i| (0..3).map(|b| kg[i][b] * z[b]).sum());
    // (I − KH) P (I − KH)ᵀ + K N Kᵀ
    let mut ikh = [[0.0; DIM]; DIM];
    for i in 0..DIM {
        for c in 0..DIM {
            ikh[i][c] =
                if i == c { 1.0 } else { 0.0 } - (0..3).map(|k| kg[i][k] * h[k][c]).sum::<f64>();
        }
    }
    let mut tmp = [[0.0; DIM]; DIM];
    for i in 0..DIM {
        for c in 0..DIM {
            tmp[i][c] = (0..DIM).map(|m| ikh[i][m] * p[m][c]).sum();
        }
    }
    let mut out = [[0.0; DIM]; DIM];
    for i in 0..DIM {
        for c in 0..DIM {
            out[i][c] = (0..DIM).map(|m| tmp[i][m] * ikh[c][m]).sum::<f64>()
                + (0..3).map(|k| kg[i][k] * kg[c][k] * var).sum::<f64>();
        }
    }
    (out, delta)
}

/// The standing lock's updates equal a dense Kalman update whose H is found by finite
/// differences of the measured quantity (world velocity; gyro bias) over the error state.
#[test]
fn zero_velocity_and_zero_rate_updates_match_a_dense_update_with_fd_jacobians() {
    // Correlated covariance: propagate a while.
    let mut base = filter();
    for _ in 0..200 {
        base.propagate(
            V3::new(0.3, -0.2, 0.4),
            V3::new(0.4, -0.3, 9.9),
            1e-3,
            [1.0; 4],
        );
    }
    let eps = 1e-6;
    let mut hv = [[0.0; DIM]; 3];
    let mut hb = [[0.0; DIM]; 3];
    for i in 0..DIM {
        if (9..21).contains(&i) && !base.active[(i - 9) / 3] {
            continue;
        }
        let mut d = [0.0; DIM];
        d[i] = eps;
        let mut pert = base.clone();
        pert.retract(&d);
        for k in 0..3 {
            hv[k][i] = (pert.vel[k] - base.vel[k]) / eps;
            hb[k][i] = (pert.bias_gyro[k] - base.bias_gyro[k]) / eps;
        }
    }
    let sigma = 0.02;
    // Zero velocity: z = 0 − v̂.
    let (p_ref, d_ref) = dense_update(&base.cov, &hv, (-base.vel).0, sigma * sigma);
    let mut f = base.clone();
    assert!(matches!(
        f.correct_zero_velocity(sigma, f64::INFINITY),
        UpdateStatus::Applied { .. }
    ));
    let mut expect = base.clone();
    expect.retract(&d_ref);
    for i in 0..DIM {
        for c in 0..DIM {
            assert!(
                (f.cov[i][c] - p_ref[i][c]).abs() < 1e-7 * (1.0 + p_ref[i][i].abs()),
                "P[{i}][{c}]"
            );
        }
    }
    assert!((f.vel - expect.vel).norm() < 1e-7 && (f.bias_accel - expect.bias_accel).norm() < 1e-7);
    // Zero rate: the gyro reads b_g, z = ω̃ − b̂_g.
    let gyro = base.bias_gyro + V3::new(0.004, -0.003, 0.002);
    let (p_ref, d_ref) = dense_update(&base.cov, &hb, (gyro - base.bias_gyro).0, sigma * sigma);
    let mut f = base.clone();
    assert!(matches!(
        f.correct_zero_rate(gyro, sigma, f64::INFINITY),
        UpdateStatus::Applied { .. }
    ));
    let mut expect = base.clone();
    expect.retract(&d_ref);
    for i in 0..DIM {
        for c in 0..DIM {
            assert!(
                (f.cov[i][c] - p_ref[i][c]).abs() < 1e-9 * (1.0 + p_ref[i][i].abs()),
                "P[{i}][{c}]"
            );
        }
    }
    assert!(
        (f.bias_gyro - expect.bias_gyro).norm() < 1e-12
            && so3::log(f.rot.t() * expect.rot).norm() < 1e-12
    );
}
