//! AVX2 + FMA versions of the kernels (16 ymm registers of 4 `f64`). Same algorithms and
//! summation order as the AVX-512 ones, with blocks sized for half the vector width and half the
//! register file; edges use `vmaskmovpd` with a lane-mask vector.

use super::Raw;
use core::arch::x86_64::*;

/// Rows per register block (3 ymm vectors) and columns per block: 9 accumulators + 3 A
/// vectors + 1 broadcast. (12×4 fills all 16 registers and LLVM then spills an accumulator
/// inside the k loop: 6× slower.)
const MR: usize = 12;
const NR: usize = 3;

/// Lane masks for `r` of 4 lanes (`MASKS[r]`).
static MASKS: [[i64; 4]; 5] = [
    [0, 0, 0, 0],
    [-1, 0, 0, 0],
    [-1, -1, 0, 0],
    [-1, -1, -1, 0],
    [-1, -1, -1, -1],
];

#[target_feature(enable = "avx2,fma")]
#[inline]
fn mask(r: usize) -> __m256i {
    // SAFETY: MASKS[r] is 32 readable bytes (r clamped to 4).
    unsafe { _mm256_loadu_si256(MASKS[r.min(4)].as_ptr() as *const __m256i) }
}

#[target_feature(enable = "avx2,fma")]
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
        // rows needed for the lower triangle of this column block, from a whole vector on
        // (rows above the diagonal may be written; this keeps the stores unmasked)
        let i0 = if lower { j0 & !3 } else { 0 };
        // whole MR-row blocks in one loop per column block (the per-block dispatch cost as much
        // as a short product), then the partial block
        let (full, rest) = ((m - i0) / MR, (m - i0) % MR);
        // SAFETY: block rows i0..m, cols j0..j0+nr < n; the last vector of each column of the
        // partial block is masked to the rows inside it.
        unsafe {
            let ap = a.ptr.add(i0);
            let bp = b.ptr.add(j0 * b.ld);
            let cp = c.add(i0 + j0 * ldc);
            let (sp, lds) = match c0 {
                Some(r) => (r.ptr.add(i0 + j0 * r.ld), r.ld),
                None => (cp as *const f64, ldc),
            };
            if full > 0 {
                let args = (full, k, ap, a.ld, bp, b.ld, cp, ldc, sp, lds, alpha, acc);
                match nr {
                    1 => panel::<1>(args),
                    2 => panel::<2>(args),
                    _ => panel::<3>(args),
                }
            }
            if rest > 0 {
                let o = full * MR;
                let mv = rest.div_ceil(4);
                let rem = rest - 4 * (mv - 1);
                dispatch(
                    mv,
                    nr,
                    rem,
                    k,
                    ap.add(o),
                    a.ld,
                    bp,
                    b.ld,
                    cp.add(o),
                    ldc,
                    sp.add(o),
                    lds,
                    alpha,
                    acc,
                );
            }
        }
        j0 += nr;
    }
}

/// `blocks` whole `MR × NRB` blocks down one column block (arguments as [`kern`]'s, plus the
/// block count first).
type PanelArgs = (
    usize,
    usize,
    *const f64,
    usize,
    *const f64,
    usize,
    *mut f64,
    usize,
    *const f64,
    usize,
    f64,
    bool,
);

#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn panel<const NRB: usize>(
    (blocks, k, a, lda, b, ldb, c, ldc, src, lds, alpha, acc): PanelArgs,
) {
    let mk = mask(4);
    for t in 0..blocks {
        let o = t * MR;
        // SAFETY: forwarded from `gemm`: block t lies inside the operands.
        unsafe {
            kern::<{ MR / 4 }, NRB, false>(
                k,
                a.add(o),
                lda,
                b,
                ldb,
                c.add(o),
                ldc,
                src.add(o),
                lds,
                alpha,
                acc,
                mk,
            )
        };
    }
}

macro_rules! dispatch_table {
    ($mv:expr, $nr:expr, $full:expr, $args:tt; $(($a:literal, $b:literal)),*) => {
        match ($mv, $nr, $full) {
            $(
                ($a, $b, true) => kern::<$a, $b, false> $args,
                ($a, $b, false) => kern::<$a, $b, true> $args,
            )*
            _ => unreachable!(),
        }
    };
}

#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn dispatch(
    mv: usize,
    nr: usize,
    rem: usize,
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
) {
    let mk = mask(rem);
    // SAFETY: forwarded from `gemm`.
    unsafe {
        dispatch_table!(mv, nr, rem == 4, (k, a, lda, b, ldb, c, ldc, src, lds, alpha, acc, mk);
            (1, 1), (1, 2), (1, 3),
            (2, 1), (2, 2), (2, 3),
            (3, 1), (3, 2), (3, 3))
    }
}

/// One rank-1 update of a register block: `r[j][v] += A[4v.., p]·B[p, j]` with `ap` at
/// `A[0, p]` and `bc[j]` at `B[0, j]` (the last vector masked if `MASKED`).
macro_rules! rank1 {
    ($mv:expr, $masked:expr, $mask:expr, $r:expr, $ap:expr, $bc:expr, $p:expr) => {{
        let ap = $ap;
        let mut av = [_mm256_setzero_pd(); $mv];
        for (v, x) in av.iter_mut().enumerate() {
            *x = if $masked && v + 1 == $mv {
                _mm256_maskload_pd(ap.add(4 * v), $mask)
            } else {
                _mm256_loadu_pd(ap.add(4 * v))
            };
        }
        for (j, rj) in $r.iter_mut().enumerate() {
            let bj = _mm256_broadcast_sd(&*$bc[j].add($p));
            for v in 0..$mv {
                rj[v] = _mm256_fmadd_pd(av[v], bj, rj[v]);
            }
        }
    }};
}

