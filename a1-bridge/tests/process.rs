//! The `a1-bridge` binary against a scripted robot on 127.0.0.1 and a test publisher of joint
//! commands over iceoryx2: state flows out, commands flow in (clamped), a SIGKILLed bridge
//! restarts cleanly, SIGTERM ends with damping stop frames and no stale resources.

#![allow(clippy::field_reassign_with_default)] // fixtures read best field by field

use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use kairos_a1_bridge::wire::{LOW_STATE_LEN, LowCmd, LowState};
use kairos_ipc::{Bus, JointCommand, LinkStatus, LowState as IpcLowState, count_nodes};
use kairos_rt::monotonic_ns;
use kairos_testing::ipc::{IpcTestPrefix, hold_command};
use kairos_testing::loopback::{BridgeOptions, BridgeProcess, STAND_LEG, spawn_bridge};
use kairos_testing::process::ChildGuard;

fn bridge(robot: SocketAddr, ipc: &IpcTestPrefix, extra: &[&str]) -> ChildGuard {
    let mut o = BridgeOptions::new(robot, ipc.iox_prefix());
    o.mode = Some("realtime");
    o.extra = extra.iter().map(|s| s.to_string()).collect();
    let BridgeProcess { child, .. } = spawn_bridge(Path::new(env!("CARGO_BIN_EXE_a1-bridge")), &o);
    child
}

fn state_bytes(tick: u32) -> [u8; LOW_STATE_LEN] {
    let mut s = LowState::default();
    s.tick = tick;
    s.imu.quaternion = [1.0, 0.0, 0.0, 0.0];
    for (k, m) in s.motors[..12].iter_mut().enumerate() {
        m.q = [0.0, 0.67, -1.3][k % 3];
    }
    s.motors[9].q = 0.1; // RL hip = model joint 6
    let mut b = [0u8; LOW_STATE_LEN];
    s.encode(&mut b);
    b
}

fn stand_command() -> JointCommand {
    let mut c = hold_command(STAND_LEG, 60.0, 5.0);
    c.tau_ff[0] = 500.0; // FL hip, far beyond the limit: must arrive clamped to 33.5
    c
}

/// Robot side: answer each LowCmd with a LowState for `dur`; returns (commands, live ones,
/// bridge address).
fn serve(
    robot: &UdpSocket,
    dur: Duration,
    mut on_cmd: impl FnMut(&LowCmd),
) -> (usize, Option<SocketAddr>) {
    let mut buf = [0u8; 2048];
    let mut n_cmd = 0;
    let mut peer = None;
    // Robot time runs on across calls (and restarts of the bridge).
    static TICK: AtomicU32 = AtomicU32::new(0);
    let t0 = Instant::now();
    while t0.elapsed() < dur {
        if let Ok((n, src)) = robot.recv_from(&mut buf) {
            let cmd = LowCmd::decode(&buf[..n]).expect("bridge sent a bad LowCmd");
            on_cmd(&cmd);
            n_cmd += 1;
            peer = Some(src);
            let tick = TICK.fetch_add(2000, Ordering::Relaxed) + 2000;
            robot.send_to(&state_bytes(tick), src).unwrap();
        }
    }
    (n_cmd, peer)
}

fn is_damping(c: &LowCmd) -> bool {
    c.motors[..12]
        .iter()
        .all(|m| m.kp == 0.0 && m.tau == 0.0 && m.kd > 0.0)
}

