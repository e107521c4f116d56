//! The condensed stage linearization against the nonlinear stage: for a small
//! perturbation (dx, du), eliminate (a, f) exactly from the nonlinear inverse
//! dynamics and contact conditions, step the nonlinear state equation on the Lie
//! group, and compare the successor with `A dx + B du + defect`. The mismatch
//! must shrink quadratically with the perturbation size.

mod common;
const SEC: f64 = 1e-3;

use common::*;
use kairos_ocp::contact::{ContactSequence, MAX_CONTACTS};
use kairos_ocp::grid::StageKind;
use kairos_ocp::robot::{ContactKinematics, RobotModel};
use kairos_ocp::settings::{CostSettings, OcpSettings, SolverSettings};
use kairos_ocp::solver::OcpSolver;
use kairos_rbd::RootJoint;

#[test]
fn condensed_dynamics_match_nonlinear_step() {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let air = phase(&robot, &q, &[], 0.5);
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    cs.push_back(air, 0.1, false).unwrap();
    cs.push_back(ground, 0.25, false).unwrap();
    let ocp = OcpSettings {
        horizon: 0.4,
        n_grids: 8,
        cost: CostSettings::a1_jump(q.clone()),
        ..Default::default()
    };
    let mut solver = OcpSolver::new(
        robot,
        ocp,
        SolverSettings {
            max_iter: 3,
            ..Default::default()
        },
        cs,
        &q,
    )
    .unwrap();
    solver.solve(&q, &vec![0.0; 18]);
    let nv = 18;
    // Put each stage on its constraint manifold E(z) = 0 (solve for w): away from
    // it the exact elimination differs from the linear one at first order by
    // (∂E_w/∂x)·w0, which is not a linearization error.
    for i in 0..solver.n_grids() - 1 {
        let g = *solver.grids().grid(i);
        let l = solver.model.layout(&g, solver.contact_sequence());
        let s = solver.solution(i).clone();
        let sn = solver.solution(i + 1).clone();
        let m = &solver.model;
        let mut d = m.robot.new_data();
        let mut kin = [ContactKinematics::default(); MAX_CONTACTS];
        let (mut tq, mut tv) = (vec![0.0; m.nq], vec![0.0; nv]);
        let rows = l.n_rows(nv);
        let mut eval = |w: &[f64], out: &mut Vec<f64>| {
            m.residuals(
                &mut d,
                &mut kin,
                &mut tq,
                &mut tv,
                &l,
                &g,
                solver.contact_sequence(),
                &s.q,
                &s.v,
                &s.u,
                w,
                Some((&sn.q, &sn.v)),
                &mut out[..],
            );
        };
        let mut w = s.w.clone();
        let mut r0 = vec![0.0; rows];
        eval(&w, &mut r0);
        let mut ew = faer::Mat::<f64>::zeros(l.nw, l.nw);
        for k in 0..l.nw {
            let mut wk = w.clone();
            wk[k] += 1.0;
            let mut rk = vec![0.0; rows];
            eval(&wk, &mut rk);
            for r in 0..l.nw {
                ew[(r, k)] = rk[r] - r0[r];
            }
        }
        use faer::linalg::solvers::Solve;
        let dw = ew
            .partial_piv_lu()
            .solve(&faer::Mat::<f64>::from_fn(l.nw, 1, |r, _| -r0[r]));
        for k in 0..l.nw {
            w[k] += dw[(k, 0)];
        }
        solver.solution_mut(i).w.copy_from_slice(&w);
    }
    solver.evaluate().unwrap();
    let m = &solver.model;
    let mut rng = Lcg(7);
    let mut checked = 0;
    for i in 0..solver.n_grids() - 1 {
        let g = *solver.grids().grid(i);
        if !matches!(
            g.kind,
            StageKind::Intermediate | StageKind::Lift | StageKind::Impact
        ) {
            continue;
        }
        let l = solver.stage_data(i).layout;
        let lq = &solver.lq().grids[i];
        let s = solver.solution(i).clone();
        let sn = solver.solution(i + 1).clone();
        let dir: Vec<f64> = (0..l.ny).map(|_| rng.uniform()).collect();
        let mut errs = Vec::new();
        for eps in [2e-4, 1e-4] {
            let dy: Vec<f64> = dir.iter().map(|x| eps * x).collect();
            // Perturbed point.
            let mut qp = vec![0.0; m.nq];
            m.robot.integrate(&s.q, &dy[..nv], &mut qp);
            let vp: Vec<f64> = (0..nv).map(|j| s.v[j] + dy[nv + j]).collect();
            let up: Vec<f64> = (0..l.nu)
                .map(|j| s.u[j] + dy[2 * nv + j])
                .chain((l.nu..m.nu).map(|j| s.u[j]))
                .collect();
            // E is affine in w: one exact secant Newton step solves E = 0.
            let mut d = m.robot.new_data();
            let mut kin = [ContactKinematics::default(); MAX_CONTACTS];
            let (mut tq, mut tv) = (vec![0.0; m.nq], vec![0.0; nv]);
            let rows = l.n_rows(nv);
            let mut eval = |w: &[f64], out: &mut Vec<f64>| {
                m.residuals(
                    &mut d,
                    &mut kin,
                    &mut tq,
                    &mut tv,
                    &l,
                    &g,
                    solver.contact_sequence(),
                    &qp,
                    &vp,
                    &up,
                    w,
                    Some((&sn.q, &sn.v)),
                    &mut out[..],
                );
            };
            let mut w = s.w.clone();
            let mut r0 = vec![0.0; rows];
            eval(&w, &mut r0);
            let mut ew = faer::Mat::<f64>::zeros(l.nw, l.nw);
            for k in 0..l.nw {
                let mut wk = w.clone();
                wk[k] += SEC;
                let mut rk = vec![0.0; rows];
                eval(&wk, &mut rk);
                for r in 0..l.nw {
                    ew[(r, k)] = (rk[r] - r0[r]) / SEC;
                }
            }
            let rhs = faer::Mat::<f64>::from_fn(l.nw, 1, |r, _| -r0[r]);
            use faer::linalg::solvers::Solve;
            let dw = ew.partial_piv_lu().solve(&rhs);
            for k in 0..l.nw {
                w[k] += dw[(k, 0)];
            }
            // Nonlinear successor.
            let (acc, dt) = (&w[..nv], g.dt);
            let step: Vec<f64> = (0..nv).map(|j| dt * vp[j]).collect();
            let mut qn = vec![0.0; m.nq];
            m.robot.integrate(&qp, &step, &mut qn);
            let vn: Vec<f64> = (0..nv)
                .map(|j| {
                    vp[j]
                        + if g.kind == StageKind::Impact {
                            acc[j]
                        } else {
                            dt * acc[j]
                        }
                })
                .collect();
            let mut dqn = vec![0.0; nv];
            m.robot.difference(&sn.q, &qn, &mut dqn);
            // Linear prediction.
            let mut err: f64 = 0.0;
            for r in 0..2 * nv {
                let mut p = lq.defect[r];
                for j in 0..2 * nv {
                    p += lq.a[(r, j)] * dy[j];
                }
                for j in 0..l.nu {
                    p += lq.b[(r, j)] * dy[2 * nv + j];
                }
                let actual = if r < nv {
                    dqn[r]
                } else {
                    vn[r - nv] - sn.v[r - nv]
                };
                err = err.max((p - actual).abs());
            }
            errs.push(err);
        }
        // Second order: halving eps quarters the error (allow slack for FD noise).
        eprintln!("grid {i} {:?} errs {errs:?}", g.kind);
        assert!(errs[0] < 1e-5, "grid {i}: error {:e} at eps 2e-4", errs[0]);
        // Below ~1e-8 the finite-difference noise of the linearization dominates.
        assert!(
            errs[1] < 0.4 * errs[0] || errs[1] < 1e-8,
            "grid {i}: errors {errs:?} not second order"
        );
        checked += 1;
    }
    assert!(checked >= 5);
}
