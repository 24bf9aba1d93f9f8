//! `ObjectMesh`: a triangle mesh in its local (canonical) frame, checked once at construction
//! and indexed by a parry3d BVH for closest-point queries.

use std::collections::HashMap;

use nalgebra::Point3;
use parry3d::query::PointQueryWithLocation;
use parry3d::shape::{TriMesh, TriMeshFlags};

use crate::error::{Error, Result};
use crate::math::Real;

/// The closest surface point to a query point, in the mesh's local frame.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::mesh::{ObjectMesh, unit_cube};
/// let (v, f) = unit_cube();
/// let q = ObjectMesh::new(v, f)?.closest_point(&nalgebra::Point3::new(0.1, 0.0, 0.0));
/// assert!(q.inside);
/// assert_eq!(q.point, nalgebra::Point3::new(0.5, 0.0, 0.0));
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    /// The closest point on the surface.
    pub point: Point3<Real>,
    /// Whether the query point is inside the (watertight) mesh, by the pseudo-normal test.
    /// Meaningless for a mesh that is not watertight.
    pub inside: bool,
}

/// The largest coordinate an object mesh may have, in metres (1000 km). Beyond it a mesh is
/// almost surely in other units, and past about 1.7e38 parry's BVH build overflows.
pub const MAX_COORDINATE: Real = 1.0e6;

/// Coordinates smaller than this in magnitude (metres) are set to 0 by [`ObjectMesh::new`], so
/// that no two centroids differ by the sub-2e-38 amounts parry's BVH build cannot bin.
pub const FLUSH_BELOW: Real = 1.0e-20;

/// A triangle mesh in its local frame (metres), ready for distance queries.
///
/// Construction validates indices and values, checks whether the mesh is watertight (every edge
/// shared by exactly two triangles with opposite directions), and, for a watertight mesh, flips
/// the winding if it encloses a negative volume, so that "inside" always means inside.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::mesh::ObjectMesh;
/// use nalgebra::Point3;
/// let (v, f) = flowhoi_hoi_repr::mesh::unit_cube();
/// let cube = ObjectMesh::new(v, f)?;
/// assert!(cube.is_watertight());
/// let q = cube.closest_point(&Point3::new(0.0, 0.0, 2.0));
/// assert_eq!(q.point, Point3::new(0.0, 0.0, 0.5));
/// assert!(!q.inside);
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
#[derive(Clone)]
pub struct ObjectMesh {
    trimesh: TriMesh,
    watertight: bool,
}

impl std::fmt::Debug for ObjectMesh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ObjectMesh")
            .field("vertices", &self.trimesh.vertices().len())
            .field("faces", &self.trimesh.indices().len())
            .field("watertight", &self.watertight)
            .finish()
    }
}

/// Counts of the edges that keep a mesh from being watertight.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::mesh::{edge_defects, unit_cube};
/// let (_, f) = unit_cube();
/// assert!(edge_defects(&f).is_empty());
/// assert_eq!(edge_defects(&f[..11]).boundary, 3);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EdgeDefects {
    /// Edges used by exactly one triangle.
    pub boundary: usize,
    /// Edges used by more than two triangles, or twice in the same direction.
    pub non_manifold: usize,
}

impl EdgeDefects {
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.boundary == 0 && self.non_manifold == 0
    }
}

/// Checks that every edge is shared by exactly two triangles with opposite directions.
///
/// # Example
/// ```
/// let (v, mut f) = flowhoi_hoi_repr::mesh::unit_cube();
/// assert!(flowhoi_hoi_repr::mesh::edge_defects(&f).is_empty());
/// f.pop();
/// assert_eq!(flowhoi_hoi_repr::mesh::edge_defects(&f).boundary, 3);
/// ```
pub fn edge_defects(faces: &[[u32; 3]]) -> EdgeDefects {
    // Per undirected edge: (uses in direction lo→hi, uses in direction hi→lo).
    let mut edges: HashMap<(u32, u32), (u32, u32)> = HashMap::with_capacity(faces.len() * 2);
    for f in faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            let e = edges.entry((a.min(b), a.max(b))).or_default();
            if a < b {
                e.0 += 1;
            } else {
                e.1 += 1;
            }
        }
    }
    let mut d = EdgeDefects::default();
    for &(fwd, bwd) in edges.values() {
        match (fwd, bwd) {
            (1, 1) => {}
            (1, 0) | (0, 1) => d.boundary += 1,
            _ => d.non_manifold += 1,
        }
    }
    d
}

