//! The per-sample estimator: static calibration, IMU propagation, torque-based contact
//! detection, leg-kinematics corrections and the outputs in the model's conventions.

use crate::contact::{ContactDetector, LegEvent, RobotEvents};
use crate::ekf::{self, InEkf, InitSigma, ProcessNoise, UpdateStatus};
use crate::legs::{LegKinematics, NUM_LEGS};
use crate::math::{M3, V3};
use crate::settings::{EstimatorSettings, SettingsError};
use crate::so3;

/// One low-level sample (A1 LowState subset). Angles in rad, torques in N·m, stamp in s.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LowStateSample {
    pub stamp: f64,
    /// Body-frame angular rate (rad/s).
    pub gyro: [f64; 3],
    /// Body-frame specific force (m/s²; +9.81 on z when level and still).
    pub accel: [f64; 3],
    pub q: [f64; 12],
    pub dq: [f64; 12],
    pub tau: [f64; 12],
}

/// Planned-schedule hint for contact gating: whether each leg may touch down now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScheduleHint {
    pub may_land: [bool; NUM_LEGS],
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum EstimatorStatus {
    /// Collecting the static calibration; q and v are not valid yet.
    #[default]
    Calibrating,
    Running,
}

/// Estimate in the model's conventions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorOutput {
    pub stamp: f64,
    pub status: EstimatorStatus,
    /// [p (world), quaternion x y z w, 12 joints].
    pub q: [f64; 19],
    /// [base linear velocity (base frame), base angular velocity (base frame), 12 joints].
    pub v: [f64; 18],
    pub contact: [bool; NUM_LEGS],
    pub contact_probability: [f64; NUM_LEGS],
    /// Estimated ground reaction force at each foot, world frame (N).
    pub foot_force_world: [[f64; 3]; NUM_LEGS],
    pub leg_events: [LegEvent; NUM_LEGS],
    pub robot_events: RobotEvents,
    /// Variances of the error state (R, v, p world-frame; gyro and accel biases).
    pub cov_diag: [f64; 15],
    /// Last kinematic NIS per leg (NaN when not corrected this tick).
    pub nis: [f64; NUM_LEGS],
    pub bias_gyro: [f64; 3],
    pub bias_accel: [f64; 3],
    /// Samples whose IMU or joint data were replaced by the last valid ones.
    pub dropped_imu: u64,
    pub dropped_joints: u64,
    /// False when the state went non-finite and the filter restarted.
    pub healthy: bool,
    /// The standing-still lock (zero velocity and rate) was applied this tick.
    pub standing: bool,
    /// Samples whose accelerometer reading was saturated (variance inflated).
    pub accel_saturated: u64,
}

impl Default for EstimatorOutput {
    fn default() -> Self {
        let mut q = [0.0; 19];
        q[6] = 1.0;
        Self {
            stamp: 0.0,
            status: EstimatorStatus::Calibrating,
            q,
            v: [0.0; 18],
            contact: [false; NUM_LEGS],
            contact_probability: [0.0; NUM_LEGS],
            foot_force_world: [[0.0; 3]; NUM_LEGS],
            leg_events: [LegEvent::None; NUM_LEGS],
            robot_events: RobotEvents::default(),
            cov_diag: [0.0; 15],
            nis: [f64::NAN; NUM_LEGS],
            bias_gyro: [0.0; 3],
            bias_accel: [0.0; 3],
            dropped_imu: 0,
            dropped_joints: 0,
            healthy: true,
            standing: false,
            accel_saturated: 0,
        }
    }
}

/// First-order low-pass coefficient for cut-off `hz` at period `dt` (0 Hz → pass-through).
fn lpf_alpha(hz: f64, dt: f64) -> f64 {
    if hz <= 0.0 {
        return 0.0;
    }
    let tau = 1.0 / (2.0 * core::f64::consts::PI * hz);
    tau / (tau + dt)
}

#[derive(Clone, Copy, Debug, Default)]
struct Calibration {
    n: usize,
    start: f64,
    gyro: V3,
    accel: V3,
    q: [f64; 12],
}

