#![allow(missing_docs)]
//! Small dense row-major matrices with fixed capacity: stage-level linear
//! algebra (sizes below ~100) without allocation after construction.

use std::fmt;

/// Row-major matrix whose dimensions can change within a fixed capacity.
#[derive(Clone)]
pub struct DMat {
    r: usize,
    c: usize,
    cap: usize,
    data: Vec<f64>,
}

impl fmt::Debug for DMat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "DMat {}x{}", self.r, self.c)?;
        for i in 0..self.r {
            writeln!(f, "{:?}", &self.data[i * self.c..(i + 1) * self.c])?;
        }
        Ok(())
    }
}

/// A singular pivot at `index`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Singular {
    pub index: usize,
}

impl DMat {
    pub fn with_capacity(rows: usize, cols: usize) -> Self {
        Self {
            r: rows,
            c: cols,
            cap: rows * cols,
            data: vec![0.0; rows * cols],
        }
    }
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self::with_capacity(rows, cols)
    }
    /// Changes the shape (within capacity) and zeroes the entries.
    #[track_caller]
    pub fn reshape(&mut self, rows: usize, cols: usize) {
        assert!(
            rows * cols <= self.cap,
            "DMat capacity {} < {}x{}",
            self.cap,
            rows,
            cols
        );
        self.r = rows;
        self.c = cols;
        self.data[..rows * cols].fill(0.0);
    }
    #[inline]
    pub fn rows(&self) -> usize {
        self.r
    }
    #[inline]
    pub fn cols(&self) -> usize {
        self.c
    }
    #[inline]
    pub fn at(&self, i: usize, j: usize) -> f64 {
        debug_assert!(i < self.r && j < self.c);
        self.data[i * self.c + j]
    }
    #[inline]
    pub fn at_mut(&mut self, i: usize, j: usize) -> &mut f64 {
        debug_assert!(i < self.r && j < self.c);
        &mut self.data[i * self.c + j]
    }
    #[inline]
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.c..(i + 1) * self.c]
    }
    #[inline]
    pub fn row_mut(&mut self, i: usize) -> &mut [f64] {
        let c = self.c;
        &mut self.data[i * c..(i + 1) * c]
    }
    pub fn fill(&mut self, x: f64) {
        let n = self.r * self.c;
        self.data[..n].fill(x);
    }
    pub fn set_identity(&mut self, n: usize) {
        self.reshape(n, n);
        for i in 0..n {
            *self.at_mut(i, i) = 1.0;
        }
    }
    pub fn copy_from(&mut self, o: &DMat) {
        self.reshape_uninit(o.r, o.c);
        let n = o.r * o.c;
        self.data[..n].copy_from_slice(&o.data[..n]);
    }
}

impl DMat {
    /// The `rows × cols` block at (`r0`, `c0`) (row-major, leading dimension `cols()`).
    #[inline]
    #[track_caller]
    pub fn block(&self, r0: usize, c0: usize, rows: usize, cols: usize) -> Block<'_> {
        assert!(
            r0 + rows <= self.r && c0 + cols <= self.c,
            "DMat block out of range"
        );
        Block {
            data: &self.data[r0 * self.c + c0..],
            rows,
            cols,
            ld: self.c,
        }
    }
    /// The whole matrix read column-major: its transpose (`cols × rows`), writable.
    pub fn t_mut(&mut self) -> faer::MatMut<'_, f64> {
        let (r, c) = (self.r, self.c);
        faer::MatMut::from_column_major_slice_with_stride_mut(
            &mut self.data[..r * c],
            c,
            r,
            c.max(1),
        )
    }
    /// The entries in use (row-major, `rows() × cols()`).
    #[inline]
    pub fn as_slice(&self) -> &[f64] {
        &self.data[..self.r * self.c]
    }
    #[inline]
    pub fn as_mut_slice(&mut self) -> &mut [f64] {
        let n = self.r * self.c;
        &mut self.data[..n]
    }
    /// Changes the shape (within capacity) without zeroing: for outputs that
    /// are written whole before they are read.
    #[track_caller]
    pub fn reshape_uninit(&mut self, rows: usize, cols: usize) {
        assert!(
            rows * cols <= self.cap,
            "DMat capacity {} < {}x{}",
            self.cap,
            rows,
            cols
        );
        self.r = rows;
        self.c = cols;
    }
}

