//! Byte-exact codec for the A1 low-level datagrams (PROTOCOL.md §2).
//!
//! Structs here are in SDK motor order with all 20 slots, exactly as on the wire; use
//! [`crate::order`] to get model order. Encoding writes into caller-owned fixed-size buffers and
//! never allocates. Decoding checks, in this order, the length, the CRC and `levelFlag`, and
//! returns a typed [`DecodeError`] without looking at any other byte.

use crate::crc::packet_crc;

/// LowCmd datagram length (client → robot).
pub const LOW_CMD_LEN: usize = 610;
/// LowState datagram length (robot → client).
pub const LOW_STATE_LEN: usize = 771;
/// Motor slots on the wire; only 0..12 are leg motors.
pub const MOTOR_SLOTS: usize = 20;
/// `levelFlag` of low-level datagrams.
pub const LOWLEVEL: u8 = 0xFF;
/// Motor mode: servo (closed-loop FOC).
pub const MODE_SERVO: u8 = 0x0A;
/// Motor mode: stop.
pub const MODE_STOP: u8 = 0x00;
/// `q` sentinel that turns the position loop off (bits 0x4EFFD2B9).
pub const POS_STOP_F: f32 = 2.146e9;
/// `dq` sentinel that turns the velocity loop off.
pub const VEL_STOP_F: f32 = 16000.0;

const CMD_MOTOR_BASE: usize = 10;
const CMD_MOTOR_LEN: usize = 27;
const CMD_LED: usize = 550;
const CMD_REMOTE: usize = 562;
const CMD_RESERVE: usize = 602;
const CMD_CRC: usize = 606;

const ST_IMU: usize = 10;
const ST_MOTOR_BASE: usize = 63;
const ST_MOTOR_LEN: usize = 32;
const ST_FOOT_FORCE: usize = 703;
const ST_FOOT_FORCE_EST: usize = 711;
const ST_TICK: usize = 719;
const ST_REMOTE: usize = 723;
const ST_RESERVE: usize = 763;
const ST_CRC: usize = 767;

/// Why a datagram was rejected. Nothing else of a rejected datagram is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The datagram length differs from the packet's fixed length.
    #[error("{packet}: length {got} bytes, expected {expected}")]
    Length {
        packet: &'static str,
        expected: usize,
        got: usize,
    },
    /// The stored CRC differs from the one computed over the covered bytes.
    #[error("{packet}: CRC mismatch, stored {stored:#010x}, computed {computed:#010x}")]
    Crc {
        packet: &'static str,
        stored: u32,
        computed: u32,
    },
    /// `levelFlag` is not LOWLEVEL (0xFF).
    #[error("{packet}: levelFlag {got:#04x}, expected 0xff")]
    LevelFlag { packet: &'static str, got: u8 },
}

/// The 10-byte header shared by both packets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    pub level_flag: u8,
    pub comm_version: u16,
    pub robot_id: u16,
    pub sn: u32,
    pub band_width: u8,
}

impl Default for Header {
    fn default() -> Self {
        Self {
            level_flag: LOWLEVEL,
            comm_version: 0,
            robot_id: 0,
            sn: 0,
            band_width: 0,
        }
    }
}

/// One motor command as the SDK's C struct holds it (physical units).
///
/// On the wire `tau`, `kp`, `kd` are 16-bit fixed point (×256, ×32, ×16), see [`LowCmd::encode`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorCmd {
    pub mode: u8,
    /// Desired position (rad), or [`POS_STOP_F`].
    pub q: f32,
    /// Desired velocity (rad/s), or [`VEL_STOP_F`].
    pub dq: f32,
    /// Feed-forward torque (N·m).
    pub tau: f32,
    /// Position gain (N·m/rad).
    pub kp: f32,
    /// Velocity gain (N·m·s/rad).
    pub kd: f32,
    pub reserve: [u32; 3],
}

impl Default for MotorCmd {
    /// What the SDK's `InitCmdData` writes: servo mode, both loops off, zero torque.
    fn default() -> Self {
        Self {
            mode: MODE_SERVO,
            q: POS_STOP_F,
            dq: VEL_STOP_F,
            tau: 0.0,
            kp: 0.0,
            kd: 0.0,
            reserve: [0; 3],
        }
    }
}

