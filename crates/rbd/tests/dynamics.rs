//! Cross-algorithm identities: RNEA, CRBA, ABA, NLE, gravity, contact and impulse dynamics.

mod common;

use faer::Mat;
use kairos_rbd::*;

fn feet(m: &Model) -> Vec<FrameIndex> {
    ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]
        .iter()
        .map(|n| m.frame_id(n).unwrap())
        .collect()
}

fn matvec(m: &Mat<f64>, x: &[f64]) -> Vec<f64> {
    (0..m.nrows())
        .map(|r| (0..m.ncols()).map(|c| m[(r, c)] * x[c]).sum())
        .collect()
}

#[test]
fn aba_inverts_rnea() {
    for m in common::models() {
        let mut d = Data::new(&m);
        let mut rng = common::rng(20);
        for _ in 0..20 {
            let q = common::random_q(&m, &mut rng);
            let v = common::random_vec(m.nv, 2.0, &mut rng);
            let a = common::random_vec(m.nv, 5.0, &mut rng);
            let tau = rnea(&m, &mut d, &q, &v, &a).to_vec();
            assert!(aba(&m, &mut d, &q, &v, &tau).is_success());
            assert!(
                common::max_abs_diff(&d.ddq, &a) < 1e-10,
                "{}",
                common::max_abs_diff(&d.ddq, &a)
            );
            // With external forces too.
            let fext: Vec<Force> = (0..m.njoints)
                .map(|i| {
                    Force::new(
                        Vec3::new(i as f64, -1.0, 2.0),
                        Vec3::new(0.1, 0.2, -0.3 * i as f64),
                    )
                })
                .collect();
            let tau = rnea_fext(&m, &mut d, &q, &v, &a, &fext).to_vec();
            assert!(aba_fext(&m, &mut d, &q, &v, &tau, &fext).is_success());
            assert!(common::max_abs_diff(&d.ddq, &a) < 1e-10);
        }
    }
}

#[test]
fn crba_columns_from_rnea_and_symmetry() {
    for m in common::models() {
        let mut d = Data::new(&m);
        let mut rng = common::rng(21);
        for _ in 0..10 {
            let q = common::random_q(&m, &mut rng);
            let mm = crba(&m, &mut d, &q).clone();
            let g = compute_generalized_gravity(&m, &mut d, &q).to_vec();
            let zero = vec![0.0; m.nv];
            for c in 0..m.nv {
                let mut e = zero.clone();
                e[c] = 1.0;
                let t = rnea(&m, &mut d, &q, &zero, &e).to_vec();
                for r in 0..m.nv {
                    assert!((t[r] - g[r] - mm[(r, c)]).abs() < 1e-12, "M[{r},{c}]");
                    assert_eq!(mm[(r, c)], mm[(c, r)]);
                }
            }
            // M⁻¹ M = 1.
            let minv = compute_minverse(&m, &mut d, &q).unwrap().clone();
            let prod = &minv * &mm;
            let id = Mat::<f64>::identity(m.nv, m.nv);
            assert!((&prod - &id).norm_max() < 1e-9);
        }
    }
}

#[test]
fn nle_and_gravity_are_rnea_special_cases() {
    for m in common::models() {
        let mut d = Data::new(&m);
        let mut rng = common::rng(22);
        let zero = vec![0.0; m.nv];
        for _ in 0..10 {
            let q = common::random_q(&m, &mut rng);
            let v = common::random_vec(m.nv, 2.0, &mut rng);
            let r = rnea(&m, &mut d, &q, &v, &zero).to_vec();
            let n = non_linear_effects(&m, &mut d, &q, &v).to_vec();
            assert!(common::max_abs_diff(&r, &n) < 1e-12);
            let r0 = rnea(&m, &mut d, &q, &zero, &zero).to_vec();
            let g = compute_generalized_gravity(&m, &mut d, &q).to_vec();
            assert!(common::max_abs_diff(&r0, &g) < 1e-12);
            // A resting free-floating body needs base force m g: the first generalized force is
            // the total weight projected on the base axes.
            if m.has_free_flyer() {
                let w = Vec3::new(g[0], g[1], g[2]).norm();
                assert!((w - 9.81 * m.total_mass()).abs() < 1e-9);
            }
        }
    }
}

