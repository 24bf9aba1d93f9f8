//! Symmetric positive-definite banded matrices and their Cholesky factorisation.
//!
//! The whole-trajectory normal equations are banded: with per-frame variables stored
//! contiguously, a smoothness term that couples frames `t` and `t − k` puts non-zeros at most
//! `(k + 1) · n_v − 1` entries off the diagonal. Factorising costs `O(n b²)` instead of `O(n³)`.

/// Lower band of an `n × n` symmetric matrix: `a[i][i − j]` for `0 ≤ i − j ≤ bw`.
#[derive(Debug, Clone)]
pub struct BandedSpd {
    n: usize,
    bw: usize,
    /// Row `i` holds `(bw + 1)` entries: column `i − bw .. = i` (entries before column 0 unused).
    data: Vec<f64>,
}

impl BandedSpd {
    /// An `n × n` zero matrix with `bw` sub-diagonals.
    pub fn zeros(n: usize, bw: usize) -> Self {
        Self {
            n,
            bw,
            data: vec![0.0; n * (bw + 1)],
        }
    }

    /// The dimension `n`.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// The number of sub-diagonals kept.
    pub fn bandwidth(&self) -> usize {
        self.bw
    }

    /// Sets every entry to zero (keeps the allocation).
    pub fn clear(&mut self) {
        self.data.iter_mut().for_each(|v| *v = 0.0);
    }

    #[inline]
    fn idx(&self, i: usize, j: usize) -> usize {
        // Requires j <= i and i - j <= bw.
        i * (self.bw + 1) + (self.bw - (i - j))
    }

    /// Adds `v` to entry `(i, j)` (and by symmetry `(j, i)`).
    ///
    /// # Panics
    /// If `|i − j|` exceeds the bandwidth or an index is out of range (a caller's bug: the
    /// band is fixed by the problem's layout).
    #[inline]
    pub fn add(&mut self, i: usize, j: usize, v: f64) {
        let (i, j) = if i >= j { (i, j) } else { (j, i) };
        assert!(
            i - j <= self.bw && i < self.n,
            "entry ({i}, {j}) outside the band"
        );
        let k = self.idx(i, j);
        self.data[k] += v;
    }

    /// Entry `(i, j)` with `j ≤ i`.
    #[inline]
    pub fn get(&self, i: usize, j: usize) -> f64 {
        let (i, j) = if i >= j { (i, j) } else { (j, i) };
        if i - j > self.bw {
            0.0
        } else {
            self.data[self.idx(i, j)]
        }
    }

    /// `xᵀ A x` (before factorisation).
    pub fn quad_form(&self, x: &[f64]) -> f64 {
        let (n, bw) = (self.n, self.bw);
        let w = bw + 1;
        let mut s = 0.0;
        for i in 0..n {
            let ri = i * w + bw - i;
            let j0 = i.saturating_sub(bw);
            let off = dot(&self.data[ri + j0..ri + i], &x[j0..i]);
            s += x[i] * (2.0 * off + self.data[ri + i] * x[i]);
        }
        s
    }

    /// Replaces row and column `i` by those of the identity (fixes variable `i`).
    pub fn fix_variable(&mut self, i: usize) {
        let lo = i.saturating_sub(self.bw);
        for j in lo..i {
            let k = self.idx(i, j);
            self.data[k] = 0.0;
        }
        let hi = (i + self.bw).min(self.n - 1);
        for r in i + 1..=hi {
            let k = self.idx(r, i);
            self.data[k] = 0.0;
        }
        let k = self.idx(i, i);
        self.data[k] = 1.0;
    }

