//! From a FlowHOI frame back to MANO parameters (spec §8, the released renderer's rule).
//!
//! `global_orient = rotvec(6D → matrix)`, `pose = PCA coefficients` with the layout's
//! convention (GRAB: 24 components, `flat_hand_mean = true`; HOT3D: 15, `false`), zero betas,
//! and `transl = wrist − J0_rest`, where `J0_rest` is joint 0 of this model at zero pose and
//! zero betas. Since MANO rotates about joint 0, the posed joint 0 then lands exactly on the
//! frame's wrist position.

use flowhoi_hoi_repr::layout::ManoConvention;
use flowhoi_hoi_repr::rotation::axis_angle_from_rotmat;
use flowhoi_hoi_repr::{FrameView, Hand};
use nalgebra::Vector3;

use crate::lbs::{HandParams, HandPose};
use crate::model::HandModel;

impl HandModel {
    /// Joint 0 at zero pose and zero betas: the template's wrist.
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{HandParams, HandPose, embedded::embedded_hand};
    /// let hand = embedded_hand(flowhoi_hoi_repr::Hand::Right);
    /// let out = hand.forward(&HandParams::new(HandPose::AxisAngle([0.0; 45])))?;
    /// approx::assert_relative_eq!(out.joints[0].coords, hand.rest_wrist(), epsilon = 1e-6);
    /// # Ok::<(), flowhoi_mano::Error>(())
    /// ```
    pub fn rest_wrist(&self) -> Vector3<f32> {
        let mut j = Vector3::zeros();
        for &(v, w) in &self.j_regressor[0] {
            let v = v as usize;
            j += w * Vector3::new(
                self.v_template[3 * v],
                self.v_template[3 * v + 1],
                self.v_template[3 * v + 2],
            );
        }
        j
    }

    /// The MANO parameters of `hand` in `frame`, under the frame layout's convention.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence};
    /// use flowhoi_mano::embedded::embedded_hand;
    /// let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 1)?;
    /// seq.frame_mut(0)?.set_wrist_position(Hand::Right, [0.1, 0.2, 0.3].into());
    /// seq.frame_mut(0)?.set_orientation_6d(Hand::Right, &flowhoi_hoi_repr::rotation::Rot6d::IDENTITY);
    /// let hand = embedded_hand(Hand::Right);
    /// let p = hand.params_from_frame(&seq.frame(0)?, Hand::Right);
    /// let out = hand.forward(&p)?;
    /// approx::assert_relative_eq!(out.joints[0].coords, nalgebra::Vector3::new(0.1, 0.2, 0.3), epsilon = 1e-6);
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn params_from_frame(&self, frame: &FrameView<'_>, hand: Hand) -> HandParams {
        let (n, flat) = match frame.layout().mano_convention() {
            ManoConvention::Grab => (24, true),
            ManoConvention::Hot3d => (15, false),
        };
        let pca = frame.pose_pca(hand);
        let pca = pca[..n.min(pca.len())].to_vec();
        let orient = axis_angle_from_rotmat(&frame.orientation(hand));
        HandParams::new(HandPose::Pca(pca))
            .flat_hand_mean(flat)
            .global_orient(orient)
            .transl(frame.wrist_position(hand) - self.rest_wrist())
    }
}
