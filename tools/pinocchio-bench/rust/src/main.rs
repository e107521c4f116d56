//! Times kairos-rbd per call on the states file written by `pinocchio-bench` (same states,
//! same method: one untimed warm-up pass, then one timed call per state, median).
//! Usage: kairos-pinocchio-bench <a1.urdf> <states.bin>

use std::hint::black_box;
use std::time::Instant;

use faer::Mat;
use kairos_rbd::*;

struct States {
    q: Vec<Vec<f64>>,
    v: Vec<Vec<f64>>,
    a: Vec<Vec<f64>>,
    tau: Vec<Vec<f64>>,
}

fn read_states(path: &str, model: &Model) -> States {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut at = 0usize;
    let mut u64_ = || {
        let x = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
        at += 8;
        x as usize
    };
    let (n, nq, nv, nj) = (u64_(), u64_(), u64_(), u64_());
    assert_eq!(
        (nq, nv),
        (model.nq, model.nv),
        "states are for another model"
    );
    drop(u64_);
    // Joint names in Pinocchio order → index maps by name.
    let (mut pq, mut pv) = (vec![0usize; nq], vec![0usize; nv]);
    let (mut iq, mut iv) = (0usize, 0usize);
    for _ in 0..nj {
        let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
        at += 8;
        let name = std::str::from_utf8(&bytes[at..at + len]).unwrap();
        at += len;
        let jm = &model.joints[model
            .joint_id(name)
            .unwrap_or_else(|_| panic!("joint {name}"))];
        for k in 0..jm.nq() {
            pq[iq + k] = jm.idx_q + k;
        }
        for k in 0..jm.nv() {
            pv[iv + k] = jm.idx_v + k;
        }
        iq += jm.nq();
        iv += jm.nv();
    }
    let mut read = |len: usize, map: &[usize]| {
        let mut out = vec![0.0; len];
        for i in 0..len {
            out[map[i]] = f64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
            at += 8;
        }
        out
    };
    let mut s = States {
        q: vec![],
        v: vec![],
        a: vec![],
        tau: vec![],
    };
    for _ in 0..n {
        s.q.push(read(nq, &pq));
        s.v.push(read(nv, &pv));
        s.a.push(read(nv, &pv));
        s.tau.push(read(nv, &pv));
    }
    s
}

fn time_per_state(n: usize, mut f: impl FnMut(usize)) -> (f64, f64, f64) {
    for i in 0..n {
        f(i);
    }
    let mut t = vec![0.0; n];
    for (i, ti) in t.iter_mut().enumerate() {
        let t0 = Instant::now();
        f(i);
        *ti = t0.elapsed().as_nanos() as f64;
    }
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let at = |p: f64| t[(p * (n - 1) as f64) as usize];
    (at(0.5), at(0.1), at(0.9))
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    assert_eq!(
        args.len(),
        3,
        "usage: kairos-pinocchio-bench <a1.urdf> <states.bin>"
    );
    let model = Model::from_urdf_file(&args[1], RootJoint::FreeFlyer).unwrap();
    let s = read_states(&args[2], &model);
    let n = s.q.len();
    let mut data = Data::new(&model);
    let mut rd = RneaDerivatives::new(&model);
    let mut ad = AbaDerivatives::new(&model);
    let feet: Vec<FrameIndex> = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]
        .iter()
        .map(|f| model.frame_id(f).unwrap())
        .collect();
    let mut jac = Mat::<f64>::zeros(6, model.nv);
    let report =
        |name: &str, (m, p10, p90): (f64, f64, f64)| println!("{name} {m:.1} {p10:.1} {p90:.1}");
    report(
        "clock_overhead",
        time_per_state(n, |i| {
            black_box(i);
        }),
    );
    report(
        "rnea",
        time_per_state(n, |i| {
            black_box(rnea(&model, &mut data, &s.q[i], &s.v[i], &s.a[i]));
        }),
    );
    report(
        "aba",
        time_per_state(n, |i| {
            black_box(aba(&model, &mut data, &s.q[i], &s.v[i], &s.tau[i]).is_success());
        }),
    );
    report(
        "crba",
        time_per_state(n, |i| {
            black_box(crba(&model, &mut data, &s.q[i]));
        }),
    );
    report(
        "nle",
        time_per_state(n, |i| {
            black_box(non_linear_effects(&model, &mut data, &s.q[i], &s.v[i]));
        }),
    );
    report(
        "rnea_derivatives",
        time_per_state(n, |i| {
            rd.compute(&model, &mut data, &s.q[i], &s.v[i], &s.a[i]);
            black_box(&rd);
        }),
    );
    report(
        "aba_derivatives",
        time_per_state(n, |i| {
            black_box(ad.compute(&model, &mut data, &s.q[i], &s.v[i], &s.tau[i]));
        }),
    );
    // kairos only (no Pinocchio counterpart in the C++ program; run.sh's join drops them).
    let mut cd = ContactDynamicsDerivatives::new(&model, 4);
    let forces = vec![Vec3::new(1.0, -2.0, 40.0); 4];
    let p_ref = vec![Vec3::ZERO; 4];
    let lwa = ReferenceFrame::LocalWorldAligned;
    report(
        "kairos_only_contact_residual_derivatives_4",
        time_per_state(n, |i| {
            let g = Baumgarte::default();
            cd.compute(
                &model, &mut data, &s.q[i], &s.v[i], &s.a[i], &s.tau[i], &feet, &forces, &p_ref, g,
                lwa,
            );
            black_box(&cd);
        }),
    );
    let mut id = ImpulseDynamicsDerivatives::new(&model, 4);
    report(
        "kairos_only_impulse_residual_derivatives_4",
        time_per_state(n, |i| {
            id.compute(
                &model, &mut data, &s.q[i], &s.v[i], &s.a[i], &feet, &forces, lwa,
            );
            black_box(&id);
        }),
    );
    report(
        "forward_kinematics",
        time_per_state(n, |i| {
            forward_kinematics(&model, &mut data, &s.q[i]);
            black_box(&data.omi);
        }),
    );
    report(
        "forward_kinematics_pva",
        time_per_state(n, |i| {
            forward_kinematics_acc(&model, &mut data, &s.q[i], &s.v[i], &s.a[i]);
            black_box(&data.a);
        }),
    );
    report(
        "fk_4_foot_jacobians",
        time_per_state(n, |i| {
            compute_joint_jacobians(&model, &mut data, &s.q[i]);
            for &f in &feet {
                frame_jacobian(
                    &model,
                    &data,
                    f,
                    ReferenceFrame::LocalWorldAligned,
                    jac.as_mut(),
                );
                black_box(&jac);
            }
        }),
    );
}
