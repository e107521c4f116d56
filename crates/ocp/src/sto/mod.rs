//! Switching times as decision variables: phase-duration mapping (`dt_k = D_k/N_k`), the minimum
//! dwell-time constraints of paper eq. (14b) through [`crate::ipm`], an STO cost hook, and the
//! heuristic large penalty of paper §III-C.
//!
//! Event `e` ends phase `e`; phase `k` lasts `D_k = t_k − t_{k−1}` with `t_{−1} = t0` and
//! `t_ne = t0 + T` (horizon start and end fixed). The dwell-time rows `D_k − Δ_k ≥ 0` are functions
//! of one phase duration each, so their condensed gradient and curvature go into
//! [`PhaseLq`] of that same phase (exact; robotoc-notes §3.9, §10 item 2).

use crate::ipm::IpmBlock;
use crate::lq::{EventLq, GridKind, LqProblem, PhaseLq};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Errors of the switching-time data; each names the bad element.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum StoError {
    /// Switching times must be nondecreasing and inside the horizon.
    #[error("switching time {index} = {value} is out of order or outside [{t0}, {tf}]")]
    Order {
        /// Event index.
        index: usize,
        /// Its time.
        value: f64,
        /// Horizon start.
        t0: f64,
        /// Horizon end.
        tf: f64,
    },
    /// A vector has the wrong length.
    #[error("{what}: length {got}, expected {expected}")]
    Length {
        /// Which vector.
        what: &'static str,
        /// Given length.
        got: usize,
        /// Expected length.
        expected: usize,
    },
    /// A phase has no intermediate grid.
    #[error("phase {0} has no intermediate grid")]
    EmptyPhase(usize),
    /// A setting is out of range.
    #[error("setting {0} is out of range")]
    Setting(&'static str),
}

/// Horizon and switching times.
#[derive(Clone, Debug, PartialEq)]
pub struct SwitchingTimes {
    /// Horizon start.
    pub t0: f64,
    /// Horizon length T.
    pub horizon: f64,
    /// Event times (ne).
    pub ts: Vec<f64>,
}

impl SwitchingTimes {
    /// Number of events.
    pub fn num_events(&self) -> usize {
        self.ts.len()
    }

    /// Event time with the horizon ends as events −1 and ne.
    fn boundary(&self, k: isize) -> f64 {
        if k < 0 {
            self.t0
        } else if k as usize >= self.ts.len() {
            self.t0 + self.horizon
        } else {
            self.ts[k as usize]
        }
    }

    /// Duration of phase `k`.
    pub fn duration(&self, k: usize) -> f64 {
        self.boundary(k as isize) - self.boundary(k as isize - 1)
    }

    /// Check ordering within the horizon.
    pub fn validate(&self) -> Result<(), StoError> {
        let tf = self.t0 + self.horizon;
        let mut prev = self.t0;
        for (i, &t) in self.ts.iter().enumerate() {
            if !(t >= prev && t <= tf) {
                return Err(StoError::Order {
                    index: i,
                    value: t,
                    t0: self.t0,
                    tf,
                });
            }
            prev = t;
        }
        Ok(())
    }

    /// `t_e += α·dt_e` for every event (fixed events have `dt_e = 0`).
    pub fn apply_step(&mut self, dts: &[f64], alpha: f64) {
        for (t, d) in self.ts.iter_mut().zip(dts) {
            *t += alpha * d;
        }
    }
}

/// Time step and start time of every grid for a phase-based discretization: each phase's
/// intermediate/lift grids share `dt_k = D_k/N_k`; impulse and terminal grids have dt 0.
/// `kinds` as for [`LqProblem::set_structure`]. Writes `dt[i]`, `t[i]`; allocates nothing.
pub fn phase_time_steps(
    times: &SwitchingTimes,
    kinds: &[GridKind],
    dt: &mut [f64],
    t: &mut [f64],
) -> Result<(), StoError> {
    let ne = kinds.iter().filter(|k| k.ends_phase()).count();
    if ne != times.num_events() {
        return Err(StoError::Length {
            what: "switching times",
            got: times.num_events(),
            expected: ne,
        });
    }
    if dt.len() < kinds.len() || t.len() < kinds.len() {
        return Err(StoError::Length {
            what: "dt/t output",
            got: dt.len().min(t.len()),
            expected: kinds.len(),
        });
    }
    let mut start = 0;
    let mut phase = 0;
    let mut time = times.t0;
    for i in 0..kinds.len() {
        let k = kinds[i];
        if k.ends_phase() || k == GridKind::Terminal {
            let n = kinds[start..=i].iter().filter(|k| k.has_control()).count();
            if n == 0 {
                return Err(StoError::EmptyPhase(phase));
            }
            let h = times.duration(phase) / n as f64;
            for j in start..=i {
                dt[j] = if kinds[j].has_control() { h } else { 0.0 };
                t[j] = time;
                time += dt[j];
            }
            // the impulse grid sits exactly at its event time; avoid round-off drift
            if k.ends_phase() && phase < times.num_events() {
                time = times.ts[phase];
            }
            start = i + 1;
            phase += 1;
        }
    }
    Ok(())
}

/// Minimum dwell-time constraints `D_k − Δ_k ≥ 0` for every phase, with their slacks and duals.
#[derive(Clone, Debug)]
pub struct DwellTimes {
    /// Minimum dwell time per phase (ne + 1).
    pub min_dwell: Vec<f64>,
    /// Interior-point data, one row per phase.
    pub ipm: IpmBlock,
}

impl DwellTimes {
    /// Constraints for `min_dwell.len()` phases.
    pub fn new(min_dwell: Vec<f64>) -> Self {
        let n = min_dwell.len();
        Self {
            min_dwell,
            ipm: IpmBlock::new(n),
        }
    }

    /// No rows, storage for `cap` rows: [`Self::resize`] and [`Self::pop_front`]
    /// allocate nothing within it.
    pub fn with_capacity(cap: usize) -> Self {
        let mut d = Self::new(vec![0.0; cap]);
        d.resize(0, 0.0);
        d
    }

    /// `n` rows: rows past the old length get `min_dwell` and slack = dual = 0
    /// (not interior: [`Self::repair`] initializes them).
    pub fn resize(&mut self, n: usize, min_dwell: f64) {
        self.min_dwell.resize(n, min_dwell);
        for v in self.ipm.rows_mut() {
            v.resize(n, 0.0);
        }
    }

    /// Drops row 0 (its phase has passed); the other rows keep their slacks and duals.
    pub fn pop_front(&mut self) {
        if self.min_dwell.is_empty() {
            return;
        }
        self.min_dwell.remove(0);
        for v in self.ipm.rows_mut() {
            v.remove(0);
        }
    }

    /// Marks row `k` for re-initialization by [`Self::repair`].
    pub fn invalidate(&mut self, k: usize) {
        self.ipm.s[k] = 0.0;
        self.ipm.w[k] = 0.0;
    }

    /// Evaluates and keeps every row whose slack and dual are positive and
    /// finite; the others are initialized as in [`Self::init`]. Returns how
    /// many rows were initialized.
    pub fn repair(&mut self, times: &SwitchingTimes, mu: f64) -> Result<usize, StoError> {
        self.evaluate(times)?;
        let smin = mu.sqrt();
        let b = &mut self.ipm;
        let mut n = 0;
        for k in 0..b.s.len() {
            let ok = |x: f64| x > 0.0 && x.is_finite();
            if !(ok(b.s[k]) && ok(b.w[k])) {
                b.s[k] = b.g[k].max(smin);
                b.w[k] = mu / b.s[k];
                n += 1;
            }
        }
        Ok(n)
    }

    /// Evaluates and sets `s = g` on every row with `g > 0` (a feasible row
    /// then has no primal residual and stays feasible under fraction-to-boundary
    /// steps, the rows being linear in the times); returns the number of
    /// infeasible rows (`g ≤ 0`), which keep their slack.
    pub fn reset_feasible_slacks(&mut self, times: &SwitchingTimes) -> Result<usize, StoError> {
        self.evaluate(times)?;
        let b = &mut self.ipm;
        let mut bad = 0;
        for k in 0..b.s.len() {
            if b.g[k] > 0.0 {
                b.s[k] = b.g[k];
            } else {
                bad += 1;
            }
        }
        Ok(bad)
    }

    fn check(&self, times: &SwitchingTimes) -> Result<(), StoError> {
        if self.min_dwell.len() != times.num_events() + 1 {
            return Err(StoError::Length {
                what: "min_dwell",
                got: self.min_dwell.len(),
                expected: times.num_events() + 1,
            });
        }
        Ok(())
    }

    /// Evaluate `g_k = D_k − Δ_k` at the current switching times.
    pub fn evaluate(&mut self, times: &SwitchingTimes) -> Result<(), StoError> {
        self.check(times)?;
        for k in 0..self.min_dwell.len() {
            self.ipm.g[k] = times.duration(k) - self.min_dwell[k];
        }
        Ok(())
    }

    /// Evaluate and initialize slacks and duals (`s = max(g, √μ)`, `w = μ/s`).
    pub fn init(&mut self, times: &SwitchingTimes, mu: f64) -> Result<(), StoError> {
        self.evaluate(times)?;
        self.ipm.init(mu);
        Ok(())
    }

    /// Condense the barrier into the phase terms of `lq` (adds to `phases[k]` for phases whose
    /// duration moves): `qtt += σ_k`, `h += cond_k − w_k` (∂g_k/∂D_k = 1).
    pub fn condense_into(&mut self, lq: &mut LqProblem, mu: f64) {
        self.ipm.condense(mu);
        let n = self.min_dwell.len().min(lq.num_events() + 1);
        for k in 0..n {
            if lq.phase_sto(k) {
                let p: &mut PhaseLq = &mut lq.phases[k];
                p.qtt += self.ipm.sigma[k];
                p.h += self.ipm.cond[k] - self.ipm.w[k];
            }
        }
    }

    /// Slack and dual steps from the phase-duration steps `ddur` of the LQ solution.
    pub fn expand(&mut self, ddur: &[f64], mu: f64) {
        let n = self.min_dwell.len();
        self.ipm.expand(&ddur[..n], mu);
    }

    /// Squared residuals (primal, complementarity) for the KKT error.
    pub fn kkt_terms(&self, mu: f64) -> (f64, f64) {
        (
            self.ipm.primal_residual_sq(),
            self.ipm.complementarity_sq(mu),
        )
    }
}

/// STO cost hook: a cost on the switching times. Its derivatives go into the events of the LQ
/// problem ([`crate::lq::EventLq`]: gradient `h`, diagonal curvature `qtt`).
pub trait StoCost {
    /// Cost value.
    fn value(&self, ts: &[f64]) -> f64;
    /// Add gradient and diagonal Hessian in the switching times to `events[e].h`, `.qtt`.
    fn add_derivatives(&self, ts: &[f64], events: &mut [EventLq]);
}

/// `½ Σ w_e (t_e − t_ref,e)²`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuadraticStoCost {
    /// Weight per event.
    pub weight: Vec<f64>,
    /// Reference time per event.
    pub reference: Vec<f64>,
}

