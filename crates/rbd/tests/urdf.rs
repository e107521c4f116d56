//! URDF import: the A1 model's structure and the typed errors of bad URDFs.

mod common;

use kairos_rbd::{FrameKind, JointKind, Model, ModelError, RootJoint, UrdfError};

#[test]
#[allow(clippy::approx_constant)] // URDF literals
fn a1_free_flyer_structure() {
    let m = common::a1(RootJoint::FreeFlyer);
    assert_eq!((m.nq, m.nv, m.njoints), (19, 18, 14));
    assert_eq!(m.joints[1].kind, JointKind::FreeFlyer);
    // Pinocchio's order: siblings sorted by joint name, depth first.
    let names: Vec<&str> = m.joint_names.iter().map(|s| s.as_str()).collect();
    assert_eq!(
        &names[..5],
        &[
            "universe",
            "root_joint",
            "FL_hip_joint",
            "FL_thigh_joint",
            "FL_calf_joint"
        ]
    );
    assert_eq!(names[13], "RR_calf_joint");
    assert_eq!(m.nframes(), 47);
    for foot in ["FL_foot", "FR_foot", "RL_foot", "RR_foot"] {
        let f = m.frame_id(foot).unwrap();
        assert_eq!(m.frames[f].kind, FrameKind::Body);
        let calf = m.joint_id(&foot.replace("foot", "calf_joint")).unwrap();
        assert_eq!(m.frames[f].parent_joint, calf);
        assert!((m.frames[f].placement.trans.0[2] + 0.2).abs() < 1e-15);
    }
    assert_eq!(m.frames[m.frame_id("trunk").unwrap()].parent_joint, 1);
    assert!(
        (m.total_mass() - 13.741).abs() < 1e-12,
        "total mass {}",
        m.total_mass()
    );
    // Limits from the URDF.
    let thigh = m.joint_id("FL_thigh_joint").unwrap();
    let iq = m.joints[thigh].idx_q;
    assert!((m.lower_position_limit[iq] + 1.0471975512).abs() < 1e-12);
    assert!((m.upper_position_limit[iq] - 4.18879020479).abs() < 1e-12);
    assert_eq!(m.effort_limit[m.joints[thigh].idx_v], 33.5);
    assert_eq!(m.velocity_limit[m.joints[thigh].idx_v], 21.0);
    assert!(m.parents.iter().enumerate().skip(1).all(|(i, &p)| p < i));
}

#[test]
fn a1_fixed_base_structure() {
    let m = common::a1(RootJoint::Fixed);
    assert_eq!((m.nq, m.nv, m.njoints), (12, 12, 13));
    assert_eq!(m.frames[m.frame_id("trunk").unwrap()].parent_joint, 0);
    assert!(m.frame_id("root_joint").is_err());
    // The base bodies are welded to the world: the moving mass excludes trunk and imu.
    assert!((m.total_mass() - (13.741 - 6.0 - 0.001)).abs() < 1e-12);
}

#[test]
fn unknown_frame_is_named() {
    let m = common::a1(RootJoint::FreeFlyer);
    assert_eq!(
        m.frame_id("nope"),
        Err(ModelError::UnknownFrame("nope".into()))
    );
    assert_eq!(
        m.joint_id("nope"),
        Err(ModelError::UnknownJoint("nope".into()))
    );
}

fn link(name: &str, mass: f64, ixx: f64, iyy: f64, izz: f64) -> String {
    format!(
        r#"<link name="{name}"><inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="{mass}"/>
        <inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/></inertial></link>"#
    )
}

fn joint(name: &str, kind: &str, parent: &str, child: &str) -> String {
    format!(
        r#"<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>
        <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
    )
}

