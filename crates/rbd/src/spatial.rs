//! Fixed-size spatial algebra (Featherstone / Pinocchio conventions).
//!
//! Placements are written `aMb`: the pose of frame `b` in frame `a`, so that a point with
//! coordinates `p_b` in `b` has coordinates `p_a = R p_b + t` in `a`. Spatial motions and forces
//! are stored `[linear, angular]`, the linear part taken at the origin of the frame they are
//! expressed in.

use core::ops::{Add, AddAssign, Index, IndexMut, Mul, Neg, Sub, SubAssign};

/// A 3-vector.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Vec3(pub [f64; 3]);

impl Vec3 {
    pub const ZERO: Vec3 = Vec3([0.0; 3]);
    #[inline(always)]
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Vec3([x, y, z])
    }
    #[inline(always)]
    pub fn from_slice(s: &[f64]) -> Self {
        Vec3([s[0], s[1], s[2]])
    }
    #[inline(always)]
    pub fn unit(i: usize) -> Self {
        let mut v = Vec3::ZERO;
        v.0[i] = 1.0;
        v
    }
    #[inline(always)]
    pub fn dot(self, o: Vec3) -> f64 {
        self.0[0] * o.0[0] + self.0[1] * o.0[1] + self.0[2] * o.0[2]
    }
    #[inline(always)]
    pub fn cross(self, o: Vec3) -> Vec3 {
        let [a0, a1, a2] = self.0;
        let [b0, b1, b2] = o.0;
        Vec3([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    }
    #[inline(always)]
    pub fn norm_squared(self) -> f64 {
        self.dot(self)
    }
    #[inline(always)]
    pub fn norm(self) -> f64 {
        self.norm_squared().sqrt()
    }
    #[inline(always)]
    pub fn scale(self, s: f64) -> Vec3 {
        Vec3([self.0[0] * s, self.0[1] * s, self.0[2] * s])
    }
    /// `[self]×`, the cross-product matrix.
    #[inline(always)]
    pub fn skew(self) -> Mat3 {
        let [x, y, z] = self.0;
        Mat3([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    }
    pub fn max_abs(self) -> f64 {
        self.0.iter().fold(0.0f64, |m, x| m.max(x.abs()))
    }
}

impl Index<usize> for Vec3 {
    type Output = f64;
    #[inline(always)]
    fn index(&self, i: usize) -> &f64 {
        &self.0[i]
    }
}
impl IndexMut<usize> for Vec3 {
    #[inline(always)]
    fn index_mut(&mut self, i: usize) -> &mut f64 {
        &mut self.0[i]
    }
}
impl Add for Vec3 {
    type Output = Vec3;
    #[inline(always)]
    fn add(self, o: Vec3) -> Vec3 {
        Vec3([self.0[0] + o.0[0], self.0[1] + o.0[1], self.0[2] + o.0[2]])
    }
}
impl Sub for Vec3 {
    type Output = Vec3;
    #[inline(always)]
    fn sub(self, o: Vec3) -> Vec3 {
        Vec3([self.0[0] - o.0[0], self.0[1] - o.0[1], self.0[2] - o.0[2]])
    }
}
impl Neg for Vec3 {
    type Output = Vec3;
    #[inline(always)]
    fn neg(self) -> Vec3 {
        Vec3([-self.0[0], -self.0[1], -self.0[2]])
    }
}
impl Mul<f64> for Vec3 {
    type Output = Vec3;
    #[inline(always)]
    fn mul(self, s: f64) -> Vec3 {
        self.scale(s)
    }
}
impl AddAssign for Vec3 {
    #[inline(always)]
    fn add_assign(&mut self, o: Vec3) {
        *self = *self + o;
    }
}
impl SubAssign for Vec3 {
    #[inline(always)]
    fn sub_assign(&mut self, o: Vec3) {
        *self = *self - o;
    }
}

/// A 3×3 matrix, row-major (`m.0[row][col]`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Mat3(pub [[f64; 3]; 3]);

impl Mat3 {
    pub const ZERO: Mat3 = Mat3([[0.0; 3]; 3]);
    pub const IDENTITY: Mat3 = Mat3([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);

    #[inline(always)]
    pub fn from_cols(c0: Vec3, c1: Vec3, c2: Vec3) -> Self {
        Mat3([
            [c0.0[0], c1.0[0], c2.0[0]],
            [c0.0[1], c1.0[1], c2.0[1]],
            [c0.0[2], c1.0[2], c2.0[2]],
        ])
    }
    #[inline(always)]
    pub fn col(&self, j: usize) -> Vec3 {
        Vec3([self.0[0][j], self.0[1][j], self.0[2][j]])
    }
    #[inline(always)]
    pub fn row(&self, i: usize) -> Vec3 {
        Vec3(self.0[i])
    }
    #[inline(always)]
    pub fn transpose(&self) -> Mat3 {
        let m = &self.0;
        Mat3([
            [m[0][0], m[1][0], m[2][0]],
            [m[0][1], m[1][1], m[2][1]],
            [m[0][2], m[1][2], m[2][2]],
        ])
    }
    /// `selfᵀ v`.
    #[inline(always)]
    pub fn tr_mul_vec(&self, v: Vec3) -> Vec3 {
        let m = &self.0;
        Vec3([
            m[0][0] * v.0[0] + m[1][0] * v.0[1] + m[2][0] * v.0[2],
            m[0][1] * v.0[0] + m[1][1] * v.0[1] + m[2][1] * v.0[2],
            m[0][2] * v.0[0] + m[1][2] * v.0[1] + m[2][2] * v.0[2],
        ])
    }
    /// `selfᵀ o`.
    #[inline(always)]
    pub fn tr_mul(&self, o: &Mat3) -> Mat3 {
        Mat3::from_cols(
            self.tr_mul_vec(o.col(0)),
            self.tr_mul_vec(o.col(1)),
            self.tr_mul_vec(o.col(2)),
        )
    }
    #[inline(always)]
    pub fn scale(&self, s: f64) -> Mat3 {
        let mut r = *self;
        for row in r.0.iter_mut() {
            for x in row.iter_mut() {
                *x *= s;
            }
        }
        r
    }
    #[inline(always)]
    pub fn trace(&self) -> f64 {
        self.0[0][0] + self.0[1][1] + self.0[2][2]
    }
    /// Rotation from URDF roll-pitch-yaw: `Rz(yaw) Ry(pitch) Rx(roll)`.
    pub fn from_rpy(r: f64, p: f64, y: f64) -> Mat3 {
        let (sr, cr) = r.sin_cos();
        let (sp, cp) = p.sin_cos();
        let (sy, cy) = y.sin_cos();
        Mat3([
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ])
    }
    pub fn max_abs(&self) -> f64 {
        self.0.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()))
    }
    /// `self + selfᵀ`-symmetrised copy (`(A + Aᵀ)/2`).
    pub fn symmetrized(&self) -> Mat3 {
        let t = self.transpose();
        (*self + t).scale(0.5)
    }
    /// Eigenvalues of a symmetric matrix, ascending (closed form, trigonometric method).
    pub fn symmetric_eigenvalues(&self) -> [f64; 3] {
        let a = &self.0;
        let p1 = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
        let q = self.trace() / 3.0;
        if p1 <= 1e-30 * (1.0 + q * q) {
            let mut e = [a[0][0], a[1][1], a[2][2]];
            e.sort_by(|x, y| x.total_cmp(y));
            return e;
        }
        let p2 = (a[0][0] - q).powi(2) + (a[1][1] - q).powi(2) + (a[2][2] - q).powi(2) + 2.0 * p1;
        let p = (p2 / 6.0).sqrt();
        let b = (*self - Mat3::IDENTITY.scale(q)).scale(1.0 / p);
        let r = (b.det() / 2.0).clamp(-1.0, 1.0);
        let phi = r.acos() / 3.0;
        let e1 = q + 2.0 * p * phi.cos();
        let e3 = q + 2.0 * p * (phi + 2.0 * core::f64::consts::PI / 3.0).cos();
        let e2 = 3.0 * q - e1 - e3;
        [e3, e2, e1]
    }
    pub fn det(&self) -> f64 {
        let m = &self.0;
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    }
}

impl Mul<Vec3> for Mat3 {
    type Output = Vec3;
    #[inline(always)]
    fn mul(self, v: Vec3) -> Vec3 {
        let m = &self.0;
        Vec3([
            m[0][0] * v.0[0] + m[0][1] * v.0[1] + m[0][2] * v.0[2],
            m[1][0] * v.0[0] + m[1][1] * v.0[1] + m[1][2] * v.0[2],
            m[2][0] * v.0[0] + m[2][1] * v.0[1] + m[2][2] * v.0[2],
        ])
    }
}
impl Mul<Mat3> for Mat3 {
    type Output = Mat3;
    #[inline(always)]
    fn mul(self, o: Mat3) -> Mat3 {
        let a = &self.0;
        let b = &o.0;
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
            }
        }
        Mat3(r)
    }
}
impl Mat3 {
    /// `self · [w]×`: the product with the skew matrix without its zero terms (the sums of
    /// `self * w.skew()` in the same order, equal up to the sign of zero results).
    #[inline(always)]
    pub fn mul_skew(&self, w: Vec3) -> Mat3 {
        let [x, y, z] = w.0;
        let a = &self.0;
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            r[i] = [
                a[i][1] * z + a[i][2] * -y,
                a[i][0] * -z + a[i][2] * x,
                a[i][0] * y + a[i][1] * -x,
            ];
        }
        Mat3(r)
    }
    /// `[w]× · self`, as [`Self::mul_skew`] (the sums of `w.skew() * self` without the zero
    /// terms).
    #[inline(always)]
    pub fn skew_mul(w: Vec3, m: &Mat3) -> Mat3 {
        let [x, y, z] = w.0;
        let b = &m.0;
        let mut r = [[0.0; 3]; 3];
        for j in 0..3 {
            r[0][j] = -z * b[1][j] + y * b[2][j];
            r[1][j] = z * b[0][j] + -x * b[2][j];
            r[2][j] = -y * b[0][j] + x * b[1][j];
        }
        Mat3(r)
    }
}

