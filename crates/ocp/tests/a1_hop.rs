//! A cheap default-run cousin of the offline A1 jump: a hop in place
//! (T = 0.4 s, N = 10, lift-off at 0.1 s, touch-down at 0.25 s on the
//! starting footprint), solved from the standing guess.

mod common;

use common::*;
use kairos_ocp::contact::ContactSequence;
use kairos_ocp::grid::StageKind;
use kairos_ocp::settings::{CostSettings, HessianMode, OcpSettings, SolverSettings};
use kairos_ocp::solver::OcpSolver;
use kairos_ocp::status::SolveStatus;
use kairos_rbd::RootJoint;

#[test]
fn a1_hop_in_place_converges() {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let air = phase(&robot, &q, &[], 0.5);
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    cs.push_back(air, 0.1, false).unwrap();
    cs.push_back(ground, 0.25, false).unwrap();
    let mut ocp = OcpSettings {
        horizon: 0.4,
        n_grids: 10,
        cost: CostSettings::a1_jump(q.clone()),
        ..Default::default()
    };
    ocp.constraints.impulse_friction_cone = false;
    let settings = SolverSettings {
        kkt_tol: 1e-6,
        max_iter: 60,
        hessian: HessianMode::Exact,
        n_threads: 2,
        ..Default::default()
    };
    let mut solver = OcpSolver::new(robot, ocp, settings, cs, &q).unwrap();
    let v0 = vec![0.0; 18];
    let status = solver.solve(&q, &v0);
    let st = solver.stats();
    eprintln!(
        "status {status:?} iterations {} kkt {:e}\nhistory {:?}",
        st.iterations, st.kkt_error, st.kkt_history
    );
    assert_eq!(status, SolveStatus::Solved);
    assert!(st.kkt_error < 1e-6);
    // Inequalities hold, feet land where they stood.
    let n = solver.n_grids();
    for i in 0..n {
        let d = solver.stage_data(i);
        for k in 0..d.layout.n_ineq {
            assert!(d.r[d.layout.row_ineq() + k] <= 1e-6, "grid {i} row {k}");
        }
    }
    let ig = (0..n)
        .find(|&i| solver.grids().grid(i).kind == StageKind::Impact)
        .unwrap();
    let feet = foot_positions(&solver.model.robot, &solver.solution(ig).q);
    let start = foot_positions(&solver.model.robot, &q);
    for (f, t) in feet.iter().zip(&start) {
        let e = ((f[0] - t[0]).powi(2) + (f[1] - t[1]).powi(2) + (f[2] - t[2]).powi(2)).sqrt();
        assert!(e < 1e-3, "landing foot {e:e} m off");
    }
}
