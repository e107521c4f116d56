//! The MPC API of [`OcpSolver`] (kairos-mpc): small additive hooks for the receding-horizon
//! controller; no allocation while the sequence fits the capacities reserved at construction.

use super::*;

impl<R: RobotModel> OcpSolver<R>
where
    R::Data: Send,
{
    /// The contact sequence, for in-place edits (`pop_front`, `push_back`,
    /// `set_event_time`, `set_positions`); call [`Self::mpc_discretize`] after.
    pub fn mpc_contact_sequence_mut(&mut self) -> &mut ContactSequence {
        &mut self.cs
    }

    /// Re-discretizes the horizon from `t0` for the current contact sequence.
    /// The per-grid solutions are left as they are (the caller re-maps them).
    pub fn mpc_discretize(&mut self, t0: f64) -> Result<(), SetupError> {
        self.td.discretize(&self.cs, t0)?;
        // Switching-constraint rows of the previous horizon are stale: a grid that
        // carried them may now be an impulse or terminal grid (fails validation).
        for g in self.lq.grids.iter_mut() {
            g.nc = 0;
        }
        self.set_structure()?;
        Ok(())
    }

    /// Wakes parked pool workers so that they spin again by the time the next `solve`
    /// dispatches (call it when a control cycle starts: the wake-up then overlaps the
    /// cycle's sequential prologue instead of the first evaluation).
    pub fn mpc_prewake(&self) {
        self.pool.prewake();
    }

    /// Iteration budget of the next `solve` (capped at the budget given to `new`,
    /// whose statistics capacity it sized).
    pub fn mpc_set_max_iter(&mut self, n: usize) {
        let cap = self.stats.kkt_history.capacity().saturating_sub(1).max(1);
        self.settings.max_iter = n.clamp(1, cap);
    }

    /// Riccati factors of the last iteration (`K`, `k` per grid).
    pub fn mpc_riccati_factors(&self) -> &[crate::riccati::RiccatiFactor] {
        self.riccati.factors()
    }

    /// Pops the first event of the contact sequence (it has passed) together
    /// with the dwell-time row of its phase; call [`Self::mpc_discretize`] after.
    pub fn mpc_pop_front_event(&mut self) {
        if self.cs.n_events() > 0 {
            self.cs.pop_front();
            self.dwell.pop_front();
        }
    }

    /// Minimum dwell times per phase without touching the dwell slacks and
    /// duals (warm start; `set_min_dwell_times` re-initializes them).
    pub fn mpc_set_min_dwell_times(&mut self, min_dwell: &[f64]) -> Result<(), SetupError> {
        if min_dwell.len() != self.td.n_phases() {
            return Err(SetupError::Settings(SettingsError::BadLength {
                field: "min_dwell",
                len: min_dwell.len(),
                expected: self.td.n_phases(),
            }));
        }
        self.dwell.min_dwell.copy_from_slice(min_dwell);
        Ok(())
    }

    /// Dwell-time constraint values `D_k − Δ_k`, slacks and duals (phase order).
    pub fn mpc_dwell(&self) -> &crate::ipm::IpmBlock {
        &self.dwell.ipm
    }

    /// Restarts the §III-C regularization rule (iteration count, release) as
    /// `init_ipm` does, without touching the iterate.
    pub fn mpc_reset_sto_reg(&mut self) {
        self.inner_iter = 0;
        self.sto_released = false;
    }

    /// Steps (since construction) that froze the switching times because the
    /// Riccati pass with free times was indefinite (`sto_freeze_on_failure`).
    pub fn sto_frozen_steps(&self) -> usize {
        self.sto_frozen_steps
    }

    /// The STO cost for in-place edits (weights and references per event of
    /// the horizon; no allocation within the capacity the caller reserved).
    pub fn mpc_sto_cost_mut(&mut self) -> &mut Option<QuadraticStoCost> {
        &mut self.sto_cost
    }

    /// The §III-C switching-time regularization of the following iterations.
    pub fn mpc_set_sto_reg(&mut self, reg: StoRegSettings) {
        self.settings.sto_reg = reg;
    }

    /// Warm start of the interior point after a re-discretization and remap:
    /// `from[i]` is the layout of the grid whose solution was copied into grid
    /// `i` (None: nothing copied). Grids whose inequality rows match that
    /// layout keep their slacks and duals (entries that are not positive and
    /// finite are repaired: s = √μ, w = μ/s); the others are initialized from
    /// the residuals like [`Self::init_ipm`]. Dwell-time rows are kept, new
    /// ones initialized. Unlike `init_ipm` this keeps the §III-C regularization
    /// state (iteration count, release). Allocates nothing.
    pub fn mpc_warm_ipm(&mut self, from: &[Option<StageLayout>]) -> WarmStartReport {
        let n = self.td.len();
        let mu = self.model.barrier;
        let smin = mu.sqrt();
        let mut rep = WarmStartReport::default();
        for i in 0..n {
            let g = *self.td.grid(i);
            let l = self.model.layout(&g, &self.cs);
            let keep = from
                .get(i)
                .copied()
                .flatten()
                .is_some_and(|o| same_inequalities(&o, &l));
            if keep {
                let s = &mut self.sols[i];
                let m = l.n_ineq;
                // Almost always all valid: one branch-free pass (it vectorizes) before the
                // repair loop (a finite positive x is one with 0 < x ≤ f64::MAX; NaN fails both).
                let valid =
                    |v: &[f64]| v.iter().fold(true, |a, &x| a & (x > 0.0) & (x <= f64::MAX));
                if valid(&s.slack[..m]) && valid(&s.dual[..m]) {
                    continue;
                }
                for k in 0..m {
                    let ok = |x: f64| x > 0.0 && x.is_finite();
                    if !ok(s.slack[k]) {
                        s.slack[k] = smin;
                        rep.repaired += 1;
                    }
                    if !ok(s.dual[k]) {
                        s.dual[k] = mu / s.slack[k];
                        rep.repaired += 1;
                    }
                }
            } else {
                self.init_grid_ipm(i);
                rep.reinitialized_grids += 1;
            }
        }
        self.sync_times();
        rep.reinitialized_dwell = self.dwell.repair(&self.times, mu).unwrap_or(usize::MAX);
        if self.settings.dwell_slack_reset {
            let _ = self.dwell.reset_feasible_slacks(&self.times);
        }
        self.filter.clear();
        rep
    }

    /// Hessian model of the following iterations (exact for an offline initial
    /// solve, Gauss–Newton in the loop).
    pub fn mpc_set_hessian(&mut self, mode: HessianMode) {
        self.settings.hessian = mode;
        self.model.hessian = mode;
    }
}

/// What [`OcpSolver::mpc_warm_ipm`] had to re-initialize.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WarmStartReport {
    /// Grids whose slacks and duals came from a different inequality layout (or none).
    pub reinitialized_grids: usize,
    /// Slack or dual entries of kept grids that were not positive and finite.
    pub repaired: usize,
    /// Dwell-time rows initialized (new phases; `usize::MAX`: length mismatch).
    pub reinitialized_dwell: usize,
}

/// Same inequality rows in the same order (slacks and duals transfer).
fn same_inequalities(a: &StageLayout, b: &StageLayout) -> bool {
    a.n_ineq == b.n_ineq
        && a.mask == b.mask
        && a.joint_pos == b.joint_pos
        && a.joint_vel == b.joint_vel
        && a.joint_torque == b.joint_torque
        && a.cone == b.cone
}
