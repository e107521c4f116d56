//! A tick allocates nothing after warm-up (kairos-testing's counting allocator).

use kairos_estimation::math::V3;
use kairos_estimation::synth::{CartesianLegs, SensorNoise, Synth, SynthConfig};
use kairos_estimation::{A1Legs, Estimator, EstimatorSettings, LowStateSample};
use kairos_testing::{CountingAlloc, count_allocations};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

#[test]
fn ticks_do_not_allocate() {
    // Gait with contact switches, NaN samples and the calibration → running transition.
    let cfg = SynthConfig {
        gait: true,
        forward_speed: 0.3,
        noise: SensorNoise::nominal(V3::new(0.01, 0.0, 0.0), V3::ZERO),
        ..Default::default()
    };
    let mut synth = Synth::new(cfg);
    let samples: Vec<LowStateSample> = (0..4000)
        .map(|k| {
            let mut s = synth.next_sample().0;
            if k % 97 == 0 {
                s.gyro[1] = f64::NAN;
                s.q[4] = f64::NAN;
            }
            s
        })
        .collect();
    let mut est = Estimator::new(EstimatorSettings::default(), CartesianLegs).unwrap();
    est.step(&samples[0], None);
    let allocs = count_allocations(|| {
        for s in &samples[1..] {
            est.step(s, None);
        }
    });
    assert_eq!(allocs, 0);

    // Static stance (torques carrying 33.7 N per foot): calibration, then the standing lock;
    // at the end a few saturated samples.
    let legs = A1Legs::default();
    let q_leg = [0.0, 0.9, -1.8];
    let mut s = LowStateSample {
        accel: [0.0, 0.0, 9.81],
        ..Default::default()
    };
    for j in 0..4 {
        use kairos_estimation::LegKinematics;
        let (_, jac) = legs.foot(j, q_leg);
        let tau = legs.gravity_torque(j, q_leg, V3::new(0.0, 0.0, -9.81))
            - jac.t() * V3::new(0.0, 0.0, 33.7);
        for i in 0..3 {
            s.q[3 * j + i] = q_leg[i];
            s.tau[3 * j + i] = tau[i];
        }
    }
    let mut est = Estimator::new(EstimatorSettings::default(), legs).unwrap();
    est.step(&s, None);
    let mut standing = 0;
    let allocs = count_allocations(|| {
        for k in 1..3000 {
            let mut s = LowStateSample {
                stamp: k as f64 * 1e-3,
                ..s
            };
            if k >= 2900 && k % 20 == 0 {
                s.accel[2] = 200.0;
            }
            standing += est.step(&s, None).standing as usize;
        }
    });
    assert_eq!(allocs, 0);
    assert!(standing > 1000, "standing lock ran on {standing} ticks");
    assert!(est.output().accel_saturated > 0);
}
