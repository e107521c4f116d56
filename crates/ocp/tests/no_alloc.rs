//! `solve` allocates nothing after the first call (kairos-testing's counting allocator), on
//! one thread and on two (the pool worker's allocations counted too).

mod common;

use common::hooked::Hooked;
use common::jump::Jump;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::settings::SolverSettings;
use kairos_ocp::solver::OcpSolver;
use kairos_testing::{CountingAlloc, count_allocations, count_tracked};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

/// The A1 whose every query marks the calling thread as tracked, so that the
/// solver's pool workers (which evaluate stages through it) are counted by
/// `count_tracked`. Marking is a thread-local flag write: it allocates nothing.
fn tracked(robot: RbdRobot) -> Hooked {
    Hooked {
        robot,
        hook: track_current_thread,
    }
}

thread_local! {
    static TEST_THREAD: Cell<bool> = const { Cell::new(false) };
}
/// Robot queries made by threads other than the test's (the pool worker).
static WORKER_CALLS: AtomicUsize = AtomicUsize::new(0);

fn track_current_thread() {
    kairos_testing::track_current_thread();
    if !TEST_THREAD.with(|t| t.get()) {
        WORKER_CALLS.fetch_add(1, Ordering::Relaxed);
    }
}

/// Every inequality of the hop, the impulse friction cone included.
fn with_impulse_cone(o: &mut kairos_ocp::settings::OcpSettings) {
    o.constraints.impulse_friction_cone = true;
}

fn settings(n_threads: usize) -> SolverSettings {
    SolverSettings {
        max_iter: 2,
        n_threads,
        ..Default::default()
    }
}

#[test]
fn solve_does_not_allocate_after_first_call() {
    // A hop in place (T 0.4 s, N 8).
    let (mut solver, q, _) = Jump::short(0.0).solver(settings(1), with_impulse_cone);
    let v = vec![0.0; 18];
    solver.solve(&q, &v);
    let n = count_allocations(|| {
        solver.solve(&q, &v);
        solver.solve(&q, &v);
    });
    assert_eq!(n, 0, "solve allocated {n} times");
    assert!(solver.stats().iterations >= 1);
}

/// With a pool worker: its stage evaluations are counted as well.
#[test]
fn solve_on_two_threads_does_not_allocate_after_first_call() {
    TEST_THREAD.with(|t| t.set(true));
    let mut p = Jump::short(0.0).problem();
    with_impulse_cone(&mut p.ocp);
    let mut solver = OcpSolver::new(tracked(p.robot), p.ocp, settings(2), p.cs, &p.q0).unwrap();
    let (q, v) = (p.q0, vec![0.0; 18]);
    // Warm up until the worker has evaluated stages (and so is tracked).
    for _ in 0..100 {
        solver.solve(&q, &v);
        if WORKER_CALLS.load(Ordering::Relaxed) > 0 {
            break;
        }
    }
    assert!(
        WORKER_CALLS.load(Ordering::Relaxed) > 0,
        "the pool worker never ran"
    );
    let before = WORKER_CALLS.load(Ordering::Relaxed);
    let n = count_tracked(|| {
        solver.solve(&q, &v);
        solver.solve(&q, &v);
    });
    assert_eq!(n, 0, "solve on 2 threads allocated {n} times");
    let worker = WORKER_CALLS.load(Ordering::Relaxed) - before;
    eprintln!("worker robot queries in the counted solves: {worker}");
    assert!(solver.stats().iterations >= 1);
}