#[derive(Clone, Debug)]
pub struct Estimator<L: LegKinematics> {
    settings: EstimatorSettings,
    legs: L,
    pub ekf: InEkf,
    pub detector: ContactDetector,
    status: EstimatorStatus,
    calib: Calibration,
    last_stamp: Option<f64>,
    gyro: V3,
    accel: V3,
    imu_seen: bool,
    q: [f64; 12],
    dq: [f64; 12],
    tau_f: [f64; 12],
    dq_f: [f64; 12],
    accel_f: V3,
    fn_slow: [f64; NUM_LEGS],
    leg_seen: [bool; NUM_LEGS],
    gated_since: [Option<f64>; NUM_LEGS],
    /// Slow filters of q̇, ω̃ − b̂_g and f̃ − b̂_a for the standing-still detection.
    still_dq: [f64; 12],
    still_w: V3,
    still_f: V3,
    still_init: bool,
    still_since: Option<f64>,
    a_still: f64,
    a_tau: f64,
    a_dq: f64,
    a_acc: f64,
    a_slow: f64,
    out: EstimatorOutput,
}

impl<L: LegKinematics> Estimator<L> {
    pub fn new(settings: EstimatorSettings, legs: L) -> Result<Self, SettingsError> {
        settings.validate()?;
        let noise = ProcessNoise {
            gyro: settings.imu.gyro,
            accel: settings.imu.accel,
            gyro_bias: settings.imu.gyro_bias,
            accel_bias: settings.imu.accel_bias,
            foot: settings.foot_noise,
        };
        let mut ekf = InEkf::new(noise, settings.gravity);
        ekf.estimate_accel_bias = settings.estimate_accel_bias;
        let dt = settings.dt;
        Ok(Self {
            a_tau: lpf_alpha(settings.torque_lpf_hz, dt),
            a_dq: lpf_alpha(settings.dq_lpf_hz, dt),
            a_acc: lpf_alpha(settings.accel_lpf_hz, dt),
            a_slow: lpf_alpha(10.0, dt),
            a_still: lpf_alpha(settings.standing.detect_lpf_hz, dt),
            still_dq: [0.0; 12],
            still_w: V3::ZERO,
            still_f: V3::ZERO,
            still_init: false,
            still_since: None,
            detector: ContactDetector::new(settings.contact.clone()),
            settings,
            legs,
            ekf,
            status: EstimatorStatus::Calibrating,
            calib: Calibration::default(),
            last_stamp: None,
            gyro: V3::ZERO,
            accel: V3::ZERO,
            imu_seen: false,
            q: [0.0; 12],
            dq: [0.0; 12],
            tau_f: [0.0; 12],
            dq_f: [0.0; 12],
            accel_f: V3::ZERO,
            fn_slow: [0.0; NUM_LEGS],
            leg_seen: [false; NUM_LEGS],
            gated_since: [None; NUM_LEGS],
            out: EstimatorOutput::default(),
        })
    }

    pub fn settings(&self) -> &EstimatorSettings {
        &self.settings
    }

    pub fn status(&self) -> EstimatorStatus {
        self.status
    }

    pub fn output(&self) -> &EstimatorOutput {
        &self.out
    }

    /// Start the filter from a known state (skips calibration). Legs with `contact` are
    /// anchored at their kinematic positions for joint angles `q`.
    pub fn init(
        &mut self,
        stamp: f64,
        rot: M3,
        vel: V3,
        pos: V3,
        bias_gyro: V3,
        bias_accel: V3,
        q: [f64; 12],
        contact: [bool; NUM_LEGS],
    ) {
        let s = &self.settings.init;
        let sig = InitSigma {
            rot: [s.tilt, s.tilt, s.yaw],
            vel: s.velocity,
            pos: s.position,
            gyro_bias: s.gyro_bias,
            accel_bias: s.accel_bias,
        };
        self.ekf.init(rot, vel, pos, bias_gyro, bias_accel, sig);
        for j in 0..NUM_LEGS {
            if contact[j] {
                let (y, jac) = self.legs.foot(j, leg_q(&q, j));
                let cov = self.kin_cov(jac, self.settings.kinematic_sigma.powi(2));
                self.ekf.augment(j, y, cov);
            }
        }
        self.detector.reset(contact, stamp);
        self.q = q;
        self.leg_seen = [true; NUM_LEGS];
        self.gated_since = [None; NUM_LEGS];
        self.still_init = false;
        self.still_since = None;
        self.accel_f = -(rot.t() * self.ekf.gravity);
        self.status = EstimatorStatus::Running;
        self.out.healthy = true;
    }

