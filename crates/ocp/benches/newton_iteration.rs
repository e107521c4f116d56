//! One Newton iteration of the offline A1 forward jump (23 grids), 1 and 2
//! threads: evaluation (the fast analytical path, `Evaluation::Fast`),
//! Riccati, and the expansion/step, each timed on its own and together, and the iteration
//! with the Riccati pass overlapping the evaluation against the serial order.

#[path = "../tests/common/mod.rs"]
mod common;

use common::*;
use criterion::{Criterion, criterion_group, criterion_main};
use kairos_ocp::contact::ContactSequence;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::settings::{CostSettings, Evaluation, OcpSettings, SolverSettings};
use kairos_ocp::solver::OcpSolver;
use kairos_rbd::RootJoint;
use std::hint::black_box;

/// The jump; `sto`: lift-off and touch-down times are decision variables.
fn jump(threads: usize, sto: bool) -> OcpSolver<RbdRobot> {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let air = phase(&robot, &q, &[], 0.5);
    let mut landing = ground;
    for i in 0..4 {
        landing.positions[i][0] += 0.6;
    }
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    cs.push_back(air, 0.2, sto).unwrap();
    cs.push_back(landing, 0.5, sto).unwrap();
    let mut q_ref = q.clone();
    q_ref[0] += 0.6;
    let ocp = OcpSettings {
        horizon: 0.8,
        n_grids: 20,
        cost: CostSettings::a1_jump(q_ref),
        ..Default::default()
    };
    let settings = SolverSettings {
        max_iter: 5,
        n_threads: threads,
        // KAIROS_BENCH_PIN=1: the caller on core 0, worker k on core k + 1.
        worker_cores: if pinned() {
            (1..threads).collect()
        } else {
            Vec::new()
        },
        // KAIROS_BENCH_FIFO=P: the workers at SCHED_FIFO P − 1 (run the bench under
        // `chrt -f P`), so that other processes on the cores do not preempt the solver.
        fifo_priority: fifo().map(|p| p - 1),
        evaluation: Evaluation::Fast,
        ..Default::default()
    };
    let mut s = OcpSolver::new(robot, ocp, settings, cs, &q).unwrap();
    // A few iterations so that the iterate is not the trivial initial guess.
    s.solve(&q, &[0.0; 18]);
    assert_eq!(s.n_grids(), 23);
    s
}

/// `KAIROS_BENCH_FIFO=P`: SCHED_FIFO priority of the caller (set by `chrt`); workers at P − 1.
fn fifo() -> Option<i32> {
    std::env::var("KAIROS_BENCH_FIFO").ok()?.parse().ok()
}

/// `KAIROS_BENCH_PIN=1` pins the caller and the workers one per core.
fn pinned() -> bool {
    std::env::var("KAIROS_BENCH_PIN").is_ok_and(|v| v == "1")
}

// Thread CPU time in seconds (robust on a loaded machine; 1 thread only, the
// caller does all the work there).
use kairos_rt::clock::thread_cpu_s as thread_cpu;

/// Monotonic wall time in seconds.
fn wall() -> f64 {
    static START: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    START
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_secs_f64()
}

/// Median and 10th percentile (the low percentile is less inflated by cache
/// and core sharing on a busy machine).
fn median_p10(t: &mut [f64]) -> (f64, f64) {
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    (t[t.len() / 2], t[t.len() / 10])
}

/// [`median_p10`] of the thread-CPU time of `f`.
fn cpu_median(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = thread_cpu();
            f();
            thread_cpu() - t0
        })
        .collect();
    median_p10(&mut t)
}

/// `KAIROS_BENCH_PARTS=N`: only N Riccati passes and N expansions on one evaluated iterate (1
/// thread, fixed times, then STO), their thread-CPU medians, nothing else: quick A/B runs, and
/// `valgrind --tool=callgrind --toggle-collect='kairos_ocp::riccati::RiccatiSolver::solve'`
/// (instructions of the Riccati pass alone).
fn parts_only() -> Option<usize> {
    std::env::var("KAIROS_BENCH_PARTS").ok()?.parse().ok()
}

/// `KAIROS_BENCH_TIMELINE=N`: N iterations on 2 threads (fixed times, then STO) with the
/// solver's timeline; prints the medians of where each thread spends one iteration and the
/// grid-by-grid timeline of the median iteration.
fn timeline_only() -> Option<usize> {
    std::env::var("KAIROS_BENCH_TIMELINE").ok()?.parse().ok()
}

