//! Object poses, with the two row-vector conventions found in HOI data made explicit (spec §8).
//!
//! Internally a pose is `world_r_obj` and `world_t_obj` in the column-vector convention:
//! `v_world = world_r_obj · v_obj + world_t_obj`. For row-vector vertex arrays (`N × 3`) that is
//! `V_world = V_obj · Rᵀ + t`, what the FlowHOI renderer does with the 6D of slots `111..117`.
//!
//! GRAB stores object rotations for the *other* row-vector form, `V_world = V_obj · R + t`. Both
//! appear in the wild, and confusing them silently transposes every object. So there is no
//! `ObjectPose::new(r, t)`: each convention has its own named constructor.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::math::Real;
use crate::rotation::{Rot6d, rot6d_from_rotmat, rotmat_from_rot6d};

/// A rigid object pose: `v_world = world_r_obj · v_obj + world_t_obj`.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::object_pose::ObjectPose;
/// use nalgebra::{Matrix3, Point3, Vector3};
/// // 90° about z.
/// let r = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
/// let t = Vector3::new(0.0, 0.0, 1.0);
/// let flowhoi = ObjectPose::from_column_rotation(&r, t);
/// let grab = ObjectPose::from_grab_row_rotation(&r, t);
/// let p = Point3::new(1.0, 0.0, 0.0);
/// assert_eq!(flowhoi.transform_point(&p), Point3::new(0.0, 1.0, 1.0));
/// assert_eq!(grab.transform_point(&p), Point3::new(0.0, -1.0, 1.0));
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectPose {
    world_r_obj: Matrix3<Real>,
    world_t_obj: Vector3<Real>,
}

impl ObjectPose {
    /// The identity pose.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::object_pose::ObjectPose;
    /// let p = nalgebra::Point3::new(1.0, 2.0, 3.0);
    /// assert_eq!(ObjectPose::identity().transform_point(&p), p);
    /// ```
    pub fn identity() -> Self {
        ObjectPose {
            world_r_obj: Matrix3::identity(),
            world_t_obj: Vector3::zeros(),
        }
    }

    /// From a column-vector rotation: `v_world = R · v_obj + t`, equivalently the row-vector
    /// form `V_world = V_obj · Rᵀ + t` (FlowHOI's renderer and PyTorch3D).
    ///
    /// `world_r_obj` should be a rotation; it is stored as given.
    pub fn from_column_rotation(world_r_obj: &Matrix3<Real>, world_t_obj: Vector3<Real>) -> Self {
        ObjectPose {
            world_r_obj: *world_r_obj,
            world_t_obj,
        }
    }

    /// From GRAB's row-vector rotation: `V_world = V_obj · R_grab + t`.
    ///
    /// This is what GRAB's `object.params.global_orient` (as a matrix) means, so
    /// `world_r_obj = R_grabᵀ`.
    pub fn from_grab_row_rotation(r_grab: &Matrix3<Real>, world_t_obj: Vector3<Real>) -> Self {
        ObjectPose {
            world_r_obj: r_grab.transpose(),
            world_t_obj,
        }
    }

    /// From the 6D rotation and translation of a FlowHOI frame (slots `111..117`, `108..111`).
    ///
    /// The 6D is decoded by Gram–Schmidt ([`rotmat_from_rot6d`]), so any network output gives a
    /// proper rotation.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{object_pose::ObjectPose, rotation::Rot6d};
    /// let pose = ObjectPose::from_rot6d(&Rot6d::IDENTITY, nalgebra::Vector3::new(0.0, 0.0, 0.5));
    /// assert_eq!(pose.rot6d(), Rot6d::IDENTITY);
    /// assert_eq!(pose.world_t_obj().z, 0.5);
    /// ```
    pub fn from_rot6d(rot: &Rot6d, world_t_obj: Vector3<Real>) -> Self {
        ObjectPose {
            world_r_obj: rotmat_from_rot6d(rot),
            world_t_obj,
        }
    }

    /// From a nalgebra isometry (`world_t_obj ∘ world_r_obj`).
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::object_pose::ObjectPose;
    /// use nalgebra::{Isometry3, Vector3};
    /// let iso = Isometry3::new(Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.3));
    /// let pose = ObjectPose::from_isometry(&iso);
    /// approx::assert_relative_eq!(pose.to_isometry(), iso, epsilon = 1e-6);
    /// ```
    pub fn from_isometry(world_from_obj: &Isometry3<Real>) -> Self {
        ObjectPose {
            world_r_obj: world_from_obj.rotation.to_rotation_matrix().into_inner(),
            world_t_obj: world_from_obj.translation.vector,
        }
    }

    /// The rotation in the column-vector convention.
    pub fn world_r_obj(&self) -> &Matrix3<Real> {
        &self.world_r_obj
    }

