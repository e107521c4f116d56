//! The Newton step of the full problem (condensed stages + Riccati + expansion)
//! equals a dense solve of the *uncondensed* KKT system: every stage variable
//! (dq, dv, du, da/dδv, df/dΛ), the equality multipliers of inverse dynamics and
//! contact conditions, the switching-constraint multipliers, slacks, inequality
//! duals and costates, assembled with faer from the per-grid linearizations.

mod common;

use common::kkt::dense_check;
use common::*;
use kairos_ocp::contact::{ContactMask, ContactPhase, ContactSequence};
use kairos_ocp::grid::StageKind;
use kairos_ocp::settings::{
    ConstraintSettings, CostSettings, HessianMode, OcpSettings, SolverSettings,
};
use kairos_ocp::solver::OcpSolver;
use kairos_rbd::RootJoint;

fn settings(n_grids: usize, horizon: f64, ineq: bool) -> OcpSettings {
    let on = ConstraintSettings::default();
    let off = ConstraintSettings {
        joint_position: false,
        joint_velocity: false,
        joint_torque: false,
        friction_cone: false,
        impulse_friction_cone: false,
    };
    OcpSettings {
        horizon,
        n_grids,
        max_events: 4,
        cost: CostSettings::default(),
        constraints: if ineq { on } else { off },
        ..Default::default()
    }
}

fn weights(nv: usize, nu: usize, floating: bool) -> CostSettings {
    let mut q_weight = vec![1.0; nv];
    if floating {
        q_weight[0] = 0.0;
    }
    CostSettings {
        q_weight_terminal: vec![10.0; nv],
        q_weight_impact: vec![5.0; nv],
        q_weight,
        v_weight: vec![0.5; nv],
        v_weight_terminal: vec![2.0; nv],
        v_weight_impact: vec![1.0; nv],
        a_weight: vec![1e-2; nv],
        dv_weight_impact: vec![1e-2; nv],
        u_weight: vec![1e-3; nu],
        force_weight: 1e-4,
        impulse_weight: 1e-4,
        ..Default::default()
    }
}

/// Fixed base, one foot in contact, lift-off then touch-down with a switching constraint.
fn fixed_base(ineq: bool, seed: u64) {
    let robot = a1(RootJoint::Fixed, &FEET[..1]);
    let q = standing_q(false);
    let contact = phase(&robot, &q, &[0], 0.7);
    let air = phase(&robot, &q, &[], 0.7);
    let mut cs = ContactSequence::new(1, contact, 4).unwrap();
    cs.push_back(air, 0.1, false).unwrap();
    cs.push_back(contact, 0.22, false).unwrap();
    let mut ocp = settings(6, 0.3, ineq);
    ocp.cost = weights(12, 12, false);
    let solver = OcpSolver::new(robot, ocp, SolverSettings::default(), cs, &q).unwrap();
    let g = solver.grids().grids();
    assert!(g.iter().any(|g| g.kind == StageKind::Impact));
    assert!(g.iter().any(|g| g.kind == StageKind::Lift));
    assert!(g.iter().any(|g| g.switching.is_some()));
    dense_check(solver, seed);
}

/// Floating base, four feet, lift-off, flight, touch-down on all four.
fn floating_base(ineq: bool, seed: u64) {
    floating_base_with(ineq, seed, SolverSettings::default());
}

fn floating_base_with(ineq: bool, seed: u64, solver_settings: SolverSettings) {
    floating_base_sto(ineq, seed, solver_settings, [false, false], None);
}

/// As `floating_base`, with the lift-off and/or touch-down times optimized and
/// optional minimum dwell times per phase.
fn floating_base_sto(
    ineq: bool,
    seed: u64,
    solver_settings: SolverSettings,
    sto: [bool; 2],
    min_dwell: Option<[f64; 3]>,
) {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let air = phase(&robot, &q, &[], 0.5);
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    cs.push_back(air, 0.1, sto[0]).unwrap();
    cs.push_back(ground, 0.21, sto[1]).unwrap();
    let mut ocp = settings(6, 0.3, ineq);
    ocp.cost = weights(18, 12, true);
    // The 0.1 s step cap of the Riccati safeguard would change the step of this random iterate.
    let solver_settings = SolverSettings {
        max_dts: 1e9,
        ..solver_settings
    };
    let mut solver = OcpSolver::new(robot, ocp, solver_settings, cs, &q).unwrap();
    assert_eq!(solver.sto_enabled(), sto[0] || sto[1]);
    if let Some(md) = min_dwell {
        solver.set_min_dwell_times(&md).unwrap();
    }
    assert_eq!(
        solver
            .grids()
            .grids()
            .iter()
            .filter(|g| g.switching.is_some())
            .count(),
        1
    );
    dense_check(solver, seed);
}

