//! Bridge ↔ a1-sim over real UDP on 127.0.0.1, lockstep, with this test as the daemon: it
//! reads `low_state` over iceoryx2 and publishes a stand-pose `joint_command` answering each
//! state. The simulated robot must stand for 2 s.
//!
//! Needs the a1-sim binary (MuJoCo): `cargo build -p kairos-a1-sim` into the same target dir,
//! or `A1_SIM_BIN=/path/to/a1-sim`. Then `cargo test -p kairos-a1-bridge -- --ignored`.

use std::path::Path;
use std::time::{Duration, Instant};

use kairos_ipc::{Bus, JointCommand, LowState, count_nodes};
use kairos_testing::ipc::{IpcTestPrefix, hold_command};
use kairos_testing::loopback::{
    A1_WEIGHT as WEIGHT, BridgeOptions, STAND_LEG as STAND, SimOptions, a1_sim_bin, spawn_a1_sim,
    spawn_bridge,
};

#[test]
#[ignore = "needs the a1-sim binary (MuJoCo); see the module docs"]
fn sim_stands_two_seconds_through_the_bridge() {
    let ipc = IpcTestPrefix::new("simloop");
    let bridge_bin = Path::new(env!("CARGO_BIN_EXE_a1-bridge"));
    let mut sim = spawn_a1_sim(
        &a1_sim_bin(bridge_bin),
        &SimOptions {
            duration_s: Some(2.0),
            ..Default::default()
        },
    );
    let bus = Bus::new("daemon-test", &ipc).unwrap();
    let mut states = bus.subscriber::<LowState>().unwrap();
    let mut commands = bus.publisher::<JointCommand>().unwrap();
    // True lockstep: each state is answered by the command computed from it.
    let mut bridge = spawn_bridge(
        bridge_bin,
        &BridgeOptions::new(sim.addr, ipc.iox_prefix()).lockstep(1000.0),
    );

    let mut cmd = hold_command(STAND, 60.0, 2.0);
    let mut last: Option<LowState> = None;
    let mut n = 0;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(120) {
        let Some(s) = states
            .receive_newest_within(Duration::from_millis(500))
            .unwrap()
        else {
            if sim.child.try_wait().is_some() {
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
    let status = sim.child.wait_within(Duration::from_secs(30));
    assert!(status.success(), "a1-sim: {status}");
    bridge.child.sigterm();
    assert!(bridge.child.wait_within(Duration::from_secs(10)).success());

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
}
