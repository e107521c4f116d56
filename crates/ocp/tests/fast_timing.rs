//! Thread-CPU study of the fast stage evaluation on the A1 jump (23 grids):
//! per-grid time of the analytical Jacobian and of the whole evaluation
//! (Jacobian + condensing), medians over repetitions.
//! `cargo test -p kairos-ocp --release --test fast_timing -- --ignored --nocapture`
//! (`FAST_TIMING_REPS=n` sets the repetitions, e.g. 5 under callgrind).

mod common;

use common::*;
use kairos_ocp::contact::ContactSequence;
use kairos_ocp::grid::StageKind;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::settings::{CostSettings, OcpSettings, SolverSettings};
use kairos_ocp::solver::OcpSolver;
use kairos_rbd::RootJoint;

use kairos_rt::clock::thread_cpu_s as cpu_now;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

pub fn jump() -> OcpSolver<RbdRobot> {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let air = phase(&robot, &q, &[], 0.5);
    let mut landing = ground;
    for i in 0..4 {
        landing.positions[i][0] += 0.6;
    }
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    cs.push_back(air, 0.2, false).unwrap();
    cs.push_back(landing, 0.5, false).unwrap();
    let mut q_ref = q.clone();
    q_ref[0] += 0.6;
    let ocp = OcpSettings {
        horizon: 0.8,
        n_grids: 20,
        cost: CostSettings::a1_jump(q_ref),
        ..Default::default()
    };
    let settings = SolverSettings {
        max_iter: 5,
        ..Default::default()
    };
    let mut s = OcpSolver::new(robot, ocp, settings, cs, &q).unwrap();
    s.solve(&q, &[0.0; 18]);
    assert_eq!(s.n_grids(), 23);
    s
}

#[test]
#[ignore = "timing study"]
fn fast_evaluation_cpu_time() {
    let solver = jump();
    let n = solver.n_grids();
    let m = &solver.model;
    let cs = solver.contact_sequence().clone();
    // Fewer repetitions for an instruction count under callgrind.
    let reps = std::env::var("FAST_TIMING_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    let (mut tot_j, mut tot_e) = (0.0, 0.0);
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
        let s = solver.solution(i);
        let mut d = m.new_data();
        let mut lq = solver.lq().grids[i].clone();
        let nxt = next.map(|x| (&x.q[..], &x.v[..]));
        let mut tj = Vec::with_capacity(reps);
        let mut te = Vec::with_capacity(reps);
        for _ in 0..reps {
            let t0 = cpu_now();
            m.analytic_jacobian(&mut d, &g, &cs, s, nxt);
            let t1 = cpu_now();
            m.eval_fast(&mut d, &g, &cs, prev, s, next, &mut lq)
                .unwrap();
            let t2 = cpu_now();
            tj.push(t1 - t0);
            te.push(t2 - t1);
        }
        let (j, e) = (median(tj), median(te));
        tot_j += j;
        tot_e += e;
        eprintln!(
            "grid {i:2} {:?} nf {} switching {:?}: jacobian {:.1} us, eval_fast {:.1} us",
            g.kind,
            d.layout.nf,
            g.switching,
            1e6 * j,
            1e6 * e
        );
    }
    eprintln!(
        "sum over {n} grids: jacobian {:.3} ms, eval_fast (jacobian + condensing) {:.3} ms",
        1e3 * tot_j,
        1e3 * tot_e
    );
}
