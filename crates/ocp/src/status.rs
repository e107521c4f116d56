#![allow(missing_docs)]
//! Outcome of a solve and its statistics.

/// How `solve` ended. A status, never an error: the caller decides.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum SolveStatus {
    /// Not solved yet.
    #[default]
    Unsolved,
    /// KKT error below `kkt_tol`.
    Solved,
    /// The iteration budget was used up (normal in MPC mode).
    MaxIterations,
    /// A factorization failed or a non-finite number appeared.
    NumericalError,
    /// The line search could not find an acceptable step.
    LineSearchFailed,
}

/// Wall time spent in each part of the iterations of one solve, in seconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PhaseTimes {
    /// Stage evaluation: costs, constraints, dynamics, derivatives, condensing.
    pub evaluation: f64,
    /// Backward and forward Riccati passes.
    pub riccati: f64,
    /// Expansion of condensed directions, step sizes, update of the iterate.
    pub step: f64,
}

/// Statistics of the last solve. Fixed capacity so that solving allocates nothing.
#[derive(Clone, Debug, Default)]
pub struct SolverStats {
    pub status: SolveStatus,
    pub iterations: usize,
    /// KKT error of the final iterate (evaluated after the last step).
    pub kkt_error: f64,
    /// KKT error per iteration (before its step), up to the capacity.
    pub kkt_history: Vec<f64>,
    pub primal_steps: Vec<f64>,
    pub dual_steps: Vec<f64>,
    pub times: PhaseTimes,
    /// Per-grid tasks (evaluations, recursion steps, expansions, updates) that a thread took
    /// over from the grid's owner, summed like `times` (0 on one thread; on more, the mark of a
    /// worker that fell behind: preempted, parked or on a slower vCPU).
    pub taken_over: usize,
}

impl SolverStats {
    pub fn with_capacity(n: usize) -> Self {
        Self {
            kkt_history: Vec::with_capacity(n),
            primal_steps: Vec::with_capacity(n),
            dual_steps: Vec::with_capacity(n),
            ..Default::default()
        }
    }

    pub(crate) fn reset(&mut self) {
        self.status = SolveStatus::Unsolved;
        self.iterations = 0;
        self.kkt_error = f64::NAN;
        self.kkt_history.clear();
        self.primal_steps.clear();
        self.dual_steps.clear();
        self.times = PhaseTimes::default();
        self.taken_over = 0;
    }

    pub(crate) fn record(&mut self, kkt: f64, primal: f64, dual: f64) {
        // Within the reserved capacity only: never reallocate inside a solve.
        if self.kkt_history.len() < self.kkt_history.capacity() {
            self.kkt_history.push(kkt);
            self.primal_steps.push(primal);
            self.dual_steps.push(dual);
        }
    }
}
