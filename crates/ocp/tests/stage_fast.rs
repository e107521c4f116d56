//! The fast (analytical) stage evaluation against the generic finite-difference
//! one at random A1 iterates: the residual-stack Jacobian, the condensed
//! `LqGrid` and the stage data used by the step expansion must agree to FD
//! accuracy on every grid kind (intermediate, lift, impact, terminal, the grid
//! with the switching constraint), with and without inequalities, with frame
//! and CoM costs.

mod common;

use common::*;
use kairos_ocp::contact::ContactSequence;
use kairos_ocp::dense::DMat;
use kairos_ocp::grid::StageKind;
use kairos_ocp::lq::LqGrid;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::robot::RobotModel;
use kairos_ocp::settings::{
    ConstraintSettings, CostSettings, FrameCost, HessianMode, OcpSettings, PointCost,
    SolverSettings,
};
use kairos_ocp::solver::OcpSolver;
use kairos_ocp::stage::StageSolution;
use kairos_rbd::RootJoint;

fn jump(constraints: ConstraintSettings, extra_costs: bool, sto: bool) -> OcpSolver<RbdRobot> {
    let robot = a1(RootJoint::FreeFlyer, &FEET);
    let q = standing_q(true);
    let ground = phase(&robot, &q, &[0, 1, 2, 3], 0.5);
    let air = phase(&robot, &q, &[], 0.5);
    let rear = phase(&robot, &q, &[1, 3], 0.6);
    let mut landing = ground;
    for i in 0..4 {
        landing.positions[i][0] += 0.3;
    }
    // stance → rear feet only (lift) → flight (lift) → all feet (impact with switching constraint).
    let mut cs = ContactSequence::new(4, ground, 4).unwrap();
    cs.push_back(rear, 0.1, sto).unwrap();
    cs.push_back(air, 0.2, sto).unwrap();
    cs.push_back(landing, 0.35, sto).unwrap();
    let mut q_ref = q.clone();
    q_ref[0] += 0.3;
    let mut cost = CostSettings::a1_jump(q_ref);
    if extra_costs {
        let foot = robot.contact_frames[2];
        cost.frames.push(FrameCost {
            frame: foot,
            reference: [0.2, -0.1, 0.05],
            weight: [1.0, 2.0, 3.0],
            weight_terminal: [4.0, 5.0, 6.0],
            weight_impact: [7.0, 8.0, 9.0],
        });
        cost.com = Some(PointCost {
            reference: [0.1, 0.0, 0.3],
            weight: [3.0, 2.0, 1.0],
            weight_terminal: [6.0, 5.0, 4.0],
            weight_impact: [9.0, 8.0, 7.0],
        });
    }
    let ocp = OcpSettings {
        horizon: 0.5,
        n_grids: 10,
        cost,
        constraints,
        ..Default::default()
    };
    let settings = SolverSettings {
        max_iter: 2,
        ..Default::default()
    };
    let mut s = OcpSolver::new(robot, ocp, settings, cs, &q).unwrap();
    s.solve(&q, &[0.0; 18]);
    s
}

/// Random iterate around the solver's (primal and dual).
fn randomize(s: &mut StageSolution, robot: &RbdRobot, rng: &mut Lcg) {
    let nv = robot.nv();
    let dq: Vec<f64> = (0..nv).map(|_| 0.1 * rng.uniform()).collect();
    let q0 = s.q.clone();
    robot.integrate(&q0, &dq, &mut s.q);
    for x in s.v.iter_mut().chain(s.u.iter_mut()) {
        *x += rng.uniform();
    }
    for x in s.w.iter_mut() {
        *x += 5.0 * rng.uniform();
    }
    for x in s
        .lam
        .iter_mut()
        .chain(s.nu_eq.iter_mut())
        .chain(s.xi.iter_mut())
    {
        *x += rng.uniform();
    }
    for x in s.slack.iter_mut().chain(s.dual.iter_mut()) {
        *x = 0.05 + rng.uniform().abs();
    }
}

fn max_abs(x: impl Iterator<Item = f64>) -> f64 {
    x.fold(0.0, |m, v| m.max(v.abs()))
}