/// The 610-byte LowCmd.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowCmd {
    pub header: Header,
    pub motors: [MotorCmd; MOTOR_SLOTS],
    /// Foot LED r, g, b (ignored by the robot's low level and by the sim).
    pub led: [[u8; 3]; 4],
    pub wireless_remote: [u8; 40],
    pub reserve: u32,
}

impl Default for LowCmd {
    /// The SDK's default LowCmd (`vectors/lowcmd_default.hex`).
    fn default() -> Self {
        Self {
            header: Header::default(),
            motors: [MotorCmd::default(); MOTOR_SLOTS],
            led: [[0; 3]; 4],
            wireless_remote: [0; 40],
            reserve: 0,
        }
    }
}

/// The IMU block (53 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Imu {
    /// w, x, y, z.
    pub quaternion: [f32; 4],
    /// rad/s.
    pub gyroscope: [f32; 3],
    /// m/s².
    pub accelerometer: [f32; 3],
    /// roll, pitch, yaw (rad).
    pub rpy: [f32; 3],
    /// °C.
    pub temperature: i8,
}

/// One motor state (32 bytes on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorState {
    pub mode: u8,
    pub q: f32,
    pub dq: f32,
    /// rad/s², an unscaled integer on the wire.
    pub ddq: i16,
    /// Estimated torque (N·m); i16 ×256 on the wire.
    pub tau_est: f32,
    pub q_raw: f32,
    pub dq_raw: f32,
    pub ddq_raw: i16,
    /// °C.
    pub temperature: i8,
    pub reserve: [u32; 2],
}

/// The 771-byte LowState.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowState {
    pub header: Header,
    pub imu: Imu,
    pub motors: [MotorState; MOTOR_SLOTS],
    /// Raw sensor units, leg order FR, FL, RR, RL.
    pub foot_force: [i16; 4],
    /// On the wire but dropped by the SDK; leg order FR, FL, RR, RL.
    pub foot_force_est: [i16; 4],
    /// Motion-controller time stamp (µs per the A1 headers; unit uncertain, PROTOCOL.md §4.4).
    pub tick: u32,
    pub wireless_remote: [u8; 40],
    pub reserve: u32,
}

impl Default for LowState {
    fn default() -> Self {
        Self {
            header: Header::default(),
            imu: Imu::default(),
            motors: [MotorState::default(); MOTOR_SLOTS],
            foot_force: [0; 4],
            foot_force_est: [0; 4],
            tick: 0,
            wireless_remote: [0; 40],
            reserve: 0,
        }
    }
}

// --- little-endian field access at fixed offsets -------------------------------------------------

#[inline]
fn rd<const N: usize>(b: &[u8], at: usize) -> [u8; N] {
    b[at..at + N].try_into().expect("fixed-size slice")
}
#[inline]
fn rd_u16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes(rd(b, at))
}
#[inline]
fn rd_i16(b: &[u8], at: usize) -> i16 {
    i16::from_le_bytes(rd(b, at))
}
#[inline]
fn rd_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(rd(b, at))
}
#[inline]
fn rd_f32(b: &[u8], at: usize) -> f32 {
    f32::from_le_bytes(rd(b, at))
}
#[inline]
fn rd_f32s<const N: usize>(b: &[u8], at: usize) -> [f32; N] {
    std::array::from_fn(|i| rd_f32(b, at + 4 * i))
}
#[inline]
fn wr(b: &mut [u8], at: usize, v: &[u8]) {
    b[at..at + v.len()].copy_from_slice(v);
}
#[inline]
fn wr_f32s(b: &mut [u8], at: usize, v: &[f32]) {
    for (i, x) in v.iter().enumerate() {
        wr(b, at + 4 * i, &x.to_le_bytes());
    }
}

fn decode_header(b: &[u8]) -> Header {
    Header {
        level_flag: b[0],
        comm_version: rd_u16(b, 1),
        robot_id: rd_u16(b, 3),
        sn: rd_u32(b, 5),
        band_width: b[9],
    }
}

fn encode_header(h: &Header, b: &mut [u8]) {
    b[0] = h.level_flag;
    wr(b, 1, &h.comm_version.to_le_bytes());
    wr(b, 3, &h.robot_id.to_le_bytes());
    wr(b, 5, &h.sn.to_le_bytes());
    b[9] = h.band_width;
}

