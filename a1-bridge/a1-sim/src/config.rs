//! `configs/sim.toml`: the simulated A1's endpoint, pacing, start pose, ground-truth sidecar and
//! physics (serde, documented defaults, `validate()`).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use kairos_sim::{NJ, STAND_JOINTS, SettingsError, SimSettings};
use serde::{Deserialize, Serialize};

/// How simulated time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Physics paced by the wall clock at the physics rate; a LowState every control period to the
    /// last client once one is known; the newest LowCmd is applied at each physics step.
    Realtime,
    /// Simulated time advances one control period per valid LowCmd that answers the current
    /// LowState; nothing depends on the wall clock.
    Lockstep,
}

/// Where the robot starts: upright and still, base at the height that puts the lowest foot
/// `clearance` above the floor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StartSettings {
    /// Joint angles in model order (FL, FR, RL, RR; hip, thigh, calf), rad.
    pub joints: [f64; NJ],
    /// m
    pub clearance: f64,
}

impl Default for StartSettings {
    fn default() -> Self {
        Self {
            joints: STAND_JOINTS,
            clearance: 0.001,
        }
    }
}

/// Ground truth sidecar (used until the iceoryx2 bus carries a ground-truth topic).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TruthSettings {
    /// Send one [`crate::TruthSample`] datagram per control period to this address.
    pub udp: Option<SocketAddr>,
    /// Append one CSV row per control period to this file.
    pub csv: Option<PathBuf>,
}

