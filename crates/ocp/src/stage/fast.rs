//! Fast stage evaluation: the same linearization and condensing as
//! [`StageModel::eval`], with the Jacobian of the residual stack from the
//! analytical derivatives of the robot model (no finite differences) and a
//! condensing that skips the structural zeros (cost and constraint rows touch
//! a few known blocks; the state equation touches `a` only through `dt·I`).
//! Fills the same [`StageData`] fields, so the step expansion, KKT error and
//! line search are shared with the generic path.

#![allow(clippy::needless_range_loop)] // index arithmetic over blocks reads clearer

use super::{
    StageData, StageEval, StageFailure, StageLayout, StageModel, StageSolution, axpy, dots,
};
use crate::contact::{ContactSequence, MAX_CONTACTS};
use crate::dense::{Block, DMat, Singular, invert, mirror_lower, mul_rows, store_col_major};
use crate::grid::{GridInfo, StageKind};
use crate::lq::LqGrid;
use crate::riccati::Isa;
use crate::riccati::kernels::{self, Diag, Init, Seg};
use crate::robot::{ContactKinematics, EqLinearization, RobotModel};
use crate::settings::HessianMode;

/// Axes of the contact forces and impulses in the stage variables, as in
/// [`StageModel::residuals`]: LOCAL contact frames (`false`) or world-aligned.
pub const WORLD_FORCES: bool = false;

/// Dense leading block of the Lie-group Jacobians (tq, Fn): a floating base.
const BASE_DOFS: usize = 6;

/// Scratch of the fast path (part of [`StageData`]).
pub struct FastData {
    pub eq: EqLinearization,
    pub(super) dm: Vec<f64>,
    pub(super) dm2: Vec<f64>,
    pub(super) jl: Vec<f64>,
    pub(super) ja: Vec<f64>,
    pub(super) j3: Vec<f64>,
    pub(super) tv: Vec<f64>,
    pub(super) qp: Vec<f64>,
    pub(super) kin: [ContactKinematics; MAX_CONTACTS],
    /// Weights of the cost rows ([`StageModel::cost_weights_into`]).
    pub(super) cost_w: Vec<f64>,
    group: RowGroup,
    /// ny × ny accumulator of the condensed Hessian.
    hyy: DMat,
    // KKT inverse by the Schur complement: Cholesky factor of M, M⁻¹, M⁻¹J_fᵀ, J_c M⁻¹, S.
    chol: Vec<f64>,
    minv: Vec<f64>,
    /// X = D⁻¹Bᵀ and X Sb⁻¹ of [`tree_mass_inverse`] (rows of 6).
    tree_x: Vec<[f64; BASE_DOFS]>,
    tree_y: Vec<[f64; BASE_DOFS]>,
    pm: Vec<f64>,
    qm: Vec<f64>,
    bot: Vec<f64>,
    sm: DMat,
    sw: DMat,
    /// wyᵀ (ny × nw).
    wyt: DMat,
    /// [A B] row-major (nx × ny).
    ab: DMat,
    blk: DMat,
    blkw: DMat,
}

impl FastData {
    /// Sized for `m_max` residual rows (at least the cost rows).
    pub fn new(
        nq: usize,
        nv: usize,
        nu: usize,
        nf_max: usize,
        nz_max: usize,
        m_max: usize,
    ) -> Self {
        let ny = 2 * nv + nu;
        Self {
            eq: EqLinearization::new(nv, nf_max),
            dm: vec![0.0; nv * nv],
            dm2: vec![0.0; nv * nv],
            jl: vec![0.0; nf_max.max(3) * nv],
            ja: vec![0.0; nf_max.max(3) * nv],
            j3: vec![0.0; 3 * nv],
            tv: vec![0.0; nv],
            qp: vec![0.0; nq],
            kin: [ContactKinematics::default(); MAX_CONTACTS],
            cost_w: vec![0.0; m_max],
            group: RowGroup::new(nz_max),
            hyy: DMat::with_capacity(ny, ny),
            chol: vec![0.0; nv * nv],
            minv: vec![0.0; nv * nv],
            tree_x: vec![[0.0; BASE_DOFS]; nv],
            tree_y: vec![[0.0; BASE_DOFS]; nv],
            pm: vec![0.0; nv * nf_max],
            qm: vec![0.0; nv * nf_max],
            bot: vec![0.0; nf_max * (nv + nf_max)],
            sm: DMat::with_capacity(nf_max, nf_max),
            sw: DMat::with_capacity(nf_max, nf_max),
            wyt: DMat::with_capacity(ny, nv + nf_max),
            ab: DMat::with_capacity(2 * nv, ny),
            blk: DMat::with_capacity(6, 6),
            blkw: DMat::with_capacity(6, 6),
        }
    }
}

/// Per-worker scratch of the fast path: the parts of [`StageData`] that are
/// only read during one grid's evaluation (robot workspaces, derivative
/// buffers, `H·T`, the condensed-Hessian accumulator, the KKT inverse work).
/// The solver keeps one per pool thread so they stay in that core's cache
/// instead of coming back from L3/DRAM once per grid.
pub struct FastScratch<D> {
    robot: Box<D>,
    fast: Box<FastData>,
    m1: DMat,
    m3: DMat,
}

impl<D> FastScratch<D> {
    /// Swaps the scratch parts with those of `dd` (pointer swaps, no copies:
    /// the robot data and [`FastData`] are boxed, ~5.6 KB moved twice per grid
    /// before).
    fn swap(&mut self, dd: &mut StageData<D>) {
        std::mem::swap(&mut self.robot, &mut dd.robot);
        std::mem::swap(&mut self.fast, &mut dd.fast);
        std::mem::swap(&mut self.m1, &mut dd.m1);
        std::mem::swap(&mut self.m3, &mut dd.m3);
    }
}

/// Most rows summed by one [`RowGroup`] pass (longer runs take several).
const GROUP_ROWS: usize = 16;

/// Rows of the residual Jacobian that share one column support (`cols`, n
/// ascending columns), summed compactly: Σ_k w_k r_kᵀr_k = (W R)ᵀR by one
/// SIMD gemm (lower triangle), Σ_k a_k r_k and Σ_k b_k r_k alongside; then
/// added to H on and above the diagonal (and the same values below it) and to
/// two vectors once per group instead of once per row (the friction cone of a
/// contact).
struct RowGroup {
    cols: Vec<usize>,
    /// W R (m × n, row-major).
    wr: Vec<f64>,
    /// Rᵀ (n × GROUP_ROWS, row-major).
    rt: Vec<f64>,
    gram: Vec<f64>,
    sa: Vec<f64>,
    sb: Vec<f64>,
    m: usize,
    n: usize,
}

impl RowGroup {
    fn new(nz_max: usize) -> Self {
        Self {
            cols: vec![0; nz_max],
            wr: vec![0.0; GROUP_ROWS * nz_max],
            rt: vec![0.0; GROUP_ROWS * nz_max],
            gram: vec![0.0; nz_max * nz_max],
            sa: vec![0.0; nz_max],
            sb: vec![0.0; nz_max],
            m: 0,
            n: 0,
        }
    }

    /// A new group on `self.cols[..n]` (written by the caller).
    #[inline(always)]
    fn start(&mut self, n: usize) {
        self.m = 0;
        self.n = n;
        self.sa[..n].fill(0.0);
        self.sb[..n].fill(0.0);
    }

    /// Adds the row `row` (full width) with Hessian weight `w` and the
    /// coefficients `a`, `b` of the two vectors.
    #[inline(always)]
    fn push(&mut self, row: &[f64], w: f64, a: f64, b: f64) {
        let (m, n) = (self.m, self.n);
        debug_assert!(m < GROUP_ROWS);
        let wr = &mut self.wr[m * n..(m + 1) * n];
        let (cols, sa, sb) = (&self.cols[..n], &mut self.sa[..n], &mut self.sb[..n]);
        let rt = &mut self.rt[m..];
        for p in 0..n {
            let x = row[cols[p]];
            wr[p] = w * x;
            rt[p * GROUP_ROWS] = x;
            sa[p] += a * x;
            sb[p] += b * x;
        }
        self.m = m + 1;
    }

    /// Adds the group's sums into `h` (on and above the diagonal over the
    /// support, and the same values below it), `ya` and `yb` (if given).
    #[inline(always)]
    fn finish(&mut self, h: &mut DMat, ya: &mut [f64], yb: Option<&mut [f64]>) {
        let (m, n) = (self.m, self.n);
        if m == 0 {
            return;
        }
        let gram = &mut self.gram[..n * n];
        let wr = Block {
            data: &self.wr[..m * n],
            rows: m,
            cols: n,
            ld: n,
        };
        let rt = Block {
            data: &self.rt[..(n - 1) * GROUP_ROWS + m],
            rows: n,
            cols: m,
            ld: GROUP_ROWS,
        };
        kernels::gemm(
            Isa::detect(),
            faer::MatMut::from_column_major_slice_mut(gram, n, n),
            Init::Zero,
            wr.t(),
            rt.t(),
            1.0,
            true,
        );
        // Column-major lower triangle: entry (q, p), q ≥ p, at gram[p·n + q].
        let cols = &self.cols[..n];
        if let Some(yb) = yb {
            for (&i, x) in cols.iter().zip(&self.sb[..n]) {
                yb[i] += x;
            }
        }
        let ld = h.cols();
        let hs = h.as_mut_slice();
        for p in 0..n {
            let i = cols[p];
            ya[i] += self.sa[p];
            // The upper entry (i, j) and its mirror (j, i): a later row
            // (above j) never writes below the diagonal again.
            for (&j, &v) in cols[p..].iter().zip(&gram[p * n + p..(p + 1) * n]) {
                let u = hs[i * ld + j] + v;
                hs[i * ld + j] = u;
                hs[j * ld + i] = u;
            }
        }
        self.m = 0;
    }
}

/// Blocks (rows r0..r1, columns c0..c1) that hold the off-diagonal entries of
/// the Gauss–Newton Hessian: every cost and inequality row touches the q block
/// and the force (impulse) columns, or one column (a diagonal entry).
/// Every off-diagonal nonzero of `h` lies in one of `blocks` (debug check of the GN pattern).
fn within_pattern(h: &DMat, nz: usize, blocks: &[(usize, usize, usize, usize)]) -> bool {
    (0..nz).all(|i| {
        (0..nz).all(|j| {
            i == j
                || h.at(i, j) == 0.0
                || blocks
                    .iter()
                    .any(|b| (b.0..b.1).contains(&i) && (b.2..b.3).contains(&j))
        })
    })
}

