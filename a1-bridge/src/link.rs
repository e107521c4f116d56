//! The bridge's transport-free core: source filtering, decode, safety, encode, counters.
//!
//! [`BridgeCore::on_datagram`] is the only way received bytes enter the bridge; a datagram is
//! decoded only if it comes from the configured robot endpoint and passes length, CRC and
//! header checks. [`BridgeCore::make_command`] runs the safety layer and encodes a LowCmd.

use std::net::SocketAddr;

use crate::order::{NUM_JOINTS, NUM_LEGS, joints_sdk_to_model, legs_sdk_to_model};
use crate::safety::{SafetyLayer, SafetyStatus, TimedCommand};
use crate::wire::{DecodeError, LOW_CMD_LEN, LowCmd, LowState};

/// Receive-side and send-side counters, monotonic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkCounters {
    /// Datagrams handed to `on_datagram`.
    pub rx_datagrams: u64,
    /// Valid LowStates.
    pub rx_ok: u64,
    /// Dropped: source address or port is not the robot.
    pub rx_wrong_source: u64,
    /// Dropped: wrong length.
    pub rx_bad_length: u64,
    /// Dropped: CRC mismatch.
    pub rx_crc_errors: u64,
    /// Dropped: `levelFlag` not low level.
    pub rx_bad_header: u64,
    /// LowCmds encoded.
    pub tx_encoded: u64,
}

impl LinkCounters {
    /// All dropped datagrams.
    pub fn rx_dropped(&self) -> u64 {
        self.rx_wrong_source + self.rx_bad_length + self.rx_crc_errors + self.rx_bad_header
    }
}

/// Why a datagram was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Drop {
    #[error("datagram from {got}, expected the robot at {expected}")]
    WrongSource {
        got: SocketAddr,
        expected: SocketAddr,
    },
    #[error(transparent)]
    Decode(#[from] DecodeError),
}

/// The robot state in model order (FL, FR, RL, RR), as the bridge publishes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelLowState {
    /// Motion-controller tick (µs per the A1 headers).
    pub tick: u32,
    /// IMU orientation w, x, y, z.
    pub quaternion: [f64; 4],
    /// rad/s.
    pub gyroscope: [f64; 3],
    /// m/s².
    pub accelerometer: [f64; 3],
    pub rpy: [f64; 3],
    pub imu_temperature: i8,
    pub q: [f64; NUM_JOINTS],
    pub dq: [f64; NUM_JOINTS],
    /// Integer rad/s² as sent by the robot.
    pub ddq: [f64; NUM_JOINTS],
    pub tau_est: [f64; NUM_JOINTS],
    pub motor_temperature: [i8; NUM_JOINTS],
    pub motor_mode: [u8; NUM_JOINTS],
    /// Raw sensor units, legs FL, FR, RL, RR.
    pub foot_force: [f64; NUM_LEGS],
    pub foot_force_est: [f64; NUM_LEGS],
    /// Handheld remote bytes relayed by the robot (PROTOCOL.md §4.5).
    pub wireless_remote: [u8; 40],
}

impl ModelLowState {
    /// Reorders a decoded LowState (SDK order) into model order.
    pub fn from_wire(s: &LowState) -> Self {
        let sdk = |f: fn(&crate::wire::MotorState) -> f64| -> [f64; NUM_JOINTS] {
            joints_sdk_to_model(&std::array::from_fn(|k| f(&s.motors[k])))
        };
        let f64s = |a: &[f32]| -> [f64; 3] { std::array::from_fn(|i| a[i] as f64) };
        Self {
            tick: s.tick,
            quaternion: std::array::from_fn(|i| s.imu.quaternion[i] as f64),
            gyroscope: f64s(&s.imu.gyroscope),
            accelerometer: f64s(&s.imu.accelerometer),
            rpy: f64s(&s.imu.rpy),
            imu_temperature: s.imu.temperature,
            q: sdk(|m| m.q as f64),
            dq: sdk(|m| m.dq as f64),
            ddq: sdk(|m| m.ddq as f64),
            tau_est: sdk(|m| m.tau_est as f64),
            motor_temperature: joints_sdk_to_model(&std::array::from_fn(|k| {
                s.motors[k].temperature
            })),
            motor_mode: joints_sdk_to_model(&std::array::from_fn(|k| s.motors[k].mode)),
            foot_force: legs_sdk_to_model(&s.foot_force.map(|f| f as f64)),
            foot_force_est: legs_sdk_to_model(&s.foot_force_est.map(|f| f as f64)),
            wireless_remote: s.wireless_remote,
        }
    }
}

/// Source filter + codec + safety layer, without any socket.
#[derive(Debug, Clone)]
pub struct BridgeCore {
    robot: SocketAddr,
    safety: SafetyLayer,
    latest: Option<LowState>,
    cmd: LowCmd,
    counters: LinkCounters,
}

impl BridgeCore {
    /// `robot` is the only accepted source (address and port).
    pub fn new(robot: SocketAddr, safety: SafetyLayer) -> Self {
        Self {
            robot,
            safety,
            latest: None,
            cmd: LowCmd::default(),
            counters: LinkCounters::default(),
        }
    }

    pub fn robot(&self) -> SocketAddr {
        self.robot
    }

    pub fn counters(&self) -> &LinkCounters {
        &self.counters
    }

    pub fn safety(&self) -> &SafetyLayer {
        &self.safety
    }

    /// Newest valid LowState.
    pub fn latest_state(&self) -> Option<&LowState> {
        self.latest.as_ref()
    }

    /// Filters and decodes one received datagram; on success it becomes the newest state.
    pub fn on_datagram(&mut self, src: SocketAddr, bytes: &[u8]) -> Result<&LowState, Drop> {
        self.counters.rx_datagrams += 1;
        if src != self.robot {
            self.counters.rx_wrong_source += 1;
            return Err(Drop::WrongSource {
                got: src,
                expected: self.robot,
            });
        }
        match LowState::decode(bytes) {
            Ok(s) => {
                self.counters.rx_ok += 1;
                Ok(self.latest.insert(s))
            }
            Err(e) => {
                match e {
                    DecodeError::Length { .. } => self.counters.rx_bad_length += 1,
                    DecodeError::Crc { .. } => self.counters.rx_crc_errors += 1,
                    DecodeError::LevelFlag { .. } => self.counters.rx_bad_header += 1,
                }
                Err(e.into())
            }
        }
    }

    /// Runs the safety layer on the newest command and state, and encodes the LowCmd.
    pub fn make_command(
        &mut self,
        now_ns: u64,
        cmd: Option<&TimedCommand>,
        out: &mut [u8; LOW_CMD_LEN],
    ) -> SafetyStatus {
        let status = self
            .safety
            .apply(now_ns, cmd, self.latest.as_ref(), &mut self.cmd);
        self.cmd.encode(out);
        self.counters.tx_encoded += 1;
        status
    }

    /// Encodes a damping LowCmd regardless of any command (start-up hello, shutdown).
    pub fn make_damping(&mut self, out: &mut [u8; LOW_CMD_LEN]) {
        self.safety.write_damping(&mut self.cmd);
        self.cmd.encode(out);
        self.counters.tx_encoded += 1;
    }
}