/// `r += A[.., 0..k]·B[0..k, ..]` in p order (one accumulator per entry vector), four rank-1
/// updates per trip with one pointer bump and one compare (then 2 and 1): the same sums in the
/// same order as one update per trip.
macro_rules! kloop {
    ($mv:expr, $masked:expr, $mask:expr, $r:expr, $k:expr, $a:expr, $lda:expr, $bc:expr) => {{
        let (k, lda) = ($k, $lda);
        let mut ap = $a;
        let mut p = 0;
        let k4 = k & !3;
        if $mv == 3 && $r.len() == 3 && !$masked {
            // the 12×3 block (the recursion's and the stage's bulk): the loop in assembly, as
            // LLVM spills accumulators of the unrolled loop and shuffles registers in its tails
            let r33 = &mut *($r.as_mut_ptr() as *mut [[__m256d; 3]; 3]);
            let ldb = $bc[1].offset_from($bc[0]) as usize;
            debug_assert!($bc[2] == $bc[0].add(2 * ldb));
            k_12x3(r33, k, ap, lda, $bc[0], ldb);
        } else {
            while p < k4 {
                rank1!($mv, $masked, $mask, $r, ap, $bc, p);
                rank1!($mv, $masked, $mask, $r, ap.add(lda), $bc, p + 1);
                rank1!($mv, $masked, $mask, $r, ap.add(2 * lda), $bc, p + 2);
                rank1!($mv, $masked, $mask, $r, ap.add(3 * lda), $bc, p + 3);
                ap = ap.add(4 * lda);
                p += 4;
            }
            if k & 2 != 0 {
                rank1!($mv, $masked, $mask, $r, ap, $bc, p);
                rank1!($mv, $masked, $mask, $r, ap.add(lda), $bc, p + 1);
                ap = ap.add(2 * lda);
                p += 2;
            }
            if k & 1 != 0 {
                rank1!($mv, $masked, $mask, $r, ap, $bc, p);
            }
        }
    }};
}

/// One rank-1 update of the 12 × 3 register block in [`k_12x3`]'s assembly: A's column at
/// `{ap}` + `$a` (3 vectors), B's row at `{bp}` + `$b` (3 broadcasts), 9 FMAs in p order.
macro_rules! rank1_12x3 {
    ($a:literal, $b:literal) => {
        concat!(
            "vmovupd {a0}, ymmword ptr [{ap}",
            $a,
            "]\n",
            "vmovupd {a1}, ymmword ptr [{ap}",
            $a,
            " + 32]\n",
            "vmovupd {a2}, ymmword ptr [{ap}",
            $a,
            " + 64]\n",
            "vbroadcastsd {t}, qword ptr [{bp}",
            $b,
            "]\n",
            "vfmadd231pd {r00}, {a0}, {t}\n",
            "vfmadd231pd {r01}, {a1}, {t}\n",
            "vfmadd231pd {r02}, {a2}, {t}\n",
            "vbroadcastsd {t}, qword ptr [{bp} + {ldb}",
            $b,
            "]\n",
            "vfmadd231pd {r10}, {a0}, {t}\n",
            "vfmadd231pd {r11}, {a1}, {t}\n",
            "vfmadd231pd {r12}, {a2}, {t}\n",
            "vbroadcastsd {t}, qword ptr [{bp} + {ldb}*2",
            $b,
            "]\n",
            "vfmadd231pd {r20}, {a0}, {t}\n",
            "vfmadd231pd {r21}, {a1}, {t}\n",
            "vfmadd231pd {r22}, {a2}, {t}",
        )
    };
}

/// `r[j][v] += Σ_p A[4v.., p]·B[p, j]` over `p < k` for a 12×3 register block, in p order
/// with one `vfmadd231pd` per entry vector and p (the operations of [`rank1!`], so the same
/// bits), four updates per trip and then 2 and 1: 3 loads of A and 3 broadcasts of B per
/// update, 4 instructions of loop control per trip. `a` at `A[0, 0]` (column stride `lda`),
/// `b` at `B[0, 0]` (column stride `ldb`).
///
/// # Safety
/// AVX2 + FMA; A's 12 rows of `k` columns and B's `k` rows of 3 columns are readable.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn k_12x3(
    r: &mut [[__m256d; 3]; 3],
    k: usize,
    a: *const f64,
    lda: usize,
    b: *const f64,
    ldb: usize,
) {
    let [
        [mut r00, mut r01, mut r02],
        [mut r10, mut r11, mut r12],
        [mut r20, mut r21, mut r22],
    ] = *r;
    // SAFETY: the caller's contract; the code reads A[0..12, 0..k] and B[0..k, 0..3] only.
    unsafe {
        core::arch::asm!(
            "test {n}, {n}",
            "jz 3f",
            "2:",
            rank1_12x3!("", ""),
            rank1_12x3!(" + {lda}", " + 8"),
            rank1_12x3!(" + {lda}*2", " + 16"),
            rank1_12x3!(" + {lda3}", " + 24"),
            "add {ap}, {lda4}",
            "add {bp}, 32",
            "dec {n}",
            "jnz 2b",
            "3:",
            "test {k}, 2",
            "jz 4f",
            rank1_12x3!("", ""),
            rank1_12x3!(" + {lda}", " + 8"),
            "lea {ap}, [{ap} + {lda}*2]",
            "add {bp}, 16",
            "4:",
            "test {k}, 1",
            "jz 5f",
            rank1_12x3!("", ""),
            "5:",
            ap = inout(reg) a => _,
            bp = inout(reg) b => _,
            n = inout(reg) k / 4 => _,
            k = in(reg) k,
            lda = in(reg) lda * 8,
            lda3 = in(reg) lda * 24,
            lda4 = in(reg) lda * 32,
            ldb = in(reg) ldb * 8,
            a0 = out(ymm_reg) _,
            a1 = out(ymm_reg) _,
            a2 = out(ymm_reg) _,
            t = out(ymm_reg) _,
            r00 = inout(ymm_reg) r00,
            r01 = inout(ymm_reg) r01,
            r02 = inout(ymm_reg) r02,
            r10 = inout(ymm_reg) r10,
            r11 = inout(ymm_reg) r11,
            r12 = inout(ymm_reg) r12,
            r20 = inout(ymm_reg) r20,
            r21 = inout(ymm_reg) r21,
            r22 = inout(ymm_reg) r22,
            options(nostack, readonly),
        );
    }
    *r = [[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]];
}

