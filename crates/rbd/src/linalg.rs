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
/// Returns the index of the first non-positive (or numerically zero) pivot on failure.
pub fn cholesky_in_place(a: &mut [f64], n: usize) -> Result<(), usize> {
    debug_assert!(a.len() >= n * n);
    for j in 0..n {
        let diag = a[j * n + j];
        let mut d = diag;
        for k in 0..j {
            let l = a[k * n + j];
            d -= l * l;
        }
        // A pivot lost to cancellation (relative to its diagonal) means numerical singularity.
        if !(d > 1e-13 * diag.abs()) {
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

/// Tree-sparse factorization `M = Lᵀ L` (Featherstone's LTL) of the full symmetric
/// column-major `n × n` buffer `a`, in place: `L[k][i]` (i an ancestor dof of k) is stored at
/// row k, column i. Eliminating from the leaves produces no fill-in outside the ancestor
/// pattern given by `parent` (`usize::MAX` = none). Returns the first non-positive pivot.
pub fn ltl_in_place(
    a: &mut [f64],
    n: usize,
    parent: &[usize],
    dinv: &mut [f64],
) -> Result<(), usize> {
    const NONE: usize = usize::MAX;
    for k in (0..n).rev() {
        let d = a[k * n + k];
        if !(d > 0.0) {
            return Err(k);
        }
        let lkk = d.sqrt();
        a[k * n + k] = lkk;
        let inv = 1.0 / lkk;
        // Reciprocal pivots keep divisions out of the solves' dependency chains.
        dinv[k] = inv;
        let mut i = parent[k];
        while i != NONE {
            a[i * n + k] *= inv;
            i = parent[i];
        }
        let mut i = parent[k];
        while i != NONE {
            let lki = a[i * n + k];
            let mut j = i;
            while j != NONE {
                a[j * n + i] -= lki * a[j * n + k];
                j = parent[j];
            }
            i = parent[i];
        }
    }
    Ok(())
}

/// Solves `Lᵀ y = b` in place for the factor of [`ltl_in_place`]. Zero entries (dofs off the
/// support of a contact Jacobian column) are skipped.
pub fn ltl_solve_lt(l: &[f64], n: usize, parent: &[usize], dinv: &[f64], x: &mut [f64]) {
    for i in (0..n).rev() {
        if x[i] == 0.0 {
            continue;
        }
        let yi = x[i] * dinv[i];
        x[i] = yi;
        let mut j = parent[i];
        while j != usize::MAX {
            x[j] -= l[j * n + i] * yi;
            j = parent[j];
        }
    }
}

/// Solves `L x = y` in place for the factor of [`ltl_in_place`].
pub fn ltl_solve_l(l: &[f64], n: usize, parent: &[usize], dinv: &[f64], x: &mut [f64]) {
    for i in 0..n {
        let mut s = x[i];
        let mut j = parent[i];
        while j != usize::MAX {
            s -= l[j * n + i] * x[j];
            j = parent[j];
        }
        x[i] = s * dinv[i];
    }
}

/// Solves `M x = b` with `M = Lᵀ L`.
pub fn ltl_solve(l: &[f64], n: usize, parent: &[usize], dinv: &[f64], x: &mut [f64]) {
    ltl_solve_lt(l, n, parent, dinv, x);
    ltl_solve_l(l, n, parent, dinv, x);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ltl_factorizes_a_tree_matrix() {
        // Dofs 0-1 a base chain, 2 and 3 on two branches of 1: 3 and 2 never couple.
        let parent = [usize::MAX, 0, 1, 1];
        let m = [
            [4.0, 1.0, 0.5, 0.3],
            [1.0, 3.0, 0.2, 0.4],
            [0.5, 0.2, 2.0, 0.0],
            [0.3, 0.4, 0.0, 1.5],
        ];
        let n = 4;
        let mut a = vec![0.0; 16];
        for c in 0..n {
            for r in 0..n {
                a[c * n + r] = m[r][c];
            }
        }
        let mut dinv = [0.0; 4];
        ltl_in_place(&mut a, n, &parent, &mut dinv).unwrap();
        let b = [1.0, -2.0, 0.0, 3.0];
        let mut x = b;
        ltl_solve(&a, n, &parent, &dinv, &mut x);
        for r in 0..n {
            let mx: f64 = (0..n).map(|c| m[r][c] * x[c]).sum();
            assert!((mx - b[r]).abs() < 1e-14, "row {r}: {mx} vs {}", b[r]);
        }
        let mut bad = a.clone();
        bad[3 * n + 3] = -1.0;
        assert_eq!(ltl_in_place(&mut bad, n, &parent, &mut dinv), Err(3));
    }
}
