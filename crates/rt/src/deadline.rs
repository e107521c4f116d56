//! Deadline-miss accounting with a fixed-size log-linear histogram (no allocation): counts,
//! maximum lateness, p50/p99 of compute time.

const LINEAR: usize = 64;
const SUB_BITS: u32 = 5;
const SUB: usize = 1 << SUB_BITS;
const MAX_EXP: u32 = 40; // values up to 2^40 ns (~18 min); larger ones land in the last bucket
/// Number of buckets of [`Histogram`].
pub const BUCKETS: usize = LINEAR + (MAX_EXP as usize - 6) * SUB;

/// Histogram of ns values: exact below 64 ns, then 32 buckets per octave (relative bucket
/// width <= 1/32, reported quantiles are bucket midpoints, so error <= ~1.6 %).
#[derive(Clone)]
pub struct Histogram {
    counts: [u32; BUCKETS],
    total: u64,
    max: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: [0; BUCKETS],
            total: 0,
            max: 0,
        }
    }
}

impl std::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Histogram")
            .field("total", &self.total)
            .field("p50", &self.quantile(0.5))
            .field("p99", &self.quantile(0.99))
            .field("max", &self.max)
            .finish()
    }
}

fn bucket_of(v: u64) -> usize {
    if v < LINEAR as u64 {
        return v as usize;
    }
    let e = 63 - v.leading_zeros(); // >= 6
    if e >= MAX_EXP {
        return BUCKETS - 1;
    }
    let m = ((v >> (e - SUB_BITS)) as usize) & (SUB - 1);
    LINEAR + (e as usize - 6) * SUB + m
}

/// (lower bound, width) of bucket `i`.
fn bucket_range(i: usize) -> (u64, u64) {
    if i < LINEAR {
        return (i as u64, 1);
    }
    let e = ((i - LINEAR) / SUB) as u32 + 6;
    let m = ((i - LINEAR) % SUB) as u64;
    let w = 1u64 << (e - SUB_BITS);
    ((SUB as u64 + m) * w, w)
}

impl Histogram {
    pub fn record(&mut self, v_ns: u64) {
        let b = bucket_of(v_ns);
        self.counts[b] = self.counts[b].saturating_add(1);
        self.total += 1;
        self.max = self.max.max(v_ns);
    }

    pub fn count(&self) -> u64 {
        self.total
    }

    pub fn max(&self) -> u64 {
        self.max
    }

    /// Value at quantile `q` in [0, 1] (nearest rank), as the bucket midpoint, capped at the max
    /// seen; 0 when empty.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut acc = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            acc += c as u64;
            if acc >= rank {
                let (lo, w) = bucket_range(i);
                return (lo + w / 2).min(self.max);
            }
        }
        self.max
    }

    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

/// Per-loop deadline accounting: feed it each cycle's compute time and the timer's tick.
#[derive(Debug, Clone)]
pub struct DeadlineMonitor {
    budget_ns: u64,
    cycles: u64,
    misses: u64,
    missed_periods: u64,
    max_lateness_ns: u64,
    compute: Histogram,
    /// The control thread's CPU time per cycle: what the computation itself took, without
    /// the time the thread waited for a core.
    compute_cpu: Histogram,
    cpu_misses: u64,
}

/// A copyable summary of [`DeadlineMonitor`] (e.g. for a status sample).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DeadlineSummary {
    pub cycles: u64,
    /// Cycles whose compute time exceeded the budget.
    pub misses: u64,
    /// Timer periods skipped entirely (overruns).
    pub missed_periods: u64,
    /// Worst wake-up lateness seen.
    pub max_lateness_ns: u64,
    pub compute_p50_ns: u64,
    pub compute_p99_ns: u64,
    pub compute_max_ns: u64,
    /// Thread CPU time of the cycles.
    pub compute_cpu_p50_ns: u64,
    pub compute_cpu_p99_ns: u64,
    /// Misses whose thread CPU time alone exceeded the budget; the other misses are time the
    /// thread waited (preemption, a busy core), not computation.
    pub cpu_misses: u64,
}

impl DeadlineMonitor {
    /// `budget_ns`: the compute time allowed per cycle (usually the period).
    pub fn new(budget_ns: u64) -> Self {
        Self {
            budget_ns,
            cycles: 0,
            misses: 0,
            missed_periods: 0,
            max_lateness_ns: 0,
            compute: Histogram::default(),
            compute_cpu: Histogram::default(),
            cpu_misses: 0,
        }
    }

    pub fn budget_ns(&self) -> u64 {
        self.budget_ns
    }

