//! Rotation representations and conversions (spec §1.4; paper Sec. IV-A, the 6D representation
//! of Zhou et al.).
//!
//! Conventions, fixed for the whole workspace:
//! - A rotation matrix acts on **column vectors**: `v_world = R · v_local`.
//! - The 6D representation is the PyTorch3D one that the released FlowHOI code uses: the **first
//!   two rows** of `R`, row-major, `[R00, R01, R02, R10, R11, R12]`. Decoding is a row-wise
//!   Gram–Schmidt with `max(‖·‖, 1e-12)` normalisation, done in `f32` in the same order as the
//!   reference so that results agree bit-for-bit in the common case.
//! - Axis-angle vectors are `θ · axis` (radians), as MANO and SciPy's `as_rotvec` use them.
//! - Quaternions are nalgebra unit quaternions (scalar `w` plus vector `i, j, k`).
//!
//! Every conversion exists in three forms: one value (`rotmat_from_rot6d`), a batch of typed
//! values (`rotmat_from_rot6d_batch`), and flat row-major slices
//! (`rotmat_from_rot6d_slice`), the last for feature buffers such as a `T × 117` sequence.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::error::{Error, Result};
use crate::math::Real;

/// The normalisation floor of PyTorch's `F.normalize`, used by the 6D decoder.
const NORMALIZE_EPS: Real = 1e-12;
/// Below this angle (radians) the Rodrigues coefficients are evaluated by their Taylor series.
const SMALL_ANGLE: f64 = 1e-6;
/// Floats in one 6D rotation.
pub const ROT6D_DIM: usize = 6;
/// Floats in one row-major 3 × 3 matrix.
pub const ROTMAT_DIM: usize = 9;
/// Floats in one axis-angle vector.
pub const AXIS_ANGLE_DIM: usize = 3;
/// Floats in one quaternion in the flat slice form, `[w, x, y, z]`.
pub const QUAT_DIM: usize = 4;

/// A rotation in the 6D representation: the first two rows of the rotation matrix.
///
/// Any 6 finite numbers decode to a rotation ([`rotmat_from_rot6d`]); only those that came from
/// a rotation round-trip exactly.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::{Rot6d, rotmat_from_rot6d};
/// let r = rotmat_from_rot6d(&Rot6d::IDENTITY);
/// assert_eq!(r, nalgebra::Matrix3::identity());
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rot6d(pub [Real; ROT6D_DIM]);

impl Rot6d {
    /// The identity rotation, `[1, 0, 0, 0, 1, 0]`.
    pub const IDENTITY: Rot6d = Rot6d([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);

    /// Reads a 6D rotation from the first 6 values of `values`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if `values` does not hold exactly 6 numbers.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::rotation::Rot6d;
    /// let r = Rot6d::from_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0])?;
    /// assert_eq!(r, Rot6d::IDENTITY);
    /// assert!(Rot6d::from_slice(&[1.0; 5]).is_err());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn from_slice(values: &[Real]) -> Result<Self> {
        let array: [Real; ROT6D_DIM] = values
            .try_into()
            .map_err(|_| Error::shape("6D rotation", ROT6D_DIM, values.len()))?;
        Ok(Rot6d(array))
    }

    /// Re-orthonormalises by a 6D → matrix → 6D round trip (what the released sampler does to
    /// the generated hand orientations, spec §5.7).
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::rotation::Rot6d;
    /// let r = Rot6d([2.0, 0.0, 0.0, 0.1, 3.0, 0.0]).reorthonormalized();
    /// assert_eq!(r, Rot6d::IDENTITY);
    /// ```
    pub fn reorthonormalized(&self) -> Rot6d {
        rot6d_from_rotmat(&rotmat_from_rot6d(self))
    }
}

fn normalize_or_zero(v: Vector3<Real>) -> Vector3<Real> {
    // PyTorch `F.normalize`: v / max(‖v‖, eps), with the norm computed in f32.
    let norm = (v.x * v.x + v.y * v.y + v.z * v.z).sqrt();
    v / norm.max(NORMALIZE_EPS)
}

