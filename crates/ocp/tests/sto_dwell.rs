//! Switching times with dwell-time constraints and an STO cost through the Riccati recursion.

use kairos_ocp::lq::{GridKind, LqDims, LqProblem, LqSolution, PhaseLq};
use kairos_ocp::riccati::{RiccatiSettings, RiccatiSolver};
use kairos_ocp::sto::{
    DwellTimes, QuadraticStoCost, StoCost, StoRegMode, StoRegSettings, SwitchingTimes,
    phase_time_steps, sto_cost_into,
};

use GridKind::*;

#[test]
fn sto_phase_time_steps_spread_each_phase_uniformly() {
    let kinds = [
        Intermediate,
        Intermediate,
        Lift,
        Intermediate,
        Intermediate,
        Impulse,
        Intermediate,
        Intermediate,
        Terminal,
    ];
    let times = SwitchingTimes {
        t0: 1.0,
        horizon: 0.8,
        ts: vec![1.2, 1.5],
    };
    times.validate().unwrap();
    let (mut dt, mut t) = ([0.0; 9], [0.0; 9]);
    phase_time_steps(&times, &kinds, &mut dt, &mut t).unwrap();
    let eps = 1e-15;
    for d in &dt[..3] {
        assert!((d - 0.2 / 3.0).abs() < eps);
    }
    assert!((dt[3] - 0.15).abs() < eps && (dt[4] - 0.15).abs() < eps);
    assert_eq!(dt[5], 0.0);
    assert!((t[5] - 1.5).abs() < 1e-14, "impulse at the touch-down time");
    assert!((t[3] - 1.2).abs() < 1e-14, "phase 1 starts at the lift-off");
    assert!((t[8] - 1.8).abs() < 1e-14, "terminal at the horizon end");
    // wrong event count is rejected
    let bad = SwitchingTimes {
        t0: 0.0,
        horizon: 1.0,
        ts: vec![0.5],
    };
    assert!(phase_time_steps(&bad, &kinds, &mut dt, &mut t).is_err());
    let unordered = SwitchingTimes {
        t0: 0.0,
        horizon: 1.0,
        ts: vec![0.6, 0.5],
    };
    assert!(unordered.validate().is_err());
}

/// LQ problem whose only curvature in time comes from the STO cost and dwell-time barrier.
fn time_only_problem() -> LqProblem {
    let dims = LqDims {
        nx: 2,
        nu: 1,
        nc_max: 0,
        max_grids: 6,
        max_events: 2,
    };
    let mut lq = LqProblem::new(dims).unwrap();
    lq.set_structure(&[
        Intermediate,
        Lift,
        Intermediate,
        Impulse,
        Intermediate,
        Terminal,
    ])
    .unwrap();
    for g in lq.grids.iter_mut() {
        g.clear();
        for i in 0..2 {
            g.qxx[(i, i)] = 1.0;
            g.a[(i, i)] = 1.0;
        }
        g.quu[(0, 0)] = 1.0;
    }
    for e in 0..2 {
        lq.events[e].optimized = true;
    }
    lq
}

#[test]
fn sto_dwell_time_barrier_iteration_reaches_the_constrained_optimum() {
    let mu = 1e-6;
    let tau = 0.995;
    let mut lq = time_only_problem();
    let mut sol = LqSolution::new(&lq.dims);
    let mut ric = RiccatiSolver::new(&lq, RiccatiSettings { max_dts: 1.0 }).unwrap();
    // reference times violate the minimum flight phase of 0.2 s
    let cost = QuadraticStoCost {
        weight: vec![1.0, 1.0],
        reference: vec![0.5, 0.55],
    };
    let mut times = SwitchingTimes {
        t0: 0.0,
        horizon: 1.0,
        ts: vec![0.3, 0.7],
    };
    let mut dwell = DwellTimes::new(vec![0.1, 0.2, 0.1]);
    dwell.init(&times, mu).unwrap();
    let mut kkt = f64::INFINITY;
    for _ in 0..80 {
        dwell.evaluate(&times).unwrap();
        for p in lq.phases.iter_mut() {
            *p = PhaseLq::default();
        }
        sto_cost_into(&cost, &times, &mut lq);
        // KKT of the barrier problem at the current point (before the step)
        let w = &dwell.ipm.w;
        let mut stat = 0.0f64;
        for e in 0..2 {
            let g = lq.events[e].h - w[e] + w[e + 1];
            stat = stat.max(g.abs());
        }
        let (p, c) = dwell.kkt_terms(mu);
        kkt = stat.max(p.sqrt()).max(c.sqrt());
        if kkt < 1e-10 {
            break;
        }
        dwell.condense_into(&mut lq, mu);
        assert!(ric.solve(&lq, 0.0, &mut sol).unwrap().is_solved());
        dwell.expand(&sol.ddur, mu);
        let ap = dwell.ipm.max_primal_step(tau);
        let ad = dwell.ipm.max_dual_step(tau);
        times.apply_step(&sol.dts, ap);
        dwell.ipm.update(ap, ad);
    }
    assert!(kkt < 1e-10, "KKT {kkt:e}");
    // projection of (0.5, 0.55) onto t1 − t0 ≥ 0.2: (0.425, 0.625), up to the barrier offset
    assert!((times.ts[0] - 0.425).abs() < 1e-4, "{:?}", times.ts);
    assert!((times.ts[1] - 0.625).abs() < 1e-4, "{:?}", times.ts);
    assert!(times.duration(1) > 0.2);
    assert!(cost.value(&times.ts) > 0.0);
}

