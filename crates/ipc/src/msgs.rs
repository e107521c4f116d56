//! Sample types: `#[repr(C)]`, fixed size, plain numbers only (enums travel as `u8`), so they
//! can live in shared memory. Each has a stable, versioned iceoryx2 type name; bump `VERSION`
//! and the `.vN` suffix together whenever the layout or meaning changes.
//!
//! Conventions: joint arrays are in MODEL order FL, FR, RL, RR × (hip, thigh, calf), i.e. index
//! `3 * leg + joint`; the bridge maps the SDK's FR, FL, RR, RL order in one place. Foot arrays
//! (`NFEET`) use the same leg order FL, FR, RL, RR. Times are CLOCK_MONOTONIC ns (system-wide),
//! or simulated time in lockstep mode.

use iceoryx2::prelude::ZeroCopySend;

/// Actuated joints.
pub const NJ: usize = 12;
/// Configuration dimension of the floating-base model (base position 3 + quaternion 4 + joints).
pub const NQ: usize = 19;
/// Velocity dimension (base linear 3 + angular 3 + joints).
pub const NV: usize = 18;
/// Feet.
pub const NFEET: usize = 4;
/// Capacity of the switching-time array of [`MpcStatus`].
pub const MAX_SWITCHES: usize = 16;
/// Capacity of the ASCII message of [`MpcStatus`] and [`ClientReply`].
pub const MSG_LEN: usize = 96;
/// Capacity of the stage-pool worker list of [`MpcStatus`] (pool threads minus the caller).
pub const MAX_POOL_WORKERS: usize = 7;

/// Header of every sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("kairos.Header.v1")]
pub struct Header {
    /// Per-publisher sequence number, starting at 1 (0 = never published).
    pub seq: u64,
    /// Monotonic stamp of the data, ns.
    pub stamp_ns: u64,
    /// `Message::VERSION` of the sender.
    pub schema: u32,
    pub _reserved: u32,
}

impl Header {
    /// Age of the sample at `now_ns` (0 if stamped in the future).
    pub fn age_ns(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.stamp_ns)
    }

    /// True if never published, or older than `max_age_ns` at `now_ns`.
    pub fn is_stale(&self, now_ns: u64, max_age_ns: u64) -> bool {
        self.seq == 0 || self.age_ns(now_ns) > max_age_ns
    }
}

/// A sample type that travels on one service.
pub trait Message: ZeroCopySend + Copy + core::fmt::Debug + Default + Send + 'static {
    /// Service name below the prefix (see `services`).
    const SERVICE: &'static str;
    /// Schema version, also the `.vN` suffix of the type name.
    const VERSION: u32;
    /// Subscriber buffer (newest samples kept when the reader lags; safe overflow).
    const BUFFER: usize;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! zeroed_default {
    ($($t:ty),*) => {$(
        impl Default for $t {
            fn default() -> Self {
                // SAFETY: every field is an integer, a float or an array of them.
                unsafe { core::mem::zeroed() }
            }
        }
    )*};
}

