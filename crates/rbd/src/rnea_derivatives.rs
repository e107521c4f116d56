//! Analytical derivatives of inverse dynamics (Carpentier & Mansard, RSS 2018), derived in the
//! world frame.
//!
//! With world quantities per body i (`Y_i` inertia, `ov_i`, `oa_i` with gravity, momentum
//! `h_i = Y_i ov_i`) the body force is `f_i = Y_i oa_i + ov_i ×* h_i − fext_i` and
//! `τ_c = J_cᵀ F_j` with `F_j` the subtree sum of the joint j carrying dof c. A perturbation of
//! dof d (joint k, parent λ) moves the subtree of k rigidly; the covariant part of `∂F` cancels
//! against `∂J_c` and what remains is, with subtree sums `Y_j`, `B_j`:
//!
//! - `∂τ_c/∂q_d = J_cᵀ (B_j ψ_d + Y_j φ_d)` if d supports c, else
//!   `J_cᵀ (B_k ψ_d + Y_k φ_d + J_d ×* F_k)` when c is above k;
//! - `∂τ_c/∂v_d` likewise with `ψ_d → J_d` in the B term and `φ_d → J̇_d + ψ_d` in the Y term;
//! - `∂τ/∂a = M`.
//!
//! `B_i x = Y_i (x × ov_i) + x ×* h_i + ov_i ×* (Y_i x)` is the body's Coriolis operator; worked
//! out blockwise it acts on the angular part only: `B x = (2 x_ang × h_lin, B₁₁ x_ang)`, so it is
//! stored as `(h_lin, B₁₁)`. ψ, φ and J̇ are those of [`crate::kinematics_derivatives`].
//!
//! External forces given in a joint's frame are attached to the body and need nothing more.
//! Point forces with world-aligned axes are not: they add `(f × Jp_c) · ω_d` to `∂τ_c/∂q_d`
//! (Jp the frame's LOCAL_WORLD_ALIGNED linear Jacobian, ω the angular one).

use faer::MatRef;

use crate::check_sizes;
use crate::data::Data;
use crate::frames::ReferenceFrame;
use crate::kinematics::{Placements, joint_placements};
use crate::kinematics_derivatives::{KinematicsDerivatives, WorldInertia, dot, world_column};
use crate::model::{FrameIndex, JointKind, Model};
use crate::spatial::{Force, Mat3, Motion, Vec3};

/// Coriolis operator of a body or subtree, `B x = (2 x_ang × hl, b11 x_ang)`.
#[derive(Clone, Copy, Debug, Default)]
struct Coriolis {
    hl: Vec3,
    b11: Mat3,
}

impl Coriolis {
    /// For a body with world inertia `y` moving with world velocity `ov`.
    #[inline(always)]
    fn new(y: &WorldInertia, ov: &Motion, h: &Force) -> Coriolis {
        let (vl, va) = (ov.lin, ov.ang);
        // b11 = −([vl][mc] + [mc][vl]) + [va] I_o − I_o [va] − [h_ang]
        //     = −(mc vlᵀ + vl mcᵀ) + 2 (vl·mc) 1 + [va] I_o − I_o [va] − [h_ang].
        let mc = y.mc;
        let s = 2.0 * vl.dot(mc);
        // [va] I_o − I_o [va] without the zero terms of the skew products (the same sums).
        let comm = Mat3::skew_mul(va, &y.io) - y.io.mul_skew(va);
        let hs = h.ang.skew();
        let mut b = comm - hs;
        for r in 0..3 {
            for c in 0..3 {
                b.0[r][c] -= mc.0[r] * vl.0[c] + vl.0[r] * mc.0[c];
            }
            b.0[r][r] += s;
        }
        Coriolis { hl: h.lin, b11: b }
    }
    #[inline(always)]
    fn mul(&self, x: &Motion) -> Force {
        Force {
            lin: x.ang.cross(self.hl) * 2.0,
            ang: self.b11 * x.ang,
        }
    }
    /// `Bᵀ y`, read as a force to be paired with motions.
    #[inline(always)]
    fn tr_mul(&self, y: &Motion) -> Force {
        Force {
            lin: Vec3::ZERO,
            ang: self.hl.cross(y.lin) * 2.0 + self.b11.tr_mul_vec(y.ang),
        }
    }
    #[inline(always)]
    fn add_assign(&mut self, o: &Coriolis) {
        self.hl += o.hl;
        self.b11 += o.b11;
    }
}

