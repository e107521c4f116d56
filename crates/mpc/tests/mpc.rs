//! The jump MPC on the A1 model: standing solve, update, policy, errors, no allocation.

use kairos_mpc::settings::FailureRetry;
use kairos_mpc::{JumpMpc, JumpPattern, MpcError, MpcPhase, MpcSettings};
use kairos_ocp::status::SolveStatus;
use kairos_testing::{CountingAlloc, count_allocations};

// Per thread: tests run in parallel; the MPC solves on the calling thread (1 solver thread).
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");

fn model() -> kairos_rbd::Model {
    kairos_rbd::Model::from_urdf_file(URDF, kairos_rbd::RootJoint::FreeFlyer).unwrap()
}

fn settings() -> MpcSettings {
    MpcSettings {
        init_iterations: 10,
        ..Default::default()
    }
}

/// Standing configuration with the feet frames on z = 0.02 (sphere radius).
fn stand_q(mpc: &JumpMpc) -> Vec<f64> {
    let mut q = mpc.q_ref().to_vec();
    q[2] += 0.02;
    q
}

/// Standing at t = 0, a forward 0.6 m jump requested, three updates: returns the state and time.
fn forward_jump_warmed_up(mpc: &mut JumpMpc) -> (Vec<f64>, Vec<f64>, f64) {
    let q = stand_q(mpc);
    let v = vec![0.0; 18];
    mpc.init(0.0, &q, &v).unwrap();
    mpc.request_jump(0.0, &JumpPattern::forward(0.6)).unwrap();
    let mut t = 0.0;
    for _ in 0..3 {
        t += 0.0025;
        mpc.update(t, &q, &v).unwrap();
    }
    (q, v, t)
}

#[test]
fn standing_update_policy_and_gains() {
    let mut mpc = JumpMpc::new(model(), settings()).unwrap();
    let q = stand_q(&mpc);
    let v = vec![0.0; 18];
    mpc.init(0.0, &q, &v).unwrap();
    assert_eq!(mpc.info().phase, MpcPhase::Standing);
    let mut t = 0.0;
    for _ in 0..3 {
        t += 0.0025;
        mpc.update(t, &q, &v).unwrap();
    }
    let info = *mpc.info();
    assert_eq!(info.iterations, 2);
    assert!(info.kkt_error.is_finite());
    assert_eq!(info.n_switching_times, 0);
    let p = *mpc.policy();
    // Feed-forward torques hold the weight: thighs and calves carry load, |tau| within limits.
    assert!(p.tau_ff.iter().all(|x| x.is_finite() && x.abs() < 33.5));
    assert!(
        p.tau_ff.iter().map(|x| x.abs()).sum::<f64>() > 1.0,
        "{:?}",
        p.tau_ff
    );
    // q_des is the solution's grid-0 joint configuration.
    let s0 = mpc.solver().solution(0);
    for j in 0..12 {
        assert_eq!(p.q_des[j], s0.q[7 + j]);
        assert_eq!(p.dq_des[j], s0.v[6 + j]);
        assert_eq!(p.tau_ff[j], s0.u[j]);
    }
    // Gains are the (clamped) negative diagonal joint blocks of the grid-0 Riccati gain.
    let k = &mpc.solver().mpc_riccati_factors()[0].K;
    let s = mpc.settings();
    for j in 0..12 {
        assert_eq!(p.kp[j], (-k[(j, 6 + j)]).clamp(0.0, s.kp_max), "kp {j}");
        assert_eq!(
            p.kd[j],
            (-k[(j, 18 + 6 + j)]).clamp(0.0, s.kd_max),
            "kd {j}"
        );
    }
    assert!(
        p.kp.iter().any(|&g| g > 0.0),
        "some position feedback: {:?}",
        p.kp
    );
}

#[test]
fn nan_state_is_refused_with_the_element_named() {
    let mut mpc = JumpMpc::new(model(), settings()).unwrap();
    let q = stand_q(&mpc);
    let v = vec![0.0; 18];
    assert!(matches!(
        mpc.update(0.0, &q, &v),
        Err(MpcError::NotInitialized)
    ));
    mpc.init(0.0, &q, &v).unwrap();
    let mut bad = v.clone();
    bad[7] = f64::NAN;
    match mpc.update(0.0025, &q, &bad) {
        Err(MpcError::BadState {
            what: "v",
            index: 7,
            ..
        }) => {}
        other => panic!("expected BadState, got {other:?}"),
    }
    let mut badq = q.clone();
    badq[3] = f64::INFINITY;
    assert!(matches!(
        mpc.update(0.0025, &badq, &v),
        Err(MpcError::BadState {
            what: "q",
            index: 3,
            ..
        })
    ));
    assert!(matches!(
        mpc.update(0.0025, &q[..5], &v),
        Err(MpcError::StateLength { .. })
    ));
    assert!(matches!(
        mpc.update(-1.0, &q, &v),
        Err(MpcError::BadTime { .. })
    ));
    // Still usable afterwards.
    mpc.update(0.0025, &q, &v).unwrap();
}

