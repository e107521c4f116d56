//! The process: configuration, model, pool, real-time setup, iceoryx2 ports, the loop.
//!
//! Order (ipc-rt.md §3.2): load everything and build the controllers from the unpinned
//! SCHED_OTHER main thread (the MPC's OCP solver spawns its fixed worker pool there, so the
//! workers do not inherit the control thread's pin and priority), then make the main thread
//! the control thread (`sched::apply`: pin, SCHED_FIFO, mlockall, each degrading with a
//! warning), open the ports on it (they are `!Send`), tell systemd `READY=1`, loop.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use kairos_ipc::{Bus, CommandMode, IpcError, JointCommand, MpcStatus, RobotState};
use kairos_rt::{PeriodicTimer, RtError};

use crate::config::{ConfigError, ControllerKind, DaemonConfig, LoopMode};
use crate::controller::{Controller, StateView};
use crate::notify::{SdNotify, spawn_watchdog, watchdog_interval};
use crate::stand::StandController;
use crate::supervisor::{Output, Supervisor, SupervisorSettings};

/// Start-up failures; each says which part failed.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error("config: {0}")]
    Config(#[from] ConfigError),
    #[error("ipc: {0}")]
    Ipc(#[from] IpcError),
    #[error("real time: {0}")]
    Rt(#[from] RtError),
    #[error("mpc: {0}")]
    Mpc(String),
}

/// Builds the MPC controller (`controller = "mpc"`); `[pool] n_threads` sizes its stage pool.
pub type MpcFactory = fn(&DaemonConfig, kairos_rbd::Model) -> Result<Box<dyn Controller>, String>;

/// What the run did.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunSummary {
    pub cycles: u64,
    pub deadline_misses: u64,
    pub compute_p50_ns: u64,
    pub compute_p99_ns: u64,
    pub compute_max_ns: u64,
    pub compute_cpu_p50_ns: u64,
    pub compute_cpu_p99_ns: u64,
    /// Misses with the thread CPU time alone over the budget.
    pub cpu_misses: u64,
}

fn to_command(out: &Output, state: Option<&StateView>) -> JointCommand {
    JointCommand {
        source_stamp_ns: state.map_or(0, |s| s.stamp_ns),
        source_seq: state.map_or(0, |s| s.seq),
        q_des: out.policy.q_des,
        dq_des: out.policy.dq_des,
        tau_ff: out.policy.tau_ff,
        kp: out.policy.kp,
        kd: out.policy.kd,
        mode: out.mode as u8,
        ..Default::default()
    }
}

/// Runs the daemon until `stop` is set.
pub fn run(
    cfg: &DaemonConfig,
    stop: &'static AtomicBool,
    mpc_factory: Option<MpcFactory>,
) -> Result<RunSummary, DaemonError> {
    let model = cfg.load_model()?;
    // Built before the control thread goes FIFO: pool workers spawn unpinned (ipc-rt.md §4.3).
    let mpc = match cfg.controller {
        ControllerKind::Stand => None,
        ControllerKind::Mpc => {
            let f = mpc_factory.ok_or_else(|| {
                DaemonError::Mpc("this kairosd was built without the MPC controller".into())
            })?;
            Some(f(cfg, model).map_err(DaemonError::Mpc)?)
        }
    };
    let mut sup = Supervisor::new(
        SupervisorSettings::from_config(cfg),
        StandController::new(cfg.stand.clone()),
        mpc,
    );

    let rt = kairos_rt::sched::apply(&cfg.rt)?;
    sup.set_control_rt(rt);
    let bus = Bus::new("kairosd", &cfg.ipc)?;
    let mut states = bus.subscriber::<RobotState>()?;
    let mut commands = bus.publisher::<JointCommand>()?;
    let mut status_pub = bus.publisher::<MpcStatus>()?;
    let mut server = bus.request_server()?;

    let rt_state = format!(
        "rt: fifo {:?} pin {:?} mlock {:?} preempt_rt {}",
        rt.thread.fifo, rt.thread.pin, rt.mlock, rt.preempt_rt
    );
    eprintln!(
        "kairosd: {:?} mode, controller {:?}, {} Hz, prefix {} / {}; {rt_state}",
        cfg.mode, cfg.controller, cfg.rate_hz, cfg.ipc.iox_prefix, cfg.ipc.service_prefix
    );
    let heartbeat = Arc::new(AtomicU64::new(0));
    let notify = SdNotify::from_env()
        .map_err(|e| DaemonError::Mpc(format!("NOTIFY_SOCKET: {e}")))?
        .map(Arc::new);
    let _watchdog = match (&notify, watchdog_interval()) {
        (Some(n), Some(iv)) => Some(
            spawn_watchdog(n.clone(), iv, heartbeat.clone(), stop)
                .map_err(|e| DaemonError::Mpc(format!("watchdog thread: {e}")))?,
        ),
        _ => None,
    };
    if let Some(n) = &notify {
        let _ = n.send(&format!(
            "READY=1\nSTATUS=waiting for robot state; {rt_state}"
        ));
    }

    let wait = Duration::from_secs_f64(cfg.wait_ms * 1e-3);
    let mut latest: Option<StateView> = None;
    let mut cycle: u64 = 0;
    let mut status = MpcStatus::default();
    match cfg.mode {
        LoopMode::Lockstep => {
            let mut truth = match cfg.diag.truth_udp {
                Some(a) => {
                    eprintln!("kairosd: DIAGNOSIS: controlling from a1-sim ground truth ({a})");
                    Some(
                        crate::diag::TruthSource::bind(a)
                            .map_err(|e| DaemonError::Mpc(format!("diag.truth_udp {a}: {e}")))?,
                    )
                }
                None => None,
            };
            // The command computed from the previous state (feedback_delay).
            let mut pending: Option<JointCommand> = None;
            while !stop.load(Ordering::Relaxed) {
                heartbeat.fetch_add(1, Ordering::Relaxed);
                let now = latest.map_or(0, |s| s.stamp_ns);
                server.poll(|req| sup.handle(now, req))?;
                let Some(rs) = states.receive_newest()? else {
                    // SIGTERM interrupts the wait: that is a stop, not an error.
                    if let Err(e) = states.wait(wait) {
                        if stop.load(Ordering::Relaxed) {
                            break;
                        }
                        return Err(e.into());
                    }
                    continue;
                };
                let mut s = StateView::from_sample(&rs);
                if let Some(tr) = truth.as_mut() {
                    tr.substitute(&mut s, Duration::from_millis(200))
                        .map_err(|e| DaemonError::Mpc(format!("diag.truth_udp: {e}")))?;
                }
                latest = Some(s);
                let out = sup.step(s.stamp_ns, Some(&s));
                let fresh = to_command(&out, Some(&s));
                let answer = if cfg.lockstep.feedback_delay {
                    let prev = pending.replace(fresh).unwrap_or(fresh);
                    // Damping is never delayed.
                    if fresh.mode == CommandMode::Damping as u8 {
                        fresh
                    } else {
                        JointCommand {
                            source_stamp_ns: s.stamp_ns,
                            source_seq: s.seq,
                            ..prev
                        }
                    }
                } else {
                    fresh
                };
                // Stamped with the state's time: the bridge takes it as the answer to it.
                commands.publish(&answer, s.stamp_ns)?;
                cycle += 1;
                if cycle % cfg.status_every as u64 == 0 {
                    status = sup.status(s.stamp_ns);
                    status_pub.publish(&status, s.stamp_ns)?;
                }
            }
        }
        LoopMode::Realtime => {
            let mut timer = PeriodicTimer::new(cfg.period_ns());
            while !stop.load(Ordering::Relaxed) {
                let tick = timer.wait();
                heartbeat.fetch_add(1, Ordering::Relaxed);
                sup.record_tick(&tick);
                if let Some(rs) = states.receive_newest()? {
                    latest = Some(StateView::from_sample(&rs));
                }
                let now = kairos_rt::monotonic_ns();
                let out = sup.step(now, latest.as_ref());
                commands.publish(&to_command(&out, latest.as_ref()), now)?;
                cycle += 1;
                if cycle % cfg.status_every as u64 == 0 {
                    status = sup.status(now);
                    status_pub.publish(&status, now)?;
                }
                server.poll(|req| sup.handle(now, req))?;
            }
        }
    }
    let _ = status;
    if let Some(n) = &notify {
        let _ = n.send("STOPPING=1");
    }
    let d = sup.monitor().summary();
    Ok(RunSummary {
        cycles: d.cycles,
        deadline_misses: d.misses,
        compute_p50_ns: d.compute_p50_ns,
        compute_p99_ns: d.compute_p99_ns,
        compute_max_ns: d.compute_max_ns,
        compute_cpu_p50_ns: d.compute_cpu_p50_ns,
        compute_cpu_p99_ns: d.compute_cpu_p99_ns,
        cpu_misses: d.cpu_misses,
    })
}