/// A dof's `[ψ; φ]` and `[J; J̇ + ψ]` as 12-vectors (`[lin; ang]` each).
#[derive(Clone, Copy, Debug, Default)]
struct PackedColumns {
    psi_phi: [f64; 12],
    j_djpsi: [f64; 12],
}

#[inline(always)]
fn pack(a: &Motion, b: &Motion) -> [f64; 12] {
    let (al, aa, bl, ba) = (a.lin.0, a.ang.0, b.lin.0, b.ang.0);
    [
        al[0], al[1], al[2], aa[0], aa[1], aa[2], bl[0], bl[1], bl[2], ba[0], ba[1], ba[2],
    ]
}

/// The motion `[lin; ang]` of 6 packed entries.
#[inline(always)]
fn unpack(a: &[f64]) -> Motion {
    Motion::new(Vec3([a[0], a[1], a[2]]), Vec3([a[3], a[4], a[5]]))
}

#[inline(always)]
fn pack_forces(a: &Force, b: &Force) -> [f64; 12] {
    pack(&Motion::new(a.lin, a.ang), &Motion::new(b.lin, b.ang))
}

/// Dot product of 12-vectors in two-lane partial sums (vectorizes).
#[inline(always)]
fn dot12(a: &[f64; 12], b: &[f64; 12]) -> f64 {
    let mut s = [0.0; 4];
    for k in 0..3 {
        for l in 0..4 {
            s[l] += a[4 * k + l] * b[4 * k + l];
        }
    }
    (s[0] + s[2]) + (s[1] + s[3])
}

#[inline(always)]
fn dot6(a: &[f64], b: &[f64]) -> f64 {
    let (a, b) = (&a[..6], &b[..6]);
    (a[0] * b[0] + a[2] * b[2] + a[4] * b[4]) + (a[1] * b[1] + a[3] * b[3] + a[5] * b[5])
}

/// A free flyer at the root (joint 1, dofs 0..6, parent the universe): its world columns are
/// `J_k = (r_k, 0)` (linear) and `(p × r_k, r_k)` (angular) with `r_k = R e_k`, and with the
/// parent at rest `ψ_k = 0`, `φ_k = a₀ × J_k`, `J̇_k + ψ_k = ov × J_k` (`a₀` the root
/// acceleration, `ov` the flyer's velocity). By `(m × J)·f = −J·(m ×* f)` every product of the
/// backward pass with these columns is `J_k · g` for one force g per row, six dots from two
/// rotations ([`Self::dots`]) instead of six dot products per quantity.
#[derive(Clone, Copy, Debug)]
struct RootFreeFlyer {
    rot: Mat3,
    trans: Vec3,
}

impl RootFreeFlyer {
    /// `[J_k · g]_{k < 6}`: `Rᵀ g_lin` and `Rᵀ (g_ang + g_lin × p)`.
    #[inline(always)]
    fn dots(&self, g: &Force) -> [f64; 6] {
        let l = self.rot.tr_mul_vec(g.lin).0;
        let a = self.rot.tr_mul_vec(g.ang + g.lin.cross(self.trans)).0;
        [l[0], l[1], l[2], a[0], a[1], a[2]]
    }
}

/// Where a sweep writes `∂τ/∂q`, `∂τ/∂v` and `M` into a caller's row-major matrix (row stride
/// `ld`): row c of `∂τ/∂q` at `buf[c * ld + dq..][..nv]`, of `∂τ/∂v` at `dv`, of `M` at `m`.
/// Only the entries of dof pairs on one chain are written: the others are zero for every
/// argument and must be zero in `buf` already (e.g. left from an earlier sweep).
#[derive(Debug)]
pub struct DerivativeRows<'a> {
    pub buf: &'a mut [f64],
    pub ld: usize,
    pub dq: usize,
    pub dv: usize,
    pub m: usize,
}

/// The destination of the backward pass's derivative entries.
trait Sink {
    fn dq(&mut self, c: usize, d: usize, x: f64);
    fn dv(&mut self, c: usize, d: usize, x: f64);
    fn add_dq(&mut self, c: usize, d: usize, x: f64);
    /// `M[c][d] = M[d][c] = x`.
    fn m(&mut self, c: usize, d: usize, x: f64);
    /// Row c, columns 0..6 of `∂τ/∂q` and `∂τ/∂v`.
    fn dq_dv6(&mut self, c: usize, dq: &[f64; 6], dv: &[f64; 6]);
    /// `M[c][k] = M[k][c] = x[k]` for k < 6 (as [`Self::m`] six times).
    fn m6(&mut self, c: usize, x: &[f64; 6]);
}

