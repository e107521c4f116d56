//! The bridge loop over real UDP on 127.0.0.1 against a scripted robot endpoint.

#![allow(clippy::field_reassign_with_default)] // fixtures read best field by field

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use kairos_a1_bridge::config::{BridgeConfig, Endpoint, LoopMode};
use kairos_a1_bridge::link::{LinkCounters, ModelLowState};
use kairos_a1_bridge::order::NUM_JOINTS;
use kairos_a1_bridge::run::{Bridge, BridgeStats, FnSource, LinkState, LoopCounters, monotonic_ns};
use kairos_a1_bridge::safety::{JointTargets, SafetyCounters, TimedCommand};
use kairos_a1_bridge::wire::*;

fn stand() -> JointTargets {
    let mut t = JointTargets::default();
    for leg in 0..4 {
        t.q[3 * leg..3 * leg + 3].copy_from_slice(&[0.0, 0.67, -1.3]);
    }
    t.kp = [60.0; NUM_JOINTS];
    t.kd = [5.0; NUM_JOINTS];
    t
}

fn local(port: u16) -> Endpoint {
    Endpoint {
        address: "127.0.0.1".parse().unwrap(),
        port,
    }
}

fn state_bytes(tick: u32) -> [u8; LOW_STATE_LEN] {
    let mut s = LowState::default();
    s.tick = tick;
    s.imu.quaternion = [1.0, 0.0, 0.0, 0.0];
    for (k, m) in s.motors[..12].iter_mut().enumerate() {
        m.q = [0.0, 0.67, -1.3][k % 3];
    }
    s.motors[0].q = 0.05; // FR hip, model joint 3
    let mut b = [0u8; LOW_STATE_LEN];
    s.encode(&mut b);
    b
}

fn recv_cmd(robot: &UdpSocket) -> Option<(LowCmd, SocketAddr)> {
    let mut buf = [0u8; 2048];
    match robot.recv_from(&mut buf) {
        Ok((n, src)) => Some((
            LowCmd::decode(&buf[..n]).expect("bridge sent a bad LowCmd"),
            src,
        )),
        Err(_) => None,
    }
}

fn is_damping(c: &LowCmd) -> bool {
    c.motors[..12]
        .iter()
        .all(|m| m.kp == 0.0 && m.tau == 0.0 && m.kd > 0.0)
}

/// A scripted robot socket (reads time out after `timeout`), the bridge's socket and address,
/// and a default config pointing the two at each other.
fn endpoints(timeout: Duration) -> (UdpSocket, UdpSocket, SocketAddr, BridgeConfig) {
    let robot = UdpSocket::bind("127.0.0.1:0").unwrap();
    robot.set_read_timeout(Some(timeout)).unwrap();
    let bridge_sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let bridge_addr = bridge_sock.local_addr().unwrap();
    let mut cfg = BridgeConfig::default();
    cfg.robot = local(robot.local_addr().unwrap().port());
    cfg.local = local(bridge_addr.port());
    (robot, bridge_sock, bridge_addr, cfg)
}

type Done = (LinkCounters, SafetyCounters, LoopCounters);

/// Starts a bridge thread; `daemon_stamp` is the stamp the fake daemon puts on its command
/// (0 = no command yet).
fn spawn_bridge(
    cfg: BridgeConfig,
    socket: UdpSocket,
    stop: Arc<AtomicBool>,
    published: Arc<Mutex<Vec<(u64, ModelLowState)>>>,
    daemon_stamp: Arc<AtomicU64>,
) -> thread::JoinHandle<Done> {
    thread::spawn(move || {
        let sink = move |stamp: u64, s: &ModelLowState, _: &BridgeStats| {
            published.lock().unwrap().push((stamp, *s))
        };
        let source = FnSource(move || {
            let stamp = daemon_stamp.load(Ordering::SeqCst);
            (stamp > 0).then(|| TimedCommand {
                seq: stamp,
                stamp_ns: stamp,
                targets: stand(),
            })
        });
        let mut bridge = Bridge::with_socket(cfg, socket, sink, source);
        bridge.run(&stop).unwrap();
        (
            *bridge.core().counters(),
            *bridge.core().safety().counters(),
            *bridge.counters(),
        )
    })
}

