//! The jump MPC of Katayama & Ohtsuka §III–§V on top of `kairos-ocp`: jump
//! patterns as data, the jump foot-step planner, the standing → jump(s) →
//! standing contact plan, receding-horizon updates with event popping and the
//! growing minimum dwell time of the last phase (paper eq. 16), and the joint
//! policy (τ_ff, q_des, dq_des, Kp, Kd from the Riccati gain, paper §V-A).

pub mod mpc;
pub mod pattern;
pub mod plan;
pub mod planner;
pub mod policy;
pub mod settings;

pub use mpc::{JumpMpc, MpcError, MpcInfo, MpcPhase, UpdateBreakdown};
pub use pattern::JumpPattern;
pub use policy::Policy;
pub use settings::MpcSettings;

/// Joints of the A1 (FL, FR, RL, RR × hip, thigh, calf: the model order).
pub const NJ: usize = 12;
/// Most switching times reported in [`MpcInfo`].
pub const MAX_SWITCHES: usize = 8;
