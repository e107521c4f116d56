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
    /// The same per row of `[A B]` (`nx`): `A[r, r]` for `r` in `nb..nv`, `A[r − nv, r]` for
    /// `r` in `nv + nb..nx`, 0 on the block rows `0..nb` and `nv..nv + nb`.
    drow: Vec<f64>,
    /// Entries of A's q rows that are zero under the pattern with this `nb` (`NONZERO_BITS`)
    /// or free (0), column-major, `nvp` per column: the q rows padded to whole 4-lane chunks (the padding
    /// rows, v rows of the matrix, are free), so that the check has no scalar tails.
    must_be_zero: Vec<u64>,
    /// The same for one column of B (all its q rows must be zero).
    b_must_be_zero: Vec<u64>,
    /// `nv` rounded up to a multiple of 4 (at most `nx`).
    nvp: usize,
    /// The loops may be compiled for AVX2 + FMA.
    avx2: bool,
}

/// The bits of an `f64` other than the sign: a must-be-zero entry's mask (±0 passes, a NaN
/// does not).
const NONZERO_BITS: u64 = !(1u64 << 63);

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
        let nvp = if nv.next_multiple_of(4) <= nx {
            nv.next_multiple_of(4)
        } else {
            nv
        };
        Self {
            nv,
            nb: 0,
            diag_qq: vec![0.0; nv],
            diag_qv: vec![0.0; nv],
            drow: vec![0.0; nx],
            must_be_zero: vec![0; 2 * nv * nvp],
            b_must_be_zero: (0..nvp)
                .map(|r| if r < nv { NONZERO_BITS } else { 0 })
                .collect(),
            nvp,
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
        for (c, m) in self
            .must_be_zero
            .chunks_exact_mut(self.nvp.max(1))
            .enumerate()
        {
            let cc = c % nv;
            for (r, m) in m.iter_mut().enumerate() {
                let in_block = r < nb && cc < nb;
                *m = if r == cc || in_block || r >= nv {
                    0
                } else {
                    NONZERO_BITS
                };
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
        let masks = (&self.must_be_zero[..], &self.b_must_be_zero[..]);
        if !pattern_holds(self.avx2, self.nvp, masks, a, b) {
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
        let nb = self.nb;
        let (dq, dv) = self.drow.split_at_mut(nv);
        dq[..nb].fill(0.0);
        dv[..nb].fill(0.0);
        dq[nb..].copy_from_slice(&self.diag_qq[..nv - nb]);
        dv[nb..].copy_from_slice(&self.diag_qv[..nv - nb]);
        true
    }

    /// The diagonals per row of `[A B]`'s A part (`nx`; see the field `drow`): the scale of
    /// row `r` of `A_qᵀX` is `drow[r]` on `X`'s row `r` (`r < nv`) or `r − nv`.
    pub(super) fn drow(&self) -> &[f64] {
        &self.drow
    }

    /// Columns `0..nb` and `nv..nv + nb` (the block's) as a bit mask.
    pub(super) fn block_cols(&self) -> u64 {
        let bits = |lo: usize, n: usize| -> u64 {
            (lo..lo + n)
                .map(|j| if j < 64 { 1u64 << j } else { 0 })
                .fold(0, |a, b| a | b)
        };
        bits(0, self.nb) | bits(self.nv, self.nb)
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
        self.add_block_product(isa, at, y.rb_mut(), x);
        let (dqq, dqv) = (&self.diag_qq[..nd], &self.diag_qv[..nd]);
        add_rows_scaled(self.simd(isa), nv, nb, y, dqq, dqv, x);
    }

    /// The leading block's part of [`Self::add_transposed_product`] alone (the diagonals are
    /// left to the caller).
    pub(super) fn add_block_product(
        &self,
        isa: Isa,
        at: MatRef<'_, f64>,
        y: MatMut<'_, f64>,
        x: MatRef<'_, f64>,
    ) {
        let mut y = y;
        let (nv, nb) = (self.nv, self.nb);
        if nb > 0 {
            // One product over rows 0..nv + nb (the block's rows in both halves and the q rows
            // between them, where A[0..nb, nb..nv] is zero: exact zeros added): for the A1 two
            // whole 12-row register blocks, instead of two 8-row products (the per-block cost
            // of a short partial block exceeded its arithmetic).
            let rows = (nv + nb).min(y.nrows());
            kernels::gemm(
                isa,
                y.rb_mut().subrows_mut(0, rows),
                Init::Acc,
                at.submatrix(0, 0, rows, nb),
                x.subrows(0, nb),
                1.0,
                false,
            );
        }
    }

    /// The diagonal loops run compiled for AVX2 + FMA.
    fn simd(&self, isa: Isa) -> bool {
        self.avx2 && isa != Isa::Portable
    }
}

/// `add_rows_scaled_impl`, 4 rows at a time with AVX2 when `simd` (LLVM's vectorization of
/// the loop checks lengths and aliasing per column: it cost 4× the arithmetic).
fn add_rows_scaled(
    simd: bool,
    nv: usize,
    nb: usize,
    y: MatMut<'_, f64>,
    dqq: &[f64],
    dqv: &[f64],
    x: MatRef<'_, f64>,
) {
    let mut y = y;
    let n = nv - nb;
    assert!(dqq.len() >= n && dqv.len() >= n && x.nrows() >= nv && y.nrows() >= 2 * nv);
    assert!(
        y.ncols() >= x.ncols()
            && (x.ncols() == 0 || n == 0 || (x.row_stride() == 1 && y.row_stride() == 1))
    );
    assert!(x.col_stride() >= 0 && y.col_stride() >= 0);
    #[cfg(target_arch = "x86_64")]
    if simd && n > 0 {
        let (ldx, ldy) = (x.col_stride() as usize, y.col_stride() as usize);
        // SAFETY: AVX2 detected (`simd`); rows < 2·nv of each of the x.ncols() columns, checked
        // above; y is borrowed mutably, so it does not overlap x.
        unsafe {
            add_rows_scaled_avx2(
                nv,
                nb,
                y.rb_mut().as_ptr_mut(),
                ldy,
                dqq.as_ptr(),
                dqv.as_ptr(),
                x.as_ptr(),
                ldx,
                x.ncols(),
            )
        };
        return;
    }
    let _ = simd;
    add_rows_scaled_impl(nv, nb, y, dqq, dqv, x);
}

/// [`add_rows_scaled_impl`] on raw columns: the same product and sum per entry (no FMA), so
/// the same bits.
///
/// # Safety
/// AVX2; rows `nb..2·nv` of `ncols` columns of y (stride `ldy`) and rows `nb..nv` of x
/// (stride `ldx`) are valid and do not overlap; `dqq`, `dqv` hold `nv − nb` entries.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn add_rows_scaled_avx2(
    nv: usize,
    nb: usize,
    y: *mut f64,
    ldy: usize,
    dqq: *const f64,
    dqv: *const f64,
    x: *const f64,
    ldx: usize,
    ncols: usize,
) {
    use core::arch::x86_64::*;
    let n = nv - nb;
    let n4 = n & !3;
    // SAFETY: the caller's contract.
    unsafe {
        for j in 0..ncols {
            let xc = x.add(nb + j * ldx);
            let yq = y.add(nb + j * ldy);
            let yv = y.add(nv + nb + j * ldy);
            let mut i = 0;
            while i < n4 {
                let xv = _mm256_loadu_pd(xc.add(i));
                let q = _mm256_mul_pd(_mm256_loadu_pd(dqq.add(i)), xv);
                let v = _mm256_mul_pd(_mm256_loadu_pd(dqv.add(i)), xv);
                _mm256_storeu_pd(yq.add(i), _mm256_add_pd(_mm256_loadu_pd(yq.add(i)), q));
                _mm256_storeu_pd(yv.add(i), _mm256_add_pd(_mm256_loadu_pd(yv.add(i)), v));
                i += 4;
            }
            for i in n4..n {
                *yq.add(i) += *dqq.add(i) * *xc.add(i);
                *yv.add(i) += *dqv.add(i) * *xc.add(i);
            }
        }
    }
}

/// Whether every entry of the first `nvp` rows of `a` and `b` flagged in the masks (`a`'s:
/// column-major, `nvp` per column; `b`'s: one column, the same for each) is ±0: one OR over
/// their bits, sign shifted out (a NaN counts as nonzero), without early exits; 4 lanes at a
/// time with AVX2 (`simd`; LLVM's vectorization of the portable loop reduces every column
/// horizontally).
fn pattern_holds(
    simd: bool,
    nvp: usize,
    (must_be_zero, b_must_be_zero): (&[u64], &[u64]),
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
) -> bool {
    let (na, nb) = (must_be_zero.len() / nvp, b.ncols());
    assert!(a.ncols() >= na && a.nrows() >= nvp && (nb == 0 || b.nrows() >= nvp));
    assert!(a.row_stride() == 1 && (nb == 0 || b.row_stride() == 1));
    assert!(a.col_stride() >= 0 && b.col_stride() >= 0 && b_must_be_zero.len() >= nvp);
    let (lda, ldb) = (a.col_stride() as usize, b.col_stride() as usize);
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: `simd` is set only when the CPU has AVX2; the extents were checked above.
        unsafe {
            return all_masked_zero_avx2(nvp, b.as_ptr(), ldb, nb, b_must_be_zero.as_ptr(), 0)
                && all_masked_zero_avx2(nvp, a.as_ptr(), lda, na, must_be_zero.as_ptr(), nvp);
        }
    }
    let _ = simd;
    let mut acc = 0u64;
    for j in 0..nb {
        for (x, m) in col_slice(b, j)[..nvp].iter().zip(b_must_be_zero) {
            acc |= x.to_bits() & m;
        }
    }
    for (c, m) in must_be_zero.chunks_exact(nvp).enumerate() {
        for (x, m) in col_slice(a, c)[..nvp].iter().zip(m) {
            acc |= x.to_bits() & m;
        }
    }
    acc == 0
}

