#![allow(missing_docs)]
//! Problem and solver settings: serde structs with documented defaults and `validate()`.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A setting that is out of range; names the field.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SettingsError {
    #[error("setting `{field}` = {value} is invalid: {reason}")]
    BadValue {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("setting `{field}` has length {len}, expected {expected}")]
    BadLength {
        field: &'static str,
        len: usize,
        expected: usize,
    },
}

fn positive(field: &'static str, value: f64) -> Result<(), SettingsError> {
    if value > 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(SettingsError::BadValue {
            field,
            value,
            reason: "must be > 0 and finite",
        })
    }
}

fn nonneg(field: &'static str, value: f64) -> Result<(), SettingsError> {
    if value >= 0.0 && value.is_finite() {
        Ok(())
    } else {
        Err(SettingsError::BadValue {
            field,
            value,
            reason: "must be >= 0 and finite",
        })
    }
}

fn nonneg_all(field: &'static str, v: &[f64], expected: usize) -> Result<(), SettingsError> {
    if v.len() != expected {
        return Err(SettingsError::BadLength {
            field,
            len: v.len(),
            expected,
        });
    }
    v.iter().try_for_each(|&x| nonneg(field, x))
}

/// How the barrier parameter evolves during a solve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BarrierMode {
    /// Constant barrier (the paper and robotoc: 1e-3).
    Fixed,
    /// Multiply by `barrier_decrease_factor` whenever the barrier subproblem is
    /// solved to `kkt_tol` relative, down to `barrier_min` (offline solves).
    Decreasing,
}

/// Step acceptance.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LineSearchMode {
    /// Fraction-to-boundary step only (MPC mode).
    None,
    /// Backtracking on a (cost + barrier, constraint violation) filter (offline).
    Filter,
}

/// How the stage linearization is computed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Evaluation {
    /// Analytical derivatives and structured condensing (`stage::fast`).
    #[default]
    Fast,
    /// Central finite differences of the residual stack (reference path).
    FiniteDifference,
}

/// Hessian of the Newton step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HessianMode {
    /// Costs and barrier terms only (robotoc, the paper; MPC).
    #[default]
    GaussNewton,
    /// Adds the multiplier curvature of the dynamics, contact and inequality
    /// rows (central second differences, slow: offline solves). Needed to
    /// converge tightly: the multipliers of the A1 jump are large (|λ| ~ 300),
    /// and Gauss–Newton then contracts too little or not at all.
    Exact,
}

