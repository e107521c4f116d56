//! The simulated A1 behind the real UDP bytes: MuJoCo (`kairos-sim`) answering 610-byte LowCmds
//! with 771-byte LowStates from its bound robot port (PROTOCOL.md §1.2), using the bridge's codec.
//!
//! - [`SimRobot`] is the transport-free core: accept a datagram, advance, encode the state.
//! - [`run_lockstep`] and [`run_realtime`] drive it over a `UdpSocket`.
//! - Ground truth goes to a sidecar ([`TruthSample`] over UDP, or CSV), because the iceoryx2 bus
//!   has no ground-truth topic yet.
//!
//! On the wire, `footForce` and `footForceEst` carry the vertical foot force in newtons (rounded,
//! SDK leg order); the real sensor's raw units are undocumented. `tick` is simulated time in µs.

pub mod config;

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use kairos_a1_bridge::order::{MODEL_TO_SDK, joints_model_to_sdk, legs_model_to_sdk};
use kairos_a1_bridge::wire::{
    DecodeError, LOW_STATE_LEN, LowCmd, LowState, MODE_SERVO, MotorState,
};
use kairos_sim::{MotorCommand, MotorMode, NFEET, NJ, NQ, NV, Sim, SimError, StepStatus};

pub use config::{ConfigError, Mode, SimConfig};

/// The repository root this crate was built in (for relative paths in the config).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Resolves a config path: as given if it exists from the working directory, else from the repo root.
pub fn resolve(path: &Path) -> PathBuf {
    if path.is_absolute() || path.exists() {
        path.to_path_buf()
    } else {
        repo_root().join(path)
    }
}

/// Datagram counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub rx_ok: u64,
    pub rx_bad_length: u64,
    pub rx_bad_crc: u64,
    pub rx_bad_level: u64,
    pub tx_states: u64,
    pub tx_errors: u64,
    pub periods: u64,
    /// Real time: physics steps that started more than a control period late.
    pub overruns: u64,
    /// Lockstep: client timeouts (the motors damped until the next valid LowCmd).
    pub client_timeouts: u64,
    /// Lockstep: control periods simulated under timeout damping.
    pub damped_periods: u64,
}

/// Ground truth per control period, for tests and plots.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    pub seq: u64,
    /// Simulated time, s.
    pub t: f64,
    /// rbd conventions: [p, quat x y z w, joints FL FR RL RR].
    pub q: [f64; NQ],
    /// [base linear, base angular (base frame), joints].
    pub v: [f64; NV],
    /// World force of the floor on each foot, model foot order.
    pub foot_force: [[f64; 3]; NFEET],
}

impl TruthSample {
    pub const MAGIC: u32 = u32::from_le_bytes(*b"KGT1");
    /// magic u32, pad u32, seq u64, then t, q, v, foot forces as f64 little-endian.
    pub const LEN: usize = 16 + 8 * (1 + NQ + NV + 3 * NFEET);

    pub fn encode(&self, out: &mut [u8; Self::LEN]) {
        out[..4].copy_from_slice(&Self::MAGIC.to_le_bytes());
        out[4..8].fill(0);
        out[8..16].copy_from_slice(&self.seq.to_le_bytes());
        let values = std::iter::once(self.t)
            .chain(self.q)
            .chain(self.v)
            .chain(self.foot_force.into_iter().flatten());
        for (i, x) in values.enumerate() {
            out[16 + 8 * i..24 + 8 * i].copy_from_slice(&x.to_le_bytes());
        }
    }

    pub fn decode(b: &[u8]) -> Option<Self> {
        if b.len() != Self::LEN || b[..4] != Self::MAGIC.to_le_bytes() {
            return None;
        }
        let f =
            |i: usize| f64::from_le_bytes(b[16 + 8 * i..24 + 8 * i].try_into().expect("8 bytes"));
        Some(Self {
            seq: u64::from_le_bytes(b[8..16].try_into().expect("8 bytes")),
            t: f(0),
            q: std::array::from_fn(|i| f(1 + i)),
            v: std::array::from_fn(|i| f(1 + NQ + i)),
            foot_force: std::array::from_fn(|k| {
                std::array::from_fn(|j| f(1 + NQ + NV + 3 * k + j))
            }),
        })
    }
}

