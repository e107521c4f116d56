//! The daemon's decision logic, free of IPC and clocks so it can be tested directly: which
//! controller runs, client requests, and the failsafes.
//!
//! Failsafes (ARCHITECTURE.md §6):
//! * stale or non-finite joint state → hold the last valid policy for `hold_ms`, then damping;
//! * controller failure (error, non-finite policy, lost base estimate for the MPC, deadline
//!   overruns for longer than `hold_ms` in real-time mode) → hold the last valid policy for
//!   `hold_ms`, then the stand controller (or damping, `after_solver_failure`).
//!
//! Every state is reported in `mpc_status` (`failsafe`, `message`).

use kairos_ipc::{
    ClientReply, ClientRequest, CommandMode, DaemonRt, Failsafe, MpcMode, MpcStatus, ReplyCode,
    RequestKind, RetryCause,
};
use kairos_rt::{DeadlineMonitor, RtReport};

use crate::config::{DaemonConfig, Fallback, LoopMode};
use crate::controller::{ControlError, ControlInfo, Controller, JumpRequest, Policy, StateView};
use crate::stand::StandController;

/// Timing of the failsafes, ns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorSettings {
    pub realtime: bool,
    pub state_timeout_ns: u64,
    pub hold_ns: u64,
    pub budget_ns: u64,
    pub overrun_is_failure: bool,
    pub after_solver_failure: Fallback,
    /// Fallen when the estimated base tilt exceeds this (deg); 0 = off.
    pub max_tilt_deg: f64,
}

impl SupervisorSettings {
    pub fn from_config(c: &DaemonConfig) -> Self {
        Self {
            realtime: c.mode == LoopMode::Realtime,
            state_timeout_ns: (c.failsafe.state_timeout_ms * 1e6) as u64,
            hold_ns: (c.failsafe.hold_ms * 1e6) as u64,
            budget_ns: c.budget_ns(),
            overrun_is_failure: c.failsafe.overrun_is_failure,
            after_solver_failure: c.failsafe.after_solver_failure,
            max_tilt_deg: c.failsafe.max_tilt_deg,
        }
    }
}

/// Which controller drives the joints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Active {
    /// Damping commands.
    Off,
    Stand,
    Mpc,
}

/// What to send this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    pub mode: CommandMode,
    pub policy: Policy,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fault {
    /// Joint state unusable: only damping is safe.
    State,
    /// The controller could not produce a policy; the stand controller still can.
    Controller,
}

/// The supervisor.
pub struct Supervisor {
    settings: SupervisorSettings,
    stand: StandController,
    mpc: Option<Box<dyn Controller>>,
    active: Active,
    /// Hand over from the stand ramp to the MPC once standing.
    want_mpc: bool,
    mode: MpcMode,
    failsafe: Failsafe,
    policy: Policy,
    last_valid: Option<Policy>,
    fault_since: Option<u64>,
    overrun_since: Option<u64>,
    monitor: DeadlineMonitor,
    info: ControlInfo,
    /// Retried MPC updates since start-up and the latest cause (status).
    retried_updates: u32,
    last_retry_cause: RetryCause,
    last_compute_ns: u64,
    last_compute_cpu_ns: u64,
    message: &'static str,
    last_state: Option<StateView>,
    /// Why the stand controller replaced the MPC; survives a transient hold so the status
    /// keeps saying so until a client request.
    fallback_reason: Option<&'static str>,
    /// The control thread's real-time outcome (`run` sets it after `sched::apply`).
    control_rt: Option<RtReport>,
    clock: fn() -> u64,
    /// The control thread's CPU time (tells computing from waiting for a core).
    cpu_clock: fn() -> u64,
}

fn damping() -> Output {
    Output {
        mode: CommandMode::Damping,
        policy: Policy::default(),
    }
}

impl Supervisor {
    pub fn new(
        settings: SupervisorSettings,
        stand: StandController,
        mpc: Option<Box<dyn Controller>>,
    ) -> Self {
        Self {
            settings,
            stand,
            mpc,
            active: Active::Off,
            want_mpc: false,
            mode: MpcMode::Idle,
            failsafe: Failsafe::None,
            policy: Policy::default(),
            last_valid: None,
            fault_since: None,
            overrun_since: None,
            monitor: DeadlineMonitor::new(settings.budget_ns),
            info: ControlInfo::default(),
            retried_updates: 0,
            last_retry_cause: RetryCause::None,
            last_compute_ns: 0,
            last_compute_cpu_ns: 0,
            message: "idle: waiting for a stand request",
            last_state: None,
            fallback_reason: None,
            control_rt: None,
            clock: kairos_rt::monotonic_ns,
            cpu_clock: kairos_rt::clock::thread_cpu_ns,
        }
    }

