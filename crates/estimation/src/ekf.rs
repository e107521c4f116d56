//! Right-invariant, world-centric contact-aided EKF on SE_{2+K}(3) with IMU biases
//! (Hartley et al.), with four fixed foot slots so sizes never change.
//!
//! Error convention: X = Exp(ξ)·X̂ with ξ = (φ, ξv, ξp, ξd₁…ξd₄) and bias errors b − b̂.
//! Covariance order: R 0..3, v 3..6, p 6..9, d_j 9+3j.., b_g 21..24, b_a 24..27. An inactive foot
//! slot has zero rows and columns, which is the marginalised state.

use crate::legs::NUM_LEGS;
use crate::math::{M3, V3};
use crate::so3;

/// Error-state dimension with all four feet.
pub const DIM: usize = 27;
pub const IR: usize = 0;
pub const IV: usize = 3;
pub const IP: usize = 6;
pub const IBG: usize = 21;
pub const IBA: usize = 24;

/// Index of foot slot `j` in the error state.
pub const fn idx_foot(j: usize) -> usize {
    9 + 3 * j
}

pub type Cov = [[f64; DIM]; DIM];

/// Continuous-time noise densities (standard deviations; e.g. rad/s/√Hz).
#[derive(Clone, Copy, Debug)]
pub struct ProcessNoise {
    pub gyro: f64,
    pub accel: f64,
    pub gyro_bias: f64,
    pub accel_bias: f64,
    pub foot: f64,
}

/// Outcome of one measurement update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UpdateStatus {
    /// Applied; normalised innovation squared.
    Applied { nis: f64 },
    /// Innovation failed the χ² gate; state unchanged.
    Gated { nis: f64 },
    /// The foot slot is not active.
    Inactive,
    /// Innovation covariance not positive definite or inputs not finite; state unchanged.
    Numerical,
}

#[derive(Clone, Debug)]
pub struct InEkf {
    pub rot: M3,
    pub vel: V3,
    pub pos: V3,
    pub feet: [V3; NUM_LEGS],
    pub active: [bool; NUM_LEGS],
    pub bias_gyro: V3,
    pub bias_accel: V3,
    pub cov: Cov,
    pub gravity: V3,
    pub noise: ProcessNoise,
    /// When false the accelerometer bias is held (its covariance stays zero).
    pub estimate_accel_bias: bool,
    scratch: Cov,
}

/// Block-sparse part F of Φ = I + F: entries (row block start, column block start, block).
struct SparseBlocks {
    n: usize,
    e: [(usize, usize, M3); 16],
}

impl SparseBlocks {
    fn push(&mut self, r: usize, c: usize, b: M3) {
        self.e[self.n] = (r, c, b);
        self.n += 1;
    }
}

impl InEkf {
    pub fn new(noise: ProcessNoise, gravity: f64) -> Self {
        Self {
            rot: M3::I,
            vel: V3::ZERO,
            pos: V3::ZERO,
            feet: [V3::ZERO; NUM_LEGS],
            active: [false; NUM_LEGS],
            bias_gyro: V3::ZERO,
            bias_accel: V3::ZERO,
            cov: [[0.0; DIM]; DIM],
            gravity: V3::new(0.0, 0.0, -gravity),
            noise,
            estimate_accel_bias: true,
            scratch: [[0.0; DIM]; DIM],
        }
    }

    /// Set the base state and a block-diagonal covariance; all foot slots inactive.
    /// `sig_rot` is per world axis (x, y, z).
    pub fn init(&mut self, rot: M3, vel: V3, pos: V3, bg: V3, ba: V3, sig: InitSigma) {
        self.rot = rot;
        self.vel = vel;
        self.pos = pos;
        self.bias_gyro = bg;
        self.bias_accel = ba;
        self.active = [false; NUM_LEGS];
        self.cov = [[0.0; DIM]; DIM];
        for k in 0..3 {
            self.cov[IR + k][IR + k] = sig.rot[k].powi(2);
            self.cov[IV + k][IV + k] = sig.vel.powi(2);
            self.cov[IP + k][IP + k] = sig.pos.powi(2);
            self.cov[IBG + k][IBG + k] = sig.gyro_bias.powi(2);
            if self.estimate_accel_bias {
                self.cov[IBA + k][IBA + k] = sig.accel_bias.powi(2);
            }
        }
    }

