//! Supervisor logic without processes: requests, stand ramp, MPC hand-over, and every failsafe
//! path (stale / NaN state, solver failure, deadline overruns), with a fake MPC and a fake clock.

use std::cell::Cell;
use std::rc::Rc;

use kairos_daemon::config::Fallback;
use kairos_daemon::{
    Active, ControlError, ControlInfo, Controller, JumpRequest, Policy, StandController,
    StandSettings, StateView, Supervisor, SupervisorSettings,
};
use kairos_ipc::{
    ClientRequest, CommandMode, EstimatorStatus, Failsafe, MpcMode, ReplyCode, RequestKind,
    RetryCause,
};

const MS: u64 = 1_000_000;

thread_local! {
    static CLOCK: Cell<u64> = const { Cell::new(0) };
}

fn fake_clock() -> u64 {
    CLOCK.with(|c| c.get())
}

fn advance_clock(ns: u64) {
    CLOCK.with(|c| c.set(c.get() + ns));
}

fn settings(realtime: bool) -> SupervisorSettings {
    SupervisorSettings {
        realtime,
        state_timeout_ns: 10 * MS,
        hold_ns: 20 * MS,
        budget_ns: 2_500_000,
        overrun_is_failure: true,
        after_solver_failure: Fallback::Stand,
        max_tilt_deg: 60.0,
    }
}

fn state(t_ns: u64) -> StateView {
    let mut s = StateView {
        stamp_ns: t_ns,
        seq: t_ns / MS,
        t: t_ns as f64 * 1e-9,
        q: [0.0; 19],
        v: [0.0; 18],
        status: Some(EstimatorStatus::Running),
        contact_mask: 0xf,
    };
    s.q[2] = 0.3;
    s.q[6] = 1.0;
    for leg in 0..4 {
        s.q[7 + 3 * leg..10 + 3 * leg].copy_from_slice(&[0.0, 1.2, -2.5]);
    }
    s
}

#[derive(Clone, Default)]
struct Knobs {
    fail: Rc<Cell<bool>>,
    cost_ns: Rc<Cell<u64>>,
    jumps: Rc<Cell<u32>>,
    starts: Rc<Cell<u32>>,
    /// `start_nonblocking` answers "still preparing" this many more times.
    start_pending: Rc<Cell<u32>>,
    /// The mode the fake reports (Standing unless set).
    mode: Rc<Cell<Option<MpcMode>>>,
    /// The retry cause the fake reports for its updates.
    retry: Rc<Cell<RetryCause>>,
}

/// An "MPC" that holds the stand pose with a feed-forward marker, fails or takes time on demand.
struct FakeMpc(Knobs);

const MARK: f64 = 7.0;

impl Controller for FakeMpc {
    fn name(&self) -> &'static str {
        "fake-mpc"
    }
    fn needs_base_state(&self) -> bool {
        true
    }
    fn start(&mut self, _s: &StateView) -> Result<(), ControlError> {
        self.0.starts.set(self.0.starts.get() + 1);
        Ok(())
    }
    fn start_nonblocking(&mut self, s: &StateView) -> Result<bool, ControlError> {
        let left = self.0.start_pending.get();
        if left > 0 {
            self.0.start_pending.set(left - 1);
            return Ok(false);
        }
        self.start(s).map(|()| true)
    }
    fn update(&mut self, _s: &StateView, out: &mut Policy) -> Result<ControlInfo, ControlError> {
        advance_clock(self.0.cost_ns.get());
        if self.0.fail.get() {
            return Err(ControlError::Solver {
                controller: "fake-mpc",
                reason: "test",
            });
        }
        out.tau_ff = [MARK; 12];
        out.kp = [30.0; 12];
        Ok(ControlInfo {
            mode: self.0.mode.get().unwrap_or(MpcMode::Standing),
            iterations: 2,
            kkt_error: 1e-4,
            retry_cause: self.0.retry.get(),
            ..Default::default()
        })
    }
    fn request_jump(&mut self, _s: &StateView, j: &JumpRequest) -> Result<(), ControlError> {
        self.0.jumps.set(j.count);
        Ok(())
    }
    fn worker_reports(&self) -> Option<&[kairos_rt::ThreadRtReport]> {
        Some(&FAKE_WORKERS)
    }
}

