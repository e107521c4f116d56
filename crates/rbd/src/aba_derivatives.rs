//! Derivatives of forward dynamics `q̈ = ABA(q, v, τ)`.
//!
//! Differentiating `RNEA(q, v, q̈(q, v, τ)) = τ` gives `∂q̈/∂q = −M⁻¹ ∂τ/∂q`,
//! `∂q̈/∂v = −M⁻¹ ∂τ/∂v` and `∂q̈/∂τ = M⁻¹`, with the RNEA derivatives taken at `a = q̈`.
//! `M` is factored as `Lᵀ D L` along the tree (Featherstone's LTDL: L keeps the sparsity of
//! the dof parent chains), so every solve costs O(nnz(L)).

use faer::MatRef;

use crate::aba::{aba, aba_fext};
use crate::check_sizes;
use crate::data::Data;
use crate::model::Model;
use crate::rnea_derivatives::{ExternalForces, RneaDerivatives};
use crate::spatial::Force;

/// `M = Lᵀ D L` with L unit lower triangular and nonzero only on the dof parent chains.
#[derive(Clone, Debug)]
pub struct TreeLtdl {
    nv: usize,
    /// Column-major `nv × nv`; the strictly lower part holds L on the parent chains.
    l: Vec<f64>,
    d_inv: Vec<f64>,
}

impl TreeLtdl {
    pub fn new(nv: usize) -> Self {
        TreeLtdl {
            nv,
            l: vec![0.0; nv * nv],
            d_inv: vec![0.0; nv],
        }
    }

    /// Factors the symmetric `m` (column-major, `nv × nv`). Returns false if a pivot is not
    /// positive (M not positive definite).
    pub fn factor(&mut self, model: &Model, m: &[f64]) -> bool {
        let n = self.nv;
        self.l.copy_from_slice(m);
        let l = &mut self.l;
        let par = &model.parent_dof;
        for k in (0..n).rev() {
            let dk = l[k * n + k];
            if dk <= 0.0 || !dk.is_finite() {
                return false;
            }
            let mut i = par[k];
            while i != usize::MAX {
                // L[k][i] = M[k][i] / D_k; M[i][j] -= L[k][i] M[k][j] for j on the chain of i.
                let a = l[i * n + k] / dk;
                let mut j = i;
                while j != usize::MAX {
                    l[j * n + i] -= a * l[j * n + k];
                    j = par[j];
                }
                l[i * n + k] = a;
                i = par[i];
            }
            self.d_inv[k] = 1.0 / dk;
        }
        true
    }

    /// Solves `M x = b` in place.
    #[inline]
    pub fn solve_in_place(&self, model: &Model, x: &mut [f64]) {
        let n = self.nv;
        let (l, par) = (&self.l, &model.parent_dof);
        // Lᵀ y = b, leaves first.
        for k in (0..n).rev() {
            let yk = x[k];
            let mut i = par[k];
            while i != usize::MAX {
                x[i] -= l[i * n + k] * yk;
                i = par[i];
            }
        }
        for k in 0..n {
            x[k] *= self.d_inv[k];
        }
        // L x = z, root first.
        for k in 0..n {
            let mut s = x[k];
            let mut i = par[k];
            while i != usize::MAX {
                s -= l[i * n + k] * x[i];
                i = par[i];
            }
            x[k] = s;
        }
    }
}

/// Workspace and outputs of [`AbaDerivatives::compute`]; matrices `nv × nv`, column-major.
#[derive(Clone, Debug)]
pub struct AbaDerivatives {
    nv: usize,
    /// `q̈ = ABA(q, v, τ)`.
    pub ddq: Vec<f64>,
    dq: Vec<f64>,
    dv: Vec<f64>,
    minv: Vec<f64>,
    /// RNEA derivatives at `a = q̈`.
    pub rnea: RneaDerivatives,
    ltdl: TreeLtdl,
}

impl AbaDerivatives {
    pub fn new(model: &Model) -> Self {
        let nv = model.nv;
        AbaDerivatives {
            nv,
            ddq: vec![0.0; nv],
            dq: vec![0.0; nv * nv],
            dv: vec![0.0; nv * nv],
            minv: vec![0.0; nv * nv],
            rnea: RneaDerivatives::new(model),
            ltdl: TreeLtdl::new(nv),
        }
    }
    /// `∂q̈/∂q` (tangent perturbation `q ⊕ δ`).
    pub fn dddq_dq(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.dq, self.nv, self.nv)
    }
    /// `∂q̈/∂v`.
    pub fn dddq_dv(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.dv, self.nv, self.nv)
    }
    /// `∂q̈/∂τ = M⁻¹`, full symmetric.
    pub fn dddq_dtau(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.minv, self.nv, self.nv)
    }
    /// The factorization of M used (valid after a successful compute).
    pub fn ltdl(&self) -> &TreeLtdl {
        &self.ltdl
    }

    /// Pinocchio's `computeABADerivatives(model, data, q, v, tau)`. Returns false if M is not
    /// positive definite (outputs are then meaningless).
    #[doc(alias = "computeABADerivatives")]
    #[track_caller]
    pub fn compute(
        &mut self,
        model: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        tau: &[f64],
    ) -> bool {
        self.compute_fext(model, data, q, v, tau, None)
    }

    /// With external forces per joint in the joint frames (Pinocchio's `fext`).
    #[track_caller]
    pub fn compute_fext(
        &mut self,
        model: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        tau: &[f64],
        fext: Option<&[Force]>,
    ) -> bool {
        check_sizes!(model, data, q => model.nq, v => model.nv, tau => model.nv);
        let n = self.nv;
        let fx = match fext {
            Some(f) => ExternalForces::Joint(f),
            None => ExternalForces::None,
        };
        // q̈ by ABA (O(n)), then one RNEA-derivatives pass at a = q̈, which also yields M.
        let status = match fext {
            Some(f) => aba_fext(model, data, q, v, tau, f),
            None => aba(model, data, q, v, tau),
        };
        if !status.is_success() {
            return false;
        }
        self.ddq.copy_from_slice(&data.ddq);
        // Derivatives at a = q̈.
        let ddq = core::mem::take(&mut self.ddq);
        self.rnea.compute_with(model, data, q, v, &ddq, fx, true);
        self.ddq = ddq;
        if !self.ltdl.factor(model, self.rnea.m_slice()) {
            return false;
        }
        let (rq, rv) = self.rnea.dq_dv_slices();
        for c in 0..n {
            let col = &mut self.dq[c * n..(c + 1) * n];
            for (x, r) in col.iter_mut().zip(&rq[c * n..(c + 1) * n]) {
                *x = -r;
            }
            self.ltdl.solve_in_place(model, col);
            let col = &mut self.dv[c * n..(c + 1) * n];
            for (x, r) in col.iter_mut().zip(&rv[c * n..(c + 1) * n]) {
                *x = -r;
            }
            self.ltdl.solve_in_place(model, col);
            let col = &mut self.minv[c * n..(c + 1) * n];
            col.fill(0.0);
            col[c] = 1.0;
            self.ltdl.solve_in_place(model, col);
        }
        true
    }
}
