//! `HandModel`: the contents of a MANO model file (Romero et al. 2017), validated once.

use flowhoi_hoi_repr::Hand;

use crate::error::{Error, Result, check_finite};
use crate::joints::{SKELETON_JOINTS, WRIST_RING};

/// Vertices of the MANO topology.
pub const MANO_VERTICES: usize = 778;
/// Shape coefficients (`betas`).
pub const NUM_BETAS: usize = 10;
/// Articulated joints (all but the root), 3 axis-angle values each: the 45-D hand pose.
pub const POSE_DIM: usize = 45;
/// Pose blend-shape features: 15 joints × 9 entries of `R − I`.
pub const POSE_FEATURES: usize = 135;

/// The arrays of a MANO model, as the official files name them (row-major, metres).
///
/// This is the input of [`HandModel::new`]; loaders fill it from `.pkl` or `.npz` files.
///
/// # Example
/// ```
/// let parts = flowhoi_mano::embedded::embedded_hand(flowhoi_hoi_repr::Hand::Right).to_parts();
/// assert_eq!(parts.posedirs.len(), 778 * 3 * 135);
/// assert_eq!(parts.parents[0], -1);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct HandModelParts {
    /// Which hand.
    pub side: Hand,
    /// `v_template`, `V × 3`.
    pub v_template: Vec<f32>,
    /// `shapedirs`, `V × 3 × 10`.
    pub shapedirs: Vec<f32>,
    /// `posedirs`, `V × 3 × 135`.
    pub posedirs: Vec<f32>,
    /// `J_regressor`, dense `16 × V` (the files store it sparse).
    pub j_regressor: Vec<f32>,
    /// `weights`, `V × 16`.
    pub weights: Vec<f32>,
    /// `kintree_table[0]`: the parent of each joint, `-1` (or any value ≥ 2³¹) for the root.
    pub parents: Vec<i64>,
    /// `f`, the triangles.
    pub faces: Vec<[u32; 3]>,
    /// `hands_components`, `45 × 45`, one principal direction per row.
    pub hands_components: Vec<f32>,
    /// `hands_mean`, 45.
    pub hands_mean: Vec<f32>,
}

/// A MANO hand model.
///
/// Built from [`HandModelParts`] by [`HandModel::new`], which checks every shape, index and
/// value once; forward kinematics then relies on those checks. Use
/// [`crate::embedded::embedded_hand`] for the bundled license-free hand (not MANO; MANO-compatible
/// format), or the loaders in [`crate::load`] for the official files.
///
/// # Example
/// ```
/// use flowhoi_mano::{embedded::embedded_hand, model::MANO_VERTICES};
/// use flowhoi_hoi_repr::Hand;
/// let hand = embedded_hand(Hand::Right);
/// assert_eq!(hand.num_vertices(), MANO_VERTICES);
/// assert_eq!(hand.parents()[4], Some(0));
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct HandModel {
    pub(crate) side: Hand,
    pub(crate) v_template: Vec<f32>,
    /// `V·3 × 10`, as in the file.
    pub(crate) shapedirs: Vec<f32>,
    /// Transposed to `10 × V·3`.
    pub(crate) shapedirs_t: Vec<f32>,
    /// `V·3 × 135`, as in the file: one vertex's blend shapes contiguous (the Jacobian's
    /// per-vertex loop).
    pub(crate) posedirs: Vec<f32>,
    /// Transposed to `135 × V·3` so that blend shapes are contiguous per feature.
    pub(crate) posedirs_t: Vec<f32>,
    /// Sparse rows of the joint regressor: `(vertex, weight)`.
    pub(crate) j_regressor: Vec<Vec<(u32, f32)>>,
    pub(crate) weights: Vec<f32>,
    /// Non-zero skinning weights per vertex: `(joint, weight)`.
    pub(crate) weights_sparse: Vec<Vec<(u8, f32)>>,
    pub(crate) parents: [Option<usize>; SKELETON_JOINTS],
    pub(crate) faces: Vec<[u32; 3]>,
    pub(crate) cap_faces: Vec<[u32; 3]>,
    pub(crate) hands_components: Vec<f32>,
    pub(crate) hands_mean: Vec<f32>,
}

fn check_len(what: &str, v: &[f32], expected: usize, shape: &str) -> Result<()> {
    if v.len() != expected {
        return Err(Error::ShapeMismatch {
            what: what.to_string(),
            expected: format!("{shape} ({expected} values)"),
            got: format!("{} values", v.len()),
        });
    }
    check_finite(what, v)
}

