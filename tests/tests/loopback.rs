//! The whole stack as separate OS processes: a1-sim (MuJoCo, lockstep) ↔ real UDP on 127.0.0.1
//! ↔ a1-bridge ↔ iceoryx2 ↔ kairos-estimator ↔ kairosd, driven by the `kairos` client binary.
//! Ground truth comes from a1-sim's UDP sidecar. Every test has its own iceoryx2 prefix.
//!
//! Needs the binaries (see `kairos_loopback` docs); `scripts/test` builds them.

use std::net::UdpSocket;
use std::time::Duration;

use kairos_loopback::{Stack, StackOptions, Watcher, height_stats};

const WALL: Duration = Duration::from_secs(120);

/// Stands up and returns the simulated time at which the stand ramp ended.
/// kairosd refuses `stand` until the first robot state reached it (the estimator may still be
/// starting when three stacks share 2 cores): retry that refusal for a bounded time only.
fn stand(stack: &Stack) -> f64 {
    let t0 = std::time::Instant::now();
    loop {
        let o = stack.client(&["stand", "--wait", "60"]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        if !o.status.success()
            && stderr.contains("no fresh robot state")
            && t0.elapsed() < Duration::from_secs(30)
        {
            std::thread::sleep(Duration::from_millis(200));
            continue;
        }
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "kairos stand: {}\n{out}\n{stderr}",
            o.status
        );
        assert!(out.contains("standing"), "{out}");
        return stack.truth_now().expect("truth").t;
    }
}

#[test]
fn stand_holds_the_base_height() {
    let stack = Stack::start(StackOptions {
        tag: "stand",
        ..Default::default()
    });
    let t = stand(&stack);
    stack.wait_sim_time(t + 2.0, WALL);
    let hold = stack.truth_between(t + 1.0, t + 2.0);
    assert!(hold.len() >= 450, "{} samples", hold.len());
    let (min, max, mean) = height_stats(&hold);
    assert!(mean > 0.25, "base height {mean:.3} m");
    assert!(
        max - min < 0.01,
        "height varied {:.4} m over 1 s",
        max - min
    );
    let tilt = hold.iter().map(|s| s.tilt_deg()).fold(0.0, f64::max);
    assert!(tilt < 3.0, "tilt {tilt:.2} deg");
    let status = stack.client_ok(&["status"]);
    assert!(status.contains("mode Standing"), "{status}");
    assert!(status.contains("failsafe None"), "{status}");
    assert!(status.contains("deadline misses 0"), "{status}");
    // configs/daemon.toml asks for mlockall only; the stand controller has no stage pool.
    assert!(
        status.contains("real time: control thread unpinned, SCHED_OTHER; mlockall ")
            && status.contains("stage pool: none"),
        "{status}"
    );
    let bridge = stack.stop();
    assert!(bridge.contains("crc 0"), "bridge counters: {bridge}");
}

#[test]
fn daemon_killed_mid_stand_bridge_damps_and_a_restarted_daemon_stands_again() {
    // A short answer wait keeps the simulation moving (in sim time) while the daemon is dead.
    let mut stack = Stack::start(StackOptions {
        tag: "fault",
        command_wait_ms: 40.0,
        ..Default::default()
    });
    let watch = Watcher::start(&stack.ipc);
    let t = stand(&stack);
    // The same settled window as after the restart below (t + 0.5 … t + 1.0): an earlier one
    // can catch the base still settling and differ from it by more than the 1 cm allowed.
    let s = stack.wait_sim_time(t + 1.0, WALL);
    let (_, _, h_stand) = height_stats(&stack.truth_between(t + 0.5, s.t));
    assert!(
        watch.newest().is_some_and(|l| !l.looks_damped(4.0)),
        "standing torques must not look like damping"
    );

    stack.kill_daemon();
    // The watcher thread may be a command or two behind the dead daemon (it polls, and under
    // load it waits for a core): read the last command's stamp once it has stopped changing,
    // not at once (an early read made the delay below look 2 ms longer).
    let last_cmd = || {
        watch
            .last_cmd_stamp_ns
            .load(std::sync::atomic::Ordering::Relaxed)
    };
    let mut t_last_cmd = last_cmd();
    loop {
        std::thread::sleep(Duration::from_millis(100));
        let t = last_cmd();
        if t == t_last_cmd {
            break;
        }
        t_last_cmd = t;
    }
    assert!(t_last_cmd > 0);
    // The bridge's watchdog (10 ms of robot time) must switch to damping.
    let t0 = std::time::Instant::now();
    let onset = loop {
        let damped = watch
            .low
            .lock()
            .unwrap()
            .iter()
            .find(|l| l.stamp_ns > t_last_cmd && l.looks_damped(4.0))
            .copied();
        if let Some(l) = damped {
            break l.stamp_ns;
        }
        assert!(t0.elapsed() < WALL, "bridge never damped");
        std::thread::sleep(Duration::from_millis(20));
    };
    let delay_ms = (onset - t_last_cmd) as f64 * 1e-6;
    // Damping starts at the first state whose command age exceeds 10 ms (t + 12 ms at 500 Hz)
    // and shows in the torques of the state after it (t + 14 ms): deterministic in lockstep.
    assert!(
        delay_ms <= 10.0 + 2.0 * 2.0 + 1e-9,
        "damping {delay_ms:.1} ms after the last command"
    );
    eprintln!(
        "loopback fault: bridge damping {delay_ms:.1} ms (robot time) after the last command"
    );
    // Let the damped robot sag.
    let s = stack.wait_sim_time(onset as f64 * 1e-9 + 0.3, WALL);
    eprintln!(
        "loopback fault: height {h_stand:.3} m standing, {:.3} m after 0.3 s of damping",
        s.q[2]
    );
    assert!(
        s.q[2] < h_stand - 0.02,
        "damped robot should sag: {:.3} vs {h_stand:.3}",
        s.q[2]
    );

    stack.start_daemon();
    let status = stack.client_ok(&["status"]);
    assert!(
        status.contains("mode Idle"),
        "restarted daemon idles: {status}"
    );
    let t = stand(&stack);
    let s = stack.wait_sim_time(t + 1.0, WALL);
    let (min, max, mean) = height_stats(&stack.truth_between(t + 0.5, s.t));
    // Not the same height to the millimetre: the feet slide outward while the damped robot
    // sags, and the stand controller's joint targets then hold the base 2-9 mm lower (0.321-0.328
    // m after against 0.329-0.330 m before in 8 runs). 1.5 cm still tells standing from the
    // sag (> 4 cm in 0.3 s, asserted above).
    assert!(
        (mean - h_stand).abs() < 0.015,
        "stands again at {mean:.3} m (before: {h_stand:.3} m)"
    );
    assert!(max - min < 0.01);
    eprintln!("loopback fault: stands again at {mean:.3} m");
    drop(watch);
    let bridge = stack.stop();
    assert!(
        !bridge.contains("watchdog trips 0"),
        "bridge reports watchdog trips: {bridge}"
    );
}

