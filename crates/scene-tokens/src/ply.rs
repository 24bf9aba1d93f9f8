//! PLY scenes: the binary PLY that standard 3D Gaussian Splatting trainers write (`x, y, z`,
//! `nx, ny, nz`, `f_dc_0..2`, `f_rest_*`, `opacity`, `scale_0..2`, `rot_0..3`, all `float`), and
//! plain point clouds in ASCII or binary PLY (positions, optional normals and colours).
//!
//! The reader is written for this job rather than taken from a generic PLY crate: it decodes
//! the `vertex` element straight into typed columns (a million splats in well under a second),
//! and every error says where it is: the header line, or the element, row and byte offset of
//! the data. Elements other than `vertex` (faces, edges) are skipped.
//!
//! Stored values are kept as stored: `opacity` is a logit, `scale_*` are log-scales, `rot_*`
//! is an unnormalised quaternion `(w, x, y, z)`, `f_dc_*` are degree-0 SH coefficients;
//! [`GaussianSplats::opacity`], [`GaussianSplats::scale`] and [`GaussianSplats::rgb`] apply
//! the usual activations.

use std::path::Path;

use crate::error::{Error, Result};

/// The storage format of a PLY file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// `format ascii 1.0`.
    Ascii,
    /// `format binary_little_endian 1.0`.
    BinaryLittleEndian,
    /// `format binary_big_endian 1.0`.
    BinaryBigEndian,
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scalar {
    /// `char` / `int8`.
    I8,
    /// `uchar` / `uint8`.
    U8,
    /// `short` / `int16`.
    I16,
    /// `ushort` / `uint16`.
    U16,
    /// `int` / `int32`.
    I32,
    /// `uint` / `uint32`.
    U32,
    /// `float` / `float32`.
    F32,
    /// `double` / `float64`.
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    /// Bytes per value.
    pub fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }

    fn read(self, b: &[u8], big: bool) -> f64 {
        macro_rules! get {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                f64::from(if big {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                })
            }};
        }
        match self {
            Scalar::I8 => f64::from(b[0] as i8),
            Scalar::U8 => f64::from(b[0]),
            Scalar::I16 => get!(i16, 2),
            Scalar::U16 => get!(u16, 2),
            Scalar::I32 => get!(i32, 4),
            Scalar::U32 => get!(u32, 4),
            Scalar::F32 => get!(f32, 4),
            Scalar::F64 => get!(f64, 8),
        }
    }
}

/// A property of an element.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PropertyKind {
    /// One value.
    Scalar(Scalar),
    /// A count, then that many items.
    List {
        /// Type of the count.
        count: Scalar,
        /// Type of the items.
        item: Scalar,
    },
}

/// One `property` line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Property {
    /// Its name.
    pub name: String,
    /// Its type.
    pub kind: PropertyKind,
}

/// One `element` with its properties.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Element {
    /// Its name (`vertex`, `face`, ...).
    pub name: String,
    /// Number of rows.
    pub count: usize,
    /// Its properties in file order.
    pub properties: Vec<Property>,
}

/// A parsed header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    /// Storage format.
    pub format: Format,
    /// Elements in file order.
    pub elements: Vec<Element>,
    /// Byte length of the header, `end_header` line included.
    pub len: usize,
}

/// The fewest bytes a row of `e` can take: its scalars and list counts in binary (lists may be
/// empty); one digit and a separator per property in ASCII; at least 1.
fn min_row_bytes(format: Format, e: &Element) -> usize {
    let n: usize = e
        .properties
        .iter()
        .map(|p| match (format, &p.kind) {
            (Format::Ascii, _) => 2,
            (_, PropertyKind::Scalar(s)) => s.size(),
            (_, PropertyKind::List { count, .. }) => count.size(),
        })
        .sum();
    n.max(1)
}

impl Header {
    /// How many rows of element `index` the `bytes` after the header can hold at most: what
    /// buffers are sized by, never the declared count alone (a 200-byte file declaring 4e9
    /// vertices must fail on its data, not ask for 48 GB).
    fn capacity(&self, bytes: &[u8], index: usize) -> usize {
        let e = &self.elements[index];
        let left = bytes.len().saturating_sub(self.len) + 1;
        e.count.min(left / min_row_bytes(self.format, e))
    }
}

