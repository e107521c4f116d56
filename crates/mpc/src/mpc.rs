//! The receding-horizon jump controller.

use crate::pattern::{JumpPattern, PatternError};
use crate::plan::{EventType, JumpPlan};
use crate::planner::{JumpTarget, plan_jumps};
use crate::policy::{GainSource, Policy, gains_from_riccati};
use crate::settings::{FailureRetry, MpcSettings, MpcSettingsError};
use crate::{MAX_SWITCHES, NJ};
use kairos_ocp::contact::{ContactMask, ContactPhase, ContactSequence};
use kairos_ocp::grid::StageKind;
use kairos_ocp::rbd_robot::{RbdData, RbdRobot};
use kairos_ocp::robot::RobotModel;
use kairos_ocp::settings::{ContactSettings, CostSettings, OcpSettings};
use kairos_ocp::solver::{OcpSolver, SetupError, WarmStartReport};
use kairos_ocp::stage::{StageLayout, StageSolution};
use kairos_ocp::status::SolveStatus;
use kairos_ocp::sto::QuadraticStoCost;
use std::time::Instant;

/// Where the controller is in its plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum MpcPhase {
    /// Standing controller, no jump planned.
    #[default]
    Standing,
    /// `phase`: 0 stance before lift-off, 1 flight, 2 stance after touch-down.
    Jumping { jump_index: u32, phase: usize },
    /// All requested jumps done; standing controller at the last landing.
    Landed,
}

/// Status of the last update.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MpcInfo {
    pub phase: MpcPhase,
    pub iterations: u32,
    /// KKT error before the last Newton step of the update.
    pub kkt_error: f64,
    /// Predicted times of the events ahead (absolute), first `n_switching_times` valid.
    pub switching_times: [f64; MAX_SWITCHES],
    pub n_switching_times: usize,
    /// Wall time of the update.
    pub solve_time_s: f64,
    /// Wall time of its Newton iterations (the rest is the update's overhead).
    pub iteration_time_s: f64,
    /// Why this update was retried (`MpcSettings::failure_retry`); None: not retried.
    pub retry_cause: Option<SolveStatus>,
    /// Retried updates since `init`.
    pub retries: u32,
    /// Where the last update's time went.
    pub breakdown: UpdateBreakdown,
}

