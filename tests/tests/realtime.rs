//! Real-time mode studies (not lockstep): a1-sim on the wall clock, bridge at 500 Hz, kairosd at
//! 400 Hz with its control thread pinned to core 0 at SCHED_FIFO 80 and memory locked, the
//! bridge's and the estimator's loops SCHED_FIFO 85 / 84 and a1-sim's simulation thread
//! SCHED_FIFO 86 on the last core (all where permitted; the figures say whether it was), a busy
//! loop on every other core. They print
//! deadline misses, update times and what the failsafes did. Run (release binaries: the MPC's
//! update time depends on the profile):
//! `cargo test --release -p kairos-loopback --test realtime -- --ignored --nocapture --test-threads 1`

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use kairos_loopback::{Stack, StackOptions, Truth, height_stats};

const RT: &str = "[rt]\ncore = 0\nfifo_priority = 80\nlock_memory = true\n";

/// A busy loop pinned to each core but core 0 (the daemon's) while it lives.
struct OtherCoresLoaded {
    busy: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl OtherCoresLoaded {
    fn start() -> Self {
        let busy = Arc::new(AtomicBool::new(true));
        let threads = (1..online_cores())
            .map(|c| {
                let b = busy.clone();
                std::thread::spawn(move || {
                    // SAFETY: plain sched_setaffinity on this thread, index below CPU_SETSIZE.
                    let rc = unsafe {
                        let mut set: libc::cpu_set_t = std::mem::zeroed();
                        libc::CPU_SET(c, &mut set);
                        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
                    };
                    assert_eq!(rc, 0, "pin the busy loop to core {c}");
                    let mut x = 0u64;
                    while b.load(Ordering::Relaxed) {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                })
            })
            .collect();
        Self { busy, threads }
    }

    fn cores(&self) -> usize {
        self.threads.len()
    }
}

impl Drop for OtherCoresLoaded {
    fn drop(&mut self) {
        self.busy.store(false, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn online_cores() -> usize {
    // SAFETY: sysconf query.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    n.max(1) as usize
}

fn running_as_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

/// As root (here) FIFO and mlockall must take effect; unprivileged the status must say so.
fn assert_rt_reported(status: &str) {
    let applied = "control thread core 0 pin applied, SCHED_FIFO 80 applied; mlockall applied";
    if running_as_root() {
        assert!(status.contains(applied), "as root: {status}");
    } else {
        assert!(
            status.contains("real time: control thread core 0"),
            "{status}"
        );
    }
}

#[test]
#[ignore = "wall-clock study (20 s); prints deadline misses"]
fn realtime_stand_with_the_other_core_loaded() {
    let stack = Stack::start(StackOptions {
        tag: "rt",
        realtime: true,
        daemon_config: Some(format!("mode = \"realtime\"\n{RT}")),
        chain_fifo: true,
        ..Default::default()
    });
    let load = OtherCoresLoaded::start();
    let out = stack.client_ok(&["stand", "--wait", "30"]);
    assert!(out.contains("standing"), "{out}");
    std::thread::sleep(Duration::from_secs(20));
    let status = stack.client_ok(&["status"]);
    let cores = load.cores();
    drop(load);
    let t = stack.truth_now().unwrap().t;
    let (min, _, mean) = height_stats(&stack.truth_between(t - 5.0, t));
    eprintln!(
        "realtime study ({cores} loaded cores):\n{status}\nheight over the last 5 s: mean {mean:.3} m, min {min:.3} m",
    );
    assert!(min > 0.2, "fell: {min:.3} m");
    assert!(status.contains("deadline misses"));
    assert_rt_reported(&status);
    stack.stop();
}

/// Largest tilt (deg) and smallest height (m) of truth samples.
fn worst(s: &[Truth]) -> (f64, f64) {
    let tilt = s.iter().map(|x| x.tilt_deg()).fold(0.0, f64::max);
    let (min, _, _) = height_stats(s);
    (tilt, min)
}

/// Stand, 1 s under the standing MPC, then `jump --length 0.6` through the client, in real
/// time with the other core loaded. Prints every status and the robot's fate; returns the
/// final status text and whether the robot ended upright.
fn realtime_mpc_jump(tag: &'static str, failsafe: &str) -> (String, bool) {
    let stack = Stack::start(StackOptions {
        tag,
        realtime: true,
        daemon_args: vec!["--controller".into(), "mpc".into()],
        daemon_config: Some(format!("mode = \"realtime\"\n{RT}[failsafe]\n{failsafe}")),
        chain_fifo: true,
        ..Default::default()
    });
    let load = OtherCoresLoaded::start();
    let out = stack.client_ok(&["stand", "--wait", "60"]);
    eprintln!("[{tag}] kairos stand: {}", out.trim());
    let t_stand = stack.truth_now().expect("truth").t;
    std::thread::sleep(Duration::from_secs(1));
    let before = stack.client_ok(&["status"]);
    eprintln!("[{tag}] 1 s after the stand ramp:\n{before}");
    assert_rt_reported(&before);
    let start = stack.truth_now().expect("truth");

    let wall = Instant::now();
    let jump = stack.client(&["jump", "--length", "0.6", "--wait", "30"]);
    eprintln!(
        "[{tag}] kairos jump --length 0.6 ({:.1} s wall): {} {}{}",
        wall.elapsed().as_secs_f64(),
        jump.status,
        String::from_utf8_lossy(&jump.stdout).trim(),
        String::from_utf8_lossy(&jump.stderr).trim()
    );
    // Whatever the client saw: another 1.5 s of robot time, then the verdict.
    let now = stack.truth_now().expect("truth").t;
    let end = stack.wait_sim_time(now + 1.5, Duration::from_secs(60));
    let status = stack.client_ok(&["status"]);
    drop(load);
    let (tilt, min_h) = worst(&stack.truth_between(t_stand, end.t));
    let (tilt_end, min_h_end) = worst(&stack.truth_between(end.t - 1.0, end.t));
    let upright = min_h_end > 0.15 && tilt_end < 30.0;
    eprintln!(
        "[{tag}] after the jump request: moved {:.3} m forward, {:.3} m left; since the stand: \
         min height {min_h:.3} m, max tilt {tilt:.1} deg; last 1 s: min height {min_h_end:.3} m, \
         max tilt {tilt_end:.1} deg ({})\n{status}",
        end.q[0] - start.q[0],
        end.q[1] - start.q[1],
        if upright { "upright" } else { "FALLEN" }
    );
    let bridge = stack.stop();
    eprintln!("[{tag}] bridge: {}", bridge.trim());
    (status, upright)
}

/// The deployed failsafes: overruns longer than `hold_ms` are a solver failure. With an MPC
/// update above the 2.5 ms period the daemon must fall back to the stand controller, say why,
/// and keep the robot up.
#[test]
#[ignore = "wall-clock study (~15 s); prints deadline misses and the failsafe's action"]
fn realtime_mpc_jump_with_the_other_core_loaded() {
    let (status, upright) = realtime_mpc_jump("rtmpc", "overrun_is_failure = true\n");
    assert!(upright, "the robot fell: {status}");
    if status.contains("failsafe StandFallback") {
        assert!(
            status.contains("deadline overruns") || status.contains("stand controller fallback"),
            "a fallback says why: {status}"
        );
    }
}

/// The same with overruns only counted (never a failure): what the MPC does when every update
/// is late. The only assertion is the fall detector: fallen means damping.
#[test]
#[ignore = "wall-clock study (~15 s); overruns tolerated"]
fn realtime_mpc_jump_overruns_tolerated() {
    let (status, upright) = realtime_mpc_jump("rtlate", "overrun_is_failure = false\n");
    if !upright {
        assert!(
            status.contains("mode Damping") && status.contains("failsafe Damping"),
            "fallen but not damped: {status}"
        );
    }
}
