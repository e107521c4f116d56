//! Solution interpolation between time discretizations: exact for trajectories linear in time
//! (q along a constant twist on the A1's floating base), impulse grids keep their values,
//! slacks/duals stay positive, phases popped/appearing at the ends, mesh refinement, no
//! allocation.

use kairos_ocp::contact::{ContactMask, ContactPhase, ContactSequence};
use kairos_ocp::grid::{StageKind, TimeDiscretization};
use kairos_ocp::interpolate::{
    GridPoint, InterpError, InterpSettings, Interpolator, VectorSpace, interpolate_configuration,
};
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::robot::RobotModel;
use kairos_ocp::stage::StageSolution;
use kairos_rbd::{Model, RootJoint};
use kairos_testing::{CountingAlloc, count_allocations};

// Counts per thread: the tests of this binary run in parallel threads.
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");
const FEET: [&str; 4] = ["FL_foot", "RL_foot", "FR_foot", "RR_foot"];
const NF_MAX: usize = 12;
const NG_MAX: usize = 40;

fn a1() -> RbdRobot {
    let model = Model::from_urdf_file(URDF, RootJoint::FreeFlyer).expect("A1 URDF loads");
    RbdRobot::from_names(model, &FEET).expect("foot frames exist")
}

/// Jump: standing → lift-off at 0.2 → flight → touch-down at 0.5 → standing, and optionally a
/// lift of the front legs at `extra` (beyond the first horizon).
fn jump(extra: Option<f64>) -> ContactSequence {
    let all = ContactMask::all(4);
    let mut cs = ContactSequence::new(4, ContactPhase::new(all, 0.7), 4).unwrap();
    cs.push_back(ContactPhase::new(ContactMask::EMPTY, 0.7), 0.2, true)
        .unwrap();
    cs.push_back(ContactPhase::new(all, 0.7), 0.5, true)
        .unwrap();
    if let Some(t) = extra {
        cs.push_back(
            ContactPhase::new(ContactMask::from_indices(&[1, 3]), 0.7),
            t,
            false,
        )
        .unwrap();
    }
    cs
}

/// Grid points from the real time discretization; layouts depend on the contacts (5 cone rows
/// per contact plus 12 limit rows; impulse grids carry only their cone rows).
fn points(td: &TimeDiscretization, cs: &ContactSequence) -> Vec<GridPoint> {
    td.grids()
        .iter()
        .map(|g| {
            let (mask, n_ineq) = match g.kind {
                StageKind::Impact => {
                    let m = cs.event(g.event.unwrap()).impact_mask;
                    (m, 5 * m.count())
                }
                StageKind::Terminal => (ContactMask::EMPTY, 0),
                _ => {
                    let m = cs.phase(g.phase).mask;
                    (m, 12 + 5 * m.count())
                }
            };
            GridPoint {
                t: g.t,
                kind: g.kind,
                phase: g.phase,
                mask,
                n_ineq,
                ineq_groups: if g.kind == StageKind::Impact { 8 } else { 15 },
                switching: g.switching.is_some(),
            }
        })
        .collect()
}

/// Piecewise-linear test trajectory; `global_phase` counts phases of the full sequence (so that
/// popped events do not change the function).
struct Truth {
    q0: Vec<f64>,
    twist: Vec<f64>,
}

impl Truth {
    fn new(robot: &RbdRobot) -> Self {
        let mut q0 = vec![0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0];
        for _ in 0..4 {
            q0.extend([0.0, 0.67, -1.3]);
        }
        let nv = RobotModel::nv(robot);
        let twist = (0..nv)
            .map(|i| 0.3 * ((i as f64 * 1.7).sin() + 0.2))
            .collect();
        Self { q0, twist }
    }

    fn q(&self, robot: &RbdRobot, t: f64) -> Vec<f64> {
        let v: Vec<f64> = self.twist.iter().map(|x| t * x).collect();
        let mut q = vec![0.0; self.q0.len()];
        RobotModel::integrate(robot, &self.q0, &v, &mut q);
        q
    }

