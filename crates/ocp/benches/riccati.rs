//! Riccati backward + forward pass on A1-sized LQ data (nx = 36, nu = 12, 23 grids: 5-grid stance
//! ending in a lift grid, 8-grid flight, impulse, 8-grid landing, terminal; a 12-row touch-down
//! constraint two grids before the impulse), with fixed switching times, the touch-down time
//! optimized, and both optimized; each with dense random `[A B]` and with the A1's
//! configuration-row pattern (`*_a1_rows`).
//! Measured twice: wall time, and thread CPU time (robust when the machine is shared).

#[path = "../tests/riccati_common/mod.rs"]
mod riccati_common;

use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use kairos_ocp::lq::LqSolution;
use kairos_ocp::riccati::{RiccatiSettings, RiccatiSolver};
use riccati_common::{Spec, impose_config_rows, kinds, random_problem};
use std::hint::black_box;

/// Thread CPU time in ns.
struct CpuTime;

fn thread_cpu_ns() -> f64 {
    1e9 * kairos_rt::clock::thread_cpu_s()
}

struct NsFormatter;

impl ValueFormatter for NsFormatter {
    fn scale_values(&self, typical: f64, values: &mut [f64]) -> &'static str {
        let (f, unit) = if typical < 1e3 {
            (1.0, "ns")
        } else if typical < 1e6 {
            (1e-3, "µs (cpu)")
        } else {
            (1e-6, "ms (cpu)")
        };
        values.iter_mut().for_each(|v| *v *= f);
        unit
    }
    fn scale_throughputs(&self, _t: f64, _th: &Throughput, _v: &mut [f64]) -> &'static str {
        "ns"
    }
    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

impl Measurement for CpuTime {
    type Intermediate = f64;
    type Value = f64;
    fn start(&self) -> f64 {
        thread_cpu_ns()
    }
    fn end(&self, i: f64) -> f64 {
        thread_cpu_ns() - i
    }
    fn add(&self, a: &f64, b: &f64) -> f64 {
        a + b
    }
    fn zero(&self) -> f64 {
        0.0
    }
    fn to_f64(&self, v: &f64) -> f64 {
        *v
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &NsFormatter
    }
}

fn run<M: Measurement>(c: &mut Criterion<M>, group: &str) {
    let mut g = c.benchmark_group(group);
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
        // dense random [A B], and the same with the A1's configuration rows (q' = q ⊕ v·dt:
        // 6 × 6 base blocks and diagonals in A_qq and A_qv, B_q = 0)
        for (suffix, base_block) in [("", None), ("_a1_rows", Some(6))] {
            let mut lq = random_problem(&spec);
            if let Some(nb) = base_block {
                impose_config_rows(&mut lq, nb);
            }
            assert_eq!(lq.num_grids(), 23);
            let mut r = RiccatiSolver::new(&lq, RiccatiSettings::default()).unwrap();
            let mut sol = LqSolution::new(&lq.dims);
            assert!(r.solve(&lq, 0.0, &mut sol).unwrap().is_solved());
            g.bench_function(format!("{name}{suffix}"), |b| {
                b.iter(|| {
                    let st = r.solve(black_box(&lq), 0.0, &mut sol).unwrap();
                    black_box((&st, &sol.dts));
                })
            });
            g.bench_function(format!("{name}{suffix}_backward_only"), |b| {
                b.iter(|| black_box(r.backward(black_box(&lq), 0.0).unwrap()))
            });
        }
    }
    g.finish();
}

fn wall(c: &mut Criterion) {
    run(c, "riccati_a1_23grids_wall");
}

fn cpu(c: &mut Criterion<CpuTime>) {
    run(c, "riccati_a1_23grids_cpu");
}

criterion_group!(benches_wall, wall);
criterion_group! {
    name = benches_cpu;
    config = Criterion::default().with_measurement(CpuTime);
    targets = cpu
}
criterion_main!(benches_wall, benches_cpu);
