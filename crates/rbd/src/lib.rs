//! Rigid-body dynamics for URDF robots (Pinocchio conventions).
//!
//! `Model` (immutable, from URDF) and `Data` (preallocated workspace) with free-function
//! algorithms `algo(&model, &mut data, inputs...)`, one per file. See `README.md` for the API.

// Index loops mirror the math; `!(x > 0.0)` deliberately also rejects NaN pivots.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

pub mod aba;
pub mod center_of_mass;
pub mod contact_dynamics;
pub mod crba;
pub mod data;
pub mod error;
pub mod frames;
pub mod impulse_dynamics;
pub mod jacobian;
pub mod joint_configuration;
pub mod kinematics;
mod linalg;
pub mod model;
pub mod rnea;
pub mod spatial;
pub mod urdf;

pub use aba::{DynamicsStatus, aba, aba_fext};
pub use center_of_mass::{
    center_of_mass, center_of_mass_acc, center_of_mass_vel, jacobian_center_of_mass,
};
pub use contact_dynamics::contact_dynamics;
pub use crba::{compute_minverse, crba, crba_from_kinematics};
pub use data::Data;
pub use error::{ModelError, UrdfError};
pub use frames::{
    ReferenceFrame, frame_acceleration, frame_classical_acceleration, frame_velocity,
    update_frame_placement, update_frame_placements,
};
pub use impulse_dynamics::impulse_dynamics;
pub use jacobian::{
    compute_frame_jacobian, compute_joint_jacobians, compute_joint_jacobians_time_variation,
    frame_jacobian, frame_jacobian_time_variation, joint_jacobian, joint_jacobian_time_variation,
    update_joint_jacobians, update_joint_jacobians_time_variation,
};
pub use joint_configuration::{
    ArgumentPosition, d_difference, d_difference_both, d_difference_row_major, d_difference_rows,
    d_integrate, d_integrate_transport, d_integrate_transport_in_place, difference, integrate,
    interpolate, is_normalized, neutral, normalize, random_configuration,
    random_configuration_within,
};
pub use kinematics::{
    Placements, forward_kinematics, forward_kinematics_acc, forward_kinematics_acc_from_placements,
    forward_kinematics_vel,
};
pub use model::{Axis, Frame, FrameIndex, FrameKind, JointIndex, JointKind, JointModel, Model};
pub use rnea::{
    compute_generalized_gravity, frame_force_to_joint, non_linear_effects, rnea, rnea_fext,
    rnea_frame_forces, rnea_frame_forces_with_placements,
};
pub use spatial::{Force, Inertia, Mat3, Mat6, Motion, Quat, SE3, Vec3};
pub use urdf::RootJoint;

// Analytical derivatives (rbd-golden).
pub mod kinematics_derivatives;
pub mod rnea_derivatives;
pub use kinematics_derivatives::{
    KinematicsDerivatives, WorldInertia, compute_forward_kinematics_derivatives,
    compute_world_kinematics_derivatives,
};
pub use rnea_derivatives::{DerivativeRows, ExternalForces, RneaDerivatives};
pub mod aba_derivatives;
pub use aba_derivatives::{AbaDerivatives, TreeLtdl};
pub mod center_of_mass_derivatives;
pub mod frames_derivatives;
pub use center_of_mass_derivatives::{
    CenterOfMassDerivatives, center_of_mass_velocity_derivatives,
};
pub use frames_derivatives::{
    frame_acceleration_derivatives, frame_classical_acceleration_derivatives,
    frame_velocity_derivatives,
};
pub mod contact_dynamics_derivatives;
pub mod impulse_dynamics_derivatives;
pub use contact_dynamics_derivatives::{Baumgarte, ContactDynamicsDerivatives, ResidualRows};
pub use impulse_dynamics_derivatives::ImpulseDynamicsDerivatives;
