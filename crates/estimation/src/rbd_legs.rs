//! Leg kinematics from the URDF through kairos-rbd (fixed-base model, so "world" = base frame).

use std::cell::RefCell;
use std::path::Path;

use faer::Mat;
use kairos_rbd::{
    Data, FrameIndex, Model, ModelError, Motion, ReferenceFrame, RootJoint, UrdfError, Vec3,
    compute_frame_jacobian, compute_generalized_gravity, update_frame_placement,
};
use thiserror::Error;

use crate::legs::{LegKinematics, NUM_LEGS};
use crate::math::{M3, V3};

#[derive(Debug, Error)]
pub enum RbdLegsError {
    #[error(transparent)]
    Urdf(#[from] UrdfError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("joint `{name}` sits at q index {found}, expected {expected} (legs FL, FR, RL, RR)")]
    JointOrder {
        name: String,
        found: usize,
        expected: usize,
    },
    #[error("the model has {0} joint coordinates, expected 12")]
    Size(usize),
}

struct Work {
    model: Model,
    data: Data,
    q: [f64; 12],
    jac: Mat<f64>,
}

/// [`LegKinematics`] of a URDF quadruped (A1 names: `{FL,FR,RL,RR}_{hip,thigh,calf}_joint`,
/// foot frames `{leg}_foot`). Not `Sync`: one instance per estimator.
pub struct RbdLegs {
    feet: [FrameIndex; NUM_LEGS],
    work: RefCell<Work>,
}

const LEGS: [&str; NUM_LEGS] = ["FL", "FR", "RL", "RR"];

impl RbdLegs {
    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<Self, RbdLegsError> {
        Self::from_model(Model::from_urdf_file(path, RootJoint::Fixed)?)
    }

    pub fn from_urdf_str(text: &str) -> Result<Self, RbdLegsError> {
        Self::from_model(Model::from_urdf_str(text, RootJoint::Fixed)?)
    }

    fn from_model(model: Model) -> Result<Self, RbdLegsError> {
        if model.nq != 12 {
            return Err(RbdLegsError::Size(model.nq));
        }
        let mut feet = [0; NUM_LEGS];
        for (l, name) in LEGS.iter().enumerate() {
            for (k, part) in ["hip", "thigh", "calf"].iter().enumerate() {
                let joint = format!("{name}_{part}_joint");
                let found = model.joints[model.joint_id(&joint)?].idx_q;
                if found != 3 * l + k {
                    return Err(RbdLegsError::JointOrder {
                        name: joint,
                        found,
                        expected: 3 * l + k,
                    });
                }
            }
            feet[l] = model.frame_id(&format!("{name}_foot"))?;
        }
        let data = Data::new(&model);
        let jac = Mat::zeros(3, model.nv);
        Ok(Self {
            feet,
            work: RefCell::new(Work {
                model,
                data,
                q: [0.0; 12],
                jac,
            }),
        })
    }
}

impl LegKinematics for RbdLegs {
    fn foot(&self, leg: usize, q_leg: [f64; 3]) -> (V3, M3) {
        let w = &mut *self.work.borrow_mut();
        w.q[3 * leg..3 * leg + 3].copy_from_slice(&q_leg);
        let f = self.feet[leg];
        compute_frame_jacobian(
            &w.model,
            &mut w.data,
            &w.q,
            f,
            ReferenceFrame::LocalWorldAligned,
            w.jac.as_mut(),
        );
        let p = update_frame_placement(&w.model, &mut w.data, f).trans.0;
        let mut j = M3::ZERO;
        for r in 0..3 {
            for c in 0..3 {
                j.0[r][c] = w.jac[(r, 3 * leg + c)];
            }
        }
        (V3(p), j)
    }

    fn gravity_torque(&self, leg: usize, q_leg: [f64; 3], g_base: V3) -> V3 {
        let w = &mut *self.work.borrow_mut();
        w.q[3 * leg..3 * leg + 3].copy_from_slice(&q_leg);
        w.model.gravity = Motion {
            lin: Vec3(g_base.0),
            ang: Vec3([0.0; 3]),
        };
        let g = compute_generalized_gravity(&w.model, &mut w.data, &w.q);
        V3::from_slice(&g[3 * leg..3 * leg + 3])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::legs::A1Legs;
    use crate::synth::Rng;

    fn a1() -> RbdLegs {
        RbdLegs::from_urdf_file(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../configs/a1/a1.urdf"
        ))
        .unwrap()
    }

    #[test]
    fn urdf_model_agrees_with_the_analytic_a1_legs() {
        let (rbd, ana) = (a1(), A1Legs::default());
        let mut rng = Rng::new(3);
        for _ in 0..50 {
            let q = [
                rng.uniform() - 0.5,
                2.0 * rng.uniform() - 0.5,
                -2.5 + 1.5 * rng.uniform(),
            ];
            let g = rng.normal3(5.0);
            for leg in 0..NUM_LEGS {
                let (p0, j0) = rbd.foot(leg, q);
                let (p1, j1) = ana.foot(leg, q);
                assert!((p0 - p1).norm() < 1e-12, "leg {leg}: {p0:?} vs {p1:?}");
                for c in 0..3 {
                    assert!(
                        (j0.col(c) - j1.col(c)).norm() < 1e-12,
                        "leg {leg} J col {c}"
                    );
                }
                let (t0, t1) = (rbd.gravity_torque(leg, q, g), ana.gravity_torque(leg, q, g));
                assert!((t0 - t1).norm() < 1e-9, "leg {leg}: {t0:?} vs {t1:?}");
            }
        }
    }
}
