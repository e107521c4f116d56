//! Absolute-time periodic timer: `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`, so wake-up
//! error never accumulates; overruns skip whole periods instead of bursting to catch up.

/// What one `wait` observed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// The deadline slept to (absolute, CLOCK_MONOTONIC ns).
    pub deadline_ns: u64,
    /// When the thread actually ran again.
    pub woke_ns: u64,
    /// `woke_ns - deadline_ns` (0 if the deadline was already past on entry: see `missed`).
    pub lateness_ns: u64,
    /// Whole periods skipped because the caller returned after the next deadline.
    pub missed_periods: u64,
}

/// A periodic timer on CLOCK_MONOTONIC.
#[derive(Debug, Clone)]
pub struct PeriodicTimer {
    period_ns: u64,
    next_ns: u64,
}

impl PeriodicTimer {
    /// First deadline one period from now.
    ///
    /// # Panics
    /// If `period_ns == 0`.
    pub fn new(period_ns: u64) -> Self {
        Self::starting_at(crate::clock::monotonic_ns() + period_ns, period_ns)
    }

    /// First deadline at `first_deadline_ns`.
    pub fn starting_at(first_deadline_ns: u64, period_ns: u64) -> Self {
        assert!(period_ns > 0, "PeriodicTimer: period must be > 0");
        Self {
            period_ns,
            next_ns: first_deadline_ns,
        }
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The deadline the next `wait` sleeps to.
    pub fn next_deadline_ns(&self) -> u64 {
        self.next_ns
    }

    /// Sleeps until the next deadline (retrying on EINTR), then advances it by one period. If
    /// the caller is already past the deadline after that, skips whole periods and counts them.
    pub fn wait(&mut self) -> Tick {
        let deadline = self.next_ns;
        let ts = libc::timespec {
            tv_sec: (deadline / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline % 1_000_000_000) as libc::c_long,
        };
        loop {
            // SAFETY: valid timespec; remaining-time pointer unused with TIMER_ABSTIME.
            let rc = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    std::ptr::null_mut(),
                )
            };
            if rc != libc::EINTR {
                break;
            }
        }
        let woke = crate::clock::monotonic_ns();
        self.next_ns = deadline + self.period_ns;
        let mut missed = 0;
        if woke >= self.next_ns {
            missed = (woke - self.next_ns) / self.period_ns + 1;
            self.next_ns += missed * self.period_ns;
        }
        Tick {
            deadline_ns: deadline,
            woke_ns: woke,
            lateness_ns: woke.saturating_sub(deadline),
            missed_periods: missed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::monotonic_ns;

    #[test]
    fn deadlines_are_absolute_and_never_early() {
        let period = 2_000_000;
        let t0 = monotonic_ns();
        let mut t = PeriodicTimer::starting_at(t0 + period, period);
        for k in 1..=10u64 {
            let tick = t.wait();
            assert_eq!(tick.deadline_ns, t0 + k * period, "deadline drifted");
            assert!(tick.woke_ns >= tick.deadline_ns, "woke early");
            if tick.missed_periods > 0 {
                return; // loaded machine; the skip logic is tested below
            }
        }
    }

    #[test]
    fn overrun_skips_whole_periods() {
        let period = 1_000_000;
        let mut t = PeriodicTimer::starting_at(monotonic_ns(), period);
        let first = t.wait();
        std::thread::sleep(std::time::Duration::from_micros(3_500));
        let tick = t.wait();
        // Next deadline was one period after the first (plus any periods the first wake-up already
        // skipped on a loaded machine); we came back >= 3.5 ms after the first wake-up.
        assert_eq!(
            tick.deadline_ns,
            first.deadline_ns + (first.missed_periods + 1) * period
        );
        assert!(tick.missed_periods >= 2, "{tick:?}");
        assert!(t.next_deadline_ns() > tick.woke_ns);
        assert_eq!((t.next_deadline_ns() - first.deadline_ns) % period, 0);
    }
}
