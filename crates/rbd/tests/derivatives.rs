//! Analytical derivatives against central finite differences taken through `integrate`
//! (q ⊕ ε e_k), on the A1 with a free-flyer root and with a fixed base.

#![allow(clippy::needless_range_loop)]

use faer::{Mat, MatRef};
use kairos_rbd::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");
const FEET: [&str; 4] = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"];
const EPS: f64 = 1e-6;

fn models() -> Vec<(&'static str, Model)> {
    vec![
        (
            "free_flyer",
            Model::from_urdf_file(URDF, RootJoint::FreeFlyer).unwrap(),
        ),
        (
            "fixed_base",
            Model::from_urdf_file(URDF, RootJoint::Fixed).unwrap(),
        ),
    ]
}

struct State {
    q: Vec<f64>,
    v: Vec<f64>,
    a: Vec<f64>,
    tau: Vec<f64>,
    forces: Vec<Vec3>,
}

fn random_state(model: &Model, rng: &mut StdRng) -> State {
    let mut q = vec![0.0; model.nq];
    random_configuration(model, rng, &mut q);
    let mut r = |n: usize, s: f64| {
        (0..n)
            .map(|_| rng.random_range(-s..s))
            .collect::<Vec<f64>>()
    };
    let v = r(model.nv, 2.0);
    let a = r(model.nv, 5.0);
    let tau = r(model.nv, 20.0);
    let f = r(12, 40.0);
    let forces = (0..4)
        .map(|k| Vec3::new(f[3 * k], f[3 * k + 1], f[3 * k + 2] + 40.0))
        .collect();
    State {
        q,
        v,
        a,
        tau,
        forces,
    }
}

fn feet(model: &Model) -> Vec<FrameIndex> {
    FEET.iter().map(|n| model.frame_id(n).unwrap()).collect()
}

/// Central differences of `f` (output size `m`) along the tangent directions of q.
fn fd_q(model: &Model, q: &[f64], m: usize, mut f: impl FnMut(&[f64], &mut [f64])) -> Mat<f64> {
    let nv = model.nv;
    let mut out = Mat::zeros(m, nv);
    let (mut qp, mut qm) = (vec![0.0; model.nq], vec![0.0; model.nq]);
    let (mut fp, mut fm) = (vec![0.0; m], vec![0.0; m]);
    let mut dx = vec![0.0; nv];
    for k in 0..nv {
        dx.fill(0.0);
        dx[k] = EPS;
        integrate(model, q, &dx, &mut qp);
        dx[k] = -EPS;
        integrate(model, q, &dx, &mut qm);
        f(&qp, &mut fp);
        f(&qm, &mut fm);
        for r in 0..m {
            out[(r, k)] = (fp[r] - fm[r]) / (2.0 * EPS);
        }
    }
    out
}

/// Central differences of `f` along the coordinate directions of a vector `x`.
fn fd_vec(x: &[f64], m: usize, mut f: impl FnMut(&[f64], &mut [f64])) -> Mat<f64> {
    let n = x.len();
    let mut out = Mat::zeros(m, n);
    let mut xp = x.to_vec();
    let (mut fp, mut fm) = (vec![0.0; m], vec![0.0; m]);
    for k in 0..n {
        xp[k] = x[k] + EPS;
        f(&xp, &mut fp);
        xp[k] = x[k] - EPS;
        f(&xp, &mut fm);
        xp[k] = x[k];
        for r in 0..m {
            out[(r, k)] = (fp[r] - fm[r]) / (2.0 * EPS);
        }
    }
    out
}

#[track_caller]
fn assert_close(what: &str, got: MatRef<'_, f64>, want: MatRef<'_, f64>, rtol: f64) {
    assert_eq!(
        (got.nrows(), got.ncols()),
        (want.nrows(), want.ncols()),
        "{what}: shape"
    );
    let mut scale = 1.0f64;
    for c in 0..want.ncols() {
        for r in 0..want.nrows() {
            scale = scale.max(want[(r, c)].abs());
        }
    }
    for c in 0..want.ncols() {
        for r in 0..want.nrows() {
            let (g, w) = (got[(r, c)], want[(r, c)]);
            assert!(
                (g - w).abs() <= rtol * scale,
                "{what}: entry ({r}, {c}) = {g}, expected {w} (scale {scale})"
            );
        }
    }
}