/// Parses the header of a PLY file.
///
/// # Errors
/// [`Error::PlyHeader`] naming the line.
///
/// # Example
/// ```
/// let h = flowhoi_scene_tokens::ply::parse_header(
///     b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n")?;
/// assert_eq!((h.elements[0].count, h.len), (1, 66));
/// # Ok::<(), flowhoi_scene_tokens::Error>(())
/// ```
pub fn parse_header(bytes: &[u8]) -> Result<Header> {
    let bad = |line: usize, reason: String| Error::PlyHeader { line, reason };
    let mut pos = 0;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for line_no in 1.. {
        let Some(end) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(bad(line_no, "no end_header line".into()));
        };
        let raw = &bytes[pos..pos + end];
        pos += end + 1;
        let text = std::str::from_utf8(raw)
            .map_err(|_| bad(line_no, "not ASCII text".into()))?
            .trim_end_matches('\r');
        let words: Vec<&str> = text.split_whitespace().collect();
        if line_no == 1 {
            if words != ["ply"] {
                return Err(bad(1, format!("expected `ply`, found {text:?}")));
            }
            continue;
        }
        match words.as_slice() {
            [] => {}
            ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, version] => {
                if *version != "1.0" {
                    return Err(bad(line_no, format!("unsupported version {version}")));
                }
                format = Some(match *f {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLittleEndian,
                    "binary_big_endian" => Format::BinaryBigEndian,
                    other => return Err(bad(line_no, format!("unknown format {other:?}"))),
                });
            }
            ["element", name, count] => {
                let count = count.parse().map_err(|_| {
                    bad(line_no, format!("element count {count:?} is not a number"))
                })?;
                elements.push(Element {
                    name: (*name).to_string(),
                    count,
                    properties: Vec::new(),
                });
            }
            ["property", "list", c, i, name] => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| bad(line_no, "property before any element".into()))?;
                let (Some(count), Some(item)) = (Scalar::parse(c), Scalar::parse(i)) else {
                    return Err(bad(line_no, format!("unknown list types {c:?} {i:?}")));
                };
                if count.is_float() {
                    return Err(bad(
                        line_no,
                        format!("list count type {c} is not an integer"),
                    ));
                }
                el.properties.push(Property {
                    name: (*name).to_string(),
                    kind: PropertyKind::List { count, item },
                });
            }
            ["property", t, name] => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| bad(line_no, "property before any element".into()))?;
                let s = Scalar::parse(t)
                    .ok_or_else(|| bad(line_no, format!("unknown property type {t:?}")))?;
                el.properties.push(Property {
                    name: (*name).to_string(),
                    kind: PropertyKind::Scalar(s),
                });
            }
            ["end_header"] => {
                let format = format.ok_or_else(|| bad(line_no, "no format line".into()))?;
                // Rows of no properties take no bytes, so no file size bounds how many there
                // are: skipping 7.7e18 of them ran without end (found by fuzzing).
                if let Some(e) = elements
                    .iter()
                    .find(|e| e.count > 0 && e.properties.is_empty())
                {
                    return Err(bad(
                        line_no,
                        format!(
                            "element `{}` declares {} rows but no properties",
                            e.name, e.count
                        ),
                    ));
                }
                return Ok(Header {
                    format,
                    elements,
                    len: pos,
                });
            }
            _ => return Err(bad(line_no, format!("unrecognised header line {text:?}"))),
        }
        if pos >= bytes.len() {
            return Err(bad(line_no, "no end_header line".into()));
        }
    }
    Err(bad(0, "no end_header line".into()))
}

/// A plain point cloud.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    /// Positions.
    pub positions: Vec<[f32; 3]>,
    /// `nx, ny, nz`, when present.
    pub normals: Option<Vec<[f32; 3]>>,
    /// `red, green, blue` (0–255), when present.
    pub colors: Option<Vec<[u8; 3]>>,
}

/// 3D Gaussian splats as a 3DGS trainer stores them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GaussianSplats {
    /// Centres.
    pub positions: Vec<[f32; 3]>,
    /// Opacity logits (`opacity`).
    pub opacity_logits: Vec<f32>,
    /// Log-scales (`scale_0..2`).
    pub log_scales: Vec<[f32; 3]>,
    /// Unnormalised rotation quaternions `(w, x, y, z)` (`rot_0..3`).
    pub rotations: Vec<[f32; 4]>,
    /// Degree-0 SH coefficients (`f_dc_0..2`).
    pub sh_dc: Vec<[f32; 3]>,
    /// Higher-order SH coefficients (`f_rest_*`), `sh_rest_per_splat` per splat, row-major.
    pub sh_rest: Vec<f32>,
    /// Number of `f_rest_*` properties (0, 9, 24 or 45 for SH degree 0–3).
    pub sh_rest_per_splat: usize,
}