fn signed_volume(vertices: &[Point3<Real>], faces: &[[u32; 3]]) -> f64 {
    faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| vertices[i as usize].coords.cast::<f64>());
            a.dot(&b.cross(&c))
        })
        .sum::<f64>()
        / 6.0
}

impl ObjectMesh {
    /// Builds a mesh from vertices (local frame, metres) and triangles.
    ///
    /// # Errors
    /// [`Error::InvalidMesh`] if there are no triangles, an index is out of range, or a vertex is
    /// not finite or lies beyond [`MAX_COORDINATE`].
    ///
    /// Coordinates smaller than [`FLUSH_BELOW`] in magnitude are set to 0: parry's BVH build
    /// indexes out of bounds when two triangle centroids differ by less than about 2e-38
    /// (found by fuzzing; `fuzz/regressions/roundtrip_glb/denormal_cube`).
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::mesh::{ObjectMesh, unit_cube};
    /// let (v, f) = unit_cube();
    /// let m = ObjectMesh::new(v.clone(), f.clone())?;
    /// assert_eq!((m.vertices().len(), m.faces().len()), (8, 12));
    /// assert!(ObjectMesh::new(v, vec![[0, 1, 99]]).is_err());
    /// let open = ObjectMesh::new(unit_cube().0, f[..10].to_vec())?;
    /// assert!(!open.is_watertight());
    /// # Ok::<(), flowhoi_hoi_repr::Error>(())
    /// ```
    pub fn new(mut vertices: Vec<Point3<Real>>, mut faces: Vec<[u32; 3]>) -> Result<Self> {
        if faces.is_empty() {
            return Err(Error::InvalidMesh {
                reason: "no triangles".into(),
            });
        }
        if let Some((i, f)) = faces
            .iter()
            .enumerate()
            .find(|(_, f)| f.iter().any(|&k| k as usize >= vertices.len()))
        {
            return Err(Error::InvalidMesh {
                reason: format!("face {i} {f:?} indexes past {} vertices", vertices.len()),
            });
        }
        if let Some(i) = vertices
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(Error::InvalidMesh {
                reason: format!("vertex {i} is not finite"),
            });
        }
        if let Some((i, p)) = vertices
            .iter()
            .enumerate()
            .find(|(_, p)| p.iter().any(|v| v.abs() > MAX_COORDINATE))
        {
            return Err(Error::InvalidMesh {
                reason: format!(
                    "vertex {i} ({}, {}, {}) lies beyond {MAX_COORDINATE:e} m of the origin (is the \
                     mesh in another unit?)",
                    p.x, p.y, p.z
                ),
            });
        }
        for v in vertices.iter_mut().flat_map(|p| p.iter_mut()) {
            if v.abs() < FLUSH_BELOW {
                *v = 0.0;
            }
        }
        let extent = |k: usize| {
            let (lo, hi) = vertices.iter().fold((Real::MAX, Real::MIN), |(lo, hi), p| {
                (lo.min(p[k]), hi.max(p[k]))
            });
            hi - lo
        };
        if (0..3).all(|k| extent(k) == 0.0) {
            return Err(Error::InvalidMesh {
                reason: format!(
                    "every vertex is at the same point (after coordinates below \
                     {FLUSH_BELOW:e} m are set to 0)"
                ),
            });
        }
        let watertight = edge_defects(&faces).is_empty();
        if watertight && signed_volume(&vertices, &faces) < 0.0 {
            for f in &mut faces {
                f.swap(1, 2);
            }
        }
        let trimesh =
            TriMesh::with_flags(vertices, faces, TriMeshFlags::ORIENTED).map_err(|e| {
                Error::InvalidMesh {
                    reason: e.to_string(),
                }
            })?;
        Ok(ObjectMesh {
            trimesh,
            watertight,
        })
    }

    /// Whether the mesh is closed and consistently oriented (signed queries need this).
    pub fn is_watertight(&self) -> bool {
        self.watertight
    }

    /// Where the surface defects are, for error messages.
    pub fn edge_defects(&self) -> EdgeDefects {
        edge_defects(self.trimesh.indices())
    }

    /// The vertices, local frame.
    pub fn vertices(&self) -> &[Point3<Real>] {
        self.trimesh.vertices()
    }

    /// The triangles (outward-wound when watertight).
    pub fn faces(&self) -> &[[u32; 3]] {
        self.trimesh.indices()
    }

    /// The closest surface point to `p_local` (in the mesh frame) and whether `p_local` is inside.
    pub fn closest_point(&self, p_local: &Point3<Real>) -> SurfacePoint {
        let (proj, _) = self
            .trimesh
            .project_local_point_and_get_location(p_local, false);
        SurfacePoint {
            point: proj.point,
            inside: proj.is_inside,
        }
    }

    /// The parry3d mesh, for other queries.
    pub fn trimesh(&self) -> &TriMesh {
        &self.trimesh
    }
}