const FD_TOL: f64 = 1e-6;

#[test]
fn rnea_derivatives_match_finite_differences() {
    let mut rng = StdRng::seed_from_u64(11);
    for (name, model) in models() {
        let mut data = Data::new(&model);
        let mut fd = Data::new(&model);
        let mut rd = RneaDerivatives::new(&model);
        let nv = model.nv;
        for _ in 0..3 {
            let s = random_state(&model, &mut rng);
            rd.compute(&model, &mut data, &s.q, &s.v, &s.a);
            let tau = rnea(&model, &mut fd, &s.q, &s.v, &s.a).to_vec();
            for k in 0..nv {
                assert!(
                    (rd.tau[k] - tau[k]).abs() <= 1e-9 * (1.0 + tau[k].abs()),
                    "{name}: tau value"
                );
            }
            let dq = fd_q(&model, &s.q, nv, |q, out| {
                out.copy_from_slice(rnea(&model, &mut fd, q, &s.v, &s.a))
            });
            assert_close(
                &format!("{name} dtau_dq"),
                rd.dtau_dq(),
                dq.as_ref(),
                FD_TOL,
            );
            let dv = fd_vec(&s.v, nv, |v, out| {
                out.copy_from_slice(rnea(&model, &mut fd, &s.q, v, &s.a))
            });
            assert_close(
                &format!("{name} dtau_dv"),
                rd.dtau_dv(),
                dv.as_ref(),
                FD_TOL,
            );
            let da = fd_vec(&s.a, nv, |a, out| {
                out.copy_from_slice(rnea(&model, &mut fd, &s.q, &s.v, a))
            });
            assert_close(
                &format!("{name} dtau_da"),
                rd.dtau_da(),
                da.as_ref(),
                FD_TOL,
            );
        }
    }
}

#[test]
fn rnea_derivatives_with_frame_forces_match_finite_differences() {
    let mut rng = StdRng::seed_from_u64(12);
    for (name, model) in models() {
        let frames = feet(&model);
        let mut data = Data::new(&model);
        let mut fd = Data::new(&model);
        let mut rd = RneaDerivatives::new(&model);
        let nv = model.nv;
        for rf in [ReferenceFrame::Local, ReferenceFrame::LocalWorldAligned] {
            let s = random_state(&model, &mut rng);
            let fx = ExternalForces::Frames {
                frames: &frames,
                forces: &s.forces,
                rf,
            };
            rd.compute_with(&model, &mut data, &s.q, &s.v, &s.a, fx, true);
            let tau = rnea_frame_forces(&model, &mut fd, &s.q, &s.v, &s.a, &frames, &s.forces, rf)
                .to_vec();
            for k in 0..nv {
                assert!(
                    (rd.tau[k] - tau[k]).abs() <= 1e-9 * (1.0 + tau[k].abs()),
                    "{name} {rf:?}: tau value"
                );
            }
            let dq = fd_q(&model, &s.q, nv, |q, out| {
                out.copy_from_slice(rnea_frame_forces(
                    &model, &mut fd, q, &s.v, &s.a, &frames, &s.forces, rf,
                ))
            });
            assert_close(
                &format!("{name} {rf:?} dtau_dq"),
                rd.dtau_dq(),
                dq.as_ref(),
                FD_TOL,
            );
            let dv = fd_vec(&s.v, nv, |v, out| {
                out.copy_from_slice(rnea_frame_forces(
                    &model, &mut fd, &s.q, v, &s.a, &frames, &s.forces, rf,
                ))
            });
            assert_close(
                &format!("{name} {rf:?} dtau_dv"),
                rd.dtau_dv(),
                dv.as_ref(),
                FD_TOL,
            );
        }
    }
}