    /// IMU strapdown propagation over `dt` with raw gyro and specific-force readings (body frame).
    /// `foot_scale[j]` multiplies foot j's random-walk variance (stance trust ramp).
    pub fn propagate(&mut self, gyro: V3, accel: V3, dt: f64, foot_scale: [f64; NUM_LEGS]) {
        self.propagate_inflated(gyro, accel, dt, foot_scale, 0.0);
    }

    /// [`InEkf::propagate`] with `accel_var` (m²/s⁴, per axis) added to the accelerometer's
    /// variance over this step, e.g. for a saturated reading whose true value is unknown.
    pub fn propagate_inflated(
        &mut self,
        gyro: V3,
        accel: V3,
        dt: f64,
        foot_scale: [f64; NUM_LEGS],
        accel_var: f64,
    ) {
        let r0 = self.rot;
        let (v0, p0) = (self.vel, self.pos);
        let w = gyro - self.bias_gyro;
        let a = accel - self.bias_accel;
        let phi = w * dt;
        let g = self.gravity;
        self.rot = so3::orthonormalize(r0 * so3::exp(phi));
        self.vel = v0 + (r0 * (so3::gamma1(phi) * a) + g) * dt;
        self.pos = p0 + v0 * dt + (r0 * (so3::gamma2(phi) * a) + g * 0.5) * (dt * dt);

        let f = self.transition_blocks(r0, v0, p0, dt);
        self.phi_p_phit(&f);

        // Q_d = G Q_c Gᵀ dt, G = Ad_X̂ on the state part. Gyro noise enters every block via
        // C_i = [x_i]× (x_R = none → I), so its block (i, k) is σ_g² C_i C_kᵀ dt.
        let mut blocks: [(usize, M3); 3 + NUM_LEGS] = [
            (IR, M3::I),
            (IV, v0.skew()),
            (IP, p0.skew()),
            (0, M3::ZERO),
            (0, M3::ZERO),
            (0, M3::ZERO),
            (0, M3::ZERO),
        ];
        let mut nb = 3;
        for j in 0..NUM_LEGS {
            if self.active[j] {
                blocks[nb] = (idx_foot(j), self.feet[j].skew());
                nb += 1;
            }
        }
        let qg = self.noise.gyro.powi(2) * dt;
        for a in 0..nb {
            for b in 0..nb {
                let q = blocks[a].1 * blocks[b].1.t() * qg;
                self.add_block(blocks[a].0, blocks[b].0, q);
            }
        }
        // A step-constant acceleration error of variance σ² gives σ² dt² on v (density σ² dt).
        let qa = self.noise.accel.powi(2) * dt + accel_var * dt * dt;
        let qbg = self.noise.gyro_bias.powi(2) * dt;
        let qba = if self.estimate_accel_bias {
            self.noise.accel_bias.powi(2) * dt
        } else {
            0.0
        };
        for k in 0..3 {
            self.cov[IV + k][IV + k] += qa;
            self.cov[IBG + k][IBG + k] += qbg;
            self.cov[IBA + k][IBA + k] += qba;
            for j in 0..NUM_LEGS {
                if self.active[j] {
                    let i = idx_foot(j) + k;
                    self.cov[i][i] += self.noise.foot.powi(2) * dt * foot_scale[j];
                }
            }
        }
        self.symmetrize();
    }

    /// F of Φ = I + F at the pre-propagation estimate (R, v, p, feet).
    fn transition_blocks(&self, r0: M3, v0: V3, p0: V3, dt: f64) -> SparseBlocks {
        let g = self.gravity;
        // Φ = I + F from the linearised right-invariant error dynamics (state part exact).
        let mut f = SparseBlocks {
            n: 0,
            e: [(0, 0, M3::ZERO); 16],
        };
        let gx = g.skew();
        f.push(IR, IBG, -r0 * dt);
        f.push(IV, IR, gx * dt);
        f.push(IV, IBG, -(v0.skew() * r0) * dt);
        if self.estimate_accel_bias {
            f.push(IV, IBA, -r0 * dt);
            f.push(IP, IBA, -r0 * (0.5 * dt * dt));
        }
        f.push(IP, IR, gx * (0.5 * dt * dt));
        f.push(IP, IV, M3::I * dt);
        f.push(IP, IBG, -(p0.skew() * r0) * dt);
        for j in 0..NUM_LEGS {
            if self.active[j] {
                f.push(idx_foot(j), IBG, -(self.feet[j].skew() * r0) * dt);
            }
        }
        f
    }