/// `C[0..4·MV (last vector masked if MASKED), 0..NRB] (+)= α·A[.., 0..k]·B[0..k, 0..NRB]`.
#[target_feature(enable = "avx2,fma")]
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn kern<const MV: usize, const NRB: usize, const MASKED: bool>(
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
    mask: __m256i,
) {
    // SAFETY: pointer arithmetic stays inside the block described by the caller; masked loads
    // and stores do not touch the masked-out lanes.
    unsafe {
        let last = |v: usize| MASKED && v + 1 == MV;
        let mut r = [[_mm256_setzero_pd(); MV]; NRB];
        let bc: [*const f64; NRB] = core::array::from_fn(|j| b.add(j * ldb));
        if MV * NRB < 6 {
            // few accumulators: a second set for odd p halves the FMA-latency chain (both sets
            // and the A vectors still fit in 16 registers)
            let mut r2 = [[_mm256_setzero_pd(); MV]; NRB];
            let mut ap = a;
            let mut p = 0;
            let (k4, k2) = (k & !3, k & !1);
            while p < k4 {
                rank1!(MV, MASKED, mask, r, ap, bc, p);
                rank1!(MV, MASKED, mask, r2, ap.add(lda), bc, p + 1);
                rank1!(MV, MASKED, mask, r, ap.add(2 * lda), bc, p + 2);
                rank1!(MV, MASKED, mask, r2, ap.add(3 * lda), bc, p + 3);
                ap = ap.add(4 * lda);
                p += 4;
            }
            if p < k2 {
                rank1!(MV, MASKED, mask, r, ap, bc, p);
                rank1!(MV, MASKED, mask, r2, ap.add(lda), bc, p + 1);
                ap = ap.add(2 * lda);
                p += 2;
            }
            for (rj, r2j) in r.iter_mut().zip(&r2) {
                for v in 0..MV {
                    rj[v] = _mm256_add_pd(rj[v], r2j[v]);
                }
            }
            if p < k {
                rank1!(MV, MASKED, mask, r, ap, bc, p);
            }
        } else {
            kloop!(MV, MASKED, mask, r, k, a, lda, bc);
        }
        let al = _mm256_set1_pd(alpha);
        for (j, rj) in r.iter().enumerate() {
            let cj = c.add(j * ldc);
            let sj = src.add(j * lds);
            for (v, &x) in rj.iter().enumerate() {
                if last(v) {
                    let y = if acc {
                        _mm256_fmadd_pd(x, al, _mm256_maskload_pd(sj.add(4 * v), mask))
                    } else {
                        _mm256_mul_pd(x, al)
                    };
                    _mm256_maskstore_pd(cj.add(4 * v), mask, y);
                } else {
                    let y = if acc {
                        _mm256_fmadd_pd(x, al, _mm256_loadu_pd(sj.add(4 * v)))
                    } else {
                        _mm256_mul_pd(x, al)
                    };
                    _mm256_storeu_pd(cj.add(4 * v), y);
                }
            }
        }
    }
}

/// `c[0..m] (=|+=) α·A·x` (`x` contiguous, `k` long; `c0` as in `gemm`): up to 40 rows per
/// pass, one FMA chain per vector, so that `x[p]` is broadcast once per pass, not once per
/// 12-row block (the mat-vecs of the forward pass are a serial chain over the grids).
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn gemv(
    m: usize,
    k: usize,
    a: Raw,
    x: *const f64,
    c: *mut f64,
    c0: Option<Raw>,
    alpha: f64,
    acc: bool,
) {
    let mut r0 = 0;
    while r0 < m {
        let mr = (m - r0).min(4 * TRSM_MV);
        let mv = mr.div_ceil(4);
        let rem = mr - 4 * (mv - 1);
        let mk = mask(rem);
        // SAFETY: rows r0..r0+mr < m (last vector masked if partial), k columns of A.
        unsafe {
            let ap = a.ptr.add(r0);
            let cp = c.add(r0);
            let sp = c0.map_or(cp as *const f64, |s| s.ptr.add(r0));
            macro_rules! by_width {
                ($($w:literal)*) => {
                    match (mv, rem == 4) {
                        $(
                            ($w, true) => gemv_rows::<$w, false>(k, ap, a.ld, x, cp, sp, alpha, acc, mk),
                            ($w, false) => gemv_rows::<$w, true>(k, ap, a.ld, x, cp, sp, alpha, acc, mk),
                        )*
                        _ => unreachable!(),
                    }
                };
            }
            by_width!(1 2 3 4 5 6 7 8 9 10);
        }
        r0 += mr;
    }
}

