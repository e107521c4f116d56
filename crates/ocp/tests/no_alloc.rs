//! `solve` allocates nothing after the first call (counting global allocator).

mod common;

use common::*;
use kairos_ocp::contact::ContactSequence;
use kairos_ocp::settings::{CostSettings, OcpSettings, SolverSettings};
use kairos_ocp::solver::OcpSolver;
use kairos_rbd::RootJoint;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.realloc(p, l, n) }
    }
}
#[global_allocator]
static A: Counting = Counting;

#[test]
fn solve_does_not_allocate_after_first_call() {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let air = phase(&robot, &q, &[], 0.5);
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    cs.push_back(air, 0.1, false).unwrap();
    cs.push_back(ground, 0.25, false).unwrap();
    let ocp = OcpSettings {
        horizon: 0.4,
        n_grids: 8,
        cost: CostSettings::a1_jump(q.clone()),
        ..Default::default()
    };
    let settings = SolverSettings {
        max_iter: 2,
        ..Default::default()
    };
    let mut solver = OcpSolver::new(robot, ocp, settings, cs, &q).unwrap();
    let v = vec![0.0; 18];
    solver.solve(&q, &v);
    let before = ALLOCS.load(Ordering::SeqCst);
    solver.solve(&q, &v);
    solver.solve(&q, &v);
    let after = ALLOCS.load(Ordering::SeqCst);
    assert_eq!(
        after - before,
        0,
        "solve allocated {} times",
        after - before
    );
    assert!(solver.stats().iterations >= 1);
}
