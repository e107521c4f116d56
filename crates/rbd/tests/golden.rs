//! Every algorithm and derivative against Pinocchio golden values (`crates/rbd/fixtures/`,
//! written by `tools/golden/generate.py` with the `pin` wheel; version in each file's `meta`).
//!
//! Joints and frames are mapped by name. Tolerance: `|x − x_pin| ≤ 1e-9 · max(1, ‖x_pin‖∞)`
//! per compared array.

use std::collections::HashMap;

use faer::{Mat, MatRef};
use kairos_rbd::*;
use serde_json::Value;

const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");
const TOL: f64 = 1e-9;

struct Fixture {
    name: &'static str,
    model: Model,
    json: Value,
    /// Pinocchio v index → kairos v index.
    pv: Vec<usize>,
    /// Pinocchio q index → kairos q index.
    pq: Vec<usize>,
    /// Pinocchio joint index (1-based) → kairos joint index.
    pj: Vec<usize>,
    /// Pinocchio frame index → kairos frame index.
    pf: Vec<usize>,
}

fn load(name: &'static str, root: RootJoint) -> Fixture {
    let path = format!("{}/fixtures/{name}.json", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let json: Value = serde_json::from_str(&text).unwrap();
    let model = Model::from_urdf_file(URDF, root).unwrap();
    assert_eq!(
        json["nq"].as_u64().unwrap() as usize,
        model.nq,
        "{name}: nq"
    );
    assert_eq!(
        json["nv"].as_u64().unwrap() as usize,
        model.nv,
        "{name}: nv"
    );
    let (mut pv, mut pq) = (vec![usize::MAX; model.nv], vec![usize::MAX; model.nq]);
    let mut pj = vec![0];
    for j in json["joints"].as_array().unwrap() {
        let jname = j["name"].as_str().unwrap();
        let k = model
            .joint_id(jname)
            .unwrap_or_else(|_| panic!("{name}: joint {jname} missing"));
        let jm = &model.joints[k];
        assert_eq!(
            jm.kind.short_name(),
            j["type"].as_str().unwrap(),
            "{name}: joint {jname} type"
        );
        for r in 0..jm.nv() {
            pv[j["idx_v"].as_u64().unwrap() as usize + r] = jm.idx_v + r;
        }
        for r in 0..jm.nq() {
            pq[j["idx_q"].as_u64().unwrap() as usize + r] = jm.idx_q + r;
        }
        pj.push(k);
    }
    let pf = json["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            let fname = f["name"].as_str().unwrap();
            model
                .frame_id(fname)
                .unwrap_or_else(|_| panic!("{name}: frame {fname} missing"))
        })
        .collect();
    Fixture {
        name,
        model,
        json,
        pv,
        pq,
        pj,
        pf,
    }
}

fn fixtures() -> Vec<Fixture> {
    vec![
        load("a1_free_flyer", RootJoint::FreeFlyer),
        load("a1_fixed_base", RootJoint::Fixed),
    ]
}

fn vec_of(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn mat_of(v: &Value) -> Mat<f64> {
    let rows: Vec<Vec<f64>> = v.as_array().unwrap().iter().map(vec_of).collect();
    Mat::from_fn(rows.len(), rows[0].len(), |r, c| rows[r][c])
}

impl Fixture {
    fn states(&self) -> &Vec<Value> {
        self.json["states"].as_array().unwrap()
    }
    /// A Pinocchio q vector in kairos order.
    fn q(&self, v: &Value) -> Vec<f64> {
        let p = vec_of(v);
        let mut out = vec![0.0; p.len()];
        for (i, x) in p.into_iter().enumerate() {
            out[self.pq[i]] = x;
        }
        out
    }
    /// A Pinocchio tangent vector in kairos order.
    fn t(&self, v: &Value) -> Vec<f64> {
        let p = vec_of(v);
        let mut out = vec![0.0; p.len()];
        for (i, x) in p.into_iter().enumerate() {
            out[self.pv[i]] = x;
        }
        out
    }
    /// A Pinocchio matrix in kairos order: rows permuted if they are dofs, columns likewise.
    fn m(&self, v: &Value, rows_dof: bool, cols_dof: bool) -> Mat<f64> {
        let p = mat_of(v);
        let mut out = Mat::zeros(p.nrows(), p.ncols());
        for r in 0..p.nrows() {
            for c in 0..p.ncols() {
                let rr = if rows_dof { self.pv[r] } else { r };
                let cc = if cols_dof { self.pv[c] } else { c };
                out[(rr, cc)] = p[(r, c)];
            }
        }
        out
    }
    fn frame(&self, name: &str) -> FrameIndex {
        self.model.frame_id(name).unwrap()
    }
    fn name_list(&self, key: &str) -> Vec<String> {
        self.json[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_str().unwrap().to_string())
            .collect()
    }
}

#[track_caller]
fn check(what: &str, got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(1.0f64, |m, x| m.max(x.abs()));
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= TOL * scale,
            "{what}[{k}]: {g} vs Pinocchio {w} (diff {:e})",
            (g - w).abs()
        );
    }
}

