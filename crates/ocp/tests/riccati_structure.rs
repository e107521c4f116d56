//! The backward pass on the configuration-row pattern of the state equation (structured
//! products for the q rows of `[A B]`) against the dense products and the dense KKT oracle.

mod riccati_common;

use kairos_ocp::dense_kkt::solve_dense;
use kairos_ocp::lq::{LqProblem, LqSolution};
use kairos_ocp::riccati::{Isa, RiccatiSettings, RiccatiSolver, RiccatiStatus};
use riccati_common::{Spec, impose_config_rows, kinds, random_problem, rel_diff};

fn solve(lq: &LqProblem, isa: Isa, structured: bool) -> LqSolution {
    let mut r = RiccatiSolver::new(lq, RiccatiSettings { max_dts: 1e6 }).unwrap();
    r.set_isa(isa);
    r.set_exploit_structure(structured);
    let mut sol = LqSolution::new(&lq.dims);
    let st = r.solve(lq, 0.0, &mut sol).unwrap();
    assert_eq!(st, RiccatiStatus::Solved { capped_events: 0 });
    sol
}

fn dense(lq: &LqProblem) -> LqSolution {
    let mut sol = LqSolution::new(&lq.dims);
    let res = solve_dense(lq, 0.0, &mut sol);
    assert!(res < 1e-10, "dense LU residual {res}");
    sol
}

/// Jump-shaped problem (lift, flight, impulse, landing; switching constraint; both times free).
fn problem(nx: usize, nu: usize, seed: u64) -> LqProblem {
    random_problem(&Spec {
        nx,
        nu,
        kinds: kinds(&[3, 4, 3], &['L', 'I']),
        sc: vec![(5, nu.min(3))],
        opt: vec![true, true],
        dwell: true,
        sto_cost: true,
        seed,
    })
}

#[test]
fn structured_rows_match_the_dense_products_and_the_kkt_oracle() {
    // (nx, nu, leading block): no block (fixed base), small blocks, the A1's 6 of 18
    for (nx, nu, nb) in [(8, 3, 0), (8, 3, 1), (8, 3, 2), (12, 4, 3), (36, 12, 6)] {
        let mut lq = problem(nx, nu, 7 + nb as u64);
        impose_config_rows(&mut lq, nb);
        let ds = dense(&lq);
        for isa in Isa::available() {
            let st = solve(&lq, isa, true);
            let dn = solve(&lq, isa, false);
            let d_dense = rel_diff(&lq, &st, &ds);
            let d_prod = rel_diff(&lq, &st, &dn);
            eprintln!(
                "nx {nx} nb {nb} {isa:?}: vs dense KKT {d_dense:e}, vs dense products {d_prod:e}"
            );
            assert!(d_dense < 1e-10, "nx {nx} nb {nb} {isa:?}: {d_dense:e}");
            assert!(d_prod < 1e-10, "nx {nx} nb {nb} {isa:?}: {d_prod:e}");
        }
    }
}

#[test]
fn an_entry_off_the_pattern_grows_the_block_or_falls_back() {
    // nv = 6, block 1: an entry in A_qq far from the block (dense fallback), one in A_qv that
    // widens the block to 3, one in B_q (dense fallback)
    for (what, r, c) in [("a_qq", 5, 0), ("a_qv", 2, 7), ("b_q", 3, 1)] {
        let mut lq = problem(12, 4, 21);
        impose_config_rows(&mut lq, 1);
        for g in lq.grids.iter_mut() {
            if what == "b_q" {
                g.b[(r, c)] = 0.3;
            } else {
                g.a[(r, c)] = 0.3;
            }
        }
        let ds = dense(&lq);
        for isa in Isa::available() {
            let d = rel_diff(&lq, &solve(&lq, isa, true), &ds);
            assert!(d < 1e-10, "{what} {isa:?}: {d:e}");
        }
    }
}
