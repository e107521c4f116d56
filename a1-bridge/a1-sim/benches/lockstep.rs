//! Per-sample cost of a1-sim in lockstep: decode a LowCmd, advance one control period (2 physics
//! steps at 500 Hz), encode the LowState, over real UDP on loopback and without transport.

use std::net::UdpSocket;
use std::sync::atomic::AtomicBool;

use criterion::{Criterion, criterion_group, criterion_main};
use kairos_a1_bridge::order::joints_model_to_sdk;
use kairos_a1_bridge::wire::{LOW_CMD_LEN, LOW_STATE_LEN, LowCmd, MODE_SERVO};
use kairos_a1_sim::{SimConfig, SimRobot, TruthOut, run_lockstep};
use kairos_sim::STAND_JOINTS;
use std::hint::black_box;

fn stand_cmd() -> [u8; LOW_CMD_LEN] {
    let mut cmd = LowCmd::default();
    let q = joints_model_to_sdk(&STAND_JOINTS);
    for (s, m) in cmd.motors.iter_mut().take(12).enumerate() {
        (m.mode, m.q, m.dq, m.kp, m.kd, m.tau) = (MODE_SERVO, q[s] as f32, 0.0, 60.0, 2.0, 0.0);
    }
    let mut out = [0u8; LOW_CMD_LEN];
    cmd.encode(&mut out);
    out
}

fn bench(c: &mut Criterion) {
    let cfg = SimConfig::default();
    let cmd = stand_cmd();
    let mut robot = SimRobot::new(&cfg).unwrap();
    let mut out = [0u8; LOW_STATE_LEN];
    c.bench_function("a1_sim/lockstep_sample/core", |b| {
        b.iter(|| {
            robot.accept(black_box(&cmd)).unwrap();
            robot.advance();
            robot.encode_state(&mut out);
            black_box(&out);
        })
    });

    // Round trip through the real loop on 127.0.0.1 (sim in a thread, client here).
    let server = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = server.local_addr().unwrap();
    static STOP: AtomicBool = AtomicBool::new(false);
    let handle = std::thread::spawn(move || {
        let mut robot = SimRobot::new(&SimConfig::default()).unwrap();
        run_lockstep(&mut robot, &server, &mut TruthOut::none(), &STOP, 0.0).unwrap()
    });
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client.connect(addr).unwrap();
    let mut buf = [0u8; 2048];
    c.bench_function("a1_sim/lockstep_sample/udp_round_trip", |b| {
        b.iter(|| {
            client.send(&cmd).unwrap();
            black_box(client.recv(&mut buf).unwrap());
        })
    });
    STOP.store(true, std::sync::atomic::Ordering::Relaxed);
    handle.join().unwrap();
}

criterion_group!(benches, bench);
criterion_main!(benches);