    /// Linear in t with phase-dependent slopes (no continuity across events).
    fn lin(phase: usize, field: usize, i: usize, t: f64) -> f64 {
        let a = (field as f64 + 1.0) * 0.1 + 0.01 * i as f64 + phase as f64;
        let b = ((i + 3 * field + 7 * phase) as f64 * 0.37).sin();
        a + b * t
    }

    fn fill(
        &self,
        robot: &RbdRobot,
        p: &GridPoint,
        global_phase: usize,
        nv: usize,
        s: &mut StageSolution,
    ) {
        let t = p.t;
        s.q = self.q(robot, t);
        if p.kind == StageKind::Impact {
            // distinctive impulse-grid values: pre-impact v, jump δv, impulse Λ
            for (i, x) in s.v.iter_mut().enumerate() {
                *x = Self::lin(global_phase - 1, 0, i, t);
            }
            for (i, x) in s.w.iter_mut().enumerate() {
                *x = 100.0 + i as f64;
            }
            for (i, x) in s.nu_eq.iter_mut().enumerate() {
                *x = -50.0 - i as f64;
            }
            for (i, x) in s.slack.iter_mut().enumerate() {
                *x = 0.5 + 0.01 * i as f64;
            }
            s.dual.copy_from_slice(&s.slack.clone());
            return;
        }
        let g = global_phase;
        for (i, x) in s.v.iter_mut().enumerate() {
            *x = Self::lin(g, 0, i, t);
        }
        for (i, x) in s.u.iter_mut().enumerate() {
            *x = Self::lin(g, 1, i, t);
        }
        for (i, x) in s.lam.iter_mut().enumerate() {
            *x = Self::lin(g, 2, i, t);
        }
        s.w.iter_mut().for_each(|x| *x = 0.0);
        s.nu_eq.iter_mut().for_each(|x| *x = 0.0);
        for i in 0..nv {
            s.w[i] = Self::lin(g, 3, i, t);
            s.nu_eq[i] = Self::lin(g, 4, i, t);
        }
        // forces by contact index (not by stack position)
        for (slot, c) in p.mask.iter().enumerate() {
            for r in 0..3 {
                s.w[nv + 3 * slot + r] = Self::lin(g, 5 + c, r, t);
                s.nu_eq[nv + 3 * slot + r] = Self::lin(g, 9 + c, r, t);
            }
        }
        // positive and linear in t
        for (i, x) in s.slack.iter_mut().enumerate() {
            *x = 1.0 + 0.1 * i as f64 + 0.5 * t;
        }
        for (i, x) in s.dual.iter_mut().enumerate() {
            *x = 2.0 + 0.05 * i as f64 - 0.5 * t;
        }
    }
}

struct Case {
    robot: RbdRobot,
    truth: Truth,
    nv: usize,
}

fn sol(robot: &RbdRobot) -> StageSolution {
    StageSolution::new(
        RobotModel::nq(robot),
        RobotModel::nv(robot),
        12,
        NF_MAX,
        NG_MAX,
    )
}

impl Case {
    fn new() -> Self {
        let robot = a1();
        let truth = Truth::new(&robot);
        let nv = RobotModel::nv(&robot);
        Self { robot, truth, nv }
    }

    fn solutions(&self, p: &[GridPoint], offset: usize) -> Vec<StageSolution> {
        p.iter()
            .map(|g| {
                let mut s = sol(&self.robot);
                self.truth
                    .fill(&self.robot, g, g.phase + offset, self.nv, &mut s);
                s
            })
            .collect()
    }

    fn interpolate(
        &self,
        old: &[GridPoint],
        old_sol: &[StageSolution],
        new: &[GridPoint],
        offset: usize,
    ) -> (Vec<StageSolution>, Vec<bool>) {
        let mut it =
            Interpolator::new(19, self.nv, InterpSettings::default()).expect("settings valid");
        let mut out: Vec<StageSolution> = new.iter().map(|_| sol(&self.robot)).collect();
        let mut flags = vec![false; new.len()];
        it.interpolate(&self.robot, old, old_sol, new, &mut out, offset, &mut flags)
            .unwrap();
        (out, flags)
    }

