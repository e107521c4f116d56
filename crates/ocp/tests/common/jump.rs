//! The A1 jump problems of the tests: stand → flight → stand on a footprint moved
//! forward, with robotoc's A1 jump cost (robotoc-notes §6.2), and checks of a solution.

use super::{FEET, a1, foot_positions, phase, standing_q};
use kairos_ocp::contact::ContactSequence;
use kairos_ocp::grid::StageKind;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::robot::{ContactKinematics, RobotModel};
use kairos_ocp::settings::{CostSettings, OcpSettings, SolverSettings};
use kairos_ocp::solver::OcpSolver;
use kairos_rbd::RootJoint;

/// A jump from the standing pose of robotoc-notes §6.1 at rest.
#[derive(Clone, Copy, Debug)]
pub struct Jump {
    /// Forward (x) shift of the landing footprint, m.
    pub length: f64,
    pub t_lift: f64,
    pub t_touchdown: f64,
    /// Both switching times optimized.
    pub sto: bool,
    pub horizon: f64,
    pub n_grids: usize,
}

impl Jump {
    /// The offline A1 forward jump of issue #3: T 0.8 s, N 20, lift-off 0.2 s,
    /// touch-down 0.5 s, landing 0.6 m ahead.
    pub const FORWARD: Jump = Jump {
        length: 0.6,
        t_lift: 0.2,
        t_touchdown: 0.5,
        sto: false,
        horizon: 0.8,
        n_grids: 20,
    };

    /// A short jump (T 0.4 s, N 8, lift-off 0.1 s, touch-down 0.25 s) for cheap
    /// default-run tests.
    pub fn short(length: f64) -> Jump {
        Jump {
            length,
            t_lift: 0.1,
            t_touchdown: 0.25,
            sto: false,
            horizon: 0.4,
            n_grids: 8,
        }
    }

    /// Robot, initial configuration, OCP settings (robotoc's jump cost towards
    /// the standing pose moved by `length`; no impulse friction cone, as
    /// robotoc-notes §6.2), contact sequence and the landing-foot targets.
    pub fn problem(&self) -> JumpProblem {
        let robot = a1(RootJoint::FreeFlyer, &FEET);
        let q0 = standing_q(true);
        let ground = phase(&robot, &q0, &[0, 1, 2, 3], 0.5);
        let air = phase(&robot, &q0, &[], 0.5);
        let mut landing = ground;
        for p in &mut landing.positions[..4] {
            p[0] += self.length;
        }
        let targets = landing.positions[..4].to_vec();
        let mut cs = ContactSequence::new(4, ground, 4).unwrap();
        cs.push_back(air, self.t_lift, self.sto).unwrap();
        cs.push_back(landing, self.t_touchdown, self.sto).unwrap();
        let mut q_ref = q0.clone();
        q_ref[0] += self.length;
        let mut ocp = OcpSettings {
            horizon: self.horizon,
            n_grids: self.n_grids,
            cost: CostSettings::a1_jump(q_ref),
            ..Default::default()
        };
        ocp.constraints.impulse_friction_cone = false;
        JumpProblem {
            robot,
            q0,
            ocp,
            cs,
            targets,
        }
    }

    /// The solver of [`Jump::problem`] with `edit` applied to its OCP settings.
    pub fn solver(
        &self,
        settings: SolverSettings,
        edit: impl FnOnce(&mut OcpSettings),
    ) -> (OcpSolver<RbdRobot>, Vec<f64>, Vec<[f64; 3]>) {
        let mut p = self.problem();
        edit(&mut p.ocp);
        let solver = OcpSolver::new(p.robot, p.ocp, settings, p.cs, &p.q0).unwrap();
        (solver, p.q0, p.targets)
    }
}

pub struct JumpProblem {
    pub robot: RbdRobot,
    pub q0: Vec<f64>,
    pub ocp: OcpSettings,
    pub cs: ContactSequence,
    pub targets: Vec<[f64; 3]>,
}

/// Largest distance of the feet from `targets` at the touch-down (impact) grid
/// and at the last grid, m.
pub fn landing_foot_errors(solver: &OcpSolver<RbdRobot>, targets: &[[f64; 3]]) -> (f64, f64) {
    let n = solver.n_grids();
    let ig = (0..n)
        .find(|&i| solver.grids().grid(i).kind == StageKind::Impact)
        .expect("an impact grid");
    let err = |i: usize| {
        foot_positions(&solver.model.robot, &solver.solution(i).q)
            .iter()
            .zip(targets)
            .map(|(f, t)| {
                ((f[0] - t[0]).powi(2) + (f[1] - t[1]).powi(2) + (f[2] - t[2]).powi(2)).sqrt()
            })
            .fold(0.0, f64::max)
    };
    (err(ig), err(n - 1))
}