/// The workspace's own `nv × nv` matrices.
struct Own<'a> {
    nv: usize,
    dq: &'a mut [f64],
    dv: &'a mut [f64],
    m: &'a mut [f64],
}

impl Sink for Own<'_> {
    #[inline(always)]
    fn dq(&mut self, c: usize, d: usize, x: f64) {
        self.dq[c * self.nv + d] = x;
    }
    #[inline(always)]
    fn dv(&mut self, c: usize, d: usize, x: f64) {
        self.dv[c * self.nv + d] = x;
    }
    #[inline(always)]
    fn add_dq(&mut self, c: usize, d: usize, x: f64) {
        self.dq[c * self.nv + d] += x;
    }
    #[inline(always)]
    fn m(&mut self, c: usize, d: usize, x: f64) {
        self.m[d * self.nv + c] = x;
        self.m[c * self.nv + d] = x;
    }
    #[inline(always)]
    fn dq_dv6(&mut self, c: usize, dq: &[f64; 6], dv: &[f64; 6]) {
        let at = c * self.nv;
        self.dq[at..at + 6].copy_from_slice(dq);
        self.dv[at..at + 6].copy_from_slice(dv);
    }
    #[inline(always)]
    fn m6(&mut self, c: usize, x: &[f64; 6]) {
        let nv = self.nv;
        for k in 0..6 {
            self.m[k * nv + c] = x[k];
        }
        self.m[c * nv..c * nv + 6].copy_from_slice(x);
    }
}

impl Sink for DerivativeRows<'_> {
    #[inline(always)]
    fn dq(&mut self, c: usize, d: usize, x: f64) {
        self.buf[c * self.ld + self.dq + d] = x;
    }
    #[inline(always)]
    fn dv(&mut self, c: usize, d: usize, x: f64) {
        self.buf[c * self.ld + self.dv + d] = x;
    }
    #[inline(always)]
    fn add_dq(&mut self, c: usize, d: usize, x: f64) {
        self.buf[c * self.ld + self.dq + d] += x;
    }
    #[inline(always)]
    fn m(&mut self, c: usize, d: usize, x: f64) {
        self.buf[d * self.ld + self.m + c] = x;
        self.buf[c * self.ld + self.m + d] = x;
    }
    #[inline(always)]
    fn dq_dv6(&mut self, c: usize, dq: &[f64; 6], dv: &[f64; 6]) {
        let at = c * self.ld;
        self.buf[at + self.dq..at + self.dq + 6].copy_from_slice(dq);
        self.buf[at + self.dv..at + self.dv + 6].copy_from_slice(dv);
    }
    #[inline(always)]
    fn m6(&mut self, c: usize, x: &[f64; 6]) {
        let (ld, m) = (self.ld, self.m);
        for k in 0..6 {
            self.buf[k * ld + m + c] = x[k];
        }
        self.buf[c * ld + m..c * ld + m + 6].copy_from_slice(x);
    }
}

/// Workspace and outputs of [`RneaDerivatives::compute`]. Matrices are `nv × nv`, stored
/// row-major; read them with [`RneaDerivatives::dtau_dq`] etc.
#[derive(Clone, Debug)]
pub struct RneaDerivatives {
    nv: usize,
    /// `τ = RNEA(q, v, a, fext)` computed on the way (equals [`crate::rnea`]).
    pub tau: Vec<f64>,
    dq: Vec<f64>,
    dv: Vec<f64>,
    m: Vec<f64>,
    // Per joint, world frame.
    ov: Vec<Motion>,
    oa: Vec<Motion>,
    oy: Vec<WorldInertia>,
    ob: Vec<Coriolis>,
    of: Vec<Force>,
    // Per dof, world frame.
    j: Vec<Motion>,
    psi: Vec<Motion>,
    /// ψ, φ, J, J̇ + ψ per dof as the backward pass reads them.
    packed: Vec<PackedColumns>,
    // Scratch for the point-force correction.
    jp: Vec<Vec3>,
    chain: Vec<usize>,
    /// The dof tree (`Model::parent_dof`) whose zero entries `dq, dv, m` hold.
    zero_pattern_of: Vec<usize>,
}

