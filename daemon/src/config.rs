//! `configs/daemon.toml`: serde with documented defaults, `deny_unknown_fields`, `validate()`
//! with errors that name the field; the URDF is loaded and checked against the IPC joint order.

use std::path::{Path, PathBuf};

use kairos_ipc::IpcSettings;
use kairos_rbd::{Model, RootJoint};
use kairos_rt::{PoolSettings, RtSettings};
use serde::{Deserialize, Serialize};

use crate::stand::StandSettings;

/// How the loop is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopMode {
    /// `rate_hz` on CLOCK_MONOTONIC (absolute-time sleeps) with the newest state; wall-clock
    /// staleness and deadline-overrun failsafes.
    Realtime,
    /// One update per `robot_state` sample, time from sample stamps only (a1-sim lockstep):
    /// no wall-clock deadline enters any decision, compute times are still recorded.
    Lockstep,
}

/// Which controller runs after the stand ramp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    /// Joint PD hold of the stand pose; jumps are refused.
    Stand,
    /// The MPC-STO (kairos-mpc): standing MPC, jumps.
    Mpc,
}

/// What a solver failure falls back to once the last valid policy has been held `hold_ms`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fallback {
    Stand,
    Damp,
}

/// Failsafe timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FailsafeSettings {
    /// Real time: a state older than this (ms, stamp vs CLOCK_MONOTONIC) is stale.
    pub state_timeout_ms: f64,
    /// How long the last valid policy is held after a fault (ms), then the fallback.
    pub hold_ms: f64,
    /// Compute budget per update (ms); above it is a deadline miss. 0 = the period.
    pub budget_ms: f64,
    /// Real time: deadline overruns lasting longer than `hold_ms` count as a solver failure.
    pub overrun_is_failure: bool,
    /// After a solver failure (not a state fault, which always damps).
    pub after_solver_failure: Fallback,
    /// Estimated base tilt (deg from upright) above which the robot has fallen: damping.
    /// 0 = off.
    pub max_tilt_deg: f64,
}

impl Default for FailsafeSettings {
    fn default() -> Self {
        Self {
            state_timeout_ms: 10.0,
            hold_ms: 20.0,
            budget_ms: 0.0,
            overrun_is_failure: true,
            after_solver_failure: Fallback::Stand,
            max_tilt_deg: 60.0,
        }
    }
}

/// Lockstep only (a1-sim lockstep): how the answer to a state is formed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LockstepSettings {
    /// Answer each state with the command computed from the previous one (one-sample delay,
    /// as the paper's and the in-process closed loop's simulation; real time has it anyway
    /// because the update takes time). Off: the command of the state itself.
    pub feedback_delay: bool,
}

impl Default for LockstepSettings {
    fn default() -> Self {
        Self {
            feedback_delay: true,
        }
    }
}

/// Diagnosis only, never for the robot.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiagSettings {
    /// Lockstep: receive a1-sim's ground truth (`--truth-udp`, `TruthSample`) on this address
    /// and control from it instead of the estimate (the state of the same tick).
    pub truth_udp: Option<std::net::SocketAddr>,
}

/// The whole daemon configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    /// A1 URDF; a relative path is taken from the working directory, else the repository root.
    pub urdf: PathBuf,
    pub mode: LoopMode,
    /// Control rate (Hz): the real-time loop rate; in lockstep the rate of the robot_state
    /// samples (a1-sim `--rate`). Also the MPC's sampling period.
    pub rate_hz: f64,
    pub controller: ControllerKind,
    /// MPC settings file (kairos-mpc `MpcSettings` as TOML); `None` = its defaults.
    pub mpc_config: Option<PathBuf>,
    /// Joint gains of the MPC's policy (overrides `mpc_config`): `none` = pure feed-forward
    /// torque as the in-process closed loop; the Riccati gains on the one-sample-old q_des
    /// made the stack's jump fall (docs/bench/daemon.md).
    pub mpc_gains: kairos_mpc::policy::GainSource,
    /// Real time: a jump starts this long (ms) after the request; its initial solve runs
    /// meanwhile on a helper thread while the standing MPC keeps commanding. A preparation
    /// that is not done by then drops the jump. (Lockstep solves it in the request.)
    pub jump_lead_ms: f64,
    /// Publish `mpc_status` every this many cycles (1 = every cycle).
    pub status_every: u32,
    /// Lockstep / idle: how long one wait for a state lasts before requests are polled (ms).
    pub wait_ms: f64,
    pub stand: StandSettings,
    pub failsafe: FailsafeSettings,
    /// Control thread: core, SCHED_FIFO priority, mlockall (degrades with a warning).
    pub rt: RtSettings,
    /// Fixed worker pool of the MPC's stage evaluation (kairos-ocp creates it before the
    /// control thread goes real time); every field is passed on to it.
    pub pool: PoolSettings,
    pub lockstep: LockstepSettings,
    pub diag: DiagSettings,
    pub ipc: IpcSettings,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        Self {
            urdf: PathBuf::from("configs/a1/a1.urdf"),
            mode: LoopMode::Realtime,
            rate_hz: 400.0,
            controller: ControllerKind::Stand,
            mpc_config: None,
            mpc_gains: kairos_mpc::policy::GainSource::None,
            jump_lead_ms: 3000.0,
            status_every: 1,
            wait_ms: 10.0,
            stand: StandSettings::default(),
            failsafe: FailsafeSettings::default(),
            rt: RtSettings::default(),
            pool: PoolSettings::default(),
            lockstep: LockstepSettings::default(),
            diag: DiagSettings::default(),
            ipc: IpcSettings::default(),
        }
    }
}

