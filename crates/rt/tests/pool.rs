//! Worker pool contract: same results for 1 and 2 threads, each index exactly once, panics
//! propagate, drop joins the threads (no-allocation test: `pool_alloc.rs`).

use kairos_rt::pool::{PoolSettings, WorkerPool};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

// Tests share threads' CPU time; serialise them.
static SERIAL: Mutex<()> = Mutex::new(());

fn pool(n: usize) -> WorkerPool {
    WorkerPool::new(&PoolSettings {
        n_threads: n,
        spin_us: 50,
        ..Default::default()
    })
    .unwrap()
}

/// Deterministic per-index work whose result depends only on i.
fn work(i: usize) -> u64 {
    let mut x = i as u64 + 1;
    for _ in 0..(200 + 37 * (i % 7)) {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
    }
    x
}

fn run_collect(p: &WorkerPool, n: usize) -> Vec<u64> {
    let out: Vec<AtomicU64> = (0..n).map(|_| AtomicU64::new(0)).collect();
    p.run(n, &|i| out[i].store(work(i), Ordering::Relaxed));
    out.into_iter().map(|a| a.into_inner()).collect()
}

#[test]
fn results_equal_for_1_2_and_3_threads() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let expected: Vec<u64> = (0..23).map(work).collect();
    for n in [1, 2, 3] {
        let p = pool(n);
        assert_eq!(p.n_threads(), n);
        for _ in 0..50 {
            assert_eq!(run_collect(&p, 23), expected, "n_threads {n}");
        }
    }
}

#[test]
fn every_index_runs_exactly_once() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let p = pool(2);
    let hits: Vec<AtomicUsize> = (0..1000).map(|_| AtomicUsize::new(0)).collect();
    let worker_ran = AtomicUsize::new(0);
    let main = std::thread::current().id();
    for round in 0..400 {
        let n = 1 + (round * 7) % 1000;
        p.run(n, &|i| {
            hits[i].fetch_add(1, Ordering::Relaxed);
            if std::thread::current().id() != main {
                worker_ran.fetch_add(1, Ordering::Relaxed);
            }
            // Some rounds with real work so the worker has a chance to join in.
            if round % 3 == 0 {
                std::hint::black_box(work(i));
            }
        });
        for (i, h) in hits.iter().enumerate() {
            let c = h.swap(0, Ordering::Relaxed);
            assert_eq!(
                c,
                usize::from(i < n),
                "round {round} index {i} ran {c} times"
            );
        }
    }
    assert!(
        worker_ran.load(Ordering::Relaxed) > 0,
        "the worker never took a task"
    );
    // Zero tasks is a no-op.
    p.run(0, &|_| panic!("must not run"));
}

#[test]
fn panics_propagate_and_pool_stays_usable() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for n in [1, 2] {
        let p = pool(n);
        for bad in [0usize, 22] {
            let ran = AtomicUsize::new(0);
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                p.run(23, &|i| {
                    if i == bad {
                        panic!("task {i} failed");
                    }
                    ran.fetch_add(1, Ordering::Relaxed);
                })
            }));
            let err = r.expect_err("panic must propagate");
            let msg = err.downcast_ref::<String>().cloned().unwrap_or_default();
            assert_eq!(msg, format!("task {bad} failed"));
            if n > 1 {
                // Other tasks still completed before run returned.
                assert_eq!(ran.load(Ordering::Relaxed), 22);
            }
        }
        let expected: Vec<u64> = (0..23).map(work).collect();
        assert_eq!(run_collect(&p, 23), expected);
    }
}

