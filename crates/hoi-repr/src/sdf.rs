//! Per-joint signed distances from hand joints to a posed object mesh (paper Sec. IV-A, Eq. 4:
//! `sʰ_{t,k}` from `jʰ_k − Π_{M_t}(jʰ_k)`), the 21 + 21 slots `66..108` of a frame.
//!
//! Sign convention: the distance to the closest surface point, **negative inside** the object
//! (pseudo-normal test on a watertight mesh). This is the opposite sign of trimesh's
//! `proximity.signed_distance`, which is positive inside.

use nalgebra::Point3;

use crate::error::{Error, Result};
use crate::math::Real;
use crate::mesh::ObjectMesh;
use crate::object_pose::ObjectPose;

/// Whether distances carry an inside/outside sign.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::sdf::SignMode;
/// assert_eq!(SignMode::default(), SignMode::Signed);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SignMode {
    /// Negative inside; needs a watertight mesh.
    #[default]
    Signed,
    /// Always non-negative: the documented fallback for open meshes (scans, partial CAD).
    Unsigned,
}

/// The distance of each world-frame point `joints` to the surface of `mesh` posed at `pose`.
///
/// # Errors
/// [`Error::NotWatertight`] for [`SignMode::Signed`] on an open mesh;
/// [`Error::NonFinite`] for a NaN or infinite joint.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{mesh::{ObjectMesh, unit_cube}, object_pose::ObjectPose};
/// use flowhoi_hoi_repr::sdf::{SignMode, joint_distances};
/// use nalgebra::{Matrix3, Point3, Vector3};
/// let (v, f) = unit_cube();
/// let cube = ObjectMesh::new(v, f)?;
/// let pose = ObjectPose::from_column_rotation(&Matrix3::identity(), Vector3::new(0.0, 0.0, 1.0));
/// let joints = [Point3::new(0.0, 0.0, 1.0), Point3::new(0.0, 0.0, 2.0)];
/// let d = joint_distances(&cube, &pose, &joints, SignMode::Signed)?;
/// assert_eq!(d, vec![-0.5, 0.5]);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn joint_distances(
    mesh: &ObjectMesh,
    pose: &ObjectPose,
    joints: &[Point3<Real>],
    mode: SignMode,
) -> Result<Vec<Real>> {
    let mut out = vec![0.0; joints.len()];
    joint_distances_into(mesh, pose, joints, mode, &mut out)?;
    Ok(out)
}

/// [`joint_distances`] into a caller-provided buffer (e.g. a frame's `sdf_left` slots).
///
/// # Errors
/// As [`joint_distances`], plus [`Error::ShapeMismatch`] if `out.len() != joints.len()`.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence};
/// use flowhoi_hoi_repr::{mesh::{ObjectMesh, unit_cube}, object_pose::ObjectPose};
/// use flowhoi_hoi_repr::sdf::{SignMode, joint_distances_into};
/// let (v, f) = unit_cube();
/// let cube = ObjectMesh::new(v, f)?;
/// let joints = [nalgebra::Point3::new(0.0, 0.0, 1.0); 21];
/// let mut d = [0.0; 21];
/// joint_distances_into(&cube, &ObjectPose::identity(), &joints, SignMode::Signed, &mut d)?;
/// let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 1)?;
/// seq.frame_mut(0)?.set_joint_distances(Hand::Left, &d)?;
/// assert_eq!(seq.frame(0)?.joint_distances(Hand::Left)[0], 0.5);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn joint_distances_into(
    mesh: &ObjectMesh,
    pose: &ObjectPose,
    joints: &[Point3<Real>],
    mode: SignMode,
    out: &mut [Real],
) -> Result<()> {
    if out.len() != joints.len() {
        return Err(Error::shape(
            "joint distance output",
            joints.len(),
            out.len(),
        ));
    }
    if mode == SignMode::Signed && !mesh.is_watertight() {
        let d = mesh.edge_defects();
        return Err(Error::NotWatertight {
            boundary_edges: d.boundary,
            non_manifold_edges: d.non_manifold,
        });
    }
    for (i, (j, o)) in joints.iter().zip(out.iter_mut()).enumerate() {
        if let Some(k) = j.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: format!("joint {i}"),
                index: k,
                value: j[k].into(),
            });
        }
        let local = pose.inverse_transform_point(j);
        let q = mesh.closest_point(&local);
        let d = (local - q.point).norm();
        *o = if mode == SignMode::Signed && q.inside {
            -d
        } else {
            d
        };
    }
    Ok(())
}

