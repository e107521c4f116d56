//! The solver's worker pool takes its pinning request from `SolverSettings`
//! and reports what it got.

mod common;

use common::*;
use kairos_ocp::contact::ContactSequence;
use kairos_ocp::settings::{OcpSettings, SolverSettings};
use kairos_ocp::solver::{OcpSolver, SetupError};
use kairos_rbd::RootJoint;
use kairos_rt::sched::StepStatus;

fn solver(
    settings: SolverSettings,
) -> Result<OcpSolver<impl kairos_ocp::robot::RobotModel>, SetupError> {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let cs = ContactSequence::new(4, ground, 2).unwrap();
    let ocp = OcpSettings {
        horizon: 0.2,
        n_grids: 4,
        ..Default::default()
    };
    OcpSolver::new(robot, ocp, settings, cs, &q)
}

#[test]
fn pinned_worker_is_reported() {
    let core = *kairos_rt::sched::allowed_cores().last().unwrap();
    let s = solver(SolverSettings {
        n_threads: 2,
        worker_cores: vec![core],
        ..Default::default()
    })
    .unwrap();
    let r = s.worker_reports();
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].core, Some(core));
    assert_eq!(r[0].pin, StepStatus::Applied);
    assert_eq!(r[0].fifo, StepStatus::NotRequested);

    let s = solver(SolverSettings::default()).unwrap();
    assert!(s.worker_reports().is_empty());
}

#[test]
fn core_count_must_match_threads() {
    let r = solver(SolverSettings {
        n_threads: 2,
        worker_cores: vec![0, 1],
        ..Default::default()
    });
    assert!(matches!(r, Err(SetupError::Settings(_))));
}

#[test]
fn worker_pool_settings_reach_the_pool() {
    // The pool rejects a prefault of more than half the stack: the fields are passed on.
    let r = solver(SolverSettings {
        n_threads: 2,
        worker_stack_bytes: 1 << 20,
        worker_prefault_stack_bytes: 1 << 20,
        ..Default::default()
    });
    assert!(matches!(r, Err(SetupError::Pool(_))), "{:?}", r.err());
    let s = solver(SolverSettings {
        n_threads: 2,
        worker_spin_us: 0,
        worker_stack_bytes: 1 << 20,
        worker_prefault_stack_bytes: 64 << 10,
        ..Default::default()
    });
    assert!(s.is_ok());
}
