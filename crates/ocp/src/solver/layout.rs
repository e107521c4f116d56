//! Which thread owns which grid (2 or more threads).
//!
//! A grid is evaluated, condensed, factored (its backward step), expanded and updated on the
//! thread that owns it, iteration after iteration, so its data stays in that core's caches;
//! only the Riccati recursion's value function crosses between threads, where the ownership
//! changes. On a VM whose vCPUs sit far apart (a cache-line round trip of 0.4–1 µs instead of
//! 0.1 µs) moving every grid's LQ data to the thread that takes the backward step doubled the
//! evaluation's time (docs/bench/ocp.md, "host's slow phase").
//!
//! Layout (caller = thread 0): the caller owns the head `[0, a)` and the tail `[b, n)`, the
//! workers the middle `[a, b)` in contiguous shares (the highest share on the last worker).
//! Every thread evaluates its grids last first and takes a grid's backward step as soon as the
//! recursion reaches it: the caller evaluates and factors the tail while the workers evaluate,
//! the workers factor the middle while the caller evaluates the head, then the caller factors
//! the head. The cut `(a, b)` minimises the predicted time of that pass from measured per-grid
//! costs (a moving average), and moves only when that saves more than [`MOVE_GAIN`].

/// Relative gain of the predicted pass time below which the layout stays (moving grids between
/// threads costs their cache contents).
pub(crate) const MOVE_GAIN: f64 = 0.03;
/// Weight of the newest measurement in the per-grid cost averages.
const COST_WEIGHT: f64 = 0.2;
/// Cost of one hand-over of the recursion between threads, relative to a grid's evaluation
/// (µs against ~20 µs).
const HANDOVER: f64 = 0.05;
/// A backward step's cost relative to its grid's evaluation before anything is measured (the
/// A1 jump: 6.7 µs against 21 µs).
const STEP_RATIO: f64 = 0.32;

#[derive(Debug)]
pub(crate) struct GridLayout {
    n_threads: usize,
    /// Grids the layout is for.
    n: usize,
    /// Owner thread per grid.
    owner: Vec<usize>,
    /// Per grid: moving averages of the evaluation and the backward step (seconds; relative
    /// units until measured).
    eval_cost: Vec<f64>,
    step_cost: Vec<f64>,
    measured: bool,
    /// Prefix sums of the costs (scratch of the search).
    e_sum: Vec<f64>,
    r_sum: Vec<f64>,
    /// The cut `(a, b)` in use.
    cut: (usize, usize),
}

impl GridLayout {
    pub(crate) fn new(n_threads: usize, max_grids: usize) -> Self {
        Self {
            n_threads,
            n: 0,
            owner: vec![0; max_grids],
            eval_cost: vec![1.0; max_grids],
            step_cost: vec![STEP_RATIO; max_grids],
            measured: false,
            e_sum: vec![0.0; max_grids + 1],
            r_sum: vec![0.0; max_grids + 1],
            cut: (0, 0),
        }
    }

    /// Owner of each grid (the first `n` of the last [`Self::plan`]).
    pub(crate) fn owners(&self) -> &[usize] {
        &self.owner[..self.n]
    }

    /// The cut `(a, b)` in use: the caller owns `[0, a)` and `[b, n)`.
    #[cfg(test)]
    pub(crate) fn cut(&self) -> (usize, usize) {
        self.cut
    }

    /// Folds in one iteration's measured (evaluation, backward step) times of the first
    /// `costs.len()` grids (the first measured iteration replaces the relative guesses).
    pub(crate) fn record(&mut self, costs: &[(f64, f64)]) {
        let w = if self.measured { COST_WEIGHT } else { 1.0 };
        for (i, &(e, r)) in costs.iter().enumerate() {
            self.eval_cost[i] += w * (e - self.eval_cost[i]);
            self.step_cost[i] += w * (r - self.step_cost[i]);
        }
        self.measured = true;
    }