#[test]
fn drop_joins_threads() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let marker = Arc::new(());
    {
        let p = pool(3);
        let m = marker.clone();
        p.run(10, &move |_| {
            std::hint::black_box(&m);
        });
        // The closure (and its clone of `marker`) is dropped when `run` returns.
    }
    assert_eq!(Arc::strong_count(&marker), 1);
    // Threads are gone. A joined thread can linger in /proc for a moment while the kernel
    // finishes its exit, so poll briefly.
    let t0 = std::time::Instant::now();
    loop {
        let dir = std::fs::read_dir("/proc/self/task").unwrap();
        let names: Vec<String> = dir
            .filter_map(|e| std::fs::read_to_string(e.ok()?.path().join("comm")).ok())
            .filter(|n| n.starts_with("kairos-pool"))
            .collect();
        if names.is_empty() {
            break;
        }
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(2),
            "pool threads still alive: {names:?}"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

#[test]
fn pinned_pool_reports_and_runs() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cores = kairos_rt::sched::allowed_cores();
    let p = WorkerPool::new(&PoolSettings {
        n_threads: 2,
        worker_cores: vec![*cores.last().unwrap()],
        spin_us: 50,
        ..Default::default()
    })
    .unwrap();
    assert_eq!(p.worker_reports()[0].pin, kairos_rt::StepStatus::Applied);
    let expected: Vec<u64> = (0..23).map(work).collect();
    assert_eq!(run_collect(&p, 23), expected);
    drop(p);

    // Created from a caller pinned to core 0: the worker inherits that pin and must still move.
    let n = kairos_rt::sched::configured_cores();
    if n >= 2 {
        std::thread::spawn(move || {
            assert_eq!(
                kairos_rt::sched::pin_current_thread(0),
                kairos_rt::StepStatus::Applied
            );
            let p = WorkerPool::new(&PoolSettings {
                n_threads: 2,
                worker_cores: vec![n - 1],
                spin_us: 50,
                ..Default::default()
            })
            .unwrap();
            assert_eq!(p.worker_reports()[0].pin, kairos_rt::StepStatus::Applied);
            let expected: Vec<u64> = (0..23).map(work).collect();
            assert_eq!(run_collect(&p, 23), expected);
        })
        .join()
        .unwrap();
    }
}

/// Regression: a worker must take part in the very first dispatch after `new` (it once read
/// its starting generation after reporting in, racing the first `run`, and skipped it). Two
/// tasks that wait for each other deadlock unless both threads run one.
#[test]
fn first_run_after_new_uses_the_worker() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for _ in 0..50 {
        let p = pool(2);
        let arrived = AtomicUsize::new(0);
        let t0 = std::time::Instant::now();
        p.run(2, &|_| {
            arrived.fetch_add(1, Ordering::SeqCst);
            while arrived.load(Ordering::SeqCst) < 2 {
                assert!(
                    t0.elapsed() < std::time::Duration::from_secs(10),
                    "worker never joined"
                );
                std::hint::spin_loop();
            }
        });
    }
}

#[test]
fn run_with_calls_between_on_the_caller_after_its_tasks_and_while_waiting() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for n in [1, 2] {
        let p = pool(n);
        for _ in 0..50 {
            let out: Vec<AtomicU64> = (0..23).map(|_| AtomicU64::new(0)).collect();
            let caller = std::thread::current().id();
            // `between` follows the finished prefix of the results in order, as a serial
            // recursion over task results would.
            let mut followed = 0;
            let mut calls = 0;
            let caller_tasks = AtomicUsize::new(0);
            let mut caller_tasks_before_first_call = None;
            p.run_with(
                23,
                &|i| {
                    if std::thread::current().id() == caller {
                        caller_tasks.fetch_add(1, Ordering::Relaxed);
                    }
                    out[i].store(work(i), Ordering::Release)
                },
                &mut || {
                    assert_eq!(std::thread::current().id(), caller);
                    if calls == 0 {
                        caller_tasks_before_first_call = Some(caller_tasks.load(Ordering::Relaxed));
                    }
                    calls += 1;
                    while followed < 23 && out[followed].load(Ordering::Acquire) != 0 {
                        followed += 1;
                    }
                },
            );
            let expected: Vec<u64> = (0..23).map(work).collect();
            let got: Vec<u64> = out.iter().map(|a| a.load(Ordering::Relaxed)).collect();
            assert_eq!(got, expected, "n_threads {n}");
            // (on 2 threads the worker may take every task before the caller claims one)
            if n == 1 {
                // after every task: the whole prefix is done
                assert_eq!((calls, followed), (23, 23));
            } else {
                // with workers, once before the caller's first claim (the solver's forward
                // pass starts there)
                assert_eq!(caller_tasks_before_first_call, Some(0));
            }
        }
    }
}

#[test]
fn run_with_propagates_a_panic_in_between_after_the_tasks() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let p = pool(2);
    let ran = AtomicUsize::new(0);
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        p.run_with(
            23,
            &|_| {
                ran.fetch_add(1, Ordering::Relaxed);
            },
            &mut || panic!("between failed"),
        )
    }));
    let err = r.expect_err("panic must propagate");
    assert_eq!(err.downcast_ref::<&str>().copied(), Some("between failed"));
    assert_eq!(ran.load(Ordering::Relaxed), 23, "every task still ran");
    let expected: Vec<u64> = (0..23).map(work).collect();
    assert_eq!(run_collect(&p, 23), expected);
}