    /// Compare a new grid with the truth; `held` grids only need positivity of slacks/duals.
    fn check(&self, p: &GridPoint, global_phase: usize, s: &StageSolution, what: &str) {
        let mut want = sol(&self.robot);
        self.truth
            .fill(&self.robot, p, global_phase, self.nv, &mut want);
        let d = |a: &[f64], b: &[f64]| {
            a.iter()
                .zip(b)
                .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        };
        let tol = 1e-11;
        assert!(d(&s.q, &want.q) < tol, "{what}: q {:e}", d(&s.q, &want.q));
        assert!(d(&s.v, &want.v) < tol, "{what}: v {:e}", d(&s.v, &want.v));
        if p.kind == StageKind::Impact {
            assert_eq!(s.w, want.w, "{what}: impulse grid w copied");
            assert_eq!(s.nu_eq, want.nu_eq, "{what}");
            return;
        }
        assert!(d(&s.lam, &want.lam) < tol, "{what}: lam");
        if p.kind != StageKind::Terminal {
            assert!(d(&s.u, &want.u) < tol, "{what}: u {:e}", d(&s.u, &want.u));
            assert!(
                d(&s.w, &want.w) < tol,
                "{what}: w (a, f) {:e}",
                d(&s.w, &want.w)
            );
            assert!(d(&s.nu_eq, &want.nu_eq) < tol, "{what}: nu_eq");
        }
    }
}

fn positive(s: &StageSolution, n: usize) -> bool {
    s.slack[..n].iter().chain(&s.dual[..n]).all(|&x| x > 0.0)
}

#[test]
fn interp_configuration_follows_a_constant_twist() {
    let c = Case::new();
    let (qa, qb) = (c.truth.q(&c.robot, 0.1), c.truth.q(&c.robot, 0.3));
    let mut tangent = vec![0.0; c.nv];
    let mut out = vec![0.0; 19];
    for alpha in [0.0, 0.25, 0.5, 1.0, 1.5, -0.5] {
        interpolate_configuration(&c.robot, &qa, &qb, alpha, &mut tangent, &mut out);
        let want = c.truth.q(&c.robot, 0.1 + alpha * 0.2);
        let e = out
            .iter()
            .zip(&want)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(e < 1e-12, "alpha {alpha}: {e:e}");
    }
    // and a straight line is not what the group does: the base rotates
    let lin: Vec<f64> = qa.iter().zip(&qb).map(|(a, b)| 0.5 * (a + b)).collect();
    interpolate_configuration(&c.robot, &qa, &qb, 0.5, &mut tangent, &mut out);
    assert!(out.iter().zip(&lin).any(|(x, y)| (x - y).abs() > 1e-6));
}

#[test]
fn interp_mpc_shift_is_exact_for_linear_trajectories() {
    let c = Case::new();
    let cs = jump(None);
    let mut td = TimeDiscretization::new(0.8, 20, 4).unwrap();
    td.discretize(&cs, 0.0).unwrap();
    let old = points(&td, &cs);
    let old_sol = c.solutions(&old, 0);
    td.discretize(&cs, 0.0025).unwrap();
    let new = points(&td, &cs);
    let (out, flags) = c.interpolate(&old, &old_sol, &new, 0);
    let old_end = old.last().unwrap().t;
    let mut impulses = 0;
    for (j, p) in new.iter().enumerate() {
        assert!(
            positive(&out[j], p.n_ineq),
            "grid {j}: slacks/duals positive"
        );
        if p.t <= old_end {
            c.check(
                p,
                p.phase,
                &out[j],
                &format!("grid {j} ({:?}, t {})", p.kind, p.t),
            );
        } else {
            // 2.5 ms past the old end: extrapolated state is still exact (linear)
            c.check(p, p.phase, &out[j], &format!("extrapolated grid {j}"));
        }
        if p.kind == StageKind::Impact {
            impulses += 1;
            assert!(!flags[j]);
            // the next grid is the post-impact state of the next phase
            c.check(
                &new[j + 1],
                new[j + 1].phase,
                &out[j + 1],
                "post-impact grid",
            );
        }
    }
    assert_eq!(impulses, 1);
    // warm calls on the A1 (Lie-group q through kairos-rbd) allocate nothing
    let mut it = Interpolator::new(19, c.nv, InterpSettings::default()).unwrap();
    let mut again: Vec<StageSolution> = new.iter().map(|_| sol(&c.robot)).collect();
    let mut fl = vec![false; new.len()];
    it.interpolate(&c.robot, &old, &old_sol, &new, &mut again, 0, &mut fl)
        .unwrap();
    let n = count_allocations(|| {
        it.interpolate(&c.robot, &old, &old_sol, &new, &mut again, 0, &mut fl)
            .unwrap();
    });
    assert_eq!(n, 0, "interpolate allocates");
    assert_eq!(fl, flags);
    // slacks inside the old horizon are the linear values (same layout in each phase)
    let j = new.len() / 2;
    if new[j].kind == StageKind::Intermediate {
        let want = 1.0 + 0.5 * new[j].t;
        assert!((out[j].slack[0] - want).abs() < 1e-12);
    }
}

