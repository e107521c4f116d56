//! The dense-KKT check with the default tolerance (1e-7 of the step scale),
//! on top of the oracle in `kkt_report.rs`.
#![allow(dead_code)]

use super::kkt_report::{dense_report, perturb};
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::solver::OcpSolver;

/// Moves the iterate off the standing point (seeded) and checks the Newton step.
pub fn dense_check(mut solver: OcpSolver<RbdRobot>, seed: u64) {
    perturb(&mut solver, seed);
    dense_check_here(&mut solver);
}

/// Newton direction at the current iterate vs the dense uncondensed KKT solve.
pub fn dense_check_here(solver: &mut OcpSolver<RbdRobot>) {
    let r = dense_report(solver);
    for (e, (a, x)) in r.dts.iter().enumerate() {
        eprintln!("switching time {e}: step {a:e} (dense {x:e})");
    }
    assert!(
        r.worst < 1e-7 * r.scale,
        "Newton step differs from the dense KKT solve: {:e} (scale {:e}) at {}",
        r.worst,
        r.scale,
        r.at
    );
    assert!(r.scale > 1e-3, "a trivial step proves nothing");
}
