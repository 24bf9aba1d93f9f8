//! Physical interaction quality (paper supplementary Sec. G.1): interpenetration volume (IV,
//! cm³), interpenetration depth (ID, cm), contact ratio (CR) and IV per contact unit (IVU,
//! cm), per hand; [`average_hands`] averages the two hands as the paper does.
//!
//! Paper definitions, as implemented (protocol "paper"):
//! - `IV_t = Vol(M_h ∩ M_o)`: vertical lines on a square grid of `voxel_pitch` (in the object's
//!   frame, over the overlap of the bounding boxes) are cut exactly against the closed hand mesh
//!   and the object, and the lengths inside both are summed (`pitch²` per line). Insideness is
//!   the non-zero winding rule, so a hand mesh made of overlapping closed shells counts their
//!   union, as a mesh boolean does. Only the two horizontal axes are discretised. `IV` is the
//!   mean over all frames.
//! - `ID_t` = mean of `−d(v)` over hand vertices with `d(v) < 0` (0 if none); mean over frames.
//! - `CR_t` = fraction of hand vertices with `d(v) ≤ δ` (δ = 5 mm); `CR` is the mean over the
//!   contact frames (`CR_t > 0`).
//! - `IVU_t = IV_t / (CR_t · Area(M_h))`; mean over the contact frames.
//!
//! `d` is the signed distance to the object surface, negative inside.

use nalgebra::{Point3, Vector3};

use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::sdf::{SignMode, joint_distances};

use crate::error::{Error, Result};
use crate::raycast::{ProjectedGrid, overlap_length};

/// m³ → cm³.
const CM3_PER_M3: f64 = 1e6;
/// m → cm.
const CM_PER_M: f64 = 100.0;

/// Thresholds of the physical metrics.
///
/// # Example
/// ```
/// let c = flowhoi_metrics::physical::PhysicalConfig::default();
/// assert_eq!((c.contact_threshold, c.voxel_pitch), (0.005, 0.0005));
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicalConfig {
    /// Contact distance δ, metres (paper: 5 mm).
    pub contact_threshold: f32,
    /// Spacing of the vertical lines of the volume estimate, metres (0.5 mm: within 0.2% on
    /// centimetre-sized overlaps; the cost grows as `1 / pitch²`).
    pub voxel_pitch: f32,
}

impl Default for PhysicalConfig {
    fn default() -> Self {
        PhysicalConfig {
            contact_threshold: 0.005,
            voxel_pitch: 0.0005,
        }
    }
}

/// The physical metrics of one hand at one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FramePhysical {
    /// `IV_t`, cm³.
    pub iv_cm3: f64,
    /// `ID_t`, cm (0 without penetrating vertices).
    pub id_cm: f64,
    /// `CR_t`, in `[0, 1]`.
    pub cr: f64,
    /// `IVU_t`, cm; `None` when there is no contact.
    pub ivu_cm: Option<f64>,
}

/// Sequence-level physical metrics of one hand (or the average of two).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SequencePhysical {
    /// IV, cm³.
    pub iv_cm3: f64,
    /// ID, cm.
    pub id_cm: f64,
    /// CR over contact frames (0 if there are none).
    pub cr: f64,
    /// IVU over contact frames, cm (0 if there are none).
    pub ivu_cm: f64,
    /// Number of contact frames.
    pub contact_frames: usize,
}

/// Surface area of a triangle mesh, m².
///
/// # Example
/// ```
/// let (v, f) = flowhoi_hoi_repr::mesh::unit_cube();
/// assert!((flowhoi_metrics::physical::mesh_area(&v, &f) - 6.0).abs() < 1e-9);
/// ```
pub fn mesh_area(vertices: &[Point3<f32>], faces: &[[u32; 3]]) -> f64 {
    faces
        .iter()
        .filter_map(|f| {
            let p = |i: u32| vertices.get(i as usize).map(|v| v.coords.cast::<f64>());
            Some((p(f[1])? - p(f[0])?).cross(&(p(f[2])? - p(f[0])?)).norm() / 2.0)
        })
        .sum()
}

