//! Shared test helpers: the A1 model and seeded random states.
#![allow(dead_code)]

use kairos_rbd::{Model, RootJoint, random_configuration};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

pub fn a1_path() -> String {
    format!("{}/../../configs/a1/a1.urdf", env!("CARGO_MANIFEST_DIR"))
}

pub fn a1(root: RootJoint) -> Model {
    Model::from_urdf_file(a1_path(), root).expect("A1 URDF loads")
}

pub fn rng(seed: u64) -> SmallRng {
    SmallRng::seed_from_u64(seed)
}

pub fn random_q(model: &Model, rng: &mut SmallRng) -> Vec<f64> {
    let mut q = vec![0.0; model.nq];
    random_configuration(model, rng, &mut q);
    q
}

pub fn random_vec(n: usize, scale: f64, rng: &mut SmallRng) -> Vec<f64> {
    (0..n)
        .map(|_| scale * (2.0 * rng.random::<f64>() - 1.0))
        .collect()
}

/// Both A1 variants, so every identity is checked with a free flyer and a fixed base.
pub fn models() -> Vec<Model> {
    vec![a1(RootJoint::FreeFlyer), a1(RootJoint::Fixed)]
}

pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
}

pub fn max_abs(a: &[f64]) -> f64 {
    a.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}