/// An axis-aligned cube of side 1 centred at the origin, 8 vertices and 12 outward triangles
/// (for examples and tests).
///
/// # Example
/// ```
/// let (v, f) = flowhoi_hoi_repr::mesh::unit_cube();
/// assert_eq!((v.len(), f.len()), (8, 12));
/// ```
pub fn unit_cube() -> (Vec<Point3<Real>>, Vec<[u32; 3]>) {
    let v = (0..8)
        .map(|i| {
            let c = |bit: u32| if i & (1 << bit) != 0 { 0.5 } else { -0.5 };
            Point3::new(c(0), c(1), c(2))
        })
        .collect();
    let f = vec![
        [0, 2, 1],
        [1, 2, 3], // z = -0.5
        [4, 5, 6],
        [5, 7, 6], // z = +0.5
        [0, 1, 4],
        [1, 5, 4], // y = -0.5
        [2, 6, 3],
        [3, 6, 7], // y = +0.5
        [0, 4, 2],
        [2, 4, 6], // x = -0.5
        [1, 3, 5],
        [3, 7, 5], // x = +0.5
    ];
    (v, f)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fuzzer's input (`fuzz/regressions/roundtrip_glb/denormal_cube`) scaled a cube by
    /// 8.4e-45: parry's BVH build indexed bin `usize::MAX`. Tiny coordinates are now set to 0,
    /// far ones refused, and a mesh of one point refused.
    #[test]
    fn tiny_and_huge_coordinates_never_reach_parry_unguarded() {
        let (v, f) = unit_cube();
        let scaled = |s: Real| v.iter().map(|p| p * s).collect::<Vec<_>>();
        for s in [8.4e-45, 1e-39, 1e-30] {
            let e = ObjectMesh::new(scaled(s), f.clone())
                .err()
                .map(|e| e.to_string());
            assert!(e.is_some_and(|e| e.contains("same point")), "scale {s}");
        }
        let e = ObjectMesh::new(scaled(1e7), f.clone())
            .err()
            .map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.contains("another unit")));
        // A vertex near 0 among normal ones is flushed; the mesh is otherwise kept.
        let mut w = v.clone();
        w[0].x = -0.5 + 1e-40;
        w[1].y = 3e-41;
        let m = ObjectMesh::new(w, f.clone()).unwrap();
        assert_eq!(m.vertices()[1].y, 0.0);
        assert!(m.is_watertight());
        // Two triangles whose centroids differ by a denormal amount build.
        let t = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1e-40, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(0.0, 0.0, 1.0),
        ];
        assert!(ObjectMesh::new(t, vec![[0, 2, 3], [1, 2, 3]]).is_ok());
    }

    #[test]
    fn cube_is_watertight_and_outward() {
        let (v, f) = unit_cube();
        assert!(edge_defects(&f).is_empty());
        assert!((signed_volume(&v, &f) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn inward_winding_is_fixed() {
        let (v, mut f) = unit_cube();
        for t in &mut f {
            t.swap(0, 1);
        }
        let m = ObjectMesh::new(v, f).unwrap();
        assert!(m.closest_point(&Point3::new(0.1, 0.0, 0.0)).inside);
        assert!(!m.closest_point(&Point3::new(0.9, 0.0, 0.0)).inside);
    }

    #[test]
    fn bad_meshes_are_typed_errors() {
        let (v, _) = unit_cube();
        assert!(matches!(
            ObjectMesh::new(v.clone(), vec![]),
            Err(Error::InvalidMesh { .. })
        ));
        let e = ObjectMesh::new(v.clone(), vec![[0, 1, 8]])
            .unwrap_err()
            .to_string();
        assert!(e.contains("face 0"), "{e}");
        let mut bad = v;
        bad[3].x = Real::NAN;
        assert!(ObjectMesh::new(bad, vec![[0, 1, 2]]).is_err());
    }

    #[test]
    fn open_mesh_is_not_watertight() {
        let (v, mut f) = unit_cube();
        f.truncate(10);
        let m = ObjectMesh::new(v, f).unwrap();
        assert!(!m.is_watertight());
        assert_eq!(m.edge_defects().boundary, 4);
    }
}
