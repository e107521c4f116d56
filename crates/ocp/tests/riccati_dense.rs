//! Riccati step vs the dense KKT oracle on random switched LQ problems.

mod riccati_common;

use kairos_ocp::dense_kkt::solve_dense;
use kairos_ocp::lq::{LqProblem, LqSolution};
use kairos_ocp::riccati::{Isa, RiccatiSettings, RiccatiSolver, RiccatiStatus};
use riccati_common::{Spec, kinds, random_problem, rel_diff};

fn exact() -> RiccatiSettings {
    // large cap: the safeguard must not act in exactness tests
    RiccatiSettings { max_dts: 1e6 }
}

fn riccati_on(
    isa: Isa,
    lq: &LqProblem,
    reg: f64,
    set: RiccatiSettings,
) -> (LqSolution, RiccatiStatus) {
    let mut r = RiccatiSolver::new(lq, set).unwrap();
    r.set_isa(isa);
    assert_eq!(r.isa(), isa);
    let mut sol = LqSolution::new(&lq.dims);
    let st = r.solve(lq, reg, &mut sol).unwrap();
    (sol, st)
}

/// Kernel levels agree with the portable loops to this (relative, [`rel_diff`]) on the small
/// well-conditioned problems here (different summation orders and FMA rounding).
const LEVEL_TOL: f64 = 1e-12;

/// Solve on every kernel level of this CPU: same status, and the same step as the portable
/// level to [`LEVEL_TOL`]; returns the default level's.
fn riccati(lq: &LqProblem, reg: f64, set: RiccatiSettings) -> (LqSolution, RiccatiStatus) {
    let (base, st0) = riccati_on(Isa::Portable, lq, reg, set);
    let mut out = None;
    for isa in Isa::available() {
        let (sol, st) = riccati_on(isa, lq, reg, set);
        assert_eq!(st, st0, "{isa:?} status");
        if st.is_solved() {
            let d = rel_diff(lq, &sol, &base);
            assert!(d < LEVEL_TOL, "{isa:?} vs portable {d:e}");
        }
        if isa == Isa::detect() {
            out = Some((sol, st));
        }
    }
    out.unwrap()
}

fn dense(lq: &LqProblem, reg: f64) -> LqSolution {
    let mut sol = LqSolution::new(&lq.dims);
    let res = solve_dense(lq, reg, &mut sol);
    assert!(res < 1e-10, "dense LU residual {res}");
    sol
}

/// (phase lengths, events, switching constraints (grid, rows)).
type Structure = (Vec<usize>, Vec<char>, Vec<(usize, usize)>);

fn structures(nu: usize) -> Vec<Structure> {
    vec![
        (vec![5], vec![], vec![]),
        (vec![3, 3], vec!['L'], vec![]),
        // impulse at grid 3; switching constraint two grids before it
        (vec![3, 3], vec!['I'], vec![(1, nu.min(2))]),
        // jump: lift, flight, touch-down impulse (grid 7), landing
        (vec![3, 4, 3], vec!['L', 'I'], vec![(5, nu)]),
        (
            vec![2, 3, 3, 2],
            vec!['I', 'L', 'I'],
            vec![(0, 1), (7, nu.min(2))],
        ),
        (vec![2, 2, 3, 2], vec!['L', 'L', 'I'], vec![(5, 1)]),
    ]
}

#[test]
fn riccati_matches_dense_kkt_all_event_flags() {
    let mut worst = 0.0f64;
    let mut worst_level = 0.0f64;
    let mut cases = 0;
    for (nx, nu) in [(4, 2), (6, 3), (8, 4)] {
        for (si, (ph, ev, sc)) in structures(nu).into_iter().enumerate() {
            let ne = ev.len();
            for mask in 0..(1u32 << ne) {
                for dwell in [false, true] {
                    let spec = Spec {
                        nx,
                        nu,
                        kinds: kinds(&ph, &ev),
                        sc: sc.clone(),
                        opt: (0..ne).map(|e| mask >> e & 1 == 1).collect(),
                        dwell,
                        sto_cost: mask % 2 == 1,
                        seed: 1000 * si as u64 + 10 * mask as u64 + dwell as u64 + nx as u64,
                    };
                    let lq = random_problem(&spec);
                    let ds = dense(&lq, 0.0);
                    let (base, _) = riccati_on(Isa::Portable, &lq, 0.0, exact());
                    for isa in Isa::available() {
                        let (rs, st) = riccati_on(isa, &lq, 0.0, exact());
                        assert_eq!(
                            st,
                            RiccatiStatus::Solved { capped_events: 0 },
                            "{isa:?} {spec:?}"
                        );
                        let d = rel_diff(&lq, &rs, &ds);
                        assert!(d < 1e-10, "{isa:?} riccati vs dense {d:e} for {spec:?}");
                        let dl = rel_diff(&lq, &rs, &base);
                        assert!(dl < LEVEL_TOL, "{isa:?} vs portable {dl:e} for {spec:?}");
                        worst = worst.max(d);
                        worst_level = worst_level.max(dl);
                        cases += 1;
                    }
                }
            }
        }
    }
    eprintln!(
        "{cases} cases (levels {:?}), worst relative difference {worst:e} vs dense, \
         {worst_level:e} vs portable",
        Isa::available().collect::<Vec<_>>()
    );
}