#[track_caller]
fn check_mat(what: &str, got: MatRef<'_, f64>, want: MatRef<'_, f64>) {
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
                (g - w).abs() <= TOL * scale,
                "{what} ({r}, {c}): {g} vs Pinocchio {w} (diff {:e})",
                (g - w).abs()
            );
        }
    }
}

fn se3_flat(m: &SE3) -> Vec<f64> {
    let mut out: Vec<f64> = m.rot.0.iter().flatten().copied().collect();
    out.extend_from_slice(&m.trans.0);
    out
}

fn se3_json(v: &Value) -> Vec<f64> {
    let mut out: Vec<f64> = v["R"].as_array().unwrap().iter().flat_map(vec_of).collect();
    out.extend(vec_of(&v["p"]));
    out
}

const REFS: [(&str, ReferenceFrame); 3] = [
    ("LOCAL", ReferenceFrame::Local),
    ("WORLD", ReferenceFrame::World),
    ("LOCAL_WORLD_ALIGNED", ReferenceFrame::LocalWorldAligned),
];

#[test]
fn fixtures_have_enough_states_and_record_pinocchio() {
    for fx in fixtures() {
        assert!(fx.states().len() >= 20, "{}: states", fx.name);
        assert!(fx.json["meta"]["pinocchio_version"].as_str().is_some());
        assert!((fx.json["total_mass"].as_f64().unwrap() - fx.model.total_mass()).abs() < 1e-12);
    }
}

#[test]
fn forward_kinematics_and_frames() {
    for fx in fixtures() {
        let (model, n) = (&fx.model, fx.name);
        let mut data = Data::new(model);
        for (s, st) in fx.states().iter().enumerate() {
            let (q, v, a) = (fx.q(&st["q"]), fx.t(&st["v"]), fx.t(&st["a"]));
            forward_kinematics_acc(model, &mut data, &q, &v, &a);
            update_frame_placements(model, &mut data);
            for (pj, want) in st["joint_placements"]
                .as_array()
                .unwrap()
                .iter()
                .enumerate()
            {
                let j = fx.pj[pj + 1];
                check(
                    &format!("{n} s{s} oMi {j}"),
                    &se3_flat(&data.omi[j]),
                    &se3_json(want),
                );
                check(
                    &format!("{n} s{s} v {j}"),
                    &data.v[j].to_array(),
                    &vec_of(&st["joint_velocities_local"][pj]),
                );
                check(
                    &format!("{n} s{s} a {j}"),
                    &data.a[j].to_array(),
                    &vec_of(&st["joint_accelerations_local"][pj]),
                );
            }
            for (pf, want) in st["frame_placements"]
                .as_array()
                .unwrap()
                .iter()
                .enumerate()
            {
                let f = fx.pf[pf];
                check(
                    &format!("{n} s{s} oMf {f}"),
                    &se3_flat(&data.omf[f]),
                    &se3_json(want),
                );
            }
            for (rn, rf) in REFS {
                for pf in 0..fx.pf.len() {
                    let f = fx.pf[pf];
                    let tag = format!("{n} s{s} frame {f} {rn}");
                    let vel = frame_velocity(model, &data, f, rf).to_array();
                    check(
                        &format!("{tag} velocity"),
                        &vel,
                        &vec_of(&st[format!("frame_velocity_{rn}")][pf]),
                    );
                    let acc = frame_acceleration(model, &data, f, rf).to_array();
                    check(
                        &format!("{tag} acceleration"),
                        &acc,
                        &vec_of(&st[format!("frame_acceleration_{rn}")][pf]),
                    );
                    let cla = frame_classical_acceleration(model, &data, f, rf).to_array();
                    let key = format!("frame_classical_acceleration_{rn}");
                    check(
                        &format!("{tag} classical acceleration"),
                        &cla,
                        &vec_of(&st[key][pf]),
                    );
                }
            }
        }
    }
}

