//! The a1-sim binary over real UDP on 127.0.0.1, lockstep: a client holding the stand pose keeps
//! the robot standing for 2 s; bad datagrams are dropped without advancing time; runs are
//! byte-identical.

use std::io::Read;
use std::net::UdpSocket;
use std::path::Path;
use std::time::{Duration, Instant};

use kairos_a1_bridge::order::joints_model_to_sdk;
use kairos_a1_bridge::wire::{LOW_CMD_LEN, LOW_STATE_LEN, LowCmd, LowState, MODE_SERVO};
use kairos_a1_sim::TruthSample;
use kairos_sim::STAND_JOINTS;
use kairos_testing::loopback::{A1_WEIGHT as WEIGHT, SimOptions, SimProcess, spawn_a1_sim};

const PERIODS: usize = 1000; // 2 s at 500 Hz

fn sim(opt: SimOptions) -> SimProcess {
    spawn_a1_sim(Path::new(env!("CARGO_BIN_EXE_a1-sim")), &opt)
}

fn stand_cmd() -> [u8; LOW_CMD_LEN] {
    let mut cmd = LowCmd::default();
    let q = joints_model_to_sdk(&STAND_JOINTS);
    for s in 0..12 {
        let m = &mut cmd.motors[s];
        m.mode = MODE_SERVO;
        m.q = q[s] as f32;
        m.dq = 0.0;
        m.kp = 60.0;
        m.kd = 2.0;
        m.tau = 0.0;
    }
    let mut out = [0u8; LOW_CMD_LEN];
    cmd.encode(&mut out);
    out
}

struct Run {
    states: Vec<[u8; LOW_STATE_LEN]>,
    truth: Vec<TruthSample>,
}

fn run(inject_garbage: bool) -> Run {
    let truth_sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    truth_sock
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let SimProcess { mut child, addr } = sim(SimOptions {
        duration_s: Some(2.0),
        truth_udp: Some(truth_sock.local_addr().unwrap()),
        ..Default::default()
    });

    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client.connect(addr).unwrap(); // like the SDK: only datagrams from the robot port get through
    let cmd = stand_cmd();
    let mut buf = [0u8; 2048];
    if inject_garbage {
        client
            .set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        let mut bad_crc = cmd;
        bad_crc[100] ^= 0x01;
        let mut bad_level = cmd;
        bad_level[0] = 0x00; // (CRC now wrong too; length and CRC are checked first)
        for bad in [&cmd[..600], &bad_crc[..], &bad_level[..], &[0u8; 700][..]] {
            client.send(bad).unwrap();
            assert!(client.recv(&mut buf).is_err(), "a bad datagram got a reply");
        }
    }
    client
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut states = Vec::with_capacity(PERIODS + 1);
    let mut truth = Vec::with_capacity(PERIODS + 1);
    for _ in 0..=PERIODS {
        client.send(&cmd).unwrap();
        let n = client.recv(&mut buf).expect("LowState reply");
        assert_eq!(n, LOW_STATE_LEN);
        states.push(buf[..n].try_into().unwrap());
        let n = truth_sock.recv(&mut buf).expect("truth datagram");
        truth.push(TruthSample::decode(&buf[..n]).expect("truth sample"));
    }
    let status = child.wait_within(Duration::from_secs(30));
    assert!(status.success(), "a1-sim exited with {status}");
    Run { states, truth }
}

#[test]
fn stands_two_seconds_over_udp_lockstep() {
    let garbage = std::thread::spawn(|| run(true));
    let clean = run(false);
    let garbage = garbage.join().unwrap();

    for (k, raw) in clean.states.iter().enumerate() {
        let s = LowState::decode(raw).expect("valid LowState");
        assert_eq!(s.tick as usize, 2000 * k, "tick of state {k}");
    }
    let last = LowState::decode(clean.states.last().unwrap()).unwrap();
    let fz: Vec<f64> = last.foot_force.iter().map(|&f| f as f64).collect();
    assert!(fz.iter().all(|&f| f > 0.15 * WEIGHT), "foot forces {fz:?}");
    assert!(
        (fz.iter().sum::<f64>() - WEIGHT).abs() < 3.0,
        "sum Fz {fz:?}"
    );
    let a = last.imu.accelerometer;
    assert!((a[2] as f64 - 9.81).abs() < 0.05, "accel {a:?}");
    assert!(
        last.imu.quaternion[0] > 0.9999,
        "quat {:?}",
        last.imu.quaternion
    );
    let q_sdk = joints_model_to_sdk(&STAND_JOINTS);
    for s in 0..12 {
        assert!(
            (last.motors[s].q as f64 - q_sdk[s]).abs() < 0.15,
            "motor {s} at {}",
            last.motors[s].q
        );
        assert_eq!(last.motors[s].mode, MODE_SERVO);
    }

    let (first, end) = (&clean.truth[0], clean.truth.last().unwrap());
    assert!((end.t - 2.0).abs() < 1e-9, "t = {}", end.t);
    let z_half = clean.truth[PERIODS / 4].q[2];
    assert!((0.23..0.28).contains(&end.q[2]), "base height {}", end.q[2]);
    assert!(
        (end.q[2] - z_half).abs() < 1e-3,
        "still moving: {z_half} -> {}",
        end.q[2]
    );
    let drift = (end.q[0] - first.q[0]).hypot(end.q[1] - first.q[1]);
    let late =
        (end.q[0] - clean.truth[PERIODS / 4].q[0]).hypot(end.q[1] - clean.truth[PERIODS / 4].q[1]);
    eprintln!(
        "base z {:.4}, horizontal drift {drift:.2e} m (after 0.5 s {late:.2e} m)",
        end.q[2]
    );
    assert!(
        drift < 0.02 && late < 1e-3,
        "base drifted {drift} m, {late} m after 0.5 s"
    );
    for t in &clean.truth {
        let (x, y) = (t.q[3], t.q[4]);
        let tilt = (1.0 - 2.0 * (x * x + y * y)).acos().to_degrees();
        assert!(tilt < 2.0, "tilt {tilt} deg at t = {}", t.t);
    }

    // Lockstep is deterministic, and dropped datagrams did not advance time.
    assert_eq!(clean.states, garbage.states);
    assert_eq!(clean.truth, garbage.truth);
}