/// How external forces are given to [`RneaDerivatives`].
#[derive(Clone, Copy, Debug)]
pub enum ExternalForces<'a> {
    None,
    /// One spatial force per joint (index 0 unused), in the joint's local frame (Pinocchio's `fext`).
    Joint(&'a [Force]),
    /// 3D forces at frame origins, in `Local` or `LocalWorldAligned` axes.
    Frames {
        frames: &'a [FrameIndex],
        forces: &'a [Vec3],
        rf: ReferenceFrame,
    },
}

impl RneaDerivatives {
    pub fn new(model: &Model) -> Self {
        let (nj, nv) = (model.njoints, model.nv);
        RneaDerivatives {
            nv,
            tau: vec![0.0; nv],
            dq: vec![0.0; nv * nv],
            dv: vec![0.0; nv * nv],
            m: vec![0.0; nv * nv],
            ov: vec![Motion::ZERO; nj],
            oa: vec![Motion::ZERO; nj],
            oy: vec![WorldInertia::ZERO; nj],
            ob: vec![Coriolis::default(); nj],
            of: vec![Force::ZERO; nj],
            j: vec![Motion::ZERO; nv],
            psi: vec![Motion::ZERO; nv],
            packed: vec![PackedColumns::default(); nv],
            jp: vec![Vec3::ZERO; nv],
            chain: Vec::with_capacity(nv),
            zero_pattern_of: Vec::with_capacity(nv),
        }
    }

    /// `∂τ/∂q` (tangent perturbation `q ⊕ δ`).
    pub fn dtau_dq(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice(&self.dq, self.nv, self.nv)
    }
    /// `∂τ/∂v`.
    pub fn dtau_dv(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice(&self.dv, self.nv, self.nv)
    }
    /// `∂τ/∂a = M(q)`, full symmetric (both halves are written, so the storage is row-major
    /// as well as column-major).
    pub fn dtau_da(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice(&self.m, self.nv, self.nv)
    }
    pub(crate) fn m_slice(&self) -> &[f64] {
        &self.m
    }
    /// Row-major `∂τ/∂q`, `∂τ/∂v`.
    pub(crate) fn dq_dv_slices(&self) -> (&[f64], &[f64]) {
        (&self.dq, &self.dv)
    }

    /// Derivatives of `τ = RNEA(q, v, a)` (Pinocchio's `computeRNEADerivatives`). Also fills
    /// `data.limi, omi`.
    #[doc(alias = "computeRNEADerivatives")]
    #[track_caller]
    pub fn compute(&mut self, model: &Model, data: &mut Data, q: &[f64], v: &[f64], a: &[f64]) {
        self.compute_with(model, data, q, v, a, ExternalForces::None, true);
    }

    /// Derivatives of RNEA with external forces; `gravity = false` drops the gravity field
    /// (impulse dynamics).
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    pub fn compute_with(
        &mut self,
        model: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        fext: ExternalForces<'_>,
        gravity: bool,
    ) {
        self.compute_impl::<true>(
            model,
            data,
            q,
            v,
            a,
            fext,
            gravity,
            None,
            Placements::Compute,
            None,
        );
    }

    /// `τ = RNEA(q, v, a, fext)` alone into [`Self::tau`], with the sweep's world-frame
    /// arithmetic: bit for bit the `tau` that [`Self::compute_with_kinematics`] leaves at the same
    /// arguments (so a caller may keep either). Leaves the derivatives of the last sweep in place
    /// (not its per-joint workspace); fills `data.limi, omi` unless `placements` says
    /// [`Placements::InData`].
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    pub fn compute_tau(
        &mut self,
        model: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        fext: ExternalForces<'_>,
        gravity: bool,
        placements: Placements,
    ) {
        self.compute_impl::<false>(model, data, q, v, a, fext, gravity, None, placements, None);
    }

    /// [`Self::compute_with`] that also fills `kd` with the kinematics derivatives at the same
    /// (q, v, a) (equal to [`crate::compute_forward_kinematics_derivatives`], which is one more
    /// forward pass) from the same sweep. `placements` says whether `data.limi, omi` already
    /// hold the placements at `q` (then they are read, not recomputed: the same values).
    /// Unlike `compute_forward_kinematics_derivatives` it leaves `data.v, a` untouched.
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    pub fn compute_with_kinematics(
        &mut self,
        model: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        fext: ExternalForces<'_>,
        gravity: bool,
        kd: Option<&mut KinematicsDerivatives>,
        placements: Placements,
    ) {
        if let Some(kd) = &kd {
            assert_eq!(
                kd.j.len(),
                model.nv,
                "KinematicsDerivatives built for another model"
            );
        }
        self.compute_impl::<true>(model, data, q, v, a, fext, gravity, kd, placements, None);
    }

