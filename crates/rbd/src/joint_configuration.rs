//! Configuration-space (Lie group) operations, Pinocchio's conventions.
//!
//! The free flyer is SE(3) (not R³ × SO(3)): `integrate(q, v) = q · exp6(v)` with `v` a body
//! twist `[lin; ang]`, and `difference(q0, q1) = log6(q0⁻¹ q1)`.

use faer::{MatMut, MatRef};
use rand::Rng;

use crate::model::{JointKind, Model};
use crate::spatial::{Mat3, Mat6, Motion, Quat, SE3, Vec3, exp6, jexp6, jlog6_blocks, log6};

/// Which argument a configuration Jacobian is taken with respect to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArgumentPosition {
    Arg0,
    Arg1,
}

#[inline]
fn ff_se3(q: &[f64]) -> SE3 {
    SE3 {
        rot: Quat::from_slice(&q[3..7]).to_mat3(),
        trans: Vec3::from_slice(&q[0..3]),
    }
}

/// `q ⊕ v`, written into `out` (`out` may not alias `q`).
#[track_caller]
pub fn integrate(model: &Model, q: &[f64], v: &[f64], out: &mut [f64]) {
    assert_eq!(q.len(), model.nq);
    assert_eq!(v.len(), model.nv);
    assert_eq!(out.len(), model.nq);
    for jm in &model.joints[1..] {
        let (iq, iv) = (jm.idx_q, jm.idx_v);
        match jm.kind {
            JointKind::FreeFlyer => {
                let quat = Quat::from_slice(&q[iq + 3..iq + 7]);
                let vm = Motion::from_slice(&v[iv..iv + 6]);
                let e = exp6(&vm);
                let r0 = quat.to_mat3();
                let p = Vec3::from_slice(&q[iq..iq + 3]) + r0 * e.trans;
                let mut q1 = quat.mul(&Quat::exp(vm.ang));
                // Stay in the hemisphere of the input quaternion, as Pinocchio does.
                if q1.dot(&quat) < 0.0 {
                    q1 = q1.scale(-1.0);
                }
                let q1 = q1.normalized();
                out[iq..iq + 3].copy_from_slice(&p.0);
                q1.write(&mut out[iq + 3..iq + 7]);
            }
            JointKind::RevoluteUnbounded(_) => {
                let (c, s) = (q[iq], q[iq + 1]);
                let (sw, cw) = v[iv].sin_cos();
                let (c1, s1) = (c * cw - s * sw, s * cw + c * sw);
                let n = (c1 * c1 + s1 * s1).sqrt();
                out[iq] = c1 / n;
                out[iq + 1] = s1 / n;
            }
            JointKind::Revolute(_) | JointKind::Prismatic(_) => out[iq] = q[iq] + v[iv],
        }
    }
}

/// `q1 ⊖ q0`: the tangent vector `v` with `q0 ⊕ v = q1`.
#[track_caller]
pub fn difference(model: &Model, q0: &[f64], q1: &[f64], out: &mut [f64]) {
    assert_eq!(q0.len(), model.nq);
    assert_eq!(q1.len(), model.nq);
    assert_eq!(out.len(), model.nv);
    for jm in &model.joints[1..] {
        let (iq, iv) = (jm.idx_q, jm.idx_v);
        match jm.kind {
            JointKind::FreeFlyer => {
                let m0 = ff_se3(&q0[iq..]);
                let m1 = ff_se3(&q1[iq..]);
                let mrel = m0.inv_compose(&m1);
                let qa = Quat::from_slice(&q0[iq + 3..iq + 7]);
                let qb = Quat::from_slice(&q1[iq + 3..iq + 7]);
                // Rotation part from the quaternions (more accurate than from the matrix).
                let w = qa.conj().mul(&qb).log();
                let lin = crate::spatial::jlog3_of_vec(-w) * mrel.trans;
                out[iv..iv + 3].copy_from_slice(&lin.0);
                out[iv + 3..iv + 6].copy_from_slice(&w.0);
            }
            JointKind::RevoluteUnbounded(_) => {
                let (c0, s0, c1, s1) = (q0[iq], q0[iq + 1], q1[iq], q1[iq + 1]);
                out[iv] = (c0 * s1 - s0 * c1).atan2(c0 * c1 + s0 * s1);
            }
            JointKind::Revolute(_) | JointKind::Prismatic(_) => out[iv] = q1[iq] - q0[iq],
        }
    }
}