impl StoCost for QuadraticStoCost {
    fn value(&self, ts: &[f64]) -> f64 {
        ts.iter()
            .zip(&self.weight)
            .zip(&self.reference)
            .map(|((t, w), r)| 0.5 * w * (t - r).powi(2))
            .sum()
    }
    fn add_derivatives(&self, ts: &[f64], events: &mut [EventLq]) {
        let n = ts.len().min(self.weight.len()).min(events.len());
        for e in 0..n {
            events[e].h += self.weight[e] * (ts[e] - self.reference[e]);
            events[e].qtt += self.weight[e];
        }
    }
}

/// Reset the event terms of `lq` and add the STO cost's derivatives (allocates nothing).
pub fn sto_cost_into(cost: &dyn StoCost, times: &SwitchingTimes, lq: &mut LqProblem) {
    let ne = lq.num_events().min(times.num_events());
    for ev in &mut lq.events[..ne] {
        ev.h = 0.0;
        ev.qtt = 0.0;
    }
    cost.add_derivatives(&times.ts[..ne], &mut lq.events[..ne]);
}

/// When the heuristic large penalty on the switching-time Hessian (paper §III-C) is active.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StoRegMode {
    /// Never.
    Off,
    /// During the first `iterations` iterations (robotoc's rule).
    Iterations,
    /// While the KKT error exceeds `kkt_threshold`.
    KktThreshold,
    /// While either holds.
    Either,
}