#[target_feature(enable = "avx2,fma")]
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn gemv_rows<const MV: usize, const MASKED: bool>(
    k: usize,
    a: *const f64,
    lda: usize,
    x: *const f64,
    c: *mut f64,
    src: *const f64,
    alpha: f64,
    acc: bool,
    mask: __m256i,
) {
    // SAFETY: see `gemv`.
    unsafe {
        let last = |v: usize| MASKED && v + 1 == MV;
        let load = |p: *const f64, v: usize| {
            if last(v) {
                _mm256_maskload_pd(p, mask)
            } else {
                _mm256_loadu_pd(p)
            }
        };
        let mut r = [_mm256_setzero_pd(); MV];
        for p in 0..k {
            let xb = _mm256_broadcast_sd(&*x.add(p));
            let ap = a.add(p * lda);
            for (v, rv) in r.iter_mut().enumerate() {
                *rv = _mm256_fmadd_pd(load(ap.add(4 * v), v), xb, *rv);
            }
        }
        let al = _mm256_set1_pd(alpha);
        for (v, &rv) in r.iter().enumerate() {
            let y = if acc {
                _mm256_fmadd_pd(rv, al, load(src.add(4 * v), v))
            } else {
                _mm256_mul_pd(rv, al)
            };
            if last(v) {
                _mm256_maskstore_pd(c.add(4 * v), mask, y);
            } else {
                _mm256_storeu_pd(c.add(4 * v), y);
            }
        }
    }
}

/// Rows of X per substitution pass: up to 10 vectors, so that one pass covers the 39 rows of a
/// Riccati step and its 10 independent FMA chains hide the FMA latency (12-row passes were
/// latency-bound: each column waits for the previous one).
const TRSM_MV: usize = 10;

/// See [`super::chol_solve_right`]: up to `4·TRSM_MV` rows of X per pass.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn chol_solve_right(m: usize, n: usize, l: Raw, x: *mut f64, ldx: usize) {
    let mut r0 = 0;
    while r0 < m {
        let mr = (m - r0).min(4 * TRSM_MV);
        let mv = mr.div_ceil(4);
        let rem = mr - 4 * (mv - 1);
        let mk = mask(rem);
        // SAFETY: rows r0..r0+mr < m (last vector masked if partial), columns < n, L is n × n.
        unsafe {
            let base = x.add(r0);
            macro_rules! by_width {
                ($($w:literal)*) => {
                    match (mv, rem == 4) {
                        $(
                            ($w, true) => trsm_rows::<$w, false>(n, l, base, ldx, mk),
                            ($w, false) => trsm_rows::<$w, true>(n, l, base, ldx, mk),
                        )*
                        _ => unreachable!(),
                    }
                };
            }
            by_width!(1 2 3 4 5 6 7 8 9 10);
        }
        r0 += mr;
    }
}

#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn trsm_rows<const MV: usize, const MASKED: bool>(
    n: usize,
    l: Raw,
    base: *mut f64,
    ldx: usize,
    mask: __m256i,
) {
    // SAFETY: see `chol_solve_right`.
    unsafe {
        let lv = |i: usize, j: usize| *l.ptr.add(i + j * l.ld);
        let last = |v: usize| MASKED && v + 1 == MV;
        let load = |p: *const f64, v: usize| {
            if last(v) {
                _mm256_maskload_pd(p, mask)
            } else {
                _mm256_loadu_pd(p)
            }
        };
        // one chain per vector: column i = (X[:, i] − Σ_p L(i, p)·Y[:, p]) / L(i, i)
        macro_rules! solve_col {
            ($i:expr, $coef:expr, $ps:expr) => {{
                let col = base.add($i * ldx);
                let mut acc = [_mm256_setzero_pd(); MV];
                for (v, a) in acc.iter_mut().enumerate() {
                    *a = load(col.add(4 * v), v);
                }
                for p in $ps {
                    let c = _mm256_set1_pd($coef(p));
                    let y = base.add(p * ldx);
                    for (v, a) in acc.iter_mut().enumerate() {
                        *a = _mm256_fnmadd_pd(c, load(y.add(4 * v), v), *a);
                    }
                }
                let d = _mm256_set1_pd(1.0 / lv($i, $i));
                for (v, a) in acc.iter().enumerate() {
                    let r = _mm256_mul_pd(*a, d);
                    if last(v) {
                        _mm256_maskstore_pd(col.add(4 * v), mask, r);
                    } else {
                        _mm256_storeu_pd(col.add(4 * v), r);
                    }
                }
            }};
        }
        // Y Lᵀ = X
        for i in 0..n {
            solve_col!(i, |p| lv(i, p), 0..i);
        }
        // Z L = Y
        for i in (0..n).rev() {
            solve_col!(i, |p| lv(p, i), (i + 1)..n);
        }
    }
}

