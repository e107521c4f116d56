//! In-process closed loop: the jump MPC on the MuJoCo A1 in lockstep (physics
//! 1 kHz, MPC 400 Hz, state from the simulator's ground truth, one-sample
//! feedback delay as in the paper and robotoc's simulation).

pub mod log;

use kairos_mpc::{JumpMpc, JumpPattern, MpcError, MpcPhase, MpcSettings, Policy};
use kairos_sim::{MotorCommand, MotorMode, NJ, Sim, SimSettings, StepStatus};

pub use log::{Record, RunLog};

#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error("simulator: {0}")]
    Sim(#[from] kairos_sim::SimError),
    #[error("model: {0}")]
    Model(#[from] kairos_rbd::UrdfError),
    #[error("mpc at t = {t}: {source}")]
    Mpc { t: f64, source: MpcError },
    #[error("simulation diverged at t = {t}")]
    Diverged { t: f64 },
}

/// One closed-loop run.
#[derive(Clone, Debug)]
pub struct RunSettings {
    pub mpc: MpcSettings,
    pub sim: SimSettings,
    /// Simulated time (s).
    pub duration: f64,
    /// Jump request (None: stand only) and the time it is made.
    pub jump: Option<JumpPattern>,
    pub jump_at: f64,
    /// Apply the policy of the previous sample (paper/robotoc: true).
    pub feedback_delay: bool,
    /// Overrides of the first lift-off / touch-down guesses relative to the
    /// request time (the study's grid); None = the pattern's times.
    pub guess: Option<(f64, f64)>,
    /// Base position offset (m) of the start from the standing pose on the
    /// floor; a positive z drops the robot from that height (perturbation runs).
    pub start_offset: [f64; 3],
    /// Fault injection (tests): before the first update at or after this time every grid's
    /// duals are set to 1e300, a warm start whose barrier terms overflow.
    pub blow_up_duals_at: Option<f64>,
}

impl Default for RunSettings {
    fn default() -> Self {
        Self {
            // Pure MPC torque, as robotoc's simulation (robotoc-notes §6.5): the
            // Riccati joint gains on the one-sample-old q_des hurt the landing here.
            mpc: MpcSettings {
                gains: kairos_mpc::policy::GainSource::None,
                ..Default::default()
            },
            sim: SimSettings::default(),
            duration: 2.0,
            jump: None,
            jump_at: 0.1,
            feedback_delay: true,
            guess: None,
            start_offset: [0.0; 3],
            blow_up_duals_at: None,
        }
    }
}

/// Pattern whose first lift-off is `lift` and touch-down `td` after the request
/// (robotoc places them at T − ground − flying and T − ground).
pub fn pattern_with_guess(p: &JumpPattern, horizon: f64, lift: f64, td: f64) -> JumpPattern {
    let mut q = p.clone();
    q.flying_time = td - lift;
    q.ground_time = horizon - td;
    q.min_flying_time = q.min_flying_time.min(q.flying_time);
    q.min_ground_time = q.min_ground_time.min(q.ground_time);
    q
}

// CPU time of the calling thread (s): an update's own cost, without the time
// other processes took the core (the machine is shared).
use kairos_rt::clock::thread_cpu_s;

/// Page faults (minor, major) of the calling thread so far, from `/proc/thread-self/stat`
/// (read outside the timed update; None where unavailable).
fn thread_faults() -> Option<[i64; 2]> {
    let s = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    // Fields after the parenthesized command: state is field 3, minflt 10, majflt 12.
    let rest = &s[s.rfind(')')? + 2..];
    let mut f = rest.split_ascii_whitespace();
    let minflt = f.nth(7)?.parse().ok()?;
    let majflt = f.nth(1)?.parse().ok()?;
    Some([minflt, majflt])
}

fn command(p: &Policy) -> MotorCommand {
    MotorCommand {
        mode: [MotorMode::Servo; NJ],
        q: p.q_des,
        dq: p.dq_des,
        kp: p.kp,
        kd: p.kd,
        tau: p.tau_ff,
    }
}

/// Runs the loop; the log has one record per MPC sample. A failure mid-run
/// still returns the log so far, with the error.
pub fn run(rs: &RunSettings) -> Result<RunLog, LoopError> {
    let mut log = RunLog::new(rs);
    match run_into(rs, &mut log) {
        Ok(()) => Ok(log),
        Err(e) => {
            log.error = Some(e.to_string());
            Err(e)
        }
    }
}

/// Like [`run`], keeping the partial log on failure.
pub fn run_logged(rs: &RunSettings) -> (RunLog, Option<LoopError>) {
    let mut log = RunLog::new(rs);
    match run_into(rs, &mut log) {
        Ok(()) => (log, None),
        Err(e) => {
            log.error = Some(e.to_string());
            (log, Some(e))
        }
    }
}

fn run_into(rs: &RunSettings, log: &mut RunLog) -> Result<(), LoopError> {
    let model =
        kairos_rbd::Model::from_urdf_file(Sim::a1_urdf_path(), kairos_rbd::RootJoint::FreeFlyer)?;
    let mut mpc =
        JumpMpc::new(model, rs.mpc.clone()).map_err(|e| LoopError::Mpc { t: 0.0, source: e })?;
    let mut sim = Sim::a1(rs.sim.clone())?;
    sim.reset_on_floor(&rs.mpc.stand_joints, 0.0);
    if rs.start_offset != [0.0; 3] {
        let mut q = sim.state().q;
        for (x, d) in q.iter_mut().zip(rs.start_offset) {
            *x += d;
        }
        sim.reset(&q, &[0.0; kairos_sim::NV]);
    }
    let dt = rs.mpc.sample_period;
    let h = sim.timestep();
    let st = sim.state();
    mpc.init(st.t, &st.q, &st.v)
        .map_err(|e| LoopError::Mpc { t: st.t, source: e })?;
    let mut applied = *mpc.policy();
    let n_samples = (rs.duration / dt).round() as usize;
    let mut requested = rs.jump.is_none();
    let mut blow_up_duals = rs.blow_up_duals_at;
    let mut phys_steps = 0usize;
    for k in 0..n_samples {
        let st = sim.state();
        let t = st.t;
        if !requested && t + 1e-9 >= rs.jump_at {
            let mut p = rs.jump.clone().unwrap();
            if let Some((lift, td)) = rs.guess {
                p = pattern_with_guess(&p, rs.mpc.horizon, lift, td);
            }
            mpc.request_jump(t, &p)
                .map_err(|e| LoopError::Mpc { t, source: e })?;
            log.targets = mpc.targets().to_vec();
            log.request_time = t;
            requested = true;
        }
        if let Some(tf) = blow_up_duals
            && t + 1e-9 >= tf
        {
            blow_up_duals = None;
            for i in 0..mpc.solver().n_grids() {
                mpc.solver_mut().solution_mut(i).dual.fill(1e300);
            }
        }
        let faults0 = thread_faults();
        let cpu0 = thread_cpu_s();
        let fresh = match mpc.update(t, &st.q, &st.v) {
            Ok(p) => *p,
            Err(e) => return Err(LoopError::Mpc { t, source: e }),
        };
        let update_cpu_s = thread_cpu_s() - cpu0;
        let faults1 = thread_faults();
        if !rs.feedback_delay {
            applied = fresh;
        }
        sim.set_command(&command(&applied));
        let forces = sim.foot_forces();
        let dwell_last = mpc.min_dwell_times().last().copied().unwrap_or(f64::NAN);
        log.push(t, &st.q, &st.v, mpc.info(), &forces, dwell_last);
        let rec = log.records.last_mut().unwrap();
        rec.update_cpu_s = update_cpu_s;
        if let (Some(a), Some(b)) = (faults0, faults1) {
            rec.faults = [b[0] - a[0], b[1] - a[1]];
        }
        applied = fresh;
        // Physics at 1 kHz up to the next MPC sample (2 or 3 steps: 2.5 ms).
        let target = ((k + 1) as f64 * dt / h).round() as usize;
        let n = target - phys_steps;
        phys_steps = target;
        if let StepStatus::Diverged { .. } = sim.step(n) {
            return Err(LoopError::Diverged { t });
        }
    }
    Ok(())
}

/// Outcome of a jump run by the criteria.
#[derive(Clone, Debug, PartialEq)]
pub struct JumpOutcome {
    pub landed: bool,
    /// Lift-off: the first sample of the flight phase in the MPC plan (NaN: none).
    pub liftoff_time: f64,
    pub touchdown_time: f64,
    /// Tilt at the touch-down sample (deg).
    pub tilt_at_touchdown_deg: f64,
    /// Base displacement from the request to the end, in the start yaw frame.
    pub travel: [f64; 2],
    pub yaw_change: f64,
    /// Landing error: final base xy vs. the planned target base xy.
    pub landing_error: f64,
    pub min_height_after: f64,
    pub max_tilt_after_deg: f64,
    /// [`RunLog::max_dwell_violation`] (s): ≤ 0 when eq. 16 held at every sample.
    pub max_dwell_violation: f64,
    pub success: bool,
}

/// Success = touched down, base above 0.15 m and roll/pitch below 30° for the
/// `hold` seconds after the touch-down, landing point within `tol` of the target.
pub fn judge(log: &RunLog, hold: f64, tol: f64) -> JumpOutcome {
    let r = &log.records;
    let i0 = r.iter().position(|x| x.t >= log.request_time).unwrap_or(0);
    // Touch-down: the first sample after the last flight phase in the MPC plan.
    let td = r
        .iter()
        .rposition(|x| matches!(x.phase, MpcPhase::Jumping { phase: 1, .. }))
        .map(|i| (i + 1).min(r.len() - 1));
    let (landed, itd) = match td {
        Some(i) => (true, i),
        None => (false, r.len() - 1),
    };
    let t_td = r[itd].t;
    let liftoff_time = r
        .iter()
        .find(|x| matches!(x.phase, MpcPhase::Jumping { phase: 1, .. }))
        .map_or(f64::NAN, |x| x.t);
    let after: Vec<&Record> = r
        .iter()
        .filter(|x| x.t >= t_td && x.t <= t_td + hold)
        .collect();
    let min_h = after.iter().map(|x| x.q[2]).fold(f64::INFINITY, f64::min);
    let tilt = after.iter().map(|x| x.tilt_deg()).fold(0.0, f64::max);
    let end = r.last().unwrap();
    let start = &r[i0];
    let yaw0 = start.yaw();
    let (dx, dy) = (end.q[0] - start.q[0], end.q[1] - start.q[1]);
    let (s, c) = yaw0.sin_cos();
    let travel = [c * dx + s * dy, -s * dx + c * dy];
    let landing_error = log
        .targets
        .last()
        .map(|tg| (end.q[0] - tg.base[0]).hypot(end.q[1] - tg.base[1]))
        .unwrap_or(f64::NAN);
    let long_enough = end.t >= t_td + hold - 1e-9;
    let success = landed && long_enough && min_h > 0.15 && tilt < 30.0 && landing_error <= tol;
    JumpOutcome {
        landed,
        liftoff_time,
        touchdown_time: t_td,
        tilt_at_touchdown_deg: r[itd].tilt_deg(),
        travel,
        yaw_change: end.yaw() - yaw0,
        landing_error,
        min_height_after: min_h,
        max_tilt_after_deg: tilt,
        max_dwell_violation: log.max_dwell_violation(),
        success,
    }
}
