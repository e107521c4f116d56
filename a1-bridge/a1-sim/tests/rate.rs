//! A control rate that is not a whole number of physics steps: 400 Hz at 1 ms alternates 3 and
//! 2 steps per period (as the in-process closed loop), so the states are 2.5 ms apart on average
//! and exactly k · 2.5 ms after every second period.

use kairos_a1_bridge::wire::{LOW_STATE_LEN, LowState};
use kairos_a1_sim::{SimConfig, SimRobot};
use kairos_sim::StepStatus;

#[test]
fn four_hundred_hz_alternates_three_and_two_physics_steps() {
    let cfg = SimConfig::from_toml_str("state_rate_hz = 400.0", "test").unwrap();
    let mut robot = SimRobot::new(&cfg).unwrap();
    assert_eq!(robot.steps_per_period(), 3);
    let mut out = [0u8; LOW_STATE_LEN];
    let mut ticks = Vec::new();
    for _ in 0..6 {
        assert_eq!(robot.advance(), StepStatus::Ok);
        robot.encode_state(&mut out);
        ticks.push(LowState::decode(&out).unwrap().tick);
    }
    assert_eq!(ticks, [3000, 5000, 8000, 10000, 13000, 15000]);
    assert!((robot.time() - 0.015).abs() < 1e-12, "t = {}", robot.time());
    assert_eq!(robot.period().as_micros(), 2500);
}