/// Column copy with 4-wide moves (masked tail).
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn copy(m: usize, n: usize, s: Raw, d: *mut f64, ldd: usize) {
    let tail = mask(m % 4);
    // SAFETY: rows < m (tail masked), columns < n of both extents.
    unsafe {
        for j in 0..n {
            let (sj, dj) = (s.ptr.add(j * s.ld), d.add(j * ldd));
            let mut i = 0;
            while i + 4 <= m {
                _mm256_storeu_pd(dj.add(i), _mm256_loadu_pd(sj.add(i)));
                i += 4;
            }
            if i < m {
                _mm256_maskstore_pd(dj.add(i), tail, _mm256_maskload_pd(sj.add(i), tail));
            }
        }
    }
}

/// Store the first `lanes` lanes of `x` (`mask` = `mask(lanes)`): a plain store for a full
/// vector (masked stores are slow on AMD Zen).
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn store(p: *mut f64, lanes: usize, mask: __m256i, x: __m256d) {
    // SAFETY: the caller owns `lanes` f64 at `p`.
    unsafe {
        if lanes == 4 {
            _mm256_storeu_pd(p, x);
        } else {
            _mm256_maskstore_pd(p, mask, x);
        }
    }
}

/// Transpose of 4 vectors (`out[i][j] = v[j][i]`): unpacks, then 128-bit lane permutes.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn tile4(v: &[__m256d; 4]) -> [__m256d; 4] {
    let t0 = _mm256_unpacklo_pd(v[0], v[1]);
    let t1 = _mm256_unpackhi_pd(v[0], v[1]);
    let t2 = _mm256_unpacklo_pd(v[2], v[3]);
    let t3 = _mm256_unpackhi_pd(v[2], v[3]);
    [
        _mm256_permute2f128_pd(t0, t2, 0x20),
        _mm256_permute2f128_pd(t1, t3, 0x20),
        _mm256_permute2f128_pd(t0, t2, 0x31),
        _mm256_permute2f128_pd(t1, t3, 0x31),
    ]
}

/// `dst = α·srcᵀ` by 4×4 register transposes: the whole tiles in one assembly loop over the
/// whole column blocks (one source and one destination pointer; LLVM kept one per column and
/// set up each column block anew), α = 1 without the multiply (exact either way: the same
/// bits); the edges masked.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn transpose(m: usize, n: usize, s: Raw, d: *mut f64, ldd: usize, alpha: f64) {
    // SAFETY: the assembly reads rows < 4·(m/4), cols < 4·(n/4) of src and writes the mirrored
    // extent of dst; the edge tiles are masked to rows < m, cols < n.
    unsafe {
        let al = _mm256_set1_pd(alpha);
        let (mt, nt) = (m / 4, n / 4);
        if mt > 0 && nt > 0 {
            // after a column block: src 4 columns right and back up, dst 4 rows down and back
            let qstep = (4 * s.ld * 8).wrapping_sub(mt * 32);
            let dstep = 32usize.wrapping_sub(mt * ldd * 32);
            macro_rules! tiles {
                ($($al:ident)?) => {
                    core::arch::asm!(
                        "3:",
                        "mov {n}, {mt}",
                        "2:",
                        "vmovupd {v0}, ymmword ptr [{q}]",
                        "vmovupd {v1}, ymmword ptr [{q} + {ls}]",
                        "vmovupd {v2}, ymmword ptr [{q} + {ls}*2]",
                        "vmovupd {v3}, ymmword ptr [{q} + {ls3}]",
                        "vunpcklpd {t0}, {v0}, {v1}",
                        "vunpckhpd {t1}, {v0}, {v1}",
                        "vunpcklpd {t2}, {v2}, {v3}",
                        "vunpckhpd {t3}, {v2}, {v3}",
                        "vperm2f128 {v0}, {t0}, {t2}, 0x20",
                        "vperm2f128 {v1}, {t1}, {t3}, 0x20",
                        "vperm2f128 {v2}, {t0}, {t2}, 0x31",
                        "vperm2f128 {v3}, {t1}, {t3}, 0x31",
                        $(
                            concat!("vmulpd {v0}, {v0}, {", stringify!($al), "}"),
                            concat!("vmulpd {v1}, {v1}, {", stringify!($al), "}"),
                            concat!("vmulpd {v2}, {v2}, {", stringify!($al), "}"),
                            concat!("vmulpd {v3}, {v3}, {", stringify!($al), "}"),
                        )?
                        "vmovupd ymmword ptr [{d}], {v0}",
                        "vmovupd ymmword ptr [{d} + {ldd}], {v1}",
                        "vmovupd ymmword ptr [{d} + {ldd}*2], {v2}",
                        "vmovupd ymmword ptr [{d} + {ldd3}], {v3}",
                        "add {q}, 32",
                        "add {d}, {ldd4}",
                        "dec {n}",
                        "jnz 2b",
                        "add {q}, {qstep}",
                        "add {d}, {dstep}",
                        "dec {jn}",
                        "jnz 3b",
                        q = inout(reg) s.ptr => _,
                        d = inout(reg) d => _,
                        n = out(reg) _,
                        jn = inout(reg) nt => _,
                        mt = in(reg) mt,
                        qstep = in(reg) qstep,
                        dstep = in(reg) dstep,
                        ls = in(reg) s.ld * 8,
                        ls3 = in(reg) s.ld * 24,
                        ldd = in(reg) ldd * 8,
                        ldd3 = in(reg) ldd * 24,
                        ldd4 = in(reg) ldd * 32,
                        $($al = in(ymm_reg) al,)?
                        v0 = out(ymm_reg) _,
                        v1 = out(ymm_reg) _,
                        v2 = out(ymm_reg) _,
                        v3 = out(ymm_reg) _,
                        t0 = out(ymm_reg) _,
                        t1 = out(ymm_reg) _,
                        t2 = out(ymm_reg) _,
                        t3 = out(ymm_reg) _,
                        options(nostack),
                    )
                };
            }
            if alpha == 1.0 {
                tiles!();
            } else {
                tiles!(al);
            }
        }
        let mut j0 = 0;
        while j0 < n {
            let nc = (n - j0).min(4);
            let cmask = mask(nc);
            let mut i0 = if nc == 4 { 4 * mt } else { 0 };
            while i0 < m {
                let nr = (m - i0).min(4);
                let rmask = mask(nr);
                let mut v = [_mm256_setzero_pd(); 4];
                for (j, vj) in v.iter_mut().enumerate().take(nc) {
                    let p = s.ptr.add(i0 + (j0 + j) * s.ld);
                    *vj = if nr == 4 {
                        _mm256_loadu_pd(p)
                    } else {
                        _mm256_maskload_pd(p, rmask)
                    };
                }
                let o = tile4(&v);
                for (i, oi) in o.iter().enumerate().take(nr) {
                    let x = _mm256_mul_pd(*oi, al);
                    store(d.add(j0 + (i0 + i) * ldd), nc, cmask, x);
                }
                i0 += 4;
            }
            j0 += 4;
        }
    }
}

