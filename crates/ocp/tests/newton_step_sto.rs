//! Switching-time Newton steps against the dense uncondensed KKT solve
//! (`common/kkt_report.rs`): the A1 jump itself with 1 and 2 optimized events
//! on the fast and the finite-difference evaluation paths, and a three-switch
//! problem (lift, touch-down, second lift; and two lift/touch-down pairs) with
//! dwell-time constraints inactive and active. The step cap `max_dts` is lifted
//! (the 0.1 s safeguard would change the step of these random iterates).

mod common;

use common::kkt_report::{Report, dense_report, perturb};
use common::*;
use kairos_ocp::contact::{ContactPhase, ContactSequence};
use kairos_ocp::grid::StageKind;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::settings::{CostSettings, Evaluation, HessianMode, OcpSettings, SolverSettings};
use kairos_ocp::solver::OcpSolver;
use kairos_rbd::RootJoint;

/// Forward agreement with the dense solve, relative to the largest step entry.
const TOL: f64 = 1e-10;
/// Backward error of the Riccati step in the dense system, normwise:
/// a wrong block shows up here at O(1e-3) or worse, independent of conditioning.
const BACKWARD_TOL: f64 = 1e-15;

fn solver_settings(evaluation: Evaluation, hessian: HessianMode) -> SolverSettings {
    SolverSettings {
        evaluation,
        hessian,
        max_dts: 1e9,
        ..Default::default()
    }
}

fn check(solver: &mut OcpSolver<RbdRobot>, seed: u64, what: &str, tol: f64) -> Report {
    perturb(solver, seed);
    let r = dense_report(solver);
    eprintln!(
        "{what}: dim {} worst {:e} scale {:e} at {}; residual dense {:e} riccati {:e}; dts {:?}",
        r.dim, r.worst, r.scale, r.at, r.res_dense, r.res_riccati, r.dts
    );
    assert!(r.scale > 1e-3, "{what}: a trivial step proves nothing");
    assert!(
        r.dts.iter().any(|(a, _)| a.abs() > 1e-6),
        "{what}: no switching time moves"
    );
    assert!(
        r.res_riccati < BACKWARD_TOL,
        "{what}: Riccati step leaves a dense KKT residual of {:e}",
        r.res_riccati
    );
    assert!(
        r.worst < tol * r.scale,
        "{what}: Newton step differs from the dense KKT solve by {:e} (scale {:e}) at {}",
        r.worst,
        r.scale,
        r.at
    );
    r
}

/// The A1 forward jump of `a1_jump.rs` (T = 0.8 s, N = 20, lift-off 0.2 s,
/// touch-down 0.5 s 0.6 m ahead), with `sto` choosing the optimized events.
fn a1_jump(settings: SolverSettings, sto: [bool; 2]) -> OcpSolver<RbdRobot> {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let air = phase(&robot, &q, &[], 0.5);
    let mut landing = ground;
    for p in landing.positions.iter_mut().take(4) {
        p[0] += 0.6;
    }
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    cs.push_back(air, 0.2, sto[0]).unwrap();
    cs.push_back(landing, 0.5, sto[1]).unwrap();
    let mut q_ref = q.clone();
    q_ref[0] += 0.6;
    let mut ocp = OcpSettings {
        horizon: 0.8,
        n_grids: 20,
        cost: CostSettings::a1_jump(q_ref),
        ..Default::default()
    };
    ocp.constraints.impulse_friction_cone = false;
    let solver = OcpSolver::new(robot, ocp, settings, cs, &q).unwrap();
    let g = solver.grids().grids();
    assert!(g.iter().any(|g| g.kind == StageKind::Lift));
    assert!(g.iter().any(|g| g.kind == StageKind::Impact));
    assert!(g.iter().any(|g| g.switching.is_some()));
    assert_eq!(solver.sto_enabled(), sto[0] || sto[1]);
    solver
}

