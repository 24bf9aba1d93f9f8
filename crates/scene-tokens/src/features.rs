//! Per-point scene features for the gated fusion (spec §1.9, §3.3): coordinates, a geometric
//! ("spatial") and a semantic feature vector per point, and a validity mask.
//!
//! The paper's features come from Concerto (1536-D geometric) and SceneSplat (768-D semantic),
//! which users precompute. [`PointFeatures::load_bundle`] reads the released FPS bundle layout;
//! [`PointFeatures::from_arrays`] takes any features aligned with the points (e.g. loaded from
//! `.npy` or `.safetensors`). Without them, [`geometric_descriptor`] computes a small local-PCA
//! descriptor so that a model can run; it is a **substitute**, not the paper's features, and a
//! model must be trained on it (its widths differ from 1536/768).

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use crate::error::{Error, Result};

/// Points with features, all `N` long.
#[derive(Debug, Clone, PartialEq)]
pub struct PointFeatures {
    /// Coordinates, metres (anchor already subtracted where one was given).
    pub coords: Vec<[f32; 3]>,
    /// Geometric features, `N × spatial_dim`, row-major.
    pub spatial: Vec<f32>,
    /// Width of a geometric feature vector (Concerto: 1536).
    pub spatial_dim: usize,
    /// Semantic features, `N × semantic_dim`.
    pub semantic: Vec<f32>,
    /// Width of a semantic feature vector (SceneSplat: 768).
    pub semantic_dim: usize,
    /// `true` = a real point, `false` = padding.
    pub mask: Vec<bool>,
}

