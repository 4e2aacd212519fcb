//! Vector kernels whose sums every method shares (the order of their additions is part
//! of the results: bit for bit, runs depend on it).

pub(crate) fn sq(v: &[f64]) -> f64 {
    dot(v, v)
}

/// `a . b` with eight partial sums, which the compiler can keep in vector registers (a
/// single running sum is one chain of dependent additions).
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 8];
    let (ca, ra) = (a.chunks_exact(8), a.chunks_exact(8).remainder());
    let rb = b.chunks_exact(8).remainder();
    for (x, y) in ca.zip(b.chunks_exact(8)) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f64>() + tail
}

pub(crate) fn scaled_norm(v: &[f64], scale: &[f64]) -> f64 {
    // The same partial sums as `dot`, without allocating the scaled vector.
    let n = v.len().min(scale.len());
    let (v, scale) = (&v[..n], &scale[..n]);
    let mut acc = [0.0f64; 8];
    for (x, s) in v.chunks_exact(8).zip(scale.chunks_exact(8)) {
        for l in 0..8 {
            let y = x[l] * s[l];
            acc[l] += y * y;
        }
    }
    let tail: f64 = v
        .chunks_exact(8)
        .remainder()
        .iter()
        .zip(scale.chunks_exact(8).remainder())
        .map(|(a, s)| (a * s) * (a * s))
        .sum();
    (acc.iter().sum::<f64>() + tail).sqrt()
}

#[cfg(test)]
mod tests {
    use super::super::noise;
    use super::*;

    #[test]
    fn dot_matches_the_plain_sum() {
        for n in [0, 1, 7, 8, 9, 1023, 5000] {
            let (a, b) = (noise(n, 1), noise(n, 2));
            let plain: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert!(
                (dot(&a, &b) - plain).abs() <= 1e-12 * (1.0 + plain.abs()),
                "n = {n}"
            );
            // The scaled norm sums exactly as `dot` of the scaled vector with itself.
            let scaled: Vec<f64> = a.iter().zip(&b).map(|(x, s)| x * s).collect();
            assert_eq!(scaled_norm(&a, &b), sq(&scaled).sqrt(), "n = {n}");
        }
    }
}
