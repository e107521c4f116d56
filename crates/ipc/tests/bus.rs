//! Bus tests over real shared memory (`ipc::Service`). Every test uses its own iceoryx2 prefix,
//! so they run in parallel with each other and with other test binaries.

use iceoryx2::prelude::ZeroCopySend;
use kairos_ipc::*;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const T: Duration = Duration::from_secs(5);

/// Removes the prefix's leftovers when the test ends (also on failure).
struct Teardown(IpcSettings);
impl Drop for Teardown {
    fn drop(&mut self) {
        remove_prefix_leftovers(&self.0);
    }
}

fn sample_low_state(k: u32) -> LowState {
    let mut m = LowState {
        tick: k,
        link: LinkStatus::Up as u8,
        imu_temperature: 35,
        ..Default::default()
    };
    m.imu_quat_wxyz = [1.0, 0.0, 0.0, 0.0];
    for j in 0..NJ {
        m.q[j] = 0.1 * j as f64 + k as f64;
        m.tau_est[j] = -(j as f64);
        m.temperature[j] = 30 + j as i8;
    }
    m.foot_force_raw = [10, 20, 30, 40];
    m.crc_errors = 3;
    m.late_commands = 7;
    m.wireless_remote[39] = 0xE7;
    m
}

fn round_trip<M: Message + PartialEq>(bus: &Bus, msg: M, stamp: u64) {
    let mut sub = bus.subscriber::<M>().unwrap();
    let mut publ = bus.publisher::<M>().unwrap();
    let seq = publ.publish(&msg, stamp).unwrap();
    assert_eq!(seq, 1);
    let got = sub
        .receive_newest_within(T)
        .unwrap()
        .expect("sample within timeout");
    assert_eq!(got.header().seq, 1);
    assert_eq!(got.header().stamp_ns, stamp);
    assert_eq!(got.header().schema, M::VERSION);
    let mut expected = msg;
    *expected.header_mut() = *got.header();
    assert_eq!(
        got,
        expected,
        "payload changed in transit on {}",
        sub.service()
    );
}

#[test]
fn round_trip_of_every_type() {
    let s = IpcSettings::unique_for_test("rt");
    let _td = Teardown(s.clone());
    let bus = Bus::new("roundtrip", &s).unwrap();

    round_trip(&bus, sample_low_state(5), 111);

    let mut c = JointCommand {
        mode: CommandMode::Position as u8,
        source_stamp_ns: 99,
        source_seq: 4,
        ..Default::default()
    };
    c.q_des = std::array::from_fn(|j| j as f64 * 0.5);
    c.kp = [20.0; NJ];
    c.kd = [0.5; NJ];
    c.tau_ff[11] = -3.25;
    round_trip(&bus, c, 222);

    let mut r = RobotState {
        source_seq: 9,
        landing: 1,
        contact_mask: 0b1011,
        status: EstimatorStatus::Running as u8,
        ..Default::default()
    };
    r.q[6] = 1.0;
    r.q[2] = 0.3;
    r.v[17] = -0.75;
    r.contact_probability = [1.0, 0.5, 0.0, 0.9];
    r.touchdown_stamp_ns = [1, 2, 3, 4];
    r.position_std = [0.01, 0.02, 0.03];
    round_trip(&bus, r, 333);

    let mut st = MpcStatus {
        iterations: 2,
        kkt_error: 1e-6,
        mode: MpcMode::Jumping as u8,
        phase: 3,
        ..Default::default()
    };
    st.set_switching_times(&[0.1, 0.35, 0.6]);
    st.set_message("jump 1/1");
    round_trip(&bus, st, 444);

    // Request / response: the server runs in its own thread with its own node (ports are !Send).
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let server = {
        let s = s.clone();
        let stop = stop.clone();
        std::thread::spawn(move || {
            let bus = Bus::new("daemon", &s).unwrap();
            let mut srv = bus.request_server().unwrap();
            ready_tx.send(()).unwrap();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                srv.poll(|req| {
                    let mut rep = ClientReply::new(ReplyCode::Ok, "accepted");
                    rep.status.jumps_done = req.count;
                    rep.status.kkt_error = req.length + req.lateral + req.back + req.yaw_deg;
                    rep.status.sto_enabled = req.sto;
                    if req.kind() != Some(RequestKind::Jump) {
                        rep = ClientReply::new(ReplyCode::Rejected, "only jumps in this test");
                    }
                    rep
                })
                .unwrap();
                std::thread::sleep(Duration::from_micros(200));
            }
        })
    };
    ready_rx.recv_timeout(T).unwrap();
    let mut client = bus.request_client().unwrap();
    let rep = client
        .request(&ClientRequest::jump(0.6, 0.1, 0.0, 30.0, 4, false), T)
        .unwrap();
    assert_eq!(rep.code(), Some(ReplyCode::Ok));
    assert_eq!(rep.message(), "accepted");
    assert_eq!(rep.status.jumps_done, 4);
    assert!((rep.status.kkt_error - 30.7).abs() < 1e-12);
    assert_eq!(rep.status.sto_enabled, 0);
    assert_eq!(rep.header.seq, 1);
    let rep = client
        .request(&ClientRequest::new(RequestKind::Damp), T)
        .unwrap();
    assert_eq!(rep.code(), Some(ReplyCode::Rejected));
    assert_eq!(rep.header.seq, 2);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    server.join().unwrap();
}

