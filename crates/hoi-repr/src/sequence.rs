//! `HoiSequence`: a `T × F` hand–object motion in a named [`FrameLayout`] (paper Sec. IV-A,
//! spec §1.1), with typed per-frame views.

use std::ops::Range;

use nalgebra::{Matrix3, Vector3};

use crate::error::{Error, Result, check_finite};
use crate::layout::{Field, FrameLayout, Hand};
use crate::math::Real;
use crate::object_pose::ObjectPose;
use crate::rotation::{Rot6d, rotmat_from_rot6d};

/// A hand–object motion: `frames × layout.dim()` floats, row-major (frame-major).
///
/// Constructors check the shape and that every value is finite; after that the sequence keeps
/// its shape (mutation goes through typed views or slices of fixed length).
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{HoiSequence, layout::{FrameLayout, Hand}};
/// let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 4)?;
/// seq.frame_mut(2)?.set_wrist_position(Hand::Right, [0.1, 0.2, 0.3].into());
/// assert_eq!(seq.frame(2)?.wrist_position(Hand::Right).y, 0.2);
/// assert!(HoiSequence::new(&FrameLayout::GRAB_117, vec![0.0; 116]).is_err());
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct HoiSequence {
    layout: &'static FrameLayout,
    frames: usize,
    data: Vec<Real>,
}

