//! Synthetic truth generator for tests and benchmarks: a smooth base trajectory, stance feet fixed
//! in the world (optionally a stepping gait), IMU readings derived exactly from the trajectory plus
//! seeded white noise, turn-on bias and bias random walk. Legs are "Cartesian" ([`CartesianLegs`]):
//! a leg's three joint values are its foot position in the base frame (J = I).

use crate::estimator::LowStateSample;
use crate::legs::{LegKinematics, NUM_LEGS};
use crate::math::{M3, V3};
use crate::so3;

/// Legs whose joint vector is the foot position in the base frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct CartesianLegs;

impl LegKinematics for CartesianLegs {
    fn foot(&self, _leg: usize, q: [f64; 3]) -> (V3, M3) {
        (V3(q), M3::I)
    }
}

/// Small deterministic RNG (SplitMix64 + Box–Muller), so the library needs no RNG dependency.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * core::f64::consts::PI * v).cos()
    }
    pub fn normal3(&mut self, sigma: f64) -> V3 {
        V3::new(self.normal(), self.normal(), self.normal()) * sigma
    }
}

/// Per-sample sensor noise (standard deviations per sample, not densities).
#[derive(Clone, Copy, Debug)]
pub struct SensorNoise {
    pub gyro: f64,
    pub accel: f64,
    pub gyro_bias_walk: f64,
    pub accel_bias_walk: f64,
    pub gyro_bias0: V3,
    pub accel_bias0: V3,
    /// Noise on the "joint" values, i.e. on the base-frame foot positions (m).
    pub q: f64,
    pub dq: f64,
    pub tau: f64,
}

impl SensorNoise {
    pub fn none() -> Self {
        Self {
            gyro: 0.0,
            accel: 0.0,
            gyro_bias_walk: 0.0,
            accel_bias_walk: 0.0,
            gyro_bias0: V3::ZERO,
            accel_bias0: V3::ZERO,
            q: 0.0,
            dq: 0.0,
            tau: 0.0,
        }
    }
    /// Nominal noise of estimator.md §6.2 with the given turn-on biases.
    pub fn nominal(gyro_bias0: V3, accel_bias0: V3) -> Self {
        Self {
            gyro: 0.01,
            accel: 0.1,
            gyro_bias_walk: 1e-5,
            accel_bias_walk: 1e-4,
            gyro_bias0,
            accel_bias0,
            q: 0.001,
            dq: 0.1,
            tau: 0.3,
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct SynthConfig {
    pub dt: f64,
    pub seed: u64,
    /// Sway amplitudes of position (m) and roll/pitch/yaw (rad); frequencies fixed below.
    pub sway_pos: V3,
    pub sway_rpy: V3,
    /// Forward speed (m/s); needs `gait` to keep the feet reachable.
    pub forward_speed: f64,
    /// Stepping gait: each leg swings for `swing_time` once per `gait_period`.
    pub gait: bool,
    pub gait_period: f64,
    pub swing_time: f64,
    pub step_height: f64,
    pub mass: f64,
    pub noise: SensorNoise,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            dt: 1e-3,
            seed: 1,
            sway_pos: V3::new(0.03, 0.02, 0.02),
            sway_rpy: V3::new(0.08, 0.08, 0.15),
            forward_speed: 0.0,
            gait: false,
            gait_period: 0.8,
            swing_time: 0.2,
            step_height: 0.06,
            mass: 13.7,
            noise: SensorNoise::none(),
        }
    }
}

/// Ground truth at a sample.
#[derive(Clone, Copy, Debug)]
pub struct Truth {
    pub t: f64,
    pub rot: M3,
    pub vel: V3,
    pub pos: V3,
    pub omega: V3,
    pub feet: [V3; NUM_LEGS],
    pub contact: [bool; NUM_LEGS],
    pub bias_gyro: V3,
    pub bias_accel: V3,
}

/// Nominal stand: foot-sphere centres in the base frame.
pub const NOMINAL_FEET: [V3; NUM_LEGS] = [
    V3::new(0.18, 0.13, -0.30),
    V3::new(0.18, -0.13, -0.30),
    V3::new(-0.18, 0.13, -0.30),
    V3::new(-0.18, -0.13, -0.30),
];

/// Foot-sphere radius; feet rest at z = radius on the z = 0 ground.
pub const FOOT_RADIUS: f64 = 0.02;

pub struct Synth {
    pub cfg: SynthConfig,
    rng: Rng,
    k: u64,
    bg: V3,
    ba: V3,
    p0: V3,
    /// Anchor of each foot for the current/next stance.
    anchor: [V3; NUM_LEGS],
    prev_y: [V3; NUM_LEGS],
}

const W_POS: [f64; 3] = [2.1, 2.9, 3.7];
const W_RPY: [f64; 3] = [3.3, 2.5, 1.3];

impl Synth {
    pub fn new(cfg: SynthConfig) -> Self {
        let p0 = V3::new(0.0, 0.0, 0.30 + FOOT_RADIUS);
        let anchor = NOMINAL_FEET.map(|y| p0 + y);
        Self {
            rng: Rng::new(cfg.seed),
            k: 0,
            bg: cfg.noise.gyro_bias0,
            ba: cfg.noise.accel_bias0,
            p0,
            anchor,
            prev_y: NOMINAL_FEET,
            cfg,
        }
    }