    /// Records the wake-up of a cycle.
    pub fn record_tick(&mut self, tick: &crate::timer::Tick) {
        self.max_lateness_ns = self.max_lateness_ns.max(tick.lateness_ns);
        self.missed_periods += tick.missed_periods;
    }

    /// Records a cycle's compute time (wall) and the thread CPU time in it; returns true if
    /// the wall time missed the budget.
    pub fn record_compute(&mut self, compute_ns: u64, cpu_ns: u64) -> bool {
        self.cycles += 1;
        self.compute.record(compute_ns);
        self.compute_cpu.record(cpu_ns);
        let miss = compute_ns > self.budget_ns;
        self.misses += miss as u64;
        self.cpu_misses += (miss && cpu_ns > self.budget_ns) as u64;
        miss
    }

    pub fn compute_histogram(&self) -> &Histogram {
        &self.compute
    }

    pub fn summary(&self) -> DeadlineSummary {
        DeadlineSummary {
            cycles: self.cycles,
            misses: self.misses,
            missed_periods: self.missed_periods,
            max_lateness_ns: self.max_lateness_ns,
            compute_p50_ns: self.compute.quantile(0.5),
            compute_p99_ns: self.compute.quantile(0.99),
            compute_max_ns: self.compute.max(),
            compute_cpu_p50_ns: self.compute_cpu.quantile(0.5),
            compute_cpu_p99_ns: self.compute_cpu.quantile(0.99),
            cpu_misses: self.cpu_misses,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_cover_and_contain_their_values() {
        for v in (0..5000u64).chain([1 << 20, 123_456_789, (1 << 40) - 1]) {
            let (lo, w) = bucket_range(bucket_of(v));
            assert!(lo <= v && v < lo + w, "v {v} lo {lo} w {w}");
            assert!(
                w as f64 <= (v as f64 / 32.0).max(1.0) * 1.0001,
                "v {v} w {w}"
            );
        }
        assert_eq!(bucket_of(u64::MAX), BUCKETS - 1);
        // Buckets are ordered.
        for i in 1..BUCKETS {
            assert!(bucket_range(i).0 > bucket_range(i - 1).0);
        }
    }

    #[test]
    fn quantiles_match_exact_within_bucket_error() {
        // Deterministic pseudo-random compute times, 1 µs .. 3 ms, heavy tail.
        let mut x = 0x9e3779b97f4a7c15u64;
        let mut vals = Vec::new();
        let mut h = Histogram::default();
        for _ in 0..20_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let u = (x >> 11) as f64 / (1u64 << 53) as f64;
            let v = (1_000.0 + 3_000_000.0 * u.powi(6)) as u64;
            vals.push(v);
            h.record(v);
        }
        vals.sort_unstable();
        for q in [0.5, 0.9, 0.99, 0.999] {
            let exact = vals[((q * vals.len() as f64).ceil() as usize).max(1) - 1] as f64;
            let got = h.quantile(q) as f64;
            assert!(
                (got - exact).abs() <= exact / 32.0,
                "q {q}: exact {exact} got {got}"
            );
        }
        assert_eq!(h.max(), *vals.last().unwrap());
        assert_eq!(h.count(), 20_000);
    }

    #[test]
    fn monitor_counts_misses_and_lateness() {
        let mut m = DeadlineMonitor::new(2_500_000);
        // (wall, thread CPU): the 3 ms cycle computed for 2.6 ms, the 2.500001 ms one waited.
        for (c, cpu) in [
            (100_000, 90_000),
            (3_000_000, 2_600_000),
            (200_000, 200_000),
            (2_500_000, 2_500_000),
            (2_500_001, 1_000_000),
        ] {
            m.record_compute(c, cpu);
        }
        m.record_tick(&crate::timer::Tick {
            deadline_ns: 0,
            woke_ns: 70_000,
            lateness_ns: 70_000,
            missed_periods: 0,
        });
        m.record_tick(&crate::timer::Tick {
            deadline_ns: 0,
            woke_ns: 9_000,
            lateness_ns: 9_000,
            missed_periods: 2,
        });
        let s = m.summary();
        assert_eq!(s.cycles, 5);
        assert_eq!(s.misses, 2);
        assert_eq!(s.cpu_misses, 1);
        let cpu_p50 = s.compute_cpu_p50_ns as f64;
        assert!(
            (cpu_p50 - 1_000_000.0).abs() < 1_000_000.0 / 32.0,
            "{cpu_p50}"
        );
        assert_eq!(s.missed_periods, 2);
        assert_eq!(s.max_lateness_ns, 70_000);
        assert_eq!(s.compute_max_ns, 3_000_000);
        let p50 = s.compute_p50_ns as f64;
        assert!((p50 - 2_500_000.0).abs() < 2_500_000.0 / 32.0, "{p50}");
    }
}
