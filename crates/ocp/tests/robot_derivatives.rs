//! The analytical derivative queries of `RobotModel` (for the fast stage
//! evaluation) against central finite differences at random A1 states, with
//! forces in LOCAL and in world-aligned axes.

#![allow(clippy::needless_range_loop)] // index arithmetic over blocks reads clearer

mod common;

use common::*;
use kairos_ocp::contact::{ContactMask, MAX_CONTACTS};
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::robot::{ContactKinematics, EqLinearization, RobotModel};
use kairos_rbd::RootJoint;

const H: f64 = 1e-6;
const NV: usize = 18;

fn random_state(r: &RbdRobot, rng: &mut Lcg) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let q0 = standing_q(true);
    let dq: Vec<f64> = (0..NV).map(|_| 0.4 * rng.uniform()).collect();
    let mut q = q0.clone();
    r.integrate(&q0, &dq, &mut q);
    let v = (0..NV).map(|_| rng.uniform()).collect();
    let a = (0..NV).map(|_| 3.0 * rng.uniform()).collect();
    let f = (0..12).map(|_| 20.0 * rng.uniform()).collect();
    (q, v, a, f)
}

/// Checks `an` (rows × NV, row-major) against central differences of `fun` along e_k.
fn check(name: &str, an: &[f64], rows: usize, mut fun: impl FnMut(usize, f64) -> Vec<f64>) {
    for k in 0..NV {
        let (p, m) = (fun(k, H), fun(k, -H));
        for i in 0..rows {
            let fd = (p[i] - m[i]) / (2.0 * H);
            let x = an[i * NV + k];
            assert!(
                (fd - x).abs() <= 1e-5 * (1.0 + fd.abs()),
                "{name}[{i}, {k}]: analytic {x:e}, fd {fd:e}"
            );
        }
    }
}

fn plus(r: &RbdRobot, q: &[f64], k: usize, h: f64) -> Vec<f64> {
    let mut d = vec![0.0; NV];
    d[k] = h;
    let mut out = vec![0.0; q.len()];
    r.integrate(q, &d, &mut out);
    out
}

/// LOCAL forces from world-aligned ones at q.
fn to_local(r: &RbdRobot, q: &[f64], mask: ContactMask, f: &[f64]) -> Vec<f64> {
    let mut d = r.new_data();
    let mut kin = [ContactKinematics::default(); MAX_CONTACTS];
    let z = vec![0.0; NV];
    r.contact_kinematics(&mut d, q, &z, &z, mask, &mut kin);
    let mut out = vec![0.0; f.len()];
    for (k, c) in mask.iter().enumerate() {
        let rot = kin[c].rotation;
        for a in 0..3 {
            out[3 * k + a] = (0..3).map(|b| rot[b][a] * f[3 * k + b]).sum();
        }
    }
    out
}