    fn kin_cov(&self, jac: M3, extra_var: f64) -> M3 {
        M3::I * extra_var + jac * jac.t() * self.settings.joint_sigma.powi(2)
    }

    /// Process one sample; never panics on bad data (non-finite fields are replaced by the
    /// last valid values).
    pub fn step(&mut self, s: &LowStateSample, hint: Option<&ScheduleHint>) -> &EstimatorOutput {
        let nominal = self.settings.dt;
        let stamp = if s.stamp.is_finite() {
            s.stamp
        } else {
            self.last_stamp.map_or(0.0, |t| t + nominal)
        };
        let dt = match self.last_stamp {
            None => nominal,
            Some(t0) => (stamp - t0).clamp(0.0, nominal * self.settings.max_dt_factor),
        };
        self.last_stamp = Some(stamp.max(self.last_stamp.unwrap_or(f64::NEG_INFINITY)));

        let gyro = V3(s.gyro);
        let accel = V3(s.accel);
        let imu_ok = gyro.is_finite() && accel.is_finite();
        if imu_ok {
            self.gyro = gyro;
            self.accel = accel;
            self.imu_seen = true;
        } else {
            self.out.dropped_imu += 1;
        }
        let mut leg_ok = [false; NUM_LEGS];
        for (j, ok) in leg_ok.iter_mut().enumerate() {
            let r = 3 * j..3 * j + 3;
            *ok = s.q[r.clone()]
                .iter()
                .chain(&s.dq[r.clone()])
                .chain(&s.tau[r.clone()])
                .all(|x| x.is_finite());
            if *ok {
                self.q[r.clone()].copy_from_slice(&s.q[r.clone()]);
                self.dq[r.clone()].copy_from_slice(&s.dq[r.clone()]);
                for i in r {
                    let a = if self.leg_seen[j] { self.a_tau } else { 0.0 };
                    self.tau_f[i] = a * self.tau_f[i] + (1.0 - a) * s.tau[i];
                    let b = if self.leg_seen[j] { self.a_dq } else { 0.0 };
                    self.dq_f[i] = b * self.dq_f[i] + (1.0 - b) * s.dq[i];
                }
                self.leg_seen[j] = true;
            }
        }
        if leg_ok.iter().any(|o| !o) {
            self.out.dropped_joints += 1;
        }
        self.out.stamp = stamp;
        self.out.leg_events = [LegEvent::None; NUM_LEGS];
        self.out.robot_events = RobotEvents::default();
        self.out.nis = [f64::NAN; NUM_LEGS];

        match self.status {
            EstimatorStatus::Calibrating => self.calibrate(stamp, imu_ok, leg_ok),
            EstimatorStatus::Running => {
                if self.imu_seen {
                    self.run(stamp, dt, leg_ok, hint);
                }
            }
        }
        if self.status == EstimatorStatus::Running && !self.ekf.is_healthy() {
            // Restart from a fresh calibration rather than publish garbage.
            self.status = EstimatorStatus::Calibrating;
            self.calib = Calibration::default();
            self.out.healthy = false;
        }
        self.write_output();
        &self.out
    }

    fn calibrate(&mut self, stamp: f64, imu_ok: bool, leg_ok: [bool; NUM_LEGS]) {
        if !(imu_ok && leg_ok.iter().all(|&o| o)) {
            return;
        }
        let c = &mut self.calib;
        if c.n == 0 {
            c.start = stamp;
        }
        c.n += 1;
        c.gyro += self.gyro;
        c.accel += self.accel;
        for (a, q) in c.q.iter_mut().zip(&self.q) {
            *a += q;
        }
        if stamp - c.start + self.settings.dt < self.settings.init.calibration_time {
            return;
        }
        let n = c.n as f64;
        let gyro = c.gyro * (1.0 / n);
        let f = c.accel * (1.0 / n);
        let q = c.q.map(|x| x / n);
        let u = f * (1.0 / f.norm());
        let roll = u[1].atan2(u[2]);
        let pitch = (-u[0]).atan2(u[1].hypot(u[2]));
        let rot = so3::from_rpy(V3::new(roll, pitch, 0.0));
        // Only the accelerometer bias along gravity separates from tilt when static.
        let ba = u * (f.norm() - self.settings.gravity);
        let mut h = 0.0;
        for j in 0..NUM_LEGS {
            h -= (rot * self.legs.foot(j, leg_q(&q, j)).0)[2];
        }
        let z = h / NUM_LEGS as f64 + self.settings.foot_radius + self.settings.flat_ground.height;
        self.init(
            stamp,
            rot,
            V3::ZERO,
            V3::new(0.0, 0.0, z),
            gyro,
            ba,
            q,
            [true; NUM_LEGS],
        );
    }

