//! Closed-loop physics properties of the A1 scene: standing, collapsing, determinism.

use kairos_sim::{MotorCommand, NJ, STAND_JOINTS, Sim, SimSettings, StepStatus};

const KP: f64 = 60.0;
const KD: f64 = 2.0;

fn standing(settings: SimSettings) -> Sim {
    let mut sim = Sim::a1(settings).expect("A1 scene");
    sim.reset_on_floor(&STAND_JOINTS, 0.001);
    sim.set_command(&MotorCommand::hold(STAND_JOINTS, KP, KD));
    sim
}

fn tilt_deg(q: &[f64]) -> f64 {
    // Angle between the base z axis and the world z axis, from quat (x y z w).
    let (x, y) = (q[3], q[4]);
    let zz = 1.0 - 2.0 * (x * x + y * y);
    zz.clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn stands_two_seconds_under_joint_pd() {
    let mut sim = standing(SimSettings::default());
    let weight = sim.total_mass() * sim.settings().gravity;
    assert!(matches!(sim.step(500), StepStatus::Ok));
    let feet0 = sim.foot_positions();
    let z_half = sim.state().q[2];
    let mut max_tilt: f64 = 0.0;
    for _ in 0..1500 {
        assert_eq!(sim.step(1), StepStatus::Ok);
        max_tilt = max_tilt.max(tilt_deg(&sim.state().q));
    }
    let st = sim.state();
    assert!((st.t - 2.0).abs() < 1e-9, "t = {}", st.t);
    let z = st.q[2];
    eprintln!("base z {z:.5} (at 0.5 s {z_half:.5}), max tilt {max_tilt:.3} deg");
    assert!((0.23..0.28).contains(&z), "base height {z}");
    assert!(
        (z - z_half).abs() < 1e-3,
        "base still settling: {z_half} -> {z}"
    );
    assert!(max_tilt < 2.0, "tilt {max_tilt} deg");
    let f = sim.foot_forces();
    let fz: f64 = f.iter().map(|f| f[2]).sum();
    eprintln!(
        "foot Fz {:?}, sum {fz:.3} N, weight {weight:.3} N",
        f.map(|f| f[2])
    );
    assert!(
        (fz - weight).abs() < 0.01 * weight,
        "sum Fz {fz} vs weight {weight}"
    );
    for (k, f) in f.iter().enumerate() {
        assert!(f[2] > 0.15 * weight, "foot {k} carries only {} N", f[2]);
        assert!(
            f[0].hypot(f[1]) < f[2],
            "foot {k} force outside the friction cone: {f:?}"
        );
    }
    assert!(
        sim.non_foot_floor_force() == 0.0,
        "a non-foot geom touches the floor"
    );
    // Rigid-contact quality (simulator.md §5.3): negligible slip and penetration.
    let feet = sim.foot_positions();
    for k in 0..4 {
        let slip = (feet[k][0] - feet0[k][0]).hypot(feet[k][1] - feet0[k][1]);
        assert!(slip < 5e-4, "foot {k} slipped {slip} m");
        let pen = sim.foot_radius()[k] - feet[k][2];
        assert!(pen < 1e-4, "foot {k} penetrates {pen} m");
    }
    let imu = sim.imu_truth();
    let a = imu.accel;
    assert!(
        (a[2] - sim.settings().gravity).abs() < 0.05 && a[0].abs() < 0.3 && a[1].abs() < 0.3,
        "accel {a:?}"
    );
    assert!(
        imu.gyro.iter().all(|w| w.abs() < 1e-2),
        "gyro {:?}",
        imu.gyro
    );
}

#[test]
fn collapse_with_zero_gains_stays_finite() {
    let mut sim = standing(SimSettings::default());
    sim.set_command(&MotorCommand::hold(STAND_JOINTS, 0.0, 0.0));
    let z0 = sim.state().q[2];
    assert_eq!(sim.step(3000), StepStatus::Ok);
    let st = sim.state();
    assert!(st.q.iter().chain(st.v.iter()).all(|x| x.is_finite()));
    assert!(sim.joint_torques().iter().all(|&t| t == 0.0));
    eprintln!("collapsed from {z0:.4} to {:.4}", st.q[2]);
    assert!(
        st.q[2] < z0 - 0.1,
        "trunk did not come down: {z0} -> {}",
        st.q[2]
    );
    assert!(st.q[2] > 0.0, "trunk below the floor");
    assert!(
        st.v.iter().all(|v| v.abs() < 0.5),
        "not at rest: {:?}",
        st.v
    );
}

#[test]
fn torque_saturates_at_the_effort_limit() {
    let mut sim = standing(SimSettings::default());
    let mut target = STAND_JOINTS;
    target[1] += 1.0;
    sim.set_command(&MotorCommand::hold(target, 1000.0, 0.0));
    let tau = sim.joint_torques();
    assert_eq!(tau[1], 33.5);
    assert!(sim.torque_limits().iter().all(|&l| l == 33.5));
    for k in 0..NJ {
        assert!(tau[k].abs() <= 33.5);
    }
}

#[test]
fn runs_are_deterministic() {
    let run = || {
        let mut sim = standing(SimSettings::default());
        let mut cmd = MotorCommand::hold(STAND_JOINTS, KP, KD);
        for i in 0..400 {
            cmd.tau[(i / 7) % NJ] = ((i as f64) * 0.37).sin() * 5.0;
            sim.set_command(&cmd);
            sim.step(2);
            if i % 3 == 0 {
                let _ = sim.sensors(); // reading must not perturb the physics
            }
        }
        sim.state()
    };
    let (a, b) = (run(), run());
    assert_eq!(a.q.map(f64::to_bits), b.q.map(f64::to_bits));
    assert_eq!(a.v.map(f64::to_bits), b.v.map(f64::to_bits));
}

/// On-CPU time of this thread, ns (from schedstat, so it excludes time the scheduler gave to others).
fn thread_cpu_ns() -> u64 {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").expect("schedstat");
    s.split_whitespace().next().unwrap().parse().unwrap()
}

/// Cost study, not a timed test: `cargo test -p kairos-sim --release --test stand -- --ignored --nocapture`.
#[test]
#[ignore]
fn cpu_time_per_simulated_second() {
    for (label, read) in [("step only", false), ("step + full read-out", true)] {
        let mut sim = standing(SimSettings::default());
        sim.step(100);
        let mut runs = Vec::new();
        for _ in 0..5 {
            let c0 = thread_cpu_ns();
            let w0 = std::time::Instant::now();
            for _ in 0..10_000 {
                sim.step(1);
                if read {
                    std::hint::black_box((sim.state(), sim.sensors()));
                }
            }
            runs.push((
                1e-9 * (thread_cpu_ns() - c0) as f64 / 10.0,
                w0.elapsed().as_secs_f64() / 10.0,
            ));
        }
        eprintln!(
            "{label}: CPU s per simulated s {:?}",
            runs.iter()
                .map(|r| format!("{:.4} (wall {:.4})", r.0, r.1))
                .collect::<Vec<_>>()
        );
    }
}
