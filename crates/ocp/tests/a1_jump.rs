//! The offline A1 forward jump of issue #3 (robotoc-notes §6: T = 0.8 s, N = 20,
//! standing → flight at 0.2 s → touch-down at 0.5 s → standing, landing 0.6 m
//! ahead), solved from the standing initial guess with a fixed barrier 1e-3:
//! with robotoc's cost, and with the terminal cost of a jump that ends standing.
//! All ignored (each solve ~5–10 s in release with 2 threads):
//! `cargo test --release -p kairos-ocp --test a1_jump -- --ignored --nocapture`.

mod common;

use common::jump::{Jump, JumpEnd, assert_inequalities_hold, describe_end, landing_foot_errors};
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::settings::{HessianMode, OcpSettings, SolverSettings};
use kairos_ocp::solver::OcpSolver;
use kairos_ocp::status::SolveStatus;

/// Terminal weight on the joint angles towards the standing posture in the
/// test-local variant (robotoc: 0.01, the stage weight).
const STANDING_TERMINAL_JOINT_WEIGHT: f64 = 1000.0;

/// The variant: the horizon ends 0.3 s after touch-down, so robotoc's terminal
/// cost (tuned for a receding horizon, base x unweighted) lets the landing end
/// crouched with the legs reaching forward. Weighting the terminal joints
/// towards the standing posture makes the jump end standing on the landed feet,
/// which puts the base over them (feet fixed + standing joints = the start pose
/// moved by the footprint).
fn ends_standing(ocp: &mut OcpSettings) {
    for w in &mut ocp.cost.q_weight_terminal[6..] {
        *w = STANDING_TERMINAL_JOINT_WEIGHT;
    }
}

/// Solves the forward jump (exact Hessian below KKT 1, 2 threads) and asserts
/// what issue #3 asks of every solve: converged to KKT < 1e-6 within 100
/// iterations, inequalities hold, landing feet within 1 mm of their targets.
/// Gauss–Newton alone reaches KKT ~0.5 and then oscillates between 0.3 and 8
/// for either cost (the multiplier curvature it drops is large here).
fn solve_forward_jump(edit: impl FnOnce(&mut OcpSettings)) -> (OcpSolver<RbdRobot>, JumpEnd) {
    let settings = SolverSettings {
        kkt_tol: 1e-6,
        max_iter: 100,
        hessian: HessianMode::Exact,
        n_threads: 2,
        ..Default::default()
    };
    let (mut solver, q0, targets) = Jump::FORWARD.solver(settings, edit);
    assert_eq!(solver.n_grids(), 23);
    let t = std::time::Instant::now();
    let status = solver.solve(&q0, &[0.0; 18]);
    let st = solver.stats();
    eprintln!(
        "status {status:?} iterations {} kkt {:e} cost {:.4} ({:.1} s)",
        st.iterations,
        st.kkt_error,
        solver.cost(),
        t.elapsed().as_secs_f64()
    );
    eprintln!("kkt history {:?}", st.kkt_history);
    assert_eq!(status, SolveStatus::Solved);
    assert!(st.kkt_error < 1e-6);
    assert!(st.iterations <= 100);
    let cones = assert_inequalities_hold(&solver);
    assert!(cones >= 4 * 10, "{cones} friction cones checked");
    let (at_touchdown, at_end) = landing_foot_errors(&solver, &targets);
    eprintln!("landing feet off by {at_touchdown:.2e} m at touch-down, {at_end:.2e} m at the end");
    assert!(
        at_touchdown < 1e-3,
        "landing foot {at_touchdown:e} m from its target"
    );
    let end = describe_end(&solver, &q0, &targets);
    (solver, end)
}

/// robotoc's cost (§6.2, also the MPC's): the base x is unweighted and the
/// optimum lands crouched (base ~14 cm low) with the legs reaching forward,
/// 0.564 m ahead. Asserted: a forward jump that ends inside the landing support.
#[test]
#[ignore]
fn a1_forward_jump_converges() {
    let (_, end) = solve_forward_jump(|_| {});
    assert!(end.base_travel > 0.5, "base travelled {}", end.base_travel);
    assert!(end.com_in_support, "CoM outside the landing support");
}

