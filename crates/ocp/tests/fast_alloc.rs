//! The fast stage evaluation allocates nothing after the stage data exist
//! (kairos-testing's per-thread counter: the solver runs on this thread, and
//! libtest's own threads no longer count): every grid kind of a jump with a
//! switching constraint and free switching times (STO terms), all
//! inequalities, frame and CoM costs; and whole solver iterations with
//! `Evaluation::Fast`.

mod common;

use common::*;
use kairos_ocp::contact::ContactSequence;
use kairos_ocp::grid::StageKind;
use kairos_ocp::settings::{
    ConstraintSettings, CostSettings, Evaluation, FrameCost, OcpSettings, PointCost, SolverSettings,
};
use kairos_ocp::solver::OcpSolver;
use kairos_rbd::RootJoint;
use kairos_testing::{CountingAlloc, count_allocations};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

#[test]
fn fast_evaluation_does_not_allocate() {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let air = phase(&robot, &q, &[], 0.5);
    let mut landing = ground;
    for i in 0..4 {
        landing.positions[i][0] += 0.3;
    }
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    cs.push_back(air, 0.15, true).unwrap();
    cs.push_back(landing, 0.3, true).unwrap();
    let mut cost = CostSettings::a1_jump(q.clone());
    cost.frames.push(FrameCost {
        frame: robot.contact_frames[0],
        reference: [0.2, 0.1, 0.0],
        weight: [1.0; 3],
        weight_terminal: [1.0; 3],
        weight_impact: [1.0; 3],
    });
    cost.com = Some(PointCost {
        reference: [0.1, 0.0, 0.3],
        weight: [1.0; 3],
        weight_terminal: [1.0; 3],
        weight_impact: [1.0; 3],
    });
    let ocp = OcpSettings {
        horizon: 0.5,
        n_grids: 10,
        cost,
        constraints: ConstraintSettings {
            joint_position: true,
            joint_velocity: true,
            joint_torque: true,
            friction_cone: true,
            impulse_friction_cone: true,
        },
        ..Default::default()
    };
    let settings = SolverSettings {
        max_iter: 2,
        evaluation: Evaluation::Fast,
        ..Default::default()
    };
    let mut solver = OcpSolver::new(robot, ocp, settings, cs, &q).unwrap();
    let v0 = vec![0.0; 18];
    solver.solve(&q, &v0);

    // Each grid on its own stage data (created before counting).
    let n = solver.n_grids();
    let m = &solver.model;
    let cs = solver.contact_sequence().clone();
    let mut datas: Vec<_> = (0..n).map(|_| m.new_data()).collect();
    let mut lqs = solver.lq().grids[..n].to_vec();
    let mut kinds = Vec::with_capacity(8);
    let mut switching = false;
    let mut sto = false;
    let allocs = count_allocations(|| {
        for i in 0..n {
            let g = *solver.grids().grid(i);
            let next = if g.kind == StageKind::Terminal {
                None
            } else {
                Some(solver.solution(i + 1))
            };
            let prev = if i > 0 {
                Some(solver.solution(i - 1))
            } else {
                None
            };
            m.eval_fast(
                &mut datas[i],
                &g,
                &cs,
                prev,
                solver.solution(i),
                next,
                &mut lqs[i],
            )
            .unwrap();
            if !kinds.contains(&g.kind) {
                kinds.push(g.kind);
            }
            switching |= g.switching.is_some();
            sto |= datas[i].has_sto;
        }
    });
    assert_eq!(allocs, 0, "eval_fast allocated");
    assert_eq!(kinds.len(), 4, "all grid kinds evaluated: {kinds:?}");
    assert!(switching, "a switching-constraint grid was evaluated");
    assert!(sto, "STO terms were evaluated");

    // Whole iterations through the solver.
    let allocs = count_allocations(|| {
        solver.solve(&q, &v0);
        solver.newton_direction().unwrap();
    });
    assert_eq!(allocs, 0, "solver iterations with the fast path allocated");
}
