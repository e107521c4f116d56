//! One MPC update (2 Newton iterations) of the A1 forward jump, stance phase before lift-off,
//! at the measured standing state (open loop): thread-CPU median / p10 / p99 on 1 thread
//! (the figure to compare on a loaded machine), then criterion wall time.
//! `cargo bench -p kairos-mpc --bench update` (`-- --bench none` skips criterion)

use criterion::{Criterion, criterion_group, criterion_main};
use kairos_mpc::{JumpMpc, JumpPattern, MpcSettings};
use kairos_rt::clock::thread_cpu_s;

const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");
const PERIOD_S: f64 = 0.0025;
/// The stance segment replayed: restarts before the jump's lift-off (0.2 s after the request).
const STANCE_END_S: f64 = 0.15;

/// The MPC at the standing state with a forward jump requested at t = 0.
struct StanceReplay {
    mpc: JumpMpc,
    q: Vec<f64>,
    v: Vec<f64>,
    sto: bool,
    t: f64,
}

impl StanceReplay {
    fn new(threads: usize, sto: bool) -> Self {
        let model =
            kairos_rbd::Model::from_urdf_file(URDF, kairos_rbd::RootJoint::FreeFlyer).unwrap();
        let s = MpcSettings {
            n_threads: threads,
            ..Default::default()
        };
        let mpc = JumpMpc::new(model, s).unwrap();
        let mut q = mpc.q_ref().to_vec();
        q[2] += 0.02;
        let mut r = Self {
            mpc,
            q,
            v: vec![0.0; 18],
            sto,
            t: 0.0,
        };
        r.restart();
        r
    }

    fn restart(&mut self) {
        self.mpc.init(0.0, &self.q, &self.v).unwrap();
        let p = JumpPattern {
            sto: self.sto,
            ..JumpPattern::forward(0.6)
        };
        self.mpc.request_jump(0.0, &p).unwrap();
        self.t = 0.0;
    }

    /// Untimed: moves to the next sample (restarting the stance segment at its end).
    fn advance(&mut self) {
        if self.t + PERIOD_S > STANCE_END_S {
            self.restart();
        }
        self.t += PERIOD_S;
    }

    /// The timed part: one update at the current sample.
    fn update(&mut self) {
        self.mpc.update(self.t, &self.q, &self.v).unwrap();
    }
}

/// Median, 10th and 99th percentile, ms.
fn percentiles_ms(t: &mut [f64]) -> [f64; 3] {
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let at = |p: f64| 1e3 * t[((t.len() - 1) as f64 * p).round() as usize];
    [at(0.5), at(0.1), at(0.99)]
}

fn bench(c: &mut Criterion) {
    for sto in [true, false] {
        let mut r = StanceReplay::new(1, sto);
        let mut cpu: Vec<f64> = (0..400)
            .map(|_| {
                r.advance();
                let t0 = thread_cpu_s();
                r.update();
                thread_cpu_s() - t0
            })
            .collect();
        let [p50, p10, p99] = percentiles_ms(&mut cpu);
        eprintln!(
            "thread-CPU median (p10) [p99], 1 thread, sto {sto}: update {p50:.3} ms ({p10:.3}) [{p99:.3}]"
        );
    }
    let mut g = c.benchmark_group("mpc_update");
    for (threads, sto) in [(1, true), (1, false), (2, true)] {
        let mut r = StanceReplay::new(threads, sto);
        g.bench_function(format!("threads{threads}_sto{sto}"), |b| {
            b.iter_custom(|iters| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iters {
                    r.advance();
                    let t0 = std::time::Instant::now();
                    r.update();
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