/// The world-frame closest surface point of each joint, `Π_{M_t}(j)` of Eq. 4, so that
/// `j − Π(j)` is the paper's per-joint offset vector.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{mesh::{ObjectMesh, unit_cube}, object_pose::ObjectPose, sdf::closest_points};
/// use nalgebra::Point3;
/// let (v, f) = unit_cube();
/// let p = closest_points(&ObjectMesh::new(v, f)?, &ObjectPose::identity(), &[Point3::new(2.0, 0.0, 0.0)]);
/// assert_eq!(p[0], Point3::new(0.5, 0.0, 0.0));
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn closest_points(
    mesh: &ObjectMesh,
    pose: &ObjectPose,
    joints: &[Point3<Real>],
) -> Vec<Point3<Real>> {
    joints
        .iter()
        .map(|j| pose.transform_point(&mesh.closest_point(&pose.inverse_transform_point(j)).point))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::unit_cube;
    use crate::rotation::rotmat_from_axis_angle;
    use nalgebra::Vector3;

    #[test]
    fn rotated_cube_distances_match_closed_form() {
        let (v, f) = unit_cube();
        let cube = ObjectMesh::new(v, f).unwrap();
        let r = rotmat_from_axis_angle(&Vector3::new(0.0, 0.0, std::f32::consts::FRAC_PI_4));
        let pose = ObjectPose::from_column_rotation(&r, Vector3::new(1.0, 0.0, 0.0));
        // Along the rotated face normal (1,1,0)/√2 from the centre.
        let n = Vector3::new(1.0, 1.0, 0.0).normalize();
        let joints: Vec<_> = [0.1f32, 0.3, 0.7, 1.5]
            .iter()
            .map(|s| Point3::from(Vector3::x() + n * *s))
            .collect();
        let d = joint_distances(&cube, &pose, &joints, SignMode::Signed).unwrap();
        for (got, s) in d.iter().zip([0.1f32, 0.3, 0.7, 1.5]) {
            assert!((got - (s - 0.5)).abs() < 1e-6, "{got} vs {}", s - 0.5);
        }
    }

    #[test]
    fn open_mesh_needs_unsigned_mode() {
        let (v, mut f) = unit_cube();
        f.truncate(11);
        let m = ObjectMesh::new(v, f).unwrap();
        let p = [Point3::new(0.0, 0.0, 0.0)];
        let e = joint_distances(&m, &ObjectPose::identity(), &p, SignMode::Signed).unwrap_err();
        assert!(
            matches!(
                e,
                Error::NotWatertight {
                    boundary_edges: 3,
                    ..
                }
            ),
            "{e}"
        );
        let d = joint_distances(&m, &ObjectPose::identity(), &p, SignMode::Unsigned).unwrap();
        assert!((d[0] - 0.5).abs() < 1e-6);
    }

    #[test]
    fn nan_joint_is_rejected() {
        let (v, f) = unit_cube();
        let m = ObjectMesh::new(v, f).unwrap();
        let p = [Point3::new(0.0, Real::NAN, 0.0)];
        assert!(joint_distances(&m, &ObjectPose::identity(), &p, SignMode::Signed).is_err());
        let mut out = [0.0; 2];
        let ok = [Point3::origin()];
        assert!(
            joint_distances_into(&m, &ObjectPose::identity(), &ok, SignMode::Signed, &mut out)
                .is_err()
        );
    }
}