/// Where ground truth goes.
pub struct TruthOut {
    udp: Option<(UdpSocket, SocketAddr)>,
    csv: Option<BufWriter<File>>,
    buf: [u8; TruthSample::LEN],
}

impl TruthOut {
    pub fn none() -> Self {
        Self {
            udp: None,
            csv: None,
            buf: [0; TruthSample::LEN],
        }
    }

    pub fn new(settings: &config::TruthSettings) -> io::Result<Self> {
        let mut out = Self::none();
        if let Some(addr) = settings.udp {
            let local: SocketAddr = if addr.is_ipv4() {
                "0.0.0.0:0"
            } else {
                "[::]:0"
            }
            .parse()
            .expect("literal");
            out.udp = Some((UdpSocket::bind(local)?, addr));
        }
        if let Some(path) = &settings.csv {
            let mut w = BufWriter::new(File::create(path)?);
            let mut head = String::from("seq,t");
            (0..NQ).for_each(|i| head.push_str(&format!(",q{i}")));
            (0..NV).for_each(|i| head.push_str(&format!(",v{i}")));
            for foot in ["FL", "FR", "RL", "RR"] {
                head.push_str(&format!(",f_{foot}_x,f_{foot}_y,f_{foot}_z"));
            }
            writeln!(w, "{head}")?;
            out.csv = Some(w);
        }
        Ok(out)
    }

    pub fn publish(&mut self, s: &TruthSample) -> io::Result<()> {
        if let Some((sock, addr)) = &self.udp {
            s.encode(&mut self.buf);
            // A missing listener is not an error for the simulation.
            let _ = sock.send_to(&self.buf, addr);
        }
        if let Some(w) = &mut self.csv {
            write!(w, "{},{}", s.seq, s.t)?;
            for x in
                s.q.iter()
                    .chain(s.v.iter())
                    .chain(s.foot_force.iter().flatten())
            {
                write!(w, ",{x}")?;
            }
            writeln!(w)?;
        }
        Ok(())
    }

    pub fn flush(&mut self) -> io::Result<()> {
        if let Some(w) = &mut self.csv {
            w.flush()?;
        }
        Ok(())
    }
}

/// The simulated robot without transport.
pub struct SimRobot {
    sim: Sim,
    steps_per_period: usize,
    /// Control period in physics steps (may be fractional) and periods simulated so far.
    period_in_steps: f64,
    period_index: u64,
    imu_window: usize,
    cmd: MotorCommand,
    /// Commanded mode byte per SDK slot, echoed in the state.
    mode_sdk: [u8; NJ],
    counters: Counters,
    state: LowState,
    seq: u64,
}

