//! Realizable physical feasibility, Phy (paper supplementary Sec. G.3, after LatentHOI): a
//! sequence is feasible when, at every interaction frame, at least one hand joint has a
//! **signed** distance of at most δ = 5 mm to the object surface (`d ≤ δ`, so penetrating joints
//! count, as the paper's wording has it), and the object never goes below the ground plane.

use crate::error::{Error, Result};

/// One frame's inputs to the feasibility test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeasibilityFrame<'a> {
    /// Signed joint–object distances of both hands, metres (e.g. slots `66..108` of a frame).
    pub joint_distances: &'a [f32],
    /// Whether this is an interaction frame (the object is meant to be held).
    pub interacting: bool,
    /// The lowest object vertex height, metres.
    pub object_min_height: f32,
}

/// The verdict and where it failed.
#[derive(Debug, Clone, PartialEq)]
pub struct Feasibility {
    /// Phy: every interaction frame in contact and no frame below ground.
    pub feasible: bool,
    /// Interaction frames without a joint within δ of the surface.
    pub frames_without_contact: Vec<usize>,
    /// Frames with the object below the ground plane.
    pub frames_below_ground: Vec<usize>,
    /// For each of [`Feasibility::frames_without_contact`], the signed distance of its
    /// nearest joint (metres): how far the frame was from counting.
    pub nearest_without_contact: Vec<f32>,
}

/// Evaluates Phy over a sequence.
///
/// # Errors
/// [`Error::NonFinite`] naming the first frame with a NaN distance or height;
/// [`Error::LengthMismatch`] for a frame without distances.
///
/// # Example
/// ```
/// use flowhoi_metrics::feasibility::{FeasibilityFrame, feasibility};
/// fn f(d: &[f32], interacting: bool) -> FeasibilityFrame<'_> {
///     FeasibilityFrame { joint_distances: d, interacting, object_min_height: 0.1 }
/// }
/// let (near, far) = ([0.003f32, 0.05], [0.02f32, 0.05]);
/// let ok = feasibility(&[f(&far, false), f(&near, true)], 0.005, 0.0)?;
/// assert!(ok.feasible);
/// let bad = feasibility(&[f(&near, true), f(&far, true)], 0.005, 0.0)?;
/// assert_eq!(bad.frames_without_contact, vec![1]);
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn feasibility(
    frames: &[FeasibilityFrame<'_>],
    contact_threshold: f32,
    ground_height: f32,
) -> Result<Feasibility> {
    let mut without = Vec::new();
    let mut nearest = Vec::new();
    let mut below = Vec::new();
    for (t, f) in frames.iter().enumerate() {
        if f.joint_distances.is_empty() {
            return Err(Error::LengthMismatch {
                what: format!("joint distances of frame {t}"),
                expected: 1,
                got: 0,
            });
        }
        if !f.object_min_height.is_finite() || f.joint_distances.iter().any(|d| !d.is_finite()) {
            return Err(Error::NonFinite {
                what: format!("frame {t}"),
                index: t,
            });
        }
        let closest = f
            .joint_distances
            .iter()
            .copied()
            .fold(f32::INFINITY, f32::min);
        if f.interacting && closest > contact_threshold {
            without.push(t);
            nearest.push(closest);
        }
        if f.object_min_height < ground_height {
            below.push(t);
        }
    }
    Ok(Feasibility {
        feasible: without.is_empty() && below.is_empty(),
        frames_without_contact: without,
        frames_below_ground: below,
        nearest_without_contact: nearest,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(d: &[f32], interacting: bool, height: f32) -> FeasibilityFrame<'_> {
        FeasibilityFrame {
            joint_distances: d,
            interacting,
            object_min_height: height,
        }
    }

    #[test]
    fn signed_threshold_and_ground_are_checked() {
        let (deep, off) = ([-0.02f32], [0.006f32]);
        let r = feasibility(
            &[frame(&deep, true, 0.0), frame(&off, true, -0.001)],
            0.005,
            0.0,
        )
        .unwrap();
        assert!(!r.feasible);
        assert_eq!(
            r.frames_without_contact,
            vec![1],
            "signed: penetration counts, 6 mm away does not"
        );
        assert_eq!(r.frames_below_ground, vec![1]);
        assert_eq!(r.nearest_without_contact, vec![0.006]);
        // Outside the interaction phase contact is not required.
        assert!(
            feasibility(&[frame(&off, false, 0.0)], 0.005, 0.0)
                .unwrap()
                .feasible
        );
        let nan = [f32::NAN];
        assert!(feasibility(&[frame(&nan, false, 0.0)], 0.005, 0.0).is_err());
    }
}