/// The variant ([`ends_standing`]): the "the base travels 0.6 ± 0.02 m",
/// for the base and the CoM, and the jump ends standing (joints within 0.02 rad
/// of the standing posture, base within 1 cm of its standing height).
#[test]
#[ignore]
fn a1_forward_jump_ending_standing_travels_0_6() {
    let (_, end) = solve_forward_jump(ends_standing);
    for (what, x) in [("base", end.base_travel), ("CoM", end.com_travel)] {
        assert!(
            (x - Jump::FORWARD.length).abs() <= 0.02,
            "{what} travelled {x} m"
        );
    }
    assert!(
        end.joint_deviation < 0.02,
        "joints {} rad from standing",
        end.joint_deviation
    );
    let z0 = common::standing_q(true)[2];
    assert!(
        (end.base_z - z0).abs() < 0.01,
        "base ends at z {}",
        end.base_z
    );
    assert!(end.com_in_support && end.com_from_support_centre.abs() < 0.02);
}

/// Settings of the offline STO solve: switching times frozen (§III-C penalty)
/// until the fixed-time problem is solved to 1e-4, exact Hessian below KKT 100.
fn sto_settings() -> SolverSettings {
    SolverSettings {
        kkt_tol: 1e-6,
        max_iter: 150,
        hessian: HessianMode::Exact,
        exact_hessian_below: 100.0,
        n_threads: 2,
        sto_reg: kairos_ocp::sto::StoRegSettings {
            mode: kairos_ocp::sto::StoRegMode::KktThreshold,
            kkt_threshold: 1e-4,
            ..Default::default()
        },
        ..Default::default()
    }
}

/// Offline jump with optimized lift-off and touch-down from three guesses;
/// minimum dwell times of robotoc's MPCJump at init: [T/N, 0.2, 0.2]. After
/// each converged solve the grids are re-discretized from the nominal grid at
/// the new times and the solve repeated, so all guesses end on one problem.
/// ~5 min with 2 threads: `cargo test -p kairos-ocp --test a1_jump sto -- --ignored`.
#[test]
#[ignore]
fn a1_forward_jump_sto_converges_from_three_guesses() {
    let v0 = vec![0.0; 18];
    let mut optima = Vec::new();
    let mut results = Vec::new();
    for (tl, td) in [(0.2, 0.5), (0.15, 0.45), (0.25, 0.55)] {
        let fixed_settings = SolverSettings {
            exact_hessian_below: 1.0,
            ..sto_settings()
        };
        let jump = Jump {
            t_lift: tl,
            t_touchdown: td,
            ..Jump::FORWARD
        };
        let (mut fixed, q0, _) = jump.solver(fixed_settings, |_| {});
        let fs = fixed.solve(&q0, &v0);
        eprintln!(
            "fixed ({tl}, {td}): {fs:?} in {} iterations, KKT {:e}",
            fixed.stats().iterations,
            fixed.stats().kkt_error
        );
        let fixed_cost = fixed.cost();
        let sto = Jump { sto: true, ..jump };
        let (mut solver, q0, targets) = sto.solver(sto_settings(), |_| {});
        solver.set_min_dwell_times(&[0.04, 0.2, 0.2]).unwrap();
        let mut status = solver.solve(&q0, &v0);
        let mut iters = solver.stats().iterations;
        // Grid counts from the nominal grid at the converged times, then re-solve
        // (robotoc's mesh refinement), so that every guess ends on the same problem.
        for _ in 0..3 {
            if status != SolveStatus::Solved || !solver.rediscretize().unwrap() {
                break;
            }
            status = solver.solve(&q0, &v0);
            iters += solver.stats().iterations;
        }
        let st = solver.stats();
        let ts = solver.switching_times().to_vec();
        eprintln!(
            "guess ({tl}, {td}): {status:?} in {iters} iterations ({} grids), KKT {:e}, times {ts:?}, cost {} (fixed {fixed_cost})",
            solver.n_grids(),
            st.kkt_error,
            solver.cost()
        );
        results.push((tl, td, fs, status, st.kkt_error, solver.cost(), fixed_cost));
        let (e, _) = landing_foot_errors(&solver, &targets);
        assert!(e < 1e-3, "landing foot {e:e} m off");
        optima.push(ts);
    }
    for &(tl, td, fs, status, kkt, cost, fixed_cost) in &results {
        assert_eq!(status, SolveStatus::Solved, "STO from ({tl}, {td})");
        assert!(kkt < 1e-6);
        // The fixed-time solve at (0.15, 0.45) does not converge (KKT ~10 after
        // 150 iterations; a known limitation, reported): there its cost is
        // that of its last iterate.
        eprintln!("fixed ({tl}, {td}) {fs:?}: cost {fixed_cost} vs STO {cost}");
        assert!(
            cost <= fixed_cost,
            "STO cost above the fixed-time cost at ({tl}, {td})"
        );
    }
    for o in &optima[1..] {
        for (a, b) in o.iter().zip(&optima[0]) {
            assert!(
                (a - b).abs() < 5e-3,
                "optimal switching times differ: {o:?} vs {:?}",
                optima[0]
            );
        }
    }
}