#[test]
fn client_without_daemon_gets_a_clear_error() {
    let s = IpcSettings::unique_for_test("nod");
    let _td = Teardown(s.clone());
    let bus = Bus::new("client", &s).unwrap();
    let e = bus.request_client().err().expect("no daemon yet");
    assert!(
        matches!(e, IpcError::NotFound { ref service } if service == "kairos/client"),
        "{e:?}"
    );
    assert!(e.to_string().contains("is its owner process running"));
}

#[test]
fn newest_sample_gaps_and_staleness() {
    let s = IpcSettings::unique_for_test("new");
    let _td = Teardown(s.clone());
    let bus = Bus::new("n", &s).unwrap();
    let mut sub = bus.subscriber::<LowState>().unwrap();
    let mut publ = bus.publisher::<LowState>().unwrap();
    for k in 1..=3 {
        publ.publish(&sample_low_state(k), k as u64).unwrap();
        assert_eq!(sub.receive().unwrap().unwrap().tick, k);
    }
    assert_eq!(sub.receive().unwrap(), None);
    // 10 more than the buffer (8) holds: the newest 8 survive, 2 are counted as gaps.
    for k in 4..=13 {
        publ.publish(&sample_low_state(k), k as u64).unwrap();
    }
    let newest = sub.receive_newest().unwrap().unwrap();
    assert_eq!(newest.tick, 13);
    assert_eq!(newest.header.seq, 13);
    assert_eq!(sub.gaps(), 2);
    assert_eq!(sub.receive_newest().unwrap(), None);

    let now = kairos_rt::monotonic_ns();
    publ.publish(&sample_low_state(14), now - 50_000_000)
        .unwrap();
    let m = sub.receive_newest_within(T).unwrap().unwrap();
    assert!(m.header.is_stale(kairos_rt::monotonic_ns(), 10_000_000));
    assert!(!m.header.is_stale(now, 60_000_000));
}

/// A build that still speaks version 0 of the low state.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("kairos.LowState.v0")]
struct LowStateV0 {
    header: Header,
    q: [f64; NJ],
}
impl Message for LowStateV0 {
    const SERVICE: &'static str = kairos_ipc::services::LOW_STATE;
    const VERSION: u32 = 0;
    const BUFFER: usize = 8;
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
}