/// Row-major block of a matrix: entry (i, j) at `data[i·ld + j]`.
#[derive(Clone, Copy)]
pub struct Block<'a> {
    pub data: &'a [f64],
    pub rows: usize,
    pub cols: usize,
    pub ld: usize,
}

impl<'a> Block<'a> {
    /// The same memory read column-major: the transpose (`cols × rows`).
    pub fn t(self) -> faer::MatRef<'a, f64> {
        let n = if self.rows == 0 {
            0
        } else {
            (self.rows - 1) * self.ld + self.cols
        };
        faer::MatRef::from_column_major_slice_with_stride(
            &self.data[..n],
            self.cols,
            self.rows,
            self.ld.max(self.cols),
        )
    }
}

/// `dst = src` from a row-major block into a column-major view of the same
/// shape: a plain loop, cheaper at these sizes than the masked SIMD tiles of
/// `kernels::transpose_into` (masked stores are slow on AMD Zen).
pub fn store_col_major(src: Block<'_>, dst: faer::MatMut<'_, f64>) {
    let (m, n) = (src.rows, src.cols);
    assert!(dst.nrows() == m && dst.ncols() == n, "store_col_major dims");
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        dst.row_stride() == 1 && dst.col_stride() >= 0,
        "store_col_major strides"
    );
    assert!(
        src.data.len() >= (m - 1) * src.ld + n,
        "store_col_major source extent"
    );
    let ldd = dst.col_stride() as usize;
    let p = dst.as_ptr_mut();
    let (s, lds) = (src.data.as_ptr(), src.ld);
    let (mut i0, mut j0) = (0, 0);
    #[cfg(target_arch = "x86_64")]
    if m >= 4 && n >= 4 && crate::riccati::Isa::detect() != crate::riccati::Isa::Portable {
        // SAFETY: AVX2 available (any level above portable); the tiles lie
        // inside both extents (checked above).
        unsafe { transpose_tiles_avx2(s, lds, p, ldd, m / 4, n / 4) };
        (i0, j0) = (m - m % 4, n - n % 4);
    }
    // SAFETY (both loops): i < m and j < n, inside `src` and `dst` (checked above).
    // The rows below the tiles, then the columns right of them.
    for i in i0..m {
        for j in 0..n {
            unsafe { *p.add(i + j * ldd) = *s.add(i * lds + j) };
        }
    }
    for j in j0..n {
        for i in 0..i0 {
            unsafe { *p.add(i + j * ldd) = *s.add(i * lds + j) };
        }
    }
}

/// The `4·ti × 4·tj` leading part of the row-major `s` (leading dimension `lds`)
/// into the column-major `d` (column stride `ldd`), by 4 × 4 register transposes.
///
/// # Safety
/// AVX2 available; both extents hold the tiles.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn transpose_tiles_avx2(
    s: *const f64,
    lds: usize,
    d: *mut f64,
    ldd: usize,
    ti: usize,
    tj: usize,
) {
    use std::arch::x86_64::*;
    for bi in 0..ti {
        for bj in 0..tj {
            let (i, j) = (4 * bi, 4 * bj);
            // SAFETY: rows i..i+4 and columns j..j+4 are inside both matrices.
            unsafe {
                let r0 = _mm256_loadu_pd(s.add(i * lds + j));
                let r1 = _mm256_loadu_pd(s.add((i + 1) * lds + j));
                let r2 = _mm256_loadu_pd(s.add((i + 2) * lds + j));
                let r3 = _mm256_loadu_pd(s.add((i + 3) * lds + j));
                let t0 = _mm256_unpacklo_pd(r0, r1);
                let t1 = _mm256_unpackhi_pd(r0, r1);
                let t2 = _mm256_unpacklo_pd(r2, r3);
                let t3 = _mm256_unpackhi_pd(r2, r3);
                _mm256_storeu_pd(d.add(i + j * ldd), _mm256_permute2f128_pd(t0, t2, 0x20));
                _mm256_storeu_pd(
                    d.add(i + (j + 1) * ldd),
                    _mm256_permute2f128_pd(t1, t3, 0x20),
                );
                _mm256_storeu_pd(
                    d.add(i + (j + 2) * ldd),
                    _mm256_permute2f128_pd(t0, t2, 0x31),
                );
                _mm256_storeu_pd(
                    d.add(i + (j + 3) * ldd),
                    _mm256_permute2f128_pd(t1, t3, 0x31),
                );
            }
        }
    }
}

