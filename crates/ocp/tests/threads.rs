//! Stage-parallel evaluation gives the same iterate for 1 and 2 threads.

mod common;

use common::jump::Jump;
use kairos_ocp::settings::SolverSettings;

fn run(threads: usize) -> Vec<Vec<f64>> {
    let settings = SolverSettings {
        max_iter: 3,
        n_threads: threads,
        ..Default::default()
    };
    // With the impulse friction cone: its rows are evaluated in parallel too.
    let (mut solver, q, _) = Jump::short(0.3).solver(settings, |o| {
        o.constraints.impulse_friction_cone = true;
    });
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
