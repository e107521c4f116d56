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

impl TreeLtdl {
    /// Solves `M X = B` in place for a row-major `nv × w` block `b` (row r at `b[r*w..]`).
    pub fn solve_rows_in_place(&self, model: &Model, b: &mut [f64], w: usize) {
        let n = self.nv;
        assert_eq!(b.len(), n * w);
        let (l, par) = (&self.l, &model.parent_dof);
        // Lᵀ Y = B, leaves first: row_i −= L_ki row_k.
        for k in (0..n).rev() {
            let mut i = par[k];
            while i != usize::MAX {
                let lki = l[i * n + k];
                let (lo, hi) = b.split_at_mut(k * w);
                let (ri, rk) = (&mut lo[i * w..(i + 1) * w], &hi[..w]);
                for (x, y) in ri.iter_mut().zip(rk) {
                    *x -= lki * y;
                }
                i = par[i];
            }
        }
        for k in 0..n {
            let d = self.d_inv[k];
            for x in &mut b[k * w..(k + 1) * w] {
                *x *= d;
            }
        }
        // L X = Z, root first: row_k −= L_ki row_i.
        for k in 0..n {
            let mut i = par[k];
            while i != usize::MAX {
                let lki = l[i * n + k];
                let (lo, hi) = b.split_at_mut(k * w);
                let (ri, rk) = (&lo[i * w..(i + 1) * w], &mut hi[..w]);
                for (x, y) in rk.iter_mut().zip(ri) {
                    *x -= lki * y;
                }
                i = par[i];
            }
        }
    }
}

/// Workspace and outputs of [`AbaDerivatives::compute`]; the three `nv × nv` outputs are views
/// into one row-major block `[∂q̈/∂q | ∂q̈/∂v | M⁻¹]`.
#[derive(Clone, Debug)]
pub struct AbaDerivatives {
    nv: usize,
    /// `q̈ = ABA(q, v, τ)`.
    pub ddq: Vec<f64>,
    /// RNEA derivatives at `a = q̈`.
    pub rnea: RneaDerivatives,
    ltdl: TreeLtdl,
    block: Vec<f64>,
}

impl AbaDerivatives {
    pub fn new(model: &Model) -> Self {
        let nv = model.nv;
        AbaDerivatives {
            nv,
            ddq: vec![0.0; nv],
            rnea: RneaDerivatives::new(model),
            ltdl: TreeLtdl::new(nv),
            block: vec![0.0; 3 * nv * nv],
        }
    }
    /// `∂q̈/∂q` (tangent perturbation `q ⊕ δ`).
    pub fn dddq_dq(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice_with_stride(&self.block, self.nv, self.nv, 3 * self.nv)
    }
    /// `∂q̈/∂v`.
    pub fn dddq_dv(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice_with_stride(
            &self.block[self.nv..],
            self.nv,
            self.nv,
            3 * self.nv,
        )
    }
    /// `∂q̈/∂τ = M⁻¹`, full symmetric.
    pub fn dddq_dtau(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice_with_stride(
            &self.block[2 * self.nv..],
            self.nv,
            self.nv,
            3 * self.nv,
        )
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
        // One row-major block [−∂τ/∂q | −∂τ/∂v | I] (nv × 3nv) solved at once: every sparse
        // update is then a contiguous row operation of length 3nv.
        let w = 3 * n;
        let (rq, rv) = self.rnea.dq_dv_slices();
        let b = &mut self.block;
        for r in 0..n {
            let row = &mut b[r * w..(r + 1) * w];
            for c in 0..n {
                row[c] = -rq[r * n + c];
                row[n + c] = -rv[r * n + c];
                row[2 * n + c] = 0.0;
            }
            row[2 * n + r] = 1.0;
        }
        self.ltdl.solve_rows_in_place(model, b, w);
        true
    }
}
