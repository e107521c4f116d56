//! MPC settings: serde with defaults from robotoc-notes §6 and `validate()`.

use crate::NJ;
use crate::policy::GainSource;
use kairos_ocp::settings::{
    ConstraintSettings, CostSettings, HessianMode, SettingsError, SolverSettings,
};
use kairos_ocp::sto::{StoRegMode, StoRegSettings};
use serde::{Deserialize, Serialize};

/// A setting that is out of range; names the field.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("mpc setting `{field}` = {value}: {reason}")]
pub struct MpcSettingsError {
    pub field: &'static str,
    pub value: f64,
    pub reason: &'static str,
}

/// What an update does when one of its Newton iterations fails (an indefinite
/// Riccati pass or a non-finite evaluation): retry the update once from the
/// shifted previous solution, its switching times as they were before the update.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureRetry {
    /// No retry: the update returns the error.
    Off,
    /// Slacks and duals re-initialized from the shifted primal iterate (cold interior point).
    #[default]
    ColdIpm,
    /// As `ColdIpm`, with the switching times frozen for the retried update.
    ColdIpmFrozenTimes,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpcSettings {
    /// Horizon T (default 0.8 s).
    pub horizon: f64,
    /// Nominal grids N (default 20).
    pub n_grids: usize,
    /// MPC sampling period (default 0.0025 s, 400 Hz).
    pub sample_period: f64,
    /// Newton iterations per update (default 2).
    pub newton_iterations: usize,
    /// Iterations of the initial solves at `init` and `request_jump` (default 50,
    /// robotoc's iros2022 example), with the switching times frozen.
    pub init_iterations: usize,
    /// Threads of the stage-parallel evaluation, incl. the caller (default 1).
    pub n_threads: usize,
    /// Default switching-time optimization (a pattern's `sto` overrides it per jump).
    pub sto: bool,
    /// Interior-point barrier (default 1e-3).
    pub barrier: f64,
    /// Most jumps per request (sizes the contact-sequence storage; default 4).
    pub max_jumps: u32,
    /// Stand pose joints (FL, FR, RL, RR × hip, thigh, calf).
    pub stand_joints: [f64; NJ],
    /// Contact frames in the OCP's contact order.
    pub contact_frames: Vec<String>,
    pub friction: f64,
    /// Cost while standing (before and after jumps); `q_ref` is set at run time.
    pub standing_cost: CostSettings,
    /// Cost during a jump (robotoc-notes §6.2); `q_ref` is set from the planner.
    pub jump_cost: CostSettings,
    pub constraints: ConstraintSettings,
    /// Baumgarte time step of the contact constraints (default 0.05 s).
    pub baumgarte_time_step: f64,
    pub gains: GainSource,
    /// Clamp of the Riccati-derived joint gains.
    pub kp_max: f64,
    pub kd_max: f64,
    /// Gains of `GainSource::Fixed`.
    pub fixed_kp: f64,
    pub fixed_kd: f64,
    /// Central-difference step of the OCP's temporary numerical Jacobians.
    pub fd_step: f64,
    /// Hessian of the initial solves (`init`, `request_jump`). Exact converges the
    /// frozen-time A1 jump to KKT ~1e-10 in ~40 iterations where Gauss–Newton stalls
    /// near 10 (tests/mpc.rs `initial_solve_study`), but costs seconds.
    pub init_hessian: HessianMode,
    /// Project the optimized switching times onto the minimum dwell times after
    /// each update (default off: it enforces eq. 16 but then the flight shrinks to
    /// its minimum and the OCP grid hits "switching constraint on a grid without control").
    pub project_switching_times: bool,
    /// Keep the remapped slacks and duals and the dwell-time slacks and duals
    /// across samples (default on); off: re-initialize them every update.
    pub warm_start_ipm: bool,
    /// Restart the §III-C regularization rule (`solver.sto_reg`) at every
    /// update (default off: robotoc's MPC runs its updates without it).
    pub sto_reg_per_update: bool,
    /// Weight of the STO cost ½·w·(t_e − t_e,scheduled)² on every optimized
    /// event, towards the times the pattern scheduled at the request (default 0:
    /// none).
    pub sto_time_weight: f64,
    /// Contact targets of a stance phase 0 at the measured feet's x, y and the
    /// height of the stance's feet (the ground of the plan) instead of the
    /// measured height: a foot still in the air after a touch-down is pulled
    /// down by the contact stabilization instead of being held where it is.
    pub stance_feet_on_ground: bool,
    /// Retry of an update whose Newton iterations failed (default `ColdIpm`).
    pub failure_retry: FailureRetry,
    /// Joint-acceleration weight (`a_weight` of the joints) of a purely sideways
    /// jump; a jump's weight goes from `jump_cost`'s towards it by the sideways
    /// share |lateral| / |(forward, lateral)| of its jump vector (default 1e-2;
    /// forward and back jumps keep `jump_cost`'s 1e-3). Damps the legs' swing
    /// in a sideways flight, which rolls the base before the landing.
    pub sideways_joint_acceleration_weight: f64,
    /// Everything else of the OCP solver (Hessian mode, STO regularization, ...);
    /// `max_iter`, `barrier`, `n_threads`, `fd_step` are taken from the fields above.
    pub solver: SolverSettings,
}

fn standing_cost() -> CostSettings {
    // The jump cost with the forward base translation weighted too: standing
    // must hold x as well (robotoc's jump leaves it free).
    let mut c = CostSettings::a1_jump(Vec::new());
    c.q_weight[0] = 100.0;
    c.q_weight_terminal[0] = 100.0;
    c.q_weight_impact[0] = 1000.0;
    c
}