/// `q0 ⊕ u (q1 ⊖ q0)`. `scratch` must have `nv` entries.
#[track_caller]
pub fn interpolate(
    model: &Model,
    q0: &[f64],
    q1: &[f64],
    u: f64,
    scratch: &mut [f64],
    out: &mut [f64],
) {
    difference(model, q0, q1, scratch);
    for x in scratch.iter_mut() {
        *x *= u;
    }
    integrate(model, q0, scratch, out);
}

/// The neutral configuration (identity placement, zero joint positions).
pub fn neutral(model: &Model, out: &mut [f64]) {
    assert_eq!(out.len(), model.nq);
    for jm in &model.joints[1..] {
        let iq = jm.idx_q;
        match jm.kind {
            JointKind::FreeFlyer => {
                out[iq..iq + 7].copy_from_slice(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
            }
            JointKind::RevoluteUnbounded(_) => out[iq..iq + 2].copy_from_slice(&[1.0, 0.0]),
            _ => out[iq] = 0.0,
        }
    }
}

/// Normalizes the quaternions and unit complex numbers of `q` in place.
pub fn normalize(model: &Model, q: &mut [f64]) {
    assert_eq!(q.len(), model.nq);
    for jm in &model.joints[1..] {
        let iq = jm.idx_q;
        let s = match jm.kind {
            JointKind::FreeFlyer => &mut q[iq + 3..iq + 7],
            JointKind::RevoluteUnbounded(_) => &mut q[iq..iq + 2],
            _ => continue,
        };
        let n = s.iter().map(|x| x * x).sum::<f64>().sqrt();
        for x in s.iter_mut() {
            *x /= n;
        }
    }
}

/// Whether every quaternion / unit complex of `q` has unit norm within `tol`.
pub fn is_normalized(model: &Model, q: &[f64], tol: f64) -> bool {
    model.joints[1..].iter().all(|jm| {
        let iq = jm.idx_q;
        let s = match jm.kind {
            JointKind::FreeFlyer => &q[iq + 3..iq + 7],
            JointKind::RevoluteUnbounded(_) => &q[iq..iq + 2],
            _ => return true,
        };
        (s.iter().map(|x| x * x).sum::<f64>().sqrt() - 1.0).abs() <= tol
    })
}

/// A random configuration within the model's position limits. Infinite bounds are replaced by
/// [-1, 1] for translations and [-π, π] for angles; the free-flyer rotation is uniform on SO(3).
pub fn random_configuration<R: Rng + ?Sized>(model: &Model, rng: &mut R, out: &mut [f64]) {
    random_configuration_within(
        model,
        &model.lower_position_limit,
        &model.upper_position_limit,
        rng,
        out,
    )
}

/// Like [`random_configuration`] with explicit bounds (nq entries each).
pub fn random_configuration_within<R: Rng + ?Sized>(
    model: &Model,
    lower: &[f64],
    upper: &[f64],
    rng: &mut R,
    out: &mut [f64],
) {
    assert_eq!(out.len(), model.nq);
    let uniform = |rng: &mut R, lo: f64, hi: f64, inf: f64| {
        let lo = if lo.is_finite() { lo } else { -inf };
        let hi = if hi.is_finite() { hi } else { inf };
        lo + (hi - lo) * rng.random::<f64>()
    };
    let pi = core::f64::consts::PI;
    for jm in &model.joints[1..] {
        let iq = jm.idx_q;
        match jm.kind {
            JointKind::FreeFlyer => {
                for k in 0..3 {
                    out[iq + k] = uniform(rng, lower[iq + k], upper[iq + k], 1.0);
                }
                // Shoemake's uniform unit quaternion.
                let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
                let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
                let t2 = 2.0 * pi * u2;
                let t3 = 2.0 * pi * u3;
                let quat = Quat {
                    x: a * t2.sin(),
                    y: a * t2.cos(),
                    z: b * t3.sin(),
                    w: b * t3.cos(),
                };
                quat.write(&mut out[iq + 3..iq + 7]);
            }
            JointKind::RevoluteUnbounded(_) => {
                let th = uniform(rng, -pi, pi, pi);
                out[iq] = th.cos();
                out[iq + 1] = th.sin();
            }
            JointKind::Revolute(_) => out[iq] = uniform(rng, lower[iq], upper[iq], pi),
            JointKind::Prismatic(_) => out[iq] = uniform(rng, lower[iq], upper[iq], 1.0),
        }
    }
}

/// The 6×6 free-flyer block of `d integrate / d arg` at (q, v).
fn ff_d_integrate(v: &[f64], arg: ArgumentPosition) -> Mat6 {
    let vm = Motion::from_slice(&v[0..6]);
    match arg {
        ArgumentPosition::Arg0 => exp6(&vm).inverse().to_action_matrix(),
        ArgumentPosition::Arg1 => jexp6(&vm),
    }
}

fn write_block(out: &mut MatMut<'_, f64>, i0: usize, b: &Mat6) {
    for r in 0..6 {
        for c in 0..6 {
            out[(i0 + r, i0 + c)] = b.0[r][c];
        }
    }
}

/// Jacobian of `integrate(q, v)` w.r.t. q (`Arg0`, in the tangent space at q) or v (`Arg1`),
/// `nv × nv`, block diagonal (Pinocchio's `dIntegrate`).
#[doc(alias = "dIntegrate")]
#[track_caller]
pub fn d_integrate(
    model: &Model,
    q: &[f64],
    v: &[f64],
    arg: ArgumentPosition,
    mut out: MatMut<'_, f64>,
) {
    assert_eq!((q.len(), v.len()), (model.nq, model.nv));
    assert_eq!((out.nrows(), out.ncols()), (model.nv, model.nv));
    out.fill(0.0);
    for jm in &model.joints[1..] {
        let iv = jm.idx_v;
        match jm.kind {
            JointKind::FreeFlyer => write_block(&mut out, iv, &ff_d_integrate(&v[iv..], arg)),
            _ => out[(iv, iv)] = 1.0,
        }
    }
}

/// Jacobian of `difference(q0, q1)` w.r.t. q0 (`Arg0`) or q1 (`Arg1`) (Pinocchio's `dDifference`).
#[doc(alias = "dDifference")]
#[track_caller]
pub fn d_difference(
    model: &Model,
    q0: &[f64],
    q1: &[f64],
    arg: ArgumentPosition,
    out: MatMut<'_, f64>,
) {
    match arg {
        ArgumentPosition::Arg0 => d_difference_impl(model, q0, q1, Some(out), None::<MatMut<f64>>),
        ArgumentPosition::Arg1 => d_difference_impl(model, q0, q1, None::<MatMut<f64>>, Some(out)),
    }
}

/// [`d_difference`] w.r.t. q0 into `dq0` and w.r.t. q1 into `dq1` (the same values), sharing
/// the free flyer's `Jlog6`.
#[track_caller]
pub fn d_difference_both<'a>(
    model: &Model,
    q0: &[f64],
    q1: &[f64],
    dq0: MatMut<'a, f64>,
    dq1: MatMut<'a, f64>,
) {
    d_difference_impl(model, q0, q1, Some(dq0), Some(dq1));
}