    /// Dense Φ for the current estimate (diagnostics and tests; allocates).
    pub fn transition_matrix(&self, dt: f64) -> Box<Cov> {
        let f = self.transition_blocks(self.rot, self.vel, self.pos, dt);
        let mut phi = Box::new([[0.0; DIM]; DIM]);
        for (i, row) in phi.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        for &(r, c, b) in &f.e[..f.n] {
            for i in 0..3 {
                for k in 0..3 {
                    phi[r + i][c + k] += b.0[i][k];
                }
            }
        }
        phi
    }

    fn add_block(&mut self, r: usize, c: usize, b: M3) {
        for i in 0..3 {
            for k in 0..3 {
                self.cov[r + i][c + k] += b.0[i][k];
            }
        }
    }

    /// P ← (I + F) P (I + F)ᵀ using the block sparsity of F.
    fn phi_p_phit(&mut self, f: &SparseBlocks) {
        // M = P + F P
        self.scratch = self.cov;
        for &(r, c, b) in &f.e[..f.n] {
            for i in 0..3 {
                for col in 0..DIM {
                    let s = b.0[i][0] * self.cov[c][col]
                        + b.0[i][1] * self.cov[c + 1][col]
                        + b.0[i][2] * self.cov[c + 2][col];
                    self.scratch[r + i][col] += s;
                }
            }
        }
        // P = M + M Fᵀ
        self.cov = self.scratch;
        for &(r, c, b) in &f.e[..f.n] {
            for row in 0..DIM {
                let m = &self.scratch[row];
                for i in 0..3 {
                    self.cov[row][r + i] +=
                        m[c] * b.0[i][0] + m[c + 1] * b.0[i][1] + m[c + 2] * b.0[i][2];
                }
            }
        }
    }

    fn symmetrize(&mut self) {
        for i in 0..DIM {
            for k in (i + 1)..DIM {
                let m = 0.5 * (self.cov[i][k] + self.cov[k][i]);
                self.cov[i][k] = m;
                self.cov[k][i] = m;
            }
        }
    }

    /// Predicted foot position in the base frame, Rᵀ(d_j − p).
    pub fn predicted_foot_base(&self, j: usize) -> V3 {
        self.rot.t() * (self.feet[j] - self.pos)
    }

    /// Leg-kinematics update of active foot `j` with its measured base-frame position `y` and
    /// base-frame covariance `cov_y`. Rejected when NIS > `gate` (use `f64::INFINITY` to disable).
    pub fn correct_foot(&mut self, j: usize, y: V3, cov_y: M3, gate: f64) -> UpdateStatus {
        if !self.active[j] {
            return UpdateStatus::Inactive;
        }
        if !y.is_finite() || !cov_y.is_finite() {
            return UpdateStatus::Numerical;
        }
        let z = self.rot * y - (self.feet[j] - self.pos);
        let n = self.rot * cov_y * self.rot.t();
        let mut h = [[0.0; DIM]; 3];
        for (k, row) in h.iter_mut().enumerate() {
            row[IP + k] = -1.0;
            row[idx_foot(j) + k] = 1.0;
        }
        self.update(&h, 3, [z[0], z[1], z[2]], n.0, gate)
    }

    /// Absolute height pseudo-measurement of active foot `j`: d_j,z = `height` ± `sigma`.
    pub fn correct_foot_height(
        &mut self,
        j: usize,
        height: f64,
        sigma: f64,
        gate: f64,
    ) -> UpdateStatus {
        if !self.active[j] {
            return UpdateStatus::Inactive;
        }
        // d − d̂ ≈ −[d̂]× φ + ξd, so H = e_zᵀ(−[d̂]× at R, I at d_j).
        let mut h = [[0.0; DIM]; 3];
        let sk = -self.feet[j].skew();
        for k in 0..3 {
            h[0][IR + k] = sk.0[2][k];
        }
        h[0][idx_foot(j) + 2] = 1.0;
        let mut n = [[0.0; 3]; 3];
        n[0][0] = sigma * sigma;
        self.update(&h, 1, [height - self.feet[j][2], 0.0, 0.0], n, gate)
    }