#[test]
fn interp_popped_event_and_appearing_phase() {
    let c = Case::new();
    let mut cs = jump(Some(0.95));
    let mut td = TimeDiscretization::new(0.8, 20, 4).unwrap();
    td.discretize(&cs, 0.0).unwrap();
    let old = points(&td, &cs);
    assert_eq!(
        td.n_events(),
        2,
        "the event at 0.95 is beyond the first horizon"
    );
    let old_sol = c.solutions(&old, 0);
    // the MPC passed the lift-off at 0.2: pop it, horizon [0.21, 1.01] now holds the 0.95 lift
    cs.pop_front();
    td.discretize(&cs, 0.21).unwrap();
    assert_eq!(td.n_events(), 2);
    let new = points(&td, &cs);
    let (out, flags) = c.interpolate(&old, &old_sol, &new, 1);
    let old_end = old.last().unwrap().t;
    let mut appearing = 0;
    for (j, p) in new.iter().enumerate() {
        assert!(
            positive(&out[j], p.n_ineq),
            "grid {j}: slacks/duals positive"
        );
        assert!(out[j].q.iter().chain(&out[j].v).all(|x| x.is_finite()));
        let global = p.phase + 1;
        if p.t <= old_end && global < 3 {
            c.check(
                p,
                global,
                &out[j],
                &format!("grid {j} ({:?}, t {})", p.kind, p.t),
            );
        }
        if p.phase == 2 && p.kind != StageKind::Terminal {
            // appearing phase (front legs lifted): other layout, needs IPM initialization; the
            // forces of the contacts still on the ground come from the old last phase, held
            appearing += 1;
            assert!(flags[j], "grid {j} flagged for slack initialization");
            let last_ctrl = old
                .iter()
                .rposition(|g| g.kind == StageKind::Intermediate)
                .unwrap();
            let nv = c.nv;
            // contacts 1 and 3 stack at slots 0, 1 now; in the old all-feet phase at 1, 3
            for (slot, cidx) in [(0usize, 1usize), (1, 3)] {
                for r in 0..3 {
                    assert_eq!(
                        out[j].w[nv + 3 * slot + r],
                        old_sol[last_ctrl].w[nv + 3 * cidx + r],
                        "grid {j} contact {cidx}"
                    );
                }
            }
        }
    }
    assert!(appearing > 0);
}

