//! Timing study of the Riccati solve on the A1 jump shape (ignored; run with
//! `cargo test --release -p kairos-ocp --test riccati_timing -- --ignored --nocapture`).
//! Prints the minimum and median thread-CPU time over many solves: the minimum filters
//! interference from other processes on a shared machine, the median shows it. Times every
//! kernel level of the CPU; `KAIROS_SIMD=avx2` starts at AVX2 (e.g. to profile it alone).

mod riccati_common;

use kairos_ocp::lq::LqSolution;
use kairos_ocp::riccati::{Isa, RiccatiSettings, RiccatiSolver};
use riccati_common::{Spec, impose_config_rows, kinds, random_problem};

fn cpu_ns() -> f64 {
    1e9 * kairos_rt::clock::thread_cpu_s()
}

#[test]
#[ignore]
fn riccati_timing_study() {
    let reps = 3000;
    // every level of the CPU, from the one KAIROS_SIMD caps to (if set) downwards
    for isa in Isa::available().skip_while(|&i| i != Isa::detect()) {
        for (name, opt) in [
            ("fixed_times", [false, false]),
            ("sto_1_event", [false, true]),
            ("sto_2_events", [true, true]),
        ] {
            let spec = Spec {
                nx: 36,
                nu: 12,
                kinds: kinds(&[5, 8, 8], &['L', 'I']),
                sc: vec![(11, 12)],
                opt: opt.to_vec(),
                dwell: opt[0] || opt[1],
                sto_cost: false,
                seed: 21,
            };
            // dense random [A B], and with the A1's configuration-row pattern
            for (suffix, base_block) in [("", None), ("_a1_rows", Some(6))] {
                let mut lq = random_problem(&spec);
                if let Some(nb) = base_block {
                    impose_config_rows(&mut lq, nb);
                }
                let mut r = RiccatiSolver::new(&lq, RiccatiSettings::default()).unwrap();
                r.set_isa(isa);
                let mut sol = LqSolution::new(&lq.dims);
                let mut t = Vec::with_capacity(reps);
                let mut tb = Vec::with_capacity(reps);
                for _ in 0..reps {
                    let t0 = cpu_ns();
                    let st = r.backward(&lq, 0.0).unwrap();
                    let t1 = cpu_ns();
                    r.forward(&lq, &mut sol);
                    let t2 = cpu_ns();
                    assert!(st.is_solved());
                    t.push(t2 - t0);
                    tb.push(t1 - t0);
                }
                t.sort_by(f64::total_cmp);
                tb.sort_by(f64::total_cmp);
                println!(
                    "{isa:?} {name}{suffix}: solve min {:.1} µs median {:.1} µs; backward min {:.1} median {:.1}",
                    t[0] * 1e-3,
                    t[reps / 2] * 1e-3,
                    tb[0] * 1e-3,
                    tb[reps / 2] * 1e-3
                );
            }
        }
    }
}
