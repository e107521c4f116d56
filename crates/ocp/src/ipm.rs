//! Primal-dual interior-point helpers for a bounded residual `g(z) ≥ 0` with Jacobian `J`.
//!
//! The barrier subproblem is `min f(z) − μ Σ ln s` s.t. `g(z) − s = 0`, with slack `s > 0` and dual
//! `w > 0` (Lagrangian `f − wᵀ(g − s) − μΣ ln s`). Its Newton step, with `r = g − s`:
//! ```text
//!   ds = r + J dz,    dw = (μ − s∘w − w∘ds) / s.
//! ```
//! Eliminating `ds, dw` leaves in the stage's Newton system (the *condensing*)
//! ```text
//!   Hessian  += Jᵀ diag(σ) J,     σ = w/s,
//!   gradient += Jᵀ(−w)            (Lagrangian gradient, also for the KKT error)
//!             + Jᵀ cond,          cond = (w∘g − μ)/s,
//! ```
//! i.e. a total gradient term `Jᵀ (w∘r − μ)/s`. [`IpmBlock`] holds `s, w` and these vectors for
//! any residual; [`BoxBounds`] and [`FrictionCone`] are the two residual sets written once.
//! Nothing allocates after [`IpmBlock::new`].

#![allow(clippy::needless_range_loop)] // rows of several parallel vectors

use faer::{ColMut, MatMut, MatRef};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Interior-point settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IpmSettings {
    /// Barrier parameter μ (fixed in MPC; paper: 1e-3).
    pub barrier: f64,
    /// Fraction-to-boundary τ.
    pub fraction_to_boundary: f64,
}

impl Default for IpmSettings {
    fn default() -> Self {
        Self {
            barrier: 1e-3,
            fraction_to_boundary: 0.995,
        }
    }
}

/// Invalid interior-point settings or data.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum IpmError {
    /// μ must be positive and finite.
    #[error("barrier = {0} must be positive and finite")]
    Barrier(f64),
    /// τ must be in (0, 1).
    #[error("fraction_to_boundary = {0} must lie in (0, 1)")]
    FractionToBoundary(f64),
    /// A box bound pair is inverted or not finite.
    #[error("box bound {index}: lower {lower} > upper {upper} or not finite")]
    BoxBound {
        /// Row.
        index: usize,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// The friction coefficient must be positive and finite.
    #[error("friction coefficient {0} must be positive and finite")]
    Friction(f64),
}

impl IpmSettings {
    /// Check the settings.
    pub fn validate(&self) -> Result<(), IpmError> {
        if !(self.barrier > 0.0 && self.barrier.is_finite()) {
            return Err(IpmError::Barrier(self.barrier));
        }
        let t = self.fraction_to_boundary;
        if !(t > 0.0 && t < 1.0) {
            return Err(IpmError::FractionToBoundary(t));
        }
        Ok(())
    }
}

/// Slack, dual and condensing data of one block of `m` inequality rows `g(z) ≥ 0`.
#[derive(Clone, Debug)]
pub struct IpmBlock {
    /// Slacks `s > 0`.
    pub s: Vec<f64>,
    /// Duals `w > 0`.
    pub w: Vec<f64>,
    /// Residual values `g(z)` at the current iterate (set by the caller, [`IpmBlock::set_g`]).
    pub g: Vec<f64>,
    /// `σ = w/s`.
    pub sigma: Vec<f64>,
    /// `cond = (w∘g − μ)/s`.
    pub cond: Vec<f64>,
    /// Slack step.
    pub ds: Vec<f64>,
    /// Dual step.
    pub dw: Vec<f64>,
}

impl IpmBlock {
    /// Every per-row vector, for callers that resize or shift the rows.
    pub fn rows_mut(&mut self) -> [&mut Vec<f64>; 7] {
        [
            &mut self.s,
            &mut self.w,
            &mut self.g,
            &mut self.sigma,
            &mut self.cond,
            &mut self.ds,
            &mut self.dw,
        ]
    }
}

/// Largest step in (0, 1] keeping `v + α dv ≥ (1−τ) v` for all rows.
pub fn fraction_to_boundary(v: &[f64], dv: &[f64], tau: f64) -> f64 {
    let mut a = 1.0f64;
    for (&x, &d) in v.iter().zip(dv) {
        if d < 0.0 {
            a = a.min(-tau * x / d);
        }
    }
    a
}

impl IpmBlock {
    /// Storage for `m` rows.
    pub fn new(m: usize) -> Self {
        let z = || vec![0.0; m];
        Self {
            s: z(),
            w: z(),
            g: z(),
            sigma: z(),
            cond: z(),
            ds: z(),
            dw: z(),
        }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.s.len()
    }