/// Settings of the heuristic switching-time regularization.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StoRegSettings {
    /// Rule.
    pub mode: StoRegMode,
    /// Penalty added to the curvature of every optimized switching time.
    pub value: f64,
    /// Iterations (since the last (re)initialization) during which it is on.
    pub iterations: usize,
    /// KKT error above which it is on.
    pub kkt_threshold: f64,
}

impl Default for StoRegSettings {
    fn default() -> Self {
        Self {
            mode: StoRegMode::Off,
            value: 1e30,
            iterations: 0,
            kkt_threshold: 1e-1,
        }
    }
}

impl StoRegSettings {
    /// Check the settings.
    pub fn validate(&self) -> Result<(), StoError> {
        if self.value.is_nan() || self.value < 0.0 {
            return Err(StoError::Setting("value"));
        }
        if self.kkt_threshold.is_nan() || self.kkt_threshold < 0.0 {
            return Err(StoError::Setting("kkt_threshold"));
        }
        Ok(())
    }

    /// Regularization for inner iteration `iter` (0-based) at KKT error `kkt`.
    pub fn regularization(&self, iter: usize, kkt: f64) -> f64 {
        let by_iter = iter < self.iterations;
        let by_kkt = kkt > self.kkt_threshold;
        let on = match self.mode {
            StoRegMode::Off => false,
            StoRegMode::Iterations => by_iter,
            StoRegMode::KktThreshold => by_kkt,
            StoRegMode::Either => by_iter || by_kkt,
        };
        if on { self.value } else { 0.0 }
    }
}
