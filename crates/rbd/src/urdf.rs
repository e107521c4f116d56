//! URDF import (urdf-rs), building the tree the way Pinocchio's parser does.

use std::collections::HashMap;
use std::path::Path;

use crate::error::UrdfError;
use crate::model::{Axis, Frame, FrameKind, GRAVITY_Z, JointKind, JointModel, Model};
use crate::spatial::{Inertia, Mat3, Motion, SE3, Vec3};

/// How the URDF root link is attached to the world.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RootJoint {
    /// Unit-quaternion free flyer named `root_joint` (Pinocchio's name).
    #[default]
    FreeFlyer,
    /// The root link is welded to the world.
    Fixed,
}

impl Model {
    /// Reads a URDF file.
    pub fn from_urdf_file(path: impl AsRef<Path>, root: RootJoint) -> Result<Model, UrdfError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| UrdfError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Model::from_urdf_str(&text, root)
    }

    /// Parses a URDF string.
    pub fn from_urdf_str(text: &str, root: RootJoint) -> Result<Model, UrdfError> {
        let robot = match urdf_rs::read_from_string(text) {
            Ok(r) => r,
            Err(e) => {
                // urdf-rs rejects unknown joint types while parsing; name the joint ourselves.
                if let Some((joint, kind)) = find_unknown_joint_type(text) {
                    return Err(UrdfError::UnknownJointType { joint, kind });
                }
                return Err(UrdfError::Parse(e.to_string()));
            }
        };
        build(&robot, root)
    }
}

const KNOWN_TYPES: [&str; 7] = [
    "revolute",
    "continuous",
    "prismatic",
    "fixed",
    "floating",
    "planar",
    "spherical",
];

/// Finds a `<joint name=".." type="..">` whose type urdf-rs does not know.
fn find_unknown_joint_type(text: &str) -> Option<(String, String)> {
    let mut rest = text;
    while let Some(pos) = rest.find("<joint") {
        rest = &rest[pos + 6..];
        let end = rest.find('>')?;
        let tag = &rest[..end];
        let attr = |name: &str| -> Option<String> {
            let key = format!("{name}=");
            let p = tag.find(&key)? + key.len();
            let quote = tag[p..].chars().next()?;
            let body = &tag[p + 1..];
            let q = body.find(quote)?;
            Some(body[..q].to_string())
        };
        if let (Some(name), Some(kind)) = (attr("name"), attr("type"))
            && !KNOWN_TYPES.contains(&kind.as_str())
        {
            return Some((name, kind));
        }
    }
    None
}

fn pose_to_se3(p: &urdf_rs::Pose) -> SE3 {
    SE3 {
        rot: Mat3::from_rpy(p.rpy[0], p.rpy[1], p.rpy[2]),
        trans: Vec3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
    }
}

/// Body inertia of a link in the link frame, after validation.
fn link_inertia(link: &urdf_rs::Link) -> Result<Inertia, UrdfError> {
    let ine = &link.inertial;
    let m = ine.mass.value;
    let bad = |reason| {
        Err(UrdfError::InvalidInertia {
            link: link.name.clone(),
            reason,
        })
    };
    if !m.is_finite() || m < 0.0 {
        return bad("negative or non-finite mass");
    }
    let i = &ine.inertia;
    let ic = Mat3([
        [i.ixx, i.ixy, i.ixz],
        [i.ixy, i.iyy, i.iyz],
        [i.ixz, i.iyz, i.izz],
    ]);
    if ic.0.iter().flatten().any(|x| !x.is_finite()) {
        return bad("non-finite inertia");
    }
    // Zero-mass links (A1's `*_thigh_shoulder`) and zero inertia are legal: the model is PSD, the
    // mass matrix stays PD because those links ride on bodies with mass. Reject only tensors that
    // no mass distribution can produce: a negative principal moment, or principal moments that
    // break the triangle inequality (`tr(I)/2 - λmax(I) < 0`).
    let ev = ic.symmetric_eigenvalues();
    let tol = 1e-9 * (1.0 + ic.trace().abs());
    if ev[0] < -tol {
        return bad("the rotational inertia is not positive semi-definite");
    }
    if ic.trace() / 2.0 - ev[2] < -tol {
        return bad("the principal moments violate the triangle inequality");
    }
    let o = pose_to_se3(&ine.origin);
    Ok(Inertia {
        mass: m,
        com: o.trans,
        inertia: o.rot * ic * o.rot.transpose(),
    })
}

struct Builder<'a> {
    robot: &'a urdf_rs::Robot,
    /// Child joints of each link, sorted by joint name (urdfdom keeps joints in a std::map).
    children: Vec<Vec<usize>>,
    link_index: HashMap<&'a str, usize>,
    model: Model,
}

