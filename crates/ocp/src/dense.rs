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
        self.reshape(o.r, o.c);
        let n = o.r * o.c;
        self.data[..n].copy_from_slice(&o.data[..n]);
    }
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

/// In-place inverse by Gauss–Jordan elimination with partial pivoting; `work`
/// must have capacity for the same shape. Sizes here are small (≤ ~40).
pub fn invert(a: &mut DMat, work: &mut DMat) -> Result<(), Singular> {
    let n = a.r;
    assert_eq!(a.r, a.c);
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
                    for j in 0..n {
                        let (ac, wc) = (a.at(col, j), work.at(col, j));
                        *a.at_mut(r, j) -= f * ac;
                        *work.at_mut(r, j) -= f * wc;
                    }
                }
            }
        }
    }
    a.copy_from(work);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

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