/// Mirror the lower triangle of the `n × n` matrix at `p` onto its upper triangle: the whole
/// 4×4 tiles below the diagonal by register transposes, the 6 entries of each diagonal tile and
/// the edges (`n` not a multiple of 4) by scalar moves.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn fill_upper(n: usize, p: *mut f64, ld: usize) {
    // SAFETY: every access is at (i, j) with i, j < n; a lower entry (i > j) is copied to its
    // mirror (j, i).
    unsafe {
        let n4 = n & !3;
        let mut j0 = 0;
        while j0 < n4 {
            // the diagonal tile's strictly upper entries
            for c in 1..4 {
                for r in 0..c {
                    *p.add(j0 + r + (j0 + c) * ld) = *p.add(j0 + c + (j0 + r) * ld);
                }
            }
            let tiles = (n4 - j0) / 4 - 1;
            if tiles > 0 {
                // the tiles (i0, j0) for i0 = j0 + 4.. to (j0, i0): one source and one
                // destination pointer (LLVM kept 8 pointers, one per column, in the loop)
                core::arch::asm!(
                    "2:",
                    "vmovupd {v0}, ymmword ptr [{q}]",
                    "vmovupd {v1}, ymmword ptr [{q} + {ld}]",
                    "vmovupd {v2}, ymmword ptr [{q} + {ld}*2]",
                    "vmovupd {v3}, ymmword ptr [{q} + {ld3}]",
                    "vunpcklpd {t0}, {v0}, {v1}",
                    "vunpckhpd {t1}, {v0}, {v1}",
                    "vunpcklpd {t2}, {v2}, {v3}",
                    "vunpckhpd {t3}, {v2}, {v3}",
                    "vperm2f128 {v0}, {t0}, {t2}, 0x20",
                    "vperm2f128 {v1}, {t1}, {t3}, 0x20",
                    "vperm2f128 {v2}, {t0}, {t2}, 0x31",
                    "vperm2f128 {v3}, {t1}, {t3}, 0x31",
                    "vmovupd ymmword ptr [{d}], {v0}",
                    "vmovupd ymmword ptr [{d} + {ld}], {v1}",
                    "vmovupd ymmword ptr [{d} + {ld}*2], {v2}",
                    "vmovupd ymmword ptr [{d} + {ld3}], {v3}",
                    "add {q}, 32",
                    "add {d}, {ld4}",
                    "dec {n}",
                    "jnz 2b",
                    q = inout(reg) p.add(j0 + 4 + j0 * ld) => _,
                    d = inout(reg) p.add(j0 + (j0 + 4) * ld) => _,
                    n = inout(reg) tiles => _,
                    ld = in(reg) ld * 8,
                    ld3 = in(reg) ld * 24,
                    ld4 = in(reg) ld * 32,
                    v0 = out(ymm_reg) _,
                    v1 = out(ymm_reg) _,
                    v2 = out(ymm_reg) _,
                    v3 = out(ymm_reg) _,
                    t0 = out(ymm_reg) _,
                    t1 = out(ymm_reg) _,
                    t2 = out(ymm_reg) _,
                    t3 = out(ymm_reg) _,
                    options(nostack),
                );
            }
            for i in n4..n {
                for j in j0..j0 + 4 {
                    *p.add(j + i * ld) = *p.add(i + j * ld);
                }
            }
            j0 += 4;
        }
        for j in n4..n {
            for i in j + 1..n {
                *p.add(j + i * ld) = *p.add(i + j * ld);
            }
        }
    }
}

/// A further product of [`gemm_ext`], pointers at the origin of the whole product: `k` columns
/// of A (`lda`), `k` rows of B (`ldb`); `cols` flags the columns of C it may touch (bit `j`,
/// columns from 64 on always).
#[derive(Clone, Copy)]
pub(super) struct Seg {
    pub a: *const f64,
    pub lda: usize,
    pub b: *const f64,
    pub ldb: usize,
    pub k: usize,
    pub cols: u64,
}

