//! Range checks at the boundaries: initial-state frames and object meshes as users give them.
//!
//! | what | accepted | otherwise |
//! |---|---|---|
//! | wrist and object positions | within [`POSITION_LIMIT_M`] of the origin, per axis | error |
//! | PCA coefficients | within ±[`PCA_LIMIT`] | error |
//! | joint distances | within ±[`POSITION_LIMIT_M`] | error |
//! | 6D rotations | two rows of norm ≥ [`DEGENERATE`], not parallel | error |
//! | 6D rotations | orthonormal within [`ORTHONORMAL_TOL`] | re-orthonormalised, with a warning |
//! | object mesh | bounding box diagonal within [`MESH_DIAGONAL_M`] | a warning (wrong units?) |

use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::{Field, FrameLayout, Hand};

/// Positions (canonical frame: wrists relative to the object at the grasp) beyond ±10 m per
/// axis are not a tabletop scene.
pub const POSITION_LIMIT_M: f32 = 10.0;
/// MANO PCA coefficients of real grasps stay within a few units; ±20 is far outside.
pub const PCA_LIMIT: f32 = 20.0;
/// A 6D row shorter than this has no direction.
pub const DEGENERATE: f32 = 1e-3;
/// How far from orthonormal a 6D rotation may be before it is re-orthonormalised.
pub const ORTHONORMAL_TOL: f32 = 1e-3;
/// Object bounding-box diagonals outside this range (metres) draw a units warning.
pub const MESH_DIAGONAL_M: (f32, f32) = (0.01, 2.0);

/// How a field is checked.
#[derive(Clone, Copy)]
enum Check {
    /// Every value within ± this.
    Bounded(f32),
    /// A 6D rotation.
    Rotation,
}

fn fields() -> Vec<(Field, Check)> {
    let (pos, pca) = (Check::Bounded(POSITION_LIMIT_M), Check::Bounded(PCA_LIMIT));
    let mut f = Vec::new();
    for h in Hand::BOTH {
        f.push((Field::WristPosition(h), pos));
        f.push((Field::PosePca(h), pca));
        f.push((Field::Orientation(h), Check::Rotation));
        f.push((Field::JointDistances(h), pos));
    }
    f.push((Field::ObjectTranslation, pos));
    f.push((Field::ObjectRotation, Check::Rotation));
    f
}

/// Checks one 117-D frame (`name` in messages) and re-orthonormalises its 6D rotations where
/// needed; returns the warnings.
///
/// # Errors
/// A message naming the frame, field and value for a value out of range or a degenerate
/// rotation.
///
/// # Example
/// ```
/// use flowhoi::checks::check_frame;
/// let mut f = vec![0.0f32; 117];
/// assert!(check_frame("frame0", &mut f).unwrap_err().contains("global_orient"));
/// for r in [30, 60, 111] { f[r] = 1.0; f[r + 4] = 1.0; } // identity 6D
/// assert!(check_frame("frame0", &mut f)?.is_empty());
/// f[0] = 1e30;
/// assert!(check_frame("frame0", &mut f).is_err());
/// # Ok::<(), String>(())
/// ```
pub fn check_frame(name: &str, frame: &mut [f32]) -> Result<Vec<String>, String> {
    let layout = &FrameLayout::GRAB_117;
    let mut warnings = Vec::new();
    for (field, check) in fields() {
        let Some(r) = layout.range(field) else {
            continue;
        };
        let v = &mut frame[r.clone()];
        if let Check::Bounded(limit) = check {
            if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| x.abs() > limit) {
                return Err(format!(
                    "`{name}` {}[{i}] is {x}: outside ±{limit}",
                    field.name()
                ));
            }
            continue;
        }
        // 6D: the first two rows of the rotation matrix, one after the other.
        let (a, b) = ([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
        let norm = |u: [f32; 3]| (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
        let cross = [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ];
        let (na, nb) = (norm(a), norm(b));
        if na < DEGENERATE || nb < DEGENERATE || norm(cross) < DEGENERATE * na * nb {
            return Err(format!(
                "`{name}` {} is a degenerate 6D rotation {v:?} (zero or parallel rows)",
                field.name()
            ));
        }
        let dot = a.iter().zip(&b).map(|(x, y)| x * y).sum::<f32>();
        let off = (na - 1.0).abs().max((nb - 1.0).abs()).max(dot.abs());
        if off > ORTHONORMAL_TOL {
            // Gram-Schmidt, as the 6D-to-matrix map does.
            let e1 = a.map(|x| x / na);
            let d = e1.iter().zip(&b).map(|(x, y)| x * y).sum::<f32>();
            let u = [b[0] - d * e1[0], b[1] - d * e1[1], b[2] - d * e1[2]];
            let nu = norm(u);
            let e2 = u.map(|x| x / nu);
            v[..3].copy_from_slice(&e1);
            v[3..6].copy_from_slice(&e2);
            warnings.push(format!(
                "`{name}` {} was {off:.3} from orthonormal; re-orthonormalised",
                field.name()
            ));
        }
    }
    Ok(warnings)
}

/// A units warning for an object whose bounding-box diagonal is outside [`MESH_DIAGONAL_M`]
/// (a mesh in millimetres is 1000x too large), or `None`.
pub fn mesh_scale_warning(what: &str, mesh: &ObjectMesh) -> Option<String> {
    let v = mesh.vertices();
    let first = v.first()?;
    let (mut lo, mut hi) = (first.coords, first.coords);
    for p in v {
        lo = lo.inf(&p.coords);
        hi = hi.sup(&p.coords);
    }
    let d = (hi - lo).norm();
    let (min, max) = MESH_DIAGONAL_M;
    (!(min..=max).contains(&d)).then(|| {
        format!(
            "{what}: the object is {d:.3} m across (bounding-box diagonal); flowhoi expects \
             metres and tabletop objects ({min}-{max} m): if it is in millimetres or centimetres, \
             say so with `mesh_unit` mm|cm"
        )
    })
}