impl HoiSequence {
    /// Wraps `data` (`frames × layout.dim()`, frame-major).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `data` is empty or not a whole number of frames;
    /// [`Error::NonFinite`] if any value is NaN or infinite (the error gives its flat index).
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
    /// let seq = HoiSequence::new(&FrameLayout::GRAB_117, vec![0.0; 3 * 117])?;
    /// assert_eq!((seq.frames(), seq.dim()), (3, 117));
    /// assert!(HoiSequence::new(&FrameLayout::GRAB_117, vec![f32::NAN; 117]).is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn new(layout: &'static FrameLayout, data: Vec<Real>) -> Result<Self> {
        let dim = layout.dim();
        if data.is_empty() || !data.len().is_multiple_of(dim) {
            return Err(Error::shape(
                format!("HoiSequence data ({})", layout.name()),
                format!("a non-zero multiple of {dim} floats"),
                data.len(),
            ));
        }
        check_finite("HoiSequence data", &data)?;
        Ok(HoiSequence {
            layout,
            frames: data.len() / dim,
            data,
        })
    }

    /// A sequence of `frames` zero frames whose rotations are the identity (a zero 6D is not a
    /// rotation).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for `frames == 0`: a sequence is never empty.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence, rotation::Rot6d};
    /// let seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 200)?;
    /// assert_eq!(seq.frame(0)?.orientation_6d(Hand::Left), Rot6d::IDENTITY);
    /// assert!(HoiSequence::zeros(&FrameLayout::GRAB_117, 0).is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn zeros(layout: &'static FrameLayout, frames: usize) -> Result<Self> {
        if frames == 0 {
            return Err(Error::shape("HoiSequence::zeros", "at least one frame", 0));
        }
        let mut data = vec![0.0; frames * layout.dim()];
        let rot_fields = [
            Field::Orientation(Hand::Left),
            Field::Orientation(Hand::Right),
            Field::ObjectRotation,
        ];
        for frame in data.chunks_exact_mut(layout.dim()) {
            for r in rot_fields.iter().filter_map(|&f| layout.range(f)) {
                frame[r].copy_from_slice(&Rot6d::IDENTITY.0);
            }
        }
        Ok(HoiSequence {
            layout,
            frames,
            data,
        })
    }

    /// The layout.
    pub fn layout(&self) -> &'static FrameLayout {
        self.layout
    }

    /// Number of frames `T`.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Floats per frame `F`.
    pub fn dim(&self) -> usize {
        self.layout.dim()
    }

    /// All values, frame-major.
    pub fn as_slice(&self) -> &[Real] {
        &self.data
    }

    /// All values, frame-major, mutable. The length cannot change.
    pub fn as_mut_slice(&mut self) -> &mut [Real] {
        &mut self.data
    }

    /// The values, frame-major.
    pub fn into_vec(self) -> Vec<Real> {
        self.data
    }

    fn frame_range(&self, t: usize) -> Result<Range<usize>> {
        if t >= self.frames {
            return Err(Error::FrameOutOfRange {
                frame: t,
                frames: self.frames,
            });
        }
        let dim = self.layout.dim();
        Ok(t * dim..(t + 1) * dim)
    }

    /// A typed view of frame `t`.
    ///
    /// # Errors
    /// [`Error::FrameOutOfRange`] if `t >= frames()`.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
    /// let seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 2)?;
    /// assert_eq!(seq.frame(1)?.as_slice().len(), 117);
    /// assert!(seq.frame(2).is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn frame(&self, t: usize) -> Result<FrameView<'_>> {
        let r = self.frame_range(t)?;
        Ok(FrameView {
            layout: self.layout,
            data: &self.data[r],
        })
    }

    /// A mutable typed view of frame `t`.
    ///
    /// # Errors
    /// [`Error::FrameOutOfRange`] if `t >= frames()`.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence};
    /// let mut seq = HoiSequence::zeros(&FrameLayout::HOT3D_117, 2)?;
    /// seq.frame_mut(0)?.set_pose_pca(Hand::Right, &[0.1; 15])?;
    /// assert_eq!(seq.frame(0)?.pose_pca(Hand::Right), &[0.1; 15]);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn frame_mut(&mut self, t: usize) -> Result<FrameViewMut<'_>> {
        let r = self.frame_range(t)?;
        Ok(FrameViewMut {
            layout: self.layout,
            data: &mut self.data[r],
        })
    }

    /// Iterates over the frames.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence};
    /// let seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 5)?;
    /// let heights: Vec<f32> = seq.iter_frames().map(|f| f.wrist_position(Hand::Left).z).collect();
    /// assert_eq!(heights.len(), 5);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn iter_frames(&self) -> impl ExactSizeIterator<Item = FrameView<'_>> + '_ {
        self.data
            .chunks_exact(self.layout.dim())
            .map(|data| FrameView {
                layout: self.layout,
                data,
            })
    }

    /// A copy of frames `range` (e.g. the grasp prefix `0..50`).
    ///
    /// # Errors
    /// [`Error::FrameOutOfRange`] if the range is empty or runs past the end.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
    /// let seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 200)?;
    /// assert_eq!(seq.slice_frames(0..50)?.frames(), 50);
    /// assert!(seq.slice_frames(150..201).is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn slice_frames(&self, range: Range<usize>) -> Result<HoiSequence> {
        if range.start >= range.end || range.end > self.frames {
            return Err(Error::FrameOutOfRange {
                frame: range.end,
                frames: self.frames,
            });
        }
        let dim = self.layout.dim();
        Ok(HoiSequence {
            layout: self.layout,
            frames: range.len(),
            data: self.data[range.start * dim..range.end * dim].to_vec(),
        })
    }

    /// The hand part (`0..108`) of every frame, in the matching grasp layout (spec §1.3).
    ///
    /// A sequence that is already in a grasp layout is returned as a copy.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
    /// let grasp = HoiSequence::zeros(&FrameLayout::GRAB_117, 50)?.to_grasp();
    /// assert_eq!(grasp.layout(), &FrameLayout::GRASP_108);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn to_grasp(&self) -> HoiSequence {
        let target = self.layout.grasp_part();
        let width = target.dim();
        let data = self
            .data
            .chunks_exact(self.layout.dim())
            .flat_map(|f| &f[..width])
            .copied();
        HoiSequence {
            layout: target,
            frames: self.frames,
            data: data.collect(),
        }
    }

    /// Re-orthonormalises both hand orientations of every frame by a 6D → matrix → 6D round
    /// trip, leaving every other slot (the object 6D included) as it is. This is the released
    /// sampler's output post-processing (spec §5.7).
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence, rotation::Rot6d};
    /// let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 1)?;
    /// seq.frame_mut(0)?.set_orientation_6d(Hand::Left, &Rot6d([2.0, 0.0, 0.0, 0.0, 0.5, 0.0]));
    /// seq.reorthonormalize_hand_orientations();
    /// assert_eq!(seq.frame(0)?.orientation_6d(Hand::Left), Rot6d::IDENTITY);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn reorthonormalize_hand_orientations(&mut self) {
        let dim = self.layout.dim();
        let ranges: Vec<Range<usize>> = Hand::BOTH
            .iter()
            .filter_map(|&h| self.layout.range(Field::Orientation(h)))
            .collect();
        for frame in self.data.chunks_exact_mut(dim) {
            for r in &ranges {
                let fixed = Rot6d([
                    frame[r.start],
                    frame[r.start + 1],
                    frame[r.start + 2],
                    frame[r.start + 3],
                    frame[r.start + 4],
                    frame[r.start + 5],
                ])
                .reorthonormalized();
                frame[r.clone()].copy_from_slice(&fixed.0);
            }
        }
    }
}