/// [`pattern_holds`] over `ncols` columns at `x` (stride `ld`) with the mask of column `j` at
/// `m + j·mstride`, 4 rows per step (the chunks of a column unrolled for up to 32 rows; a
/// scalar tail only when the padded q rows would not fit in the column).
///
/// # Safety
/// AVX2; `nvp` rows of each column and of each mask are readable.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn all_masked_zero_avx2(
    nvp: usize,
    x: *const f64,
    ld: usize,
    ncols: usize,
    m: *const u64,
    mstride: usize,
) -> bool {
    // SAFETY: the caller's contract.
    unsafe {
        macro_rules! by_chunks {
            ($($c:literal)*) => {
                match nvp {
                    $($c => return masked_zero_chunks::<{ $c / 4 }>(x, ld, ncols, m, mstride),)*
                    _ => {}
                }
            };
        }
        by_chunks!(4 8 12 16 20 24 28 32);
        use core::arch::x86_64::*;
        let (mut acc, mut tail) = (_mm256_setzero_si256(), 0u64);
        let n4 = nvp & !3;
        for j in 0..ncols {
            let (xj, mj) = (x.add(j * ld), m.add(j * mstride));
            for r in (0..n4).step_by(4) {
                let xv = _mm256_loadu_si256(xj.add(r) as *const __m256i);
                let mv = _mm256_loadu_si256(mj.add(r) as *const __m256i);
                acc = _mm256_or_si256(acc, _mm256_and_si256(xv, mv));
            }
            for r in n4..nvp {
                tail |= (*xj.add(r)).to_bits() & *mj.add(r);
            }
        }
        _mm256_testz_si256(acc, acc) == 1 && tail == 0
    }
}

