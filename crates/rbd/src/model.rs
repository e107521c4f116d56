//! The immutable multibody model (Pinocchio's `Model`).

use crate::error::ModelError;
use crate::spatial::{Inertia, Mat3, Motion, SE3, Vec3};

/// Index of a joint; joint 0 is the universe.
pub type JointIndex = usize;
/// Index of a frame; frame 0 is the universe.
pub type FrameIndex = usize;

/// A joint axis; the aligned cases get cheaper kinematics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Axis {
    X,
    Y,
    Z,
    /// A unit vector in the joint frame.
    Unaligned(Vec3),
}

impl Axis {
    pub fn from_vec(v: Vec3) -> Axis {
        // Pinocchio uses RX/RY/RZ only for exact unit axes.
        if v == Vec3::new(1.0, 0.0, 0.0) {
            Axis::X
        } else if v == Vec3::new(0.0, 1.0, 0.0) {
            Axis::Y
        } else if v == Vec3::new(0.0, 0.0, 1.0) {
            Axis::Z
        } else {
            Axis::Unaligned(v.scale(1.0 / v.norm()))
        }
    }
    #[inline(always)]
    pub fn vec(&self) -> Vec3 {
        match *self {
            Axis::X => Vec3::new(1.0, 0.0, 0.0),
            Axis::Y => Vec3::new(0.0, 1.0, 0.0),
            Axis::Z => Vec3::new(0.0, 0.0, 1.0),
            Axis::Unaligned(v) => v,
        }
    }
    /// Rotation by angle `(s, c) = (sin, cos)` about the axis.
    #[inline(always)]
    pub fn rotation(&self, s: f64, c: f64) -> Mat3 {
        match *self {
            Axis::X => Mat3([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]),
            Axis::Y => Mat3([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]),
            Axis::Z => Mat3([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]),
            Axis::Unaligned(u) => {
                let k = u.skew();
                Mat3::IDENTITY + k.scale(s) + (k * k).scale(1.0 - c)
            }
        }
    }
    /// `R · rot(axis, s, c)`, exploiting the sparsity of aligned rotations.
    #[inline(always)]
    pub fn rotate_right(&self, r: &Mat3, s: f64, c: f64) -> Mat3 {
        let (c0, c1, c2) = (r.col(0), r.col(1), r.col(2));
        match *self {
            Axis::X => Mat3::from_cols(c0, c1 * c + c2 * s, c2 * c - c1 * s),
            Axis::Y => Mat3::from_cols(c0 * c - c2 * s, c1, c0 * s + c2 * c),
            Axis::Z => Mat3::from_cols(c0 * c + c1 * s, c1 * c - c0 * s, c2),
            Axis::Unaligned(_) => *r * self.rotation(s, c),
        }
    }
}

/// Joint kinds. Velocities of every kind are expressed in the joint (child) frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointKind {
    /// 6-dof free flyer: q = [p, quat x y z w], v = [lin, ang] in the joint frame.
    FreeFlyer,
    /// 1-dof rotation, q = angle.
    Revolute(Axis),
    /// URDF `continuous`: 1-dof rotation without limits, q = (cos θ, sin θ) (Pinocchio's
    /// `JointModelRUB*`).
    RevoluteUnbounded(Axis),
    /// 1-dof translation, q = displacement.
    Prismatic(Axis),
}

impl JointKind {
    pub fn nq(&self) -> usize {
        match self {
            JointKind::FreeFlyer => 7,
            JointKind::RevoluteUnbounded(_) => 2,
            _ => 1,
        }
    }
    pub fn nv(&self) -> usize {
        match self {
            JointKind::FreeFlyer => 6,
            _ => 1,
        }
    }
    /// Pinocchio's short name (`JointModelRX`, ...).
    pub fn short_name(&self) -> &'static str {
        match self {
            JointKind::FreeFlyer => "JointModelFreeFlyer",
            JointKind::Revolute(Axis::X) => "JointModelRX",
            JointKind::Revolute(Axis::Y) => "JointModelRY",
            JointKind::Revolute(Axis::Z) => "JointModelRZ",
            JointKind::Revolute(Axis::Unaligned(_)) => "JointModelRevoluteUnaligned",
            JointKind::RevoluteUnbounded(Axis::X) => "JointModelRUBX",
            JointKind::RevoluteUnbounded(Axis::Y) => "JointModelRUBY",
            JointKind::RevoluteUnbounded(Axis::Z) => "JointModelRUBZ",
            JointKind::RevoluteUnbounded(Axis::Unaligned(_)) => {
                "JointModelRevoluteUnboundedUnaligned"
            }
            JointKind::Prismatic(Axis::X) => "JointModelPX",
            JointKind::Prismatic(Axis::Y) => "JointModelPY",
            JointKind::Prismatic(Axis::Z) => "JointModelPZ",
            JointKind::Prismatic(Axis::Unaligned(_)) => "JointModelPrismaticUnaligned",
        }
    }
}

