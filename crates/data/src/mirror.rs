//! Mirroring a 117-D sequence across a world plane, swapping the hands (a documented
//! augmentation option; off by default).
//!
//! With `S_w` the world reflection (across `x = 0` by default) and `S_h` the reflection that
//! maps the right MANO template onto the left one in the hands' own frame (found from the two
//! models: MANO's official hands mirror across their `x` axis, flowhoi's embedded hand across
//! `z`), the left hand of the mirrored sequence is the right hand of the source:
//! - wrist `p' = S_w p`; orientation `R' = S_w R S_h` (a proper rotation);
//! - articulation: each joint's axis-angle `ω' = −S_h ω`, then projected onto the other hand's
//!   PCA basis by least squares (exact when the two bases mirror each other);
//! - joint distances are copied (the mirrored object is the mirror image);
//! - object `t' = S_w t`, `R' = S_w R S_w`: the pose of the **mirrored mesh** `S_w v`
//!   ([`mirror_mesh`]), whose BPS must be computed anew.

use flowhoi_hoi_repr::layout::ManoConvention;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::rotation::rot6d_from_rotmat;
use flowhoi_hoi_repr::{Hand, HoiSequence};
use flowhoi_mano::{HandModel, HandParams, HandPose};
use nalgebra::{DMatrix, DVector, Matrix3, Point3};