/// Interior-point solver settings. Defaults follow robotoc-notes §4, §5.5.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverSettings {
    /// Iteration budget of one `solve` (default 100).
    pub max_iter: usize,
    /// Converged when the KKT error is below this (default 1e-7).
    pub kkt_tol: f64,
    /// Barrier parameter (default 1e-3).
    pub barrier: f64,
    pub barrier_mode: BarrierMode,
    /// Lower end of a decreasing barrier (default 1e-6).
    pub barrier_min: f64,
    /// Factor of a decreasing barrier (default 0.2).
    pub barrier_decrease_factor: f64,
    /// Fraction-to-boundary rule (default 0.995).
    pub fraction_to_boundary: f64,
    pub line_search: LineSearchMode,
    /// Backtracking factor (default 0.75).
    pub step_reduction: f64,
    /// Smallest trial step (default 0.05).
    pub min_step: f64,
    /// Filter margins on cost and violation (default 0.005).
    pub filter_margin: f64,
    /// Threads for stage-parallel evaluation, incl. the caller (default 1).
    pub n_threads: usize,
    /// Core per pool worker: empty (default, no pinning) or `n_threads - 1`
    /// entries. The caller pins itself.
    pub worker_cores: Vec<usize>,
    /// SCHED_FIFO priority (1..=98) of the pool workers (default none); a
    /// refusal is reported by `OcpSolver::worker_reports`, not an error.
    pub fifo_priority: Option<i32>,
    /// How long an idle pool worker spins before it parks, µs (default 200).
    pub worker_spin_us: u64,
    /// Fail setup when a worker's pinning or SCHED_FIFO is refused (default false:
    /// degrade with a warning, reported by `OcpSolver::worker_reports`).
    pub worker_require_rt: bool,
    /// Stack of each pool worker, bytes (default 2 MiB).
    pub worker_stack_bytes: usize,
    /// Stack bytes each worker touches at start-up (default 256 KiB, at most half the stack).
    pub worker_prefault_stack_bytes: usize,
    /// Central-difference step of the temporary numerical linearization (default 1e-6).
    pub fd_step: f64,
    /// Stage linearization (default `fast`; `finite_difference` uses `fd_step`).
    pub evaluation: Evaluation,
    /// Hessian of the Newton step (default Gauss–Newton).
    pub hessian: HessianMode,
    /// Smallest diagonal shift of the exact stage Hessian (default 1e-9). The
    /// shift starts at max(1e-4, this), grows ×10 while the model is
    /// indefinite (up to 6 times, then a Gauss–Newton step) and shrinks ÷3 per step.
    pub hessian_regularization: f64,
    /// Exact mode takes Gauss–Newton steps while the KKT error (without the
    /// switching-time rows) is at or above this (default 1): far from a
    /// solution the exact model misleads.
    pub exact_hessian_below: f64,
    /// Cap on the nominal switching-time step in the Riccati safeguard (default 0.1 s).
    pub max_dts: f64,
    /// Minimum dwell time of every phase unless set per phase (default √ε ≈ 1.5e-8 s, robotoc).
    pub min_dwell: f64,
    /// The heuristic large penalty on switching-time steps (paper §III-C;
    /// default off). Its KKT threshold is compared with the KKT error without
    /// the switching-time rows.
    pub sto_reg: crate::sto::StoRegSettings,
    /// After every step (and `mpc_warm_ipm`), set the slack of each feasible
    /// dwell-time row to its value (`s = g`): the minimum dwell times then hold
    /// at every iterate once they hold (default off; the MPC turns it on).
    pub dwell_slack_reset: bool,
    /// When the Riccati pass with free switching times finds an indefinite
    /// reduced Hessian, retry it with the §III-C penalty (`sto_reg.value`) for
    /// that step instead of failing (default off; the MPC turns it on).
    pub sto_freeze_on_failure: bool,
}

impl Default for SolverSettings {
    fn default() -> Self {
        let pool_defaults = kairos_rt::pool::PoolSettings::default();
        Self {
            max_iter: 100,
            kkt_tol: 1e-7,
            barrier: 1e-3,
            barrier_mode: BarrierMode::Fixed,
            barrier_min: 1e-6,
            barrier_decrease_factor: 0.2,
            fraction_to_boundary: 0.995,
            line_search: LineSearchMode::None,
            step_reduction: 0.75,
            min_step: 0.05,
            filter_margin: 0.005,
            n_threads: 1,
            worker_cores: Vec::new(),
            fifo_priority: None,
            worker_spin_us: pool_defaults.spin_us,
            worker_require_rt: pool_defaults.require_rt,
            worker_stack_bytes: pool_defaults.stack_bytes,
            worker_prefault_stack_bytes: pool_defaults.prefault_stack_bytes,
            fd_step: 1e-6,
            evaluation: Evaluation::Fast,
            hessian: HessianMode::GaussNewton,
            hessian_regularization: 1e-9,
            exact_hessian_below: 1.0,
            max_dts: 0.1,
            min_dwell: 1.5e-8,
            sto_reg: crate::sto::StoRegSettings::default(),
            dwell_slack_reset: false,
            sto_freeze_on_failure: false,
        }
    }
}