/// Decodes a 6D rotation into a rotation matrix by row-wise Gram–Schmidt (spec §1.4).
///
/// `b1 = a1/‖a1‖`, `b2 = normalize(a2 − (b1·a2) b1)`, `b3 = b1 × b2`, `R = [b1; b2; b3]` (rows).
/// Degenerate inputs (a zero `a1`, or `a2 ∥ a1`) give zero rows, exactly as the reference does.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::{Rot6d, rotmat_from_rot6d};
/// // 90° about z: the first two rows of [[0,-1,0],[1,0,0],[0,0,1]].
/// let r = rotmat_from_rot6d(&Rot6d([0.0, -1.0, 0.0, 1.0, 0.0, 0.0]));
/// assert_eq!(r * nalgebra::Vector3::x(), nalgebra::Vector3::y());
/// ```
pub fn rotmat_from_rot6d(d6: &Rot6d) -> Matrix3<Real> {
    let d = &d6.0;
    let a1 = Vector3::new(d[0], d[1], d[2]);
    let a2 = Vector3::new(d[3], d[4], d[5]);
    let b1 = normalize_or_zero(a1);
    let dot = b1.x * a2.x + b1.y * a2.y + b1.z * a2.z;
    let b2 = normalize_or_zero(a2 - b1 * dot);
    let b3 = b1.cross(&b2);
    Matrix3::new(b1.x, b1.y, b1.z, b2.x, b2.y, b2.z, b3.x, b3.y, b3.z)
}

/// Encodes a rotation matrix as 6D: its first two rows (spec §1.4).
///
/// Works for any 3 × 3 matrix (the reference applies it to general matrices too).
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::{Rot6d, rot6d_from_rotmat};
/// assert_eq!(rot6d_from_rotmat(&nalgebra::Matrix3::identity()), Rot6d::IDENTITY);
/// ```
pub fn rot6d_from_rotmat(m: &Matrix3<Real>) -> Rot6d {
    Rot6d([
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
    ])
}

/// The cross-product matrix `[w]×` (`[w]× v = w × v`).
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::skew;
/// use nalgebra::Vector3;
/// let (w, v) = (Vector3::new(1.0, 2.0, 3.0), Vector3::new(-0.5, 0.25, 2.0));
/// assert_eq!(skew(&w) * v, w.cross(&v));
/// ```
pub fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// [`rotmat_from_axis_angle`] in `f64` throughout: `exp([w]×)` (Rodrigues' formula, Taylor
/// series for `θ < 1e-6`). The MANO forward pass and the solvers that step on rotations use it.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::rotmat_from_axis_angle_f64;
/// use nalgebra::Vector3;
/// let w = Vector3::new(0.3, -0.2, 0.9);
/// let r = rotmat_from_axis_angle_f64(&w);
/// assert!((r * w - w).norm() < 1e-15);
/// assert!((r * r.transpose() - nalgebra::Matrix3::identity()).norm() < 1e-15);
/// ```
pub fn rotmat_from_axis_angle_f64(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let theta = theta2.sqrt();
    // R = I + a K + b K², a = sin θ / θ, b = (1 − cos θ) / θ².
    let (a, b) = if theta < SMALL_ANGLE {
        (1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0)
    } else {
        (theta.sin() / theta, (1.0 - theta.cos()) / theta2)
    };
    let k = skew(w);
    Matrix3::identity() + k * a + k * k * b
}

/// Rotation matrix of an axis-angle vector `θ · axis` (Rodrigues' formula).
///
/// Evaluated in `f64` with Taylor series for `θ < 1e-6`, so it is exact to rounding near the
/// identity and has no singularity.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::rotmat_from_axis_angle;
/// use nalgebra::Vector3;
/// let r = rotmat_from_axis_angle(&Vector3::new(0.0, 0.0, std::f32::consts::FRAC_PI_2));
/// approx::assert_relative_eq!(r * Vector3::x(), Vector3::y(), epsilon = 1e-6);
/// ```
pub fn rotmat_from_axis_angle(axis_angle: &Vector3<Real>) -> Matrix3<Real> {
    rotmat_from_axis_angle_f64(&axis_angle.cast::<f64>()).cast::<Real>()
}

