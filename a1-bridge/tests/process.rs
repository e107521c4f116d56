//! The `a1-bridge` binary against a scripted robot on 127.0.0.1 and a test publisher of joint
//! commands over iceoryx2: state flows out, commands flow in (clamped), a SIGKILLed bridge
//! restarts cleanly, SIGTERM ends with damping stop frames and no stale resources.

#![allow(clippy::field_reassign_with_default)] // fixtures read best field by field

use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use kairos_a1_bridge::wire::{LOW_STATE_LEN, LowCmd, LowState};
use kairos_ipc::{
    Bus, CommandMode, IpcSettings, JointCommand, LowState as IpcLowState, count_nodes,
    remove_prefix_leftovers,
};
use kairos_rt::monotonic_ns;

fn spawn_bridge(robot: SocketAddr, ipc: &IpcSettings) -> Child {
    Command::new(env!("CARGO_BIN_EXE_a1-bridge"))
        .args(["--mode", "realtime", "--local", "127.0.0.1:0"])
        .arg("--robot")
        .arg(robot.to_string())
        .arg("--iox-prefix")
        .arg(&ipc.iox_prefix)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn a1-bridge")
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
    let mut c = JointCommand::default();
    for j in 0..12 {
        c.q_des[j] = [0.0, 0.67, -1.3][j % 3];
        c.kp[j] = 60.0;
        c.kd[j] = 5.0;
    }
    c.tau_ff[0] = 500.0; // FL hip, far beyond the limit: must arrive clamped to 33.5
    c.mode = CommandMode::Position as u8;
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
    let t0 = Instant::now();
    let mut tick = 0u32;
    while t0.elapsed() < dur {
        if let Ok((n, src)) = robot.recv_from(&mut buf) {
            let cmd = LowCmd::decode(&buf[..n]).expect("bridge sent a bad LowCmd");
            on_cmd(&cmd);
            n_cmd += 1;
            peer = Some(src);
            tick += 2000;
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
    let ipc = IpcSettings::unique_for_test("bridgeproc");
    let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
    robot
        .set_read_timeout(Some(Duration::from_millis(20)))
        .unwrap();
    let robot_addr = robot.local_addr().unwrap();

    let bus = Bus::new("bridge-test", &ipc).unwrap();
    let mut states = bus.subscriber::<IpcLowState>().unwrap();
    let mut commands = bus.publisher::<JointCommand>().unwrap();

    for round in 0..2 {
        let mut child = spawn_bridge(robot_addr, &ipc);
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
            child.kill().unwrap();
            child.wait().unwrap();
            let c = count_nodes(&ipc).unwrap();
            assert_eq!(c.dead, 1, "{c:?}");
        } else {
            // The restarted bridge removed its killed predecessor's node at start-up.
            assert_eq!(count_nodes(&ipc).unwrap().dead, 0);
            // SIGTERM: stop frames, exit 0, node removed.
            unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
            let mut last = None;
            serve(&robot, Duration::from_millis(300), |c| last = Some(*c));
            let status = child.wait().unwrap();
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
    drop(states);
    drop(commands);
    drop(bus);
    remove_prefix_leftovers(&ipc);
}
