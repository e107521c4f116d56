//! End to end over iceoryx2: a standing A1's low states in, robot states out (lockstep).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use kairos_estimation::math::V3;
use kairos_estimation::{A1Legs, LegKinematics};
use kairos_estimator::{ProcessConfig, run};
use kairos_ipc::{Bus, EstimatorStatus, IpcSettings, LinkStatus, LowState, RobotState};

fn standing_low_state(k: u64) -> LowState {
    let legs = A1Legs::default();
    let q_leg = [0.0, 0.9, -1.8];
    let mut ls = LowState::default();
    ls.header.stamp_ns = 1_000_000_000 + k * 1_000_000;
    ls.accel = [0.0, 0.0, 9.81];
    for j in 0..4 {
        let (_, jac) = legs.foot(j, q_leg);
        let tau = legs.gravity_torque(j, q_leg, V3::new(0.0, 0.0, -9.81))
            - jac.t() * V3::new(0.0, 0.0, 33.7);
        for i in 0..3 {
            ls.q[3 * j + i] = q_leg[i];
            ls.tau_est[3 * j + i] = tau[i];
        }
    }
    ls
}

#[test]
fn standing_robot_state_over_ipc() {
    let ipc = IpcSettings::unique_for_test("estimator");
    let mut cfg = ProcessConfig {
        ipc: ipc.clone(),
        ..Default::default()
    };
    cfg.urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/a1/a1.urdf").into();
    let n = 1500u64;
    let stop = AtomicBool::new(false);
    std::thread::scope(|s| {
        let worker = s.spawn(|| run(&cfg, &stop, Some(n)));
        let bus = Bus::new("e2e", &ipc).unwrap();
        let mut publ = bus.publisher::<LowState>().unwrap();
        let mut sub = bus.subscriber::<RobotState>().unwrap();
        // Wait for the estimator's subscriber before streaming.
        std::thread::sleep(Duration::from_millis(300));
        let legs = A1Legs::default();
        let foot_z = legs.foot(0, [0.0, 0.9, -1.8]).0[2];
        let mut last = None;
        for k in 0..n {
            let ls = standing_low_state(k);
            publ.publish(&ls, ls.header.stamp_ns).unwrap();
            let rs = sub
                .receive_newest_within(Duration::from_millis(500))
                .unwrap()
                .expect("no robot_state");
            assert_eq!(rs.source_stamp_ns, ls.header.stamp_ns);
            last = Some(rs);
        }
        let rs = last.unwrap();
        assert_eq!(rs.status, EstimatorStatus::Running as u8);
        assert_eq!(rs.contact_mask, 0b1111);
        assert!(
            (rs.q[2] - (0.02 - foot_z)).abs() < 1e-3,
            "height {}",
            rs.q[2]
        );
        assert!(rs.v[..6].iter().all(|v| v.abs() < 1e-3), "{:?}", &rs.v[..6]);
        assert!(rs.position_std.iter().all(|s| s.is_finite() && *s > 0.0));
        stop.store(true, Ordering::Relaxed);
        let stats = worker.join().unwrap().unwrap();
        assert_eq!(stats.samples, n);
    });
}

/// A state the bridge republishes with `LinkStatus::Lost` is not a measurement: no robot_state
/// answers it and the filter does not integrate it.
#[test]
fn lost_link_samples_are_skipped() {
    let ipc = IpcSettings::unique_for_test("estimator_lost");
    let mut cfg = ProcessConfig {
        ipc: ipc.clone(),
        ..Default::default()
    };
    cfg.urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/a1/a1.urdf").into();
    let n = 200u64;
    let stop = AtomicBool::new(false);
    std::thread::scope(|s| {
        // One more than will be integrated: the run must still be going when the Lost sample comes.
        let worker = s.spawn(|| run(&cfg, &stop, Some(n + 1)));
        let bus = Bus::new("e2e", &ipc).unwrap();
        let mut publ = bus.publisher::<LowState>().unwrap();
        let mut sub = bus.subscriber::<RobotState>().unwrap();
        std::thread::sleep(Duration::from_millis(300));
        for k in 0..n {
            let ls = standing_low_state(k);
            publ.publish(&ls, ls.header.stamp_ns).unwrap();
            sub.receive_newest_within(Duration::from_millis(500))
                .unwrap()
                .expect("no robot_state");
        }
        let mut lost = standing_low_state(n - 1);
        lost.link = LinkStatus::Lost as u8;
        publ.publish(&lost, lost.header.stamp_ns).unwrap();
        assert!(
            sub.receive_newest_within(Duration::from_millis(300))
                .unwrap()
                .is_none(),
            "a robot_state answered a Lost sample"
        );
        stop.store(true, Ordering::Relaxed);
        let stats = worker.join().unwrap().unwrap();
        assert_eq!(stats.samples, n);
        assert_eq!(stats.skipped_lost, 1);
    });
}

#[test]
fn shipped_config_loads_and_validates() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/estimator.toml");
    let cfg = ProcessConfig::load(std::path::Path::new(path)).unwrap();
    cfg.estimator.validate().unwrap();
    // The file documents the defaults: keep them in step.
    assert_eq!(cfg, ProcessConfig::default());
}