#[test]
fn jacobians_and_their_time_variation() {
    for fx in fixtures() {
        let (model, n) = (&fx.model, fx.name);
        let mut data = Data::new(model);
        let jac_frames = fx.name_list("jacobian_frames");
        let mut out = Mat::zeros(6, model.nv);
        for (s, st) in fx.states().iter().enumerate() {
            let (q, v) = (fx.q(&st["q"]), fx.t(&st["v"]));
            compute_joint_jacobians(model, &mut data, &q);
            for pj in 1..fx.pj.len() {
                joint_jacobian(model, &data, fx.pj[pj], ReferenceFrame::World, out.as_mut());
                let want = fx.m(&st["joint_jacobian_WORLD"][pj - 1], false, true);
                check_mat(
                    &format!("{n} s{s} joint {} J world", fx.pj[pj]),
                    out.as_ref(),
                    want.as_ref(),
                );
            }
            for (rn, rf) in REFS {
                for (k, fname) in jac_frames.iter().enumerate() {
                    frame_jacobian(model, &data, fx.frame(fname), rf, out.as_mut());
                    let want = fx.m(&st[format!("frame_jacobian_{rn}")][k], false, true);
                    check_mat(
                        &format!("{n} s{s} {fname} J {rn}"),
                        out.as_ref(),
                        want.as_ref(),
                    );
                }
            }
            compute_joint_jacobians_time_variation(model, &mut data, &q, &v);
            for (rn, rf) in REFS {
                for (k, fname) in jac_frames.iter().enumerate() {
                    frame_jacobian_time_variation(model, &data, fx.frame(fname), rf, out.as_mut());
                    let want = fx.m(
                        &st[format!("frame_jacobian_time_variation_{rn}")][k],
                        false,
                        true,
                    );
                    check_mat(
                        &format!("{n} s{s} {fname} dJ {rn}"),
                        out.as_ref(),
                        want.as_ref(),
                    );
                }
            }
        }
    }
}

#[test]
fn center_of_mass_velocity_acceleration_and_jacobian() {
    for fx in fixtures() {
        let (model, n) = (&fx.model, fx.name);
        let mut data = Data::new(model);
        for (s, st) in fx.states().iter().enumerate() {
            let (q, v, a) = (fx.q(&st["q"]), fx.t(&st["v"]), fx.t(&st["a"]));
            let (c, vc, ac) = center_of_mass_acc(model, &mut data, &q, &v, &a);
            check(&format!("{n} s{s} com"), &c.0, &vec_of(&st["com"]));
            check(&format!("{n} s{s} vcom"), &vc.0, &vec_of(&st["vcom"]));
            check(&format!("{n} s{s} acom"), &ac.0, &vec_of(&st["acom"]));
            let j = jacobian_center_of_mass(model, &mut data, &q).clone();
            check_mat(
                &format!("{n} s{s} Jcom"),
                j.as_ref(),
                fx.m(&st["jcom"], false, true).as_ref(),
            );
        }
    }
}

