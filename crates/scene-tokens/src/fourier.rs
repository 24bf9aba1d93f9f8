//! Fourier positional encoding of scene point coordinates (supplementary Sec. F; spec §3.3).
//!
//! For each point and each coordinate `c ∈ (x, y, z)`, the features are
//! `[sin(p_c · 2^k · π) for k < n_f, cos(p_c · 2^k · π) for k < n_f]`, concatenated over the
//! coordinates: `6 · n_f` floats a point. The argument is formed in `f32` exactly as the
//! released code forms it, `f32(f32(p · 2^k) · f32(π))` (spec §13.2): at `n_f = 16` the argument
//! reaches ~2.6e5 and an `f64` evaluation differs by up to 1e-2.

use crate::error::{Error, Result};

/// Features per point for `n_freqs` frequencies.
///
/// # Example
/// ```
/// assert_eq!(flowhoi_scene_tokens::fourier::features_per_point(16), 96);
/// ```
pub fn features_per_point(n_freqs: usize) -> usize {
    6 * n_freqs
}

/// Fourier features of `xyz` (`N × 3`, row-major), `N × 6·n_freqs` out.
///
/// # Errors
/// [`Error::ShapeMismatch`] if `xyz` is not a whole number of points;
/// [`Error::OutOfDomain`] for `n_freqs` outside `1..=24` (beyond 24 the scale overflows f32
/// precision for any coordinate).
///
/// # Example
/// ```
/// use flowhoi_scene_tokens::fourier::fourier_features;
/// let f = fourier_features(&[0.5, 0.0, 0.0], 1)?;
/// // sin(π/2), sin(0), sin(0) | cos(π/2), cos(0), cos(0), per coordinate: [sin | cos].
/// assert!((f[0] - 1.0).abs() < 1e-7 && f[1].abs() < 1e-7 && (f[3] - 1.0).abs() < 1e-7);
/// # Ok::<(), flowhoi_scene_tokens::Error>(())
/// ```
pub fn fourier_features(xyz: &[f32], n_freqs: usize) -> Result<Vec<f32>> {
    if !xyz.len().is_multiple_of(3) {
        return Err(Error::ShapeMismatch {
            what: "xyz",
            expected: "a multiple of 3 floats",
            got: xyz.len(),
        });
    }
    if !(1..=24).contains(&n_freqs) {
        return Err(Error::OutOfDomain {
            what: "n_freqs",
            value: n_freqs as f64,
            domain: "1..=24",
        });
    }
    let pi = std::f32::consts::PI;
    let scales: Vec<f32> = (0..n_freqs).map(|k| (1u32 << k) as f32).collect();
    let mut out = Vec::with_capacity(xyz.len() / 3 * features_per_point(n_freqs));
    for p in xyz.chunks_exact(3) {
        for &c in p {
            let args: Vec<f32> = scales.iter().map(|s| (c * s) * pi).collect();
            out.extend(args.iter().map(|a| a.sin()));
            out.extend(args.iter().map(|a| a.cos()));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_shapes() {
        assert!(fourier_features(&[0.0; 4], 3).is_err());
        assert!(fourier_features(&[0.0; 3], 0).is_err());
        assert_eq!(fourier_features(&[0.0; 6], 2).unwrap().len(), 24);
    }
}
