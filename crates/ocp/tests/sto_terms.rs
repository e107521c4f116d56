//! The switching constraint's time terms of the fast path (`stage/sto_fast.rs`:
//! ∂P/∂dt from the analytical Jacobian, Qtt and ∂²(ξᵀP)/∂z∂dt from a central
//! difference in dt of it) against a slow reference in this file: fourth-order
//! finite differences of the switching-constraint residual P itself in dt and
//! in z, on the A1 forward jump at random iterates.

mod common;

use common::Lcg;
use common::jump::Jump;
use kairos_ocp::contact::ContactSequence;
use kairos_ocp::grid::GridInfo;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::robot::RobotModel;
use kairos_ocp::settings::SolverSettings;
use kairos_ocp::solver::OcpSolver;
use kairos_ocp::stage::{StageModel, StageSolution};

/// Step of the reference differences, in dt (s) and in z alike.
const REF_STEP: f64 = 1e-3;
/// Agreement with the reference, relative to the largest entry of each term.
/// The reference is good to ~1e-9; dropping any one product of the chain rule
/// in the fast terms is an O(1) error.
const TOL: f64 = 1e-7;

/// P of the grid at `s` with dt and dt_next shifted by `edt`.
fn p_rows(
    m: &StageModel<RbdRobot>,
    g: &GridInfo,
    cs: &ContactSequence,
    s: &StageSolution,
    next: &StageSolution,
    edt: f64,
) -> Vec<f64> {
    let mut gg = *g;
    gg.dt += edt;
    gg.dt_next += edt;
    let mut dd = m.new_data();
    m.eval_residuals(&mut dd, &gg, cs, s, Some(next));
    let l = dd.layout;
    dd.r[l.row_p()..l.row_p() + l.ns].to_vec()
}

/// Fourth-order central first derivative of `f` at 0 with step `h`.
fn d1(f: impl Fn(f64) -> Vec<f64>, h: f64) -> Vec<f64> {
    let (p2, p1, m1, m2) = (f(2.0 * h), f(h), f(-h), f(-2.0 * h));
    (0..p1.len())
        .map(|r| (-p2[r] + 8.0 * p1[r] - 8.0 * m1[r] + m2[r]) / (12.0 * h))
        .collect()
}

/// Fourth-order central second derivative of `f` at 0 with step `h`.
fn d2(f: impl Fn(f64) -> Vec<f64>, h: f64) -> Vec<f64> {
    let (p2, p1, z, m1, m2) = (f(2.0 * h), f(h), f(0.0), f(-h), f(-2.0 * h));
    (0..p1.len())
        .map(|r| (-p2[r] + 16.0 * p1[r] - 30.0 * z[r] + 16.0 * m1[r] - m2[r]) / (12.0 * h * h))
        .collect()
}

