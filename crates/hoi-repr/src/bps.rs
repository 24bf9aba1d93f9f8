//! Basis Point Set (BPS) object encoding (spec §1.8; Prokudin et al. 2019).
//!
//! The object is described by, for each of 1024 fixed basis points in a ball of radius 0.15 m,
//! the delta from the basis point to its nearest object point (`3072` floats, row-major
//! `[p0x, p0y, p0z, p1x, …]`) and that distance (`1024` floats). Encoding happens in the
//! object's canonical (mesh) frame.
//!
//! The basis equals `bps.generate_random_basis(n_points=1024, radius=0.15, random_seed=13)`
//! of the `bps` Python package: numpy's legacy generator is reproduced in
//! [`crate::numpy_rng`], and a test pins it against a `.npy` that numpy itself wrote.

use std::path::Path;

use nalgebra::{Point3, Vector3};

use crate::error::{Error, Result, check_finite};
use crate::math::Real;
use crate::mesh::ObjectMesh;
use crate::npy::{NpyArray, read_npy};
use crate::numpy_rng::LegacyRandomState;

/// Basis points of the released models.
pub const BPS_POINTS: usize = 1024;
/// Radius of the basis ball, metres.
pub const BPS_RADIUS: f64 = 0.15;
/// The `bps` package's default seed.
pub const BPS_SEED: u32 = 13;

/// A set of basis points (object frame, metres).
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::bps::BpsBasis;
/// let basis = BpsBasis::flowhoi();
/// assert_eq!(basis.len(), 1024);
/// assert!(basis.points().iter().all(|p| p.coords.norm() <= 0.15));
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct BpsBasis {
    points: Vec<Point3<Real>>,
}

/// BPS features of one object.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::bps::BpsBasis;
/// use nalgebra::Point3;
/// let basis = BpsBasis::from_points(vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0)])?;
/// let f = basis.encode_points(&[Point3::new(0.0, 0.5, 0.0)])?;
/// assert_eq!(f.distances, vec![0.5, 1.25f32.sqrt()]);
/// assert_eq!(f.deltas_flat(), vec![0.0, 0.5, 0.0, -1.0, 0.5, 0.0]);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct BpsFeatures {
    /// Nearest object point minus basis point, one per basis point.
    pub deltas: Vec<Vector3<Real>>,
    /// Length of each delta.
    pub distances: Vec<Real>,
}

impl BpsFeatures {
    /// The deltas flattened row-major, `[p0x, p0y, p0z, p1x, …]` (3072 floats for the default
    /// basis): the model's `object_bps` input.
    pub fn deltas_flat(&self) -> Vec<Real> {
        self.deltas.iter().flat_map(|d| [d.x, d.y, d.z]).collect()
    }
}

impl BpsBasis {
    /// The released basis: 1024 points, radius 0.15 m, seed 13.
    pub fn flowhoi() -> Self {
        BpsBasis::random_ball(BPS_POINTS, BPS_RADIUS, BPS_SEED)
    }

    /// `bps.generate_random_basis(n_points, n_dims=3, radius, random_seed)`, bit-exact in f64
    /// before the final cast: Gaussian directions, normalised, times `radius · u^(1/3)` with
    /// `u` uniform.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::bps::BpsBasis;
    /// let b = BpsBasis::random_ball(16, 1.0, 7);
    /// assert_eq!(b.len(), 16);
    /// assert_eq!(b, BpsBasis::random_ball(16, 1.0, 7));
    /// assert_ne!(b, BpsBasis::random_ball(16, 1.0, 8));
    /// ```
    pub fn random_ball(n_points: usize, radius: f64, seed: u32) -> Self {
        let mut rng = LegacyRandomState::new(seed);
        let dirs: Vec<[f64; 3]> = (0..n_points)
            .map(|_| {
                [
                    rng.standard_normal(),
                    rng.standard_normal(),
                    rng.standard_normal(),
                ]
            })
            .collect();
        let points = dirs
            .iter()
            .map(|x| {
                let norm = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
                let u = rng.uniform(0.0, 1.0).powf(1.0 / 3.0);
                let p = x.map(|c| radius * (c / norm) * u);
                Point3::new(p[0] as Real, p[1] as Real, p[2] as Real)
            })
            .collect();
        BpsBasis { points }
    }

    /// A custom basis.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if empty; [`Error::NonFinite`] for NaN or infinite points.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::bps::BpsBasis;
    /// assert!(BpsBasis::from_points(vec![nalgebra::Point3::origin()]).is_ok());
    /// assert!(BpsBasis::from_points(vec![]).is_err());
    /// ```
    pub fn from_points(points: Vec<Point3<Real>>) -> Result<Self> {
        if points.is_empty() {
            return Err(Error::shape("BPS basis", "at least one point", 0));
        }
        let flat: Vec<Real> = points.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
        check_finite("BPS basis", &flat)?;
        Ok(BpsBasis { points })
    }

    /// Reads a basis from an `[N, 3]` float `.npy` (e.g. one exported from DiffH2O's `bps.pt`).
    ///
    /// # Errors
    /// [`Error::Npy`] / [`Error::Io`] for a bad file, [`Error::ShapeMismatch`] for another shape.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{bps::BpsBasis, npy::{NpyArray, write_npy}};
    /// let dir = tempfile::tempdir()?;
    /// let path = dir.path().join("basis.npy");
    /// write_npy(&path, &NpyArray::new(vec![2, 3], vec![0.0f32, 0.0, 0.0, 0.1, 0.0, 0.0])?)?;
    /// assert_eq!(BpsBasis::from_npy(&path)?.len(), 2);
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn from_npy(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let a: NpyArray<Real> = read_npy(path)?;
        if a.shape().len() != 2 || a.shape()[1] != 3 {
            return Err(Error::shape(
                path.display().to_string(),
                "[N, 3]",
                format!("{:?}", a.shape()),
            ));
        }
        let pts = a
            .data()
            .chunks_exact(3)
            .map(|c| Point3::new(c[0], c[1], c[2]))
            .collect();
        BpsBasis::from_points(pts)
    }