/// Length, CRC and `levelFlag` checks common to both packets.
fn check(
    packet: &'static str,
    b: &[u8],
    expected: usize,
    crc_at: usize,
) -> Result<(), DecodeError> {
    if b.len() != expected {
        return Err(DecodeError::Length {
            packet,
            expected,
            got: b.len(),
        });
    }
    let stored = rd_u32(b, crc_at);
    let computed = packet_crc(b);
    if stored != computed {
        return Err(DecodeError::Crc {
            packet,
            stored,
            computed,
        });
    }
    if b[0] != LOWLEVEL {
        return Err(DecodeError::LevelFlag { packet, got: b[0] });
    }
    Ok(())
}

/// The SDK's float → 16-bit fixed point: truncate `v · scale` toward zero to i32, keep the low
/// 16 bits. Out of i32 range (or NaN) gives the x86 "integer indefinite" 0x8000_0000, i.e. 0.
#[inline]
pub fn sdk_fixed16(v: f32, scale: f32) -> u16 {
    let x = v * scale;
    let i = if (-2_147_483_648.0..2_147_483_648.0).contains(&x) {
        x as i32
    } else {
        i32::MIN
    };
    i as u16
}

/// Motor-state torque encoding used by the sim: round(τ·256), clamped to i16 (PROTOCOL.md §2.3).
#[inline]
pub fn tau_est_raw(tau: f32) -> i16 {
    let x = (tau * 256.0).round();
    if x.is_nan() {
        0
    } else {
        x.clamp(i16::MIN as f32, i16::MAX as f32) as i16
    }
}

impl LowCmd {
    /// Encodes as the SDK's `SetSend` does, CRC included. `tau` ×256, `kp` ×32, `kd` ×16 are
    /// truncated with no saturation (keep |tau| < 128, 0 ≤ kp < 1024, 0 ≤ kd < 2048; the
    /// safety layer guarantees this).
    pub fn encode(&self, out: &mut [u8; LOW_CMD_LEN]) {
        encode_header(&self.header, out);
        for (k, m) in self.motors.iter().enumerate() {
            let at = CMD_MOTOR_BASE + CMD_MOTOR_LEN * k;
            out[at] = m.mode;
            wr(out, at + 1, &m.q.to_le_bytes());
            wr(out, at + 5, &m.dq.to_le_bytes());
            wr(out, at + 9, &sdk_fixed16(m.tau, 256.0).to_le_bytes());
            wr(out, at + 11, &sdk_fixed16(m.kp, 32.0).to_le_bytes());
            wr(out, at + 13, &sdk_fixed16(m.kd, 16.0).to_le_bytes());
            for (i, r) in m.reserve.iter().enumerate() {
                wr(out, at + 15 + 4 * i, &r.to_le_bytes());
            }
        }
        for (i, rgb) in self.led.iter().enumerate() {
            wr(out, CMD_LED + 3 * i, rgb);
        }
        wr(out, CMD_REMOTE, &self.wireless_remote);
        wr(out, CMD_RESERVE, &self.reserve.to_le_bytes());
        let crc = packet_crc(out);
        wr(out, CMD_CRC, &crc.to_le_bytes());
    }

    /// Decodes a LowCmd (the sim's side). `kp` and `kd` are read as unsigned.
    pub fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        check("LowCmd", b, LOW_CMD_LEN, CMD_CRC)?;
        let motors = std::array::from_fn(|k| {
            let at = CMD_MOTOR_BASE + CMD_MOTOR_LEN * k;
            MotorCmd {
                mode: b[at],
                q: rd_f32(b, at + 1),
                dq: rd_f32(b, at + 5),
                tau: rd_i16(b, at + 9) as f32 / 256.0,
                kp: rd_u16(b, at + 11) as f32 / 32.0,
                kd: rd_u16(b, at + 13) as f32 / 16.0,
                reserve: std::array::from_fn(|i| rd_u32(b, at + 15 + 4 * i)),
            }
        });
        Ok(Self {
            header: decode_header(b),
            motors,
            led: std::array::from_fn(|i| rd(b, CMD_LED + 3 * i)),
            wireless_remote: rd(b, CMD_REMOTE),
            reserve: rd_u32(b, CMD_RESERVE),
        })
    }
}