/// Mirrors the lower triangle of a square column-major matrix onto its upper one.
pub fn mirror_lower(m: faer::MatMut<'_, f64>) {
    let n = m.nrows();
    assert!(m.ncols() == n, "mirror_lower needs a square matrix");
    if n == 0 {
        return;
    }
    assert!(
        m.row_stride() == 1 && m.col_stride() >= 0,
        "mirror_lower strides"
    );
    let ld = m.col_stride() as usize;
    let p = m.as_ptr_mut();
    // Column blocks of 4 below the diagonal tiles by the tile transpose (the
    // source and destination tiles are disjoint), the rest entry by entry.
    let mut j_done = 0;
    #[cfg(target_arch = "x86_64")]
    if n >= 8 && crate::riccati::Isa::detect() != crate::riccati::Isa::Portable {
        for bj in 0..n / 4 {
            let j = 4 * bj;
            let (i, rows) = (j + 4, (n - j - 4) / 4);
            // SAFETY: AVX2 available (above portable); rows i..i+4·rows < n
            // and columns j..j+4 < n.
            // Lower tile (i.., j..) read as row-major with leading dimension ld
            // is the transpose of the upper tile (j.., i..).
            unsafe { transpose_tiles_avx2(p.add(i + j * ld), ld, p.add(j + i * ld), ld, 1, rows) };
        }
        j_done = n - n % 4;
    }
    // Left by the tiles: the entries below the diagonal inside the diagonal
    // 4 × 4 blocks of the tiled columns, then rows j_done.. of every column.
    for j0 in (0..j_done).step_by(4) {
        for j in j0..j0 + 3 {
            for i in j + 1..j0 + 4 {
                // SAFETY: i, j < j_done ≤ n inside the n × n view (unit row stride).
                unsafe { *p.add(j + i * ld) = *p.add(i + j * ld) };
            }
        }
    }
    for i in j_done.max(1)..n {
        for j in 0..i {
            // SAFETY: i, j < n inside the n × n view.
            unsafe { *p.add(j + i * ld) = *p.add(i + j * ld) };
        }
    }
}

/// `C = C0 + α·A·B` (`C0` = 0 when `None`) on row-major blocks, by the SIMD
/// kernels of the Riccati recursion (`Cᵀ = Bᵀ·Aᵀ` on the column-major view of
/// the same memory). `C` is `a.rows × b.cols` at `c[i·ldc + j]`; with `upper`,
/// only its entries on and above the diagonal are guaranteed.
#[track_caller]
#[allow(clippy::too_many_arguments)]
pub fn mul_rows(
    isa: crate::riccati::Isa,
    c: &mut [f64],
    ldc: usize,
    c0: Option<Block<'_>>,
    a: Block<'_>,
    b: Block<'_>,
    alpha: f64,
    upper: bool,
) {
    use crate::riccati::kernels::{Init, gemm};
    let (m, n) = (a.rows, b.cols);
    assert_eq!(a.cols, b.rows, "mul_rows inner dims");
    if m == 0 || n == 0 {
        return;
    }
    let len = (m - 1) * ldc + n;
    let cv = faer::MatMut::from_column_major_slice_with_stride_mut(&mut c[..len], n, m, ldc.max(n));
    let init = match c0 {
        Some(c0) => {
            assert!(c0.rows == m && c0.cols == n, "mul_rows C0 dims");
            Init::From(c0.t())
        }
        None => Init::Zero,
    };
    gemm(isa, cv, init, b.t(), a.t(), alpha, upper);
}