#[test]
fn aba_derivatives_match_finite_differences() {
    let mut rng = StdRng::seed_from_u64(13);
    for (name, model) in models() {
        let mut data = Data::new(&model);
        let mut fd = Data::new(&model);
        let mut ad = AbaDerivatives::new(&model);
        let nv = model.nv;
        for _ in 0..3 {
            let s = random_state(&model, &mut rng);
            assert!(
                ad.compute(&model, &mut data, &s.q, &s.v, &s.tau),
                "{name}: M positive definite"
            );
            assert!(aba(&model, &mut fd, &s.q, &s.v, &s.tau).is_success());
            for k in 0..nv {
                assert!(
                    (ad.ddq[k] - fd.ddq[k]).abs() <= 1e-9 * (1.0 + fd.ddq[k].abs()),
                    "{name}: ddq value"
                );
            }
            let mut aba_out = |q: &[f64], v: &[f64], t: &[f64], out: &mut [f64]| {
                assert!(aba(&model, &mut fd, q, v, t).is_success());
                out.copy_from_slice(&fd.ddq);
            };
            let dq = fd_q(&model, &s.q, nv, |q, out| aba_out(q, &s.v, &s.tau, out));
            assert_close(
                &format!("{name} dddq_dq"),
                ad.dddq_dq(),
                dq.as_ref(),
                FD_TOL,
            );
            let dv = fd_vec(&s.v, nv, |v, out| aba_out(&s.q, v, &s.tau, out));
            assert_close(
                &format!("{name} dddq_dv"),
                ad.dddq_dv(),
                dv.as_ref(),
                FD_TOL,
            );
            let dt = fd_vec(&s.tau, nv, |t, out| aba_out(&s.q, &s.v, t, out));
            assert_close(
                &format!("{name} dddq_dtau"),
                ad.dddq_dtau(),
                dt.as_ref(),
                FD_TOL,
            );
        }
    }
}

#[test]
fn frame_derivatives_match_finite_differences() {
    let mut rng = StdRng::seed_from_u64(14);
    for (name, model) in models() {
        let mut data = Data::new(&model);
        let mut fd = Data::new(&model);
        let mut kd = KinematicsDerivatives::new(&model);
        let nv = model.nv;
        let s = random_state(&model, &mut rng);
        compute_forward_kinematics_derivatives(&model, &mut data, &mut kd, &s.q, &s.v, &s.a);
        let frames = [
            model.frame_id("FL_foot").unwrap(),
            model.frame_id("RR_calf").unwrap(),
        ];
        for &fid in &frames {
            for rf in [
                ReferenceFrame::Local,
                ReferenceFrame::LocalWorldAligned,
                ReferenceFrame::World,
            ] {
                let tag = format!("{name} frame {fid} {rf:?}");
                let mut vel = |q: &[f64], v: &[f64], a: &[f64], out: &mut [f64]| {
                    forward_kinematics_acc(&model, &mut fd, q, v, a);
                    out[..6].copy_from_slice(&frame_velocity(&model, &fd, fid, rf).to_array());
                    out[6..].copy_from_slice(&frame_acceleration(&model, &fd, fid, rf).to_array());
                };
                let (mut vq, mut vv) = (Mat::zeros(6, nv), Mat::zeros(6, nv));
                frame_velocity_derivatives(&model, &data, &kd, fid, rf, vq.as_mut(), vv.as_mut());
                let (mut aq, mut av, mut aa) =
                    (Mat::zeros(6, nv), Mat::zeros(6, nv), Mat::zeros(6, nv));
                frame_acceleration_derivatives(
                    &model,
                    &data,
                    &kd,
                    fid,
                    rf,
                    aq.as_mut(),
                    av.as_mut(),
                    aa.as_mut(),
                );
                let dq = fd_q(&model, &s.q, 12, |q, out| vel(q, &s.v, &s.a, out));
                let dv = fd_vec(&s.v, 12, |v, out| vel(&s.q, v, &s.a, out));
                let da = fd_vec(&s.a, 12, |a, out| vel(&s.q, &s.v, a, out));
                assert_close(
                    &format!("{tag} dv_dq"),
                    vq.as_ref(),
                    dq.subrows(0, 6),
                    FD_TOL,
                );
                assert_close(
                    &format!("{tag} dv_dv"),
                    vv.as_ref(),
                    dv.subrows(0, 6),
                    FD_TOL,
                );
                assert_close(
                    &format!("{tag} da_dq"),
                    aq.as_ref(),
                    dq.subrows(6, 6),
                    FD_TOL,
                );
                assert_close(
                    &format!("{tag} da_dv"),
                    av.as_ref(),
                    dv.subrows(6, 6),
                    FD_TOL,
                );
                assert_close(
                    &format!("{tag} da_da"),
                    aa.as_ref(),
                    da.subrows(6, 6),
                    FD_TOL,
                );
                if rf == ReferenceFrame::World {
                    continue;
                }
                let mut cla = |q: &[f64], v: &[f64], a: &[f64], out: &mut [f64]| {
                    forward_kinematics_acc(&model, &mut fd, q, v, a);
                    out.copy_from_slice(&frame_classical_acceleration(&model, &fd, fid, rf).lin.0);
                };
                let (mut cq, mut cv, mut ca) =
                    (Mat::zeros(3, nv), Mat::zeros(3, nv), Mat::zeros(3, nv));
                frame_classical_acceleration_derivatives(
                    &model,
                    &data,
                    &kd,
                    fid,
                    rf,
                    cq.as_mut(),
                    cv.as_mut(),
                    ca.as_mut(),
                );
                let dq = fd_q(&model, &s.q, 3, |q, out| cla(q, &s.v, &s.a, out));
                let dv = fd_vec(&s.v, 3, |v, out| cla(&s.q, v, &s.a, out));
                let da = fd_vec(&s.a, 3, |a, out| cla(&s.q, &s.v, a, out));
                assert_close(
                    &format!("{tag} classical dq"),
                    cq.as_ref(),
                    dq.as_ref(),
                    FD_TOL,
                );
                assert_close(
                    &format!("{tag} classical dv"),
                    cv.as_ref(),
                    dv.as_ref(),
                    FD_TOL,
                );
                assert_close(
                    &format!("{tag} classical da"),
                    ca.as_ref(),
                    da.as_ref(),
                    FD_TOL,
                );
            }
        }
    }
}

