//! Stage-parallel evaluation gives the same iterate for 1 and 2 threads.

mod common;

use common::*;
use kairos_ocp::contact::ContactSequence;
use kairos_ocp::settings::{CostSettings, OcpSettings, SolverSettings};
use kairos_ocp::solver::OcpSolver;
use kairos_rbd::RootJoint;

fn run(threads: usize) -> Vec<Vec<f64>> {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let air = phase(&robot, &q, &[], 0.5);
    let mut landing = ground;
    for i in 0..4 {
        landing.positions[i][0] += 0.3;
    }
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    cs.push_back(air, 0.1, false).unwrap();
    cs.push_back(landing, 0.25, false).unwrap();
    let mut q_ref = q.clone();
    q_ref[0] += 0.3;
    let ocp = OcpSettings {
        horizon: 0.4,
        n_grids: 8,
        cost: CostSettings::a1_jump(q_ref),
        ..Default::default()
    };
    let settings = SolverSettings {
        max_iter: 3,
        n_threads: threads,
        ..Default::default()
    };
    let mut solver = OcpSolver::new(robot, ocp, settings, cs, &q).unwrap();
    solver.solve(&q, &vec![0.0; 18]);
    (0..solver.n_grids())
        .map(|i| {
            let s = solver.solution(i);
            [
                &s.q[..],
                &s.v[..],
                &s.u[..],
                &s.w[..],
                &s.lam[..],
                &s.nu_eq[..],
                &s.slack[..],
                &s.dual[..],
            ]
            .concat()
        })
        .collect()
}

#[test]
fn one_and_two_threads_agree() {
    let a = run(1);
    let b = run(2);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        // Each grid is evaluated by exactly the same code on its own data: bitwise equal.
        assert_eq!(x, y);
    }
}