fn quat_to_rpy([w, x, y, z]: [f64; 4]) -> [f64; 3] {
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

impl SimRobot {
    pub fn new(cfg: &SimConfig) -> Result<Self, SimError> {
        let mut sim = Sim::from_urdf_file(resolve(&cfg.urdf), cfg.physics.clone())?;
        // The IMU averages over the physics steps of one LowState period (decimation filter), so
        // its accelerometer integrates to the velocity change between two LowStates.
        sim.set_imu_average_steps(cfg.steps_per_period())?;
        sim.reset_on_floor(&cfg.start.joints, cfg.start.clearance);
        Ok(Self {
            sim,
            steps_per_period: cfg.steps_per_period(),
            period_in_steps: cfg.period_in_steps(),
            period_index: 0,
            imu_window: cfg.steps_per_period(),
            cmd: MotorCommand::zero_torque(),
            mode_sdk: [0; NJ],
            counters: Counters::default(),
            state: LowState::default(),
            seq: 0,
        })
    }

    pub fn sim(&self) -> &Sim {
        &self.sim
    }

    pub fn sim_mut(&mut self) -> &mut Sim {
        &mut self.sim
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Most physics steps in one control period.
    pub fn steps_per_period(&self) -> usize {
        self.steps_per_period
    }

    /// Physics steps that end control period `k` (0-based) counted from t = 0: a fractional
    /// period alternates whole steps (400 Hz at 1 ms: 3, 5, 8, 10, ...).
    pub fn period_end_step(&self, k: u64) -> u64 {
        ((k + 1) as f64 * self.period_in_steps).round() as u64
    }

    /// Wall duration of one control period.
    pub fn period(&self) -> Duration {
        Duration::from_secs_f64(self.sim.timestep() * self.period_in_steps)
    }

    /// Decodes a LowCmd and holds it (S3: exactly 610 bytes, valid CRC, levelFlag 0xFF; anything
    /// else is counted and dropped). Motor slots 12–19, LEDs and the remote are ignored (S5).
    pub fn accept(&mut self, bytes: &[u8]) -> Result<(), DecodeError> {
        let cmd = match LowCmd::decode(bytes) {
            Ok(c) => c,
            Err(e) => {
                match e {
                    DecodeError::Length { .. } => self.counters.rx_bad_length += 1,
                    DecodeError::Crc { .. } => self.counters.rx_bad_crc += 1,
                    DecodeError::LevelFlag { .. } => self.counters.rx_bad_level += 1,
                }
                return Err(e);
            }
        };
        self.counters.rx_ok += 1;
        for j in 0..NJ {
            let m = &cmd.motors[MODEL_TO_SDK[j]];
            self.cmd.mode[j] = if m.mode == MODE_SERVO {
                MotorMode::Servo
            } else {
                MotorMode::Off
            };
            self.cmd.q[j] = m.q as f64;
            self.cmd.dq[j] = m.dq as f64;
            self.cmd.kp[j] = m.kp as f64;
            self.cmd.kd[j] = m.kd as f64;
            self.cmd.tau[j] = m.tau as f64;
            self.mode_sdk[MODEL_TO_SDK[j]] = m.mode;
        }
        self.sim.set_command(&self.cmd);
        Ok(())
    }

    /// Damps every motor (Kp 0, no torque, `kd` towards zero velocity) until the next LowCmd.
    pub fn apply_damping(&mut self, kd: f64) {
        self.cmd = MotorCommand {
            mode: [MotorMode::Servo; NJ],
            q: self.sim.sensors().q,
            dq: [0.0; NJ],
            kp: [0.0; NJ],
            kd: [kd; NJ],
            tau: [0.0; NJ],
        };
        self.mode_sdk = [MODE_SERVO; NJ];
        self.sim.set_command(&self.cmd);
    }

    /// The command the motors follow now (model order).
    pub fn command(&self) -> &MotorCommand {
        &self.cmd
    }

    /// Advances one control period.
    pub fn advance(&mut self) -> StepStatus {
        self.counters.periods += 1;
        let k = self.period_index;
        self.period_index += 1;
        let n = self.period_steps(k);
        self.set_imu_window(n);
        self.sim.step(n)
    }

    /// Physics steps of control period `k`.
    pub fn period_steps(&self, k: u64) -> usize {
        let start = if k == 0 {
            0
        } else {
            self.period_end_step(k - 1)
        };
        (self.period_end_step(k) - start) as usize
    }

    /// The IMU averages over exactly the steps of the period that ends with the next LowState,
    /// so its accelerometer integrates to the velocity change between two LowStates also when
    /// the steps alternate (the estimator's dt comes from the tick).
    fn set_imu_window(&mut self, n: usize) {
        if n != self.imu_window {
            self.imu_window = n;
            self.sim
                .set_imu_average_steps(n)
                .expect("1..=steps_per_period is a valid window");
        }
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.sim.time()
    }

    /// Encodes the current LowState.
    pub fn encode_state(&mut self, out: &mut [u8; LOW_STATE_LEN]) {
        let r = self.sim.sensors();
        let s = &mut self.state;
        let f32s = |a: [f64; 3]| a.map(|x| x as f32);
        s.imu.quaternion = r.imu.quat_wxyz.map(|x| x as f32);
        s.imu.gyroscope = f32s(r.imu.gyro);
        s.imu.accelerometer = f32s(r.imu.accel);
        s.imu.rpy = f32s(quat_to_rpy(r.imu.quat_wxyz));
        let (q, dq, ddq, tau) = (
            joints_model_to_sdk(&r.q),
            joints_model_to_sdk(&r.dq),
            joints_model_to_sdk(&r.ddq),
            joints_model_to_sdk(&r.tau),
        );
        let to_i16 = |x: f64| x.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16;
        for k in 0..NJ {
            s.motors[k] = MotorState {
                mode: self.mode_sdk[k],
                q: q[k] as f32,
                dq: dq[k] as f32,
                ddq: to_i16(ddq[k]),
                tau_est: tau[k] as f32,
                q_raw: q[k] as f32,
                dq_raw: dq[k] as f32,
                ddq_raw: to_i16(ddq[k]),
                temperature: 0,
                reserve: [0; 2],
            };
        }
        let fz = legs_model_to_sdk(&r.foot_force.map(|f| to_i16(f[2])));
        s.foot_force = fz;
        s.foot_force_est = fz;
        s.tick = ((r.t * 1e6).round() as u64) as u32;
        s.encode(out);
        self.counters.tx_states += 1;
    }

    pub fn truth(&mut self) -> TruthSample {
        self.seq += 1;
        let st = self.sim.state();
        TruthSample {
            seq: self.seq,
            t: st.t,
            q: st.q,
            v: st.v,
            foot_force: self.sim.foot_forces(),
        }
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    Duration,
    Stopped,
    Diverged,
}

fn done(robot: &SimRobot, duration_s: f64) -> bool {
    duration_s > 0.0 && robot.time() >= duration_s - 1e-9
}

/// Lockstep: the first valid LowCmd gets the state at t = 0; each further one is applied, time
/// advances one control period, and the new state is sent back to its sender. Wall time never
/// enters, so results are identical on a loaded machine. No client timeout.
pub fn run_lockstep(
    robot: &mut SimRobot,
    socket: &UdpSocket,
    truth: &mut TruthOut,
    stop: &AtomicBool,
    duration_s: f64,
) -> io::Result<RunEnd> {
    run_lockstep_with(robot, socket, truth, stop, duration_s, &ClientTimeout::OFF)
}

/// What lockstep does when the client falls silent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClientTimeout {
    /// Wall time without a valid LowCmd (once started); `None` = wait forever.
    pub after: Option<Duration>,
    /// Damping gain applied from then on.
    pub damping_kd: f64,
}

impl ClientTimeout {
    pub const OFF: Self = Self {
        after: None,
        damping_kd: 0.0,
    };

    pub fn from_config(cfg: &SimConfig) -> Self {
        Self {
            after: (cfg.client_timeout_ms > 0.0)
                .then(|| Duration::from_secs_f64(cfg.client_timeout_ms * 1e-3)),
            damping_kd: cfg.timeout_damping_kd,
        }
    }
}

/// [`run_lockstep`] with a client timeout: after `timeout.after` of wall time without a valid
/// LowCmd the motors damp and time runs on, one control period per period of wall time (ground
/// truth keeps flowing, no LowState is sent), until a valid LowCmd resumes lockstep. Logged to
/// stderr.
pub fn run_lockstep_with(
    robot: &mut SimRobot,
    socket: &UdpSocket,
    truth: &mut TruthOut,
    stop: &AtomicBool,
    duration_s: f64,
    timeout: &ClientTimeout,
) -> io::Result<RunEnd> {
    let poll = Duration::from_millis(50);
    let period = robot.period();
    socket.set_read_timeout(Some(poll))?;
    let mut rx = [0u8; 2048];
    let mut tx = [0u8; LOW_STATE_LEN];
    let mut started = false;
    let mut last_cmd = Instant::now();
    let mut damping = false;
    // Damped: the next period's wall deadline (time runs at the wall rate, catching up).
    let mut next = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(RunEnd::Stopped);
        }
        if let Some(after) = timeout.after
            && started
            && !damping
            && last_cmd.elapsed() >= after
        {
            damping = true;
            robot.counters.client_timeouts += 1;
            robot.apply_damping(timeout.damping_kd);
            next = Instant::now();
            eprintln!(
                "a1-sim: no valid LowCmd for {:.0} ms at t = {:.3} s: motors damp (kd {}), \
                 time runs on until the client is back",
                after.as_secs_f64() * 1e3,
                robot.time(),
                timeout.damping_kd
            );
        }
        if damping {
            // Simulate the periods of wall time that passed without a command, damped.
            let mut behind = 0;
            while Instant::now() >= next {
                if robot.advance() != StepStatus::Ok {
                    return Ok(RunEnd::Diverged);
                }
                robot.counters.damped_periods += 1;
                let t = robot.truth();
                truth.publish(&t)?;
                if done(robot, duration_s) {
                    truth.flush()?;
                    return Ok(RunEnd::Duration);
                }
                next += period;
                behind += 1;
                if behind > 50 {
                    next = Instant::now() + period; // far behind: drop the backlog
                }
            }
            let wait = next.saturating_duration_since(Instant::now());
            socket.set_read_timeout(Some(wait.max(Duration::from_micros(100))))?;
        }
        let (n, src) = match socket.recv_from(&mut rx) {
            Ok(x) => x,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                ) =>
            {
                continue;
            }
            Err(e) => return Err(e),
        };
        if robot.accept(&rx[..n]).is_err() {
            continue;
        }
        last_cmd = Instant::now();
        if damping {
            damping = false;
            socket.set_read_timeout(Some(poll))?;
            eprintln!(
                "a1-sim: client back at t = {:.3} s after {} damped periods; lockstep resumes",
                robot.time(),
                robot.counters.damped_periods
            );
        }
        if started && robot.advance() != StepStatus::Ok {
            return Ok(RunEnd::Diverged);
        }
        started = true;
        robot.encode_state(&mut tx);
        if socket.send_to(&tx, src).is_err() {
            robot.counters.tx_errors += 1;
        }
        let t = robot.truth();
        truth.publish(&t)?;
        if done(robot, duration_s) {
            truth.flush()?;
            return Ok(RunEnd::Duration);
        }
    }
}

