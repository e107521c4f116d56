//! Sparsity of the configuration rows of the state equation, detected from the values.
//!
//! With `x = (q, v)` (`nv = nx/2` each) the state equation `q' = q ⊕ v·dt` makes the q rows of
//! `A` block diagonal in both halves — a dense leading `nb × nb` block (a floating base, `nb = 6`)
//! and a diagonal (the joints: 1 and dt) — and the q rows of `B` zero. Then `AᵀP′`, `AᵀP′A` and
//! `BᵀP′` need the dense kernel only for the v rows (and the `nb` block rows); the diagonals
//! cost `O(nv·nx)`. The pattern is checked per grid from the values (a pass over
//! `nv·(nx + nu)` entries); any other pattern keeps the dense products.

use super::kernels::{self, Init, Isa};
use faer::prelude::ReborrowMut;
use faer::{MatMut, MatRef};

/// The q rows of `[A B]` of one grid, when they have the pattern above.
pub(super) struct ConfigRows {
    nv: usize,
    nb: usize,
    /// `A[r, r]` and `A[r, nv + r]` for `r` in `nb..nv` (from index 0).
    diag_qq: Vec<f64>,
    diag_qv: Vec<f64>,
    /// Entries of A's q rows that are zero under the pattern with this `nb` (all ones) or free
    /// (0), column-major, `nv` per column.
    must_be_zero: Vec<u64>,
    /// The loops may be compiled for AVX2 + FMA.
    avx2: bool,
}

/// Widest leading block worth the structured path.
fn max_block(nv: usize) -> usize {
    nv / 2
}

/// All entries are ±0 (a NaN counts as nonzero); vectorizes as an OR reduction.
fn all_zero(s: &[f64]) -> bool {
    s.iter().fold(0u64, |acc, x| acc | (x.to_bits() << 1)) == 0
}

impl ConfigRows {
    /// Scratch for `nx` states (no allocation afterwards).
    pub(super) fn new(nx: usize) -> Self {
        let nv = nx / 2;
        Self {
            nv,
            nb: 0,
            diag_qq: vec![0.0; nv],
            diag_qv: vec![0.0; nv],
            must_be_zero: vec![0; 2 * nv * nv],
            avx2: Isa::Avx2.supported(),
        }
        .with_block(0)
    }

    /// Sets the block width and the zero pattern it implies.
    fn with_block(mut self, nb: usize) -> Self {
        self.set_block(nb);
        self
    }

    fn set_block(&mut self, nb: usize) {
        let nv = self.nv;
        self.nb = nb;
        for (c, m) in self.must_be_zero.chunks_exact_mut(nv.max(1)).enumerate() {
            let cc = c % nv;
            for (r, m) in m.iter_mut().enumerate() {
                let in_block = r < nb && cc < nb;
                *m = if r == cc || in_block { 0 } else { u64::MAX };
            }
        }
    }

    /// First row of `[A B]` past the q rows: the dense kernel multiplies rows `nv..nx`.
    pub(super) fn dense_rows(&self) -> usize {
        self.nv
    }

    /// Width of the leading block (its rows `0..nb` also go through the dense kernel).
    pub(super) fn block(&self) -> usize {
        self.nb
    }

