//! Configuration-space operations: round trips and Jacobians against finite differences.
#![allow(clippy::needless_range_loop)]

mod common;

use faer::Mat;
use kairos_rbd::{
    ArgumentPosition, d_difference, d_difference_both, d_difference_row_major, d_integrate,
    d_integrate_transport, difference, integrate, interpolate, is_normalized, neutral, normalize,
};

const EPS: f64 = 1e-7;

#[test]
fn integrate_difference_round_trip() {
    for m in common::models() {
        let mut rng = common::rng(1);
        for _ in 0..20 {
            let q0 = common::random_q(&m, &mut rng);
            let v = common::random_vec(m.nv, 2.0, &mut rng);
            let mut q1 = vec![0.0; m.nq];
            integrate(&m, &q0, &v, &mut q1);
            assert!(is_normalized(&m, &q1, 1e-14));
            let mut d = vec![0.0; m.nv];
            difference(&m, &q0, &q1, &mut d);
            assert!(
                common::max_abs_diff(&d, &v) < 1e-12,
                "{}",
                common::max_abs_diff(&d, &v)
            );
            // And the other way: q0 ⊕ (q1 ⊖ q0) = q1 for random pairs.
            let q2 = common::random_q(&m, &mut rng);
            difference(&m, &q0, &q2, &mut d);
            let mut q3 = vec![0.0; m.nq];
            integrate(&m, &q0, &d, &mut q3);
            let mut z = vec![0.0; m.nv];
            difference(&m, &q2, &q3, &mut z);
            assert!(common::max_abs(&z) < 1e-12, "{}", common::max_abs(&z));
        }
    }
}

#[test]
fn interpolate_end_points_and_neutral() {
    for m in common::models() {
        let mut rng = common::rng(2);
        let q0 = common::random_q(&m, &mut rng);
        let q1 = common::random_q(&m, &mut rng);
        let (mut s, mut out, mut d) = (vec![0.0; m.nv], vec![0.0; m.nq], vec![0.0; m.nv]);
        interpolate(&m, &q0, &q1, 1.0, &mut s, &mut out);
        difference(&m, &q1, &out, &mut d);
        assert!(common::max_abs(&d) < 1e-12);
        interpolate(&m, &q0, &q1, 0.0, &mut s, &mut out);
        assert!(common::max_abs_diff(&out, &q0) < 1e-15);
        // Half way is equidistant.
        interpolate(&m, &q0, &q1, 0.5, &mut s, &mut out);
        let (mut d0, mut d1) = (vec![0.0; m.nv], vec![0.0; m.nv]);
        difference(&m, &q0, &out, &mut d0);
        difference(&m, &out, &q1, &mut d1);
        assert!(common::max_abs_diff(&d0, &d1) < 1e-12);
        let mut n = vec![1.0; m.nq];
        neutral(&m, &mut n);
        difference(&m, &n, &n, &mut d);
        assert!(common::max_abs(&d) == 0.0);
        let mut qq = q0.clone();
        if m.has_free_flyer() {
            for x in &mut qq[3..7] {
                *x *= 3.0;
            }
            assert!(!is_normalized(&m, &qq, 1e-9));
            normalize(&m, &mut qq);
            assert!(common::max_abs_diff(&qq, &q0) < 1e-15);
        }
    }
}

#[test]
fn random_configuration_respects_limits() {
    for m in common::models() {
        let mut rng = common::rng(3);
        for _ in 0..200 {
            let q = common::random_q(&m, &mut rng);
            assert!(is_normalized(&m, &q, 1e-12));
            for i in 0..m.nq {
                let (lo, hi) = (m.lower_position_limit[i], m.upper_position_limit[i]);
                assert!(
                    q[i] >= lo && q[i] <= hi,
                    "q[{i}] = {} outside [{lo}, {hi}]",
                    q[i]
                );
            }
        }
    }
}

/// Central difference of `f: tangent → tangent`, column k perturbing argument by `EPS e_k`.
fn fd_jac(nv: usize, mut f: impl FnMut(&[f64], &mut [f64])) -> Mat<f64> {
    let mut j = Mat::zeros(nv, nv);
    let (mut yp, mut ym) = (vec![0.0; nv], vec![0.0; nv]);
    let mut e = vec![0.0; nv];
    for k in 0..nv {
        e.iter_mut().for_each(|x| *x = 0.0);
        e[k] = EPS;
        f(&e, &mut yp);
        e[k] = -EPS;
        f(&e, &mut ym);
        for r in 0..nv {
            j[(r, k)] = (yp[r] - ym[r]) / (2.0 * EPS);
        }
    }
    j
}

fn mat_max_diff(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
    let mut m = 0.0f64;
    for i in 0..a.nrows() {
        for j in 0..a.ncols() {
            m = m.max((a[(i, j)] - b[(i, j)]).abs());
        }
    }
    m
}