fn io(path: &Path, e: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Error {
    Error::Io {
        path: path.display().to_string(),
        source: std::io::Error::other(e),
    }
}

fn read_matrix(path: &Path) -> Result<(Vec<f32>, usize, usize)> {
    let a: flowhoi_hoi_repr::npy::NpyArray<f32> =
        flowhoi_hoi_repr::npy::read_npy(path).map_err(|e| io(path, e))?;
    match *a.shape() {
        [n, d] => Ok((a.into_data(), n, d)),
        _ => Err(Error::ShapeMismatch {
            what: "feature array rank",
            expected: "2 ([N, D])",
            got: a.shape().len(),
        }),
    }
}

impl PointFeatures {
    /// Checks and wraps aligned arrays (every point valid).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when a feature array is not `N × dim`; [`Error::NonFinite`]
    /// for a NaN coordinate or feature.
    ///
    /// # Example
    /// ```
    /// use flowhoi_scene_tokens::features::PointFeatures;
    /// let f = PointFeatures::from_arrays(vec![[0.0; 3]; 2], vec![0.5; 4], 2, vec![1.0; 6], 3)?;
    /// assert_eq!((f.len(), f.spatial_dim, f.semantic_dim), (2, 2, 3));
    /// assert!(PointFeatures::from_arrays(vec![[0.0; 3]; 2], vec![0.5; 3], 2, vec![], 0).is_err());
    /// # Ok::<(), flowhoi_scene_tokens::Error>(())
    /// ```
    pub fn from_arrays(
        coords: Vec<[f32; 3]>,
        spatial: Vec<f32>,
        spatial_dim: usize,
        semantic: Vec<f32>,
        semantic_dim: usize,
    ) -> Result<Self> {
        let n = coords.len();
        if spatial.len() != n * spatial_dim {
            return Err(Error::ShapeMismatch {
                what: "spatial features",
                expected: "N × spatial_dim values",
                got: spatial.len(),
            });
        }
        if semantic.len() != n * semantic_dim {
            return Err(Error::ShapeMismatch {
                what: "semantic features",
                expected: "N × semantic_dim values",
                got: semantic.len(),
            });
        }
        if let Some(i) = coords.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(Error::NonFinite {
                what: "feature coordinates",
                index: i,
            });
        }
        for (what, v, d) in [
            ("spatial features", &spatial, spatial_dim),
            ("semantic features", &semantic, semantic_dim),
        ] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::NonFinite {
                    what,
                    index: i / d.max(1),
                });
            }
        }
        Ok(PointFeatures {
            mask: vec![true; n],
            coords,
            spatial,
            spatial_dim,
            semantic,
            semantic_dim,
        })
    }

    /// Reads a released FPS bundle directory (`<scene_fps_path>/<recording>/`):
    /// `features.npy` `[N, 1536]`, `semantic.npy` `[N, 768]` (float16 or float32) and
    /// `coords.npy` `[N, 3]`, and subtracts `anchor` (the per-interaction anchor of
    /// `<data_root>/anchors/<data_id>.npy`; zeros when there is none) from the coordinates.
    ///
    /// # Errors
    /// [`Error::Io`] naming a missing or unreadable file; [`Error::ShapeMismatch`] when the
    /// three files disagree on `N` or `coords` is not `[N, 3]`.
    pub fn load_bundle(dir: impl AsRef<Path>, anchor: [f32; 3]) -> Result<Self> {
        let dir = dir.as_ref();
        let (spatial, n, sd) = read_matrix(&dir.join("features.npy"))?;
        let (semantic, n2, md) = read_matrix(&dir.join("semantic.npy"))?;
        let (xyz, n3, three) = read_matrix(&dir.join("coords.npy"))?;
        if n2 != n || n3 != n {
            return Err(Error::ShapeMismatch {
                what: "points in semantic.npy / coords.npy (features.npy has N)",
                expected: "the same N",
                got: if n2 != n { n2 } else { n3 },
            });
        }
        if three != 3 {
            return Err(Error::ShapeMismatch {
                what: "coords.npy columns",
                expected: "3",
                got: three,
            });
        }
        let coords = xyz
            .chunks_exact(3)
            .map(|c| [c[0] - anchor[0], c[1] - anchor[1], c[2] - anchor[2]])
            .collect();
        Self::from_arrays(coords, spatial, sd, semantic, md)
    }

    /// Reads aligned features from a `.safetensors` file: `coords` `[N, 3]`, `spatial`
    /// `[N, E_sp]` and `semantic` `[N, E_se]` (float32 or float16), and `mask` `[N]` (u8 or
    /// bool, nonzero = valid; optional).
    ///
    /// # Errors
    /// [`Error::Io`] for an unreadable or malformed file or a missing key;
    /// [`Error::ShapeMismatch`] for arrays that are not aligned; [`Error::NonFinite`] for NaN.
    ///
    /// # Example
    /// ```
    /// use flowhoi_scene_tokens::features::PointFeatures;
    /// let f = PointFeatures::from_arrays(vec![[0.5, 0.0, 1.0]; 3], vec![1.0; 6], 2, vec![0.5; 3], 1)?;
    /// let dir = tempfile::tempdir()?;
    /// f.write_safetensors(dir.path().join("f.safetensors"))?;
    /// assert_eq!(PointFeatures::from_safetensors(dir.path().join("f.safetensors"))?, f);
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn from_safetensors(path: impl AsRef<Path>) -> Result<Self> {
        use safetensors::{Dtype, SafeTensors};
        let path = path.as_ref();
        let bytes = flowhoi_hoi_repr::npy::read_file(path).map_err(|e| io(path, e))?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| io(path, e))?;
        let get = |key: &str| -> Result<(Vec<usize>, Vec<f32>)> {
            let t = st
                .tensor(key)
                .map_err(|e| io(path, format!("key `{key}`: {e}")))?;
            let v: Vec<f32> = match t.dtype() {
                Dtype::F32 => t
                    .data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
                Dtype::F16 => t
                    .data()
                    .chunks_exact(2)
                    .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
                    .collect(),
                Dtype::U8 | Dtype::BOOL => t.data().iter().map(|&b| f32::from(b)).collect(),
                other => {
                    return Err(io(
                        path,
                        format!("key `{key}`: unsupported dtype {other:?}"),
                    ));
                }
            };
            Ok((t.shape().to_vec(), v))
        };
        let width = |what: &'static str, shape: &[usize], n: usize| -> Result<usize> {
            match *shape {
                [m, d] if m == n => Ok(d),
                _ => Err(Error::ShapeMismatch {
                    what,
                    expected: "[N, D] with the N of `coords`",
                    got: shape.first().copied().unwrap_or(0),
                }),
            }
        };
        let (cs, cv) = get("coords")?;
        let n = match *cs {
            [n, 3] => n,
            _ => {
                return Err(Error::ShapeMismatch {
                    what: "coords",
                    expected: "[N, 3]",
                    got: cs.len(),
                });
            }
        };
        let (ss, sv) = get("spatial")?;
        let (ms, mv) = get("semantic")?;
        let sd = width("safetensors `spatial` rows", &ss, n)?;
        let md = width("safetensors `semantic` rows", &ms, n)?;
        let coords = cv.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let mut f = Self::from_arrays(coords, sv, sd, mv, md)?;
        if st.names().contains(&"mask") {
            let (shape, m) = get("mask")?;
            if shape != [n] {
                return Err(Error::ShapeMismatch {
                    what: "mask",
                    expected: "[N]",
                    got: shape.iter().product(),
                });
            }
            f.mask = m.iter().map(|&v| v != 0.0).collect();
        }
        Ok(f)
    }

    /// Writes `coords`, `spatial`, `semantic` (float32) and `mask` (u8) as `.safetensors`,
    /// atomically.
    ///
    /// # Errors
    /// [`Error::Io`] on failure.
    pub fn write_safetensors(&self, path: impl AsRef<Path>) -> Result<()> {
        use safetensors::{Dtype, tensor::TensorView};
        use std::io::Write;
        let path = path.as_ref();
        let n = self.len();
        let f32s = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
        let coords: Vec<f32> = self.coords.iter().flatten().copied().collect();
        let bufs = [
            ("coords", Dtype::F32, vec![n, 3], f32s(&coords)),
            (
                "spatial",
                Dtype::F32,
                vec![n, self.spatial_dim],
                f32s(&self.spatial),
            ),
            (
                "semantic",
                Dtype::F32,
                vec![n, self.semantic_dim],
                f32s(&self.semantic),
            ),
            (
                "mask",
                Dtype::U8,
                vec![n],
                self.mask.iter().map(|&m| u8::from(m)).collect(),
            ),
        ];
        let views = bufs
            .iter()
            .map(|(k, dt, shape, data)| {
                TensorView::new(*dt, shape.clone(), data)
                    .map(|v| (k.to_string(), v))
                    .map_err(|e| io(path, e))
            })
            .collect::<Result<Vec<_>>>()?;
        let bytes = safetensors::serialize(views, None).map_err(|e| io(path, e))?;
        flowhoi_hoi_repr::npy::atomic_write(path, |f| f.write_all(&bytes)).map_err(|e| io(path, e))
    }

    /// Number of points (padding included).
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// The points at `indices` (e.g. from farthest point sampling), in that order.
    ///
    /// # Errors
    /// [`Error::OutOfDomain`] for an index past the end.
    pub fn gather(&self, indices: &[usize]) -> Result<Self> {
        if let Some(&bad) = indices.iter().find(|&&i| i >= self.len()) {
            return Err(Error::OutOfDomain {
                what: "point index",
                value: bad as f64,
                domain: "0..N",
            });
        }
        let rows = |v: &[f32], d: usize| -> Vec<f32> {
            indices
                .iter()
                .flat_map(|&i| v[i * d..(i + 1) * d].iter().copied())
                .collect()
        };
        Ok(PointFeatures {
            coords: indices.iter().map(|&i| self.coords[i]).collect(),
            spatial: rows(&self.spatial, self.spatial_dim),
            spatial_dim: self.spatial_dim,
            semantic: rows(&self.semantic, self.semantic_dim),
            semantic_dim: self.semantic_dim,
            mask: indices.iter().map(|&i| self.mask[i]).collect(),
        })
    }

    /// Pads with zero points (mask `false`) or truncates to `n` points, as the released loader
    /// does for `max_concerto_points`.
    pub fn pad_or_truncate(mut self, n: usize) -> Self {
        self.coords.resize(n, [0.0; 3]);
        self.spatial.resize(n * self.spatial_dim, 0.0);
        self.semantic.resize(n * self.semantic_dim, 0.0);
        self.mask.resize(n, false);
        self
    }
}