#[test]
fn lifted_and_impulse_linearizations_match_fd() {
    let r = a1(RootJoint::FreeFlyer, &FEET);
    let mut rng = Lcg(5);
    let mask = ContactMask::from_indices(&[0, 2, 3]);
    let nf = 9;
    let (kp, kv) = (400.0, 40.0);
    let mut p_ref = [[0.0; 3]; MAX_CONTACTS];
    for p in p_ref.iter_mut() {
        *p = [
            0.1 * rng.uniform(),
            0.1 * rng.uniform(),
            0.01 * rng.uniform(),
        ];
    }
    for world in [false, true] {
        let (q, v, a, f) = random_state(&r, &mut rng);
        let f = f[..nf].to_vec();
        let mut d = r.new_data();
        let mut eq = EqLinearization::new(NV, 12);
        // Reference residuals from the plain queries.
        let lifted = |q: &[f64], v: &[f64], a: &[f64], f: &[f64]| -> Vec<f64> {
            let mut d = r.new_data();
            let fl = if world {
                to_local(&r, q, mask, f)
            } else {
                f.to_vec()
            };
            let mut out = vec![0.0; NV + nf];
            r.rnea(&mut d, q, v, a, mask, &fl, true, &mut out[..NV]);
            let mut kin = [ContactKinematics::default(); MAX_CONTACTS];
            r.contact_kinematics(&mut d, q, v, a, mask, &mut kin);
            for (k, c) in mask.iter().enumerate() {
                for x in 0..3 {
                    out[NV + 3 * k + x] = kin[c].acceleration[x]
                        + kv * kin[c].velocity[x]
                        + kp * (kin[c].position[x] - p_ref[c][x]);
                }
            }
            out
        };
        r.lifted_linearization(&mut d, &q, &v, &a, mask, &f, kp, kv, &p_ref, world, &mut eq);
        let r0 = lifted(&q, &v, &a, &f);
        for i in 0..NV {
            assert!(
                (r0[i] - eq.id[i]).abs() < 1e-9 * (1.0 + r0[i].abs()),
                "id value"
            );
        }
        for i in 0..nf {
            assert!(
                (r0[NV + i] - eq.c[i]).abs() < 1e-9 * (1.0 + r0[NV + i].abs()),
                "c value"
            );
        }
        let mut id_q = eq.id_dq[..NV * NV].to_vec();
        id_q.extend_from_slice(&eq.c_dq[..nf * NV]);
        check("lifted ∂/∂q", &id_q, NV + nf, |k, h| {
            lifted(&plus(&r, &q, k, h), &v, &a, &f)
        });
        let mut id_v = eq.id_dv[..NV * NV].to_vec();
        id_v.extend_from_slice(&eq.c_dv[..nf * NV]);
        check("lifted ∂/∂v", &id_v, NV + nf, |k, h| {
            let mut vp = v.clone();
            vp[k] += h;
            lifted(&q, &vp, &a, &f)
        });
        let mut id_a = eq.m[..NV * NV].to_vec();
        id_a.extend_from_slice(&eq.jc[..nf * NV]);
        check("lifted ∂/∂a", &id_a, NV + nf, |k, h| {
            let mut ap = a.clone();
            ap[k] += h;
            lifted(&q, &v, &ap, &f)
        });
        // ∂ID/∂f = −jfᵀ: column c of the FD in f against −jf row c.
        for c in 0..nf {
            let (mut fp, mut fm) = (f.clone(), f.clone());
            fp[c] += H;
            fm[c] -= H;
            let (p, m) = (lifted(&q, &v, &a, &fp), lifted(&q, &v, &a, &fm));
            for i in 0..NV {
                let fd = (p[i] - m[i]) / (2.0 * H);
                let x = -eq.jf[c * NV + i];
                assert!(
                    (fd - x).abs() <= 1e-6 * (1.0 + fd.abs()),
                    "∂ID/∂f[{i}, {c}]"
                );
            }
        }

        // Impulses: E = [M δv − JᵀΛ; J(v + δv)].
        let impulse = |q: &[f64], v: &[f64], dv: &[f64], lam: &[f64]| -> Vec<f64> {
            let mut d = r.new_data();
            let ll = if world {
                to_local(&r, q, mask, lam)
            } else {
                lam.to_vec()
            };
            let z = vec![0.0; NV];
            let mut out = vec![0.0; NV + nf];
            r.rnea(&mut d, q, &z, dv, mask, &ll, false, &mut out[..NV]);
            let vp: Vec<f64> = (0..NV).map(|j| v[j] + dv[j]).collect();
            let mut kin = [ContactKinematics::default(); MAX_CONTACTS];
            r.contact_kinematics(&mut d, q, &vp, &z, mask, &mut kin);
            for (k, c) in mask.iter().enumerate() {
                out[NV + 3 * k..NV + 3 * k + 3].copy_from_slice(&kin[c].velocity);
            }
            out
        };
        r.impulse_linearization(&mut d, &q, &v, &a, mask, &f, world, &mut eq);
        let r0 = impulse(&q, &v, &a, &f);
        for i in 0..NV + nf {
            let x = if i < NV { eq.id[i] } else { eq.c[i - NV] };
            assert!(
                (r0[i] - x).abs() < 1e-9 * (1.0 + r0[i].abs()),
                "impulse value {i}"
            );
        }
        let mut iq = eq.id_dq[..NV * NV].to_vec();
        iq.extend_from_slice(&eq.c_dq[..nf * NV]);
        check("impulse ∂/∂q", &iq, NV + nf, |k, h| {
            impulse(&plus(&r, &q, k, h), &v, &a, &f)
        });
        let mut iv = vec![0.0; NV * NV];
        iv.extend_from_slice(&eq.c_dv[..nf * NV]);
        check("impulse ∂/∂v", &iv, NV + nf, |k, h| {
            let mut vp = v.clone();
            vp[k] += h;
            impulse(&q, &vp, &a, &f)
        });
        let mut idv = eq.m[..NV * NV].to_vec();
        idv.extend_from_slice(&eq.jc[..nf * NV]);
        check("impulse ∂/∂δv", &idv, NV + nf, |k, h| {
            let mut ap = a.clone();
            ap[k] += h;
            impulse(&q, &v, &ap, &f)
        });
    }
}