#[test]
fn bridge_process_flows_restarts_after_kill_and_stops_cleanly() {
    let ipc = IpcTestPrefix::new("bridgeproc");
    let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
    robot
        .set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let robot_addr = robot.local_addr().unwrap();

    let bus = Bus::new("bridge-test", &ipc).unwrap();
    let mut states = bus.subscriber::<IpcLowState>().unwrap();
    let mut commands = bus.publisher::<JointCommand>().unwrap();

    for round in 0..2 {
        let mut child = bridge(robot_addr, &ipc, &[]);
        // Until a command is published: damping only.
        let (n, peer) = serve(&robot, Duration::from_millis(400), |c| {
            assert!(
                is_damping(c),
                "round {round}: live command before any was published"
            )
        });
        assert!(n > 10, "round {round}: bridge sent {n} commands");
        assert!(peer.is_some());
        // Publish the stand command, stamped now, while serving.
        let mut live = 0;
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_millis(500) {
            commands.publish(&stand_command(), monotonic_ns()).unwrap();
            serve(&robot, Duration::from_millis(5), |c| {
                if !is_damping(c) {
                    live += 1;
                    // FL (model joints 0..3) is SDK motors 3..6.
                    assert_eq!(c.motors[4].q, 0.67);
                    assert_eq!(c.motors[0].tau, 0.0);
                    assert!(
                        c.motors[3].tau <= 33.5 && c.motors[3].tau > 33.4,
                        "{:?}",
                        c.motors[3]
                    );
                }
            });
        }
        assert!(live > 10, "round {round}: {live} live commands");
        // State flows through iceoryx2, in model order.
        let s = states
            .receive_newest_within(Duration::from_secs(1))
            .unwrap()
            .expect("low_state sample");
        assert_eq!(s.q[6] as f32, 0.1);
        assert_eq!(s.q[1] as f32, 0.67);
        assert!(s.datagrams_rx > 0 && s.commands_tx > 0);
        assert!(s.tick > 0);

        if round == 0 {
            // SIGKILL mid-run: the node is left dead; the next start must clean it up.
            child.kill();
            let c = count_nodes(&ipc).unwrap();
            assert_eq!(c.dead, 1, "{c:?}");
        } else {
            // The restarted bridge removed its killed predecessor's node at start-up.
            assert_eq!(count_nodes(&ipc).unwrap().dead, 0);
            // SIGTERM: stop frames, exit 0, node removed.
            child.sigterm();
            let mut last = None;
            serve(&robot, Duration::from_millis(300), |c| last = Some(*c));
            let status = child.wait_within(Duration::from_secs(10));
            assert!(status.success(), "{status}");
            assert!(is_damping(&last.expect("stop frames")));
            let c = count_nodes(&ipc).unwrap();
            assert_eq!((c.alive, c.dead), (1, 0), "{c:?}");
        }
        if round == 0 {
            // While the bridge is down nothing is sent; round 1 restarts it on the same prefix.
            let (n, _) = serve(&robot, Duration::from_millis(100), |_| {});
            assert_eq!(n, 0);
        }
    }
    let c = count_nodes(&ipc).unwrap();
    assert_eq!(c.dead, 0, "stale node after restart: {c:?}");
    drop((states, commands, bus));
    assert!(ipc.remove_files() > 0);
    assert_eq!(ipc.files(), Vec::<std::path::PathBuf>::new());
}

#[test]
fn low_state_reports_link_lost_when_the_robot_falls_silent_and_up_again() {
    let ipc = IpcTestPrefix::new("bridgelink");
    let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
    robot
        .set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let bus = Bus::new("link-test", &ipc).unwrap();
    let mut states = bus.subscriber::<IpcLowState>().unwrap();
    let mut child = bridge(
        robot.local_addr().unwrap(),
        &ipc,
        &["--link-timeout-ms", "50"],
    );
    let (n, _) = serve(&robot, Duration::from_millis(400), |_| {});
    assert!(n > 10);
    // Right away, before the 50 ms link timeout.
    let up = states
        .receive_newest()
        .unwrap()
        .expect("low_state while the robot answers");
    assert_eq!(LinkStatus::from_u8(up.link), Some(LinkStatus::Up));
    // Silent robot: the bridge keeps sending; the newest low_state says Lost and repeats the
    // last state with its old stamp.
    std::thread::sleep(Duration::from_millis(200));
    let mut lost = Vec::new();
    while let Some(s) = states.receive().unwrap() {
        lost.push(s);
    }
    assert!(!lost.is_empty(), "no sample after the robot fell silent");
    let l = lost.last().unwrap();
    assert_eq!(LinkStatus::from_u8(l.link), Some(LinkStatus::Lost));
    // (A last Up sample may have been in flight when `up` was read.)
    let n_lost = lost
        .iter()
        .filter(|s| s.link == LinkStatus::Lost as u8)
        .count();
    assert_eq!(n_lost, 1, "one Lost sample while silent");
    assert!(lost.len() <= 2, "{} samples while silent", lost.len());
    let before = if lost.len() == 2 { lost[0] } else { up };
    assert_eq!(LinkStatus::from_u8(before.link), Some(LinkStatus::Up));
    assert_eq!(
        (l.tick, l.header.stamp_ns),
        (before.tick, before.header.stamp_ns)
    );
    assert_eq!(l.header.seq, before.header.seq + 1);
    assert_eq!(l.q, before.q);
    // Back: Up again.
    serve(&robot, Duration::from_millis(300), |_| {});
    let back = states
        .receive_newest()
        .unwrap()
        .expect("low_state after the robot is back");
    assert_eq!(LinkStatus::from_u8(back.link), Some(LinkStatus::Up));
    assert!(back.tick > l.tick);
    child.sigterm();
    assert!(child.wait_within(Duration::from_secs(10)).success());
    drop((states, bus));
}
