//! Loaders for MANO model files: the official chumpy/scipy `.pkl` (read in pure Rust, no
//! Python) and `.npz` files with the same keys.

use std::path::Path;

use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::npy::{NpyArray, read_npz_array};

use crate::error::{Error, Result};
use crate::joints::SKELETON_JOINTS;
use crate::model::{HandModel, HandModelParts, MANO_VERTICES, NUM_BETAS, POSE_DIM, POSE_FEATURES};
use crate::pickle::Pickle;

/// Options for loading a model file.
///
/// # Example
/// ```
/// use flowhoi_mano::load::LoadOptions;
/// let opts = LoadOptions::default().fix_left_shapedirs(true);
/// assert!(opts.fix_left_shapedirs);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LoadOptions {
    /// Negate `shapedirs[:, 0, :]` (the x component of every shape direction) of a **left**
    /// model. The official `MANO_LEFT.pkl` has the right hand's x components there, so shape
    /// changes along x go the wrong way for the left hand (smplx issue #48); several HOI code
    /// bases negate them after loading. **Off by default, which is what smplx 0.1.28 does**
    /// (it loads the file as it is), so that data made with smplx decodes the same here.
    /// Ignored for right hands. The choice is part of [`crate::hands::HandModelsRecord`] (and of
    /// its digest), so datasets record it.
    pub fix_left_shapedirs: bool,
}

impl LoadOptions {
    /// Sets [`LoadOptions::fix_left_shapedirs`].
    ///
    /// # Example
    /// ```
    /// let o = flowhoi_mano::load::LoadOptions::default().fix_left_shapedirs(true);
    /// assert!(o.fix_left_shapedirs);
    /// ```
    pub fn fix_left_shapedirs(mut self, on: bool) -> Self {
        self.fix_left_shapedirs = on;
        self
    }
}

/// The keys a model file must have, with their shapes (`kintree_table` and `f` are integer).
const KEYS: [(&str, &[usize]); 9] = [
    ("v_template", &[MANO_VERTICES, 3]),
    ("shapedirs", &[MANO_VERTICES, 3, NUM_BETAS]),
    ("posedirs", &[MANO_VERTICES, 3, POSE_FEATURES]),
    ("J_regressor", &[SKELETON_JOINTS, MANO_VERTICES]),
    ("weights", &[MANO_VERTICES, SKELETON_JOINTS]),
    ("kintree_table", &[2, SKELETON_JOINTS]),
    ("f", &[0, 3]),
    ("hands_components", &[POSE_DIM, POSE_DIM]),
    ("hands_mean", &[POSE_DIM]),
];

fn check_shape(key: &str, expected: &[usize], got: &[usize]) -> Result<()> {
    let ok =
        expected.len() == got.len() && expected.iter().zip(got).all(|(&e, &g)| e == 0 || e == g);
    if !ok {
        return Err(Error::ShapeMismatch {
            what: key.to_string(),
            expected: format!("{expected:?} (0 = any)"),
            got: format!("{got:?}"),
        });
    }
    Ok(())
}