impl LowState {
    /// Encodes a LowState (the sim's side), CRC included. `tau_est` uses [`tau_est_raw`].
    pub fn encode(&self, out: &mut [u8; LOW_STATE_LEN]) {
        encode_header(&self.header, out);
        let imu = &self.imu;
        wr_f32s(out, ST_IMU, &imu.quaternion);
        wr_f32s(out, ST_IMU + 16, &imu.gyroscope);
        wr_f32s(out, ST_IMU + 28, &imu.accelerometer);
        wr_f32s(out, ST_IMU + 40, &imu.rpy);
        out[ST_IMU + 52] = imu.temperature as u8;
        for (k, m) in self.motors.iter().enumerate() {
            let at = ST_MOTOR_BASE + ST_MOTOR_LEN * k;
            out[at] = m.mode;
            wr(out, at + 1, &m.q.to_le_bytes());
            wr(out, at + 5, &m.dq.to_le_bytes());
            wr(out, at + 9, &m.ddq.to_le_bytes());
            wr(out, at + 11, &tau_est_raw(m.tau_est).to_le_bytes());
            wr(out, at + 13, &m.q_raw.to_le_bytes());
            wr(out, at + 17, &m.dq_raw.to_le_bytes());
            wr(out, at + 21, &m.ddq_raw.to_le_bytes());
            out[at + 23] = m.temperature as u8;
            wr(out, at + 24, &m.reserve[0].to_le_bytes());
            wr(out, at + 28, &m.reserve[1].to_le_bytes());
        }
        for i in 0..4 {
            wr(
                out,
                ST_FOOT_FORCE + 2 * i,
                &self.foot_force[i].to_le_bytes(),
            );
            wr(
                out,
                ST_FOOT_FORCE_EST + 2 * i,
                &self.foot_force_est[i].to_le_bytes(),
            );
        }
        wr(out, ST_TICK, &self.tick.to_le_bytes());
        wr(out, ST_REMOTE, &self.wireless_remote);
        wr(out, ST_RESERVE, &self.reserve.to_le_bytes());
        let crc = packet_crc(out);
        wr(out, ST_CRC, &crc.to_le_bytes());
    }

    /// Decodes a LowState (the bridge's side). Unlike the SDK, `footForceEst` is kept.
    pub fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        check("LowState", b, LOW_STATE_LEN, ST_CRC)?;
        let imu = Imu {
            quaternion: rd_f32s(b, ST_IMU),
            gyroscope: rd_f32s(b, ST_IMU + 16),
            accelerometer: rd_f32s(b, ST_IMU + 28),
            rpy: rd_f32s(b, ST_IMU + 40),
            temperature: b[ST_IMU + 52] as i8,
        };
        let motors = std::array::from_fn(|k| {
            let at = ST_MOTOR_BASE + ST_MOTOR_LEN * k;
            MotorState {
                mode: b[at],
                q: rd_f32(b, at + 1),
                dq: rd_f32(b, at + 5),
                ddq: rd_i16(b, at + 9),
                tau_est: rd_i16(b, at + 11) as f32 / 256.0,
                q_raw: rd_f32(b, at + 13),
                dq_raw: rd_f32(b, at + 17),
                ddq_raw: rd_i16(b, at + 21),
                temperature: b[at + 23] as i8,
                reserve: [rd_u32(b, at + 24), rd_u32(b, at + 28)],
            }
        });
        Ok(Self {
            header: decode_header(b),
            imu,
            motors,
            foot_force: std::array::from_fn(|i| rd_i16(b, ST_FOOT_FORCE + 2 * i)),
            foot_force_est: std::array::from_fn(|i| rd_i16(b, ST_FOOT_FORCE_EST + 2 * i)),
            tick: rd_u32(b, ST_TICK),
            wireless_remote: rd(b, ST_REMOTE),
            reserve: rd_u32(b, ST_RESERVE),
        })
    }
}

/// Parses a `vectors/*.hex` file: hex digits, whitespace ignored.
pub fn parse_hex(text: &str) -> Option<Vec<u8>> {
    let digits: Vec<u8> = text.bytes().filter(|c| !c.is_ascii_whitespace()).collect();
    if !digits.len().is_multiple_of(2) {
        return None;
    }
    digits
        .chunks_exact(2)
        .map(|p| u8::from_str_radix(std::str::from_utf8(p).ok()?, 16).ok())
        .collect()
}
