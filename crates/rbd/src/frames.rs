//! Frame placements, velocities and accelerations.

use crate::data::Data;
use crate::model::{FrameIndex, Model};
use crate::spatial::{Motion, SE3};

/// Expression frame of velocities, accelerations and Jacobians (Pinocchio's `ReferenceFrame`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceFrame {
    /// The moving frame itself.
    Local,
    /// The world frame (linear parts taken at the world origin).
    World,
    /// Taken at the frame origin, with the world's orientation.
    LocalWorldAligned,
}

/// Fills `data.omf` from `data.omi` (run a forward kinematics first).
#[doc(alias = "updateFramePlacements")]
pub fn update_frame_placements(model: &Model, data: &mut Data) {
    for (k, fr) in model.frames.iter().enumerate() {
        data.omf[k] = data.omi[fr.parent_joint].compose(&fr.placement);
    }
}

/// Updates and returns the world placement of one frame (needs `data.omi`).
#[doc(alias = "updateFramePlacement")]
pub fn update_frame_placement(model: &Model, data: &mut Data, frame: FrameIndex) -> SE3 {
    let fr = &model.frames[frame];
    data.omf[frame] = data.omi[fr.parent_joint].compose(&fr.placement);
    data.omf[frame]
}

/// Expresses a local joint motion `m` (of the frame's parent joint) at frame `frame` in `rf`.
#[inline]
fn express(
    model: &Model,
    data: &Data,
    frame: FrameIndex,
    m: &Motion,
    rf: ReferenceFrame,
) -> Motion {
    let fr = &model.frames[frame];
    match rf {
        ReferenceFrame::Local => fr.placement.act_inv_motion(m),
        ReferenceFrame::World => data.omi[fr.parent_joint].act_motion(m),
        ReferenceFrame::LocalWorldAligned => {
            let ml = fr.placement.act_inv_motion(m);
            let r = data.omi[fr.parent_joint].rot * fr.placement.rot;
            Motion::new(r * ml.lin, r * ml.ang)
        }
    }
}

/// Spatial velocity of a frame (needs a forward kinematics with v).
#[doc(alias = "getFrameVelocity")]
pub fn frame_velocity(model: &Model, data: &Data, frame: FrameIndex, rf: ReferenceFrame) -> Motion {
    express(
        model,
        data,
        frame,
        &data.v[model.frames[frame].parent_joint],
        rf,
    )
}

/// Spatial acceleration of a frame (needs a forward kinematics with a).
#[doc(alias = "getFrameAcceleration")]
pub fn frame_acceleration(
    model: &Model,
    data: &Data,
    frame: FrameIndex,
    rf: ReferenceFrame,
) -> Motion {
    express(
        model,
        data,
        frame,
        &data.a[model.frames[frame].parent_joint],
        rf,
    )
}

/// Classical acceleration: the spatial one plus `ω × v_lin` in the same frame (Pinocchio's
/// `getFrameClassicalAcceleration`). In `Local` / `LocalWorldAligned` its linear part is the
/// second derivative of the frame origin.
#[doc(alias = "getFrameClassicalAcceleration")]
pub fn frame_classical_acceleration(
    model: &Model,
    data: &Data,
    frame: FrameIndex,
    rf: ReferenceFrame,
) -> Motion {
    let v = frame_velocity(model, data, frame, rf);
    let mut a = frame_acceleration(model, data, frame, rf);
    a.lin += v.ang.cross(v.lin);
    a
}