/// The SH degree-0 constant `1 / (2 √π)`.
pub const SH_C0: f32 = 0.282_094_8;

impl GaussianSplats {
    /// Number of splats.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// `sigmoid(opacity logit)` of splat `i`.
    pub fn opacity(&self, i: usize) -> Option<f32> {
        self.opacity_logits
            .get(i)
            .map(|&x| 1.0 / (1.0 + (-x).exp()))
    }

    /// `exp(log-scale)` of splat `i`.
    pub fn scale(&self, i: usize) -> Option<[f32; 3]> {
        self.log_scales.get(i).map(|s| s.map(f32::exp))
    }

    /// The view-independent colour `0.5 + SH_C0 · f_dc`, clamped to `[0, 1]`.
    pub fn rgb(&self, i: usize) -> Option<[f32; 3]> {
        self.sh_dc
            .get(i)
            .map(|c| c.map(|v| (0.5 + SH_C0 * v).clamp(0.0, 1.0)))
    }
}

/// What a PLY file held.
#[derive(Debug, Clone, PartialEq)]
pub enum Scene {
    /// A 3DGS file (it has `opacity`, `scale_*`, `rot_*` and `f_dc_*`).
    Splats(GaussianSplats),
    /// Any other file with `x, y, z`.
    Points(PointCloud),
}

impl Scene {
    /// The point positions (splat centres for a 3DGS file).
    pub fn positions(&self) -> &[[f32; 3]] {
        match self {
            Scene::Splats(s) => &s.positions,
            Scene::Points(p) => &p.positions,
        }
    }
}

/// Reads a PLY scene from a file.
///
/// # Errors
/// [`Error::Io`] if the file cannot be read; otherwise as [`parse_ply`].
pub fn read_ply(path: impl AsRef<Path>) -> Result<Scene> {
    let path = path.as_ref();
    let bytes = flowhoi_hoi_repr::npy::read_file(path).map_err(|e| Error::Io {
        path: path.display().to_string(),
        source: e,
    })?;
    parse_ply(&bytes)
}

/// Writes splats as a binary little-endian 3DGS PLY (the property order of the reference
/// trainer: `x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3`, zero normals),
/// atomically (a temporary file in the same directory, then a rename).
///
/// # Errors
/// [`Error::ShapeMismatch`] if the columns disagree in length; [`Error::NonFinite`] naming
/// the first splat with a NaN or infinite value (nothing is written: [`read_ply`] would refuse
/// the file); [`Error::Io`] on failure.
///
/// # Example
/// ```
/// use flowhoi_scene_tokens::ply::{GaussianSplats, Scene, read_ply, write_splats_ply};
/// let s = GaussianSplats {
///     positions: vec![[0.1, 0.2, 0.3]],
///     opacity_logits: vec![2.0],
///     log_scales: vec![[-4.0; 3]],
///     rotations: vec![[1.0, 0.0, 0.0, 0.0]],
///     sh_dc: vec![[0.5, -0.5, 0.0]],
///     sh_rest: vec![],
///     sh_rest_per_splat: 0,
/// };
/// let dir = tempfile::tempdir()?;
/// write_splats_ply(dir.path().join("s.ply"), &s)?;
/// assert_eq!(read_ply(dir.path().join("s.ply"))?, Scene::Splats(s));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn write_splats_ply(path: impl AsRef<Path>, splats: &GaussianSplats) -> Result<()> {
    use std::io::Write;
    let path = path.as_ref();
    let n = splats.positions.len();
    let k = splats.sh_rest_per_splat;
    if [
        splats.opacity_logits.len(),
        splats.log_scales.len(),
        splats.rotations.len(),
        splats.sh_dc.len(),
    ]
    .iter()
    .any(|&l| l != n)
        || splats.sh_rest.len() != n * k
    {
        return Err(Error::ShapeMismatch {
            what: "splat columns",
            expected: "one entry per splat (sh_rest: sh_rest_per_splat per splat)",
            got: splats.opacity_logits.len(),
        });
    }
    // The reader refuses non-finite splats, so the writer never makes a file it would refuse.
    for i in 0..n {
        let finite = splats.positions[i].iter().all(|v| v.is_finite())
            && splats.opacity_logits[i].is_finite()
            && splats.log_scales[i].iter().all(|v| v.is_finite())
            && splats.rotations[i].iter().all(|v| v.is_finite())
            && splats.sh_dc[i].iter().all(|v| v.is_finite())
            && splats.sh_rest[i * k..(i + 1) * k]
                .iter()
                .all(|v| v.is_finite());
        if !finite {
            return Err(Error::NonFinite {
                what: "splats to write",
                index: i,
            });
        }
    }
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {n}\n\
         property float x\nproperty float y\nproperty float z\n\
         property float nx\nproperty float ny\nproperty float nz\n"
    );
    for name in (0..3)
        .map(|i| format!("f_dc_{i}"))
        .chain((0..k).map(|i| format!("f_rest_{i}")))
        .chain(["opacity".to_string()])
        .chain((0..3).map(|i| format!("scale_{i}")))
        .chain((0..4).map(|i| format!("rot_{i}")))
    {
        header.push_str(&format!("property float {name}\n"));
    }
    header.push_str("end_header\n");
    let mut bytes = header.into_bytes();
    bytes.reserve(n * (17 + k) * 4);
    for i in 0..n {
        let mut put = |v: f32| bytes.extend_from_slice(&v.to_le_bytes());
        splats.positions[i].iter().for_each(|&v| put(v));
        (0..3).for_each(|_| put(0.0));
        splats.sh_dc[i].iter().for_each(|&v| put(v));
        splats.sh_rest[i * k..(i + 1) * k]
            .iter()
            .for_each(|&v| put(v));
        put(splats.opacity_logits[i]);
        splats.log_scales[i].iter().for_each(|&v| put(v));
        splats.rotations[i].iter().for_each(|&v| put(v));
    }
    flowhoi_hoi_repr::npy::atomic_write(path, |f| f.write_all(&bytes)).map_err(|e| Error::Io {
        path: path.display().to_string(),
        source: std::io::Error::other(e),
    })
}