    /// In-place Cholesky `A = L Lᵀ`; returns false if `A` is not positive definite.
    ///
    /// Right-looking: after column `k` is scaled, each later row `i` of the band gets the
    /// update `A[i][k+1..=i] −= L[i][k] · L[k+1..=i][k]`, a contiguous AXPY against a copy of
    /// column `k` (no reduction chain, so it vectorises).
    pub fn factorize(&mut self) -> bool {
        let (n, bw) = (self.n, self.bw);
        let w = bw + 1;
        let mut col = vec![0.0f64; bw + 1];
        for k in 0..n {
            let rk = k * w + bw - k;
            let d = self.data[rk + k];
            if d.is_nan() || d <= 0.0 || !d.is_finite() {
                return false;
            }
            let l = d.sqrt();
            self.data[rk + k] = l;
            let last = (k + bw).min(n - 1);
            // Scale column k below the diagonal and keep a contiguous copy: col[i − k].
            for i in k + 1..=last {
                let ri = i * w + bw - i;
                self.data[ri + k] /= l;
                col[i - k] = self.data[ri + k];
            }
            for i in k + 1..=last {
                let lik = col[i - k];
                if lik == 0.0 {
                    continue;
                }
                let ri = i * w + bw - i;
                let row = &mut self.data[ri + k + 1..=ri + i];
                let c = &col[1..=i - k];
                for (a, b) in row.iter_mut().zip(c) {
                    *a -= lik * b;
                }
            }
        }
        true
    }

    /// Solves `L Lᵀ x = b` in place after [`Self::factorize`].
    pub fn solve_in_place(&self, b: &mut [f64]) {
        let (n, bw) = (self.n, self.bw);
        let w = bw + 1;
        for i in 0..n {
            let ri = i * w + bw - i;
            let j0 = i.saturating_sub(bw);
            let s = b[i] - dot(&self.data[ri + j0..ri + i], &b[j0..i]);
            b[i] = s / self.data[ri + i];
        }
        for i in (0..n).rev() {
            let mut s = b[i];
            for (r, br) in b.iter().enumerate().take((i + bw + 1).min(n)).skip(i + 1) {
                s -= self.data[r * w + bw - r + i] * br;
            }
            b[i] = s / self.data[i * w + bw];
        }
    }
}

/// Dot product with four independent accumulators (vectorisable).
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let chunks = n / 4;
    for c in 0..chunks {
        for l in 0..4 {
            acc[l] += a[4 * c + l] * b[4 * c + l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for i in 4 * chunks..n {
        s += a[i] * b[i];
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    #[test]
    fn banded_cholesky_solves_like_dense() {
        let (n, bw) = (23, 5);
        let mut dense = DMatrix::<f64>::zeros(n, n);
        let mut band = BandedSpd::zeros(n, bw);
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        for i in 0..n {
            for j in i.saturating_sub(bw)..=i {
                let v = if i == j { 4.0 + rnd() } else { rnd() * 0.5 };
                dense[(i, j)] += v;
                if i != j {
                    dense[(j, i)] += v;
                }
                band.add(i, j, v);
            }
        }
        let b = DVector::from_fn(n, |i, _| (i as f64).sin());
        let expect = dense.clone().cholesky().unwrap().solve(&b);
        let xq = DVector::from_fn(n, |i, _| (i as f64 * 0.7).cos());
        let dense_q = (xq.transpose() * &dense * &xq)[(0, 0)];
        let xs: Vec<f64> = xq.iter().copied().collect();
        assert!((band.quad_form(&xs) - dense_q).abs() < 1e-10);
        assert!(band.factorize());
        let mut x: Vec<f64> = b.iter().copied().collect();
        band.solve_in_place(&mut x);
        for i in 0..n {
            assert!(
                (x[i] - expect[i]).abs() < 1e-12,
                "{i}: {} vs {}",
                x[i],
                expect[i]
            );
        }
    }

    #[test]
    fn indefinite_matrix_is_reported() {
        let mut band = BandedSpd::zeros(3, 1);
        band.add(0, 0, 1.0);
        band.add(1, 0, 2.0);
        band.add(1, 1, 1.0);
        band.add(2, 2, 1.0);
        assert!(!band.factorize());
    }
}
