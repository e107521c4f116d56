//! The one place for service names. Full names are `<service_prefix>/<name>`; the iceoryx2
//! `global.prefix` (see `IpcSettings::iox_prefix`) additionally isolates whole runs, so
//! parallel tests use unique prefixes and never see each other.

/// Decoded A1 low state (bridge -> estimator, daemon).
pub const LOW_STATE: &str = "low_state";
/// Joint commands (daemon -> bridge).
pub const JOINT_COMMAND: &str = "joint_command";
/// Floating-base estimate (estimator -> daemon).
pub const ROBOT_STATE: &str = "robot_state";
/// MPC status (daemon -> client, logs).
pub const MPC_STATUS: &str = "mpc_status";
/// Client requests and replies (request-response, client <-> daemon).
pub const CLIENT: &str = "client";

/// Every service name, for listing and diagnostics.
pub const ALL: [&str; 5] = [LOW_STATE, JOINT_COMMAND, ROBOT_STATE, MPC_STATUS, CLIENT];

/// Service attribute key holding the schema string (see [`schema_of`]).
pub const SCHEMA_KEY: &str = "schema";

/// Full service name.
pub fn full_name(service_prefix: &str, name: &str) -> String {
    format!("{service_prefix}/{name}")
}

/// Schema string of a payload type: versioned type name, size and alignment. Two binaries
/// that disagree on any of these cannot share the service.
pub fn schema_of<T: crate::msgs::Message>() -> String {
    use iceoryx2::prelude::ZeroCopySend;
    // SAFETY: the derive's type_name has no preconditions.
    let name = unsafe { <T as ZeroCopySend>::type_name() };
    format!(
        "{name};size={};align={}",
        core::mem::size_of::<T>(),
        core::mem::align_of::<T>()
    )
}