/// A triangle mesh from a PLY file (object meshes, subject hand templates).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlyMesh {
    /// Vertex positions.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles (polygons fan-triangulated), indexing `vertices`.
    pub faces: Vec<[u32; 3]>,
}

/// Reads a PLY mesh: `vertex` positions and the `face` element's `vertex_indices` (or
/// `vertex_index`) lists, polygons fan-triangulated. A file without faces gives none.
///
/// # Errors
/// As [`parse_ply`], plus [`Error::PlyData`] for a face with fewer than 3 corners or an index
/// past the vertices, and [`Error::PlyProperty`] for a face element without an index list.
///
/// # Example
/// ```
/// let text = b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n\
///     property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
///     0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n";
/// let m = flowhoi_scene_tokens::ply::parse_ply_mesh(text)?;
/// assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3]]);
/// # Ok::<(), flowhoi_scene_tokens::Error>(())
/// ```
pub fn parse_ply_mesh(bytes: &[u8]) -> Result<PlyMesh> {
    let vertices = parse_ply(bytes)?.positions().to_vec();
    let header = parse_header(bytes)?;
    let Some(fi) = header.elements.iter().position(|e| e.name == "face") else {
        return Ok(PlyMesh {
            vertices,
            faces: Vec::new(),
        });
    };
    let face = &header.elements[fi];
    let list = face
        .properties
        .iter()
        .position(|p| {
            matches!(p.kind, PropertyKind::List { .. })
                && (p.name == "vertex_indices" || p.name == "vertex_index")
        })
        .ok_or_else(|| Error::PlyProperty {
            element: "face".into(),
            property: "vertex_indices".into(),
            reason: "missing (no index list)".into(),
        })?;
    // Items of lists before the index list would come first; count them out per row.
    let mut rows = RowReader::new(bytes, &header, fi)?;
    rows.capture = true;
    let mut row = vec![0.0; face.properties.len()];
    let mut faces = Vec::with_capacity(header.capacity(bytes, fi));
    let n = vertices.len() as f64;
    for r in 0..face.count {
        rows.next_row(&mut row)?;
        let skip: usize = face.properties[..list]
            .iter()
            .enumerate()
            .filter(|(_, p)| matches!(p.kind, PropertyKind::List { .. }))
            .map(|(k, _)| row[k] as usize)
            .sum();
        let c = row[list] as usize;
        let idx = &rows.items[skip..skip + c];
        let bad = |reason: String| Error::PlyData {
            element: "face".into(),
            row: r,
            location: "index list".into(),
            reason,
        };
        if c < 3 {
            return Err(bad(format!("{c} corners")));
        }
        if let Some(&i) = idx.iter().find(|&&i| i < 0.0 || i >= n || i.fract() != 0.0) {
            return Err(bad(format!("index {i} outside 0..{}", vertices.len())));
        }
        for k in 1..c - 1 {
            faces.push([idx[0] as u32, idx[k] as u32, idx[k + 1] as u32]);
        }
    }
    Ok(PlyMesh { vertices, faces })
}

