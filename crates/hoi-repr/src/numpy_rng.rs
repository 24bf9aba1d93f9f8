//! numpy's legacy `RandomState` generator (MT19937 with `legacy_gauss`), reproduced exactly so
//! that the BPS basis of `bps.generate_random_basis(..., random_seed=13)` can be regenerated
//! without Python.
//!
//! Facts reproduced (numpy `RandomState`, unchanged since numpy 1.x):
//! - `seed(s)` for an integer `s < 2³²` is MT19937's `init_genrand(s)`;
//! - a double is `((a >> 5) · 2²⁶ + (b >> 6)) / 2⁵³` from two 32-bit outputs `a`, `b`;
//! - `normal()` is the Marsaglia polar method on `2u − 1` pairs, returning `f · x2` first and
//!   caching `f · x1` for the next call;
//! - `uniform()` is `low + (high − low) · double`.

const N: usize = 624;
const M: usize = 397;
const MATRIX_A: u32 = 0x9908_b0df;
const UPPER_MASK: u32 = 0x8000_0000;
const LOWER_MASK: u32 = 0x7fff_ffff;

/// numpy's legacy `RandomState`, seeded with an integer.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;
/// let mut a = LegacyRandomState::new(13);
/// let mut b = LegacyRandomState::new(13);
/// assert_eq!(a.standard_normal(), b.standard_normal());
/// ```
#[derive(Debug, Clone)]
pub struct LegacyRandomState {
    state: [u32; N],
    index: usize,
    cached_gauss: Option<f64>,
}

impl LegacyRandomState {
    /// `numpy.random.seed(seed)` / `RandomState(seed)` for an integer seed.
    pub fn new(seed: u32) -> Self {
        let mut state = [0u32; N];
        state[0] = seed;
        for i in 1..N {
            let prev = state[i - 1];
            state[i] = 1_812_433_253u32
                .wrapping_mul(prev ^ (prev >> 30))
                .wrapping_add(i as u32);
        }
        LegacyRandomState {
            state,
            index: N,
            cached_gauss: None,
        }
    }

    fn twist(&mut self) {
        for i in 0..N {
            let y = (self.state[i] & UPPER_MASK) | (self.state[(i + 1) % N] & LOWER_MASK);
            let mag = if y & 1 == 1 { MATRIX_A } else { 0 };
            self.state[i] = self.state[(i + M) % N] ^ (y >> 1) ^ mag;
        }
        self.index = 0;
    }

    /// The next raw 32-bit output.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;
    /// // MT19937's first output for the reference seed 5489.
    /// assert_eq!(LegacyRandomState::new(5489).next_u32(), 3_499_211_612);
    /// ```
    pub fn next_u32(&mut self) -> u32 {
        if self.index >= N {
            self.twist();
        }
        let mut y = self.state[self.index];
        self.index += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^ (y >> 18)
    }

    /// A double in `[0, 1)` with 53 random bits (`random_sample()`).
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;
    /// let u = LegacyRandomState::new(0).next_double();
    /// assert!((0.0..1.0).contains(&u));
    /// ```
    pub fn next_double(&mut self) -> f64 {
        let a = f64::from(self.next_u32() >> 5);
        let b = f64::from(self.next_u32() >> 6);
        (a * 67_108_864.0 + b) / 9_007_199_254_740_992.0
    }

    /// One draw of `normal()` (standard normal, legacy polar method).
    pub fn standard_normal(&mut self) -> f64 {
        if let Some(g) = self.cached_gauss.take() {
            return g;
        }
        loop {
            let x1 = 2.0 * self.next_double() - 1.0;
            let x2 = 2.0 * self.next_double() - 1.0;
            let r2 = x1 * x1 + x2 * x2;
            if r2 < 1.0 && r2 != 0.0 {
                let f = (-2.0 * r2.ln() / r2).sqrt();
                self.cached_gauss = Some(f * x1);
                return f * x2;
            }
        }
    }

    /// One draw of `uniform(low, high)`.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;
    /// let x = LegacyRandomState::new(1).uniform(-2.0, 2.0);
    /// assert!((-2.0..2.0).contains(&x));
    /// ```
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.next_double()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_reference_mt19937_outputs() {
        // The first outputs of MT19937 seeded with init_genrand(5489), the reference
        // implementation's default seed (and C++ std::mt19937's; its 10000th output is
        // 4123659995, the value the C++ standard requires).
        let mut r = LegacyRandomState::new(5489);
        assert_eq!(r.next_u32(), 3_499_211_612);
        assert_eq!(r.next_u32(), 581_869_302);
        for _ in 2..9999 {
            r.next_u32();
        }
        assert_eq!(r.next_u32(), 4_123_659_995);
    }
}