fn build(robot: &urdf_rs::Robot, root: RootJoint) -> Result<Model, UrdfError> {
    if robot.links.is_empty() {
        return Err(UrdfError::Empty);
    }
    let mut link_index = HashMap::new();
    for (k, l) in robot.links.iter().enumerate() {
        if link_index.insert(l.name.as_str(), k).is_some() {
            return Err(UrdfError::DuplicateLink(l.name.clone()));
        }
    }
    let mut joint_names = HashMap::new();
    let mut parent_of: Vec<Option<usize>> = vec![None; robot.links.len()];
    let mut children = vec![Vec::new(); robot.links.len()];
    for (k, j) in robot.joints.iter().enumerate() {
        if joint_names.insert(j.name.as_str(), k).is_some() {
            return Err(UrdfError::DuplicateJoint(j.name.clone()));
        }
        let p = *link_index
            .get(j.parent.link.as_str())
            .ok_or_else(|| UrdfError::MissingLink {
                joint: j.name.clone(),
                link: j.parent.link.clone(),
            })?;
        let c = *link_index
            .get(j.child.link.as_str())
            .ok_or_else(|| UrdfError::MissingLink {
                joint: j.name.clone(),
                link: j.child.link.clone(),
            })?;
        if let Some(prev) = parent_of[c] {
            return Err(UrdfError::MultipleParents {
                link: j.child.link.clone(),
                first: robot.joints[prev].name.clone(),
                second: j.name.clone(),
            });
        }
        if p == c {
            return Err(UrdfError::Cycle(j.child.link.clone()));
        }
        parent_of[c] = Some(k);
        children[p].push(k);
    }
    for ch in children.iter_mut() {
        ch.sort_by(|a, b| robot.joints[*a].name.cmp(&robot.joints[*b].name));
    }
    let roots: Vec<usize> = (0..robot.links.len())
        .filter(|&l| parent_of[l].is_none())
        .collect();
    let root_link = match roots.as_slice() {
        [] => return Err(UrdfError::Cycle(robot.links[0].name.clone())),
        [r] => *r,
        [a, b, ..] => {
            return Err(UrdfError::MultipleRoots(
                robot.links[*a].name.clone(),
                robot.links[*b].name.clone(),
            ));
        }
    };
    // With one parent per link and a single root, any link not reached from the root lies on a cycle.
    let mut reached = vec![false; robot.links.len()];
    let mut stack = vec![root_link];
    while let Some(l) = stack.pop() {
        reached[l] = true;
        for &j in &children[l] {
            let c = link_index[robot.joints[j].child.link.as_str()];
            stack.push(c);
        }
    }
    if let Some(l) = reached.iter().position(|r| !r) {
        return Err(UrdfError::Cycle(robot.links[l].name.clone()));
    }

    let model = Model {
        name: robot.name.clone(),
        nq: 0,
        nv: 0,
        njoints: 1,
        joints: vec![JointModel {
            kind: JointKind::Revolute(Axis::Z),
            idx_q: 0,
            idx_v: 0,
        }],
        joint_names: vec!["universe".to_string()],
        parents: vec![0],
        joint_placements: vec![SE3::IDENTITY],
        inertias: vec![Inertia::ZERO],
        frames: vec![Frame {
            name: "universe".to_string(),
            kind: FrameKind::FixedJoint,
            parent_joint: 0,
            parent_frame: 0,
            placement: SE3::IDENTITY,
        }],
        subtree_end: vec![],
        joint_of_dof: vec![],
        parent_dof: vec![],
        motion_subspace: vec![],
        lower_position_limit: vec![],
        upper_position_limit: vec![],
        velocity_limit: vec![],
        effort_limit: vec![],
        gravity: Motion::new(Vec3::new(0.0, 0.0, GRAVITY_Z), Vec3::ZERO),
    };
    let mut b = Builder {
        robot,
        children,
        link_index,
        model,
    };

    let root_l = &robot.links[root_link];
    let (root_joint, root_frame) = match root {
        RootJoint::FreeFlyer => {
            let inf = f64::INFINITY;
            let j = b.add_joint(
                "root_joint",
                JointKind::FreeFlyer,
                0,
                SE3::IDENTITY,
                &[-inf, -inf, -inf, -1.0, -1.0, -1.0, -1.0],
                &[inf, inf, inf, 1.0, 1.0, 1.0, 1.0],
                &[inf; 6],
                &[inf; 6],
            );
            let f = b.add_frame("root_joint", FrameKind::Joint, j, 0, SE3::IDENTITY);
            (j, f)
        }
        RootJoint::Fixed => (0, 0),
    };
    let inertia = link_inertia(root_l)?;
    b.append_inertia(root_joint, &SE3::IDENTITY, &inertia);
    let body = b.add_frame(
        &root_l.name,
        FrameKind::Body,
        root_joint,
        root_frame,
        SE3::IDENTITY,
    );
    b.visit(root_link, root_joint, SE3::IDENTITY, body)?;
    let mut model = b.model;
    model.finish();
    Ok(model)
}