/// [`parse_ply_mesh`] on a file.
///
/// # Errors
/// [`Error::Io`] if the file cannot be read; otherwise as [`parse_ply_mesh`].
pub fn read_ply_mesh(path: impl AsRef<Path>) -> Result<PlyMesh> {
    let path = path.as_ref();
    let bytes = flowhoi_hoi_repr::npy::read_file(path).map_err(|e| Error::Io {
        path: path.display().to_string(),
        source: e,
    })?;
    parse_ply_mesh(&bytes)
}

/// Where each wanted vertex property sits in a row.
#[derive(Clone, Copy)]
struct Slot {
    /// Index among the element's properties.
    index: usize,
    ty: Scalar,
}

/// Parses a PLY scene from memory.
///
/// # Errors
/// [`Error::PlyHeader`] for a malformed header; [`Error::PlyProperty`] when `x, y, z` (or a
/// 3DGS field) is missing or is a list; [`Error::PlyData`] with the element, row and byte
/// offset (binary) or line (ASCII) of truncated or unparsable data; [`Error::PlyNonFinite`]
/// naming the row and property of a NaN or infinite value.
///
/// # Example
/// ```
/// use flowhoi_scene_tokens::ply::{Scene, parse_ply};
/// let text = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
///     property float z\nend_header\n0 0 0\n1 2 3\n";
/// let Scene::Points(p) = parse_ply(text)? else { unreachable!() };
/// assert_eq!(p.positions, vec![[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]);
/// assert!(parse_ply(b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 nan 3\n").is_err());
/// # Ok::<(), flowhoi_scene_tokens::Error>(())
/// ```
pub fn parse_ply(bytes: &[u8]) -> Result<Scene> {
    let header = parse_header(bytes)?;
    let vi = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| Error::PlyProperty {
            element: "vertex".into(),
            property: "(the element itself)".into(),
            reason: "missing".into(),
        })?;
    let vertex = &header.elements[vi];
    let find = |name: &str| -> Result<Option<Slot>> {
        match vertex.properties.iter().position(|p| p.name == name) {
            None => Ok(None),
            Some(index) => match vertex.properties[index].kind {
                PropertyKind::Scalar(ty) => Ok(Some(Slot { index, ty })),
                PropertyKind::List { .. } => Err(Error::PlyProperty {
                    element: "vertex".into(),
                    property: name.into(),
                    reason: "is a list; a scalar is needed".into(),
                }),
            },
        }
    };
    let need = |name: &str| -> Result<Slot> {
        find(name)?.ok_or_else(|| Error::PlyProperty {
            element: "vertex".into(),
            property: name.into(),
            reason: "missing".into(),
        })
    };
    let xyz = [need("x")?, need("y")?, need("z")?];
    let splat_names = ["opacity", "scale_0", "rot_0", "f_dc_0"];
    let is_splats = splat_names
        .iter()
        .all(|n| vertex.properties.iter().any(|p| p.name == *n));
    let mut wanted: Vec<(&'static str, Slot)> = Vec::new();
    let mut rest = Vec::new();
    if is_splats {
        for name in [
            "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
            "f_dc_0", "f_dc_1", "f_dc_2",
        ] {
            let slot = need(name)?;
            if !slot.ty.is_float() {
                return Err(Error::PlyProperty {
                    element: "vertex".into(),
                    property: name.into(),
                    reason: format!("has type {:?}; a 3DGS field must be float", slot.ty),
                });
            }
            wanted.push((name, slot));
        }
        for k in 0.. {
            match find(&format!("f_rest_{k}"))? {
                Some(s) => rest.push(s),
                None => break,
            }
        }
    }
    let normals = match (find("nx")?, find("ny")?, find("nz")?) {
        (Some(a), Some(b), Some(c)) if !is_splats => Some([a, b, c]),
        _ => None,
    };
    let colors = match (find("red")?, find("green")?, find("blue")?) {
        (Some(a), Some(b), Some(c)) if !is_splats => Some([a, b, c]),
        _ => None,
    };

    // Decode the vertex rows into one value per property, then pick the wanted columns.
    let n = vertex.count;
    let np = vertex.properties.len();
    let mut row = vec![0.0f64; np];
    let cap = header.capacity(bytes, vi);
    let mut positions = Vec::with_capacity(cap);
    let mut splats = GaussianSplats {
        sh_rest_per_splat: rest.len(),
        ..GaussianSplats::default()
    };
    let mut cloud_normals = normals.map(|_| Vec::with_capacity(cap));
    let mut cloud_colors = colors.map(|_| Vec::with_capacity(cap));
    let mut rows = RowReader::new(bytes, &header, vi)?;
    for i in 0..n {
        rows.next_row(&mut row)?;
        let get = |s: Slot| row[s.index];
        let p = xyz.map(|s| get(s) as f32);
        if let Some(k) = p.iter().position(|v| !v.is_finite()) {
            return Err(Error::PlyNonFinite {
                element: "vertex".into(),
                row: i,
                property: ["x", "y", "z"][k].into(),
            });
        }
        positions.push(p);
        if is_splats {
            for (name, s) in &wanted {
                if !get(*s).is_finite() {
                    return Err(Error::PlyNonFinite {
                        element: "vertex".into(),
                        row: i,
                        property: (*name).into(),
                    });
                }
            }
            let w = |k: usize| get(wanted[k].1) as f32;
            splats.opacity_logits.push(w(0));
            splats.log_scales.push([w(1), w(2), w(3)]);
            splats.rotations.push([w(4), w(5), w(6), w(7)]);
            splats.sh_dc.push([w(8), w(9), w(10)]);
            for (k, s) in rest.iter().enumerate() {
                let v = get(*s);
                if !v.is_finite() {
                    return Err(Error::PlyNonFinite {
                        element: "vertex".into(),
                        row: i,
                        property: format!("f_rest_{k}"),
                    });
                }
                splats.sh_rest.push(v as f32);
            }
        }
        if let (Some(out), Some(s)) = (cloud_normals.as_mut(), normals) {
            out.push(s.map(|s| get(s) as f32));
        }
        if let (Some(out), Some(s)) = (cloud_colors.as_mut(), colors) {
            out.push(s.map(|s| {
                let v = get(s);
                // Float colours are in [0, 1]; integer colours in [0, 255].
                if s.ty.is_float() {
                    (v * 255.0).round().clamp(0.0, 255.0) as u8
                } else {
                    v.clamp(0.0, 255.0) as u8
                }
            }));
        }
    }
    Ok(if is_splats {
        splats.positions = positions;
        Scene::Splats(splats)
    } else {
        Scene::Points(PointCloud {
            positions,
            normals: cloud_normals,
            colors: cloud_colors,
        })
    })
}