/// Axis-angle vector `θ · axis` of a rotation matrix, with `θ ∈ [0, π]`.
///
/// Stable over the whole range: the angle comes from `atan2(sin, cos)`; near `θ = 0` the axis
/// scale uses the series of `θ / sin θ`; past `θ = π/2` the axis is read from the symmetric
/// part of `R` (whose conditioning does not degrade toward π), with its sign taken from the
/// antisymmetric part. At exactly `π` either sign is valid.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::{axis_angle_from_rotmat, rotmat_from_axis_angle};
/// use nalgebra::Vector3;
/// let w = Vector3::new(0.3, -1.2, 2.0);
/// let back = axis_angle_from_rotmat(&rotmat_from_axis_angle(&w));
/// approx::assert_relative_eq!(back, w, epsilon = 1e-5);
/// ```
pub fn axis_angle_from_rotmat(m: &Matrix3<Real>) -> Vector3<Real> {
    let r = m.cast::<f64>();
    let cos = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    // vee of the antisymmetric part: sin θ · axis.
    let v = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    ) * 0.5;
    let sin = v.norm();
    let theta = sin.atan2(cos);
    // The antisymmetric part gives `sin θ · a`: dividing by `sin θ` scales the entries'
    // rounding by `θ / sin θ`, which grows without bound toward π (4.7e-5 of error at
    // θ = π − 3.2e-3 after a 6D round trip in f32). The symmetric part gives
    // `(1 − cos θ) a aᵀ`, whose error scales as `1 / (1 − cos θ)` ≤ 1 past π/2, where it is
    // the better conditioned of the two.
    if cos >= 0.0 {
        let scale = if sin < SMALL_ANGLE {
            1.0 + theta * theta / 6.0
        } else {
            theta / sin
        };
        return (v * scale).cast::<Real>();
    }
    // Past π/2: (R + Rᵀ)/2 − cos θ · I = (1 − cos θ) a aᵀ.
    let sym = (r + r.transpose()) * 0.5 - Matrix3::identity() * cos;
    let outer = sym / (1.0 - cos);
    let k = (0..3)
        .max_by(|&i, &j| outer[(i, i)].total_cmp(&outer[(j, j)]))
        .unwrap_or(0);
    let ak = outer[(k, k)].max(0.0).sqrt();
    let mut axis = if ak > 0.0 {
        outer.column(k) / ak
    } else {
        Vector3::x()
    };
    axis.normalize_mut();
    if axis.dot(&v) < 0.0 {
        axis = -axis;
    }
    (axis * theta).cast::<Real>()
}

/// Unit quaternion of a rotation matrix (Shepperd's method, via nalgebra).
///
/// `m` should be a rotation; use [`rotmat_from_rot6d`] first for raw network outputs.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::quat_from_rotmat;
/// let q = quat_from_rotmat(&nalgebra::Matrix3::identity());
/// assert_eq!(q, nalgebra::UnitQuaternion::identity());
/// ```
pub fn quat_from_rotmat(m: &Matrix3<Real>) -> UnitQuaternion<Real> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*m))
}

/// Rotation matrix of a unit quaternion.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::rotmat_from_quat;
/// let r = rotmat_from_quat(&nalgebra::UnitQuaternion::identity());
/// assert_eq!(r, nalgebra::Matrix3::identity());
/// ```
pub fn rotmat_from_quat(q: &UnitQuaternion<Real>) -> Matrix3<Real> {
    q.to_rotation_matrix().into_inner()
}

/// Unit quaternion of an axis-angle vector.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::quat_from_axis_angle;
/// let q = quat_from_axis_angle(&nalgebra::Vector3::new(0.0, 0.0, 1.0));
/// approx::assert_relative_eq!(q.angle(), 1.0, epsilon = 1e-6);
/// ```
pub fn quat_from_axis_angle(axis_angle: &Vector3<Real>) -> UnitQuaternion<Real> {
    UnitQuaternion::from_scaled_axis(*axis_angle)
}

/// Axis-angle vector of a unit quaternion, with angle in `[0, π]`.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::{axis_angle_from_quat, quat_from_axis_angle};
/// let w = nalgebra::Vector3::new(0.1, 0.2, -0.3);
/// approx::assert_relative_eq!(axis_angle_from_quat(&quat_from_axis_angle(&w)), w, epsilon = 1e-6);
/// ```
pub fn axis_angle_from_quat(q: &UnitQuaternion<Real>) -> Vector3<Real> {
    q.scaled_axis()
}