impl Add for Mat3 {
    type Output = Mat3;
    #[inline(always)]
    fn add(self, o: Mat3) -> Mat3 {
        let mut r = self;
        for i in 0..3 {
            for j in 0..3 {
                r.0[i][j] += o.0[i][j];
            }
        }
        r
    }
}
impl Sub for Mat3 {
    type Output = Mat3;
    #[inline(always)]
    fn sub(self, o: Mat3) -> Mat3 {
        let mut r = self;
        for i in 0..3 {
            for j in 0..3 {
                r.0[i][j] -= o.0[i][j];
            }
        }
        r
    }
}
impl AddAssign for Mat3 {
    #[inline(always)]
    fn add_assign(&mut self, o: Mat3) {
        *self = *self + o;
    }
}

/// A unit quaternion `x i + y j + z k + w` (storage order x, y, z, w as in q).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quat {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Quat {
    pub const IDENTITY: Quat = Quat {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };
    #[inline(always)]
    pub fn from_slice(s: &[f64]) -> Quat {
        Quat {
            x: s[0],
            y: s[1],
            z: s[2],
            w: s[3],
        }
    }
    #[inline(always)]
    pub fn write(&self, s: &mut [f64]) {
        s[0] = self.x;
        s[1] = self.y;
        s[2] = self.z;
        s[3] = self.w;
    }
    #[inline(always)]
    pub fn dot(&self, o: &Quat) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z + self.w * o.w
    }
    #[inline(always)]
    pub fn scale(&self, s: f64) -> Quat {
        Quat {
            x: self.x * s,
            y: self.y * s,
            z: self.z * s,
            w: self.w * s,
        }
    }
    #[inline(always)]
    pub fn normalized(&self) -> Quat {
        self.scale(1.0 / self.dot(self).sqrt())
    }
    #[inline(always)]
    pub fn conj(&self) -> Quat {
        Quat {
            x: -self.x,
            y: -self.y,
            z: -self.z,
            w: self.w,
        }
    }
    #[inline(always)]
    pub fn mul(&self, o: &Quat) -> Quat {
        Quat {
            w: self.w * o.w - self.x * o.x - self.y * o.y - self.z * o.z,
            x: self.w * o.x + self.x * o.w + self.y * o.z - self.z * o.y,
            y: self.w * o.y - self.x * o.z + self.y * o.w + self.z * o.x,
            z: self.w * o.z + self.x * o.y - self.y * o.x + self.z * o.w,
        }
    }
    /// Rotation matrix (assumes unit norm).
    #[inline(always)]
    pub fn to_mat3(&self) -> Mat3 {
        let (x, y, z, w) = (self.x, self.y, self.z, self.w);
        let (tx, ty, tz) = (2.0 * x, 2.0 * y, 2.0 * z);
        let (twx, twy, twz) = (tx * w, ty * w, tz * w);
        let (txx, txy, txz) = (tx * x, ty * x, tz * x);
        let (tyy, tyz, tzz) = (ty * y, tz * y, tz * z);
        Mat3([
            [1.0 - (tyy + tzz), txy - twz, txz + twy],
            [txy + twz, 1.0 - (txx + tzz), tyz - twx],
            [txz - twy, tyz + twx, 1.0 - (txx + tyy)],
        ])
    }
    /// Quaternion of a rotation matrix (Shepperd's method).
    pub fn from_mat3(r: &Mat3) -> Quat {
        let m = &r.0;
        let t = m[0][0] + m[1][1] + m[2][2];
        if t > 0.0 {
            let s = (t + 1.0).sqrt() * 2.0;
            Quat {
                w: 0.25 * s,
                x: (m[2][1] - m[1][2]) / s,
                y: (m[0][2] - m[2][0]) / s,
                z: (m[1][0] - m[0][1]) / s,
            }
        } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
            let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
            Quat {
                w: (m[2][1] - m[1][2]) / s,
                x: 0.25 * s,
                y: (m[0][1] + m[1][0]) / s,
                z: (m[0][2] + m[2][0]) / s,
            }
        } else if m[1][1] > m[2][2] {
            let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
            Quat {
                w: (m[0][2] - m[2][0]) / s,
                x: (m[0][1] + m[1][0]) / s,
                y: 0.25 * s,
                z: (m[1][2] + m[2][1]) / s,
            }
        } else {
            let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
            Quat {
                w: (m[1][0] - m[0][1]) / s,
                x: (m[0][2] + m[2][0]) / s,
                y: (m[1][2] + m[2][1]) / s,
                z: 0.25 * s,
            }
        }
    }
    /// `exp(ω/2)`: the quaternion of the rotation vector `w`.
    pub fn exp(w: Vec3) -> Quat {
        let th2 = w.norm_squared();
        let th = th2.sqrt();
        let half = 0.5 * th;
        let (s, c) = if th < 1e-4 {
            // sin(θ/2)/θ and cos(θ/2) by Taylor.
            (
                0.5 - th2 / 48.0 + th2 * th2 / 3840.0,
                1.0 - th2 / 8.0 + th2 * th2 / 384.0,
            )
        } else {
            (half.sin() / th, half.cos())
        };
        Quat {
            x: w.0[0] * s,
            y: w.0[1] * s,
            z: w.0[2] * s,
            w: c,
        }
    }
    /// Rotation vector of the quaternion, angle in [0, π].
    pub fn log(&self) -> Vec3 {
        let (mut v, mut w) = (Vec3::new(self.x, self.y, self.z), self.w);
        if w < 0.0 {
            v = -v;
            w = -w;
        }
        let vn = v.norm();
        let th = 2.0 * vn.atan2(w);
        let k = if vn < 1e-8 {
            // θ/|v| = 2 atan(|v|/w)/|v| ≈ 2/w (1 - |v|²/(3w²)) for small angles.
            2.0 / w * (1.0 - vn * vn / (3.0 * w * w))
        } else {
            th / vn
        };
        v.scale(k)
    }
}

