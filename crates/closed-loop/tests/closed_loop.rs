//! Issue 5 closed-loop tests (lockstep, deterministic; MPC-STO unless said).
//! Each jump run takes 15-30 s (test profile, shared 2-core machine). Every STO
//! run also checks the eq. 16 bound at every sample.

use kairos_closed_loop::{JumpOutcome, LoopError, RunSettings, judge, run, run_logged};
use kairos_mpc::settings::FailureRetry;
use kairos_mpc::{JumpPattern, MpcError};

fn jump(p: JumpPattern, duration: f64, guess: Option<(f64, f64)>) -> JumpOutcome {
    judged_run(&RunSettings {
        jump: Some(p),
        jump_at: 0.1,
        duration,
        guess,
        ..Default::default()
    })
}

fn judged_run(rs: &RunSettings) -> JumpOutcome {
    let log = run(rs).expect("closed loop runs");
    let o = judge(&log, 1.0, 0.1);
    eprintln!("{o:?}");
    // eq. 16: the last event in the horizon never passes t + T − Δ_last.
    assert!(
        o.max_dwell_violation <= 1e-6,
        "eq. 16 bound passed by {} s",
        o.max_dwell_violation
    );
    o
}

#[test]
fn standing_two_seconds_holds_the_base_within_1cm() {
    let rs = RunSettings {
        duration: 2.0,
        ..Default::default()
    };
    let log = run(&rs).unwrap();
    let r0 = &log.records[0];
    let mut worst: f64 = 0.0;
    for r in &log.records {
        let d =
            ((r.q[0] - r0.q[0]).powi(2) + (r.q[1] - r0.q[1]).powi(2) + (r.q[2] - r0.q[2]).powi(2))
                .sqrt();
        worst = worst.max(d);
        assert!(r.tilt_deg() < 2.0, "tilt {} at {}", r.tilt_deg(), r.t);
    }
    let end = log.records.last().unwrap();
    eprintln!(
        "max base deviation {worst:.4} m, p99 update {:.2} ms",
        log.solve_time_percentile(0.99) * 1e3
    );
    assert!(end.t > 1.99);
    assert!(worst < 0.01, "base moved {worst} m");
}

#[test]
fn forward_sto_jump_lands_0_6m_ahead_upright() {
    let o = jump(JumpPattern::forward(0.6), 2.3, None);
    assert!(o.success, "{o:?}");
    assert!((o.travel[0] - 0.6).abs() <= 0.05, "travel {:?}", o.travel);
}

/// With `jump_cost`'s joint-acceleration weight (1e-3) the legs' swing in the
/// flight rolled the base to −15° at touch-down and the jump turned over on
/// ±0.02 s guesses (`sideways_joint_acceleration_weight`, docs/study/ANALYSIS.md).
#[test]
fn lateral_0_4m_jump_succeeds() {
    let o = jump(JumpPattern::lateral(0.4), 2.3, None);
    assert!(o.success && o.max_tilt_after_deg < 20.0, "{o:?}");
}

/// The lateral jump with its guesses 0.02 s early and the robot dropped from 3 mm.
#[test]
fn lateral_jump_lands_from_a_perturbed_start() {
    let o = judged_run(&RunSettings {
        jump: Some(JumpPattern::lateral(0.4)),
        guess: Some((0.18, 0.48)),
        start_offset: [0.0, 0.0, 0.003],
        duration: 2.3,
        ..Default::default()
    });
    assert!(o.success && o.max_tilt_after_deg < 20.0, "{o:?}");
}

#[test]
fn back_0_3m_jump_succeeds() {
    let o = jump(JumpPattern::back(0.3), 2.3, None);
    assert!(o.success, "{o:?}");
}

#[test]
fn yaw_30deg_jump_succeeds() {
    let o = jump(JumpPattern::rotation(0.1, 30f64.to_radians()), 2.3, None);
    assert!(o.success, "{o:?}");
    assert!(
        (o.yaw_change - 30f64.to_radians()).abs() < 10f64.to_radians(),
        "yaw {}",
        o.yaw_change
    );
}

#[test]
fn two_successive_forward_jumps_succeed() {
    let p = JumpPattern {
        count: 2,
        ..JumpPattern::forward(0.3)
    };
    let o = jump(p, 3.2, None);
    assert!(o.success, "{o:?}");
    assert!((o.travel[0] - 0.6).abs() <= 0.1, "travel {:?}", o.travel);
}

#[test]
fn far_off_guess_sto_succeeds() {
    let o = jump(JumpPattern::forward(0.6), 2.3, Some((0.35, 0.65)));
    assert!(o.success, "{o:?}");
}

/// An update that fails in the solver (at t = 0.45 s every dual is blown up to
/// 1e300 before the update: the warm start's barrier terms overflow) ends the run without
/// the retry; retried from a cold interior point (`failure_retry`, default) the loop runs to
/// the end. (Until session 6 this used the fixed-time study cell
/// lift-off 0.10 s / touch-down 0.40 s, which failed on its own; it no longer does.)
#[test]
fn failed_update_is_retried_and_the_loop_goes_on() {
    let mut rs = RunSettings {
        jump: Some(JumpPattern::forward(0.6)),
        duration: 2.1,
        blow_up_duals_at: Some(0.45),
        ..Default::default()
    };
    rs.mpc.failure_retry = FailureRetry::Off;
    let (_, err) = run_logged(&rs);
    assert!(
        matches!(
            err,
            Some(LoopError::Mpc {
                source: MpcError::Solver { .. },
                ..
            })
        ),
        "without the retry the injected update must fail in the solver: {err:?}"
    );
    rs.mpc.failure_retry = FailureRetry::default();
    let (log, err) = run_logged(&rs);
    assert!(err.is_none(), "{err:?}");
    eprintln!("{} updates retried", log.retried_updates());
    assert!(log.retried_updates() >= 1);
    assert!(log.records.last().unwrap().t > 2.09);
}