impl Builder<'_> {
    #[allow(clippy::too_many_arguments)]
    fn add_joint(
        &mut self,
        name: &str,
        kind: JointKind,
        parent: usize,
        placement: SE3,
        lower: &[f64],
        upper: &[f64],
        effort: &[f64],
        velocity: &[f64],
    ) -> usize {
        let m = &mut self.model;
        m.joints.push(JointModel {
            kind,
            idx_q: m.nq,
            idx_v: m.nv,
        });
        m.joint_names.push(name.to_string());
        m.parents.push(parent);
        m.joint_placements.push(placement);
        m.inertias.push(Inertia::ZERO);
        m.nq += kind.nq();
        m.nv += kind.nv();
        m.lower_position_limit.extend_from_slice(lower);
        m.upper_position_limit.extend_from_slice(upper);
        m.effort_limit.extend_from_slice(effort);
        m.velocity_limit.extend_from_slice(velocity);
        m.njoints += 1;
        m.njoints - 1
    }

    fn add_frame(
        &mut self,
        name: &str,
        kind: FrameKind,
        joint: usize,
        parent_frame: usize,
        placement: SE3,
    ) -> usize {
        self.model.frames.push(Frame {
            name: name.to_string(),
            kind,
            parent_joint: joint,
            parent_frame,
            placement,
        });
        self.model.frames.len() - 1
    }

    fn append_inertia(&mut self, joint: usize, placement: &SE3, inertia: &Inertia) {
        let y = placement.act_inertia(inertia);
        let cur = self.model.inertias[joint];
        self.model.inertias[joint] = cur.add(&y);
    }

    /// Adds the subtree below `link`, whose frame sits at `placement` in joint `joint`.
    fn visit(
        &mut self,
        link: usize,
        joint: usize,
        placement: SE3,
        link_frame: usize,
    ) -> Result<(), UrdfError> {
        let children = self.children[link].clone();
        for jk in children {
            let uj = &self.robot.joints[jk];
            let child = self.link_index[uj.child.link.as_str()];
            let child_link = &self.robot.links[child];
            let origin = placement.compose(&pose_to_se3(&uj.origin));
            let inertia = link_inertia(child_link)?;
            let axis = Vec3::new(uj.axis.xyz[0], uj.axis.xyz[1], uj.axis.xyz[2]);
            let lim = &uj.limit;
            let kind = match uj.joint_type {
                urdf_rs::JointType::Fixed => None,
                urdf_rs::JointType::Revolute => Some(JointKind::Revolute(self.axis(uj, axis)?)),
                urdf_rs::JointType::Continuous => {
                    Some(JointKind::RevoluteUnbounded(self.axis(uj, axis)?))
                }
                urdf_rs::JointType::Prismatic => Some(JointKind::Prismatic(self.axis(uj, axis)?)),
                ref other => {
                    return Err(UrdfError::UnsupportedJointType {
                        joint: uj.name.clone(),
                        kind: format!("{other:?}").to_lowercase(),
                    });
                }
            };
            match kind {
                None => {
                    // Fixed joint: merge the child body into `joint`, keep its frames.
                    let f =
                        self.add_frame(&uj.name, FrameKind::FixedJoint, joint, link_frame, origin);
                    self.append_inertia(joint, &origin, &inertia);
                    let body = self.add_frame(&child_link.name, FrameKind::Body, joint, f, origin);
                    self.visit(child, joint, origin, body)?;
                }
                Some(kind) => {
                    let bounded = !matches!(kind, JointKind::RevoluteUnbounded(_));
                    if bounded && lim.lower > lim.upper {
                        return Err(UrdfError::InvalidLimits {
                            joint: uj.name.clone(),
                            reason: "lower > upper",
                        });
                    }
                    if lim.effort < 0.0 || lim.velocity < 0.0 {
                        return Err(UrdfError::InvalidLimits {
                            joint: uj.name.clone(),
                            reason: "negative effort or velocity limit",
                        });
                    }
                    let (lo, hi): (&[f64], &[f64]) = if bounded {
                        (&[lim.lower], &[lim.upper])
                    } else {
                        (&[-1.01, -1.01], &[1.01, 1.01])
                    };
                    let j = self.add_joint(
                        &uj.name,
                        kind,
                        joint,
                        origin,
                        lo,
                        hi,
                        &[lim.effort],
                        &[lim.velocity],
                    );
                    let f =
                        self.add_frame(&uj.name, FrameKind::Joint, j, link_frame, SE3::IDENTITY);
                    self.append_inertia(j, &SE3::IDENTITY, &inertia);
                    let body =
                        self.add_frame(&child_link.name, FrameKind::Body, j, f, SE3::IDENTITY);
                    self.visit(child, j, SE3::IDENTITY, body)?;
                }
            }
        }
        Ok(())
    }

    fn axis(&self, uj: &urdf_rs::Joint, axis: Vec3) -> Result<Axis, UrdfError> {
        if !(axis.norm() > 1e-12) {
            return Err(UrdfError::ZeroAxis {
                joint: uj.name.clone(),
            });
        }
        Ok(Axis::from_vec(axis))
    }
}