#[test]
fn interp_mesh_refinement_is_exact_and_keeps_the_impulse() {
    let c = Case::new();
    let cs = jump(None);
    let mut td = TimeDiscretization::new(0.8, 20, 4).unwrap();
    td.discretize(&cs, 0.0).unwrap();
    let old = points(&td, &cs);
    let old_sol = c.solutions(&old, 0);
    let counts: Vec<usize> = (0..3).map(|k| td.phase_n_grids(k)).collect();
    // a discretization with room for the refined phases
    let mut fine = TimeDiscretization::new(0.8, 40, 4).unwrap();
    fine.discretize(&cs, 0.0).unwrap();
    fine.set_phase_grids(&cs, &[counts[0], 2 * counts[1] + 1, counts[2] + 3])
        .unwrap();
    let new = points(&fine, &cs);
    assert!(new.len() > old.len() + 10);
    let (out, flags) = c.interpolate(&old, &old_sol, &new, 0);
    for (j, p) in new.iter().enumerate() {
        c.check(
            p,
            p.phase,
            &out[j],
            &format!("refined grid {j} ({:?})", p.kind),
        );
        assert!(!flags[j]);
        assert!(positive(&out[j], p.n_ineq));
    }
    // the impulse grid is the old one, bit for bit
    let (io, jn) = (
        old.iter()
            .position(|g| g.kind == StageKind::Impact)
            .unwrap(),
        new.iter()
            .position(|g| g.kind == StageKind::Impact)
            .unwrap(),
    );
    assert_eq!(out[jn].v, old_sol[io].v);
    assert_eq!(out[jn].slack, old_sol[io].slack);
}

#[test]
fn interp_vector_space_and_errors() {
    // fixed-base style: Euclidean q
    let mk = |t: f64, kind| GridPoint {
        t,
        kind,
        phase: 0,
        mask: ContactMask::EMPTY,
        n_ineq: 2,
        ineq_groups: 1,
        switching: false,
    };
    let old = [
        mk(0.0, StageKind::Intermediate),
        mk(0.5, StageKind::Intermediate),
        mk(1.0, StageKind::Terminal),
    ];
    let new = [
        mk(0.25, StageKind::Intermediate),
        mk(0.75, StageKind::Intermediate),
        mk(1.25, StageKind::Terminal),
    ];
    let s = |t: f64| {
        let mut x = StageSolution::new(2, 2, 1, 0, 2);
        x.q = vec![t, 2.0 * t];
        x.v = vec![1.0, -t];
        x.u = vec![3.0 * t];
        x.slack = vec![1.0 + t, 1.0 - 0.9 * t];
        x.dual = vec![0.1, 0.1 + t];
        x
    };
    let old_sol: Vec<_> = old.iter().map(|g| s(g.t)).collect();
    let mut out: Vec<_> = new.iter().map(|_| s(0.0)).collect();
    let mut flags = [false; 3];
    let mut it = Interpolator::new(2, 2, InterpSettings::default()).unwrap();
    let sp = VectorSpace(2);
    // (count_allocations itself checks that the counting allocator is installed)
    let (n, rep) = kairos_testing::alloc::count_allocations_with(|| {
        it.interpolate(&sp, &old, &old_sol, &new, &mut out, 0, &mut flags)
            .unwrap()
    });
    assert_eq!(n, 0, "interpolate allocates");
    assert_eq!(out[0].q, vec![0.25, 0.5]);
    assert!((out[1].u[0] - 2.25).abs() < 1e-15);
    // terminal at 1.25: state extrapolated, slacks held (never extrapolated below zero)
    assert!((out[2].q[0] - 1.25).abs() < 1e-15);
    assert_eq!(out[2].slack, old_sol[2].slack);
    assert_eq!(rep.extrapolated, 2, "{rep:?}");
    // a held extrapolation beyond max_extrapolation
    let far = [
        mk(0.0, StageKind::Intermediate),
        mk(9.0, StageKind::Terminal),
    ];
    let mut out2: Vec<_> = far.iter().map(|_| s(0.0)).collect();
    it.interpolate(&sp, &old, &old_sol, &far, &mut out2, 0, &mut flags[..2])
        .unwrap();
    assert!((out2[1].q[0] - 1.5).abs() < 1e-15, "capped at one interval");
    // errors name the element
    let mut short = out.clone();
    short[1].v = vec![0.0];
    assert_eq!(
        it.interpolate(&sp, &old, &old_sol, &new, &mut short, 0, &mut flags),
        Err(InterpError::Dims {
            which: "new",
            grid: 1,
            field: "v",
            len: 1,
            expected: 2
        })
    );
    assert!(matches!(
        it.interpolate(&sp, &old, &old_sol[..2], &new, &mut out, 0, &mut flags),
        Err(InterpError::Count { which: "old", .. })
    ));
    assert!(
        InterpSettings {
            max_extrapolation: -1.0
        }
        .validate()
        .is_err()
    );
}

