//! `WorkerPool::run` and `run_on_each` allocate nothing after warm-up. Only threads that opted in (the test
//! thread and the pool's workers) are counted: the harness's own thread allocates concurrently.

use kairos_rt::pool::{PoolSettings, WorkerPool};
use kairos_testing::{CountingAlloc, count_tracked, track_current_thread};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

/// Marks every pool thread as tracked: n tasks that each wait for all n, so each thread takes one.
fn track_all(p: &WorkerPool) {
    let n = p.n_threads();
    let arrived = AtomicUsize::new(0);
    p.run(n, &|_| {
        track_current_thread();
        arrived.fetch_add(1, Ordering::SeqCst);
        while arrived.load(Ordering::SeqCst) < n {
            std::hint::spin_loop();
        }
    });
}

fn pool(n: usize) -> WorkerPool {
    WorkerPool::new(&PoolSettings {
        n_threads: n,
        spin_us: 50,
        ..Default::default()
    })
    .unwrap()
}

fn work(i: usize) -> u64 {
    let mut x = i as u64 + 1;
    for _ in 0..(200 + 37 * (i % 7)) {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
    }
    x
}

#[test]
fn run_does_not_allocate_after_warm_up() {
    for n in [1, 2] {
        let p = pool(n);
        let out: Vec<AtomicU64> = (0..23).map(|_| AtomicU64::new(0)).collect();
        let f = |i: usize| out[i].store(work(i), Ordering::Relaxed);
        let g = |k: usize| out[k].store(work(k + 1), Ordering::Relaxed);
        track_all(&p);
        for _ in 0..10 {
            p.run(23, &f);
            p.run_on_each(&g);
        }
        let allocs = count_tracked(|| {
            for k in 0..2000 {
                p.run(23, &f);
                p.run_on_each(&g);
                if k % 500 == 0 {
                    // Let the worker park so the unpark path is covered too.
                    let t = std::time::Instant::now();
                    while t.elapsed() < std::time::Duration::from_micros(300) {
                        std::hint::spin_loop();
                    }
                    p.prewake();
                }
            }
        });
        assert_eq!(allocs, 0, "n_threads {n}: run allocated");
    }
}
