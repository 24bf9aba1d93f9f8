//! Object meshes from OBJ (tobj) or PLY files.

use std::path::{Path, PathBuf};

use flowhoi_hoi_repr::mesh::ObjectMesh;
use nalgebra::Point3;

/// A mesh file that could not be used.
#[derive(Debug, thiserror::Error)]
#[error("{}: {reason}", path.display())]
pub struct MeshError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong.
    pub reason: String,
}

/// The length unit of a mesh file's coordinates. flowhoi works in metres; scanned and CAD
/// meshes often come in millimetres or centimetres (`--mesh-unit`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MeshUnit {
    /// Metres (the default; GRAB's and the demo's meshes).
    #[default]
    M,
    /// Centimetres.
    Cm,
    /// Millimetres.
    Mm,
}

impl MeshUnit {
    /// `m`, `cm` or `mm`.
    ///
    /// # Errors
    /// [`MeshError`] (path `--mesh-unit`) naming the value for anything else.
    ///
    /// # Example
    /// ```
    /// use flowhoi::mesh::MeshUnit;
    /// assert_eq!(MeshUnit::parse("mm")?.metres(), 0.001);
    /// assert!(MeshUnit::parse("inch").is_err());
    /// # Ok::<(), flowhoi::mesh::MeshError>(())
    /// ```
    pub fn parse(s: &str) -> Result<Self, MeshError> {
        match s {
            "m" => Ok(MeshUnit::M),
            "cm" => Ok(MeshUnit::Cm),
            "mm" => Ok(MeshUnit::Mm),
            other => Err(MeshError {
                path: "`mesh_unit`".into(),
                reason: format!("{other:?}: use m, cm or mm"),
            }),
        }
    }

    /// One unit in metres.
    pub fn metres(self) -> f32 {
        match self {
            MeshUnit::M => 1.0,
            MeshUnit::Cm => 0.01,
            MeshUnit::Mm => 0.001,
        }
    }
}

/// [`load_object_mesh`], with coordinates in `unit` scaled to metres.
///
/// # Errors
/// As [`load_object_mesh`].
///
/// # Example
/// ```
/// use flowhoi::mesh::{MeshUnit, load_object_mesh_in};
/// let dir = tempfile::tempdir()?;
/// let p = dir.path().join("tri.obj");
/// std::fs::write(&p, "v 0 0 0\nv 80 0 0\nv 0 80 0\nf 1 2 3\n")?;
/// let m = load_object_mesh_in(&p, MeshUnit::Mm)?;
/// assert!((m.vertices()[1].x - 0.08).abs() < 1e-7);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn load_object_mesh_in(
    path: impl AsRef<Path>,
    unit: MeshUnit,
) -> Result<ObjectMesh, MeshError> {
    let path = path.as_ref();
    let mesh = load_object_mesh(path)?;
    if unit == MeshUnit::M {
        return Ok(mesh);
    }
    let k = unit.metres();
    let vertices = mesh.vertices().iter().map(|p| p * k).collect();
    ObjectMesh::new(vertices, mesh.faces().to_vec()).map_err(|e| MeshError {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Loads an object mesh from `.obj` (all models merged, triangulated) or `.ply`.
///
/// # Errors
/// [`MeshError`] naming the file for a missing or unreadable file, another extension, no
/// triangles, or invalid indices or values.
///
/// # Example
/// ```
/// let dir = tempfile::tempdir()?;
/// let p = dir.path().join("tri.obj");
/// std::fs::write(&p, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")?;
/// let m = flowhoi::mesh::load_object_mesh(&p)?;
/// assert_eq!(m.faces().len(), 1);
/// assert!(flowhoi::mesh::load_object_mesh(dir.path().join("none.obj")).is_err());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn load_object_mesh(path: impl AsRef<Path>) -> Result<ObjectMesh, MeshError> {
    let path = path.as_ref();
    let bad = |reason: String| MeshError {
        path: path.to_path_buf(),
        reason,
    };
    // tobj says only "open file failed" / "read error"; name the cause first.
    match std::fs::metadata(path) {
        Err(e) => return Err(bad(format!("cannot read it: {e}"))),
        Ok(m) if !m.is_file() => return Err(bad("is not a file".into())),
        Ok(_) => {}
    }
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let (vertices, faces): (Vec<Point3<f32>>, Vec<[u32; 3]>) = match ext.as_str() {
        "obj" => {
            let opts = tobj::LoadOptions {
                triangulate: true,
                single_index: true,
                ..Default::default()
            };
            let file =
                std::fs::File::open(path).map_err(|e| bad(format!("cannot read it: {e}")))?;
            // Materials are never read: only the geometry is used, and `mtllib /dev/zero` made
            // tobj's own loader read without end (8.8 GB in 20 s).
            let (models, _) = tobj::load_obj_buf(&mut std::io::BufReader::new(file), &opts, |_| {
                Ok(Default::default())
            })
            .map_err(|e| {
                bad(format!(
                    "not a readable Wavefront OBJ ({e}; expected `v x y z` and `f a b c` lines)"
                ))
            })?;
            let mut v = Vec::new();
            let mut f = Vec::new();
            for m in models {
                let o = v.len() as u32;
                v.extend(
                    m.mesh
                        .positions
                        .chunks_exact(3)
                        .map(|p| Point3::new(p[0], p[1], p[2])),
                );
                f.extend(
                    m.mesh
                        .indices
                        .chunks_exact(3)
                        .map(|t| [t[0] + o, t[1] + o, t[2] + o]),
                );
            }
            (v, f)
        }
        "ply" => {
            let m =
                flowhoi_scene_tokens::ply::read_ply_mesh(path).map_err(|e| bad(e.to_string()))?;
            (m.vertices.iter().map(|&p| p.into()).collect(), m.faces)
        }
        other => {
            return Err(bad(format!(
                "unsupported mesh format {other:?} (use .obj or .ply)"
            )));
        }
    };
    ObjectMesh::new(vertices, faces).map_err(|e| bad(e.to_string()))
}
