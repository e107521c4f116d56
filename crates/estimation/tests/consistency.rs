//! Filter consistency: Monte-Carlo NEES with the filter's noise matched to the simulated sensors.

mod common;

use common::*;
use kairos_estimation::ekf::DIM;
use kairos_estimation::math::V3;
use kairos_estimation::synth::{CartesianLegs, Rng, SensorNoise, Synth, SynthConfig};
use kairos_estimation::{Estimator, EstimatorSettings};

fn matched_settings(dt: f64, noise: &SensorNoise) -> EstimatorSettings {
    let mut s = EstimatorSettings {
        dt,
        ..Default::default()
    };
    // Per-sample σ ↔ density: white σ_s·√dt, random walk σ_w/√dt.
    s.imu.gyro = noise.gyro * dt.sqrt();
    s.imu.accel = noise.accel * dt.sqrt();
    s.imu.gyro_bias = noise.gyro_bias_walk / dt.sqrt();
    s.imu.accel_bias = noise.accel_bias_walk / dt.sqrt();
    s.foot_noise = 1e-5;
    s.kinematic_sigma = 1e-6;
    s.joint_sigma = noise.q;
    s.impact_alpha = 0.0;
    s.flat_ground.enabled = false;
    s
}

#[test]
fn monte_carlo_nees_inside_95_percent_band() {
    let runs = 10;
    let steps = 10_000;
    let every = 20;
    let mut sum = vec![0.0; steps / every];
    for run in 0..runs {
        let mut rng = Rng::new(1000 + run);
        let settings = EstimatorSettings::default();
        let i = &settings.init;
        let bg = rng.normal3(i.gyro_bias);
        let ba = rng.normal3(i.accel_bias);
        let noise = SensorNoise {
            tau: 0.1,
            ..SensorNoise::nominal(bg, ba)
        };
        let cfg = SynthConfig {
            noise,
            seed: 77 + run,
            ..Default::default()
        };
        let settings = matched_settings(cfg.dt, &noise);
        let mut synth = Synth::new(cfg);
        let mut est = Estimator::new(settings.clone(), CartesianLegs).unwrap();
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
        // Initial error drawn from the prior; the feet move with the position (their prior).
        let s = &settings.init;
        let mut d = [0.0; DIM];
        let sig = [
            s.tilt, s.tilt, s.yaw, s.velocity, s.velocity, s.velocity, s.position, s.position,
            s.position,
        ];
        for k in 0..9 {
            d[k] = -sig[k] * rng.normal();
        }
        for j in 0..4 {
            for k in 0..3 {
                d[9 + 3 * j + k] = d[6 + k];
            }
        }
        est.ekf.retract(&d);
        for k in 0..steps {
            let (smp, tr) = synth.next_sample();
            est.step(&smp, None);
            if k % every == 0 {
                let e = error15(&est.ekf, &tr);
                sum[k / every] += nees(&est.ekf, &e, &IDX15);
            }
        }
    }
    let (lo, hi) = (
        chi2_quantile(15.0 * runs as f64, -1.96) / runs as f64,
        chi2_quantile(15.0 * runs as f64, 1.96) / runs as f64,
    );
    let avg: Vec<f64> = sum.iter().map(|s| s / runs as f64).collect();
    let inside = avg.iter().filter(|&&a| a >= lo && a <= hi).count() as f64 / avg.len() as f64;
    let mean = avg.iter().sum::<f64>() / avg.len() as f64;
    println!(
        "NEES band [{lo:.2}, {hi:.2}], mean {mean:.2}, inside {:.1} %",
        inside * 100.0
    );
    assert!(
        inside >= 0.9,
        "only {:.1} % of samples inside the band (mean NEES {mean:.2})",
        inside * 100.0
    );
}

/// One long walk (120 s, stepping gait at 0.3 m/s, contacts switching all the time): the
/// time-averaged NEES stays near its dimension and does not grow (no slow divergence).
#[test]
fn long_walk_nees_stays_bounded() {
    let mut rng = Rng::new(4242);
    let bg = rng.normal3(0.005);
    let ba = rng.normal3(0.05);
    let noise = SensorNoise {
        tau: 0.1,
        ..SensorNoise::nominal(bg, ba)
    };
    let cfg = SynthConfig {
        noise,
        seed: 99,
        gait: true,
        forward_speed: 0.3,
        ..Default::default()
    };
    let settings = matched_settings(cfg.dt, &noise);
    let mut synth = Synth::new(cfg);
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
    let seconds = 120;
    let mut per_second = vec![0.0; seconds];
    let every = 10;
    for k in 0..seconds * 1000 {
        let (smp, tr) = synth.next_sample();
        let out = est.step(&smp, None);
        assert!(out.healthy && out.q.iter().all(|x| x.is_finite()));
        if k % every == 0 {
            let e = error15(&est.ekf, &tr);
            per_second[k / 1000] += nees(&est.ekf, &e, &IDX15) * every as f64 / 1000.0;
        }
    }
    let mean =
        |r: std::ops::Range<usize>| per_second[r.clone()].iter().sum::<f64>() / r.len() as f64;
    let (all, first, last) = (mean(5..seconds), mean(5..35), mean(seconds - 30..seconds));
    let worst = per_second[5..].iter().cloned().fold(0f64, f64::max);
    println!(
        "long walk NEES (15 dims): mean {all:.2}, 5–35 s {first:.2}, last 30 s {last:.2}, worst 1-s mean {worst:.2}"
    );
    assert!((10.0..=22.0).contains(&all), "mean NEES {all}");
    assert!(
        last < 2.0 * first.max(15.0),
        "NEES grows: {first} -> {last}"
    );
    assert!(worst < 40.0, "worst 1-s NEES {worst}");
}