    /// The basis points.
    pub fn points(&self) -> &[Point3<Real>] {
        &self.points
    }

    /// Number of basis points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the basis is empty (never true for a constructed basis).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Encodes a point cloud (object frame): for each basis point, the nearest cloud point
    /// (first one on exact ties). Exact nearest neighbours, `O(basis · cloud)`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for an empty cloud; [`Error::NonFinite`] for NaN points.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::bps::BpsBasis;
    /// use nalgebra::Point3;
    /// let basis = BpsBasis::from_points(vec![Point3::origin()])?;
    /// let f = basis.encode_points(&[Point3::new(0.0, 0.0, 0.1), Point3::new(0.3, 0.0, 0.0)])?;
    /// assert_eq!(f.deltas_flat(), vec![0.0, 0.0, 0.1]);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn encode_points(&self, cloud: &[Point3<Real>]) -> Result<BpsFeatures> {
        if cloud.is_empty() {
            return Err(Error::shape("BPS point cloud", "at least one point", 0));
        }
        let flat: Vec<Real> = cloud.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
        check_finite("BPS point cloud", &flat)?;
        let (xs, ys, zs): (Vec<Real>, Vec<Real>, Vec<Real>) = (
            flat.iter().step_by(3).copied().collect(),
            flat.iter().skip(1).step_by(3).copied().collect(),
            flat.iter().skip(2).step_by(3).copied().collect(),
        );
        let mut deltas = Vec::with_capacity(self.len());
        let mut distances = Vec::with_capacity(self.len());
        for b in &self.points {
            let (mut best, mut best_d2) = (0usize, Real::INFINITY);
            for i in 0..xs.len() {
                let (dx, dy, dz) = (xs[i] - b.x, ys[i] - b.y, zs[i] - b.z);
                let d2 = dx * dx + dy * dy + dz * dz;
                if d2 < best_d2 {
                    best_d2 = d2;
                    best = i;
                }
            }
            let delta = cloud[best] - b;
            distances.push(delta.norm());
            deltas.push(delta);
        }
        Ok(BpsFeatures { deltas, distances })
    }

    /// Encodes a mesh by its exact surface (object frame): for each basis point, the closest
    /// point on the triangles, not just on the vertices.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{bps::BpsBasis, mesh::{ObjectMesh, unit_cube}};
    /// let (v, f) = unit_cube();
    /// let feats = BpsBasis::flowhoi().encode_mesh(&ObjectMesh::new(v, f)?);
    /// assert_eq!(feats.deltas_flat().len(), 3072);
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn encode_mesh(&self, mesh: &ObjectMesh) -> BpsFeatures {
        let deltas: Vec<Vector3<Real>> = self
            .points
            .iter()
            .map(|b| mesh.closest_point(b).point - b)
            .collect();
        let distances = deltas.iter().map(|d| d.norm()).collect();
        BpsFeatures { deltas, distances }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::unit_cube;

    #[test]
    fn basis_is_uniform_in_the_ball() {
        let b = BpsBasis::flowhoi();
        let norms: Vec<f64> = b
            .points()
            .iter()
            .map(|p| f64::from(p.coords.norm()))
            .collect();
        assert!(norms.iter().all(|&n| n <= BPS_RADIUS + 1e-7));
        // E[|x|] = 3/4 r for a uniform ball.
        let mean = norms.iter().sum::<f64>() / norms.len() as f64;
        assert!((mean - 0.75 * BPS_RADIUS).abs() < 0.005, "{mean}");
        assert_eq!(b, BpsBasis::flowhoi(), "deterministic");
    }

    #[test]
    fn cloud_and_mesh_encodings_agree_on_a_dense_surface_sample() {
        let (v, f) = unit_cube();
        let mesh = ObjectMesh::new(v.iter().map(|p| p * 0.1).collect(), f).unwrap();
        // Dense grid on the faces of the scaled cube.
        let n = 41;
        let mut cloud = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let (a, b) = (
                    i as Real / (n - 1) as Real - 0.5,
                    j as Real / (n - 1) as Real - 0.5,
                );
                for s in [-0.5, 0.5] {
                    cloud.push(Point3::new(s, a, b) * 0.1);
                    cloud.push(Point3::new(a, s, b) * 0.1);
                    cloud.push(Point3::new(a, b, s) * 0.1);
                }
            }
        }
        let basis = BpsBasis::flowhoi();
        let from_mesh = basis.encode_mesh(&mesh);
        let from_cloud = basis.encode_points(&cloud).unwrap();
        for (m, c) in from_mesh.distances.iter().zip(&from_cloud.distances) {
            // Grid spacing 2.5 mm: the nearest sample is within half a diagonal.
            assert!(c - m >= -1e-6 && c - m < 2e-3, "{m} {c}");
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let b = BpsBasis::flowhoi();
        assert!(b.encode_points(&[]).is_err());
        assert!(
            b.encode_points(&[Point3::new(Real::NAN, 0.0, 0.0)])
                .is_err()
        );
        assert!(BpsBasis::from_points(vec![]).is_err());
    }
}