fn gn_blocks(nv: usize, ny: usize, nz: usize) -> [(usize, usize, usize, usize); 4] {
    let cf = (ny + nv).min(nz);
    [
        (0, nv, 0, nv),
        (0, nv, cf, nz),
        (cf, nz, 0, nv),
        (cf, nz, cf, nz),
    ]
}

/// A faer column as a slice.
fn col_major(c: &mut faer::Col<f64>) -> &mut [f64] {
    c.as_mut()
        .try_as_col_major_mut()
        .expect("contiguous column")
        .as_slice_mut()
}

/// Column `j` of a faer matrix as a slice.
fn mat_col(m: &mut faer::Mat<f64>, j: usize) -> &mut [f64] {
    m.col_mut(j)
        .try_as_col_major_mut()
        .expect("contiguous column")
        .as_slice_mut()
}

/// y += Σ_k a[k]·row(k), four rows per pass over y (y loaded and stored a
/// quarter as often as by one [`axpy`] per row).
#[inline(always)] // into eval_fast's AVX2 build
fn axpy_rows<'a>(y: &mut [f64], a: &[f64], row: impl Fn(usize) -> &'a [f64]) {
    let n = y.len();
    let mut k = 0;
    while k + 4 <= a.len() {
        let (r0, r1, r2, r3) = (
            &row(k)[..n],
            &row(k + 1)[..n],
            &row(k + 2)[..n],
            &row(k + 3)[..n],
        );
        let (a0, a1, a2, a3) = (a[k], a[k + 1], a[k + 2], a[k + 3]);
        for j in 0..n {
            y[j] += (a0 * r0[j] + a1 * r1[j]) + (a2 * r2[j] + a3 * r3[j]);
        }
        k += 4;
    }
    for k in k..a.len() {
        axpy(y, a[k], row(k));
    }
}

/// y += a[k]·row(k) for k in order, four rows per pass over y: each entry
/// gets the same additions in the same order as by one [`axpy`] per row (the
/// same bits; a row with a[k] = 0 adds ±0, which [`axpy`] skips).
#[inline(always)] // into eval_fast's AVX2 build
pub(super) fn axpy_rows_seq<'a>(y: &mut [f64], a: &[f64], row: impl Fn(usize) -> &'a [f64]) {
    let n = y.len();
    let mut k = 0;
    while k + 4 <= a.len() {
        let (r0, r1, r2, r3) = (
            &row(k)[..n],
            &row(k + 1)[..n],
            &row(k + 2)[..n],
            &row(k + 3)[..n],
        );
        let (a0, a1, a2, a3) = (a[k], a[k + 1], a[k + 2], a[k + 3]);
        for j in 0..n {
            let mut x = y[j];
            x += a0 * r0[j];
            x += a1 * r1[j];
            x += a2 * r2[j];
            x += a3 * r3[j];
            y[j] = x;
        }
        k += 4;
    }
    for k in k..a.len() {
        axpy(y, a[k], row(k));
    }
}

/// Row `nv + i` of `afull` from the dynamics' v row `rd + nv + i` of `jac`,
/// whose nonzeros are the 1 at v_i and d_i at a_i (as written by
/// `analytic_jacobian`; checked in debug builds below). The rest of the row is
/// zero: cleared unless `same` (a GN fast evaluation with the same layout wrote
/// it last, with the same zeros), so two entries are written instead of a
/// whole-row copy.
#[inline(always)] // into eval_fast's AVX2 build
fn copy_v_row(jac: &DMat, afull: &mut DMat, rd: usize, nv: usize, ny: usize, i: usize, same: bool) {
    let (src, dst) = (jac.row(rd + nv + i), afull.row_mut(nv + i));
    if !same {
        dst.fill(0.0);
    }
    dst[nv + i] = src[nv + i];
    dst[ny + i] = src[ny + i];
    debug_assert!(dst == src, "afull v row {i} differs from the Jacobian's");
}

/// Column indices (ascending) within `segs` where any of `rows` of `jac` is
/// nonzero, into `idx`; returns their count.
fn union_nonzeros(
    jac: &DMat,
    rows: std::ops::Range<usize>,
    segs: &[(usize, usize)],
    idx: &mut [usize],
) -> usize {
    let isa = Isa::detect();
    let mut n = 0;
    for &(a, b) in segs {
        if b - a <= 64 {
            // The union of the rows' nonzero masks.
            let m = rows
                .clone()
                .fold(0u64, |m, r| m | nonzero_mask(isa, &jac.row(r)[a..b]));
            let mut bits = m;
            while bits != 0 {
                idx[n] = a + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                n += 1;
            }
            continue;
        }
        for j in a..b {
            idx[n] = j;
            n += rows.clone().any(|r| jac.at(r, j) != 0.0) as usize;
        }
    }
    n
}

/// Residual, complementarity and KKT terms of inequality row `k` (its residual
/// `r_k` given) into `ineq_res`, `cmpl` and `ev`; returns its Hessian weight
/// z/s, its dual z and its barrier-gradient weight (z·res − cmpl)/s.
#[inline(always)] // into eval_fast's AVX2 build
fn ineq_terms(
    ev: &mut StageEval,
    ineq_res: &mut [f64],
    cmpl: &mut [f64],
    r_k: f64,
    s: &StageSolution,
    mu: f64,
    k: usize,
) -> (f64, f64, f64) {
    let (sl, du) = (s.slack[k], s.dual[k]);
    let res = r_k + sl;
    let cm = sl * du - mu;
    ineq_res[k] = res;
    cmpl[k] = cm;
    ev.kkt_sq += res * res + cm * cm;
    ev.violation += res.abs();
    (du / sl, du, (du * res - cm) / sl)
}

/// Bit `j` set where `row[j]` is nonzero (NaN counts as nonzero; ±0 as zero),
/// for rows of at most 64 entries: one compare per 4 entries with AVX2.
#[inline(always)]
fn nonzero_mask(isa: Isa, row: &[f64]) -> u64 {
    debug_assert!(row.len() <= 64);
    #[cfg(target_arch = "x86_64")]
    if isa != Isa::Portable {
        // SAFETY: AVX2 is available above the portable level.
        return unsafe { nonzero_mask_avx2(row) };
    }
    let _ = isa;
    row.iter()
        .enumerate()
        .fold(0u64, |m, (j, &x)| m | (((x != 0.0) as u64) << j))
}

/// [`nonzero_mask`] by 4-wide compares.
///
/// # Safety
/// The CPU supports AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn nonzero_mask_avx2(row: &[f64]) -> u64 {
    use std::arch::x86_64::*;
    let n = row.len();
    let p = row.as_ptr();
    let mut m = 0u64;
    let mut j = 0;
    let z = _mm256_setzero_pd();
    while j + 8 <= n {
        // SAFETY: entries j..j+8 < n of `row`.
        let (v0, v1) = unsafe { (_mm256_loadu_pd(p.add(j)), _mm256_loadu_pd(p.add(j + 4))) };
        let c0 = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_NEQ_UQ>(v0, z)) as u64;
        let c1 = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_NEQ_UQ>(v1, z)) as u64;
        m |= (c0 | c1 << 4) << j;
        j += 8;
    }
    if j + 4 <= n {
        // SAFETY: entries j..j+4 < n of `row`.
        let v = unsafe { _mm256_loadu_pd(p.add(j)) };
        let c = _mm256_cmp_pd::<_CMP_NEQ_UQ>(v, z);
        m |= (_mm256_movemask_pd(c) as u64) << j;
        j += 4;
    }
    if j < n {
        // The last 1–3 entries by a masked load (the other lanes read as 0).
        static MASKS: [[i64; 4]; 4] = [[0; 4], [-1, 0, 0, 0], [-1, -1, 0, 0], [-1, -1, -1, 0]];
        // SAFETY: MASKS[r] is 32 readable bytes; the masked load touches
        // only entries j..n of `row`.
        let v = unsafe {
            let mk = _mm256_loadu_si256(MASKS[n - j].as_ptr() as *const __m256i);
            _mm256_maskload_pd(p.add(j), mk)
        };
        let c = _mm256_cmp_pd::<_CMP_NEQ_UQ>(v, _mm256_setzero_pd());
        m |= (_mm256_movemask_pd(c) as u64) << j;
    }
    m
}

/// In-place inverse of a matrix that is dense in its leading `nb × nb` block and
/// diagonal elsewhere (the Lie-group Jacobians of a floating base); any other
/// structure falls back to the dense inverse. Returns whether the inverse has
/// that structure (`false` after the fallback).
#[inline(always)] // into eval_fast's AVX2 build (its row masks inlined)
fn invert_block_diag(
    a: &mut DMat,
    nb: usize,
    blk: &mut DMat,
    blkw: &mut DMat,
    work: &mut DMat,
) -> Result<bool, Singular> {
    let n = a.rows();
    let nb = nb.min(n);
    // Branch-free (vectorizes): ±0 only; NaN is nonzero.
    let zero = |x: &[f64]| {
        x.iter()
            .fold(0u64, |acc, v| acc | (v.to_bits() & !(1u64 << 63)))
            == 0
    };
    let structured = if n <= 64 {
        // The leading rows past the block, then rows nb.. in one pass over
        // their contiguous span with the diagonal moved out (and put back, the
        // same bits): one vectorized OR instead of a bit mask per row.
        let ad = a.as_mut_slice();
        let mut ok = (0..nb).fold(true, |ok, i| ok & zero(&ad[i * n + nb..(i + 1) * n]));
        let mut diag = [0.0; 64];
        for i in nb..n {
            diag[i] = std::mem::replace(&mut ad[i * (n + 1)], 0.0);
        }
        ok &= zero(&ad[nb * n..n * n]);
        for i in nb..n {
            ad[i * (n + 1)] = diag[i];
        }
        ok
    } else {
        (0..n).all(|i| {
            let r = a.row(i);
            if i < nb {
                zero(&r[nb..])
            } else {
                zero(&r[..i]) && zero(&r[i + 1..])
            }
        })
    };
    if !structured {
        return invert(a, work).map(|_| false);
    }
    if !(nb == BASE_DOFS && invert_block_upper6(a)) {
        blk.reshape(nb, nb);
        for i in 0..nb {
            blk.row_mut(i).copy_from_slice(&a.row(i)[..nb]);
        }
        invert(blk, blkw)?;
        for i in 0..nb {
            a.row_mut(i)[..nb].copy_from_slice(blk.row(i));
        }
    }
    let ad = a.as_mut_slice();
    let scale = (0..n).map(|i| ad[i * (n + 1)].abs()).fold(0.0, f64::max);
    for i in nb..n {
        let d = ad[i * (n + 1)];
        if d.abs() <= 1e-14 * scale.max(1e-300) {
            return Err(Singular { index: i });
        }
        ad[i * (n + 1)] = 1.0 / d;
    }
    Ok(true)
}