    /// [`Self::compute_with_kinematics`] with `∂τ/∂q`, `∂τ/∂v` and `M` written into `rows` (a
    /// caller's matrix, see [`DerivativeRows`]) instead of the workspace's matrices, which keep
    /// the values of the last sweep without `rows` ([`Self::dtau_dq`] etc. do not see this one).
    /// The same values, bit for bit.
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    pub fn compute_with_kinematics_into(
        &mut self,
        model: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        fext: ExternalForces<'_>,
        gravity: bool,
        kd: Option<&mut KinematicsDerivatives>,
        placements: Placements,
        rows: DerivativeRows<'_>,
    ) {
        if let Some(kd) = &kd {
            assert_eq!(
                kd.j.len(),
                model.nv,
                "KinematicsDerivatives built for another model"
            );
        }
        let nv = model.nv;
        assert!(
            rows.ld >= nv
                && rows.dq.max(rows.dv).max(rows.m) + nv <= rows.ld
                && rows.buf.len() >= (nv - 1) * rows.ld + rows.dq.max(rows.dv).max(rows.m) + nv,
            "DerivativeRows too small"
        );
        self.compute_impl::<true>(
            model,
            data,
            q,
            v,
            a,
            fext,
            gravity,
            kd,
            placements,
            Some(rows),
        );
    }