/// Asserts that the iterate satisfies its inequalities: slacks and duals
/// positive, residuals g ≤ 1e-6, and, recomputed from the primal variables, the URDF joint position,
/// velocity and torque limits and the friction cones ‖f_xy‖ ≤ μ f_z (world
/// axes) on every grid whose layout carries them. Returns the number of cone
/// checks made.
pub fn assert_inequalities_hold(solver: &OcpSolver<RbdRobot>) -> usize {
    let robot = &solver.model.robot;
    let (nv, nu) = (robot.nv(), robot.nu());
    let (lo, hi) = robot.position_limits();
    let (vlim, ulim) = (robot.velocity_limits(), robot.effort_limits());
    let mut d = robot.new_data();
    let mut kin = vec![ContactKinematics::default(); robot.n_contacts()];
    let zeros = vec![0.0; nv];
    let tol = 1e-9;
    let mut cones = 0;
    for i in 0..solver.n_grids() {
        let (sd, s) = (solver.stage_data(i), solver.solution(i));
        let l = &sd.layout;
        for k in 0..l.n_ineq {
            assert!(s.slack[k] > 0.0 && s.dual[k] > 0.0, "grid {i} row {k}");
            let g = sd.r[l.row_ineq() + k];
            assert!(
                g <= 1e-6,
                "inequality violated at grid {i} row {k}: g = {g:e}"
            );
        }
        for j in 0..nu {
            let (q, v) = (s.q[7 + j], s.v[6 + j]);
            if l.joint_pos {
                assert!(
                    q >= lo[j] - tol && q <= hi[j] + tol,
                    "grid {i} joint {j} at {q}"
                );
            }
            if l.joint_vel {
                assert!(v.abs() <= vlim[j] + tol, "grid {i} joint {j} velocity {v}");
            }
            if l.joint_torque {
                assert!(
                    s.u[j].abs() <= ulim[j] + tol,
                    "grid {i} joint {j} torque {}",
                    s.u[j]
                );
            }
        }
        if l.cone && l.nf > 0 {
            robot.contact_kinematics(&mut d, &s.q, &zeros, &zeros, l.mask, &mut kin);
            let cs = solver.contact_sequence();
            let g = solver.grids().grid(i);
            let ph = if g.kind == StageKind::Impact {
                g.phase.saturating_sub(1)
            } else {
                g.phase
            };
            for (k, c) in l.mask.iter().enumerate() {
                let fl = &s.w[nv + 3 * k..nv + 3 * k + 3];
                let r = &kin[c].rotation;
                let f: Vec<f64> = (0..3)
                    .map(|a| r[a][0] * fl[0] + r[a][1] * fl[1] + r[a][2] * fl[2])
                    .collect();
                let mu = cs.phase(ph).friction[c];
                let t = (f[0] * f[0] + f[1] * f[1]).sqrt();
                assert!(
                    f[2] >= 0.0 && t <= mu * f[2] + tol,
                    "grid {i} contact {c}: force {f:?} outside the cone (μ {mu})"
                );
                cones += 1;
            }
        }
    }
    cones
}

/// Where a jump ends (last grid) relative to its start `q0`.
#[derive(Clone, Copy, Debug)]
pub struct JumpEnd {
    pub base_travel: f64,
    pub com_travel: f64,
    /// Base height, m.
    pub base_z: f64,
    /// Largest |joint angle − standing angle|, rad.
    pub joint_deviation: f64,
    /// End CoM x minus the mean x of the landing feet, m.
    pub com_from_support_centre: f64,
    /// Landing feet x range: the CoM x is inside it.
    pub com_in_support: bool,
}

/// Where the jump ends; prints base x, z, vx and max |u| per grid and the end state.
pub fn describe_end(solver: &OcpSolver<RbdRobot>, q0: &[f64], targets: &[[f64; 3]]) -> JumpEnd {
    let n = solver.n_grids();
    let robot = &solver.model.robot;
    let end = solver.solution(n - 1);
    let mut d = robot.new_data();
    let (c0, c1) = (robot.com(&mut d, q0), robot.com(&mut d, &end.q));
    let per_grid = |f: &dyn Fn(usize) -> f64, prec: usize| {
        (0..n)
            .map(|i| format!("{:.prec$}", f(i)))
            .collect::<Vec<_>>()
            .join(" ")
    };
    eprintln!(
        "base x per grid  {}",
        per_grid(&|i| solver.solution(i).q[0], 3)
    );
    eprintln!(
        "base z per grid  {}",
        per_grid(&|i| solver.solution(i).q[2], 3)
    );
    eprintln!(
        "base vx per grid {}",
        per_grid(&|i| solver.solution(i).v[0], 2)
    );
    eprintln!(
        "max |u| per grid {}",
        per_grid(
            &|i| solver
                .solution(i)
                .u
                .iter()
                .fold(0.0f64, |m, x| m.max(x.abs())),
            1
        )
    );
    let dq: Vec<f64> = (7..robot.nq()).map(|k| end.q[k] - q0[k]).collect();
    let mid = targets.iter().map(|t| t[0]).sum::<f64>() / targets.len() as f64;
    let (lo, hi) = targets
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), t| (a.min(t[0]), b.max(t[0])));
    let e = JumpEnd {
        base_travel: end.q[0] - q0[0],
        com_travel: c1[0] - c0[0],
        base_z: end.q[2],
        joint_deviation: dq.iter().fold(0.0, |m, x| m.max(x.abs())),
        com_from_support_centre: c1[0] - mid,
        com_in_support: c1[0] > lo && c1[0] < hi,
    };
    eprintln!(
        "end: base x {:.4} z {:.4} (start z {:.4}), CoM x {:.4}: travel base {:.4} CoM {:.4}; landing feet x [{lo:.4}, {hi:.4}], CoM {:+.4} from their centre",
        end.q[0], end.q[2], q0[2], c1[0], e.base_travel, e.com_travel, e.com_from_support_centre
    );
    eprintln!(
        "end: base v {:.3?}; joints − standing {:+.3?}",
        &end.v[..6],
        dq
    );
    e
}
