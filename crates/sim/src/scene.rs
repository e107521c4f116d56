//! The MuJoCo scene, generated at run time from the URDF (no committed MJCF to keep in sync).
//!
//! Bodies follow the URDF tree with siblings sorted by link name, which is Pinocchio's (and so the
//! controller model's) joint order: FL, FR, RL, RR. Fixed joints become welded child bodies so every
//! link keeps its name; a massless root joined to its only child by an identity fixed joint (the A1's
//! `base` -> `trunk`) is folded away and the free joint goes on the child, so MuJoCo's base pose is the
//! model's. Only collision geometry is used; robot geoms touch only the floor.

use std::collections::HashMap;
use std::fmt::Write;

use urdf_rs::{Geometry, JointType, Pose, Robot};

use crate::settings::{Cone, Integrator, SimSettings};

/// Why the URDF could not be turned into a scene.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("URDF: {0}")]
    Urdf(#[from] urdf_rs::UrdfError),
    #[error("URDF has no root link (every link is a child)")]
    NoRoot,
    #[error("URDF has several root links: {0} and {1}")]
    SeveralRoots(String, String),
    #[error("joint `{joint}` names unknown link `{link}`")]
    UnknownLink { joint: String, link: String },
    #[error("joint `{joint}` has unsupported type {kind}")]
    UnsupportedJoint { joint: String, kind: &'static str },
    #[error("link `{link}` has a mesh collision, which the simulator does not load")]
    MeshCollision { link: String },
    #[error("foot link `{link}` not found or has no single sphere collision")]
    BadFoot { link: String },
    #[error("IMU link `{link}` not found")]
    NoImuLink { link: String },
    #[error("MuJoCo rejected the generated scene: {0}")]
    Compile(String),
}

/// Names used in the generated scene.
pub const FLOOR_GEOM: &str = "floor";
pub const IMU_SITE: &str = "imu";
pub const IMU_QUAT_SENSOR: &str = "imu_quat";
pub const IMU_GYRO_SENSOR: &str = "imu_gyro";
pub const IMU_ACCEL_SENSOR: &str = "imu_accel";

/// Name of the single collision geom of a foot link.
pub fn foot_geom_name(link: &str) -> String {
    format!("{link}_sphere")
}

/// Name of the motor of an actuated joint.
pub fn motor_name(joint: &str) -> String {
    format!("{joint}_motor")
}

/// The generated scene and what was read from the URDF to build it.
#[derive(Debug, Clone)]
pub struct Scene {
    pub xml: String,
    /// Name of the body carrying the free joint.
    pub base_body: String,
    /// Actuated joints in generation (= model) order, with their effort limits.
    pub joints: Vec<(String, f64)>,
    /// Foot sphere radii in `settings.foot_links` order.
    pub foot_radius: [f64; 4],
}

fn rpy_to_quat_wxyz([r, p, y]: [f64; 3]) -> [f64; 4] {
    // URDF: R = Rz(y) Ry(p) Rx(r).
    let (sr, cr) = (0.5 * r).sin_cos();
    let (sp, cp) = (0.5 * p).sin_cos();
    let (sy, cy) = (0.5 * y).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

/// R I Rᵀ with R from URDF roll-pitch-yaw.
fn rotate_inertia(rpy: [f64; 3], i: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = rpy_to_quat_wxyz(rpy);
    let r = [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ];
    let mut out = [[0.0; 3]; 3];
    for a in 0..3 {
        for b in 0..3 {
            out[a][b] = (0..3)
                .flat_map(|c| (0..3).map(move |d| (c, d)))
                .map(|(c, d)| r[a][c] * i[c][d] * r[b][d])
                .sum();
        }
    }
    out
}

fn pose_attrs(out: &mut String, pose: &Pose) {
    let [x, y, z] = pose.xyz.0;
    let [w, qx, qy, qz] = rpy_to_quat_wxyz(pose.rpy.0);
    let _ = write!(
        out,
        r#" pos="{x:e} {y:e} {z:e}" quat="{w:e} {qx:e} {qy:e} {qz:e}""#
    );
}

fn is_identity(pose: &Pose) -> bool {
    pose.xyz
        .0
        .iter()
        .chain(pose.rpy.0.iter())
        .all(|&v| v == 0.0)
}

struct Gen<'a> {
    robot: &'a Robot,
    settings: &'a SimSettings,
    links: HashMap<&'a str, usize>,
    /// child joints per link index, sorted by child link name
    children: Vec<Vec<usize>>,
    joints: Vec<(String, f64)>,
    foot_radius: [Option<f64>; 4],
    imu_found: bool,
    out: String,
}

impl<'a> Gen<'a> {
    fn link_contents(&mut self, li: usize, depth: usize) -> Result<(), SceneError> {
        let robot = self.robot;
        let link = &robot.links[li];
        let pad = "  ".repeat(depth);
        let inertial = &link.inertial;
        if inertial.mass.value > 0.0 {
            // MJCF's fullinertia excludes an orientation, so rotate the tensor into the body frame.
            let i = &inertial.inertia;
            let t = rotate_inertia(
                inertial.origin.rpy.0,
                [
                    [i.ixx, i.ixy, i.ixz],
                    [i.ixy, i.iyy, i.iyz],
                    [i.ixz, i.iyz, i.izz],
                ],
            );
            let [x, y, z] = inertial.origin.xyz.0;
            let _ = writeln!(
                self.out,
                r#"{pad}<inertial pos="{x:e} {y:e} {z:e}" mass="{:e}" fullinertia="{:e} {:e} {:e} {:e} {:e} {:e}"/>"#,
                inertial.mass.value, t[0][0], t[1][1], t[2][2], t[0][1], t[0][2], t[1][2]
            );
        }
        let settings = self.settings;
        let foot = settings.foot_links.iter().position(|f| *f == link.name);
        if let Some(k) = foot {
            match link.collision.as_slice() {
                [c] => match c.geometry {
                    Geometry::Sphere { radius } => self.foot_radius[k] = Some(radius),
                    _ => {
                        return Err(SceneError::BadFoot {
                            link: link.name.clone(),
                        });
                    }
                },
                _ => {
                    return Err(SceneError::BadFoot {
                        link: link.name.clone(),
                    });
                }
            }
        }
        for (gi, c) in link.collision.iter().enumerate() {
            let name = if foot.is_some() {
                foot_geom_name(&link.name)
            } else {
                format!("{}_collision{gi}", link.name)
            };
            let (kind, size) = match c.geometry {
                Geometry::Box { ref size } => {
                    let [a, b, h] = size.0;
                    ("box", format!("{:e} {:e} {:e}", 0.5 * a, 0.5 * b, 0.5 * h))
                }
                Geometry::Cylinder { radius, length } => {
                    ("cylinder", format!("{radius:e} {:e}", 0.5 * length))
                }
                Geometry::Capsule { radius, length } => {
                    ("capsule", format!("{radius:e} {:e}", 0.5 * length))
                }
                Geometry::Sphere { radius } => ("sphere", format!("{radius:e}")),
                Geometry::Mesh { .. } => {
                    return Err(SceneError::MeshCollision {
                        link: link.name.clone(),
                    });
                }
            };
            let _ = write!(
                self.out,
                r#"{pad}<geom name="{name}" type="{kind}" size="{size}""#
            );
            pose_attrs(&mut self.out, &c.origin);
            let _ = writeln!(self.out, "/>");
        }
        if link.name == settings.imu_link {
            self.imu_found = true;
            let _ = writeln!(self.out, r#"{pad}<site name="{IMU_SITE}" pos="0 0 0"/>"#);
        }
        for ji in self.children[li].clone() {
            self.joint_body(ji, depth)?;
        }
        Ok(())
    }

    fn joint_body(&mut self, ji: usize, depth: usize) -> Result<(), SceneError> {
        let robot = self.robot;
        let joint = &robot.joints[ji];
        let child = self.links[joint.child.link.as_str()];
        let pad = "  ".repeat(depth);
        let _ = write!(self.out, r#"{pad}<body name="{}""#, joint.child.link);
        pose_attrs(&mut self.out, &joint.origin);
        let _ = writeln!(self.out, ">");
        let inner = "  ".repeat(depth + 1);
        let [ax, ay, az] = joint.axis.xyz.0;
        let (damping, friction) = joint
            .dynamics
            .as_ref()
            .map_or((0.0, 0.0), |d| (d.damping, d.friction));
        let dyn_attrs = format!(
            r#" axis="{ax:e} {ay:e} {az:e}" damping="{damping:e}" frictionloss="{friction:e}" armature="{:e}""#,
            self.settings.armature
        );
        let name = &joint.name;
        match joint.joint_type {
            JointType::Fixed => {}
            JointType::Revolute | JointType::Prismatic => {
                let kind = if joint.joint_type == JointType::Revolute {
                    "hinge"
                } else {
                    "slide"
                };
                let l = &joint.limit;
                let _ = writeln!(
                    self.out,
                    r#"{inner}<joint name="{name}" type="{kind}" range="{:e} {:e}"{dyn_attrs}/>"#,
                    l.lower, l.upper
                );
                self.joints.push((name.clone(), l.effort));
            }
            JointType::Continuous => {
                let _ = writeln!(
                    self.out,
                    r#"{inner}<joint name="{name}" type="hinge"{dyn_attrs}/>"#
                );
                self.joints.push((name.clone(), joint.limit.effort));
            }
            JointType::Floating => {
                return Err(SceneError::UnsupportedJoint {
                    joint: name.clone(),
                    kind: "floating (below the root)",
                });
            }
            JointType::Planar => {
                return Err(SceneError::UnsupportedJoint {
                    joint: name.clone(),
                    kind: "planar",
                });
            }
            JointType::Spherical => {
                return Err(SceneError::UnsupportedJoint {
                    joint: name.clone(),
                    kind: "spherical",
                });
            }
        }
        self.link_contents(child, depth + 1)?;
        let _ = writeln!(self.out, "{pad}</body>");
        Ok(())
    }
}

/// Builds the MJCF scene for `robot` (floating base on a floor) under `settings`.
pub fn build_scene(robot: &Robot, settings: &SimSettings) -> Result<Scene, SceneError> {
    let links: HashMap<&str, usize> = robot
        .links
        .iter()
        .enumerate()
        .map(|(i, l)| (l.name.as_str(), i))
        .collect();
    let mut children = vec![Vec::new(); robot.links.len()];
    let mut is_child = vec![false; robot.links.len()];
    for (ji, j) in robot.joints.iter().enumerate() {
        let lookup = |name: &str| {
            links
                .get(name)
                .copied()
                .ok_or_else(|| SceneError::UnknownLink {
                    joint: j.name.clone(),
                    link: name.into(),
                })
        };
        let (p, c) = (lookup(&j.parent.link)?, lookup(&j.child.link)?);
        children[p].push(ji);
        is_child[c] = true;
    }
    for list in &mut children {
        list.sort_by(|&a, &b| robot.joints[a].child.link.cmp(&robot.joints[b].child.link));
    }
    let mut roots = (0..robot.links.len()).filter(|&i| !is_child[i]);
    let mut root = roots.next().ok_or(SceneError::NoRoot)?;
    if let Some(other) = roots.next() {
        return Err(SceneError::SeveralRoots(
            robot.links[root].name.clone(),
            robot.links[other].name.clone(),
        ));
    }
    // Fold a massless, geometry-free root into its single identity-welded child.
    let r = &robot.links[root];
    if r.inertial.mass.value == 0.0 && r.collision.is_empty() && children[root].len() == 1 {
        let j = &robot.joints[children[root][0]];
        if j.joint_type == JointType::Fixed && is_identity(&j.origin) {
            root = links[j.child.link.as_str()];
        }
    }

    let s = settings;
    let c = &s.contact;
    let mut g = Gen {
        robot,
        settings,
        links,
        children,
        joints: Vec::new(),
        foot_radius: [None; 4],
        imu_found: false,
        out: String::new(),
    };
    let integrator = match s.integrator {
        Integrator::Euler => "Euler",
        Integrator::Implicit => "implicit",
        Integrator::Implicitfast => "implicitfast",
    };
    let cone = match c.cone {
        Cone::Pyramidal => "pyramidal",
        Cone::Elliptic => "elliptic",
    };
    let o = &mut g.out;
    let _ = writeln!(o, r#"<mujoco model="{}">"#, robot.name);
    let _ = writeln!(
        o,
        r#"  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>"#
    );
    let _ = writeln!(
        o,
        r#"  <option timestep="{:e}" gravity="0 0 {:e}" integrator="{integrator}" cone="{cone}" impratio="{:e}" noslip_iterations="{}"/>"#,
        s.timestep, -s.gravity, c.impratio, c.noslip_iterations
    );
    // Robot geoms: contype 1 / conaffinity 0; floor: 0 / 1. So robot geoms touch only the floor.
    let contact_attrs = format!(
        r#"friction="{:e} 0.005 0.0001" solref="{:e} {:e}" solimp="{:e} {:e} {:e}" condim="3""#,
        c.friction, c.solref[0], c.solref[1], c.solimp[0], c.solimp[1], c.solimp[2]
    );
    let _ = writeln!(
        o,
        r#"  <default><geom contype="1" conaffinity="0" {contact_attrs}/></default>"#
    );
    let _ = writeln!(o, "  <worldbody>");
    let _ = writeln!(
        o,
        r#"    <geom name="{FLOOR_GEOM}" type="plane" size="0 0 1" contype="0" conaffinity="1"/>"#
    );
    let base = robot.links[root].name.clone();
    let _ = writeln!(o, r#"    <body name="{base}" pos="0 0 0">"#);
    let _ = writeln!(o, r#"      <freejoint name="{base}_free"/>"#);
    g.link_contents(root, 3)?;
    let _ = writeln!(g.out, "    </body>");
    let _ = writeln!(g.out, "  </worldbody>");
    let _ = writeln!(g.out, "  <actuator>");
    for (name, effort) in &g.joints {
        let motor = motor_name(name);
        let _ = writeln!(
            g.out,
            r#"    <motor name="{motor}" joint="{name}" gear="1" ctrlrange="{:e} {effort:e}"/>"#,
            -effort
        );
    }
    let _ = writeln!(g.out, "  </actuator>");
    let _ = writeln!(g.out, "  <sensor>");
    let _ = writeln!(
        g.out,
        r#"    <framequat name="{IMU_QUAT_SENSOR}" objtype="site" objname="{IMU_SITE}"/>"#
    );
    let _ = writeln!(
        g.out,
        r#"    <gyro name="{IMU_GYRO_SENSOR}" site="{IMU_SITE}"/>"#
    );
    let _ = writeln!(
        g.out,
        r#"    <accelerometer name="{IMU_ACCEL_SENSOR}" site="{IMU_SITE}"/>"#
    );
    let _ = writeln!(g.out, "  </sensor>");
    let _ = writeln!(g.out, "</mujoco>");

    if !g.imu_found {
        return Err(SceneError::NoImuLink {
            link: s.imu_link.clone(),
        });
    }
    let mut foot_radius = [0.0; 4];
    for k in 0..4 {
        foot_radius[k] = g.foot_radius[k].ok_or_else(|| SceneError::BadFoot {
            link: s.foot_links[k].clone(),
        })?;
    }
    Ok(Scene {
        xml: g.out,
        base_body: base,
        joints: g.joints,
        foot_radius,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inertia_rotation_about_z_swaps_axes() {
        let i = [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]];
        let t = rotate_inertia([0.0, 0.0, std::f64::consts::FRAC_PI_2], i);
        let want = [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 3.0]];
        for a in 0..3 {
            approx::assert_abs_diff_eq!(&t[a][..], &want[a][..], epsilon = 1e-15);
        }
    }

    #[test]
    fn rpy_quaternion_matches_axis_rotations() {
        // Pure rotations about each axis.
        let h = std::f64::consts::FRAC_PI_4;
        let q = rpy_to_quat_wxyz([2.0 * h, 0.0, 0.0]);
        approx::assert_abs_diff_eq!(&q[..], &[h.cos(), h.sin(), 0.0, 0.0][..], epsilon = 1e-15);
        let q = rpy_to_quat_wxyz([0.0, 2.0 * h, 0.0]);
        approx::assert_abs_diff_eq!(&q[..], &[h.cos(), 0.0, h.sin(), 0.0][..], epsilon = 1e-15);
        // Composition order: Rz(y) Ry(p) Rx(r) = qz * qy * qx.
        let (r, p, y): (f64, f64, f64) = (0.3, -0.7, 1.1);
        let mul = |a: [f64; 4], b: [f64; 4]| {
            [
                a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
            ]
        };
        let qx = [(0.5 * r).cos(), (0.5 * r).sin(), 0.0, 0.0];
        let qy = [(0.5 * p).cos(), 0.0, (0.5 * p).sin(), 0.0];
        let qz = [(0.5 * y).cos(), 0.0, 0.0, (0.5 * y).sin()];
        let want = mul(qz, mul(qy, qx));
        approx::assert_abs_diff_eq!(&rpy_to_quat_wxyz([r, p, y])[..], &want[..], epsilon = 1e-15);
    }
}