macro_rules! message {
    ($t:ty, $service:expr, $version:expr, $buffer:expr) => {
        impl Message for $t {
            const SERVICE: &'static str = $service;
            const VERSION: u32 = $version;
            const BUFFER: usize = $buffer;
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
    };
}

/// `u8` enum helpers: `from_u8` returns `None` for an unknown value.
macro_rules! u8_enum {
    ($(#[$m:meta])* pub enum $name:ident { $($(#[$vm:meta])* $v:ident = $n:expr),* $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u8)]
        pub enum $name { $($(#[$vm])* $v = $n),* }
        impl $name {
            pub fn from_u8(x: u8) -> Option<Self> {
                match x { $($n => Some(Self::$v),)* _ => None }
            }
        }
    };
}

u8_enum! {
    /// State of the UDP link to the robot as the bridge sees it.
    pub enum LinkStatus { Unknown = 0, Up = 1, Lost = 2 }
}

u8_enum! {
    /// Joint command mode, applied per joint by the bridge.
    pub enum CommandMode {
        /// Kp = 0, Kd = damping gain, no torque: the safe default (0 = a zeroed sample is safe).
        Damping = 0,
        /// PD around q_des/dq_des plus tau_ff, gains from the sample.
        Position = 1,
        /// tau_ff only (Kp = Kd = 0).
        Torque = 2,
    }
}

/// Decoded A1 low state, published by the bridge (or a1-sim through it) at the robot rate.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("kairos.LowState.v1")]
pub struct LowState {
    pub header: Header,
    /// Robot tick (PROTOCOL.md §4.4).
    pub tick: u32,
    /// [`LinkStatus`] as u8.
    pub link: u8,
    pub imu_temperature: i8,
    pub _pad0: [u8; 2],
    /// IMU orientation quaternion in order **w, x, y, z** (the wire order; the model's base
    /// quaternion in `RobotState::q` is x, y, z, w).
    pub imu_quat_wxyz: [f64; 4],
    /// rad/s, IMU frame.
    pub gyro: [f64; 3],
    /// m/s², IMU frame, includes gravity.
    pub accel: [f64; 3],
    /// rad, roll/pitch/yaw from the robot's own filter (drifts under acceleration).
    pub rpy: [f64; 3],
    pub q: [f64; NJ],
    pub dq: [f64; NJ],
    pub ddq: [f64; NJ],
    pub tau_est: [f64; NJ],
    /// °C per motor.
    pub temperature: [i8; NJ],
    /// Raw foot force sensor values, leg order FL, FR, RL, RR (no unit).
    pub foot_force_raw: [i16; NFEET],
    pub _pad1: [u8; 4],
    /// Bridge counters since start.
    pub crc_errors: u64,
    /// Datagrams dropped for wrong length or wrong source.
    pub drops: u64,
    /// Ticks on which the newest joint command was older than the watchdog limit.
    pub late_commands: u64,
    pub datagrams_rx: u64,
    pub commands_tx: u64,
    /// Handheld remote bytes relayed by the robot (PROTOCOL.md §4.5).
    pub wireless_remote: [u8; 40],
}

/// Joint command for the bridge, published by the daemon (or a test publisher).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("kairos.JointCommand.v1")]
pub struct JointCommand {
    pub header: Header,
    /// Stamp and sequence of the state sample this command answers (latency and lockstep).
    pub source_stamp_ns: u64,
    pub source_seq: u64,
    pub q_des: [f64; NJ],
    pub dq_des: [f64; NJ],
    pub tau_ff: [f64; NJ],
    pub kp: [f64; NJ],
    pub kd: [f64; NJ],
    /// [`CommandMode`] as u8; an unknown value must be treated as damping.
    pub mode: u8,
    pub _pad: [u8; 7],
}

impl JointCommand {
    /// The mode, `Damping` for an unknown value.
    pub fn mode(&self) -> CommandMode {
        CommandMode::from_u8(self.mode).unwrap_or(CommandMode::Damping)
    }

    /// True if every float is finite.
    pub fn is_finite(&self) -> bool {
        [&self.q_des, &self.dq_des, &self.tau_ff, &self.kp, &self.kd]
            .iter()
            .all(|a| a.iter().all(|x| x.is_finite()))
    }
}

u8_enum! {
    /// Estimator state.
    pub enum EstimatorStatus { Initializing = 0, Calibrating = 1, Running = 2, Diverged = 3 }
}

/// Floating-base state estimate, published by the estimator.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("kairos.RobotState.v1")]
pub struct RobotState {
    pub header: Header,
    /// Stamp and sequence of the low state this estimate came from.
    pub source_stamp_ns: u64,
    pub source_seq: u64,
    /// Model configuration: base position (world), base quaternion **x, y, z, w** (world from
    /// base), joint angles in model order.
    pub q: [f64; NQ],
    /// Model velocity: base linear and angular velocity in the **base frame**, joint rates.
    pub v: [f64; NV],
    pub contact_probability: [f64; NFEET],
    /// Stamp of each foot's most recent touch-down (0 = none yet).
    pub touchdown_stamp_ns: [u64; NFEET],
    /// Stamp of the most recent robot-level landing (all feet down after flight; 0 = none).
    pub landing_stamp_ns: u64,
    /// 1 if the foot touched down at this sample.
    pub touchdown: [u8; NFEET],
    /// 1 if a landing was detected at this sample.
    pub landing: u8,
    /// Bit i set = foot i in contact (after hysteresis).
    pub contact_mask: u8,
    /// [`EstimatorStatus`] as u8.
    pub status: u8,
    pub _pad: u8,
    /// Standard deviations (sqrt of the covariance diagonal): position m, velocity m/s,
    /// orientation rad.
    pub position_std: [f64; 3],
    pub velocity_std: [f64; 3],
    pub orientation_std: [f64; 3],
}

u8_enum! {
    /// What the daemon is doing.
    pub enum MpcMode { Idle = 0, Damping = 1, StandRamp = 2, Standing = 3, Jumping = 4, Landing = 5 }
}

u8_enum! {
    /// Failsafe state of the daemon.
    pub enum Failsafe {
        None = 0,
        /// Holding the last valid policy (bounded time).
        HoldingPolicy = 1,
        StandFallback = 2,
        Damping = 3,
    }
}

u8_enum! {
    /// Why the MPC retried an update from a cold interior point (`kairos_ocp::SolveStatus` as u8).
    pub enum RetryCause { None = 0, MaxIterations = 1, NumericalError = 2, LineSearchFailed = 3, Other = 4 }
}

impl Default for RetryCause {
    fn default() -> Self {
        Self::None
    }
}

u8_enum! {
    /// Outcome of one real-time setup step: `kairos_rt::StepStatus` as u8, its errno apart.
    pub enum RtStep { NotRequested = 0, Applied = 1, Degraded = 2, Refused = 3, Invalid = 4 }
}

fn step_to_wire(s: kairos_rt::StepStatus) -> (u8, i32) {
    use kairos_rt::StepStatus as S;
    match s {
        S::NotRequested => (RtStep::NotRequested as u8, 0),
        S::Applied => (RtStep::Applied as u8, 0),
        S::Degraded => (RtStep::Degraded as u8, 0),
        S::Refused { errno } => (RtStep::Refused as u8, errno),
        S::Invalid => (RtStep::Invalid as u8, 0),
    }
}

/// Inverse of `step_to_wire`; `None` for an unknown code.
pub fn step_from_wire(code: u8, errno: i32) -> Option<kairos_rt::StepStatus> {
    use kairos_rt::StepStatus as S;
    Some(match RtStep::from_u8(code)? {
        RtStep::NotRequested => S::NotRequested,
        RtStep::Applied => S::Applied,
        RtStep::Degraded => S::Degraded,
        RtStep::Refused => S::Refused { errno },
        RtStep::Invalid => S::Invalid,
    })
}

/// What one thread got of its real-time request (`kairos_rt::ThreadRtReport`).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("kairos.ThreadRt.v1")]
pub struct ThreadRt {
    /// Requested core, −1 = affinity left alone.
    pub core: i32,
    /// Requested SCHED_FIFO priority, 0 = SCHED_OTHER.
    pub fifo_priority: i32,
    /// errno of a refused pin / FIFO step, else 0.
    pub pin_errno: i32,
    pub fifo_errno: i32,
    /// [`RtStep`] as u8.
    pub pin: u8,
    /// [`RtStep`] as u8.
    pub fifo: u8,
    pub _pad: [u8; 6],
}

impl From<&kairos_rt::ThreadRtReport> for ThreadRt {
    fn from(r: &kairos_rt::ThreadRtReport) -> Self {
        let (pin, pin_errno) = step_to_wire(r.pin);
        let (fifo, fifo_errno) = step_to_wire(r.fifo);
        Self {
            core: r.core.map_or(-1, |c| c as i32),
            fifo_priority: r.fifo_priority.unwrap_or(0),
            pin_errno,
            fifo_errno,
            pin,
            fifo,
            _pad: [0; 6],
        }
    }
}

impl ThreadRt {
    pub fn pin(&self) -> Option<kairos_rt::StepStatus> {
        step_from_wire(self.pin, self.pin_errno)
    }

    pub fn fifo(&self) -> Option<kairos_rt::StepStatus> {
        step_from_wire(self.fifo, self.fifo_errno)
    }
}

/// The daemon's real-time outcome: its control thread, memory locking, and the workers of the
/// MPC's stage pool (the control thread is the pool's calling thread).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("kairos.DaemonRt.v1")]
pub struct DaemonRt {
    pub control: ThreadRt,
    /// The first `pool_threads − 1` entries are valid.
    pub workers: [ThreadRt; MAX_POOL_WORKERS],
    /// Stage-pool threads including the control thread; 0 = no MPC (stand controller only).
    pub pool_threads: u32,
    pub mlock_errno: i32,
    /// [`RtStep`] of `mlockall`.
    pub mlock: u8,
    /// 1 = PREEMPT_RT kernel.
    pub preempt_rt: u8,
    /// 1 = the daemon reported its real-time outcome (0 in a zeroed sample).
    pub reported: u8,
    pub _pad: [u8; 5],
}

impl DaemonRt {
    /// From the control thread's report and the MPC pool's worker reports (`None`: no MPC).
    /// Keeps the first `MAX_POOL_WORKERS` workers.
    pub fn new(
        control: &kairos_rt::RtReport,
        workers: Option<&[kairos_rt::ThreadRtReport]>,
    ) -> Self {
        let (mlock, mlock_errno) = step_to_wire(control.mlock);
        let mut rt = Self {
            control: ThreadRt::from(&control.thread),
            pool_threads: workers.map_or(0, |w| w.len() as u32 + 1),
            mlock_errno,
            mlock,
            preempt_rt: control.preempt_rt as u8,
            reported: 1,
            ..Default::default()
        };
        for (d, w) in rt.workers.iter_mut().zip(workers.unwrap_or_default()) {
            *d = ThreadRt::from(w);
        }
        rt
    }

    /// The valid worker entries.
    pub fn workers(&self) -> &[ThreadRt] {
        let n = (self.pool_threads as usize).saturating_sub(1);
        &self.workers[..n.min(MAX_POOL_WORKERS)]
    }

    pub fn mlock(&self) -> Option<kairos_rt::StepStatus> {
        step_from_wire(self.mlock, self.mlock_errno)
    }
}

/// MPC status, published by the daemon every cycle (or at a lower rate).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("kairos.MpcStatus.v4")]
pub struct MpcStatus {
    pub header: Header,
    /// Wall time of the controller update: last, p50, p99 since start.
    pub solve_time_ns: u64,
    pub solve_p50_ns: u64,
    pub solve_p99_ns: u64,
    /// The control thread's CPU time in the update (its own work, without waiting for a core).
    pub solve_cpu_time_ns: u64,
    pub solve_cpu_p50_ns: u64,
    pub solve_cpu_p99_ns: u64,
    /// Updates over the budget plus skipped timer periods.
    pub deadline_misses: u64,
    /// Of the updates over the budget, those whose thread CPU time alone was over it.
    pub cpu_misses: u64,
    pub cycles: u64,
    pub kkt_error: f64,
    /// Switching times (s, from now), the first `n_switching_times` are valid.
    pub switching_times: [f64; MAX_SWITCHES],
    pub n_switching_times: u32,
    pub iterations: u32,
    /// Current contact-sequence phase index.
    pub phase: u32,
    /// Jumps done of the current request.
    pub jumps_done: u32,
    /// Updates the MPC retried from a cold interior point since the daemon started.
    pub retried_updates: u32,
    /// [`MpcMode`] as u8.
    pub mode: u8,
    /// [`Failsafe`] as u8.
    pub failsafe: u8,
    pub sto_enabled: u8,
    /// [`RetryCause`] of the latest retried update (sticky; `None` if there was none).
    pub last_retry_cause: u8,
    /// NUL-padded ASCII.
    pub message: [u8; MSG_LEN],
    /// Real time achieved (set once at start-up, repeated in every sample).
    pub rt: DaemonRt,
}

impl MpcStatus {
    pub fn switching_times(&self) -> &[f64] {
        &self.switching_times[..(self.n_switching_times as usize).min(MAX_SWITCHES)]
    }

    /// Copies up to `MAX_SWITCHES` times; returns how many were kept.
    pub fn set_switching_times(&mut self, ts: &[f64]) -> usize {
        let n = ts.len().min(MAX_SWITCHES);
        self.switching_times[..n].copy_from_slice(&ts[..n]);
        self.switching_times[n..].fill(0.0);
        self.n_switching_times = n as u32;
        n
    }

    pub fn set_message(&mut self, s: &str) {
        write_ascii(&mut self.message, s);
    }

    pub fn message(&self) -> &str {
        read_ascii(&self.message)
    }
}

u8_enum! {
    /// What the client asks.
    pub enum RequestKind { Status = 0, Stand = 1, Jump = 2, Damp = 3 }
}

/// A client request to the daemon.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("kairos.ClientRequest.v1")]
pub struct ClientRequest {
    pub header: Header,
    /// Forward jump length, m (jump).
    pub length: f64,
    /// Lateral jump length, m, positive to the left (jump).
    pub lateral: f64,
    /// Backward jump length, m (jump).
    pub back: f64,
    /// Yaw rotation per jump, degrees, positive counter-clockwise (jump).
    pub yaw_deg: f64,
    /// Number of jumps (jump).
    pub count: u32,
    /// [`RequestKind`] as u8.
    pub kind: u8,
    /// 1 = switching-time optimization on (jump).
    pub sto: u8,
    pub _pad: [u8; 2],
}

impl ClientRequest {
    pub fn new(kind: RequestKind) -> Self {
        Self {
            kind: kind as u8,
            sto: 1,
            count: 1,
            ..Default::default()
        }
    }

    pub fn jump(length: f64, lateral: f64, back: f64, yaw_deg: f64, count: u32, sto: bool) -> Self {
        Self {
            length,
            lateral,
            back,
            yaw_deg,
            count,
            sto: sto as u8,
            ..Self::new(RequestKind::Jump)
        }
    }

    pub fn kind(&self) -> Option<RequestKind> {
        RequestKind::from_u8(self.kind)
    }
}

u8_enum! {
    /// Reply status.
    pub enum ReplyCode { Ok = 0, Rejected = 1, Busy = 2, InvalidArgument = 3, Failed = 4 }
}

/// The daemon's reply to a [`ClientRequest`], with a status snapshot.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("kairos.ClientReply.v3")]
pub struct ClientReply {
    pub header: Header,
    pub status: MpcStatus,
    /// [`ReplyCode`] as u8.
    pub code: u8,
    pub _pad: [u8; 7],
    /// NUL-padded ASCII.
    pub message: [u8; MSG_LEN],
}

impl ClientReply {
    pub fn new(code: ReplyCode, message: &str) -> Self {
        let mut r = Self {
            code: code as u8,
            ..Default::default()
        };
        write_ascii(&mut r.message, message);
        r
    }

    pub fn code(&self) -> Option<ReplyCode> {
        ReplyCode::from_u8(self.code)
    }

    pub fn message(&self) -> &str {
        read_ascii(&self.message)
    }
}

zeroed_default!(
    LowState,
    JointCommand,
    RobotState,
    MpcStatus,
    ClientRequest,
    ClientReply
);

message!(LowState, crate::services::LOW_STATE, 1, 8);
message!(JointCommand, crate::services::JOINT_COMMAND, 1, 2);
message!(RobotState, crate::services::ROBOT_STATE, 1, 4);
message!(MpcStatus, crate::services::MPC_STATUS, 4, 4);
message!(ClientRequest, crate::services::CLIENT, 1, 2);
message!(ClientReply, crate::services::CLIENT, 3, 2);

/// Writes `s` as NUL-padded ASCII, truncated; non-ASCII bytes become `?`.
pub fn write_ascii(dst: &mut [u8], s: &str) {
    dst.fill(0);
    let n = dst.len().saturating_sub(1);
    for (d, b) in dst.iter_mut().zip(s.bytes().take(n)) {
        *d = if b.is_ascii() && b != 0 { b } else { b'?' };
    }
}

/// Reads a NUL-padded ASCII field (stops at the first NUL or non-ASCII byte).
pub fn read_ascii(src: &[u8]) -> &str {
    let n = src
        .iter()
        .position(|&b| b == 0 || !b.is_ascii())
        .unwrap_or(src.len());
    // ASCII is valid UTF-8.
    core::str::from_utf8(&src[..n]).unwrap_or("")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check<T: Message>() {
        // SAFETY: type_name has no preconditions for the derive's implementation.
        let name = unsafe { <T as ZeroCopySend>::type_name() };
        assert!(name.starts_with("kairos."), "{name}");
        assert!(
            name.ends_with(&format!(".v{}", T::VERSION)),
            "{name} vs VERSION {}",
            T::VERSION
        );
        assert_eq!(
            core::mem::size_of::<T>() % 8,
            0,
            "{name} size not a multiple of 8"
        );
        assert_eq!(T::default().header().seq, 0);
    }

    #[test]
    fn type_names_carry_the_version_and_sizes_are_padded() {
        check::<LowState>();
        check::<JointCommand>();
        check::<RobotState>();
        check::<MpcStatus>();
        check::<ClientRequest>();
        check::<ClientReply>();
    }

    #[test]
    fn zeroed_command_is_damping_and_unknown_mode_is_damping() {
        let mut c = JointCommand::default();
        assert_eq!(c.mode(), CommandMode::Damping);
        c.mode = 77;
        assert_eq!(c.mode(), CommandMode::Damping);
        c.mode = 1;
        assert_eq!(c.mode(), CommandMode::Position);
        assert!(c.is_finite());
        c.kp[3] = f64::NAN;
        assert!(!c.is_finite());
    }

    #[test]
    fn ascii_fields_truncate_and_replace() {
        let mut s = MpcStatus::default();
        s.set_message("solver ok ✓");
        assert_eq!(s.message(), "solver ok ???");
        let long = "x".repeat(200);
        s.set_message(&long);
        assert_eq!(s.message().len(), MSG_LEN - 1);
        let r = ClientReply::new(ReplyCode::Busy, "busy");
        assert_eq!((r.code(), r.message()), (Some(ReplyCode::Busy), "busy"));
    }

    #[test]
    fn switching_times_capacity() {
        let mut s = MpcStatus::default();
        let ts: Vec<f64> = (0..20).map(|i| i as f64 * 0.1).collect();
        assert_eq!(s.set_switching_times(&ts), MAX_SWITCHES);
        assert_eq!(s.switching_times(), &ts[..MAX_SWITCHES]);
        s.set_switching_times(&ts[..2]);
        assert_eq!(s.switching_times(), &ts[..2]);
    }

    #[test]
    fn daemon_rt_carries_every_step_and_errno() {
        use kairos_rt::{RtReport, StepStatus, ThreadRtReport};
        let control = RtReport {
            preempt_rt: false,
            mlock: StepStatus::Degraded,
            timer_slack: StepStatus::NotRequested,
            thread: ThreadRtReport {
                core: Some(1),
                pin: StepStatus::Applied,
                fifo_priority: Some(80),
                fifo: StepStatus::Refused { errno: 1 },
            },
        };
        let worker = ThreadRtReport {
            core: None,
            pin: StepStatus::NotRequested,
            fifo_priority: Some(79),
            fifo: StepStatus::Invalid,
        };
        let rt = DaemonRt::new(&control, Some(&[worker; 9]));
        assert_eq!(rt.reported, 1);
        assert_eq!(rt.mlock(), Some(StepStatus::Degraded));
        assert_eq!((rt.control.core, rt.control.fifo_priority), (1, 80));
        assert_eq!(rt.control.pin(), Some(StepStatus::Applied));
        assert_eq!(rt.control.fifo(), Some(StepStatus::Refused { errno: 1 }));
        assert_eq!(rt.pool_threads, 10, "the true pool size, not the capacity");
        assert_eq!(rt.workers().len(), MAX_POOL_WORKERS);
        assert_eq!(
            (rt.workers()[6].core, rt.workers()[6].fifo()),
            (-1, Some(StepStatus::Invalid))
        );
        let no_mpc = DaemonRt::new(&control, None);
        assert_eq!((no_mpc.pool_threads, no_mpc.workers().len()), (0, 0));
        let one = DaemonRt::new(&control, Some(&[]));
        assert_eq!((one.pool_threads, one.workers().len()), (1, 0));
        assert_eq!(DaemonRt::default().reported, 0);
        assert_eq!(step_from_wire(9, 0), None);
    }

    #[test]
    fn staleness_from_header() {
        let h = Header {
            seq: 3,
            stamp_ns: 1_000,
            ..Default::default()
        };
        assert_eq!(h.age_ns(5_000), 4_000);
        assert_eq!(h.age_ns(500), 0);
        assert!(!h.is_stale(5_000, 4_000));
        assert!(h.is_stale(5_001, 4_000));
        assert!(
            Header::default().is_stale(0, u64::MAX),
            "never published is stale"
        );
    }
}