/// The SO(3) geodesic distance: the angle in `[0, π]` of `aᵀ b`, in radians.
///
/// Computed as `atan2(‖vee(asym)‖, (tr − 1)/2)` in `f64`, which is accurate at both ends of the
/// range (an `acos` of the trace loses half the digits near 0).
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::{geodesic_distance, rotmat_from_axis_angle};
/// let a = rotmat_from_axis_angle(&nalgebra::Vector3::new(0.0, 0.0, 0.25));
/// let b = rotmat_from_axis_angle(&nalgebra::Vector3::new(0.0, 0.0, -0.5));
/// approx::assert_relative_eq!(geodesic_distance(&a, &b), 0.75, epsilon = 1e-6);
/// ```
pub fn geodesic_distance(a: &Matrix3<Real>, b: &Matrix3<Real>) -> Real {
    let r = (a.transpose() * b).cast::<f64>();
    let cos = (r.trace() - 1.0) * 0.5;
    let sin = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    )
    .norm()
        * 0.5;
    sin.atan2(cos) as Real
}

fn mat_from_row_major(v: &[Real]) -> Matrix3<Real> {
    Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8])
}

fn write_row_major(m: &Matrix3<Real>, out: &mut [Real]) {
    for (i, o) in out.iter_mut().enumerate().take(ROTMAT_DIM) {
        *o = m[(i / 3, i % 3)];
    }
}

/// Applies `f` to each `IN`-float record of `src`, writing `OUT` floats per record into `dst`.
fn map_records<const IN: usize, const OUT: usize>(
    what: &str,
    src: &[Real],
    dst: &mut [Real],
    f: impl Fn(&[Real], &mut [Real]),
) -> Result<()> {
    if !src.len().is_multiple_of(IN) {
        return Err(Error::shape(
            what,
            format!("a multiple of {IN} floats"),
            src.len(),
        ));
    }
    let n = src.len() / IN;
    if dst.len() != n * OUT {
        return Err(Error::shape(
            format!("{what} output"),
            format!("{} floats ({n} records of {OUT})", n * OUT),
            dst.len(),
        ));
    }
    for (s, d) in src.chunks_exact(IN).zip(dst.chunks_exact_mut(OUT)) {
        f(s, d);
    }
    Ok(())
}

/// Decodes a flat buffer of 6D rotations (`n × 6`) into row-major matrices (`n × 9`).
///
/// # Errors
/// [`Error::ShapeMismatch`] if `src` is not a multiple of 6 or `dst` is not `9 · n` long.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::rotmat_from_rot6d_slice;
/// let mut out = [0.0; 9];
/// rotmat_from_rot6d_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0], &mut out)?;
/// assert_eq!(out, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn rotmat_from_rot6d_slice(src: &[Real], dst: &mut [Real]) -> Result<()> {
    map_records::<ROT6D_DIM, ROTMAT_DIM>("6D rotations", src, dst, |s, d| {
        let d6 = Rot6d([s[0], s[1], s[2], s[3], s[4], s[5]]);
        write_row_major(&rotmat_from_rot6d(&d6), d);
    })
}

/// Encodes a flat buffer of row-major matrices (`n × 9`) as 6D (`n × 6`).
///
/// # Errors
/// [`Error::ShapeMismatch`] if `src` is not a multiple of 9 or `dst` is not `6 · n` long.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::rot6d_from_rotmat_slice;
/// let mut out = [0.0; 6];
/// rot6d_from_rotmat_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], &mut out)?;
/// assert_eq!(out, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn rot6d_from_rotmat_slice(src: &[Real], dst: &mut [Real]) -> Result<()> {
    map_records::<ROTMAT_DIM, ROT6D_DIM>("rotation matrices", src, dst, |s, d| {
        d.copy_from_slice(&s[..ROT6D_DIM]);
    })
}

/// Converts a flat buffer of axis-angle vectors (`n × 3`) to row-major matrices (`n × 9`).
///
/// # Errors
/// [`Error::ShapeMismatch`] if `src` is not a multiple of 3 or `dst` is not `9 · n` long.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::rotmat_from_axis_angle_slice;
/// let mut out = [0.0; 9];
/// rotmat_from_axis_angle_slice(&[0.0, 0.0, 0.0], &mut out)?;
/// assert_eq!(out, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn rotmat_from_axis_angle_slice(src: &[Real], dst: &mut [Real]) -> Result<()> {
    map_records::<AXIS_ANGLE_DIM, ROTMAT_DIM>("axis-angle vectors", src, dst, |s, d| {
        write_row_major(&rotmat_from_axis_angle(&Vector3::new(s[0], s[1], s[2])), d);
    })
}