#[test]
fn schema_mismatch_is_refused() {
    let s = IpcSettings::unique_for_test("sch");
    let _td = Teardown(s.clone());
    let old = Bus::new("old_bridge", &s).unwrap();
    let _stale_pub = old.publisher::<LowStateV0>().unwrap();
    let new = Bus::new("estimator", &s).unwrap();
    let e = new
        .subscriber::<LowState>()
        .err()
        .expect("stale schema must be refused");
    match &e {
        IpcError::SchemaMismatch { service, expected } => {
            assert_eq!(service, "kairos/low_state");
            assert!(
                expected.starts_with("kairos.LowState.v1;size="),
                "{expected}"
            );
        }
        other => panic!("expected SchemaMismatch, got {other:?}"),
    }
    assert!(e.to_string().contains("stale binary"));

    // Same type name but a different schema attribute (e.g. a layout change without a version
    // bump caught by size): refused through the attribute check.
    let s2 = IpcSettings::unique_for_test("sch2");
    let _td2 = Teardown(s2.clone());
    let raw = iceoryx2::prelude::NodeBuilder::new()
        .config(&s2.iox_config().unwrap())
        .create::<iceoryx2::prelude::ipc::Service>()
        .unwrap();
    let _svc = raw
        .service_builder(&"kairos/robot_state".try_into().unwrap())
        .publish_subscribe::<RobotState>()
        .subscriber_max_buffer_size(<RobotState as Message>::BUFFER)
        .create_with_attributes(
            &iceoryx2::prelude::AttributeSpecifier::new()
                .define(
                    &"schema".try_into().unwrap(),
                    &"kairos.RobotState.v1;size=1;align=8".try_into().unwrap(),
                )
                .unwrap(),
        )
        .unwrap();
    let bus2 = Bus::new("daemon", &s2).unwrap();
    let e = bus2
        .subscriber::<RobotState>()
        .err()
        .expect("attribute mismatch must be refused");
    assert!(matches!(e, IpcError::SchemaMismatch { .. }), "{e:?}");
}

#[test]
fn settings_validate_and_roundtrip() {
    let s = IpcSettings::default();
    s.validate().unwrap();
    let t = toml::to_string(&s).unwrap();
    assert_eq!(toml::from_str::<IpcSettings>(&t).unwrap(), s);
    assert!(
        toml::from_str::<IpcSettings>("prefix = \"x\"").is_err(),
        "unknown field accepted"
    );
    let bad = IpcSettings {
        iox_prefix: "a/b".into(),
        ..Default::default()
    };
    assert!(matches!(
        bad.validate(),
        Err(IpcError::Settings {
            field: "iox_prefix",
            ..
        })
    ));
    let bad = IpcSettings {
        service_prefix: "/abs".into(),
        ..Default::default()
    };
    assert!(matches!(
        bad.validate(),
        Err(IpcError::Settings {
            field: "service_prefix",
            ..
        })
    ));
    let bad = IpcSettings {
        root_path: Some("rel/path".into()),
        ..Default::default()
    };
    assert!(matches!(
        bad.validate(),
        Err(IpcError::Settings {
            field: "root_path",
            ..
        })
    ));
}

// ---- two processes: the test binary re-runs itself as the child ----

const CHILD_ENV: &str = "KAIROS_IPC_TEST_CHILD";

fn spawn_child(role: &str, s: &IpcSettings) -> std::process::Child {
    Command::new(std::env::current_exe().unwrap())
        .args(["child_entry", "--exact", "--nocapture", "--test-threads=1"])
        .env(CHILD_ENV, format!("{role}:{}", s.iox_prefix))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap()
}

