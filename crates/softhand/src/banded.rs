//! Symmetric positive definite banded matrices and their Cholesky factorisation.
//!
//! Storage is the lower band, row by row: entry (i, j) with `i - w <= j <= i` lives at
//! `i * (w + 1) + (w - (i - j))`, so every row is a contiguous slice ending at the diagonal.

use crate::error::{Result, SoftHandError};

/// A symmetric banded matrix of order `n` with half-bandwidth `w`, lower band stored.
#[derive(Debug, Clone, PartialEq)]
pub struct BandMatrix {
    n: usize,
    w: usize,
    data: Vec<f64>,
}

impl BandMatrix {
    /// A zero matrix of order `n` with half-bandwidth `w`.
    pub fn zeros(n: usize, w: usize) -> Self {
        Self {
            n,
            w,
            data: vec![0.0; n * (w + 1)],
        }
    }

    /// Order of the matrix.
    pub fn order(&self) -> usize {
        self.n
    }

    /// Half-bandwidth.
    pub fn half_bandwidth(&self) -> usize {
        self.w
    }

    /// Sets every entry to zero (keeps the allocation).
    pub fn clear(&mut self) {
        self.data.iter_mut().for_each(|x| *x = 0.0);
    }

    #[inline]
    fn idx(&self, i: usize, j: usize) -> usize {
        i * (self.w + 1) + self.w + j - i
    }

    /// Entry (i, j) of the symmetric matrix (zero outside the band).
    pub fn get(&self, i: usize, j: usize) -> f64 {
        let (i, j) = if i >= j { (i, j) } else { (j, i) };
        if i - j > self.w || i >= self.n {
            0.0
        } else {
            self.data[self.idx(i, j)]
        }
    }

    /// Adds `v` to entry (i, j) for `i >= j` (the lower triangle); entries outside the band or
    /// above the diagonal are ignored and reported by returning `false`.
    #[inline]
    pub fn add_lower(&mut self, i: usize, j: usize, v: f64) -> bool {
        if j > i || i - j > self.w || i >= self.n {
            return false;
        }
        let k = self.idx(i, j);
        self.data[k] += v;
        true
    }

    /// `y = A x`.
    pub fn mul_vec(&self, x: &[f64], y: &mut [f64]) {
        let (n, w) = (self.n, self.w);
        y[..n].iter_mut().for_each(|v| *v = 0.0);
        for i in 0..n {
            let j0 = i.saturating_sub(w);
            for j in j0..=i {
                let a = self.data[self.idx(i, j)];
                y[i] += a * x[j];
                if j != i {
                    y[j] += a * x[i];
                }
            }
        }
    }

    /// Factorises in place into `L` with `A = L Lᵀ`.
    ///
    /// Fails with [`SoftHandError::NotPositiveDefinite`] (and leaves the matrix partly
    /// overwritten) when a pivot is not positive or not finite.
    pub fn cholesky_in_place(mut self) -> Result<BandCholesky> {
        self.factor_in_place()?;
        Ok(BandCholesky { l: self })
    }

    /// Overwrites the matrix with its Cholesky factor `L` (reusing the allocation); use
    /// [`BandMatrix::solve_factored`] afterwards. On failure the content is unspecified.
    pub fn factor_in_place(&mut self) -> Result<()> {
        let (n, w) = (self.n, self.w);
        let stride = w + 1;
        for i in 0..n {
            let j0 = i.saturating_sub(w);
            for j in j0..=i {
                // sum over k in [j0, j) of L(i,k) L(j,k); rows i and j both cover k >= j0.
                let mut sum = self.data[i * stride + w + j - i];
                let ri = i * stride + w - i;
                let rj = j * stride + w - j;
                for k in j0..j {
                    sum -= self.data[ri + k] * self.data[rj + k];
                }
                if j == i {
                    if !(sum > 0.0 && sum.is_finite()) {
                        return Err(SoftHandError::NotPositiveDefinite { row: i, pivot: sum });
                    }
                    self.data[ri + i] = sum.sqrt();
                } else {
                    self.data[ri + j] = sum / self.data[rj + j];
                }
            }
        }
        Ok(())
    }

    /// Solves `A x = b` in place with a matrix already overwritten by
    /// [`BandMatrix::factor_in_place`].
    pub fn solve_factored(&self, b: &mut [f64]) {
        band_solve(self, b);
    }
}

/// The Cholesky factor of a [`BandMatrix`].
#[derive(Debug, Clone, PartialEq)]
pub struct BandCholesky {
    l: BandMatrix,
}

impl BandCholesky {
    /// Solves `A x = b` in place (`b` becomes `x`).
    pub fn solve_in_place(&self, b: &mut [f64]) {
        band_solve(&self.l, b);
    }
}

fn band_solve(l: &BandMatrix, b: &mut [f64]) {
    {
        let (n, w) = (l.n, l.w);
        let stride = w + 1;
        let d = &l.data;
        // forward: L y = b
        for i in 0..n {
            let j0 = i.saturating_sub(w);
            let ri = i * stride + w - i;
            let mut s = b[i];
            for k in j0..i {
                s -= d[ri + k] * b[k];
            }
            b[i] = s / d[ri + i];
        }
        // backward: Lᵀ x = y
        for i in (0..n).rev() {
            let ri = i * stride + w - i;
            let xi = b[i] / d[ri + i];
            b[i] = xi;
            let j0 = i.saturating_sub(w);
            for k in j0..i {
                b[k] -= d[ri + k] * xi;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_random_spd_band_system() {
        let (n, w) = (23, 4);
        let mut a = BandMatrix::zeros(n, w);
        // diagonally dominant SPD band matrix with a deterministic pattern
        for i in 0..n {
            for j in i.saturating_sub(w)..=i {
                let v = if i == j {
                    10.0 + i as f64 * 0.1
                } else {
                    ((i * 7 + j * 3) % 5) as f64 * 0.3 - 0.6
                };
                a.add_lower(i, j, v);
            }
        }
        let x_true: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        let mut b = vec![0.0; n];
        a.mul_vec(&x_true, &mut b);
        let chol = a.clone().cholesky_in_place().unwrap();
        chol.solve_in_place(&mut b);
        for (x, t) in b.iter().zip(&x_true) {
            assert!((x - t).abs() < 1e-12, "{x} vs {t}");
        }
        assert!((a.get(3, 5) - a.get(5, 3)).abs() == 0.0);
        assert_eq!(a.get(0, 10), 0.0);
    }

    #[test]
    fn rejects_indefinite() {
        let mut a = BandMatrix::zeros(2, 1);
        a.add_lower(0, 0, 1.0);
        a.add_lower(1, 0, 2.0);
        a.add_lower(1, 1, 1.0);
        assert!(matches!(
            a.cholesky_in_place(),
            Err(SoftHandError::NotPositiveDefinite { row: 1, .. })
        ));
    }
}