    /// Whether the block has no rows.
    pub fn is_empty(&self) -> bool {
        self.s.is_empty()
    }

    /// Store the residual values `g(z)` of the current iterate.
    pub fn set_g(&mut self, g: &[f64]) {
        self.g.copy_from_slice(g);
    }

    /// Initialize from the stored `g`: `s = max(g, √μ)`, `w = μ/s`.
    pub fn init(&mut self, mu: f64) {
        let smin = mu.sqrt();
        for i in 0..self.len() {
            self.s[i] = self.g[i].max(smin);
            self.w[i] = mu / self.s[i];
        }
    }

    /// Compute `σ` and `cond` for condensing (after [`IpmBlock::set_g`]).
    pub fn condense(&mut self, mu: f64) {
        for i in 0..self.len() {
            self.sigma[i] = self.w[i] / self.s[i];
            self.cond[i] = (self.w[i] * self.g[i] - mu) / self.s[i];
        }
    }

    /// Add the condensed terms for a dense Jacobian `J` (m × n):
    /// `hess += Jᵀ diag(σ) J`, `grad += Jᵀ(cond − w)` (Lagrangian and condensing terms together).
    /// Call [`IpmBlock::condense`] first. Allocates nothing.
    pub fn add_condensed(&self, j: MatRef<'_, f64>, hess: MatMut<'_, f64>, grad: ColMut<'_, f64>) {
        let (mut hess, mut grad) = (hess, grad);
        let n = j.ncols();
        for r in 0..self.len() {
            let sg = self.sigma[r];
            let gc = self.cond[r] - self.w[r];
            for c in 0..n {
                let jc = j[(r, c)];
                if jc == 0.0 {
                    continue;
                }
                grad[c] += jc * gc;
                let sj = sg * jc;
                for c2 in 0..n {
                    hess[(c2, c)] += sj * j[(r, c2)];
                }
            }
        }
    }

    /// Only the Lagrangian gradient term `grad += Jᵀ(−w)` (for the KKT error).
    pub fn add_lagrangian_gradient(&self, j: MatRef<'_, f64>, grad: ColMut<'_, f64>) {
        let mut grad = grad;
        for r in 0..self.len() {
            for c in 0..j.ncols() {
                grad[c] -= j[(r, c)] * self.w[r];
            }
        }
    }

    /// Recover the slack and dual steps from `jdz = J·dz` (the primal step mapped through the
    /// Jacobian): `ds = g − s + jdz`, `dw = (μ − s∘w − w∘ds)/s`.
    pub fn expand(&mut self, jdz: &[f64], mu: f64) {
        for i in 0..self.len() {
            self.ds[i] = self.g[i] - self.s[i] + jdz[i];
            self.dw[i] = (mu - self.s[i] * self.w[i] - self.w[i] * self.ds[i]) / self.s[i];
        }
    }

    /// Fraction-to-boundary step for the slacks.
    pub fn max_primal_step(&self, tau: f64) -> f64 {
        fraction_to_boundary(&self.s, &self.ds, tau)
    }

    /// Fraction-to-boundary step for the duals.
    pub fn max_dual_step(&self, tau: f64) -> f64 {
        fraction_to_boundary(&self.w, &self.dw, tau)
    }

    /// Apply the steps: slacks with the primal step size, duals with the dual one.
    pub fn update(&mut self, alpha_primal: f64, alpha_dual: f64) {
        for i in 0..self.len() {
            self.s[i] += alpha_primal * self.ds[i];
            self.w[i] += alpha_dual * self.dw[i];
        }
    }

    /// Squared primal residual `‖g − s‖²`.
    pub fn primal_residual_sq(&self) -> f64 {
        self.g
            .iter()
            .zip(&self.s)
            .map(|(g, s)| (g - s).powi(2))
            .sum()
    }

    /// Squared complementarity residual `‖s∘w − μ‖²`.
    pub fn complementarity_sq(&self, mu: f64) -> f64 {
        self.s
            .iter()
            .zip(&self.w)
            .map(|(s, w)| (s * w - mu).powi(2))
            .sum()
    }

    /// Barrier value `−μ Σ ln s`.
    pub fn barrier(&self, mu: f64) -> f64 {
        -mu * self.s.iter().map(|s| s.ln()).sum::<f64>()
    }
}

/// Box bounds `lower ≤ y ≤ upper` on a vector `y`, as `2n` rows `[y − lower; upper − y] ≥ 0`
/// (Jacobian `[I; −I]` in y).
#[derive(Clone, Debug, PartialEq)]
pub struct BoxBounds {
    /// Lower bounds.
    pub lower: Vec<f64>,
    /// Upper bounds.
    pub upper: Vec<f64>,
}

