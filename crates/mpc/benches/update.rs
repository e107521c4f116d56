//! One MPC update (2 Newton iterations, STO on) of the A1 forward jump, stance
//! phase before lift-off, at the measured standing state (open loop).
//! `cargo bench -p kairos-mpc --bench update`

use criterion::{Criterion, criterion_group, criterion_main};
use kairos_mpc::{JumpMpc, JumpPattern, MpcSettings};

const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");

fn setup(threads: usize, sto: bool) -> (JumpMpc, Vec<f64>, Vec<f64>) {
    let model = kairos_rbd::Model::from_urdf_file(URDF, kairos_rbd::RootJoint::FreeFlyer).unwrap();
    let s = MpcSettings {
        n_threads: threads,
        ..Default::default()
    };
    let mut mpc = JumpMpc::new(model, s).unwrap();
    let mut q = mpc.q_ref().to_vec();
    q[2] += 0.02;
    let v = vec![0.0; 18];
    mpc.init(0.0, &q, &v).unwrap();
    mpc.request_jump(
        0.0,
        &JumpPattern {
            sto,
            ..JumpPattern::forward(0.6)
        },
    )
    .unwrap();
    (mpc, q, v)
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("mpc_update");
    for (threads, sto) in [(1, true), (1, false), (2, true)] {
        let (mut mpc, q, v) = setup(threads, sto);
        let mut t = 0.0;
        g.bench_function(format!("threads{threads}_sto{sto}"), |b| {
            // Only the update is timed; the stance segment restarts untimed.
            b.iter_custom(|iters| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iters {
                    t += 0.0025;
                    if t > 0.15 {
                        mpc.init(0.0, &q, &v).unwrap();
                        let p = JumpPattern {
                            sto,
                            ..JumpPattern::forward(0.6)
                        };
                        mpc.request_jump(0.0, &p).unwrap();
                        t = 0.0025;
                    }
                    let t0 = std::time::Instant::now();
                    mpc.update(t, &q, &v).unwrap();
                    total += t0.elapsed();
                }
                total
            })
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(5));
    targets = bench
}
criterion_main!(benches);