/// The inverse of the 3 × 3 matrix `m` by its adjugate; `None` when its
/// determinant is zero or tiny against its entries (or not finite).
#[inline(always)] // into eval_fast's AVX2 build
fn inv3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let c00 = m[1][1] * m[2][2] - m[1][2] * m[2][1];
    let c01 = m[1][2] * m[2][0] - m[1][0] * m[2][2];
    let c02 = m[1][0] * m[2][1] - m[1][1] * m[2][0];
    let det = m[0][0] * c00 + m[0][1] * c01 + m[0][2] * c02;
    let amax = m.iter().flatten().fold(0.0f64, |a, x| a.max(x.abs()));
    if !det.is_finite() || det.abs() <= 1e-12 * amax * amax * amax {
        return None;
    }
    let r = 1.0 / det;
    Some([
        [
            c00 * r,
            (m[0][2] * m[2][1] - m[0][1] * m[2][2]) * r,
            (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * r,
        ],
        [
            c01 * r,
            (m[0][0] * m[2][2] - m[0][2] * m[2][0]) * r,
            (m[0][2] * m[1][0] - m[0][0] * m[1][2]) * r,
        ],
        [
            c02 * r,
            (m[0][1] * m[2][0] - m[0][0] * m[2][1]) * r,
            (m[0][0] * m[1][1] - m[0][1] * m[1][0]) * r,
        ],
    ])
}

/// In-place inverse of the leading 6 × 6 block of `a` when it is block upper
/// triangular in 3 × 3 blocks, [[C1, E], [0, C2]] (the Lie-group Jacobians of
/// an SE(3) free flyer, `Jlog6` times an adjoint): [[C1⁻¹, −C1⁻¹E C2⁻¹],
/// [0, C2⁻¹]] by two closed-form 3 × 3 inverses (one when C2 = C1) instead of
/// the 6 × 6 elimination. Returns `false` (and leaves `a` unchanged) for any
/// other block or a near-singular C1, C2.
#[inline(always)] // into eval_fast's AVX2 build
fn invert_block_upper6(a: &mut DMat) -> bool {
    let blk = |r0: usize, c0: usize| {
        let mut m = [[0.0; 3]; 3];
        for (i, mr) in m.iter_mut().enumerate() {
            mr.copy_from_slice(&a.row(r0 + i)[c0..c0 + 3]);
        }
        m
    };
    let (c1, e, c2, low) = (blk(0, 0), blk(0, 3), blk(3, 3), blk(3, 0));
    if low.iter().flatten().any(|&x| x != 0.0) {
        return false;
    }
    let Some(i1) = inv3(&c1) else {
        return false;
    };
    let i2 = if c2 == c1 {
        i1
    } else {
        match inv3(&c2) {
            Some(i) => i,
            None => return false,
        }
    };
    // T = C1⁻¹E, upper right = −T C2⁻¹.
    let mut t = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            t[i][j] = i1[i][0] * e[0][j] + i1[i][1] * e[1][j] + i1[i][2] * e[2][j];
        }
    }
    for i in 0..3 {
        let r = a.row_mut(i);
        r[..3].copy_from_slice(&i1[i]);
        for j in 0..3 {
            r[3 + j] = -(t[i][0] * i2[0][j] + t[i][1] * i2[1][j] + t[i][2] * i2[2][j]);
        }
        a.row_mut(3 + i)[3..6].copy_from_slice(&i2[i]);
    }
    true
}

/// `inv = A⁻¹` (n × n) of the SPD matrix with rows `a(i)`: the Cholesky
/// factor into `l` (n × n scratch), then `I·A⁻¹` by the SIMD triangular solves.
fn spd_inverse<'a>(
    isa: Isa,
    n: usize,
    a: impl Fn(usize) -> &'a [f64],
    l: &mut [f64],
    inv: &mut [f64],
) -> Result<(), Singular> {
    // Symmetric: the row-major rows read column-major are the same matrix.
    for i in 0..n {
        l[i * n..(i + 1) * n].copy_from_slice(&a(i)[..n]);
    }
    if !kernels::chol_lower(faer::MatMut::from_column_major_slice_mut(
        &mut l[..n * n],
        n,
        n,
    )) {
        return Err(Singular { index: 0 });
    }
    let inv = &mut inv[..n * n];
    inv.fill(0.0);
    for i in 0..n {
        inv[i * n + i] = 1.0;
    }
    let lf = faer::MatRef::from_column_major_slice(&l[..n * n], n, n);
    kernels::chol_solve_right(
        isa,
        lf,
        faer::MatMut::from_column_major_slice_mut(inv, n, n),
    );
    Ok(())
}

/// Largest diagonal block (one limb) of the joint part of the mass matrix
/// that [`tree_mass_inverse`] inverts on its own.
const MAX_LIMB_DOFS: usize = BASE_DOFS;

/// `out = A⁻¹` (row-major, leading dimension `ldo`) of the small SPD matrix
/// `a(i, j)` (n ≤ [`MAX_LIMB_DOFS`], lower triangle read): Cholesky A = LLᵀ,
/// L⁻¹, A⁻¹ = L⁻ᵀL⁻¹ on the stack (at 12 × 12 the SIMD kernels are cheaper).
#[inline(always)] // into eval_fast's AVX2 build
fn small_spd_inverse(
    n: usize,
    a: impl Fn(usize, usize) -> f64,
    out: &mut [f64],
    ldo: usize,
) -> Result<(), Singular> {
    const N: usize = MAX_LIMB_DOFS;
    assert!(n <= N);
    let mut l = [[0.0; N]; N];
    for j in 0..n {
        let mut d = a(j, j);
        for k in 0..j {
            d -= l[j][k] * l[j][k];
        }
        if d.is_nan() || d <= 0.0 {
            return Err(Singular { index: j });
        }
        let d = d.sqrt();
        l[j][j] = d;
        for i in j + 1..n {
            let mut x = a(i, j);
            for k in 0..j {
                x -= l[i][k] * l[j][k];
            }
            l[i][j] = x / d;
        }
    }
    let mut li = [[0.0; N]; N];
    for j in 0..n {
        li[j][j] = 1.0 / l[j][j];
        for i in j + 1..n {
            let mut x = 0.0;
            for k in j..i {
                x += l[i][k] * li[k][j];
            }
            li[i][j] = -x / l[i][i];
        }
    }
    for i in 0..n {
        for j in 0..=i {
            let mut x = 0.0;
            for k in i..n {
                x += li[k][i] * li[k][j];
            }
            out[i * ldo + j] = x;
            out[j * ldo + i] = x;
        }
    }
    Ok(())
}

/// `inv = M⁻¹` (nv × nv) for the mass matrix of a floating base with limbs,
/// rows `m(i)`: M = [[A, B], [Bᵀ, D]] with A the base block and D
/// block-diagonal, one small block per limb (read from M's zeros; the A1:
/// four legs of 3). By the Schur complement of D, Sb = A − B D⁻¹Bᵀ:
/// M⁻¹ = [[Sb⁻¹, −(X Sb⁻¹)ᵀ], [−X Sb⁻¹, D⁻¹ + X Sb⁻¹ Xᵀ]], X = D⁻¹Bᵀ; a few
/// thousand flops instead of the dense factor and triangular solves.
/// `mc` (nv × nv scratch) takes a contiguous copy of M. `None` for any other
/// structure.
#[inline(always)] // into eval_fast's AVX2 build
fn tree_mass_inverse<'a>(
    nv: usize,
    m: impl Fn(usize) -> &'a [f64],
    mc: &mut [f64],
    x: &mut [[f64; BASE_DOFS]],
    y: &mut [[f64; BASE_DOFS]],
    inv: &mut [f64],
) -> Option<Result<(), Singular>> {
    const NB: usize = BASE_DOFS;
    if nv <= NB {
        return None;
    }
    let nd = nv - NB;
    let mc = &mut mc[..nv * nv];
    for i in 0..nv {
        mc[i * nv..(i + 1) * nv].copy_from_slice(&m(i)[..nv]);
    }
    let mc = &*mc;
    let row = |i: usize| &mc[i * nv..(i + 1) * nv];
    let inv = &mut inv[..nv * nv];
    let (x, y) = (&mut x[..nd], &mut y[..nd]);
    // The limb blocks [b0, e) of D: D⁻¹ into inv's D part (zero across
    // limbs) and X = D⁻¹Bᵀ (nd × NB) block by block.
    let zero = |r: &[f64]| r.iter().fold(true, |ok, &v| ok & (v == 0.0));
    let isa = Isa::detect();
    let mut b0 = NB;
    while b0 < nv {
        let mut e = b0 + 1;
        let mut i = b0;
        while i < e {
            let r = row(i);
            let last = if nv <= 64 {
                // The last nonzero by a bit mask (the same end as the scan).
                let m = nonzero_mask(isa, r);
                (m != 0).then(|| 63 - m.leading_zeros() as usize)
            } else {
                (e..nv).rev().find(|&j| r[j] != 0.0)
            };
            e = e.max(last.map_or(e, |j| j + 1));
            i += 1;
        }
        if e - b0 > MAX_LIMB_DOFS || !(b0..e).all(|i| zero(&row(i)[NB..b0])) {
            return None;
        }
        for i in b0..e {
            inv[i * nv + NB..i * nv + nv].fill(0.0);
        }
        let off = b0 * nv + b0;
        if let Err(s) = small_spd_inverse(
            e - b0,
            |i, j| mc[(b0 + i) * nv + b0 + j],
            &mut inv[off..],
            nv,
        ) {
            return Some(Err(Singular {
                index: b0 + s.index,
            }));
        }
        for i in b0..e {
            let mut xr = [0.0; NB];
            for k in b0..e {
                let (d, b) = (inv[i * nv + k], &row(k)[..NB]);
                for c in 0..NB {
                    xr[c] += d * b[c];
                }
            }
            x[i - NB] = xr;
        }
        b0 = e;
    }
    // Sb = A − B X (NB × NB), its inverse into inv's base block.
    let mut sb = [[0.0; NB]; NB];
    for (r, sr) in sb.iter_mut().enumerate() {
        let mr = row(r);
        sr.copy_from_slice(&mr[..NB]);
        for (bk, xk) in mr[NB..].iter().zip(x.iter()) {
            for c in 0..NB {
                sr[c] -= bk * xk[c];
            }
        }
    }
    // Symmetric in exact arithmetic; its lower triangle is read.
    if let Err(s) = small_spd_inverse(NB, |i, j| sb[i.max(j)][i.min(j)], inv, nv) {
        return Some(Err(s));
    }
    let mut sbi = [[0.0; NB]; NB];
    for (r, sr) in sbi.iter_mut().enumerate() {
        sr.copy_from_slice(&inv[r * nv..r * nv + NB]);
    }
    // Y = X Sb⁻¹ (nd × NB); the off-diagonal blocks −Y and −Yᵀ.
    for (i, (xi, yi)) in x.iter().zip(y.iter_mut()).enumerate() {
        let mut a = [0.0; NB];
        for k in 0..NB {
            for c in 0..NB {
                a[c] += xi[k] * sbi[k][c];
            }
        }
        *yi = a;
        for c in 0..NB {
            inv[(NB + i) * nv + c] = -a[c];
            inv[c * nv + NB + i] = -a[c];
        }
    }
    // D part: D⁻¹ + Y Xᵀ (symmetric: the lower triangle, mirrored).
    for i in 0..nd {
        let yi = y[i];
        for j in 0..=i {
            let xj = x[j];
            let mut a = 0.0;
            for k in 0..NB {
                a += yi[k] * xj[k];
            }
            let v = inv[(NB + i) * nv + NB + j] + a;
            inv[(NB + i) * nv + NB + j] = v;
            inv[(NB + j) * nv + NB + i] = v;
        }
    }
    Some(Ok(()))
}

