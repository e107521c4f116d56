//! `kairosd`, the solver daemon: reads `robot_state`, runs the active controller (stand ramp
//! and PD hold, or the MPC-STO) at 400 Hz or once per state in lockstep, publishes
//! `joint_command` and `mpc_status`, serves the `kairos` client, and owns the failsafes.
//!
//! - [`controller`]: the `Controller` trait, `Policy`, `StateView`.
//! - [`stand`]: the stand controller (also the fallback); [`mpc`]: the MPC-STO adapter.
//! - [`supervisor`]: mode and failsafe logic, client requests (no IPC, testable).
//! - [`run`]: the process loop; [`notify`]: systemd `READY`/`WATCHDOG`.

pub mod config;
pub mod controller;
pub mod diag;
pub mod mpc;
pub mod notify;
pub mod run;
pub mod stand;
pub mod supervisor;

pub use config::{ControllerKind, DaemonConfig, LoopMode};
pub use controller::{ControlError, ControlInfo, Controller, JumpRequest, Policy, StateView};
pub use run::{DaemonError, RunSummary, run};
pub use stand::{StandController, StandSettings};
pub use supervisor::{Active, Output, Supervisor, SupervisorSettings};

/// The MPC controller factory of this build (kairos-mpc `JumpMpc`).
pub fn mpc_factory() -> Option<run::MpcFactory> {
    Some(mpc::factory)
}
