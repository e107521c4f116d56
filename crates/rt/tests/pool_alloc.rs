//! `WorkerPool::run` allocates nothing after warm-up. Only threads that opted in (the test
//! thread and the pool's workers) are counted: the harness's own thread allocates concurrently.

use kairos_rt::pool::{PoolSettings, WorkerPool};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};

struct CountingAlloc;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static TRACKED: Cell<bool> = const { Cell::new(false) };
}

fn counted() -> bool {
    COUNTING.load(Ordering::Relaxed) && TRACKED.with(|t| t.get())
}

/// Marks every pool thread as tracked: n tasks that each wait for all n, so each thread takes one.
fn track_all(p: &WorkerPool) {
    let n = p.n_threads();
    let arrived = AtomicUsize::new(0);
    p.run(n, &|_| {
        TRACKED.with(|t| t.set(true));
        arrived.fetch_add(1, Ordering::SeqCst);
        while arrived.load(Ordering::SeqCst) < n {
            std::hint::spin_loop();
        }
    });
}

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if counted() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if counted() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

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
        track_all(&p);
        for _ in 0..10 {
            p.run(23, &f);
        }
        ALLOCS.store(0, Ordering::SeqCst);
        COUNTING.store(true, Ordering::SeqCst);
        for k in 0..2000 {
            p.run(23, &f);
            if k % 500 == 0 {
                // Let the worker park so the unpark path is covered too.
                let t = std::time::Instant::now();
                while t.elapsed() < std::time::Duration::from_micros(300) {
                    std::hint::spin_loop();
                }
                p.prewake();
            }
        }
        COUNTING.store(false, Ordering::SeqCst);
        assert_eq!(
            ALLOCS.load(Ordering::SeqCst),
            0,
            "n_threads {n}: run allocated"
        );
    }
}