/// The fake MPC's stage pool: one worker that got its pin but not SCHED_FIFO.
const FAKE_WORKERS: [kairos_rt::ThreadRtReport; 1] = [kairos_rt::ThreadRtReport {
    core: Some(1),
    pin: kairos_rt::StepStatus::Applied,
    fifo_priority: Some(79),
    fifo: kairos_rt::StepStatus::Refused { errno: 1 },
}];

fn supervisor(realtime: bool, mpc: Option<Knobs>) -> Supervisor {
    let stand = StandController::new(StandSettings {
        ramp_time_s: 0.1,
        ..Default::default()
    });
    let mpc = mpc.map(|k| Box::new(FakeMpc(k)) as Box<dyn Controller>);
    Supervisor::new(settings(realtime), stand, mpc).with_clock(fake_clock)
}

/// A supervisor standing under the fake MPC (stand ramp done, hand-over done) at 150 ms.
fn standing_under_the_mpc(realtime: bool, k: &Knobs) -> Supervisor {
    let mut sup = supervisor(realtime, Some(k.clone()));
    sup.step(0, Some(&state(0)));
    sup.handle(0, &req(RequestKind::Stand));
    run(&mut sup, 0, 150 * MS);
    assert_eq!(sup.active(), Active::Mpc);
    sup
}

fn req(kind: RequestKind) -> ClientRequest {
    ClientRequest::new(kind)
}

/// Runs 1 ms cycles from `t0` to `t1` (exclusive) with fresh states; returns the last output.
fn run(sup: &mut Supervisor, t0: u64, t1: u64) -> kairos_daemon::Output {
    let mut out = None;
    let mut t = t0;
    while t < t1 {
        out = Some(sup.step(t, Some(&state(t))));
        t += MS;
    }
    out.unwrap()
}

#[test]
fn idle_damps_and_stand_needs_a_fresh_state() {
    let mut sup = supervisor(true, None);
    assert_eq!(sup.step(0, None).mode, CommandMode::Damping);
    let r = sup.handle(0, &req(RequestKind::Stand));
    assert_eq!(r.code(), Some(ReplyCode::Rejected), "{}", r.message());
    // A state, but stale by the time of the request.
    sup.step(MS, Some(&state(MS)));
    let r = sup.handle(50 * MS, &req(RequestKind::Stand));
    assert_eq!(r.code(), Some(ReplyCode::Rejected));
    sup.step(60 * MS, Some(&state(60 * MS)));
    let r = sup.handle(60 * MS, &req(RequestKind::Stand));
    assert_eq!(r.code(), Some(ReplyCode::Ok), "{}", r.message());
    assert_eq!(r.status.mode, MpcMode::StandRamp as u8);
}

#[test]
fn stand_ramps_then_holds_and_damp_request_damps() {
    let mut sup = supervisor(false, None);
    sup.step(0, Some(&state(0)));
    sup.handle(0, &req(RequestKind::Stand));
    let out = run(&mut sup, 0, 50 * MS);
    assert_eq!(out.mode, CommandMode::Position);
    assert_eq!(sup.mode(), MpcMode::StandRamp);
    let out = run(&mut sup, 50 * MS, 120 * MS);
    assert_eq!(sup.mode(), MpcMode::Standing);
    assert_eq!(out.policy.q_des, StandSettings::default().pose);
    let st = sup.status(120 * MS);
    assert!(st.cycles >= 119, "{}", st.cycles);
    assert_eq!(st.deadline_misses, 0);
    let r = sup.handle(120 * MS, &req(RequestKind::Damp));
    assert_eq!(r.code(), Some(ReplyCode::Ok));
    assert_eq!(
        sup.step(121 * MS, Some(&state(121 * MS))).mode,
        CommandMode::Damping
    );
    assert_eq!(sup.mode(), MpcMode::Damping);
    assert_eq!(sup.failsafe(), Failsafe::None);
}