/// A rigid placement `aMb`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SE3 {
    pub rot: Mat3,
    pub trans: Vec3,
}

impl Default for SE3 {
    fn default() -> Self {
        SE3::IDENTITY
    }
}

impl SE3 {
    pub const IDENTITY: SE3 = SE3 {
        rot: Mat3::IDENTITY,
        trans: Vec3::ZERO,
    };
    #[inline(always)]
    pub fn new(rot: Mat3, trans: Vec3) -> SE3 {
        SE3 { rot, trans }
    }
    /// `self * o`.
    #[inline(always)]
    pub fn compose(&self, o: &SE3) -> SE3 {
        SE3 {
            rot: self.rot * o.rot,
            trans: self.rot * o.trans + self.trans,
        }
    }
    /// `self⁻¹ * o`.
    #[inline(always)]
    pub fn inv_compose(&self, o: &SE3) -> SE3 {
        SE3 {
            rot: self.rot.tr_mul(&o.rot),
            trans: self.rot.tr_mul_vec(o.trans - self.trans),
        }
    }
    #[inline(always)]
    pub fn inverse(&self) -> SE3 {
        let rt = self.rot.transpose();
        SE3 {
            rot: rt,
            trans: -(rt * self.trans),
        }
    }
    #[inline(always)]
    pub fn act_point(&self, p: Vec3) -> Vec3 {
        self.rot * p + self.trans
    }
    #[inline(always)]
    pub fn act_inv_point(&self, p: Vec3) -> Vec3 {
        self.rot.tr_mul_vec(p - self.trans)
    }
    /// Motion expressed in `b` → expressed in `a`.
    #[inline(always)]
    pub fn act_motion(&self, m: &Motion) -> Motion {
        let ang = self.rot * m.ang;
        Motion {
            lin: self.rot * m.lin + self.trans.cross(ang),
            ang,
        }
    }
    /// Motion expressed in `a` → expressed in `b`.
    #[inline(always)]
    pub fn act_inv_motion(&self, m: &Motion) -> Motion {
        Motion {
            lin: self.rot.tr_mul_vec(m.lin - self.trans.cross(m.ang)),
            ang: self.rot.tr_mul_vec(m.ang),
        }
    }
    /// Force expressed in `b` → expressed in `a`.
    #[inline(always)]
    pub fn act_force(&self, f: &Force) -> Force {
        let lin = self.rot * f.lin;
        Force {
            lin,
            ang: self.rot * f.ang + self.trans.cross(lin),
        }
    }
    /// Force expressed in `a` → expressed in `b`.
    #[inline(always)]
    pub fn act_inv_force(&self, f: &Force) -> Force {
        Force {
            lin: self.rot.tr_mul_vec(f.lin),
            ang: self.rot.tr_mul_vec(f.ang - self.trans.cross(f.lin)),
        }
    }
    /// Inertia expressed in `b` → expressed in `a`.
    #[inline(always)]
    pub fn act_inertia(&self, y: &Inertia) -> Inertia {
        Inertia {
            mass: y.mass,
            com: self.act_point(y.com),
            inertia: self.rot * y.inertia * self.rot.transpose(),
        }
    }
    /// 6×6 action matrix on motions `[lin; ang]`.
    pub fn to_action_matrix(&self) -> Mat6 {
        let mut x = Mat6::ZERO;
        let pr = self.trans.skew() * self.rot;
        x.set_block(0, 0, &self.rot);
        x.set_block(0, 3, &pr);
        x.set_block(3, 3, &self.rot);
        x
    }
    pub fn max_abs_diff(&self, o: &SE3) -> f64 {
        (self.rot - o.rot)
            .max_abs()
            .max((self.trans - o.trans).max_abs())
    }
}

