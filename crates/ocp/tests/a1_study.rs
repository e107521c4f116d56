//! Studies of the offline A1 jump solve (ignored; they print diagnostics).
//! `cargo test -p kairos-ocp --test a1_study -- --ignored --nocapture`

mod common;

use common::jump::{Jump, describe_end};

use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::settings::{HessianMode, OcpSettings, SolverSettings};
use kairos_ocp::solver::OcpSolver;

/// Per-block KKT norms: E, switching constraint, dynamics, inequality residual,
/// complementarity, Lagrangian gradient.
fn breakdown(s: &OcpSolver<RbdRobot>) -> [f64; 6] {
    let nv = s.model.nv;
    let mut b = [0.0; 6];
    for i in 0..s.n_grids() {
        let d = s.stage_data(i);
        let l = d.layout;
        b[0] += d.r[..l.nw].iter().map(|x| x * x).sum::<f64>();
        b[1] += d.r[l.row_p()..l.row_p() + l.ns]
            .iter()
            .map(|x| x * x)
            .sum::<f64>();
        if l.has_dyn {
            b[2] += d.r[l.row_dyn()..l.row_dyn() + 2 * nv]
                .iter()
                .map(|x| x * x)
                .sum::<f64>();
        }
        b[3] += d.ineq_res[..l.n_ineq].iter().map(|x| x * x).sum::<f64>();
        b[4] += d.cmpl[..l.n_ineq].iter().map(|x| x * x).sum::<f64>();
        b[5] += d.g_kkt[..l.nz].iter().map(|x| x * x).sum::<f64>();
    }
    b.map(f64::sqrt)
}

fn env<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|x| x.parse().ok())
        .unwrap_or(d)
}

/// KKT blocks per iteration (exact Hessian below `EXACT_BELOW`; `GN=1`: Gauss–Newton only).
#[test]
#[ignore]
fn study_breakdown() {
    let settings = SolverSettings {
        kkt_tol: 1e-6,
        max_iter: 1,
        fd_step: env("FD", 1e-6),
        hessian_regularization: env("REG", 1e-9),
        hessian: if std::env::var("GN").is_ok() {
            HessianMode::GaussNewton
        } else {
            HessianMode::Exact
        },
        exact_hessian_below: env("EXACT_BELOW", 1.0),
        ..Default::default()
    };
    let fw: f64 = env("FW", 0.0);
    let (mut solver, q0, _) =
        Jump::FORWARD.solver(settings, |o: &mut OcpSettings| o.cost.force_weight = fw);
    let v0 = vec![0.0; 18];
    solver.set_initial_state(&q0, &v0);
    for it in 0..env("ITERS", 40usize) {
        let t = std::time::Instant::now();
        let kkt = solver.iterate().unwrap();
        let b = breakdown(&solver);
        eprintln!(
            "it {it:3} kkt {kkt:10.3e} E {:9.2e} P {:9.2e} dyn {:9.2e} ineq {:9.2e} cmpl {:9.2e} grad {:9.2e} ({:.2} s)",
            b[0],
            b[1],
            b[2],
            b[3],
            b[4],
            b[5],
            t.elapsed().as_secs_f64()
        );
    }
}

/// The Newton step equals the dense KKT solve on the A1 jump at iterate `AT`.
#[test]
#[ignore]
fn study_dense_late_iterate() {
    let settings = SolverSettings {
        kkt_tol: 1e-6,
        max_iter: env("AT", 22usize),
        ..Default::default()
    };
    let (mut solver, q0, _) = Jump::FORWARD.solver(settings, |_| {});
    let v0 = vec![0.0; 18];
    solver.solve(&q0, &v0);
    eprintln!("kkt at the check {:e}", solver.stats().kkt_error);
    if std::env::var("EXACT").is_ok() {
        solver.model.hessian = HessianMode::Exact;
    }
    common::kkt::dense_check_here(&mut solver);
}

/// The jump with optimized switching times from (`TL`, `TD`).
#[test]
#[ignore]
fn study_sto_jump() {
    let settings = SolverSettings {
        kkt_tol: 1e-6,
        max_iter: env("ITERS", 100usize),
        hessian: HessianMode::Exact,
        n_threads: 2,
        exact_hessian_below: env("EXACT_BELOW", 20.0),
        line_search: if std::env::var("LS").is_ok() {
            kairos_ocp::settings::LineSearchMode::Filter
        } else {
            kairos_ocp::settings::LineSearchMode::None
        },
        max_dts: env("MAX_DTS", 0.1),
        sto_reg: kairos_ocp::sto::StoRegSettings {
            mode: kairos_ocp::sto::StoRegMode::KktThreshold,
            kkt_threshold: env("FREEZE_ABOVE", 1e-4),
            ..Default::default()
        },
        ..Default::default()
    };
    let jump = Jump {
        t_lift: env("TL", 0.2),
        t_touchdown: env("TD", 0.5),
        sto: true,
        ..Jump::FORWARD
    };
    let (mut solver, q0, _) = jump.solver(settings, |_| {});
    // robotoc's MPCJump at init: [T/N, min flight 0.2, min ground 0.2].
    let md: f64 = env("MIN_DWELL", 0.2);
    solver.set_min_dwell_times(&[0.04, md, md]).unwrap();
    let v0 = vec![0.0; 18];
    if std::env::var("TRACE").is_ok() {
        solver.set_initial_state(&q0, &v0);
        for it in 0..env("ITERS", 100usize) {
            let kkt = solver.iterate().unwrap();
            eprintln!(
                "it {it:3} kkt {kkt:9.3e} traj {:9.3e} times {:?} dts {:?} ap {:.3}",
                solver.kkt_trajectory(),
                solver.switching_times(),
                &solver.lq_solution().dts[..2],
                solver.stats().primal_steps.last().unwrap_or(&0.0)
            );
        }
        return;
    }
    let st = solver.solve(&q0, &v0);
    let s = solver.stats();
    eprintln!(
        "{st:?} iterations {} kkt {:e} times {:?}\nhistory {:?}\nsteps {:?}",
        s.iterations,
        s.kkt_error,
        solver.switching_times(),
        s.kkt_history,
        s.primal_steps
    );
}

