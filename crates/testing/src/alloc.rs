//! A counting global allocator. Install it once per test binary:
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOC: kairos_testing::CountingAlloc = kairos_testing::CountingAlloc;
//! ```
//!
//! [`count_allocations`] counts what the *calling thread* allocates while a closure runs, so
//! tests running in parallel in one binary (and the harness's own threads) are not counted.
//! [`count_tracked`] also counts threads that opted in with [`track_current_thread`] (a worker
//! pool's threads). Reallocations count as allocations; frees are not counted.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Forwards to the system allocator and counts; see the module docs.
pub struct CountingAlloc;

struct ThreadState {
    armed: Cell<bool>,
    count: Cell<usize>,
    tracked: Cell<bool>,
}

thread_local! {
    // Const-initialized and without Drop: touching it from the allocator never allocates.
    static STATE: ThreadState = const {
        ThreadState { armed: Cell::new(false), count: Cell::new(0), tracked: Cell::new(false) }
    };
}

static SHARED_ARMED: AtomicBool = AtomicBool::new(false);
static SHARED: AtomicUsize = AtomicUsize::new(0);
static SHARED_LOCK: Mutex<()> = Mutex::new(());

#[inline]
fn note() {
    // try_with: allocations during thread teardown must not panic.
    let _ = STATE.try_with(|s| {
        if s.armed.get() {
            s.count.set(s.count.get() + 1);
        }
        if s.tracked.get() && SHARED_ARMED.load(Ordering::Relaxed) {
            SHARED.fetch_add(1, Ordering::Relaxed);
        }
    });
}

// SAFETY: forwards every call to `System` unchanged; only counts.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(p, l, n) }
    }
}

/// Restores the thread's flags even if the closure panics.
struct Restore<'a> {
    flag: &'a Cell<bool>,
    prev: bool,
}
impl Drop for Restore<'_> {
    fn drop(&mut self) {
        self.flag.set(self.prev);
    }
}

/// Panics unless [`CountingAlloc`] is this binary's global allocator (a count of 0 from an
/// allocator that is not installed would pass every no-allocation test).
fn assert_installed() {
    let n = STATE.with(|s| {
        let _r = Restore {
            flag: &s.armed,
            prev: s.armed.replace(true),
        };
        let before = s.count.get();
        drop(std::hint::black_box(Box::new(0u64)));
        let n = s.count.get() - before;
        s.count.set(before); // an enclosing count must not see the probe
        n
    });
    assert!(
        n > 0,
        "kairos_testing::CountingAlloc is not the global allocator of this test binary \
         (add `#[global_allocator] static A: CountingAlloc = CountingAlloc;`)"
    );
}

/// Number of allocations (and reallocations) the calling thread makes while `f` runs.
/// Nested calls each see their own part.
pub fn count_allocations<R>(f: impl FnOnce() -> R) -> usize {
    count_allocations_with(f).0
}

/// Like [`count_allocations`], also returning `f`'s result.
pub fn count_allocations_with<R>(f: impl FnOnce() -> R) -> (usize, R) {
    assert_installed();
    STATE.with(|s| {
        let before = s.count.get();
        let r = {
            let _r = Restore {
                flag: &s.armed,
                prev: s.armed.replace(true),
            };
            f()
        };
        (s.count.get() - before, r)
    })
}

/// Marks the calling thread as tracked for [`count_tracked`] for the rest of its life (call it
/// from each worker thread of a pool under test).
pub fn track_current_thread() {
    STATE.with(|s| s.tracked.set(true));
}

/// Allocations made by all tracked threads (and the calling thread) while `f` runs. Sections
/// are serialized; threads other tests tracked would count too, so keep one such test per binary
/// or track only threads the test owns.
pub fn count_tracked<R>(f: impl FnOnce() -> R) -> usize {
    assert_installed();
    let _g = SHARED_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    STATE.with(|s| {
        let _t = Restore {
            flag: &s.tracked,
            prev: s.tracked.replace(true),
        };
        SHARED.store(0, Ordering::SeqCst);
        SHARED_ARMED.store(true, Ordering::SeqCst);
        struct Disarm;
        impl Drop for Disarm {
            fn drop(&mut self) {
                SHARED_ARMED.store(false, Ordering::SeqCst);
            }
        }
        let _d = Disarm;
        f();
    });
    SHARED.load(Ordering::SeqCst)
}
