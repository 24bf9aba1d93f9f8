//! Signal processing on per-frame tracks.

/// scipy's `gaussian_filter1d(x, sigma)` (`truncate = 4`, `mode = 'reflect'`: the signal
/// continued by its mirror image, edge samples repeated).
///
/// # Example
/// ```
/// let y = flowhoi_hoi_repr::signal::gaussian_smooth(&[1.0; 7], 2.0);
/// assert!(y.iter().all(|v| (v - 1.0).abs() < 1e-12));
/// ```
pub fn gaussian_smooth(x: &[f64], sigma: f64) -> Vec<f64> {
    let n = x.len();
    if n == 0 || sigma <= 0.0 {
        return x.to_vec();
    }
    let radius = (4.0 * sigma + 0.5) as isize;
    let w: Vec<f64> = (-radius..=radius)
        .map(|k| (-0.5 * (k * k) as f64 / (sigma * sigma)).exp())
        .collect();
    let total: f64 = w.iter().sum();
    let period = 2 * n as isize;
    let at = |i: isize| {
        let m = i.rem_euclid(period);
        let m = if m >= n as isize { period - 1 - m } else { m };
        x[m as usize]
    };
    (0..n as isize)
        .map(|i| {
            (-radius..=radius)
                .zip(&w)
                .map(|(k, wk)| wk * at(i + k))
                .sum::<f64>()
                / total
        })
        .collect()
}
