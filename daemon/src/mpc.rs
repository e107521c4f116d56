//! The MPC-STO (kairos-mpc `JumpMpc`) behind the daemon's `Controller` trait.

use std::sync::mpsc;

use kairos_ipc::{MpcMode, RetryCause};
use kairos_mpc::{JumpMpc, JumpPattern, MpcError, MpcPhase, MpcSettings};
use kairos_ocp::status::SolveStatus;

use crate::config::{DaemonConfig, LoopMode, resolve};
use crate::controller::{
    ControlError, ControlInfo, Controller, JumpRequest, MAX_TS, Policy, StateView,
};

const NAME: &str = "mpc";

/// The jump MPC; jump timing defaults (flying/ground times and their minima) come from
/// `JumpPattern::default()`.
pub struct MpcController {
    mpc: JumpMpc,
    requested: u32,
    sto: bool,
    /// Real time: jumps are prepared off the control thread (`None` in lockstep, which waits).
    prep: Option<Prep>,
}

/// The initial solve of a jump (1–2 s) runs on a SCHED_OTHER helper thread with a spare
/// `JumpMpc`, planned for the state at the request `lead_s` ahead (the robot stands still
/// meanwhile under the standing MPC); the prepared MPC replaces the standing one at the first
/// sample at or after that time, the old one becomes the spare.
struct Prep {
    spare: Option<JumpMpc>,
    lead_s: f64,
    job: Option<Job>,
    /// The process's cores before the control thread pinned itself: the helper runs there.
    helper_cores: Vec<usize>,
    /// The standing MPC's initial solve (`start_nonblocking`) on the helper.
    init: Option<mpsc::Receiver<Prepared>>,
}

/// Runs `solve` on the spare `JumpMpc` on a SCHED_OTHER helper thread on `cores` (it inherits
/// the control thread's pin and priority otherwise, and the MPC updates there would starve it).
fn spawn_helper(
    cores: Vec<usize>,
    mut spare: JumpMpc,
    solve: impl FnOnce(&mut JumpMpc) -> Result<(), MpcError> + Send + 'static,
) -> Result<mpsc::Receiver<Prepared>, ControlError> {
    let (tx, rx) = mpsc::channel();
    std::thread::Builder::new()
        .name("kairosd-prep".into())
        .spawn(move || {
            let demoted = kairos_rt::sched::demote_current_thread(&cores);
            if demoted != kairos_rt::StepStatus::Applied {
                tracing::warn!(
                    ?demoted,
                    "MPC preparation stays on the control thread's core"
                );
            }
            let r = solve(&mut spare);
            let _ = tx.send((spare, r));
        })
        .map_err(|_| ControlError::NotReady {
            controller: NAME,
            reason: "could not start the MPC preparation thread",
        })?;
    Ok(rx)
}

type Prepared = (JumpMpc, Result<(), MpcError>);

struct Job {
    t_start: f64,
    count: u32,
    sto: bool,
    rx: mpsc::Receiver<Prepared>,
    ready: Option<JumpMpc>,
}

/// How late (s) a prepared jump may still start.
const LATE_S: f64 = 0.01;

/// Reads `mpc_config` (or the defaults) and aligns it with the daemon: stand pose, sampling
/// period (`rate_hz`), stage threads (`[pool] n_threads`).
pub fn mpc_settings(cfg: &DaemonConfig) -> Result<MpcSettings, String> {
    let mut s = match &cfg.mpc_config {
        Some(p) => {
            let path = resolve(p);
            let text =
                std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            toml::from_str::<MpcSettings>(&text).map_err(|e| format!("{}: {e}", path.display()))?
        }
        None => MpcSettings::default(),
    };
    s.stand_joints = cfg.stand.pose;
    s.sample_period = 1.0 / cfg.rate_hz;
    s.n_threads = cfg.pool.n_threads;
    s.gains = cfg.mpc_gains;
    // The OCP's worker pool: pinning and SCHED_FIFO of the workers ([pool]).
    s.solver.worker_cores = cfg.pool.worker_cores.clone();
    s.solver.fifo_priority = cfg.pool.fifo_priority;
    s.solver.worker_spin_us = cfg.pool.spin_us;
    s.solver.worker_require_rt = cfg.pool.require_rt;
    s.solver.worker_stack_bytes = cfg.pool.stack_bytes;
    s.solver.worker_prefault_stack_bytes = cfg.pool.prefault_stack_bytes;
    s.validate().map_err(|e| e.to_string())?;
    Ok(s)
}