#[test]
fn malformed_datagrams_at_the_bridge_change_nothing() {
    let stack = Stack::start(StackOptions {
        tag: "garbage",
        ..Default::default()
    });
    let watch = Watcher::start(&stack.ipc);
    let t = stand(&stack);
    let s = stack.wait_sim_time(t + 0.5, WALL);
    let (_, _, h_before) = height_stats(&stack.truth_between(t + 0.2, s.t));
    let drops_before = watch.newest().unwrap().drops;

    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut sent = 0u64;
    for k in 0..300usize {
        // Wrong lengths (incl. empty and over-long), right length with garbage, truncated.
        let len = match k % 3 {
            0 => (k * 37) % 1500,
            1 => 771,
            _ => 610,
        };
        let buf: Vec<u8> = (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        sock.send_to(&buf, stack.bridge_addr).unwrap();
        sent += 1;
        if k % 30 == 0 {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let s0 = stack.truth_now().unwrap().t;
    let s = stack.wait_sim_time(s0 + 1.0, WALL);
    let after = stack.truth_between(s0, s.t);
    let (min, max, mean) = height_stats(&after);
    assert!(
        (mean - h_before).abs() < 0.005,
        "{mean:.4} vs {h_before:.4}"
    );
    assert!(max - min < 0.01, "height varied {:.4} m", max - min);
    let newest = watch.newest().unwrap();
    assert_eq!(
        newest.drops - drops_before,
        sent,
        "every bad datagram dropped and counted"
    );
    assert_eq!(
        newest.crc_errors, 0,
        "foreign datagrams never reach the CRC check"
    );
    assert!(
        !watch
            .low
            .lock()
            .unwrap()
            .iter()
            .filter(|l| l.stamp_ns as f64 * 1e-9 >= s0)
            .any(|l| l.looks_damped(4.0)),
        "no damping"
    );
    let status = stack.client_ok(&["status"]);
    assert!(
        status.contains("mode Standing") && status.contains("failsafe None"),
        "{status}"
    );
    drop(watch);
    stack.stop();
}

#[test]
fn jump_forward_0_6_m_lands_upright_within_0_1_m() {
    let stack = Stack::start(StackOptions {
        tag: "jump",
        // Lockstep: the other processes wait for the answer, so the update may use both
        // cores: 2 stage threads, SCHED_FIFO where permitted (as scripts/jump).
        daemon_args: [
            "--controller",
            "mpc",
            "--pool-threads",
            "2",
            "--fifo-priority",
            "80",
        ]
        .map(String::from)
        .to_vec(),
        lockstep_rate_hz: 400.0,
        ..Default::default()
    });
    let t = stand(&stack);
    // The stand ramp ends with the base still moving: settle under the standing MPC.
    let start = stack.wait_sim_time(t + 1.0, WALL);
    stack.client_ok(&["jump", "--length", "0.6", "--wait", "300"]);
    let s = stack.truth_now().unwrap();
    let end = stack.wait_sim_time(s.t + 1.0, WALL);
    let dx = end.q[0] - start.q[0];
    let dy = end.q[1] - start.q[1];
    let err = ((dx - 0.6).powi(2) + dy * dy).sqrt();
    assert!(
        err < 0.1,
        "landed {dx:.3} m forward, {dy:.3} m left: error {err:.3} m"
    );
    let after = stack.truth_between(s.t, end.t);
    let min_h = after.iter().map(|x| x.q[2]).fold(f64::INFINITY, f64::min);
    let tilt = after.iter().map(|x| x.tilt_deg()).fold(0.0, f64::max);
    assert!(
        min_h > 0.15 && tilt < 30.0,
        "after landing: min height {min_h:.3} m, max tilt {tilt:.1} deg"
    );
    let status = stack.client_ok(&["status"]);
    // Still under the MPC: no failsafe took over. (Deadline misses are counted, not asserted:
    // in lockstep an update may take longer than the period, docs/bench/daemon.md.)
    assert!(
        status.contains("mode Standing") && status.contains("failsafe None"),
        "{status}"
    );
    assert!(
        status.contains("stage pool: 2 threads; worker 1: unpinned, SCHED_FIFO 79"),
        "the MPC's pool (--pool-threads 2 --fifo-priority 80): {status}"
    );
    eprintln!(
        "loopback jump: {dx:.3} m forward, {dy:.3} m left, landing error {err:.3} m; after \
         landing min height {min_h:.3} m, max tilt {tilt:.1} deg\n{status}"
    );
    stack.stop();
}