/// `out = E_w⁻¹` for `E_w = [[M, −J_fᵀ], [J_c, 0]]` (rows 0..nv+nf, columns
/// ny.. of `jac`) by the Schur complement `S = J_c M⁻¹ J_fᵀ`, with the Cholesky
/// factor of the mass matrix:
/// `E_w⁻¹ = [[M⁻¹ − P S⁻¹ Q, P S⁻¹], [−S⁻¹ Q, S⁻¹]]`, `P = M⁻¹J_fᵀ`, `Q = J_c M⁻¹`.
#[inline(always)] // into eval_fast's AVX2 build
fn kkt_inverse(
    jac: &DMat,
    ny: usize,
    nv: usize,
    nf: usize,
    fd: &mut FastData,
    out: &mut DMat,
) -> Result<(), Singular> {
    let isa = Isa::detect();
    let mass = |i| &jac.row(i)[ny..ny + nv];
    let tree = tree_mass_inverse(
        nv,
        mass,
        &mut fd.chol,
        &mut fd.tree_x,
        &mut fd.tree_y,
        &mut fd.minv,
    );
    match tree {
        Some(r) => r?,
        None => spd_inverse(isa, nv, mass, &mut fd.chol, &mut fd.minv)?,
    }
    let mi = &fd.minv;
    out.reshape_uninit(nv + nf, nv + nf);
    if nf == 0 {
        for i in 0..nv {
            out.row_mut(i).copy_from_slice(&mi[i * nv..(i + 1) * nv]);
        }
        return Ok(());
    }
    // Dense products by the SIMD kernels (nv × nf blocks, nf ≤ 12).
    fn blk(data: &[f64], rows: usize, cols: usize) -> Block<'_> {
        Block {
            data,
            rows,
            cols,
            ld: cols,
        }
    }
    let minv = blk(&fd.minv[..nv * nv], nv, nv);
    // P = M⁻¹ J_fᵀ (nv × nf), J_fᵀ = −(E_w rows 0..nv, force columns).
    let jft = jac.block(0, ny + nv, nv, nf);
    mul_rows(isa, &mut fd.pm, nf, None, minv, jft, -1.0, false);
    // Q = J_c M⁻¹ (nf × nv), S = J_c P (nf × nf).
    let jc = jac.block(nv, ny, nf, nv);
    // With the forces in the contact frames J_f = J_c: Q = Pᵀ, S is SPD and
    // P S⁻¹ = (S⁻¹Q)ᵀ, so two of the products are transposes.
    // (Branch-free: a short-circuit per entry costs more than the compares.)
    // Row i of J_fᵀ (contiguous) against row i of J_cᵀ (tile-transposed into
    // `qm`, which is written again below).
    let (jd, ld) = (jac.as_slice(), jac.cols());
    let jct = &mut fd.qm[..nv * nf];
    store_col_major(jc, faer::MatMut::from_column_major_slice_mut(jct, nf, nv));
    let mut symmetric = true;
    for (i, jr) in jct.chunks_exact(nf).enumerate() {
        let jft = &jd[i * ld + ny + nv..i * ld + ny + nv + nf];
        for (&x, &y) in jft.iter().zip(jr) {
            symmetric &= x == -y;
        }
    }
    let p = blk(&fd.pm[..nv * nf], nv, nf);
    if symmetric {
        store_col_major(
            p,
            faer::MatMut::from_column_major_slice_mut(&mut fd.qm[..nf * nv], nv, nf),
        );
    } else {
        mul_rows(isa, &mut fd.qm, nv, None, jc, minv, 1.0, false);
    }
    fd.sm.reshape_uninit(nf, nf);
    mul_rows(isa, fd.sm.as_mut_slice(), nf, None, jc, p, 1.0, false);
    let spd = symmetric && {
        let (sm, sw) = (&fd.sm, &mut fd.sw);
        sw.reshape_uninit(nf, nf);
        let inv = spd_inverse(isa, nf, |i| sm.row(i), &mut fd.chol, sw.as_mut_slice());
        inv.is_ok()
    };
    if spd {
        std::mem::swap(&mut fd.sm, &mut fd.sw);
    } else {
        invert(&mut fd.sm, &mut fd.sw)?;
    }
    let nw = nv + nf;
    let o = out.as_mut_slice();
    let si = fd.sm.block(0, 0, nf, nf);
    // B = S⁻¹Q; lower blocks [−B, S⁻¹].
    let q = blk(&fd.qm[..nf * nv], nf, nv);
    let bot = &mut fd.bot[..nf * nv];
    mul_rows(isa, bot, nv, None, si, q, 1.0, false);
    for c in 0..nf {
        let row = &mut o[(nv + c) * nw..(nv + c + 1) * nw];
        for (x, b) in row[..nv].iter_mut().zip(&bot[c * nv..(c + 1) * nv]) {
            *x = -b;
        }
        row[nv..].copy_from_slice(fd.sm.row(c));
    }
    // Upper blocks [M⁻¹ − P·B, P S⁻¹]; P S⁻¹ = Bᵀ when S is SPD.
    let bl = blk(bot, nf, nv);
    mul_rows(isa, o, nw, Some(minv), p, bl, -1.0, false);
    if spd {
        let len = (nv - 1) * nw + nf;
        let upper_right =
            faer::MatMut::from_column_major_slice_with_stride_mut(&mut o[nv..nv + len], nf, nv, nw);
        store_col_major(bl, upper_right);
    } else {
        mul_rows(isa, &mut o[nv..], nw, None, p, si, 1.0, false);
    }
    Ok(())
}

impl<R: RobotModel> StageModel<R> {
    /// Scratch for [`Self::eval_fast_with`], sized like [`Self::new_data`].
    pub fn new_fast_scratch(&self) -> FastScratch<R::Data> {
        let d = self.new_data();
        FastScratch {
            robot: d.robot,
            fast: d.fast,
            m1: d.m1,
            m3: d.m3,
        }
    }

    /// [`Self::eval_fast`] with the evaluation-only scratch taken from `sc`
    /// (shared by the grids one worker evaluates); the same arithmetic, so the
    /// same results. Everything read afterwards stays in `dd`.
    #[allow(clippy::too_many_arguments)]
    pub fn eval_fast_with(
        &self,
        dd: &mut StageData<R::Data>,
        sc: &mut FastScratch<R::Data>,
        g: &GridInfo,
        cs: &ContactSequence,
        prev: Option<&StageSolution>,
        s: &StageSolution,
        next: Option<&StageSolution>,
        lq: &mut LqGrid,
    ) -> Result<StageEval, StageFailure> {
        sc.swap(dd);
        let res = self.eval_fast(dd, g, cs, prev, s, next, lq);
        sc.swap(dd);
        res
    }
}

impl<R: RobotModel> StageModel<R> {
    /// Columns [a, b) that [`Self::analytic_jacobian`] writes in cost row `k`:
    /// the q block (configuration, frames, CoM) or one column.
    fn cost_cols(&self, l: &StageLayout, kind: StageKind, k: usize) -> (usize, usize) {
        let (nv, nu) = (self.nv, self.nu);
        let (cv, cu, cw) = (nv, 2 * nv, l.ny);
        let one = |c: usize| (c, c + 1);
        if k < nv {
            return (0, nv);
        }
        let mut k = k - nv;
        if k < nv {
            return one(cv + k);
        }
        k -= nv;
        if kind != StageKind::Terminal {
            if k < nv {
                return one(cw + k);
            }
            k -= nv;
            if kind != StageKind::Impact {
                if k < nu {
                    return one(cu + k);
                }
                k -= nu;
            }
            if k < l.nf {
                return one(cw + nv + k);
            }
        }
        (0, nv)
    }

    /// The cost rows of [`Self::cost_cols`] as blocks (first row, rows,
    /// first column of a one-column-per-row block or `None` for the q block);
    /// returns them and their count.
    fn cost_blocks(
        &self,
        l: &StageLayout,
        kind: StageKind,
    ) -> ([(usize, usize, Option<usize>); 7], usize) {
        let (nv, nu) = (self.nv, self.nu);
        let (cv, cu, cw) = (nv, 2 * nv, l.ny);
        let mut b = [(0, 0, None); 7];
        let (mut n, mut k) = (0, 0);
        let mut push = |rows: usize, c0: Option<usize>| {
            b[n] = (k, rows, c0);
            n += 1;
            k += rows;
            k
        };
        push(nv, None);
        let mut k = push(nv, Some(cv));
        if kind != StageKind::Terminal {
            push(nv, Some(cw));
            if kind != StageKind::Impact {
                push(nu, Some(cu));
            }
            k = push(l.nf, Some(cw + nv));
        }
        push(l.n_cost - k, None);
        (b, n)
    }