#[test]
fn stale_state_holds_the_last_policy_then_damps() {
    let mut sup = supervisor(true, None);
    sup.step(0, Some(&state(0)));
    sup.handle(0, &req(RequestKind::Stand));
    let good = run(&mut sup, 0, 30 * MS);
    let last = state(29 * MS);
    // No new state: stale 10 ms after its stamp, then held for 20 ms, then damping.
    let mut t = 30 * MS;
    while t <= 39 * MS {
        assert_eq!(sup.step(t, Some(&last)).mode, CommandMode::Position);
        assert_eq!(sup.failsafe(), Failsafe::None, "fresh until 10 ms");
        t += MS;
    }
    let mut held = 0;
    loop {
        let out = sup.step(t, Some(&last));
        if out.mode == CommandMode::Damping {
            break;
        }
        assert_eq!(out.policy, good.policy, "the last valid policy is held");
        assert_eq!(sup.failsafe(), Failsafe::HoldingPolicy);
        held += 1;
        t += MS;
        assert!(t < 200 * MS, "never fell back");
    }
    assert_eq!(held, 21, "held for hold_ns (20 ms) at 1 ms cycles");
    assert_eq!(sup.failsafe(), Failsafe::Damping);
    assert_eq!(sup.message(), "robot state stale");
    // A fresh state does not silently resume: a new stand request is needed.
    assert_eq!(
        sup.step(t + MS, Some(&state(t + MS))).mode,
        CommandMode::Damping
    );
    let r = sup.handle(t + MS, &req(RequestKind::Stand));
    assert_eq!(r.code(), Some(ReplyCode::Ok));
    assert_eq!(sup.failsafe(), Failsafe::None);
}

#[test]
fn nan_state_holds_then_damps_in_lockstep_too() {
    let mut sup = supervisor(false, None);
    sup.step(0, Some(&state(0)));
    sup.handle(0, &req(RequestKind::Stand));
    run(&mut sup, 0, 10 * MS);
    let mut bad = state(10 * MS);
    bad.q[9] = f64::NAN;
    let mut t = 10 * MS;
    let mut n = 0;
    while sup.step(t, Some(&bad)).mode == CommandMode::Position {
        assert_eq!(sup.failsafe(), Failsafe::HoldingPolicy);
        n += 1;
        t += MS;
        bad.stamp_ns = t;
        assert!(n < 100);
    }
    assert_eq!(n, 21);
    assert_eq!(sup.failsafe(), Failsafe::Damping);
    assert_eq!(sup.message(), "robot state non-finite");
}