    /// Chooses the layout of the next iteration over `n` grids; returns true when the cut
    /// moved.
    pub(crate) fn plan(&mut self, n: usize) -> bool {
        if self.n_threads < 2 || n == 0 {
            let changed = self.n != n;
            self.n = n;
            self.owner[..n].fill(0);
            self.cut = (n, n);
            return changed;
        }
        for i in 0..n {
            self.e_sum[i + 1] = self.e_sum[i] + self.eval_cost[i];
            self.r_sum[i + 1] = self.r_sum[i] + self.step_cost[i];
        }
        // one hand-over of the recursion, in the costs' units
        let h = HANDOVER * self.e_sum[n] / n as f64;
        let (mut best, mut best_t) = ((0, 0), f64::INFINITY);
        for a in 0..=n {
            for b in a..=n {
                let t = self.predict(n, a, b, h);
                if t < best_t {
                    (best, best_t) = ((a, b), t);
                }
            }
        }
        // The cut in use stays while it is nearly as good (also when the grid count changed:
        // the MPC's horizon gains or loses an impulse grid as events enter and leave it).
        let (a, b) = self.cut;
        let keep = self.n > 0
            && a <= b
            && b <= n
            && self.predict(n, a, b, h) <= best_t * (1.0 + MOVE_GAIN);
        let (a, b) = if keep { (a, b) } else { best };
        let changed = !keep || self.n != n;
        self.n = n;
        self.cut = (a, b);
        if !changed {
            return false;
        }
        let nw = self.n_threads - 1;
        for i in 0..n {
            self.owner[i] = if i < a || i >= b {
                0
            } else {
                // worker shares of the middle in grid order: worker 1 lowest
                1 + ((i - a) * nw) / (b - a)
            };
        }
        !keep
    }

    /// Predicted time of the evaluation and backward pass for the cut `(a, b)` (the worker
    /// shares taken one after the other, the highest first).
    fn predict(&self, n: usize, a: usize, b: usize, h: f64) -> f64 {
        let e = |i: usize, j: usize| self.e_sum[j] - self.e_sum[i];
        let r = |i: usize, j: usize| self.r_sum[j] - self.r_sum[i];
        // The caller evaluates and factors the tail grid by grid.
        let tail = e(b, n) + r(b, n);
        let mut t = tail;
        let nw = self.n_threads - 1;
        let m = b - a;
        // Worker w's share: grids a + ceil(w·m/nw) .. (matches `plan`'s owners).
        let start = |w: usize| a + (w * m).div_ceil(nw);
        for w in (0..nw).rev() {
            let (lo, hi) = (start(w), start(w + 1));
            if lo == hi {
                continue;
            }
            t = (t + h).max(e(lo, hi)) + r(lo, hi);
        }
        let head_ready = tail + e(0, a);
        let hand = if m > 0 { h } else { 0.0 };
        (head_ready.max(t + hand)) + r(0, a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_thread_owns_everything() {
        let mut l = GridLayout::new(1, 30);
        l.plan(23);
        assert!(l.owners().iter().all(|&k| k == 0));
    }

    #[test]
    fn two_threads_balance_the_a1_jump_costs() {
        let mut l = GridLayout::new(2, 30);
        l.plan(23);
        let (a, b) = l.cut();
        // Relative costs (1, 0.32): the middle goes to the worker, about half the grids.
        assert!(a < b && b < 23, "cut {a} {b}");
        let worker = l.owners().iter().filter(|&&k| k == 1).count();
        assert!((9..=13).contains(&worker), "worker owns {worker}");
        // Its predicted pass beats one thread's (all grids evaluated and factored in turn).
        let one = (0..23).map(|_| 1.0 + STEP_RATIO).sum::<f64>();
        assert!(l.predict(23, a, b, HANDOVER) < 0.6 * one);
    }

    #[test]
    fn the_layout_stays_unless_it_gains() {
        let mut l = GridLayout::new(2, 30);
        assert!(l.plan(23));
        let cut = l.cut();
        l.record(&[(1.0, STEP_RATIO); 23]);
        // A small change of one grid's cost does not move grids.
        let mut c = [(1.0, STEP_RATIO); 23];
        c[5].0 = 1.25;
        l.record(&c);
        assert!(!l.plan(23));
        assert_eq!(l.cut(), cut);
        // A grid count change keeps the cut while it is nearly as good.
        assert!(!l.plan(24));
        assert_eq!(l.cut(), cut);
        assert_eq!(l.owners().len(), 24);
        // Costs skewed to the tail: the caller's tail shrinks.
        let mut l2 = GridLayout::new(2, 30);
        let mut c = [(1.0, STEP_RATIO); 23];
        for x in &mut c[15..] {
            x.0 = 3.0;
        }
        l2.record(&c);
        l2.plan(23);
        let (_, b2) = l2.cut();
        assert!(b2 > cut.1, "tail cut {} should move up from {}", b2, cut.1);
    }

    #[test]
    fn three_threads_split_the_middle() {
        let mut l = GridLayout::new(3, 30);
        l.plan(23);
        let o = l.owners();
        assert!(o.contains(&1) && o.contains(&2), "{o:?}");
        // Owners are contiguous: caller head, worker 1, worker 2, caller tail.
        let mut runs = vec![o[0]];
        for &k in o {
            if *runs.last().unwrap() != k {
                runs.push(k);
            }
        }
        assert_eq!(runs, vec![0, 1, 2, 0]);
    }
}