    /// Replaces the clock that times controller updates (tests), as both the wall and the
    /// thread-CPU clock.
    pub fn with_clock(mut self, clock: fn() -> u64) -> Self {
        self.clock = clock;
        self.cpu_clock = clock;
        self
    }

    pub fn active(&self) -> Active {
        self.active
    }

    pub fn mode(&self) -> MpcMode {
        self.mode
    }

    pub fn failsafe(&self) -> Failsafe {
        self.failsafe
    }

    pub fn message(&self) -> &'static str {
        self.message
    }

    pub fn monitor(&self) -> &DeadlineMonitor {
        &self.monitor
    }

    /// Real time: records a timer wake-up (late wake-ups and skipped periods).
    pub fn record_tick(&mut self, tick: &kairos_rt::Tick) {
        self.monitor.record_tick(tick);
    }

    /// What the control thread got of its real-time request; `status` reports it together
    /// with the MPC's stage-pool workers.
    pub fn set_control_rt(&mut self, report: RtReport) {
        self.control_rt = Some(report);
    }

    pub fn has_mpc(&self) -> bool {
        self.mpc.is_some()
    }

    fn stale(&self, now_ns: u64, s: &StateView) -> bool {
        self.settings.realtime && now_ns.saturating_sub(s.stamp_ns) > self.settings.state_timeout_ns
    }

    fn go_damp(&mut self, failsafe: Failsafe, message: &'static str) -> Output {
        self.active = Active::Off;
        self.want_mpc = false;
        self.mode = MpcMode::Damping;
        self.failsafe = failsafe;
        self.message = message;
        self.fault_since = None;
        self.overrun_since = None;
        self.last_valid = None;
        self.fallback_reason = None;
        damping()
    }

    /// One control cycle. `now_ns`: CLOCK_MONOTONIC in real-time mode, the newest sample's
    /// stamp in lockstep. `state`: the newest state received (may be old or absent).
    pub fn step(&mut self, now_ns: u64, state: Option<&StateView>) -> Output {
        if let Some(s) = state {
            self.last_state = Some(*s);
        }
        if self.active == Active::Off {
            return damping();
        }
        let Some(s) = state.filter(|s| s.joints_ok() && !self.stale(now_ns, s)) else {
            let msg = if state.is_none_or(|s| s.joints_ok()) {
                "robot state stale"
            } else {
                "robot state non-finite"
            };
            return self.fault(now_ns, Fault::State, None, msg);
        };
        let s = *s;
        if self.settings.max_tilt_deg > 0.0
            && s.base_ok()
            && s.tilt_deg() > self.settings.max_tilt_deg
        {
            return self.go_damp(Failsafe::Damping, "fell over: base tilt above max_tilt_deg");
        }
        if self.active == Active::Stand
            && self.want_mpc
            && self.mode == MpcMode::Standing
            && s.base_ok()
        {
            let mpc = self.mpc.as_mut().expect("want_mpc only with an MPC");
            match mpc.start_nonblocking(&s) {
                Ok(true) => {
                    self.active = Active::Mpc;
                    self.message = "standing MPC";
                }
                // The stand controller commands meanwhile.
                Ok(false) => self.message = "standing; MPC starting",
                Err(_) => {
                    self.want_mpc = false;
                    self.failsafe = Failsafe::StandFallback;
                    self.message = "MPC init failed: stand controller holds";
                }
            }
        }
        let ctrl: &mut dyn Controller = match self.active {
            Active::Mpc => self.mpc.as_deref_mut().expect("active MPC exists"),
            _ => &mut self.stand,
        };
        if ctrl.needs_base_state() && !s.base_ok() {
            return self.fault(now_ns, Fault::Controller, Some(&s), "base state lost");
        }
        let (t0, cpu0) = ((self.clock)(), (self.cpu_clock)());
        let r = ctrl.update(&s, &mut self.policy);
        let dt = (self.clock)().saturating_sub(t0);
        let cpu = (self.cpu_clock)().saturating_sub(cpu0);
        self.last_compute_ns = dt;
        self.last_compute_cpu_ns = cpu;
        let missed = self.monitor.record_compute(dt, cpu);
        match r {
            Ok(info) if self.policy.is_finite() => {
                if self.settings.realtime && self.settings.overrun_is_failure && missed {
                    let since = *self.overrun_since.get_or_insert(now_ns);
                    if now_ns - since > self.settings.hold_ns {
                        return self.fault(
                            now_ns,
                            Fault::Controller,
                            Some(&s),
                            "deadline overruns",
                        );
                    }
                } else {
                    self.overrun_since = None;
                }
                if self.mode == MpcMode::StandRamp && info.mode == MpcMode::Standing {
                    self.message = if self.failsafe == Failsafe::StandFallback {
                        "standing (stand controller fallback)"
                    } else {
                        "standing"
                    };
                }
                // The message follows the MPC's phases ("jump requested" is not the state).
                if self.active == Active::Mpc && info.mode != self.mode {
                    self.message = match info.mode {
                        MpcMode::Jumping => "jumping",
                        MpcMode::Landing => "landing",
                        _ => "standing MPC",
                    };
                }
                self.info = info;
                if info.retry_cause != RetryCause::None {
                    self.retried_updates += 1;
                    self.last_retry_cause = info.retry_cause;
                }
                self.mode = info.mode;
                self.last_valid = Some(self.policy);
                self.fault_since = None;
                if self.failsafe == Failsafe::HoldingPolicy {
                    (self.failsafe, self.message) = match self.fallback_reason {
                        Some(reason) => (Failsafe::StandFallback, reason),
                        None => (Failsafe::None, "recovered"),
                    };
                }
                Output {
                    mode: CommandMode::Position,
                    policy: self.policy,
                }
            }
            Ok(_) => self.fault(now_ns, Fault::Controller, Some(&s), "non-finite policy"),
            Err(e) => {
                let msg = match e {
                    ControlError::Solver { .. } => "solver failed",
                    ControlError::NonFinite { .. } => "controller non-finite",
                    ControlError::NotReady { .. } => "controller not ready",
                    ControlError::Unsupported { .. } => "controller unsupported",
                };
                self.fault(now_ns, Fault::Controller, Some(&s), msg)
            }
        }
    }

    fn fault(
        &mut self,
        now_ns: u64,
        kind: Fault,
        s: Option<&StateView>,
        msg: &'static str,
    ) -> Output {
        let since = *self.fault_since.get_or_insert(now_ns);
        if let Some(p) = self.last_valid
            && now_ns.saturating_sub(since) <= self.settings.hold_ns
        {
            self.failsafe = Failsafe::HoldingPolicy;
            self.message = msg;
            return Output {
                mode: CommandMode::Position,
                policy: p,
            };
        }
        self.fault_since = None;
        self.overrun_since = None;
        let stand_ok = kind == Fault::Controller
            && self.settings.after_solver_failure == Fallback::Stand
            && self.active != Active::Stand;
        if let Some(s) = s.filter(|_| stand_ok)
            && self.stand.start(s).is_ok()
        {
            self.active = Active::Stand;
            self.want_mpc = false;
            self.failsafe = Failsafe::StandFallback;
            self.fallback_reason = Some(msg);
            self.message = msg;
            if let Ok(info) = self.stand.update(s, &mut self.policy) {
                self.mode = info.mode;
                self.info = info;
                self.last_valid = Some(self.policy);
                return Output {
                    mode: CommandMode::Position,
                    policy: self.policy,
                };
            }
        }
        self.go_damp(Failsafe::Damping, msg)
    }

    /// Answers a client request (called between cycles).
    pub fn handle(&mut self, now_ns: u64, req: &ClientRequest) -> ClientReply {
        let (code, msg): (ReplyCode, std::borrow::Cow<'static, str>) = match req.kind() {
            None => (ReplyCode::InvalidArgument, "unknown request kind".into()),
            Some(RequestKind::Status) => (ReplyCode::Ok, self.message.into()),
            Some(RequestKind::Damp) => {
                self.go_damp(Failsafe::None, "damping (client request)");
                (ReplyCode::Ok, "damping".into())
            }
            Some(RequestKind::Stand) => self.request_stand(now_ns),
            Some(RequestKind::Jump) => self.request_jump(now_ns, req),
        };
        let mut r = ClientReply::new(code, &msg);
        r.status = self.status(now_ns);
        r
    }

    fn fresh_state(&self, now_ns: u64) -> Option<StateView> {
        self.last_state
            .filter(|s| s.joints_ok() && !self.stale(now_ns, s))
    }

    fn request_stand(&mut self, now_ns: u64) -> (ReplyCode, std::borrow::Cow<'static, str>) {
        let Some(s) = self.fresh_state(now_ns) else {
            return (
                ReplyCode::Rejected,
                "no fresh robot state (are the bridge and estimator running?)".into(),
            );
        };
        if matches!(self.mode, MpcMode::Jumping | MpcMode::Landing) {
            return (ReplyCode::Busy, "jumping; stand after landing".into());
        }
        if self.active != Active::Off && matches!(self.mode, MpcMode::StandRamp | MpcMode::Standing)
        {
            // After a fallback, standing again means: give the MPC another try.
            if self.fallback_reason.is_some() && self.mpc.is_some() {
                self.want_mpc = true;
                self.failsafe = Failsafe::None;
                self.fallback_reason = None;
                self.message = "stand controller; MPC re-armed";
                return (
                    ReplyCode::Ok,
                    "MPC re-armed: it takes over once standing".into(),
                );
            }
            return (ReplyCode::Ok, "already standing".into());
        }
        if let Err(e) = self.stand.start(&s) {
            return (ReplyCode::Failed, e.to_string().into());
        }
        self.active = Active::Stand;
        self.want_mpc = self.mpc.is_some();
        self.mode = MpcMode::StandRamp;
        self.failsafe = Failsafe::None;
        self.fallback_reason = None;
        self.fault_since = None;
        self.overrun_since = None;
        self.message = "stand ramp";
        (ReplyCode::Ok, "stand ramp started".into())
    }

    fn request_jump(
        &mut self,
        _now_ns: u64,
        req: &ClientRequest,
    ) -> (ReplyCode, std::borrow::Cow<'static, str>) {
        let j = match jump_from_request(req) {
            Ok(j) => j,
            Err(e) => return (ReplyCode::InvalidArgument, e.into()),
        };
        if self.mpc.is_none() {
            return (
                ReplyCode::Rejected,
                "no MPC in this daemon (controller = \"stand\"): jumps need controller = \"mpc\""
                    .into(),
            );
        }
        if self.fallback_reason.is_some() {
            return (
                ReplyCode::Rejected,
                "MPC replaced by the stand controller after a failure (see status); \
                 `kairos stand` re-arms it"
                    .into(),
            );
        }
        if self.active != Active::Mpc || self.mode != MpcMode::Standing {
            return (
                ReplyCode::Rejected,
                "not standing under the MPC yet (run `kairos stand` and wait)".into(),
            );
        }
        let Some(s) = self.last_state else {
            return (ReplyCode::Rejected, "no robot state".into());
        };
        let mpc = self.mpc.as_mut().expect("checked");
        match mpc.request_jump(&s, &j) {
            Ok(()) => {
                self.message = "jump requested";
                (ReplyCode::Ok, "jump accepted".into())
            }
            Err(e) => (ReplyCode::Failed, e.to_string().into()),
        }
    }

    /// The status sample as of now.
    pub fn status(&self, _now_ns: u64) -> MpcStatus {
        let d = self.monitor.summary();
        let mut st = MpcStatus {
            solve_time_ns: self.last_compute_ns,
            solve_p50_ns: d.compute_p50_ns,
            solve_p99_ns: d.compute_p99_ns,
            solve_cpu_time_ns: self.last_compute_cpu_ns,
            solve_cpu_p50_ns: d.compute_cpu_p50_ns,
            solve_cpu_p99_ns: d.compute_cpu_p99_ns,
            deadline_misses: d.misses + d.missed_periods,
            cpu_misses: d.cpu_misses,
            cycles: d.cycles,
            kkt_error: self.info.kkt_error,
            iterations: self.info.iterations,
            phase: self.info.phase,
            jumps_done: self.info.jumps_done,
            mode: self.mode as u8,
            failsafe: self.failsafe as u8,
            sto_enabled: self.info.sto as u8,
            retried_updates: self.retried_updates,
            last_retry_cause: self.last_retry_cause as u8,
            ..Default::default()
        };
        let n = self
            .info
            .n_switching_times
            .min(self.info.switching_times.len());
        st.set_switching_times(&self.info.switching_times[..n]);
        st.set_message(self.message);
        if let Some(control) = &self.control_rt {
            let workers = self.mpc.as_ref().and_then(|m| m.worker_reports());
            st.rt = DaemonRt::new(control, workers);
        }
        st
    }
}