fn aabb(points: impl Iterator<Item = Point3<f64>>) -> Option<(Point3<f64>, Point3<f64>)> {
    points.fold(None, |acc, p| match acc {
        None => Some((p, p)),
        Some((lo, hi)) => Some((lo.inf(&p), hi.sup(&p))),
    })
}

/// An object mesh prepared once for many frames: its bounds and its triangles binned for
/// vertical lines, in the object's own frame.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::mesh::{ObjectMesh, unit_cube};
/// let (v, f) = unit_cube();
/// let prepared = flowhoi_metrics::physical::PreparedObject::new(&ObjectMesh::new(v, f)?)?;
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct PreparedObject<'a> {
    mesh: &'a ObjectMesh,
    bounds: (Point3<f64>, Point3<f64>),
    columns: ProjectedGrid,
}

impl<'a> PreparedObject<'a> {
    /// Prepares `mesh` (object frame).
    ///
    /// # Errors
    /// [`Error::Geometry`] if the mesh is not watertight (signed distances and the volume need
    /// a closed surface).
    pub fn new(mesh: &'a ObjectMesh) -> Result<Self> {
        if !mesh.is_watertight() {
            return Err(Error::not_closed("object", mesh));
        }
        let v: Vec<Point3<f64>> = mesh.vertices().iter().map(|p| p.cast::<f64>()).collect();
        let bounds = aabb(v.iter().copied()).ok_or_else(|| Error::LengthMismatch {
            what: "object vertices".into(),
            expected: 1,
            got: 0,
        })?;
        let tris = mesh
            .faces()
            .iter()
            .map(|f| f.map(|i| v[i as usize]))
            .collect();
        Ok(PreparedObject {
            mesh,
            bounds,
            columns: ProjectedGrid::new(tris, Vector3::z()),
        })
    }

    /// The mesh this was prepared from.
    pub fn mesh(&self) -> &'a ObjectMesh {
        self.mesh
    }
}

/// The physical metrics of one hand at one frame.
///
/// `hand` is the **closed** hand mesh in world coordinates (`HandOutput::closed_mesh`), whose
/// vertices also serve for ID and CR; `hand_area` its surface area (m², constant per sequence
/// when computed on the rest mesh); `object` the object mesh in its frame, posed by `pose`.
/// For many frames of one object, prepare it once and call [`frame_physical_prepared`].
///
/// # Errors
/// [`Error::Geometry`] if the object or the hand mesh is not watertight (signed distances and
/// the volume need closed surfaces); [`Error::OutOfDomain`] for a pitch that is not positive.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{mesh::{ObjectMesh, unit_cube}, object_pose::ObjectPose};
/// use flowhoi_metrics::physical::{PhysicalConfig, frame_physical};
/// let (v, f) = unit_cube();
/// let object = ObjectMesh::new(v.iter().map(|p| p * 0.04).collect(), f.clone())?;
/// // A hand-sized box 10 cm away: no contact, no penetration.
/// let hand = ObjectMesh::new(v.iter().map(|p| p * 0.02 + nalgebra::Vector3::x() * 0.1).collect(), f)?;
/// let m = frame_physical(&hand, 0.0024, &object, &ObjectPose::identity(), &PhysicalConfig::default())?;
/// assert_eq!((m.iv_cm3, m.id_cm, m.cr, m.ivu_cm), (0.0, 0.0, 0.0, None));
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn frame_physical(
    hand: &ObjectMesh,
    hand_area: f64,
    object: &ObjectMesh,
    pose: &ObjectPose,
    config: &PhysicalConfig,
) -> Result<FramePhysical> {
    frame_physical_prepared(hand, hand_area, &PreparedObject::new(object)?, pose, config)
}