    /// Column ranges that [`Self::analytic_jacobian`] writes in each
    /// inequality row: the joint's column for the limits, the q block and the
    /// contact's three force columns for the cone (empty ranges pad).
    pub(super) fn ineq_cols(&self, l: &StageLayout, out: &mut [[(usize, usize); 2]]) {
        let (nv, nu) = (self.nv, self.nu);
        let mut r = 0;
        let (qj, vj, cu) = (nv - nu, 2 * nv - nu, 2 * nv);
        for (on, c0) in [(l.joint_pos, qj), (l.joint_vel, vj), (l.joint_torque, cu)] {
            if on {
                for (i, row) in out[r..r + 2 * nu].iter_mut().enumerate() {
                    let c = c0 + i % nu;
                    *row = [(c, c + 1), (0, 0)];
                }
                r += 2 * nu;
            }
        }
        if l.cone {
            for k in 0..l.mask.count() {
                let cf0 = l.ny + nv + 3 * k;
                for row in &mut out[r..r + 5] {
                    *row = [(0, nv), (cf0, cf0 + 3)];
                }
                r += 5;
            }
        }
        debug_assert_eq!(r, l.n_ineq);
    }

    /// Fast counterpart of [`StageModel::eval`]: same outputs, analytical
    /// Jacobians, sparse-aware condensing.
    #[allow(clippy::too_many_arguments)]
    pub fn eval_fast(
        &self,
        dd: &mut StageData<R::Data>,
        g: &GridInfo,
        cs: &ContactSequence,
        prev: Option<&StageSolution>,
        s: &StageSolution,
        next: Option<&StageSolution>,
        lq: &mut LqGrid,
    ) -> Result<StageEval, StageFailure> {
        #[cfg(target_arch = "x86_64")]
        if Isa::detect() != Isa::Portable {
            // SAFETY: AVX2 and FMA are available above the portable level.
            return unsafe { self.eval_fast_avx2(dd, g, cs, prev, s, next, lq) };
        }
        self.eval_fast_body(dd, g, cs, prev, s, next, lq)
    }

