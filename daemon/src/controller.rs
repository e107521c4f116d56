//! The controller interface the supervisor drives: the stand controller (`stand.rs`) and the
//! MPC (`mpc.rs`, behind the same trait) are interchangeable, so every failsafe works with the
//! plain stand controller alone.

use kairos_ipc::{EstimatorStatus, MpcMode, NJ, NQ, NV, RetryCause, RobotState};

/// Joint-level control policy: the motor law is τ = τ_ff + Kp (q_des − q) + Kd (dq_des − dq).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Policy {
    pub tau_ff: [f64; NJ],
    pub q_des: [f64; NJ],
    pub dq_des: [f64; NJ],
    pub kp: [f64; NJ],
    pub kd: [f64; NJ],
}

impl Policy {
    pub fn is_finite(&self) -> bool {
        [&self.tau_ff, &self.q_des, &self.dq_des, &self.kp, &self.kd]
            .iter()
            .all(|a| a.iter().all(|x| x.is_finite()))
    }
}

/// Capacity of the switching-time list a controller reports.
pub const MAX_TS: usize = 8;

/// What one update did (copied into `mpc_status`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlInfo {
    /// StandRamp, Standing, Jumping or Landing.
    pub mode: MpcMode,
    /// Contact-sequence phase index (0 for the stand controller).
    pub phase: u32,
    pub iterations: u32,
    pub kkt_error: f64,
    /// Switching times (s, absolute in the controller's time), first `n_switching_times` valid.
    pub switching_times: [f64; MAX_TS],
    pub n_switching_times: usize,
    pub jumps_done: u32,
    pub sto: bool,
    /// Why this update was retried from a cold interior point (`None`: it was not).
    pub retry_cause: RetryCause,
}

impl Default for ControlInfo {
    fn default() -> Self {
        Self {
            mode: MpcMode::Idle,
            phase: 0,
            iterations: 0,
            kkt_error: 0.0,
            switching_times: [0.0; MAX_TS],
            n_switching_times: 0,
            jumps_done: 0,
            sto: false,
            retry_cause: RetryCause::None,
        }
    }
}

/// A jump request as the controllers see it (validated by the supervisor).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JumpRequest {
    /// Jump vector per jump in the base heading frame: forward (m), left (m).
    pub forward: f64,
    pub lateral: f64,
    /// Yaw per jump (rad).
    pub yaw: f64,
    pub count: u32,
    pub sto: bool,
}

/// Why a controller could not produce a policy. `&'static str` only: nothing here formats.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("controller {controller}: not supported: {what}")]
    Unsupported {
        controller: &'static str,
        what: &'static str,
    },
    #[error("controller {controller}: not ready: {reason}")]
    NotReady {
        controller: &'static str,
        reason: &'static str,
    },
    #[error("controller {controller}: solver failed: {reason}")]
    Solver {
        controller: &'static str,
        reason: &'static str,
    },
    #[error("controller {controller}: non-finite {field}")]
    NonFinite {
        controller: &'static str,
        field: &'static str,
    },
}

/// A robot state as the controllers use it; built from a `robot_state` sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateView {
    pub stamp_ns: u64,
    pub seq: u64,
    /// Stamp in seconds (controller time).
    pub t: f64,
    pub q: [f64; NQ],
    pub v: [f64; NV],
    pub status: Option<EstimatorStatus>,
    pub contact_mask: u8,
}

impl StateView {
    pub fn from_sample(s: &RobotState) -> Self {
        Self {
            stamp_ns: s.header.stamp_ns,
            seq: s.header.seq,
            t: s.header.stamp_ns as f64 * 1e-9,
            q: s.q,
            v: s.v,
            status: EstimatorStatus::from_u8(s.status),
            contact_mask: s.contact_mask,
        }
    }

    /// Joint positions (model order).
    pub fn joint_q(&self) -> &[f64] {
        &self.q[7..]
    }

    pub fn joint_v(&self) -> &[f64] {
        &self.v[6..]
    }

    /// Joint positions and rates finite.
    pub fn joints_ok(&self) -> bool {
        self.joint_q()
            .iter()
            .chain(self.joint_v())
            .all(|x| x.is_finite())
    }

    /// Angle between the base z axis and the world z axis (deg).
    pub fn tilt_deg(&self) -> f64 {
        let (x, y) = (self.q[3], self.q[4]);
        (1.0 - 2.0 * (x * x + y * y))
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }

    /// Base state finite, unit quaternion, estimator running.
    pub fn base_ok(&self) -> bool {
        let finite = self.q[..7]
            .iter()
            .chain(&self.v[..6])
            .all(|x| x.is_finite());
        let n2: f64 = self.q[3..7].iter().map(|x| x * x).sum();
        finite && (n2 - 1.0).abs() < 1e-3 && self.status == Some(EstimatorStatus::Running)
    }
}

/// One controller behind the supervisor.
pub trait Controller {
    fn name(&self) -> &'static str;

    /// True if it needs the floating-base estimate (estimator running), not only joints.
    fn needs_base_state(&self) -> bool;

    /// (Re)starts from the measured state.
    fn start(&mut self, s: &StateView) -> Result<(), ControlError>;

    /// Starts without blocking the control thread: `Ok(true)` once ready to take over,
    /// `Ok(false)` while still preparing (call again with a newer state). Default: `start`.
    fn start_nonblocking(&mut self, s: &StateView) -> Result<bool, ControlError> {
        self.start(s).map(|()| true)
    }

    /// One control update for the state `s`; writes the policy into `out`.
    fn update(&mut self, s: &StateView, out: &mut Policy) -> Result<ControlInfo, ControlError>;

    /// What each worker of the controller's stage pool got of its pinning / SCHED_FIFO
    /// request; `None` for a controller without a pool.
    fn worker_reports(&self) -> Option<&[kairos_rt::ThreadRtReport]> {
        None
    }

    /// A jump sequence; controllers that cannot jump refuse.
    fn request_jump(&mut self, _s: &StateView, _j: &JumpRequest) -> Result<(), ControlError> {
        Err(ControlError::Unsupported {
            controller: self.name(),
            what: "jumps",
        })
    }
}