#[test]
fn center_of_mass_velocity_derivative_matches_finite_differences() {
    let mut rng = StdRng::seed_from_u64(15);
    for (name, model) in models() {
        let mut data = Data::new(&model);
        let mut fd = Data::new(&model);
        let mut kd = KinematicsDerivatives::new(&model);
        let mut work = CenterOfMassDerivatives::new(&model);
        let s = random_state(&model, &mut rng);
        compute_forward_kinematics_derivatives(&model, &mut data, &mut kd, &s.q, &s.v, &s.a);
        let mut out = Mat::zeros(3, model.nv);
        center_of_mass_velocity_derivatives(&model, &data, &kd, &mut work, out.as_mut());
        let dq = fd_q(&model, &s.q, 3, |q, o| {
            o.copy_from_slice(&center_of_mass_vel(&model, &mut fd, q, &s.v).1.0)
        });
        assert_close(
            &format!("{name} dvcom_dq"),
            out.as_ref(),
            dq.as_ref(),
            FD_TOL,
        );
    }
}

#[test]
fn contact_residual_derivatives_match_finite_differences() {
    let mut rng = StdRng::seed_from_u64(16);
    for (name, model) in models() {
        let frames = feet(&model);
        let mut data = Data::new(&model);
        let mut fd = Data::new(&model);
        let mut cd = ContactDynamicsDerivatives::new(&model, 4);
        let mut cfd = ContactDynamicsDerivatives::new(&model, 4);
        let nv = model.nv;
        let gains = Baumgarte::default();
        for rf in [ReferenceFrame::LocalWorldAligned, ReferenceFrame::Local] {
            let s = random_state(&model, &mut rng);
            forward_kinematics(&model, &mut fd, &s.q);
            update_frame_placements(&model, &mut fd);
            let p_ref: Vec<Vec3> = frames
                .iter()
                .map(|&f| fd.omf[f].trans + Vec3::new(0.01, -0.02, 0.015))
                .collect();
            cd.compute(
                &model, &mut data, &s.q, &s.v, &s.a, &s.tau, &frames, &s.forces, &p_ref, gains, rf,
            );
            let mut res = |q: &[f64], v: &[f64], a: &[f64], f: &[Vec3], out: &mut [f64]| {
                cfd.compute(
                    &model, &mut fd, q, v, a, &s.tau, &frames, f, &p_ref, gains, rf,
                );
                out[..nv].copy_from_slice(&cfd.id_residual);
                out[nv..].copy_from_slice(&cfd.contact_residual);
            };
            let m = nv + 12;
            let dq = fd_q(&model, &s.q, m, |q, out| res(q, &s.v, &s.a, &s.forces, out));
            let dv = fd_vec(&s.v, m, |v, out| res(&s.q, v, &s.a, &s.forces, out));
            let da = fd_vec(&s.a, m, |a, out| res(&s.q, &s.v, a, &s.forces, out));
            let flat: Vec<f64> = s.forces.iter().flat_map(|f| f.0).collect();
            let df = fd_vec(&flat, m, |x, out| {
                let f: Vec<Vec3> = (0..4).map(|k| Vec3::from_slice(&x[3 * k..])).collect();
                res(&s.q, &s.v, &s.a, &f, out)
            });
            let tag = format!("{name} {rf:?}");
            assert_close(
                &format!("{tag} id_dq"),
                cd.id_dq(),
                dq.subrows(0, nv),
                FD_TOL,
            );
            assert_close(
                &format!("{tag} id_dv"),
                cd.id_dv(),
                dv.subrows(0, nv),
                FD_TOL,
            );
            assert_close(
                &format!("{tag} id_da"),
                cd.id_da(),
                da.subrows(0, nv),
                FD_TOL,
            );
            let minus_jt = Mat::from_fn(nv, 12, |r, c| -cd.contact_da()[(c, r)]);
            assert_close(
                &format!("{tag} id_df"),
                minus_jt.as_ref(),
                df.subrows(0, nv),
                FD_TOL,
            );
            assert_close(
                &format!("{tag} c_dq"),
                cd.contact_dq(),
                dq.subrows(nv, 12),
                FD_TOL,
            );
            assert_close(
                &format!("{tag} c_dv"),
                cd.contact_dv(),
                dv.subrows(nv, 12),
                FD_TOL,
            );
            assert_close(
                &format!("{tag} c_da"),
                cd.contact_da(),
                da.subrows(nv, 12),
                FD_TOL,
            );
            assert_eq!(
                df.subrows(nv, 12).norm_max(),
                0.0,
                "{tag}: r_C does not depend on f"
            );
        }
    }
}

