//! Orthogonalisation of a new Krylov vector against an orthonormal basis.

use super::vector::{dot, sq};

/// Entries per block of [`orthogonalise`]: a block of `w` (8 KiB) stays in the first
/// cache level while the basis streams past it once.
pub(crate) const ORTHOGONALISE_BLOCK: usize = 1024;

/// Classical Gram–Schmidt of `w` against the orthonormal `basis` (adding the
/// coefficients to `col`), blocked so that each pass reads the basis once, repeated
/// once only if the pass cut `|w|` below `1/sqrt(2)` of what it was (the
/// Daniel–Gragg–Kaufman–Stewart test: "twice is enough"). It replaced modified
/// Gram–Schmidt done twice. Measured at ring-64 (205,056 numbers per vector), where the
/// Krylov basis does not fit in the caches and orthogonalisation is bound by memory
/// reads: alone on 20 vectors 11.0 -> 4.0 ms (one pass) or 7.0 ms (two); within runs,
/// where GMRES near convergence often needs the second pass, 1.0 -> 0.8-0.9 s of a 3.6-
/// 4.6 s coordination. The second pass's coefficients are summed during the first
/// pass's subtraction, block by block, from the basis blocks just read (bit for bit the
/// sums of a separate pass): three reads of the basis where two passes are needed, not
/// four (ring-64 in-process, three alternating runs each, the coordinator's own time
/// 2.18 -> 1.81 s at the median, the same torques to the bit; splitting the vector
/// between two threads gave nothing: the reads are bound by the memory's bandwidth,
/// not by one core).
pub(crate) fn orthogonalise(w: &mut [f64], basis: &[Vec<f64>], col: &mut [f64]) {
    let k = basis.len();
    let before = sq(w).sqrt();
    // First pass: the coefficients, one read of the basis.
    let mut h = vec![0.0; k];
    for (start, chunk) in (0..w.len())
        .step_by(ORTHOGONALISE_BLOCK)
        .zip(w.chunks(ORTHOGONALISE_BLOCK))
    {
        for (hi, v) in h.iter_mut().zip(basis) {
            *hi += dot(chunk, &v[start..start + chunk.len()]);
        }
    }
    // The subtraction, and with it the second pass's coefficients: a block of `w` is
    // final once its own subtraction is done, and the basis blocks it read are still
    // in the cache, so the second pass costs no read of the basis from memory unless
    // its subtraction is needed (the same sums in the same order as a separate pass).
    let mut h2 = vec![0.0; k];
    for (start, chunk) in (0..w.len())
        .step_by(ORTHOGONALISE_BLOCK)
        .zip(w.chunks_mut(ORTHOGONALISE_BLOCK))
    {
        subtract_block(chunk, start, basis, &h);
        for (hi, v) in h2.iter_mut().zip(basis) {
            *hi += dot(chunk, &v[start..start + chunk.len()]);
        }
    }
    for (c, hi) in col.iter_mut().zip(&h) {
        *c += hi;
    }
    let after = sq(w).sqrt();
    if after > std::f64::consts::FRAC_1_SQRT_2 * before {
        return;
    }
    // Second pass.
    for (start, chunk) in (0..w.len())
        .step_by(ORTHOGONALISE_BLOCK)
        .zip(w.chunks_mut(ORTHOGONALISE_BLOCK))
    {
        subtract_block(chunk, start, basis, &h2);
    }
    for (c, hi) in col.iter_mut().zip(&h2) {
        *c += hi;
    }
}

/// `chunk -= sum_i h_i basis_i[start ..]`, the block of `w` that starts at `start`.
fn subtract_block(chunk: &mut [f64], start: usize, basis: &[Vec<f64>], h: &[f64]) {
    let len = chunk.len();
    for (hi, v) in h.iter().zip(basis) {
        for (x, y) in chunk.iter_mut().zip(&v[start..start + len]) {
            *x -= hi * y;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::noise;
    use super::*;

    #[test]
    fn orthogonalise_leaves_w_orthogonal_and_returns_its_coefficients() {
        // An orthonormal basis of 12 vectors, longer than a block, by Gram–Schmidt.
        let n = 3 * ORTHOGONALISE_BLOCK + 17;
        let mut basis: Vec<Vec<f64>> = Vec::new();
        for k in 0..12 {
            let mut v = noise(n, 10 + k);
            let mut c = vec![0.0; basis.len()];
            orthogonalise(&mut v, &basis, &mut c);
            let norm = sq(&v).sqrt();
            v.iter_mut().for_each(|x| *x /= norm);
            basis.push(v);
        }
        for (i, a) in basis.iter().enumerate() {
            for (j, b) in basis.iter().enumerate() {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((dot(a, b) - want).abs() <= 1e-13, "basis {i}.{j}");
            }
        }
        // A general vector, and one almost in the span (the second pass's case).
        let r = noise(n, 99);
        let near: Vec<f64> = basis[0]
            .iter()
            .zip(&basis[5])
            .zip(&r)
            .map(|((a, b), c)| a - 2.0 * b + 1e-9 * c)
            .collect();
        for w0 in [noise(n, 42), near] {
            let mut w = w0.clone();
            let mut col = vec![0.0; basis.len() + 1];
            orthogonalise(&mut w, &basis, &mut col);
            let (scale, left) = (sq(&w0).sqrt(), sq(&w).sqrt());
            for (i, v) in basis.iter().enumerate() {
                // Orthogonal relative to what is left (1e-9 of w0 in the second case:
                // one pass leaves ~1e-8 there, the second pass rounding).
                let c = dot(&w, v) / left;
                assert!(c.abs() <= 1e-12, "w . v{i} / |w| = {c:e}");
                assert!(
                    (col[i] - dot(&w0, v)).abs() <= 1e-13 * scale,
                    "coefficient {i}"
                );
            }
            assert_eq!(col[basis.len()], 0.0);
            // w0 = V col + w.
            for (k, x) in w0.iter().enumerate() {
                let back = w[k] + basis.iter().zip(&col).map(|(v, c)| c * v[k]).sum::<f64>();
                assert!((back - x).abs() <= 1e-13 * scale);
            }
        }
    }
}