/// A configuration or model that cannot be used; each names the field, file or joint.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("urdf {path}: {message}")]
    Urdf { path: String, message: String },
    #[error(
        "urdf {path}: joint {index} is `{found}`, expected `{expected}` (the IPC joint order is FL, FR, RL, RR x hip, thigh, calf)"
    )]
    JointOrder {
        path: String,
        index: usize,
        found: String,
        expected: String,
    },
}

fn invalid(field: &str, reason: &str) -> Result<(), ConfigError> {
    Err(ConfigError::Invalid {
        field: field.into(),
        reason: reason.into(),
    })
}

/// The repository root this crate was built in (fallback for relative paths).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A path as given if it exists (or is absolute), else below the repository root.
pub fn resolve(path: &Path) -> PathBuf {
    if path.is_absolute() || path.exists() {
        path.to_path_buf()
    } else {
        repo_root().join(path)
    }
}

/// Joint names in IPC order.
pub const JOINT_NAMES: [&str; 12] = [
    "FL_hip_joint",
    "FL_thigh_joint",
    "FL_calf_joint",
    "FR_hip_joint",
    "FR_thigh_joint",
    "FR_calf_joint",
    "RL_hip_joint",
    "RL_thigh_joint",
    "RL_calf_joint",
    "RR_hip_joint",
    "RR_thigh_joint",
    "RR_calf_joint",
];

impl DaemonConfig {
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.into(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.rate_hz >= 50.0 && self.rate_hz <= 2000.0) {
            return invalid("rate_hz", "must be in [50, 2000] Hz");
        }
        if !(self.jump_lead_ms >= 100.0 && self.jump_lead_ms <= 60_000.0) {
            return invalid("jump_lead_ms", "must be in [100, 60000] ms");
        }
        if self.status_every == 0 {
            return invalid("status_every", "must be at least 1");
        }
        if !(self.wait_ms >= 0.1 && self.wait_ms <= 1000.0) {
            return invalid("wait_ms", "must be in [0.1, 1000] ms");
        }
        let f = &self.failsafe;
        if !(f.state_timeout_ms > 0.0 && f.state_timeout_ms <= 1000.0) {
            return invalid("failsafe.state_timeout_ms", "must be in (0, 1000] ms");
        }
        if !(f.hold_ms >= 0.0 && f.hold_ms <= 1000.0) {
            return invalid("failsafe.hold_ms", "must be in [0, 1000] ms");
        }
        if !(f.max_tilt_deg >= 0.0 && f.max_tilt_deg <= 180.0) {
            return invalid("failsafe.max_tilt_deg", "must be in [0, 180] deg (0 = off)");
        }
        if !(f.budget_ms >= 0.0 && f.budget_ms <= 1000.0) {
            return invalid(
                "failsafe.budget_ms",
                "must be in [0, 1000] ms (0 = the period)",
            );
        }
        if let Err(e) = self.stand.validate() {
            return invalid(&format!("stand.{}", e.field), &e.reason);
        }
        if let Err(e) = self.rt.validate() {
            return invalid("rt", &e.to_string());
        }
        if let Err(e) = self.pool.validate() {
            return invalid("pool", &e.to_string());
        }
        if self.diag.truth_udp.is_some() && self.mode != LoopMode::Lockstep {
            return invalid("diag.truth_udp", "lockstep only");
        }
        if let Err(e) = self.ipc.validate() {
            return invalid("ipc", &e.to_string());
        }
        Ok(())
    }

    /// Control period (ns) in real-time mode.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }

    /// Compute budget (ns).
    pub fn budget_ns(&self) -> u64 {
        if self.failsafe.budget_ms > 0.0 {
            (self.failsafe.budget_ms * 1e6) as u64
        } else {
            self.period_ns()
        }
    }

    /// Loads the URDF (floating base) and checks it is the 12-joint robot in IPC order.
    pub fn load_model(&self) -> Result<Model, ConfigError> {
        let path = resolve(&self.urdf);
        let p = path.display().to_string();
        let model =
            Model::from_urdf_file(&path, RootJoint::FreeFlyer).map_err(|e| ConfigError::Urdf {
                path: p.clone(),
                message: e.to_string(),
            })?;
        check_model(&model, &p)?;
        Ok(model)
    }
}

/// The model must have nq 19, nv 18 and the joints in IPC order.
pub fn check_model(model: &Model, path: &str) -> Result<(), ConfigError> {
    if model.nq != kairos_ipc::NQ || model.nv != kairos_ipc::NV {
        return Err(ConfigError::Urdf {
            path: path.into(),
            message: format!(
                "nq {} nv {}, expected {} and {} (free-flyer quadruped with 12 joints)",
                model.nq,
                model.nv,
                kairos_ipc::NQ,
                kairos_ipc::NV
            ),
        });
    }
    for (i, name) in JOINT_NAMES.iter().enumerate() {
        let id = model.joint_id(name).map_err(|_| ConfigError::JointOrder {
            path: path.into(),
            index: i,
            found: "<missing>".into(),
            expected: (*name).into(),
        })?;
        let idx_q = model.joints[id].idx_q;
        if idx_q != 7 + i {
            return Err(ConfigError::JointOrder {
                path: path.into(),
                index: idx_q.saturating_sub(7),
                found: (*name).into(),
                expected: JOINT_NAMES[idx_q.saturating_sub(7).min(11)].into(),
            });
        }
    }
    Ok(())
}