#[test]
fn rnea_with_frame_forces_matches_jacobian_transpose() {
    for m in common::models() {
        let mut d = Data::new(&m);
        let mut rng = common::rng(23);
        let fr = feet(&m);
        for _ in 0..5 {
            let q = common::random_q(&m, &mut rng);
            let v = common::random_vec(m.nv, 2.0, &mut rng);
            let a = common::random_vec(m.nv, 5.0, &mut rng);
            let forces: Vec<Vec3> = (0..4)
                .map(|k| Vec3::new(1.0 + k as f64, -2.0, 30.0))
                .collect();
            let tau0 = rnea(&m, &mut d, &q, &v, &a).to_vec();
            for rf in [ReferenceFrame::Local, ReferenceFrame::LocalWorldAligned] {
                let tau = rnea_frame_forces(&m, &mut d, &q, &v, &a, &fr, &forces, rf).to_vec();
                compute_joint_jacobians(&m, &mut d, &q);
                let mut expect = tau0.clone();
                for (k, &f) in fr.iter().enumerate() {
                    let mut j = Mat::zeros(3, m.nv);
                    frame_jacobian(&m, &d, f, rf, j.as_mut());
                    for c in 0..m.nv {
                        expect[c] -= (0..3).map(|r| j[(r, c)] * forces[k].0[r]).sum::<f64>();
                    }
                }
                assert!(common::max_abs_diff(&tau, &expect) < 1e-10, "{rf:?}");
            }
        }
    }
}

#[test]
fn contact_dynamics_satisfies_constraints_and_inverse_dynamics() {
    for m in common::models() {
        let mut d = Data::new(&m);
        let mut rng = common::rng(24);
        let fr = feet(&m);
        for _ in 0..10 {
            let q = common::random_q(&m, &mut rng);
            let v = common::random_vec(m.nv, 2.0, &mut rng);
            let tau = common::random_vec(m.nv, 20.0, &mut rng);
            forward_kinematics(&m, &mut d, &q);
            update_frame_placements(&m, &mut d);
            let p_ref: Vec<Vec3> = fr
                .iter()
                .map(|&f| d.omf[f].trans + Vec3::new(0.01, -0.01, 0.005))
                .collect();
            for nc in [1usize, 2, 4] {
                if !m.has_free_flyer() && nc == 4 {
                    // 12 constraints on 12 dofs: still fine, keep it.
                }
                let frames = &fr[..nc];
                let bg = Baumgarte::default();
                let st = contact_dynamics(&m, &mut d, &q, &v, &tau, frames, &p_ref[..nc], &bg);
                assert!(st.is_success(), "{st:?}");
                let ddq = d.ddq.clone();
                let lambda = d.contact.lambda[..3 * nc].to_vec();
                // Inverse dynamics with the contact forces gives back τ.
                let forces: Vec<Vec3> = (0..nc)
                    .map(|k| Vec3::from_slice(&lambda[3 * k..]))
                    .collect();
                let t = rnea_frame_forces(
                    &m,
                    &mut d,
                    &q,
                    &v,
                    &ddq,
                    frames,
                    &forces,
                    ReferenceFrame::LocalWorldAligned,
                )
                .to_vec();
                assert!(
                    common::max_abs_diff(&t, &tau) < 1e-8,
                    "ID residual {}",
                    common::max_abs_diff(&t, &tau)
                );
                // Contact acceleration + Baumgarte = 0: classical LWA acceleration with ddq.
                forward_kinematics_acc(&m, &mut d, &q, &v, &ddq);
                update_frame_placements(&m, &mut d);
                for (k, &f) in frames.iter().enumerate() {
                    let ac =
                        frame_classical_acceleration(&m, &d, f, ReferenceFrame::LocalWorldAligned)
                            .lin;
                    let vf = frame_velocity(&m, &d, f, ReferenceFrame::LocalWorldAligned).lin;
                    let c = ac + vf * bg.kv + (d.omf[f].trans - p_ref[k]) * bg.kp;
                    assert!(c.max_abs() < 1e-8, "contact {k}: {c:?}");
                }
            }
        }
    }
}

