//! GMRES without restart.

use super::orthogonalise::orthogonalise;
use super::vector::sq;
use crate::error::Result;

/// GMRES (no restart) for `A x = b` from `x = 0`, until `|b - A x| <= tol |b|` or
/// `max_iter` Krylov vectors. Returns `x`, the iterations used and the relative
/// residual `|b - A x| / |b|` reached.
pub(crate) fn gmres(
    matvec: &mut dyn FnMut(&[f64]) -> Result<Vec<f64>>,
    b: &[f64],
    tol: f64,
    max_iter: usize,
) -> Result<(Vec<f64>, usize, f64)> {
    let n = b.len();
    let beta = sq(b).sqrt();
    if beta == 0.0 || !beta.is_finite() {
        return Ok((vec![0.0; n], 0, 0.0));
    }
    let mut v: Vec<Vec<f64>> = vec![b.iter().map(|x| x / beta).collect()];
    let mut h: Vec<Vec<f64>> = Vec::new(); // columns, length j + 2
    let mut cs: Vec<f64> = Vec::new();
    let mut sn: Vec<f64> = Vec::new();
    let mut g = vec![beta];
    let mut k = 0;
    while k < max_iter {
        let mut w = matvec(&v[k])?;
        let mut col = vec![0.0; k + 2];
        orthogonalise(&mut w, &v, &mut col);
        let norm = sq(&w).sqrt();
        col[k + 1] = norm;
        for i in 0..k {
            let t = cs[i] * col[i] + sn[i] * col[i + 1];
            col[i + 1] = -sn[i] * col[i] + cs[i] * col[i + 1];
            col[i] = t;
        }
        let r = (col[k] * col[k] + col[k + 1] * col[k + 1]).sqrt();
        let (c, s) = if r == 0.0 {
            (1.0, 0.0)
        } else {
            (col[k] / r, col[k + 1] / r)
        };
        cs.push(c);
        sn.push(s);
        col[k] = r;
        col[k + 1] = 0.0;
        g.push(-s * g[k]);
        g[k] *= c;
        h.push(col);
        k += 1;
        if g[k].abs() <= tol * beta || norm <= 1e-300 || !norm.is_finite() {
            break;
        }
        v.push(w.iter().map(|x| x / norm).collect());
    }
    // Back substitution.
    let mut y = vec![0.0; k];
    for i in (0..k).rev() {
        let mut s = g[i];
        for j in i + 1..k {
            s -= h[j][i] * y[j];
        }
        y[i] = if h[i][i] != 0.0 { s / h[i][i] } else { 0.0 };
    }
    let mut x = vec![0.0; n];
    for (j, yj) in y.iter().enumerate() {
        for (xi, vi) in x.iter_mut().zip(&v[j]) {
            *xi += yj * vi;
        }
    }
    Ok((x, k, g[k].abs() / beta))
}

#[cfg(test)]
mod tests {
    use nalgebra::{DMatrix, DVector};

    use super::super::noise;
    use super::*;
    use crate::error::Error;

    /// A nonsymmetric, well-conditioned `n x n` matrix.
    fn matrix(n: usize) -> DMatrix<f64> {
        let r = noise(n * n, 7);
        DMatrix::from_fn(n, n, |i, j| r[i * n + j] + if i == j { 3.0 } else { 0.0 })
    }

    fn product(a: &DMatrix<f64>, x: &[f64]) -> Vec<f64> {
        (a * DVector::from_column_slice(x)).as_slice().to_vec()
    }

    #[test]
    fn gmres_solves_a_small_system_as_a_dense_solve_does() {
        let n = 7;
        let a = matrix(n);
        let b = noise(n, 8);
        let dense = a
            .clone()
            .lu()
            .solve(&DVector::from_column_slice(&b))
            .unwrap();
        let mut calls = 0;
        let mut matvec = |v: &[f64]| -> Result<Vec<f64>> {
            calls += 1;
            Ok(product(&a, v))
        };
        let (x, iterations, residual) = gmres(&mut matvec, &b, 1e-14, n).unwrap();
        assert!(
            iterations <= n && calls == iterations,
            "{iterations} iterations"
        );
        assert!(residual <= 1e-13, "residual {residual:e}");
        let err = x
            .iter()
            .zip(dense.iter())
            .fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
        assert!(
            err <= 1e-12 * dense.amax(),
            "x differs from the dense solve by {err:e}"
        );
    }

    #[test]
    fn gmres_stops_at_its_tolerance_and_reports_the_true_residual() {
        let n = 40;
        let a = matrix(n);
        let b = noise(n, 9);
        let mut matvec = |v: &[f64]| -> Result<Vec<f64>> { Ok(product(&a, v)) };
        let (x, iterations, residual) = gmres(&mut matvec, &b, 1e-3, n).unwrap();
        assert!(iterations < n, "{iterations} iterations to 1e-3");
        assert!(residual <= 1e-3, "residual {residual:e}");
        // The residual GMRES reports is that of the x it returns.
        let ax = product(&a, &x);
        let left: Vec<f64> = b.iter().zip(&ax).map(|(p, q)| p - q).collect();
        let true_residual = sq(&left).sqrt() / sq(&b).sqrt();
        assert!(
            (true_residual - residual).abs() <= 1e-10,
            "reported {residual:e}, true {true_residual:e}"
        );
        // Fewer Krylov vectors than needed: the budget ends it.
        let (_, iterations, residual) = gmres(&mut matvec, &b, 1e-14, 3).unwrap();
        assert_eq!(iterations, 3);
        assert!(residual > 1e-3);
    }

    #[test]
    fn gmres_of_a_zero_right_hand_side_is_zero_and_a_failed_product_is_an_error() {
        let mut never = |_: &[f64]| -> Result<Vec<f64>> { unreachable!("no product needed") };
        let (x, iterations, residual) = gmres(&mut never, &[0.0; 5], 1e-10, 5).unwrap();
        assert_eq!((x, iterations, residual), (vec![0.0; 5], 0, 0.0));
        let mut failing =
            |_: &[f64]| -> Result<Vec<f64>> { Err(Error::Invariant("matvec failed".into())) };
        let e = gmres(&mut failing, &[1.0, 2.0], 1e-10, 2).unwrap_err();
        assert!(
            matches!(e, Error::Invariant(ref m) if m == "matvec failed"),
            "{e}"
        );
    }
}