/// The whole a1-sim configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// The robot's low-level endpoint; replies go from this socket (PROTOCOL.md §1.2 S1).
    pub bind: SocketAddr,
    pub mode: Mode,
    /// LowState rate = control rate, Hz. A period that is not a whole number of physics steps
    /// alternates (400 Hz at 1 ms: 3, 2, 3, 2 steps), as the in-process closed loop does.
    pub state_rate_hz: f64,
    /// Stop after this much simulated time, s (0 = run until stopped).
    pub duration_s: f64,
    /// URDF; relative paths are taken from the repository root.
    pub urdf: PathBuf,
    pub start: StartSettings,
    pub truth: TruthSettings,
    pub physics: SimSettings,
    /// Lockstep: wall time (ms) without a valid LowCmd, once started, after which the robot is
    /// kept safe like the real one whose controller died: motors damp (`timeout_damping_kd`, no
    /// torque) and simulated time runs on at the control rate until a LowCmd arrives. 0 = off.
    pub client_timeout_ms: f64,
    /// Damping gain (N m s/rad) applied on a client timeout.
    pub timeout_damping_kd: f64,
    /// Real time of the simulation thread (pin, SCHED_FIFO, mlockall): in real-time studies the
    /// simulated robot must not be starved by the controller it stands in for.
    pub rt: kairos_rt::RtSettings,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:8007".parse().expect("literal address"),
            mode: Mode::Lockstep,
            state_rate_hz: 500.0,
            duration_s: 0.0,
            urdf: "configs/a1/a1.urdf".into(),
            start: StartSettings::default(),
            truth: TruthSettings::default(),
            physics: SimSettings::default(),
            client_timeout_ms: 2000.0,
            timeout_damping_kd: 4.0,
            rt: kairos_rt::RtSettings::default(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("`{field}` = {value}: {reason}")]
    Invalid {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("physics: {0}")]
    Physics(#[from] SettingsError),
    #[error("rt: {0}")]
    Rt(#[from] kairos_rt::RtError),
}

impl SimConfig {
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.into(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.display().to_string(),
            source: e,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Physics steps per control period (real; 2.5 at 400 Hz and 1 ms).
    pub fn period_in_steps(&self) -> f64 {
        1.0 / (self.state_rate_hz * self.physics.timestep)
    }

    /// Most physics steps in one control period (the IMU averaging window).
    pub fn steps_per_period(&self) -> usize {
        let s = self.period_in_steps();
        // A whole number within rounding stays itself.
        if (s - s.round()).abs() < 1e-9 {
            s.round() as usize
        } else {
            s.ceil() as usize
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        self.physics.validate()?;
        self.rt.validate()?;
        let r = self.state_rate_hz;
        if !(r.is_finite() && (100.0..=1000.0).contains(&r)) {
            return Err(ConfigError::Invalid {
                field: "state_rate_hz",
                value: r,
                reason: "must be in [100, 1000] Hz (PROTOCOL.md §1)",
            });
        }
        if self.period_in_steps() < 1.0 - 1e-9 {
            return Err(ConfigError::Invalid {
                field: "state_rate_hz",
                value: r,
                reason: "the control period must be at least one physics timestep",
            });
        }
        let d = self.duration_s;
        if !(d.is_finite() && d >= 0.0) {
            return Err(ConfigError::Invalid {
                field: "duration_s",
                value: d,
                reason: "must be >= 0",
            });
        }
        let c = self.start.clearance;
        if !(c.is_finite() && (0.0..1.0).contains(&c)) {
            return Err(ConfigError::Invalid {
                field: "start.clearance",
                value: c,
                reason: "must be in [0, 1) m",
            });
        }
        let t = self.client_timeout_ms;
        if !(t.is_finite() && (0.0..=600_000.0).contains(&t)) {
            return Err(ConfigError::Invalid {
                field: "client_timeout_ms",
                value: t,
                reason: "must be in [0, 600000] ms (0 = off)",
            });
        }
        let kd = self.timeout_damping_kd;
        if !(kd.is_finite() && (0.0..=50.0).contains(&kd)) {
            return Err(ConfigError::Invalid {
                field: "timeout_damping_kd",
                value: kd,
                reason: "must be in [0, 50] N m s/rad",
            });
        }
        if let Some(&bad) = self.start.joints.iter().find(|j| !j.is_finite()) {
            return Err(ConfigError::Invalid {
                field: "start.joints",
                value: bad,
                reason: "must be finite",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn committed_config_is_the_default_and_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/sim.toml");
        let cfg = SimConfig::from_file(&path).unwrap();
        assert_eq!(cfg, SimConfig::default());
        assert_eq!(cfg.steps_per_period(), 2);
    }

    #[test]
    fn rt_section_is_read_and_checked() {
        let cfg = SimConfig::from_toml_str("[rt]\ncore = 0\nfifo_priority = 86", "t").unwrap();
        assert_eq!((cfg.rt.core, cfg.rt.fifo_priority), (Some(0), Some(86)));
        let err = SimConfig::from_toml_str("[rt]\nfifo_priority = 120", "t").unwrap_err();
        assert!(
            matches!(err, ConfigError::Rt(kairos_rt::RtError::BadPriority(120))),
            "{err}"
        );
    }

    #[test]
    fn bad_fields_are_named() {
        let err = SimConfig::from_toml_str("state_rate_hz = 90.0", "t").unwrap_err();
        assert!(
            matches!(
                err,
                ConfigError::Invalid {
                    field: "state_rate_hz",
                    ..
                }
            ),
            "{err}"
        );
        let err = SimConfig::from_toml_str("[physics]\ntimestep = -1.0", "t").unwrap_err();
        assert!(
            matches!(
                err,
                ConfigError::Physics(SettingsError::BadValue {
                    field: "timestep",
                    ..
                })
            ),
            "{err}"
        );
        let err = SimConfig::from_toml_str("mdoe = \"lockstep\"", "t").unwrap_err();
        assert!(err.to_string().contains("mdoe"), "{err}");
        let cfg =
            SimConfig::from_toml_str("mode = \"realtime\"\nstate_rate_hz = 1000.0", "t").unwrap();
        assert_eq!((cfg.mode, cfg.steps_per_period()), (Mode::Realtime, 1));
        let err =
            SimConfig::from_toml_str("state_rate_hz = 1000.0\n[physics]\ntimestep = 0.002", "t")
                .unwrap_err();
        assert!(err.to_string().contains("at least one physics"), "{err}");
        let cfg = SimConfig::from_toml_str("state_rate_hz = 400.0", "t").unwrap();
        assert_eq!((cfg.period_in_steps(), cfg.steps_per_period()), (2.5, 3));
        let err = SimConfig::from_toml_str("client_timeout_ms = -1.0", "t").unwrap_err();
        assert!(err.to_string().contains("client_timeout_ms"), "{err}");
        let err = SimConfig::from_toml_str("timeout_damping_kd = 1e3", "t").unwrap_err();
        assert!(err.to_string().contains("timeout_damping_kd"), "{err}");
    }
}
