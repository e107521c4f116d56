//! Interior-point helpers against a small dense barrier problem.

use faer::Mat;
use faer::linalg::solvers::Solve;
use kairos_ocp::ipm::{BoxBounds, FrictionCone, IpmBlock, IpmSettings, fraction_to_boundary};

const N: usize = 4;

struct Problem {
    q: Mat<f64>,
    c: Vec<f64>,
    bx: BoxBounds,
    cone: FrictionCone,
}

fn problem() -> Problem {
    let q = Mat::from_fn(N, N, |i, j| if i == j { 2.0 + i as f64 } else { 0.3 });
    Problem {
        q,
        // pulls z outside the box and the cone
        c: vec![-3.0, 1.5, 2.0, -7.0],
        bx: BoxBounds::new(vec![-0.5; N], vec![0.8; N]).unwrap(),
        cone: FrictionCone::new(0.6).unwrap(),
    }
}

/// Full Jacobian of all rows (8 box + 5 cone) w.r.t. z.
fn jacobian(p: &Problem) -> Mat<f64> {
    let mut j = Mat::zeros(2 * N + 5, N);
    for i in 0..N {
        j[(i, i)] = 1.0;
        j[(N + i, i)] = -1.0;
    }
    let jc = p.cone.jacobian();
    for r in 0..5 {
        for a in 0..3 {
            j[(2 * N + r, a)] = jc[r][a];
        }
    }
    j
}

fn residuals(p: &Problem, z: &[f64], bb: &mut IpmBlock, cb: &mut IpmBlock) {
    p.bx.set_residual(z, bb);
    let mut g = [0.0; 5];
    p.cone.residual(&[z[0], z[1], z[2]], &mut g);
    cb.set_g(&g);
}

/// Condensed Newton step with the helpers; returns dz (and fills ds, dw in the blocks).
fn condensed_step(
    p: &Problem,
    z: &[f64],
    bb: &mut IpmBlock,
    cb: &mut IpmBlock,
    mu: f64,
) -> Vec<f64> {
    residuals(p, z, bb, cb);
    bb.condense(mu);
    cb.condense(mu);
    let mut h = p.q.clone();
    let mut grad: Vec<f64> = (0..N)
        .map(|i| (0..N).map(|j| p.q[(i, j)] * z[j]).sum::<f64>() + p.c[i])
        .collect();
    let mut hd = vec![0.0; N];
    p.bx.add_condensed(bb, &mut hd, &mut grad);
    let mut h3 = [[0.0; 3]; 3];
    let mut g3 = [0.0; 3];
    p.cone.add_condensed(cb, &mut h3, &mut g3);
    for a in 0..N {
        h[(a, a)] += hd[a];
    }
    for a in 0..3 {
        grad[a] += g3[a];
        for b in 0..3 {
            h[(a, b)] += h3[a][b];
        }
    }
    let rhs = Mat::from_fn(N, 1, |i, _| -grad[i]);
    let dz = h.full_piv_lu().solve(&rhs);
    let dz: Vec<f64> = (0..N).map(|i| dz[(i, 0)]).collect();
    let mut jdz = vec![0.0; 2 * N];
    p.bx.expand(&dz, bb, mu, &mut jdz);
    let mut jc = [0.0; 5];
    p.cone.apply(&[dz[0], dz[1], dz[2]], &mut jc);
    cb.expand(&jc, mu);
    dz
}

