//! The one place where the SDK motor order meets the model joint order (PROTOCOL.md §3.1).
//!
//! SDK (and MuJoCo, URDF file order): legs FR, FL, RR, RL. Model (Pinocchio, the paper's robotoc
//! model, `kairos-ipc` samples): legs FL, FR, RL, RR. Within a leg both use hip, thigh, calf, and
//! joint index = 3 · leg + joint. Signs and zeros agree (PROTOCOL.md §3.2), so only the order maps.

/// Number of actuated leg joints.
pub const NUM_JOINTS: usize = 12;
/// Number of legs (and feet).
pub const NUM_LEGS: usize = 4;

/// Model leg names in model order.
pub const MODEL_LEGS: [&str; NUM_LEGS] = ["FL", "FR", "RL", "RR"];
/// SDK leg names in SDK order.
pub const SDK_LEGS: [&str; NUM_LEGS] = ["FR", "FL", "RR", "RL"];

/// `MODEL_LEG_TO_SDK[model_leg]` is the SDK leg index of that leg.
pub const MODEL_LEG_TO_SDK: [usize; NUM_LEGS] = [1, 0, 3, 2];

/// `MODEL_TO_SDK[model_joint]` is the SDK motor index of that joint.
pub const MODEL_TO_SDK: [usize; NUM_JOINTS] = {
    let mut map = [0usize; NUM_JOINTS];
    let mut i = 0;
    while i < NUM_JOINTS {
        map[i] = 3 * MODEL_LEG_TO_SDK[i / 3] + i % 3;
        i += 1;
    }
    map
};

/// `SDK_TO_MODEL[sdk_motor]` is the model joint index of that motor.
pub const SDK_TO_MODEL: [usize; NUM_JOINTS] = {
    let mut map = [0usize; NUM_JOINTS];
    let mut i = 0;
    while i < NUM_JOINTS {
        map[MODEL_TO_SDK[i]] = i;
        i += 1;
    }
    map
};

/// Reorders per-joint values from model order to SDK order.
#[inline]
pub fn joints_model_to_sdk<T: Copy>(model: &[T; NUM_JOINTS]) -> [T; NUM_JOINTS] {
    std::array::from_fn(|s| model[SDK_TO_MODEL[s]])
}

/// Reorders per-joint values from SDK order to model order.
#[inline]
pub fn joints_sdk_to_model<T: Copy>(sdk: &[T; NUM_JOINTS]) -> [T; NUM_JOINTS] {
    std::array::from_fn(|m| sdk[MODEL_TO_SDK[m]])
}

/// Reorders per-leg values (e.g. `footForce`) from SDK order to model order.
#[inline]
pub fn legs_sdk_to_model<T: Copy>(sdk: &[T; NUM_LEGS]) -> [T; NUM_LEGS] {
    std::array::from_fn(|m| sdk[MODEL_LEG_TO_SDK[m]])
}

/// Reorders per-leg values from model order to SDK order.
#[inline]
pub fn legs_model_to_sdk<T: Copy>(model: &[T; NUM_LEGS]) -> [T; NUM_LEGS] {
    // The leg map is its own inverse, but say what is meant.
    let mut sdk = *model;
    for (m, v) in model.iter().enumerate() {
        sdk[MODEL_LEG_TO_SDK[m]] = *v;
    }
    sdk
}

/// URDF joint name of a model joint index, e.g. `FL_thigh_joint` for 1.
pub fn model_joint_name(model_joint: usize) -> String {
    const PART: [&str; 3] = ["hip", "thigh", "calf"];
    format!(
        "{}_{}_joint",
        MODEL_LEGS[model_joint / 3],
        PART[model_joint % 3]
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_match_protocol_table() {
        // PROTOCOL.md §3.1: SDK idx -> model v-index (after the base).
        let table = [3, 4, 5, 0, 1, 2, 9, 10, 11, 6, 7, 8];
        assert_eq!(SDK_TO_MODEL, table);
        for s in 0..NUM_JOINTS {
            assert_eq!(MODEL_TO_SDK[SDK_TO_MODEL[s]], s);
        }
        let sdk_names: Vec<String> = (0..NUM_JOINTS)
            .map(|s| model_joint_name(SDK_TO_MODEL[s]))
            .collect();
        assert_eq!(sdk_names[0], "FR_hip_joint");
        assert_eq!(sdk_names[5], "FL_calf_joint");
        assert_eq!(sdk_names[7], "RR_thigh_joint");
        assert_eq!(sdk_names[11], "RL_calf_joint");
    }

    #[test]
    fn reorders_are_inverse() {
        let model: [usize; 12] = std::array::from_fn(|i| 100 + i);
        let sdk = joints_model_to_sdk(&model);
        assert_eq!(sdk[0], 103); // FR hip is model joint 3
        assert_eq!(joints_sdk_to_model(&sdk), model);
        let legs = [10, 20, 30, 40];
        let m = legs_sdk_to_model(&legs);
        assert_eq!(m, [20, 10, 40, 30]); // FL, FR, RL, RR
        assert_eq!(legs_model_to_sdk(&m), legs);
    }

    #[test]
    fn names_match_urdf() {
        let urdf = include_str!("../../configs/a1/a1.urdf");
        for j in 0..NUM_JOINTS {
            let name = model_joint_name(j);
            assert!(
                urdf.contains(&format!("name=\"{name}\"")),
                "{name} not in URDF"
            );
        }
    }
}
