//! Analytical derivatives against central finite differences taken through `integrate`
//! (q ⊕ ε e_k), on the A1 with a free-flyer root and with a fixed base.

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