#[test]
fn stand_hands_over_to_the_mpc_and_a_solver_failure_falls_back_to_stand() {
    let k = Knobs::default();
    let mut sup = supervisor(false, Some(k.clone()));
    sup.step(0, Some(&state(0)));
    sup.handle(0, &req(RequestKind::Stand));
    // Jump before standing under the MPC is refused.
    let r = sup.handle(0, &ClientRequest::jump(0.6, 0.0, 0.0, 0.0, 1, true));
    assert_eq!(r.code(), Some(ReplyCode::Rejected), "{}", r.message());
    let out = run(&mut sup, 0, 150 * MS);
    assert_eq!(sup.active(), Active::Mpc);
    assert_eq!(k.starts.get(), 1);
    assert_eq!(out.policy.tau_ff, [MARK; 12], "the MPC's policy goes out");
    let st = sup.status(150 * MS);
    assert_eq!((st.iterations, st.kkt_error), (2, 1e-4));
    let r = sup.handle(150 * MS, &ClientRequest::jump(0.6, 0.0, 0.0, 0.0, 3, true));
    assert_eq!(r.code(), Some(ReplyCode::Ok), "{}", r.message());
    assert_eq!(k.jumps.get(), 3);

    k.fail.set(true);
    let mut t = 150 * MS;
    let mut held = 0;
    loop {
        let out = sup.step(t, Some(&state(t)));
        if sup.failsafe() != Failsafe::HoldingPolicy {
            break;
        }
        assert_eq!(out.policy.tau_ff, [MARK; 12], "held MPC policy");
        held += 1;
        t += MS;
        assert!(held < 100);
    }
    assert_eq!(held, 21);
    assert_eq!(sup.failsafe(), Failsafe::StandFallback);
    assert_eq!(sup.active(), Active::Stand);
    assert_eq!(sup.message(), "solver failed");
    let out = sup.step(t + MS, Some(&state(t + MS)));
    assert_eq!(out.mode, CommandMode::Position);
    assert_eq!(out.policy.tau_ff, [0.0; 12], "stand controller output");
    // The stand fallback does not hand back to the failed MPC by itself.
    k.fail.set(false);
    run(&mut sup, t + 2 * MS, t + 300 * MS);
    assert_eq!(sup.active(), Active::Stand);
    assert_eq!(sup.failsafe(), Failsafe::StandFallback);
    // A jump now is refused with the reason; `stand` re-arms the MPC.
    let t = t + 300 * MS;
    let r = sup.handle(t, &ClientRequest::jump(0.6, 0.0, 0.0, 0.0, 1, true));
    assert_eq!(r.code(), Some(ReplyCode::Rejected));
    assert!(r.message().contains("after a failure"), "{}", r.message());
    let r = sup.handle(t, &req(RequestKind::Stand));
    assert_eq!(r.code(), Some(ReplyCode::Ok), "{}", r.message());
    assert_eq!(sup.failsafe(), Failsafe::None);
    run(&mut sup, t, t + 10 * MS);
    assert_eq!(sup.active(), Active::Mpc, "the re-armed MPC takes over");
    assert_eq!(k.starts.get(), 2);
}

#[test]
fn lost_base_estimate_is_a_controller_fault_for_the_mpc() {
    let k = Knobs::default();
    let mut sup = standing_under_the_mpc(false, &k);
    let mut t = 150 * MS;
    for _ in 0..40 {
        let mut s = state(t);
        s.status = Some(EstimatorStatus::Diverged);
        sup.step(t, Some(&s));
        t += MS;
    }
    assert_eq!(sup.failsafe(), Failsafe::StandFallback);
    assert_eq!(sup.message(), "base state lost");
}

#[test]
fn overruns_fall_back_in_realtime_but_only_count_in_lockstep() {
    for realtime in [true, false] {
        let k = Knobs::default();
        let mut sup = standing_under_the_mpc(realtime, &k);
        k.cost_ns.set(3 * MS);
        run(&mut sup, 150 * MS, 200 * MS);
        let st = sup.status(200 * MS);
        assert!(st.deadline_misses >= 22, "{}", st.deadline_misses);
        if realtime {
            assert_eq!(sup.failsafe(), Failsafe::StandFallback);
            assert_eq!(sup.message(), "deadline overruns");
        } else {
            assert_eq!(
                sup.active(),
                Active::Mpc,
                "no wall-clock decisions in lockstep"
            );
            assert_eq!(st.deadline_misses, 50);
            assert_eq!(sup.failsafe(), Failsafe::None);
        }
    }
}

