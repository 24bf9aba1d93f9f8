//! Canonicalisation at the transition frame (paper Sec. IV-A, Eq. 5):
//! `p̃ʰ_t = pʰ_t − pᵒ_{t_g}`, with `t_g = N_g − 1`.
//!
//! Only the two wrist positions move, exactly as the paper's equation says; the object's own
//! translation and all rotations stay in world coordinates. The anchor `pᵒ_{t_g}` is returned
//! so the inverse is exact.

use nalgebra::Vector3;

use crate::error::{Error, Result};
use crate::layout::{Field, Hand};
use crate::math::Real;
use crate::sequence::HoiSequence;

/// Frames in the grasp stage, `N_g` (paper Sec. V-B).
pub const GRASP_FRAMES: usize = 50;
/// The transition frame `t_g = N_g − 1`.
///
/// # Example
/// ```
/// assert_eq!(flowhoi_hoi_repr::canonical::TRANSITION_FRAME, 49);
/// ```
pub const TRANSITION_FRAME: usize = GRASP_FRAMES - 1;

/// A canonicalised sequence and the anchor that undoes it.
#[derive(Debug, Clone, PartialEq)]
pub struct Canonicalized {
    /// The sequence with wrist positions relative to the anchor.
    pub sequence: HoiSequence,
    /// The anchor `pᵒ_{t_g}` that was subtracted, metres.
    pub anchor: Vector3<Real>,
}

/// Expresses both wrist trajectories relative to the object position at `transition_frame`.
///
/// # Errors
/// [`Error::FrameOutOfRange`] if the sequence is shorter than `transition_frame + 1`;
/// [`Error::MissingField`] for a layout without an object (use
/// [`canonicalize_with_anchor`] with the interaction sequence's anchor instead).
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{HoiSequence, canonical::{canonicalize, uncanonicalize}};
/// use flowhoi_hoi_repr::{layout::{FrameLayout, Hand}, object_pose::ObjectPose};
/// let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 3)?;
/// let pose = ObjectPose::from_column_rotation(&nalgebra::Matrix3::identity(), [1.0, 2.0, 3.0].into());
/// seq.frame_mut(1)?.set_object_pose(&pose)?;
/// let c = canonicalize(&seq, 1)?;
/// assert_eq!(c.sequence.frame(0)?.wrist_position(Hand::Left), -nalgebra::Vector3::new(1.0, 2.0, 3.0));
/// assert_eq!(uncanonicalize(&c.sequence, &c.anchor), seq);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn canonicalize(seq: &HoiSequence, transition_frame: usize) -> Result<Canonicalized> {
    let anchor = seq.frame(transition_frame)?.object_translation()?;
    Ok(Canonicalized {
        sequence: shift_wrists(seq, &(-anchor)),
        anchor,
    })
}

/// Subtracts a given anchor from both wrist trajectories (for grasp-layout sequences, whose
/// anchor comes from the interaction sequence).
///
/// # Errors
/// [`Error::NonFinite`] if the anchor is not finite.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{HoiSequence, canonical::canonicalize_with_anchor, layout::{FrameLayout, Hand}};
/// let seq = HoiSequence::zeros(&FrameLayout::GRASP_108, 2)?;
/// let c = canonicalize_with_anchor(&seq, nalgebra::Vector3::new(0.0, 0.0, 1.0))?;
/// assert_eq!(c.sequence.frame(1)?.wrist_position(Hand::Right).z, -1.0);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn canonicalize_with_anchor(seq: &HoiSequence, anchor: Vector3<Real>) -> Result<Canonicalized> {
    if let Some(i) = anchor.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite {
            what: "anchor".into(),
            index: i,
            value: anchor[i].into(),
        });
    }
    Ok(Canonicalized {
        sequence: shift_wrists(seq, &(-anchor)),
        anchor,
    })
}

/// Undoes [`canonicalize`]: adds `anchor` back to both wrist trajectories.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{HoiSequence, canonical::uncanonicalize, layout::{FrameLayout, Hand}};
/// let seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 1)?;
/// let w = uncanonicalize(&seq, &nalgebra::Vector3::new(1.0, 0.0, 0.0));
/// assert_eq!(w.frame(0)?.wrist_position(Hand::Left).x, 1.0);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn uncanonicalize(seq: &HoiSequence, anchor: &Vector3<Real>) -> HoiSequence {
    shift_wrists(seq, anchor)
}

fn shift_wrists(seq: &HoiSequence, offset: &Vector3<Real>) -> HoiSequence {
    let mut out = seq.clone();
    let layout = seq.layout();
    let dim = layout.dim();
    let ranges: Vec<_> = Hand::BOTH
        .iter()
        .filter_map(|&h| layout.range(Field::WristPosition(h)))
        .collect();
    for frame in out.as_mut_slice().chunks_exact_mut(dim) {
        for r in &ranges {
            for (v, o) in frame[r.clone()].iter_mut().zip(offset.iter()) {
                *v += o;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::FrameLayout;

    fn ramp(frames: usize) -> HoiSequence {
        let data = (0..frames * 117)
            .map(|i| (i % 997) as Real * 1e-3)
            .collect();
        HoiSequence::new(&FrameLayout::GRAB_117, data).unwrap()
    }

    #[test]
    fn round_trip_is_exact_to_rounding() {
        let seq = ramp(60);
        let c = canonicalize(&seq, TRANSITION_FRAME).unwrap();
        let t = c.sequence.frame(TRANSITION_FRAME).unwrap();
        // Object position at t_g is untouched; hands are relative to it.
        assert_eq!(t.object_translation().unwrap(), c.anchor);
        let orig = seq.frame(7).unwrap();
        let can = c.sequence.frame(7).unwrap();
        assert_eq!(
            can.wrist_position(Hand::Left),
            orig.wrist_position(Hand::Left) - c.anchor
        );
        assert_eq!(can.pose_pca(Hand::Left), orig.pose_pca(Hand::Left));
        let back = uncanonicalize(&c.sequence, &c.anchor);
        for (a, b) in back.as_slice().iter().zip(seq.as_slice()) {
            assert!((a - b).abs() <= 1e-6);
        }
    }

    #[test]
    fn errors_on_short_sequences_and_grasp_layouts() {
        assert!(matches!(
            canonicalize(&ramp(10), 49),
            Err(Error::FrameOutOfRange { .. })
        ));
        let g = ramp(60).to_grasp();
        assert!(matches!(
            canonicalize(&g, 49),
            Err(Error::MissingField { .. })
        ));
        assert!(canonicalize_with_anchor(&g, Vector3::new(Real::NAN, 0.0, 0.0)).is_err());
    }
}