#[test]
fn inverse_and_forward_dynamics() {
    for fx in fixtures() {
        let (model, n) = (&fx.model, fx.name);
        let mut data = Data::new(model);
        let feet: Vec<FrameIndex> = fx
            .name_list("contact_frames")
            .iter()
            .map(|f| fx.frame(f))
            .collect();
        for (s, st) in fx.states().iter().enumerate() {
            let (q, v, a, tau) = (
                fx.q(&st["q"]),
                fx.t(&st["v"]),
                fx.t(&st["a"]),
                fx.t(&st["tau"]),
            );
            let forces: Vec<Vec3> = st["foot_forces"]
                .as_array()
                .unwrap()
                .iter()
                .map(|f| Vec3::from_slice(&vec_of(f)))
                .collect();
            check(
                &format!("{n} s{s} rnea"),
                rnea(model, &mut data, &q, &v, &a),
                &fx.t(&st["rnea"]),
            );
            let t = rnea_frame_forces(
                model,
                &mut data,
                &q,
                &v,
                &a,
                &feet,
                &forces,
                ReferenceFrame::Local,
            )
            .to_vec();
            check(
                &format!("{n} s{s} rnea fext local"),
                &t,
                &fx.t(&st["rnea_fext_local"]),
            );
            let t = rnea_frame_forces(
                model,
                &mut data,
                &q,
                &v,
                &a,
                &feet,
                &forces,
                ReferenceFrame::LocalWorldAligned,
            )
            .to_vec();
            check(
                &format!("{n} s{s} rnea fext lwa"),
                &t,
                &fx.t(&st["rnea_fext_world_aligned"]),
            );
            check(
                &format!("{n} s{s} nle"),
                non_linear_effects(model, &mut data, &q, &v),
                &fx.t(&st["nle"]),
            );
            check(
                &format!("{n} s{s} g"),
                compute_generalized_gravity(model, &mut data, &q),
                &fx.t(&st["gravity"]),
            );
            let m = crba(model, &mut data, &q).clone();
            check_mat(
                &format!("{n} s{s} crba"),
                m.as_ref(),
                fx.m(&st["crba"], true, true).as_ref(),
            );
            assert!(aba(model, &mut data, &q, &v, &tau).is_success());
            check(&format!("{n} s{s} aba"), &data.ddq, &fx.t(&st["aba"]));
            forward_kinematics(model, &mut data, &q);
            let mut fext = vec![Force::ZERO; model.njoints];
            for (&f, &fv) in feet.iter().zip(&forces) {
                fext[model.frames[f].parent_joint] +=
                    frame_force_to_joint(model, &data, f, fv, ReferenceFrame::Local);
            }
            assert!(aba_fext(model, &mut data, &q, &v, &tau, &fext).is_success());
            check(
                &format!("{n} s{s} aba fext"),
                &data.ddq,
                &fx.t(&st["aba_fext_local"]),
            );
            let minv = compute_minverse(model, &mut data, &q).unwrap().clone();
            check_mat(
                &format!("{n} s{s} minv"),
                minv.as_ref(),
                fx.m(&st["minv"], true, true).as_ref(),
            );
        }
    }
}

#[test]
fn configuration_space() {
    for fx in fixtures() {
        let (model, n) = (&fx.model, fx.name);
        let (nq, nv) = (model.nq, model.nv);
        let mut out = Mat::zeros(nv, nv);
        for (s, st) in fx.states().iter().enumerate() {
            let (q, q2, dq) = (fx.q(&st["q"]), fx.q(&st["q2"]), fx.t(&st["dq"]));
            let mut qo = vec![0.0; nq];
            integrate(model, &q, &dq, &mut qo);
            check(&format!("{n} s{s} integrate"), &qo, &fx.q(&st["integrate"]));
            let mut d = vec![0.0; nv];
            difference(model, &q, &q2, &mut d);
            check(
                &format!("{n} s{s} difference"),
                &d,
                &fx.t(&st["difference"]),
            );
            let mut scratch = vec![0.0; nv];
            interpolate(model, &q, &q2, 0.3, &mut scratch, &mut qo);
            check(
                &format!("{n} s{s} interpolate"),
                &qo,
                &fx.q(&st["interpolate_0.3"]),
            );
            for (key, arg) in [
                ("d_integrate_dq", ArgumentPosition::Arg0),
                ("d_integrate_dv", ArgumentPosition::Arg1),
            ] {
                d_integrate(model, &q, &dq, arg, out.as_mut());
                check_mat(
                    &format!("{n} s{s} {key}"),
                    out.as_ref(),
                    fx.m(&st[key], true, true).as_ref(),
                );
            }
            for (key, arg) in [
                ("d_difference_dq0", ArgumentPosition::Arg0),
                ("d_difference_dq1", ArgumentPosition::Arg1),
            ] {
                d_difference(model, &q, &q2, arg, out.as_mut());
                check_mat(
                    &format!("{n} s{s} {key}"),
                    out.as_ref(),
                    fx.m(&st[key], true, true).as_ref(),
                );
            }
        }
    }
}

