//! The simulator's ground truth follows the rbd model's conventions; the scene follows the URDF.

use kairos_sim::{MotorCommand, NJ, NQ, NV, STAND_JOINTS, Sim, SimSettings, StepStatus};

fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

fn rot_wxyz([w, x, y, z]: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let r = quat_mul(
        quat_mul([w, x, y, z], [0.0, v[0], v[1], v[2]]),
        [w, -x, -y, -z],
    );
    [r[1], r[2], r[3]]
}

/// MuJoCo's raw free-joint position and quaternion (w first).
fn raw_base(sim: &Sim) -> ([f64; 3], [f64; 4]) {
    let q = sim.mujoco().qpos();
    ([q[0], q[1], q[2]], [q[3], q[4], q[5], q[6]])
}

#[test]
fn scene_follows_the_urdf() {
    let sim = Sim::a1(SimSettings::default()).unwrap();
    let m = sim.mujoco().model();
    assert_eq!(
        (m.ffi().nq, m.ffi().nv, m.ffi().nu),
        (NQ as i64, NV as i64, NJ as i64)
    );
    assert!(
        (sim.total_mass() - 13.741).abs() < 1e-9,
        "mass {}",
        sim.total_mass()
    );
    let names: Vec<&str> = sim.joint_names().collect();
    let legs = ["FL", "FR", "RL", "RR"];
    for (k, name) in names.iter().enumerate() {
        let want = format!("{}_{}_joint", legs[k / 3], ["hip", "thigh", "calf"][k % 3]);
        assert_eq!(*name, want);
    }
    assert_eq!(sim.foot_radius(), &[0.02; 4]);
    assert_eq!(m.ffi().opt.timestep, 0.001);
    // Motors: ±33.5 N·m control range, one per joint.
    let range = m.actuator_ctrlrange();
    assert!(
        range.iter().all(|r| r[0] == -33.5 && r[1] == 33.5),
        "{range:?}"
    );
}

#[test]
fn quaternion_order_and_joint_order() {
    let mut sim = Sim::a1(SimSettings::default()).unwrap();
    // 90° yaw, as rbd's (x, y, z, w).
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let mut q = [0.0; NQ];
    q[2] = 1.0;
    q[5] = s;
    q[6] = s;
    sim.reset(&q, &[0.0; NV]);
    let (_, quat) = raw_base(&sim);
    approx::assert_abs_diff_eq!(&quat[..], &[s, 0.0, 0.0, s][..], epsilon = 1e-15);
    assert_eq!(sim.state().q, q);
    let imu = sim.imu_truth();
    approx::assert_abs_diff_eq!(&imu.quat_wxyz[..], &[s, 0.0, 0.0, s][..], epsilon = 1e-12);
    // The front-left foot (+x, +y in the base frame) is at (−y, +x) in the world after the yaw.
    let fl = sim.foot_positions()[0];
    assert!(fl[0] < -0.1 && fl[1] > 0.15, "FL foot at {fl:?}");
    // q[7] is the FL hip: a positive angle moves the FL foot towards +y of the base (world −x here),
    // and only that foot.
    let before = sim.foot_positions();
    q[7] = 0.3;
    sim.reset(&q, &[0.0; NV]);
    let after = sim.foot_positions();
    assert!(
        after[0][0] < before[0][0] - 0.05,
        "{:?} -> {:?}",
        before[0],
        after[0]
    );
    for k in 1..4 {
        assert_eq!(before[k], after[k], "foot {k} moved");
    }
}