#[test]
fn newton_step_matches_dense_kkt_fixed_base() {
    fixed_base(false, 1);
}

#[test]
fn newton_step_matches_dense_kkt_fixed_base_with_inequalities() {
    fixed_base(true, 2);
}

#[test]
fn newton_step_matches_dense_kkt_floating_base() {
    floating_base(false, 3);
}

#[test]
fn newton_step_matches_dense_kkt_floating_base_with_inequalities() {
    floating_base(true, 4);
}

#[test]
fn newton_step_matches_dense_kkt_exact_hessian() {
    // Multiplier curvature, incl. the q_i–q_{i+1} cross terms of the state equation.
    let settings = SolverSettings {
        hessian: HessianMode::Exact,
        ..Default::default()
    };
    floating_base_with(true, 6, settings);
}

#[test]
fn newton_step_matches_dense_kkt_sto_two_switches() {
    floating_base_sto(true, 8, SolverSettings::default(), [true, true], None);
}

#[test]
fn newton_step_matches_dense_kkt_sto_touchdown_dwell_active() {
    // Flight lasts 0.11 s; a 0.1095 s minimum makes its dwell barrier stiff.
    let md = Some([0.01, 0.1095, 0.01]);
    floating_base_sto(true, 9, SolverSettings::default(), [false, true], md);
}

#[test]
fn newton_step_matches_dense_kkt_sto_exact_hessian() {
    let settings = SolverSettings {
        hessian: HessianMode::Exact,
        ..Default::default()
    };
    floating_base_sto(true, 10, settings, [true, true], Some([0.05, 0.05, 0.05]));
}

#[test]
fn standing_contacts_only() {
    // One phase, no events: the plain contact-dynamics OCP.
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let cs = ContactSequence::new(4, ground, 2).unwrap();
    let mut ocp = settings(4, 0.2, true);
    ocp.cost = weights(18, 12, true);
    let _ = ContactMask::EMPTY;
    let _ = ContactPhase::new(ContactMask::EMPTY, 0.5);
    let solver = OcpSolver::new(robot, ocp, SolverSettings::default(), cs, &q).unwrap();
    dense_check(solver, 5);
}

/// STO off is the fixed-time solver: with the switching times frozen by the
/// §III-C penalty, the Newton direction of the trajectory equals that of the
/// same problem with fixed events (same finite-difference evaluation path).
#[test]
fn sto_frozen_equals_fixed_time_direction() {
    use kairos_ocp::settings::Evaluation;
    use kairos_ocp::sto::{StoRegMode, StoRegSettings};
    let build = |sto: bool| {
        let robot = a1(RootJoint::FreeFlyer, &FEET);
        let q = standing_q(true);
        let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
        let air = phase(&robot, &q, &[], 0.5);
        let mut cs = ContactSequence::new(4, ground, 4).unwrap();
        cs.push_back(air, 0.1, sto).unwrap();
        cs.push_back(ground, 0.21, sto).unwrap();
        let mut ocp = settings(6, 0.3, true);
        ocp.cost = weights(18, 12, true);
        let s = SolverSettings {
            evaluation: Evaluation::FiniteDifference,
            sto_reg: StoRegSettings {
                mode: StoRegMode::Iterations,
                iterations: 10,
                ..Default::default()
            },
            ..Default::default()
        };
        let mut solver = OcpSolver::new(robot, ocp, s, cs, &q).unwrap();
        // Same perturbed iterate for both.
        let mut rng = Lcg(11);
        for i in 0..solver.n_grids() {
            let x = solver.solution_mut(i);
            for v in x.v.iter_mut() {
                *v += 0.2 * rng.uniform();
            }
            for u in x.u.iter_mut() {
                *u += rng.uniform();
            }
        }
        solver.newton_direction().unwrap();
        solver
    };
    let (fixed, frozen) = (build(false), build(true));
    assert!(!fixed.sto_enabled() && frozen.sto_enabled());
    let mut worst: f64 = 0.0;
    let mut scale: f64 = 0.0;
    for i in 0..fixed.n_grids() {
        let (a, b) = (fixed.direction(i), frozen.direction(i));
        let nz = fixed.stage_data(i).layout.nz;
        for k in 0..nz {
            worst = worst.max((a.dz[k] - b.dz[k]).abs());
            scale = scale.max(a.dz[k].abs());
        }
    }
    assert!(
        frozen.lq_solution().dts[..2]
            .iter()
            .all(|d| d.abs() < 1e-20)
    );
    assert!(scale > 1e-3);
    assert!(
        worst < 1e-12 * scale,
        "frozen STO direction differs: {worst:e}"
    );
}