#[test]
fn contact_and_impulse_dynamics() {
    for fx in fixtures() {
        let (model, n) = (&fx.model, fx.name);
        let mut data = Data::new(model);
        let feet: Vec<FrameIndex> = fx
            .name_list("contact_frames")
            .iter()
            .map(|f| fx.frame(f))
            .collect();
        let gains = Baumgarte {
            kp: fx.json["meta"]["baumgarte_kp"].as_f64().unwrap(),
            kv: fx.json["meta"]["baumgarte_kv"].as_f64().unwrap(),
        };
        for (s, st) in fx.states().iter().enumerate() {
            let (q, v, tau) = (fx.q(&st["q"]), fx.t(&st["v"]), fx.t(&st["tau"]));
            let c = &st["contact"];
            let p_ref: Vec<Vec3> = c["p_ref"]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| Vec3::from_slice(&vec_of(p)))
                .collect();
            assert!(
                contact_dynamics(model, &mut data, &q, &v, &tau, &feet, &p_ref, &gains)
                    .is_success()
            );
            check(&format!("{n} s{s} contact a"), &data.ddq, &fx.t(&c["a"]));
            let lam: Vec<f64> = c["lambda"]
                .as_array()
                .unwrap()
                .iter()
                .flat_map(vec_of)
                .collect();
            check(
                &format!("{n} s{s} contact lambda"),
                &data.contact.lambda[..12],
                &lam,
            );
            let im = &st["impulse"];
            assert!(impulse_dynamics(model, &mut data, &q, &v, &feet).is_success());
            check(&format!("{n} s{s} impulse dv"), &data.ddq, &fx.t(&im["dv"]));
            let lam: Vec<f64> = im["impulse"]
                .as_array()
                .unwrap()
                .iter()
                .flat_map(vec_of)
                .collect();
            check(
                &format!("{n} s{s} impulse"),
                &data.contact.lambda[..12],
                &lam,
            );
        }
    }
}

#[test]
fn rnea_and_aba_derivatives() {
    for fx in fixtures() {
        let (model, n) = (&fx.model, fx.name);
        let mut data = Data::new(model);
        let mut rd = RneaDerivatives::new(model);
        let mut ad = AbaDerivatives::new(model);
        let feet: Vec<FrameIndex> = fx
            .name_list("contact_frames")
            .iter()
            .map(|f| fx.frame(f))
            .collect();
        for (s, st) in fx.states().iter().enumerate() {
            let (q, v, a, tau) = (
                fx.q(&st["q"]),
                fx.t(&st["v"]),
                fx.t(&st["a"]),
                fx.t(&st["tau"]),
            );
            rd.compute(model, &mut data, &q, &v, &a);
            let r = &st["rnea_derivatives"];
            check_mat(
                &format!("{n} s{s} dtau_dq"),
                rd.dtau_dq(),
                fx.m(&r["dtau_dq"], true, true).as_ref(),
            );
            check_mat(
                &format!("{n} s{s} dtau_dv"),
                rd.dtau_dv(),
                fx.m(&r["dtau_dv"], true, true).as_ref(),
            );
            check_mat(
                &format!("{n} s{s} dtau_da"),
                rd.dtau_da(),
                fx.m(&r["dtau_da"], true, true).as_ref(),
            );
            let forces: Vec<Vec3> = st["foot_forces"]
                .as_array()
                .unwrap()
                .iter()
                .map(|f| Vec3::from_slice(&vec_of(f)))
                .collect();
            let fxf = ExternalForces::Frames {
                frames: &feet,
                forces: &forces,
                rf: ReferenceFrame::Local,
            };
            rd.compute_with(model, &mut data, &q, &v, &a, fxf, true);
            let r = &st["rnea_derivatives_fext_local"];
            check_mat(
                &format!("{n} s{s} fext dtau_dq"),
                rd.dtau_dq(),
                fx.m(&r["dtau_dq"], true, true).as_ref(),
            );
            check_mat(
                &format!("{n} s{s} fext dtau_dv"),
                rd.dtau_dv(),
                fx.m(&r["dtau_dv"], true, true).as_ref(),
            );
            assert!(ad.compute(model, &mut data, &q, &v, &tau));
            let r = &st["aba_derivatives"];
            check_mat(
                &format!("{n} s{s} dddq_dq"),
                ad.dddq_dq(),
                fx.m(&r["dddq_dq"], true, true).as_ref(),
            );
            check_mat(
                &format!("{n} s{s} dddq_dv"),
                ad.dddq_dv(),
                fx.m(&r["dddq_dv"], true, true).as_ref(),
            );
            check_mat(
                &format!("{n} s{s} dddq_dtau"),
                ad.dddq_dtau(),
                fx.m(&r["dddq_dtau"], true, true).as_ref(),
            );
        }
    }
}

