//! The counting allocator counts the calling thread only, or the tracked threads.

use kairos_testing::alloc::count_allocations_with;
use kairos_testing::{CountingAlloc, count_allocations, count_tracked, track_current_thread};
use std::hint::black_box;
use std::sync::atomic::{AtomicBool, Ordering};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

#[test]
fn counts_this_threads_allocations_and_reallocations() {
    assert_eq!(count_allocations(|| ()), 0);
    assert_eq!(count_allocations(|| drop(black_box(Box::new(1u32)))), 1);
    let n = count_allocations(|| {
        let mut v: Vec<u64> = Vec::with_capacity(1);
        for i in 0..1000 {
            v.push(black_box(i));
        }
        black_box(v);
    });
    // One allocation, then growth by doubling: ~10 reallocations.
    assert!((5..=20).contains(&n), "{n}");
    let (n, s) = count_allocations_with(|| format!("{}", black_box(12345)));
    assert_eq!(s, "12345");
    assert!(n >= 1);
}

#[test]
fn nested_counts_see_their_own_part() {
    let mut inner = 0;
    let outer = count_allocations(|| {
        drop(black_box(vec![0u8; 8]));
        inner = count_allocations(|| drop(black_box(vec![0u8; 8])));
    });
    assert_eq!((inner, outer), (1, 2));
}

#[test]
fn other_threads_are_not_counted() {
    let stop = AtomicBool::new(false);
    std::thread::scope(|s| {
        s.spawn(|| {
            while !stop.load(Ordering::Relaxed) {
                drop(black_box(vec![0u8; 64]));
            }
        });
        let n = count_allocations(|| {
            let t = std::time::Instant::now();
            while t.elapsed() < std::time::Duration::from_millis(20) {
                std::hint::spin_loop();
            }
        });
        stop.store(true, Ordering::Relaxed);
        assert_eq!(n, 0);
    });
}

#[test]
fn tracked_threads_are_counted_untracked_not() {
    let n = count_tracked(|| {
        std::thread::scope(|s| {
            s.spawn(|| {
                track_current_thread();
                for _ in 0..10 {
                    drop(black_box(vec![0u8; 64]));
                }
            });
            s.spawn(|| {
                for _ in 0..10 {
                    drop(black_box(vec![0u8; 64]));
                }
            });
        });
    });
    // 10 from the tracked worker; spawning itself allocates on this (tracked) thread.
    assert!((10..40).contains(&n), "{n}");
    let spawn_only = count_tracked(|| {
        std::thread::scope(|s| {
            s.spawn(|| {
                for _ in 0..10 {
                    drop(black_box(vec![0u8; 64]));
                }
            });
        });
    });
    assert!(n >= spawn_only + 10, "{n} vs spawn alone {spawn_only}");
}