/// Checks a jump request's arguments and converts them (forward = length − back).
pub fn jump_from_request(r: &ClientRequest) -> Result<JumpRequest, &'static str> {
    let vals = [r.length, r.lateral, r.back, r.yaw_deg];
    if !vals.iter().all(|x| x.is_finite()) {
        return Err("jump: non-finite argument");
    }
    if r.length < 0.0 || r.back < 0.0 {
        return Err("jump: length and back must be >= 0");
    }
    if r.length > 0.0 && r.back > 0.0 {
        return Err("jump: give either length (forward) or back, not both");
    }
    let forward = r.length - r.back;
    if forward.abs() > 1.0 || r.lateral.abs() > 1.0 {
        return Err("jump: at most 1 m per jump in each direction");
    }
    if r.yaw_deg.abs() > 90.0 {
        return Err("jump: |yaw| at most 90 degrees per jump");
    }
    if forward == 0.0 && r.lateral == 0.0 && r.yaw_deg == 0.0 {
        return Err("jump: give --length, --lateral, --back or --yaw");
    }
    if !(1..=10).contains(&r.count) {
        return Err("jump: count must be 1..=10");
    }
    Ok(JumpRequest {
        forward,
        lateral: r.lateral,
        yaw: r.yaw_deg.to_radians(),
        count: r.count,
        sto: r.sto != 0,
    })
}