impl HandModel {
    /// Validates `parts` and builds the model.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] naming the key whose size is wrong (V must be 778, the MANO
    /// topology, so that fingertip and wrist-ring indices are meaningful);
    /// [`Error::NonFinite`] naming the key with NaN or infinite values;
    /// [`Error::InvalidValue`] for a face index out of range or a kinematic tree whose parents do
    /// not precede their children.
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{Error, HandModel, embedded::embedded_hand};
    /// let mut parts = embedded_hand(flowhoi_hoi_repr::Hand::Right).to_parts();
    /// parts.hands_mean.pop();
    /// match HandModel::new(parts) {
    ///     Err(Error::ShapeMismatch { what, .. }) => assert_eq!(what, "hands_mean"),
    ///     other => panic!("{other:?}"),
    /// }
    /// ```
    pub fn new(parts: HandModelParts) -> Result<Self> {
        let v = MANO_VERTICES;
        let j = SKELETON_JOINTS;
        check_len("v_template", &parts.v_template, v * 3, "778 x 3")?;
        check_len(
            "shapedirs",
            &parts.shapedirs,
            v * 3 * NUM_BETAS,
            "778 x 3 x 10",
        )?;
        check_len(
            "posedirs",
            &parts.posedirs,
            v * 3 * POSE_FEATURES,
            "778 x 3 x 135",
        )?;
        check_len("J_regressor", &parts.j_regressor, j * v, "16 x 778")?;
        check_len("weights", &parts.weights, v * j, "778 x 16")?;
        check_len(
            "hands_components",
            &parts.hands_components,
            POSE_DIM * POSE_DIM,
            "45 x 45",
        )?;
        check_len("hands_mean", &parts.hands_mean, POSE_DIM, "45")?;
        if parts.parents.len() != j {
            return Err(Error::ShapeMismatch {
                what: "kintree_table".into(),
                expected: "2 x 16".into(),
                got: format!("{} joints", parts.parents.len()),
            });
        }
        let mut parents = [None; SKELETON_JOINTS];
        for (i, &p) in parts.parents.iter().enumerate() {
            let root = p < 0 || p >= i64::from(i32::MAX);
            if i == 0 && !root {
                return Err(Error::InvalidValue {
                    what: "kintree_table".into(),
                    reason: format!("joint 0 must be the root, has parent {p}"),
                });
            }
            if i > 0 {
                match usize::try_from(p) {
                    Ok(p) if p < i => parents[i] = Some(p),
                    _ => {
                        return Err(Error::InvalidValue {
                            what: "kintree_table".into(),
                            reason: format!(
                                "joint {i} has parent {p}; parents must precede children"
                            ),
                        });
                    }
                }
            }
        }
        if parts.faces.is_empty() {
            return Err(Error::InvalidValue {
                what: "f".into(),
                reason: "no faces".into(),
            });
        }
        if let Some((i, f)) = parts
            .faces
            .iter()
            .enumerate()
            .find(|(_, f)| f.iter().any(|&k| k as usize >= v))
        {
            return Err(Error::InvalidValue {
                what: "f".into(),
                reason: format!("face {i} {f:?} indexes past {v} vertices"),
            });
        }
        let mut posedirs_t = vec![0.0; POSE_FEATURES * v * 3];
        for (row, chunk) in parts.posedirs.chunks_exact(POSE_FEATURES).enumerate() {
            for (k, &val) in chunk.iter().enumerate() {
                posedirs_t[k * v * 3 + row] = val;
            }
        }
        let mut shapedirs_t = vec![0.0; NUM_BETAS * v * 3];
        for (row, chunk) in parts.shapedirs.chunks_exact(NUM_BETAS).enumerate() {
            for (b, &val) in chunk.iter().enumerate() {
                shapedirs_t[b * v * 3 + row] = val;
            }
        }
        let j_regressor = parts
            .j_regressor
            .chunks_exact(v)
            .map(|row| {
                row.iter()
                    .enumerate()
                    .filter(|(_, w)| **w != 0.0)
                    .map(|(i, &w)| (i as u32, w))
                    .collect()
            })
            .collect();
        let weights_sparse = parts
            .weights
            .chunks_exact(j)
            .map(|row| {
                row.iter()
                    .enumerate()
                    .filter(|(_, w)| **w != 0.0)
                    .map(|(i, &w)| (i as u8, w))
                    .collect()
            })
            .collect();
        let cap_faces = wrist_cap_faces(&parts.faces);
        Ok(HandModel {
            side: parts.side,
            v_template: parts.v_template,
            shapedirs: parts.shapedirs,
            shapedirs_t,
            posedirs: parts.posedirs,
            posedirs_t,
            j_regressor,
            weights: parts.weights,
            weights_sparse,
            parents,
            faces: parts.faces,
            cap_faces,
            hands_components: parts.hands_components,
            hands_mean: parts.hands_mean,
        })
    }

