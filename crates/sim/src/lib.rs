//! The Unitree A1 in MuJoCo (through `mujoco-rs`, linked to the `libmujoco.so.3.17.0` that
//! `scripts/fetch-mujoco` takes from the PyPI wheel).
//!
//! - The scene is generated at run time from the URDF ([`scene`]): free joint, floor, foot spheres,
//!   IMU site with orientation, gyro and accelerometer, torque motors limited to the URDF effort,
//!   contacts stiff enough for a rigid-contact controller, 1 kHz physics.
//! - The A1 motor law τ = τ_ff + Kp(q_des − q) + Kd(dq_des − dq), saturated, runs every physics step.
//! - Ground truth uses the rbd model's conventions: q = [p, quat x y z w, joints FL FR RL RR],
//!   v = [base linear and angular velocity in the base frame, joints].
//! - Lockstep: time advances only in [`Sim::step`]; runs are deterministic.
//!
//! Packages whose own test or binary targets link this crate need the rpath `build.rs` of this crate.

pub mod motor;
pub mod scene;
pub mod settings;
mod sim;

pub use motor::{MotorCommand, MotorMode, NJ, motor_torque};
pub use settings::{
    Cone, ContactSettings, Integrator, MAX_IMU_AVERAGE_STEPS, NoiseSettings, SettingsError,
    SimSettings,
};
pub use sim::{
    ImuBias, ImuReading, NFEET, NQ, NV, SensorReading, Sim, SimError, State, StepStatus,
};

/// Stand pose used by tests and tools (hip, thigh, calf per leg), rad.
pub const STAND_JOINTS: [f64; NJ] = [
    0.0, 0.9, -1.8, 0.0, 0.9, -1.8, 0.0, 0.9, -1.8, 0.0, 0.9, -1.8,
];
