//! Cost study, not a timed test:
//! `cargo test -p kairos-a1-sim --release --test cost -- --ignored --nocapture`.

use kairos_a1_bridge::order::joints_model_to_sdk;
use kairos_a1_bridge::wire::{LOW_CMD_LEN, LOW_STATE_LEN, LowCmd, MODE_SERVO};
use kairos_a1_sim::{SimConfig, SimRobot};
use kairos_sim::STAND_JOINTS;

fn thread_cpu_ns() -> u64 {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").expect("schedstat");
    s.split_whitespace().next().unwrap().parse().unwrap()
}

#[test]
#[ignore]
fn cpu_time_per_lockstep_sample() {
    let mut cmd = LowCmd::default();
    let q = joints_model_to_sdk(&STAND_JOINTS);
    for (s, m) in cmd.motors.iter_mut().take(12).enumerate() {
        (m.mode, m.q, m.dq, m.kp, m.kd, m.tau) = (MODE_SERVO, q[s] as f32, 0.0, 60.0, 2.0, 0.0);
    }
    let mut raw = [0u8; LOW_CMD_LEN];
    cmd.encode(&mut raw);
    let mut robot = SimRobot::new(&SimConfig::default()).unwrap();
    let mut out = [0u8; LOW_STATE_LEN];
    for _ in 0..5 {
        let (c0, w0) = (thread_cpu_ns(), std::time::Instant::now());
        for _ in 0..5000 {
            robot.accept(&raw).unwrap();
            robot.advance();
            robot.encode_state(&mut out);
        }
        let n = 5000.0;
        eprintln!(
            "decode + 2 physics steps + encode: {:.1} µs CPU, {:.1} µs wall per sample",
            1e-3 * (thread_cpu_ns() - c0) as f64 / n,
            1e6 * w0.elapsed().as_secs_f64() / n
        );
    }
}
