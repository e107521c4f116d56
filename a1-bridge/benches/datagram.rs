//! Bridge processing time per datagram: source check + CRC + decode + model reorder, then
//! safety layer + encode + CRC of the answer.

use std::hint::black_box;
use std::net::SocketAddr;

use criterion::{Criterion, criterion_group, criterion_main};
use kairos_a1_bridge::crc::packet_crc;
use kairos_a1_bridge::link::{BridgeCore, ModelLowState};
use kairos_a1_bridge::order::NUM_JOINTS;
use kairos_a1_bridge::safety::{JointTargets, SafetyLayer, SafetySettings, TimedCommand};
use kairos_a1_bridge::wire::*;

fn state_bytes() -> [u8; LOW_STATE_LEN] {
    let mut s = LowState::default();
    s.imu.quaternion = [1.0, 0.0, 0.0, 0.0];
    for (k, m) in s.motors[..12].iter_mut().enumerate() {
        m.q = [0.0, 0.67, -1.3][k % 3];
        m.dq = 0.1;
        m.tau_est = 2.0;
    }
    let mut b = [0u8; LOW_STATE_LEN];
    s.encode(&mut b);
    b
}

fn command() -> TimedCommand {
    let mut t = JointTargets::default();
    for j in 0..NUM_JOINTS {
        t.q[j] = [0.0, 0.67, -1.3][j % 3];
        t.tau[j] = 1.5;
        t.kp[j] = 60.0;
        t.kd[j] = 5.0;
    }
    TimedCommand {
        seq: 1,
        stamp_ns: 1_000_000,
        targets: t,
    }
}

fn bench(c: &mut Criterion) {
    let robot: SocketAddr = "192.168.123.10:8007".parse().unwrap();
    let state = state_bytes();
    let cmd = command();
    let mut core = BridgeCore::new(robot, SafetyLayer::new(SafetySettings::default()).unwrap());
    let mut out = [0u8; LOW_CMD_LEN];

    c.bench_function("datagram_full (decode+reorder+safety+encode)", |b| {
        b.iter(|| {
            let s = core.on_datagram(robot, black_box(&state)).unwrap();
            let m = ModelLowState::from_wire(s);
            black_box(&m);
            core.make_command(1_500_000, Some(black_box(&cmd)), &mut out);
            black_box(&out);
        })
    });
    c.bench_function("lowstate_decode", |b| {
        b.iter(|| LowState::decode(black_box(&state)).unwrap())
    });
    let decoded = LowState::decode(&state).unwrap();
    c.bench_function("model_reorder", |b| {
        b.iter(|| ModelLowState::from_wire(black_box(&decoded)))
    });
    let mut safety = SafetyLayer::new(SafetySettings::default()).unwrap();
    let mut low = LowCmd::default();
    c.bench_function("safety_apply", |b| {
        b.iter(|| safety.apply(1_500_000, Some(black_box(&cmd)), Some(&decoded), &mut low))
    });
    c.bench_function("lowcmd_encode", |b| {
        b.iter(|| black_box(&low).encode(&mut out))
    });
    c.bench_function("crc_lowstate", |b| b.iter(|| packet_crc(black_box(&state))));
}

criterion_group!(benches, bench);
criterion_main!(benches);
