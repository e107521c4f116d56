//! Estimator against the synthetic truth generator: convergence, bias estimation, dropouts,
//! consistency (NEES), contact detection in a stepping gait.

mod common;

use common::*;
use kairos_estimation::math::V3;
use kairos_estimation::so3;
use kairos_estimation::synth::{CartesianLegs, SensorNoise, Synth, SynthConfig, Truth};
use kairos_estimation::{Estimator, EstimatorSettings, EstimatorStatus, LegEvent, LowStateSample};

fn start(cfg: SynthConfig, settings: EstimatorSettings) -> (Synth, Estimator<CartesianLegs>) {
    let synth = Synth::new(cfg);
    let mut est = Estimator::new(settings, CartesianLegs).unwrap();
    let tr = synth.initial();
    est.init(
        0.0,
        tr.rot,
        tr.vel,
        tr.pos,
        V3::ZERO,
        V3::ZERO,
        synth.initial_q(),
        [true; 4],
    );
    (synth, est)
}

#[derive(Default, Debug)]
struct Stats {
    n: usize,
    vel_sq: f64,
    tilt_sq: f64,
    max_height: f64,
    max_tilt: f64,
}

impl Stats {
    fn add(&mut self, est: &Estimator<CartesianLegs>, tr: &Truth) {
        let e = body_vel_err(&est.ekf, tr);
        let (r, p) = tilt_err(est.ekf.rot, tr);
        self.n += 1;
        self.vel_sq += e.dot(e);
        self.tilt_sq += r * r + p * p;
        self.max_height = self.max_height.max((est.ekf.pos[2] - tr.pos[2]).abs());
        self.max_tilt = self.max_tilt.max(r.abs().max(p.abs()));
    }
    fn vel_rmse(&self) -> f64 {
        (self.vel_sq / self.n as f64).sqrt()
    }
    fn tilt_rms_deg(&self) -> f64 {
        (self.tilt_sq / (2 * self.n) as f64).sqrt().to_degrees()
    }
}

fn assert_finite(o: &kairos_estimation::EstimatorOutput) {
    assert!(
        o.q.iter()
            .chain(&o.v)
            .chain(&o.cov_diag)
            .all(|x| x.is_finite()),
        "non-finite output at {}",
        o.stamp
    );
}

#[test]
fn converges_from_wrong_velocity_and_tilt() {
    let cfg = SynthConfig::default();
    let mut settings = EstimatorSettings::default();
    settings.init.tilt = 0.2;
    settings.init.velocity = 0.5;
    let mut synth = Synth::new(cfg);
    let mut est = Estimator::new(settings, CartesianLegs).unwrap();
    let tr = synth.initial();
    let tilt = so3::exp(V3::new(10f64.to_radians(), -10f64.to_radians(), 0.0));
    est.init(
        0.0,
        tilt * tr.rot,
        tr.vel + V3::new(0.5, -0.3, 0.2),
        tr.pos,
        V3::ZERO,
        V3::ZERO,
        synth.initial_q(),
        [true; 4],
    );
    let mut stats = Stats::default();
    for k in 0..2000 {
        let (s, tr) = synth.next_sample();
        est.step(&s, None);
        if k >= 500 {
            stats.add(&est, &tr);
        }
    }
    assert!(stats.max_tilt.to_degrees() < 0.5, "{stats:?}");
    assert!(stats.vel_rmse() < 0.02, "{stats:?} {}", stats.vel_rmse());
    assert!(stats.max_height < 0.005, "{stats:?}");
}

#[test]
fn estimates_turn_on_biases_while_swaying() {
    let bg = V3::new(0.01, -0.008, 0.006);
    let ba = V3::new(0.08, -0.06, 0.1);
    let cfg = SynthConfig {
        noise: SensorNoise::nominal(bg, ba),
        seed: 7,
        ..Default::default()
    };
    let (mut synth, mut est) = start(cfg, EstimatorSettings::default());
    let mut stats = Stats::default();
    let mut tr = synth.initial();
    for k in 0..30_000 {
        let (s, t) = synth.next_sample();
        tr = t;
        est.step(&s, None);
        if k > 5000 {
            stats.add(&est, &tr);
        }
    }
    let eg = tr.bias_gyro - est.ekf.bias_gyro;
    let ea = tr.bias_accel - est.ekf.bias_accel;
    println!(
        "gyro bias err {eg:?}, accel bias err {ea:?}, {stats:?}, vel rmse {}",
        stats.vel_rmse()
    );
    // Roll/pitch axes of the gyro bias and all accelerometer axes are observable here: the
    // filter (default, conservative noise) must have removed most of the turn-on bias in 30 s.
    assert!(
        eg[0].abs() < 0.25 * bg[0].abs() && eg[1].abs() < 0.25 * bg[1].abs(),
        "gyro bias error {eg:?}"
    );
    assert!(
        ea.norm() < 0.25 * ba.norm(),
        "accel bias error {ea:?} (true {ba:?})"
    );
    assert!(
        stats.vel_rmse() < 0.05 && stats.tilt_rms_deg() < 0.5 && stats.max_height < 0.01,
        "{stats:?}"
    );
}

