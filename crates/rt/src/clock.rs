//! Clocks: the system monotonic clock, and a lockstep clock that takes time from sample stamps
//! so a loaded machine replays exactly like an idle one (ARCHITECTURE.md §3).

use std::sync::atomic::{AtomicU64, Ordering};

fn thread_cpu_timespec() -> libc::timespec {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec; the clock id is supported on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts
}

/// CPU time of the calling thread, s (CLOCK_THREAD_CPUTIME_ID): a computation's own cost,
/// without the time other processes took the core — the figure to compare on a shared machine.
pub fn thread_cpu_s() -> f64 {
    let ts = thread_cpu_timespec();
    ts.tv_sec as f64 + 1e-9 * ts.tv_nsec as f64
}

/// [`thread_cpu_s`] in ns (a system call, ~0.5 µs: once per control cycle is fine).
pub fn thread_cpu_ns() -> u64 {
    let ts = thread_cpu_timespec();
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// CLOCK_MONOTONIC in ns. System-wide, so stamps compare across processes.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A source of time in ns.
pub trait Clock: Send + Sync {
    fn now_ns(&self) -> u64;
}

/// The system monotonic clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    #[inline]
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
}

/// Time that advances only when told: in lockstep mode every process sets it from the stamps
/// of the samples it receives. It never goes backwards (an older stamp is ignored).
#[derive(Debug, Default)]
pub struct LockstepClock {
    t: AtomicU64,
}

impl LockstepClock {
    pub fn new(start_ns: u64) -> Self {
        Self {
            t: AtomicU64::new(start_ns),
        }
    }

    /// Advances to `stamp_ns` if it is newer; returns the clock's time afterwards.
    pub fn observe(&self, stamp_ns: u64) -> u64 {
        self.t.fetch_max(stamp_ns, Ordering::AcqRel).max(stamp_ns)
    }

    /// Advances by `dt_ns` (a simulator stepping its own time).
    pub fn advance(&self, dt_ns: u64) -> u64 {
        self.t.fetch_add(dt_ns, Ordering::AcqRel) + dt_ns
    }
}

impl Clock for LockstepClock {
    #[inline]
    fn now_ns(&self) -> u64 {
        self.t.load(Ordering::Acquire)
    }
}

/// Either clock behind one concrete type, chosen at start-up from the mode.
#[derive(Debug)]
pub enum AnyClock {
    Monotonic(MonotonicClock),
    Lockstep(LockstepClock),
}

impl Clock for AnyClock {
    #[inline]
    fn now_ns(&self) -> u64 {
        match self {
            AnyClock::Monotonic(c) => c.now_ns(),
            AnyClock::Lockstep(c) => c.now_ns(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_cpu_time_counts_work_not_sleep() {
        let (c0, w0) = (thread_cpu_s(), monotonic_ns());
        let mut x = 0u64;
        while monotonic_ns() - w0 < 20_000_000 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        let (c1, w1) = (thread_cpu_s(), monotonic_ns());
        // Busy: some CPU time, never more than the wall time that passed.
        assert!(
            c1 > c0 && c1 - c0 <= (w1 - w0) as f64 * 1e-9 + 1e-3,
            "{c0} {c1}"
        );
        std::thread::sleep(std::time::Duration::from_millis(30));
        // Asleep: (almost) none.
        assert!(thread_cpu_s() - c1 < 5e-3);
        // The ns reading is the same clock.
        let (a, n, b) = (thread_cpu_s(), thread_cpu_ns(), thread_cpu_s());
        assert!(
            a - 1e-9 <= n as f64 * 1e-9 && n as f64 * 1e-9 <= b + 1e-9,
            "{a} {n} {b}"
        );
    }

    #[test]
    fn monotonic_is_non_decreasing_and_advances() {
        let a = monotonic_ns();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = monotonic_ns();
        assert!(b >= a + 1_000_000, "{a} {b}");
    }

    #[test]
    fn lockstep_follows_stamps_and_never_goes_back() {
        let c = LockstepClock::new(10);
        assert_eq!(c.now_ns(), 10);
        assert_eq!(c.observe(2_500_000), 2_500_000);
        assert_eq!(c.observe(1_000), 2_500_000);
        assert_eq!(c.now_ns(), 2_500_000);
        assert_eq!(c.advance(500), 2_500_500);
        let any = AnyClock::Lockstep(c);
        assert_eq!(any.now_ns(), 2_500_500);
    }
}
