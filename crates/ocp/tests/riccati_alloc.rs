//! The Riccati solve allocates nothing after warm-up (A1-sized data, with STO and a switching
//! constraint).

mod riccati_common;

use kairos_ocp::lq::LqSolution;
use kairos_ocp::riccati::{RiccatiSettings, RiccatiSolver};
use riccati_common::{Spec, kinds, random_problem};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn riccati_solve_allocates_nothing_after_warm_up() {
    let spec = Spec {
        nx: 36,
        nu: 12,
        kinds: kinds(&[5, 8, 8], &['L', 'I']),
        sc: vec![(11, 12)],
        opt: vec![true, true],
        dwell: true,
        sto_cost: true,
        seed: 11,
    };
    let lq = random_problem(&spec);
    let mut r = RiccatiSolver::new(&lq, RiccatiSettings::default()).unwrap();
    let mut sol = LqSolution::new(&lq.dims);
    assert!(r.solve(&lq, 0.0, &mut sol).unwrap().is_solved());
    let before = ALLOCS.load(Ordering::Relaxed);
    for reg in [0.0, 1e30, 0.0] {
        assert!(r.solve(&lq, reg, &mut sol).unwrap().is_solved());
    }
    let after = ALLOCS.load(Ordering::Relaxed);
    assert_eq!(after - before, 0, "allocations in warm solves");
    assert!(sol.dts[..2].iter().all(|t| t.is_finite()));
}
