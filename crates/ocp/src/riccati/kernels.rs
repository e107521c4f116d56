//! Small dense kernels for the Riccati recursion (column-major `f64`, sizes ≲ 50).
//!
//! At nx = 36, nu = 12 faer's GEMM dispatch and packing cost as much as the arithmetic, so
//! the recursion uses one register-blocked `C (+)= α·A·B` kernel (AVX-512 or AVX2+FMA, the best
//! the CPU has, chosen once at run time and cappable by `KAIROS_SIMD`; a portable loop otherwise)
//! plus a scalar 12×12 Cholesky and SIMD triangular solves. Transposed products are formed by transposing the
//! left operand once (`transpose_into`) so that every product is an A·B with unit row stride.

use faer::prelude::ReborrowMut;
use faer::{MatMut, MatRef};

/// Instruction set used by the kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// AVX-512F register-blocked kernels.
    Avx512,
    /// AVX2 + FMA register-blocked kernels (16 ymm registers).
    Avx2,
    /// Plain loops (any CPU).
    Portable,
}

/// Environment variable that caps [`Isa::detect`]: `portable`, `avx2` or `avx512`.
pub const SIMD_ENV: &str = "KAIROS_SIMD";

impl Isa {
    /// Every level, best first.
    pub const ALL: [Isa; 3] = [Isa::Avx512, Isa::Avx2, Isa::Portable];

    /// Whether this CPU can run the level.
    pub fn supported(self) -> bool {
        match self {
            Isa::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// Levels this CPU can run, best first.
    pub fn available() -> impl Iterator<Item = Isa> {
        Isa::ALL.into_iter().filter(|i| i.supported())
    }

    /// Best level of the CPU, ignoring [`SIMD_ENV`].
    pub fn best() -> Self {
        Isa::available().next().unwrap_or(Isa::Portable)
    }

    /// `portable`, `avx2` or `avx512` (case-insensitive).
    pub fn parse(s: &str) -> Option<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "portable" => Some(Isa::Portable),
            "avx2" => Some(Isa::Avx2),
            "avx512" => Some(Isa::Avx512),
            _ => None,
        }
    }

    /// Level to use: the CPU's best, capped by [`SIMD_ENV`] when set (a level the CPU lacks
    /// gives the best one below it). The variable is read once per process.
    ///
    /// # Panics
    /// If [`SIMD_ENV`] is set to an unknown value (at solver construction, not in a solve).
    pub fn detect() -> Self {
        static CHOSEN: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
        *CHOSEN.get_or_init(|| match std::env::var(SIMD_ENV) {
            Ok(v) => {
                let want = Isa::parse(&v).unwrap_or_else(|| {
                    panic!("{SIMD_ENV}={v:?}: expected portable, avx2 or avx512")
                });
                Isa::ALL
                    .into_iter()
                    .skip_while(|&i| i != want)
                    .find(|i| i.supported())
                    .unwrap_or(Isa::Portable)
            }
            Err(_) => Isa::best(),
        })
    }
}

/// Raw column-major operand: pointer, rows, cols, column stride (row stride 1).
#[derive(Clone, Copy)]
struct Raw {
    ptr: *const f64,
    m: usize,
    n: usize,
    ld: usize,
}

#[track_caller]
fn raw(a: MatRef<'_, f64>) -> Raw {
    assert!(
        a.row_stride() == 1 || a.nrows() <= 1,
        "kernels need unit row stride"
    );
    assert!(
        a.col_stride() >= 0,
        "kernels need a non-negative column stride"
    );
    Raw {
        ptr: a.as_ptr(),
        m: a.nrows(),
        n: a.ncols(),
        ld: (a.col_stride() as usize).max(a.nrows()),
    }
}

/// What `C` starts from in [`gemm`].
#[derive(Clone, Copy)]
pub enum Init<'a> {
    /// `C = α·A·B`.
    Zero,
    /// `C += α·A·B`.
    Acc,
    /// `C = C0 + α·A·B` (saves a separate copy pass).
    From(MatRef<'a, f64>),
}

/// `C (=|+=) α·A·B` as told by `init`. With `lower`, only entries on and below the diagonal of
/// `C` are guaranteed (some above it may be written too).
///
/// # Panics
/// On mismatched dimensions or non-unit row strides.
#[track_caller]
pub fn gemm(
    isa: Isa,
    c: MatMut<'_, f64>,
    init: Init<'_>,
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    alpha: f64,
    lower: bool,
) {
    let mut c = c;
    let (ra, rb) = (raw(a), raw(b));
    let c0 = match init {
        Init::From(c0) => {
            assert!(
                c0.nrows() == c.nrows() && c0.ncols() == c.ncols(),
                "gemm init dims"
            );
            Some(raw(c0))
        }
        _ => None,
    };
    let acc = !matches!(init, Init::Zero);
    assert!(
        ra.m == c.nrows() && rb.n == c.ncols() && ra.n == rb.m,
        "gemm dims"
    );
    assert!(
        c.row_stride() == 1 || c.nrows() <= 1,
        "kernels need unit row stride"
    );
    if lower {
        assert!(c.nrows() == c.ncols(), "lower gemm needs a square C");
    }
    let (m, n, k) = (ra.m, rb.n, ra.n);
    if m == 0 || n == 0 {
        return;
    }
    let ldc = (c.col_stride() as usize).max(m);
    let cp = c.rb_mut().as_ptr_mut();
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has AVX-512F (Isa::Avx512 only comes from detection); the views'
        // extents were checked above and the kernel touches only rows < m, cols < n, k < ra.n.
        Isa::Avx512 => unsafe { avx512::gemm(m, n, k, ra, rb, cp, ldc, c0, alpha, acc, lower) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above, with AVX2 + FMA (a matrix-vector product: all rows of C, a
        // superset of `lower`'s).
        Isa::Avx2 if n == 1 => unsafe { avx2::gemv(m, k, ra, rb.ptr, cp, c0, alpha, acc) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above, with AVX2 + FMA.
        Isa::Avx2 => unsafe { avx2::gemm(m, n, k, ra, rb, cp, ldc, c0, alpha, acc, lower) },
        _ => {
            for j in 0..n {
                let i0 = if lower { j } else { 0 };
                for i in i0..m {
                    let mut s = 0.0;
                    for p in 0..k {
                        s += a[(i, p)] * b[(p, j)];
                    }
                    let v = alpha * s;
                    // SAFETY: i < m, j < n inside C's (and C0's) extent.
                    unsafe {
                        let d = cp.add(i + j * ldc);
                        *d = match c0 {
                            Some(r) => *r.ptr.add(i + j * r.ld) + v,
                            None if acc => *d + v,
                            None => v,
                        };
                    }
                }
            }
        }
    }
}

/// A further product `A·B` of [`gemm_ext`] (`m × k` times `k × n`, its own `k`). `cols` flags
/// the columns of B that may be nonzero (bit `j` for column `j`; columns from 64 on count as
/// flagged): the kernel may skip the others, whose contribution is zero.
#[derive(Clone, Copy)]
pub struct Seg<'a> {
    /// Left factor, `m × k`.
    pub a: MatRef<'a, f64>,
    /// Right factor, `k × n`.
    pub b: MatRef<'a, f64>,
    /// Columns of B that may be nonzero.
    pub cols: u64,
}

impl<'a> Seg<'a> {
    /// A product on every column.
    pub fn all(a: MatRef<'a, f64>, b: MatRef<'a, f64>) -> Self {
        Self {
            a,
            b,
            cols: u64::MAX,
        }
    }
}

/// The diagonal term of [`gemm_ext`].
#[derive(Clone, Copy)]
pub enum Diag<'a> {
    /// None.
    None,
    /// `C[i, j] += d[i]·S[i, j]` (`d`: `m` long, `S`: `m × n`). Not used by the recursion
    /// (the `Yᵀ` diagonal rows this way cost more than their own loop, session 7); tested.
    #[allow(dead_code)]
    Rows {
        /// Row scales.
        d: &'a [f64],
        /// Scaled matrix.
        s: MatRef<'a, f64>,
    },
    /// `C[i, j] += d[j]·S[i, j mod ns]` (`d`: `n` long, `S`: `m × ns`).
    Cols {
        /// Column scales.
        d: &'a [f64],
        /// Scaled matrix (its columns repeat).
        s: MatRef<'a, f64>,
    },
}

