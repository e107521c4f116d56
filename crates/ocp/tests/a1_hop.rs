//! A cheap default-run cousin of the offline A1 jump: a hop in place
//! (T = 0.4 s, N = 10, lift-off at 0.1 s, touch-down at 0.25 s on the
//! starting footprint), solved from the standing guess.

mod common;

use common::jump::{Jump, assert_inequalities_hold, landing_foot_errors};
use kairos_ocp::settings::{HessianMode, SolverSettings};
use kairos_ocp::solver::OcpSolver;
use kairos_ocp::status::SolveStatus;

fn hop_solver() -> (OcpSolver<kairos_ocp::rbd_robot::RbdRobot>, Vec<f64>) {
    let settings = SolverSettings {
        kkt_tol: 1e-6,
        max_iter: 60,
        hessian: HessianMode::Exact,
        n_threads: 2,
        ..Default::default()
    };
    let (solver, q, _) = Jump {
        n_grids: 10,
        ..Jump::short(0.0)
    }
    .solver(settings, |_| {});
    (solver, q)
}

#[test]
fn a1_hop_in_place_converges() {
    let (mut solver, q) = hop_solver();
    let v0 = vec![0.0; 18];
    let status = solver.solve(&q, &v0);
    let st = solver.stats();
    eprintln!(
        "status {status:?} iterations {} kkt {:e}\nhistory {:?}",
        st.iterations, st.kkt_error, st.kkt_history
    );
    assert_eq!(status, SolveStatus::Solved);
    assert!(st.kkt_error < 1e-6);
    // Inequalities hold (also recomputed from the primal variables), feet land
    // where they stood.
    assert!(assert_inequalities_hold(&solver) > 0);
    let start = common::foot_positions(&solver.model.robot, &q);
    let (e, _) = landing_foot_errors(&solver, &start);
    assert!(e < 1e-3, "landing foot {e:e} m off");
}

/// Mesh refinement after convergence: phases whose step exceeds 0.03 s get
/// more grids, the interpolated solution re-converges in a few iterations.
#[test]
fn a1_hop_mesh_refinement() {
    let (mut solver, q) = hop_solver();
    let v0 = vec![0.0; 18];
    assert_eq!(solver.solve(&q, &v0), SolveStatus::Solved);
    let n0 = solver.n_grids();
    let t_events: Vec<f64> = (0..solver.grids().n_events())
        .map(|e| solver.grids().grid(solver.grids().event_grid(e)).t)
        .collect();
    assert!(solver.grids().max_dt() > 0.03);
    assert!(solver.refine_mesh(0.03).unwrap());
    let g = solver.grids();
    assert!(g.len() > n0, "{} grids, before {n0}", g.len());
    assert!(g.max_dt() <= 0.03 + 1e-12);
    for (e, t) in t_events.iter().enumerate() {
        assert!(
            (g.grid(g.event_grid(e)).t - t).abs() < 1e-12,
            "event {e} moved"
        );
    }
    // The interpolated trajectory is close: few iterations to re-converge.
    assert_eq!(solver.solve(&q, &v0), SolveStatus::Solved);
    let st = solver.stats();
    eprintln!(
        "refined: {} grids, {} iterations, KKT {:e}",
        solver.n_grids(),
        st.iterations,
        st.kkt_error
    );
    assert!(st.kkt_error < 1e-6);
    assert!(
        st.iterations <= 12,
        "{} iterations after refinement",
        st.iterations
    );
    assert!(!solver.refine_mesh(0.03).unwrap(), "a refined mesh stays");
}