fn print_timelines(reps: usize) {
    if pinned() {
        kairos_rt::sched::pin_current_thread(0);
    }
    for sto in [false, true] {
        let mut s = jump(2, sto);
        s.set_record_timeline(true);
        let n = s.n_grids();
        // per iteration: total, evaluation end, caller evaluation, caller backward steps,
        // worker evaluation, steps after the evaluation, forward, expand (ms; on 2+ threads the
        // forward pass runs inside the expansion dispatch, so its interval lies in expand's)
        let mut rows = Vec::new();
        let mut lines = Vec::new();
        for _ in 0..reps {
            black_box(s.newton_direction().unwrap());
            let tl = s.timeline();
            let g = &tl.grids[..n];
            let dur = |(a, b): (f64, f64)| 1e3 * (b - a);
            let caller_eval: f64 = g.iter().filter(|g| g.on_caller).map(|g| dur(g.eval)).sum();
            let worker_eval: f64 = g.iter().filter(|g| !g.on_caller).map(|g| dur(g.eval)).sum();
            let steps: f64 = g
                .iter()
                .filter(|g| g.on_caller)
                .map(|g| dur(g.backward_step))
                .sum();
            let worker_steps: f64 = g
                .iter()
                .filter(|g| !g.on_caller)
                .map(|g| dur(g.backward_step))
                .sum();
            rows.push([
                1e3 * tl.expand.1,
                1e3 * tl.evaluation_end,
                caller_eval,
                steps,
                worker_eval,
                worker_steps,
                dur(tl.forward),
                dur(tl.expand),
                g.iter().filter(|g| g.on_caller).count() as f64,
            ]);
            lines.push(
                g.iter()
                    .enumerate()
                    .map(|(i, g)| {
                        format!(
                            "  grid {i:2}: eval {:.3}-{:.3} on {}, backward step {:.3}-{:.3}",
                            1e3 * g.eval.0,
                            1e3 * g.eval.1,
                            if g.on_caller { "caller" } else { "worker" },
                            1e3 * g.backward_step.0,
                            1e3 * g.backward_step.1
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("\n")
                    + &format!(
                        "\n  evaluation end {:.3}, forward {:.3}-{:.3}, expand {:.3}-{:.3}",
                        1e3 * tl.evaluation_end,
                        1e3 * tl.forward.0,
                        1e3 * tl.forward.1,
                        1e3 * tl.expand.0,
                        1e3 * tl.expand.1
                    ),
            );
        }
        let med = |k: usize| {
            let mut v: Vec<f64> = rows.iter().map(|r| r[k]).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        eprintln!(
            "timeline medians, 2 threads, sto {sto} (ms): iteration {:.3}, evaluation and backward pass end {:.3}, caller: evaluation {:.3} of {} grids + backward steps {:.3}, worker: evaluation {:.3} + backward steps {:.3}; forward {:.3}, expand (the forward pass inside it) {:.3}; owners {}",
            med(0),
            med(1),
            med(2),
            med(8),
            med(3),
            med(4),
            med(5),
            med(6),
            med(7),
            owner_runs(s.grid_owners())
        );
        let mut order: Vec<usize> = (0..reps).collect();
        order.sort_by(|&a, &b| rows[a][0].total_cmp(&rows[b][0]));
        eprintln!(
            "median iteration (ms from its start):\n{}",
            lines[order[reps / 2]]
        );
    }
}

/// Grid owners as runs: `0:[0,4) 1:[4,15) 0:[15,23)`.
fn owner_runs(owners: &[usize]) -> String {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=owners.len() {
        if i == owners.len() || owners[i] != owners[start] {
            out.push(format!("{}:[{start},{i})", owners[start]));
            start = i;
        }
    }
    out.join(" ")
}

fn bench(c: &mut Criterion) {
    if let Some(reps) = timeline_only() {
        print_timelines(reps.max(1));
        return;
    }
    if let Some(reps) = parts_only() {
        for sto in [false, true] {
            let mut s = jump(1, sto);
            s.evaluate().unwrap();
            let (mut ric, mut exp) = (Vec::new(), Vec::new());
            for _ in 0..reps {
                let t0 = thread_cpu();
                s.riccati_pass().unwrap();
                let t1 = thread_cpu();
                black_box(s.expand_pass());
                ric.push(t1 - t0);
                exp.push(thread_cpu() - t1);
            }
            let (r, e) = (median_p10(&mut ric), median_p10(&mut exp));
            eprintln!(
                "thread-CPU median (p10), 1 thread, sto {sto}: riccati {:.4} ms ({:.4}), expand {:.4} ms ({:.4})",
                1e3 * r.0,
                1e3 * r.1,
                1e3 * e.0,
                1e3 * e.1
            );
        }
        return;
    }
    if pinned() {
        kairos_rt::sched::pin_current_thread(0);
    }
    for sto in [false, true] {
        let mut s = jump(1, sto);
        let it = cpu_median(200, || {
            black_box(s.newton_direction().unwrap());
        });
        let ev = cpu_median(200, || {
            black_box(s.evaluate().unwrap());
        });
        eprintln!(
            "thread-CPU median (p10), 1 thread, sto {sto}: newton_iteration {:.3} ms ({:.3}), evaluation {:.3} ms ({:.3})",
            1e3 * it.0,
            1e3 * it.1,
            1e3 * ev.0,
            1e3 * ev.1
        );
    }
    print_host_link("before the parts");
    // The parts of one iteration on their own, repeated on the same iterate: thread CPU on 1
    // thread; wall time on 2 (the workers' share is not on the caller's clock), whose median
    // a loaded machine inflates (the 10th percentile less so).
    for threads in [1, 2] {
        for sto in [false, true] {
            let mut s = jump(threads, sto);
            s.evaluate().unwrap();
            let clock = if threads == 1 { thread_cpu } else { wall };
            let (mut ric, mut exp) = (Vec::new(), Vec::new());
            for _ in 0..300 {
                let t0 = clock();
                s.riccati_pass().unwrap();
                let t1 = clock();
                black_box(s.expand_pass());
                let t2 = clock();
                ric.push(t1 - t0);
                exp.push(t2 - t1);
            }
            let (r, e) = (median_p10(&mut ric), median_p10(&mut exp));
            eprintln!(
                "{} median (p10), {threads} thread(s), sto {sto}: riccati {:.3} ms ({:.3}), expand {:.3} ms ({:.3})",
                if threads == 1 { "thread-CPU" } else { "wall" },
                1e3 * r.0,
                1e3 * r.1,
                1e3 * e.0,
                1e3 * e.1
            );
        }
    }
    // The iteration with the Riccati pass overlapping the evaluation (`newton_direction`)
    // against the serial order it replaced (evaluation, whole Riccati pass on the caller,
    // expansion), in alternating blocks of 50 so that both see the same load (not one by one:
    // the serial pass moves every grid's LQ data to the caller, which the next overlapped
    // iteration would pay for).
    for threads in [1, 2] {
        for sto in [false, true] {
            let mut s = jump(threads, sto);
            let clock = if threads == 1 { thread_cpu } else { wall };
            let (mut serial, mut overlapped) = (Vec::new(), Vec::new());
            for _ in 0..6 {
                for k in 0..55 {
                    let t0 = clock();
                    s.evaluate().unwrap();
                    s.riccati_pass().unwrap();
                    black_box(s.expand_pass());
                    if k >= 5 {
                        serial.push(clock() - t0);
                    }
                }
                for k in 0..55 {
                    let t1 = clock();
                    black_box(s.newton_direction().unwrap());
                    if k >= 5 {
                        overlapped.push(clock() - t1);
                    }
                }
            }
            let (a, b) = (median_p10(&mut serial), median_p10(&mut overlapped));
            eprintln!(
                "{} median (p10), {threads} thread(s), sto {sto}: serial evaluation + riccati + expand {:.3} ms ({:.3}), newton_iteration (overlapped) {:.3} ms ({:.3})",
                if threads == 1 { "thread-CPU" } else { "wall" },
                1e3 * a.0,
                1e3 * a.1,
                1e3 * b.0,
                1e3 * b.1
            );
        }
    }
    print_host_link("before criterion");
    for threads in [1, 2] {
        let mut s = jump(threads, true);
        c.bench_function(
            &format!("ocp/newton_iteration_sto/a1_jump/{threads}t"),
            |b| b.iter(|| black_box(s.newton_direction().unwrap())),
        );
    }
    for threads in [1, 2] {
        let mut s = jump(threads, false);
        c.bench_function(&format!("ocp/newton_iteration/a1_jump/{threads}t"), |b| {
            b.iter(|| black_box(s.newton_direction().unwrap()))
        });
        c.bench_function(&format!("ocp/evaluation/a1_jump/{threads}t"), |b| {
            b.iter(|| black_box(s.evaluate().unwrap()))
        });
        // Split of one iteration from the solver's own phase timers.
        let mut s = jump(threads, false);
        let q = standing_q(true);
        s.solve(&q, &[0.0; 18]);
        let st = s.stats();
        let n = st.iterations.max(1) as f64;
        eprintln!(
            "split per iteration ({threads} thread(s), {} iterations): evaluation {:.3} ms, riccati {:.3} ms, step {:.3} ms",
            st.iterations,
            1e3 * st.times.evaluation / n,
            1e3 * st.times.riccati / n,
            1e3 * st.times.step / n
        );
    }
    print_host_link("at the end");
}

/// Mean round trip of one cache line between two spinning threads (on this 2-vCPU VM: the two
/// vCPUs), to label the host's phase for the 2-thread figures (docs/bench/ocp.md, session 8):
/// `tools/host-probe` read 100-120 ns in the fast phase and 400-1000 ns in the slow one; this
/// loop read 73-81 ns in a fast phase (not yet seen in a slow one).
fn host_link_round_trip_ns() -> f64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    const TRIPS: u64 = 100_000;
    let flag = AtomicU64::new(0);
    std::thread::scope(|sc| {
        sc.spawn(|| {
            if pinned() {
                kairos_rt::sched::pin_current_thread(1);
            }
            for i in 0..TRIPS {
                while flag.load(Ordering::Acquire) != 2 * i + 1 {
                    std::hint::spin_loop();
                }
                flag.store(2 * i + 2, Ordering::Release);
            }
        });
        let t0 = std::time::Instant::now();
        for i in 0..TRIPS {
            flag.store(2 * i + 1, Ordering::Release);
            while flag.load(Ordering::Acquire) != 2 * i + 2 {
                std::hint::spin_loop();
            }
        }
        t0.elapsed().as_secs_f64() * 1e9 / TRIPS as f64
    })
}

fn print_host_link(when: &str) {
    eprintln!(
        "host link {when}: cache-line round trip between two threads {:.0} ns",
        host_link_round_trip_ns()
    );
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