#[test]
fn lockstep_answers_each_state_once_and_damps_on_stale_command() {
    let (robot, bridge_sock, bridge_addr, mut cfg) = endpoints(Duration::from_secs(2));
    cfg.mode = LoopMode::Lockstep;
    cfg.lockstep.command_wait_ms = 100.0;
    cfg.lockstep.max_command_age_ms = 0.0;
    let stop = Arc::new(AtomicBool::new(false));
    let published = Arc::new(Mutex::new(Vec::new()));
    let daemon = Arc::new(AtomicU64::new(0));
    let h = spawn_bridge(
        cfg,
        bridge_sock,
        stop.clone(),
        published.clone(),
        daemon.clone(),
    );

    // The bridge speaks first (damping); the robot learns its address from it.
    let (hello, src) = recv_cmd(&robot).unwrap();
    assert_eq!(src, bridge_addr);
    assert!(is_damping(&hello));

    // A fake daemon echoing the newest state's stamp, in another thread.
    let run_daemon = Arc::new(AtomicBool::new(true));
    let d = {
        let (published, daemon, run_daemon) =
            (published.clone(), daemon.clone(), run_daemon.clone());
        thread::spawn(move || {
            while run_daemon.load(Ordering::SeqCst) {
                if let Some((stamp, _)) = published.lock().unwrap().last() {
                    daemon.store(*stamp, Ordering::SeqCst);
                }
                thread::sleep(Duration::from_micros(100));
            }
        })
    };
    let intruder = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut answered = 0;
    for k in 1..=50u32 {
        let tick = 1_000_000 + 2000 * k; // 2 ms steps in µs
        // Noise that must not be answered: a foreign sender and a corrupted datagram.
        intruder.send_to(&state_bytes(tick), bridge_addr).unwrap();
        let mut bad = state_bytes(tick);
        bad[100] ^= 4;
        robot.send_to(&bad, bridge_addr).unwrap();
        robot.send_to(&state_bytes(tick), bridge_addr).unwrap();
        let (cmd, _) = recv_cmd(&robot).expect("one answer per state");
        answered += 1;
        // With the wait, every answer uses the command computed from this very state.
        assert!(!is_damping(&cmd), "step {k}");
        assert_eq!(cmd.motors[4].q, 0.67); // FL thigh
        assert_eq!(cmd.motors[2].q, -1.3);
        assert_eq!(cmd.motors[1].kp, 60.0);
    }
    // The daemon dies: its last command ages in robot time; damping after 10 ms (5 steps).
    run_daemon.store(false, Ordering::SeqCst);
    d.join().unwrap();
    let last = daemon.load(Ordering::SeqCst);
    let mut modes = Vec::new();
    for k in 51..=60u32 {
        robot
            .send_to(&state_bytes(1_000_000 + 2000 * k), bridge_addr)
            .unwrap();
        let (cmd, _) = recv_cmd(&robot).unwrap();
        modes.push(is_damping(&cmd));
        answered += 1;
    }
    assert_eq!(last, (1_000_000 + 2000 * 50) * 1000);
    // Ages 2, 4, .., 10 ms pass; 12 ms and beyond damp.
    assert_eq!(
        modes,
        [
            false, false, false, false, false, true, true, true, true, true
        ]
    );
    // No extra LowCmd was sent.
    robot
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    assert!(recv_cmd(&robot).is_none());

    stop.store(true, Ordering::SeqCst);
    let (link, safety, lp) = h.join().unwrap();
    // The stop frame.
    let (bye, _) = recv_cmd(&robot).unwrap();
    assert!(is_damping(&bye));
    assert_eq!(link.rx_ok, 60);
    assert_eq!(link.rx_wrong_source, 50);
    assert_eq!(link.rx_crc_errors, 50);
    assert_eq!(lp.published, 60);
    assert_eq!(lp.tx_sent, 1 + answered + 1);
    assert_eq!(safety.watchdog_trips, 1);
    let p = published.lock().unwrap();
    assert_eq!(p[0].0, (1_000_000 + 2000) * 1000);
    // FR hip (SDK motor 0) is model joint 3.
    assert_eq!(p[0].1.q[3] as f32, 0.05);
    assert_eq!(p[0].1.q[0], 0.0);
}

