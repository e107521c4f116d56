//! One estimator tick (propagation, contact detection, four-foot correction, flat-ground prior).

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use kairos_estimation::legs::A1Legs;
use kairos_estimation::math::{M3, V3};
use kairos_estimation::synth::{CartesianLegs, SensorNoise, Synth, SynthConfig};
use kairos_estimation::{Estimator, EstimatorSettings, LowStateSample, RbdLegs};

fn samples(n: usize) -> (Synth, Vec<LowStateSample>) {
    let cfg = SynthConfig {
        noise: SensorNoise::nominal(V3::new(0.005, -0.003, 0.004), V3::new(0.05, -0.04, 0.03)),
        ..Default::default()
    };
    let mut synth = Synth::new(cfg);
    let s = (0..n).map(|_| synth.next_sample().0).collect();
    (Synth::new(cfg), s)
}

fn bench_tick(c: &mut Criterion) {
    let (synth, data) = samples(20_000);
    let tr = synth.initial();
    let mut est = Estimator::new(EstimatorSettings::default(), CartesianLegs).unwrap();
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
    let mut k = 0;
    let n = data.len();
    c.bench_function("estimation/tick/four_feet_cartesian", |b| {
        b.iter(|| {
            // Keep time increasing when the recorded samples wrap around.
            let s = LowStateSample {
                stamp: data[k % n].stamp + (k / n) as f64 * n as f64 * 1e-3,
                ..data[k % n]
            };
            k += 1;
            black_box(est.step(black_box(&s), None).q[2])
        })
    });

    // The two filter halves alone, four feet active.
    let mut ekf = est.ekf.clone();
    c.bench_function("estimation/ekf/propagate_four_feet", |b| {
        b.iter(|| {
            ekf.propagate(
                black_box(V3::new(0.1, -0.2, 0.3)),
                black_box(V3::new(0.2, 0.1, 9.8)),
                1e-3,
                [1.0; 4],
            )
        })
    });
    let mut ekf = est.ekf.clone();
    let y = ekf.predicted_foot_base(0);
    c.bench_function("estimation/ekf/correct_one_foot", |b| {
        b.iter(|| {
            let mut e = ekf.clone();
            black_box(e.correct_foot(0, black_box(y), M3::I * 2.5e-5, 16.3))
        })
    });
    c.bench_function("estimation/ekf/clone_only", |b| {
        b.iter(|| black_box(ekf.clone()))
    });
    ekf.propagate(V3::ZERO, V3::new(0.0, 0.0, 9.81), 1e-3, [1.0; 4]);

    // A1 analytic legs at the nominal stand (forces from torques, A1 Jacobians).
    let legs = A1Legs::default();
    let mut est = Estimator::new(EstimatorSettings::default(), legs).unwrap();
    let q0 = [
        0.0, 0.67, -1.3, 0.0, 0.67, -1.3, 0.0, 0.67, -1.3, 0.0, 0.67, -1.3,
    ];
    est.init(
        0.0,
        M3::I,
        V3::ZERO,
        V3::new(0.0, 0.0, 0.338),
        V3::ZERO,
        V3::ZERO,
        q0,
        [true; 4],
    );
    let mut s = LowStateSample {
        accel: [0.0, 0.0, 9.81],
        q: q0,
        tau: [
            0.0, -3.0, 7.0, 0.0, -3.0, 7.0, 0.0, -3.0, 7.0, 0.0, -3.0, 7.0,
        ],
        ..Default::default()
    };
    let mut t = 0.0;
    // Static sample: after 0.25 s the standing lock adds its two updates (the longest path).
    c.bench_function("estimation/tick/four_feet_a1", |b| {
        b.iter(|| {
            t += 1e-3;
            s.stamp = t;
            black_box(est.step(black_box(&s), None).q[2])
        })
    });
    assert!(
        est.output().standing,
        "bench should exercise the standing lock"
    );

    // The process's legs: kinematics and gravity torques from the URDF through kairos-rbd.
    let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");
    let legs = RbdLegs::from_urdf_file(urdf).unwrap();
    let mut est = Estimator::new(EstimatorSettings::default(), legs).unwrap();
    est.init(
        0.0,
        M3::I,
        V3::ZERO,
        V3::new(0.0, 0.0, 0.338),
        V3::ZERO,
        V3::ZERO,
        q0,
        [true; 4],
    );
    let mut t = 0.0;
    c.bench_function("estimation/tick/four_feet_rbd", |b| {
        b.iter(|| {
            t += 1e-3;
            s.stamp = t;
            black_box(est.step(black_box(&s), None).q[2])
        })
    });
}

criterion_group!(benches, bench_tick);
criterion_main!(benches);
