//! Anderson acceleration of a fixed-point map.

use std::collections::VecDeque;

use nalgebra::{DMatrix, DVector};

/// Anderson acceleration (type II, Walker and Ni 2011) of a fixed-point map with
/// residual `f(w) = G(w) - w`.
#[derive(Debug)]
pub(crate) struct Anderson {
    pub(crate) depth: usize,
    dw: VecDeque<Vec<f64>>,
    df: VecDeque<Vec<f64>>,
    last: Option<(Vec<f64>, Vec<f64>)>,
}

impl Anderson {
    pub(crate) fn new(depth: usize) -> Self {
        Self {
            depth,
            dw: VecDeque::new(),
            df: VecDeque::new(),
            last: None,
        }
    }

    /// Adds the iterate `w` and its step `f` to the history without forming a step.
    pub(crate) fn remember(&mut self, w: &[f64], f: &[f64]) {
        if let Some((lw, lf)) = self.last.take() {
            self.dw
                .push_back(w.iter().zip(&lw).map(|(a, b)| a - b).collect());
            self.df
                .push_back(f.iter().zip(&lf).map(|(a, b)| a - b).collect());
            if self.dw.len() > self.depth {
                self.dw.pop_front();
                self.df.pop_front();
            }
        }
        self.last = Some((w.to_vec(), f.to_vec()));
    }

    /// Adds `(w, f)` to the history and returns the Anderson step from `w`.
    pub(crate) fn next(&mut self, w: &[f64], f: &[f64], scale: &[f64]) -> Vec<f64> {
        self.remember(w, f);
        let mut out: Vec<f64> = w.iter().zip(f).map(|(a, b)| a + b).collect();
        let m = self.df.len();
        if m == 0 {
            return out;
        }
        // min |S (f - DF gamma)| with the scaling S (positions and prices in comparable
        // units), by QR.
        let n = f.len();
        let dfm = DMatrix::from_fn(n, m, |r, c| self.df[c][r] * scale[r]);
        let rhs = DVector::from_iterator(n, f.iter().zip(scale).map(|(v, s)| v * s));
        let qr = dfm.qr();
        let r = qr.r();
        let mut qtb = rhs;
        qr.q_tr_mul(&mut qtb);
        // Drop columns that make R near singular.
        let rmax = (0..m).fold(0.0f64, |a, i| a.max(r[(i, i)].abs()));
        let mut gamma = DVector::zeros(m);
        for i in (0..m).rev() {
            if r[(i, i)].abs() <= 1e-12 * rmax {
                gamma[i] = 0.0;
                continue;
            }
            let mut s = qtb[i];
            for j in i + 1..m {
                s -= r[(i, j)] * gamma[j];
            }
            gamma[i] = s / r[(i, i)];
        }
        if gamma.iter().any(|g| !g.is_finite()) {
            self.dw.clear();
            self.df.clear();
            return out;
        }
        for c in 0..m {
            let g = gamma[c];
            for i in 0..n {
                out[i] -= g * (self.dw[c][i] + self.df[c][i]);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::{noise, sq};
    use super::*;

    /// The linear contraction `G(w) = M w + c`, `M` upper bidiagonal with spectral radius
    /// 0.95 (plain iteration gains a factor 0.95 per step), and its fixed point.
    struct Linear {
        m: DMatrix<f64>,
        c: DVector<f64>,
        fixed: DVector<f64>,
    }

    impl Linear {
        fn new(n: usize) -> Self {
            let m = DMatrix::from_fn(n, n, |i, j| match j as isize - i as isize {
                0 => 0.95 - 0.04 * i as f64,
                1 => 0.05,
                _ => 0.0,
            });
            let c = DVector::from_vec(noise(n, 3));
            let fixed = (DMatrix::identity(n, n) - &m).lu().solve(&c).unwrap();
            Self { m, c, fixed }
        }

        /// `f(w) = G(w) - w`.
        fn step(&self, w: &[f64]) -> Vec<f64> {
            let g = &self.m * DVector::from_column_slice(w) + &self.c;
            g.iter().zip(w).map(|(a, b)| a - b).collect()
        }

        fn error(&self, w: &[f64]) -> f64 {
            let d: Vec<f64> = w
                .iter()
                .zip(self.fixed.iter())
                .map(|(a, b)| a - b)
                .collect();
            sq(&d).sqrt() / self.fixed.norm()
        }
    }

    #[test]
    fn anderson_finds_the_fixed_point_of_a_linear_map_in_about_n_steps() {
        let n = 8;
        let map = Linear::new(n);
        let scale = vec![1.0; n];
        let mut anderson = Anderson::new(n);
        let (mut w, mut plain) = (vec![0.0; n], vec![0.0; n]);
        for _ in 0..n + 2 {
            let f = map.step(&w);
            w = anderson.next(&w, &f, &scale);
            let f = map.step(&plain);
            plain = plain.iter().zip(&f).map(|(a, b)| a + b).collect();
        }
        // With a history as deep as the dimension, Anderson on a linear map is GMRES on
        // `(M - I) w = -c`: exact after n + 1 steps, where plain iteration has gained
        // 0.95^10.
        assert!(map.error(&w) <= 1e-9, "Anderson: error {:e}", map.error(&w));
        assert!(
            map.error(&plain) > 0.3,
            "plain: error {:e}",
            map.error(&plain)
        );
    }

    #[test]
    fn anderson_keeps_only_its_depth_and_its_first_step_is_the_plain_one() {
        let n = 6;
        let map = Linear::new(n);
        let scale = vec![1.0; n];
        let mut anderson = Anderson::new(2);
        let w0 = vec![0.0; n];
        let f0 = map.step(&w0);
        // No history yet: `w + f`.
        assert_eq!(anderson.next(&w0, &f0, &scale), f0);
        let mut w = f0;
        for _ in 0..5 {
            let f = map.step(&w);
            w = anderson.next(&w, &f, &scale);
            assert!(anderson.dw.len() <= 2 && anderson.df.len() == anderson.dw.len());
        }
        assert_eq!(anderson.dw.len(), 2);
        // A shallow history still accelerates: better than six plain steps.
        let mut plain = vec![0.0; n];
        for _ in 0..6 {
            let f = map.step(&plain);
            plain = plain.iter().zip(&f).map(|(a, b)| a + b).collect();
        }
        assert!(map.error(&w) < map.error(&plain));
    }
}
