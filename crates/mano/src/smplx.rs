//! smplx's MANO keyword arguments, mapped onto [`HandParams`]: a port of smplx code keeps its
//! meaning.
//!
//! `smplx.create(path, model_type="mano", use_pca=…, num_pca_comps=…, flat_hand_mean=…)`
//! (smplx 0.1.28) decides how it reads `hand_pose`:
//!
//! | smplx arguments | `hand_pose` | flowhoi |
//! |---|---|---|
//! | `use_pca=True`, `num_pca_comps=n`, `n < 45` | `n` PCA coefficients | [`HandPose::Pca`] with `n` values |
//! | `use_pca=True`, `num_pca_comps=45` | **45 axis-angle values**: smplx switches PCA off at 45 | [`HandPose::AxisAngle`] |
//! | `use_pca=False` (any `num_pca_comps`) | 45 axis-angle values | [`HandPose::AxisAngle`] |
//! | `flat_hand_mean=False` (smplx's default) | `hands_mean` added | [`HandParams::flat_hand_mean`]`(false)` |
//!
//! The trap is the second row: `HandPose::Pca` with 45 coefficients projects through all of
//! `hands_components`, which is a different pose (centimetres away) from what smplx computes
//! for the same numbers. smplx's defaults are `use_pca=True`, `num_pca_comps=6`,
//! `flat_hand_mean=False` ([`SmplxMano::default`]).
//!
//! smplx loads the official `MANO_LEFT.pkl` as it is (it does not apply the left-hand
//! `shapedirs` fix; smplx issue #48), which is what
//! [`LoadOptions::default`](crate::load::LoadOptions) does too.

use nalgebra::Vector3;

use crate::error::{Error, Result};
use crate::lbs::{HandParams, HandPose};
use crate::model::{NUM_BETAS, POSE_DIM};

/// smplx's `use_pca`, `num_pca_comps` and `flat_hand_mean` for a MANO layer.
///
/// # Example
/// ```
/// use flowhoi_mano::{HandPose, smplx::SmplxMano};
/// // smplx.create(..., use_pca=True, num_pca_comps=45): smplx reads axis-angle.
/// let kw = SmplxMano { use_pca: true, num_pca_comps: 45, flat_hand_mean: false };
/// assert!(matches!(kw.hand_pose(&[0.1; 45])?, HandPose::AxisAngle(_)));
/// // num_pca_comps=24: 24 PCA coefficients.
/// let kw = SmplxMano { num_pca_comps: 24, ..kw };
/// assert!(matches!(kw.hand_pose(&[0.1; 24])?, HandPose::Pca(c) if c.len() == 24));
/// # Ok::<(), flowhoi_mano::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SmplxMano {
    /// smplx's `use_pca` (default `True`).
    pub use_pca: bool,
    /// smplx's `num_pca_comps` (default 6; 1 to 45).
    pub num_pca_comps: usize,
    /// smplx's `flat_hand_mean` (default `False`).
    pub flat_hand_mean: bool,
}

impl Default for SmplxMano {
    /// smplx 0.1.28's defaults: `use_pca=True`, `num_pca_comps=6`, `flat_hand_mean=False`.
    fn default() -> Self {
        SmplxMano {
            use_pca: true,
            num_pca_comps: 6,
            flat_hand_mean: false,
        }
    }
}

impl SmplxMano {
    /// Whether smplx reads `hand_pose` as PCA coefficients: `use_pca` and fewer than 45
    /// components.
    pub fn uses_pca(&self) -> bool {
        self.use_pca && self.num_pca_comps < POSE_DIM
    }

    /// The number of values smplx expects in `hand_pose`.
    pub fn hand_pose_len(&self) -> usize {
        if self.uses_pca() {
            self.num_pca_comps
        } else {
            POSE_DIM
        }
    }

    /// The pose smplx computes from `hand_pose` (one row of smplx's `hand_pose` tensor).
    ///
    /// # Errors
    /// [`Error::InvalidValue`] for `num_pca_comps` of 0 or over 45 with `use_pca`;
    /// [`Error::ShapeMismatch`] for a `hand_pose` of another length than
    /// [`SmplxMano::hand_pose_len`].
    pub fn hand_pose(&self, hand_pose: &[f32]) -> Result<HandPose> {
        if self.use_pca && !(1..=POSE_DIM).contains(&self.num_pca_comps) {
            return Err(Error::InvalidValue {
                what: "num_pca_comps".into(),
                reason: format!("{} (smplx takes 1 to 45)", self.num_pca_comps),
            });
        }
        let n = self.hand_pose_len();
        if hand_pose.len() != n {
            return Err(Error::ShapeMismatch {
                what: "hand_pose".into(),
                expected: format!(
                    "{n} values (use_pca={}, num_pca_comps={})",
                    self.use_pca, self.num_pca_comps
                ),
                got: hand_pose.len().to_string(),
            });
        }
        Ok(if self.uses_pca() {
            HandPose::Pca(hand_pose.to_vec())
        } else {
            let mut aa = [0.0f32; POSE_DIM];
            aa.copy_from_slice(hand_pose);
            HandPose::AxisAngle(aa)
        })
    }

    /// The whole forward input of `layer(betas=…, global_orient=…, hand_pose=…, transl=…)`.
    ///
    /// # Errors
    /// As [`SmplxMano::hand_pose`].
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{embedded::embedded_hand, smplx::SmplxMano};
    /// let hand = embedded_hand(flowhoi_hoi_repr::Hand::Right);
    /// let p = SmplxMano::default().params([0.0; 10], [0.0; 3].into(), &[0.2; 6], [0.0; 3].into())?;
    /// assert!(!p.flat_hand_mean);
    /// assert_eq!(hand.forward(&p)?.vertices.len(), 778);
    /// # Ok::<(), flowhoi_mano::Error>(())
    /// ```
    pub fn params(
        &self,
        betas: [f32; NUM_BETAS],
        global_orient: Vector3<f32>,
        hand_pose: &[f32],
        transl: Vector3<f32>,
    ) -> Result<HandParams> {
        Ok(HandParams::new(self.hand_pose(hand_pose)?)
            .betas(betas)
            .flat_hand_mean(self.flat_hand_mean)
            .global_orient(global_orient)
            .transl(transl))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pca_is_switched_off_at_45_and_lengths_are_checked() {
        let kw = SmplxMano::default();
        assert_eq!(kw.hand_pose_len(), 6);
        assert!(matches!(kw.hand_pose(&[0.0; 6]), Ok(HandPose::Pca(c)) if c.len() == 6));
        assert!(matches!(
            kw.hand_pose(&[0.0; 45]),
            Err(Error::ShapeMismatch { .. })
        ));
        let off = SmplxMano {
            use_pca: false,
            ..kw
        };
        assert!(matches!(
            off.hand_pose(&[0.0; 45]),
            Ok(HandPose::AxisAngle(_))
        ));
        for bad in [0, 46] {
            let kw = SmplxMano {
                num_pca_comps: bad,
                ..kw
            };
            assert!(matches!(
                kw.hand_pose(&[0.0; 45]),
                Err(Error::InvalidValue { .. })
            ));
        }
    }
}