#[test]
fn ipm_condensed_step_equals_full_primal_dual_newton_step() {
    let p = problem();
    let mu = 1e-2;
    let z = vec![0.1, -0.2, 0.3, 0.05];
    let (mut bb, mut cb) = (IpmBlock::new(2 * N), IpmBlock::new(5));
    residuals(&p, &z, &mut bb, &mut cb);
    bb.init(mu);
    cb.init(mu);
    // perturb duals away from μ/s so complementarity is not satisfied
    for (i, w) in bb.w.iter_mut().enumerate() {
        *w *= 1.0 + 0.3 * i as f64;
    }
    cb.w[2] *= 3.0;
    let (s0, w0): (Vec<f64>, Vec<f64>) = (
        bb.s.iter().chain(&cb.s).copied().collect(),
        bb.w.iter().chain(&cb.w).copied().collect(),
    );
    let dz = condensed_step(&p, &z, &mut bb, &mut cb, mu);
    // full system in (dz, ds, dw)
    let j = jacobian(&p);
    let m = 2 * N + 5;
    let g: Vec<f64> = bb.g.iter().chain(&cb.g).copied().collect();
    let dim = N + 2 * m;
    let mut k = Mat::<f64>::zeros(dim, dim);
    let mut rhs = Mat::<f64>::zeros(dim, 1);
    for a in 0..N {
        for b in 0..N {
            k[(a, b)] = p.q[(a, b)];
        }
        let mut r = p.c[a] + (0..N).map(|b| p.q[(a, b)] * z[b]).sum::<f64>();
        for i in 0..m {
            k[(a, N + m + i)] = -j[(i, a)];
            r -= j[(i, a)] * w0[i];
        }
        rhs[(a, 0)] = -r;
    }
    for i in 0..m {
        for a in 0..N {
            k[(N + i, a)] = j[(i, a)];
        }
        k[(N + i, N + i)] = -1.0;
        rhs[(N + i, 0)] = -(g[i] - s0[i]);
        k[(N + m + i, N + i)] = w0[i];
        k[(N + m + i, N + m + i)] = s0[i];
        rhs[(N + m + i, 0)] = mu - s0[i] * w0[i];
    }
    let sol = k.full_piv_lu().solve(&rhs);
    let ds: Vec<f64> = bb.ds.iter().chain(&cb.ds).copied().collect();
    let dw: Vec<f64> = bb.dw.iter().chain(&cb.dw).copied().collect();
    let mut err = 0.0f64;
    for a in 0..N {
        err = err.max((sol[(a, 0)] - dz[a]).abs());
    }
    for i in 0..m {
        err = err.max((sol[(N + i, 0)] - ds[i]).abs());
        err = err.max((sol[(N + m + i, 0)] - dw[i]).abs());
    }
    assert!(err < 1e-10, "condensed vs full step: {err:e}");
}

#[test]
fn ipm_generic_dense_condensing_matches_box_specialization() {
    let p = problem();
    let mu = 1e-3;
    let z = vec![0.7, -0.4, 0.0, 0.2];
    let mut bb = IpmBlock::new(2 * N);
    p.bx.set_residual(&z, &mut bb);
    bb.init(mu);
    bb.w[3] *= 2.0;
    bb.condense(mu);
    let mut hd = vec![0.0; N];
    let mut gd = vec![0.0; N];
    p.bx.add_condensed(&bb, &mut hd, &mut gd);
    let j = jacobian(&p);
    let jb = j.as_ref().subrows(0, 2 * N);
    let mut h = Mat::<f64>::zeros(N, N);
    let mut g = faer::Col::<f64>::zeros(N);
    bb.add_condensed(jb, h.as_mut(), g.as_mut());
    for a in 0..N {
        assert!((h[(a, a)] - hd[a]).abs() < 1e-12);
        assert!((g[a] - gd[a]).abs() < 1e-12);
        for b in 0..N {
            if a != b {
                assert_eq!(h[(a, b)], 0.0);
            }
        }
    }
}

