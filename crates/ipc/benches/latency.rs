//! Sample latency between two processes over iceoryx2 shared memory.
//!
//! The parent publishes a `LowState` stamped with CLOCK_MONOTONIC every 1 ms (a 1 kHz bridge);
//! the child receives it and answers with a `JointCommand` whose header stamp is its receive
//! time. One-way latency = child receive time - publish stamp (same system-wide clock);
//! round trip = parent receive time - publish stamp. Child modes: `poll` (busy-polling
//! `receive`) and `event` (sleeps in the listener until notified, like the estimator).
//!
//! Run: `cargo bench -p kairos-ipc --bench latency`. Env: `KAIROS_BENCH_SAMPLES` (default 5000),
//! `KAIROS_BENCH_PIN=split|same` (parent and child on the last two allowed cores, or both on the
//! last one), `KAIROS_BENCH_FIFO=<prio>` (SCHED_FIFO for both, shields from other jobs),
//! `KAIROS_BENCH_MODES=poll,event`. Never combine `same` with `poll` under FIFO (the spinning
//! child would starve the parent).

use kairos_ipc::*;
use kairos_rt::{Histogram, monotonic_ns};
use std::process::{Command, Stdio};
use std::time::Duration;

const CHILD_ENV: &str = "KAIROS_IPC_BENCH_CHILD";
const WARMUP: u32 = 500;

fn rt_setup(which_from_end: usize) {
    // Not allowed_cores(): the child inherits the parent's pin.
    let cores: Vec<usize> = (0..kairos_rt::sched::configured_cores()).collect();
    let last = cores.len() - 1;
    let core = match std::env::var("KAIROS_BENCH_PIN").as_deref() {
        Ok("split") if cores.len() >= 2 => Some(cores[last - which_from_end]),
        Ok("same") => Some(cores[last]),
        _ => None,
    };
    if let Some(c) = core {
        assert_eq!(
            kairos_rt::sched::pin_current_thread(c),
            kairos_rt::StepStatus::Applied
        );
    }
    if let Some(p) = std::env::var("KAIROS_BENCH_FIFO")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        let st = kairos_rt::sched::set_current_thread_fifo(p);
        if which_from_end == 0 {
            eprintln!("bench: pin {core:?}, SCHED_FIFO {p}: {st:?}");
        }
    }
}

fn child(spec: &str) {
    let (mode, prefix) = spec.split_once(':').unwrap();
    rt_setup(1);
    let s = IpcSettings {
        iox_prefix: prefix.into(),
        ..Default::default()
    };
    let bus = Bus::new("bench_pong", &s).unwrap();
    let mut sub = bus.subscriber::<LowState>().unwrap();
    let mut publ = bus.publisher::<JointCommand>().unwrap();
    println!("READY");
    let mut reply = JointCommand::default();
    loop {
        let m = if mode == "event" {
            match sub.receive().unwrap() {
                Some(m) => m,
                None => {
                    sub.wait(Duration::from_millis(500)).unwrap();
                    continue;
                }
            }
        } else {
            match sub.receive().unwrap() {
                Some(m) => m,
                None => {
                    std::hint::spin_loop();
                    continue;
                }
            }
        };
        let t = monotonic_ns();
        if m.tick == u32::MAX {
            return;
        }
        reply.source_stamp_ns = m.header.stamp_ns;
        reply.source_seq = m.header.seq;
        publ.publish(&reply, t).unwrap();
    }
}

fn run(mode: &str, n: u32) {
    let s = IpcSettings::unique_for_test(&format!("bench{mode}"));
    let bus = Bus::new("bench_ping", &s).unwrap();
    let mut publ = bus.publisher::<LowState>().unwrap();
    let mut sub = bus.subscriber::<JointCommand>().unwrap();
    let mut ch = Command::new(std::env::current_exe().unwrap())
        .env(CHILD_ENV, format!("{mode}:{}", s.iox_prefix))
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(ch.stdout.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    assert_eq!(line.trim(), "READY");
    std::thread::sleep(Duration::from_millis(50));

    let mut one_way = Histogram::default();
    let mut rtt = Histogram::default();
    let mut lost = 0u32;
    let mut msg = LowState::default();
    let mut timer = kairos_rt::PeriodicTimer::new(1_000_000);
    for k in 0..(WARMUP + n) {
        timer.wait();
        msg.tick = k;
        let stamp = monotonic_ns();
        let seq = publ.publish(&msg, stamp).unwrap();
        // Busy-wait for the echo of this sample (up to 100 ms).
        let got = loop {
            if let Some(r) = sub.receive().unwrap() {
                if r.source_seq == seq {
                    break Some((r, monotonic_ns()));
                }
            } else if monotonic_ns() - stamp > 100_000_000 {
                break None;
            }
        };
        match got {
            Some((r, t_back)) if k >= WARMUP => {
                one_way.record(r.header.stamp_ns - stamp);
                rtt.record(t_back - stamp);
            }
            Some(_) => {}
            None => lost += 1,
        }
    }
    msg.tick = u32::MAX;
    publ.publish(&msg, monotonic_ns()).unwrap();
    let _ = ch.wait();
    let us = |v: u64| v as f64 / 1e3;
    println!(
        "ipc/latency/{mode}: n={} one-way p50 {:.1} us p99 {:.1} us max {:.1} us | round trip p50 {:.1} us p99 {:.1} us max {:.1} us | lost {lost}",
        one_way.count(),
        us(one_way.quantile(0.5)),
        us(one_way.quantile(0.99)),
        us(one_way.max()),
        us(rtt.quantile(0.5)),
        us(rtt.quantile(0.99)),
        us(rtt.max()),
    );
    drop((publ, sub, bus));
    remove_prefix_leftovers(&s);
}

fn main() {
    if let Ok(spec) = std::env::var(CHILD_ENV) {
        child(&spec);
        return;
    }
    // `cargo test --benches` runs bench targets in test mode: keep that quick.
    let n: u32 = if std::env::args().any(|a| a == "--bench") {
        std::env::var("KAIROS_BENCH_SAMPLES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(5000)
    } else {
        100
    };
    rt_setup(0);
    let modes = std::env::var("KAIROS_BENCH_MODES").unwrap_or_else(|_| "poll,event".into());
    for mode in modes.split(',') {
        run(mode, n);
    }
}