/// One joint of the tree (joint 0, the universe, has no `JointModel`).
#[derive(Clone, Debug, PartialEq)]
pub struct JointModel {
    pub kind: JointKind,
    /// First index in q.
    pub idx_q: usize,
    /// First index in v.
    pub idx_v: usize,
}

impl JointModel {
    #[inline(always)]
    pub fn nq(&self) -> usize {
        self.kind.nq()
    }
    #[inline(always)]
    pub fn nv(&self) -> usize {
        self.kind.nv()
    }
    /// Joint transform `M_J(q)` (placement of the joint's child frame in the joint's frame at
    /// zero), from the joint's slice of q.
    #[inline(always)]
    pub fn transform(&self, q: &[f64]) -> SE3 {
        let qj = &q[self.idx_q..];
        match self.kind {
            JointKind::FreeFlyer => {
                let quat = crate::spatial::Quat::from_slice(&qj[3..7]);
                SE3 {
                    rot: quat.to_mat3(),
                    trans: Vec3::from_slice(&qj[0..3]),
                }
            }
            JointKind::Revolute(ax) => {
                let (s, c) = qj[0].sin_cos();
                SE3 {
                    rot: ax.rotation(s, c),
                    trans: Vec3::ZERO,
                }
            }
            JointKind::RevoluteUnbounded(ax) => SE3 {
                rot: ax.rotation(qj[1], qj[0]),
                trans: Vec3::ZERO,
            },
            JointKind::Prismatic(ax) => SE3 {
                rot: Mat3::IDENTITY,
                trans: ax.vec() * qj[0],
            },
        }
    }
    /// `placement · M_J(q)`, specialised per kind.
    #[inline(always)]
    pub fn placed_transform(&self, placement: &SE3, q: &[f64]) -> SE3 {
        let qj = &q[self.idx_q..];
        match self.kind {
            JointKind::Revolute(ax) => {
                let (s, c) = qj[0].sin_cos();
                SE3 {
                    rot: ax.rotate_right(&placement.rot, s, c),
                    trans: placement.trans,
                }
            }
            JointKind::RevoluteUnbounded(ax) => SE3 {
                rot: ax.rotate_right(&placement.rot, qj[1], qj[0]),
                trans: placement.trans,
            },
            JointKind::Prismatic(ax) => SE3 {
                rot: placement.rot,
                trans: placement.trans + placement.rot * (ax.vec() * qj[0]),
            },
            JointKind::FreeFlyer => placement.compose(&self.transform(q)),
        }
    }
}

/// Frame kinds, as in Pinocchio.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameKind {
    /// A moving joint (and the root joint).
    Joint,
    /// A fixed URDF joint merged into its parent body.
    FixedJoint,
    /// A URDF link.
    Body,
}

impl FrameKind {
    pub fn pinocchio_name(&self) -> &'static str {
        match self {
            FrameKind::Joint => "JOINT",
            FrameKind::FixedJoint => "FIXED_JOINT",
            FrameKind::Body => "BODY",
        }
    }
}

/// A named frame rigidly attached to a joint.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub name: String,
    pub kind: FrameKind,
    /// Joint the frame moves with.
    pub parent_joint: JointIndex,
    /// Frame this one was attached to when the model was built.
    pub parent_frame: FrameIndex,
    /// Placement of the frame in its parent joint's frame (`iMf`).
    pub placement: SE3,
}

