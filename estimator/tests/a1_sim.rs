//! Process level: the simulated A1 (a1-sim's robot, noisy sensors and IMU bias, LowState bytes
//! at 500 Hz) → the bridge's decoder → `low_state` over iceoryx2 → the estimator process →
//! `robot_state` over iceoryx2, compared with the simulator's ground truth. Stand, then jump.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use kairos_a1_bridge::link::ModelLowState;
use kairos_a1_bridge::run::{BridgeStats, LinkState, TickUnwrap, low_state_sample};
use kairos_a1_bridge::wire::{LOW_STATE_LEN, LowState as WireState};
use kairos_a1_sim::{SimConfig, SimRobot};
use kairos_estimator::{ProcessConfig, run};
use kairos_ipc::{Bus, EstimatorStatus, IpcSettings, LowState, RobotState};
use kairos_sim::{MotorCommand, NJ, NoiseSettings, STAND_JOINTS};

/// The bridge's own mapping of a decoded datagram onto `low_state`, link up.
fn to_ipc(s: &ModelLowState, stamp_ns: u64) -> LowState {
    let stats = BridgeStats {
        link_state: LinkState::Up,
        ..BridgeStats::default()
    };
    let mut m = low_state_sample(s, &stats);
    m.header.stamp_ns = stamp_ns;
    m
}

/// Stand, crouch, push, hold the legs in flight, back to the stand (the estimation tests' jump).
fn command(t: f64, t0: f64) -> MotorCommand {
    let stand = [STAND_JOINTS[0], STAND_JOINTS[1], STAND_JOINTS[2]];
    let (crouch, push) = ([0.0, 1.15, -2.3], [0.0, 0.65, -1.3]);
    let lerp = |a: [f64; 3], b: [f64; 3], s: f64| [0, 1, 2].map(|i| a[i] + (b[i] - a[i]) * s);
    let tt = t - t0;
    let (leg, kp, kd) = if tt < 0.0 {
        (stand, 60.0, 2.0)
    } else if tt < 0.4 {
        (lerp(stand, crouch, tt / 0.4), 80.0, 2.0)
    } else if tt < 0.6 {
        (crouch, 80.0, 2.0)
    } else if tt < 0.76 {
        (lerp(crouch, push, (tt - 0.6) / 0.16), 150.0, 3.0)
    } else if tt < 1.4 {
        (push, 60.0, 2.0)
    } else {
        (lerp(push, stand, ((tt - 1.4) / 0.5).min(1.0)), 60.0, 2.0)
    };
    let mut q = [0.0; NJ];
    for l in 0..4 {
        q[3 * l..3 * l + 3].copy_from_slice(&leg);
    }
    MotorCommand::hold(q, kp, kd)
}

