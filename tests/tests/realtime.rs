//! Real-time mode study (not lockstep): a1-sim on the wall clock, bridge at 500 Hz, kairosd at
//! 400 Hz (control thread SCHED_FIFO where permitted), stand controller, with a busy loop on
//! every core but the daemon's. Prints deadline misses and update times; asserts only that the
//! robot stands and the figures are reported. Run:
//! `cargo test -p kairos-loopback --test realtime -- --ignored --nocapture`

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use kairos_loopback::{Stack, StackOptions, height_stats};

#[test]
#[ignore = "wall-clock study (20 s); prints deadline misses"]
fn realtime_stand_with_the_other_core_loaded() {
    let cfg = "mode = \"realtime\"\n[rt]\ncore = 0\nfifo_priority = 80\nlock_memory = true\n";
    let stack = Stack::start(StackOptions {
        tag: "rt",
        realtime: true,
        daemon_config: Some(cfg.into()),
        ..Default::default()
    });
    let busy = Arc::new(AtomicBool::new(true));
    let n = kairos_rt_cores();
    let loaders: Vec<_> = (1..n)
        .map(|c| {
            let b = busy.clone();
            std::thread::spawn(move || {
                // SAFETY: plain sched_setaffinity on this thread.
                unsafe {
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    libc::CPU_SET(c, &mut set);
                    libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
                }
                let mut x = 0u64;
                while b.load(Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    let out = stack.client_ok(&["stand", "--wait", "30"]);
    assert!(out.contains("standing"), "{out}");
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(200));
    }
    let status = stack.client_ok(&["status"]);
    busy.store(false, Ordering::Relaxed);
    for l in loaders {
        l.join().unwrap();
    }
    let t = stack.truth_now().unwrap().t;
    let (min, _, mean) = height_stats(&stack.truth_between(t - 5.0, t));
    eprintln!(
        "realtime study ({} loaded cores):\n{status}\nheight over the last 5 s: mean {mean:.3} m, min {min:.3} m",
        n - 1
    );
    assert!(min > 0.2, "fell: {min:.3} m");
    assert!(status.contains("deadline misses"));
    stack.stop();
}

fn kairos_rt_cores() -> usize {
    // SAFETY: sysconf query.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    n.max(1) as usize
}