/// max |a − b| / max(1, max |a|) over two equally shaped sequences.
fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = max_abs(a.iter().copied()).max(1.0);
    max_abs(a.iter().zip(b).map(|(x, y)| x - y)) / scale
}

fn dmat(m: &DMat) -> Vec<f64> {
    (0..m.rows()).flat_map(|i| m.row(i).to_vec()).collect()
}

fn lq_vec(g: &LqGrid) -> Vec<(&'static str, Vec<f64>)> {
    let m = |x: faer::MatRef<'_, f64>| {
        (0..x.nrows())
            .flat_map(|i| (0..x.ncols()).map(move |j| x[(i, j)]))
            .collect::<Vec<f64>>()
    };
    let c = |x: faer::ColRef<'_, f64>| (0..x.nrows()).map(|i| x[i]).collect::<Vec<f64>>();
    vec![
        ("qxx", m(g.qxx.as_ref())),
        ("qxu", m(g.qxu.as_ref())),
        ("quu", m(g.quu.as_ref())),
        ("lx", c(g.lx.as_ref())),
        ("lu", c(g.lu.as_ref())),
        ("a", m(g.a.as_ref())),
        ("b", m(g.b.as_ref())),
        ("defect", c(g.defect.as_ref())),
        ("phix", m(g.sc.phix.as_ref())),
        ("phiu", m(g.sc.phiu.as_ref())),
        ("sc.res", c(g.sc.res.as_ref())),
        ("sc.phit", c(g.sc.phit.as_ref())),
        ("sto.hx", c(g.sto.hx.as_ref())),
        ("sto.hu", c(g.sto.hu.as_ref())),
        ("sto.ft", c(g.sto.ft.as_ref())),
        ("sto.h, qtt", vec![g.sto.h, g.sto.qtt]),
    ]
}

