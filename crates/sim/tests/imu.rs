//! The simulated IMU against ground truth: the accelerometer integrates to the velocity change
//! between samples, the gyro to the rotation, and the bias model behaves as configured.

use kairos_sim::{MotorCommand, NJ, NoiseSettings, STAND_JOINTS, Sim, SimSettings, StepStatus};

type M3 = [[f64; 3]; 3];

/// Rotation (row-major) from an rbd quaternion (x y z w).
fn rot(q: &[f64]) -> M3 {
    let (x, y, z, w) = (q[3], q[4], q[5], q[6]);
    [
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
    ]
}

fn mv(r: &M3, v: &[f64]) -> [f64; 3] {
    [0, 1, 2].map(|i| (0..3).map(|j| r[i][j] * v[j]).sum())
}

fn norm(v: [f64; 3]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// World-frame base velocity and base rotation.
fn world(sim: &Sim) -> ([f64; 3], M3) {
    let st = sim.state();
    let r = rot(&st.q);
    (mv(&r, &st.v[..3]), r)
}

/// Crouch, then a stiff PD push with a ramped target (the jump of the estimator tests), then flight.
fn push_command(t: f64) -> MotorCommand {
    let crouch = [0.0, 1.15, -2.3];
    let push = [0.0, 0.65, -1.3];
    let stand = [STAND_JOINTS[0], STAND_JOINTS[1], STAND_JOINTS[2]];
    let lerp = |a: [f64; 3], b: [f64; 3], s: f64| [0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * s);
    let (leg, kp, kd) = if t < 0.4 {
        (lerp(stand, crouch, t / 0.4), 80.0, 2.0)
    } else if t < 0.6 {
        (crouch, 80.0, 2.0)
    } else if t < 0.76 {
        (lerp(crouch, push, (t - 0.6) / 0.16), 150.0, 3.0)
    } else {
        (push, 60.0, 2.0)
    };
    let mut q = [0.0; NJ];
    for l in 0..4 {
        q[3 * l..3 * l + 3].copy_from_slice(&leg);
    }
    MotorCommand::hold(q, kp, kd)
}

fn standing(settings: SimSettings) -> Sim {
    let mut sim = Sim::a1(settings).expect("A1 scene");
    sim.reset_on_floor(&STAND_JOINTS, 0.001);
    sim.set_command(&MotorCommand::hold(STAND_JOINTS, 60.0, 2.0));
    assert_eq!(sim.step(300), StepStatus::Ok);
    sim
}

/// Runs the push with `n` physics steps per sample (command updated per sample, as over the
/// bridge) and returns the worst relative error of the IMU-derived world acceleration against
/// Δv/Δt over the sample, during the push-off, for `imu_truth` and for the instantaneous read.
fn push_off_errors(n: usize) -> (f64, f64, f64) {
    let mut sim = standing(SimSettings {
        imu_average_steps: n,
        ..Default::default()
    });
    let g = sim.settings().gravity;
    let h = sim.timestep() * n as f64;
    let t0 = sim.time();
    let (mut worst, mut worst_inst, mut peak) = (0f64, 0f64, 0f64);
    let mut gyro_worst = 0f64;
    for _ in 0..(0.9 / h) as usize {
        let t = sim.time() - t0;
        sim.set_command(&push_command(t));
        let (v0, r0) = world(&sim);
        assert_eq!(sim.step(n), StepStatus::Ok);
        let (v1, r1) = world(&sim);
        let imu = sim.imu_truth();
        let inst = sim.imu_instantaneous();
        let fd = [0, 1, 2].map(|i| (v1[i] - v0[i]) / h + if i == 2 { g } else { 0.0 });
        // Body-frame mean acceleration; orientation at mid-window for n > 1.
        let rm: M3 = if n == 1 { r0 } else { r1 };
        let a = mv(&rm, &imu.accel);
        let ai = mv(&r1, &inst.accel);
        let e = norm([0, 1, 2].map(|i| a[i] - fd[i]));
        let ei = norm([0, 1, 2].map(|i| ai[i] - fd[i]));
        if (0.6..0.68).contains(&t) {
            let scale = norm(fd);
            peak = peak.max(scale);
            worst = worst.max(e / scale);
            worst_inst = worst_inst.max(ei / scale);
        }
        // Gyro: R0ᵀR1 ≈ exp(ω h); compare the skew part / h with the mean rate.
        let mut d = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                d[i][j] = (0..3).map(|k| r0[k][i] * r1[k][j]).sum();
            }
        }
        let w = [d[2][1] - d[1][2], d[0][2] - d[2][0], d[1][0] - d[0][1]].map(|x| x / (2.0 * h));
        gyro_worst = gyro_worst.max(norm([0, 1, 2].map(|i| w[i] - imu.gyro[i])));
    }
    println!(
        "{n} steps/sample: push-off peak |Δv/Δt − g| {peak:.2} m/s², worst relative error imu_truth {worst:.2e}, instantaneous {worst_inst:.3}, gyro vs rotation {gyro_worst:.2e} rad/s"
    );
    (worst, worst_inst, gyro_worst)
}

#[test]
fn accelerometer_is_the_velocity_change_over_one_step() {
    let (worst, inst, gyro) = push_off_errors(1);
    // Semi-implicit Euler: one step's acceleration is Δv/h at the pre-step orientation (to the
    // accelerometer's own velocity terms, ~1e-6 here).
    assert!(worst < 1e-4, "relative error {worst}");
    // The instantaneous read is what the old model reported (8–10 % low in the push-off).
    assert!(
        inst > 0.03,
        "instantaneous error {inst}: the comparison lost its point"
    );
    assert!(gyro < 1e-3, "gyro vs rotation {gyro}");
}