    /// Whether `a` (`nx × nx`) and `b` (`nx × nu`) have the pattern; if so, keeps what the
    /// structured products read. The last grid's block width is tried first.
    pub(super) fn detect(&mut self, a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> bool {
        let nv = self.nv;
        if a.nrows() != 2 * nv || nv == 0 {
            return false;
        }
        if !pattern_holds(self.avx2, nv, &self.must_be_zero, a, b) {
            if (0..b.ncols()).any(|j| !all_zero(&col_slice(b, j)[..nv])) {
                return false;
            }
            // smallest nb such that every entry off the two diagonals lies in the leading blocks
            let mut nb = 0;
            for c in 0..2 * nv {
                let (cc, col) = (c % nv, col_slice(a, c));
                for (r, &x) in col[..nv].iter().enumerate() {
                    if r != cc && x != 0.0 {
                        nb = nb.max(r.max(cc) + 1);
                    }
                }
            }
            if nb > max_block(nv) {
                return false;
            }
            self.set_block(nb);
        }
        for r in self.nb..nv {
            self.diag_qq[r - self.nb] = a[(r, r)];
            self.diag_qv[r - self.nb] = a[(r, nv + r)];
        }
        true
    }

    /// `y += A_qᵀ x_q` (`y`, `x`: `nx × n`; only the q rows of `x` are read). `at` holds
    /// `A[0..nb, ·]ᵀ` in its first `nb` columns (`nx × nb` at least).
    pub(super) fn add_transposed_product(
        &self,
        isa: Isa,
        at: MatRef<'_, f64>,
        y: MatMut<'_, f64>,
        x: MatRef<'_, f64>,
    ) {
        let mut y = y;
        let (nv, nb, nd) = (self.nv, self.nb, self.nv - self.nb);
        if nb > 0 {
            let xb = x.subrows(0, nb);
            // Rows up to a whole vector: A[0..nb, nb..] is zero in both halves, so the extra
            // rows add exact zeros, and the kernel stores without lane masks (slow on AMD).
            let rows = nb.next_multiple_of(4).min(nv);
            for r in [0, nv] {
                let blk = at.submatrix(r, 0, rows, nb);
                kernels::gemm(
                    isa,
                    y.rb_mut().subrows_mut(r, rows),
                    Init::Acc,
                    blk,
                    xb,
                    1.0,
                    false,
                );
            }
        }
        let (dqq, dqv) = (&self.diag_qq[..nd], &self.diag_qv[..nd]);
        add_rows_scaled(self.simd(isa), nv, nb, y, dqq, dqv, x);
    }

    /// `c += y_{·q} A_q` (`c`, `y`: `m × nx`). With `lower` (square `c`), the diagonal columns
    /// are updated on and below the diagonal only (the block columns in full).
    pub(super) fn add_product(
        &self,
        isa: Isa,
        c: MatMut<'_, f64>,
        y: MatRef<'_, f64>,
        lower: bool,
        a: MatRef<'_, f64>,
    ) {
        let mut c = c;
        let (nv, nb, nd) = (self.nv, self.nb, self.nv - self.nb);
        if nb > 0 {
            let yb = y.subcols(0, nb);
            for col in [0, nv] {
                let blk = a.submatrix(0, col, nb, nb);
                kernels::gemm(
                    isa,
                    c.rb_mut().subcols_mut(col, nb),
                    Init::Acc,
                    yb,
                    blk,
                    1.0,
                    false,
                );
            }
        }
        let (dqq, dqv) = (&self.diag_qq[..nd], &self.diag_qv[..nd]);
        add_cols_scaled(self.simd(isa), nv, nb, c, dqq, dqv, y, lower);
    }

    /// The diagonal loops run compiled for AVX2 + FMA.
    fn simd(&self, isa: Isa) -> bool {
        self.avx2 && isa != Isa::Portable
    }
}

/// `$name(simd, args…)` runs `$imp(args…)` compiled for AVX2 + FMA when `simd` (LLVM
/// vectorizes its loops 4-wide), plain otherwise.
macro_rules! simd_variant {
    ($(fn $name:ident($($arg:ident: $ty:ty),*) $(-> $ret:ty)? = $imp:ident;)*) => {$(
        #[allow(clippy::too_many_arguments)]
        fn $name(simd: bool, $($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            #[allow(clippy::too_many_arguments)]
            unsafe fn avx2($($arg: $ty),*) $(-> $ret)? {
                $imp($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            if simd {
                // SAFETY: `simd` is set only when the CPU has AVX2 and FMA.
                return unsafe { avx2($($arg),*) };
            }
            let _ = simd;
            $imp($($arg),*)
        }
    )*};
}

simd_variant! {
    fn pattern_holds(nv: usize, must_be_zero: &[u64], a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> bool = pattern_holds_impl;
    fn add_rows_scaled(nv: usize, nb: usize, y: MatMut<'_, f64>, dqq: &[f64], dqv: &[f64], x: MatRef<'_, f64>) = add_rows_scaled_impl;
    fn add_cols_scaled(nv: usize, nb: usize, c: MatMut<'_, f64>, dqq: &[f64], dqv: &[f64], y: MatRef<'_, f64>, lower: bool) = add_cols_scaled_impl;
}

/// Whether every entry of `a`'s q rows flagged in `must_be_zero` (column-major, `nv` per
/// column) and of `b`'s q rows is ±0: one OR over their bits, sign shifted out (a NaN counts as
/// nonzero), without early exits so that it vectorizes.
#[inline(always)]
fn pattern_holds_impl(
    nv: usize,
    must_be_zero: &[u64],
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
) -> bool {
    let mut acc = 0u64;
    for j in 0..b.ncols() {
        for x in &col_slice(b, j)[..nv] {
            acc |= x.to_bits() << 1;
        }
    }
    for (c, m) in must_be_zero.chunks_exact(nv).enumerate() {
        for (x, m) in col_slice(a, c)[..nv].iter().zip(m) {
            acc |= (x.to_bits() << 1) & m;
        }
    }
    acc == 0
}

/// `y[r, j] += dqq[r−nb]·x[r, j]`, `y[nv+r, j] += dqv[r−nb]·x[r, j]` for `r` in `nb..nv`.
#[inline(always)]
fn add_rows_scaled_impl(
    nv: usize,
    nb: usize,
    y: MatMut<'_, f64>,
    dqq: &[f64],
    dqv: &[f64],
    x: MatRef<'_, f64>,
) {
    let mut y = y;
    let n = nv - nb;
    let (dqq, dqv) = (&dqq[..n], &dqv[..n]);
    for j in 0..x.ncols() {
        let xc = &col_slice(x, j)[nb..nv];
        let (yq, yv) = col_slice_mut(y.rb_mut(), j).split_at_mut(nv);
        let (yq, yv) = (&mut yq[nb..nv], &mut yv[nb..nv]);
        for i in 0..n {
            yq[i] += dqq[i] * xc[i];
            yv[i] += dqv[i] * xc[i];
        }
    }
}

/// `c[·, r] += dqq[r−nb]·y[·, r]`, `c[·, nv+r] += dqv[r−nb]·y[·, r]` for `r` in `nb..nv`; with
/// `lower` only on and below the diagonal of `c`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn add_cols_scaled_impl(
    nv: usize,
    nb: usize,
    c: MatMut<'_, f64>,
    dqq: &[f64],
    dqv: &[f64],
    y: MatRef<'_, f64>,
    lower: bool,
) {
    let mut c = c;
    for r in nb..nv {
        let yc = col_slice(y, r);
        for (col, d) in [(r, dqq[r - nb]), (nv + r, dqv[r - nb])] {
            let i0 = if lower { col } else { 0 };
            let cc = &mut col_slice_mut(c.rb_mut(), col)[i0..];
            let yc = &yc[i0..cc.len() + i0];
            for i in 0..cc.len() {
                cc[i] += d * yc[i];
            }
        }
    }
}

#[inline(always)]
#[track_caller]
fn col_slice<'a>(m: MatRef<'a, f64>, j: usize) -> &'a [f64] {
    m.col(j)
        .try_as_col_major()
        .expect("unit row stride")
        .as_slice()
}

#[inline(always)]
#[track_caller]
fn col_slice_mut<'a>(m: MatMut<'a, f64>, j: usize) -> &'a mut [f64] {
    m.col_mut(j)
        .try_as_col_major_mut()
        .expect("unit row stride")
        .as_slice_mut()
}