/// Sequential access to the rows of one element, the elements before it skipped.
struct RowReader<'a> {
    bytes: &'a [u8],
    format: Format,
    element: &'a Element,
    /// Binary: byte offset of the next row. ASCII: offset of the next line.
    pos: usize,
    /// ASCII: 1-based line number of the next line.
    line: usize,
    row: usize,
    /// The items of the last row's list properties, in order (filled when `capture` is set).
    items: Vec<f64>,
    capture: bool,
}

impl<'a> RowReader<'a> {
    fn new(bytes: &'a [u8], header: &'a Header, index: usize) -> Result<Self> {
        let header_lines = bytes[..header.len].iter().filter(|&&b| b == b'\n').count();
        let mut r = RowReader {
            bytes,
            format: header.format,
            element: &header.elements[0],
            pos: header.len,
            line: header_lines + 1,
            row: 0,
            items: Vec::new(),
            capture: false,
        };
        for e in &header.elements[..index] {
            r.element = e;
            r.row = 0;
            let mut scratch = vec![0.0; e.properties.len()];
            for _ in 0..e.count {
                r.next_row(&mut scratch)?;
            }
        }
        r.element = &header.elements[index];
        r.row = 0;
        Ok(r)
    }

    fn truncated(&self, at: usize) -> Error {
        Error::PlyData {
            element: self.element.name.clone(),
            row: self.row,
            location: match self.format {
                Format::Ascii => format!("line {}", self.line),
                _ => format!("byte {at}"),
            },
            reason: "the file ends inside this row".into(),
        }
    }

    /// Decodes one row into `out` (list properties store their count).
    fn next_row(&mut self, out: &mut [f64]) -> Result<()> {
        self.items.clear();
        match self.format {
            Format::Ascii => self.next_ascii(out)?,
            f => self.next_binary(out, f == Format::BinaryBigEndian)?,
        }
        self.row += 1;
        Ok(())
    }

