//! The switching-time gradient of the stage evaluation, ∂L/∂t_e = H_e − H_{e+1}
//! (H_k = Σ over phase-k grids of the 1/N_k-scaled ∂L/∂D), equals a central
//! finite difference of the Lagrangian in the event times (grids re-spread,
//! primal and dual iterate fixed per grid).

mod common;

use common::*;
use kairos_ocp::contact::ContactSequence;
use kairos_ocp::grid::{StageKind, TimeDiscretization};
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::robot::RobotModel;
use kairos_ocp::settings::{CostSettings, OcpSettings, SolverSettings};
use kairos_ocp::solver::OcpSolver;
use kairos_rbd::RootJoint;

/// Σ_i [costs + νᵀE + ξᵀP + zᵀg + λ_{i+1}ᵀc_i] at the solver's iterate on `td`.
fn lagrangian(s: &OcpSolver<RbdRobot>, td: &TimeDiscretization, cs: &ContactSequence) -> f64 {
    let m = &s.model;
    let nv = m.nv;
    let mut dd = m.new_data();
    let mut total = 0.0;
    for i in 0..td.len() {
        let g = td.grid(i);
        let si = s.solution(i);
        let next = (g.kind != StageKind::Terminal).then(|| s.solution(i + 1));
        m.eval_residuals(&mut dd, g, cs, si, next);
        let l = dd.layout;
        let r = &dd.r;
        let mut w = vec![0.0; l.n_cost];
        m.cost_weights_into(&l, g, &mut w);
        for k in 0..l.n_cost {
            total += 0.5 * w[k] * r[l.row_cost() + k].powi(2);
        }
        for k in 0..l.nw {
            total += si.nu_eq[k] * r[k];
        }
        for k in 0..l.ns {
            total += si.xi[k] * r[l.row_p() + k];
        }
        for k in 0..l.n_ineq {
            total += si.dual[k] * r[l.row_ineq() + k];
        }
        if let Some(n) = next {
            for k in 0..2 * nv {
                total += n.lam[k] * r[l.row_dyn() + k];
            }
        }
    }
    total
}

fn check(mut solver: OcpSolver<RbdRobot>, seed: u64) {
    let n = solver.n_grids();
    let nv = solver.model.nv;
    let mut rng = Lcg(seed);
    for i in 0..n {
        let s = solver.solution_mut(i);
        for x in s.v.iter_mut() {
            *x += 0.3 * rng.uniform();
        }
        for x in s.u.iter_mut() {
            *x += rng.uniform();
        }
        for x in s.w.iter_mut() {
            *x += 0.5 * rng.uniform();
        }
        for x in s
            .lam
            .iter_mut()
            .chain(s.nu_eq.iter_mut())
            .chain(s.xi.iter_mut())
        {
            *x = 0.5 * rng.uniform();
        }
        for x in s.dual.iter_mut() {
            *x = 0.5 + 0.4 * rng.uniform();
        }
    }
    for i in 0..n {
        let mut dq = vec![0.0; nv];
        for x in dq.iter_mut() {
            *x = 0.05 * rng.uniform();
        }
        let q0 = solver.solution(i).q.clone();
        let mut q = q0.clone();
        solver.model.robot.integrate(&q0, &dq, &mut q);
        solver.solution_mut(i).q.copy_from_slice(&q);
    }
    solver.newton_direction().expect("evaluation");
    let ne = solver.lq().num_events();
    assert!(ne >= 1);
    for e in 0..ne {
        let mut h = 0.0;
        for i in 0..n {
            let d = solver.stage_data(i);
            if !d.has_sto {
                continue;
            }
            let ph = solver.lq().grids[i].phase;
            if ph == e {
                h += d.sto_h;
            } else if ph == e + 1 {
                h -= d.sto_h;
            }
        }
        let eps = 1e-4;
        let mut lp = 0.0;
        for sgn in [1.0, -1.0] {
            let mut cs = solver.contact_sequence().clone();
            let t = cs.event(e).time + sgn * eps;
            cs.set_event_time(e, t).unwrap();
            let mut td = solver.grids().clone();
            td.respread(&cs).unwrap();
            lp += sgn * lagrangian(&solver, &td, &cs);
        }
        let fd = lp / (2.0 * eps);
        eprintln!("event {e}: analytic {h:.9e} fd {fd:.9e}");
        assert!(
            (h - fd).abs() < 1e-6 * (1.0 + fd.abs()),
            "event {e}: dL/dt {h:e} vs finite difference {fd:e}"
        );
        assert!(fd.abs() > 1e-3, "a trivial gradient proves nothing");
    }
}

fn weights() -> CostSettings {
    let mut q_weight = vec![1.0; 18];
    q_weight[0] = 0.0;
    CostSettings {
        q_weight_terminal: vec![10.0; 18],
        q_weight_impact: vec![5.0; 18],
        q_weight,
        v_weight: vec![0.5; 18],
        v_weight_terminal: vec![2.0; 18],
        v_weight_impact: vec![1.0; 18],
        a_weight: vec![1e-2; 18],
        dv_weight_impact: vec![1e-2; 18],
        u_weight: vec![1e-3; 12],
        force_weight: 1e-4,
        impulse_weight: 1e-4,
        ..Default::default()
    }
}

/// Floating base, lift-off and touch-down (with the switching constraint) both optimized.
#[test]
fn sto_gradient_matches_lagrangian_fd() {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let air = phase(&robot, &q, &[], 0.5);
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    cs.push_back(air, 0.1, true).unwrap();
    cs.push_back(ground, 0.21, true).unwrap();
    let ocp = OcpSettings {
        horizon: 0.3,
        n_grids: 6,
        cost: weights(),
        ..Default::default()
    };
    let solver = OcpSolver::new(robot, ocp, SolverSettings::default(), cs, &q).unwrap();
    assert!(solver.sto_enabled());
    assert!(solver.grids().grids().iter().any(|g| g.switching.is_some()));
    check(solver, 7);
}