fn assemble(
    side: Hand,
    options: &LoadOptions,
    mut get: impl FnMut(&'static str, &[usize]) -> Result<Vec<f64>>,
) -> Result<HandModel> {
    let f32s = |v: Vec<f64>| -> Vec<f32> { v.into_iter().map(|x| x as f32).collect() };
    let [vt, sd, pd, jr, w, kt, f, hc, hm] = KEYS;
    let v_template = f32s(get(vt.0, vt.1)?);
    let mut shapedirs = f32s(get(sd.0, sd.1)?);
    let posedirs = f32s(get(pd.0, pd.1)?);
    let j_regressor = f32s(get(jr.0, jr.1)?);
    let weights = f32s(get(w.0, w.1)?);
    let kintree = get(kt.0, kt.1)?;
    let faces_flat = get(f.0, f.1)?;
    let hands_components = f32s(get(hc.0, hc.1)?);
    let hands_mean = f32s(get(hm.0, hm.1)?);
    if options.fix_left_shapedirs && side == Hand::Left {
        // shapedirs[:, 0, :] *= -1
        for v in 0..MANO_VERTICES {
            for b in 0..NUM_BETAS {
                shapedirs[v * 3 * NUM_BETAS + b] *= -1.0;
            }
        }
    }
    let parents = kintree[..SKELETON_JOINTS]
        .iter()
        .map(|&p| p as i64)
        .collect();
    let faces = faces_flat
        .chunks_exact(3)
        .enumerate()
        .map(|(i, c)| {
            let idx = |x: f64| -> Result<u32> {
                if x >= 0.0 && x.fract() == 0.0 && x < f64::from(u32::MAX) {
                    Ok(x as u32)
                } else {
                    Err(Error::InvalidValue {
                        what: "f".into(),
                        reason: format!("face {i} has index {x}"),
                    })
                }
            };
            Ok([idx(c[0])?, idx(c[1])?, idx(c[2])?])
        })
        .collect::<Result<Vec<_>>>()?;
    HandModel::new(HandModelParts {
        side,
        v_template,
        shapedirs,
        posedirs,
        j_regressor,
        weights,
        parents,
        faces,
        hands_components,
        hands_mean,
    })
}

impl HandModel {
    /// Loads an official MANO `.pkl` (`MANO_RIGHT.pkl`, `MANO_LEFT.pkl`, or any file in that
    /// structure) without Python: a Python 2 protocol-2 pickle (strings read as latin-1) of
    /// numpy arrays, a chumpy `reordering.Select` over a `Ch` for `shapedirs` (evaluated as
    /// chumpy does, see [`crate::pickle::Pickle::dense`]), a scipy CSC `J_regressor` and two
    /// strings. The side is not stored in the file, so it is given.
    ///
    /// # Errors
    /// [`Error::Io`] if unreadable; [`Error::UnsupportedOpcode`] / [`Error::Pickle`] with the
    /// byte offset for a pickle outside the supported subset or a malformed one;
    /// [`Error::MissingKey`], [`Error::ShapeMismatch`], [`Error::UnsupportedValue`] and
    /// [`Error::NonFinite`] naming the key.
    ///
    /// # Example
    /// ```no_run
    /// use flowhoi_mano::{model::HandModel, load::LoadOptions};
    /// let right = HandModel::from_pkl("models/MANO_RIGHT.pkl", flowhoi_hoi_repr::Hand::Right, &LoadOptions::default())?;
    /// # Ok::<(), flowhoi_mano::Error>(())
    /// ```
    pub fn from_pkl(
        path: impl AsRef<Path>,
        side: Hand,
        options: &LoadOptions,
    ) -> Result<HandModel> {
        let path = path.as_ref();
        let bytes = flowhoi_hoi_repr::npy::read_file(path).map_err(|e| Error::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        HandModel::from_pkl_bytes(path, &bytes, side, options)
    }

    /// [`HandModel::from_pkl`] on bytes already in memory; `path` only names errors.
    ///
    /// # Errors
    /// As [`HandModel::from_pkl`].
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{Error, HandModel, load::LoadOptions};
    /// use flowhoi_hoi_repr::Hand;
    /// // A pickle of an empty dict: a valid pickle, but no MANO keys.
    /// let e = HandModel::from_pkl_bytes("x.pkl".as_ref(), b"\x80\x02}q\x00.", Hand::Right, &LoadOptions::default());
    /// assert!(matches!(e, Err(Error::MissingKey { key: "v_template", .. })));
    /// ```
    pub fn from_pkl_bytes(
        path: &Path,
        bytes: &[u8],
        side: Hand,
        options: &LoadOptions,
    ) -> Result<HandModel> {
        let pickle = Pickle::parse(path, bytes)?;
        let dict = pickle
            .str_dict(pickle.root())
            .ok_or_else(|| Error::UnsupportedValue {
                path: path.to_path_buf(),
                key: "<root>".into(),
                reason: "the pickle is not a dict with string keys".into(),
            })?;
        assemble(side, options, |key, shape| {
            let id = dict
                .iter()
                .find(|(k, _)| *k == key)
                .map(|&(_, id)| id)
                .ok_or_else(|| Error::MissingKey {
                    path: path.to_path_buf(),
                    key,
                })?;
            let dense = pickle.sparse_or_dense(key, id)?;
            check_shape(key, shape, &dense.shape)?;
            Ok(dense.data)
        })
    }

    /// Loads a MANO model from an `.npz` with the official key names (what common converters
    /// write: dense `J_regressor`, integer `f` and `kintree_table`).
    ///
    /// # Errors
    /// [`Error::MissingKey`] for an absent key, [`Error::ShapeMismatch`] / [`Error::NonFinite`]
    /// naming it, [`Error::Npy`] for an unreadable archive.
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{embedded::embedded_hand, load::LoadOptions, model::HandModel};
    /// use flowhoi_hoi_repr::Hand;
    /// let dir = tempfile::tempdir()?;
    /// let path = dir.path().join("hand.npz");
    /// let hand = embedded_hand(Hand::Left);
    /// hand.write_npz(&path)?;
    /// assert_eq!(HandModel::from_npz(&path, Hand::Left, &LoadOptions::default())?, *hand);
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn from_npz(
        path: impl AsRef<Path>,
        side: Hand,
        options: &LoadOptions,
    ) -> Result<HandModel> {
        let path = path.as_ref();
        assemble(side, options, |key, shape| {
            let a: NpyArray<f64> = read_npz_array(path, key).map_err(|e| match e {
                flowhoi_hoi_repr::Error::MissingArray { .. } => Error::MissingKey {
                    path: path.to_path_buf(),
                    key,
                },
                other => Error::Npy(other),
            })?;
            check_shape(key, shape, a.shape())?;
            Ok(a.into_data())
        })
    }

    /// Writes the model as an `.npz` with the official key names (dense `J_regressor`), which
    /// [`HandModel::from_npz`] and numpy read back.
    ///
    /// # Errors
    /// [`Error::Npy`] if the file cannot be written.
    ///
    /// # Example
    /// ```
    /// let dir = tempfile::tempdir()?;
    /// let hand = flowhoi_mano::embedded::embedded_hand(flowhoi_hoi_repr::Hand::Right);
    /// hand.write_npz(dir.path().join("embedded_right.npz"))?;
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn write_npz(&self, path: impl AsRef<Path>) -> Result<()> {
        let parts = self.to_parts();
        let v = self.num_vertices();
        let f64s = |s: &[f32]| -> Vec<f64> { s.iter().map(|&x| f64::from(x)).collect() };
        let mut kintree: Vec<f64> = parts.parents.iter().map(|&p| p as f64).collect();
        kintree.extend((0..SKELETON_JOINTS).map(|j| j as f64));
        let faces: Vec<f64> = parts.faces.iter().flat_map(|f| f.map(f64::from)).collect();
        let arr = |shape: Vec<usize>, data: Vec<f64>| NpyArray::new(shape, data);
        let arrays = [
            ("v_template", arr(vec![v, 3], f64s(&parts.v_template))?),
            (
                "shapedirs",
                arr(vec![v, 3, NUM_BETAS], f64s(&parts.shapedirs))?,
            ),
            (
                "posedirs",
                arr(vec![v, 3, POSE_FEATURES], f64s(&parts.posedirs))?,
            ),
            (
                "J_regressor",
                arr(vec![SKELETON_JOINTS, v], f64s(&parts.j_regressor))?,
            ),
            (
                "weights",
                arr(vec![v, SKELETON_JOINTS], f64s(&parts.weights))?,
            ),
            ("kintree_table", arr(vec![2, SKELETON_JOINTS], kintree)?),
            ("f", arr(vec![parts.faces.len(), 3], faces)?),
            (
                "hands_components",
                arr(vec![POSE_DIM, POSE_DIM], f64s(&parts.hands_components))?,
            ),
            ("hands_mean", arr(vec![POSE_DIM], f64s(&parts.hands_mean))?),
        ];
        let refs: Vec<(&str, &NpyArray<f64>)> = arrays.iter().map(|(k, a)| (*k, a)).collect();
        flowhoi_hoi_repr::npy::write_npz(path, &refs)?;
        Ok(())
    }
}