#[test]
fn realtime_mode_streams_states_to_the_last_client() {
    let SimProcess { mut child, addr } = sim(SimOptions {
        mode: "realtime",
        duration_s: Some(0.5),
        ..Default::default()
    });
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client.connect(addr).unwrap();
    // Nothing is sent before the first valid command.
    client
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let mut buf = [0u8; 2048];
    assert!(client.recv(&mut buf).is_err(), "state before any command");
    let cmd = stand_cmd();
    client.send(&cmd).unwrap();
    client
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    let mut ticks = Vec::new();
    // Keep commanding (one command per received state) until the simulator stops sending.
    while let Ok(n) = client.recv(&mut buf) {
        let s = LowState::decode(&buf[..n]).expect("valid LowState");
        ticks.push(s.tick);
        let _ = client.send(&cmd);
        client
            .set_read_timeout(Some(Duration::from_millis(500)))
            .unwrap();
    }
    assert!(child.wait_within(Duration::from_secs(30)).success());
    // Wall-clock pacing: on a loaded machine states may be fewer, never off-grid or out of order.
    assert!(ticks.len() >= 50, "only {} states", ticks.len());
    assert!(
        ticks.windows(2).all(|w| w[1] > w[0]),
        "ticks not increasing"
    );
    assert!(
        ticks.iter().all(|t| t % 2000 == 0),
        "tick off the 2 ms grid"
    );
    assert!(
        *ticks.last().unwrap() >= 490_000,
        "last tick {}",
        ticks.last().unwrap()
    );
}

#[test]
fn lockstep_client_timeout_damps_and_time_runs_on_until_the_client_returns() {
    let truth_sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    truth_sock
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let SimProcess { mut child, addr } = sim(SimOptions {
        truth_udp: Some(truth_sock.local_addr().unwrap()),
        extra: vec!["--client-timeout-ms".into(), "200".into()],
        capture_stderr: true,
        ..Default::default()
    });
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client.connect(addr).unwrap();
    client
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let cmd = stand_cmd();
    let mut buf = [0u8; 2048];
    let mut truth = Vec::new();
    // 1 s standing (500 periods), lockstep.
    for _ in 0..=500 {
        client.send(&cmd).unwrap();
        client.recv(&mut buf).expect("LowState reply");
        let n = truth_sock.recv(&mut buf).expect("truth datagram");
        truth.push(TruthSample::decode(&buf[..n]).unwrap());
    }
    let stood = *truth.last().unwrap();
    assert!(
        (stood.t - 1.0).abs() < 1e-9 && stood.q[2] > 0.23,
        "{stood:?}"
    );
    // The client falls silent for 1.5 s of wall time: after 200 ms the motors damp and time
    // runs on (ground truth only, no LowState).
    let silent = Instant::now();
    while silent.elapsed() < Duration::from_millis(1500) {
        if let Ok(n) = truth_sock.recv(&mut buf) {
            truth.push(TruthSample::decode(&buf[..n]).unwrap());
        }
    }
    client
        .set_read_timeout(Some(Duration::from_millis(1)))
        .unwrap();
    assert!(
        client.recv(&mut buf).is_err(),
        "a LowState without a LowCmd"
    );
    let damped = &truth[501..];
    // Wall pacing on a loaded box: at least 0.3 s of the 1.3 s simulated, never faster.
    assert!(
        (150..=700).contains(&damped.len()),
        "{} damped periods",
        damped.len()
    );
    assert!(
        damped
            .windows(2)
            .all(|w| (w[1].t - w[0].t - 0.002).abs() < 1e-9)
    );
    let end = damped.last().unwrap();
    eprintln!(
        "{} damped periods (t {:.3} -> {:.3} s), base height {:.3} -> {:.3} m",
        damped.len(),
        stood.t,
        end.t,
        stood.q[2],
        end.q[2]
    );
    // Kp 0, no torque: the robot sinks, slowly (kd 4), without falling over or diverging.
    assert!(
        end.q[2] < stood.q[2] - 0.03,
        "height {} -> {}",
        stood.q[2],
        end.q[2]
    );
    for t in damped {
        assert!(t.v.iter().all(|v| v.is_finite() && v.abs() < 10.0), "{t:?}");
        let (x, y) = (t.q[3], t.q[4]);
        let tilt = (1.0 - 2.0 * (x * x + y * y)).acos().to_degrees();
        assert!(tilt < 20.0, "tilt {tilt} deg at t = {}", t.t);
    }
    // The client is back: lockstep resumes from the advanced time.
    client
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    client.send(&cmd).unwrap();
    let n = client
        .recv(&mut buf)
        .expect("LowState after the client returned");
    let s = LowState::decode(&buf[..n]).unwrap();
    let t_resume = s.tick as f64 * 1e-6;
    assert!(
        t_resume > end.t,
        "resumed at {t_resume} s, damped until {} s",
        end.t
    );
    child.sigterm();
    assert!(child.wait_within(Duration::from_secs(10)).success());
    let mut log = String::new();
    child
        .take_stderr()
        .unwrap()
        .read_to_string(&mut log)
        .unwrap();
    assert!(log.contains("no valid LowCmd for 200 ms"), "{log}");
    assert!(log.contains("client back"), "{log}");
}
