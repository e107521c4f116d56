//! Frame Jacobians and their time derivatives against finite differences through `integrate`.

mod common;

use faer::Mat;
use kairos_rbd::*;

const EPS: f64 = 1e-7;

/// Frames to check: the feet, the trunk and a merged fixed frame.
fn frames(m: &Model) -> Vec<FrameIndex> {
    [
        "FL_foot",
        "FR_foot",
        "RL_foot",
        "RR_foot",
        "trunk",
        "FL_thigh_shoulder",
    ]
    .iter()
    .map(|n| m.frame_id(n).unwrap())
    .collect()
}

#[test]
fn frame_jacobian_matches_placement_finite_differences() {
    for m in common::models() {
        let mut d = Data::new(&m);
        let mut rng = common::rng(10);
        for _ in 0..5 {
            let q = common::random_q(&m, &mut rng);
            compute_joint_jacobians(&m, &mut d, &q);
            update_frame_placements(&m, &mut d);
            for &f in &frames(&m) {
                let base = d.omf[f];
                let mut jl = Mat::zeros(6, m.nv);
                let mut jw = Mat::zeros(6, m.nv);
                let mut ja = Mat::zeros(6, m.nv);
                frame_jacobian(&m, &d, f, ReferenceFrame::Local, jl.as_mut());
                frame_jacobian(&m, &d, f, ReferenceFrame::World, jw.as_mut());
                frame_jacobian(&m, &d, f, ReferenceFrame::LocalWorldAligned, ja.as_mut());
                let mut d2 = Data::new(&m);
                let (mut qp, mut qm, mut e) = (vec![0.0; m.nq], vec![0.0; m.nq], vec![0.0; m.nv]);
                for k in 0..m.nv {
                    e.iter_mut().for_each(|x| *x = 0.0);
                    e[k] = EPS;
                    integrate(&m, &q, &e, &mut qp);
                    e[k] = -EPS;
                    integrate(&m, &q, &e, &mut qm);
                    forward_kinematics(&m, &mut d2, &qp);
                    let mp = update_frame_placement(&m, &mut d2, f);
                    forward_kinematics(&m, &mut d2, &qm);
                    let mm = update_frame_placement(&m, &mut d2, f);
                    // LOCAL twist: log6(M⁻¹ M(q ⊕ ε e_k)) / ε, central.
                    let tw = (joint_configuration::se3_difference(&base, &mp)
                        - joint_configuration::se3_difference(&base, &mm))
                    .scale(0.5 / EPS);
                    // LWA linear part: world velocity of the origin.
                    let dp = (mp.trans - mm.trans) * (0.5 / EPS);
                    for r in 0..6 {
                        let local = tw.get(r);
                        assert!(
                            (jl[(r, k)] - local).abs() < 1e-6,
                            "local {} {} {}",
                            r,
                            k,
                            jl[(r, k)] - local
                        );
                    }
                    for r in 0..3 {
                        assert!((ja[(r, k)] - dp.0[r]).abs() < 1e-6);
                        // World angular = R · local angular; LWA angular is the same.
                        let wang = base.rot * tw.ang;
                        assert!((jw[(r + 3, k)] - wang.0[r]).abs() < 1e-6);
                        assert!((ja[(r + 3, k)] - wang.0[r]).abs() < 1e-6);
                        // World linear = velocity of the point at the world origin.
                        let wl = dp - wang.cross(base.trans);
                        assert!((jw[(r, k)] - wl.0[r]).abs() < 1e-6);
                    }
                }
                // compute_frame_jacobian (support columns only) agrees.
                let mut jc = Mat::zeros(6, m.nv);
                let mut d3 = Data::new(&m);
                compute_frame_jacobian(
                    &m,
                    &mut d3,
                    &q,
                    f,
                    ReferenceFrame::LocalWorldAligned,
                    jc.as_mut(),
                );
                assert!((&jc - &ja).norm_max() < 1e-14);
            }
        }
    }
}