#[test]
fn riccati_step_zeros_the_lq_kkt_residual() {
    let spec = Spec {
        nx: 6,
        nu: 3,
        kinds: kinds(&[2, 3, 3, 2], &['I', 'L', 'I']),
        sc: vec![(0, 1), (7, 2)],
        opt: vec![true, true, true],
        dwell: true,
        sto_cost: true,
        seed: 7,
    };
    let lq = random_problem(&spec);
    let (rs, _) = riccati(&lq, 0.0, exact());
    let r = lq.kkt_residual(&rs);
    assert!(r.max() < 1e-10, "{r:?}");
    // and a non-solution does not pass
    let mut bad = rs.clone();
    bad.dts[1] += 1e-3;
    assert!(lq.kkt_residual(&bad).max() > 1e-6);
    // switching times really move
    assert!(rs.dts.iter().all(|t| t.abs() > 1e-6), "{:?}", rs.dts);
}

#[test]
fn sto_off_gives_the_fixed_time_step() {
    // Same data, events fixed: STO terms must have no influence, and the step must equal the
    // step of the problem with the STO terms removed.
    let base = Spec {
        nx: 6,
        nu: 3,
        kinds: kinds(&[3, 4, 3], &['L', 'I']),
        sc: vec![(5, 3)],
        opt: vec![false, false],
        dwell: true,
        sto_cost: true,
        seed: 42,
    };
    let lq = random_problem(&base);
    let (a, _) = riccati(&lq, 0.0, exact());
    let mut lq0 = lq.clone();
    for g in lq0.grids.iter_mut() {
        g.sto.h = 0.0;
        g.sto.qtt = 0.0;
        g.sto.hx.fill(0.0);
        g.sto.hu.fill(0.0);
        g.sto.ft.fill(0.0);
        g.sc.phit.fill(0.0);
    }
    let (b, _) = riccati(&lq0, 0.0, exact());
    assert!(rel_diff(&lq, &a, &b) < 1e-13);
    assert!(a.dts.iter().all(|&t| t == 0.0));
    let d = dense(&lq0, 0.0);
    assert!(rel_diff(&lq, &a, &d) < 1e-10);
}

#[test]
fn large_sto_penalty_freezes_switching_times() {
    let mut spec = Spec {
        nx: 6,
        nu: 3,
        kinds: kinds(&[3, 4, 3], &['L', 'I']),
        sc: vec![(5, 3)],
        opt: vec![true, true],
        dwell: true,
        sto_cost: false,
        seed: 3,
    };
    let lq = random_problem(&spec);
    let (frozen, _) = riccati(&lq, 1e30, exact());
    spec.opt = vec![false, false];
    let lq_fixed = random_problem(&spec);
    let (fixed, _) = riccati(&lq_fixed, 0.0, exact());
    assert!(frozen.dts.iter().all(|t| t.abs() < 1e-20));
    assert!(rel_diff(&lq, &frozen, &fixed) < 1e-10);
    // a moderate penalty is exactly a curvature on the switching times: matches the dense solve
    let (reg, _) = riccati(&lq, 7.5, exact());
    let d = dense(&lq, 7.5);
    assert!(rel_diff(&lq, &reg, &d) < 1e-10);
}