/// A spatial motion (twist) `[lin; ang]`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Motion {
    pub lin: Vec3,
    pub ang: Vec3,
}

impl Motion {
    pub const ZERO: Motion = Motion {
        lin: Vec3::ZERO,
        ang: Vec3::ZERO,
    };
    #[inline(always)]
    pub fn new(lin: Vec3, ang: Vec3) -> Motion {
        Motion { lin, ang }
    }
    #[inline(always)]
    pub fn from_slice(s: &[f64]) -> Motion {
        Motion {
            lin: Vec3::from_slice(&s[0..3]),
            ang: Vec3::from_slice(&s[3..6]),
        }
    }
    #[inline(always)]
    pub fn to_array(&self) -> [f64; 6] {
        [
            self.lin.0[0],
            self.lin.0[1],
            self.lin.0[2],
            self.ang.0[0],
            self.ang.0[1],
            self.ang.0[2],
        ]
    }
    #[inline(always)]
    pub fn get(&self, i: usize) -> f64 {
        if i < 3 {
            self.lin.0[i]
        } else {
            self.ang.0[i - 3]
        }
    }
    /// `self × m` (motion cross product).
    #[inline(always)]
    pub fn cross(&self, m: &Motion) -> Motion {
        Motion {
            lin: self.ang.cross(m.lin) + self.lin.cross(m.ang),
            ang: self.ang.cross(m.ang),
        }
    }
    /// `self ×* f` (dual cross product).
    #[inline(always)]
    pub fn cross_force(&self, f: &Force) -> Force {
        Force {
            lin: self.ang.cross(f.lin),
            ang: self.ang.cross(f.ang) + self.lin.cross(f.lin),
        }
    }
    #[inline(always)]
    pub fn dot(&self, f: &Force) -> f64 {
        self.lin.dot(f.lin) + self.ang.dot(f.ang)
    }
    #[inline(always)]
    pub fn scale(&self, s: f64) -> Motion {
        Motion {
            lin: self.lin * s,
            ang: self.ang * s,
        }
    }
    pub fn max_abs(&self) -> f64 {
        self.lin.max_abs().max(self.ang.max_abs())
    }
}
impl Add for Motion {
    type Output = Motion;
    #[inline(always)]
    fn add(self, o: Motion) -> Motion {
        Motion {
            lin: self.lin + o.lin,
            ang: self.ang + o.ang,
        }
    }
}
impl Sub for Motion {
    type Output = Motion;
    #[inline(always)]
    fn sub(self, o: Motion) -> Motion {
        Motion {
            lin: self.lin - o.lin,
            ang: self.ang - o.ang,
        }
    }
}
impl Neg for Motion {
    type Output = Motion;
    #[inline(always)]
    fn neg(self) -> Motion {
        Motion {
            lin: -self.lin,
            ang: -self.ang,
        }
    }
}
impl AddAssign for Motion {
    #[inline(always)]
    fn add_assign(&mut self, o: Motion) {
        self.lin += o.lin;
        self.ang += o.ang;
    }
}