/// The immutable multibody model. `Send + Sync`; share it by reference.
///
/// Joint arrays have `njoints` entries with index 0 the universe. Joints are numbered in
/// depth-first order with siblings sorted by URDF joint name (Pinocchio's order through
/// urdfdom), so `parents[i] < i`.
#[derive(Clone, Debug)]
pub struct Model {
    pub name: String,
    pub nq: usize,
    pub nv: usize,
    pub njoints: usize,
    /// `joints[i]` for i ≥ 1; `joints[0]` is a placeholder (revolute, never used).
    pub joints: Vec<JointModel>,
    pub joint_names: Vec<String>,
    pub parents: Vec<JointIndex>,
    /// Placement of joint i's frame (at q = 0) in its parent joint's frame.
    pub joint_placements: Vec<SE3>,
    /// Spatial inertia of the body carried by each joint (fixed children merged), in the joint frame.
    pub inertias: Vec<Inertia>,
    pub frames: Vec<Frame>,
    /// Last joint index of each joint's subtree (inclusive).
    pub subtree_end: Vec<JointIndex>,
    /// For each dof, the joint it belongs to.
    pub joint_of_dof: Vec<JointIndex>,
    /// For each dof, the previous dof in the chain to the root (`usize::MAX` for none):
    /// Pinocchio's `parents_fromRow`. Used by the sparse Cholesky.
    pub parent_dof: Vec<usize>,
    /// Motion subspace columns `S` (constant, local joint frame), one per dof.
    pub motion_subspace: Vec<Motion>,
    pub lower_position_limit: Vec<f64>,
    pub upper_position_limit: Vec<f64>,
    pub velocity_limit: Vec<f64>,
    pub effort_limit: Vec<f64>,
    /// Gravity as a spatial acceleration in the world, default `[0, 0, -9.81, 0, 0, 0]`.
    pub gravity: Motion,
}

/// Standard gravity used by Pinocchio.
pub const GRAVITY_Z: f64 = -9.81;

impl Model {
    pub fn frame_id(&self, name: &str) -> Result<FrameIndex, ModelError> {
        self.frames
            .iter()
            .position(|f| f.name == name)
            .ok_or_else(|| ModelError::UnknownFrame(name.to_string()))
    }
    pub fn joint_id(&self, name: &str) -> Result<JointIndex, ModelError> {
        self.joint_names
            .iter()
            .position(|f| f == name)
            .ok_or_else(|| ModelError::UnknownJoint(name.to_string()))
    }
    pub fn nframes(&self) -> usize {
        self.frames.len()
    }
    /// True if joint `j` is `i` or an ancestor of `i`.
    #[inline(always)]
    pub fn supports(&self, j: JointIndex, i: JointIndex) -> bool {
        j <= i && i <= self.subtree_end[j]
    }
    /// Whether the root is a free flyer.
    pub fn has_free_flyer(&self) -> bool {
        self.njoints > 1 && self.joints[1].kind == JointKind::FreeFlyer
    }
    /// Total mass of the moving bodies (Pinocchio's `computeTotalMass`: bodies welded to the
    /// universe do not count).
    pub fn total_mass(&self) -> f64 {
        self.inertias[1..].iter().map(|i| i.mass).sum()
    }

    /// Builds derived tables once joints, parents and inertias are in place.
    pub(crate) fn finish(&mut self) {
        let n = self.njoints;
        self.subtree_end = (0..n).collect();
        for i in (1..n).rev() {
            let p = self.parents[i];
            if self.subtree_end[i] > self.subtree_end[p] {
                self.subtree_end[p] = self.subtree_end[i];
            }
        }
        self.joint_of_dof = vec![0; self.nv];
        self.parent_dof = vec![usize::MAX; self.nv];
        self.motion_subspace = vec![Motion::ZERO; self.nv];
        for i in 1..n {
            let jm = &self.joints[i];
            for k in 0..jm.nv() {
                let d = jm.idx_v + k;
                self.joint_of_dof[d] = i;
                self.parent_dof[d] = if k > 0 {
                    d - 1
                } else {
                    let p = self.parents[i];
                    if p == 0 {
                        usize::MAX
                    } else {
                        self.joints[p].idx_v + self.joints[p].nv() - 1
                    }
                };
                self.motion_subspace[d] = match jm.kind {
                    JointKind::FreeFlyer => {
                        let mut a = [0.0; 6];
                        a[k] = 1.0;
                        Motion::from_slice(&a)
                    }
                    JointKind::Revolute(ax) | JointKind::RevoluteUnbounded(ax) => {
                        Motion::new(Vec3::ZERO, ax.vec())
                    }
                    JointKind::Prismatic(ax) => Motion::new(ax.vec(), Vec3::ZERO),
                };
            }
        }
    }
}