/// Converts a flat buffer of row-major matrices (`n × 9`) to axis-angle vectors (`n × 3`).
///
/// # Errors
/// [`Error::ShapeMismatch`] if `src` is not a multiple of 9 or `dst` is not `3 · n` long.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::axis_angle_from_rotmat_slice;
/// let mut out = [1.0; 3];
/// axis_angle_from_rotmat_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], &mut out)?;
/// assert_eq!(out, [0.0, 0.0, 0.0]);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn axis_angle_from_rotmat_slice(src: &[Real], dst: &mut [Real]) -> Result<()> {
    map_records::<ROTMAT_DIM, AXIS_ANGLE_DIM>("rotation matrices", src, dst, |s, d| {
        let w = axis_angle_from_rotmat(&mat_from_row_major(s));
        d.copy_from_slice(w.as_slice());
    })
}

/// Converts row-major matrices (`n × 9`) to unit quaternions (`n × 4`), stored `[w, x, y, z]`
/// (PyTorch3D's order) with `w ≥ 0`.
///
/// # Errors
/// [`Error::ShapeMismatch`] if `src` is not a multiple of 9 or `dst` is not `4 · n` long.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::quat_from_rotmat_slice;
/// let mut q = [0.0; 4];
/// quat_from_rotmat_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], &mut q)?;
/// assert_eq!(q, [1.0, 0.0, 0.0, 0.0]);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn quat_from_rotmat_slice(src: &[Real], dst: &mut [Real]) -> Result<()> {
    map_records::<ROTMAT_DIM, QUAT_DIM>("rotation matrices", src, dst, |s, d| {
        let q = quat_from_rotmat(&mat_from_row_major(s));
        let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
        d.copy_from_slice(&[q.w * sign, q.i * sign, q.j * sign, q.k * sign]);
    })
}

/// Converts quaternions stored `[w, x, y, z]` (`n × 4`, normalised here) to row-major matrices
/// (`n × 9`).
///
/// # Errors
/// [`Error::ShapeMismatch`] if `src` is not a multiple of 4 or `dst` is not `9 · n` long.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::rotmat_from_quat_slice;
/// let mut m = [0.0; 9];
/// rotmat_from_quat_slice(&[2.0, 0.0, 0.0, 0.0], &mut m)?; // normalised to the identity
/// assert_eq!(m, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
pub fn rotmat_from_quat_slice(src: &[Real], dst: &mut [Real]) -> Result<()> {
    map_records::<QUAT_DIM, ROTMAT_DIM>("quaternions", src, dst, |s, d| {
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(s[0], s[1], s[2], s[3]));
        write_row_major(&rotmat_from_quat(&q), d);
    })
}

/// Decodes a batch of 6D rotations.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::{Rot6d, rotmat_from_rot6d_batch};
/// let r = rotmat_from_rot6d_batch(&[Rot6d::IDENTITY; 4]);
/// assert_eq!(r.len(), 4);
/// ```
pub fn rotmat_from_rot6d_batch(d6: &[Rot6d]) -> Vec<Matrix3<Real>> {
    d6.iter().map(rotmat_from_rot6d).collect()
}

/// Encodes a batch of rotation matrices as 6D.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::{Rot6d, rot6d_from_rotmat_batch};
/// let d = rot6d_from_rotmat_batch(&[nalgebra::Matrix3::identity(); 2]);
/// assert_eq!(d, vec![Rot6d::IDENTITY; 2]);
/// ```
pub fn rot6d_from_rotmat_batch(m: &[Matrix3<Real>]) -> Vec<Rot6d> {
    m.iter().map(rot6d_from_rotmat).collect()
}

/// Converts a batch of axis-angle vectors to rotation matrices.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::rotmat_from_axis_angle_batch;
/// let r = rotmat_from_axis_angle_batch(&[nalgebra::Vector3::zeros()]);
/// assert_eq!(r[0], nalgebra::Matrix3::identity());
/// ```
pub fn rotmat_from_axis_angle_batch(aa: &[Vector3<Real>]) -> Vec<Matrix3<Real>> {
    aa.iter().map(rotmat_from_axis_angle).collect()
}