#[test]
fn safeguard_caps_the_nominal_switching_time_step() {
    let spec = Spec {
        nx: 6,
        nu: 3,
        kinds: kinds(&[3, 4, 3], &['L', 'I']),
        sc: vec![(5, 3)],
        opt: vec![true, true],
        dwell: false,
        sto_cost: false,
        seed: 5,
    };
    let lq = random_problem(&spec);
    let (free, _) = riccati(&lq, 0.0, exact());
    let cap = 0.2 * free.dts.iter().fold(0.0f64, |m, t| m.max(t.abs()));
    let mut r = RiccatiSolver::new(&lq, RiccatiSettings { max_dts: cap }).unwrap();
    let mut sol = LqSolution::new(&lq.dims);
    let st = r.solve(&lq, 0.0, &mut sol).unwrap();
    match st {
        RiccatiStatus::Solved { capped_events } => assert!(capped_events >= 1),
        s => panic!("{s:?}"),
    }
    for (e, p) in r.policies().iter().enumerate().take(2) {
        assert!(p.dts0.abs() <= cap * (1.0 + 1e-12), "event {e}: {}", p.dts0);
    }
    // the capped step is still a consistent step: dynamics hold exactly
    let res = lq.kkt_residual(&sol);
    assert!(res.dyn_ < 1e-12 && res.sc < 1e-10, "{res:?}");
}

#[test]
fn default_settings_validate() {
    assert!(RiccatiSettings::default().validate().is_ok());
    assert_eq!(RiccatiSettings::default().max_dts, 0.1);
    assert!(RiccatiSettings { max_dts: 0.0 }.validate().is_err());
    assert!(RiccatiSettings { max_dts: f64::NAN }.validate().is_err());
}

#[test]
fn riccati_matches_dense_kkt_a1_sized() {
    // A1 dimensions (nx = 36, nu = 12, 12-row touch-down constraint) on a shortened jump horizon;
    // one flag set here (dense LU of ~770 unknowns), the all-flags sweep runs on smaller dims
    {
        let opt = vec![false, true];
        let spec = Spec {
            nx: 36,
            nu: 12,
            kinds: kinds(&[2, 4, 2], &['L', 'I']),
            sc: vec![(4, 12)],
            opt,
            dwell: true,
            sto_cost: true,
            seed: 99,
        };
        let lq = random_problem(&spec);
        let ds = dense(&lq, 0.0);
        let (base, _) = riccati_on(Isa::Portable, &lq, 0.0, exact());
        for isa in Isa::available() {
            let (rs, st) = riccati_on(isa, &lq, 0.0, exact());
            assert!(st.is_solved());
            let d = rel_diff(&lq, &rs, &ds);
            assert!(
                d < 1e-10,
                "{isa:?} riccati vs dense {d:e} for {:?}",
                spec.opt
            );
            assert!(lq.kkt_residual(&rs).max() < 1e-9);
            let dl = rel_diff(&lq, &rs, &base);
            eprintln!("{isa:?}: vs dense {d:e}, vs portable {dl:e}");
            assert!(dl < LEVEL_TOL, "{isa:?} vs portable {dl:e}");
        }
    }
}

#[test]
fn safeguard_handles_negative_switching_time_curvature() {
    let spec = Spec {
        nx: 4,
        nu: 2,
        kinds: kinds(&[3, 3], &['L']),
        sc: vec![],
        opt: vec![true],
        dwell: false,
        sto_cost: false,
        seed: 8,
    };
    let mut lq = random_problem(&spec);
    // reduced Hessian in the switching time made negative (non-convex in t)
    lq.events[0].qtt = -1e3;
    let set = RiccatiSettings::default();
    let (sol, st) = riccati(&lq, 0.0, set);
    assert_eq!(st, RiccatiStatus::Solved { capped_events: 1 });
    assert!(sol.dts[0].is_finite());
    let mut r = RiccatiSolver::new(&lq, set).unwrap();
    let mut s2 = LqSolution::new(&lq.dims);
    r.solve(&lq, 0.0, &mut s2).unwrap();
    assert!(r.policies()[0].dts0.abs() <= set.max_dts * (1.0 + 1e-12));
    // the step stays a consistent linearized step (dynamics hold exactly)
    assert!(lq.kkt_residual(&s2).dyn_ < 1e-12);
}