impl Seg {
    pub(super) const NONE: Seg = Seg {
        a: core::ptr::null(),
        lda: 0,
        b: core::ptr::null(),
        ldb: 0,
        k: 0,
        cols: 0,
    };
}

/// The diagonal term of [`gemm_ext`], pointers at the origin of the whole product.
#[derive(Clone, Copy)]
pub(super) enum Diag {
    None,
    /// `C[i, j] += d[i]·S[i, j]`.
    Rows {
        d: *const f64,
        s: *const f64,
        lds: usize,
    },
    /// `C[i, j] += d[j]·S[i, j mod ns]`.
    Cols {
        d: *const f64,
        s: *const f64,
        lds: usize,
        ns: usize,
    },
}

/// The diagonal term at one column block (row offsets added per row block).
#[derive(Clone, Copy)]
enum DiagBlk {
    None,
    Rows {
        d: *const f64,
        s: *const f64,
        lds: usize,
    },
    Cols {
        d: *const f64,
        s: [*const f64; NR],
    },
}

/// An active product at one column block: A at the block's first row, B's columns of the
/// block.
#[derive(Clone, Copy)]
struct SegCol {
    a: *const f64,
    lda: usize,
    b: [*const f64; NR],
    k: usize,
}

impl SegCol {
    const NONE: SegCol = SegCol {
        a: core::ptr::null(),
        lda: 0,
        b: [core::ptr::null(); NR],
        k: 0,
    };
}

/// Up to this many products in one [`gemm_ext`].
pub(super) const MAX_SEGS: usize = 3;

/// `C (=|+=) α·(Σ_s A_s·B_s + diagonal term)`: every product of `segs` (all `m × n`, each its
/// own `k`) and the diagonal term go into the same accumulators of each register block, so C
/// is loaded and stored once (the blocks, order and lower-triangle rule of [`gemm`]). A
/// product is skipped on the column blocks outside its `cols`.
///
/// # Safety
/// AVX2 + FMA; every operand covers the rows and columns it is read at.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn gemm_ext(
    m: usize,
    n: usize,
    segs: &[Seg],
    diag: Diag,
    c: *mut f64,
    ldc: usize,
    c0: Option<super::Raw>,
    alpha: f64,
    acc: bool,
    lower: bool,
) {
    let (src0, lds) = match c0 {
        Some(r) => (r.ptr, r.ld),
        None => (c as *const f64, ldc),
    };
    // column j0 mod ns of the column term, kept without a division per block
    let mut jm = 0;
    let mut j0 = 0;
    while j0 < n {
        let nr = NR.min(n - j0);
        let i0 = if lower { j0 & !3 } else { 0 };
        let bits = if j0 >= 64 {
            u64::MAX
        } else {
            ((1u64 << nr) - 1) << j0
        };
        // SAFETY: block rows i0..m, cols j0..j0+nr < n (the caller's contract for every
        // operand); the last vector of a partial block is masked.
        unsafe {
            let mut act = [SegCol::NONE; MAX_SEGS];
            let mut na = 0;
            for s in segs {
                if s.k > 0 && (j0 >= 64 || s.cols & bits != 0) {
                    // (columns past nr are never read)
                    let b = s.b.add(j0 * s.ldb);
                    act[na] = SegCol {
                        a: s.a.add(i0),
                        lda: s.lda,
                        b: core::array::from_fn(|j| b.wrapping_add(j * s.ldb)),
                        k: s.k,
                    };
                    na += 1;
                }
            }
            let dg = match diag {
                Diag::None => DiagBlk::None,
                Diag::Rows { d, s, lds } => DiagBlk::Rows {
                    d: d.add(i0),
                    s: s.add(i0 + j0 * lds),
                    lds,
                },
                Diag::Cols { d, s, lds, ns } => {
                    let mut sc = [s; NR];
                    let mut jj = jm;
                    for p in sc.iter_mut().take(nr) {
                        *p = s.add(i0 + jj * lds);
                        jj += 1;
                        if jj == ns {
                            jj = 0;
                        }
                    }
                    jm = jj;
                    DiagBlk::Cols {
                        d: d.add(j0),
                        s: sc,
                    }
                }
            };
            let cp = c.add(i0 + j0 * ldc);
            let sp = src0.add(i0 + j0 * lds);
            let act = &act[..na];
            let (full, rest) = ((m - i0) / MR, (m - i0) % MR);
            let mk = mask(4);
            let args = (act, dg, full, cp, ldc, sp, lds, alpha, acc, mk);
            match nr {
                1 => ext_panel::<1>(args),
                2 => ext_panel::<2>(args),
                _ => ext_panel::<3>(args),
            }
            if rest > 0 {
                let o = full * MR;
                let mv = rest.div_ceil(4);
                let rem = rest - 4 * (mv - 1);
                let args = (
                    act,
                    dg,
                    o,
                    cp.add(o),
                    ldc,
                    sp.add(o),
                    lds,
                    alpha,
                    acc,
                    mask(rem),
                );
                macro_rules! table {
                    ($(($a:literal, $b:literal)),*) => {
                        match (mv, nr, rem == 4) {
                            $(
                                ($a, $b, true) => kern_ext::<$a, $b, false>(args),
                                ($a, $b, false) => kern_ext::<$a, $b, true>(args),
                            )*
                            _ => unreachable!(),
                        }
                    };
                }
                table!(
                    (1, 1),
                    (1, 2),
                    (1, 3),
                    (2, 1),
                    (2, 2),
                    (2, 3),
                    (3, 1),
                    (3, 2),
                    (3, 3)
                );
            }
        }
        j0 += nr;
    }
}