#[test]
fn frame_velocity_is_jacobian_times_v_and_jdot_matches_fd() {
    for m in common::models() {
        let mut d = Data::new(&m);
        let mut rng = common::rng(11);
        for _ in 0..5 {
            let q = common::random_q(&m, &mut rng);
            let v = common::random_vec(m.nv, 2.0, &mut rng);
            let zero = vec![0.0; m.nv];
            compute_joint_jacobians_time_variation(&m, &mut d, &q, &v);
            forward_kinematics_acc(&m, &mut d, &q, &v, &zero);
            for &f in &frames(&m) {
                for rf in [
                    ReferenceFrame::Local,
                    ReferenceFrame::World,
                    ReferenceFrame::LocalWorldAligned,
                ] {
                    let mut j = Mat::zeros(6, m.nv);
                    let mut dj = Mat::zeros(6, m.nv);
                    frame_jacobian(&m, &d, f, rf, j.as_mut());
                    frame_jacobian_time_variation(&m, &d, f, rf, dj.as_mut());
                    let vf = frame_velocity(&m, &d, f, rf).to_array();
                    let af = frame_acceleration(&m, &d, f, rf).to_array();
                    for r in 0..6 {
                        let jv: f64 = (0..m.nv).map(|c| j[(r, c)] * v[c]).sum();
                        assert!((jv - vf[r]).abs() < 1e-12, "J v != frame velocity");
                        if rf != ReferenceFrame::LocalWorldAligned {
                            // The spatial acceleration at a = 0 is J̇ v in LOCAL and WORLD.
                            let djv: f64 = (0..m.nv).map(|c| dj[(r, c)] * v[c]).sum();
                            assert!(
                                (djv - af[r]).abs() < 1e-10,
                                "{rf:?} row {r}: {djv} vs {}",
                                af[r]
                            );
                        }
                    }
                    if rf == ReferenceFrame::LocalWorldAligned {
                        // LWA: J̇ v (linear) is the classical acceleration at a = 0.
                        let ac = frame_classical_acceleration(&m, &d, f, rf);
                        for r in 0..3 {
                            let djv: f64 = (0..m.nv).map(|c| dj[(r, c)] * v[c]).sum();
                            assert!((djv - ac.lin.0[r]).abs() < 1e-10);
                        }
                    }
                    // J̇ against a finite difference of J along t ↦ q ⊕ t v.
                    let mut dfd = Data::new(&m);
                    let (mut qp, mut qm) = (vec![0.0; m.nq], vec![0.0; m.nq]);
                    let vp: Vec<f64> = v.iter().map(|x| x * EPS).collect();
                    let vm: Vec<f64> = v.iter().map(|x| -x * EPS).collect();
                    integrate(&m, &q, &vp, &mut qp);
                    integrate(&m, &q, &vm, &mut qm);
                    let (mut jp, mut jm) = (Mat::zeros(6, m.nv), Mat::zeros(6, m.nv));
                    compute_joint_jacobians(&m, &mut dfd, &qp);
                    frame_jacobian(&m, &dfd, f, rf, jp.as_mut());
                    compute_joint_jacobians(&m, &mut dfd, &qm);
                    frame_jacobian(&m, &dfd, f, rf, jm.as_mut());
                    let fd = (&jp - &jm) * faer::Scale(0.5 / EPS);
                    assert!(
                        (&fd - &dj).norm_max() < 1e-6,
                        "{rf:?}: {}",
                        (&fd - &dj).norm_max()
                    );
                }
            }
        }
    }
}

#[test]
fn com_jacobian_and_velocity() {
    for m in common::models() {
        let mut d = Data::new(&m);
        let mut rng = common::rng(12);
        let q = common::random_q(&m, &mut rng);
        let v = common::random_vec(m.nv, 2.0, &mut rng);
        let jc = jacobian_center_of_mass(&m, &mut d, &q).clone();
        let c0 = d.com[0];
        // Brute-force com.
        forward_kinematics(&m, &mut d, &q);
        let mut acc = Vec3::ZERO;
        for i in 1..m.njoints {
            acc += d.omi[i].act_point(m.inertias[i].com) * m.inertias[i].mass;
        }
        assert!((acc * (1.0 / m.total_mass()) - c0).max_abs() < 1e-14);
        let (_, vc) = center_of_mass_vel(&m, &mut d, &q, &v);
        for r in 0..3 {
            let jv: f64 = (0..m.nv).map(|c| jc[(r, c)] * v[c]).sum();
            assert!((jv - vc.0[r]).abs() < 1e-12);
        }
        // Jcom vs FD of com through integrate.
        let (mut qp, mut qm, mut e) = (vec![0.0; m.nq], vec![0.0; m.nq], vec![0.0; m.nv]);
        for k in 0..m.nv {
            e.iter_mut().for_each(|x| *x = 0.0);
            e[k] = EPS;
            integrate(&m, &q, &e, &mut qp);
            e[k] = -EPS;
            integrate(&m, &q, &e, &mut qm);
            let cp = center_of_mass(&m, &mut d, &qp);
            let cm = center_of_mass(&m, &mut d, &qm);
            let fd = (cp - cm) * (0.5 / EPS);
            for r in 0..3 {
                assert!((fd.0[r] - jc[(r, k)]).abs() < 1e-7);
            }
        }
    }
}
