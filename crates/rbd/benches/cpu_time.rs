//! Per-call thread-CPU time (median over batches) of the core algorithms, A1 free flyer.
//!
//! `cargo bench -p kairos-rbd --bench cpu_time`. Criterion's wall-clock figures (bench `rbd`)
//! inflate when other processes share the cores; thread-CPU time
//! (`CLOCK_THREAD_CPUTIME_ID`) only counts the time this thread ran, so it is the figure to
//! compare on a busy machine. 20 000 random states, batches of 100 calls, best of 5 passes.

use std::hint::black_box;

use faer::Mat;
use kairos_rbd::joint_configuration::ArgumentPosition;
use kairos_rbd::*;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

fn thread_cpu_ns() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 * 1e9 + ts.tv_nsec as f64
}

const N: usize = 20_000;
const BATCH: usize = 100;
const ROUNDS: usize = 5;

/// Median per-call time over batches; the best of `ROUNDS` passes over the states, since
/// teammates' builds on the shared cores only ever add time.
fn median_ns(mut f: impl FnMut(usize)) -> f64 {
    for i in 0..2000 {
        f(i % N);
    }
    let mut best = f64::INFINITY;
    for _ in 0..ROUNDS {
        let mut per_call = Vec::with_capacity(N / BATCH);
        for b in 0..N / BATCH {
            let t0 = thread_cpu_ns();
            for k in 0..BATCH {
                f(b * BATCH + k);
            }
            per_call.push((thread_cpu_ns() - t0) / BATCH as f64);
        }
        per_call.sort_by(|a, b| a.total_cmp(b));
        best = best.min(per_call[per_call.len() / 2]);
    }
    best
}

fn main() {
    let path = format!("{}/../../configs/a1/a1.urdf", env!("CARGO_MANIFEST_DIR"));
    let m = Model::from_urdf_file(path, RootJoint::FreeFlyer).unwrap();
    let mut d = Data::new(&m);
    let mut rng = SmallRng::seed_from_u64(7);
    let mut vecs = |s: f64| -> Vec<Vec<f64>> {
        (0..N)
            .map(|_| {
                (0..m.nv)
                    .map(|_| s * (2.0 * rng.random::<f64>() - 1.0))
                    .collect()
            })
            .collect()
    };
    let (vs, as_, taus) = (vecs(2.0), vecs(5.0), vecs(20.0));
    let mut rng = SmallRng::seed_from_u64(8);
    let qs: Vec<Vec<f64>> = (0..N)
        .map(|_| {
            let mut q = vec![0.0; m.nq];
            random_configuration(&m, &mut rng, &mut q);
            q
        })
        .collect();
    let feet: Vec<FrameIndex> = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]
        .iter()
        .map(|f| m.frame_id(f).unwrap())
        .collect();
    let mut jacs: Vec<Mat<f64>> = (0..4).map(|_| Mat::zeros(6, m.nv)).collect();
    let p_ref = vec![Vec3::new(0.0, 0.0, -0.3); 4];
    let bg = Baumgarte::default();

    let mut rows: Vec<(&str, f64)> = Vec::new();
    rows.push((
        "rnea",
        median_ns(|i| {
            black_box(rnea(&m, &mut d, black_box(&qs[i]), &vs[i], &as_[i]));
        }),
    ));
    rows.push((
        "aba",
        median_ns(|i| {
            let _ = black_box(aba(&m, &mut d, black_box(&qs[i]), &vs[i], &taus[i]));
        }),
    ));
    rows.push((
        "crba",
        median_ns(|i| {
            black_box(crba(&m, &mut d, black_box(&qs[i])));
        }),
    ));
    rows.push((
        "forward_kinematics",
        median_ns(|i| {
            forward_kinematics(&m, &mut d, black_box(&qs[i]));
            black_box(&d.omi);
        }),
    ));
    rows.push((
        "fk + 4 foot Jacobians (LWA)",
        median_ns(|i| {
            compute_joint_jacobians(&m, &mut d, black_box(&qs[i]));
            for (f, j) in feet.iter().zip(jacs.iter_mut()) {
                frame_jacobian(&m, &d, *f, ReferenceFrame::LocalWorldAligned, j.as_mut());
            }
            black_box(&jacs);
        }),
    ));
    rows.push((
        "contact dynamics (4 feet)",
        median_ns(|i| {
            let _ = black_box(contact_dynamics(
                &m,
                &mut d,
                black_box(&qs[i]),
                &vs[i],
                &taus[i],
                &feet,
                &p_ref,
                &bg,
            ));
        }),
    ));
    rows.push((
        "impulse dynamics (4 feet)",
        median_ns(|i| {
            let _ = black_box(impulse_dynamics(
                &m,
                &mut d,
                black_box(&qs[i]),
                &vs[i],
                &feet,
            ));
        }),
    ));
    let mut rd = RneaDerivatives::new(&m);
    rows.push((
        "rnea derivatives",
        median_ns(|i| {
            rd.compute(&m, &mut d, black_box(&qs[i]), &vs[i], &as_[i]);
            black_box(rd.dtau_dq());
        }),
    ));
    // The OCP's lifted contact and impulse residual derivatives (LOCAL forces, 4 feet).
    let forces: Vec<Vec<Vec3>> = taus
        .iter()
        .map(|t| {
            (0..4)
                .map(|k| Vec3::new(t[3 * k], t[3 * k + 1], t[3 * k + 2]))
                .collect()
        })
        .collect();
    let mut cd = ContactDynamicsDerivatives::new(&m, 4);
    rows.push((
        "contact residual derivatives (4 feet)",
        median_ns(|i| {
            cd.compute(
                &m,
                &mut d,
                black_box(&qs[i]),
                &vs[i],
                &as_[i],
                &taus[i],
                &feet,
                &forces[i],
                &p_ref,
                bg,
                ReferenceFrame::Local,
            );
            black_box(cd.contact_dq());
        }),
    ));
    let mut id = ImpulseDynamicsDerivatives::new(&m, 4);
    rows.push((
        "impulse residual derivatives (4 feet)",
        median_ns(|i| {
            id.compute(
                &m,
                &mut d,
                black_box(&qs[i]),
                &vs[i],
                &as_[i],
                &feet,
                &forces[i],
                ReferenceFrame::Local,
            );
            black_box(id.velocity_dq());
        }),
    ));
    let mut jd = Mat::zeros(m.nv, m.nv);
    rows.push((
        "d_difference (Arg0 + Arg1)",
        median_ns(|i| {
            let j = (i + 1) % N;
            for arg in [ArgumentPosition::Arg0, ArgumentPosition::Arg1] {
                d_difference(&m, black_box(&qs[i]), &qs[j], arg, jd.as_mut());
            }
            black_box(&jd);
        }),
    ));
    println!("| algorithm | median thread-CPU time per call |");
    println!("| --- | --- |");
    for (name, ns) in rows {
        println!("| {name} | {:.3} µs |", ns / 1000.0);
    }
}