#[test]
fn base_velocity_is_in_the_base_frame() {
    // A tumbling robot in the air, motors off: v from the simulator against finite differences of
    // MuJoCo's raw qpos. MuJoCo integrates positions with the updated velocity, so the forward
    // difference over one step equals the velocity at its end.
    let mut sim = Sim::a1(SimSettings::default()).unwrap();
    let mut q = [0.0; NQ];
    q[2] = 2.0;
    let (ang, axis): (f64, [f64; 3]) = (0.7, [0.3, -0.5, 0.8]);
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    for i in 0..3 {
        q[3 + i] = (0.5 * ang).sin() * axis[i] / n;
    }
    q[6] = (0.5 * ang).cos();
    q[7..].copy_from_slice(&STAND_JOINTS);
    let mut v = [0.0; NV];
    v[..6].copy_from_slice(&[0.8, -0.3, 1.1, 1.5, -2.0, 0.7]);
    for k in 0..NJ {
        v[6 + k] = 0.1 * (k as f64 - 5.0);
    }
    sim.reset(&q, &v);
    sim.set_command(&MotorCommand::zero_torque());
    let dt = sim.timestep();
    for _ in 0..20 {
        let (p0, r0) = raw_base(&sim);
        assert_eq!(sim.step(1), StepStatus::Ok);
        let (p1, r1) = raw_base(&sim);
        let st = sim.state();
        // Linear: (p1 − p0)/dt is world-frame; rotate it into the base frame at the step's end.
        let pd = [
            (p1[0] - p0[0]) / dt,
            (p1[1] - p0[1]) / dt,
            (p1[2] - p0[2]) / dt,
        ];
        let lin = rot_wxyz([r1[0], -r1[1], -r1[2], -r1[3]], pd);
        approx::assert_abs_diff_eq!(&st.v[..3], &lin[..], epsilon = 1e-9);
        // Angular: r1 = r0 ⊗ exp(ω dt / 2) with ω in the base frame.
        let d = quat_mul([r0[0], -r0[1], -r0[2], -r0[3]], r1);
        let s = (d[1] * d[1] + d[2] * d[2] + d[3] * d[3]).sqrt();
        let theta = 2.0 * s.atan2(d[0]);
        let w = [
            d[1] / s * theta / dt,
            d[2] / s * theta / dt,
            d[3] / s * theta / dt,
        ];
        approx::assert_abs_diff_eq!(&st.v[3..6], &w[..], epsilon = 1e-6);
        // The rbd quaternion is MuJoCo's with w moved last.
        assert_eq!(&st.q[3..7], &[r1[1], r1[2], r1[3], r1[0]]);
        // The gyro reads the same base-frame angular velocity (IMU frame = base frame).
        let g = sim.imu_truth().gyro;
        approx::assert_abs_diff_eq!(&g[..], &st.v[3..6], epsilon = 1e-12);
    }
    // reset() round-trips the state.
    let st = sim.state();
    sim.reset(&st.q, &st.v);
    let back = sim.state();
    approx::assert_abs_diff_eq!(&back.q[..], &st.q[..], epsilon = 1e-14);
    approx::assert_abs_diff_eq!(&back.v[..], &st.v[..], epsilon = 1e-12);
    // Still, in free fall, motors off: the accelerometer reads ~0 (it measures specific force).
    sim.reset(&q, &[0.0; NV]);
    sim.step(10);
    let a = sim.imu_truth().accel;
    assert!(a.iter().all(|x| x.abs() < 1e-6), "accel in free fall {a:?}");
}

#[test]
fn noise_is_seeded_and_leaves_ground_truth_alone() {
    let mut settings = SimSettings::default();
    settings.noise.seed = 7;
    settings.noise.gyro = 0.01;
    settings.noise.joint_position = 0.001;
    settings.noise.orientation = 0.002;
    let make = || {
        let mut sim = Sim::a1(settings.clone()).unwrap();
        sim.reset_on_floor(&STAND_JOINTS, 0.001);
        sim.set_command(&MotorCommand::hold(STAND_JOINTS, 60.0, 2.0));
        sim
    };
    let (mut a, mut b) = (make(), make());
    let mut gyro_err = Vec::new();
    for _ in 0..2000 {
        a.step(1);
        b.step(1);
        let (ra, rb) = (a.sensors(), b.sensors());
        assert_eq!(ra, rb, "same seed, same readings");
        let truth = a.imu_truth();
        gyro_err.extend((0..3).map(|k| ra.imu.gyro[k] - truth.gyro[k]));
        let qn = ra.imu.quat_wxyz.iter().map(|x| x * x).sum::<f64>();
        assert!((qn - 1.0).abs() < 1e-12);
    }
    let n = gyro_err.len() as f64;
    let mean = gyro_err.iter().sum::<f64>() / n;
    let std = (gyro_err
        .iter()
        .map(|e| (e - mean) * (e - mean))
        .sum::<f64>()
        / n)
        .sqrt();
    assert!(
        mean.abs() < 1e-3 && (std - 0.01).abs() < 5e-4,
        "gyro noise mean {mean}, std {std}"
    );
    // Noise does not feed back: the noisy run's ground truth equals a noise-free run's.
    let mut clean = Sim::a1(SimSettings::default()).unwrap();
    clean.reset_on_floor(&STAND_JOINTS, 0.001);
    clean.set_command(&MotorCommand::hold(STAND_JOINTS, 60.0, 2.0));
    for _ in 0..2000 {
        clean.step(1);
        let _ = clean.sensors();
    }
    assert_eq!(clean.state(), a.state());
}

#[test]
fn settings_load_from_toml_and_reject_unknown_fields() {
    let s: SimSettings =
        toml::from_str("timestep = 0.0005\n[contact]\nsolref = [0.001, 1.0]\n").unwrap();
    assert_eq!(s.timestep, 0.0005);
    assert_eq!(s.contact.impratio, 100.0);
    s.validate().unwrap();
    assert!(toml::from_str::<SimSettings>("timestpe = 0.001\n").is_err());
}
