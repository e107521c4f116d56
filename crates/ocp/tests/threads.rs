//! Stage-parallel evaluation gives the same iterate for 1 and 2 threads, and the Riccati pass
//! that overlaps it gives the same direction as the serial pass after the evaluation.

mod common;

use common::jump::Jump;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::settings::SolverSettings;
use kairos_ocp::solver::OcpSolver;

fn run(threads: usize, sto: bool) -> Vec<Vec<f64>> {
    let settings = SolverSettings {
        max_iter: 3,
        n_threads: threads,
        ..Default::default()
    };
    // With the impulse friction cone: its rows are evaluated in parallel too.
    let jump = Jump {
        sto,
        ..Jump::short(0.3)
    };
    let (mut solver, q, _) = jump.solver(settings, |o| {
        o.constraints.impulse_friction_cone = true;
    });
    solver.solve(&q, &[0.0; 18]);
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
    for sto in [false, true] {
        let a = run(1, sto);
        let b = run(2, sto);
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            // Each grid is evaluated by exactly the same code on its own data: bitwise equal.
            assert_eq!(x, y, "sto {sto}");
        }
    }
}

/// Every entry of the LQ solution (directions, costates, multipliers, switching times).
fn lq_direction(solver: &OcpSolver<RbdRobot>) -> Vec<f64> {
    let s = solver.lq_solution();
    let n = solver.n_grids();
    let cols = [&s.dx, &s.du, &s.dlmd, &s.dnu];
    let mut out: Vec<f64> = cols
        .iter()
        .flat_map(|c| c[..n].iter().flat_map(|x| x.iter().copied()))
        .collect();
    out.extend_from_slice(&s.dts);
    out.extend_from_slice(&s.ddur);
    out
}

#[test]
fn overlapped_riccati_pass_equals_the_serial_pass() {
    for sto in [false, true] {
        for threads in [1, 2] {
            let settings = SolverSettings {
                max_iter: 2,
                n_threads: threads,
                ..Default::default()
            };
            let jump = Jump {
                sto,
                ..Jump::short(0.3)
            };
            let (mut solver, q, _) = jump.solver(settings, |_| {});
            solver.solve(&q, &[0.0; 18]);
            for _ in 0..20 {
                // the backward pass runs on the caller while the grids are evaluated
                solver.newton_direction().unwrap();
                let overlapped = lq_direction(&solver);
                // the serial pass on the same evaluation
                solver.evaluate().unwrap();
                solver.riccati_pass().unwrap();
                let serial = lq_direction(&solver);
                assert!(overlapped.iter().any(|&x| x != 0.0));
                assert_eq!(overlapped, serial, "sto {sto}, {threads} thread(s)");
            }
        }
    }
}
