//! The Riccati solve allocates nothing after warm-up (A1-sized data, with STO and a switching
//! constraint).

mod riccati_common;

use kairos_ocp::lq::LqSolution;
use kairos_ocp::riccati::{RiccatiSettings, RiccatiSolver};
use kairos_testing::{CountingAlloc, count_allocations};
use riccati_common::{Spec, kinds, random_problem};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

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
    let n = count_allocations(|| {
        for reg in [0.0, 1e30, 0.0] {
            assert!(r.solve(&lq, reg, &mut sol).unwrap().is_solved());
        }
    });
    assert_eq!(n, 0, "allocations in warm solves");
    assert!(sol.dts[..2].iter().all(|t| t.is_finite()));
}
