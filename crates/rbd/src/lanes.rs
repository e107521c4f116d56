//! Four-lane copies of the spatial arithmetic the derivative sweep uses, for four identical
//! chains (a quadruped's legs) computed side by side: lane l holds chain l's value.
//!
//! Every operation is the lane-wise copy of the scalar one in [`crate::spatial`] and
//! [`crate::kinematics_derivatives`] (the same operations in the same order, no FMA), so each
//! lane gives the scalar code's bits.

use core::ops::{Add, Mul, Neg, Sub};

use crate::kinematics_derivatives::WorldInertia;
use crate::spatial::{Force, Inertia, Mat3, Motion, SE3, Vec3};

/// Four f64 lanes (aligned as one AVX register).
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(32))]
pub(crate) struct F4(pub [f64; 4]);

impl F4 {
    #[inline(always)]
    pub fn splat(x: f64) -> F4 {
        F4([x; 4])
    }
    #[inline(always)]
    pub fn gather(f: impl Fn(usize) -> f64) -> F4 {
        F4([f(0), f(1), f(2), f(3)])
    }
}

impl Add for F4 {
    type Output = F4;
    #[inline(always)]
    fn add(self, o: F4) -> F4 {
        let (a, b) = (self.0, o.0);
        F4([a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3]])
    }
}
impl Sub for F4 {
    type Output = F4;
    #[inline(always)]
    fn sub(self, o: F4) -> F4 {
        let (a, b) = (self.0, o.0);
        F4([a[0] - b[0], a[1] - b[1], a[2] - b[2], a[3] - b[3]])
    }
}
impl Mul for F4 {
    type Output = F4;
    #[inline(always)]
    fn mul(self, o: F4) -> F4 {
        let (a, b) = (self.0, o.0);
        F4([a[0] * b[0], a[1] * b[1], a[2] * b[2], a[3] * b[3]])
    }
}
impl Neg for F4 {
    type Output = F4;
    #[inline(always)]
    fn neg(self) -> F4 {
        let a = self.0;
        F4([-a[0], -a[1], -a[2], -a[3]])
    }
}

/// Lane-wise [`Vec3`].
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct V3(pub [F4; 3]);

