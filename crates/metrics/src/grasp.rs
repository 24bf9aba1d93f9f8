//! Grasp error, GE (paper supplementary Sec. G.4): the mean per-joint distance between the
//! generated and the reference joints at the transition frame `t_g`, over the joints of the
//! grasping hand(s), chosen by their proximity to the object in the reference.

use nalgebra::Point3;

use crate::error::{Error, Result};

/// One hand at the transition frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandAtTransition<'a> {
    /// Generated joints, metres.
    pub generated: &'a [Point3<f32>],
    /// Reference joints, metres (same count and order).
    pub reference: &'a [Point3<f32>],
    /// Reference signed joint–object distances, metres.
    pub reference_distances: &'a [f32],
}

/// GE in metres. A hand grasps if some reference joint is within `proximity` of the object
/// (`|d| ≤ proximity`); if neither hand does, the hand closest to the object is used.
///
/// # Errors
/// [`Error::LengthMismatch`] for mismatched or empty joint lists; [`Error::NonFinite`] for
/// NaN distances.
///
/// # Example
/// ```
/// use flowhoi_metrics::grasp::{HandAtTransition, grasp_error};
/// use nalgebra::Point3;
/// let at = |x: f32| [Point3::new(x, 0.0, 0.0); 2];
/// let (g, r) = (at(0.01), at(0.0));
/// let near = [0.002f32, 0.03];
/// let far = [0.2f32, 0.3];
/// let left = HandAtTransition { generated: &g, reference: &r, reference_distances: &far };
/// let (g2, r2) = (at(0.5), at(0.0));
/// let right = HandAtTransition { generated: &g2, reference: &r2, reference_distances: &near };
/// // Only the right hand grasps: its joints are 0.5 m off.
/// assert!((grasp_error(&[left, right], 0.01)? - 0.5).abs() < 1e-6);
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn grasp_error(hands: &[HandAtTransition<'_>], proximity: f32) -> Result<f64> {
    let mut closest: Option<(usize, f32)> = None;
    let mut grasping = Vec::new();
    for (h, hand) in hands.iter().enumerate() {
        if hand.generated.len() != hand.reference.len() || hand.generated.is_empty() {
            return Err(Error::LengthMismatch {
                what: format!("joints of hand {h}"),
                expected: hand.reference.len(),
                got: hand.generated.len(),
            });
        }
        if let Some(i) = hand.reference_distances.iter().position(|d| !d.is_finite()) {
            return Err(Error::NonFinite {
                what: format!("reference distances of hand {h}"),
                index: i,
            });
        }
        let m = hand
            .reference_distances
            .iter()
            .fold(f32::INFINITY, |m, d| m.min(d.abs()));
        if m <= proximity {
            grasping.push(h);
        }
        if closest.is_none_or(|(_, c)| m < c) {
            closest = Some((h, m));
        }
    }
    if grasping.is_empty() {
        grasping.extend(closest.map(|(h, _)| h));
    }
    let (sum, n) = grasping.iter().fold((0.0f64, 0usize), |(s, n), &h| {
        let hand = &hands[h];
        let e: f64 = hand
            .generated
            .iter()
            .zip(hand.reference)
            .map(|(a, b)| f64::from((a - b).norm()))
            .sum();
        (s + e, n + hand.generated.len())
    });
    if n == 0 {
        return Err(Error::LengthMismatch {
            what: "hands".into(),
            expected: 1,
            got: 0,
        });
    }
    Ok(sum / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_hand_is_used_when_none_grasps_and_both_when_both_do() {
        let g = [Point3::new(0.1f32, 0.0, 0.0)];
        let r = [Point3::origin()];
        let a = HandAtTransition {
            generated: &g,
            reference: &r,
            reference_distances: &[0.05],
        };
        let g2 = [Point3::new(0.3f32, 0.0, 0.0)];
        let b = HandAtTransition {
            generated: &g2,
            reference: &r,
            reference_distances: &[0.04],
        };
        assert!(
            (grasp_error(&[a, b], 0.01).unwrap() - 0.3).abs() < 1e-6,
            "closest is b"
        );
        assert!(
            (grasp_error(&[a, b], 0.06).unwrap() - 0.2).abs() < 1e-6,
            "both grasp"
        );
        assert!(grasp_error(&[], 0.01).is_err());
        let bad = HandAtTransition {
            generated: &g,
            reference: &[],
            reference_distances: &[0.0],
        };
        assert!(grasp_error(&[bad], 0.01).is_err());
    }
}