#[test]
fn kinematic_jacobians_match_fd() {
    let r = a1(RootJoint::FreeFlyer, &FEET);
    let mut rng = Lcg(9);
    let (q, v, _, _) = random_state(&r, &mut rng);
    let mut d = r.new_data();
    let mask = ContactMask::from_indices(&[0, 1, 2, 3]);
    let (mut jl, mut ja) = (vec![0.0; 12 * NV], vec![0.0; 12 * NV]);
    let mut kin = [ContactKinematics::default(); MAX_CONTACTS];
    r.contact_jacobians(&mut d, &q, mask, &mut jl, &mut ja, &mut kin);
    let z = vec![0.0; NV];
    let kin_at = |q: &[f64]| {
        let mut d = r.new_data();
        let mut k = [ContactKinematics::default(); MAX_CONTACTS];
        r.contact_kinematics(&mut d, q, &z, &z, mask, &mut k);
        k
    };
    check("contact ∂p/∂q", &jl, 12, |k, h| {
        let kk = kin_at(&plus(&r, &q, k, h));
        (0..12).map(|i| kk[i / 3].position[i % 3]).collect()
    });
    // LOCAL angular Jacobian: Rᵀ R(q ⊕ δ) ≈ I + [J_ang δ]×.
    check("contact J_ang", &ja, 12, |k, h| {
        let kk = kin_at(&plus(&r, &q, k, h));
        let mut out = vec![0.0; 12];
        for c in 0..4 {
            let (r0, r1) = (kin[c].rotation, kk[c].rotation);
            let m = |i: usize, j: usize| (0..3).map(|x| r0[x][i] * r1[x][j]).sum::<f64>();
            out[3 * c] = 0.5 * (m(2, 1) - m(1, 2));
            out[3 * c + 1] = 0.5 * (m(0, 2) - m(2, 0));
            out[3 * c + 2] = 0.5 * (m(1, 0) - m(0, 1));
        }
        out
    });
    let frame = r.contact_frames[1];
    let mut j3 = vec![0.0; 3 * NV];
    let p = r.frame_position_jacobian(&mut d, &q, frame, &mut j3);
    assert_eq!(p, r.frame_position(&mut r.new_data(), &q, frame));
    check("frame ∂p/∂q", &j3, 3, |k, h| {
        r.frame_position(&mut r.new_data(), &plus(&r, &q, k, h), frame)
            .to_vec()
    });
    let c = r.com_jacobian(&mut d, &q, &mut j3);
    let c0 = r.com(&mut r.new_data(), &q);
    for a in 0..3 {
        assert!((c[a] - c0[a]).abs() < 1e-12, "com value");
    }
    check("com ∂c/∂q", &j3, 3, |k, h| {
        r.com(&mut r.new_data(), &plus(&r, &q, k, h)).to_vec()
    });
    // Lie-group Jacobians.
    let mut q1 = vec![0.0; 19];
    r.integrate(&q, &v, &mut q1);
    let mut dm = vec![0.0; NV * NV];
    for wrt_q1 in [false, true] {
        r.d_difference(&q, &q1, wrt_q1, &mut dm);
        check("d_difference", &dm, NV, |k, h| {
            let mut out = vec![0.0; NV];
            if wrt_q1 {
                r.difference(&q, &plus(&r, &q1, k, h), &mut out);
            } else {
                r.difference(&plus(&r, &q, k, h), &q1, &mut out);
            }
            out
        });
    }
    for wrt_v in [false, true] {
        r.d_integrate(&q, &v, wrt_v, &mut dm);
        // Differences are taken in the tangent space at q ⊕ v.
        check("d_integrate", &dm, NV, |k, h| {
            let mut qp = vec![0.0; 19];
            if wrt_v {
                let mut vp = v.clone();
                vp[k] += h;
                r.integrate(&q, &vp, &mut qp);
            } else {
                r.integrate(&plus(&r, &q, k, h), &v, &mut qp);
            }
            let mut out = vec![0.0; NV];
            r.difference(&q1, &qp, &mut out);
            out
        });
    }
}

/// The E rows of a test matrix: after two spare rows.
fn eq_rows(buf: &mut [f64], ld: usize, c: [usize; 4]) -> kairos_ocp::robot::EqRows<'_> {
    kairos_ocp::robot::EqRows {
        buf: &mut buf[2 * ld..],
        ld,
        cq: c[0],
        cv: c[1],
        ca: c[2],
        cf: c[3],
    }
}