/// Fixed-time jump at (`TL`, `TD`) with the exact Hessian below `EXACT_BELOW`.
#[test]
#[ignore]
fn study_fixed_times() {
    let settings = SolverSettings {
        kkt_tol: 1e-6,
        max_iter: env("ITERS", 100usize),
        hessian: HessianMode::Exact,
        exact_hessian_below: env("EXACT_BELOW", 1.0),
        n_threads: 2,
        ..Default::default()
    };
    let jump = Jump {
        t_lift: env("TL", 0.15),
        t_touchdown: env("TD", 0.45),
        ..Jump::FORWARD
    };
    let (mut solver, q0, _) = jump.solver(settings, |_| {});
    let st = solver.solve(&q0, &[0.0; 18]);
    let h: Vec<String> = solver
        .stats()
        .kkt_history
        .iter()
        .map(|k| format!("{k:.1e}"))
        .collect();
    eprintln!("{st:?} {} | {}", solver.stats().iterations, h.join(" "));
}

/// The jump's end with extra base-x weights towards the landing reference:
/// `WXT` terminal, `WXI` impact, `WXS` stage; `WCT` terminal CoM-x weight; `JT`
/// terminal joint weight, `VT` terminal velocity weight; `LS=1` filter line search;
/// `GN=1`
/// Gauss–Newton only, else exact below `EXACT_BELOW`.
#[test]
#[ignore]
fn study_landing_weights() {
    let settings = SolverSettings {
        kkt_tol: 1e-6,
        max_iter: env("ITERS", 100usize),
        hessian: if std::env::var("GN").is_ok() {
            HessianMode::GaussNewton
        } else {
            HessianMode::Exact
        },
        exact_hessian_below: env("EXACT_BELOW", 1.0),
        n_threads: 2,
        line_search: if std::env::var("LS").is_ok() {
            kairos_ocp::settings::LineSearchMode::Filter
        } else {
            kairos_ocp::settings::LineSearchMode::None
        },
        barrier: env("BARRIER", 1e-3),
        ..Default::default()
    };
    let (wxt, wxi, wxs, wct) = (
        env("WXT", 0.0),
        env("WXI", 0.0),
        env("WXS", 0.0),
        env("WCT", 0.0),
    );
    // CoM of the standing configuration moved by the jump.
    let c_land = {
        use kairos_ocp::robot::RobotModel;
        let p = Jump::FORWARD.problem();
        let mut q = p.q0.clone();
        q[0] += Jump::FORWARD.length;
        p.robot.com(&mut p.robot.new_data(), &q)
    };
    let (mut solver, q0, targets) = Jump::FORWARD.solver(settings, |o: &mut OcpSettings| {
        o.cost.q_weight_terminal[0] = wxt;
        o.cost.q_weight_impact[0] = wxi;
        o.cost.q_weight[0] = wxs;
        for w in &mut o.cost.q_weight_terminal[6..] {
            *w = env("JT", *w);
        }
        for w in &mut o.cost.v_weight_terminal {
            *w = env("VT", *w);
        }
        if wct > 0.0 {
            o.cost.com = Some(kairos_ocp::settings::PointCost {
                reference: c_land,
                weight: [0.0; 3],
                weight_terminal: [wct, 0.0, 0.0],
                weight_impact: [0.0; 3],
            });
        }
    });
    let t = std::time::Instant::now();
    let st = solver.solve(&q0, &[0.0; 18]);
    let s = solver.stats();
    let h: Vec<String> = s.kkt_history.iter().map(|k| format!("{k:.1e}")).collect();
    eprintln!(
        "WXT {wxt} WXI {wxi} WXS {wxs} WCT {wct}: {st:?} in {} iterations, KKT {:e}, {:.1} s, cost {:.4}\n{}",
        s.iterations,
        s.kkt_error,
        t.elapsed().as_secs_f64(),
        solver.cost(),
        h.join(" ")
    );
    describe_end(&solver, &q0, &targets);
}