#[test]
fn jump_arguments_are_checked_and_need_an_mpc() {
    let mut sup = supervisor(false, None);
    sup.step(0, Some(&state(0)));
    sup.handle(0, &req(RequestKind::Stand));
    run(&mut sup, 0, 150 * MS);
    let r = sup.handle(150 * MS, &ClientRequest::jump(0.6, 0.0, 0.0, 0.0, 1, true));
    assert_eq!(r.code(), Some(ReplyCode::Rejected));
    assert!(r.message().contains("no MPC"), "{}", r.message());
    for bad in [
        ClientRequest::jump(0.6, 0.0, 0.3, 0.0, 1, true),
        ClientRequest::jump(-0.1, 0.0, 0.0, 0.0, 1, true),
        ClientRequest::jump(f64::NAN, 0.0, 0.0, 0.0, 1, true),
        ClientRequest::jump(0.6, 0.0, 0.0, 0.0, 0, true),
        ClientRequest::jump(0.0, 0.0, 0.0, 0.0, 1, true),
        ClientRequest::jump(0.3, 0.0, 0.0, 120.0, 1, true),
    ] {
        let r = sup.handle(150 * MS, &bad);
        assert_eq!(r.code(), Some(ReplyCode::InvalidArgument), "{bad:?}");
    }
    let mut unknown = req(RequestKind::Status);
    unknown.kind = 99;
    assert_eq!(
        sup.handle(0, &unknown).code(),
        Some(ReplyCode::InvalidArgument)
    );
}

#[test]
fn a_fallen_robot_is_damped() {
    let mut sup = supervisor(false, None);
    sup.step(0, Some(&state(0)));
    sup.handle(0, &req(RequestKind::Stand));
    run(&mut sup, 0, 20 * MS);
    // 50 deg of roll: still controlled.
    let roll = |deg: f64| {
        let mut s = state(20 * MS);
        let a = deg.to_radians() / 2.0;
        s.q[3] = a.sin();
        s.q[6] = a.cos();
        s
    };
    assert_eq!(
        sup.step(20 * MS, Some(&roll(50.0))).mode,
        CommandMode::Position
    );
    assert!((roll(50.0).tilt_deg() - 50.0).abs() < 1e-9);
    // 70 deg: fallen, damping at once (no hold), said so.
    assert_eq!(
        sup.step(21 * MS, Some(&roll(70.0))).mode,
        CommandMode::Damping
    );
    assert_eq!(sup.failsafe(), Failsafe::Damping);
    assert!(sup.message().starts_with("fell over"), "{}", sup.message());
}

#[test]
fn status_reports_the_control_thread_and_the_mpc_pool_workers() {
    let control = kairos_rt::RtReport {
        preempt_rt: false,
        mlock: kairos_rt::StepStatus::Applied,
        timer_slack: kairos_rt::StepStatus::NotRequested,
        thread: kairos_rt::ThreadRtReport {
            core: Some(0),
            pin: kairos_rt::StepStatus::Applied,
            fifo_priority: Some(80),
            fifo: kairos_rt::StepStatus::Applied,
        },
    };
    let mut sup = supervisor(true, Some(Knobs::default()));
    assert_eq!(
        sup.status(0).rt.reported,
        0,
        "nothing before run() reports it"
    );
    sup.set_control_rt(control);
    let rt = sup.status(0).rt;
    assert_eq!(rt.reported, 1);
    assert_eq!(rt.control, kairos_ipc::ThreadRt::from(&control.thread));
    assert_eq!(rt.mlock(), Some(kairos_rt::StepStatus::Applied));
    assert_eq!(rt.pool_threads, 2, "the control thread and one worker");
    assert_eq!(
        rt.workers(),
        &[kairos_ipc::ThreadRt::from(&FAKE_WORKERS[0])]
    );
    // Also in every client reply.
    let r = sup.handle(0, &req(RequestKind::Status));
    assert_eq!(r.status.rt, rt);

    let mut stand_only = supervisor(true, None);
    stand_only.set_control_rt(control);
    let rt = stand_only.status(0).rt;
    assert_eq!((rt.reported, rt.pool_threads), (1, 0), "no MPC, no pool");
}