impl SolverSettings {
    pub fn validate(&self) -> Result<(), SettingsError> {
        if self.max_iter == 0 {
            return Err(SettingsError::BadValue {
                field: "max_iter",
                value: 0.0,
                reason: "must be >= 1",
            });
        }
        positive("kkt_tol", self.kkt_tol)?;
        positive("barrier", self.barrier)?;
        positive("barrier_min", self.barrier_min)?;
        let unit = |field, v: f64| {
            if v > 0.0 && v < 1.0 {
                Ok(())
            } else {
                Err(SettingsError::BadValue {
                    field,
                    value: v,
                    reason: "must be in (0, 1)",
                })
            }
        };
        unit("barrier_decrease_factor", self.barrier_decrease_factor)?;
        unit("fraction_to_boundary", self.fraction_to_boundary)?;
        unit("step_reduction", self.step_reduction)?;
        unit("min_step", self.min_step)?;
        unit("filter_margin", self.filter_margin)?;
        if self.n_threads == 0 || self.n_threads > kairos_rt::pool::MAX_THREADS {
            return Err(SettingsError::BadValue {
                field: "n_threads",
                value: self.n_threads as f64,
                reason: "must be in 1..=32 (the worker pool's limit)",
            });
        }
        if !self.worker_cores.is_empty() && self.worker_cores.len() != self.n_threads - 1 {
            return Err(SettingsError::BadLength {
                field: "worker_cores",
                len: self.worker_cores.len(),
                expected: self.n_threads - 1,
            });
        }
        if let Some(p) = self.fifo_priority
            && !(1..=98).contains(&p)
        {
            return Err(SettingsError::BadValue {
                field: "fifo_priority",
                value: p as f64,
                reason: "must be in 1..=98",
            });
        }
        positive("fd_step", self.fd_step)?;
        nonneg("hessian_regularization", self.hessian_regularization)?;
        positive("exact_hessian_below", self.exact_hessian_below)?;
        positive("max_dts", self.max_dts)?;
        nonneg("min_dwell", self.min_dwell)?;
        if self.sto_reg.validate().is_err() {
            return Err(SettingsError::BadValue {
                field: "sto_reg",
                value: self.sto_reg.value,
                reason: "value and kkt_threshold must be >= 0",
            });
        }
        Ok(())
    }
}

/// Weighted-residual costs (robotoc-notes §2.7, §6.2). Vectors are per tangent
/// coordinate (nv) or per joint (nu); an empty vector means all zero.
/// Stage terms are integrated with dt; terminal and impact terms are not.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CostSettings {
    /// Reference configuration (nq); empty = the initial configuration.
    pub q_ref: Vec<f64>,
    pub v_ref: Vec<f64>,
    pub u_ref: Vec<f64>,
    pub q_weight: Vec<f64>,
    pub q_weight_terminal: Vec<f64>,
    pub q_weight_impact: Vec<f64>,
    pub v_weight: Vec<f64>,
    pub v_weight_terminal: Vec<f64>,
    pub v_weight_impact: Vec<f64>,
    pub a_weight: Vec<f64>,
    /// Weight on the impulse velocity change δv.
    pub dv_weight_impact: Vec<f64>,
    pub u_weight: Vec<f64>,
    /// Contact-force regularization w·‖f − f_ref‖² (stage, LOCAL forces).
    pub force_weight: f64,
    /// Impulse regularization on impact grids.
    pub impulse_weight: f64,
    /// Frame-position costs.
    pub frames: Vec<FrameCost>,
    /// Centre-of-mass cost.
    pub com: Option<PointCost>,
}

/// w·‖p − p_ref‖² on a model frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameCost {
    pub frame: usize,
    pub reference: [f64; 3],
    pub weight: [f64; 3],
    pub weight_terminal: [f64; 3],
    pub weight_impact: [f64; 3],
}

/// w·‖p − p_ref‖² on a point (CoM).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointCost {
    pub reference: [f64; 3],
    pub weight: [f64; 3],
    pub weight_terminal: [f64; 3],
    pub weight_impact: [f64; 3],
}

impl Default for CostSettings {
    fn default() -> Self {
        Self {
            q_ref: Vec::new(),
            v_ref: Vec::new(),
            u_ref: Vec::new(),
            q_weight: Vec::new(),
            q_weight_terminal: Vec::new(),
            q_weight_impact: Vec::new(),
            v_weight: Vec::new(),
            v_weight_terminal: Vec::new(),
            v_weight_impact: Vec::new(),
            a_weight: Vec::new(),
            dv_weight_impact: Vec::new(),
            u_weight: Vec::new(),
            force_weight: 0.0,
            impulse_weight: 0.0,
            frames: Vec::new(),
            com: None,
        }
    }
}