/// Width of [`geometric_descriptor`]'s vectors.
pub const DESCRIPTOR_DIM: usize = 8;

/// A local-PCA descriptor per point of `at` (indices into `cloud`): over the points of `cloud`
/// within `radius`, the covariance's eigenvalues `λ₀ ≤ λ₁ ≤ λ₂` and smallest eigenvector give
/// `[n_x, n_y, n_z, curvature, linearity, planarity, height, log density]`:
/// the normal `n` (oriented to `+z`), `curvature = λ₀ / Σλ`, `linearity = (λ₂ − λ₁) / λ₂`,
/// `planarity = (λ₁ − λ₀) / λ₂`, `height = z − ground_z`, and `ln(1 + neighbours)`.
/// Points with fewer than 3 neighbours get a zero normal and shape terms.
///
/// # Errors
/// [`Error::OutOfDomain`] for a non-positive radius or an index past the cloud;
/// [`Error::NonFinite`] for a NaN point.
///
/// # Example
/// ```
/// use flowhoi_scene_tokens::features::{DESCRIPTOR_DIM, geometric_descriptor};
/// // A flat 21 × 21 patch at z = 0.7: normals point up, curvature is 0.
/// let cloud: Vec<[f32; 3]> = (0..441).map(|i| [(i % 21) as f32 * 0.01, (i / 21) as f32 * 0.01, 0.7]).collect();
/// let d = geometric_descriptor(&cloud, &[220], 0.03, 0.0)?;
/// assert_eq!(d.len(), DESCRIPTOR_DIM);
/// assert!((d[2] - 1.0).abs() < 1e-5 && d[3].abs() < 1e-6 && (d[6] - 0.7).abs() < 1e-6);
/// # Ok::<(), flowhoi_scene_tokens::Error>(())
/// ```
pub fn geometric_descriptor(
    cloud: &[[f32; 3]],
    at: &[usize],
    radius: f32,
    ground_z: f32,
) -> Result<Vec<f32>> {
    if !(radius > 0.0 && radius.is_finite()) {
        return Err(Error::OutOfDomain {
            what: "descriptor radius",
            value: f64::from(radius),
            domain: "(0, inf)",
        });
    }
    if let Some(i) = cloud.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(Error::NonFinite {
            what: "descriptor cloud",
            index: i,
        });
    }
    if let Some(&bad) = at.iter().find(|&&i| i >= cloud.len()) {
        return Err(Error::OutOfDomain {
            what: "descriptor point index",
            value: bad as f64,
            domain: "0..N",
        });
    }
    let cell = |p: &[f32; 3]| p.map(|v| (v / radius).floor() as i64);
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    for (i, p) in cloud.iter().enumerate() {
        grid.entry(cell(p)).or_default().push(i as u32);
    }
    let r2 = f64::from(radius) * f64::from(radius);
    let mut out = Vec::with_capacity(at.len() * DESCRIPTOR_DIM);
    let mut nb: Vec<Vector3<f64>> = Vec::new();
    for &i in at {
        let p = cloud[i];
        let pc = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let c = cell(&p);
        nb.clear();
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if let Some(ids) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        for &j in ids {
                            let q = cloud[j as usize];
                            let qv =
                                Vector3::new(f64::from(q[0]), f64::from(q[1]), f64::from(q[2]));
                            if (qv - pc).norm_squared() <= r2 {
                                nb.push(qv);
                            }
                        }
                    }
                }
            }
        }
        let count = nb.len();
        let mut d = [0.0f32; DESCRIPTOR_DIM];
        d[6] = p[2] - ground_z;
        d[7] = (1.0 + count as f32).ln();
        if count >= 3 {
            let mean = nb.iter().sum::<Vector3<f64>>() / count as f64;
            let cov = nb
                .iter()
                .map(|q| (q - mean) * (q - mean).transpose())
                .sum::<Matrix3<f64>>()
                / count as f64;
            let eig = SymmetricEigen::new(cov);
            let mut order = [0usize, 1, 2];
            order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
            let l = order.map(|k| eig.eigenvalues[k].max(0.0));
            let mut n = eig.eigenvectors.column(order[0]).into_owned();
            if n.z < 0.0 {
                n = -n;
            }
            let sum = l[0] + l[1] + l[2];
            if sum > 0.0 && l[2] > 0.0 {
                d[0] = n.x as f32;
                d[1] = n.y as f32;
                d[2] = n.z as f32;
                d[3] = (l[0] / sum) as f32;
                d[4] = ((l[2] - l[1]) / l[2]) as f32;
                d[5] = ((l[1] - l[0]) / l[2]) as f32;
            }
        }
        out.extend_from_slice(&d);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_is_linear_and_a_sphere_has_radial_normals() {
        let line: Vec<[f32; 3]> = (0..50).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        let d = geometric_descriptor(&line, &[25], 0.05, 0.0).unwrap();
        assert!((d[4] - 1.0).abs() < 1e-6, "linearity {}", d[4]);
        // Points on a unit sphere: the normal at the top is +z.
        let mut sphere = Vec::new();
        for i in 0..60 {
            for j in 0..120 {
                let th = std::f32::consts::PI * (i as f32 + 0.5) / 60.0;
                let ph = 2.0 * std::f32::consts::PI * j as f32 / 120.0;
                sphere.push([th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()]);
            }
        }
        let d = geometric_descriptor(&sphere, &[5], 0.2, -1.0).unwrap();
        let p = sphere[5];
        let dot = d[0] * p[0] + d[1] * p[1] + d[2] * p[2];
        assert!(dot.abs() > 0.98, "normal {:?} at {p:?}", &d[..3]);
    }

    #[test]
    fn bundles_load_gather_and_pad() {
        use flowhoi_hoi_repr::npy::{NpyArray, write_npy};
        let dir = tempfile::tempdir().unwrap();
        let w = |name: &str, shape: Vec<usize>, v: Vec<f32>| {
            write_npy(dir.path().join(name), &NpyArray::new(shape, v).unwrap()).unwrap();
        };
        w(
            "features.npy",
            vec![3, 4],
            (0..12).map(|x| x as f32).collect(),
        );
        w("semantic.npy", vec![3, 2], vec![1.0; 6]);
        w(
            "coords.npy",
            vec![3, 3],
            vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
        );
        let f = PointFeatures::load_bundle(dir.path(), [1.0, 1.0, 1.0]).unwrap();
        assert_eq!(f.coords[2], [6.0, 7.0, 8.0]);
        let g = f.gather(&[2, 0]).unwrap();
        assert_eq!(&g.spatial[..4], &[8.0, 9.0, 10.0, 11.0]);
        let p = g.pad_or_truncate(4);
        assert_eq!(p.mask, vec![true, true, false, false]);
        assert_eq!(p.spatial.len(), 16);
        w("coords.npy", vec![2, 3], vec![0.0; 6]);
        assert!(matches!(
            PointFeatures::load_bundle(dir.path(), [0.0; 3]),
            Err(Error::ShapeMismatch { .. })
        ));
        assert!(matches!(
            PointFeatures::load_bundle(dir.path().join("missing"), [0.0; 3]),
            Err(Error::Io { .. })
        ));
    }
}