    /// Zero-velocity pseudo-measurement (robot standing still): v = 0 ± `sigma` per axis.
    /// v ≈ v̂ + ξv + φ × v̂, so H = (−[v̂]× at R, I at v).
    pub fn correct_zero_velocity(&mut self, sigma: f64, gate: f64) -> UpdateStatus {
        let mut h = [[0.0; DIM]; 3];
        let sk = -self.vel.skew();
        for (k, row) in h.iter_mut().enumerate() {
            for c in 0..3 {
                row[IR + c] = sk.0[k][c];
            }
            row[IV + k] = 1.0;
        }
        let n = (M3::I * (sigma * sigma)).0;
        let z = -self.vel;
        self.update(&h, 3, [z[0], z[1], z[2]], n, gate)
    }

    /// Zero-rate pseudo-measurement (robot standing still): the gyro reads its bias,
    /// `gyro` = b_g ± `sigma` per axis, which makes all three gyro biases observable.
    pub fn correct_zero_rate(&mut self, gyro: V3, sigma: f64, gate: f64) -> UpdateStatus {
        if !gyro.is_finite() {
            return UpdateStatus::Numerical;
        }
        let mut h = [[0.0; DIM]; 3];
        for (k, row) in h.iter_mut().enumerate() {
            row[IBG + k] = 1.0;
        }
        let n = (M3::I * (sigma * sigma)).0;
        let z = gyro - self.bias_gyro;
        self.update(&h, 3, [z[0], z[1], z[2]], n, gate)
    }

    /// Error-state indices in use: base, biases and the active foot slots (inactive slots have
    /// zero rows and columns and are skipped).
    fn live_indices(&self) -> ([usize; DIM], usize) {
        let mut idx = [0; DIM];
        let mut n = 0;
        for i in 0..DIM {
            let live = !(9..21).contains(&i) || self.active[(i - 9) / 3];
            if live {
                idx[n] = i;
                n += 1;
            }
        }
        (idx, n)
    }

    /// Generic update with m ≤ 3 rows of H (dense), Joseph-form covariance.
    fn update(
        &mut self,
        h: &[[f64; DIM]; 3],
        m: usize,
        z: [f64; 3],
        n: [[f64; 3]; 3],
        gate: f64,
    ) -> UpdateStatus {
        let (idx, nl) = self.live_indices();
        let idx = &idx[..nl];
        // Non-zero columns of H.
        let mut hcols = [0usize; DIM];
        let mut nh = 0;
        for &c in idx {
            if (0..m).any(|k| h[k][c] != 0.0) {
                hcols[nh] = c;
                nh += 1;
            }
        }
        let hcols = &hcols[..nh];
        // PHᵀ (DIM × m)
        let mut pht = [[0.0; 3]; DIM];
        for &i in idx {
            for k in 0..m {
                pht[i][k] = hcols.iter().map(|&c| self.cov[i][c] * h[k][c]).sum();
            }
        }
        let mut s = [[0.0; 3]; 3];
        for a in 0..m {
            for b in 0..m {
                s[a][b] = n[a][b] + hcols.iter().map(|&c| h[a][c] * pht[c][b]).sum::<f64>();
            }
        }
        let Some(sinv) = spd_inverse(s, m) else {
            return UpdateStatus::Numerical;
        };
        let mut nis = 0.0;
        for a in 0..m {
            for b in 0..m {
                nis += z[a] * sinv[a][b] * z[b];
            }
        }
        if !nis.is_finite() {
            return UpdateStatus::Numerical;
        }
        if nis > gate {
            return UpdateStatus::Gated { nis };
        }
        // K = PHᵀ S⁻¹, δ = K z, and K S for the Joseph form.
        let mut kg = [[0.0; 3]; DIM];
        let mut ks = [[0.0; 3]; DIM];
        let mut delta = [0.0; DIM];
        for &i in idx {
            for b in 0..m {
                kg[i][b] = (0..m).map(|a| pht[i][a] * sinv[a][b]).sum();
            }
            for b in 0..m {
                ks[i][b] = (0..m).map(|a| kg[i][a] * s[a][b]).sum();
            }
            delta[i] = (0..m).map(|b| kg[i][b] * z[b]).sum();
        }
        // Joseph: P − K(PHᵀ)ᵀ − PHᵀKᵀ + K S Kᵀ, upper triangle then mirrored.
        for (u, &i) in idx.iter().enumerate() {
            for &c in &idx[u..] {
                let mut acc = 0.0;
                for a in 0..m {
                    acc += (ks[i][a] - pht[i][a]) * kg[c][a] - kg[i][a] * pht[c][a];
                }
                let v = self.cov[i][c] + acc;
                self.cov[i][c] = v;
                self.cov[c][i] = v;
            }
        }
        self.retract(&delta);
        UpdateStatus::Applied { nis }
    }