/// The factory `kairosd` uses for `controller = "mpc"`.
pub fn factory(
    cfg: &DaemonConfig,
    model: kairos_rbd::Model,
) -> Result<Box<dyn Controller>, String> {
    Ok(Box::new(MpcController::new(cfg, model)?))
}

impl MpcController {
    pub fn new(cfg: &DaemonConfig, model: kairos_rbd::Model) -> Result<Self, String> {
        new_controller(cfg, model)
    }
}

fn new_controller(cfg: &DaemonConfig, model: kairos_rbd::Model) -> Result<MpcController, String> {
    let s = mpc_settings(cfg)?;
    let sto = s.sto;
    let prep = match cfg.mode {
        LoopMode::Realtime => Some(Prep {
            spare: Some(JumpMpc::new(model.clone(), s.clone()).map_err(|e| e.to_string())?),
            lead_s: cfg.jump_lead_ms * 1e-3,
            job: None,
            // Built before `sched::apply` pins the control thread (run.rs).
            helper_cores: kairos_rt::sched::allowed_cores(),
            init: None,
        }),
        LoopMode::Lockstep => None,
    };
    let mpc = JumpMpc::new(model, s).map_err(|e| e.to_string())?;
    let workers: Vec<String> = mpc
        .worker_reports()
        .iter()
        .map(|r| {
            format!(
                "core {:?} pin {:?} fifo {:?} {:?}",
                r.core, r.pin, r.fifo_priority, r.fifo
            )
        })
        .collect();
    eprintln!(
        "kairosd: MPC stage pool: {} thread(s); workers: [{}]",
        cfg.pool.n_threads,
        workers.join("; ")
    );
    Ok(MpcController {
        mpc,
        requested: 0,
        sto,
        prep,
    })
}

fn map_err(e: &MpcError) -> ControlError {
    match e {
        MpcError::Solver { .. } => ControlError::Solver {
            controller: NAME,
            reason: "solver status not usable",
        },
        MpcError::BadState { .. } | MpcError::StateLength { .. } => ControlError::NonFinite {
            controller: NAME,
            field: "state",
        },
        MpcError::BadTime { .. } => ControlError::NotReady {
            controller: NAME,
            reason: "time not finite or going backwards",
        },
        MpcError::NotInitialized => ControlError::NotReady {
            controller: NAME,
            reason: "not initialized",
        },
        MpcError::Busy(_) => ControlError::NotReady {
            controller: NAME,
            reason: "a jump is in progress",
        },
        MpcError::Pattern(_) => ControlError::Unsupported {
            controller: NAME,
            what: "this jump pattern (out of range)",
        },
        _ => ControlError::Solver {
            controller: NAME,
            reason: "setup",
        },
    }
}