fn robot(body: &str) -> String {
    format!(r#"<?xml version="1.0"?><robot name="t">{body}</robot>"#)
}

fn ok_link(n: &str) -> String {
    link(n, 1.0, 0.1, 0.1, 0.1)
}

#[test]
fn small_chain_loads_with_all_joint_kinds() {
    let body = [
        ok_link("a"),
        ok_link("b"),
        ok_link("c"),
        ok_link("d"),
        ok_link("e"),
        joint("j1", "revolute", "a", "b"),
        joint("j2", "prismatic", "b", "c"),
        joint("j3", "continuous", "c", "d"),
        joint("j4", "fixed", "d", "e"),
    ]
    .concat();
    let m = Model::from_urdf_str(&robot(&body), RootJoint::Fixed).unwrap();
    assert_eq!((m.nq, m.nv, m.njoints), (4, 3, 4));
    assert!(matches!(m.joints[3].kind, JointKind::RevoluteUnbounded(_)));
    // The fixed child `e` is merged into j3's body.
    assert!((m.inertias[3].mass - 2.0).abs() < 1e-15);
    assert_eq!(m.frames[m.frame_id("e").unwrap()].parent_joint, 3);
}

#[test]
fn cycle_is_rejected() {
    let body = [
        ok_link("a"),
        ok_link("b"),
        ok_link("c"),
        joint("j1", "revolute", "a", "b"),
        joint("j2", "revolute", "b", "c"),
        joint("j3", "revolute", "c", "b"),
    ]
    .concat();
    let e = Model::from_urdf_str(&robot(&body), RootJoint::Fixed).unwrap_err();
    assert!(
        matches!(e, UrdfError::MultipleParents { ref link, .. } if link == "b"),
        "{e}"
    );

    // A pure loop without a second parent: b -> c -> b, with `a` the only root.
    let body = [
        ok_link("a"),
        ok_link("b"),
        ok_link("c"),
        joint("j1", "revolute", "b", "c"),
        joint("j2", "revolute", "c", "b"),
    ]
    .concat();
    let e = Model::from_urdf_str(&robot(&body), RootJoint::Fixed).unwrap_err();
    assert!(
        matches!(e, UrdfError::Cycle(ref l) if l == "b" || l == "c"),
        "{e}"
    );
}

#[test]
fn missing_link_is_named() {
    let body = [ok_link("a"), joint("j1", "revolute", "a", "ghost")].concat();
    let e = Model::from_urdf_str(&robot(&body), RootJoint::Fixed).unwrap_err();
    assert_eq!(
        e,
        UrdfError::MissingLink {
            joint: "j1".into(),
            link: "ghost".into()
        }
    );
}

#[test]
fn unknown_joint_type_is_named() {
    let body = [ok_link("a"), ok_link("b"), joint("j1", "wobbly", "a", "b")].concat();
    let e = Model::from_urdf_str(&robot(&body), RootJoint::Fixed).unwrap_err();
    assert_eq!(
        e,
        UrdfError::UnknownJointType {
            joint: "j1".into(),
            kind: "wobbly".into()
        }
    );
    let body = [ok_link("a"), ok_link("b"), joint("j1", "planar", "a", "b")].concat();
    let e = Model::from_urdf_str(&robot(&body), RootJoint::Fixed).unwrap_err();
    assert!(
        matches!(e, UrdfError::UnsupportedJointType { ref joint, .. } if joint == "j1"),
        "{e}"
    );
}

#[test]
fn bad_inertias_are_rejected_zero_mass_is_allowed() {
    let check = |l: String| {
        let body = [ok_link("a"), l, joint("j1", "revolute", "a", "b")].concat();
        Model::from_urdf_str(&robot(&body), RootJoint::FreeFlyer)
    };
    assert!(check(link("b", 0.0, 0.0, 0.0, 0.0)).is_ok());
    let e = check(link("b", -1.0, 0.1, 0.1, 0.1)).unwrap_err();
    assert!(
        matches!(e, UrdfError::InvalidInertia { ref link, .. } if link == "b"),
        "{e}"
    );
    let e = check(link("b", 1.0, -0.1, 0.1, 0.1)).unwrap_err();
    assert!(
        matches!(e, UrdfError::InvalidInertia { ref link, .. } if link == "b"),
        "{e}"
    );
    // PSD but impossible: izz > ixx + iyy.
    let e = check(link("b", 1.0, 0.1, 0.1, 0.5)).unwrap_err();
    assert!(
        matches!(e, UrdfError::InvalidInertia { ref link, .. } if link == "b"),
        "{e}"
    );
}

#[test]
fn model_is_send_sync() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Model>();
    assert_send_sync::<kairos_rbd::Data>();
}