    /// The rotation GRAB would store: `R_grab = world_r_objᵀ`.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::object_pose::ObjectPose;
    /// use nalgebra::{Matrix3, Vector3};
    /// let r = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    /// let pose = ObjectPose::from_grab_row_rotation(&r, Vector3::zeros());
    /// assert_eq!(pose.grab_row_rotation(), r);
    /// assert_eq!(*pose.world_r_obj(), r.transpose());
    /// ```
    pub fn grab_row_rotation(&self) -> Matrix3<Real> {
        self.world_r_obj.transpose()
    }

    /// The translation.
    pub fn world_t_obj(&self) -> &Vector3<Real> {
        &self.world_t_obj
    }

    /// The 6D of the rotation, as FlowHOI frames store it.
    pub fn rot6d(&self) -> Rot6d {
        rot6d_from_rotmat(&self.world_r_obj)
    }

    /// The pose as an isometry (the rotation is re-orthonormalised by nalgebra).
    pub fn to_isometry(&self) -> Isometry3<Real> {
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            self.world_r_obj,
        ));
        Isometry3::from_parts(Translation3::from(self.world_t_obj), rot)
    }

    /// Maps a point from the object frame to the world.
    pub fn transform_point(&self, p_obj: &Point3<Real>) -> Point3<Real> {
        Point3::from(self.world_r_obj * p_obj.coords + self.world_t_obj)
    }

    /// Maps a point from the world to the object frame (uses `Rᵀ`, so `R` must be a rotation).
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::object_pose::ObjectPose;
    /// use nalgebra::{Matrix3, Point3, Vector3};
    /// let pose = ObjectPose::from_column_rotation(&Matrix3::identity(), Vector3::new(0.0, 0.0, 1.0));
    /// let p = Point3::new(0.1, 0.2, 0.3);
    /// approx::assert_relative_eq!(pose.inverse_transform_point(&pose.transform_point(&p)), p, epsilon = 1e-6);
    /// assert_eq!(pose.transform_points(&[p])[0], Point3::new(0.1, 0.2, 1.3));
    /// ```
    pub fn inverse_transform_point(&self, p_world: &Point3<Real>) -> Point3<Real> {
        Point3::from(self.world_r_obj.transpose() * (p_world.coords - self.world_t_obj))
    }

    /// Maps a row-major `N × 3` vertex buffer from the object frame to the world.
    pub fn transform_points(&self, points_obj: &[Point3<Real>]) -> Vec<Point3<Real>> {
        points_obj.iter().map(|p| self.transform_point(p)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::rotmat_from_axis_angle;
    use approx::assert_relative_eq;

    #[test]
    fn grab_convention_is_row_vector_times_r() {
        let r = rotmat_from_axis_angle(&Vector3::new(0.3, -0.2, 0.9));
        let t = Vector3::new(0.1, 0.2, 0.3);
        let v = nalgebra::RowVector3::new(0.05, -0.02, 0.07);
        let pose = ObjectPose::from_grab_row_rotation(&r, t);
        let expected = v * r + t.transpose(); // GRAB: v @ R + t
        let got = pose.transform_point(&Point3::new(v.x, v.y, v.z));
        assert_relative_eq!(got.coords, expected.transpose(), epsilon = 1e-6);
        assert_relative_eq!(pose.grab_row_rotation(), r, epsilon = 0.0);
    }

    #[test]
    fn flowhoi_convention_is_row_vector_times_r_transposed() {
        let r = rotmat_from_axis_angle(&Vector3::new(-0.7, 0.4, 0.1));
        let t = Vector3::new(-0.3, 0.0, 0.5);
        let v = nalgebra::RowVector3::new(0.01, 0.03, -0.04);
        let pose = ObjectPose::from_rot6d(&rot6d_from_rotmat(&r), t);
        let expected = v * r.transpose() + t.transpose(); // renderer: V · Rᵀ + t
        let got = pose.transform_point(&Point3::new(v.x, v.y, v.z));
        assert_relative_eq!(got.coords, expected.transpose(), epsilon = 1e-6);
        let back = pose.inverse_transform_point(&got);
        assert_relative_eq!(back.coords, v.transpose(), epsilon = 1e-6);
    }

    #[test]
    fn isometry_round_trip() {
        let r = rotmat_from_axis_angle(&Vector3::new(1.0, 2.0, -0.5));
        let pose = ObjectPose::from_column_rotation(&r, Vector3::new(1.0, 2.0, 3.0));
        let iso = pose.to_isometry();
        let back = ObjectPose::from_isometry(&iso);
        assert_relative_eq!(*back.world_r_obj(), r, epsilon = 1e-6);
        let p = Point3::new(0.2, -0.1, 0.4);
        assert_relative_eq!(iso * p, pose.transform_point(&p), epsilon = 1e-6);
    }
}