#[test]
fn accelerometer_averages_the_steps_of_a_sample() {
    let (worst, inst, gyro) = push_off_errors(2);
    // Averaged over the two steps; the body rotates a little inside the window.
    assert!(worst < 5e-3, "relative error {worst}");
    assert!(inst > 0.03, "instantaneous error {inst}");
    assert!(gyro < 2e-3, "gyro vs rotation {gyro}");
}

#[test]
fn imu_average_steps_is_validated() {
    let mut sim = standing(SimSettings::default());
    assert!(sim.set_imu_average_steps(0).is_err());
    assert!(sim.set_imu_average_steps(65).is_err());
    sim.set_imu_average_steps(10).unwrap();
    assert_eq!(sim.settings().imu_average_steps, 10);
    // Standing still (settled): any window reads gravity.
    sim.step(1500);
    let a = sim.imu_truth().accel;
    assert!((a[2] - 9.81).abs() < 0.05, "{a:?}");
}

fn biased(seed: u64) -> SimSettings {
    SimSettings {
        noise: NoiseSettings {
            seed,
            gyro: 0.01,
            accel: 0.1,
            gyro_bias: 0.01,
            accel_bias: 0.1,
            gyro_bias_walk: 3e-4,
            accel_bias_walk: 3e-3,
            ..Default::default()
        },
        ..Default::default()
    }
}

#[test]
fn readings_carry_the_bias_and_the_bias_walks() {
    let mut sim = standing(biased(3));
    let b0 = sim.imu_bias();
    assert!(b0.gyro.iter().all(|b| b.abs() <= 0.01) && b0.gyro.iter().any(|b| b.abs() > 1e-4));
    assert!(b0.accel.iter().all(|b| b.abs() <= 0.1) && b0.accel.iter().any(|b| b.abs() > 1e-3));
    // Reading minus truth averages to the current bias.
    let (mut eg, mut ea) = ([0.0; 3], [0.0; 3]);
    let n = 2000;
    for _ in 0..n {
        sim.step(1);
        let (r, t, b) = (sim.sensors(), sim.imu_truth(), sim.imu_bias());
        for k in 0..3 {
            eg[k] += (r.imu.gyro[k] - t.gyro[k] - b.gyro[k]) / n as f64;
            ea[k] += (r.imu.accel[k] - t.accel[k] - b.accel[k]) / n as f64;
        }
    }
    // White noise only remains: mean within 4σ/√n.
    assert!(
        eg.iter().all(|e| e.abs() < 4.0 * 0.01 / (n as f64).sqrt()),
        "{eg:?}"
    );
    assert!(
        ea.iter().all(|e| e.abs() < 4.0 * 0.1 / (n as f64).sqrt()),
        "{ea:?}"
    );
    // Random walk: across seeds, the 1 s increment has std walk·√1 s.
    let mut d2 = 0.0;
    let seeds = 40;
    for seed in 0..seeds {
        let mut sim = standing(biased(100 + seed));
        let b0 = sim.imu_bias();
        sim.step(1000);
        let b1 = sim.imu_bias();
        d2 += (0..3)
            .map(|k| (b1.accel[k] - b0.accel[k]).powi(2))
            .sum::<f64>();
    }
    let std = (d2 / (3 * seeds) as f64).sqrt();
    assert!(
        (std - 3e-3).abs() < 0.25 * 3e-3,
        "accel bias walk std over 1 s {std}"
    );
}

#[test]
fn bias_does_not_depend_on_reads() {
    let (mut a, mut b) = (standing(biased(9)), standing(biased(9)));
    for k in 0..500 {
        a.step(1);
        b.step(1);
        if k % 3 == 0 {
            let _ = a.sensors();
        }
    }
    assert_eq!(a.imu_bias(), b.imu_bias());
    // Reset re-seeds: same turn-on bias again.
    let b_first = Sim::a1(biased(9)).unwrap().imu_bias();
    a.reset_on_floor(&STAND_JOINTS, 0.001);
    assert_eq!(a.imu_bias(), b_first);
}

#[test]
fn accelerometer_clips_at_its_range() {
    let range = 2.0 * 9.81;
    let mut sim = Sim::a1(SimSettings {
        imu_accel_range: range,
        ..Default::default()
    })
    .unwrap();
    sim.reset_on_floor(&STAND_JOINTS, 0.2);
    sim.set_command(&MotorCommand::hold(STAND_JOINTS, 60.0, 2.0));
    let (mut clipped, mut truth_max) = (0, 0f64);
    for _ in 0..500 {
        assert_eq!(sim.step(1), StepStatus::Ok);
        let (r, t) = (sim.sensors(), sim.imu_truth());
        assert!(r.imu.accel.iter().all(|a| a.abs() <= range));
        truth_max = truth_max.max(t.accel.iter().fold(0f64, |m, a| m.max(a.abs())));
        if t.accel.iter().any(|a| a.abs() > range) {
            clipped += 1;
        }
    }
    // The landing from 0.2 m exceeds 2 g: the reading saturates while the truth does not.
    assert!(clipped > 0 && truth_max > range, "truth max {truth_max}");
}
