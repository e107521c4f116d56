//! The simulator's ground truth is in the controller model's conventions: kairos-rbd, loaded from
//! the same URDF, evaluated at the simulator's (q, v), puts the feet where MuJoCo has them and moves
//! them as MuJoCo does.

use kairos_rbd::{
    Data, Model, ReferenceFrame, RootJoint, forward_kinematics_vel, frame_velocity,
    update_frame_placements,
};
use kairos_sim::{MotorCommand, NJ, NQ, NV, STAND_JOINTS, Sim, SimSettings, StepStatus};
use mujoco_rs::prelude::MjtObjBase;

#[test]
fn feet_and_foot_velocities_match_rbd() {
    let model = Model::from_urdf_file(Sim::a1_urdf_path(), RootJoint::FreeFlyer).unwrap();
    let mut data = Data::new(&model);
    let mut sim = Sim::a1(SimSettings::default()).unwrap();
    assert_eq!((model.nq, model.nv), (NQ, NV));
    assert!((model.total_mass() - sim.total_mass()).abs() < 1e-9);
    let rbd_joints: Vec<&str> = model
        .joint_names
        .iter()
        .map(String::as_str)
        .filter(|n| n.ends_with("_joint") && *n != "root_joint")
        .collect();
    let sim_joints: Vec<&str> = sim.joint_names().collect();
    assert_eq!(rbd_joints, sim_joints);

    // Tumbling in the air with moving joints, motors giving some torque.
    let mut q = [0.0; NQ];
    q[2] = 3.0;
    let (ang, axis): (f64, [f64; 3]) = (1.1, [-0.2, 0.6, 0.4]);
    let n = axis.iter().map(|a| a * a).sum::<f64>().sqrt();
    for i in 0..3 {
        q[3 + i] = (0.5 * ang).sin() * axis[i] / n;
    }
    q[6] = (0.5 * ang).cos();
    q[7..].copy_from_slice(&STAND_JOINTS);
    let mut v = [0.0; NV];
    v[..6].copy_from_slice(&[0.4, 0.9, -0.6, -1.2, 0.8, 2.1]);
    for k in 0..NJ {
        v[6 + k] = 0.3 * ((k * 7 % 5) as f64 - 2.0);
    }
    sim.reset(&q, &v);
    let mut cmd = MotorCommand::hold(STAND_JOINTS, 5.0, 0.1);
    cmd.tau[4] = 2.0;
    sim.set_command(&cmd);
    let feet: Vec<_> = sim
        .settings()
        .foot_links
        .iter()
        .map(|n| model.frame_id(n).unwrap())
        .collect();
    let geoms: Vec<usize> = sim
        .settings()
        .foot_links
        .iter()
        .map(|n| {
            sim.mujoco()
                .model()
                .name_to_id(MjtObjBase::mjOBJ_GEOM, &format!("{n}_sphere"))
                .unwrap()
        })
        .collect();
    for _ in 0..50 {
        assert_eq!(sim.step(3), StepStatus::Ok);
        let st = sim.state();
        let pos = sim.foot_positions(); // also brings MuJoCo's kinematics up to date
        forward_kinematics_vel(&model, &mut data, &st.q, &st.v);
        update_frame_placements(&model, &mut data);
        for k in 0..4 {
            let p = data.omf[feet[k]].trans.0;
            approx::assert_abs_diff_eq!(&p[..], &pos[k][..], epsilon = 1e-9);
            // MuJoCo's world-aligned velocity of the foot sphere centre: [angular; linear].
            let mv = sim
                .mujoco()
                .object_velocity(MjtObjBase::mjOBJ_GEOM, geoms[k], false);
            let rv = frame_velocity(&model, &data, feet[k], ReferenceFrame::LocalWorldAligned);
            approx::assert_abs_diff_eq!(&rv.lin.0[..], &mv[3..], epsilon = 1e-9);
            approx::assert_abs_diff_eq!(&rv.ang.0[..], &mv[..3], epsilon = 1e-9);
        }
    }
}
