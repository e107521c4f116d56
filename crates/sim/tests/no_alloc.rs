//! Stepping and reading the simulator allocate nothing after warm-up.

use kairos_sim::{MotorCommand, STAND_JOINTS, Sim, SimSettings};
use kairos_testing::{CountingAlloc, count_allocations};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

#[test]
fn step_and_read_do_not_allocate() {
    let mut settings = SimSettings::default();
    settings.noise.gyro = 0.01;
    settings.noise.orientation = 0.001;
    let mut sim = Sim::a1(settings).unwrap();
    sim.reset_on_floor(&STAND_JOINTS, 0.001);
    let mut cmd = MotorCommand::hold(STAND_JOINTS, 60.0, 2.0);
    sim.set_command(&cmd);
    sim.step(10);
    let _ = sim.sensors();
    let mut acc = 0.0;
    let allocs = count_allocations(|| {
        for i in 0..500 {
            cmd.tau[i % 12] = 0.1 * (i % 5) as f64;
            sim.set_command(&cmd);
            sim.step(2);
            let r = sim.sensors();
            let s = sim.state();
            acc +=
                r.foot_force[0][2] + s.q[2] + sim.joint_torques()[0] + sim.foot_positions()[1][2];
        }
    });
    assert!(acc.is_finite());
    assert_eq!(allocs, 0, "allocations in the stepping loop");
}