/// Arguments of [`kern_ext`]: the active products and the diagonal term at the column block,
/// the row offset of the register block in it (for [`ext_panel`]: the number of whole
/// blocks), C, the initial values, α, whether to add, the lane mask of a partial last vector.
type ExtArgs<'a> = (
    &'a [SegCol],
    DiagBlk,
    usize,
    *mut f64,
    usize,
    *const f64,
    usize,
    f64,
    bool,
    __m256i,
);

/// The whole `MR`-row blocks of one column block of [`gemm_ext`], top down.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn ext_panel<const NRB: usize>(
    (segs, dg, blocks, c, ldc, src, lds, alpha, acc, mask): ExtArgs<'_>,
) {
    for t in 0..blocks {
        let o = t * MR;
        // SAFETY: forwarded from `gemm_ext`: block t lies inside the operands.
        unsafe {
            kern_ext::<{ MR / 4 }, NRB, false>((
                segs,
                dg,
                o,
                c.add(o),
                ldc,
                src.add(o),
                lds,
                alpha,
                acc,
                mask,
            ))
        };
    }
}

/// One `4·MV × NRB` register block of [`gemm_ext`]: the products one after the other (each
/// as in [`kern`], one accumulator per entry vector, in p order), then the diagonal term, then
/// the store.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn kern_ext<const MV: usize, const NRB: usize, const MASKED: bool>(
    (segs, dg, o, c, ldc, src, lds, alpha, acc, mask): ExtArgs<'_>,
) {
    // SAFETY: pointer arithmetic stays inside the block described by the caller; masked loads
    // and stores do not touch the masked-out lanes.
    unsafe {
        let last = |v: usize| MASKED && v + 1 == MV;
        let load = |p: *const f64, v: usize| {
            if last(v) {
                _mm256_maskload_pd(p.add(4 * v), mask)
            } else {
                _mm256_loadu_pd(p.add(4 * v))
            }
        };
        let mut r = [[_mm256_setzero_pd(); MV]; NRB];
        for s in segs {
            let bc: [*const f64; NRB] = core::array::from_fn(|j| s.b[j]);
            kloop!(MV, MASKED, mask, r, s.k, s.a.add(o), s.lda, bc);
        }
        match dg {
            DiagBlk::None => {}
            DiagBlk::Rows { d, s, lds } => {
                let mut dv = [_mm256_setzero_pd(); MV];
                for (v, x) in dv.iter_mut().enumerate() {
                    *x = load(d.add(o), v);
                }
                for (j, rj) in r.iter_mut().enumerate() {
                    let sj = s.add(o + j * lds);
                    for v in 0..MV {
                        rj[v] = _mm256_fmadd_pd(dv[v], load(sj, v), rj[v]);
                    }
                }
            }
            DiagBlk::Cols { d, s } => {
                for (j, rj) in r.iter_mut().enumerate() {
                    let dj = _mm256_broadcast_sd(&*d.add(j));
                    let sj = s[j].add(o);
                    for v in 0..MV {
                        rj[v] = _mm256_fmadd_pd(load(sj, v), dj, rj[v]);
                    }
                }
            }
        }
        let al = _mm256_set1_pd(alpha);
        for (j, rj) in r.iter().enumerate() {
            let cj = c.add(j * ldc);
            let sj = src.add(j * lds);
            for (v, &x) in rj.iter().enumerate() {
                let y = if acc {
                    _mm256_fmadd_pd(x, al, load(sj, v))
                } else {
                    _mm256_mul_pd(x, al)
                };
                if last(v) {
                    _mm256_maskstore_pd(cj.add(4 * v), mask, y);
                } else {
                    _mm256_storeu_pd(cj.add(4 * v), y);
                }
            }
        }
    }
}

/// See [`super::chol_lower`]: the entries of column `j` below the diagonal 4 rows at a time,
/// each with the scalar loop's operations in its order (a product, then a subtraction; no FMA),
/// so the factor is bit-identical to the portable one.
///
/// # Safety
/// AVX2; `p` is an `n × n` matrix with column stride `ld`.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn chol_lower(n: usize, p: *mut f64, ld: usize) -> bool {
    // SAFETY: rows and columns < n (the tail of a column masked).
    unsafe {
        for j in 0..n {
            let cj = p.add(j * ld);
            let mut d = *cj.add(j);
            for k in 0..j {
                let x = *p.add(j + k * ld);
                d -= x * x;
            }
            if !(d > 0.0 && d.is_finite()) {
                return false;
            }
            let d = d.sqrt();
            *cj.add(j) = d;
            let inv = _mm256_set1_pd(1.0 / d);
            let mut i = j + 1;
            while i < n {
                let lanes = (n - i).min(4);
                let mk = mask(lanes);
                let load = |q: *const f64| {
                    if lanes == 4 {
                        _mm256_loadu_pd(q)
                    } else {
                        _mm256_maskload_pd(q, mk)
                    }
                };
                let mut s = load(cj.add(i));
                for k in 0..j {
                    let l = _mm256_broadcast_sd(&*p.add(j + k * ld));
                    s = _mm256_sub_pd(s, _mm256_mul_pd(load(p.add(i + k * ld)), l));
                }
                store(cj.add(i), lanes, mk, _mm256_mul_pd(s, inv));
                i += 4;
            }
        }
    }
    true
}