/// The blocks that `lifted_linearization_rows`, `d_difference_rows` and
/// `contact_angular_jacobians` write straight into a Jacobian's rows (only where they can be
/// nonzero) equal, bit for bit, the whole matrices of `lifted_linearization`, `d_difference`
/// and `contact_jacobians` copied there, on one matrix reused over changing states, masks and
/// calls (the rows left unwritten must stay zero). The one exception is the sign of zeros:
/// the copy of `−jfᵀ` writes −0 where jf is 0, the direct rows leave +0.
#[test]
fn written_rows_equal_the_copied_matrices_bit_for_bit() {
    let r = a1(RootJoint::FreeFlyer, &FEET);
    let mut rng = Lcg(17);
    let (kp, kv) = (400.0, 40.0);
    let p_ref = [[0.05, -0.02, 0.01]; MAX_CONTACTS];
    let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    // Columns [q | v | gap | a | f] with an offset, rows [ID; contacts] after two spare rows.
    let (cq, cv, ca) = (1, 1 + NV, 3 + 2 * NV);
    let cf = ca + NV;
    let ld = cf + 12 + 2;
    for mask in [
        ContactMask::from_indices(&[0, 1, 2, 3]),
        ContactMask::from_indices(&[1, 3]),
        ContactMask::from_indices(&[]),
    ] {
        let nf = 3 * mask.count();
        let mut direct = vec![0.0; (2 + NV + 12) * ld];
        let mut d = r.new_data();
        let mut eq = EqLinearization::new(NV, 12);
        for _ in 0..4 {
            let (q, v, a, f) = random_state(&r, &mut rng);
            r.lifted_linearization_rows(
                &mut d,
                &q,
                &v,
                &a,
                mask,
                &f[..nf],
                kp,
                kv,
                &p_ref,
                false,
                &mut eq,
                eq_rows(&mut direct, ld, [cq, cv, ca, cf]),
            );
            let (id, c) = (eq.id.clone(), eq.c[..nf].to_vec());
            let mut copied = vec![0.0; direct.len()];
            let mut eq2 = EqLinearization::new(NV, 12);
            r.lifted_linearization(
                &mut r.new_data(),
                &q,
                &v,
                &a,
                mask,
                &f[..nf],
                kp,
                kv,
                &p_ref,
                false,
                &mut eq2,
            );
            eq_rows(&mut copied, ld, [cq, cv, ca, cf]).write(&eq2, true);
            let diff: Vec<(usize, usize, f64, f64)> = (0..direct.len())
                .filter(|&i| direct[i].to_bits() != copied[i].to_bits() && direct[i] != 0.0)
                .map(|i| (i / ld, i % ld, direct[i], copied[i]))
                .take(8)
                .collect();
            assert!(
                diff.is_empty(),
                "E rows, mask {mask:?}: (row, col, direct, copied) {diff:?}"
            );
            assert_eq!(bits(&id), bits(&eq2.id), "ID values");
            assert_eq!(bits(&c), bits(&eq2.c[..nf]), "contact values");

            let (q1, ..) = random_state(&r, &mut rng);
            let (mut dm_rows, mut dm_copy) = (vec![0.0; NV * ld], vec![0.0; NV * ld]);
            let mut scratch = vec![0.0; NV * NV];
            let (mut dq0, mut dq0_ref) = (vec![0.0; NV * NV], vec![0.0; NV * NV]);
            r.d_difference_rows(&q1, &q, Some(&mut dq0), &mut dm_rows, ld, cq, &mut scratch);
            r.d_difference_both(&q1, &q, &mut dq0_ref, &mut scratch);
            for i in 0..NV {
                dm_copy[i * ld + cq..i * ld + cq + NV]
                    .copy_from_slice(&scratch[i * NV..(i + 1) * NV]);
            }
            assert_eq!(bits(&dm_rows), bits(&dm_copy), "d_difference rows");
            assert_eq!(bits(&dq0), bits(&dq0_ref), "d_difference w.r.t. q0");

            let mut kin = [ContactKinematics::default(); MAX_CONTACTS];
            let mut kin2 = kin;
            let (mut ang, mut ang2, mut lin) =
                (vec![0.0; 36 * NV], vec![0.0; 36 * NV], vec![0.0; 36 * NV]);
            r.contact_angular_jacobians(&mut d, &q, mask, &mut ang, &mut kin, &mut lin);
            r.contact_jacobians(&mut r.new_data(), &q, mask, &mut lin, &mut ang2, &mut kin2);
            assert_eq!(bits(&ang), bits(&ang2), "angular Jacobians");
            assert_eq!(kin, kin2, "contact placements");
        }
    }
}
