//! Digest of the bits of Riccati solutions on A1-shaped random problems (structured rows and
//! dense, fixed times and STO, every SIMD level): a kernel change that keeps every sum's order
//! keeps the digest. Ignored study: compare the printed digests of two builds.

mod riccati_common;

use kairos_ocp::lq::{LqProblem, LqSolution};
use kairos_ocp::riccati::{Isa, RiccatiSettings, RiccatiSolver};
use riccati_common::{Spec, impose_config_rows, kinds, random_problem};

fn fnv(h: &mut u64, x: f64) {
    for b in x.to_bits().to_le_bytes() {
        *h ^= b as u64;
        *h = h.wrapping_mul(0x100_0000_01b3);
    }
}

fn digest(lq: &LqProblem, isa: Isa, structured: bool) -> u64 {
    let mut r = RiccatiSolver::new(lq, RiccatiSettings::default()).unwrap();
    r.set_isa(isa);
    r.set_exploit_structure(structured);
    let mut sol = LqSolution::new(&lq.dims);
    r.solve(lq, 1e-9, &mut sol).unwrap();
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let n = lq.grids.len();
    for v in [&sol.dx, &sol.du, &sol.dlmd, &sol.dnu] {
        for c in &v[..n] {
            c.iter().for_each(|&x| fnv(&mut h, x));
        }
    }
    sol.dts
        .iter()
        .chain(&sol.ddur)
        .for_each(|&x| fnv(&mut h, x));
    for f in r.factors() {
        f.v.P
            .col_iter()
            .for_each(|c| c.iter().for_each(|&x| fnv(&mut h, x)));
        f.K.col_iter()
            .for_each(|c| c.iter().for_each(|&x| fnv(&mut h, x)));
    }
    h
}

#[test]
#[ignore]
fn solution_bits_digest() {
    for (nx, nu, nb, opt) in [
        (36, 12, 6, false),
        (36, 12, 6, true),
        (36, 12, 0, true),
        (12, 4, 3, true),
        (14, 5, 0, false),
    ] {
        let mut lq = random_problem(&Spec {
            nx,
            nu,
            kinds: kinds(&[5, 8, 8], &['L', 'I']),
            sc: vec![(11, nu.min(12))],
            opt: vec![opt, opt],
            dwell: opt,
            sto_cost: opt,
            seed: 11 + nx as u64,
        });
        if nb > 0 {
            impose_config_rows(&mut lq, nb);
        }
        for isa in Isa::available() {
            for structured in [true, false] {
                println!(
                    "nx {nx} nu {nu} nb {nb} sto {opt} {isa:?} structured {structured}: {:016x}",
                    digest(&lq, isa, structured)
                );
            }
        }
    }
}