    fn run(&mut self, stamp: f64, dt: f64, leg_ok: [bool; NUM_LEGS], hint: Option<&ScheduleHint>) {
        let st = &self.settings;
        let contact = self.detector.contact();
        let mut scale = [1.0; NUM_LEGS];
        for j in 0..NUM_LEGS {
            if contact[j] && stamp - self.detector.since(j) < st.stance_ramp_time {
                scale[j] = st.stance_ramp_scale;
            }
        }
        let sat = &st.saturation;
        let saturated = sat.accel_range > 0.0
            && self
                .accel
                .0
                .iter()
                .any(|a| a.abs() >= sat.fraction * sat.accel_range);
        if saturated {
            self.out.accel_saturated += 1;
        }
        if dt > 0.0 {
            let extra = if saturated {
                sat.sigma * sat.sigma
            } else {
                0.0
            };
            self.ekf
                .propagate_inflated(self.gyro, self.accel, dt, scale, extra);
        }
        let acc = self.accel - self.ekf.bias_accel;
        self.accel_f = self.accel_f * self.a_acc + acc * (1.0 - self.a_acc);
        let g_base = -self.accel_f;

        // Contact forces from joint torques: f = −J⁻ᵀ(τ − τ_g), rotated to the world.
        let mut force_n = [None; NUM_LEGS];
        let mut kin = [(V3::ZERO, M3::I); NUM_LEGS];
        let mut rate = [0.0; NUM_LEGS];
        for j in 0..NUM_LEGS {
            let ql = leg_q(&self.q, j);
            kin[j] = self.legs.foot(j, ql);
            if !leg_ok[j] {
                continue;
            }
            let tau = V3::from_slice(&self.tau_f[3 * j..3 * j + 3])
                - self.legs.gravity_torque(j, ql, g_base);
            if let Some(jti) = kin[j].1.t().inverse(1e-9) {
                let fw = self.ekf.rot * -(jti * tau);
                self.out.foot_force_world[j] = fw.0;
                force_n[j] = Some(fw[2]);
                let prev = self.fn_slow[j];
                self.fn_slow[j] = self.a_slow * prev + (1.0 - self.a_slow) * fw[2];
                rate[j] = if dt > 0.0 {
                    (self.fn_slow[j] - prev) / dt
                } else {
                    0.0
                };
                self.out.contact_probability[j] = st.contact.probability(self.fn_slow[j]);
            }
        }
        let vertical_sf = (self.ekf.rot * acc)[2];
        let may_land = hint.map_or([true; NUM_LEGS], |h| h.may_land);
        let (events, robot) = self.detector.update(stamp, force_n, may_land, vertical_sf);
        self.out.leg_events = events;
        self.out.robot_events = robot;
        let contact = self.detector.contact();

        // Correct with feet that stay in contact, then remove lifted feet, then add new ones.
        let sig2 = st.kinematic_sigma.powi(2);
        for j in 0..NUM_LEGS {
            if !(contact[j] && self.ekf.active[j] && leg_ok[j]) {
                continue;
            }
            let since = stamp - self.detector.since(j);
            let mut var = sig2 + (st.impact_alpha * rate[j] * rate[j]).min(st.impact_cap.powi(2));
            if since < st.touchdown_time {
                var += st.touchdown_sigma.powi(2);
            }
            let cov = self.kin_cov(kin[j].1, var);
            match self.ekf.correct_foot(j, kin[j].0, cov, st.chi2_gate) {
                UpdateStatus::Applied { nis } => {
                    self.out.nis[j] = nis;
                    self.gated_since[j] = None;
                }
                UpdateStatus::Gated { nis } => {
                    self.out.nis[j] = nis;
                    let t0 = *self.gated_since[j].get_or_insert(stamp);
                    if stamp - t0 >= st.reinit_time {
                        // The foot slipped: re-anchor it where the legs say it is.
                        let cov = self.kin_cov(kin[j].1, sig2 + st.touchdown_sigma.powi(2));
                        self.ekf.augment(j, kin[j].0, cov);
                        self.gated_since[j] = None;
                    }
                }
                UpdateStatus::Inactive | UpdateStatus::Numerical => {}
            }
        }
        for j in 0..NUM_LEGS {
            if !contact[j] && self.ekf.active[j] {
                self.ekf.marginalize(j);
                self.gated_since[j] = None;
            }
        }
        for j in 0..NUM_LEGS {
            if contact[j] && !self.ekf.active[j] && leg_ok[j] {
                let cov = self.kin_cov(kin[j].1, sig2 + st.touchdown_sigma.powi(2));
                self.ekf.augment(j, kin[j].0, cov);
            }
        }
        if st.flat_ground.enabled {
            let h = st.flat_ground.height + st.foot_radius;
            for j in 0..NUM_LEGS {
                let steady = stamp - self.detector.since(j) >= st.touchdown_time;
                if contact[j] && self.ekf.active[j] && steady && self.gated_since[j].is_none() {
                    self.ekf
                        .correct_foot_height(j, h, st.flat_ground.sigma, st.chi2_gate);
                }
            }
        }
        self.standing_lock(stamp, leg_ok);
    }