#[test]
fn d_integrate_matches_finite_differences() {
    for m in common::models() {
        let mut rng = common::rng(4);
        for _ in 0..10 {
            let q = common::random_q(&m, &mut rng);
            let v = common::random_vec(m.nv, 2.0, &mut rng);
            let mut base = vec![0.0; m.nq];
            integrate(&m, &q, &v, &mut base);
            let (mut qe, mut y, mut ve) = (vec![0.0; m.nq], vec![0.0; m.nq], vec![0.0; m.nv]);
            // w.r.t. q: perturb q ⊕ e, measure integrate(q ⊕ e, v) ⊖ integrate(q, v).
            let fd_q = fd_jac(m.nv, |e, out| {
                integrate(&m, &q, e, &mut qe);
                integrate(&m, &qe, &v, &mut y);
                difference(&m, &base, &y, out);
            });
            let fd_v = fd_jac(m.nv, |e, out| {
                for i in 0..m.nv {
                    ve[i] = v[i] + e[i];
                }
                integrate(&m, &q, &ve, &mut y);
                difference(&m, &base, &y, out);
            });
            let mut jq = Mat::zeros(m.nv, m.nv);
            let mut jv = Mat::zeros(m.nv, m.nv);
            d_integrate(&m, &q, &v, ArgumentPosition::Arg0, jq.as_mut());
            d_integrate(&m, &q, &v, ArgumentPosition::Arg1, jv.as_mut());
            assert!(
                mat_max_diff(&jq, &fd_q) < 1e-6,
                "dq {}",
                mat_max_diff(&jq, &fd_q)
            );
            assert!(
                mat_max_diff(&jv, &fd_v) < 1e-6,
                "dv {}",
                mat_max_diff(&jv, &fd_v)
            );
            // Transport equals the product with the Jacobian.
            let jin = Mat::from_fn(m.nv, 3, |i, j| (i * 3 + j) as f64 * 0.1 - 1.0);
            let mut jout = Mat::zeros(m.nv, 3);
            d_integrate_transport(
                &m,
                &q,
                &v,
                jin.as_ref(),
                jout.as_mut(),
                ArgumentPosition::Arg1,
            );
            let prod = &jv * &jin;
            assert!(mat_max_diff(&prod, &jout) < 1e-12);
        }
    }
}

#[test]
fn d_difference_matches_finite_differences() {
    for m in common::models() {
        let mut rng = common::rng(5);
        for _ in 0..10 {
            let q0 = common::random_q(&m, &mut rng);
            let q1 = common::random_q(&m, &mut rng);
            let mut qe = vec![0.0; m.nq];
            let fd0 = fd_jac(m.nv, |e, out| {
                integrate(&m, &q0, e, &mut qe);
                difference(&m, &qe, &q1, out);
            });
            let fd1 = fd_jac(m.nv, |e, out| {
                integrate(&m, &q1, e, &mut qe);
                difference(&m, &q0, &qe, out);
            });
            let mut j0 = Mat::zeros(m.nv, m.nv);
            let mut j1 = Mat::zeros(m.nv, m.nv);
            d_difference(&m, &q0, &q1, ArgumentPosition::Arg0, j0.as_mut());
            d_difference(&m, &q0, &q1, ArgumentPosition::Arg1, j1.as_mut());
            assert!(
                mat_max_diff(&j0, &fd0) < 1e-6,
                "d0 {}",
                mat_max_diff(&j0, &fd0)
            );
            assert!(
                mat_max_diff(&j1, &fd1) < 1e-6,
                "d1 {}",
                mat_max_diff(&j1, &fd1)
            );
            // Both at once: the same bits (into matrices holding garbage).
            let mut b0 = Mat::from_fn(m.nv, m.nv, |_, _| f64::NAN);
            let mut b1 = Mat::from_fn(m.nv, m.nv, |_, _| f64::NAN);
            d_difference_both(&m, &q0, &q1, b0.as_mut(), b1.as_mut());
            for (a, b) in [(&j0, &b0), (&j1, &b1)] {
                for c in 0..m.nv {
                    for r in 0..m.nv {
                        assert_eq!(a[(r, c)].to_bits(), b[(r, c)].to_bits());
                    }
                }
            }
            // Row-major slices, both and each alone: the same bits.
            let n = m.nv;
            let (mut s0, mut s1) = (vec![f64::NAN; n * n], vec![f64::NAN; n * n]);
            d_difference_row_major(&m, &q0, &q1, Some(&mut s0), Some(&mut s1));
            let (mut t0, mut t1) = (vec![f64::NAN; n * n], vec![f64::NAN; n * n]);
            d_difference_row_major(&m, &q0, &q1, Some(&mut t0), None);
            d_difference_row_major(&m, &q0, &q1, None, Some(&mut t1));
            for (a, s) in [(&j0, &s0), (&j1, &s1), (&j0, &t0), (&j1, &t1)] {
                for r in 0..n {
                    for c in 0..n {
                        assert_eq!(a[(r, c)].to_bits(), s[r * n + c].to_bits());
                    }
                }
            }
        }
    }
}
