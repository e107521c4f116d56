//! Real-time mode: the jump's initial solve runs on a helper thread while the standing MPC keeps
//! updating (no update waits for it), and the prepared jump takes over at its start time.

use std::time::{Duration, Instant};

use kairos_daemon::config::{ControllerKind, DaemonConfig, LoopMode};
use kairos_daemon::mpc::MpcController;
use kairos_daemon::{Controller, JumpRequest, Policy, StateView};
use kairos_mpc::MpcPhase;

fn standing_state(cfg: &DaemonConfig, t: f64) -> StateView {
    let mut q = [0.0; 19];
    q[2] = 0.3;
    q[6] = 1.0;
    q[7..].copy_from_slice(&cfg.stand.pose);
    StateView {
        stamp_ns: (t * 1e9) as u64,
        seq: 0,
        t,
        q,
        v: [0.0; 18],
        status: Some(kairos_ipc::EstimatorStatus::Running),
        contact_mask: 0b1111,
    }
}

/// One 0.6 m forward jump with STO.
fn forward_jump() -> JumpRequest {
    JumpRequest {
        forward: 0.6,
        lateral: 0.0,
        yaw: 0.0,
        count: 1,
        sto: true,
    }
}

#[test]
fn standing_mpc_keeps_commanding_while_the_jump_is_prepared() {
    let cfg = DaemonConfig {
        mode: LoopMode::Realtime,
        controller: ControllerKind::Mpc,
        jump_lead_ms: 200.0,
        ..Default::default()
    };
    let model = cfg.load_model().unwrap();
    let mut c = MpcController::new(&cfg, model).unwrap();
    let dt = 1.0 / cfg.rate_hz;
    let mut t = 1.0;
    c.start(&standing_state(&cfg, t)).unwrap();
    let mut out = Policy::default();
    c.update(&standing_state(&cfg, t), &mut out).unwrap();
    let jump = forward_jump();
    let t_req = Instant::now();
    c.request_jump(&standing_state(&cfg, t), &jump).unwrap();
    let returned = t_req.elapsed();
    // A second request while one is prepared is refused.
    assert!(c.request_jump(&standing_state(&cfg, t), &jump).is_err());
    let (t_start, _) = c.prepared().expect("a preparation runs");
    assert!((t_start - (t + 0.2)).abs() < 1e-12);

    let mut updates_while_preparing = 0;
    let mut slowest = Duration::ZERO;
    let wall = Instant::now();
    loop {
        let (_, ready) = c.prepared().expect("still preparing");
        // Robot time runs on up to the start; the test then holds it until the solve is done
        // (in the daemon a late preparation drops the jump).
        if t + dt < t_start || ready {
            t += dt;
        } else {
            std::thread::sleep(Duration::from_millis(5));
        }
        let t0 = Instant::now();
        c.update(&standing_state(&cfg, t), &mut out).unwrap();
        slowest = slowest.max(t0.elapsed());
        assert!(out.tau_ff.iter().all(|x| x.is_finite()));
        if !c.preparing() {
            break;
        }
        assert_eq!(c.phase(), MpcPhase::Standing, "stands until the start");
        updates_while_preparing += 1;
        assert!(
            wall.elapsed() < Duration::from_secs(120),
            "preparation never finished"
        );
    }
    let prep_wall = wall.elapsed();
    assert!(t + 1e-9 >= t_start, "swapped in at {t}, start {t_start}");
    assert!(
        matches!(c.phase(), MpcPhase::Jumping { .. }),
        "{:?}",
        c.phase()
    );
    eprintln!(
        "jump prep: request returned in {:.1} ms; {updates_while_preparing} standing updates \
         (slowest {:.1} ms) during {:.2} s of preparation",
        returned.as_secs_f64() * 1e3,
        slowest.as_secs_f64() * 1e3,
        prep_wall.as_secs_f64()
    );
    assert!(
        returned < Duration::from_millis(50),
        "request blocked {returned:?}"
    );
    // Every update is an ordinary MPC update, far below the initial solve's seconds.
    assert!(
        slowest < prep_wall / 3,
        "slowest update {slowest:?} of {prep_wall:?}"
    );
    assert!(updates_while_preparing >= 10);
}

#[test]
fn realtime_start_solves_on_the_helper_and_then_takes_over() {
    let cfg = DaemonConfig {
        mode: LoopMode::Realtime,
        controller: ControllerKind::Mpc,
        ..Default::default()
    };
    let model = cfg.load_model().unwrap();
    let mut c = MpcController::new(&cfg, model).unwrap();
    let mut t = 1.0;
    let first = Instant::now();
    assert_eq!(c.start_nonblocking(&standing_state(&cfg, t)), Ok(false));
    let returned = first.elapsed();
    let wall = Instant::now();
    let mut polls = 0;
    while !c.start_nonblocking(&standing_state(&cfg, t)).unwrap() {
        polls += 1;
        t += 1.0 / cfg.rate_hz;
        assert!(wall.elapsed() < Duration::from_secs(120), "never ready");
        std::thread::sleep(Duration::from_millis(2));
    }
    let solve = wall.elapsed();
    let mut out = Policy::default();
    c.update(&standing_state(&cfg, t), &mut out).unwrap();
    assert!(out.tau_ff.iter().all(|x| x.is_finite()));
    assert!(out.tau_ff.iter().any(|&x| x != 0.0), "the MPC's policy");
    eprintln!(
        "realtime start: first call returned in {:.2} ms; initial solve ready after {polls} \
         polls ({:.0} ms)",
        returned.as_secs_f64() * 1e3,
        solve.as_secs_f64() * 1e3
    );
    // Thread start-up only (the solve itself takes tens of ms in release, more in dev).
    assert!(
        returned < Duration::from_millis(50),
        "start blocked {returned:?}"
    );
    assert!(polls > 0, "the initial solve takes more than one poll");
    // The prepared jump still works after the swap (the old MPC is the spare again).
    let jump = forward_jump();
    c.request_jump(&standing_state(&cfg, t), &jump).unwrap();
    assert!(c.preparing());
}