/// out = alpha·op(a)·op(b) + beta·out over the block sizes of `out`;
/// `ta`/`tb` transpose. Panics on dimension mismatch.
#[track_caller]
pub fn gemm(out: &mut DMat, beta: f64, alpha: f64, a: &DMat, ta: bool, b: &DMat, tb: bool) {
    let (m, k) = if ta { (a.c, a.r) } else { (a.r, a.c) };
    let (k2, n) = if tb { (b.c, b.r) } else { (b.r, b.c) };
    assert_eq!(k, k2, "gemm inner dims");
    assert!(
        out.r == m && out.c == n,
        "gemm out dims {}x{} vs {}x{}",
        out.r,
        out.c,
        m,
        n
    );
    for i in 0..m {
        for j in 0..n {
            let mut s = 0.0;
            for l in 0..k {
                let x = if ta { a.at(l, i) } else { a.at(i, l) };
                let y = if tb { b.at(j, l) } else { b.at(l, j) };
                s += x * y;
            }
            let o = out.at_mut(i, j);
            *o = if beta == 0.0 {
                alpha * s
            } else {
                beta * *o + alpha * s
            };
        }
    }
}

/// y = alpha·op(a)·x + beta·y.
#[track_caller]
#[inline] // into the AVX2 builds of the stage evaluation and expansion
pub fn gemv(y: &mut [f64], beta: f64, alpha: f64, a: &DMat, ta: bool, x: &[f64]) {
    let (m, k) = if ta { (a.c, a.r) } else { (a.r, a.c) };
    assert!(x.len() == k && y.len() == m, "gemv dims");
    if ta {
        for yi in y.iter_mut() {
            *yi *= beta;
        }
        for l in 0..k {
            let xl = alpha * x[l];
            if xl != 0.0 {
                let row = a.row(l);
                for i in 0..m {
                    y[i] += row[i] * xl;
                }
            }
        }
    } else {
        for i in 0..m {
            let row = a.row(i);
            let mut s = 0.0;
            for l in 0..k {
                s += row[l] * x[l];
            }
            y[i] = if beta == 0.0 {
                alpha * s
            } else {
                beta * y[i] + alpha * s
            };
        }
    }
}

/// Row `p` (shared) and row `r ≠ p` (mutable) of a row-major `n`-column matrix.
fn row_pair(data: &mut [f64], n: usize, p: usize, r: usize) -> (&[f64], &mut [f64]) {
    if p < r {
        let (x, y) = data.split_at_mut(r * n);
        (&x[p * n..(p + 1) * n], &mut y[..n])
    } else {
        let (x, y) = data.split_at_mut(p * n);
        (&y[..n], &mut x[r * n..(r + 1) * n])
    }
}

/// In-place inverse by Gauss–Jordan elimination with partial pivoting; `work`
/// must have capacity for the same shape. Sizes here are small (≤ ~40).
pub fn invert(a: &mut DMat, work: &mut DMat) -> Result<(), Singular> {
    let n = a.r;
    assert_eq!(a.r, a.c);
    if n <= SMALL {
        return invert_small(a);
    }
    work.set_identity(n);
    let scale = (0..n * n)
        .map(|k| a.data[k].abs())
        .fold(0.0, f64::max)
        .max(1e-300);
    for col in 0..n {
        let mut p = col;
        let mut best = a.at(col, col).abs();
        for r in col + 1..n {
            let x = a.at(r, col).abs();
            if x > best {
                best = x;
                p = r;
            }
        }
        if best <= 1e-14 * scale {
            return Err(Singular { index: col });
        }
        if p != col {
            for j in 0..n {
                a.data.swap(col * n + j, p * n + j);
                work.data.swap(col * n + j, p * n + j);
            }
        }
        let inv = 1.0 / a.at(col, col);
        for j in 0..n {
            *a.at_mut(col, j) *= inv;
            *work.at_mut(col, j) *= inv;
        }
        for r in 0..n {
            if r != col {
                let f = a.at(r, col);
                if f != 0.0 {
                    // Row slices (no per-entry bounds checks); same arithmetic.
                    let (pa, ra) = row_pair(&mut a.data, n, col, r);
                    for (x, y) in ra.iter_mut().zip(pa) {
                        *x -= f * y;
                    }
                    let (pw, rw) = row_pair(&mut work.data, n, col, r);
                    for (x, y) in rw.iter_mut().zip(pw) {
                        *x -= f * y;
                    }
                }
            }
        }
    }
    a.copy_from(work);
    Ok(())
}