/// Real time: physics at its own rate on the monotonic clock, the newest valid LowCmd applied at
/// each step, a LowState every control period to the sender of the last valid LowCmd (nothing
/// before the first one).
pub fn run_realtime(
    robot: &mut SimRobot,
    socket: &UdpSocket,
    truth: &mut TruthOut,
    stop: &AtomicBool,
    duration_s: f64,
) -> io::Result<RunEnd> {
    socket.set_nonblocking(true)?;
    let dt = Duration::from_secs_f64(robot.sim.timestep());
    let period = robot.period();
    let mut rx = [0u8; 2048];
    let mut tx = [0u8; LOW_STATE_LEN];
    let mut client: Option<SocketAddr> = None;
    let mut next = Instant::now();
    let mut k: u64 = 0;
    loop {
        if stop.load(Ordering::Relaxed) {
            truth.flush()?;
            return Ok(RunEnd::Stopped);
        }
        loop {
            match socket.recv_from(&mut rx) {
                Ok((n, src)) => {
                    if robot.accept(&rx[..n]).is_ok() {
                        client = Some(src);
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            }
        }
        if robot.sim.step(1) != StepStatus::Ok {
            truth.flush()?;
            return Ok(RunEnd::Diverged);
        }
        k += 1;
        if k == robot.period_end_step(robot.counters.periods) {
            let n = robot.period_steps(robot.counters.periods);
            robot.set_imu_window(n);
            robot.counters.periods += 1;
            if let Some(dst) = client {
                robot.encode_state(&mut tx);
                if socket.send_to(&tx, dst).is_err() {
                    robot.counters.tx_errors += 1;
                }
                let t = robot.truth();
                truth.publish(&t)?;
            }
        }
        if done(robot, duration_s) {
            truth.flush()?;
            return Ok(RunEnd::Duration);
        }
        next += dt;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > period {
            robot.counters.overruns += 1;
            next = now;
        }
    }
}