/// `s` moved by `h` along column `k` of z (q through ⊕).
fn moved(robot: &RbdRobot, s: &StageSolution, ny: usize, k: usize, h: f64) -> StageSolution {
    let nv = robot.nv();
    let mut t = s.clone();
    if k < nv {
        let mut dq = vec![0.0; nv];
        dq[k] = h;
        robot.integrate(&s.q, &dq, &mut t.q);
    } else if k < 2 * nv {
        t.v[k - nv] += h;
    } else if k < ny {
        t.u[k - 2 * nv] += h;
    } else {
        t.w[k - ny] += h;
    }
    t
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// max |a − b| / max(1e-12, max |a|).
fn rel_err(reference: &[f64], fast: &[f64]) -> f64 {
    assert_eq!(reference.len(), fast.len());
    let scale = reference.iter().fold(1e-12_f64, |m, x| m.max(x.abs()));
    let worst = reference
        .iter()
        .zip(fast)
        .fold(0.0_f64, |m, (x, y)| m.max((x - y).abs()));
    worst / scale
}

fn randomize(s: &mut StageSolution, robot: &RbdRobot, rng: &mut Lcg) {
    let nv = robot.nv();
    let dq: Vec<f64> = (0..nv).map(|_| 0.1 * rng.uniform()).collect();
    let q0 = s.q.clone();
    robot.integrate(&q0, &dq, &mut s.q);
    for x in s.v.iter_mut().chain(s.u.iter_mut()) {
        *x += rng.uniform();
    }
    for x in s.w.iter_mut() {
        *x += 5.0 * rng.uniform();
    }
    for x in s.lam.iter_mut().chain(s.nu_eq.iter_mut()) {
        *x += rng.uniform();
    }
    for x in s.xi.iter_mut() {
        *x = rng.uniform();
    }
    for x in s.slack.iter_mut().chain(s.dual.iter_mut()) {
        *x = 0.05 + rng.uniform().abs();
    }
}

/// The terms of the fast (or the generic, finite-difference) evaluation at `s`
/// (ξ as given) minus those at ξ = 0 (the switching constraint is the only
/// ξ-dependent part): ∂P/∂dt, ξᵀ∂²P/∂dt² and ∂(ξᵀ∂P/∂dt)/∂z, unscaled by the
/// phase's N.
fn stage_terms(
    solver: &OcpSolver<RbdRobot>,
    i: usize,
    sols: &[StageSolution],
    fast: bool,
) -> (Vec<f64>, f64, Vec<f64>) {
    let m = &solver.model;
    let g = *solver.grids().grid(i);
    let cs = solver.contact_sequence();
    let nk = g.n_grids_in_phase as f64;
    let eval = |s: &StageSolution| {
        let mut dd = m.new_data();
        let mut lq = solver.lq().grids[i].clone();
        let (prev, next) = (Some(&sols[i - 1]), Some(&sols[i + 1]));
        if fast {
            m.eval_fast(&mut dd, &g, cs, prev, s, next, &mut lq)
                .unwrap();
        } else {
            m.eval(&mut dd, &g, cs, prev, s, next, &mut lq).unwrap();
        }
        assert!(dd.has_sto, "grid {i} has STO terms");
        let l = dd.layout;
        let pt: Vec<f64> = (0..l.ns).map(|r| lq.sc.phit[r] * nk).collect();
        (pt, lq.sto.qtt * nk * nk, dd.gdt[..l.nz].to_vec())
    };
    let (pt, qtt, gdt) = eval(&sols[i]);
    let mut s0 = sols[i].clone();
    s0.xi.fill(0.0);
    let (_, qtt0, gdt0) = eval(&s0);
    let mixed = gdt.iter().zip(&gdt0).map(|(a, b)| (a - b) * nk).collect();
    (pt, qtt - qtt0, mixed)
}

fn check(seed: u64) {
    let jump = Jump {
        sto: true,
        ..Jump::FORWARD
    };
    let settings = SolverSettings {
        max_iter: 2,
        ..Default::default()
    };
    let (mut solver, q0, _) = jump.solver(settings, |_| {});
    solver.solve(&q0, &[0.0; 18]);
    let n = solver.n_grids();
    let mut rng = Lcg(seed);
    let mut sols: Vec<StageSolution> = (0..n).map(|i| solver.solution(i).clone()).collect();
    for s in &mut sols {
        randomize(s, &solver.model.robot, &mut rng);
    }
    let i = (0..n)
        .find(|&i| solver.grids().grid(i).switching.is_some())
        .expect("the jump has a switching-constraint grid");
    let (pt, qtt, mixed) = stage_terms(&solver, i, &sols, true);
    let (pt_fd, qtt_fd, mixed_fd) = stage_terms(&solver, i, &sols, false);

    let m = &solver.model;
    let g = *solver.grids().grid(i);
    let cs = solver.contact_sequence();
    let (s, next) = (&sols[i], &sols[i + 1]);
    let ns = pt.len();
    let xi = &s.xi[..ns];
    let h = REF_STEP;
    let pt_ref = d1(|e| p_rows(m, &g, cs, s, next, e), h);
    let qtt_ref = dot(xi, &d2(|e| p_rows(m, &g, cs, s, next, e), h));
    let ny = 2 * m.nv + m.nu;
    let mixed_ref: Vec<f64> = (0..mixed.len())
        .map(|k| {
            let xi_pt = |dz: f64| {
                let sk = moved(&m.robot, s, ny, k, dz);
                vec![dot(xi, &d1(|e| p_rows(m, &g, cs, &sk, next, e), h))]
            };
            d1(xi_pt, h)[0]
        })
        .collect();

    let (e_pt, e_qtt, e_mixed) = (
        rel_err(&pt_ref, &pt),
        rel_err(&[qtt_ref], &[qtt]),
        rel_err(&mixed_ref, &mixed),
    );
    eprintln!(
        "seed {seed}, grid {i}: ∂P/∂dt {e_pt:.1e} (max {:.3e}), Qtt {e_qtt:.1e} ({qtt_ref:.6e} vs {qtt:.6e}), \
         ∂²/∂z∂dt {e_mixed:.1e} (max {:.3e})",
        pt_ref.iter().fold(0.0_f64, |a, x| a.max(x.abs())),
        mixed_ref.iter().fold(0.0_f64, |a, x| a.max(x.abs())),
    );
    eprintln!(
        "  generic finite-difference path: ∂P/∂dt {:.1e}, Qtt {:.1e}, ∂²/∂z∂dt {:.1e}",
        rel_err(&pt_ref, &pt_fd),
        rel_err(&[qtt_ref], &[qtt_fd]),
        rel_err(&mixed_ref, &mixed_fd),
    );
    // Non-trivial terms (a zero term would match a zero reference).
    assert!(pt_ref.iter().any(|x| x.abs() > 0.1), "∂P/∂dt trivial");
    assert!(qtt_ref.abs() > 1e-2, "Qtt trivial: {qtt_ref:e}");
    assert!(
        mixed_ref.iter().any(|x| x.abs() > 0.1),
        "mixed term trivial"
    );
    assert!(e_pt < TOL, "∂P/∂dt differs from the reference by {e_pt:e}");
    assert!(e_qtt < TOL, "Qtt differs from the reference by {e_qtt:e}");
    assert!(
        e_mixed < TOL,
        "∂²(ξᵀP)/∂z∂dt differs from the reference by {e_mixed:e}"
    );
}

#[test]
fn switching_time_terms_match_finite_differences_of_p() {
    for seed in [3, 5, 8] {
        check(seed);
    }
}

use kairos_rt::clock::thread_cpu_s as cpu_now;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// What the STO terms add to the fast evaluation, per grid: the A1 forward
/// jump with both events optimized (as the `newton_iteration` bench), each
/// grid evaluated at the same iterate with its `sto` flag on and off,
/// interleaved; thread-CPU medians.
/// `cargo test -p kairos-ocp --release --test sto_terms -- --ignored --nocapture`
#[test]
#[ignore = "timing study"]
fn sto_evaluation_overhead_cpu_time() {
    let jump = Jump {
        sto: true,
        ..Jump::FORWARD
    };
    let settings = SolverSettings {
        max_iter: 5,
        ..Default::default()
    };
    let (mut solver, q0, _) = jump.solver(settings, |_| {});
    solver.solve(&q0, &[0.0; 18]);
    let reps = 400;
    let (n, m, cs) = (solver.n_grids(), &solver.model, solver.contact_sequence());
    let (mut total_on, mut total_off) = (0.0, 0.0);
    for i in 0..n {
        let g_on = *solver.grids().grid(i);
        let g_off = GridInfo { sto: false, ..g_on };
        let next = (i + 1 < n).then(|| solver.solution(i + 1));
        let prev = (i > 0).then(|| solver.solution(i - 1));
        let s = solver.solution(i);
        let (mut d_on, mut d_off) = (m.new_data(), m.new_data());
        let (mut lq_on, mut lq_off) = (solver.lq().grids[i].clone(), solver.lq().grids[i].clone());
        let (mut t_on, mut t_off) = (Vec::new(), Vec::new());
        for _ in 0..reps {
            let t0 = cpu_now();
            m.eval_fast(&mut d_on, &g_on, cs, prev, s, next, &mut lq_on)
                .unwrap();
            let t1 = cpu_now();
            m.eval_fast(&mut d_off, &g_off, cs, prev, s, next, &mut lq_off)
                .unwrap();
            let t2 = cpu_now();
            t_on.push(t1 - t0);
            t_off.push(t2 - t1);
        }
        let (on, off) = (median(t_on), median(t_off));
        total_on += on;
        total_off += off;
        eprintln!(
            "grid {i:2} {:?} sto {} switching {:?}: {:.1} us with STO terms, {:.1} us without (+{:.1})",
            g_on.kind,
            d_on.has_sto,
            g_on.switching,
            1e6 * on,
            1e6 * off,
            1e6 * (on - off)
        );
    }
    eprintln!(
        "sum over {n} grids: {:.3} ms with STO terms, {:.3} ms without (+{:.3} ms)",
        1e3 * total_on,
        1e3 * total_off,
        1e3 * (total_on - total_off)
    );
}