/// [`frame_physical`] against an object prepared once.
///
/// # Errors
/// As [`frame_physical`].
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{mesh::{ObjectMesh, unit_cube}, object_pose::ObjectPose};
/// use flowhoi_metrics::physical::{PhysicalConfig, PreparedObject, frame_physical_prepared};
/// let (v, f) = unit_cube();
/// let object = ObjectMesh::new(v.iter().map(|p| p * 0.04).collect(), f.clone())?;
/// let prepared = PreparedObject::new(&object)?;
/// // A 2 cm box half inside the 4 cm cube: 4 cm³ of overlap.
/// let hand = ObjectMesh::new(v.iter().map(|p| p * 0.02 + nalgebra::Vector3::x() * 0.02).collect(), f)?;
/// let m = frame_physical_prepared(&hand, 0.0024, &prepared, &ObjectPose::identity(), &PhysicalConfig::default())?;
/// assert!((m.iv_cm3 - 4.0).abs() < 1e-6);
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn frame_physical_prepared(
    hand: &ObjectMesh,
    hand_area: f64,
    prepared: &PreparedObject<'_>,
    pose: &ObjectPose,
    config: &PhysicalConfig,
) -> Result<FramePhysical> {
    if config.voxel_pitch.is_nan() || config.voxel_pitch <= 0.0 {
        return Err(Error::OutOfDomain {
            what: "voxel_pitch",
            value: f64::from(config.voxel_pitch),
            domain: "(0, inf)",
        });
    }
    if !hand.is_watertight() {
        return Err(Error::not_closed("hand", hand));
    }
    frame_physical_unchecked(
        hand.vertices(),
        hand.faces(),
        hand_area,
        prepared,
        pose,
        config,
    )
}

/// [`frame_physical_prepared`] on a hand mesh whose closedness the caller has checked (the
/// faces of a hand track do not change from frame to frame), and a checked pitch.
pub(crate) fn frame_physical_unchecked(
    verts: &[Point3<f32>],
    faces: &[[u32; 3]],
    hand_area: f64,
    prepared: &PreparedObject<'_>,
    pose: &ObjectPose,
    config: &PhysicalConfig,
) -> Result<FramePhysical> {
    let d = joint_distances(prepared.mesh, pose, verts, SignMode::Signed)?;
    let pen: Vec<f64> = d
        .iter()
        .filter(|&&x| x < 0.0)
        .map(|&x| -f64::from(x))
        .collect();
    let id_cm = if pen.is_empty() {
        0.0
    } else {
        pen.iter().sum::<f64>() / pen.len() as f64 * CM_PER_M
    };
    let cr =
        d.iter().filter(|&&x| x <= config.contact_threshold).count() as f64 / d.len().max(1) as f64;

    let iv_cm3 =
        intersection_volume_m3(verts, faces, prepared, pose, config.voxel_pitch) * CM3_PER_M3;
    let ivu_cm = (cr > 0.0 && hand_area > 0.0).then(|| iv_cm3 / (cr * hand_area * 1e4));
    Ok(FramePhysical {
        iv_cm3,
        id_cm,
        cr,
        ivu_cm,
    })
}