#[test]
fn interp_moved_event_maps_phases_by_their_events() {
    // STO moved the touch-down from 0.5 to 0.52 after the old solve: phases still correspond,
    // the impulse grid and the first post-impact grid keep the old values of that event
    let c = Case::new();
    let mut cs = jump(None);
    let mut td = TimeDiscretization::new(0.8, 20, 4).unwrap();
    td.discretize(&cs, 0.0).unwrap();
    let old = points(&td, &cs);
    let old_sol = c.solutions(&old, 0);
    cs.set_event_time(1, 0.52).unwrap();
    td.respread(&cs).unwrap();
    let new = points(&td, &cs);
    let (out, flags) = c.interpolate(&old, &old_sol, &new, 0);
    let io = old
        .iter()
        .position(|g| g.kind == StageKind::Impact)
        .unwrap();
    let jn = new
        .iter()
        .position(|g| g.kind == StageKind::Impact)
        .unwrap();
    assert!((new[jn].t - 0.52).abs() < 1e-12);
    assert_eq!(out[jn].v, old_sol[io].v);
    assert_eq!(out[jn].w, old_sol[io].w);
    assert_eq!(out[jn + 1].v, old_sol[io + 1].v, "post-impact grid");
    assert_eq!(out[jn - 1].u.len(), old_sol[io - 1].u.len());
    // the last flight grid maps onto the last old flight grid (affine map between the events)
    let d = out[jn - 1]
        .u
        .iter()
        .zip(&old_sol[io - 1].u)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(d < 1e-12, "{d:e}");
    for (j, p) in new.iter().enumerate() {
        assert!(!flags[j] && positive(&out[j], p.n_ineq));
    }
}

#[test]
fn interp_slacks_only_carry_over_between_equal_inequality_layouts() {
    // same row count, different row groups (e.g. joint-position vs joint-velocity limits on the
    // first grids of a horizon): not the same rows, so flagged, not copied
    let mk = |t: f64, kind, groups| GridPoint {
        t,
        kind,
        phase: 0,
        mask: ContactMask::EMPTY,
        n_ineq: 2,
        ineq_groups: groups,
        switching: false,
    };
    let old = [
        mk(0.0, StageKind::Intermediate, 1),
        mk(0.5, StageKind::Intermediate, 1),
        mk(1.0, StageKind::Terminal, 1),
    ];
    let new = [
        mk(0.1, StageKind::Intermediate, 2),
        mk(0.6, StageKind::Intermediate, 1),
        mk(1.0, StageKind::Terminal, 1),
    ];
    let s = |t: f64| {
        let mut x = StageSolution::new(1, 1, 1, 0, 2);
        x.q = vec![t];
        x.slack = vec![3.0 + t, 4.0];
        x.dual = vec![0.5, 0.25 + t];
        x
    };
    let old_sol: Vec<_> = old.iter().map(|g| s(g.t)).collect();
    let mut out: Vec<_> = new.iter().map(|_| s(0.0)).collect();
    let mut flags = [false; 3];
    let mut it = Interpolator::new(1, 1, InterpSettings::default()).unwrap();
    let rep = it
        .interpolate(
            &VectorSpace(1),
            &old,
            &old_sol,
            &new,
            &mut out,
            0,
            &mut flags,
        )
        .unwrap();
    assert_eq!(flags, [true, false, false]);
    assert_eq!(rep.ineq_init, 1);
    assert_eq!(out[0].slack, vec![1.0, 1.0], "placeholder");
    // t = 0.6 lies past the last grid with a control: slacks are held, not extrapolated
    assert_eq!(out[1].slack, old_sol[1].slack);
}
