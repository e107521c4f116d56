//! Latency from a LowState datagram arriving at the bridge to the LowCmd that answers it, through
//! the whole chain (bridge → estimator → kairosd → bridge, separate processes, iceoryx2), with
//! this test as the robot on 127.0.0.1 (lockstep: the next state is sent when the answer came).
//! Prints p50/p99/max; asserts every state is answered and the answers follow the daemon.

use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use kairos_a1_bridge::wire::{LOW_CMD_LEN, LOW_STATE_LEN, LowCmd, LowState};
use kairos_loopback::{bin, repo_root};

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn lowstate_to_lowcmd_latency_through_estimator_and_daemon() {
    latency_run(Controller::Stand);
}

/// The same with the standing MPC answering (its update time is part of the latency; release
/// binaries for a meaningful figure):
/// `cargo test --release -p kairos-loopback --test latency -- --ignored --nocapture`
#[test]
#[ignore = "MPC update time dominates; ~10 s in release"]
fn lowstate_to_lowcmd_latency_with_the_standing_mpc() {
    latency_run(Controller::Mpc);
}

#[derive(Clone, Copy, PartialEq)]
enum Controller {
    Stand,
    Mpc,
}

/// Idle (damping answers), then `kairos stand` and 2000 answered states under `controller`.
fn latency_run(controller: Controller) {
    let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
    robot
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let robot_addr = robot.local_addr().unwrap();
    let prefix = format!("lat{}_", std::process::id());
    let dir = std::env::temp_dir().join(format!("kairos-{prefix}"));
    std::fs::create_dir_all(&dir).unwrap();
    let root = repo_root();
    std::fs::write(
        dir.join("bridge.toml"),
        "mode = \"lockstep\"\n[lockstep]\ncommand_wait_ms = 1000.0\nmax_command_age_ms = 0.0\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("estimator.toml"),
        format!(
            "urdf = \"{}\"\n[estimator]\ndt = 0.002\n[ipc]\niox_prefix = \"{prefix}\"\n",
            root.join("configs/a1/a1.urdf").display()
        ),
    )
    .unwrap();
    let spawn = |name: &str, args: &[&str]| {
        Command::new(bin(name))
            .current_dir(&root)
            .args(args)
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap()
    };
    let bridge_cfg = dir.join("bridge.toml").display().to_string();
    let est_cfg = dir.join("estimator.toml").display().to_string();
    let robot_s = robot_addr.to_string();
    let mut daemon_args = vec![
        "--config",
        "configs/daemon.toml",
        "--mode",
        "lockstep",
        "--rate",
        "500",
        "--iox-prefix",
        &prefix,
        "--controller",
        match controller {
            Controller::Stand => "stand",
            Controller::Mpc => "mpc",
        },
    ];
    if controller == Controller::Mpc {
        // As the lockstep jump: the chain waits for the answer, the update may use both cores.
        daemon_args.extend(["--pool-threads", "2", "--fifo-priority", "80"]);
    }
    let mut procs = vec![
        spawn(
            "a1-bridge",
            &[
                "--config",
                &bridge_cfg,
                "--local",
                "127.0.0.1:0",
                "--robot",
                &robot_s,
                "--iox-prefix",
                &prefix,
            ],
        ),
        spawn("kairos-estimator", &["--config", &est_cfg]),
        spawn("kairosd", &daemon_args),
    ];
    // The bridge's hello tells us its address.
    let mut buf = [0u8; 2048];
    let (_, bridge) = robot.recv_from(&mut buf).expect("bridge hello");
    let client = |args: &[&str]| {
        Command::new(bin("kairos"))
            .args(["--iox-prefix", &prefix])
            .args(args)
            .output()
            .unwrap()
    };

    let mut st = LowState::default();
    let stand = [0.0f32, 0.67, -1.3];
    for (k, m) in st.motors.iter_mut().take(12).enumerate() {
        m.mode = 0x0A;
        m.q = stand[k % 3];
    }
    st.imu.quaternion = [1.0, 0.0, 0.0, 0.0];
    st.imu.accelerometer = [0.0, 0.0, 9.81];
    st.foot_force = [33; 4];
    let mut out = [0u8; LOW_STATE_LEN];
    let mut tick: u32 = 0;
    let mut exchange = |st: &mut LowState| -> (f64, LowCmd) {
        tick += 2000;
        st.tick = tick;
        st.encode(&mut out);
        let t0 = Instant::now();
        robot.send_to(&out, bridge).unwrap();
        loop {
            let (n, src) = robot.recv_from(&mut buf).expect("LowCmd answer");
            if src == bridge && n == LOW_CMD_LEN {
                let us = t0.elapsed().as_secs_f64() * 1e6;
                return (us, LowCmd::decode(&buf[..n]).unwrap());
            }
        }
    };

    type Ex<'a> = dyn FnMut(&mut LowState) -> (f64, LowCmd) + 'a;
    let run = |ex: &mut Ex, label: &str, n: usize, st: &mut LowState| -> (Vec<f64>, LowCmd) {
        let mut lat = Vec::with_capacity(n);
        let mut last = None;
        for _ in 0..n {
            let (us, cmd) = ex(st);
            lat.push(us);
            last = Some(cmd);
        }
        let (p50, p99, max) = (
            quantile(&mut lat, 0.5),
            quantile(&mut lat, 0.99),
            quantile(&mut lat, 1.0),
        );
        eprintln!(
            "latency LowState -> LowCmd ({label}, {n} states): p50 {p50:.0} us, p99 {p99:.0} us, max {max:.0} us"
        );
        (lat, last.unwrap())
    };
    // Until the daemon answers status, states are answered after the bridge's wait.
    let t0 = Instant::now();
    while !client(&["status"]).status.success() {
        exchange(&mut st);
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "kairosd never answered"
        );
    }
    let (_, idle) = run(&mut exchange, "daemon idle, damping", 500, &mut st);
    assert!(
        idle.motors[..12].iter().all(|m| m.kp == 0.0),
        "idle: damping"
    );
    let o = client(&["stand"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    match controller {
        Controller::Stand => {
            let (_, standing) = run(&mut exchange, "stand controller", 2000, &mut st);
            assert!(
                standing.motors[..12]
                    .iter()
                    .all(|m| (m.kp - 60.0).abs() < 0.1),
                "answers carry the stand controller's gains"
            );
        }
        Controller::Mpc => {
            // The stand ramp (1 s of robot time), then the hand-over to the MPC.
            let t0 = Instant::now();
            while !String::from_utf8_lossy(&client(&["status"]).stdout).contains("standing MPC") {
                exchange(&mut st);
                assert!(t0.elapsed() < Duration::from_secs(120), "no standing MPC");
            }
            let (_, standing) = run(&mut exchange, "standing MPC", 2000, &mut st);
            let status = String::from_utf8_lossy(&client(&["status"]).stdout).into_owned();
            assert!(
                status.contains("mode Standing") && status.contains("failsafe None"),
                "the MPC answered throughout: {status}"
            );
            // mpc_gains = "none": pure feed-forward torque, no position gains.
            assert!(
                standing.motors[..12].iter().all(|m| m.kp == 0.0)
                    && standing.motors[..12].iter().any(|m| m.tau != 0.0),
                "answers carry the MPC's feed-forward torques"
            );
            eprintln!("{status}");
        }
    }
    for p in procs.iter_mut().rev() {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(p.id() as i32, libc::SIGTERM) };
    }
    for mut p in procs {
        let _ = p.wait();
    }
    let s = kairos_ipc::IpcSettings {
        iox_prefix: prefix,
        ..Default::default()
    };
    let _ = kairos_ipc::cleanup_dead_nodes(&s);
    kairos_ipc::remove_prefix_leftovers(&s);
    let _ = std::fs::remove_dir_all(&dir);
}