impl Controller for MpcController {
    fn name(&self) -> &'static str {
        NAME
    }

    fn needs_base_state(&self) -> bool {
        true
    }

    fn start(&mut self, s: &StateView) -> Result<(), ControlError> {
        self.requested = 0;
        self.mpc.init(s.t, &s.q, &s.v).map_err(|e| {
            tracing::warn!(error = %e, "mpc init failed");
            map_err(&e)
        })
    }

    /// Real time: the initial solve (`init_iterations`, tens of ms) runs on the helper with
    /// the spare while the stand controller keeps commanding; lockstep: `start`.
    fn start_nonblocking(&mut self, s: &StateView) -> Result<bool, ControlError> {
        let Some(prep) = self.prep.as_mut() else {
            return self.start(s).map(|()| true);
        };
        let Some(rx) = &prep.init else {
            let Some(spare) = prep.spare.take() else {
                return Err(ControlError::NotReady {
                    controller: NAME,
                    reason: "a jump is being prepared",
                });
            };
            let (t, q, v) = (s.t, s.q, s.v);
            prep.init = Some(spawn_helper(prep.helper_cores.clone(), spare, move |m| {
                m.init(t, &q, &v)
            })?);
            return Ok(false);
        };
        let (mut m, r) = match rx.try_recv() {
            Ok(done) => done,
            Err(mpsc::TryRecvError::Empty) => return Ok(false),
            Err(mpsc::TryRecvError::Disconnected) => {
                prep.init = None;
                return Err(ControlError::Solver {
                    controller: NAME,
                    reason: "the MPC preparation thread died",
                });
            }
        };
        prep.init = None;
        if let Err(e) = r {
            tracing::warn!(error = %e, "mpc init failed");
            prep.spare = Some(m);
            return Err(map_err(&e));
        }
        std::mem::swap(&mut self.mpc, &mut m);
        prep.spare = Some(m);
        self.requested = 0;
        Ok(true)
    }

    fn update(&mut self, s: &StateView, out: &mut Policy) -> Result<ControlInfo, ControlError> {
        self.poll_prepared(s.t);
        let p = match self.mpc.update(s.t, &s.q, &s.v) {
            Ok(p) => *p,
            Err(e) => return Err(map_err(&e)),
        };
        out.tau_ff = p.tau_ff;
        out.q_des = p.q_des;
        out.dq_des = p.dq_des;
        out.kp = p.kp;
        out.kd = p.kd;
        let info = self.mpc.info();
        let (mode, phase, jumps_done) = match info.phase {
            MpcPhase::Standing => (MpcMode::Standing, 0, 0),
            MpcPhase::Jumping { jump_index, phase } => (
                if phase == 2 {
                    MpcMode::Landing
                } else {
                    MpcMode::Jumping
                },
                3 * jump_index + phase as u32,
                jump_index + u32::from(phase == 2),
            ),
            MpcPhase::Landed => (MpcMode::Standing, 0, self.requested),
        };
        let n = info.n_switching_times.min(MAX_TS);
        let mut ts = [0.0; MAX_TS];
        // mpc_status carries switching times relative to now.
        for (d, t) in ts.iter_mut().zip(&info.switching_times[..n]) {
            *d = t - s.t;
        }
        Ok(ControlInfo {
            mode,
            phase,
            iterations: info.iterations,
            kkt_error: info.kkt_error,
            switching_times: ts,
            n_switching_times: n,
            jumps_done,
            sto: self.sto,
            retry_cause: retry_cause(info.retry_cause),
        })
    }

    fn worker_reports(&self) -> Option<&[kairos_rt::ThreadRtReport]> {
        Some(self.mpc.worker_reports())
    }

    fn request_jump(&mut self, s: &StateView, j: &JumpRequest) -> Result<(), ControlError> {
        if self.prep.is_some() {
            return self.prepare_jump(s, j);
        }
        let pattern = JumpPattern {
            forward: j.forward,
            lateral: j.lateral,
            yaw: j.yaw,
            count: j.count,
            sto: j.sto,
            ..JumpPattern::default()
        };
        self.mpc.request_jump(s.t, &pattern).map_err(|e| {
            tracing::warn!(error = %e, "jump request refused by the MPC");
            map_err(&e)
        })?;
        self.requested = j.count;
        self.sto = j.sto;
        Ok(())
    }
}

fn pattern_of(j: &JumpRequest) -> JumpPattern {
    JumpPattern {
        forward: j.forward,
        lateral: j.lateral,
        yaw: j.yaw,
        count: j.count,
        sto: j.sto,
        ..JumpPattern::default()
    }
}