#[test]
fn jump_request_plans_events_and_pops_them() {
    let mut mpc = JumpMpc::new(model(), settings()).unwrap();
    let q = stand_q(&mpc);
    let v = vec![0.0; 18];
    mpc.init(0.0, &q, &v).unwrap();
    assert!(
        mpc.request_jump(
            0.0,
            &JumpPattern {
                count: 0,
                ..Default::default()
            }
        )
        .is_err()
    );
    mpc.request_jump(0.0, &JumpPattern::forward(0.6)).unwrap();
    let info = *mpc.info();
    eprintln!(
        "initial jump solve: {} iterations, KKT {:e}",
        info.iterations, info.kkt_error
    );
    assert_eq!(info.n_switching_times, 2);
    assert!((info.switching_times[0] - 0.2).abs() < 1e-12);
    assert!((info.switching_times[1] - 0.5).abs() < 1e-12);
    assert_eq!(
        info.phase,
        MpcPhase::Jumping {
            jump_index: 0,
            phase: 0
        }
    );
    assert!(matches!(
        mpc.request_jump(0.0, &JumpPattern::default()),
        Err(MpcError::Busy(_))
    ));
    let tg = mpc.targets()[0];
    assert!((tg.base[0] - q[0] - 0.6).abs() < 1e-9);
    // The OCP has a lift and an impact in the horizon.
    assert_eq!(mpc.solver().grids().n_events(), 2);
    // Past the lift-off time (open loop: the measured state is kept) the event pops.
    mpc.update(0.1999, &q, &v).unwrap();
    assert_eq!(
        mpc.info().phase,
        MpcPhase::Jumping {
            jump_index: 0,
            phase: 1
        }
    );
    assert_eq!(mpc.solver().contact_sequence().n_events(), 1);
    // Dwell bounds: phase 0 one sample, then the landing phase grown by the elapsed time.
    let d = mpc.min_dwell_times();
    assert_eq!(d.len(), 2);
    assert_eq!(d[0], 0.0025);
    assert!((d[1] - (0.2 + 0.1999)).abs() < 1e-9, "{d:?}");
}

#[test]
fn update_allocates_nothing_after_warm_up() {
    let mut mpc = JumpMpc::new(model(), settings()).unwrap();
    let (q, v, mut t) = forward_jump_warmed_up(&mut mpc);
    let allocs = count_allocations(|| {
        for _ in 0..5 {
            t += 0.0025;
            mpc.update(t, &q, &v).unwrap();
        }
    });
    assert_eq!(allocs, 0, "allocations in update");
}

/// The update that pops an event changes the number of phases (dwell rows
/// shift within their reserved capacity).
#[test]
fn event_pop_update_allocates_nothing() {
    let mut mpc = JumpMpc::new(model(), settings()).unwrap();
    let q = stand_q(&mpc);
    let v = vec![0.0; 18];
    mpc.init(0.0, &q, &v).unwrap();
    mpc.request_jump(0.0, &JumpPattern::forward(0.6)).unwrap();
    mpc.update(0.0025, &q, &v).unwrap();
    let allocs = count_allocations(|| {
        mpc.update(0.2, &q, &v).unwrap();
    });
    assert_eq!(allocs, 0, "allocations in the update that pops an event");
}

