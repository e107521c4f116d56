//! Foot-force estimate from joint torques with the A1 legs: the normal is taken in the world,
//! so a pitched trunk does not bias it.

use kairos_estimation::math::V3;
use kairos_estimation::so3;
use kairos_estimation::{A1Legs, Estimator, EstimatorSettings, LegKinematics, LowStateSample};

#[test]
fn pitched_trunk_does_not_bias_the_normal_force() {
    let legs = A1Legs::default();
    let q = [
        0.05, 0.8, -1.6, -0.05, 0.8, -1.6, 0.05, 0.9, -1.7, -0.05, 0.9, -1.7,
    ];
    for pitch_deg in [0.0f64, 15.0, -15.0] {
        let rot = so3::from_rpy(V3::new(0.05, pitch_deg.to_radians(), 0.3));
        let accel = rot.t() * V3::new(0.0, 0.0, 9.81);
        // Ground reaction per leg in the world, and the torques that balance it and the legs.
        let grf = [
            V3::new(2.0, -1.0, 30.0),
            V3::new(-1.0, 1.0, 35.0),
            V3::new(0.0, 0.0, 40.0),
            V3::new(1.0, 2.0, 25.0),
        ];
        let mut tau = [0.0; 12];
        for j in 0..4 {
            let ql = [q[3 * j], q[3 * j + 1], q[3 * j + 2]];
            let (_, jac) = legs.foot(j, ql);
            let t = legs.gravity_torque(j, ql, -accel) - jac.t() * (rot.t() * grf[j]);
            tau[3 * j..3 * j + 3].copy_from_slice(&t.0);
        }
        let mut est = Estimator::new(
            EstimatorSettings {
                torque_lpf_hz: 0.0,
                ..Default::default()
            },
            legs.clone(),
        )
        .unwrap();
        est.init(
            0.0,
            rot,
            V3::ZERO,
            V3::new(0.0, 0.0, 0.3),
            V3::ZERO,
            V3::ZERO,
            q,
            [true; 4],
        );
        let s = LowStateSample {
            stamp: 1e-3,
            accel: accel.0,
            q,
            tau,
            ..Default::default()
        };
        let out = *est.step(&s, None);
        for j in 0..4 {
            let f = V3(out.foot_force_world[j]);
            assert!(
                (f - grf[j]).norm() < 0.05,
                "pitch {pitch_deg}: leg {j} {f:?} vs {:?}",
                grf[j]
            );
        }
    }
}