/// `Vol(hand ∩ object)` in m³, in the object's frame: vertical lines at the centres of cells
/// (sides at most `pitch`) that tile the overlap of the bounding boxes, each cut exactly against both closed
/// surfaces (non-zero winding, so overlapping shells of a hand mesh count once).
fn intersection_volume_m3(
    vertices: &[Point3<f32>],
    faces: &[[u32; 3]],
    object: &PreparedObject<'_>,
    pose: &ObjectPose,
    pitch: f32,
) -> f64 {
    let hand_local: Vec<Point3<f64>> = vertices
        .iter()
        .map(|p| pose.inverse_transform_point(p).cast::<f64>())
        .collect();
    let Some((hlo, hhi)) = aabb(hand_local.iter().copied()) else {
        return 0.0;
    };
    let (olo, ohi) = object.bounds;
    let (lo, hi) = (hlo.sup(&olo), hhi.inf(&ohi));
    if (0..3).any(|k| lo[k] >= hi[k]) {
        return 0.0;
    }
    let tris = faces
        .iter()
        .filter_map(|f| {
            let p = |i: u32| hand_local.get(i as usize).copied();
            Some([p(f[0])?, p(f[1])?, p(f[2])?])
        })
        .collect();
    let hand_columns = ProjectedGrid::new(tris, Vector3::z());
    // Cells that tile the overlap box exactly (sides at most `pitch`), so that a face lying on
    // the box's boundary (an axis-aligned side of the object) falls between columns.
    let pitch = f64::from(pitch);
    let nx = ((hi.x - lo.x) / pitch).ceil().max(1.0) as usize;
    let ny = ((hi.y - lo.y) / pitch).ceil().max(1.0) as usize;
    let (wx, wy) = ((hi.x - lo.x) / nx as f64, (hi.y - lo.y) / ny as f64);
    let (mut a, mut b) = (Vec::new(), Vec::new());
    let mut length = 0.0;
    for j in 0..ny {
        let y = lo.y + (j as f64 + 0.5) * wy;
        for i in 0..nx {
            let x = lo.x + (i as f64 + 0.5) * wx;
            a.clear();
            hand_columns.line_crossings([x, y], &mut a);
            if a.is_empty() {
                continue;
            }
            b.clear();
            object.columns.line_crossings([x, y], &mut b);
            if !b.is_empty() {
                length += overlap_length(&mut a, &mut b);
            }
        }
    }
    length * wx * wy
}

/// Aggregates per-frame metrics of one hand as the paper does.
///
/// # Example
/// ```
/// use flowhoi_metrics::physical::{FramePhysical, sequence_physical};
/// let none = FramePhysical { iv_cm3: 0.0, id_cm: 0.0, cr: 0.0, ivu_cm: None };
/// let touch = FramePhysical { iv_cm3: 2.0, id_cm: 0.4, cr: 0.1, ivu_cm: Some(0.5) };
/// let s = sequence_physical(&[none, touch]);
/// assert_eq!((s.iv_cm3, s.id_cm, s.cr, s.ivu_cm, s.contact_frames), (1.0, 0.2, 0.1, 0.5, 1));
/// ```
pub fn sequence_physical(frames: &[FramePhysical]) -> SequencePhysical {
    let t = frames.len().max(1) as f64;
    let contact: Vec<&FramePhysical> = frames.iter().filter(|f| f.cr > 0.0).collect();
    let c = contact.len();
    let mean_c = |g: fn(&FramePhysical) -> f64| {
        if c == 0 {
            0.0
        } else {
            contact.iter().map(|f| g(f)).sum::<f64>() / c as f64
        }
    };
    SequencePhysical {
        iv_cm3: frames.iter().map(|f| f.iv_cm3).sum::<f64>() / t,
        id_cm: frames.iter().map(|f| f.id_cm).sum::<f64>() / t,
        cr: mean_c(|f| f.cr),
        ivu_cm: mean_c(|f| f.ivu_cm.unwrap_or(0.0)),
        contact_frames: c,
    }
}