/// Converts a batch of rotation matrices to axis-angle vectors.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::rotation::axis_angle_from_rotmat_batch;
/// let w = axis_angle_from_rotmat_batch(&[nalgebra::Matrix3::identity()]);
/// assert_eq!(w[0], nalgebra::Vector3::zeros());
/// ```
pub fn axis_angle_from_rotmat_batch(m: &[Matrix3<Real>]) -> Vec<Vector3<Real>> {
    m.iter().map(axis_angle_from_rotmat).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn axis_angle_strategy() -> impl Strategy<Value = Vector3<Real>> {
        (
            -1.0f32..1.0,
            -1.0f32..1.0,
            -1.0f32..1.0,
            0.0f32..std::f32::consts::PI - 1e-3,
        )
            .prop_filter("non-degenerate axis", |(x, y, z, _)| {
                x * x + y * y + z * z > 1e-4
            })
            .prop_map(|(x, y, z, a)| Vector3::new(x, y, z).normalize() * a)
    }

    /// The tolerance of an axis-angle recovered from an f32 rotation, direct or through the
    /// 6D form, for θ up to π − 1e-3. While the axis came from the antisymmetric part up to
    /// π − 1e-3, its error grew as 1/sin θ and this was `1e-5 + 1e-7 / sin θ` (which a 6D
    /// round trip at θ = π − 3.2e-3 still exceeded); with the symmetric part past π/2 the
    /// largest error over 200,000 proptest cases of each round trip was below 2e-6.
    fn axis_angle_tol(_: &Vector3<Real>) -> Real {
        5e-6
    }

    #[test]
    fn near_pi_round_trip_seen_in_ci() {
        // Inputs proptest found: θ = π − 1.2e-3 (error 5.4e-5 when the axis came from the
        // antisymmetric part up to π − 1e-3) and θ = π − 3.2e-3 (4.7e-5 after the 6D round
        // trip). Both now go through the symmetric part.
        for w in [
            Vector3::new(0.472_443, 2.944_428, 0.984_974_86),
            Vector3::new(-2.259_418_7, -0.541_254_9, -2.109_937),
        ] {
            let back = axis_angle_from_rotmat(&rotmat_from_axis_angle(&w));
            assert!((back - w).abs().max() < axis_angle_tol(&w), "{back:?}");
            let d6 = rot6d_from_rotmat(&rotmat_from_axis_angle(&w));
            let back = axis_angle_from_rotmat(&rotmat_from_rot6d(&d6));
            assert!((back - w).abs().max() < axis_angle_tol(&w), "{back:?}");
        }
    }

    proptest! {
        #[test]
        fn rot6d_round_trip(w in axis_angle_strategy()) {
            let r = rotmat_from_axis_angle(&w);
            let back = rotmat_from_rot6d(&rot6d_from_rotmat(&r));
            prop_assert!((back - r).abs().max() < 2e-6);
        }

        #[test]
        fn axis_angle_round_trip(w in axis_angle_strategy()) {
            let back = axis_angle_from_rotmat(&rotmat_from_axis_angle(&w));
            prop_assert!((back - w).abs().max() < axis_angle_tol(&w), "{w:?} -> {back:?}");
        }

        #[test]
        fn quaternion_round_trip(w in axis_angle_strategy()) {
            let r = rotmat_from_axis_angle(&w);
            let back = rotmat_from_quat(&quat_from_rotmat(&r));
            prop_assert!((back - r).abs().max() < 2e-6);
            let q = quat_from_axis_angle(&w);
            prop_assert!((axis_angle_from_quat(&q) - w).abs().max() < axis_angle_tol(&w));
            prop_assert!((rotmat_from_quat(&q) - r).abs().max() < 2e-6);
        }

        #[test]
        fn rot6d_axis_angle_round_trip(w in axis_angle_strategy()) {
            let d6 = rot6d_from_rotmat(&rotmat_from_axis_angle(&w));
            let back = axis_angle_from_rotmat(&rotmat_from_rot6d(&d6));
            prop_assert!((back - w).abs().max() < axis_angle_tol(&w), "{w:?} -> {back:?}");
        }

        #[test]
        fn quaternion_slice_round_trip(w in axis_angle_strategy()) {
            let mut m = [0.0; 9];
            rotmat_from_axis_angle_slice(w.as_slice(), &mut m).unwrap();
            let mut q = [0.0; 4];
            quat_from_rotmat_slice(&m, &mut q).unwrap();
            prop_assert!(q[0] >= 0.0);
            let mut back = [0.0; 9];
            rotmat_from_quat_slice(&q, &mut back).unwrap();
            for (a, b) in back.iter().zip(&m) {
                prop_assert!((a - b).abs() < 2e-6);
            }
        }

        #[test]
        fn geodesic_matches_angle(w in axis_angle_strategy()) {
            let r = rotmat_from_axis_angle(&w);
            let d = geodesic_distance(&Matrix3::identity(), &r);
            prop_assert!((d - w.norm()).abs() < 5e-5);
            prop_assert!(geodesic_distance(&r, &r) < 1e-3);
        }

        #[test]
        fn rot6d_decoding_is_a_rotation(d in proptest::array::uniform6(-3.0f32..3.0)) {
            let a1 = Vector3::new(d[0], d[1], d[2]);
            let a2 = Vector3::new(d[3], d[4], d[5]);
            prop_assume!(a1.norm() > 0.1 && a1.normalize().cross(&a2).norm() > 0.1);
            let r = rotmat_from_rot6d(&Rot6d(d));
            prop_assert!((r * r.transpose() - Matrix3::identity()).abs().max() < 1e-5);
            prop_assert!((r.determinant() - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn rodrigues_is_stable_near_zero() {
        for &a in &[0.0f32, 1e-12, 1e-8, 1e-6, 1e-4] {
            let w = Vector3::new(a, -2.0 * a, 0.5 * a);
            let r = rotmat_from_axis_angle(&w);
            let back = axis_angle_from_rotmat(&r);
            assert!(back.iter().all(|v| v.is_finite()));
            assert_relative_eq!(back, w, epsilon = 1e-7, max_relative = 1e-3);
        }
    }

    #[test]
    fn axis_angle_is_stable_near_pi() {
        let axis = Vector3::new(0.2f32, -0.5, 0.8).normalize();
        for &eps in &[0.0f32, 1e-6, 1e-4, 2e-3, 1e-2] {
            let w = axis * (std::f32::consts::PI - eps);
            let r = rotmat_from_axis_angle(&w);
            let back = axis_angle_from_rotmat(&r);
            // At exactly π, ±axis are the same rotation.
            let err = (back - w).norm().min((back + w).norm());
            assert!(err < 2e-3, "eps {eps}: {w:?} vs {back:?}");
            assert!((rotmat_from_axis_angle(&back) - r).abs().max() < 1e-5);
            if eps >= 1e-4 {
                assert!(
                    (back - w).norm() < 2e-3,
                    "sign must follow the antisymmetric part"
                );
            }
        }
    }

    #[test]
    fn slice_forms_check_lengths() {
        let mut out = [0.0; 9];
        assert!(rotmat_from_rot6d_slice(&[0.0; 7], &mut out).is_err());
        assert!(rotmat_from_rot6d_slice(&[0.0; 12], &mut out).is_err());
        let mut out6 = [0.0; 6];
        assert!(rot6d_from_rotmat_slice(&[0.0; 10], &mut out6).is_err());
    }

    #[test]
    fn slice_and_batch_forms_agree() {
        let ws = [Vector3::new(0.1f32, 0.2, 0.3), Vector3::new(-1.0, 0.5, 2.0)];
        let flat: Vec<Real> = ws.iter().flat_map(|w| w.iter().copied()).collect();
        let mut mats = vec![0.0; 18];
        rotmat_from_axis_angle_slice(&flat, &mut mats).unwrap();
        let batch = rotmat_from_axis_angle_batch(&ws);
        for (i, m) in batch.iter().enumerate() {
            assert_eq!(mat_from_row_major(&mats[i * 9..]), *m);
        }
        let mut back = vec![0.0; 6];
        axis_angle_from_rotmat_slice(&mats, &mut back).unwrap();
        assert_relative_eq!(back.as_slice(), flat.as_slice(), epsilon = 1e-5);
        let mut d6 = vec![0.0; 12];
        rot6d_from_rotmat_slice(&mats, &mut d6).unwrap();
        let mut mats2 = vec![0.0; 18];
        rotmat_from_rot6d_slice(&d6, &mut mats2).unwrap();
        assert_relative_eq!(mats2.as_slice(), mats.as_slice(), epsilon = 1e-6);
    }
}
