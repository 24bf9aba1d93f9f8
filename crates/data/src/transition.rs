//! Transition detection from wrist motion (FlowHOI supplementary Sec. C, step 1), for data
//! without object tracking (e.g. egocentric video with hand keypoints):
//!
//! 1. smooth each wrist coordinate with a Gaussian (`σ = 2` frames; scipy's
//!    `gaussian_filter1d` with `truncate = 4` and `mode = 'reflect'`, [`gaussian_smooth`]);
//! 2. speed = displacement between consecutive smoothed positions;
//! 3. a candidate is a frame whose speed is the minimum over a window of 1 s centred on it,
//!    and at least 1% below the window's fastest (so rounding noise on a constant speed is
//!    no minimum), and
//! 4. across which the wrist orientation turns by more than 30°: the largest geodesic angle
//!    between the candidate's orientation and any orientation in the window.
//!
//! The paper gives the rule in one sentence; the window's centring, the tie handling and the
//! angle measure (steps 3 and 4) are this crate's reading of it.

use flowhoi_hoi_repr::{Hand, HoiSequence};
use nalgebra::{Matrix3, Vector3};

/// Parameters of the wrist-cue detector.
///
/// # Example
/// ```
/// let c = flowhoi_data::transition::WristCue::default();
/// assert_eq!((c.sigma, c.window_s, c.min_turn_deg), (2.0, 1.0, 30.0));
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct WristCue {
    /// Gaussian σ, frames.
    pub sigma: f64,
    /// Window, seconds.
    pub window_s: f64,
    /// Orientation change needed, degrees.
    pub min_turn_deg: f64,
}

impl Default for WristCue {
    fn default() -> Self {
        WristCue {
            sigma: 2.0,
            window_s: 1.0,
            min_turn_deg: 30.0,
        }
    }
}

pub use flowhoi_hoi_repr::signal::gaussian_smooth;

/// The geodesic angle between two rotations, degrees.
fn angle_deg(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let c = ((a.transpose() * b).trace() - 1.0) / 2.0;
    c.clamp(-1.0, 1.0).acos().to_degrees()
}

/// All candidate transition frames of one wrist track at `fps`, in order.
///
/// `positions[t]` and `orientations[t]` are the wrist position and rotation at frame `t`.
///
/// # Example
/// ```
/// use flowhoi_data::transition::{WristCue, candidates};
/// use nalgebra::{Matrix3, Rotation3, Vector3};
/// // Reach for 2 s, slow to a stop at frame 40 while turning the wrist 90°, then carry on.
/// let (p, r): (Vec<_>, Vec<_>) = (0..80)
///     .map(|t| {
///         let s = (t as f64 - 40.25) / 20.0;
///         let turn = 90f64.to_radians() / (1.0 + (-12.0 * s).exp());
///         (Vector3::new(s * s * s, 0.0, 0.0), *Rotation3::from_euler_angles(0.0, 0.0, turn).matrix())
///     })
///     .unzip();
/// assert_eq!(candidates(&p, &r, 20.0, &WristCue::default()), vec![40]);
/// ```
pub fn candidates(
    positions: &[Vector3<f64>],
    orientations: &[Matrix3<f64>],
    fps: f64,
    cue: &WristCue,
) -> Vec<usize> {
    let n = positions.len().min(orientations.len());
    if n < 3 {
        return Vec::new();
    }
    let smooth: Vec<Vec<f64>> = (0..3)
        .map(|k| {
            let c: Vec<f64> = positions[..n].iter().map(|p| p[k]).collect();
            gaussian_smooth(&c, cue.sigma)
        })
        .collect();
    let speed: Vec<f64> = (0..n - 1)
        .map(|t| {
            (0..3)
                .map(|k| (smooth[k][t + 1] - smooth[k][t]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    let half = ((cue.window_s * fps) / 2.0).round().max(1.0) as usize;
    (0..speed.len())
        .filter(|&t| {
            let lo = t.saturating_sub(half);
            let hi = (t + half).min(speed.len() - 1);
            let win = &speed[lo..=hi];
            let peak = win.iter().copied().fold(0.0, f64::max);
            let is_min = win.iter().all(|&s| speed[t] <= s) && peak > 1.01 * speed[t] + 1e-12;
            let hi_o = (t + half).min(n - 1);
            let turn = (lo..=hi_o)
                .map(|s| angle_deg(&orientations[t], &orientations[s]))
                .fold(0.0, f64::max);
            is_min && turn > cue.min_turn_deg
        })
        .collect()
}

/// The first candidate over both hands of a sequence (or one hand), or `None`.
///
/// # Example
/// ```
/// use flowhoi_data::transition::{WristCue, detect};
/// use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
/// let still = HoiSequence::zeros(&FrameLayout::GRAB_117, 40)?;
/// assert_eq!(detect(&still, None, 20.0, &WristCue::default()), None);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn detect(seq: &HoiSequence, hand: Option<Hand>, fps: f64, cue: &WristCue) -> Option<usize> {
    let hands = match hand {
        Some(h) => vec![h],
        None => Hand::BOTH.to_vec(),
    };
    hands
        .into_iter()
        .filter_map(|h| {
            let (p, r): (Vec<_>, Vec<_>) = seq
                .iter_frames()
                .map(|f| {
                    (
                        f.wrist_position(h).cast::<f64>(),
                        f.orientation(h).cast::<f64>(),
                    )
                })
                .unzip();
            candidates(&p, &r, fps, cue).first().copied()
        })
        .min()
}