/// The mean of the two hands' metrics (paper: "computed independently for each hand and then
/// averaged across hands").
///
/// # Example
/// ```
/// use flowhoi_metrics::physical::{SequencePhysical, average_hands};
/// let a = SequencePhysical { iv_cm3: 1.0, id_cm: 0.2, cr: 0.1, ivu_cm: 0.4, contact_frames: 3 };
/// let b = SequencePhysical { iv_cm3: 3.0, id_cm: 0.0, cr: 0.3, ivu_cm: 0.0, contact_frames: 0 };
/// let m = average_hands(&a, &b);
/// assert_eq!((m.iv_cm3, m.cr, m.contact_frames), (2.0, 0.2, 3));
/// ```
pub fn average_hands(left: &SequencePhysical, right: &SequencePhysical) -> SequencePhysical {
    SequencePhysical {
        iv_cm3: (left.iv_cm3 + right.iv_cm3) / 2.0,
        id_cm: (left.id_cm + right.id_cm) / 2.0,
        cr: (left.cr + right.cr) / 2.0,
        ivu_cm: (left.ivu_cm + right.ivu_cm) / 2.0,
        contact_frames: left.contact_frames.max(right.contact_frames),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flowhoi_hoi_repr::mesh::unit_cube;
    use nalgebra::Vector3;

    fn boxed(size: Vector3<f32>, centre: Vector3<f32>) -> ObjectMesh {
        let (v, f) = unit_cube();
        ObjectMesh::new(
            v.iter()
                .map(|p| Point3::from(p.coords.component_mul(&size) + centre))
                .collect(),
            f,
        )
        .unwrap()
    }

    #[test]
    fn overlapping_boxes_match_closed_forms() {
        // Object: 4 cm cube at the origin. Hand: x in [-1, 3] cm, y, z in [-1, 1] cm.
        let object = boxed(Vector3::repeat(0.04), Vector3::zeros());
        let hand = boxed(Vector3::new(0.04, 0.02, 0.02), Vector3::new(0.01, 0.0, 0.0));
        let (v, f) = unit_cube();
        let hv: Vec<Point3<f32>> = v
            .iter()
            .map(|p| Point3::from(p.coords.component_mul(&Vector3::new(0.04, 0.02, 0.02))))
            .collect();
        let area = mesh_area(&hv, &f);
        assert!((area - 0.004).abs() < 1e-9);
        let m = frame_physical(
            &hand,
            area,
            &object,
            &ObjectPose::identity(),
            &PhysicalConfig::default(),
        )
        .unwrap();
        // Overlap 3 × 2 × 2 cm = 12 cm³.
        assert!((m.iv_cm3 - 12.0).abs() < 0.12, "IV {}", m.iv_cm3);
        // The 4 corners at x = -1 cm are 1 cm deep; the others are 1 cm outside.
        assert!((m.id_cm - 1.0).abs() < 1e-5, "ID {}", m.id_cm);
        assert_eq!(m.cr, 0.5);
        // IVU = 12 cm³ / (0.5 · 40 cm²) = 0.6 cm.
        assert!((m.ivu_cm.unwrap() - 0.6).abs() < 0.01, "IVU {:?}", m.ivu_cm);
    }

    #[test]
    fn object_is_posed_before_measuring() {
        let object = boxed(Vector3::repeat(0.04), Vector3::zeros());
        let hand = boxed(Vector3::repeat(0.02), Vector3::new(0.3, 0.0, 0.0));
        let pose = ObjectPose::from_column_rotation(
            &nalgebra::Matrix3::identity(),
            Vector3::new(0.3, 0.0, 0.0),
        );
        // The 2 cm hand box sits fully inside the posed object: IV = 8 cm³, all vertices 1 cm deep.
        let m = frame_physical(&hand, 0.0024, &object, &pose, &PhysicalConfig::default()).unwrap();
        assert!((m.iv_cm3 - 8.0).abs() < 0.08, "{}", m.iv_cm3);
        assert!((m.id_cm - 1.0).abs() < 1e-5 && m.cr == 1.0);
    }

    #[test]
    fn open_object_and_bad_pitch_are_errors() {
        let (v, mut f) = unit_cube();
        f.pop();
        let open = ObjectMesh::new(v, f).unwrap();
        let hand = boxed(Vector3::repeat(0.02), Vector3::zeros());
        assert!(
            frame_physical(
                &hand,
                1.0,
                &open,
                &ObjectPose::identity(),
                &PhysicalConfig::default()
            )
            .is_err()
        );
        let cube = boxed(Vector3::repeat(0.04), Vector3::zeros());
        let bad = PhysicalConfig {
            voxel_pitch: 0.0,
            ..PhysicalConfig::default()
        };
        assert!(frame_physical(&hand, 1.0, &cube, &ObjectPose::identity(), &bad).is_err());
    }
}