#[test]
fn the_stand_controller_commands_while_the_mpc_prepares_its_start() {
    let k = Knobs::default();
    k.start_pending.set(5);
    let mut sup = supervisor(true, Some(k.clone()));
    sup.step(0, Some(&state(0)));
    sup.handle(0, &req(RequestKind::Stand));
    // The stand ramp (0.1 s), then the MPC asks for five more cycles.
    let mut t = 0;
    while sup.mode() != MpcMode::Standing {
        sup.step(t, Some(&state(t)));
        t += MS;
        assert!(t < 200 * MS);
    }
    let mut waited = 0;
    loop {
        let out = sup.step(t, Some(&state(t)));
        t += MS;
        assert_eq!(out.mode, CommandMode::Position);
        assert_eq!(sup.failsafe(), Failsafe::None);
        if sup.active() == Active::Mpc {
            assert_eq!(out.policy.tau_ff, [MARK; 12], "the MPC commands at once");
            break;
        }
        assert_eq!(
            out.policy.tau_ff, [0.0; 12],
            "the stand controller's policy"
        );
        assert_eq!(sup.message(), "standing; MPC starting");
        waited += 1;
        assert!(waited < 10);
    }
    assert_eq!(waited, 5, "one stand cycle per pending answer");
    assert_eq!(k.starts.get(), 1);
    assert_eq!(sup.message(), "standing MPC");
}

#[test]
fn a_transient_hold_during_a_stand_fallback_keeps_saying_why() {
    let k = Knobs::default();
    let mut sup = standing_under_the_mpc(true, &k);
    k.cost_ns.set(3 * MS);
    run(&mut sup, 150 * MS, 200 * MS);
    assert_eq!(sup.failsafe(), Failsafe::StandFallback);
    k.cost_ns.set(0);
    // 5 ms without a fresh state: a hold, then fresh states again.
    let stale = state(200 * MS);
    for t in (200..215).map(|ms| ms * MS) {
        sup.step(t, Some(&stale));
    }
    assert_eq!(sup.failsafe(), Failsafe::HoldingPolicy);
    run(&mut sup, 215 * MS, 220 * MS);
    assert_eq!(sup.failsafe(), Failsafe::StandFallback, "not 'recovered'");
    assert_eq!(sup.message(), "deadline overruns");
    let r = sup.handle(220 * MS, &ClientRequest::jump(0.6, 0.0, 0.0, 0.0, 1, true));
    assert!(r.message().contains("after a failure"), "{}", r.message());
}

#[test]
fn the_status_message_follows_the_mpc_through_a_jump() {
    let k = Knobs::default();
    let mut sup = standing_under_the_mpc(true, &k);
    sup.handle(150 * MS, &ClientRequest::jump(0.6, 0.0, 0.0, 0.0, 1, true));
    assert_eq!(sup.message(), "jump requested");
    let mut t = 150 * MS;
    for (mode, message) in [
        (MpcMode::Jumping, "jumping"),
        (MpcMode::Landing, "landing"),
        (MpcMode::Standing, "standing MPC"),
    ] {
        k.mode.set(Some(mode));
        run(&mut sup, t, t + 2 * MS);
        t += 2 * MS;
        assert_eq!((sup.mode(), sup.message()), (mode, message));
    }
}

#[test]
fn status_counts_retried_updates_and_keeps_the_latest_cause() {
    let k = Knobs::default();
    let mut sup = standing_under_the_mpc(true, &k);
    let st = sup.status(150 * MS);
    assert_eq!(
        (st.retried_updates, st.last_retry_cause),
        (0, RetryCause::None as u8)
    );
    k.retry.set(RetryCause::NumericalError);
    run(&mut sup, 150 * MS, 153 * MS);
    k.retry.set(RetryCause::None);
    run(&mut sup, 153 * MS, 160 * MS);
    let st = sup.status(160 * MS);
    // Three retried updates; the cause stays reported after the retries stop.
    assert_eq!(st.retried_updates, 3);
    assert_eq!(
        RetryCause::from_u8(st.last_retry_cause),
        Some(RetryCause::NumericalError)
    );
    // A retried update still commands the MPC's policy (no failsafe).
    assert_eq!(sup.failsafe(), Failsafe::None);
}
