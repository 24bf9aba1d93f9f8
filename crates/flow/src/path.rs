//! The conditional OT path of flow matching with `σ_min` (paper Sec. III, Eq. 1–3; spec §4.1),
//! and the velocity derived from an x1-prediction (paper Sec. IV-C, supplementary Sec. B).
//!
//! `t = 0` is noise `x₀ ~ N(0, I)`, `t = 1` is data `x₁`:
//! - `x_t = t·x₁ + (1 − (1 − σ)·t)·x₀`;
//! - `v = (x̂₁ − (1 − σ)·x_t) / max(1 − (1 − σ)·t, 1e-6)`.
//!
//! Arithmetic is `f32` in the released code's order: `(1 − σ)` is a double rounded to `f32`
//! before it meets a tensor (spec §13.1), and the denominator is formed and clamped in `f32`.

use crate::error::{Error, Result};

/// The released sampler's default `σ_min` (parser default; spec §4.1).
pub const DEFAULT_SIGMA_MIN: f64 = 1e-4;
/// Floor of the velocity denominator.
const DENOMINATOR_FLOOR: f32 = 1e-6;

fn check_len(what: &'static str, a: &[f32], b: &[f32]) -> Result<()> {
    if a.len() != b.len() {
        return Err(Error::ShapeMismatch {
            what,
            expected: a.len(),
            got: b.len(),
        });
    }
    Ok(())
}

fn check_sigma(sigma_min: f64) -> Result<f32> {
    if !(0.0..1.0).contains(&sigma_min) {
        return Err(Error::OutOfDomain {
            what: "sigma_min",
            value: sigma_min,
            domain: "[0, 1)",
        });
    }
    Ok((1.0 - sigma_min) as f32)
}

/// `x_t = t·x₁ + (1 − (1 − σ)·t)·x₀` for one sample at time `t`.
///
/// # Errors
/// [`Error::ShapeMismatch`] if `x1` and `x0` differ in length; [`Error::OutOfDomain`] if
/// `sigma_min ∉ [0, 1)`.
///
/// # Example
/// ```
/// use flowhoi_flow::path::x_t_from_x1;
/// let x = x_t_from_x1(&[1.0, 2.0], &[0.0, 0.0], 0.5, 0.0)?;
/// assert_eq!(x, vec![0.5, 1.0]);
/// # Ok::<(), flowhoi_flow::Error>(())
/// ```
pub fn x_t_from_x1(x1: &[f32], x0: &[f32], t: f32, sigma_min: f64) -> Result<Vec<f32>> {
    check_len("x0", x1, x0)?;
    let one_minus_sigma = check_sigma(sigma_min)?;
    let c0 = 1.0 - one_minus_sigma * t;
    Ok(x1.iter().zip(x0).map(|(a, b)| t * a + c0 * b).collect())
}

/// The velocity implied by an x1-prediction: `(x̂₁ − (1 − σ)·x_t) / max(1 − (1 − σ)·t, 1e-6)`.
///
/// # Errors
/// [`Error::ShapeMismatch`] if `x1_hat` and `x_t` differ in length; [`Error::OutOfDomain`] if
/// `sigma_min ∉ [0, 1)`.
///
/// # Example
/// ```
/// use flowhoi_flow::path::velocity_from_x1;
/// // At t = 0 with σ = 0 the velocity is x̂₁ − x_t.
/// assert_eq!(velocity_from_x1(&[1.0], &[0.25], 0.0, 0.0)?, vec![0.75]);
/// # Ok::<(), flowhoi_flow::Error>(())
/// ```
pub fn velocity_from_x1(x1_hat: &[f32], x_t: &[f32], t: f32, sigma_min: f64) -> Result<Vec<f32>> {
    check_len("x_t", x1_hat, x_t)?;
    let one_minus_sigma = check_sigma(sigma_min)?;
    let denom = (1.0 - one_minus_sigma * t).max(DENOMINATOR_FLOOR);
    Ok(x1_hat
        .iter()
        .zip(x_t)
        .map(|(a, x)| (a - one_minus_sigma * x) / denom)
        .collect())
}

/// The Euler time grid `t_i = float32(i / N)`, `i = 0..N` (the times the model sees; spec §4.2).
///
/// # Errors
/// [`Error::OutOfDomain`] for `steps == 0`.
///
/// # Example
/// ```
/// let t = flowhoi_flow::path::time_grid(50)?;
/// assert_eq!(t.len(), 50);
/// assert_eq!(t[49], 0.98_f32);
/// # Ok::<(), flowhoi_flow::Error>(())
/// ```
pub fn time_grid(steps: usize) -> Result<Vec<f32>> {
    if steps == 0 {
        return Err(Error::OutOfDomain {
            what: "steps",
            value: 0.0,
            domain: "at least 1",
        });
    }
    Ok((0..steps)
        .map(|i| (i as f64 / steps as f64) as f32)
        .collect())
}

/// How training draws flow times.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimeSampling {
    /// `t ~ U(0, 1)`, what the released training code does.
    Uniform,
    /// `t = sigmoid(n)`, `n ~ N(mean, std²)`: the paper's logit-normal schedule (Sec. IV-C).
    LogitNormal {
        /// Mean of `n`.
        mean: f64,
        /// Standard deviation of `n`.
        std: f64,
    },
}

