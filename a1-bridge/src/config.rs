//! Bridge configuration (`configs/bridge.toml`): serde with defaults, `validate()`, and errors
//! that name the field.

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::Path;

use serde::{Deserialize, Serialize};

use kairos_ipc::IpcSettings;
use kairos_rt::RtSettings;

use crate::safety::SafetySettings;

/// An IP address and UDP port.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Endpoint {
    pub address: IpAddr,
    pub port: u16,
}

impl Endpoint {
    pub fn socket_addr(&self) -> SocketAddr {
        SocketAddr::new(self.address, self.port)
    }
}

/// How the send loop is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopMode {
    /// Send one LowCmd every `1 / rate_hz` on the monotonic clock; publish each LowState on
    /// arrival. Time for the watchdog is `CLOCK_MONOTONIC`.
    Realtime,
    /// Answer each valid LowState with exactly one LowCmd. Time for the watchdog and for the
    /// published stamps is the robot's `tick` (µs, unwrapped), i.e. simulated time.
    Lockstep,
}

/// Lockstep-only settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LockstepSettings {
    /// Wall time (ms) to wait, per LowState, for a command no older than `max_command_age_ms`
    /// in simulated time before answering anyway. 0 answers at once with the newest command.
    pub command_wait_ms: f64,
    /// Simulated-time age (ms) a command may have for the wait above to end.
    pub max_command_age_ms: f64,
    /// Resend the last LowCmd when no valid LowState arrived for this long (ms): the robot
    /// side speaks only after a first command (PROTOCOL.md §1.2 S4).
    pub hello_interval_ms: f64,
    /// Wall time (ms) without a valid LowState after which `low_state` reports the link
    /// `Lost` (lockstep: simulated time may run slower than wall time, so this is long).
    pub link_timeout_ms: f64,
}

impl Default for LockstepSettings {
    fn default() -> Self {
        Self {
            command_wait_ms: 0.0,
            max_command_age_ms: 2.5,
            hello_interval_ms: 200.0,
            link_timeout_ms: 1000.0,
        }
    }
}

/// The whole bridge configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// The robot's low-level endpoint; the only accepted source. Default 192.168.123.10:8007.
    pub robot: Endpoint,
    /// Local bind. Default 0.0.0.0:8080 (the SDK's client port).
    pub local: Endpoint,
    /// Send rate in real-time mode, 500–1000 Hz. Default 500 (the SDK examples).
    pub rate_hz: f64,
    pub mode: LoopMode,
    pub lockstep: LockstepSettings,
    /// iceoryx2 prefixes (`kairos-ipc`). `handle_signals` is ignored: the bridge handles
    /// SIGINT/SIGTERM itself to send its stop frames.
    pub ipc: IpcSettings,
    /// Real-time request for the loop thread (`kairos-rt`); degrades with a warning.
    pub rt: RtSettings,
    pub safety: SafetySettings,
    /// Damping LowCmds sent (one per period) on SIGINT/SIGTERM before exiting.
    pub shutdown_damping_frames: u32,
    /// Real time: no valid LowState for this long (ms) -> `low_state` reports the link `Lost`
    /// (once, repeating the last state); the next valid state reports it `Up` again.
    pub link_timeout_ms: f64,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            robot: Endpoint {
                address: IpAddr::V4(Ipv4Addr::new(192, 168, 123, 10)),
                port: 8007,
            },
            local: Endpoint {
                address: IpAddr::V4(Ipv4Addr::UNSPECIFIED),
                port: 8080,
            },
            rate_hz: 500.0,
            mode: LoopMode::Realtime,
            lockstep: LockstepSettings::default(),
            ipc: IpcSettings::default(),
            rt: RtSettings::default(),
            safety: SafetySettings::default(),
            shutdown_damping_frames: 10,
            link_timeout_ms: 20.0,
        }
    }
}

/// A configuration that cannot be read or used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
}

fn invalid(field: &str, reason: &str) -> Result<(), ConfigError> {
    Err(ConfigError::Invalid {
        field: field.into(),
        reason: reason.into(),
    })
}

impl BridgeConfig {
    /// Parses TOML (`origin` names the source in errors) and validates.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.into(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.robot.address.is_unspecified() || self.robot.address.is_multicast() {
            return invalid("robot.address", "must be one unicast address");
        }
        if self.robot.port == 0 {
            return invalid("robot.port", "must not be 0");
        }
        if self.robot.address.is_ipv4() != self.local.address.is_ipv4() {
            return invalid(
                "local.address",
                "must be the same IP version as robot.address",
            );
        }
        if !(500.0..=1000.0).contains(&self.rate_hz) {
            return invalid("rate_hz", "must be in [500, 1000] Hz");
        }
        let l = &self.lockstep;
        if !(0.0..=10_000.0).contains(&l.command_wait_ms) {
            return invalid("lockstep.command_wait_ms", "must be in [0, 10000] ms");
        }
        if !(l.max_command_age_ms >= 0.0 && l.max_command_age_ms <= self.safety.command_timeout_ms)
        {
            return invalid(
                "lockstep.max_command_age_ms",
                "must be in [0, safety.command_timeout_ms]",
            );
        }
        if !(l.hello_interval_ms >= 1.0 && l.hello_interval_ms <= 10_000.0) {
            return invalid("lockstep.hello_interval_ms", "must be in [1, 10000] ms");
        }
        if !(l.link_timeout_ms >= 1.0 && l.link_timeout_ms <= 600_000.0) {
            return invalid("lockstep.link_timeout_ms", "must be in [1, 600000] ms");
        }
        if !(self.link_timeout_ms * 1e6 >= 2.0 * self.period_ns() as f64
            && self.link_timeout_ms <= 60_000.0)
        {
            return invalid(
                "link_timeout_ms",
                "must be at least two send periods and at most 60000 ms",
            );
        }
        if let Err(e) = self.ipc.validate() {
            return Err(ConfigError::Invalid {
                field: "ipc".into(),
                reason: e.to_string(),
            });
        }
        if let Some(p) = self.rt.fifo_priority
            && !(1..=98).contains(&p)
        {
            return invalid("rt.fifo_priority", "must be in 1..=98");
        }
        if self.shutdown_damping_frames > 1000 {
            return invalid("shutdown_damping_frames", "must be at most 1000");
        }
        self.safety.validate().map_err(|e| ConfigError::Invalid {
            field: format!("safety.{}", e.field),
            reason: e.reason,
        })
    }

    /// Send period in real-time mode (ns).
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}
