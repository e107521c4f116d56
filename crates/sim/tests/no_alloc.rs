//! Stepping and reading the simulator allocate nothing after warm-up.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use kairos_sim::{MotorCommand, STAND_JOINTS, Sim, SimSettings};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator, only counting.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
    let before = ALLOCS.load(Ordering::Relaxed);
    let mut acc = 0.0;
    for i in 0..500 {
        cmd.tau[i % 12] = 0.1 * (i % 5) as f64;
        sim.set_command(&cmd);
        sim.step(2);
        let r = sim.sensors();
        let s = sim.state();
        acc += r.foot_force[0][2] + s.q[2] + sim.joint_torques()[0] + sim.foot_positions()[1][2];
    }
    let after = ALLOCS.load(Ordering::Relaxed);
    assert!(acc.is_finite());
    assert_eq!(after - before, 0, "allocations in the stepping loop");
}
