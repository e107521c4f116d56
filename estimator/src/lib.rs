//! State estimator process: subscribes to `low_state`, runs one estimator step per sample and
//! publishes `robot_state`. The algorithms are in `kairos-estimation`; this is wiring only.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use kairos_estimation::{
    Estimator, EstimatorOutput, EstimatorSettings, EstimatorStatus, LegEvent, LowStateSample,
    RbdLegs, RbdLegsError, SettingsError,
};
use kairos_ipc::{Bus, IpcError, IpcSettings, LinkStatus, LowState, RobotState};
use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProcessConfig {
    /// URDF of the robot (relative paths are taken from the working directory).
    pub urdf: PathBuf,
    /// Wait per poll for new low states (ms); the loop also checks the stop flag this often.
    pub wait_ms: u64,
    pub estimator: EstimatorSettings,
    pub ipc: IpcSettings,
    /// The loop thread: pin, SCHED_FIFO, mlockall (default: none; degrades with a warning).
    pub rt: kairos_rt::RtSettings,
}

impl Default for ProcessConfig {
    fn default() -> Self {
        Self {
            urdf: PathBuf::from("configs/a1/a1.urdf"),
            wait_ms: 10,
            estimator: EstimatorSettings::default(),
            ipc: IpcSettings::default(),
            rt: kairos_rt::RtSettings::default(),
        }
    }
}

#[derive(Debug, Error)]
pub enum ProcessError {
    #[error("reading {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("parsing {path}: {source}")]
    Toml {
        path: String,
        source: toml::de::Error,
    },
    #[error(transparent)]
    Settings(#[from] SettingsError),
    #[error(transparent)]
    Legs(#[from] RbdLegsError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Rt(#[from] kairos_rt::RtError),
}

impl ProcessConfig {
    pub fn load(path: &Path) -> Result<Self, ProcessError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ProcessError::Io {
            path: p.clone(),
            source,
        })?;
        let cfg: Self =
            toml::from_str(&text).map_err(|source| ProcessError::Toml { path: p, source })?;
        cfg.estimator.validate()?;
        Ok(cfg)
    }
}

/// Low state (ns stamps, `tau_est`) to an estimator sample (s).
pub fn sample_from(ls: &LowState) -> LowStateSample {
    LowStateSample {
        stamp: ls.header.stamp_ns as f64 * 1e-9,
        gyro: ls.gyro,
        accel: ls.accel,
        q: ls.q,
        dq: ls.dq,
        tau: ls.tau_est,
    }
}

/// Builds `robot_state` samples; remembers the latest touch-down and landing stamps.
#[derive(Clone, Debug, Default)]
pub struct StateWriter {
    touchdown_ns: [u64; 4],
    landing_ns: u64,
}

fn ns(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}

impl StateWriter {
    pub fn write(&mut self, out: &EstimatorOutput, src: &LowState) -> RobotState {
        let mut rs = RobotState {
            source_stamp_ns: src.header.stamp_ns,
            source_seq: src.header.seq,
            ..Default::default()
        };
        rs.q = out.q;
        rs.v = out.v;
        rs.contact_probability = out.contact_probability;
        for j in 0..4 {
            if let LegEvent::TouchDown { stamp } = out.leg_events[j] {
                self.touchdown_ns[j] = ns(stamp);
                rs.touchdown[j] = 1;
            }
            if out.contact[j] {
                rs.contact_mask |= 1 << j;
            }
        }
        // The robot-level touch-down (first two feet down after a flight) is the landing the
        // jump MPC reacts to.
        if let Some(t) = out.robot_events.touchdown {
            self.landing_ns = ns(t);
            rs.landing = 1;
        }
        rs.touchdown_stamp_ns = self.touchdown_ns;
        rs.landing_stamp_ns = self.landing_ns;
        rs.status = match (out.status, out.healthy) {
            (_, false) => kairos_ipc::EstimatorStatus::Diverged,
            (EstimatorStatus::Calibrating, _) => kairos_ipc::EstimatorStatus::Calibrating,
            (EstimatorStatus::Running, _) => kairos_ipc::EstimatorStatus::Running,
        } as u8;
        for k in 0..3 {
            rs.orientation_std[k] = out.cov_diag[k].max(0.0).sqrt();
            rs.velocity_std[k] = out.cov_diag[3 + k].max(0.0).sqrt();
            rs.position_std[k] = out.cov_diag[6 + k].max(0.0).sqrt();
        }
        rs
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunStats {
    pub samples: u64,
    pub published: u64,
    /// Samples the bridge marked `LinkStatus::Lost` (republished stale states), not integrated.
    pub skipped_lost: u64,
}

/// Runs until `stop` is set (or `max_samples` low states were processed).
pub fn run(
    cfg: &ProcessConfig,
    stop: &AtomicBool,
    max_samples: Option<u64>,
) -> Result<RunStats, ProcessError> {
    run_with(cfg, stop, max_samples, None)
}

/// [`run`] with systemd: `READY=1` once the ports are open, one heartbeat per loop iteration
/// (the watchdog pings only while it advances).
pub fn run_with(
    cfg: &ProcessConfig,
    stop: &AtomicBool,
    max_samples: Option<u64>,
    notifier: Option<&kairos_rt::notify::Notifier>,
) -> Result<RunStats, ProcessError> {
    let legs = RbdLegs::from_urdf_file(&cfg.urdf)?;
    let mut est = Estimator::new(cfg.estimator.clone(), legs)?;
    // The calling thread is the loop thread.
    let rt = kairos_rt::sched::apply(&cfg.rt)?;
    if cfg.rt != kairos_rt::RtSettings::default() {
        tracing::info!(
            fifo = ?rt.thread.fifo,
            pin = ?rt.thread.pin,
            mlock = ?rt.mlock,
            "estimator real time"
        );
    }
    let bus = Bus::new("estimator", &cfg.ipc)?;
    let mut sub = bus.subscriber::<LowState>()?;
    let mut publ = bus.publisher::<RobotState>()?;
    let mut writer = StateWriter::default();
    let mut stats = RunStats::default();
    let wait = Duration::from_millis(cfg.wait_ms.max(1));
    if let Some(n) = notifier {
        n.send("READY=1\nSTATUS=waiting for low_state");
    }
    while !stop.load(Ordering::Relaxed) {
        if let Some(n) = notifier {
            n.beat();
        }
        if max_samples.is_some_and(|m| stats.samples >= m) {
            break;
        }
        // SIGTERM interrupts the wait: that is a stop, not an error.
        if let Err(e) = sub.wait(wait) {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            return Err(e.into());
        }
        // Every sample is integrated, not only the newest.
        while let Some(ls) = sub.receive()? {
            // The bridge republishes its last state once with `Lost` when the robot falls silent:
            // not a new measurement.
            if ls.link == LinkStatus::Lost as u8 {
                stats.skipped_lost += 1;
                continue;
            }
            let out = est.step(&sample_from(&ls), None);
            let rs = writer.write(out, &ls);
            publ.publish(&rs, ls.header.stamp_ns)?;
            stats.samples += 1;
            stats.published += 1;
            if out.robot_events.touchdown.is_some() {
                tracing::info!(stamp = ls.header.stamp_ns, "landing detected");
            }
        }
    }
    Ok(stats)
}