#[test]
fn static_calibration_then_running() {
    let bg = V3::new(0.01, -0.02, 0.015);
    let ba = V3::new(0.0, 0.0, 0.1);
    let cfg = SynthConfig {
        sway_pos: V3::ZERO,
        sway_rpy: V3::ZERO,
        noise: SensorNoise::nominal(bg, ba),
        ..Default::default()
    };
    let mut synth = Synth::new(cfg);
    let mut est = Estimator::new(EstimatorSettings::default(), CartesianLegs).unwrap();
    let mut tr = synth.initial();
    for k in 0..3000 {
        let (s, t) = synth.next_sample();
        tr = t;
        let out = est.step(&s, None);
        if k < 990 {
            assert_eq!(out.status, EstimatorStatus::Calibrating);
        }
    }
    assert_eq!(est.status(), EstimatorStatus::Running);
    let eg = tr.bias_gyro - est.ekf.bias_gyro;
    assert!(eg.norm() < 1.5e-3, "gyro bias after calibration {eg:?}");
    assert!((tr.bias_accel - est.ekf.bias_accel)[2].abs() < 0.02);
    assert!((est.ekf.pos[2] - tr.pos[2]).abs() < 0.005);
    let (r, p) = tilt_err(est.ekf.rot, &tr);
    assert!(r.abs().max(p.abs()).to_degrees() < 0.3);
}

#[test]
fn no_nan_under_sensor_dropouts() {
    let cfg = SynthConfig {
        gait: true,
        forward_speed: 0.3,
        noise: SensorNoise::nominal(V3::new(0.005, 0.0, -0.004), V3::new(0.05, 0.02, -0.05)),
        ..Default::default()
    };
    let (mut synth, mut est) = start(cfg, EstimatorSettings::default());
    let mut rng = kairos_estimation::synth::Rng::new(99);
    let mut stats = Stats::default();
    for k in 0..10_000 {
        let (mut s, tr) = synth.next_sample();
        let u = rng.uniform();
        if u < 0.05 {
            s.gyro[rng.next_u64() as usize % 3] = f64::NAN;
        } else if u < 0.10 {
            s.q[rng.next_u64() as usize % 12] = f64::NAN;
        } else if u < 0.12 {
            s.tau[rng.next_u64() as usize % 12] = f64::INFINITY;
        } else if u < 0.13 {
            s.stamp = f64::NAN;
        }
        // A 50 ms outage where the whole sample is garbage, and a skipped block of samples.
        if (4000..4050).contains(&k) {
            s = LowStateSample {
                stamp: s.stamp,
                gyro: [f64::NAN; 3],
                accel: [f64::NAN; 3],
                q: [f64::NAN; 12],
                dq: [f64::NAN; 12],
                tau: [f64::NAN; 12],
            };
        }
        if (6000..6020).contains(&k) {
            continue;
        }
        let out = est.step(&s, None);
        assert_finite(out);
        assert!(out.healthy);
        stats.add(&est, &tr);
    }
    let out = est.output();
    assert!(
        out.dropped_imu > 400 && out.dropped_joints > 600,
        "{} {}",
        out.dropped_imu,
        out.dropped_joints
    );
    assert!(stats.vel_rmse() < 0.1, "{stats:?} {}", stats.vel_rmse());
    assert!(stats.max_height < 0.03, "{stats:?}");
}