impl Default for MpcSettings {
    fn default() -> Self {
        let mut constraints = ConstraintSettings::default();
        // robotoc-notes §6.2: no friction cone on impulses.
        constraints.impulse_friction_cone = false;
        Self {
            horizon: 0.8,
            n_grids: 20,
            sample_period: 0.0025,
            newton_iterations: 2,
            init_iterations: 50,
            n_threads: 1,
            sto: true,
            barrier: 1e-3,
            max_jumps: 4,
            stand_joints: [
                0.0, 0.67, -1.3, 0.0, 0.67, -1.3, 0.0, 0.67, -1.3, 0.0, 0.67, -1.3,
            ],
            contact_frames: ["FL_foot", "RL_foot", "FR_foot", "RR_foot"]
                .map(String::from)
                .to_vec(),
            friction: 0.5,
            standing_cost: standing_cost(),
            jump_cost: CostSettings::a1_jump(Vec::new()),
            constraints,
            baumgarte_time_step: 0.05,
            gains: GainSource::Riccati,
            kp_max: 100.0,
            kd_max: 5.0,
            fixed_kp: 30.0,
            fixed_kd: 1.0,
            fd_step: 1e-6,
            init_hessian: HessianMode::GaussNewton,
            project_switching_times: false,
            warm_start_ipm: true,
            sto_reg_per_update: false,
            sto_time_weight: 0.0,
            stance_feet_on_ground: true,
            failure_retry: FailureRetry::default(),
            sideways_joint_acceleration_weight: 1e-2,
            // robotoc's MPC updates run without the §III-C penalty (its
            // initial solve freezes the times by construction here).
            solver: SolverSettings {
                sto_reg: StoRegSettings {
                    mode: StoRegMode::Off,
                    kkt_threshold: 10.0,
                    ..Default::default()
                },
                // eq. 16 must hold at every sample, not only at convergence.
                dwell_slack_reset: true,
                sto_freeze_on_failure: true,
                ..Default::default()
            },
        }
    }
}

impl MpcSettings {
    pub fn validate(&self) -> Result<(), MpcSettingsError> {
        let bad = |field, value, reason| {
            Err(MpcSettingsError {
                field,
                value,
                reason,
            })
        };
        for (f, v) in [
            ("horizon", self.horizon),
            ("sample_period", self.sample_period),
            ("barrier", self.barrier),
            ("friction", self.friction),
            ("fd_step", self.fd_step),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(f, v, "must be > 0 and finite");
            }
        }
        for (f, v) in [
            ("baumgarte_time_step", self.baumgarte_time_step),
            ("kp_max", self.kp_max),
            ("kd_max", self.kd_max),
            ("fixed_kp", self.fixed_kp),
            ("fixed_kd", self.fixed_kd),
            ("sto_time_weight", self.sto_time_weight),
            (
                "sideways_joint_acceleration_weight",
                self.sideways_joint_acceleration_weight,
            ),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(f, v, "must be >= 0 and finite");
            }
        }
        for (f, v) in [
            ("n_grids", self.n_grids),
            ("newton_iterations", self.newton_iterations),
            ("init_iterations", self.init_iterations),
            ("n_threads", self.n_threads),
            ("max_jumps", self.max_jumps as usize),
        ] {
            if v == 0 {
                return bad(f, 0.0, "must be >= 1");
            }
        }
        if self.sample_period >= self.horizon {
            return bad(
                "sample_period",
                self.sample_period,
                "must be below the horizon",
            );
        }
        if self.contact_frames.len() != 4 {
            return bad(
                "contact_frames",
                self.contact_frames.len() as f64,
                "the jump MPC needs 4 feet",
            );
        }
        if self.stand_joints.iter().any(|x| !x.is_finite()) {
            return bad("stand_joints", f64::NAN, "must be finite");
        }
        // The solver's own checks (pool cores vs n_threads, FIFO priority, ...).
        if let Err(e) = self.solver_settings().validate() {
            let (field, value) = match e {
                SettingsError::BadValue { field, value, .. } => (field, value),
                SettingsError::BadLength { field, len, .. } => (field, len as f64),
            };
            return bad(
                field,
                value,
                "invalid solver setting (see kairos-ocp SolverSettings)",
            );
        }
        Ok(())
    }

    /// The solver settings the MPC uses (MPC mode: no line search, fixed barrier).
    pub fn solver_settings(&self) -> SolverSettings {
        SolverSettings {
            max_iter: self.init_iterations.max(self.newton_iterations),
            barrier: self.barrier,
            n_threads: self.n_threads,
            fd_step: self.fd_step,
            ..self.solver.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_roundtrip() {
        let s = MpcSettings::default();
        s.validate().unwrap();
        let j = serde_json::to_string(&s).unwrap();
        let back: MpcSettings = serde_json::from_str(&j).unwrap();
        assert_eq!(back, s);
        assert_eq!(s.sample_period, 0.0025);
        assert_eq!(s.newton_iterations, 2);
    }

    #[test]
    fn bad_field_is_named() {
        let s = MpcSettings {
            sample_period: -1.0,
            ..Default::default()
        };
        assert_eq!(s.validate().unwrap_err().field, "sample_period");
        let s = MpcSettings {
            newton_iterations: 0,
            ..Default::default()
        };
        assert_eq!(s.validate().unwrap_err().field, "newton_iterations");
        let mut s = MpcSettings {
            n_threads: 2,
            ..Default::default()
        };
        s.solver.worker_cores = vec![0, 1];
        assert_eq!(s.validate().unwrap_err().field, "worker_cores");
        s.solver.worker_cores = vec![1];
        s.validate().unwrap();
        let r: Result<MpcSettings, _> = serde_json::from_str(r#"{"horizn": 1.0}"#);
        assert!(r.is_err());
    }
}