#[test]
fn impulse_dynamics_zeroes_contact_velocity() {
    for m in common::models() {
        let mut d = Data::new(&m);
        let mut rng = common::rng(25);
        let fr = feet(&m);
        for _ in 0..10 {
            let q = common::random_q(&m, &mut rng);
            let v = common::random_vec(m.nv, 2.0, &mut rng);
            for nc in [1usize, 2, 4] {
                let st = impulse_dynamics(&m, &mut d, &q, &v, &fr[..nc]);
                assert!(st.is_success());
                let dv = d.ddq.clone();
                let lam = d.contact.lambda[..3 * nc].to_vec();
                let vplus: Vec<f64> = v.iter().zip(&dv).map(|(a, b)| a + b).collect();
                forward_kinematics_vel(&m, &mut d, &q, &vplus);
                for &f in &fr[..nc] {
                    let vf = frame_velocity(&m, &d, f, ReferenceFrame::LocalWorldAligned).lin;
                    assert!(vf.max_abs() < 1e-10, "{vf:?}");
                }
                // M δv = Jᵀ Λ.
                let mm = crba(&m, &mut d, &q).clone();
                let lhs = matvec(&mm, &dv);
                compute_joint_jacobians(&m, &mut d, &q);
                let mut rhs = vec![0.0; m.nv];
                for (k, &f) in fr[..nc].iter().enumerate() {
                    let mut j = Mat::zeros(3, m.nv);
                    frame_jacobian(&m, &d, f, ReferenceFrame::LocalWorldAligned, j.as_mut());
                    for c in 0..m.nv {
                        rhs[c] += (0..3).map(|r| j[(r, c)] * lam[3 * k + r]).sum::<f64>();
                    }
                }
                assert!(common::max_abs_diff(&lhs, &rhs) < 1e-9);
            }
        }
    }
}

#[test]
#[should_panic(expected = "wrong size of `q`")]
fn wrong_configuration_size_panics() {
    let m = common::a1(RootJoint::FreeFlyer);
    let mut d = Data::new(&m);
    let q = vec![0.0; m.nq - 1];
    let v = vec![0.0; m.nv];
    rnea(&m, &mut d, &q, &v, &v);
}

#[test]
#[should_panic(expected = "data is not consistent with model")]
fn data_of_another_model_panics() {
    let m = common::a1(RootJoint::FreeFlyer);
    let fixed = common::a1(RootJoint::Fixed);
    let mut d = Data::new(&fixed);
    let mut q = vec![0.0; m.nq];
    neutral(&m, &mut q);
    forward_kinematics(&m, &mut d, &q);
}

#[test]
fn redundant_contacts_report_a_singular_schur_complement() {
    let m = common::a1(RootJoint::FreeFlyer);
    let mut d = Data::new(&m);
    let mut q = vec![0.0; m.nq];
    neutral(&m, &mut q);
    let v = vec![0.0; m.nv];
    let f = m.frame_id("FL_foot").unwrap();
    // The same contact twice: J M⁻¹ Jᵀ is singular.
    let st = impulse_dynamics(&m, &mut d, &q, &v, &[f, f]);
    assert!(
        matches!(st, DynamicsStatus::SchurNotPositiveDefinite { .. }),
        "{st:?}"
    );
}

/// RNEA with point forces reading the placements left in the data by forward kinematics at q
/// equals the full pass bit for bit; placements left from another q give another result (so
/// they are read, not recomputed).
#[test]
fn rnea_with_placements_in_data_equals_the_full_pass() {
    for m in common::models() {
        let frames = if m.has_free_flyer() { feet(&m) } else { vec![] };
        let mut d = Data::new(&m);
        let mut rng = common::rng(21);
        for _ in 0..20 {
            let q = common::random_q(&m, &mut rng);
            let q_other = common::random_q(&m, &mut rng);
            let v = common::random_vec(m.nv, 2.0, &mut rng);
            let a = common::random_vec(m.nv, 5.0, &mut rng);
            let forces: Vec<Vec3> = frames
                .iter()
                .map(|_| Vec3::from_slice(&common::random_vec(3, 30.0, &mut rng)))
                .collect();
            let rf = ReferenceFrame::Local;
            let full = rnea_frame_forces(&m, &mut d, &q, &v, &a, &frames, &forces, rf).to_vec();
            forward_kinematics(&m, &mut d, &q);
            let read = rnea_frame_forces_with_placements(
                &m,
                &mut d,
                &q,
                &v,
                &a,
                &frames,
                &forces,
                rf,
                Placements::InData,
            )
            .to_vec();
            assert!(
                full.iter()
                    .zip(&read)
                    .all(|(x, y)| x.to_bits() == y.to_bits())
            );
            forward_kinematics(&m, &mut d, &q_other);
            let stale = rnea_frame_forces_with_placements(
                &m,
                &mut d,
                &q,
                &v,
                &a,
                &frames,
                &forces,
                rf,
                Placements::InData,
            );
            assert!(common::max_abs_diff(stale, &full) > 1e-6);
        }
    }
}