// ~15 s each (dense LU of dimension 6450):
// `cargo test -p kairos-ocp --test newton_step_sto -- --ignored`.
#[test]
#[ignore]
fn a1_jump_touchdown_optimized_fast() {
    let mut s = a1_jump(
        solver_settings(Evaluation::Fast, HessianMode::GaussNewton),
        [false, true],
    );
    check(&mut s, 21, "A1 jump, touch-down optimized, fast", TOL);
}

#[test]
fn a1_jump_both_optimized_fast() {
    let mut s = a1_jump(
        solver_settings(Evaluation::Fast, HessianMode::GaussNewton),
        [true, true],
    );
    check(&mut s, 22, "A1 jump, both optimized, fast", TOL);
}

// ~15 s each (dense LU of dimension 6450):
// `cargo test -p kairos-ocp --test newton_step_sto -- --ignored`.
#[test]
#[ignore]
fn a1_jump_lift_optimized_fd() {
    let mut s = a1_jump(
        solver_settings(Evaluation::FiniteDifference, HessianMode::GaussNewton),
        [true, false],
    );
    check(&mut s, 23, "A1 jump, lift-off optimized, FD", TOL);
}

// ~15 s each (dense LU of dimension 6450):
// `cargo test -p kairos-ocp --test newton_step_sto -- --ignored`.
#[test]
#[ignore]
fn a1_jump_both_optimized_fd() {
    let mut s = a1_jump(
        solver_settings(Evaluation::FiniteDifference, HessianMode::GaussNewton),
        [true, true],
    );
    check(&mut s, 24, "A1 jump, both optimized, FD", TOL);
}

// ~15 s each (dense LU of dimension 6450):
// `cargo test -p kairos-ocp --test newton_step_sto -- --ignored`.
#[test]
#[ignore]
fn a1_jump_both_optimized_exact_hessian_dwell_active() {
    // Flight 0.3 s against a 0.2995 s minimum: a stiff dwell barrier in phase 1.
    let mut s = a1_jump(
        solver_settings(Evaluation::Fast, HessianMode::Exact),
        [true, true],
    );
    s.set_min_dwell_times(&[0.02, 0.2995, 0.02]).unwrap();
    // Seen: forward 1.08e-10 relative (dlam of grid 12, entries ~7.6e4) with backward
    // errors of 7e-19 (Riccati) and 8e-19 (dense LU): conditioning, not a wrong block.
    check(
        &mut s,
        25,
        "A1 jump, both optimized, exact Hessian, dwell active",
        3e-10,
    );
    let q = s.lq().phases[1].qtt;
    assert!(q > 0.99, "flight dwell constraint not active: {q}");
}