/// Pinocchio's LWA derivatives hold the frame origin fixed; ours are the true derivatives.
/// The difference is `ω × ∂p` (velocity) and `α × ∂p` (acceleration) on the linear rows, with
/// `∂p` the LWA linear Jacobian rows: added to Pinocchio's values before comparing.
#[test]
fn frame_and_center_of_mass_derivatives() {
    for fx in fixtures() {
        let (model, n) = (&fx.model, fx.name);
        let nv = model.nv;
        let mut data = Data::new(model);
        let mut kd = KinematicsDerivatives::new(model);
        let mut cw = CenterOfMassDerivatives::new(model);
        let feet: Vec<FrameIndex> = fx
            .name_list("contact_frames")
            .iter()
            .map(|f| fx.frame(f))
            .collect();
        let (mut vq, mut vv) = (Mat::zeros(6, nv), Mat::zeros(6, nv));
        let (mut aq, mut av, mut aa) = (Mat::zeros(6, nv), Mat::zeros(6, nv), Mat::zeros(6, nv));
        let mut jac = Mat::zeros(6, nv);
        for (s, st) in fx.states().iter().enumerate() {
            let (q, v, a) = (fx.q(&st["q"]), fx.t(&st["v"]), fx.t(&st["a"]));
            compute_forward_kinematics_derivatives(model, &mut data, &mut kd, &q, &v, &a);
            // Same placements; fills data.j for the frame Jacobians the checks compare with.
            update_joint_jacobians(model, &mut data);
            for (rn, rf) in [
                ("LOCAL", ReferenceFrame::Local),
                ("LOCAL_WORLD_ALIGNED", ReferenceFrame::LocalWorldAligned),
            ] {
                for (k, &f) in feet.iter().enumerate() {
                    let tag = format!("{n} s{s} frame {f} {rn}");
                    frame_velocity_derivatives(model, &data, &kd, f, rf, vq.as_mut(), vv.as_mut());
                    frame_acceleration_derivatives(
                        model,
                        &data,
                        &kd,
                        f,
                        rf,
                        aq.as_mut(),
                        av.as_mut(),
                        aa.as_mut(),
                    );
                    let mut want_vq = fx.m(
                        &st["frame_velocity_derivatives"][rn][k]["dv_dq"],
                        false,
                        true,
                    );
                    let want_aq_v = &st["frame_acceleration_derivatives"][rn][k];
                    let mut want_aq = fx.m(&want_aq_v["da_dq"], false, true);
                    let want_av = fx.m(&want_aq_v["da_dv"], false, true);
                    if rf == ReferenceFrame::LocalWorldAligned {
                        let fr = &model.frames[f];
                        let i = fr.parent_joint;
                        let (w, al) = (kd.ov[i].ang, kd.oa[i].ang);
                        frame_jacobian(model, &data, f, rf, jac.as_mut());
                        for c in 0..nv {
                            let dp = Vec3::new(jac[(0, c)], jac[(1, c)], jac[(2, c)]);
                            let (cv, ca) = (w.cross(dp), al.cross(dp));
                            for r in 0..3 {
                                want_vq[(r, c)] += cv.0[r];
                                want_aq[(r, c)] += ca.0[r];
                            }
                        }
                    }
                    frame_jacobian(model, &data, f, rf, jac.as_mut());
                    check_mat(&format!("{tag} dv_dq"), vq.as_ref(), want_vq.as_ref());
                    check_mat(&format!("{tag} dv_dv"), vv.as_ref(), jac.as_ref());
                    check_mat(&format!("{tag} da_dq"), aq.as_ref(), want_aq.as_ref());
                    check_mat(&format!("{tag} da_dv"), av.as_ref(), want_av.as_ref());
                    check_mat(&format!("{tag} da_da"), aa.as_ref(), jac.as_ref());
                }
            }
            let mut out = Mat::zeros(3, nv);
            center_of_mass_velocity_derivatives(model, &data, &kd, &mut cw, out.as_mut());
            check_mat(
                &format!("{n} s{s} dvcom_dq"),
                out.as_ref(),
                fx.m(&st["vcom_dq"], false, true).as_ref(),
            );
        }
    }
}

#[test]
fn joint_and_frame_names_cover_pinocchio() {
    for fx in fixtures() {
        let names: HashMap<&str, usize> = fx
            .model
            .frames
            .iter()
            .enumerate()
            .map(|(k, f)| (f.name.as_str(), k))
            .collect();
        for f in fx.json["frames"].as_array().unwrap() {
            let name = f["name"].as_str().unwrap();
            let k = names[name];
            let fr = &fx.model.frames[k];
            assert_eq!(
                fr.kind.pinocchio_name(),
                f["type"].as_str().unwrap(),
                "{}: frame {name} type",
                fx.name
            );
            assert_eq!(
                fx.model.joint_names[fr.parent_joint],
                f["parent_joint"].as_str().unwrap(),
                "{}: {name} parent",
                fx.name
            );
            check(
                &format!("{} frame {name} placement", fx.name),
                &se3_flat(&fr.placement),
                &se3_json(&f["placement"]),
            );
        }
    }
}
