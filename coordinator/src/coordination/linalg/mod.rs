//! The numerical kernels of the coordination methods, pure (no rounds, no I/O): vector
//! sums, orthogonalisation, GMRES and Anderson acceleration.

mod anderson;
mod gmres;
mod orthogonalise;
mod vector;

pub(crate) use anderson::Anderson;
pub(crate) use gmres::gmres;
pub(crate) use vector::{scaled_norm, sq};

/// A deterministic pseudo-random vector in [-0.5, 0.5).
#[cfg(test)]
pub(crate) fn noise(n: usize, seed: u64) -> Vec<f64> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        })
        .collect()
}
