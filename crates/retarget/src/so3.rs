//! Small SO(3) helpers: the exponential and logarithm maps and the inverse right Jacobian.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// `[v]×`, the cross-product matrix.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// `exp([w]×)` as a unit quaternion.
pub(crate) fn exp(w: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*w)
}

/// `log(R)` as a rotation vector with angle in `[0, π]`: the geodesic SO(3) distance is its
/// norm.
pub(crate) fn log(r: &UnitQuaternion<f64>) -> Vector3<f64> {
    r.scaled_axis()
}

/// `J_r^{-1}(φ)`: `log(R · exp(ω)) ≈ log(R) + J_r^{-1}(log R) · ω` for small `ω`.
///
/// Closed form `I + ½[φ]× + (1/θ² − (1 + cos θ) / (2θ sin θ)) [φ]×²`, with its series near 0.
pub(crate) fn right_jacobian_inv(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta = phi.norm();
    let k = hat(phi);
    let c = if theta < 1e-4 {
        1.0 / 12.0 + theta * theta / 720.0
    } else if theta > std::f64::consts::PI - 1e-6 {
        // The coefficient diverges at π (log is not differentiable there); cap it.
        let t = std::f64::consts::PI - 1e-6;
        1.0 / (t * t) - (1.0 + t.cos()) / (2.0 * t * t.sin())
    } else {
        1.0 / (theta * theta) - (1.0 + theta.cos()) / (2.0 * theta * theta.sin())
    };
    Matrix3::identity() + k * 0.5 + k * k * c
}

/// Geodesic angle between two rotations, radians.
pub fn geodesic(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b)
}

/// A rotation matrix with orthonormal columns `x`, `y`, `z` from two directions: `z` along
/// `primary`, `y` along the part of `secondary` orthogonal to it, `x = y × z`.
///
/// Returns None when the directions are degenerate (zero or parallel).
pub(crate) fn frame_from_directions(
    primary: &Vector3<f64>,
    secondary: &Vector3<f64>,
) -> Option<UnitQuaternion<f64>> {
    let z = primary.try_normalize(1e-12)?;
    let y = (secondary - z * z.dot(secondary)).try_normalize(1e-9)?;
    let x = y.cross(&z);
    let m = Matrix3::from_columns(&[x, y, z]);
    Some(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(m),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn right_jacobian_inverse_matches_finite_differences() {
        for phi in [
            Vector3::new(0.3, -0.2, 0.5),
            Vector3::new(1e-6, 0.0, 2e-6),
            Vector3::new(2.0, 1.0, -0.5),
        ] {
            let r = exp(&phi);
            let jinv = right_jacobian_inv(&phi);
            for axis in 0..3 {
                let mut w = Vector3::zeros();
                w[axis] = 1e-7;
                let fd = (log(&(r * exp(&w))) - log(&r)) / 1e-7;
                let col = jinv.column(axis);
                assert!(
                    (fd - col).norm() < 1e-5,
                    "{phi:?} axis {axis}: {fd:?} vs {col:?}"
                );
            }
        }
    }

    #[test]
    fn frame_is_orthonormal_and_right_handed() {
        let q = frame_from_directions(&Vector3::new(0.1, 0.2, 1.0), &Vector3::new(0.0, 1.0, 0.3))
            .unwrap();
        let m = q.to_rotation_matrix();
        assert!((m.matrix().determinant() - 1.0).abs() < 1e-12);
        assert!(frame_from_directions(&Vector3::z(), &Vector3::z()).is_none());
    }
}