    /// [`Self::eval_fast_body`] compiled for AVX2: its many short row loops
    /// in 4-wide instead of 2-wide (SSE2) vectors. Rust does not contract
    /// a·b + c into FMAs, so the results are the same as the portable build's.
    ///
    /// # Safety
    /// The CPU supports AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn eval_fast_avx2(
        &self,
        dd: &mut StageData<R::Data>,
        g: &GridInfo,
        cs: &ContactSequence,
        prev: Option<&StageSolution>,
        s: &StageSolution,
        next: Option<&StageSolution>,
        lq: &mut LqGrid,
    ) -> Result<StageEval, StageFailure> {
        self.eval_fast_body(dd, g, cs, prev, s, next, lq)
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn eval_fast_body(
        &self,
        dd: &mut StageData<R::Data>,
        g: &GridInfo,
        cs: &ContactSequence,
        prev: Option<&StageSolution>,
        s: &StageSolution,
        next: Option<&StageSolution>,
        lq: &mut LqGrid,
    ) -> Result<StageEval, StageFailure> {
        let nv = self.nv;
        let nx = 2 * nv;
        let nxt = next.map(|n| (&n.q[..], &n.v[..]));
        self.analytic_jacobian(dd, g, cs, s, nxt);
        let l = dd.layout;
        let (nz, ny, nw) = (l.nz, l.ny, l.nw);
        let mu = self.barrier;
        let fail = StageFailure { grid: g.index };
        let mut ev = StageEval::default();

        // Gauss–Newton Hessian and Lagrangian gradient in z. Its entries lie
        // in the GN pattern (see `gn_blocks`): after a GN evaluation with the
        // same layout only those blocks are zeroed and copied to `h_gn`.
        let gn = self.hessian == HessianMode::GaussNewton;
        let key = (l, g.kind);
        let same = gn
            && dd.h_pattern == Some(key)
            && dd.h.rows() == nz
            && dd.h.cols() == nz
            && dd.h_gn.rows() == nz
            && dd.h_gn.cols() == nz;
        let blocks = gn_blocks(nv, ny, nz);
        // The pattern's rows with off-diagonal blocks are done whole (the rest
        // of such a row is zero already: one fill or copy per row, not per block).
        let cf = blocks[1].2;
        let block_rows = (0..nv).chain(cf..nz);
        if same {
            // Only the pattern's columns (0..nv, cf..nz) of these rows: the
            // rest is zero already.
            for i in block_rows.clone() {
                let r = dd.h.row_mut(i);
                r[..nv].fill(0.0);
                r[cf..].fill(0.0);
            }
            let hd = dd.h.as_mut_slice();
            for i in nv..cf {
                hd[i * (nz + 1)] = 0.0;
            }
        } else {
            dd.h.reshape(nz, nz);
        }
        dd.g[..nz].fill(0.0);
        let isa = Isa::detect();
        let rc = l.row_cost();
        self.cost_weights_into(&l, g, &mut dd.fast.cost_w);
        let (cblocks, ncb) = self.cost_blocks(&l, g.kind);
        debug_assert!(cblocks[..ncb].iter().all(|&(k0, n, c0)| {
            (k0..k0 + n).all(|k| {
                let c = self.cost_cols(&l, g.kind, k);
                c == c0.map_or((0, self.nv), |c0| (c0 + k - k0, c0 + k - k0 + 1))
            })
        }));
        for &(k0, n, diag) in &cblocks[..ncb] {
            let Some(c0) = diag else {
                for k in k0..k0 + n {
                    let wk = dd.fast.cost_w[k];
                    if wk == 0.0 {
                        continue;
                    }
                    let rk = dd.r[rc + k];
                    ev.cost += 0.5 * wk * rk * rk;
                    // The q block: the outer product over the span of the
                    // row's nonzeros (contiguous, vectorized). Its zero rows
                    // are skipped and its zero columns add ±0, so the sums
                    // are those over the nonzeros.
                    let row = &dd.jac.row(rc + k)[..nv];
                    // The nonzeros by a bit mask (one compare per 4 entries).
                    let nzm = if nv <= 64 {
                        nonzero_mask(isa, row)
                    } else {
                        row.iter().rposition(|&x| x != 0.0).map_or(0, |_| u64::MAX)
                    };
                    if nzm == 0 {
                        continue;
                    }
                    let (a, b) = if nv <= 64 {
                        (
                            nzm.trailing_zeros() as usize,
                            64 - nzm.leading_zeros() as usize,
                        )
                    } else {
                        let a = row.iter().position(|&x| x != 0.0).unwrap_or(0);
                        (a, row.iter().rposition(|&x| x != 0.0).map_or(a, |j| j) + 1)
                    };
                    let span = &row[a..b];
                    let mut bits = if nv <= 64 { nzm } else { 0 };
                    if nv > 64 {
                        for (i, &x) in (a..b).zip(span) {
                            if x != 0.0 {
                                let ri = wk * x;
                                for (h, y) in dd.h.row_mut(i)[a..b].iter_mut().zip(span) {
                                    *h += ri * y;
                                }
                            }
                        }
                    }
                    // Rows in ascending order, as over the span.
                    while bits != 0 {
                        let i = bits.trailing_zeros() as usize;
                        bits &= bits - 1;
                        let ri = wk * row[i];
                        for (h, y) in dd.h.row_mut(i)[a..b].iter_mut().zip(span) {
                            *h += ri * y;
                        }
                    }
                    let wr = wk * rk;
                    for (y, x) in dd.g[a..b].iter_mut().zip(span) {
                        *y += wr * x;
                    }
                }
                continue;
            };
            // One column per row (v, a, u, f costs): diagonal entries. The
            // rows of weight 0 are skipped (they would add ±0 only).
            if n == 0 {
                continue;
            }
            let (jd, ld) = (dd.jac.as_slice(), dd.jac.cols());
            let (hd, ldh) = (dd.h.as_mut_slice(), nz);
            let (w, r) = (&dd.fast.cost_w[k0..k0 + n], &dd.r[rc + k0..rc + k0 + n]);
            let gc = &mut dd.g[c0..c0 + n];
            let jrows = &jd[(rc + k0) * ld + c0..];
            let hdiag = &mut hd[c0 * ldh + c0..];
            for i in 0..n {
                let wk = w[i];
                if wk == 0.0 {
                    continue;
                }
                let rk = r[i];
                ev.cost += 0.5 * wk * rk * rk;
                let x = jrows[i * (ld + 1)];
                hdiag[i * (ldh + 1)] += wk * x * x;
                gc[i] += wk * rk * x;
            }
        }
        // STO: the stage cost is dt·ℓ, so ∂/∂dt of it and of its gradient is 1/dt of them.
        dd.has_sto = g.sto && matches!(g.kind, StageKind::Intermediate | StageKind::Lift);
        if dd.has_sto {
            for j in 0..nz {
                dd.gdt[j] = dd.g[j] / g.dt;
            }
        }
        if self.hessian == HessianMode::Exact {
            // The multiplier curvature is the generic path's (second differences).
            self.add_multiplier_curvature(dd, &l, g, cs, prev, s, next);
            for j in 0..nz {
                *dd.h.at_mut(j, j) += self.hessian_reg;
            }
        }
        debug_assert!(
            !gn || within_pattern(&dd.h, nz, &blocks),
            "GN Hessian entry outside the pattern"
        );
        if same {
            for i in block_rows {
                let (src, dst) = (dd.h.row(i), dd.h_gn.row_mut(i));
                dst[..nv].copy_from_slice(&src[..nv]);
                dst[cf..].copy_from_slice(&src[cf..]);
            }
            let (hd, hg) = (dd.h.as_slice(), dd.h_gn.as_mut_slice());
            for i in nv..cf {
                hg[i * (nz + 1)] = hd[i * (nz + 1)];
            }
        } else {
            dd.h_gn.copy_from(&dd.h);
        }
        dd.h_pattern = gn.then_some(key);
        axpy_rows_seq(&mut dd.g[..nz], &s.nu_eq[..nw], |k| dd.jac.row(k));
        for k in 0..nw {
            ev.kkt_sq += dd.r[k] * dd.r[k];
            ev.violation += dd.r[k].abs();
        }
        for k in 0..l.ns {
            axpy(&mut dd.g[..nz], s.xi[k], dd.jac.row(l.row_p() + k));
            let p = dd.r[l.row_p() + k];
            ev.kkt_sq += p * p;
            ev.violation += p.abs();
        }
        if l.has_dyn {
            let rd = l.row_dyn();
            let f = &mut dd.fast;
            let block =
                invert_block_diag(&mut dd.tq, BASE_DOFS, &mut f.blk, &mut f.blkw, &mut dd.m3)
                    .map_err(|_| fail)?;
            // Negated (the structural zeros of a block-diagonal inverse keep
            // their sign: nothing reads their sign).
            let nbq = BASE_DOFS.min(nv);
            for i in 0..nv {
                let r = dd.tq.row_mut(i);
                let part = match (block, i < nbq) {
                    (true, true) => &mut r[..nbq],
                    (true, false) => &mut r[i..i + 1],
                    (false, _) => r,
                };
                for x in part {
                    *x = -*x;
                }
            }
            // afull: q rows = tq·jac_dyn_q (only the q and v columns are nonzero), v rows copied.
            dd.afull.reshape_uninit(nx, nz);
            for i in 0..nv {
                // The q rows' w part is zero; after a GN fast evaluation with
                // the same layout (`same`) it is zero already (only this
                // function and the generic path, which clears `h_pattern`,
                // write `afull`).
                if !same {
                    dd.afull.row_mut(i)[nx..].fill(0.0);
                }
                let mut b = 0.0;
                // The known nonzeros of tq's row (no data-dependent branch);
                // the first term written, the others added.
                let nb = BASE_DOFS.min(nv);
                let ks = match (block, i < nb) {
                    (true, true) => 0..nb,
                    (true, false) => i..i + 1,
                    (false, _) => 0..nv,
                };
                if block && i < nb && nb == BASE_DOFS {
                    // The leading block's row: its six terms in one pass, each
                    // entry summed in the same order as term by term.
                    let t: [f64; BASE_DOFS] = std::array::from_fn(|k| dd.tq.at(i, k));
                    let src: [&[f64]; BASE_DOFS] =
                        std::array::from_fn(|k| &dd.jac.row(rd + k)[..nx]);
                    let dst = &mut dd.afull.row_mut(i)[..nx];
                    for (j, x) in dst.iter_mut().enumerate() {
                        let mut a = t[0] * src[0][j];
                        a += t[1] * src[1][j];
                        a += t[2] * src[2][j];
                        a += t[3] * src[3][j];
                        a += t[4] * src[4][j];
                        a += t[5] * src[5][j];
                        *x = a;
                    }
                    for k in 0..BASE_DOFS {
                        b += t[k] * dd.r[rd + k];
                    }
                    dd.defect[i] = b;
                    dd.defect[nv + i] = dd.r[rd + nv + i];
                    copy_v_row(&dd.jac, &mut dd.afull, rd, nv, ny, i, same);
                    continue;
                }
                let mut written = false;
                for k in ks {
                    let t = dd.tq.at(i, k);
                    if block || t != 0.0 {
                        let src = &dd.jac.row(rd + k)[..nx];
                        let dst = &mut dd.afull.row_mut(i)[..nx];
                        if written {
                            for (x, y) in dst.iter_mut().zip(src) {
                                *x += t * y;
                            }
                        } else {
                            for (x, y) in dst.iter_mut().zip(src) {
                                *x = t * y;
                            }
                            written = true;
                        }
                        b += t * dd.r[rd + k];
                    }
                }
                if !written {
                    dd.afull.row_mut(i)[..nx].fill(0.0);
                }
                dd.defect[i] = b;
                dd.defect[nv + i] = dd.r[rd + nv + i];
                copy_v_row(&dd.jac, &mut dd.afull, rd, nv, ny, i, same);
            }
            for k in 0..nx {
                ev.kkt_sq += dd.r[rd + k] * dd.r[rd + k];
                ev.violation += dd.r[rd + k].abs();
            }
            // The rows as written by `analytic_jacobian`: q rows [∂c_q/∂q, dt at v_k],
            // v rows [1 at v_k, dt (1 on an impulse) at a_k]; zeros skipped.
            let ln = &next.expect("successor").lam;
            axpy_rows_seq(&mut dd.g[..nv], &ln[..nv], |k| &dd.jac.row(rd + k)[..nv]);
            {
                // g_v and g_a sliced once (no reload and check per entry).
                let (jd, ld) = (dd.jac.as_slice(), dd.jac.cols());
                let (glo, ghi) = dd.g.split_at_mut(ny);
                let (gv, ga, ln) = (&mut glo[nv..nx], &mut ghi[..nv], &ln[..nx]);
                for k in 0..nv {
                    gv[k] += ln[k] * jd[(rd + k) * ld + nv + k];
                }
                for k in 0..nv {
                    let b = (rd + nv + k) * ld;
                    gv[k] += ln[nv + k] * jd[b + nv + k];
                    ga[k] += ln[nv + k] * jd[b + ny + k];
                }
            }
            debug_assert!((0..nx).all(|k| {
                let row = dd.jac.row(rd + k);
                let (v, a) = (nv + k % nv, ny + k % nv);
                (0..nz).all(|j| row[j] == 0.0 || j == v || (if k < nv { j < nv } else { j == a }))
            }));
        }
        // The equation into this grid: ∂c_prev/∂q = Fn_prev, ∂c_prev/∂v = −I.
        match prev {
            Some(p) => {
                // ∂(q_prev ⊖ q)/∂q.
                dd.fn_prev.reshape_uninit(nv, nv);
                let fnp = dd.fn_prev.as_mut_slice();
                self.robot.d_difference(&s.q, &p.q, false, fnp);
                // g_q += Fnᵀλ_q, the sum over k in order (row by row of Fn).
                let a = &mut dd.fast.tv[..nv];
                a.fill(0.0);
                {
                    let fnp = &dd.fn_prev;
                    axpy_rows_seq(a, &s.lam[..nv], |k| fnp.row(k));
                }
                for j in 0..nv {
                    dd.g[j] += a[j];
                    dd.g[nv + j] -= s.lam[nv + j];
                }
                dd.fn_prev_inv.copy_from(&dd.fn_prev);
                let f = &mut dd.fast;
                invert_block_diag(
                    &mut dd.fn_prev_inv,
                    BASE_DOFS,
                    &mut f.blk,
                    &mut f.blkw,
                    &mut dd.m3,
                )
                .map_err(|_| fail)?;
            }
            None => {
                for j in 0..nx {
                    dd.g[j] -= s.lam[j];
                }
            }
        }
        // Inequalities: condensed barrier terms.
        let ri = l.row_ineq();
        dd.v1[..nz].fill(0.0);
        let mut k = 0;
        while k < l.n_ineq {
            let cols = dd.ineq_cols[k];
            let one_col = |c: [(usize, usize); 2]| c[0].1 == c[0].0 + 1 && c[1].0 == c[1].1;
            if one_col(cols) {
                // Joint limits: one column, a diagonal entry; a run of them
                // at once (the terms of `ineq_terms`, row by row in order).
                let n = l.n_ineq;
                let (sl, du) = (&s.slack[..n], &s.dual[..n]);
                let (res_o, cm_o) = (&mut dd.ineq_res[..n], &mut dd.cmpl[..n]);
                let (rr, cc) = (&dd.r[ri..ri + n], &dd.ineq_cols[..n]);
                let (jd, ld) = (dd.jac.as_slice(), dd.jac.cols());
                let jrows = &jd[ri * ld..];
                let hd = dd.h.as_mut_slice();
                // Sliced once (their lengths in registers, not reloaded per row).
                let (gz, v1z) = (&mut dd.g[..nz], &mut dd.v1[..nz]);
                while k < n && one_col(cc[k]) {
                    let (sl, du) = (sl[k], du[k]);
                    let res = rr[k] + sl;
                    let cm = sl * du - mu;
                    res_o[k] = res;
                    cm_o[k] = cm;
                    ev.kkt_sq += res * res + cm * cm;
                    ev.violation += res.abs();
                    let (wh, wv) = (du / sl, (du * res - cm) / sl);
                    let c = cc[k][0].0;
                    assert!(c < nz);
                    let x = jrows[k * ld + c];
                    gz[c] += du * x;
                    hd[c * (nz + 1)] += wh * x * x;
                    v1z[c] += wv * x;
                    k += 1;
                }
                continue;
            }
            // The rows with these columns (the friction cone of one contact)
            // share one support: summed there, added once.
            let mut end = k + 1;
            while end < l.n_ineq && end - k < GROUP_ROWS && dd.ineq_cols[end] == cols {
                end += 1;
            }
            let grp = &mut dd.fast.group;
            let n = union_nonzeros(&dd.jac, ri + k..ri + end, &cols, &mut grp.cols);
            grp.start(n);
            for k in k..end {
                let r_k = dd.r[ri + k];
                let (wh, du, wv) =
                    ineq_terms(&mut ev, &mut dd.ineq_res, &mut dd.cmpl, r_k, s, mu, k);
                grp.push(dd.jac.row(ri + k), wh, du, wv);
            }
            grp.finish(&mut dd.h, &mut dd.g[..nz], Some(&mut dd.v1[..nz]));
            k = end;
        }
        debug_assert!(
            !gn || within_pattern(&dd.h, nz, &blocks),
            "GN Hessian entry outside the pattern"
        );
        for ((gk, g), v) in dd.g_kkt[..nz]
            .iter_mut()
            .zip(&mut dd.g[..nz])
            .zip(&dd.v1[..nz])
        {
            *gk = *g;
            *g += v;
        }
        ev.kkt_sq += dd.g_kkt[..nz].iter().map(|x| x * x).sum::<f64>();

        // Condense w: wy = −E_w⁻¹ E_y, w0 = −E_w⁻¹ E.
        // Everything else in `lq` is written whole below.
        lq.clear_unwritten(l.nu > 0, l.has_dyn, dd.has_sto);
        if nw > 0 {
            kkt_inverse(&dd.jac, ny, nv, nw - nv, &mut dd.fast, &mut dd.ewinv).map_err(|_| fail)?;
            dd.wy.reshape_uninit(nw, ny);
            // E_u is −I on the actuated rows of the inverse dynamics (and zero
            // elsewhere), so wy_u is a copy of those columns of E_w⁻¹.
            let ex = dd.jac.block(0, 0, nw, nx);
            let ew = dd.ewinv.block(0, 0, nw, nw);
            mul_rows(isa, dd.wy.as_mut_slice(), ny, None, ew, ex, -1.0, false);
            let nu = l.nu;
            debug_assert!((0..nw).all(|k| {
                (0..nu).all(|j| dd.jac.at(k, nx + j) == if k + nu == nv + j { -1.0 } else { 0.0 })
            }));
            for i in 0..nw {
                let (src, dst) = (&dd.ewinv.row(i)[nv - nu..nv], dd.wy.row_mut(i));
                dst[nx..].copy_from_slice(src);
            }
            let w0 = &mut dd.w0[..nw];
            dots(w0, &dd.r[..nw], |i| dd.ewinv.row(i));
            for x in w0 {
                *x = -*x;
            }
        } else {
            dd.wy.reshape(0, ny);
        }
        if nw > 0 && gn {
            self.condense_gn(dd, &l, lq);
        } else {
            self.condense_dense(dd, &l, lq);
        }
        dd.has_cross = false;
        if l.has_dyn && self.hessian == HessianMode::Exact {
            self.cross_curvature(dd, s, next.expect("successor"));
            dd.has_cross = true;
            self.add_cross_term(dd, ny, lq);
        }
        // Switching-constraint rows.
        lq.nc = l.ns;
        for r in 0..l.ns {
            let row = l.row_p() + r;
            let mut b = dd.r[row];
            dd.v1[..ny].copy_from_slice(&dd.jac.row(row)[..ny]);
            for k in 0..nw {
                let pk = dd.jac.at(row, ny + k);
                if pk != 0.0 {
                    b += pk * dd.w0[k];
                    for (x, w) in dd.v1[..ny].iter_mut().zip(dd.wy.row(k)) {
                        *x += pk * w;
                    }
                }
            }
            for j in 0..ny {
                if j < nx {
                    lq.sc.phix[(r, j)] = dd.v1[j];
                } else {
                    lq.sc.phiu[(r, j - nx)] = dd.v1[j];
                }
            }
            lq.sc.res[r] = b;
        }
        if dd.has_sto {
            // Time derivatives as in the generic path (they read tq, wy, w0, gdt).
            self.sto_terms_fast(dd, &l, g, cs, s, next.expect("successor"), ev.cost, lq);
            self.add_cross_sto(dd, lq);
        }
        Ok(ev)
    }

    /// The condensing `Tᵀ H T`, `Tᵀ(g + H t)`, `afull·T` with `T = [I; wy]`,
    /// `t = [0; w0]` through row-major intermediates (any Hessian pattern:
    /// exact mode, terminal grid).
    fn condense_dense(&self, dd: &mut StageData<R::Data>, l: &StageLayout, lq: &mut LqGrid) {
        let (nv, nx) = (self.nv, 2 * self.nv);
        let (nz, ny, nw) = (l.nz, l.ny, l.nw);
        let isa = Isa::detect();
        // m1 = H·T (nz × ny), T = [I; wy]; v2 = g + H·[0; w0].
        dd.m1.reshape_uninit(nz, ny);
        if nw > 0 {
            // Rows of H with a w part: q and w always; v and u only with
            // multiplier curvature (checked: the product skips them otherwise).
            let wy = dd.wy.block(0, 0, nw, ny);
            let vu_free = (nv..ny).all(|i| dd.h.row(i)[ny..nz].iter().all(|&x| x == 0.0));
            let spans: &[(usize, usize)] = if vu_free {
                &[(0, nv), (ny, nz)]
            } else {
                &[(0, nz)]
            };
            if vu_free {
                for i in nv..ny {
                    dd.m1.row_mut(i).copy_from_slice(&dd.h.row(i)[..ny]);
                }
            }
            for &(a, b) in spans {
                let (hy, hw) = (dd.h.block(a, 0, b - a, ny), dd.h.block(a, ny, b - a, nw));
                let c = &mut dd.m1.as_mut_slice()[a * ny..];
                mul_rows(isa, c, ny, Some(hy), hw, wy, 1.0, false);
            }
        } else {
            for i in 0..nz {
                dd.m1.row_mut(i).copy_from_slice(&dd.h.row(i)[..ny]);
            }
        }
        for i in 0..nz {
            let hw = &dd.h.row(i)[ny..nz];
            let mut b = dd.g[i];
            for k in 0..nw {
                b += hw[k] * dd.w0[k];
            }
            dd.v2[i] = b;
        }
        // Hyy = m1_y + wyᵀ m1_w (upper triangle, then mirrored).
        let hyy = &mut dd.fast.hyy;
        hyy.reshape_uninit(ny, ny);
        if nw > 0 {
            let wyt = &mut dd.fast.wyt;
            wyt.reshape_uninit(ny, nw);
            for k in 0..nw {
                let wr = dd.wy.row(k);
                for i in 0..ny {
                    *wyt.at_mut(i, k) = wr[i];
                }
            }
            let (my, mw) = (dd.m1.block(0, 0, ny, ny), dd.m1.block(ny, 0, nw, ny));
            let wt = wyt.block(0, 0, ny, nw);
            mul_rows(isa, hyy.as_mut_slice(), ny, Some(my), wt, mw, 1.0, true);
        } else {
            for i in 0..ny {
                hyy.row_mut(i).copy_from_slice(&dd.m1.row(i)[..ny]);
            }
        }
        for i in 0..ny {
            for j in i + 1..ny {
                let a = hyy.at(i, j);
                *hyy.at_mut(j, i) = a;
            }
        }
        // Symmetric: column j of a block is row j of `hyy` (faer storage is column-major).
        for j in 0..ny {
            let hr = hyy.row(j);
            if j < nx {
                mat_col(&mut lq.qxx, j).copy_from_slice(&hr[..nx]);
            } else {
                mat_col(&mut lq.qxu, j - nx).copy_from_slice(&hr[..nx]);
                mat_col(&mut lq.quu, j - nx).copy_from_slice(&hr[nx..ny]);
            }
        }
        // l_y = v2_y + wyᵀ v2_w (row by row of wy: contiguous).
        let ly = &mut dd.v1[..ny];
        ly.copy_from_slice(&dd.v2[..ny]);
        for k in 0..nw {
            axpy(ly, dd.v2[ny + k], dd.wy.row(k));
        }
        col_major(&mut lq.lx).copy_from_slice(&ly[..nx]);
        if ny > nx {
            col_major(&mut lq.lu).copy_from_slice(&ly[nx..]);
        }
        // Condensed dynamics [A B] = afull·T (afull_w is sparse: dt on the a
        // columns of the v rows), defect += afull_w·w0; transposed into A, B.
        if l.has_dyn {
            let ab = &mut dd.fast.ab;
            ab.reshape_uninit(nx, ny);
            for i in 0..nx {
                let (ar, dst) = (dd.afull.row(i), ab.row_mut(i));
                dst.copy_from_slice(&ar[..ny]);
                let mut b = dd.defect[i];
                for k in 0..nw {
                    let ak = ar[ny + k];
                    if ak != 0.0 {
                        b += ak * dd.w0[k];
                        axpy(dst, ak, dd.wy.row(k));
                    }
                }
                lq.defect[i] = b;
            }
            store_col_major(ab.block(0, 0, nx, nx), lq.a.as_mut());
            if ny > nx {
                store_col_major(ab.block(0, nx, nx, ny - nx), lq.b.as_mut());
            }
        }
    }

    /// Gauss–Newton condensing from the structure of H (`gn_blocks`: the q
    /// block, diagonals, the 3×3 force block of each contact, the q–force
    /// coupling) and of the state equation (its w part is the diagonal of the a
    /// columns in the v rows): Qxx, Qxu, Quu, l, A, B and the defect go straight
    /// into `lq` through the SIMD kernels, without products with zero blocks.
    /// With `T = [I; wy]`: Hyy = H_yy + wyᵀ(H_wy + H_ww wy) + H_yw wy, where
    /// H_yw wy is nonzero in the q rows only (H_qf wy_f).
    #[inline(always)] // into eval_fast's AVX2 build
    fn condense_gn(&self, dd: &mut StageData<R::Data>, l: &StageLayout, lq: &mut LqGrid) {
        let (nv, nx) = (self.nv, 2 * self.nv);
        let (ny, nw) = (l.ny, l.nw);
        let (nu, nf, cf) = (ny - nx, nw - nv, ny + nv);
        let isa = Isa::detect();
        let h = &dd.h;
        debug_assert!(
            (0..nf).all(|c| (0..nf).all(|e| c / 3 == e / 3 || h.at(cf + c, cf + e) == 0.0))
        );
        // wyt = wyᵀ (ny × nw): wy read column-major, as the kernels take it.
        let wyt = &mut dd.fast.wyt;
        wyt.reshape_uninit(ny, nw);
        store_col_major(dd.wy.block(0, 0, nw, ny), wyt.t_mut());
        // The diagonal of H_aa and the 3×3 blocks of H_ff, gathered.
        let haa = &mut dd.fast.tv[..nv];
        for k in 0..nv {
            haa[k] = h.at(ny + k, ny + k);
        }
        let mut hff = [[0.0; 3]; 3 * MAX_CONTACTS];
        for c in 0..nf {
            let b = cf + c - c % 3;
            hff[c].copy_from_slice(&h.row(cf + c)[b..b + 3]);
        }
        // m1 = H_wy + H_ww wy (nw × ny): the a rows scaled, 3×3 force blocks.
        let m1 = &mut dd.m1;
        m1.reshape_uninit(nw, ny);
        for k in 0..nv {
            let (d, src, dst) = (haa[k], &dd.wy.row(k)[..ny], &mut m1.row_mut(k)[..ny]);
            for j in 0..ny {
                dst[j] = d * src[j];
            }
        }
        for c in 0..nf {
            let (b, hc) = (nv + c - c % 3, hff[c]);
            let (w1, w2, w3) = (
                &dd.wy.row(b)[..ny],
                &dd.wy.row(b + 1)[..ny],
                &dd.wy.row(b + 2)[..ny],
            );
            let dst = &mut m1.row_mut(nv + c)[..ny];
            for j in 0..ny {
                dst[j] = hc[0] * w1[j] + hc[1] * w2[j] + hc[2] * w3[j];
            }
            let hq = &h.row(cf + c)[..nv];
            for j in 0..nv {
                dst[j] += hq[j];
            }
        }
        // Hyy = H_yy + m1ᵀ wy + wy_fᵀ H_fq (the last in the q columns only):
        // lower triangles of Qxx, Quu and all of Qxu, then mirrored. H is
        // symmetric, so a row-major block of it read column-major is itself.
        // One register pass over Qxx for both products: wy_fᵀ H_f,x is zero
        // outside the q columns (H_vf = 0 in the GN pattern), which the
        // kernel skips.
        let (m1x, wyx) = (m1.block(0, 0, nw, nx).t(), wyt.block(0, 0, nx, nw).t());
        let main = Seg::all(m1x, wyx);
        let segs = if nf > 0 {
            let (wyf, hfx) = (dd.wy.block(nv, 0, nf, nx).t(), h.block(0, cf, nx, nf).t());
            let q_cols = if nv >= 64 { u64::MAX } else { (1u64 << nv) - 1 };
            [
                main,
                Seg {
                    a: wyf,
                    b: hfx,
                    cols: q_cols,
                },
            ]
        } else {
            [main, main]
        };
        let ns = if nf > 0 { 2 } else { 1 };
        kernels::gemm_ext(
            isa,
            lq.qxx.as_mut(),
            Init::From(h.block(0, 0, nx, nx).t()),
            &segs[..ns],
            Diag::None,
            1.0,
            true,
        );
        mirror_lower(lq.qxx.as_mut());
        if nu > 0 {
            let wyu = wyt.block(nx, 0, nu, nw).t();
            kernels::gemm(
                isa,
                lq.qxu.as_mut(),
                Init::From(h.block(nx, 0, nu, nx).t()),
                m1x,
                wyu,
                1.0,
                false,
            );
            let m1u = m1.block(0, nx, nw, nu).t();
            kernels::gemm(
                isa,
                lq.quu.as_mut(),
                Init::From(h.block(nx, nx, nu, nu).t()),
                m1u,
                wyu,
                1.0,
                true,
            );
            mirror_lower(lq.quu.as_mut());
        }
        // l_y = v2_y + wyᵀ v2_w with v2 = g + H·[0; w0].
        let (g, w0) = (&dd.g, &dd.w0);
        let v2w = &mut dd.v2[..nw];
        for k in 0..nv {
            v2w[k] = g[ny + k] + haa[k] * w0[k];
        }
        for c in 0..nf {
            let (b, hc) = (nv + c - c % 3, &hff[c]);
            v2w[nv + c] = g[cf + c] + (hc[0] * w0[b] + hc[1] * w0[b + 1] + hc[2] * w0[b + 2]);
        }
        let ly = &mut dd.v1[..ny];
        ly.copy_from_slice(&g[..ny]);
        // H_qf w0_f: four rows per pass (`dots` keeps `dot`'s sums).
        let hw = &mut dd.fast.qp[..nv];
        dots(hw, &w0[nv..nw], |j| &h.row(j)[cf..cf + nf]);
        for j in 0..nv {
            ly[j] += hw[j];
        }
        axpy_rows(ly, v2w, |k| dd.wy.row(k));
        col_major(&mut lq.lx).copy_from_slice(&ly[..nx]);
        if nu > 0 {
            col_major(&mut lq.lu).copy_from_slice(&ly[nx..]);
        }
        // [A B] = afull·T: the q rows of afull have no w part; the v rows have
        // d_i = ∂c_v/∂a_i (dt, or 1 for an impulse) only.
        if l.has_dyn {
            let af = &dd.afull;
            debug_assert!((0..nx).all(|i| (0..nw).all(|k| i == nv + k || af.at(i, ny + k) == 0.0)));
            store_col_major(
                af.block(0, 0, nv, nx),
                lq.a.as_mut().submatrix_mut(0, 0, nv, nx),
            );
            if nu > 0 {
                store_col_major(
                    af.block(0, nx, nv, nu),
                    lq.b.as_mut().submatrix_mut(0, 0, nv, nu),
                );
            }
            // v rows: afull_v,y + d_i·wy_a,i (row-major), then transposed.
            // afull_v,y is zero but at (i, nv + i) (`copy_v_row`): the other
            // entries are d_i·wy_a,i alone (the same values; a −0 product
            // stays −0 instead of +0 + −0 = +0).
            debug_assert!((0..nv).all(|i| (0..ny).all(|j| j == nv + i || af.at(nv + i, j) == 0.0)));
            let av = &mut dd.fast.ab;
            av.reshape_uninit(nv, ny);
            let (defect, dfs) = (col_major(&mut lq.defect), &dd.defect[..nx]);
            for i in 0..nv {
                let d = af.at(nv + i, ny + i);
                let (wr, dst) = (&dd.wy.row(i)[..ny], &mut av.row_mut(i)[..ny]);
                for j in 0..ny {
                    dst[j] = d * wr[j];
                }
                dst[nv + i] = af.at(nv + i, nv + i) + d * wr[nv + i];
                defect[i] = dfs[i];
                defect[nv + i] = dfs[nv + i] + d * w0[i];
            }
            store_col_major(
                av.block(0, 0, nv, nx),
                lq.a.as_mut().submatrix_mut(nv, 0, nv, nx),
            );
            if nu > 0 {
                store_col_major(
                    av.block(0, nx, nv, nu),
                    lq.b.as_mut().submatrix_mut(nv, 0, nv, nu),
                );
            }
        }
    }

    /// Exact-Hessian mode: δqᵀ C δq' with δq' = [A B]_q y + b_q (as in [`StageModel::eval`]).
    fn add_cross_term(&self, dd: &mut StageData<R::Data>, ny: usize, lq: &mut LqGrid) {
        let nv = self.nv;
        let nx = 2 * nv;
        dd.m1.reshape(nv, ny);
        for r in 0..nv {
            for c in 0..ny {
                let mut a = 0.0;
                for k in 0..nv {
                    let aq = if c < nx {
                        lq.a[(k, c)]
                    } else {
                        lq.b[(k, c - nx)]
                    };
                    a += dd.cross.at(r, k) * aq;
                }
                *dd.m1.at_mut(r, c) = a;
            }
            let mut b = 0.0;
            for k in 0..nv {
                b += dd.cross.at(r, k) * lq.defect[k];
            }
            lq.lx[r] += b;
        }
        for i in 0..ny {
            for j in 0..ny {
                let mut v = 0.0;
                if i < nv {
                    v += dd.m1.at(i, j);
                }
                if j < nv {
                    v += dd.m1.at(j, i);
                }
                if v == 0.0 {
                    continue;
                }
                if i < nx && j < nx {
                    lq.qxx[(i, j)] += v;
                } else if i < nx {
                    lq.qxu[(i, j - nx)] += v;
                } else if j >= nx {
                    lq.quu[(i - nx, j - nx)] += v;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random SPD n × n matrix whose limbs (after the `nb` base dofs) couple
    /// to the base and to themselves only: M = L·Lᵀ with L triangular in an
    /// order that puts the base last, so that no fill-in couples two limbs.
    fn arrow_spd(nb: usize, limbs: &[usize], seed: u64) -> (usize, Vec<f64>) {
        let n = nb + limbs.iter().sum::<usize>();
        let mut limb_of = vec![usize::MAX; n];
        let mut o = nb;
        for (k, &s) in limbs.iter().enumerate() {
            limb_of[o..o + s].fill(k);
            o += s;
        }
        let order: Vec<usize> = (nb..n).chain(0..nb).collect();
        let mut s = seed;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f64 / (1u64 << 31) as f64) - 0.5
        };
        let mut l = vec![0.0; n * n];
        for (pi, &i) in order.iter().enumerate() {
            for &j in &order[..=pi] {
                let coupled = i < nb || j < nb || limb_of[i] == limb_of[j];
                if coupled {
                    l[i * n + j] = if i == j { 1.0 + rnd().abs() } else { rnd() };
                }
            }
        }
        let mut m = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                m[i * n + j] = (0..n).map(|k| l[i * n + k] * l[j * n + k]).sum();
            }
        }
        (n, m)
    }

    #[test]
    fn tree_mass_inverse_equals_the_dense_inverse() {
        for (limbs, seed) in [(&[3, 3, 3, 3][..], 1), (&[2, 4, 1][..], 2), (&[6][..], 3)] {
            let (n, m) = arrow_spd(BASE_DOFS, limbs, seed);
            let (mut mc, mut inv) = (vec![0.0; n * n], vec![0.0; n * n]);
            let (mut x, mut y) = (vec![[0.0; BASE_DOFS]; n], vec![[0.0; BASE_DOFS]; n]);
            let r = tree_mass_inverse(
                n,
                |i| &m[i * n..(i + 1) * n],
                &mut mc,
                &mut x,
                &mut y,
                &mut inv,
            );
            assert!(
                matches!(r, Some(Ok(()))),
                "limbs {limbs:?}: structured path taken"
            );
            let mut dense = DMat::zeros(n, n);
            dense.as_mut_slice().copy_from_slice(&m);
            invert(&mut dense, &mut DMat::zeros(n, n)).unwrap();
            let scale = dense
                .as_mut_slice()
                .iter()
                .fold(0.0f64, |a, v| a.max(v.abs()));
            let err = (0..n * n).fold(0.0f64, |a, k| a.max((inv[k] - dense.as_slice()[k]).abs()));
            assert!(
                err <= 1e-12 * scale,
                "limbs {limbs:?}: M⁻¹ differs by {err:e} (scale {scale:e})"
            );
        }
    }

    #[test]
    fn tree_mass_inverse_declines_other_structures() {
        // A limb block larger than MAX_LIMB_DOFS, and two limbs coupled into one.
        for (limbs, couple) in [(&[7][..], None), (&[4, 4][..], Some((6, 13)))] {
            let (n, mut m) = arrow_spd(BASE_DOFS, limbs, 5);
            if let Some((i, j)) = couple {
                m[i * n + j] = 0.01;
                m[j * n + i] = 0.01;
            }
            let (mut mc, mut inv) = (vec![0.0; n * n], vec![0.0; n * n]);
            let (mut x, mut y) = (vec![[0.0; BASE_DOFS]; n], vec![[0.0; BASE_DOFS]; n]);
            let r = tree_mass_inverse(
                n,
                |i| &m[i * n..(i + 1) * n],
                &mut mc,
                &mut x,
                &mut y,
                &mut inv,
            );
            assert!(
                r.is_none(),
                "limbs {limbs:?}, coupling {couple:?}: falls back"
            );
        }
    }
}