/// A warm start that fails (every kept dual blown up to 1e300: the barrier
/// terms overflow) ends the update with `failure_retry` off; the default retries
/// it once from a cold interior point, reports the retry, allocates nothing,
/// and the following updates warm-start again.
#[test]
fn failing_warm_start_is_retried_from_a_cold_interior_point() {
    let run = |retry: FailureRetry| {
        let mut mpc = JumpMpc::new(
            model(),
            MpcSettings {
                failure_retry: retry,
                ..settings()
            },
        )
        .unwrap();
        let (q, v, mut t) = forward_jump_warmed_up(&mut mpc);
        assert_eq!(mpc.info().retry_cause, None);
        for i in 0..mpc.solver().n_grids() {
            mpc.solver_mut().solution_mut(i).dual.fill(1e300);
        }
        t += 0.0025;
        let mut result = Ok(());
        let allocs = count_allocations(|| result = mpc.update(t, &q, &v).map(|_| ()));
        (mpc, result, allocs, t)
    };
    let (_, off, _, _) = run(FailureRetry::Off);
    assert!(
        matches!(
            off,
            Err(MpcError::Solver {
                status: SolveStatus::NumericalError,
                ..
            })
        ),
        "the injected warm start must fail without a retry: {off:?}"
    );
    for retry in [FailureRetry::ColdIpm, FailureRetry::ColdIpmFrozenTimes] {
        let (mut mpc, on, allocs, mut t) = run(retry);
        on.unwrap();
        let info = *mpc.info();
        assert_eq!(info.retry_cause, Some(SolveStatus::NumericalError));
        assert_eq!(info.retries, 1);
        assert!(info.kkt_error.is_finite() && info.iterations == 2);
        assert_eq!(allocs, 0, "allocations in the retried update ({retry:?})");
        let (q, v) = (stand_q(&mpc), vec![0.0; 18]);
        for _ in 0..3 {
            t += 0.0025;
            mpc.update(t, &q, &v).unwrap();
            assert_eq!(mpc.info().retry_cause, None);
        }
        assert_eq!(mpc.info().retries, 1);
        // The times are optimized again after a frozen retry.
        assert!(
            mpc.solver().contact_sequence().event(0).sto,
            "{retry:?} left the times frozen"
        );
    }
}

/// Warm start (open loop, the measured state held at the stand): slacks and
/// duals travel with the remapped solution (only the first grids, whose
/// joint-limit rows depend on the grid index, and grids of another inequality
/// layout start over), dwell rows are kept, the eq. 16 bound on the touch-down
/// holds at every update and the KKT error comes down. Re-initializing every
/// sample (the old behaviour) lets the touch-down pass the bound.
#[test]
fn warm_start_keeps_the_interior_point_and_eq16() {
    let run = |warm: bool| {
        let mut mpc = JumpMpc::new(
            model(),
            MpcSettings {
                warm_start_ipm: warm,
                ..Default::default()
            },
        )
        .unwrap();
        let q = stand_q(&mpc);
        let v = vec![0.0; 18];
        mpc.init(0.0, &q, &v).unwrap();
        mpc.request_jump(0.0, &JumpPattern::forward(0.6)).unwrap();
        let mut t = 0.0;
        let (mut kkt, mut excess) = (Vec::new(), f64::NEG_INFINITY);
        for _ in 0..20 {
            t += 0.0025;
            if mpc.update(t, &q, &v).is_err() {
                break;
            }
            kkt.push(mpc.info().kkt_error);
            // Latest touch-down allowed by eq. 16: t + T − Δ_last (= 0.6).
            let latest = t + 0.8 - mpc.min_dwell_times().last().unwrap();
            assert!((latest - 0.6).abs() < 1e-9);
            excess = excess.max(mpc.solver().switching_times()[1] - latest);
            if warm {
                let r = mpc.warm_start_report();
                assert!(r.reinitialized_grids <= 2, "{r:?}");
                assert_eq!(r.reinitialized_dwell, 0, "{r:?}");
                assert_eq!(r.repaired, 0, "{r:?}");
            }
        }
        (kkt, excess)
    };
    let (warm, warm_excess) = run(true);
    let (cold, cold_excess) = run(false);
    eprintln!("warm: excess {warm_excess:.2e} s, KKT {warm:.2?}");
    eprintln!("cold: excess {cold_excess:.2e} s, KKT {cold:.2?}");
    assert_eq!(warm.len(), 20, "every warm update solves");
    assert!(
        warm_excess <= 0.0,
        "touch-down past eq. 16 by {warm_excess} s"
    );
    assert!(*warm.last().unwrap() < 10.0, "{warm:?}");
}

/// Convergence of the initial (frozen-time) jump solve; a study, prints only.
/// `cargo test -p kairos-mpc --test mpc initial_solve_study -- --ignored --nocapture`
#[test]
#[ignore]
fn initial_solve_study() {
    for (iters, exact) in [(50, false), (100, false), (50, true), (100, true)] {
        let mut s = MpcSettings {
            init_iterations: iters,
            ..Default::default()
        };
        if exact {
            s.init_hessian = kairos_ocp::settings::HessianMode::Exact;
        }
        let mut mpc = JumpMpc::new(model(), s).unwrap();
        let q = stand_q(&mpc);
        let v = vec![0.0; 18];
        mpc.init(0.0, &q, &v).unwrap();
        let t0 = std::time::Instant::now();
        mpc.request_jump(0.0, &JumpPattern::forward(0.6)).unwrap();
        let i = mpc.info();
        eprintln!(
            "init {iters} iterations exact={exact}: {} done, KKT {:e}, {:.2} s",
            i.iterations,
            i.kkt_error,
            t0.elapsed().as_secs_f64()
        );
    }
}