/// The residuals vanish at the solution of `contact_dynamics` (LWA forces).
#[test]
fn contact_residuals_vanish_at_contact_dynamics_solution() {
    let mut rng = StdRng::seed_from_u64(17);
    for (name, model) in models() {
        let frames = feet(&model);
        let mut data = Data::new(&model);
        let mut cd = ContactDynamicsDerivatives::new(&model, 4);
        let gains = Baumgarte::default();
        for _ in 0..3 {
            let s = random_state(&model, &mut rng);
            forward_kinematics(&model, &mut data, &s.q);
            update_frame_placements(&model, &mut data);
            let p_ref: Vec<Vec3> = frames
                .iter()
                .map(|&f| data.omf[f].trans + Vec3::new(0.01, 0.0, -0.01))
                .collect();
            assert!(
                contact_dynamics(
                    &model, &mut data, &s.q, &s.v, &s.tau, &frames, &p_ref, &gains
                )
                .is_success()
            );
            let a = data.ddq.clone();
            let f: Vec<Vec3> = (0..4)
                .map(|k| Vec3::from_slice(&data.contact.lambda[3 * k..]))
                .collect();
            cd.compute(
                &model,
                &mut data,
                &s.q,
                &s.v,
                &a,
                &s.tau,
                &frames,
                &f,
                &p_ref,
                gains,
                ReferenceFrame::LocalWorldAligned,
            );
            let scale = 1.0 + s.tau.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            for (k, r) in cd
                .id_residual
                .iter()
                .chain(&cd.contact_residual)
                .enumerate()
            {
                assert!(r.abs() <= 1e-8 * scale, "{name}: residual {k} = {r}");
            }
        }
    }
}