/// Floating-base A1, T = 0.4 s, N = 8: the `phases` after the standing one,
/// each `(phase, event time, optimized)`.
fn three_switch(
    settings: SolverSettings,
    phases: &[(ContactPhase, f64, bool)],
    min_dwell: &[f64],
) -> OcpSolver<RbdRobot> {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    for (p, t, o) in phases {
        cs.push_back(*p, *t, *o).unwrap();
    }
    let mut q_weight = vec![1.0; 18];
    q_weight[0] = 0.0;
    let ocp = OcpSettings {
        horizon: 0.4,
        n_grids: 8,
        max_events: 4,
        cost: CostSettings {
            q_weight_terminal: vec![10.0; 18],
            q_weight_impact: vec![5.0; 18],
            q_weight,
            v_weight: vec![0.5; 18],
            v_weight_terminal: vec![2.0; 18],
            v_weight_impact: vec![1.0; 18],
            a_weight: vec![1e-2; 18],
            dv_weight_impact: vec![1e-2; 18],
            u_weight: vec![1e-3; 12],
            force_weight: 1e-4,
            impulse_weight: 1e-4,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut solver = OcpSolver::new(robot, ocp, settings, cs, &q).unwrap();
    solver.set_min_dwell_times(min_dwell).unwrap();
    let g = solver.grids().grids();
    assert!(g.iter().any(|g| g.kind == StageKind::Lift));
    assert!(g.iter().any(|g| g.kind == StageKind::Impact));
    assert!(g.iter().any(|g| g.switching.is_some()));
    let n_opt = phases.iter().filter(|p| p.2).count();
    assert!(n_opt >= 3);
    solver
}

/// Lift-off of all feet 0.1 s, touch-down 0.22 s, lift of the hind feet 0.31 s.
fn lift_touchdown_lift(settings: SolverSettings, min_dwell: &[f64]) -> OcpSolver<RbdRobot> {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let air = phase(&robot, &q, &[], 0.5);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let front = phase(&robot, &q, &[0, 2], 0.5);
    three_switch(
        settings,
        &[(air, 0.1, true), (ground, 0.22, true), (front, 0.31, true)],
        min_dwell,
    )
}

/// Dwell-time barrier curvature per phase (Qtt of the phase terms after the step).
fn phase_qtt(s: &OcpSolver<RbdRobot>) -> Vec<f64> {
    (0..=s.lq().num_events())
        .map(|k| s.lq().phases[k].qtt)
        .collect()
}

#[test]
fn three_switches_dwell_inactive_fast() {
    let mut s = lift_touchdown_lift(
        solver_settings(Evaluation::Fast, HessianMode::GaussNewton),
        &[0.01; 4],
    );
    check(&mut s, 31, "3 switches, dwell inactive, fast", TOL);
}

#[test]
fn three_switches_dwell_active_fast() {
    // Phase 2 (ground, 0.22 → 0.31) lasts 0.09 s against a 0.0895 s minimum.
    let mut s = lift_touchdown_lift(
        solver_settings(Evaluation::Fast, HessianMode::GaussNewton),
        &[0.01, 0.01, 0.0895, 0.01],
    );
    check(&mut s, 32, "3 switches, dwell active, fast", TOL);
    // Active: g = 5e-4 lies inside the slack floor √μ ≈ 3.2e-2 of the bound, so the
    // barrier curvature σ = w/s = μ/s² is at its maximum 1 and the stiffest phase term.
    let qtt = phase_qtt(&s);
    eprintln!("phase Qtt {qtt:?}");
    assert!(
        qtt[2] > 0.99,
        "dwell constraint of phase 2 not active: {qtt:?}"
    );
    assert!(
        qtt[2] > 5.0 * qtt[0].abs().max(qtt[1].abs()).max(qtt[3].abs()),
        "dwell constraint of phase 2 not the stiffest: {qtt:?}"
    );
}

#[test]
fn three_switches_dwell_active_fd() {
    let mut s = lift_touchdown_lift(
        solver_settings(Evaluation::FiniteDifference, HessianMode::GaussNewton),
        &[0.01, 0.1195, 0.01, 0.01],
    );
    check(&mut s, 33, "3 switches, flight dwell active, FD", TOL);
    let qtt = phase_qtt(&s);
    assert!(qtt[1] > 0.99, "flight dwell constraint not active: {qtt:?}");
}

#[test]
fn three_switches_exact_hessian() {
    let mut s = lift_touchdown_lift(
        solver_settings(Evaluation::Fast, HessianMode::Exact),
        &[0.05, 0.05, 0.05, 0.05],
    );
    check(&mut s, 34, "3 switches, exact Hessian", TOL);
}

#[test]
fn two_jump_pairs_three_optimized() {
    // Lift 0.08, touch-down 0.16, lift 0.24, touch-down 0.32 (fixed): two
    // switching constraints, three optimized times, one fixed event.
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let air = phase(&robot, &q, &[], 0.5);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let mut s = three_switch(
        solver_settings(Evaluation::Fast, HessianMode::GaussNewton),
        &[
            (air, 0.08, true),
            (ground, 0.16, true),
            (air, 0.24, true),
            (ground, 0.32, false),
        ],
        &[0.01, 0.0795, 0.01, 0.01, 0.01],
    );
    assert_eq!(
        s.grids()
            .grids()
            .iter()
            .filter(|g| g.switching.is_some())
            .count(),
        2
    );
    let r = check(&mut s, 35, "two lift/touch-down pairs", TOL);
    assert_eq!(r.dts[3].0, 0.0, "the fixed event moved");
}
