//! Physics step cost of the A1 scene (stand under PD, full read-out).

use criterion::{Criterion, criterion_group, criterion_main};
use kairos_sim::{MotorCommand, STAND_JOINTS, Sim, SimSettings};
use std::hint::black_box;

fn standing_sim() -> Sim {
    let mut sim = Sim::a1(SimSettings::default()).expect("A1 scene");
    sim.reset_on_floor(&STAND_JOINTS, 0.001);
    sim.set_command(&MotorCommand::hold(STAND_JOINTS, 60.0, 2.0));
    sim.step(500);
    sim
}

fn bench(c: &mut Criterion) {
    let mut sim = standing_sim();
    c.bench_function("sim/step/a1_stand", |b| b.iter(|| black_box(sim.step(1))));
    let mut sim = standing_sim();
    c.bench_function("sim/step_and_read/a1_stand", |b| {
        b.iter(|| {
            sim.step(1);
            black_box((sim.state(), sim.sensors()))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