/// [`d_difference_both`] into row-major `nv × nv` slices (either may be `None`): the same
/// values, written without a matrix view (one fill, direct stores).
#[track_caller]
pub fn d_difference_row_major(
    model: &Model,
    q0: &[f64],
    q1: &[f64],
    dq0: Option<&mut [f64]>,
    dq1: Option<&mut [f64]>,
) {
    let n = model.nv;
    let (a, b) = (dq0.map(|s| RowMajor(s, n)), dq1.map(|s| RowMajor(s, n)));
    d_difference_impl(model, q0, q1, a, b);
}

/// [`d_difference_row_major`] with `∂/∂q1` written into rows of a caller's row-major matrix
/// (row i at `rows[i * ld + col..][..nv]`), only its entries that can be nonzero (the free
/// flyer's 6 × 6 block, the diagonal of the other joints): the others must be zero in `rows`
/// already. `dq0`, if given, is a whole row-major `nv × nv` as there. The same values.
#[track_caller]
pub fn d_difference_rows(
    model: &Model,
    q0: &[f64],
    q1: &[f64],
    dq0: Option<&mut [f64]>,
    rows: &mut [f64],
    ld: usize,
    col: usize,
) {
    let n = model.nv;
    assert!(
        col + n <= ld && (n == 0 || rows.len() >= (n - 1) * ld + col + n),
        "rows too small"
    );
    let a = dq0.map(|s| RowMajor(s, n));
    d_difference_impl(model, q0, q1, a, Some(Strided { rows, ld, col }));
}