/// `C (=|+=) α·(Σ_s A_s·B_s + diagonal term)` as told by `init`, `lower` as in [`gemm`]; the
/// AVX2 kernel sums all terms of a register block in its accumulators (one load and store of C
/// for all of them), the other levels run them as [`gemm`]s and loops one after the other.
///
/// # Panics
/// On mismatched dimensions or non-unit row strides, no product, or more than 3.
#[track_caller]
pub fn gemm_ext(
    isa: Isa,
    c: MatMut<'_, f64>,
    init: Init<'_>,
    segs: &[Seg<'_>],
    diag: Diag<'_>,
    alpha: f64,
    lower: bool,
) {
    let mut c = c;
    let (m, n) = (c.nrows(), c.ncols());
    assert!(
        !segs.is_empty() && segs.len() <= 3,
        "gemm_ext: 1 to 3 products"
    );
    for s in segs {
        assert!(
            s.a.nrows() == m && s.b.ncols() == n && s.a.ncols() == s.b.nrows(),
            "gemm_ext dims"
        );
    }
    match diag {
        Diag::None => {}
        Diag::Rows { d, s } => assert!(d.len() >= m && s.nrows() == m && s.ncols() == n),
        Diag::Cols { d, s } => assert!(d.len() >= n && s.nrows() == m && s.ncols() > 0),
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2 && m > 0 && n > 0 {
        let c0 = match init {
            Init::From(c0) => {
                assert!(c0.nrows() == m && c0.ncols() == n, "gemm init dims");
                Some(raw(c0))
            }
            _ => None,
        };
        assert!(
            c.row_stride() == 1 || m <= 1,
            "kernels need unit row stride"
        );
        if lower {
            assert!(m == n, "lower gemm needs a square C");
        }
        let mut raws = [avx2::Seg::NONE; avx2::MAX_SEGS];
        for (r, s) in raws.iter_mut().zip(segs) {
            let (a, b) = (raw(s.a), raw(s.b));
            *r = avx2::Seg {
                a: a.ptr,
                lda: a.ld,
                b: b.ptr,
                ldb: b.ld,
                k: a.n,
                cols: s.cols,
            };
        }
        let dg = match diag {
            Diag::None => avx2::Diag::None,
            Diag::Rows { d, s } => {
                let s = raw(s);
                avx2::Diag::Rows {
                    d: d.as_ptr(),
                    s: s.ptr,
                    lds: s.ld,
                }
            }
            Diag::Cols { d, s } => {
                let s = raw(s);
                avx2::Diag::Cols {
                    d: d.as_ptr(),
                    s: s.ptr,
                    lds: s.ld,
                    ns: s.n,
                }
            }
        };
        let ldc = (c.col_stride() as usize).max(m);
        let acc = !matches!(init, Init::Zero);
        // SAFETY: AVX2 + FMA detected; every operand's extent was checked above (S of a
        // column term has m rows and the kernel reads its columns j mod ns).
        unsafe {
            avx2::gemm_ext(
                m,
                n,
                &raws[..segs.len()],
                dg,
                c.rb_mut().as_ptr_mut(),
                ldc,
                c0,
                alpha,
                acc,
                lower,
            )
        };
        return;
    }
    gemm(isa, c.rb_mut(), init, segs[0].a, segs[0].b, alpha, lower);
    for s in &segs[1..] {
        gemm(isa, c.rb_mut(), Init::Acc, s.a, s.b, alpha, lower);
    }
    let at = |j: usize| if lower { j } else { 0 };
    match diag {
        Diag::None => {}
        Diag::Rows { d, s } => {
            for j in 0..n {
                for i in at(j)..m {
                    c[(i, j)] += alpha * (d[i] * s[(i, j)]);
                }
            }
        }
        Diag::Cols { d, s } => {
            let ns = s.ncols();
            for j in 0..n {
                for i in at(j)..m {
                    c[(i, j)] += alpha * (d[j] * s[(i, j % ns)]);
                }
            }
        }
    }
}

/// `dst = srcᵀ`.
#[track_caller]
pub fn transpose_into(isa: Isa, dst: MatMut<'_, f64>, src: MatRef<'_, f64>) {
    transpose_scaled(isa, dst, src, 1.0);
}

/// `dst = α·srcᵀ`.
#[track_caller]
pub fn transpose_scaled(isa: Isa, dst: MatMut<'_, f64>, src: MatRef<'_, f64>, alpha: f64) {
    let mut dst = dst;
    assert!(dst.nrows() == src.ncols() && dst.ncols() == src.nrows());
    let (m, n) = (src.nrows(), src.ncols());
    if m == 0 || n == 0 {
        return;
    }
    let s = raw(src);
    assert!(
        dst.row_stride() == 1 || dst.nrows() <= 1,
        "kernels need unit row stride"
    );
    let ldd = (dst.col_stride() as usize).max(n);
    let d = dst.rb_mut().as_ptr_mut();
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: AVX-512F detected; extents checked above.
        unsafe { avx512::transpose(m, n, s, d, ldd, alpha) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2 {
        // SAFETY: AVX2 + FMA detected; extents checked above.
        unsafe { avx2::transpose(m, n, s, d, ldd, alpha) };
        return;
    }
    let _ = isa;
    // 8×8 tiles keep both sides in cache lines
    for j0 in (0..n).step_by(8) {
        for i0 in (0..m).step_by(8) {
            for j in j0..(j0 + 8).min(n) {
                for i in i0..(i0 + 8).min(m) {
                    // SAFETY: i < m, j < n: inside src (m × n) and dst (n × m).
                    unsafe { *d.add(j + i * ldd) = alpha * *s.ptr.add(i + j * s.ld) };
                }
            }
        }
    }
}

/// `dst = src` column by column (faer's `copy_from` costs more than the copy at these sizes).
#[track_caller]
pub fn copy_into(isa: Isa, dst: MatMut<'_, f64>, src: MatRef<'_, f64>) {
    let mut dst = dst;
    let (m, n) = (src.nrows(), src.ncols());
    assert!(dst.nrows() == m && dst.ncols() == n, "copy_into dims");
    if m == 0 || n == 0 {
        return;
    }
    let s = raw(src);
    assert!(
        dst.row_stride() == 1 || m <= 1,
        "kernels need unit row stride"
    );
    let ldd = (dst.col_stride() as usize).max(m);
    let d = dst.rb_mut().as_ptr_mut();
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: AVX-512F detected; extents checked above.
        unsafe { avx512::copy(m, n, s, d, ldd) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2 {
        // SAFETY: AVX2 + FMA detected; extents checked above.
        unsafe { avx2::copy(m, n, s, d, ldd) };
        return;
    }
    let _ = isa;
    for j in 0..n {
        // SAFETY: column j of both views, m entries each; `dst` is borrowed mutably, so the
        // two do not overlap.
        unsafe { core::ptr::copy_nonoverlapping(s.ptr.add(j * s.ld), d.add(j * ldd), m) };
    }
}

/// Copy the lower triangle onto the upper one.
pub fn fill_upper(isa: Isa, m: MatMut<'_, f64>) {
    let mut m = m;
    let n = m.nrows();
    assert!(m.ncols() == n && (m.row_stride() == 1 || n <= 1));
    if n == 0 {
        return;
    }
    let ld = (m.col_stride() as usize).max(n);
    let p = m.rb_mut().as_ptr_mut();
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: AVX-512F detected; n × n extent checked above.
        unsafe { avx512::fill_upper(n, p, ld) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2 {
        // SAFETY: AVX2 + FMA detected; extents checked above.
        unsafe { avx2::fill_upper(n, p, ld) };
        return;
    }
    let _ = isa;
    for j in 0..n {
        for i in (j + 1)..n {
            // SAFETY: i, j < n.
            unsafe { *p.add(j + i * ld) = *p.add(i + j * ld) };
        }
    }
}

/// In-place Cholesky `A = L Lᵀ` of the lower triangle (the upper triangle is left as is);
/// `false` if a pivot is not positive (or not finite). With AVX2 (unless [`SIMD_ENV`] asks for
/// the portable level) the column updates run 4 rows at a time, with the same operations per
/// entry: the same bits.
pub fn chol_lower(a: MatMut<'_, f64>) -> bool {
    let mut a = a;
    let n = a.nrows();
    assert!(
        a.ncols() == n && (a.row_stride() == 1 || n <= 1),
        "chol_lower needs a square, unit-row-stride matrix"
    );
    if n == 0 {
        return true;
    }
    let ld = (a.col_stride() as usize).max(n);
    let p = a.rb_mut().as_ptr_mut();
    #[cfg(target_arch = "x86_64")]
    if Isa::detect() != Isa::Portable && Isa::Avx2.supported() {
        // SAFETY: AVX2 + FMA detected; n × n extent checked above.
        return unsafe { avx2::chol_lower(n, p, ld) };
    }
    // SAFETY: all indices < n inside the n × n view.
    let at = |i: usize, j: usize| unsafe { p.add(i + j * ld) };
    for j in 0..n {
        let mut d = unsafe { *at(j, j) };
        for k in 0..j {
            let x = unsafe { *at(j, k) };
            d -= x * x;
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        unsafe { *at(j, j) = d };
        let inv = 1.0 / d;
        for i in (j + 1)..n {
            let mut s = unsafe { *at(i, j) };
            for k in 0..j {
                s -= unsafe { *at(i, k) * *at(j, k) };
            }
            unsafe { *at(i, j) = s * inv };
        }
    }
    true
}

/// `X ← X·(L Lᵀ)⁻¹` in place (`X` is `m × n`, `L` the lower factor of [`chol_lower`]): the
/// transpose of the solve `G⁻¹Xᵀ`, done as operations on contiguous columns of X.
#[track_caller]
pub fn chol_solve_right(isa: Isa, l: MatRef<'_, f64>, x: MatMut<'_, f64>) {
    let mut x = x;
    let n = l.nrows();
    assert!(l.ncols() == n && x.ncols() == n, "chol_solve_right dims");
    assert!(
        x.row_stride() == 1 || x.nrows() <= 1,
        "kernels need unit row stride"
    );
    let m = x.nrows();
    if m == 0 || n == 0 {
        return;
    }
    let rl = raw(l);
    let ldx = (x.col_stride() as usize).max(m);
    let xp = x.rb_mut().as_ptr_mut();
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: AVX-512F detected; extents checked above.
        Isa::Avx512 => unsafe { avx512::chol_solve_right(m, n, rl, xp, ldx) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: AVX2 + FMA detected; extents checked above.
        Isa::Avx2 => unsafe { avx2::chol_solve_right(m, n, rl, xp, ldx) },
        _ => {
            let lv = |i: usize, j: usize| unsafe { *rl.ptr.add(i + j * rl.ld) };
            // SAFETY (all accesses below): rows < m, columns < n.
            let at = |i: usize, j: usize| unsafe { xp.add(i + j * ldx) };
            for r in 0..m {
                // Y Lᵀ = X, then Z L = Y
                for i in 0..n {
                    let mut s = unsafe { *at(r, i) };
                    for p in 0..i {
                        s -= lv(i, p) * unsafe { *at(r, p) };
                    }
                    unsafe { *at(r, i) = s / lv(i, i) };
                }
                for i in (0..n).rev() {
                    let mut s = unsafe { *at(r, i) };
                    for p in (i + 1)..n {
                        s -= lv(p, i) * unsafe { *at(r, p) };
                    }
                    unsafe { *at(r, i) = s / lv(i, i) };
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2;

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::Raw;
    use core::arch::x86_64::*;

    /// Rows per register-block (6 zmm vectors) and columns per block.
    const MR: usize = 48;
    const NR: usize = 4;

    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn gemm(
        m: usize,
        n: usize,
        k: usize,
        a: Raw,
        b: Raw,
        c: *mut f64,
        ldc: usize,
        c0: Option<Raw>,
        alpha: f64,
        acc: bool,
        lower: bool,
    ) {
        let mut j0 = 0;
        while j0 < n {
            let nr = NR.min(n - j0);
            // rows needed for the lower triangle of this column block, 8-aligned
            let r_start = if lower { j0 / 8 * 8 } else { 0 };
            let mut i0 = r_start;
            while i0 < m {
                let mr = MR.min(m - i0);
                let mv = mr.div_ceil(8);
                let rem = mr - 8 * (mv - 1);
                let mask: __mmask8 = if rem == 8 { 0xff } else { (1u8 << rem) - 1 };
                // SAFETY: block rows i0..i0+mr < m, cols j0..j0+nr < n; the last vector of
                // each column is masked to the rows inside the block.
                unsafe {
                    let ap = a.ptr.add(i0);
                    let bp = b.ptr.add(j0 * b.ld);
                    let cp = c.add(i0 + j0 * ldc);
                    // the initial value is read from C0 or from C itself
                    let (sp, lds) = match c0 {
                        Some(r) => (r.ptr.add(i0 + j0 * r.ld), r.ld),
                        None => (cp as *const f64, ldc),
                    };
                    dispatch(
                        mv, nr, k, ap, a.ld, bp, b.ld, cp, ldc, sp, lds, alpha, acc, mask,
                    );
                }
                i0 += mr;
            }
            j0 += nr;
        }
    }

    /// See [`super::chol_solve_right`]. Up to 48 rows of X per pass so that the substitution
    /// chains of 6 vectors interleave (a single chain is FMA-latency bound).
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn chol_solve_right(m: usize, n: usize, l: Raw, x: *mut f64, ldx: usize) {
        let mut r0 = 0;
        while r0 < m {
            let mr = (m - r0).min(48);
            let mv = mr.div_ceil(8);
            let rem = mr - 8 * (mv - 1);
            let mask: __mmask8 = if rem == 8 { 0xff } else { (1u8 << rem) - 1 };
            // SAFETY: rows r0..r0+mr < m (last vector masked), columns < n, L is n × n.
            unsafe {
                let base = x.add(r0);
                match mv {
                    1 => trsm_rows::<1>(n, l, base, ldx, mask),
                    2 => trsm_rows::<2>(n, l, base, ldx, mask),
                    3 => trsm_rows::<3>(n, l, base, ldx, mask),
                    4 => trsm_rows::<4>(n, l, base, ldx, mask),
                    5 => trsm_rows::<5>(n, l, base, ldx, mask),
                    _ => trsm_rows::<6>(n, l, base, ldx, mask),
                }
            }
            r0 += mr;
        }
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn trsm_rows<const MV: usize>(
        n: usize,
        l: Raw,
        base: *mut f64,
        ldx: usize,
        mask: __mmask8,
    ) {
        // SAFETY: see `chol_solve_right`.
        unsafe {
            let lv = |i: usize, j: usize| *l.ptr.add(i + j * l.ld);
            let mk = |v: usize| if v + 1 == MV { mask } else { 0xff };
            let load = |j: usize, acc: &mut [__m512d; MV]| {
                for (v, a) in acc.iter_mut().enumerate() {
                    *a = _mm512_maskz_loadu_pd(mk(v), base.add(j * ldx + 8 * v));
                }
            };
            // two accumulators per vector halve the FMA dependency chains
            let mut acc = [_mm512_setzero_pd(); MV];
            let mut y = [_mm512_setzero_pd(); MV];
            let mut y2 = [_mm512_setzero_pd(); MV];
            let fin = |i: usize, acc: &[__m512d; MV], acc2: &[__m512d; MV]| {
                let d = _mm512_set1_pd(1.0 / lv(i, i));
                for v in 0..MV {
                    let r = _mm512_mul_pd(_mm512_add_pd(acc[v], acc2[v]), d);
                    _mm512_mask_storeu_pd(base.add(i * ldx + 8 * v), mk(v), r);
                }
            };
            // columns `ps` (ascending or descending) eliminated from column i: acc −= c_p·x_p
            macro_rules! eliminate {
                ($i:expr, $lcoef:expr, $ps:expr) => {{
                    load($i, &mut acc);
                    let mut acc2 = [_mm512_setzero_pd(); MV];
                    let mut it = $ps;
                    loop {
                        let Some(p) = it.next() else { break };
                        load(p, &mut y);
                        let c = _mm512_set1_pd($lcoef(p));
                        for v in 0..MV {
                            acc[v] = _mm512_fnmadd_pd(c, y[v], acc[v]);
                        }
                        let Some(p2) = it.next() else { break };
                        load(p2, &mut y2);
                        let c2 = _mm512_set1_pd($lcoef(p2));
                        for v in 0..MV {
                            acc2[v] = _mm512_fnmadd_pd(c2, y2[v], acc2[v]);
                        }
                    }
                    fin($i, &acc, &acc2);
                }};
            }
            // Y Lᵀ = X
            for i in 0..n {
                eliminate!(i, |p| lv(i, p), 0..i);
            }
            // Z L = Y
            for i in (0..n).rev() {
                eliminate!(i, |p| lv(p, i), (i + 1)..n);
            }
        }
    }

    /// Column copy with masked vector moves (short columns: no memcpy call).
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn copy(m: usize, n: usize, s: Raw, d: *mut f64, ldd: usize) {
        // SAFETY: rows < m (masked), columns < n of both extents.
        unsafe {
            for j in 0..n {
                let (sj, dj) = (s.ptr.add(j * s.ld), d.add(j * ldd));
                let mut i = 0;
                while i < m {
                    let r = (m - i).min(8);
                    let mk: __mmask8 = if r == 8 { 0xff } else { (1u8 << r) - 1 };
                    _mm512_mask_storeu_pd(dj.add(i), mk, _mm512_maskz_loadu_pd(mk, sj.add(i)));
                    i += 8;
                }
            }
        }
    }

    /// Transpose of 8 vectors (`out[i][j] = v[j][i]`): unpacks, then 128- and 256-bit lane
    /// permutes.
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn tile8(v: &[__m512d; 8]) -> [__m512d; 8] {
        let ia = _mm512_setr_epi64(0, 1, 8, 9, 4, 5, 12, 13);
        let ib = _mm512_setr_epi64(2, 3, 10, 11, 6, 7, 14, 15);
        let ic = _mm512_setr_epi64(0, 1, 2, 3, 8, 9, 10, 11);
        let id = _mm512_setr_epi64(4, 5, 6, 7, 12, 13, 14, 15);
        let t0 = _mm512_unpacklo_pd(v[0], v[1]);
        let t1 = _mm512_unpackhi_pd(v[0], v[1]);
        let t2 = _mm512_unpacklo_pd(v[2], v[3]);
        let t3 = _mm512_unpackhi_pd(v[2], v[3]);
        let t4 = _mm512_unpacklo_pd(v[4], v[5]);
        let t5 = _mm512_unpackhi_pd(v[4], v[5]);
        let t6 = _mm512_unpacklo_pd(v[6], v[7]);
        let t7 = _mm512_unpackhi_pd(v[6], v[7]);
        let u0 = _mm512_permutex2var_pd(t0, ia, t2);
        let u2 = _mm512_permutex2var_pd(t0, ib, t2);
        let u1 = _mm512_permutex2var_pd(t1, ia, t3);
        let u3 = _mm512_permutex2var_pd(t1, ib, t3);
        let u4 = _mm512_permutex2var_pd(t4, ia, t6);
        let u6 = _mm512_permutex2var_pd(t4, ib, t6);
        let u5 = _mm512_permutex2var_pd(t5, ia, t7);
        let u7 = _mm512_permutex2var_pd(t5, ib, t7);
        [
            _mm512_permutex2var_pd(u0, ic, u4),
            _mm512_permutex2var_pd(u1, ic, u5),
            _mm512_permutex2var_pd(u2, ic, u6),
            _mm512_permutex2var_pd(u3, ic, u7),
            _mm512_permutex2var_pd(u0, id, u4),
            _mm512_permutex2var_pd(u1, id, u5),
            _mm512_permutex2var_pd(u2, id, u6),
            _mm512_permutex2var_pd(u3, id, u7),
        ]
    }

    fn mask(r: usize) -> __mmask8 {
        if r >= 8 { 0xff } else { (1u8 << r) - 1 }
    }

    /// `dst = α·srcᵀ` (α = ±1 in practice) by 8×8 register transposes (masked at the edges).
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn transpose(
        m: usize,
        n: usize,
        s: Raw,
        d: *mut f64,
        ldd: usize,
        alpha: f64,
    ) {
        // SAFETY: tiles are masked to rows < m, cols < n of src (and the mirrored extent of dst).
        unsafe {
            let al = _mm512_set1_pd(alpha);
            let mut j0 = 0;
            while j0 < n {
                let nc = (n - j0).min(8);
                let cmask = mask(nc);
                let mut i0 = 0;
                while i0 < m {
                    let nr = (m - i0).min(8);
                    let rmask = mask(nr);
                    let mut v = [_mm512_setzero_pd(); 8];
                    for (j, vj) in v.iter_mut().enumerate().take(nc) {
                        *vj = _mm512_maskz_loadu_pd(rmask, s.ptr.add(i0 + (j0 + j) * s.ld));
                    }
                    let o = tile8(&v);
                    for (i, oi) in o.iter().enumerate().take(nr) {
                        let x = _mm512_mul_pd(*oi, al);
                        _mm512_mask_storeu_pd(d.add(j0 + (i0 + i) * ldd), cmask, x);
                    }
                    i0 += 8;
                }
                j0 += 8;
            }
        }
    }

    /// Mirror the lower triangle of the `n × n` matrix at `p` onto its upper triangle, tile by
    /// tile.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn fill_upper(n: usize, p: *mut f64, ld: usize) {
        // SAFETY: tiles are masked to rows/cols < n; a tile (bi ≥ bj) of the lower triangle is
        // read and written to the mirrored tile (bj, bi); on diagonal tiles only the strictly
        // upper entries are written.
        unsafe {
            let mut j0 = 0;
            while j0 < n {
                let nc = (n - j0).min(8);
                let mut i0 = j0;
                while i0 < n {
                    let nr = (n - i0).min(8);
                    let mut v = [_mm512_setzero_pd(); 8];
                    for (j, vj) in v.iter_mut().enumerate().take(nc) {
                        *vj = _mm512_maskz_loadu_pd(mask(nr), p.add(i0 + (j0 + j) * ld));
                    }
                    let o = tile8(&v);
                    // o[i] = row i0+i, cols j0.. → column i0+i of the upper part, rows j0..
                    for (i, oi) in o.iter().enumerate().take(nr) {
                        // on a diagonal tile keep rows j0+r < i0+i only
                        let mk = if i0 == j0 {
                            mask(i) & mask(nc)
                        } else {
                            mask(nc)
                        };
                        _mm512_mask_storeu_pd(p.add(j0 + (i0 + i) * ld), mk, *oi);
                    }
                    i0 += 8;
                }
                j0 += 8;
            }
        }
    }

    macro_rules! dispatch_table {
        ($mv:expr, $nr:expr, $args:tt; $(($a:literal, $b:literal)),*) => {
            match ($mv, $nr) {
                $(($a, $b) => kern::<$a, $b> $args,)*
                _ => unreachable!(),
            }
        };
    }

    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn dispatch(
        mv: usize,
        nr: usize,
        k: usize,
        a: *const f64,
        lda: usize,
        b: *const f64,
        ldb: usize,
        c: *mut f64,
        ldc: usize,
        src: *const f64,
        lds: usize,
        alpha: f64,
        acc: bool,
        mask: __mmask8,
    ) {
        // SAFETY: forwarded from `gemm`.
        unsafe {
            dispatch_table!(mv, nr, (k, a, lda, b, ldb, c, ldc, src, lds, alpha, acc, mask);
                (1, 1), (1, 2), (1, 3), (1, 4),
                (2, 1), (2, 2), (2, 3), (2, 4),
                (3, 1), (3, 2), (3, 3), (3, 4),
                (4, 1), (4, 2), (4, 3), (4, 4),
                (5, 1), (5, 2), (5, 3), (5, 4),
                (6, 1), (6, 2), (6, 3), (6, 4))
        }
    }

    /// `C[0..8·MV (last vector masked), 0..NR] (+)= α·A[.., 0..k]·B[0..k, 0..NR]`.
    #[target_feature(enable = "avx512f")]
    #[inline]
    #[allow(clippy::too_many_arguments)]
    unsafe fn kern<const MV: usize, const NRB: usize>(
        k: usize,
        a: *const f64,
        lda: usize,
        b: *const f64,
        ldb: usize,
        c: *mut f64,
        ldc: usize,
        src: *const f64,
        lds: usize,
        alpha: f64,
        acc: bool,
        mask: __mmask8,
    ) {
        // SAFETY: pointer arithmetic stays inside the block described by the caller; masked
        // loads and stores do not touch the masked-out lanes.
        unsafe {
            let mut r = [[_mm512_setzero_pd(); MV]; NRB];
            // rank-1 update of the accumulators `$r` with column p of A and row p of B
            macro_rules! rank1 {
                ($r:expr, $p:expr) => {{
                    let ap = a.add($p * lda);
                    let mut av = [_mm512_setzero_pd(); MV];
                    for (v, x) in av.iter_mut().enumerate() {
                        *x = if v + 1 == MV {
                            _mm512_maskz_loadu_pd(mask, ap.add(8 * v))
                        } else {
                            _mm512_loadu_pd(ap.add(8 * v))
                        };
                    }
                    for (j, rj) in $r.iter_mut().enumerate() {
                        let bj = _mm512_set1_pd(*b.add($p + j * ldb));
                        for v in 0..MV {
                            rj[v] = _mm512_fmadd_pd(av[v], bj, rj[v]);
                        }
                    }
                }};
            }
            let mut p = 0;
            if MV * NRB < 8 {
                // few accumulators (mat-vec shapes): a second set for odd p halves the
                // FMA-latency chain
                let mut r2 = [[_mm512_setzero_pd(); MV]; NRB];
                while p + 1 < k {
                    rank1!(r, p);
                    rank1!(r2, p + 1);
                    p += 2;
                }
                for (rj, r2j) in r.iter_mut().zip(&r2) {
                    for v in 0..MV {
                        rj[v] = _mm512_add_pd(rj[v], r2j[v]);
                    }
                }
            }
            while p < k {
                rank1!(r, p);
                p += 1;
            }
            let al = _mm512_set1_pd(alpha);
            for (j, rj) in r.iter().enumerate() {
                let cj = c.add(j * ldc);
                let sj = src.add(j * lds);
                for (v, &x) in rj.iter().enumerate() {
                    let mk = if v + 1 == MV { mask } else { 0xff };
                    let y = if acc {
                        _mm512_fmadd_pd(x, al, _mm512_maskz_loadu_pd(mk, sj.add(8 * v)))
                    } else {
                        _mm512_mul_pd(x, al)
                    };
                    _mm512_mask_storeu_pd(cj.add(8 * v), mk, y);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    fn rnd(m: usize, n: usize, seed: u64) -> Mat<f64> {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        Mat::from_fn(m, n, |_, _| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        })
    }

    #[test]
    fn gemm_matches_faer_all_block_shapes() {
        for isa in Isa::available() {
            for (m, n, k) in [
                (36, 36, 36),
                (48, 12, 36),
                (1, 1, 1),
                (13, 7, 5),
                (50, 9, 3),
                (36, 1, 36),
            ] {
                let a = rnd(m, k, 1);
                let b = rnd(k, n, 2);
                let c0 = rnd(m, n, 3);
                let want = &c0 + &a * &b * faer::Scale(-0.5);
                let mut c = c0.clone();
                gemm(
                    isa,
                    c.as_mut(),
                    Init::Acc,
                    a.as_ref(),
                    b.as_ref(),
                    -0.5,
                    false,
                );
                assert!((&c - &want).norm_max() < 1e-13, "{isa:?} {m} {n} {k}");
                let mut c = c0.clone();
                gemm(
                    isa,
                    c.as_mut(),
                    Init::Zero,
                    a.as_ref(),
                    b.as_ref(),
                    2.0,
                    false,
                );
                assert!((&c - &a * &b * faer::Scale(2.0)).norm_max() < 1e-13);
                let mut c = rnd(m, n, 9);
                gemm(
                    isa,
                    c.as_mut(),
                    Init::From(c0.as_ref()),
                    a.as_ref(),
                    b.as_ref(),
                    -0.5,
                    false,
                );
                assert!((&c - &want).norm_max() < 1e-13);
                if m == n {
                    let mut c = c0.clone();
                    gemm(
                        isa,
                        c.as_mut(),
                        Init::Acc,
                        a.as_ref(),
                        b.as_ref(),
                        -0.5,
                        true,
                    );
                    for j in 0..n {
                        for i in j..m {
                            assert!((c[(i, j)] - want[(i, j)]).abs() < 1e-13);
                        }
                    }
                }
            }
        }
    }

    /// Every SIMD level against the portable loops on all kernels, odd shapes included (the
    /// summation order differs, so to rounding).
    #[test]
    fn every_level_matches_portable() {
        let rel = |x: &Mat<f64>, y: &Mat<f64>| (x - y).norm_max() / y.norm_max().max(1e-300);
        let mut levels = 0;
        for isa in Isa::available() {
            levels += 1;
            for (m, n, k) in [
                (48, 36, 36),
                (36, 36, 36),
                (13, 13, 7),
                (5, 3, 1),
                (50, 9, 37),
                // matrix-vector products: one pass, a masked last vector, two passes
                (36, 1, 36),
                (39, 1, 12),
                (50, 1, 37),
            ] {
                let a = rnd(m, k, 21);
                let b = rnd(k, n, 22);
                let c0 = rnd(m, n, 23);
                for (init, lower) in [(0, false), (1, false), (2, false), (1, true)] {
                    if lower && m != n {
                        continue;
                    }
                    let run = |isa: Isa| {
                        let mut c = c0.clone();
                        let init = match init {
                            0 => Init::Zero,
                            1 => Init::Acc,
                            _ => Init::From(c0.as_ref()),
                        };
                        gemm(isa, c.as_mut(), init, a.as_ref(), b.as_ref(), -0.7, lower);
                        if lower {
                            // only the lower triangle is specified
                            for j in 0..n {
                                for i in 0..j {
                                    c[(i, j)] = 0.0;
                                }
                            }
                        }
                        c
                    };
                    let d = rel(&run(isa), &run(Isa::Portable));
                    assert!(
                        d < 1e-14,
                        "{isa:?} gemm {m}x{n}x{k} init {init} lower {lower}: {d:e}"
                    );
                }
                let mut t0 = Mat::<f64>::zeros(k, m);
                let mut t1 = Mat::<f64>::zeros(k, m);
                transpose_scaled(isa, t0.as_mut(), a.as_ref(), -2.0);
                transpose_scaled(Isa::Portable, t1.as_mut(), a.as_ref(), -2.0);
                assert_eq!(t0, t1, "{isa:?} transpose {m}x{k}");
            }
            for n in [1, 3, 4, 7, 12, 13] {
                let r = rnd(n, n, 24);
                let mut l = r.transpose() * &r + Mat::<f64>::identity(n, n);
                assert!(chol_lower(l.as_mut()));
                for m in [1, 4, 5, 11, 12, 13, 36, 48] {
                    let h = rnd(m, n, 25);
                    let (mut x0, mut x1) = (h.clone(), h.clone());
                    chol_solve_right(isa, l.as_ref(), x0.as_mut());
                    chol_solve_right(Isa::Portable, l.as_ref(), x1.as_mut());
                    let d = rel(&x0, &x1);
                    assert!(d < 1e-13, "{isa:?} chol_solve_right {m}x{n}: {d:e}");
                }
            }
        }
        // the portable level is always there
        assert!(levels >= 1 && Isa::supported(Isa::Portable));
        assert_eq!(Isa::parse(" AVX2 "), Some(Isa::Avx2));
        assert_eq!(Isa::parse("sse"), None);
        assert!(Isa::detect().supported());
    }

    /// `gemm_ext` on every level against the sum of plain products: 1–3 products (one zero
    /// outside its column mask), each diagonal kind, every init, lower, partial blocks.
    #[test]
    fn gemm_ext_matches_the_sum_of_products() {
        for isa in Isa::available() {
            for (m, n, lower) in [
                (36, 36, true),
                (36, 36, false),
                (13, 7, false),
                (9, 9, true),
                (48, 12, false),
                (5, 1, false),
            ] {
                let (k1, k2, k3) = (18, 6, 4);
                let a1 = rnd(m, k1, 31);
                let b1 = rnd(k1, n, 32);
                let a2 = rnd(m, k2, 33);
                let cols: u64 = 0b1011_0000_0111;
                let b2 = Mat::<f64>::from_fn(k2, n, |i, j| {
                    if j < 64 && cols >> j & 1 == 1 {
                        (i + 2 * j) as f64 * 0.1 - 0.3
                    } else {
                        0.0
                    }
                });
                let a3 = rnd(m, k3, 34);
                let b3 = rnd(k3, n, 35);
                let c0 = rnd(m, n, 36);
                let d: Vec<f64> = (0..m.max(n)).map(|i| 0.5 - i as f64 * 0.03).collect();
                let sr = rnd(m, n, 37);
                let ns = n.div_ceil(2);
                let sc = rnd(m, ns, 38);
                for nseg in 1..=3 {
                    for dk in 0..3 {
                        for init in 0..3 {
                            let alpha = -0.7;
                            let segs_all = [
                                Seg::all(a1.as_ref(), b1.as_ref()),
                                Seg {
                                    a: a2.as_ref(),
                                    b: b2.as_ref(),
                                    cols,
                                },
                                Seg::all(a3.as_ref(), b3.as_ref()),
                            ];
                            let segs = &segs_all[..nseg];
                            let mut want = Mat::<f64>::zeros(m, n);
                            for s in segs {
                                want += s.a * s.b;
                            }
                            let diag = match dk {
                                0 => Diag::None,
                                1 => Diag::Rows {
                                    d: &d,
                                    s: sr.as_ref(),
                                },
                                _ => Diag::Cols {
                                    d: &d,
                                    s: sc.as_ref(),
                                },
                            };
                            for j in 0..n {
                                for i in 0..m {
                                    want[(i, j)] += match dk {
                                        0 => 0.0,
                                        1 => d[i] * sr[(i, j)],
                                        _ => d[j] * sc[(i, j % ns)],
                                    };
                                }
                            }
                            let start = rnd(m, n, 39);
                            let (mut c, base, it) = match init {
                                0 => (start.clone(), Mat::<f64>::zeros(m, n), Init::Zero),
                                1 => (c0.clone(), c0.clone(), Init::Acc),
                                _ => (start.clone(), c0.clone(), Init::From(c0.as_ref())),
                            };
                            let want = &base + &want * faer::Scale(alpha);
                            gemm_ext(isa, c.as_mut(), it, segs, diag, alpha, lower);
                            for j in 0..n {
                                for i in (if lower { j } else { 0 })..m {
                                    let e = (c[(i, j)] - want[(i, j)]).abs();
                                    assert!(
                                        e < 1e-13,
                                        "{isa:?} {m}x{n} lower {lower} segs {nseg} diag {dk} init {init} ({i}, {j}): {e:e}"
                                    );
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// Digest of the bits of gemm and gemm_ext results on many shapes, inits, `lower`, on every
    /// level (ignored study: a kernel change that keeps every sum's order keeps the digest).
    #[test]
    #[ignore]
    fn kernel_bits_digest() {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        let fnv = |h: &mut u64, m: &Mat<f64>| {
            for j in 0..m.ncols() {
                for i in 0..m.nrows() {
                    for b in m[(i, j)].to_bits().to_le_bytes() {
                        *h ^= b as u64;
                        *h = h.wrapping_mul(0x100_0000_01b3);
                    }
                }
            }
        };
        for isa in Isa::available() {
            for m in [1, 3, 4, 5, 8, 11, 12, 13, 17, 24, 36, 48] {
                for n in [1, 2, 3, 4, 7, 12, 36] {
                    for k in [1, 2, 3, 5, 6, 7, 12, 18, 36] {
                        let a = rnd(m, k, 41);
                        let b = rnd(k, n, 42);
                        let c0 = rnd(m, n, 43);
                        for (init, lower) in [(0, false), (1, false), (2, false), (1, true)] {
                            if lower && m != n {
                                continue;
                            }
                            let mut c = rnd(m, n, 44);
                            let it = match init {
                                0 => Init::Zero,
                                1 => Init::Acc,
                                _ => Init::From(c0.as_ref()),
                            };
                            gemm(isa, c.as_mut(), it, a.as_ref(), b.as_ref(), -0.7, lower);
                            fnv(&mut h, &c);
                        }
                        let a2 = rnd(m, 6, 45);
                        let b2 = rnd(6, n, 46);
                        let d: Vec<f64> = (0..m.max(n)).map(|i| 0.5 - i as f64 * 0.03).collect();
                        let sc = rnd(m, n.div_ceil(2), 47);
                        for lower in [false, true] {
                            if lower && m != n {
                                continue;
                            }
                            let mut c = c0.clone();
                            let segs = [
                                Seg::all(a.as_ref(), b.as_ref()),
                                Seg {
                                    a: a2.as_ref(),
                                    b: b2.as_ref(),
                                    cols: 0b1001_0110_0011,
                                },
                            ];
                            let diag = Diag::Cols {
                                d: &d,
                                s: sc.as_ref(),
                            };
                            gemm_ext(isa, c.as_mut(), Init::Acc, &segs, diag, 1.0, lower);
                            fnv(&mut h, &c);
                        }
                    }
                }
            }
            println!("{isa:?}: {h:016x}");
        }
    }

    #[test]
    fn gemm_on_strided_subviews() {
        for isa in Isa::available() {
            let big = rnd(40, 40, 4);
            let b = rnd(40, 40, 5);
            let mut c = Mat::<f64>::zeros(40, 40);
            let a = big.as_ref().submatrix(3, 2, 20, 30);
            let bb = b.as_ref().submatrix(1, 4, 30, 10);
            gemm(
                isa,
                c.as_mut().submatrix_mut(5, 6, 20, 10),
                Init::Zero,
                a,
                bb,
                1.0,
                false,
            );
            let want = a * bb;
            assert!((c.as_ref().submatrix(5, 6, 20, 10) - &want).norm_max() < 1e-13);
            // nothing outside the target block
            let mut outside = 0.0f64;
            for j in 0..40 {
                for i in 0..40 {
                    if !((5..25).contains(&i) && (6..16).contains(&j)) {
                        outside = outside.max(c[(i, j)].abs());
                    }
                }
            }
            assert_eq!(outside, 0.0);
        }
    }

    #[test]
    fn cholesky_and_solves() {
        let r = rnd(12, 12, 6);
        let g = r.transpose() * &r + Mat::<f64>::identity(12, 12);
        let mut l = g.clone();
        assert!(chol_lower(l.as_mut()));
        for isa in Isa::available() {
            for m in [36, 3, 1, 9] {
                let h = rnd(m, 12, 7);
                let mut x = h.clone();
                chol_solve_right(isa, l.as_ref(), x.as_mut());
                assert!((&x * &g - &h).norm_max() < 1e-12, "{isa:?} {m}");
            }
        }
        for isa in Isa::available() {
            for (m, n) in [(8, 8), (13, 5), (36, 36), (36, 12), (12, 36), (1, 3)] {
                let h = rnd(m, n, 3);
                let mut t = Mat::<f64>::zeros(n + 2, m + 1);
                transpose_into(isa, t.as_mut().submatrix_mut(1, 0, n, m), h.as_ref());
                assert!((t.as_ref().submatrix(1, 0, n, m).transpose() - &h).norm_max() == 0.0);
                // nothing written outside the target
                assert!(
                    t.as_ref().row(0).norm_max() == 0.0 && t.as_ref().row(n + 1).norm_max() == 0.0
                );
                assert!(t.as_ref().col(m).norm_max() == 0.0);
            }
        }
        for isa in Isa::available() {
            for n in [1, 5, 8, 12, 36] {
                let a = rnd(n, n, 11);
                let mut b = a.clone();
                fill_upper(isa, b.as_mut());
                for j in 0..n {
                    for i in 0..n {
                        let want = if i >= j { a[(i, j)] } else { a[(j, i)] };
                        assert_eq!(b[(i, j)], want, "{isa:?} n {n} ({i}, {j})");
                    }
                }
                let mut t = Mat::<f64>::zeros(n, n);
                transpose_scaled(isa, t.as_mut(), a.as_ref(), -1.0);
                assert!((t.transpose() + &a).norm_max() == 0.0);
            }
        }
        let src = rnd(7, 5, 8);
        let mut dst = Mat::<f64>::zeros(9, 6);
        for isa in Isa::available() {
            copy_into(isa, dst.as_mut().submatrix_mut(1, 1, 7, 5), src.as_ref());
        }
        assert!((dst.as_ref().submatrix(1, 1, 7, 5) - &src).norm_max() == 0.0);
        assert_eq!(
            dst.as_ref().row(0).norm_max() + dst.as_ref().col(0).norm_max(),
            0.0
        );
        let mut bad = g.clone();
        bad[(4, 4)] = -100.0;
        assert!(!chol_lower(bad.as_mut()));
    }
}

#[cfg(test)]
mod speed {
    use super::*;
    use faer::Mat;

    use kairos_rt::clock::thread_cpu_s as cpu;

    /// Throughput of the kernel shapes of one Riccati step (ignored study).
    #[test]
    #[ignore]
    fn kernel_shapes_throughput() {
        for isa in Isa::available() {
            for (m, n, k, lower) in [
                (48, 36, 36, false),
                (36, 36, 36, true),
                (36, 12, 36, false),
                (12, 12, 36, true),
                (36, 36, 12, true),
            ] {
                let a = Mat::<f64>::from_fn(m, k, |i, j| (i * 3 + j) as f64 * 1e-3);
                let b = Mat::<f64>::from_fn(k, n, |i, j| (i + 2 * j) as f64 * 1e-3);
                let mut c = Mat::<f64>::zeros(m, n);
                let reps = 20000;
                let mut best = f64::INFINITY;
                for _ in 0..5 {
                    let t = cpu();
                    for _ in 0..reps {
                        gemm(
                            isa,
                            c.as_mut(),
                            Init::Acc,
                            a.as_ref(),
                            b.as_ref(),
                            1e-9,
                            lower,
                        );
                    }
                    best = best.min((cpu() - t) / reps as f64);
                }
                let fl = if lower {
                    (m * n + m) as f64 / 2.0 * k as f64
                } else {
                    (m * n * k) as f64
                };
                eprintln!(
                    "{isa:?} {m}x{n}x{k} lower={lower}: {:.3} µs, {:.1} GFMA/s",
                    best * 1e6,
                    fl / best * 1e-9
                );
            }
        }
    }
}