#[test]
fn run_on_each_runs_index_k_on_thread_k_concurrently() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for n in [1usize, 2, 3] {
        let p = pool(n);
        let mut first: Vec<Option<std::thread::ThreadId>> = vec![None; n];
        for rep in 0..50 {
            // Interleave with ordinary dispatches: an on-each must not be mistaken for one.
            assert_eq!(run_collect(&p, 7), (0..7).map(work).collect::<Vec<_>>());
            let ids: Vec<Mutex<Option<std::thread::ThreadId>>> =
                (0..n).map(|_| Mutex::new(None)).collect();
            let arrived = AtomicUsize::new(0);
            p.run_on_each(&|k| {
                *ids[k].lock().unwrap() = Some(std::thread::current().id());
                // Every task runs at the same time: each waits for all to arrive.
                arrived.fetch_add(1, Ordering::AcqRel);
                while arrived.load(Ordering::Acquire) < n {
                    std::hint::spin_loop();
                }
            });
            let ids: Vec<_> = ids.into_iter().map(|m| m.into_inner().unwrap()).collect();
            assert!(ids.iter().all(Option::is_some), "every index ran");
            assert_eq!(ids[0], Some(std::thread::current().id()), "0 on the caller");
            for a in 0..n {
                for b in a + 1..n {
                    assert_ne!(ids[a], ids[b], "one index per thread");
                }
            }
            if rep == 0 {
                first = ids;
            } else {
                assert_eq!(ids, first, "index k stays on the same thread");
            }
        }
    }
}

#[test]
fn run_on_each_propagates_a_worker_panic() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let p = pool(2);
    // The caller's task waits until the worker's has started (so that it runs).
    let started = std::sync::atomic::AtomicBool::new(false);
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        p.run_on_each(&|k| {
            if k == 1 {
                started.store(true, Ordering::Release);
                panic!("worker task failed");
            }
            while !started.load(Ordering::Acquire) {
                std::hint::spin_loop();
            }
        })
    }));
    let err = r.expect_err("panic must propagate");
    assert_eq!(
        err.downcast_ref::<&str>().copied().unwrap_or_default(),
        "worker task failed"
    );
    let hits = AtomicUsize::new(0);
    let worker_ran = std::sync::atomic::AtomicBool::new(false);
    p.run_on_each(&|k| {
        hits.fetch_add(1, Ordering::Relaxed);
        if k == 1 {
            worker_ran.store(true, Ordering::Release);
        }
        while !worker_ran.load(Ordering::Acquire) {
            std::hint::spin_loop();
        }
    });
    assert_eq!(hits.load(Ordering::Relaxed), 2, "the pool stays usable");
}

#[test]
fn run_on_each_does_not_wait_for_a_worker_that_has_not_started() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Workers park after 1 µs of spinning, so most calls find them parked; the caller's task
    // returns at once and the call must not wait for them.
    let p = WorkerPool::new(&PoolSettings {
        n_threads: 3,
        spin_us: 1,
        ..Default::default()
    })
    .unwrap();
    let mut worker_runs = 0;
    for _ in 0..2000 {
        let hits: Vec<AtomicUsize> = (0..3).map(|_| AtomicUsize::new(0)).collect();
        p.run_on_each(&|k| {
            hits[k].fetch_add(1, Ordering::Relaxed);
        });
        let hits: Vec<usize> = hits.into_iter().map(|h| h.into_inner()).collect();
        assert_eq!(hits[0], 1, "the caller's task always runs");
        assert!(hits[1] <= 1 && hits[2] <= 1, "at most once each: {hits:?}");
        worker_runs += hits[1] + hits[2];
        // Let the workers park again now and then.
        if worker_runs % 7 == 0 {
            std::thread::sleep(std::time::Duration::from_micros(50));
        }
    }
    // A late worker's task is skipped, never run after its call returned (it would then touch
    // a dropped `hits`: the sanitizer-free check is that nothing crashed and the counts held).
    eprintln!("worker tasks run in 2000 calls: {worker_runs}");
}