impl BoxBounds {
    /// Bounds; each pair must be finite with lower ≤ upper.
    pub fn new(lower: Vec<f64>, upper: Vec<f64>) -> Result<Self, IpmError> {
        assert_eq!(lower.len(), upper.len(), "box bounds of different lengths");
        for (i, (&l, &u)) in lower.iter().zip(&upper).enumerate() {
            if !(l.is_finite() && u.is_finite() && l <= u) {
                return Err(IpmError::BoxBound {
                    index: i,
                    lower: l,
                    upper: u,
                });
            }
        }
        Ok(Self { lower, upper })
    }

    /// Number of bounded entries `n` (the block has `2n` rows).
    pub fn len(&self) -> usize {
        self.lower.len()
    }

    /// Whether there are no bounds.
    pub fn is_empty(&self) -> bool {
        self.lower.is_empty()
    }

    /// Residual rows into `blk.g`.
    pub fn set_residual(&self, y: &[f64], blk: &mut IpmBlock) {
        let n = self.len();
        for i in 0..n {
            blk.g[i] = y[i] - self.lower[i];
            blk.g[n + i] = self.upper[i] - y[i];
        }
    }

    /// Diagonal condensing in y-space (after [`IpmBlock::condense`]):
    /// `hess_diag[i] += σ_l + σ_u`, `grad[i] += (cond_l − w_l) − (cond_u − w_u)`.
    pub fn add_condensed(&self, blk: &IpmBlock, hess_diag: &mut [f64], grad: &mut [f64]) {
        let n = self.len();
        for i in 0..n {
            hess_diag[i] += blk.sigma[i] + blk.sigma[n + i];
            grad[i] += (blk.cond[i] - blk.w[i]) - (blk.cond[n + i] - blk.w[n + i]);
        }
    }

    /// Step recovery from the step `dy` of the bounded vector.
    pub fn expand(&self, dy: &[f64], blk: &mut IpmBlock, mu: f64, jdz: &mut [f64]) {
        let n = self.len();
        for i in 0..n {
            jdz[i] = dy[i];
            jdz[n + i] = -dy[i];
        }
        blk.expand(&jdz[..2 * n], mu);
    }
}

/// Polyhedral friction cone of paper eq. (12) on a contact force (or impulse) `f` in the contact
/// frame: `[fx + μ'fz, −fx + μ'fz, fy + μ'fz, −fy + μ'fz, fz] ≥ 0`, `μ' = μ/√2`. Linear, so the
/// Jacobian is the constant 5×3 matrix [`FrictionCone::jacobian`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrictionCone {
    /// Friction coefficient μ.
    pub mu: f64,
}

impl FrictionCone {
    /// Rows per contact.
    pub const ROWS: usize = 5;

    /// Cone with coefficient `mu > 0`.
    pub fn new(mu: f64) -> Result<Self, IpmError> {
        if !(mu > 0.0 && mu.is_finite()) {
            return Err(IpmError::Friction(mu));
        }
        Ok(Self { mu })
    }

    /// `∂g/∂f`.
    pub fn jacobian(&self) -> [[f64; 3]; 5] {
        let m = self.mu / std::f64::consts::SQRT_2;
        [
            [1.0, 0.0, m],
            [-1.0, 0.0, m],
            [0.0, 1.0, m],
            [0.0, -1.0, m],
            [0.0, 0.0, 1.0],
        ]
    }

    /// Residual `g(f)` (5 rows) written to `out`.
    pub fn residual(&self, f: &[f64; 3], out: &mut [f64]) {
        let j = self.jacobian();
        for (r, row) in j.iter().enumerate() {
            out[r] = row[0] * f[0] + row[1] * f[1] + row[2] * f[2];
        }
    }

    /// `J·df` (5 rows) for step recovery.
    pub fn apply(&self, df: &[f64; 3], out: &mut [f64]) {
        self.residual(df, out);
    }

    /// Condensing into the 3×3 force Hessian and 3-gradient (after [`IpmBlock::condense`] on a
    /// 5-row block): `hess += JᵀΣJ`, `grad += Jᵀ(cond − w)`.
    pub fn add_condensed(&self, blk: &IpmBlock, hess: &mut [[f64; 3]; 3], grad: &mut [f64; 3]) {
        let j = self.jacobian();
        for r in 0..5 {
            let gc = blk.cond[r] - blk.w[r];
            for a in 0..3 {
                grad[a] += j[r][a] * gc;
                for b in 0..3 {
                    hess[a][b] += blk.sigma[r] * j[r][a] * j[r][b];
                }
            }
        }
    }
}