/// The paper's per-hand grouping `Hʰ = (p̃ʰ, rʰ, θʰ, sʰ)` (Sec. IV-A, Eq. 3).
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence};
/// let seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 1)?;
/// let h = seq.frame(0)?.hand(Hand::Right);
/// assert_eq!((h.theta.len(), h.s.len()), (24, 21));
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandView<'a> {
    /// `p̃ʰ`: root (wrist) translation, metres.
    pub p: Vector3<Real>,
    /// `rʰ`: global orientation, 6D.
    pub r: Rot6d,
    /// `θʰ`: MANO pose coefficients in PCA space.
    pub theta: &'a [Real],
    /// `sʰ`: per-joint signed distances to the object surface, metres.
    pub s: &'a [Real],
}

/// A read-only typed view of one frame.
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    layout: &'static FrameLayout,
    data: &'a [Real],
}

fn vec3(s: &[Real]) -> Vector3<Real> {
    Vector3::new(s[0], s[1], s[2])
}

fn rot6(s: &[Real]) -> Rot6d {
    Rot6d([s[0], s[1], s[2], s[3], s[4], s[5]])
}

impl<'a> FrameView<'a> {
    /// Wraps one frame's floats.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `data.len() != layout.dim()`.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameView, layout::{FrameLayout, Hand}};
    /// let frame = [0.5; 117];
    /// let view = FrameView::new(&FrameLayout::GRAB_117, &frame)?;
    /// assert_eq!(view.pose_pca(Hand::Left).len(), 24);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn new(layout: &'static FrameLayout, data: &'a [Real]) -> Result<Self> {
        if data.len() != layout.dim() {
            return Err(Error::shape(
                format!("frame ({})", layout.name()),
                layout.dim(),
                data.len(),
            ));
        }
        Ok(FrameView { layout, data })
    }

    /// The layout.
    pub fn layout(&self) -> &'static FrameLayout {
        self.layout
    }

    /// The frame's floats.
    pub fn as_slice(&self) -> &'a [Real] {
        self.data
    }

    // Hand fields exist in every layout, so these index directly.
    fn hand_field(&self, field: Field) -> &'a [Real] {
        self.layout.range(field).map_or(&[][..], |r| &self.data[r])
    }

    /// Wrist position of `hand`, metres.
    pub fn wrist_position(&self, hand: Hand) -> Vector3<Real> {
        vec3(self.hand_field(Field::WristPosition(hand)))
    }

    /// PCA pose coefficients of `hand` (24 for GRAB, 15 for HOT3D layouts).
    pub fn pose_pca(&self, hand: Hand) -> &'a [Real] {
        self.hand_field(Field::PosePca(hand))
    }

    /// Global orientation of `hand`, 6D as stored.
    pub fn orientation_6d(&self, hand: Hand) -> Rot6d {
        rot6(self.hand_field(Field::Orientation(hand)))
    }

    /// Global orientation of `hand`, decoded to a rotation matrix.
    pub fn orientation(&self, hand: Hand) -> Matrix3<Real> {
        rotmat_from_rot6d(&self.orientation_6d(hand))
    }

    /// The 21 per-joint hand–object distances of `hand`, metres (negative inside the object).
    pub fn joint_distances(&self, hand: Hand) -> &'a [Real] {
        self.hand_field(Field::JointDistances(hand))
    }

    /// The paper's grouping `(p̃, r, θ, s)` for `hand`.
    pub fn hand(&self, hand: Hand) -> HandView<'a> {
        HandView {
            p: self.wrist_position(hand),
            r: self.orientation_6d(hand),
            theta: self.pose_pca(hand),
            s: self.joint_distances(hand),
        }
    }

    /// Object translation, metres.
    ///
    /// # Errors
    /// [`Error::MissingField`] for a grasp layout, which has no object.
    pub fn object_translation(&self) -> Result<Vector3<Real>> {
        let r = self
            .layout
            .require(Field::ObjectTranslation, "object_translation")?;
        Ok(vec3(&self.data[r]))
    }

    /// Object rotation, 6D as stored.
    ///
    /// # Errors
    /// [`Error::MissingField`] for a grasp layout, which has no object.
    pub fn object_rotation_6d(&self) -> Result<Rot6d> {
        let r = self
            .layout
            .require(Field::ObjectRotation, "object_rotation_6d")?;
        Ok(rot6(&self.data[r]))
    }

    /// Object pose (6D decoded by Gram–Schmidt; `V_world = V_obj · Rᵀ + t`).
    ///
    /// # Errors
    /// [`Error::MissingField`] for a grasp layout, which has no object.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
    /// let seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 1)?;
    /// let pose = seq.frame(0)?.object_pose()?;
    /// assert_eq!(*pose.world_r_obj(), nalgebra::Matrix3::identity());
    /// assert!(seq.to_grasp().frame(0)?.object_pose().is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn object_pose(&self) -> Result<ObjectPose> {
        Ok(ObjectPose::from_rot6d(
            &self.object_rotation_6d()?,
            self.object_translation()?,
        ))
    }
}