    /// X ← Exp(δ)·X, b ← b + δ_b.
    pub fn retract(&mut self, d: &[f64; DIM]) {
        let phi = V3::from_slice(&d[IR..IR + 3]);
        let e = so3::exp(phi);
        let jl = so3::gamma1(phi);
        self.rot = so3::orthonormalize(e * self.rot);
        self.vel = e * self.vel + jl * V3::from_slice(&d[IV..IV + 3]);
        self.pos = e * self.pos + jl * V3::from_slice(&d[IP..IP + 3]);
        for j in 0..NUM_LEGS {
            if self.active[j] {
                let i = idx_foot(j);
                self.feet[j] = e * self.feet[j] + jl * V3::from_slice(&d[i..i + 3]);
            }
        }
        self.bias_gyro += V3::from_slice(&d[IBG..IBG + 3]);
        if self.estimate_accel_bias {
            self.bias_accel += V3::from_slice(&d[IBA..IBA + 3]);
        }
    }

    /// Add foot `j` at d = p̂ + R̂ y with measurement covariance `cov_y` (base frame):
    /// ξd = ξp − R̂ n, so P_dd = P_pp + R̂ Σ R̂ᵀ and P_d· = P_p·.
    pub fn augment(&mut self, j: usize, y: V3, cov_y: M3) {
        let i = idx_foot(j);
        self.marginalize(j);
        self.feet[j] = self.pos + self.rot * y;
        for k in 0..3 {
            for c in 0..DIM {
                self.cov[i + k][c] = self.cov[IP + k][c];
            }
        }
        for r in 0..DIM {
            for k in 0..3 {
                self.cov[r][i + k] = self.cov[r][IP + k];
            }
        }
        let n = self.rot * cov_y * self.rot.t();
        for a in 0..3 {
            for b in 0..3 {
                self.cov[i + a][i + b] = self.cov[IP + a][IP + b] + n.0[a][b];
            }
        }
        self.active[j] = true;
    }

    /// Remove foot `j` (marginalise: drop its rows and columns).
    pub fn marginalize(&mut self, j: usize) {
        let i = idx_foot(j);
        for k in 0..3 {
            for c in 0..DIM {
                self.cov[i + k][c] = 0.0;
                self.cov[c][i + k] = 0.0;
            }
        }
        self.active[j] = false;
    }

    /// True when the state and covariance are finite and the diagonal non-negative.
    pub fn is_healthy(&self) -> bool {
        self.rot.is_finite()
            && self.vel.is_finite()
            && self.pos.is_finite()
            && self.bias_gyro.is_finite()
            && self.bias_accel.is_finite()
            && (0..DIM).all(|i| self.cov[i][i] >= 0.0 && self.cov[i].iter().all(|x| x.is_finite()))
    }
}

/// Initial standard deviations.
#[derive(Clone, Copy, Debug)]
pub struct InitSigma {
    pub rot: [f64; 3],
    pub vel: f64,
    pub pos: f64,
    pub gyro_bias: f64,
    pub accel_bias: f64,
}

/// Inverse of the leading m×m block of a symmetric positive definite matrix (Cholesky), or None.
fn spd_inverse(s: [[f64; 3]; 3], m: usize) -> Option<[[f64; 3]; 3]> {
    let mut l = [[0.0; 3]; 3];
    for i in 0..m {
        for k in 0..=i {
            let mut acc = s[i][k];
            for p in 0..k {
                acc -= l[i][p] * l[k][p];
            }
            if i == k {
                if !(acc > 0.0) {
                    return None;
                }
                l[i][i] = acc.sqrt();
            } else {
                l[i][k] = acc / l[k][k];
            }
        }
    }
    // Solve L Lᵀ X = I column by column.
    let mut inv = [[0.0; 3]; 3];
    for c in 0..m {
        let mut y = [0.0; 3];
        for i in 0..m {
            let mut acc = if i == c { 1.0 } else { 0.0 };
            for p in 0..i {
                acc -= l[i][p] * y[p];
            }
            y[i] = acc / l[i][i];
        }
        for i in (0..m).rev() {
            let mut acc = y[i];
            for p in (i + 1)..m {
                acc -= l[p][i] * inv[p][c];
            }
            inv[i][c] = acc / l[i][i];
        }
    }
    Some(inv)
}
