//! Shared fixtures: the A1 from the repository URDF.
#![allow(dead_code)]

pub mod hooked;
pub mod jump;
pub mod kkt;
pub mod kkt_report;

use kairos_ocp::contact::{ContactMask, ContactPhase, ContactSequence};
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::robot::RobotModel;
use kairos_rbd::{Model, RootJoint};

pub const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");
/// Contact order of robotoc's A1 examples.
pub const FEET: [&str; 4] = ["FL_foot", "RL_foot", "FR_foot", "RR_foot"];

pub fn a1(root: RootJoint, feet: &[&str]) -> RbdRobot {
    let model = Model::from_urdf_file(URDF, root).expect("A1 URDF loads");
    RbdRobot::from_names(model, feet).expect("foot frames exist")
}

/// Standing configuration of robotoc-notes §6.1 (joints only for a fixed base).
pub fn standing_q(floating: bool) -> Vec<f64> {
    let mut q = if floating {
        vec![0.0, 0.0, 0.3181, 0.0, 0.0, 0.0, 1.0]
    } else {
        vec![]
    };
    for _ in 0..4 {
        q.extend([0.0, 0.67, -1.3]);
    }
    q
}

pub fn foot_positions(robot: &RbdRobot, q: &[f64]) -> Vec<[f64; 3]> {
    let mut d = robot.new_data();
    let frames = robot.contact_frames.clone();
    frames
        .iter()
        .map(|&f| robot.frame_position(&mut d, q, f))
        .collect()
}

/// Phase with the given contacts active at the feet positions of `q`.
pub fn phase(robot: &RbdRobot, q: &[f64], active: &[usize], mu: f64) -> ContactPhase {
    let mut p = ContactPhase::new(ContactMask::from_indices(active), mu);
    for (i, x) in foot_positions(robot, q).into_iter().enumerate() {
        p.positions[i] = x;
    }
    p
}

/// Tiny deterministic generator (no external RNG state in tests).
pub struct Lcg(pub u64);
impl Lcg {
    pub fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

pub fn sequence(phases: &[(ContactPhase, f64)], first: ContactPhase, sto: bool) -> ContactSequence {
    let mut cs = ContactSequence::new(first.mask.count().max(4), first, 4).unwrap();
    for (p, t) in phases {
        cs.push_back(*p, *t, sto).unwrap();
    }
    cs
}
