//! Small exact pieces: rotations in the tangent space, the 6D decoding and its derivative,
//! signed distances with their gradients.

use flowhoi_hoi_repr::mesh::ObjectMesh;
use nalgebra::{Matrix3, Point3, Vector3};

pub(crate) use flowhoi_hoi_repr::rotation::{rotmat_from_axis_angle_f64 as expm, skew};

/// The axis vector of a skew-symmetric matrix.
pub(crate) fn vee(s: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(s[(2, 1)], s[(0, 2)], s[(1, 0)])
}

/// The 6D decoding of `flowhoi_hoi_repr::rotation::rotmat_from_rot6d` in `f64` (rows `b1, b2,
/// b3` by Gram–Schmidt) and its derivative along each of the six slots. `None` for a degenerate
/// input (a zero first row, or parallel rows).
pub(crate) fn rot6d_with_derivative(d: &[f64; 6]) -> Option<(Matrix3<f64>, [Matrix3<f64>; 6])> {
    let a1 = Vector3::new(d[0], d[1], d[2]);
    let a2 = Vector3::new(d[3], d[4], d[5]);
    let n1 = a1.norm();
    if n1.is_nan() || n1 <= 1e-12 {
        return None;
    }
    let b1 = a1 / n1;
    let dot = b1.dot(&a2);
    let u = a2 - b1 * dot;
    let nu = u.norm();
    if nu.is_nan() || nu <= 1e-12 {
        return None;
    }
    let b2 = u / nu;
    let b3 = b1.cross(&b2);
    let rows = |b1: &Vector3<f64>, b2: &Vector3<f64>, b3: &Vector3<f64>| {
        Matrix3::new(b1.x, b1.y, b1.z, b2.x, b2.y, b2.z, b3.x, b3.y, b3.z)
    };
    let r = rows(&b1, &b2, &b3);
    let p1 = Matrix3::identity() - b1 * b1.transpose();
    let p2 = Matrix3::identity() - b2 * b2.transpose();
    let dr = std::array::from_fn(|i| {
        let (mut da1, mut da2) = (Vector3::zeros(), Vector3::zeros());
        if i < 3 {
            da1[i] = 1.0;
        } else {
            da2[i - 3] = 1.0;
        }
        let db1 = p1 * da1 / n1;
        let du = da2 - b1 * (db1.dot(&a2) + b1.dot(&da2)) - db1 * dot;
        let db2 = p2 * du / nu;
        let db3 = db1.cross(&b2) + b1.cross(&db2);
        rows(&db1, &db2, &db3)
    });
    Some((r, dr))
}

/// The closest point of triangle `(a, b, c)` to `p` (Ericson, *Real-Time Collision
/// Detection*, 5.1.5), in `f64`.
pub(crate) fn closest_on_triangle(
    p: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    c: &Vector3<f64>,
) -> Vector3<f64> {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// The signed distance of world point `q` to the mesh posed at `(r, p)` (negative inside) and
/// its gradient with respect to `q`, world frame.
///
/// parry finds the closest triangle and the side (its pseudo-normal test); the closest point
/// on that triangle is then recomputed in `f64`, so the distance is a smooth function of `q`
/// to `f64` rounding wherever the closest triangle does not change. The gradient is the unit
/// vector from the closest point (exact off the surface and the medial axis); zero on it.
pub(crate) fn signed_distance(
    mesh: &ObjectMesh,
    r: &Matrix3<f64>,
    p: &Vector3<f64>,
    q: &Point3<f64>,
) -> (f64, Vector3<f64>) {
    use parry3d::query::PointQueryWithLocation;
    let local = r.transpose() * (q.coords - p);
    let lp = Point3::new(local.x as f32, local.y as f32, local.z as f32);
    let tm = mesh.trimesh();
    let (proj, (face, _)) = tm.project_local_point_and_get_location(&lp, false);
    let tri = tm.triangle(face);
    let f = |v: &Point3<f32>| v.coords.cast::<f64>();
    let s = closest_on_triangle(&local, &f(&tri.a), &f(&tri.b), &f(&tri.c));
    let diff = local - s;
    let d = diff.norm();
    let sign = if proj.is_inside { -1.0 } else { 1.0 };
    let n_local = if d > 1e-12 {
        diff / d
    } else {
        Vector3::zeros()
    };
    (sign * d, r * n_local * sign)
}

#[cfg(test)]
mod tests {
    use super::*;
    use flowhoi_hoi_repr::rotation::{Rot6d, rotmat_from_rot6d};

    #[test]
    fn rot6d_matches_the_reference_and_its_derivative_central_differences() {
        let d = [0.3, -0.8, 0.5, 0.9, 0.2, -0.1];
        let (r, dr) = rot6d_with_derivative(&d).unwrap();
        let want = rotmat_from_rot6d(&Rot6d(d.map(|x| x as f32))).cast::<f64>();
        assert!((r - want).norm() < 1e-6);
        let h = 1e-6;
        for i in 0..6 {
            let (mut a, mut b) = (d, d);
            a[i] += h;
            b[i] -= h;
            let fd = (rot6d_with_derivative(&a).unwrap().0 - rot6d_with_derivative(&b).unwrap().0)
                / (2.0 * h);
            assert!((fd - dr[i]).norm() < 1e-8, "slot {i}");
        }
        assert!(rot6d_with_derivative(&[0.0; 6]).is_none());
        assert!(rot6d_with_derivative(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]).is_none());
    }

    #[test]
    fn expm_is_a_rotation_with_the_right_axis() {
        let w = Vector3::new(0.3, -0.2, 0.9);
        let r = expm(&w);
        assert!((r * r.transpose() - Matrix3::identity()).norm() < 1e-12);
        assert!((r * w - w).norm() < 1e-12);
        assert!((expm(&Vector3::zeros()) - Matrix3::identity()).norm() == 0.0);
    }
}