/// A spatial force (wrench) `[lin (force); ang (moment)]`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Force {
    pub lin: Vec3,
    pub ang: Vec3,
}

impl Force {
    pub const ZERO: Force = Force {
        lin: Vec3::ZERO,
        ang: Vec3::ZERO,
    };
    #[inline(always)]
    pub fn new(lin: Vec3, ang: Vec3) -> Force {
        Force { lin, ang }
    }
    #[inline(always)]
    pub fn from_slice(s: &[f64]) -> Force {
        Force {
            lin: Vec3::from_slice(&s[0..3]),
            ang: Vec3::from_slice(&s[3..6]),
        }
    }
    #[inline(always)]
    pub fn to_array(&self) -> [f64; 6] {
        [
            self.lin.0[0],
            self.lin.0[1],
            self.lin.0[2],
            self.ang.0[0],
            self.ang.0[1],
            self.ang.0[2],
        ]
    }
    #[inline(always)]
    pub fn get(&self, i: usize) -> f64 {
        if i < 3 {
            self.lin.0[i]
        } else {
            self.ang.0[i - 3]
        }
    }
    #[inline(always)]
    pub fn scale(&self, s: f64) -> Force {
        Force {
            lin: self.lin * s,
            ang: self.ang * s,
        }
    }
}
impl Add for Force {
    type Output = Force;
    #[inline(always)]
    fn add(self, o: Force) -> Force {
        Force {
            lin: self.lin + o.lin,
            ang: self.ang + o.ang,
        }
    }
}
impl Sub for Force {
    type Output = Force;
    #[inline(always)]
    fn sub(self, o: Force) -> Force {
        Force {
            lin: self.lin - o.lin,
            ang: self.ang - o.ang,
        }
    }
}
impl AddAssign for Force {
    #[inline(always)]
    fn add_assign(&mut self, o: Force) {
        self.lin += o.lin;
        self.ang += o.ang;
    }
}
impl SubAssign for Force {
    #[inline(always)]
    fn sub_assign(&mut self, o: Force) {
        self.lin -= o.lin;
        self.ang -= o.ang;
    }
}