#[test]
fn riccati_portable_and_simd_kernels_agree_on_the_a1_jump_shape() {
    let spec = Spec {
        nx: 36,
        nu: 12,
        kinds: kinds(&[5, 8, 8], &['L', 'I']),
        sc: vec![(11, 12)],
        opt: vec![true, true],
        dwell: true,
        sto_cost: true,
        seed: 31,
    };
    let mut lq = random_problem(&spec);
    // A = I + O(dt) as in a discretized system keeps the 23-grid recursion well conditioned
    for g in lq.grids.iter_mut() {
        for j in 0..36 {
            for i in 0..36 {
                let id = if i == j { 1.0 } else { 0.0 };
                g.a[(i, j)] = id + 0.2 * (g.a[(i, j)] - id);
            }
        }
    }
    let mut sols = Vec::new();
    let levels: Vec<Isa> = Isa::available().collect();
    assert_eq!(levels.last(), Some(&Isa::Portable));
    for &isa in &levels {
        let mut r = RiccatiSolver::new(&lq, exact()).unwrap();
        r.set_isa(isa);
        assert_eq!(r.isa(), isa);
        let mut sol = LqSolution::new(&lq.dims);
        assert!(r.solve(&lq, 0.0, &mut sol).unwrap().is_solved());
        // relative to |P|·|dx|: random A ≈ I + U(±0.25) grows the value function along
        // the 23 grids, so absolute residuals scale with it
        let pmax = r.factors()[..lq.num_grids()]
            .iter()
            .fold(1.0f64, |m, f| m.max(f.v.P.norm_max()));
        let xmax = sol.dx[..lq.num_grids()]
            .iter()
            .fold(1.0f64, |m, x| m.max(x.norm_max()));
        let res = lq.kkt_residual(&sol);
        assert!(
            res.max() < 1e-14 * pmax * xmax,
            "{isa:?} {res:?} |P| {pmax:e} |dx| {xmax:e}"
        );
        sols.push(sol);
    }
    // different summation orders; the problem's conditioning (~1e6) bounds the agreement
    let base = sols.last().unwrap();
    for (isa, sol) in levels.iter().zip(&sols) {
        let d = rel_diff(&lq, sol, base);
        eprintln!("{isa:?} vs portable: {d:e}");
        assert!(d < 1e-9, "{isa:?} {d:e}");
    }
}

#[test]
fn riccati_reports_the_grid_of_an_indefinite_control_hessian() {
    let spec = Spec {
        nx: 6,
        nu: 3,
        kinds: kinds(&[3, 4, 3], &['L', 'I']),
        sc: vec![],
        opt: vec![false, true],
        dwell: false,
        sto_cost: false,
        seed: 12,
    };
    let mut lq = random_problem(&spec);
    lq.grids[4].quu[(1, 1)] = -1e4;
    let (_, st) = riccati(&lq, 0.0, exact());
    assert_eq!(st, RiccatiStatus::HessianNotPd { grid: 4 });
}

#[test]
fn riccati_initial_feedback_gain_is_the_derivative_of_du0() {
    use faer::Mat;
    for opt in [vec![false, false], vec![true, true], vec![true, false]] {
        let spec = Spec {
            nx: 8,
            nu: 4,
            kinds: kinds(&[3, 4, 3], &['L', 'I']),
            sc: vec![(5, 2)],
            opt: opt.clone(),
            dwell: true,
            sto_cost: true,
            seed: 77,
        };
        let mut lq = random_problem(&spec);
        let mut r = RiccatiSolver::new(&lq, exact()).unwrap();
        let mut s0 = LqSolution::new(&lq.dims);
        assert!(r.solve(&lq, 0.0, &mut s0).unwrap().is_solved());
        let mut gain = Mat::<f64>::zeros(4, 8);
        r.initial_feedback_gain(&lq, gain.as_mut());
        // the step is affine in dx0: a unit change of dx0[j] moves du_0 by column j
        let mut worst = 0.0f64;
        for j in 0..8 {
            lq.dx0[j] += 1.0;
            let mut s1 = LqSolution::new(&lq.dims);
            r.solve(&lq, 0.0, &mut s1).unwrap();
            lq.dx0[j] -= 1.0;
            for i in 0..4 {
                worst = worst.max((s1.du[0][i] - s0.du[0][i] - gain[(i, j)]).abs());
            }
        }
        assert!(worst < 1e-10, "{opt:?}: {worst:e}");
        // with STO the switching-time feedback matters: K alone is not the gain
        let k_only = (0..8)
            .flat_map(|j| (0..4).map(move |i| (i, j)))
            .fold(0.0f64, |m, (i, j)| {
                m.max((r.factors()[0].K[(i, j)] - gain[(i, j)]).abs())
            });
        assert_eq!(k_only == 0.0, !opt[0], "{opt:?}");
    }
}

#[test]
fn riccati_reports_dependent_switching_constraint_rows() {
    let spec = Spec {
        nx: 6,
        nu: 3,
        kinds: kinds(&[3, 4, 3], &['L', 'I']),
        sc: vec![(5, 2)],
        opt: vec![true, true],
        dwell: false,
        sto_cost: false,
        seed: 13,
    };
    let mut lq = random_problem(&spec);
    for c in 0..3 {
        lq.grids[5].sc.phiu[(1, c)] = 0.0;
    }
    let (_, st) = riccati(&lq, 0.0, exact());
    assert_eq!(st, RiccatiStatus::ConstraintRankDeficient { grid: 5 });
}