/// Fixed-barrier primal-dual iteration; returns the final z and its barrier-KKT error.
fn solve_barrier(p: &Problem, mu: f64, tau: f64) -> (Vec<f64>, f64) {
    let mut z = vec![0.0; N];
    let (mut bb, mut cb) = (IpmBlock::new(2 * N), IpmBlock::new(5));
    residuals(p, &z, &mut bb, &mut cb);
    bb.init(mu);
    cb.init(mu);
    let j = jacobian(p);
    let mut kkt = f64::INFINITY;
    for _ in 0..200 {
        let dz = condensed_step(p, &z, &mut bb, &mut cb, mu);
        let ap = bb.max_primal_step(tau).min(cb.max_primal_step(tau));
        let ad = bb.max_dual_step(tau).min(cb.max_dual_step(tau));
        assert!(ap > 0.0 && ad > 0.0 && ap <= 1.0 && ad <= 1.0);
        for a in 0..N {
            z[a] += ap * dz[a];
        }
        bb.update(ap, ad);
        cb.update(ap, ad);
        assert!(
            bb.s.iter()
                .chain(&cb.s)
                .chain(&bb.w)
                .chain(&cb.w)
                .all(|&v| v > 0.0)
        );
        residuals(p, &z, &mut bb, &mut cb);
        let w: Vec<f64> = bb.w.iter().chain(&cb.w).copied().collect();
        let mut stat = 0.0f64;
        for a in 0..N {
            let mut r = p.c[a] + (0..N).map(|b| p.q[(a, b)] * z[b]).sum::<f64>();
            for (i, wi) in w.iter().enumerate() {
                r -= j[(i, a)] * wi;
            }
            stat = stat.max(r.abs());
        }
        let prim = (bb.primal_residual_sq() + cb.primal_residual_sq()).sqrt();
        let comp = (bb.complementarity_sq(mu) + cb.complementarity_sq(mu)).sqrt();
        kkt = stat.max(prim).max(comp);
        if kkt < 1e-11 {
            break;
        }
    }
    (z, kkt)
}

#[test]
fn ipm_fixed_barrier_iteration_converges_to_barrier_kkt_point() {
    let p = problem();
    let set = IpmSettings::default();
    set.validate().unwrap();
    let (z, kkt) = solve_barrier(&p, set.barrier, set.fraction_to_boundary);
    assert!(kkt < 1e-11, "KKT {kkt:e}");
    // strictly feasible for box and cone
    let mut g = [0.0; 5];
    p.cone.residual(&[z[0], z[1], z[2]], &mut g);
    assert!(g.iter().all(|&v| v > 0.0));
    assert!(z.iter().all(|&v| v > -0.5 && v < 0.8));
    // as μ → 0 the pulled-up z3 sits on its upper bound
    let (z9, kkt9) = solve_barrier(&p, 1e-9, set.fraction_to_boundary);
    assert!(kkt9 < 1e-11, "KKT {kkt9:e}");
    assert!(0.8 - z9[3] < 1e-6 && 0.8 - z9[3] > 0.0, "z3 = {}", z9[3]);
    assert!(
        0.8 - z[3] > 0.8 - z9[3],
        "the barrier keeps z3 off the bound"
    );
}

#[test]
fn ipm_fraction_to_boundary_keeps_the_margin() {
    let v = [1.0, 0.5, 2.0];
    let dv = [-2.0, 1.0, -0.5];
    let a = fraction_to_boundary(&v, &dv, 0.995);
    assert!((a - 0.4975).abs() < 1e-15);
    for i in 0..3 {
        assert!(v[i] + a * dv[i] >= (1.0 - 0.995) * v[i] - 1e-15);
    }
    assert_eq!(fraction_to_boundary(&v, &[1.0, 1.0, 0.0], 0.995), 1.0);
}

#[test]
fn ipm_settings_and_sets_validate() {
    assert!(IpmSettings::default().validate().is_ok());
    assert!(
        IpmSettings {
            barrier: 0.0,
            ..Default::default()
        }
        .validate()
        .is_err()
    );
    assert!(
        IpmSettings {
            fraction_to_boundary: 1.0,
            ..Default::default()
        }
        .validate()
        .is_err()
    );
    assert!(BoxBounds::new(vec![1.0], vec![0.0]).is_err());
    assert!(FrictionCone::new(-0.1).is_err());
    // cone: inside for a vertical force, outside for a tangential one
    let c = FrictionCone::new(0.5).unwrap();
    let mut g = [0.0; 5];
    c.residual(&[0.0, 0.0, 10.0], &mut g);
    assert!(g.iter().all(|&v| v > 0.0));
    c.residual(&[10.0, 0.0, 1.0], &mut g);
    assert!(g[1] < 0.0);
}
