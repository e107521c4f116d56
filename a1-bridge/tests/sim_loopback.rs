//! Bridge ↔ a1-sim over real UDP on 127.0.0.1, lockstep, with this test as the daemon: it
//! reads `low_state` over iceoryx2 and publishes a stand-pose `joint_command` answering each
//! state. The simulated robot must stand for 2 s.
//!
//! Needs the a1-sim binary (MuJoCo): `cargo build -p kairos-a1-sim` into the same target dir,
//! or `A1_SIM_BIN=/path/to/a1-sim`. Then `cargo test -p kairos-a1-bridge -- --ignored`.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use kairos_ipc::{
    Bus, CommandMode, IpcSettings, JointCommand, LowState, count_nodes, remove_prefix_leftovers,
};

const STAND: [f64; 3] = [0.0, 0.67, -1.3];
const WEIGHT: f64 = 13.741 * 9.81;

fn sim_bin() -> PathBuf {
    if let Ok(p) = std::env::var("A1_SIM_BIN") {
        return p.into();
    }
    let bridge = PathBuf::from(env!("CARGO_BIN_EXE_a1-bridge"));
    bridge.with_file_name("a1-sim")
}

#[test]
#[ignore = "needs the a1-sim binary (MuJoCo); see the module docs"]
fn sim_stands_two_seconds_through_the_bridge() {
    let sim_path = sim_bin();
    assert!(
        sim_path.exists(),
        "{} missing: cargo build -p kairos-a1-sim",
        sim_path.display()
    );
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let mut sim = Command::new(&sim_path)
        .current_dir(root)
        .args([
            "--bind",
            "127.0.0.1:0",
            "--mode",
            "lockstep",
            "--rate",
            "500",
        ])
        .args(["--duration", "2.0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn a1-sim");
    let mut line = String::new();
    BufReader::new(sim.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let sim_addr: SocketAddr = line
        .split_whitespace()
        .nth(3)
        .expect("address in banner")
        .parse()
        .unwrap();

    let ipc = IpcSettings::unique_for_test("simloop");
    let bus = Bus::new("daemon-test", &ipc).unwrap();
    let mut states = bus.subscriber::<LowState>().unwrap();
    let mut commands = bus.publisher::<JointCommand>().unwrap();

    // True lockstep: each state is answered by the command computed from it.
    let cfg = std::env::temp_dir().join(format!("bridge-{}.toml", std::process::id()));
    std::fs::write(
        &cfg,
        "mode = \"lockstep\"\n[lockstep]\ncommand_wait_ms = 1000.0\nmax_command_age_ms = 0.0\n",
    )
    .unwrap();
    let mut bridge = Command::new(env!("CARGO_BIN_EXE_a1-bridge"))
        .arg("--config")
        .arg(&cfg)
        .args(["--local", "127.0.0.1:0", "--robot", &sim_addr.to_string()])
        .args(["--iox-prefix", &ipc.iox_prefix])
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn a1-bridge");

    let mut cmd = JointCommand::default();
    for j in 0..12 {
        cmd.q_des[j] = STAND[j % 3];
        cmd.kp[j] = 60.0;
        cmd.kd[j] = 2.0;
    }
    cmd.mode = CommandMode::Position as u8;
    let mut last: Option<LowState> = None;
    let mut n = 0;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(120) {
        let Some(s) = states
            .receive_newest_within(Duration::from_millis(500))
            .unwrap()
        else {
            if sim.try_wait().unwrap().is_some() {
                break;
            }
            continue;
        };
        cmd.source_stamp_ns = s.header.stamp_ns;
        cmd.source_seq = s.header.seq;
        commands.publish(&cmd, s.header.stamp_ns).unwrap();
        n += 1;
        last = Some(s);
    }
    let status = sim.wait().unwrap();
    assert!(status.success(), "a1-sim: {status}");
    unsafe { libc::kill(bridge.id() as i32, libc::SIGTERM) };
    assert!(bridge.wait().unwrap().success());
    let _ = std::fs::remove_file(&cfg);

    let s = last.expect("no low_state arrived");
    assert!(n >= 990, "{n} states");
    assert!(s.tick >= 1_990_000, "tick {}", s.tick);
    for j in 0..12 {
        assert!((s.q[j] - STAND[j % 3]).abs() < 0.1, "joint {j}: {}", s.q[j]);
    }
    let fz: Vec<f64> = s.foot_force_raw.iter().map(|&f| f as f64).collect();
    assert!(fz.iter().all(|&f| f > 0.15 * WEIGHT), "foot forces {fz:?}");
    assert!(
        (fz.iter().sum::<f64>() - WEIGHT).abs() < 0.2 * WEIGHT,
        "{fz:?}"
    );
    assert_eq!(s.crc_errors, 0);
    drop((states, commands, bus));
    assert_eq!(count_nodes(&ipc).unwrap().dead, 0);
    remove_prefix_leftovers(&ipc);
}