    /// The sweep, compiled for AVX2 where the CPU has it (wider vectors for the 3- and
    /// 6-vector arithmetic; no FMA contraction, so the same bits as the portable build).
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    fn compute_impl<const DERIVATIVES: bool>(
        &mut self,
        model: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        fext: ExternalForces<'_>,
        gravity: bool,
        kd: Option<&mut KinematicsDerivatives>,
        placements: Placements,
        rows: Option<DerivativeRows<'_>>,
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked above).
            return unsafe {
                self.compute_avx2::<DERIVATIVES>(
                    model, data, q, v, a, fext, gravity, kd, placements, rows,
                )
            };
        }
        self.compute_body::<DERIVATIVES>(model, data, q, v, a, fext, gravity, kd, placements, rows);
    }

    /// [`Self::compute_body`] compiled for AVX2.
    ///
    /// # Safety
    /// The CPU supports AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn compute_avx2<const DERIVATIVES: bool>(
        &mut self,
        model: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        fext: ExternalForces<'_>,
        gravity: bool,
        kd: Option<&mut KinematicsDerivatives>,
        placements: Placements,
        rows: Option<DerivativeRows<'_>>,
    ) {
        self.compute_body::<DERIVATIVES>(model, data, q, v, a, fext, gravity, kd, placements, rows);
    }

    #[inline(always)]
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    fn compute_body<const DERIVATIVES: bool>(
        &mut self,
        model: &Model,
        data: &mut Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        fext: ExternalForces<'_>,
        gravity: bool,
        mut kd: Option<&mut KinematicsDerivatives>,
        placements: Placements,
        rows: Option<DerivativeRows<'_>>,
    ) {
        check_sizes!(model, data, q => model.nq, v => model.nv, a => model.nv);
        assert_eq!(self.nv, model.nv, "RneaDerivatives built for another model");
        let nv = self.nv;

        // A free flyer at the root: the backward pass has its columns in closed form.
        let root_ff_joint = model.njoints > 1
            && model.parents[1] == 0
            && matches!(model.joints[1].kind, JointKind::FreeFlyer);
        // Forward pass: world kinematics, body forces, Coriolis operators.
        self.ov[0] = Motion::ZERO;
        self.oa[0] = if gravity {
            -model.gravity
        } else {
            Motion::ZERO
        };
        if let Some(kd) = kd.as_deref_mut() {
            kd.ov[0] = Motion::ZERO;
            kd.oa[0] = Motion::ZERO;
        }
        for i in 1..model.njoints {
            let jm = &model.joints[i];
            let p = model.parents[i];
            let (_, omi) = joint_placements(model, data, q, i, placements);
            let (ovp, oap) = (self.ov[p], self.oa[p]);
            let iv = jm.idx_v;
            let mut ov = ovp;
            let mut oa = oap;
            // kd's accelerations: the same sums without gravity, in the same loops (and its
            // ψ, J̇, ov × ψ shared with the sweep's).
            let oakp = match kd.as_deref() {
                Some(kd) => kd.oa[p],
                None => Motion::ZERO,
            };
            let mut oak = oakp;
            for k in 0..jm.nv() {
                let jc = world_column(jm, &omi, k);
                self.j[iv + k] = jc;
                ov += jc.scale(v[iv + k]);
                oa += jc.scale(a[iv + k]);
                if kd.is_some() {
                    oak += jc.scale(a[iv + k]);
                }
            }
            for k in 0..jm.nv() {
                let d = iv + k;
                let jc = self.j[d];
                let dj = ov.cross(&jc);
                // Off the universe (at rest) ψ = 0 and φ = oa₀ × J (kd's φ = 0: no gravity).
                let (psi, pp) = if p == 0 || !(DERIVATIVES || kd.is_some()) {
                    (Motion::ZERO, Motion::ZERO)
                } else {
                    let psi = ovp.cross(&jc);
                    (psi, ovp.cross(&psi))
                };
                if DERIVATIVES {
                    self.psi[d] = psi;
                    // Packed for the backward pass as it reads them; a root flyer's are not
                    // read (its columns are in closed form).
                    if !(root_ff_joint && i == 1) {
                        let phi = if p == 0 {
                            oap.cross(&jc)
                        } else {
                            pp + oap.cross(&jc)
                        };
                        self.packed[d] = PackedColumns {
                            psi_phi: pack(&psi, &phi),
                            j_djpsi: pack(&jc, &(dj + psi)),
                        };
                    }
                }
                oa += dj.scale(v[d]);
                if let Some(kd) = kd.as_deref_mut() {
                    kd.j[d] = jc;
                    kd.dvdq[d] = psi;
                    kd.dadq[d] = if p == 0 {
                        Motion::ZERO
                    } else {
                        pp + oakp.cross(&jc)
                    };
                    kd.dj[d] = dj;
                    oak += dj.scale(v[d]);
                }
            }
            if let Some(kd) = kd.as_deref_mut() {
                kd.ov[i] = ov;
                kd.oa[i] = oak;
            }
            let y = WorldInertia::from_local(&model.inertias[i], &omi);
            let h = y.mul_motion(&ov);
            self.of[i] = y.mul_motion(&oa) + ov.cross_force(&h);
            if DERIVATIVES {
                self.ob[i] = Coriolis::new(&y, &ov, &h);
            }
            self.oy[i] = y;
            self.ov[i] = ov;
            self.oa[i] = oa;
        }
        match fext {
            ExternalForces::None => {}
            ExternalForces::Joint(f) => {
                assert_eq!(f.len(), model.njoints, "one external force per joint");
                for i in 1..model.njoints {
                    let fw = data.omi[i].act_force(&f[i]);
                    self.of[i] -= fw;
                }
            }
            ExternalForces::Frames { frames, forces, rf } => {
                assert_eq!(frames.len(), forces.len(), "one force per frame");
                for (&fid, &f) in frames.iter().zip(forces) {
                    let fr = &model.frames[fid];
                    let omf = data.omi[fr.parent_joint].compose(&fr.placement);
                    let fl = match rf {
                        ReferenceFrame::Local => omf.rot * f,
                        ReferenceFrame::LocalWorldAligned => f,
                        ReferenceFrame::World => {
                            panic!("point forces must be given in Local or LocalWorldAligned")
                        }
                    };
                    self.of[fr.parent_joint] -= Force::new(fl, omf.trans.cross(fl));
                }
            }
        }

        if !DERIVATIVES {
            // The same subtree sums and products as the backward pass below.
            for i in (1..model.njoints).rev() {
                let jm = &model.joints[i];
                let f = self.of[i];
                for c in jm.idx_v..jm.idx_v + jm.nv() {
                    self.tau[c] = dot(&self.j[c], &f);
                }
                let p = model.parents[i];
                if p > 0 {
                    self.of[p] += f;
                }
            }
            return;
        }

        match rows {
            Some(mut r) => self.backward(model, data, fext, &mut r),
            None => {
                // Every entry of a dof pair on one chain is written by the backward pass; the
                // others stay zero for the tree the matrices were last filled for.
                if self.zero_pattern_of != model.parent_dof {
                    self.dq.fill(0.0);
                    self.dv.fill(0.0);
                    self.m.fill(0.0);
                    self.zero_pattern_of.clone_from(&model.parent_dof);
                }
                // Taken out for the pass and put back (no allocation).
                let (mut dq, mut dv, mut m) = (
                    std::mem::take(&mut self.dq),
                    std::mem::take(&mut self.dv),
                    std::mem::take(&mut self.m),
                );
                let mut own = Own {
                    nv,
                    dq: &mut dq,
                    dv: &mut dv,
                    m: &mut m,
                };
                self.backward(model, data, fext, &mut own);
                (self.dq, self.dv, self.m) = (dq, dv, m);
            }
        }
    }

    /// The backward pass of the sweep (after the forward pass and the external forces), its
    /// derivative entries into `out`.
    #[inline(always)]
    fn backward<S: Sink>(
        &mut self,
        model: &Model,
        data: &Data,
        fext: ExternalForces<'_>,
        out: &mut S,
    ) {
        let nv = self.nv;
        // Backward pass. The pairs (c, d) of the inner loop read the per-dof columns packed
        // into 12-vectors, so each product is one short dot.
        let root_ff = (model.njoints > 1
            && model.parents[1] == 0
            && matches!(model.joints[1].kind, JointKind::FreeFlyer))
        .then(|| RootFreeFlyer {
            rot: data.omi[1].rot,
            trans: data.omi[1].trans,
        });
        // Dofs below `ff_end` are the root flyer's (closed form, not packed), the others generic.
        let ff_end = if root_ff.is_some() { 6 } else { 0 };
        let (a0, ov_ff) = (self.oa[0], self.ov[1.min(model.njoints - 1)]);
        let a0_linear = a0.ang == Vec3::ZERO;
        let pk = &self.packed[..nv];
        for i in (1..model.njoints).rev() {
            let jm = &model.joints[i];
            let iv = jm.idx_v;
            let (y, b, f) = (self.oy[i], self.ob[i], self.of[i]);
            for k in 0..jm.nv() {
                let c = iv + k;
                let jc = self.j[c];
                self.tau[c] = dot(&jc, &f);
                let u = b.tr_mul(&jc);
                let w = y.mul_motion(&jc);
                // [u; w]: dq = ψ·u + φ·w, dv = J·u + (J̇ + ψ)·w, M = J·w.
                let uw = pack_forces(&u, &w);
                // d runs over the dofs supporting c (own joint included).
                let mut d = iv + jm.nv() - 1;
                loop {
                    if let (Some(ff), true) = (&root_ff, d < ff_end) {
                        // The chain ends with all six flyer dofs: φ_k·w = −J_k·(a₀ ×* w),
                        // J_k·u + (J̇_k + ψ_k)·w = J_k·(u − ov ×* w), M = J_k·w.
                        // With the root acceleration linear (gravity), −a₀ ×* w = (0, −a₀ × w_lin):
                        // its dots are (0, Rᵀ(−a₀ × w_lin)) (the same values up to signs of
                        // zeros).
                        let dq = if a0_linear {
                            let r = ff.rot.tr_mul_vec((-a0.lin).cross(w.lin)).0;
                            [0.0, 0.0, 0.0, r[0], r[1], r[2]]
                        } else {
                            ff.dots(&(-a0).cross_force(&w))
                        };
                        out.dq_dv6(c, &dq, &ff.dots(&(u - ov_ff.cross_force(&w))));
                        out.m6(c, &ff.dots(&w));
                        break;
                    }
                    let col = &pk[d];
                    out.dq(c, d, dot12(&col.psi_phi, &uw));
                    out.dv(c, d, dot12(&col.j_djpsi, &uw));
                    out.m(c, d, dot6(&col.j_djpsi[..6], &uw[6..]));
                    d = model.parent_dof[d];
                    if d == usize::MAX {
                        break;
                    }
                }
            }
            // Columns of own dofs d, rows of the dofs strictly above.
            let first_above = model.parent_dof[iv];
            if first_above != usize::MAX {
                for k in 0..jm.nv() {
                    let d = iv + k;
                    let (phi, djpsi) = (unpack(&pk[d].psi_phi[6..]), unpack(&pk[d].j_djpsi[6..]));
                    let gq = b.mul(&self.psi[d]) + y.mul_motion(&phi) + self.j[d].cross_force(&f);
                    let gv = y.mul_motion(&djpsi) + b.mul(&self.j[d]);
                    if let Some(ff) = &root_ff {
                        let (rq, rv) = (ff.dots(&gq), ff.dots(&gv));
                        for k in 0..6 {
                            out.dq(k, d, rq[k]);
                            out.dv(k, d, rv[k]);
                        }
                    }
                    let (gq, gv) = (gq.to_array(), gv.to_array());
                    let mut c = first_above;
                    loop {
                        if c < ff_end {
                            break;
                        }
                        let jc = &pk[c].j_djpsi[..6];
                        out.dq(c, d, dot6(jc, &gq));
                        out.dv(c, d, dot6(jc, &gv));
                        c = model.parent_dof[c];
                        if c == usize::MAX {
                            break;
                        }
                    }
                }
            }
            let p = model.parents[i];
            if p > 0 {
                self.oy[p].add_assign(&y);
                self.ob[p].add_assign(&b);
                self.of[p] += f;
            }
        }

        // World-aligned point forces are not attached to the body: (f × Jp_c) · ω_d.
        if let ExternalForces::Frames {
            frames,
            forces,
            rf: ReferenceFrame::LocalWorldAligned,
        } = fext
        {
            for (&fid, &f) in frames.iter().zip(forces) {
                let fr = &model.frames[fid];
                let pf = data.omi[fr.parent_joint].act_point(fr.placement.trans);
                let jmf = &model.joints[fr.parent_joint];
                self.chain.clear();
                let mut d = jmf.idx_v + jmf.nv() - 1;
                loop {
                    self.chain.push(d);
                    let jc = self.j[d];
                    self.jp[d] = f.cross(jc.lin + jc.ang.cross(pf));
                    d = model.parent_dof[d];
                    if d == usize::MAX {
                        break;
                    }
                }
                for &c in &self.chain {
                    for &d in &self.chain {
                        out.add_dq(c, d, self.jp[c].dot(self.j[d].ang));
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::urdf::RootJoint;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// The AVX2 build of the sweep gives the portable build's bits (no FMA contraction).
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn avx2_sweep_equals_the_portable_sweep_bit_for_bit() {
        if !std::is_x86_feature_detected!("avx2") {
            return;
        }
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");
        let model = Model::from_urdf_file(path, RootJoint::FreeFlyer).unwrap();
        let feet: Vec<FrameIndex> = ["FL_foot", "RR_foot"]
            .iter()
            .map(|n| model.frame_id(n).unwrap())
            .collect();
        let mut rng = StdRng::seed_from_u64(3);
        let mut data = Data::new(&model);
        let (mut portable, mut avx2) = (RneaDerivatives::new(&model), RneaDerivatives::new(&model));
        let (mut kd_p, mut kd_a) = (
            KinematicsDerivatives::new(&model),
            KinematicsDerivatives::new(&model),
        );
        let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for _ in 0..20 {
            let mut q = vec![0.0; model.nq];
            crate::random_configuration(&model, &mut rng, &mut q);
            let mut vec = |s: f64| -> Vec<f64> {
                (0..model.nv)
                    .map(|_| s * rng.random_range(-1.0..1.0))
                    .collect()
            };
            let (v, a) = (vec(2.0), vec(5.0));
            let forces = [Vec3::new(1.0, -2.0, 40.0), Vec3::new(-3.0, 0.5, 25.0)];
            for rf in [ReferenceFrame::Local, ReferenceFrame::LocalWorldAligned] {
                let fx = ExternalForces::Frames {
                    frames: &feet,
                    forces: &forces,
                    rf,
                };
                let pl = Placements::Compute;
                portable.compute_body::<true>(
                    &model,
                    &mut data,
                    &q,
                    &v,
                    &a,
                    fx,
                    true,
                    Some(&mut kd_p),
                    pl,
                    None,
                );
                // SAFETY: AVX2 is available (checked above).
                unsafe {
                    avx2.compute_avx2::<true>(
                        &model,
                        &mut data,
                        &q,
                        &v,
                        &a,
                        fx,
                        true,
                        Some(&mut kd_a),
                        pl,
                        None,
                    )
                };
                assert_eq!(bits(&portable.tau), bits(&avx2.tau));
                assert_eq!(bits(&portable.dq), bits(&avx2.dq));
                assert_eq!(bits(&portable.dv), bits(&avx2.dv));
                assert_eq!(bits(&portable.m), bits(&avx2.m));
                for (x, y) in kd_p.oa.iter().zip(&kd_a.oa) {
                    assert_eq!(bits(&x.to_array()), bits(&y.to_array()));
                }
            }
        }
    }
}