/// Rigid-body inertia: mass, centre of mass and rotational inertia about the centre of mass,
/// all in the frame it is expressed in (Pinocchio's `Inertia`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Inertia {
    pub mass: f64,
    pub com: Vec3,
    pub inertia: Mat3,
}

impl Inertia {
    pub const ZERO: Inertia = Inertia {
        mass: 0.0,
        com: Vec3::ZERO,
        inertia: Mat3::ZERO,
    };
    /// Spatial momentum `I v`.
    #[inline(always)]
    pub fn mul_motion(&self, v: &Motion) -> Force {
        let lin = (v.lin - self.com.cross(v.ang)) * self.mass;
        Force {
            lin,
            ang: self.inertia * v.ang + self.com.cross(lin),
        }
    }
    /// Sum of two inertias expressed in the same frame (parallel-axis theorem).
    pub fn add(&self, o: &Inertia) -> Inertia {
        let m = self.mass + o.mass;
        if m <= 0.0 {
            return Inertia {
                mass: 0.0,
                com: Vec3::ZERO,
                inertia: self.inertia + o.inertia,
            };
        }
        let c = (self.com * self.mass + o.com * o.mass) * (1.0 / m);
        let d1 = self.com - c;
        let d2 = o.com - c;
        // I_c = I1 + I2 + m1 (|d1|² 1 - d1 d1ᵀ) + m2 (...) = I1 + I2 - m1 [d1]² - m2 [d2]².
        let s1 = d1.skew();
        let s2 = d2.skew();
        let inertia =
            self.inertia + o.inertia - (s1 * s1).scale(self.mass) - (s2 * s2).scale(o.mass);
        Inertia {
            mass: m,
            com: c,
            inertia,
        }
    }
    /// 6×6 matrix with `[lin; ang]` ordering.
    pub fn to_mat6(&self) -> Mat6 {
        let mut y = Mat6::ZERO;
        let m = self.mass;
        let c = self.com.skew();
        for i in 0..3 {
            y.0[i][i] = m;
        }
        let mc = c.scale(m);
        // [[m 1, -m[c]], [m[c], I_c - m [c]²]]
        y.set_block(0, 3, &mc.scale(-1.0));
        y.set_block(3, 0, &mc);
        y.set_block(3, 3, &(self.inertia - (c * c).scale(m)));
        y
    }
}

/// A dense 6×6 matrix, row-major, `[lin; ang]` ordering.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mat6(pub [[f64; 6]; 6]);

impl Default for Mat6 {
    fn default() -> Self {
        Mat6::ZERO
    }
}

impl Mat6 {
    pub const ZERO: Mat6 = Mat6([[0.0; 6]; 6]);
    pub fn identity() -> Mat6 {
        let mut m = Mat6::ZERO;
        for i in 0..6 {
            m.0[i][i] = 1.0;
        }
        m
    }
    pub fn set_block(&mut self, r: usize, c: usize, b: &Mat3) {
        for i in 0..3 {
            for j in 0..3 {
                self.0[r + i][c + j] = b.0[i][j];
            }
        }
    }
    pub fn block(&self, r: usize, c: usize) -> Mat3 {
        let mut b = Mat3::ZERO;
        for i in 0..3 {
            for j in 0..3 {
                b.0[i][j] = self.0[r + i][c + j];
            }
        }
        b
    }
    /// `self * v` read as a force.
    #[inline(always)]
    pub fn mul_motion(&self, v: &Motion) -> Force {
        let x = v.to_array();
        let mut r = [0.0; 6];
        for i in 0..6 {
            let row = &self.0[i];
            r[i] = row[0] * x[0]
                + row[1] * x[1]
                + row[2] * x[2]
                + row[3] * x[3]
                + row[4] * x[4]
                + row[5] * x[5];
        }
        Force::from_slice(&r)
    }
    #[inline(always)]
    pub fn mul_array(&self, x: &[f64; 6]) -> [f64; 6] {
        let mut r = [0.0; 6];
        for i in 0..6 {
            let row = &self.0[i];
            r[i] = row[0] * x[0]
                + row[1] * x[1]
                + row[2] * x[2]
                + row[3] * x[3]
                + row[4] * x[4]
                + row[5] * x[5];
        }
        r
    }
    pub fn mul(&self, o: &Mat6) -> Mat6 {
        let mut r = Mat6::ZERO;
        for i in 0..6 {
            for k in 0..6 {
                let a = self.0[i][k];
                for j in 0..6 {
                    r.0[i][j] += a * o.0[k][j];
                }
            }
        }
        r
    }
    pub fn transpose(&self) -> Mat6 {
        let mut r = Mat6::ZERO;
        for i in 0..6 {
            for j in 0..6 {
                r.0[i][j] = self.0[j][i];
            }
        }
        r
    }
    pub fn max_abs(&self) -> f64 {
        self.0.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()))
    }
    /// `X* Y X⁻¹` for the placement `m = aMb` of a symmetric 6×6 inertia-like matrix `Y`
    /// expressed in `b`: the same operator expressed in `a` (used by ABA).
    #[inline]
    pub fn se3_act_symmetric(&self, m: &SE3) -> Mat6 {
        let r = &m.rot;
        let a = self.block(0, 0);
        let b = self.block(0, 3);
        let c = self.block(3, 3);
        // Rotate: R A Rᵀ, R B Rᵀ, R C Rᵀ.
        let rt = r.transpose();
        let a = *r * a * rt;
        let b = *r * b * rt;
        let c = *r * c * rt;
        // Translate by p: A' = A, B' = B - A[p], C' = C + [p]B + ([p]B)ᵀ - [p]A[p].
        let p = m.trans.skew();
        let ap = a * p;
        let b2 = b - ap;
        let pb = p * b;
        let c2 = c + pb + pb.transpose() - p * ap;
        let mut out = Mat6::ZERO;
        out.set_block(0, 0, &a);
        out.set_block(0, 3, &b2);
        out.set_block(3, 0, &b2.transpose());
        out.set_block(3, 3, &c2);
        out
    }
}