    /// Which hand.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::Hand;
    /// let hand = flowhoi_mano::embedded::embedded_hand(Hand::Left);
    /// assert_eq!(hand.side(), Hand::Left);
    /// assert_eq!((hand.v_template().len(), hand.weights().len()), (778 * 3, 778 * 16));
    /// assert_eq!((hand.hands_components().len(), hand.hands_mean().len()), (45 * 45, 45));
    /// assert_eq!(hand.wrist_cap_faces().len(), 16);
    /// ```
    pub fn side(&self) -> Hand {
        self.side
    }

    /// Number of vertices (778).
    pub fn num_vertices(&self) -> usize {
        self.v_template.len() / 3
    }

    /// The rest template, `V × 3`, metres.
    pub fn v_template(&self) -> &[f32] {
        &self.v_template
    }

    /// The skinning weights, `V × 16`.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }

    /// The parent of each joint (`None` for the root, joint 0).
    pub fn parents(&self) -> &[Option<usize>; SKELETON_JOINTS] {
        &self.parents
    }

    /// The triangles of the open (wrist-less) mesh.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    /// The 16 triangles that close the wrist opening with an extra vertex at index `V` (the
    /// barycentre of [`WRIST_RING`]), wound consistently with [`HandModel::faces`] (so the left
    /// hand's are reversed relative to the right's).
    pub fn wrist_cap_faces(&self) -> &[[u32; 3]] {
        &self.cap_faces
    }

    /// The PCA basis, `45 × 45`, one principal direction per row.
    pub fn hands_components(&self) -> &[f32] {
        &self.hands_components
    }

    /// The mean hand pose, 45.
    pub fn hands_mean(&self) -> &[f32] {
        &self.hands_mean
    }

    /// The arrays back in file layout (the inverse of [`HandModel::new`]).
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{HandModel, embedded::embedded_hand};
    /// let hand = embedded_hand(flowhoi_hoi_repr::Hand::Right);
    /// assert_eq!(HandModel::new(hand.to_parts())?, *hand);
    /// # Ok::<(), flowhoi_mano::Error>(())
    /// ```
    pub fn to_parts(&self) -> HandModelParts {
        HandModelParts {
            side: self.side,
            v_template: self.v_template.clone(),
            shapedirs: self.shapedirs.clone(),
            posedirs: self.posedirs.clone(),
            j_regressor: self.j_regressor_dense(),
            weights: self.weights.clone(),
            parents: self
                .parents
                .iter()
                .map(|p| p.map_or(-1, |p| p as i64))
                .collect(),
            faces: self.faces.clone(),
            hands_components: self.hands_components.clone(),
            hands_mean: self.hands_mean.clone(),
        }
    }

    /// The dense joint regressor, `16 × V`.
    ///
    /// # Example
    /// ```
    /// let hand = flowhoi_mano::embedded::embedded_hand(flowhoi_hoi_repr::Hand::Left);
    /// let jr = hand.j_regressor_dense();
    /// // Each joint is a weighted average of vertices.
    /// let row0: f32 = jr[..778].iter().sum();
    /// assert!((row0 - 1.0).abs() < 1e-5);
    /// ```
    pub fn j_regressor_dense(&self) -> Vec<f32> {
        let v = self.num_vertices();
        let mut out = vec![0.0; SKELETON_JOINTS * v];
        for (j, row) in self.j_regressor.iter().enumerate() {
            for &(i, w) in row {
                out[j * v + i as usize] = w;
            }
        }
        out
    }
}

/// Cap triangles over the wrist ring with apex `V`, each wound against the directed boundary
/// edge that the mesh already has.
fn wrist_cap_faces(faces: &[[u32; 3]]) -> Vec<[u32; 3]> {
    use std::collections::HashSet;
    let directed: HashSet<(u32, u32)> = faces
        .iter()
        .flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
        .collect();
    let apex = MANO_VERTICES as u32;
    (0..WRIST_RING.len())
        .map(|i| {
            let a = WRIST_RING[i] as u32;
            let b = WRIST_RING[(i + 1) % WRIST_RING.len()] as u32;
            if directed.contains(&(a, b)) {
                [b, a, apex]
            } else {
                [a, b, apex]
            }
        })
        .collect()
}
