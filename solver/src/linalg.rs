//! Small dense linear algebra for the fast optimiser: symmetric positive definite solves of a few unknowns
//! (the 4 of a vertex, the 9 SH coefficients) and the leading eigenvector of a symmetric 3×3 matrix.

/// Solves `a x = b` for a symmetric positive definite `a` by Cholesky; `None` when `a` is not (numerically)
/// positive definite.
///
/// ```
/// use hlr_solver::linalg::solve_spd;
/// let x = solve_spd([[4.0, 1.0], [1.0, 3.0]], [1.0, 2.0]).unwrap();
/// assert!((4.0 * x[0] + x[1] - 1.0).abs() < 1e-12 && (x[0] + 3.0 * x[1] - 2.0).abs() < 1e-12);
/// assert!(solve_spd([[1.0, 2.0], [2.0, 1.0]], [1.0, 1.0]).is_none());
/// ```
pub fn solve_spd<const N: usize>(a: [[f64; N]; N], b: [f64; N]) -> Option<[f64; N]> {
    let l = cholesky(a)?;
    let x = solve_with_factor(&l, b);
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The inverse of a symmetric positive definite matrix (one Cholesky factorisation, then `N` pairs of
/// triangular solves); `None` when it is not (numerically) positive definite.
///
/// ```
/// use hlr_solver::linalg::inverse_spd;
/// let m = inverse_spd([[2.0, 0.0], [0.0, 4.0]]).unwrap();
/// assert!((m[0][0] - 0.5).abs() < 1e-15 && (m[1][1] - 0.25).abs() < 1e-15 && m[0][1] == 0.0);
/// ```
pub fn inverse_spd<const N: usize>(a: [[f64; N]; N]) -> Option<[[f64; N]; N]> {
    let l = cholesky(a)?;
    let mut inv = [[0.0; N]; N];
    for k in 0..N {
        let mut e = [0.0; N];
        e[k] = 1.0;
        let x = solve_with_factor(&l, e);
        for i in 0..N {
            inv[i][k] = x[i];
        }
    }
    inv.iter().flatten().all(|v| v.is_finite()).then_some(inv)
}

/// The lower Cholesky factor of `a`, `None` when `a` is not (numerically) positive definite.
fn cholesky<const N: usize>(a: [[f64; N]; N]) -> Option<[[f64; N]; N]> {
    let mut l = [[0.0f64; N]; N];
    let scale = (0..N).map(|i| a[i][i].abs()).fold(0.0, f64::max);
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    for i in 0..N {
        for j in 0..=i {
            let s = a[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>();
            if i == j {
                if s <= 1e-14 * scale {
                    return None;
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    Some(l)
}

/// Solves `L Lᵀ x = b` for a lower Cholesky factor `L`.
fn solve_with_factor<const N: usize>(l: &[[f64; N]; N], b: [f64; N]) -> [f64; N] {
    let mut y = [0.0; N];
    for i in 0..N {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i][k] * y[k];
        }
        y[i] = s / l[i][i];
    }
    let mut x = [0.0; N];
    for i in (0..N).rev() {
        let mut s = y[i];
        for k in i + 1..N {
            s -= l[k][i] * x[k];
        }
        x[i] = s / l[i][i];
    }
    x
}

/// The unit eigenvector of the largest eigenvalue of a symmetric positive semi-definite 3×3 matrix, by
/// power iteration from `start` (which must not be orthogonal to it; the result has the sign that makes
/// its dot product with `start` non-negative). `None` for the zero matrix.
///
/// ```
/// use hlr_solver::linalg::leading_eigenvector;
/// let e = leading_eigenvector([[2.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 1.0]], [1.0, 1.0, 1.0]).unwrap();
/// assert!((e[1] - 1.0).abs() < 1e-9 && e[0].abs() < 1e-6 && e[2].abs() < 1e-6);
/// ```
pub fn leading_eigenvector(m: [[f64; 3]; 3], start: [f64; 3]) -> Option<[f64; 3]> {
    let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let mut v = start;
    let n0 = norm(v);
    if n0.is_nan() || n0 <= 0.0 {
        return None;
    }
    v = v.map(|x| x / n0);
    for _ in 0..500 {
        let w = [0, 1, 2].map(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2]);
        let n = norm(w);
        if !(n > 0.0 && n.is_finite()) {
            return None;
        }
        let w = w.map(|x| x / n);
        let change = norm([w[0] - v[0], w[1] - v[1], w[2] - v[2]]);
        v = w;
        if change < 1e-13 {
            break;
        }
    }
    let sign = if v[0] * start[0] + v[1] * start[1] + v[2] * start[2] < 0.0 {
        -1.0
    } else {
        1.0
    };
    Some(v.map(|x| x * sign))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn spd_solve_inverts_gram_matrices(vals in proptest::collection::vec(-1.0f64..1.0, 16), rhs in proptest::collection::vec(-1.0f64..1.0, 4)) {
            // A = BᵀB + I is symmetric positive definite.
            let mut a = [[0.0; 4]; 4];
            for i in 0..4 {
                for j in 0..4 {
                    a[i][j] = (0..4).map(|k| vals[k * 4 + i] * vals[k * 4 + j]).sum::<f64>();
                }
                a[i][i] += 1.0;
            }
            let b = [rhs[0], rhs[1], rhs[2], rhs[3]];
            let x = solve_spd(a, b).unwrap();
            for i in 0..4 {
                let r: f64 = (0..4).map(|j| a[i][j] * x[j]).sum::<f64>() - b[i];
                prop_assert!(r.abs() < 1e-9);
            }
        }
    }

    #[test]
    fn leading_eigenvector_of_a_rank_one_matrix_is_its_direction() {
        let u = [0.6, 0.0, 0.8];
        let m = [0, 1, 2].map(|r| [0, 1, 2].map(|c| 3.0 * u[r] * u[c]));
        let e = leading_eigenvector(m, [1.0, 1.0, 1.0]).unwrap();
        assert!((e[0] - 0.6).abs() < 1e-9 && e[1].abs() < 1e-9 && (e[2] - 0.8).abs() < 1e-9);
        assert!(leading_eigenvector([[0.0; 3]; 3], [1.0, 0.0, 0.0]).is_none());
    }
}