impl CostSettings {
    /// The A1 jump cost of robotoc-notes §6.2 (nv = 18, nu = 12).
    pub fn a1_jump(q_ref: Vec<f64>) -> Self {
        let mut q_weight = vec![0.0, 100.0, 100.0, 100.0, 100.0, 100.0];
        q_weight.extend([0.01; 12]);
        let mut q_weight_impact = vec![0.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0];
        q_weight_impact.extend([10.0; 12]);
        Self {
            q_ref,
            q_weight_terminal: q_weight.clone(),
            q_weight,
            q_weight_impact,
            v_weight: vec![1.0; 18],
            v_weight_terminal: vec![1.0; 18],
            v_weight_impact: vec![10.0; 18],
            a_weight: vec![1e-3; 18],
            dv_weight_impact: vec![1e-3; 18],
            ..Default::default()
        }
    }

    /// Checks lengths against the model dimensions.
    pub fn validate(&self, nq: usize, nv: usize, nu: usize) -> Result<(), SettingsError> {
        let opt = |field, v: &[f64], n| {
            if v.is_empty() {
                Ok(())
            } else {
                nonneg_all(field, v, n)
            }
        };
        if !self.q_ref.is_empty() && self.q_ref.len() != nq {
            return Err(SettingsError::BadLength {
                field: "q_ref",
                len: self.q_ref.len(),
                expected: nq,
            });
        }
        if !self.v_ref.is_empty() && self.v_ref.len() != nv {
            return Err(SettingsError::BadLength {
                field: "v_ref",
                len: self.v_ref.len(),
                expected: nv,
            });
        }
        if !self.u_ref.is_empty() && self.u_ref.len() != nu {
            return Err(SettingsError::BadLength {
                field: "u_ref",
                len: self.u_ref.len(),
                expected: nu,
            });
        }
        opt("q_weight", &self.q_weight, nv)?;
        opt("q_weight_terminal", &self.q_weight_terminal, nv)?;
        opt("q_weight_impact", &self.q_weight_impact, nv)?;
        opt("v_weight", &self.v_weight, nv)?;
        opt("v_weight_terminal", &self.v_weight_terminal, nv)?;
        opt("v_weight_impact", &self.v_weight_impact, nv)?;
        opt("a_weight", &self.a_weight, nv)?;
        opt("dv_weight_impact", &self.dv_weight_impact, nv)?;
        opt("u_weight", &self.u_weight, nu)?;
        nonneg("force_weight", self.force_weight)?;
        nonneg("impulse_weight", self.impulse_weight)?;
        for f in &self.frames {
            nonneg_all("frames.weight", &f.weight, 3)?;
            nonneg_all("frames.weight_terminal", &f.weight_terminal, 3)?;
            nonneg_all("frames.weight_impact", &f.weight_impact, 3)?;
        }
        if let Some(c) = &self.com {
            nonneg_all("com.weight", &c.weight, 3)?;
            nonneg_all("com.weight_terminal", &c.weight_terminal, 3)?;
            nonneg_all("com.weight_impact", &c.weight_impact, 3)?;
        }
        Ok(())
    }
}

/// Inequality constraints (bounded residuals through the interior point method).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConstraintSettings {
    /// URDF joint position limits (from grid 2 on, robotoc-notes §4.1).
    pub joint_position: bool,
    /// URDF joint velocity limits (from grid 1 on).
    pub joint_velocity: bool,
    /// URDF effort limits on u.
    pub joint_torque: bool,
    /// Friction cone (paper eq. 12) on contact forces.
    pub friction_cone: bool,
    /// The same cone on impulses.
    pub impulse_friction_cone: bool,
}

impl Default for ConstraintSettings {
    fn default() -> Self {
        Self {
            joint_position: true,
            joint_velocity: true,
            joint_torque: true,
            friction_cone: true,
            impulse_friction_cone: true,
        }
    }
}