    /// Base pose, velocity, acceleration, body rate at time t (analytic).
    pub fn base(&self, t: f64) -> (M3, V3, V3, V3, V3) {
        let c = &self.cfg;
        let mut p = self.p0 + V3::new(c.forward_speed * t, 0.0, 0.0);
        let mut v = V3::new(c.forward_speed, 0.0, 0.0);
        let mut a = V3::ZERO;
        let (mut e, mut de) = (V3::ZERO, V3::ZERO);
        for i in 0..3 {
            let (s, co) = (W_POS[i] * t).sin_cos();
            // Start at rest relative to the mean motion: sin(wt)·(1 − cos(wt)) style ramps are
            // not needed, the filter is initialised with the true initial velocity.
            p[i] += c.sway_pos[i] * s;
            v[i] += c.sway_pos[i] * W_POS[i] * co;
            a[i] -= c.sway_pos[i] * W_POS[i] * W_POS[i] * s;
            let (s2, c2) = (W_RPY[i] * t).sin_cos();
            e[i] = c.sway_rpy[i] * s2;
            de[i] = c.sway_rpy[i] * W_RPY[i] * c2;
        }
        let rot = so3::from_rpy(e);
        let (sr, cr) = e[0].sin_cos();
        let (sp, cp) = e[1].sin_cos();
        let omega = V3::new(
            de[0] - sp * de[2],
            cr * de[1] + sr * cp * de[2],
            -sr * de[1] + cr * cp * de[2],
        );
        (rot, v, p, a, omega)
    }

    /// Swing phase s ∈ [0, 1) of leg j at time t, or None in stance.
    fn swing_phase(&self, j: usize, t: f64) -> Option<f64> {
        let c = &self.cfg;
        if !c.gait {
            return None;
        }
        // Diagonal pairs swing in turn: FL+RR, then FR+RL.
        let offset = if j == 0 || j == 3 {
            0.0
        } else {
            0.5 * c.gait_period
        };
        let ph = (t - offset).rem_euclid(c.gait_period);
        if t < offset + 0.25 * c.gait_period || ph >= c.swing_time {
            return None;
        }
        Some(ph / c.swing_time)
    }

    /// World foot position and contact flag of leg j at time t (advances the anchor at the end
    /// of a swing).
    fn foot(&mut self, j: usize, t: f64) -> (V3, bool) {
        let c = self.cfg;
        let Some(s) = self.swing_phase(j, t) else {
            return (self.anchor[j], true);
        };
        let step = V3::new(c.forward_speed * c.gait_period, 0.0, 0.0);
        let from = self.anchor[j];
        let tau = 2.0 * core::f64::consts::PI;
        let blend = s - (tau * s).sin() / tau;
        let lift = c.step_height * (core::f64::consts::PI * s).sin().powi(2);
        let pos = from + step * blend + V3::new(0.0, 0.0, lift);
        if self.swing_phase(j, t + c.dt).is_none() {
            self.anchor[j] = from + step;
        }
        (pos, false)
    }

    /// Next sample and its truth; the IMU is sampled at the middle of the sample interval.
    pub fn next_sample(&mut self) -> (LowStateSample, Truth) {
        let c = self.cfg;
        self.k += 1;
        let t = self.k as f64 * c.dt;
        let n = c.noise;
        self.bg += self.rng.normal3(n.gyro_bias_walk);
        self.ba += self.rng.normal3(n.accel_bias_walk);
        let (rm, _, _, am, wm) = self.base(t - 0.5 * c.dt);
        let g = V3::new(0.0, 0.0, -9.81);
        let gyro = wm + self.bg + self.rng.normal3(n.gyro);
        let accel = rm.t() * (am - g) + self.ba + self.rng.normal3(n.accel);
        let (rot, vel, pos, _, omega) = self.base(t);
        let mut s = LowStateSample {
            stamp: t,
            gyro: gyro.0,
            accel: accel.0,
            ..Default::default()
        };
        let mut truth = Truth {
            t,
            rot,
            vel,
            pos,
            omega,
            feet: [V3::ZERO; NUM_LEGS],
            contact: [true; NUM_LEGS],
            bias_gyro: self.bg,
            bias_accel: self.ba,
        };
        let n_stance = (0..NUM_LEGS)
            .filter(|&j| self.swing_phase(j, t).is_none())
            .count()
            .max(1);
        for j in 0..NUM_LEGS {
            let (d, contact) = self.foot(j, t);
            truth.feet[j] = d;
            truth.contact[j] = contact;
            let y = rot.t() * (d - pos);
            let yq = y + self.rng.normal3(n.q);
            let dy = (y - self.prev_y[j]) * (1.0 / c.dt) + self.rng.normal3(n.dq);
            self.prev_y[j] = y;
            // τ = −Jᵀ f_base with J = I; stance legs share the weight.
            let f = if contact {
                V3::new(0.0, 0.0, c.mass * 9.81 / n_stance as f64)
            } else {
                V3::ZERO
            };
            let tau = -(rot.t() * f) + self.rng.normal3(n.tau);
            for k in 0..3 {
                s.q[3 * j + k] = yq[k];
                s.dq[3 * j + k] = dy[k];
                s.tau[3 * j + k] = tau[k];
            }
        }
        (s, truth)
    }

    /// Truth at t = 0 (for initialising the filter).
    pub fn initial(&self) -> Truth {
        let (rot, vel, pos, _, omega) = self.base(0.0);
        Truth {
            t: 0.0,
            rot,
            vel,
            pos,
            omega,
            feet: self.anchor,
            contact: [true; NUM_LEGS],
            bias_gyro: self.bg,
            bias_accel: self.ba,
        }
    }

    /// Joint vector (base-frame feet) at t = 0, noise-free.
    pub fn initial_q(&self) -> [f64; 12] {
        let tr = self.initial();
        let mut q = [0.0; 12];
        for j in 0..NUM_LEGS {
            let y = tr.rot.t() * (tr.feet[j] - tr.pos);
            q[3 * j..3 * j + 3].copy_from_slice(&y.0);
        }
        q
    }
}