    fn next_binary(&mut self, out: &mut [f64], big: bool) -> Result<()> {
        let start = self.pos;
        let mut p = self.pos;
        for (k, prop) in self.element.properties.iter().enumerate() {
            match prop.kind {
                PropertyKind::Scalar(t) => {
                    let b = self
                        .bytes
                        .get(p..p + t.size())
                        .ok_or_else(|| self.truncated(start))?;
                    out[k] = t.read(b, big);
                    p += t.size();
                }
                PropertyKind::List { count, item } => {
                    let b = self
                        .bytes
                        .get(p..p + count.size())
                        .ok_or_else(|| self.truncated(start))?;
                    let c = count.read(b, big);
                    if c < 0.0 {
                        return Err(Error::PlyData {
                            element: self.element.name.clone(),
                            row: self.row,
                            location: format!("byte {p}"),
                            reason: format!("negative list length {c}"),
                        });
                    }
                    let first = p + count.size();
                    p = first + c as usize * item.size();
                    if p > self.bytes.len() {
                        return Err(self.truncated(start));
                    }
                    if self.capture {
                        for i in 0..c as usize {
                            let at = first + i * item.size();
                            self.items
                                .push(item.read(&self.bytes[at..at + item.size()], big));
                        }
                    }
                    out[k] = c;
                }
            }
        }
        self.pos = p;
        Ok(())
    }

    fn next_ascii(&mut self, out: &mut [f64]) -> Result<()> {
        let bytes = self.bytes;
        // Skip blank lines.
        let text = loop {
            if self.pos >= bytes.len() {
                return Err(self.truncated(self.pos));
            }
            let end = bytes[self.pos..]
                .iter()
                .position(|&b| b == b'\n')
                .map_or(bytes.len(), |e| self.pos + e);
            let line = &bytes[self.pos..end];
            self.pos = (end + 1).min(bytes.len().max(end + 1));
            self.line += 1;
            let s = std::str::from_utf8(line).map_err(|_| self.ascii_error("not ASCII text"))?;
            if !s.trim().is_empty() {
                break s;
            }
        };
        let mut words = text.split_whitespace();
        let mut items = Vec::new();
        for (k, prop) in self.element.properties.iter().enumerate() {
            let mut next = |what: &str| -> Result<f64> {
                let w = words
                    .next()
                    .ok_or_else(|| self.ascii_error(&format!("too few values (at {what})")))?;
                w.parse::<f64>()
                    .map_err(|_| self.ascii_error(&format!("{w:?} is not a number ({what})")))
            };
            match prop.kind {
                PropertyKind::Scalar(_) => out[k] = next(&prop.name)?,
                PropertyKind::List { .. } => {
                    let c = next(&prop.name)?;
                    if c < 0.0 || c.fract() != 0.0 {
                        return Err(self.ascii_error(&format!("list length {c} of {}", prop.name)));
                    }
                    for _ in 0..c as usize {
                        let v = next(&prop.name)?;
                        if self.capture {
                            items.push(v);
                        }
                    }
                    out[k] = c;
                }
            }
        }
        self.items.extend(items);
        Ok(())
    }