/// Rodrigues: `exp([w]×)`.
pub fn exp3(w: Vec3) -> Mat3 {
    let th2 = w.norm_squared();
    let th = th2.sqrt();
    let (a, b) = if th < 1e-4 {
        (
            1.0 - th2 / 6.0 + th2 * th2 / 120.0,
            0.5 - th2 / 24.0 + th2 * th2 / 720.0,
        )
    } else {
        (th.sin() / th, (1.0 - th.cos()) / th2)
    };
    let k = w.skew();
    Mat3::IDENTITY + k.scale(a) + Mat3::skew_mul(w, &k).scale(b)
}

/// Rotation vector of a rotation matrix (angle in [0, π]).
pub fn log3(r: &Mat3) -> Vec3 {
    Quat::from_mat3(r).log()
}

/// Coefficients of the SO(3) left Jacobian: `J_l(w) = 1 + c1 [w] + c2 [w]²` with
/// `c1 = (1 - cos θ)/θ²`, `c2 = (θ - sin θ)/θ³`.
#[inline]
fn so3_jac_coeffs(th2: f64) -> (f64, f64) {
    if th2 < 1e-4 {
        (
            0.5 - th2 / 24.0 + th2 * th2 / 720.0,
            1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0,
        )
    } else {
        let th = th2.sqrt();
        ((1.0 - th.cos()) / th2, (th - th.sin()) / (th2 * th))
    }
}

/// Right Jacobian of SO(3): `d exp(w + δ) = exp(w) exp(Jr δ)`.
pub fn jexp3(w: Vec3) -> Mat3 {
    let (c1, c2) = so3_jac_coeffs(w.norm_squared());
    let k = w.skew();
    Mat3::IDENTITY - k.scale(c1) + Mat3::skew_mul(w, &k).scale(c2)
}

/// Inverse of [`jexp3`].
pub fn jlog3_of_vec(w: Vec3) -> Mat3 {
    let th2 = w.norm_squared();
    let c = if th2 < 1e-4 {
        jlog3_coeff_series(th2)
    } else {
        let th = th2.sqrt();
        jlog3_coeff(th2, th, th.sin(), th.cos())
    };
    let k = w.skew();
    Mat3::IDENTITY + k.scale(0.5) + Mat3::skew_mul(w, &k).scale(c)
}

/// `c` of `J_r⁻¹(w) = 1 + ½ [w] + c [w]²` for small θ² (series).
#[inline]
fn jlog3_coeff_series(th2: f64) -> f64 {
    1.0 / 12.0 + th2 / 720.0 + th2 * th2 / 30240.0
}

/// `c` of `J_r⁻¹(w)` from θ², θ, sin θ, cos θ.
#[inline]
fn jlog3_coeff(th2: f64, th: f64, s: f64, co: f64) -> f64 {
    1.0 / th2 - (1.0 + co) / (2.0 * th * s)
}

/// `exp6`: the placement of the twist `v` (`[lin; ang]`) integrated for unit time.
pub fn exp6(v: &Motion) -> SE3 {
    let w = v.ang;
    let th2 = w.norm_squared();
    let rot = exp3(w);
    // V = 1 + c1 [w] + c2 [w]² (left Jacobian of SO(3)).
    let (c1, c2) = so3_jac_coeffs(th2);
    let wl = w.cross(v.lin);
    let trans = v.lin + wl * c1 + w.cross(wl) * c2;
    SE3 { rot, trans }
}

/// `log6`: the twist whose `exp6` is `m`.
pub fn log6(m: &SE3) -> Motion {
    let w = log3(&m.rot);
    Motion {
        lin: jlog_left3(w) * m.trans,
        ang: w,
    }
}

