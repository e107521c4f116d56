//! The MPC-STO (kairos-mpc `JumpMpc`) behind the daemon's `Controller` trait.

use kairos_ipc::MpcMode;
use kairos_mpc::{JumpMpc, JumpPattern, MpcError, MpcPhase, MpcSettings};

use crate::config::{DaemonConfig, resolve};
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
}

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
    s.validate().map_err(|e| e.to_string())?;
    Ok(s)
}

/// The factory `kairosd` uses for `controller = "mpc"`.
pub fn factory(
    cfg: &DaemonConfig,
    model: kairos_rbd::Model,
) -> Result<Box<dyn Controller>, String> {
    let s = mpc_settings(cfg)?;
    let sto = s.sto;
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
    Ok(Box::new(MpcController {
        mpc,
        requested: 0,
        sto,
    }))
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

    fn update(&mut self, s: &StateView, out: &mut Policy) -> Result<ControlInfo, ControlError> {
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
        })
    }

    fn request_jump(&mut self, s: &StateView, j: &JumpRequest) -> Result<(), ControlError> {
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