impl TimeSampling {
    /// Draws one time in `(0, 1)` from two independent uniforms `u1, u2 ∈ [0, 1)` (the
    /// caller's generator), via Box–Muller for the normal.
    ///
    /// # Example
    /// ```
    /// use flowhoi_flow::path::TimeSampling;
    /// assert_eq!(TimeSampling::Uniform.draw(0.25, 0.9), 0.25);
    /// let t = TimeSampling::LogitNormal { mean: 0.0, std: 1.0 }.draw(0.5, 0.25);
    /// assert!(t > 0.0 && t < 1.0);
    /// ```
    pub fn draw(&self, u1: f64, u2: f64) -> f64 {
        match *self {
            TimeSampling::Uniform => u1,
            TimeSampling::LogitNormal { mean, std } => {
                let r = (-2.0 * (1.0 - u1).max(f64::MIN_POSITIVE).ln()).sqrt();
                let n = mean + std * r * (std::f64::consts::TAU * u2).cos();
                1.0 / (1.0 + (-n).exp())
            }
        }
    }
}

/// The masked x1-prediction loss: mean of `(x̂₁ − x₁)²` over the entries where `mask` is 1
/// (the manipulation part in the paper's Eq. 13); 0 when nothing is masked in.
///
/// # Errors
/// [`Error::ShapeMismatch`] if the three buffers differ in length.
///
/// # Example
/// ```
/// use flowhoi_flow::path::masked_x1_loss;
/// let l = masked_x1_loss(&[1.0, 5.0, 3.0], &[0.0, 0.0, 1.0], &[1.0, 0.0, 1.0])?;
/// assert_eq!(l, 2.5); // ((1-0)² + (3-1)²) / 2; the masked-out 5 does not count
/// # Ok::<(), flowhoi_flow::Error>(())
/// ```
pub fn masked_x1_loss(x1_hat: &[f32], x1: &[f32], mask: &[f32]) -> Result<f32> {
    check_len("x1", x1_hat, x1)?;
    check_len("mask", x1_hat, mask)?;
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for ((p, t), m) in x1_hat.iter().zip(x1).zip(mask) {
        let d = f64::from(p - t);
        num += f64::from(*m) * d * d;
        den += f64::from(*m);
    }
    Ok(if den > 0.0 { (num / den) as f32 } else { 0.0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_ends_are_noise_and_data() {
        let x1 = [1.0, -2.0, 3.0];
        let x0 = [0.5, 0.5, 0.5];
        assert_eq!(x_t_from_x1(&x1, &x0, 0.0, 1e-4).unwrap(), x0.to_vec());
        let end = x_t_from_x1(&x1, &x0, 1.0, 0.0).unwrap();
        assert_eq!(end, x1.to_vec());
    }

    #[test]
    fn velocity_is_the_path_derivative() {
        // d/dt x_t = x₁ − (1 − σ) x₀; with x̂₁ = x₁ the derived velocity must equal it.
        let (x1, x0, sigma) = ([0.3f32, -1.2], [1.5f32, 0.25], 1e-4);
        for t in [0.0f32, 0.2, 0.5, 0.9] {
            let xt = x_t_from_x1(&x1, &x0, t, sigma).unwrap();
            let v = velocity_from_x1(&x1, &xt, t, sigma).unwrap();
            for k in 0..2 {
                let want = x1[k] - (1.0 - sigma as f32) * x0[k];
                assert!((v[k] - want).abs() < 1e-5, "t {t}: {} vs {want}", v[k]);
            }
        }
    }

    #[test]
    fn logit_normal_has_the_right_median_and_spread() {
        // Deterministic quasi-random uniforms.
        let s = TimeSampling::LogitNormal {
            mean: 0.0,
            std: 1.0,
        };
        let mut ts: Vec<f64> = (0..10_000)
            .map(|i| {
                s.draw(
                    (i as f64 + 0.5) / 10_000.0,
                    ((i * 7919) % 10_000) as f64 / 10_000.0,
                )
            })
            .collect();
        ts.sort_by(f64::total_cmp);
        assert!((ts[5000] - 0.5).abs() < 0.02, "median {}", ts[5000]);
        // P(n < 1) = 0.8413 -> the 84th percentile is sigmoid(1) = 0.7311.
        assert!((ts[8413] - 0.7311).abs() < 0.02, "{}", ts[8413]);
        assert!(ts.iter().all(|&t| t > 0.0 && t < 1.0));
    }

    #[test]
    fn masked_loss_ignores_masked_out_entries() {
        assert_eq!(
            masked_x1_loss(&[1.0, 2.0], &[1.0, 9.0], &[1.0, 0.0]).unwrap(),
            0.0
        );
        assert_eq!(masked_x1_loss(&[1.0], &[0.0], &[0.0]).unwrap(), 0.0);
        assert!(masked_x1_loss(&[1.0], &[0.0, 1.0], &[1.0]).is_err());
    }

    #[test]
    fn bad_arguments_are_errors() {
        assert!(x_t_from_x1(&[1.0], &[1.0, 2.0], 0.5, 0.0).is_err());
        assert!(velocity_from_x1(&[1.0], &[1.0], 0.5, 1.0).is_err());
        assert!(time_grid(0).is_err());
    }
}