/// Inverse of the SO(3) left Jacobian.
fn jlog_left3(w: Vec3) -> Mat3 {
    jlog3_of_vec(-w)
}

/// Coefficients (a, b, c) of [`se3_q_left`] for small θ² (series).
#[inline]
fn se3_q_coeffs_series(th2: f64) -> (f64, f64, f64) {
    (
        1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0,
        1.0 / 24.0 - th2 / 720.0 + th2 * th2 / 40320.0,
        1.0 / 120.0 - th2 / 2520.0 + th2 * th2 / 120960.0,
    )
}

/// Coefficients (a, b, c) of [`se3_q_left`] from θ², θ, sin θ, cos θ.
#[inline]
fn se3_q_coeffs(th2: f64, th: f64, s: f64, co: f64) -> (f64, f64, f64) {
    let a = (th - s) / (th2 * th);
    // (θ² + 2 cos θ - 2)/(2θ⁴) = (1 - θ²/2 - cos θ)/θ⁴ with the sign of Barfoot's factor.
    let b = (th2 + 2.0 * co - 2.0) / (2.0 * th2 * th2);
    let c = (2.0 * th - 3.0 * s + th * co) / (2.0 * th2 * th2 * th);
    (a, b, c)
}

/// The `Q` block of the SE(3) left Jacobian (Barfoot), `[lin; ang]` ordering.
fn se3_q_left(rho: Vec3, phi: Vec3) -> Mat3 {
    let th2 = phi.norm_squared();
    let coeffs = if th2 < 1e-4 {
        se3_q_coeffs_series(th2)
    } else {
        let th = th2.sqrt();
        let (s, co) = th.sin_cos();
        se3_q_coeffs(th2, th, s, co)
    };
    se3_q_left_from(rho.skew(), phi, coeffs)
}

/// [`se3_q_left`] from `[ρ]`, `[φ]` and its coefficients.
#[inline]
fn se3_q_left_from(pr: Mat3, phi: Vec3, (a, b, c): (f64, f64, f64)) -> Mat3 {
    // With pp = [φ]×: the products with pp without their zero terms.
    let pprr = Mat3::skew_mul(phi, &pr);
    let rrpp = pr.mul_skew(phi);
    let prp = pprr.mul_skew(phi);
    let ppr = Mat3::skew_mul(phi, &pprr);
    let rpp = rrpp.mul_skew(phi);
    pr.scale(0.5)
        + (pprr + rrpp + prp).scale(a)
        + (ppr + rpp - prp.scale(3.0)).scale(b)
        + (prp.mul_skew(phi) + Mat3::skew_mul(phi, &prp)).scale(c)
}

/// Right Jacobian of SE(3) at `v`: `exp6(v + δ) ≈ exp6(v) exp6(Jexp6(v) δ)`.
pub fn jexp6(v: &Motion) -> Mat6 {
    // Jr(ξ) = Jl(-ξ).
    let jr = jexp3(v.ang);
    let q = se3_q_left(-v.lin, -v.ang);
    let mut out = Mat6::ZERO;
    out.set_block(0, 0, &jr);
    out.set_block(0, 3, &q);
    out.set_block(3, 3, &jr);
    out
}

/// Inverse of [`jexp6`] at `log6(m)`. The same arithmetic as composing [`log6`],
/// [`jlog3_of_vec`] and [`se3_q_left`], with θ's sine and cosine and `[w]²` computed once.
pub fn jlog6(m: &SE3) -> Mat6 {
    let (ji, tr) = jlog6_blocks(m);
    let mut out = Mat6::ZERO;
    out.set_block(0, 0, &ji);
    out.set_block(0, 3, &tr);
    out.set_block(3, 3, &ji);
    out
}

/// The blocks of [`jlog6`]`(m) = [[A, B], [0, A]]` as `(A, B)`.
pub fn jlog6_blocks(m: &SE3) -> (Mat3, Mat3) {
    let w = log3(&m.rot);
    let th2 = w.norm_squared();
    let (cj, cq) = if th2 < 1e-4 {
        (jlog3_coeff_series(th2), se3_q_coeffs_series(th2))
    } else {
        let th = th2.sqrt();
        let (s, co) = th.sin_cos();
        (jlog3_coeff(th2, th, s, co), se3_q_coeffs(th2, th, s, co))
    };
    // J_r⁻¹(w) = 1 + ½[w] + c[w]²; log6's J_l⁻¹(w) = J_r⁻¹(−w) = 1 − ½[w] + c[w]².
    let k = w.skew();
    let k2c = Mat3::skew_mul(w, &k).scale(cj);
    let half = k.scale(0.5);
    let ji = Mat3::IDENTITY + half + k2c;
    let lin = (Mat3::IDENTITY - half + k2c) * m.trans;
    let q = se3_q_left_from((-lin).skew(), -w, cq);
    let tr = (ji * q * ji).scale(-1.0);
    (ji, tr)
}