/// Largest size [`invert`] eliminates in a stack array.
const SMALL: usize = 8;

/// [`invert`] for n ≤ [`SMALL`] on the augmented rows `[A | I]` in a stack
/// array (the same pivots and operations, so the same results, without the
/// row splitting and bounds checks of the general loop).
fn invert_small(a: &mut DMat) -> Result<(), Singular> {
    let n = a.r;
    let mut m = [[0.0f64; 2 * SMALL]; SMALL];
    for (i, row) in m.iter_mut().enumerate().take(n) {
        row[..n].copy_from_slice(a.row(i));
        row[SMALL + i] = 1.0;
    }
    let scale = a
        .as_slice()
        .iter()
        .map(|x| x.abs())
        .fold(0.0, f64::max)
        .max(1e-300);
    for col in 0..n {
        let mut p = col;
        let mut best = m[col][col].abs();
        for (r, row) in m.iter().enumerate().take(n).skip(col + 1) {
            let x = row[col].abs();
            if x > best {
                best = x;
                p = r;
            }
        }
        if best <= 1e-14 * scale {
            return Err(Singular { index: col });
        }
        m.swap(col, p);
        let inv = 1.0 / m[col][col];
        for x in m[col].iter_mut() {
            *x *= inv;
        }
        let pivot = m[col];
        for (r, row) in m.iter_mut().enumerate().take(n) {
            let f = row[col];
            if r != col && f != 0.0 {
                for (x, y) in row.iter_mut().zip(&pivot) {
                    *x -= f * y;
                }
            }
        }
    }
    for (i, row) in m.iter().enumerate().take(n) {
        a.row_mut(i).copy_from_slice(&row[SMALL..SMALL + n]);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mul_rows_matches_naive_product_on_blocks() {
        use crate::riccati::Isa;
        let mut s = 7u64;
        let mut fill = |m: &mut DMat| {
            for x in m.as_mut_slice() {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                *x = ((s >> 33) as f64 / (1u64 << 31) as f64) - 0.5;
            }
        };
        // Blocks inside larger matrices (offsets, leading dimensions > cols).
        let (m, k) = (13, 9);
        let (mut a, mut c0) = (DMat::zeros(m + 2, k + 3), DMat::zeros(m + 1, 20));
        fill(&mut a);
        fill(&mut c0);
        for isa in Isa::available() {
            for (n, with_c0, upper) in [(11, false, false), (11, true, false), (m, true, true)] {
                let mut b = DMat::zeros(k + 1, n + 4);
                fill(&mut b);
                let (ab, bb) = (a.block(2, 1, m, k), b.block(1, 3, k, n));
                let cb = with_c0.then(|| c0.block(1, 2, m, n));
                let ldc = n + 2;
                let mut c = vec![f64::NAN; m * ldc];
                mul_rows(isa, &mut c, ldc, cb, ab, bb, -0.5, upper);
                for i in 0..m {
                    for j in (if upper { i } else { 0 })..n {
                        let mut e = cb.map_or(0.0, |c| c.data[i * c.ld + j]);
                        for p in 0..k {
                            e -= 0.5 * ab.data[i * ab.ld + p] * bb.data[p * bb.ld + j];
                        }
                        let got = c[i * ldc + j];
                        assert!((got - e).abs() < 1e-12, "{isa:?} ({i},{j}): {got} vs {e}");
                    }
                }
            }
        }
    }

    #[test]
    fn store_col_major_and_mirror_lower_match_indexing() {
        let (m, n, ld) = (5, 7, 9);
        let data: Vec<f64> = (0..m * ld).map(|k| k as f64 * 0.5 - 3.0).collect();
        let src = Block {
            data: &data,
            rows: m,
            cols: n,
            ld,
        };
        // Into a padded column-major view (column stride 6 > 5 rows).
        let mut buf = vec![f64::NAN; 6 * n];
        let mut dst = faer::MatMut::from_column_major_slice_with_stride_mut(&mut buf, m, n, 6);
        store_col_major(src, dst.as_mut());
        for i in 0..m {
            for j in 0..n {
                assert_eq!(dst[(i, j)], data[i * ld + j]);
            }
        }
        let mut sq =
            faer::Mat::<f64>::from_fn(4, 4, |i, j| if i >= j { (10 * i + j) as f64 } else { -1.0 });
        mirror_lower(sq.as_mut());
        for i in 0..4 {
            for j in 0..4 {
                assert_eq!(sq[(i, j)], (10 * i.max(j) + i.min(j)) as f64);
            }
        }
    }

    #[test]
    fn tiled_transposes_match_indexing_at_solver_sizes() {
        // Tiles and edges: multiples of 4 and not, above and below the tile size.
        for (m, n) in [(36, 36), (18, 36), (30, 48), (13, 9), (3, 17), (12, 12)] {
            let ld = n + 3;
            let data: Vec<f64> = (0..m * ld).map(|k| k as f64 * 0.25 - 7.0).collect();
            let src = Block {
                data: &data,
                rows: m,
                cols: n,
                ld,
            };
            let mut dst = faer::Mat::<f64>::from_fn(m, n, |_, _| f64::NAN);
            store_col_major(src, dst.as_mut());
            for i in 0..m {
                for j in 0..n {
                    assert_eq!(dst[(i, j)], data[i * ld + j], "{m}x{n} ({i},{j})");
                }
            }
        }
        for n in [5, 8, 12, 13, 18, 36, 39] {
            let mut sq =
                faer::Mat::<f64>::from_fn(
                    n,
                    n,
                    |i, j| if i >= j { (100 * i + j) as f64 } else { -1.0 },
                );
            mirror_lower(sq.as_mut());
            for i in 0..n {
                for j in 0..n {
                    assert_eq!(
                        sq[(i, j)],
                        (100 * i.max(j) + i.min(j)) as f64,
                        "{n} ({i},{j})"
                    );
                }
            }
        }
    }

    #[test]
    fn inverse_roundtrip() {
        let n = 7;
        let mut a = DMat::zeros(n, n);
        let mut s = 1u64;
        for i in 0..n {
            for j in 0..n {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
                *a.at_mut(i, j) =
                    ((s >> 33) as f64 / (1u64 << 31) as f64) - 0.5 + if i == j { 0.1 } else { 0.0 };
            }
        }
        let a0 = a.clone();
        let mut w = DMat::zeros(n, n);
        invert(&mut a, &mut w).unwrap();
        let mut p = DMat::zeros(n, n);
        gemm(&mut p, 0.0, 1.0, &a0, false, &a, false);
        for i in 0..n {
            for j in 0..n {
                assert!((p.at(i, j) - if i == j { 1.0 } else { 0.0 }).abs() < 1e-10);
            }
        }
        let mut q = DMat::zeros(n, n);
        gemm(&mut q, 0.0, 1.0, &a0, true, &a, true);
        assert!((q.at(2, 2) - 1.0).abs() < 1e-10);
        let mut sing = DMat::zeros(2, 2);
        *sing.at_mut(0, 0) = 1.0;
        *sing.at_mut(1, 0) = 2.0;
        assert_eq!(invert(&mut sing, &mut w), Err(Singular { index: 1 }));
    }
}