/// Compares both paths on every grid; returns the kinds seen and whether a switching grid was.
fn compare(
    constraints: ConstraintSettings,
    extra_costs: bool,
    sto: bool,
    hessian: HessianMode,
    seed: u64,
) -> Vec<StageKind> {
    let mut solver = jump(constraints, extra_costs, sto);
    let n = solver.n_grids();
    let mut rng = Lcg(seed);
    let mut sols: Vec<StageSolution> = (0..n).map(|i| solver.solution(i).clone()).collect();
    for s in sols.iter_mut() {
        randomize(s, &solver.model.robot, &mut rng);
    }
    // A larger step than the solver's 1e-6 has less round-off.
    solver.model.fd_step = 1e-5;
    solver.model.hessian = hessian;
    let mut seen_sto = false;
    let cs = solver.contact_sequence().clone();
    let grids: Vec<_> = (0..n).map(|i| *solver.grids().grid(i)).collect();
    let lqs: Vec<LqGrid> = solver.lq().grids[..n].to_vec();
    let m = &solver.model;
    let mut kinds = vec![];
    let mut seen_switch = false;
    for i in 0..n {
        let g = grids[i];
        kinds.push(g.kind);
        seen_switch |= g.switching.is_some();
        let next = if g.kind == StageKind::Terminal {
            None
        } else {
            sols.get(i + 1)
        };
        let prev = if i > 0 { sols.get(i - 1) } else { None };
        let (mut da, mut db) = (m.new_data(), m.new_data());
        let mut la = lqs[i].clone();
        let mut lb = la.clone();
        let ea = m
            .eval(&mut da, &g, &cs, prev, &sols[i], next, &mut la)
            .unwrap();
        let eb = m
            .eval_fast(&mut db, &g, &cs, prev, &sols[i], next, &mut lb)
            .unwrap();
        let l = da.layout;
        assert_eq!(l, db.layout);
        let ctx = format!("grid {i} ({:?}, switching {:?})", g.kind, g.switching);
        // Jacobian of the residual stack: per row, relative to the row's scale.
        let rows = l.n_rows(18);
        for r in 0..rows {
            let e = rel_err(da.jac.row(r), db.jac.row(r));
            if e >= 1e-6 {
                for (j, (x, y)) in da.jac.row(r).iter().zip(db.jac.row(r)).enumerate() {
                    if (x - y).abs() > 1e-6 * x.abs().max(1.0) {
                        eprintln!("row {r} col {j}: fd {x:.6e} fast {y:.6e}");
                    }
                }
            }
            assert!(e < 1e-6, "{ctx}: jacobian row {r} differs by {e:e}");
        }
        assert!(
            rel_err(&da.r[..rows], &db.r[..rows]) < 1e-12,
            "{ctx}: residuals"
        );
        for ((name, a), (_, b)) in lq_vec(&la).into_iter().zip(lq_vec(&lb)) {
            let e = rel_err(&a, &b);
            // The generic STO terms of a switching grid are nested central
            // differences (P in z and dt: round-off ~ε/(h_z·h_t), ~2e-6 here;
            // larger steps trade it for truncation), the fast ones analytical.
            let tol = if name.starts_with("sto.") { 1e-5 } else { 1e-6 };
            assert!(e < tol, "{ctx}: LqGrid.{name} differs by {e:e}");
        }
        assert_eq!(la.nc, lb.nc);
        for (name, a, b) in [
            ("h", dmat(&da.h), dmat(&db.h)),
            ("h_gn", dmat(&da.h_gn), dmat(&db.h_gn)),
            ("wy", dmat(&da.wy), dmat(&db.wy)),
            ("ewinv", dmat(&da.ewinv), dmat(&db.ewinv)),
            ("afull", dmat(&da.afull), dmat(&db.afull)),
            ("g", da.g[..l.nz].to_vec(), db.g[..l.nz].to_vec()),
            (
                "g_kkt",
                da.g_kkt[..l.nz].to_vec(),
                db.g_kkt[..l.nz].to_vec(),
            ),
            ("w0", da.w0[..l.nw].to_vec(), db.w0[..l.nw].to_vec()),
        ] {
            let e = rel_err(&a, &b);
            assert!(e < 1e-6, "{ctx}: stage data {name} differs by {e:e}");
        }
        if i > 0 {
            let e = rel_err(&dmat(&da.fn_prev_inv), &dmat(&db.fn_prev_inv));
            assert!(e < 1e-6, "{ctx}: fn_prev_inv differs by {e:e}");
        }
        if l.has_dyn {
            let e = rel_err(&dmat(&da.tq), &dmat(&db.tq));
            assert!(e < 1e-6, "{ctx}: tq differs by {e:e}");
        }
        let rel = |a: f64, b: f64| (a - b).abs() / a.abs().max(1.0);
        assert!(rel(ea.cost, eb.cost) < 1e-12, "{ctx}: cost");
        assert!(rel(ea.violation, eb.violation) < 1e-12, "{ctx}: violation");
        assert!(rel(ea.kkt_sq, eb.kkt_sq) < 1e-6, "{ctx}: kkt");
        assert_eq!(da.has_sto, db.has_sto, "{ctx}: has_sto");
        assert_eq!(da.has_cross, db.has_cross, "{ctx}: has_cross");
        if da.has_sto {
            seen_sto = true;
            let e = rel_err(&da.gdt[..l.nz], &db.gdt[..l.nz]);
            assert!(e < 1e-6, "{ctx}: gdt differs by {e:e}");
            assert!(rel(da.sto_h, db.sto_h) < 1e-6, "{ctx}: sto_h");
        }
    }
    assert!(seen_switch, "the problem has a switching-constraint grid");
    assert_eq!(
        seen_sto, sto,
        "STO terms evaluated iff switching times are free"
    );
    kinds
}

#[test]
fn fast_equals_fd_with_inequalities() {
    let c = ConstraintSettings {
        joint_position: true,
        joint_velocity: true,
        joint_torque: true,
        friction_cone: true,
        impulse_friction_cone: true,
    };
    let kinds = compare(c, true, false, HessianMode::GaussNewton, 7);
    for k in [
        StageKind::Intermediate,
        StageKind::Lift,
        StageKind::Impact,
        StageKind::Terminal,
    ] {
        assert!(kinds.contains(&k), "kind {k:?} covered");
    }
}

#[test]
fn fast_equals_fd_without_inequalities() {
    let c = ConstraintSettings {
        joint_position: false,
        joint_velocity: false,
        joint_torque: false,
        friction_cone: false,
        impulse_friction_cone: false,
    };
    compare(c, false, false, HessianMode::GaussNewton, 11);
}