#[test]
fn realtime_sends_at_rate_and_damps_when_commands_stop() {
    let (robot, bridge_sock, bridge_addr, mut cfg) = endpoints(Duration::from_secs(2));
    cfg.rate_hz = 1000.0;
    cfg.shutdown_damping_frames = 3;
    // Long enough that a load spike on the shared box does not trip it in the live phase.
    cfg.safety.command_timeout_ms = 100.0;
    cfg.safety.late_command_ms = 50.0;
    let stop = Arc::new(AtomicBool::new(false));
    let published = Arc::new(Mutex::new(Vec::new()));
    let daemon = Arc::new(AtomicU64::new(0));
    let h = spawn_bridge(
        cfg,
        bridge_sock,
        stop.clone(),
        published.clone(),
        daemon.clone(),
    );

    // No command yet: damping.
    let (c, _) = recv_cmd(&robot).unwrap();
    assert!(is_damping(&c));
    // A live daemon: commands stamped now.
    let t0 = Instant::now();
    let mut live = 0;
    let mut sent_states = 0;
    let mut last_store = Instant::now();
    while t0.elapsed() < Duration::from_millis(300) {
        last_store = Instant::now();
        daemon.store(monotonic_ns(), Ordering::SeqCst);
        robot
            .send_to(&state_bytes(sent_states), bridge_addr)
            .unwrap();
        sent_states += 1;
        let (c, _) = recv_cmd(&robot).unwrap();
        live += (!is_damping(&c)) as u32;
    }
    // Loose: the shared CI box can be loaded far beyond its 2 cores.
    assert!(live >= 10, "{live} of {sent_states}");
    // The daemon stops: after the 100 ms watchdog only damping.
    let stopped = last_store;
    let mut first_damping = None;
    while stopped.elapsed() < Duration::from_millis(600) {
        let (c, _) = recv_cmd(&robot).unwrap();
        if is_damping(&c) {
            first_damping.get_or_insert(stopped.elapsed());
        } else {
            assert!(
                first_damping.is_none(),
                "a live command after damping started"
            );
        }
    }
    let fd = first_damping.expect("damping after the command went stale");
    assert!(fd >= Duration::from_millis(100), "{fd:?}");
    stop.store(true, Ordering::SeqCst);
    let (link, safety, lp) = h.join().unwrap();
    let elapsed = t0.elapsed().as_secs_f64();
    assert_eq!(link.rx_ok, sent_states as u64);
    assert_eq!(lp.published, sent_states as u64);
    assert_eq!(safety.watchdog_trips, 1);
    // Never faster than 1 kHz (+ the 3 stop frames); sent commands were counted.
    assert!(
        (lp.tx_sent as f64) <= elapsed * 1000.0 * 1.05 + 3.0,
        "{lp:?} in {elapsed} s"
    );
    assert!(lp.tx_sent >= sent_states as u64, "{lp:?}");
    assert!(
        published
            .lock()
            .unwrap()
            .iter()
            .all(|(stamp, _)| *stamp > 0)
    );
}

#[test]
fn realtime_reports_link_lost_once_and_up_again() {
    let (robot, bridge_sock, bridge_addr, mut cfg) = endpoints(Duration::from_millis(20));
    // Well above scheduling stalls of the robot thread on a loaded box.
    cfg.link_timeout_ms = 60.0;
    let stop = Arc::new(AtomicBool::new(false));
    let seen: Arc<Mutex<Vec<(u64, u32, LinkState)>>> = Arc::new(Mutex::new(Vec::new()));
    let h = {
        let (stop, seen) = (stop.clone(), seen.clone());
        thread::spawn(move || {
            let sink = move |stamp: u64, s: &ModelLowState, st: &BridgeStats| {
                seen.lock().unwrap().push((stamp, s.tick, st.link_state))
            };
            let mut bridge =
                Bridge::with_socket(cfg, bridge_sock, sink, FnSource(|| None::<TimedCommand>));
            bridge.run(&stop).unwrap();
            (*bridge.counters(), bridge.link_state())
        })
    };
    // Answer each LowCmd with a state for `dur`, or stay silent; returns states sent.
    let mut tick = 0u32;
    let mut serve = |dur: Duration, answer: bool| {
        let t0 = Instant::now();
        let mut n = 0;
        while t0.elapsed() < dur {
            if recv_cmd(&robot).is_some() && answer {
                tick += 2000;
                robot.send_to(&state_bytes(tick), bridge_addr).unwrap();
                n += 1;
            }
        }
        n
    };
    let n1 = serve(Duration::from_millis(150), true);
    serve(Duration::from_millis(300), false);
    {
        let s = seen.lock().unwrap();
        let lost: Vec<_> = s.iter().filter(|e| e.2 == LinkState::Lost).collect();
        assert_eq!(lost.len(), 1, "one Lost sample while silent: {lost:?}");
        // The last state once more, with its own (old) stamp.
        let (last_up, lost) = (s[s.len() - 2], s[s.len() - 1]);
        assert_eq!(last_up.2, LinkState::Up);
        assert_eq!(lost.2, LinkState::Lost);
        assert_eq!((lost.0, lost.1), (last_up.0, last_up.1));
        assert_eq!(last_up.1, 2000 * n1 as u32);
    }
    let n2 = serve(Duration::from_millis(150), true);
    stop.store(true, Ordering::SeqCst);
    let (lp, state) = h.join().unwrap();
    assert!(n1 > 10 && n2 > 10, "{n1} {n2}");
    assert_eq!(state, LinkState::Up);
    assert_eq!(lp.link_losses, 1);
    // The last state may still be in flight at stop.
    let sent = (n1 + n2) as u64;
    assert!(
        (sent - 1..=sent).contains(&lp.published),
        "{lp:?}, {sent} sent"
    );
    let s = seen.lock().unwrap();
    let i = s.iter().position(|e| e.2 == LinkState::Lost).unwrap();
    assert_eq!(s.len() as u64, lp.published + 1);
    assert!(s[i + 1..].iter().all(|e| e.2 == LinkState::Up));
    assert!(s[i + 1].0 > s[i].0, "resumed stamps are newer");
}