/// Contact model: Baumgarte stabilization K_p = 1/Δt², K_v = 2/Δt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactSettings {
    /// Baumgarte time step Δt (default 0.05 s, the A1 value); 0 disables stabilization.
    pub baumgarte_time_step: f64,
}

impl Default for ContactSettings {
    fn default() -> Self {
        Self {
            baumgarte_time_step: 0.05,
        }
    }
}

impl ContactSettings {
    pub fn validate(&self) -> Result<(), SettingsError> {
        nonneg("baumgarte_time_step", self.baumgarte_time_step)
    }
    pub fn gains(&self) -> (f64, f64) {
        let h = self.baumgarte_time_step;
        if h > 0.0 {
            (1.0 / (h * h), 2.0 / h)
        } else {
            (0.0, 0.0)
        }
    }
}

/// Everything that describes the OCP besides the contact sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OcpSettings {
    /// Horizon length T in seconds (default 0.8).
    pub horizon: f64,
    /// Nominal grid count N (default 20).
    pub n_grids: usize,
    /// Most events in the horizon (sizes the storage; default 4).
    pub max_events: usize,
    pub cost: CostSettings,
    pub constraints: ConstraintSettings,
    pub contact: ContactSettings,
}

impl Default for OcpSettings {
    fn default() -> Self {
        Self {
            horizon: 0.8,
            n_grids: 20,
            max_events: 4,
            cost: CostSettings::default(),
            constraints: ConstraintSettings::default(),
            contact: ContactSettings::default(),
        }
    }
}

impl OcpSettings {
    pub fn validate(&self, nq: usize, nv: usize, nu: usize) -> Result<(), SettingsError> {
        positive("horizon", self.horizon)?;
        if self.n_grids == 0 {
            return Err(SettingsError::BadValue {
                field: "n_grids",
                value: 0.0,
                reason: "must be >= 1",
            });
        }
        self.cost.validate(nq, nv, nu)?;
        self.contact.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_roundtrip() {
        let s = SolverSettings::default();
        s.validate().unwrap();
        let o = OcpSettings {
            cost: CostSettings::a1_jump(vec![0.0; 19]),
            ..Default::default()
        };
        o.validate(19, 18, 12).unwrap();
        let j = serde_json::to_string(&o).unwrap();
        let back: OcpSettings = serde_json::from_str(&j).unwrap();
        assert_eq!(back, o);
    }

    #[test]
    fn bad_values_name_the_field() {
        let s = SolverSettings {
            fraction_to_boundary: 1.5,
            ..Default::default()
        };
        assert!(matches!(
            s.validate(),
            Err(SettingsError::BadValue {
                field: "fraction_to_boundary",
                ..
            })
        ));
        let c = CostSettings {
            v_weight: vec![1.0; 5],
            ..Default::default()
        };
        assert!(matches!(
            c.validate(19, 18, 12),
            Err(SettingsError::BadLength {
                field: "v_weight",
                ..
            })
        ));
        let c = CostSettings {
            force_weight: -1.0,
            ..Default::default()
        };
        assert!(matches!(
            c.validate(19, 18, 12),
            Err(SettingsError::BadValue {
                field: "force_weight",
                ..
            })
        ));
        let s = SolverSettings {
            n_threads: 64,
            ..Default::default()
        };
        assert!(matches!(
            s.validate(),
            Err(SettingsError::BadValue {
                field: "n_threads",
                ..
            })
        ));
        let s = SolverSettings {
            n_threads: 2,
            worker_cores: vec![0, 1],
            ..Default::default()
        };
        assert!(matches!(
            s.validate(),
            Err(SettingsError::BadLength {
                field: "worker_cores",
                len: 2,
                expected: 1
            })
        ));
        let s = SolverSettings {
            fifo_priority: Some(0),
            ..Default::default()
        };
        assert!(matches!(
            s.validate(),
            Err(SettingsError::BadValue {
                field: "fifo_priority",
                ..
            })
        ));
        let r: Result<SolverSettings, _> = serde_json::from_str(r#"{"max_itr": 3}"#);
        assert!(r.is_err(), "unknown fields are rejected");
    }
}