#[test]
fn fast_equals_fd_with_switching_times() {
    let c = ConstraintSettings {
        joint_position: true,
        joint_velocity: true,
        joint_torque: true,
        friction_cone: true,
        impulse_friction_cone: false,
    };
    compare(c, true, true, HessianMode::GaussNewton, 13);
}

#[test]
fn fast_equals_fd_exact_hessian_with_switching_times() {
    let c = ConstraintSettings {
        joint_position: true,
        joint_velocity: false,
        joint_torque: true,
        friction_cone: true,
        impulse_friction_cone: true,
    };
    compare(c, false, true, HessianMode::Exact, 17);
}

/// The fast path keeps state in the stage data (the Jacobian's and the
/// Gauss–Newton Hessian's zero patterns, zeroed only on a new pattern): a grid
/// evaluated on data last used at another iterate — by the fast path in either
/// Hessian mode or by the FD path — gives bit-identical results to fresh data.
#[test]
fn fast_on_reused_stage_data_equals_fresh_data() {
    let c = ConstraintSettings {
        joint_position: true,
        joint_velocity: true,
        joint_torque: true,
        friction_cone: true,
        impulse_friction_cone: true,
    };
    let mut solver = jump(c, true, true);
    let n = solver.n_grids();
    let mut rng = Lcg(23);
    let mut sols: Vec<StageSolution> = (0..n).map(|i| solver.solution(i).clone()).collect();
    let mut other = sols.clone();
    for s in sols.iter_mut().chain(other.iter_mut()) {
        randomize(s, &solver.model.robot, &mut rng);
    }
    let cs = solver.contact_sequence().clone();
    let grids: Vec<_> = (0..n).map(|i| *solver.grids().grid(i)).collect();
    let lqs: Vec<LqGrid> = solver.lq().grids[..n].to_vec();
    fn nbr(
        v: &[StageSolution],
        i: usize,
        terminal: bool,
    ) -> (Option<&StageSolution>, Option<&StageSolution>) {
        let next = if terminal { None } else { v.get(i + 1) };
        (if i > 0 { v.get(i - 1) } else { None }, next)
    }
    for before in [HessianMode::GaussNewton, HessianMode::Exact] {
        for fd_before in [false, true] {
            for i in 0..n {
                let g = grids[i];
                let m = &mut solver.model;
                m.hessian = HessianMode::GaussNewton;
                let (p, nx) = nbr(&sols, i, g.kind == StageKind::Terminal);
                let (mut fresh, mut lf) = (m.new_data(), lqs[i].clone());
                m.eval_fast(&mut fresh, &g, &cs, p, &sols[i], nx, &mut lf)
                    .unwrap();
                let (mut used, mut lu) = (m.new_data(), lqs[i].clone());
                m.hessian = before;
                let (po, no) = nbr(&other, i, g.kind == StageKind::Terminal);
                if fd_before {
                    m.eval(&mut used, &g, &cs, po, &other[i], no, &mut lu)
                        .unwrap();
                } else {
                    m.eval_fast(&mut used, &g, &cs, po, &other[i], no, &mut lu)
                        .unwrap();
                }
                m.hessian = HessianMode::GaussNewton;
                m.eval_fast(&mut used, &g, &cs, p, &sols[i], nx, &mut lu)
                    .unwrap();
                let ctx = format!("grid {i} ({:?}) after {before:?}, fd {fd_before}", g.kind);
                for (name, a, b) in [
                    ("jac", dmat(&fresh.jac), dmat(&used.jac)),
                    ("h", dmat(&fresh.h), dmat(&used.h)),
                    ("h_gn", dmat(&fresh.h_gn), dmat(&used.h_gn)),
                    ("wy", dmat(&fresh.wy), dmat(&used.wy)),
                    ("ewinv", dmat(&fresh.ewinv), dmat(&used.ewinv)),
                    ("afull", dmat(&fresh.afull), dmat(&used.afull)),
                    ("g", fresh.g.clone(), used.g.clone()),
                ] {
                    assert!(a == b, "{ctx}: {name} differs");
                }
                for ((name, a), (_, b)) in lq_vec(&lf).into_iter().zip(lq_vec(&lu)) {
                    assert!(a == b, "{ctx}: LqGrid.{name} differs");
                }
            }
        }
    }
}
