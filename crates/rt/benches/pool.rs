//! Overhead of `WorkerPool::run` with 23 tiny tasks on 1 and 2 threads, with workers awake
//! (back-to-back runs) and with workers parked (a pause longer than the spin window first).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use kairos_rt::pool::{PoolSettings, WorkerPool};
use std::hint::black_box;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

fn tiny(i: usize) -> u64 {
    let mut x = i as u64;
    for _ in 0..16 {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
    }
    x
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("rt/pool_run_23_tiny");
    for n in [1usize, 2] {
        let pool = WorkerPool::new(&PoolSettings {
            n_threads: n,
            spin_us: 200,
            ..Default::default()
        })
        .unwrap();
        let out: Vec<AtomicU64> = (0..23).map(|_| AtomicU64::new(0)).collect();
        let f = |i: usize| out[i].store(tiny(i), Ordering::Relaxed);
        g.bench_with_input(BenchmarkId::new("awake", n), &n, |b, _| {
            b.iter(|| pool.run(black_box(23), &f))
        });
        // One tiny task per thread: the on-each dispatch, its close and the join of the
        // workers that started in time.
        let each = |k: usize| out[k].store(tiny(k), Ordering::Relaxed);
        g.bench_with_input(BenchmarkId::new("on_each_awake", n), &n, |b, _| {
            b.iter(|| pool.run_on_each(&each))
        });
        if n > 1 {
            // Each iteration: idle past the spin window (untimed), then one timed run that has to
            // unpark the worker (or finishes all tasks alone first).
            g.bench_with_input(BenchmarkId::new("after_park", n), &n, |b, _| {
                b.iter_custom(|iters| {
                    let mut total = Duration::ZERO;
                    for _ in 0..iters {
                        std::thread::sleep(Duration::from_micros(400));
                        let t = Instant::now();
                        pool.run(black_box(23), &f);
                        total += t.elapsed();
                    }
                    total
                })
            });
        }
    }
    g.finish();

    // Realistic stage size: 23 tasks of ~20 µs (calibrated below) -> ideal 2-thread speed-up 2x.
    let iters = calibrate_20us();
    let mut g = c.benchmark_group("rt/pool_run_23x20us");
    for n in [1usize, 2] {
        let pool = WorkerPool::new(&PoolSettings {
            n_threads: n,
            spin_us: 200,
            ..Default::default()
        })
        .unwrap();
        let out: Vec<AtomicU64> = (0..23).map(|_| AtomicU64::new(0)).collect();
        let f = |i: usize| out[i].store(spin_work(i as u64, iters), Ordering::Relaxed);
        g.bench_with_input(BenchmarkId::new("threads", n), &n, |b, _| {
            b.iter(|| pool.run(black_box(23), &f))
        });
    }
    g.finish();
}

fn spin_work(seed: u64, iters: u64) -> u64 {
    let mut x = seed | 1;
    for _ in 0..iters {
        x = black_box(
            x.wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407),
        );
    }
    x
}

fn calibrate_20us() -> u64 {
    let mut iters = 1000u64;
    loop {
        let t = Instant::now();
        black_box(spin_work(1, iters));
        let dt = t.elapsed();
        if dt >= Duration::from_micros(2_000) {
            return (iters as f64 * 20e-6 / dt.as_secs_f64()) as u64;
        }
        iters *= 2;
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(50).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = bench
}
criterion_main!(benches);