/// Rows of a caller's matrix that hold zeros off the structure already.
struct Strided<'a> {
    rows: &'a mut [f64],
    ld: usize,
    col: usize,
}

impl SquareOut for Strided<'_> {
    fn zero(&mut self, _n: usize) {}
    fn set(&mut self, r: usize, c: usize, x: f64) {
        self.rows[r * self.ld + self.col + c] = x;
    }
    fn upper_blocks(&mut self, i0: usize, a: &Mat3, b: &Mat3, d: &Mat3) {
        let (ld, c0) = (self.ld, self.col + i0);
        upper_blocks_strided(self.rows, ld, i0 * ld + c0, a, b, d);
    }
}

/// `[[a, b], [0, d]]` into rows of stride `ld` from `at`, row by row (the zeros not written).
#[inline(always)]
fn upper_blocks_strided(rows: &mut [f64], ld: usize, at: usize, a: &Mat3, b: &Mat3, d: &Mat3) {
    for r in 0..3 {
        let top = &mut rows[at + r * ld..at + r * ld + 6];
        top[..3].copy_from_slice(&a.0[r]);
        top[3..].copy_from_slice(&b.0[r]);
        let at_d = at + (r + 3) * ld + 3;
        rows[at_d..at_d + 3].copy_from_slice(&d.0[r]);
    }
}

/// Where [`d_difference_impl`] writes an nv × nv result.
trait SquareOut {
    fn zero(&mut self, n: usize);
    fn set(&mut self, r: usize, c: usize, x: f64);
    /// The 6 × 6 block `[[a, b], [0, d]]` at (i0, i0) after [`Self::zero`]: the lower-left
    /// zeros are not written.
    fn upper_blocks(&mut self, i0: usize, a: &Mat3, b: &Mat3, d: &Mat3) {
        for r in 0..3 {
            for c in 0..3 {
                self.set(i0 + r, i0 + c, a.0[r][c]);
                self.set(i0 + r, i0 + 3 + c, b.0[r][c]);
                self.set(i0 + 3 + r, i0 + 3 + c, d.0[r][c]);
            }
        }
    }
}

impl SquareOut for MatMut<'_, f64> {
    #[track_caller]
    fn zero(&mut self, n: usize) {
        assert_eq!((self.nrows(), self.ncols()), (n, n));
        self.fill(0.0);
    }
    fn set(&mut self, r: usize, c: usize, x: f64) {
        self[(r, c)] = x;
    }
}

/// A row-major square matrix (data, order).
struct RowMajor<'a>(&'a mut [f64], usize);

impl SquareOut for RowMajor<'_> {
    #[track_caller]
    fn zero(&mut self, n: usize) {
        assert_eq!(self.1, n);
        // Row by row: short fills (one long fill is a `rep stos`, slower to start).
        for row in self.0[..n * n].chunks_exact_mut(n) {
            row.fill(0.0);
        }
    }
    fn set(&mut self, r: usize, c: usize, x: f64) {
        self.0[r * self.1 + c] = x;
    }
    fn upper_blocks(&mut self, i0: usize, a: &Mat3, b: &Mat3, d: &Mat3) {
        let n = self.1;
        upper_blocks_strided(self.0, n, i0 * n + i0, a, b, d);
    }
}

