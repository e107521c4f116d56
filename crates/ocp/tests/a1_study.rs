//! Studies of the offline A1 jump solve (ignored; they print diagnostics).
//! `cargo test -p kairos-ocp --test a1_study -- --ignored --nocapture`

mod common;

#[path = "a1_jump.rs"]
#[allow(dead_code)]
mod jump;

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
        jump::jump_solver_with(settings, |o: &mut OcpSettings| o.cost.force_weight = fw);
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
    let (mut solver, q0, _) = jump::jump_solver(settings);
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
    let (mut solver, q0, _) = jump::jump_solver_times(
        settings,
        |_: &mut OcpSettings| {},
        env("TL", 0.2),
        env("TD", 0.5),
        true,
    );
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
    let (mut solver, q0, _) = jump::jump_solver_times(
        settings,
        |_: &mut OcpSettings| {},
        env("TL", 0.15),
        env("TD", 0.45),
        false,
    );
    let st = solver.solve(&q0, &[0.0; 18]);
    let h: Vec<String> = solver
        .stats()
        .kkt_history
        .iter()
        .map(|k| format!("{k:.1e}"))
        .collect();
    eprintln!("{st:?} {} | {}", solver.stats().iterations, h.join(" "));
}