impl V3 {
    #[inline(always)]
    pub fn splat(v: Vec3) -> V3 {
        V3([F4::splat(v.0[0]), F4::splat(v.0[1]), F4::splat(v.0[2])])
    }
    #[inline(always)]
    pub fn gather(f: impl Fn(usize) -> Vec3) -> V3 {
        let v = [f(0), f(1), f(2), f(3)];
        let c = |i: usize| F4([v[0].0[i], v[1].0[i], v[2].0[i], v[3].0[i]]);
        V3([c(0), c(1), c(2)])
    }
    #[inline(always)]
    pub fn lane(&self, l: usize) -> Vec3 {
        Vec3([self.0[0].0[l], self.0[1].0[l], self.0[2].0[l]])
    }
    #[inline(always)]
    pub fn dot(self, o: V3) -> F4 {
        self.0[0] * o.0[0] + self.0[1] * o.0[1] + self.0[2] * o.0[2]
    }
    #[inline(always)]
    pub fn cross(self, o: V3) -> V3 {
        let [a0, a1, a2] = self.0;
        let [b0, b1, b2] = o.0;
        V3([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    }
    #[inline(always)]
    pub fn scale(self, s: F4) -> V3 {
        V3([self.0[0] * s, self.0[1] * s, self.0[2] * s])
    }
}
impl Add for V3 {
    type Output = V3;
    #[inline(always)]
    fn add(self, o: V3) -> V3 {
        V3([self.0[0] + o.0[0], self.0[1] + o.0[1], self.0[2] + o.0[2]])
    }
}
impl Sub for V3 {
    type Output = V3;
    #[inline(always)]
    fn sub(self, o: V3) -> V3 {
        V3([self.0[0] - o.0[0], self.0[1] - o.0[1], self.0[2] - o.0[2]])
    }
}

/// Lane-wise [`Mat3`] (row-major).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct M3(pub [[F4; 3]; 3]);

impl M3 {
    #[inline(always)]
    pub fn splat(m: &Mat3) -> M3 {
        let e = |r: usize, c: usize| F4::splat(m.0[r][c]);
        M3([
            [e(0, 0), e(0, 1), e(0, 2)],
            [e(1, 0), e(1, 1), e(1, 2)],
            [e(2, 0), e(2, 1), e(2, 2)],
        ])
    }
    /// [`Mat3::tr_mul_vec`].
    #[inline(always)]
    pub fn tr_mul_vec(&self, v: V3) -> V3 {
        let m = &self.0;
        V3([
            m[0][0] * v.0[0] + m[1][0] * v.0[1] + m[2][0] * v.0[2],
            m[0][1] * v.0[0] + m[1][1] * v.0[1] + m[2][1] * v.0[2],
            m[0][2] * v.0[0] + m[1][2] * v.0[1] + m[2][2] * v.0[2],
        ])
    }
    #[inline(always)]
    pub fn gather(f: impl Fn(usize) -> Mat3) -> M3 {
        let m = [f(0), f(1), f(2), f(3)];
        let e = |r: usize, c: usize| F4([m[0].0[r][c], m[1].0[r][c], m[2].0[r][c], m[3].0[r][c]]);
        M3([
            [e(0, 0), e(0, 1), e(0, 2)],
            [e(1, 0), e(1, 1), e(1, 2)],
            [e(2, 0), e(2, 1), e(2, 2)],
        ])
    }
    #[inline(always)]
    pub fn lane(&self, l: usize) -> Mat3 {
        let m = &self.0;
        let e = |r: usize, c: usize| m[r][c].0[l];
        Mat3([
            [e(0, 0), e(0, 1), e(0, 2)],
            [e(1, 0), e(1, 1), e(1, 2)],
            [e(2, 0), e(2, 1), e(2, 2)],
        ])
    }
    #[inline(always)]
    pub fn mul_vec(&self, v: V3) -> V3 {
        let m = &self.0;
        V3([
            m[0][0] * v.0[0] + m[0][1] * v.0[1] + m[0][2] * v.0[2],
            m[1][0] * v.0[0] + m[1][1] * v.0[1] + m[1][2] * v.0[2],
            m[2][0] * v.0[0] + m[2][1] * v.0[1] + m[2][2] * v.0[2],
        ])
    }
    #[inline(always)]
    pub fn mul(&self, o: &M3) -> M3 {
        let (a, b) = (&self.0, &o.0);
        let mut r = [[F4::default(); 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
            }
        }
        M3(r)
    }
    #[inline(always)]
    pub fn transpose(&self) -> M3 {
        let m = &self.0;
        M3([
            [m[0][0], m[1][0], m[2][0]],
            [m[0][1], m[1][1], m[2][1]],
            [m[0][2], m[1][2], m[2][2]],
        ])
    }
    /// [`Mat3::mul_skew`].
    #[inline(always)]
    pub fn mul_skew(&self, w: V3) -> M3 {
        let [x, y, z] = w.0;
        let a = &self.0;
        let mut r = [[F4::default(); 3]; 3];
        for i in 0..3 {
            r[i] = [
                a[i][1] * z + a[i][2] * -y,
                a[i][0] * -z + a[i][2] * x,
                a[i][0] * y + a[i][1] * -x,
            ];
        }
        M3(r)
    }
    /// [`Mat3::skew_mul`].
    #[inline(always)]
    pub fn skew_mul(w: V3, m: &M3) -> M3 {
        let [x, y, z] = w.0;
        let b = &m.0;
        let mut r = [[F4::default(); 3]; 3];
        for j in 0..3 {
            r[0][j] = -z * b[1][j] + y * b[2][j];
            r[1][j] = z * b[0][j] + -x * b[2][j];
            r[2][j] = -y * b[0][j] + x * b[1][j];
        }
        M3(r)
    }
    /// [`Vec3::skew`].
    #[inline(always)]
    pub fn skew(w: V3) -> M3 {
        let [x, y, z] = w.0;
        let o = F4::splat(0.0);
        M3([[o, -z, y], [z, o, -x], [-y, x, o]])
    }
}
impl Add for M3 {
    type Output = M3;
    #[inline(always)]
    fn add(self, o: M3) -> M3 {
        let mut r = self;
        for i in 0..3 {
            for j in 0..3 {
                r.0[i][j] = r.0[i][j] + o.0[i][j];
            }
        }
        r
    }
}
impl Sub for M3 {
    type Output = M3;
    #[inline(always)]
    fn sub(self, o: M3) -> M3 {
        let mut r = self;
        for i in 0..3 {
            for j in 0..3 {
                r.0[i][j] = r.0[i][j] - o.0[i][j];
            }
        }
        r
    }
}

/// Lane-wise [`Motion`] (also used for forces: the same layout).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Mot {
    pub lin: V3,
    pub ang: V3,
}

impl Mot {
    #[inline(always)]
    pub fn splat(m: Motion) -> Mot {
        Mot {
            lin: V3::splat(m.lin),
            ang: V3::splat(m.ang),
        }
    }
    #[inline(always)]
    pub fn gather_force(f: impl Fn(usize) -> Force) -> Mot {
        let m = [f(0), f(1), f(2), f(3)];
        Mot {
            lin: V3::gather(|l| m[l].lin),
            ang: V3::gather(|l| m[l].ang),
        }
    }
    /// `[lin; ang]`.
    #[inline(always)]
    pub fn to_array(&self) -> [F4; 6] {
        let (a, b) = (self.lin.0, self.ang.0);
        [a[0], a[1], a[2], b[0], b[1], b[2]]
    }
    #[inline(always)]
    pub fn gather(f: impl Fn(usize) -> Motion) -> Mot {
        let m = [f(0), f(1), f(2), f(3)];
        Mot {
            lin: V3::gather(|l| m[l].lin),
            ang: V3::gather(|l| m[l].ang),
        }
    }
    #[inline(always)]
    pub fn lane(&self, l: usize) -> Motion {
        Motion::new(self.lin.lane(l), self.ang.lane(l))
    }
    #[inline(always)]
    pub fn lane_force(&self, l: usize) -> Force {
        Force::new(self.lin.lane(l), self.ang.lane(l))
    }
    /// [`Motion::cross`].
    #[inline(always)]
    pub fn cross(&self, m: &Mot) -> Mot {
        Mot {
            lin: self.ang.cross(m.lin) + self.lin.cross(m.ang),
            ang: self.ang.cross(m.ang),
        }
    }
    /// [`Motion::cross_force`].
    #[inline(always)]
    pub fn cross_force(&self, f: &Mot) -> Mot {
        Mot {
            lin: self.ang.cross(f.lin),
            ang: self.ang.cross(f.ang) + self.lin.cross(f.lin),
        }
    }
    #[inline(always)]
    pub fn scale(&self, s: F4) -> Mot {
        Mot {
            lin: self.lin.scale(s),
            ang: self.ang.scale(s),
        }
    }
}
impl Add for Mot {
    type Output = Mot;
    #[inline(always)]
    fn add(self, o: Mot) -> Mot {
        Mot {
            lin: self.lin + o.lin,
            ang: self.ang + o.ang,
        }
    }
}

impl Sub for Mot {
    type Output = Mot;
    #[inline(always)]
    fn sub(self, o: Mot) -> Mot {
        Mot {
            lin: self.lin - o.lin,
            ang: self.ang - o.ang,
        }
    }
}

/// Lane-wise [`WorldInertia`].
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Wi {
    pub mass: F4,
    pub mc: V3,
    pub io: M3,
}

impl Wi {
    /// [`WorldInertia::from_local`].
    #[inline(always)]
    pub fn from_local(y: [&Inertia; 4], omi: &[SE3; 4]) -> Wi {
        let rot = M3::gather(|l| omi[l].rot);
        let c = rot.mul_vec(V3::gather(|l| y[l].com)) + V3::gather(|l| omi[l].trans);
        let ic = rot.mul(&M3::gather(|l| y[l].inertia)).mul(&rot.transpose());
        let m = F4::gather(|l| y[l].mass);
        let cc = c.dot(c);
        let mut io = ic;
        for a in 0..3 {
            for b in 0..3 {
                io.0[a][b] = io.0[a][b] - m * c.0[a] * c.0[b];
            }
            io.0[a][a] = io.0[a][a] + m * cc;
        }
        Wi {
            mass: m,
            mc: c.scale(m),
            io,
        }
    }
    /// [`WorldInertia::mul_motion`].
    #[inline(always)]
    pub fn mul_motion(&self, x: &Mot) -> Mot {
        Mot {
            lin: x.lin.scale(self.mass) - self.mc.cross(x.ang),
            ang: self.mc.cross(x.lin) + self.io.mul_vec(x.ang),
        }
    }
    /// `self + o` as [`WorldInertia::add_assign`].
    #[inline(always)]
    pub fn add(&self, o: &Wi) -> Wi {
        Wi {
            mass: self.mass + o.mass,
            mc: self.mc + o.mc,
            io: self.io + o.io,
        }
    }
    #[inline(always)]
    pub fn lane(&self, l: usize) -> WorldInertia {
        WorldInertia {
            mass: self.mass.0[l],
            mc: self.mc.lane(l),
            io: self.io.lane(l),
        }
    }
}

/// `b11` of the sweep's Coriolis operator (`hl` is `h.lin`): the same sums as its `new`.
#[inline(always)]
pub(crate) fn coriolis_b11(y: &Wi, ov: &Mot, h: &Mot) -> M3 {
    let (vl, va) = (ov.lin, ov.ang);
    let mc = y.mc;
    let s = F4::splat(2.0) * vl.dot(mc);
    let comm = M3::skew_mul(va, &y.io) - y.io.mul_skew(va);
    let hs = M3::skew(h.ang);
    let mut b = comm - hs;
    for r in 0..3 {
        for c in 0..3 {
            b.0[r][c] = b.0[r][c] - (mc.0[r] * vl.0[c] + vl.0[r] * mc.0[c]);
        }
        b.0[r][r] = b.0[r][r] + s;
    }
    b
}
