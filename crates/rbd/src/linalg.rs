//! Small allocation-free dense kernels on column-major buffers.

use faer::Mat;

/// Copies the lower triangle (and diagonal) of `m` into the column-major buffer `out`.
pub fn copy_lower(m: &Mat<f64>, out: &mut [f64]) {
    let n = m.nrows();
    for c in 0..n {
        for r in c..n {
            out[c * n + r] = m[(r, c)];
        }
    }
}

/// In-place Cholesky `A = L Lᵀ` of the lower triangle of the column-major `n × n` buffer `a`.
/// Returns the index of the first non-positive pivot on failure.
pub fn cholesky_in_place(a: &mut [f64], n: usize) -> Result<(), usize> {
    debug_assert!(a.len() >= n * n);
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            let l = a[k * n + j];
            d -= l * l;
        }
        if !(d > 0.0) {
            return Err(j);
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        let inv = 1.0 / d;
        for i in j + 1..n {
            let mut s = a[j * n + i];
            for k in 0..j {
                s -= a[k * n + i] * a[k * n + j];
            }
            a[j * n + i] = s * inv;
        }
    }
    Ok(())
}

/// Solves `L y = b` in place.
pub fn solve_lower(l: &[f64], n: usize, x: &mut [f64]) {
    for i in 0..n {
        let mut s = x[i];
        for k in 0..i {
            s -= l[k * n + i] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
}

/// Solves `Lᵀ y = b` in place.
pub fn solve_lower_transpose(l: &[f64], n: usize, x: &mut [f64]) {
    for i in (0..n).rev() {
        let mut s = x[i];
        for k in i + 1..n {
            s -= l[i * n + k] * x[k];
        }
        x[i] = s / l[i * n + i];
    }
}

/// Solves `L Lᵀ y = b` in place.
pub fn cholesky_solve(l: &[f64], n: usize, x: &mut [f64]) {
    solve_lower(l, n, x);
    solve_lower_transpose(l, n, x);
}

/// Inverse of a symmetric positive definite 6×6 matrix (row-major) via Cholesky.
pub fn inverse_spd6(a: &[[f64; 6]; 6], out: &mut [f64; 36]) -> Result<(), usize> {
    let mut l = [0.0; 36];
    for c in 0..6 {
        for r in 0..6 {
            l[c * 6 + r] = a[r][c];
        }
    }
    cholesky_in_place(&mut l, 6)?;
    for c in 0..6 {
        let mut x = [0.0; 6];
        x[c] = 1.0;
        cholesky_solve(&l, 6, &mut x);
        for r in 0..6 {
            out[r * 6 + c] = x[r];
        }
    }
    Ok(())
}