impl MpcController {
    /// Real time: starts the jump's initial solve on a helper thread.
    fn prepare_jump(&mut self, s: &StateView, j: &JumpRequest) -> Result<(), ControlError> {
        let busy = ControlError::NotReady {
            controller: NAME,
            reason: "a jump is being prepared",
        };
        if matches!(self.mpc.info().phase, MpcPhase::Jumping { .. }) {
            return Err(map_err(&MpcError::Busy(self.mpc.info().phase)));
        }
        let prep = self.prep.as_mut().expect("real-time mode");
        if prep.job.is_some() {
            return Err(busy);
        }
        let Some(spare) = prep.spare.take() else {
            return Err(busy);
        };
        let pattern = pattern_of(j);
        let t_start = s.t + prep.lead_s;
        let (q, v) = (s.q, s.v);
        let rx = spawn_helper(prep.helper_cores.clone(), spare, move |m| {
            m.init(t_start, &q, &v)
                .and_then(|()| m.request_jump(t_start, &pattern))
        });
        // A failed spawn consumed the spare: later requests are refused as busy.
        let rx = rx?;
        prep.job = Some(Job {
            t_start,
            count: j.count,
            sto: j.sto,
            rx,
            ready: None,
        });
        tracing::info!(t_start, "jump preparation started");
        Ok(())
    }

    /// Swaps a prepared jump in at its start time (or drops it when late or failed).
    fn poll_prepared(&mut self, t: f64) {
        let Some(prep) = self.prep.as_mut() else {
            return;
        };
        let Some(job) = prep.job.as_mut() else {
            return;
        };
        if job.ready.is_none() {
            match job.rx.try_recv() {
                Ok((m, Ok(()))) => job.ready = Some(m),
                Ok((m, Err(e))) => {
                    tracing::warn!(error = %e, "jump preparation failed; standing on");
                    prep.spare = Some(m);
                    prep.job = None;
                    return;
                }
                Err(mpsc::TryRecvError::Empty) => {
                    if t > job.t_start + LATE_S {
                        tracing::warn!(
                            late_s = t - job.t_start,
                            "jump preparation still running at its start time"
                        );
                    }
                    return;
                }
                Err(mpsc::TryRecvError::Disconnected) => {
                    tracing::warn!("jump preparation thread died");
                    prep.job = None;
                    return;
                }
            }
        }
        // The prepared MPC's clock starts at t_start: it refuses earlier times.
        if t < job.t_start {
            return;
        }
        let job = prep.job.take().expect("checked");
        let mut m = job.ready.expect("checked");
        if t > job.t_start + LATE_S {
            tracing::warn!(
                late_s = t - job.t_start,
                "jump prepared too late for its plan; dropped, standing on"
            );
            prep.spare = Some(m);
            return;
        }
        std::mem::swap(&mut self.mpc, &mut m);
        prep.spare = Some(m);
        self.requested = job.count;
        self.sto = job.sto;
    }

    /// A prepared jump is waiting for its start time or still being solved.
    pub fn preparing(&self) -> bool {
        self.prep.as_ref().is_some_and(|p| p.job.is_some())
    }

    /// Start time of the jump being prepared and whether its solve is done (polls the
    /// helper; the swap itself happens in `update`).
    pub fn prepared(&mut self) -> Option<(f64, bool)> {
        let job = self.prep.as_mut()?.job.as_mut()?;
        if job.ready.is_none()
            && let Ok((m, r)) = job.rx.try_recv()
        {
            if r.is_ok() {
                job.ready = Some(m);
            } else {
                let t = job.t_start;
                let prep = self.prep.as_mut().expect("checked");
                prep.spare = Some(m);
                prep.job = None;
                return Some((t, false));
            }
        }
        Some((job.t_start, job.ready.is_some()))
    }

    pub fn phase(&self) -> MpcPhase {
        self.mpc.info().phase
    }
}

/// The status code of why an update was retried.
fn retry_cause(status: Option<SolveStatus>) -> RetryCause {
    match status {
        None => RetryCause::None,
        Some(SolveStatus::MaxIterations) => RetryCause::MaxIterations,
        Some(SolveStatus::NumericalError) => RetryCause::NumericalError,
        Some(SolveStatus::LineSearchFailed) => RetryCause::LineSearchFailed,
        Some(SolveStatus::Unsolved | SolveStatus::Solved) => RetryCause::Other,
    }
}