#[test]
fn impulse_residual_derivatives_match_finite_differences() {
    let mut rng = StdRng::seed_from_u64(18);
    for (name, model) in models() {
        let frames = feet(&model);
        let mut data = Data::new(&model);
        let mut fd = Data::new(&model);
        let mut id = ImpulseDynamicsDerivatives::new(&model, 4);
        let mut ifd = ImpulseDynamicsDerivatives::new(&model, 4);
        let nv = model.nv;
        for rf in [ReferenceFrame::LocalWorldAligned, ReferenceFrame::Local] {
            let s = random_state(&model, &mut rng);
            let dvel = &s.a;
            id.compute(&model, &mut data, &s.q, &s.v, dvel, &frames, &s.forces, rf);
            let mut res = |q: &[f64], v: &[f64], dv: &[f64], l: &[Vec3], out: &mut [f64]| {
                ifd.compute(&model, &mut fd, q, v, dv, &frames, l, rf);
                out[..nv].copy_from_slice(&ifd.impulse_residual);
                out[nv..].copy_from_slice(&ifd.velocity_residual);
            };
            let m = nv + 12;
            let dq = fd_q(&model, &s.q, m, |q, out| res(q, &s.v, dvel, &s.forces, out));
            let dv = fd_vec(&s.v, m, |v, out| res(&s.q, v, dvel, &s.forces, out));
            let ddv = fd_vec(dvel, m, |x, out| res(&s.q, &s.v, x, &s.forces, out));
            let tag = format!("{name} {rf:?}");
            assert_close(
                &format!("{tag} impulse_dq"),
                id.impulse_dq(),
                dq.subrows(0, nv),
                FD_TOL,
            );
            assert_close(
                &format!("{tag} impulse_ddv"),
                id.impulse_ddv(),
                ddv.subrows(0, nv),
                FD_TOL,
            );
            assert_eq!(
                dv.subrows(0, nv).norm_max(),
                0.0,
                "{tag}: r_I does not depend on v"
            );
            assert_close(
                &format!("{tag} velocity_dq"),
                id.velocity_dq(),
                dq.subrows(nv, 12),
                FD_TOL,
            );
            assert_close(
                &format!("{tag} velocity_dv"),
                id.velocity_dv(),
                dv.subrows(nv, 12),
                FD_TOL,
            );
            assert_close(
                &format!("{tag} velocity_ddv"),
                id.velocity_dv(),
                ddv.subrows(nv, 12),
                FD_TOL,
            );
        }
    }
}

/// `M δv = JᵀΛ` and `J (v + δv) = 0` at the solution of `impulse_dynamics`.
#[test]
fn impulse_residuals_vanish_at_impulse_dynamics_solution() {
    let mut rng = StdRng::seed_from_u64(19);
    for (name, model) in models() {
        let frames = feet(&model);
        let mut data = Data::new(&model);
        let mut id = ImpulseDynamicsDerivatives::new(&model, 4);
        for _ in 0..3 {
            let s = random_state(&model, &mut rng);
            assert!(impulse_dynamics(&model, &mut data, &s.q, &s.v, &frames).is_success());
            let dv = data.ddq.clone();
            let l: Vec<Vec3> = (0..4)
                .map(|k| Vec3::from_slice(&data.contact.lambda[3 * k..]))
                .collect();
            id.compute(
                &model,
                &mut data,
                &s.q,
                &s.v,
                &dv,
                &frames,
                &l,
                ReferenceFrame::LocalWorldAligned,
            );
            for (k, r) in id
                .impulse_residual
                .iter()
                .chain(&id.velocity_residual)
                .enumerate()
            {
                assert!(r.abs() <= 1e-9, "{name}: residual {k} = {r}");
            }
        }
    }
}

#[test]
fn aba_derivatives_with_joint_forces_match_finite_differences() {
    let mut rng = StdRng::seed_from_u64(20);
    for (name, model) in models() {
        let mut data = Data::new(&model);
        let mut fd = Data::new(&model);
        let mut ad = AbaDerivatives::new(&model);
        let nv = model.nv;
        let s = random_state(&model, &mut rng);
        let fext: Vec<Force> = (0..model.njoints)
            .map(|j| {
                Force::new(
                    Vec3::new(1.0, -2.0, 3.0 + j as f64),
                    Vec3::new(0.1, 0.2, -0.3),
                )
            })
            .collect();
        assert!(ad.compute_fext(&model, &mut data, &s.q, &s.v, &s.tau, Some(&fext)));
        let mut f = |q: &[f64], v: &[f64], out: &mut [f64]| {
            assert!(aba_fext(&model, &mut fd, q, v, &s.tau, &fext).is_success());
            out.copy_from_slice(&fd.ddq);
        };
        let dq = fd_q(&model, &s.q, nv, |q, out| f(q, &s.v, out));
        assert_close(
            &format!("{name} fext dddq_dq"),
            ad.dddq_dq(),
            dq.as_ref(),
            FD_TOL,
        );
        let dv = fd_vec(&s.v, nv, |v, out| f(&s.q, v, out));
        assert_close(
            &format!("{name} fext dddq_dv"),
            ad.dddq_dv(),
            dv.as_ref(),
            FD_TOL,
        );
    }
}