    /// Standing-still detection and lock (zero velocity, zero rate) after the leg updates.
    fn standing_lock(&mut self, stamp: f64, leg_ok: [bool; NUM_LEGS]) {
        let sl = &self.settings.standing;
        self.out.standing = false;
        if !sl.enabled {
            return;
        }
        // Filter the signals first, then take magnitudes (the mean of |noise| is not small).
        let a = if self.still_init { self.a_still } else { 0.0 };
        self.still_init = true;
        for (f, x) in self.still_dq.iter_mut().zip(&self.dq) {
            *f = a * *f + (1.0 - a) * x;
        }
        self.still_w = self.still_w * a + (self.gyro - self.ekf.bias_gyro) * (1.0 - a);
        self.still_f = self.still_f * a + (self.accel - self.ekf.bias_accel) * (1.0 - a);
        // RMS over the joints: robust to one noisy encoder, still large when any leg moves.
        let dq_rms = (self.still_dq.iter().map(|x| x * x).sum::<f64>() / 12.0).sqrt();
        let rate = self.still_w.norm();
        let acc = (self.still_f.norm() - self.settings.gravity).abs();
        let four = self.detector.contact().iter().all(|&c| c) && leg_ok.iter().all(|&o| o);
        let still = four && dq_rms < sl.joint_speed_rms && rate < sl.rate_max && acc < sl.accel_tol;
        if !still {
            self.still_since = None;
            return;
        }
        let t0 = *self.still_since.get_or_insert(stamp);
        if stamp - t0 < sl.hold_time {
            return;
        }
        let gate = self.settings.chi2_gate;
        let (sv, sr) = (sl.velocity_sigma, sl.rate_sigma);
        self.ekf.correct_zero_velocity(sv, gate);
        self.ekf.correct_zero_rate(self.gyro, sr, gate);
        self.out.standing = true;
    }

    fn write_output(&mut self) {
        let o = &mut self.out;
        o.status = self.status;
        o.q[7..].copy_from_slice(&self.q);
        o.v[6..].copy_from_slice(&self.dq_f);
        if self.status != EstimatorStatus::Running {
            return;
        }
        let e = &self.ekf;
        o.q[..3].copy_from_slice(&e.pos.0);
        o.q[3..7].copy_from_slice(&so3::to_quat_xyzw(e.rot));
        o.v[..3].copy_from_slice(&(e.rot.t() * e.vel).0);
        o.v[3..6].copy_from_slice(&(self.gyro - e.bias_gyro).0);
        o.contact = self.detector.contact();
        for k in 0..9 {
            o.cov_diag[k] = e.cov[k][k];
        }
        for k in 0..6 {
            o.cov_diag[9 + k] = e.cov[ekf::IBG + k][ekf::IBG + k];
        }
        o.bias_gyro = e.bias_gyro.0;
        o.bias_accel = e.bias_accel.0;
    }
}

fn leg_q(q: &[f64; 12], j: usize) -> [f64; 3] {
    [q[3 * j], q[3 * j + 1], q[3 * j + 2]]
}