#[test]
fn sto_regularization_rules() {
    let mut s = StoRegSettings {
        mode: StoRegMode::Iterations,
        iterations: 3,
        ..Default::default()
    };
    s.validate().unwrap();
    assert_eq!(s.regularization(0, 0.0), 1e30);
    assert_eq!(s.regularization(3, 10.0), 0.0);
    s.mode = StoRegMode::KktThreshold;
    assert_eq!(s.regularization(0, 0.05), 0.0);
    assert_eq!(s.regularization(10, 0.5), 1e30);
    s.mode = StoRegMode::Either;
    assert_eq!(s.regularization(1, 0.0), 1e30);
    assert_eq!(s.regularization(5, 0.0), 0.0);
    s.mode = StoRegMode::Off;
    assert_eq!(s.regularization(0, 1e9), 0.0);
    let j = serde_json::to_string(&StoRegSettings::default()).unwrap();
    let back: StoRegSettings = serde_json::from_str(&j).unwrap();
    assert_eq!(back, StoRegSettings::default());
    assert!(
        StoRegSettings {
            value: -1.0,
            ..Default::default()
        }
        .validate()
        .is_err()
    );
}

mod riccati_common;

#[test]
fn sto_dwell_barrier_condensed_into_phases_matches_dense_kkt() {
    use kairos_ocp::dense_kkt::solve_dense;
    use riccati_common::{Spec, kinds, random_problem, rel_diff};
    // 3 switching times (impulse, lift, impulse); phase 1 close to its minimum dwell time
    // (barrier active, large curvature), the others far from it (inactive, tiny curvature)
    let spec = Spec {
        nx: 6,
        nu: 3,
        kinds: kinds(&[2, 3, 3, 2], &['I', 'L', 'I']),
        sc: vec![(0, 1), (7, 2)],
        opt: vec![true, true, true],
        dwell: false,
        sto_cost: true,
        seed: 17,
    };
    let mu = 1e-3;
    let times = SwitchingTimes {
        t0: 0.0,
        horizon: 1.0,
        ts: vec![0.2, 0.2 + 0.1 + 1e-3, 0.6],
    };
    let mut dwell = DwellTimes::new(vec![0.02, 0.1, 0.02, 0.02]);
    dwell.init(&times, mu).unwrap();
    // as near convergence: the active row's slack at its residual, dual at μ/s
    dwell.ipm.s[1] = dwell.ipm.g[1];
    dwell.ipm.w[1] = mu / dwell.ipm.s[1];
    for active_only in [false, true] {
        let mut lq = random_problem(&spec);
        if active_only {
            lq.events[0].optimized = false;
        }
        dwell.condense_into(&mut lq, mu);
        assert!(lq.phases[1].qtt > 100.0 * lq.phases[0].qtt.max(lq.phases[3].qtt));
        let mut r = RiccatiSolver::new(&lq, RiccatiSettings { max_dts: 1e6 }).unwrap();
        let mut a = LqSolution::new(&lq.dims);
        assert!(r.solve(&lq, 0.0, &mut a).unwrap().is_solved());
        let mut b = LqSolution::new(&lq.dims);
        assert!(solve_dense(&lq, 0.0, &mut b) < 1e-10);
        let d = rel_diff(&lq, &a, &b);
        assert!(d < 1e-10, "riccati vs dense {d:e}");
        // the step recovery of the dwell rows is consistent with the duration steps
        dwell.expand(&a.ddur, mu);
        for k in 0..4 {
            let lin = dwell.ipm.g[k] - dwell.ipm.s[k] + a.ddur[k];
            assert!((dwell.ipm.ds[k] - lin).abs() < 1e-14);
        }
    }
}