/// Wall time of the parts of one update (s) and what it had to do: the decomposition of
/// `MpcInfo::solve_time_s` (the closed-loop CSV logs it per update).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateBreakdown {
    /// Before the iterations: event popping, contact targets, re-discretization, remap,
    /// dwell bounds, interior-point warm start.
    pub prepare_s: f64,
    /// In the iterations (`SolverStats::times`; a retried update counts both tries):
    /// evaluation and condensing, Riccati pass, expansion + step.
    pub evaluation_s: f64,
    pub riccati_s: f64,
    pub step_s: f64,
    /// Wall time of the first two iterations (NaN when fewer ran).
    pub iteration_s: [f64; 2],
    /// After the iterations: switching times read back, policy, info.
    pub finish_s: f64,
    /// Grids of the horizon.
    pub n_grids: usize,
    /// Grids whose slacks and duals the warm start re-initialized (a residual evaluation each).
    pub reinitialized_grids: usize,
    /// Events popped by this update.
    pub popped: usize,
    /// Per-grid tasks of the iterations that a pool thread took over from the grid's owner
    /// (`SolverStats::taken_over`; 0 on one thread).
    pub taken_over: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum MpcError {
    #[error(transparent)]
    Settings(#[from] MpcSettingsError),
    #[error(transparent)]
    Pattern(#[from] PatternError),
    #[error("model: {0}")]
    Model(#[from] kairos_rbd::ModelError),
    #[error("ocp setup: {0}")]
    Setup(#[from] SetupError),
    #[error("contact sequence: {0}")]
    Contact(#[from] kairos_ocp::contact::ContactError),
    #[error("state `{what}` has length {len}, expected {expected}")]
    StateLength {
        what: &'static str,
        len: usize,
        expected: usize,
    },
    #[error("state `{what}`[{index}] = {value} is not finite")]
    BadState {
        what: &'static str,
        index: usize,
        value: f64,
    },
    #[error("time {t} is not finite or goes backwards (last update at {last})")]
    BadTime { t: f64, last: f64 },
    #[error("solver failed at t = {t}: {status:?}")]
    Solver { t: f64, status: SolveStatus },
    #[error("call init() first")]
    NotInitialized,
    #[error("a jump is already in progress (phase {0:?})")]
    Busy(MpcPhase),
}

/// Per-grid bookkeeping of the previous horizon for the warm start.
#[derive(Clone, Copy, Debug, Default)]
struct GridTag {
    t: f64,
    /// Absolute phase id (events popped before + phase index).
    phase: usize,
    kind: Option<StageKind>,
}

pub struct JumpMpc {
    settings: MpcSettings,
    solver: OcpSolver<RbdRobot>,
    rdata: RbdData,
    plan: JumpPlan,
    targets: Vec<JumpTarget>,
    /// Stance the current plan started from (standing reference before a jump).
    stance: JumpTarget,
    standing_cost: CostSettings,
    jump_cost: CostSettings,
    /// `jump_cost` adapted to the requested pattern (`MpcSettings::sideways_joint_acceleration_weight`).
    pattern_cost: CostSettings,
    prev: Vec<StageSolution>,
    prev_tag: Vec<GridTag>,
    /// Inequality layout of each previous grid, and per new grid the layout its
    /// remapped slacks and duals came from (interior-point warm start).
    prev_layout: Vec<StageLayout>,
    from_layout: Vec<Option<StageLayout>>,
    warm: WarmStartReport,
    tags: Vec<GridTag>,
    q_ref: Vec<f64>,
    dwell: [f64; MAX_SWITCHES + 1],
    n_dwell: usize,
    policy: Policy,
    info: MpcInfo,
    initialized: bool,
    last_t: f64,
    /// Events popped from the solver's contact sequence since the plan started.
    popped: usize,
    last_q: Vec<f64>,
    last_v: Vec<f64>,
    nq: usize,
    nv: usize,
}

/// Fills empty weight vectors with zeros so that swapping costs never allocates.
fn full_cost(c: &CostSettings, nv: usize, nu: usize) -> CostSettings {
    let mut c = c.clone();
    for (v, n) in [
        (&mut c.q_weight, nv),
        (&mut c.q_weight_terminal, nv),
        (&mut c.q_weight_impact, nv),
        (&mut c.v_weight, nv),
        (&mut c.v_weight_terminal, nv),
        (&mut c.v_weight_impact, nv),
        (&mut c.a_weight, nv),
        (&mut c.dv_weight_impact, nv),
        (&mut c.u_weight, nu),
    ] {
        if v.is_empty() {
            v.resize(n, 0.0);
        }
    }
    c
}

/// Copies the weights of `src` into `dst` (same lengths: no allocation).
fn set_weights(dst: &mut CostSettings, src: &CostSettings) {
    dst.q_weight.copy_from_slice(&src.q_weight);
    dst.q_weight_terminal
        .copy_from_slice(&src.q_weight_terminal);
    dst.q_weight_impact.copy_from_slice(&src.q_weight_impact);
    dst.v_weight.copy_from_slice(&src.v_weight);
    dst.v_weight_terminal
        .copy_from_slice(&src.v_weight_terminal);
    dst.v_weight_impact.copy_from_slice(&src.v_weight_impact);
    dst.a_weight.copy_from_slice(&src.a_weight);
    dst.dv_weight_impact.copy_from_slice(&src.dv_weight_impact);
    dst.u_weight.copy_from_slice(&src.u_weight);
    dst.force_weight = src.force_weight;
    dst.impulse_weight = src.impulse_weight;
}

fn check_finite(what: &'static str, x: &[f64], n: usize) -> Result<(), MpcError> {
    if x.len() != n {
        return Err(MpcError::StateLength {
            what,
            len: x.len(),
            expected: n,
        });
    }
    if let Some((index, &value)) = x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(MpcError::BadState { what, index, value });
    }
    Ok(())
}

impl JumpMpc {
    /// Builds the OCP for the A1 (floating base, 4 point feet) and allocates everything.
    pub fn new(model: kairos_rbd::Model, settings: MpcSettings) -> Result<Self, MpcError> {
        settings.validate()?;
        let names: Vec<&str> = settings.contact_frames.iter().map(|s| s.as_str()).collect();
        let robot = RbdRobot::from_names(model, &names)?;
        let (nq, nv, nu) = (robot.nq(), robot.nv(), robot.nu());
        if nu != NJ || nq != nv + 1 {
            return Err(MpcError::StateLength {
                what: "model joints",
                len: nu,
                expected: NJ,
            });
        }
        let standing_cost = full_cost(&settings.standing_cost, nv, nu);
        let jump_cost = full_cost(&settings.jump_cost, nv, nu);
        standing_cost
            .validate(nq, nv, nu)
            .map_err(SetupError::from)?;
        jump_cost.validate(nq, nv, nu).map_err(SetupError::from)?;
        // Nominal stand: joints from the settings, base height from the feet on z = 0.
        let mut q = vec![0.0; nq];
        q[6] = 1.0;
        q[7..].copy_from_slice(&settings.stand_joints);
        let mut rdata = robot.new_data();
        let fz = robot.frame_position(&mut rdata, &q, robot.contact_frames[0])[2];
        q[2] = -fz;
        let mut stand_cost = standing_cost.clone();
        stand_cost.q_ref = q.clone();
        let ocp = OcpSettings {
            horizon: settings.horizon,
            n_grids: settings.n_grids,
            // Events inside one horizon: lift, touch-down, lift, touch-down at most.
            max_events: 4,
            cost: stand_cost,
            constraints: settings.constraints.clone(),
            contact: ContactSettings {
                baumgarte_time_step: settings.baumgarte_time_step,
            },
        };
        let mut ground = ContactPhase::new(ContactMask::all(4), settings.friction);
        for (i, &f) in robot.contact_frames.iter().enumerate() {
            ground.positions[i] = robot.frame_position(&mut rdata, &q, f);
        }
        let cap_events = 2 * settings.max_jumps as usize;
        let cs = ContactSequence::new(4, ground, cap_events)?;
        let mut solver = OcpSolver::new(robot, ocp, settings.solver_settings(), cs, &q)?;
        if settings.sto_time_weight > 0.0 {
            *solver.mpc_sto_cost_mut() = Some(QuadraticStoCost {
                weight: Vec::with_capacity(4),
                reference: Vec::with_capacity(4),
            });
        }
        let cap = kairos_ocp::grid::TimeDiscretization::capacity_for(settings.n_grids, 4);
        let m = &solver.model;
        let prev = (0..cap)
            .map(|_| StageSolution::new(nq, nv, nu, m.nf_max, m.ng_max))
            .collect();
        let feet = [[0.0; 3]; 4];
        Ok(Self {
            plan: JumpPlan::with_capacity(settings.max_jumps as usize),
            targets: Vec::with_capacity(settings.max_jumps as usize),
            stance: JumpTarget::from_stance(&q[..3], &q[3..7], &feet),
            standing_cost,
            pattern_cost: jump_cost.clone(),
            jump_cost,
            prev,
            prev_tag: vec![GridTag::default(); cap],
            prev_layout: vec![StageLayout::default(); cap],
            from_layout: vec![None; cap],
            warm: WarmStartReport::default(),
            tags: vec![GridTag::default(); cap],
            q_ref: q.clone(),
            dwell: [0.0; MAX_SWITCHES + 1],
            n_dwell: 1,
            policy: Policy::default(),
            info: MpcInfo::default(),
            initialized: false,
            last_t: f64::NEG_INFINITY,
            popped: 0,
            last_q: q.clone(),
            last_v: vec![0.0; nv],
            nq,
            nv,
            rdata,
            solver,
            settings,
        })
    }

    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }
    pub fn info(&self) -> &MpcInfo {
        &self.info
    }
    pub fn policy(&self) -> &Policy {
        &self.policy
    }
    /// The underlying OCP solver (for logging and tests).
    pub fn solver(&self) -> &OcpSolver<RbdRobot> {
        &self.solver
    }
    /// The solver for in-place edits of its iterate (tests: inject a bad warm
    /// start); the horizon itself belongs to the MPC.
    pub fn solver_mut(&mut self) -> &mut OcpSolver<RbdRobot> {
        &mut self.solver
    }
    /// Pinning / SCHED_FIFO outcome of each OCP pool worker (`n_threads - 1`).
    pub fn worker_reports(&self) -> &[kairos_ocp::solver::ThreadRtReport] {
        self.solver.worker_reports()
    }
    /// Landing targets of the current plan.
    pub fn targets(&self) -> &[JumpTarget] {
        &self.targets
    }
    pub fn plan(&self) -> &JumpPlan {
        &self.plan
    }
    /// Minimum dwell times of the phases in the horizon at the last update (phase 0 first).
    pub fn min_dwell_times(&self) -> &[f64] {
        &self.dwell[..self.n_dwell]
    }
    /// What the interior-point warm start of the last update re-initialized.
    pub fn warm_start_report(&self) -> &WarmStartReport {
        &self.warm
    }
    /// The configuration reference of the cost.
    pub fn q_ref(&self) -> &[f64] {
        &self.q_ref
    }

    fn check_state(&self, t: f64, q: &[f64], v: &[f64]) -> Result<(), MpcError> {
        if !t.is_finite() || t < self.last_t {
            return Err(MpcError::BadTime {
                t,
                last: self.last_t,
            });
        }
        check_finite("q", q, self.nq)?;
        check_finite("v", v, self.nv)
    }

    fn measured_feet(&mut self, q: &[f64]) -> [[f64; 3]; 4] {
        let r = &self.solver.model.robot;
        let mut feet = [[0.0; 3]; 4];
        for (i, f) in feet.iter_mut().enumerate() {
            *f = r.frame_position(&mut self.rdata, q, r.contact_frames[i]);
        }
        feet
    }

    fn set_reference(&mut self, target: &JumpTarget, jumping: bool) {
        target.q_ref(&self.settings.stand_joints, &mut self.q_ref);
        self.solver.model.q_ref.copy_from_slice(&self.q_ref);
        let src = if jumping {
            &self.pattern_cost
        } else {
            &self.standing_cost
        };
        set_weights(&mut self.solver.model.settings.cost, src);
    }

    /// Standing solve at the measured state: one ground phase at the measured
    /// feet, reference = the stand pose under the current base (x, y, yaw).
    pub fn init(&mut self, t: f64, q: &[f64], v: &[f64]) -> Result<(), MpcError> {
        self.last_t = f64::NEG_INFINITY;
        self.check_state(t, q, v)?;
        let feet = self.measured_feet(q);
        self.plan.start(
            t,
            self.settings.horizon,
            &JumpPattern {
                count: 0,
                ..Default::default()
            },
        );
        self.targets.clear();
        self.popped = 0;
        self.info.retries = 0;
        let cs = self.solver.mpc_contact_sequence_mut();
        while cs.n_events() > 0 {
            cs.pop_back();
        }
        if cs.phase(0).mask != ContactMask::all(4) {
            // Restart after a flight: rebuild the ground phase.
            let ground = ContactPhase::new(ContactMask::all(4), self.settings.friction);
            *cs = ContactSequence::new(4, ground, 2 * self.settings.max_jumps as usize)?;
        }
        cs.set_positions(0, &feet);
        // Height reference = the measured one (the feet frames sit a sphere radius
        // above the floor in the simulator; the model's nominal stand does not know).
        let stance = JumpTarget::from_stance(&q[..3], &q[3..7], &feet);
        self.stance = stance;
        self.set_reference(&stance, false);
        self.solver.mpc_discretize(t)?;
        self.solver.init_solution(q, v);
        self.initial_solve(t, q, v)?;
        self.initialized = true;
        self.last_t = t;
        self.last_q.copy_from_slice(q);
        self.last_v.copy_from_slice(v);
        Ok(())
    }

    fn initial_solve(&mut self, t: f64, q: &[f64], v: &[f64]) -> Result<(), MpcError> {
        self.solver.mpc_set_max_iter(self.settings.init_iterations);
        self.solver.mpc_set_hessian(self.settings.init_hessian);
        let st = self.solver.solve(q, v);
        self.solver.mpc_set_hessian(self.settings.solver.hessian);
        if matches!(
            st,
            SolveStatus::NumericalError | SolveStatus::LineSearchFailed
        ) {
            return Err(MpcError::Solver { t, status: st });
        }
        self.refresh_tags();
        self.extract_policy();
        let s = self.solver.stats();
        self.info.iterations = s.iterations as u32;
        self.info.kkt_error = s.kkt_error;
        self.fill_info();
        Ok(())
    }

    /// Plans `pattern` from the current stance and re-solves with the switching
    /// times frozen; the jump starts at t + T − ground − flying.
    pub fn request_jump(&mut self, t: f64, pattern: &JumpPattern) -> Result<(), MpcError> {
        if !self.initialized {
            return Err(MpcError::NotInitialized);
        }
        if matches!(self.info.phase, MpcPhase::Jumping { .. }) {
            return Err(MpcError::Busy(self.info.phase));
        }
        pattern.validate(self.settings.horizon, self.settings.max_jumps)?;
        self.adapt_jump_cost(pattern);
        let (q0, v0) = (self.last_q.clone(), self.last_v.clone());
        let feet = self.measured_feet(&q0);
        let mut start = JumpTarget::from_stance(&q0[..3], &q0[3..7], &feet);
        start.base[2] = self.stance.base[2];
        plan_jumps(&start, pattern, &mut self.targets);
        self.plan.start(t, self.settings.horizon, pattern);
        self.save_previous();
        for tag in self.prev_tag.iter_mut() {
            tag.phase -= self.popped.min(tag.phase);
        }
        self.popped = 0;
        self.stance = start;
        // Frozen switching times for the initial solve (robotoc: initial_sto_reg_iter = max_iter).
        self.push_plan_events(false)?;
        let target = self.targets[0];
        self.set_reference(&target, true);
        self.solver.mpc_discretize(t)?;
        self.refresh_tags();
        self.remap();
        self.solver.init_ipm();
        self.initial_solve(t, &q0, &v0)?;
        let sto = pattern.sto;
        if sto {
            self.push_plan_events(true)?;
            self.solver.mpc_discretize(t)?;
            // Dwell rows from the plan's bounds (the solve above had none).
            self.dwell_bounds(t);
            self.solver
                .set_min_dwell_times(&self.dwell[..self.n_dwell])?;
        }
        self.last_t = t;
        Ok(())
    }

    /// `pattern_cost` = `jump_cost` with the joint-acceleration weights moved
    /// towards `sideways_joint_acceleration_weight` by the sideways share of the
    /// jump vector: in a sideways flight the legs' swing to the landing targets
    /// rolls the base (ANALYSIS.md, session 5).
    fn adapt_jump_cost(&mut self, pattern: &JumpPattern) {
        set_weights(&mut self.pattern_cost, &self.jump_cost);
        let length = pattern.forward.hypot(pattern.lateral);
        let share = if length > 0.0 {
            pattern.lateral.abs() / length
        } else {
            0.0
        };
        let sideways = self.settings.sideways_joint_acceleration_weight;
        for w in &mut self.pattern_cost.a_weight[6..] {
            *w += share * (sideways - *w);
        }
    }

    /// Mirrors the plan's events into the solver's contact sequence (phases after
    /// phase 0 are rebuilt; no allocation within the reserved capacity).
    fn push_plan_events(&mut self, sto: bool) -> Result<(), MpcError> {
        let mu = self.settings.friction;
        let cs = self.solver.mpc_contact_sequence_mut();
        while cs.n_events() > 0 {
            cs.pop_back();
        }
        for e in self.plan.events() {
            let tg = &self.targets[e.jump as usize];
            let mask = match e.kind {
                EventType::LiftOff => ContactMask::EMPTY,
                EventType::TouchDown => ContactMask::all(4),
            };
            let mut ph = ContactPhase::new(mask, mu);
            for i in 0..4 {
                ph.positions[i] = tg.feet[i];
            }
            cs.push_back(ph, e.time, sto)?;
        }
        Ok(())
    }

    fn refresh_tags(&mut self) {
        let n = self.solver.n_grids();
        for i in 0..n {
            let g = self.solver.grids().grid(i);
            self.tags[i] = GridTag {
                t: g.t,
                phase: self.popped + g.phase,
                kind: Some(g.kind),
            };
        }
    }

    /// Receding-horizon update at time `t` with the measured state; returns the
    /// joint policy. Allocates nothing after warm-up.
    pub fn update(&mut self, t: f64, q: &[f64], v: &[f64]) -> Result<&Policy, MpcError> {
        let t_start = Instant::now();
        if !self.initialized {
            return Err(MpcError::NotInitialized);
        }
        self.check_state(t, q, v)?;
        self.solver.mpc_prewake();
        let times0 = self.solver.stats().times;
        let taken0 = self.solver.stats().taken_over;
        self.info.breakdown = UpdateBreakdown {
            iteration_s: [f64::NAN; 2],
            ..Default::default()
        };
        let dt = self.settings.sample_period;
        // 1. Events that fall before the next sample are passed.
        let n_pop = self.plan.pop_passed(t, dt);
        self.info.breakdown.popped = n_pop;
        for _ in 0..n_pop {
            self.solver.mpc_pop_front_event();
            self.popped += 1;
            self.on_event_passed();
        }
        // 2. Contact targets of a stance phase 0: the measured feet, or their
        //    projections on the plan's ground (`stance_feet_on_ground`).
        if !self.solver.contact_sequence().phase(0).mask.is_empty() {
            let mut feet = self.measured_feet(q);
            if self.settings.stance_feet_on_ground {
                for (f, g) in feet.iter_mut().zip(&self.stance.feet) {
                    f[2] = g[2];
                }
            }
            self.solver
                .mpc_contact_sequence_mut()
                .set_positions(0, &feet);
        }
        // 3. Shift the horizon, warm start from the previous solution.
        self.save_previous();
        self.solver.mpc_discretize(t)?;
        self.refresh_tags();
        self.remap();
        // 4. Minimum dwell times (eq. 16), STO cost towards the scheduled times.
        self.dwell_bounds(t);
        self.sto_cost_reference();
        if self.settings.warm_start_ipm {
            // Slacks and duals travel with the remapped solution; the dwell rows
            // keep theirs (their constraint values move with eq. 16).
            self.solver
                .mpc_set_min_dwell_times(&self.dwell[..self.n_dwell])?;
            self.warm = self.solver.mpc_warm_ipm(&self.from_layout);
            if self.settings.sto_reg_per_update {
                self.solver.mpc_reset_sto_reg();
            }
        } else {
            self.solver.init_ipm();
            self.solver
                .set_min_dwell_times(&self.dwell[..self.n_dwell])?;
        }
        // 5. Newton iterations; a failure is retried once from a cold interior point.
        self.solver.set_initial_state(q, v);
        let t_iter = Instant::now();
        let mut result = self.newton_iterations();
        self.info.retry_cause = None;
        if let Err(status) = result
            && self.settings.failure_retry != FailureRetry::Off
        {
            self.info.retry_cause = Some(status);
            self.info.retries += 1;
            let frozen = self.settings.failure_retry == FailureRetry::ColdIpmFrozenTimes;
            self.restart_cold(t, !frozen && self.plan.pattern().sto)?;
            result = self.newton_iterations();
            if frozen && self.plan.pattern().sto {
                // The next update optimizes the times again (they did not move).
                self.push_plan_events(true)?;
                self.solver.mpc_discretize(t)?;
            }
        }
        let (kkt, iters) = result.map_err(|status| MpcError::Solver { t, status })?;
        let t_iter_end = Instant::now();
        self.info.iteration_time_s = (t_iter_end - t_iter).as_secs_f64();
        // 6. Keep the moved switching times inside the dwell bounds (2 iterations do not
        //    always restore a violated bound; eq. 16 must hold absolutely).
        if self.settings.project_switching_times {
            self.project_switching_times(t);
        }
        // 7. Read back the (possibly moved) switching times.
        let cs = self.solver.contact_sequence();
        for e in 0..self.plan.events().len().min(cs.n_events()) {
            let te = cs.event(e).time;
            self.plan.set_time(e, te);
        }
        self.extract_policy();
        self.info.iterations = iters;
        self.info.kkt_error = kkt;
        self.fill_info();
        self.last_t = t;
        self.last_q.copy_from_slice(q);
        self.last_v.copy_from_slice(v);
        let t_end = Instant::now();
        self.info.solve_time_s = (t_end - t_start).as_secs_f64();
        let times = self.solver.stats().times;
        let b = &mut self.info.breakdown;
        b.prepare_s = (t_iter - t_start).as_secs_f64();
        b.evaluation_s = times.evaluation - times0.evaluation;
        b.riccati_s = times.riccati - times0.riccati;
        b.step_s = times.step - times0.step;
        b.taken_over = self.solver.stats().taken_over.saturating_sub(taken0);
        b.finish_s = (t_end - t_iter_end).as_secs_f64();
        b.n_grids = self.solver.n_grids();
        b.reinitialized_grids = if self.settings.warm_start_ipm {
            self.warm.reinitialized_grids
        } else {
            b.n_grids
        };
        Ok(&self.policy)
    }

    /// `newton_iterations` iterations; (KKT error before the last step, iterations).
    fn newton_iterations(&mut self) -> Result<(f64, u32), SolveStatus> {
        let mut kkt = f64::NAN;
        for k in 0..self.settings.newton_iterations {
            let t0 = Instant::now();
            kkt = self.solver.iterate()?;
            if let Some(s) = self.info.breakdown.iteration_s.get_mut(k) {
                *s = t0.elapsed().as_secs_f64();
            }
        }
        Ok((kkt, self.settings.newton_iterations as u32))
    }

    /// Back to the state before this update's iterations, with the interior point
    /// re-initialized: the plan still holds the event times of the last update,
    /// the previous solution is remapped again, slacks and duals (dwell rows
    /// included) come from the residuals of that primal iterate.
    fn restart_cold(&mut self, t: f64, sto: bool) -> Result<(), MpcError> {
        self.push_plan_events(sto)?;
        self.solver.mpc_discretize(t)?;
        self.refresh_tags();
        self.remap();
        self.solver.init_ipm();
        self.solver
            .set_min_dwell_times(&self.dwell[..self.n_dwell])?;
        Ok(())
    }

    /// References of the STO cost: the scheduled times of the events in the horizon.
    fn sto_cost_reference(&mut self) {
        let w = self.settings.sto_time_weight;
        let ne = self.solver.grids().n_events();
        let sched = self.plan.scheduled_times();
        if let Some(c) = self.solver.mpc_sto_cost_mut() {
            c.weight.clear();
            c.reference.clear();
            for e in 0..ne.min(sched.len()).min(c.weight.capacity()) {
                c.weight.push(w);
                c.reference.push(sched[e]);
            }
        }
    }

    /// Minimum dwell times of the solver's phases at `t` (plan, eq. 16) into `self.dwell`.
    fn dwell_bounds(&mut self, t: f64) {
        let dt = self.settings.sample_period;
        let eff_h =
            self.settings.horizon - 0.5 * self.settings.horizon / self.settings.n_grids as f64;
        self.n_dwell = self.plan.min_dwell_times(t, dt, eff_h, &mut self.dwell);
        let np = self.solver.grids().n_phases();
        for k in self.n_dwell..np.min(self.dwell.len()) {
            self.dwell[k] = self.plan.pattern().min_ground_time;
        }
        self.n_dwell = np.min(self.dwell.len());
    }

    /// Projects the optimized event times in the horizon onto the minimum dwell
    /// times (latest from the horizon end backwards, then earliest from t forwards).
    fn project_switching_times(&mut self, t: f64) {
        let ne = self.solver.grids().n_events();
        if ne == 0 || self.n_dwell != ne + 1 {
            return;
        }
        let t_end = t + self.settings.horizon;
        let mut ts = [0.0; MAX_SWITCHES];
        let cs = self.solver.contact_sequence();
        for (e, te) in ts.iter_mut().enumerate().take(ne) {
            *te = cs.event(e).time;
        }
        let mut hi = t_end;
        for e in (0..ne).rev() {
            hi -= self.dwell[e + 1];
            ts[e] = ts[e].min(hi);
            hi = ts[e];
        }
        let mut lo = t;
        for (e, te) in ts.iter_mut().enumerate().take(ne) {
            lo += self.dwell[e];
            *te = te.max(lo);
            lo = *te;
        }
        let cs = self.solver.mpc_contact_sequence_mut();
        for (e, &te) in ts.iter().enumerate().take(ne) {
            if cs.event(e).sto && te != cs.event(e).time {
                // Ordering holds by construction; a failure leaves the time as it was.
                let _ = cs.set_event_time(e, te);
            }
        }
    }

    /// After a touch-down: the next jump's reference, or standing at the landing.
    fn on_event_passed(&mut self) {
        let done = self.popped;
        if done % 2 == 0 && done > 0 {
            let j = done / 2;
            if j < self.targets.len() {
                let tg = self.targets[j];
                self.set_reference(&tg, true);
            } else {
                let tg = self.targets[j - 1];
                self.stance = tg;
                self.set_reference(&tg, false);
            }
        }
    }

    fn save_previous(&mut self) {
        let n = self.solver.n_grids();
        for i in 0..n {
            self.prev[i].copy_from(self.solver.solution(i));
            self.prev_tag[i] = self.tags[i];
            self.prev_layout[i] = self.solver.stage_data(i).layout;
        }
        for tag in self.prev_tag[n..].iter_mut() {
            tag.kind = None;
        }
    }

    fn remap(&mut self) {
        let n = self.solver.n_grids();
        self.from_layout[..n].fill(None);
        let n_old = self
            .prev_tag
            .iter()
            .take_while(|g| g.kind.is_some())
            .count();
        if n_old == 0 {
            return;
        }
        // Masks by absolute phase id (previous horizon's phases may have been popped: None).
        let mut masks = [None; 2 * MAX_SWITCHES + 2];
        let first_phase = self.popped;
        for (k, p) in self.solver.contact_sequence().phases().iter().enumerate() {
            if first_phase + k < masks.len() {
                masks[first_phase + k] = Some(p.mask);
            }
        }
        let mask_of = |abs: usize| -> Option<ContactMask> { masks.get(abs).copied().flatten() };
        for i in 0..n {
            let tag = self.tags[i];
            let mut best: Option<(usize, f64)> = None;
            let mut consider = |j: usize, pen: f64| {
                let d = (self.prev_tag[j].t - tag.t).abs() + pen;
                if best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((j, d));
                }
            };
            for j in 0..n_old {
                let o = self.prev_tag[j];
                let pen = if o.phase == tag.phase && o.kind == tag.kind {
                    0.0
                } else if o.kind == tag.kind
                    && mask_of(o.phase).is_some_and(|m| Some(m) == mask_of(tag.phase))
                {
                    1e3
                } else {
                    1e6
                };
                consider(j, pen);
            }
            if let Some((j, _)) = best {
                self.solver.solution_mut(i).copy_from(&self.prev[j]);
                self.from_layout[i] = Some(self.prev_layout[j]);
            }
        }
    }

    fn extract_policy(&mut self) {
        let nv = self.nv;
        let s = self.solver.solution(0);
        let p = &mut self.policy;
        p.tau_ff.copy_from_slice(&s.u[..NJ]);
        p.q_des.copy_from_slice(&s.q[7..7 + NJ]);
        p.dq_des.copy_from_slice(&s.v[6..6 + NJ]);
        match self.settings.gains {
            GainSource::Riccati => {
                let f = &self.solver.mpc_riccati_factors()[0];
                gains_from_riccati(
                    |r, c| f.K[(r, c)],
                    nv,
                    6,
                    self.settings.kp_max,
                    self.settings.kd_max,
                    &mut p.kp,
                    &mut p.kd,
                );
            }
            GainSource::Fixed => {
                p.kp = [self.settings.fixed_kp; NJ];
                p.kd = [self.settings.fixed_kd; NJ];
            }
            GainSource::None => {
                p.kp = [0.0; NJ];
                p.kd = [0.0; NJ];
            }
        }
    }

    fn fill_info(&mut self) {
        let ev = self.plan.events();
        let n = ev.len().min(MAX_SWITCHES);
        self.info.switching_times = [f64::NAN; MAX_SWITCHES];
        for (k, e) in ev.iter().take(n).enumerate() {
            self.info.switching_times[k] = e.time;
        }
        self.info.n_switching_times = n;
        self.info.phase = if self.targets.is_empty() {
            MpcPhase::Standing
        } else if ev.is_empty() {
            MpcPhase::Landed
        } else {
            MpcPhase::Jumping {
                jump_index: (self.popped / 2) as u32,
                phase: self.popped % 2,
            }
        };
        if let MpcPhase::Jumping { jump_index, phase } = &mut self.info.phase {
            // Stance after a touch-down, before the next lift-off.
            if *phase == 0 && *jump_index > 0 {
                *jump_index -= 1;
                *phase = 2;
            }
        }
    }
}