    fn ascii_error(&self, reason: &str) -> Error {
        Error::PlyData {
            element: self.element.name.clone(),
            row: self.row,
            location: format!("line {}", self.line - 1),
            reason: reason.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by fuzzing (`fuzz/regressions/ply_mesh/rows_without_properties`): an element of
    /// 7.7e18 rows and no properties before the vertices was skipped row by row, forever.
    #[test]
    fn an_element_of_rows_without_properties_is_refused() {
        let b = b"ply\nformat binary_little_endian 1.0\nelement junk 7777777777777762\n\
                  element vertex 1\nproperty float x\nproperty float y\nproperty float z\n\
                  end_header\n\0\0\0\0\0\0\0\0\0\0\0\0";
        let e = parse_ply_mesh(b).unwrap_err().to_string();
        assert!(e.contains("junk") && e.contains("no properties"), "{e}");
    }

    /// Found by fuzzing (`fuzz/regressions/roundtrip_ply/nan_rotation`): the writer wrote a
    /// NaN rotation that the reader then refused. Non-finite splats are refused before writing.
    #[test]
    fn non_finite_splats_are_not_written() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.ply");
        let mut s = GaussianSplats {
            positions: vec![[0.0; 3]; 2],
            opacity_logits: vec![1.0; 2],
            log_scales: vec![[-4.0; 3]; 2],
            rotations: vec![[1.0, 0.0, 0.0, 0.0]; 2],
            sh_dc: vec![[0.0; 3]; 2],
            sh_rest: vec![],
            sh_rest_per_splat: 0,
        };
        s.rotations[1][2] = f32::NAN;
        let e = write_splats_ply(&p, &s).unwrap_err();
        assert!(matches!(e, Error::NonFinite { index: 1, .. }), "{e}");
        assert!(!p.exists());
    }

    fn binary_cloud(n: usize, truncate: usize) -> Vec<u8> {
        let mut b = format!(
            "ply\nformat binary_little_endian 1.0\ncomment test\nelement vertex {n}\n\
             property float x\nproperty float y\nproperty float z\nproperty uchar red\n\
             property uchar green\nproperty uchar blue\nelement face 1\n\
             property list uchar int vertex_indices\nend_header\n"
        )
        .into_bytes();
        for i in 0..n {
            for v in [i as f32, 2.0 * i as f32, -(i as f32)] {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&[10, 20, 30]);
        }
        b.push(3);
        for i in 0..3i32 {
            b.extend_from_slice(&i.to_le_bytes());
        }
        b.truncate(b.len() - truncate);
        b
    }

    #[test]
    fn binary_cloud_with_colours_and_a_face_element() {
        let Scene::Points(p) = parse_ply(&binary_cloud(4, 0)).unwrap() else {
            panic!("not a cloud")
        };
        assert_eq!(p.positions[3], [3.0, 6.0, -3.0]);
        assert_eq!(p.colors.unwrap()[2], [10, 20, 30]);
        assert!(p.normals.is_none());
    }

    /// A 200-byte file declaring 4e9 rows fails on its data, without sizing anything by the
    /// count (it aborted the process with a 48 GB allocation).
    #[test]
    fn huge_declared_counts_are_bounded_by_the_bytes_that_follow() {
        let xyz = "property float x\nproperty float y\nproperty float z\n";
        let faces = "element face 4000000000\nproperty list uchar int vertex_indices\n";
        for (format, body) in [
            ("binary_little_endian", &[0u8; 40][..]),
            ("ascii", &b"0 0 0\n1 1 1\n"[..]),
        ] {
            for elements in [
                format!("element vertex 4000000000\n{xyz}"),
                format!("element vertex 3\n{xyz}{faces}"),
            ] {
                let mut b =
                    format!("ply\nformat {format} 1.0\n{elements}end_header\n").into_bytes();
                b.extend_from_slice(body);
                assert!(b.len() < 300);
                let h = parse_header(&b).unwrap();
                assert!(h.capacity(&b, h.elements.len() - 1) <= b.len());
                assert!(
                    matches!(parse_ply_mesh(&b), Err(Error::PlyData { .. })),
                    "{format} {elements}"
                );
            }
        }
    }

    #[test]
    fn truncated_rows_name_the_row_and_byte() {
        // Cut into the vertex data: the face element follows, so cut it and 10 more bytes.
        let b = binary_cloud(4, 13 + 10);
        match parse_ply(&b) {
            Err(Error::PlyData {
                element,
                row,
                location,
                ..
            }) => {
                assert_eq!((element.as_str(), row), ("vertex", 3));
                let header = parse_header(&b).unwrap().len;
                assert_eq!(location, format!("byte {}", header + 3 * 15));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn header_errors_name_the_line() {
        let e = parse_ply(
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float64x x\nend_header\n",
        );
        assert!(matches!(e, Err(Error::PlyHeader { line: 4, .. })), "{e:?}");
        let e = parse_ply(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\nproperty float y\nproperty float z\nend_header\n1 0 0 0\n");
        assert!(matches!(e, Err(Error::PlyProperty { .. })), "{e:?}");
        assert!(matches!(
            parse_ply(b"plx\n"),
            Err(Error::PlyHeader { line: 1, .. })
        ));
        assert!(matches!(
            parse_ply(b"ply\nformat ascii 1.0\nelement vertex 1\n"),
            Err(Error::PlyHeader { .. })
        ));
    }

    #[test]
    fn ascii_errors_name_the_line() {
        let t = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 x 3\n";
        match parse_ply(t) {
            Err(Error::PlyData { row, location, .. }) => {
                assert_eq!((row, location.as_str()), (1, "line 9"));
            }
            other => panic!("{other:?}"),
        }
    }
}
