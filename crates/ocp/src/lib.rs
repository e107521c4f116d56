//! Switched-system optimal control for whole-body MPC with switching-time optimization
//! (Katayama & Ohtsuka).
//!
//! Module map:
//! - [`lq`]: the per-grid condensed LQ data, i.e. the Newton-step subproblem after each stage has
//!   condensed its accelerations, forces and barrier terms. This is the interface between stage
//!   evaluation and the linear algebra.
//! - [`riccati`]: the O(N) Riccati recursion with exact switching-time elimination.
//! - [`dense_kkt`]: the same LQ problem assembled and solved densely (test oracle).
//! - [`ipm`]: primal-dual interior-point helpers for bounded residuals.
//! - [`sto`]: switching times as variables, dwell-time constraints, STO cost, phase-duration mapping.
#![warn(missing_docs)]
#![allow(non_snake_case)]

pub mod dense_kkt;
pub mod interpolate;
pub mod ipm;
pub mod lq;
pub mod riccati;
pub mod sto;

// Stage side (problem description, stages, solver).
pub mod contact;
pub mod dense;
pub mod grid;
pub mod rbd_robot;
pub mod robot;
pub mod settings;
pub mod solver;
pub mod stage;
pub mod status;