/// Why a sequence cannot be mirrored.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MirrorError {
    /// The two hand models are not mirror images across any axis.
    #[error("the left and right templates are not mirror images (best axis {axis}: {error} m)")]
    NotMirrored {
        /// The best axis.
        axis: usize,
        /// Its largest vertex mismatch.
        error: f32,
    },
    /// A world axis other than 0, 1, 2.
    #[error("world axis {0} is not 0, 1 or 2")]
    Axis(usize),
    /// The sequence has no object or is not a GRAB-convention layout.
    #[error("mirroring needs a 117-D GRAB-convention sequence, got {0}")]
    Layout(&'static str),
    /// A mesh that cannot be rebuilt, or hand models whose PCA bases cannot be mirrored.
    #[error("mirrored mesh: {0}")]
    Mesh(String),
    /// The mirrored mesh or sequence was refused (its cause is the source).
    #[error("mirroring: {0}")]
    Repr(#[from] flowhoi_hoi_repr::Error),
}

fn reflect(axis: usize) -> Matrix3<f32> {
    let mut s = Matrix3::identity();
    s[(axis, axis)] = -1.0;
    s
}

/// The hand-frame axis across which `right`'s rest skeleton mirrors onto `left`'s, if one fits
/// within 1 mm at every joint.
///
/// # Errors
/// [`MirrorError::NotMirrored`] with the best axis and its mismatch otherwise.
///
/// # Example
/// ```
/// use flowhoi_mano::embedded::embedded_hand;
/// use flowhoi_hoi_repr::Hand;
/// let axis = flowhoi_data::mirror::hand_mirror_axis(embedded_hand(Hand::Left), embedded_hand(Hand::Right));
/// assert_eq!(axis.ok(), Some(2));
/// ```
pub fn hand_mirror_axis(left: &HandModel, right: &HandModel) -> Result<usize, MirrorError> {
    // The rest joints correspond one to one (the two templates' vertex orders need not).
    let rest = |m: &HandModel| {
        m.forward(&HandParams::new(HandPose::AxisAngle([0.0; 45])).flat_hand_mean(true))
            .map(|o| o.joints)
    };
    let mut best = (0, f32::INFINITY);
    if let (Ok(l), Ok(r)) = (rest(left), rest(right)) {
        for axis in 0..3 {
            let s = reflect(axis);
            let err = l
                .iter()
                .zip(&r)
                .map(|(a, b)| (a.coords - s * b.coords).amax())
                .fold(0.0f32, f32::max);
            if err < best.1 {
                best = (axis, err);
            }
        }
    }
    if best.1 <= 1e-3 {
        Ok(best.0)
    } else {
        Err(MirrorError::NotMirrored {
            axis: best.0,
            error: best.1,
        })
    }
}

/// The object mesh reflected across world axis `axis` (faces re-wound to stay outward).
///
/// # Errors
/// [`MirrorError::Axis`], [`MirrorError::Mesh`].
pub fn mirror_mesh(mesh: &ObjectMesh, axis: usize) -> Result<ObjectMesh, MirrorError> {
    if axis > 2 {
        return Err(MirrorError::Axis(axis));
    }
    let v: Vec<Point3<f32>> = mesh
        .vertices()
        .iter()
        .map(|p| {
            let mut q = *p;
            q[axis] = -q[axis];
            q
        })
        .collect();
    let f: Vec<[u32; 3]> = mesh.faces().iter().map(|t| [t[0], t[2], t[1]]).collect();
    ObjectMesh::new(v, f).map_err(MirrorError::from)
}

/// `seq` reflected across world axis `world_axis`, hands swapped (see the module docs).
///
/// # Errors
/// [`MirrorError::NotMirrored`] if the models do not mirror; [`MirrorError::Axis`];
/// [`MirrorError::Layout`] for a layout without an object or with the HOT3D convention.
///
/// # Example
/// ```
/// use flowhoi_data::mirror::mirror_sequence;
/// use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
/// use flowhoi_mano::embedded::embedded_hand;
/// use flowhoi_hoi_repr::Hand;
/// let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 2)?;
/// seq.frame_mut(1)?.set_wrist_position(Hand::Right, [0.3, 0.1, 0.0].into());
/// let (l, r) = (embedded_hand(Hand::Left), embedded_hand(Hand::Right));
/// let m = mirror_sequence(&seq, l, r, 0)?;
/// assert_eq!(m.frame(1)?.wrist_position(Hand::Left), nalgebra::Vector3::new(-0.3, 0.1, 0.0));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn mirror_sequence(
    seq: &HoiSequence,
    left: &HandModel,
    right: &HandModel,
    world_axis: usize,
) -> Result<HoiSequence, MirrorError> {
    if world_axis > 2 {
        return Err(MirrorError::Axis(world_axis));
    }
    let layout = seq.layout();
    if !layout.has_object() || layout.mano_convention() != ManoConvention::Grab {
        return Err(MirrorError::Layout(layout.name()));
    }
    let h_axis = hand_mirror_axis(left, right)?;
    let sw = reflect(world_axis);
    let sh = reflect(h_axis);
    let n = layout.pca_len();
    // Least-squares projectors onto each hand's first n components: c = (C Cᵀ)⁻¹ C ω.
    let basis = |m: &HandModel| DMatrix::from_row_slice(n, 45, &m.hands_components()[..n * 45]);
    let projector = |c: &DMatrix<f32>| -> Option<DMatrix<f32>> {
        let gram = c * c.transpose();
        gram.try_inverse().map(|g| g * c)
    };
    let (cl, cr) = (basis(left), basis(right));
    let (pl, pr) = match (projector(&cl), projector(&cr)) {
        (Some(a), Some(b)) => (a, b),
        _ => {
            return Err(MirrorError::Mesh("a PCA basis is rank-deficient".into()));
        }
    };
    let mut out = seq.clone();
    for t in 0..seq.frames() {
        let src = seq.frame(t).map_err(MirrorError::from)?;
        let mut dst = out.frame_mut(t).map_err(MirrorError::from)?;
        for (from, to, c_from, p_to) in [
            (Hand::Right, Hand::Left, &cr, &pl),
            (Hand::Left, Hand::Right, &cl, &pr),
        ] {
            dst.set_wrist_position(to, sw * src.wrist_position(from));
            let r = sw * src.orientation(from) * sh;
            dst.set_orientation_6d(to, &rot6d_from_rotmat(&r));
            let pca = DVector::from_column_slice(&src.pose_pca(from)[..n]);
            let mut pose = c_from.transpose() * pca;
            for j in 0..15 {
                for k in 0..3 {
                    if k != h_axis {
                        pose[3 * j + k] = -pose[3 * j + k];
                    }
                }
            }
            let c = p_to * pose;
            let mut slots = vec![0.0; layout.pca_len()];
            slots.copy_from_slice(c.as_slice());
            dst.set_pose_pca(to, &slots).map_err(MirrorError::from)?;
            dst.set_joint_distances(to, src.joint_distances(from))
                .map_err(MirrorError::from)?;
        }
        let pose = src.object_pose().map_err(MirrorError::from)?;
        let r = sw * pose.world_r_obj() * sw;
        let mirrored = ObjectPose::from_column_rotation(&r, sw * pose.world_t_obj());
        dst.set_object_pose(&mirrored).map_err(MirrorError::from)?;
    }
    Ok(out)
}