/// [`all_masked_zero_avx2`] with `nvp = 4·CH` (the chunks of a column unrolled).
///
/// # Safety
/// As there.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn masked_zero_chunks<const CH: usize>(
    x: *const f64,
    ld: usize,
    ncols: usize,
    m: *const u64,
    mstride: usize,
) -> bool {
    use core::arch::x86_64::*;
    // SAFETY: rows < 4·CH of each column and of its mask (the caller's contract).
    unsafe {
        let mut acc = _mm256_setzero_si256();
        let (mut xj, mut mj) = (x, m);
        for _ in 0..ncols {
            for r in 0..CH {
                let xv = _mm256_loadu_si256(xj.add(4 * r) as *const __m256i);
                let mv = _mm256_loadu_si256(mj.add(4 * r) as *const __m256i);
                acc = _mm256_or_si256(acc, _mm256_and_si256(xv, mv));
            }
            xj = xj.add(ld);
            mj = mj.add(mstride);
        }
        _mm256_testz_si256(acc, acc) == 1
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    /// The AVX2 and the portable check agree with each other and with the definition, on every
    /// entry that must be zero (a tiny value, a NaN and −0 there), for padded and unpadded `nv`.
    #[test]
    fn pattern_check_simd_and_portable_agree() {
        let simd_levels: &[bool] = if Isa::Avx2.supported() {
            &[false, true]
        } else {
            &[false]
        };
        for nx in [2, 6, 8, 12, 36] {
            let nv = nx / 2;
            let nu = 3;
            for nb in 0..=max_block(nv) {
                let mut rows = ConfigRows::new(nx);
                rows.set_block(nb);
                // values on the allowed entries, zeros elsewhere in the q rows, v rows dense
                let allowed = |r: usize, c: usize| {
                    let cc = c % nv;
                    r >= nv || r == cc || (r < nb && cc < nb)
                };
                let a0 = Mat::<f64>::from_fn(nx, nx, |r, c| {
                    if allowed(r, c) {
                        1.0 + (r * nx + c) as f64
                    } else {
                        0.0
                    }
                });
                let b0 =
                    Mat::<f64>::from_fn(nx, nu, |r, c| if r >= nv { 2.0 + c as f64 } else { 0.0 });
                let masks = (&rows.must_be_zero[..], &rows.b_must_be_zero[..]);
                for &simd in simd_levels {
                    assert!(pattern_holds(
                        simd,
                        rows.nvp,
                        masks,
                        a0.as_ref(),
                        b0.as_ref()
                    ));
                }
                for (r, c) in (0..nv).flat_map(|r| (0..nx).map(move |c| (r, c))) {
                    if allowed(r, c) {
                        continue;
                    }
                    for (x, holds) in [(1e-300, false), (f64::NAN, false), (-0.0, true)] {
                        let mut a = a0.clone();
                        a[(r, c)] = x;
                        for &simd in simd_levels {
                            let got = pattern_holds(simd, rows.nvp, masks, a.as_ref(), b0.as_ref());
                            assert_eq!(got, holds, "nx {nx} nb {nb} A({r}, {c}) = {x} simd {simd}");
                        }
                    }
                }
                for (r, c) in (0..nv).flat_map(|r| (0..nu).map(move |c| (r, c))) {
                    let mut b = b0.clone();
                    b[(r, c)] = f64::NAN;
                    for &simd in simd_levels {
                        let got = pattern_holds(simd, rows.nvp, masks, a0.as_ref(), b.as_ref());
                        assert!(!got, "nx {nx} nb {nb} B({r}, {c}) simd {simd}");
                    }
                }
            }
        }
    }
}