/// A mutable typed view of one frame.
#[derive(Debug)]
pub struct FrameViewMut<'a> {
    layout: &'static FrameLayout,
    data: &'a mut [Real],
}

impl FrameViewMut<'_> {
    /// A read-only view of the same frame.
    pub fn as_view(&self) -> FrameView<'_> {
        FrameView {
            layout: self.layout,
            data: self.data,
        }
    }

    fn field_mut(&mut self, field: Field, operation: &'static str) -> Result<&mut [Real]> {
        let r = self.layout.require(field, operation)?;
        Ok(&mut self.data[r])
    }

    /// Sets the wrist position of `hand`.
    pub fn set_wrist_position(&mut self, hand: Hand, p: Vector3<Real>) {
        if let Ok(s) = self.field_mut(Field::WristPosition(hand), "set_wrist_position") {
            s.copy_from_slice(p.as_slice());
        }
    }

    /// Sets the global orientation of `hand`.
    pub fn set_orientation_6d(&mut self, hand: Hand, r: &Rot6d) {
        if let Ok(s) = self.field_mut(Field::Orientation(hand), "set_orientation_6d") {
            s.copy_from_slice(&r.0);
        }
    }

    /// Sets the PCA pose of `hand`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `pca` does not have the layout's PCA length.
    pub fn set_pose_pca(&mut self, hand: Hand, pca: &[Real]) -> Result<()> {
        let s = self.field_mut(Field::PosePca(hand), "set_pose_pca")?;
        if s.len() != pca.len() {
            return Err(Error::shape(
                format!("PCA pose ({})", hand.name()),
                s.len(),
                pca.len(),
            ));
        }
        s.copy_from_slice(pca);
        Ok(())
    }

    /// Sets the 21 joint distances of `hand`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `d` does not have 21 values.
    pub fn set_joint_distances(&mut self, hand: Hand, d: &[Real]) -> Result<()> {
        let s = self.field_mut(Field::JointDistances(hand), "set_joint_distances")?;
        if s.len() != d.len() {
            return Err(Error::shape(
                format!("joint distances ({})", hand.name()),
                s.len(),
                d.len(),
            ));
        }
        s.copy_from_slice(d);
        Ok(())
    }

    /// Sets the object pose (translation and 6D rotation).
    ///
    /// # Errors
    /// [`Error::MissingField`] for a grasp layout.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, HoiSequence, object_pose::ObjectPose};
    /// let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 1)?;
    /// let pose = ObjectPose::from_column_rotation(&nalgebra::Matrix3::identity(), [0.0, 0.0, 1.0].into());
    /// seq.frame_mut(0)?.set_object_pose(&pose)?;
    /// assert_eq!(seq.frame(0)?.object_translation()?.z, 1.0);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn set_object_pose(&mut self, pose: &ObjectPose) -> Result<()> {
        self.field_mut(Field::ObjectTranslation, "set_object_pose")?
            .copy_from_slice(pose.world_t_obj().as_slice());
        self.field_mut(Field::ObjectRotation, "set_object_pose")?
            .copy_from_slice(&pose.rot6d().0);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constructor_rejects_bad_input() {
        let l = &FrameLayout::GRAB_117;
        assert!(matches!(
            HoiSequence::new(l, vec![]),
            Err(Error::ShapeMismatch { .. })
        ));
        assert!(matches!(
            HoiSequence::new(l, vec![0.0; 118]),
            Err(Error::ShapeMismatch { .. })
        ));
        let mut d = vec![0.0; 234];
        d[150] = Real::NAN;
        match HoiSequence::new(l, d) {
            Err(Error::NonFinite { index, .. }) => assert_eq!(index, 150),
            other => panic!("{other:?}"),
        }
        let s = HoiSequence::new(l, vec![0.0; 234]).unwrap();
        assert_eq!(s.frames(), 2);
        assert!(matches!(
            s.frame(2),
            Err(Error::FrameOutOfRange {
                frame: 2,
                frames: 2
            })
        ));
    }

    #[test]
    fn accessors_read_the_documented_slots() {
        let data: Vec<Real> = (0..117).map(|i| i as Real).collect();
        let s = HoiSequence::new(&FrameLayout::GRAB_117, data).unwrap();
        let f = s.frame(0).unwrap();
        assert_eq!(f.wrist_position(Hand::Left), Vector3::new(0.0, 1.0, 2.0));
        assert_eq!(f.wrist_position(Hand::Right), Vector3::new(3.0, 4.0, 5.0));
        assert_eq!(f.pose_pca(Hand::Left)[0], 6.0);
        assert_eq!(f.pose_pca(Hand::Left).len(), 24);
        assert_eq!(f.orientation_6d(Hand::Left).0[0], 30.0);
        assert_eq!(f.pose_pca(Hand::Right)[23], 59.0);
        assert_eq!(f.orientation_6d(Hand::Right).0[5], 65.0);
        assert_eq!(f.joint_distances(Hand::Left)[0], 66.0);
        assert_eq!(f.joint_distances(Hand::Right)[20], 107.0);
        assert_eq!(
            f.object_translation().unwrap(),
            Vector3::new(108.0, 109.0, 110.0)
        );
        assert_eq!(f.object_rotation_6d().unwrap().0[5], 116.0);
        let h = f.hand(Hand::Right);
        assert_eq!(
            (h.p.x, h.r.0[0], h.theta[0], h.s[0]),
            (3.0, 60.0, 36.0, 87.0)
        );
    }

    #[test]
    fn grasp_layout_has_no_object() {
        let s = HoiSequence::zeros(&FrameLayout::GRAB_117, 3)
            .unwrap()
            .to_grasp();
        assert_eq!(s.dim(), 108);
        let f = s.frame(1).unwrap();
        assert!(matches!(f.object_pose(), Err(Error::MissingField { .. })));
        assert_eq!(f.orientation(Hand::Left), Matrix3::identity());
    }

    #[test]
    fn setters_round_trip() {
        let mut s = HoiSequence::zeros(&FrameLayout::HOT3D_117, 2).unwrap();
        let mut f = s.frame_mut(1).unwrap();
        f.set_pose_pca(Hand::Left, &[1.0; 15]).unwrap();
        assert!(f.set_pose_pca(Hand::Left, &[1.0; 24]).is_err());
        f.set_joint_distances(Hand::Right, &[0.5; 21]).unwrap();
        let pose = ObjectPose::from_rot6d(&Rot6d([0.0, -1.0, 0.0, 1.0, 0.0, 0.0]), Vector3::x());
        f.set_object_pose(&pose).unwrap();
        let v = s.frame(1).unwrap();
        assert_eq!(v.pose_pca(Hand::Left), &[1.0; 15]);
        assert_eq!(v.as_slice()[21], 0.0, "HOT3D slots 21..30 stay untouched");
        assert_eq!(v.joint_distances(Hand::Right), &[0.5; 21]);
        assert_eq!(v.object_pose().unwrap(), pose);
        let mut g = s.to_grasp();
        assert!(g.frame_mut(0).unwrap().set_object_pose(&pose).is_err());
    }

    #[test]
    fn slicing_checks_bounds() {
        let s = HoiSequence::zeros(&FrameLayout::GRAB_117, 5).unwrap();
        assert_eq!(s.slice_frames(1..4).unwrap().frames(), 3);
        assert!(s.slice_frames(3..6).is_err());
        assert!(s.slice_frames(2..2).is_err());
    }
}