fn rot_xyzw(q: &[f64]) -> [[f64; 3]; 3] {
    let (x, y, z, w) = (q[0], q[1], q[2], q[3]);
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

#[test]
fn a1_sim_low_state_to_robot_state_over_ipc() {
    let mut sim_cfg = SimConfig::default();
    sim_cfg.physics.noise = NoiseSettings {
        seed: 3,
        gyro: 0.01,
        accel: 0.1,
        joint_position: 0.001,
        joint_velocity: 0.1,
        joint_torque: 0.3,
        gyro_bias: 0.01,
        accel_bias: 0.1,
        gyro_bias_walk: 1e-4,
        accel_bias_walk: 1e-3,
        ..Default::default()
    };
    let mut robot = SimRobot::new(&sim_cfg).expect("a1-sim robot");
    let period = 1.0 / sim_cfg.state_rate_hz;
    assert_eq!(
        robot.sim().settings().imu_average_steps,
        robot.steps_per_period()
    );

    let ipc = IpcSettings::unique_for_test("est_a1sim");
    let mut cfg = ProcessConfig {
        ipc: ipc.clone(),
        ..Default::default()
    };
    cfg.urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/a1/a1.urdf").into();
    cfg.estimator.dt = period;
    let t0 = 2.5; // jump start (s of simulated time)
    let n = (4.5 / period) as u64;
    let stop = AtomicBool::new(false);
    std::thread::scope(|s| {
        let worker = s.spawn(|| run(&cfg, &stop, Some(n)));
        let bus = Bus::new("e2e_a1sim", &ipc).unwrap();
        let mut publ = bus.publisher::<LowState>().unwrap();
        let mut sub = bus.subscriber::<RobotState>().unwrap();
        std::thread::sleep(Duration::from_millis(300));
        let mut ticks = TickUnwrap::default();
        let mut buf = [0u8; LOW_STATE_LEN];
        let (mut n_err, mut vel_sq, mut max_h) = (0usize, 0.0, 0f64);
        let mut true_td = [None::<u64>; 4];
        let mut airborne_since = None::<u64>;
        let mut landing_ns = 0u64;
        let mut last = RobotState::default();
        for _ in 0..n {
            let t = robot.time() + period;
            robot.sim_mut().set_command(&command(t, t0));
            assert_eq!(robot.advance(), kairos_sim::StepStatus::Ok);
            robot.encode_state(&mut buf);
            let wire = WireState::decode(&buf).expect("a1-sim sends valid LowStates");
            let stamp = ticks.ns(wire.tick);
            let ls = to_ipc(&ModelLowState::from_wire(&wire), stamp);
            publ.publish(&ls, stamp).unwrap();
            let rs = sub
                .receive_newest_within(Duration::from_millis(500))
                .unwrap()
                .expect("no robot_state");
            assert_eq!(rs.source_stamp_ns, stamp);
            assert!(rs.q.iter().chain(&rs.v).all(|x| x.is_finite()));
            // Ground truth: per-foot first contact after a 20 ms flight.
            let f = robot.sim_mut().foot_forces();
            if f.iter().all(|f| f[2] <= 0.0) {
                airborne_since.get_or_insert(stamp);
            } else if airborne_since.is_some_and(|a| stamp - a >= 20_000_000) {
                for j in 0..4 {
                    if f[j][2] > 0.0 && true_td[j].is_none() {
                        true_td[j] = Some(stamp);
                    }
                }
            } else if true_td.iter().all(|t| t.is_none()) {
                airborne_since = None;
            }
            if rs.landing == 1 {
                landing_ns = rs.landing_stamp_ns;
            }
            last = rs;
            if rs.status == EstimatorStatus::Running as u8 {
                let st = robot.sim().state();
                let dv: f64 = (0..3).map(|k| (rs.v[k] - st.v[k]).powi(2)).sum();
                vel_sq += dv;
                n_err += 1;
                max_h = max_h.max((rs.q[2] - st.q[2]).abs());
                // Model conventions: the quaternion (x y z w) rotates base to world.
                let (re, rt) = (rot_xyzw(&rs.q[3..7]), rot_xyzw(&st.q[3..7]));
                let zz: f64 = (0..3).map(|k| re[k][2] * rt[k][2]).sum();
                assert!(zz > 0.999, "tilt error {} deg", zz.acos().to_degrees());
            }
        }
        stop.store(true, Ordering::Relaxed);
        let stats = worker.join().unwrap().unwrap();
        assert_eq!(stats.samples, n);
        let vel_rmse = (vel_sq / n_err as f64).sqrt();
        let lat: Vec<f64> = (0..4)
            .map(|j| (last.touchdown_stamp_ns[j] as f64 - true_td[j].unwrap_or(0) as f64) * 1e-6)
            .collect();
        assert_eq!(last.contact_mask, 0b1111, "standing again after the jump");
        println!(
            "a1-sim over IPC at 500 Hz: vel RMSE {vel_rmse:.4} m/s, max height error {max_h:.4} m, touch-down latency {lat:?} ms (stamp resolution 2 ms), landing at {:.3} s, true first touch-down {:?}",
            landing_ns as f64 * 1e-9,
            true_td.map(|t| t.map(|t| t as f64 * 1e-9))
        );
        assert!(true_td.iter().all(|t| t.is_some()), "the jump must fly");
        assert!(vel_rmse <= 0.05, "vel RMSE {vel_rmse}");
        assert!(max_h <= 0.02, "height error {max_h}");
        assert!(
            lat.iter().all(|&l| (-2.0..=10.0).contains(&l)),
            "touch-down latencies {lat:?} ms"
        );
        let first = true_td.iter().flatten().min().copied().unwrap() as f64;
        assert!(
            landing_ns > 0 && (landing_ns as f64 - first).abs() <= 20e6,
            "landing {landing_ns} vs first touch-down {first}"
        );
    });
}