#[test]
fn gait_contact_detection_and_accuracy() {
    let cfg = SynthConfig {
        gait: true,
        forward_speed: 0.4,
        noise: SensorNoise::nominal(V3::new(0.005, -0.004, 0.002), V3::new(0.05, -0.03, 0.04)),
        seed: 3,
        ..Default::default()
    };
    let (mut synth, mut est) = start(cfg, EstimatorSettings::default());
    let mut stats = Stats::default();
    let mut prev = [true; 4];
    let mut true_td = [f64::NAN; 4];
    let mut latencies = Vec::new();
    let (mut agree, mut total) = (0usize, 0usize);
    let mut history: Vec<([bool; 4], f64)> = Vec::new();
    for _ in 0..10_000 {
        let (s, tr) = synth.next_sample();
        let out = *est.step(&s, None);
        for j in 0..4 {
            if tr.contact[j] && !prev[j] {
                true_td[j] = tr.t;
            }
            if let LegEvent::TouchDown { stamp } = out.leg_events[j] {
                assert!(
                    true_td[j].is_finite(),
                    "touch-down without a true one, leg {j} at {stamp}"
                );
                latencies.push(out.stamp - true_td[j]);
                true_td[j] = f64::NAN;
            }
        }
        prev = tr.contact;
        history.push((tr.contact, tr.t));
        // Contact accuracy outside ±10 ms of true transitions.
        let near = history.iter().rev().take(10).any(|h| h.0 != tr.contact);
        if !near {
            total += 4;
            agree += (0..4).filter(|&j| out.contact[j] == tr.contact[j]).count();
        }
        stats.add(&est, &tr);
    }
    latencies.sort_by(f64::total_cmp);
    let max = *latencies.last().unwrap();
    println!(
        "touch-downs {}, latency median {} max {}, contact accuracy {}, {stats:?} vel {}",
        latencies.len(),
        latencies[latencies.len() / 2],
        max,
        agree as f64 / total as f64,
        stats.vel_rmse()
    );
    assert!(latencies.len() >= 40);
    assert!(max <= 0.005, "latency {max}");
    assert!(agree as f64 / total as f64 > 0.99);
    assert!(stats.vel_rmse() < 0.05, "{}", stats.vel_rmse());
    assert!(
        stats.tilt_rms_deg() < 0.5 && stats.max_height < 0.01,
        "{stats:?}"
    );
}

fn run_with_outliers(gate: f64) -> (usize, Stats, f64) {
    let cfg = SynthConfig {
        noise: SensorNoise::nominal(V3::ZERO, V3::ZERO),
        seed: 5,
        ..Default::default()
    };
    let (mut synth, mut est) = start(
        cfg,
        EstimatorSettings {
            chi2_gate: gate,
            ..Default::default()
        },
    );
    let mut stats = Stats::default();
    let mut gated = 0;
    let mut worst = 0f64;
    for k in 0..4000 {
        let (mut s, tr) = synth.next_sample();
        // 5 ms glitch of 8 cm on leg 0; from 2 s on, leg 1 reports a foot 6 cm off for good
        // (the foot "slipped" in the kinematics' eyes).
        if (1000..1005).contains(&k) {
            s.q[0] += 0.08;
        }
        if k >= 2000 {
            s.q[3] += 0.06;
        }
        let out = est.step(&s, None);
        if out.nis.iter().any(|n| *n > gate) {
            gated += 1;
        }
        if k > 500 {
            stats.add(&est, &tr);
        }
        if (1000..1200).contains(&k) || (2000..2300).contains(&k) {
            worst = worst.max(body_vel_err(&est.ekf, &tr).norm());
        }
    }
    (gated, stats, worst)
}

#[test]
fn kinematic_outliers_are_gated_and_a_slipped_foot_is_reanchored() {
    let (gated, stats, worst) = run_with_outliers(16.3);
    let (_, _, worst_ungated) = run_with_outliers(f64::INFINITY);
    println!(
        "gated ticks {gated}, vel {}, worst after faults {worst} (without gate {worst_ungated}), {stats:?}",
        stats.vel_rmse()
    );
    assert!(gated >= 5, "outliers were not gated");
    assert!(
        gated < 200,
        "the slipped foot was never re-anchored ({gated} gated ticks)"
    );
    assert!(stats.vel_rmse() < 0.03, "{stats:?} {}", stats.vel_rmse());
    assert!(
        stats.max_height < 0.02 && stats.max_tilt.to_degrees() < 1.0,
        "{stats:?}"
    );
    // With the default (loose) foot random walk the filter absorbs much of a fault in the foot
    // state even without the gate; the gate still has to reduce the worst velocity error.
    assert!(
        worst_ungated > 1.1 * worst,
        "the gate made no difference: {worst} vs {worst_ungated}"
    );
}

#[test]
fn settings_defaults_validate_and_round_trip_through_toml() {
    let s = EstimatorSettings::default();
    s.validate().unwrap();
    let text = toml::to_string(&s).unwrap();
    let back: EstimatorSettings = toml::from_str(&text).unwrap();
    assert_eq!(back, s);
    let bad = EstimatorSettings {
        kinematic_sigma: -1.0,
        ..Default::default()
    };
    assert_eq!(
        bad.validate(),
        Err(kairos_estimation::SettingsError::BadValue(
            "kinematic_sigma"
        ))
    );
    let mut bad = EstimatorSettings::default();
    bad.contact.force_off = 30.0;
    assert!(
        matches!(bad.validate(), Err(kairos_estimation::SettingsError::BadValue(f)) if f.contains("force_off"))
    );
    assert!(toml::from_str::<EstimatorSettings>("no_such_field = 1").is_err());
    assert!(Estimator::new(bad, CartesianLegs).is_err());
}
