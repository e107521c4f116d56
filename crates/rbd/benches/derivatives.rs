//! Criterion benchmarks of the analytical derivatives on the A1 with a free flyer.
//!
//! `cargo bench -p kairos-rbd --bench derivatives`. Each iteration takes the next of 1000 random states.
//! Pinocchio reference (issue 2): RNEA derivatives 6.2 µs, ABA derivatives 12.7 µs.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use faer::Mat;
use kairos_rbd::*;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

fn benches(c: &mut Criterion) {
    let path = format!("{}/../../configs/a1/a1.urdf", env!("CARGO_MANIFEST_DIR"));
    let model = Model::from_urdf_file(path, RootJoint::FreeFlyer).unwrap();
    let mut rng = SmallRng::seed_from_u64(8);
    let n = 1000;
    let nv = model.nv;
    let mut vecs = |s: f64| -> Vec<Vec<f64>> {
        (0..n)
            .map(|_| {
                (0..nv)
                    .map(|_| s * (2.0 * rng.random::<f64>() - 1.0))
                    .collect()
            })
            .collect()
    };
    let (vs, as_, taus) = (vecs(2.0), vecs(5.0), vecs(20.0));
    let mut rng = SmallRng::seed_from_u64(9);
    let qs: Vec<Vec<f64>> = (0..n)
        .map(|_| {
            let mut q = vec![0.0; model.nq];
            random_configuration(&model, &mut rng, &mut q);
            q
        })
        .collect();
    let feet: Vec<FrameIndex> = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]
        .iter()
        .map(|f| model.frame_id(f).unwrap())
        .collect();
    let forces = vec![Vec3::new(1.0, -2.0, 40.0); 4];
    let p_ref = vec![Vec3::ZERO; 4];
    let mut data = Data::new(&model);
    let mut k = 0usize;
    let mut next = || {
        k = (k + 1) % n;
        k
    };

    let mut rd = RneaDerivatives::new(&model);
    c.bench_function("rbd/rnea_derivatives/a1", |b| {
        b.iter(|| {
            let i = next();
            rd.compute(&model, &mut data, &qs[i], &vs[i], &as_[i]);
            black_box(rd.dtau_dq());
        })
    });
    let mut ad = AbaDerivatives::new(&model);
    c.bench_function("rbd/aba_derivatives/a1", |b| {
        b.iter(|| {
            let i = next();
            black_box(ad.compute(&model, &mut data, &qs[i], &vs[i], &taus[i]));
        })
    });
    let mut kd = KinematicsDerivatives::new(&model);
    let (mut m1, mut m2, mut m3) = (Mat::zeros(6, nv), Mat::zeros(6, nv), Mat::zeros(6, nv));
    c.bench_function("rbd/fk_derivatives_4_feet_acc_lwa/a1", |b| {
        b.iter(|| {
            let i = next();
            compute_forward_kinematics_derivatives(
                &model, &mut data, &mut kd, &qs[i], &vs[i], &as_[i],
            );
            for &f in &feet {
                frame_acceleration_derivatives(
                    &model,
                    &data,
                    &kd,
                    f,
                    ReferenceFrame::LocalWorldAligned,
                    m1.as_mut(),
                    m2.as_mut(),
                    m3.as_mut(),
                );
                black_box(&m1);
            }
        })
    });
    let mut cd = ContactDynamicsDerivatives::new(&model, 4);
    c.bench_function("rbd/contact_residual_derivatives_4/a1", |b| {
        b.iter(|| {
            let i = next();
            cd.compute(
                &model,
                &mut data,
                &qs[i],
                &vs[i],
                &as_[i],
                &taus[i],
                &feet,
                &forces,
                &p_ref,
                Baumgarte::default(),
                ReferenceFrame::LocalWorldAligned,
            );
            black_box(cd.contact_dq());
        })
    });
    let mut id = ImpulseDynamicsDerivatives::new(&model, 4);
    c.bench_function("rbd/impulse_residual_derivatives_4/a1", |b| {
        b.iter(|| {
            let i = next();
            id.compute(
                &model,
                &mut data,
                &qs[i],
                &vs[i],
                &as_[i],
                &feet,
                &forces,
                ReferenceFrame::LocalWorldAligned,
            );
            black_box(id.velocity_dq());
        })
    });
}

criterion_group! {
    name = group;
    config = Criterion::default().sample_size(50).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = benches
}
criterion_main!(group);
