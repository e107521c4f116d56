//! State estimation for the A1: a contact-aided right-invariant EKF (IMU + leg kinematics, gyro
//! and accelerometer biases), torque-based contact detection and touch-down events.
//! Design: `estimator.md` §5 (shared design notes).

pub mod contact;
pub mod ekf;
pub mod estimator;
pub mod legs;
pub mod math;
pub mod rbd_legs;
pub mod settings;
pub mod so3;
pub mod synth;

pub use contact::{ContactDetector, ContactSettings, LegEvent, RobotEvents};
pub use estimator::{Estimator, EstimatorOutput, EstimatorStatus, LowStateSample, ScheduleHint};
pub use legs::{A1Legs, LegKinematics, NUM_LEGS};
pub use rbd_legs::{RbdLegs, RbdLegsError};
pub use settings::{EstimatorSettings, SettingsError};
