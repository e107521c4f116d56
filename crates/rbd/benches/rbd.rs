//! Criterion benchmarks of the core algorithms on the A1 with a free flyer, random states.
//!
//! `cargo bench -p kairos-rbd --bench rbd`. Each iteration takes the next of 1000 random
//! states, like Pinocchio's timing programs.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use faer::Mat;
use kairos_rbd::*;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

struct Fixture {
    model: Model,
    qs: Vec<Vec<f64>>,
    vs: Vec<Vec<f64>>,
    as_: Vec<Vec<f64>>,
    taus: Vec<Vec<f64>>,
    feet: Vec<FrameIndex>,
}

fn fixture() -> Fixture {
    let path = format!("{}/../../configs/a1/a1.urdf", env!("CARGO_MANIFEST_DIR"));
    let model = Model::from_urdf_file(path, RootJoint::FreeFlyer).unwrap();
    let mut rng = SmallRng::seed_from_u64(7);
    let n = 1000;
    let vecs = |s: f64, rng: &mut SmallRng| -> Vec<Vec<f64>> {
        (0..n)
            .map(|_| {
                (0..model.nv)
                    .map(|_| s * (2.0 * rng.random::<f64>() - 1.0))
                    .collect()
            })
            .collect()
    };
    let vs = vecs(2.0, &mut rng);
    let as_ = vecs(5.0, &mut rng);
    let taus = vecs(20.0, &mut rng);
    let qs = (0..n)
        .map(|_| {
            let mut q = vec![0.0; model.nq];
            random_configuration(&model, &mut rng, &mut q);
            q
        })
        .collect();
    let feet = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]
        .iter()
        .map(|f| model.frame_id(f).unwrap())
        .collect();
    Fixture {
        model,
        qs,
        vs,
        as_,
        taus,
        feet,
    }
}

fn benches(c: &mut Criterion) {
    let fx = fixture();
    let m = &fx.model;
    let mut d = Data::new(m);
    let n = fx.qs.len();
    let mut k = 0usize;
    let mut next = || {
        k = (k + 1) % n;
        k
    };

    c.bench_function("rbd/rnea/a1", |b| {
        b.iter(|| {
            let i = next();
            black_box(rnea(m, &mut d, black_box(&fx.qs[i]), &fx.vs[i], &fx.as_[i]));
        })
    });
    c.bench_function("rbd/aba/a1", |b| {
        b.iter(|| {
            let i = next();
            let _ = black_box(aba(m, &mut d, black_box(&fx.qs[i]), &fx.vs[i], &fx.taus[i]));
        })
    });
    c.bench_function("rbd/crba/a1", |b| {
        b.iter(|| {
            let i = next();
            black_box(crba(m, &mut d, black_box(&fx.qs[i])));
        })
    });
    c.bench_function("rbd/forward_kinematics/a1", |b| {
        b.iter(|| {
            let i = next();
            forward_kinematics(m, &mut d, black_box(&fx.qs[i]));
            black_box(&d.omi);
        })
    });
    let mut jacs: Vec<Mat<f64>> = (0..4).map(|_| Mat::zeros(6, m.nv)).collect();
    c.bench_function("rbd/fk_4_foot_jacobians/a1", |b| {
        b.iter(|| {
            let i = next();
            compute_joint_jacobians(m, &mut d, black_box(&fx.qs[i]));
            for (f, j) in fx.feet.iter().zip(jacs.iter_mut()) {
                frame_jacobian(m, &d, *f, ReferenceFrame::LocalWorldAligned, j.as_mut());
            }
            black_box(&jacs);
        })
    });
    let p_ref = vec![Vec3::new(0.0, 0.0, -0.3); 4];
    let bg = Baumgarte::default();
    c.bench_function("rbd/contact_dynamics_4/a1", |b| {
        b.iter(|| {
            let i = next();
            let _ = black_box(contact_dynamics(
                m,
                &mut d,
                black_box(&fx.qs[i]),
                &fx.vs[i],
                &fx.taus[i],
                &fx.feet,
                &p_ref,
                &bg,
            ));
        })
    });
    c.bench_function("rbd/impulse_dynamics_4/a1", |b| {
        b.iter(|| {
            let i = next();
            let _ = black_box(impulse_dynamics(
                m,
                &mut d,
                black_box(&fx.qs[i]),
                &fx.vs[i],
                &fx.feet,
            ));
        })
    });
}

criterion_group! {
    name = rbd;
    config = Criterion::default().sample_size(50).warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2));
    targets = benches
}
criterion_main!(rbd);