/// Not a test of its own: the body runs only in a child started by another test.
#[test]
fn child_entry() {
    let Ok(spec) = std::env::var(CHILD_ENV) else {
        return;
    };
    let (role, prefix) = spec.split_once(':').unwrap();
    let s = IpcSettings {
        iox_prefix: prefix.into(),
        ..Default::default()
    };
    let bus = Bus::new(&format!("child_{role}"), &s).unwrap();
    match role {
        // Publishes low states until it receives a joint command with q_des[0] == 42.
        "echo" => {
            let mut publ = bus.publisher::<LowState>().unwrap();
            let mut cmds = bus.subscriber::<JointCommand>().unwrap();
            let t0 = Instant::now();
            let mut k = 0;
            while t0.elapsed() < Duration::from_secs(20) {
                publ.publish_now(&sample_low_state(k)).unwrap();
                k += 1;
                if let Some(c) = cmds.receive_newest().unwrap() {
                    if c.q_des[0] == 42.0 {
                        println!("GOT_COMMAND source_seq={}", c.source_seq);
                        return;
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            panic!("child: no command within 20 s");
        }
        // Publishes once, says READY, then hangs until killed.
        "victim" => {
            let mut publ = bus.publisher::<LowState>().unwrap();
            let _sub = bus.subscriber::<JointCommand>().unwrap();
            publ.publish_now(&sample_low_state(1)).unwrap();
            println!("READY");
            std::thread::sleep(Duration::from_secs(60));
        }
        other => panic!("unknown child role {other}"),
    }
}

#[test]
fn two_processes_exchange_samples() {
    let s = IpcSettings::unique_for_test("two");
    let _td = Teardown(s.clone());
    let bus = Bus::new("parent", &s).unwrap();
    let mut states = bus.subscriber::<LowState>().unwrap();
    let mut cmds = bus.publisher::<JointCommand>().unwrap();
    let mut child = spawn_child("echo", &s);

    let mut last_tick = None;
    let mut n = 0;
    let t0 = Instant::now();
    while n < 20 {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "only {n} samples from the child"
        );
        if let Some(m) = states
            .receive_newest_within(Duration::from_millis(100))
            .unwrap()
        {
            assert_eq!(m.foot_force_raw, [10, 20, 30, 40]);
            assert_eq!(m.q[1], 0.1 + m.tick as f64);
            if let Some(t) = last_tick {
                assert!(m.tick > t, "ticks must increase");
            }
            assert!(m.header.age_ns(kairos_rt::monotonic_ns()) < 1_000_000_000);
            last_tick = Some(m.tick);
            n += 1;
        }
    }
    let mut c = JointCommand {
        source_seq: 77,
        ..Default::default()
    };
    c.q_des[0] = 42.0;
    let out = loop {
        cmds.publish_now(&c).unwrap();
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "child did not see the command"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    assert!(out.success(), "child failed: {out:?}");
    let mut stdout = String::new();
    std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut stdout).unwrap();
    assert!(
        stdout.contains("GOT_COMMAND source_seq=77"),
        "child said: {stdout}"
    );
}

#[test]
fn dead_node_cleanup_after_kill_9() {
    let s = IpcSettings::unique_for_test("kill");
    let _td = Teardown(s.clone());
    let mut child = spawn_child("victim", &s);
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let t0 = Instant::now();
    loop {
        let l = lines.next().expect("child exited before READY").unwrap();
        if l.contains("READY") {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(20));
    }
    assert_eq!(count_nodes(&s).unwrap().alive, 1);
    child.kill().unwrap(); // SIGKILL: no cleanup runs in the child
    child.wait().unwrap();

    let c = count_nodes(&s).unwrap();
    assert_eq!((c.alive, c.dead), (0, 1), "{c:?}");
    assert!(
        prefix_files(&s).len() > 1,
        "the killed node left resources behind"
    );
    let r = cleanup_dead_nodes(&s).unwrap();
    assert_eq!(
        r,
        CleanupReport {
            dead_found: 1,
            removed: 1,
            failed: 0
        }
    );
    assert_eq!(count_nodes(&s).unwrap(), NodeCounts::default());
    // Only the per-prefix global_mgmt file may remain.
    let left: Vec<_> = prefix_files(&s)
        .into_iter()
        .filter(|p| !p.to_string_lossy().ends_with("global_mgmt"))
        .collect();
    assert!(left.is_empty(), "stale resources: {left:?}");

    // Re-create works: same services, exclusive create succeeds because nothing is left.
    let raw = iceoryx2::prelude::NodeBuilder::new()
        .config(&s.iox_config().unwrap())
        .create::<iceoryx2::prelude::ipc::Service>()
        .unwrap();
    let svc = raw
        .service_builder(&"kairos/low_state".try_into().unwrap())
        .publish_subscribe::<LowState>()
        .create();
    assert!(
        svc.is_ok(),
        "service still existed after cleanup: {:?}",
        svc.err()
    );
    drop(svc);
    drop(raw);
    let bus = Bus::new("restarted_bridge", &s).unwrap();
    let mut sub = bus.subscriber::<LowState>().unwrap();
    let mut publ = bus.publisher::<LowState>().unwrap();
    publ.publish_now(&sample_low_state(9)).unwrap();
    assert_eq!(sub.receive_newest_within(T).unwrap().unwrap().tick, 9);
    drop((sub, publ, bus));
    let left: Vec<_> = prefix_files(&s)
        .into_iter()
        .filter(|p| !p.to_string_lossy().ends_with("global_mgmt"))
        .collect();
    assert!(
        left.is_empty(),
        "resources left after a clean shutdown: {left:?}"
    );
}