#[track_caller]
fn d_difference_impl(
    model: &Model,
    q0: &[f64],
    q1: &[f64],
    mut dq0: Option<impl SquareOut>,
    mut dq1: Option<impl SquareOut>,
) {
    assert_eq!((q0.len(), q1.len()), (model.nq, model.nq));
    if let Some(out) = &mut dq0 {
        out.zero(model.nv);
    }
    if let Some(out) = &mut dq1 {
        out.zero(model.nv);
    }
    for jm in &model.joints[1..] {
        let (iq, iv) = (jm.idx_q, jm.idx_v);
        match jm.kind {
            JointKind::FreeFlyer => {
                let m = ff_se3(&q0[iq..]).inv_compose(&ff_se3(&q1[iq..]));
                // Jlog6(M) = [[ji, tr], [0, ji]]; the outputs' lower-left zeros are not written.
                let (ji, tr) = jlog6_blocks(&m);
                if let Some(out) = &mut dq0 {
                    // −Jlog6(M) Ad(M⁻¹) blockwise, with M = (R, p) and
                    // Ad(M⁻¹) = [[Rᵀ, −Rᵀ[p]], [0, Rᵀ]]: the zero block skipped.
                    let rt = m.rot.transpose();
                    let a = (ji * rt).scale(-1.0);
                    let upper_right = (tr * rt - (ji * rt).mul_skew(m.trans)).scale(-1.0);
                    out.upper_blocks(iv, &a, &upper_right, &a);
                }
                if let Some(out) = &mut dq1 {
                    out.upper_blocks(iv, &ji, &tr, &ji);
                }
            }
            _ => {
                if let Some(out) = &mut dq0 {
                    out.set(iv, iv, -1.0);
                }
                if let Some(out) = &mut dq1 {
                    out.set(iv, iv, 1.0);
                }
            }
        }
    }
}

/// `jout = d_integrate(q, v, arg) · jin` applied block-wise on the rows (Pinocchio's
/// `dIntegrateTransport`): transports tangent vectors (columns of `jin`, nv rows) from the
/// tangent space at `integrate(q, v)` back to the one at q.
#[doc(alias = "dIntegrateTransport")]
#[track_caller]
pub fn d_integrate_transport(
    model: &Model,
    q: &[f64],
    v: &[f64],
    jin: MatRef<'_, f64>,
    mut jout: MatMut<'_, f64>,
    arg: ArgumentPosition,
) {
    assert_eq!((q.len(), v.len()), (model.nq, model.nv));
    assert_eq!(jin.nrows(), model.nv);
    assert_eq!((jout.nrows(), jout.ncols()), (jin.nrows(), jin.ncols()));
    for jm in &model.joints[1..] {
        let iv = jm.idx_v;
        match jm.kind {
            JointKind::FreeFlyer => {
                let b = ff_d_integrate(&v[iv..], arg);
                for c in 0..jin.ncols() {
                    let mut x = [0.0; 6];
                    for (r, xr) in x.iter_mut().enumerate() {
                        *xr = jin[(iv + r, c)];
                    }
                    let y = b.mul_array(&x);
                    for (r, yr) in y.iter().enumerate() {
                        jout[(iv + r, c)] = *yr;
                    }
                }
            }
            _ => {
                for c in 0..jin.ncols() {
                    jout[(iv, c)] = jin[(iv, c)];
                }
            }
        }
    }
}

/// In-place version of [`d_integrate_transport`].
#[doc(alias = "dIntegrateTransport")]
#[track_caller]
pub fn d_integrate_transport_in_place(
    model: &Model,
    q: &[f64],
    v: &[f64],
    mut j: MatMut<'_, f64>,
    arg: ArgumentPosition,
) {
    assert_eq!((q.len(), v.len()), (model.nq, model.nv));
    assert_eq!(j.nrows(), model.nv);
    for jm in &model.joints[1..] {
        if jm.kind != JointKind::FreeFlyer {
            continue;
        }
        let iv = jm.idx_v;
        let b = ff_d_integrate(&v[iv..], arg);
        for c in 0..j.ncols() {
            let mut x = [0.0; 6];
            for (r, xr) in x.iter_mut().enumerate() {
                *xr = j[(iv + r, c)];
            }
            let y = b.mul_array(&x);
            for (r, yr) in y.iter().enumerate() {
                j[(iv + r, c)] = *yr;
            }
        }
    }
}

/// Free-flyer helper: log6 of two SE(3) placements, exposed for tests and teammates.
pub fn se3_difference(m0: &SE3, m1: &SE3) -> Motion {
    log6(&m0.inv_compose(m1))
}
