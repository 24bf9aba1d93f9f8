//! The GRAB reader: `grab/sN/<obj>_<intent>.npz`, whose entries are 0-d numpy arrays — pickled
//! dicts of numpy arrays for `lhand`, `rhand`, `object`, `table`, `body` and `contact`, and
//! scalars or strings for `framerate`, `n_frames`, `n_comps`, `obj_name`, `motion_intent`,
//! `sbj_id` and `gender` — read in pure Rust.
//!
//! What is kept: the MANO parameters of both hands (`params.global_orient` `[T, 3]`,
//! `params.hand_pose` `[T, 24]` PCA, `params.transl` `[T, 3]`, `params.fullpose` `[T, 45]` when
//! present) and their subject template paths (`vtemp`), the object and table poses
//! (`params.transl`, `params.global_orient` axis-angle, GRAB's row-vector convention) and mesh
//! paths, and the per-vertex object contact labels. The body is checked to be a dict and not
//! decoded (the hands carry what FlowHOI needs).

use std::path::{Path, PathBuf};

use flowhoi_hoi_repr::Hand;
use flowhoi_mano::pickle::{Dense, Id, Obj, Pickle};
use flowhoi_scene_tokens::ply::{PlyMesh, read_ply_mesh};

use crate::error::{Error, Result};
use crate::npz::{NpzValue, read_npz};

/// Top-level entries of a GRAB sequence file.
pub const TOP_LEVEL_KEYS: [&str; 13] = [
    "lhand",
    "rhand",
    "object",
    "table",
    "body",
    "contact",
    "framerate",
    "n_frames",
    "n_comps",
    "obj_name",
    "motion_intent",
    "sbj_id",
    "gender",
];

/// One hand's MANO parameters over the sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct GrabHand {
    /// Wrist axis-angle per frame.
    pub global_orient: Vec<[f32; 3]>,
    /// PCA pose coefficients per frame (`n_comps`, 24 in GRAB).
    pub hand_pose: Vec<Vec<f32>>,
    /// Translation per frame.
    pub transl: Vec<[f32; 3]>,
    /// The 45-D axis-angle pose per frame, when stored.
    pub fullpose: Option<Vec<Vec<f32>>>,
    /// The subject's hand template (`vtemp`, a path relative to the GRAB root), when stored.
    pub vtemp: Option<String>,
}

/// A rigid body (object or table) over the sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct GrabRigid {
    /// Translation per frame.
    pub transl: Vec<[f32; 3]>,
    /// Axis-angle per frame; GRAB applies it as `v · R + t` (row vectors,
    /// `ObjectPose::from_grab_row_rotation`).
    pub global_orient: Vec<[f32; 3]>,
    /// The mesh path (`object_mesh` / `table_mesh`), when stored.
    pub mesh: Option<String>,
}

/// One GRAB sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct GrabSequence {
    /// The file it came from.
    pub path: PathBuf,
    /// Capture rate (120 Hz in GRAB).
    pub framerate: f64,
    /// Frames.
    pub n_frames: usize,
    /// Object name, e.g. `mug`.
    pub obj_name: String,
    /// Intent, e.g. `drink`.
    pub motion_intent: String,
    /// Subject, e.g. `s1`.
    pub sbj_id: String,
    /// `male` / `female`.
    pub gender: String,
    /// Left hand.
    pub lhand: GrabHand,
    /// Right hand.
    pub rhand: GrabHand,
    /// The object.
    pub object: GrabRigid,
    /// The table, when stored.
    pub table: Option<GrabRigid>,
    /// Per-frame, per-object-vertex contact labels (0 = none), when stored.
    pub object_contact: Option<Dense>,
}

struct Ctx<'a> {
    path: &'a Path,
}

impl Ctx<'_> {
    fn bad(&self, key: &str, reason: impl Into<String>) -> Error {
        Error::BadValue {
            path: self.path.to_path_buf(),
            key: key.to_string(),
            reason: reason.into(),
        }
    }

    fn missing(&self, key: &str) -> Error {
        Error::MissingKey {
            path: self.path.to_path_buf(),
            key: key.to_string(),
        }
    }

    /// The string-keyed dict at `id`.
    fn dict<'p>(&self, p: &'p Pickle, id: Id, key: &str) -> Result<Vec<(&'p str, Id)>> {
        p.str_dict(id)
            .ok_or_else(|| self.bad(key, format!("expected a dict, found {:?}", p.get(id))))
    }

    fn field(&self, d: &[(&str, Id)], name: &str, key: &str) -> Result<Id> {
        d.iter()
            .find(|(k, _)| *k == name)
            .map(|&(_, v)| v)
            .ok_or_else(|| self.missing(&format!("{key}.{name}")))
    }

    fn opt_str(p: &Pickle, d: &[(&str, Id)], name: &str) -> Option<String> {
        d.iter()
            .find(|(k, _)| *k == name)
            .and_then(|&(_, v)| p.str(v))
            .map(str::to_string)
    }

    /// A `[T, width]` array.
    fn rows(&self, p: &Pickle, id: Id, key: &str, t: usize, width: usize) -> Result<Vec<Vec<f32>>> {
        let a = p.dense(key, id).map_err(|e| self.bad(key, e.to_string()))?;
        if a.shape != [t, width] {
            return Err(self.bad(
                key,
                format!(
                    "shape {:?}, expected [{t}, {width}] (n_frames × {width})",
                    a.shape
                ),
            ));
        }
        if let Some(i) = a.data.iter().position(|v| !v.is_finite()) {
            return Err(self.bad(key, format!("non-finite value at frame {}", i / width)));
        }
        Ok(a.data
            .chunks_exact(width)
            .map(|r| r.iter().map(|&v| v as f32).collect())
            .collect())
    }

    fn rows3(&self, p: &Pickle, id: Id, key: &str, t: usize) -> Result<Vec<[f32; 3]>> {
        Ok(self
            .rows(p, id, key, t, 3)?
            .into_iter()
            .map(|r| [r[0], r[1], r[2]])
            .collect())
    }

    fn hand(&self, p: &Pickle, id: Id, key: &str, t: usize, comps: usize) -> Result<GrabHand> {
        let d = self.dict(p, id, key)?;
        let params_key = format!("{key}.params");
        let params = self.dict(p, self.field(&d, "params", key)?, &params_key)?;
        let get = |name: &str| self.field(&params, name, &params_key);
        let fullpose = match params.iter().find(|(k, _)| *k == "fullpose") {
            Some(&(_, v)) => Some(self.rows(p, v, &format!("{params_key}.fullpose"), t, 45)?),
            None => None,
        };
        Ok(GrabHand {
            global_orient: self.rows3(
                p,
                get("global_orient")?,
                &format!("{params_key}.global_orient"),
                t,
            )?,
            hand_pose: self.rows(
                p,
                get("hand_pose")?,
                &format!("{params_key}.hand_pose"),
                t,
                comps,
            )?,
            transl: self.rows3(p, get("transl")?, &format!("{params_key}.transl"), t)?,
            fullpose,
            vtemp: Self::opt_str(p, &d, "vtemp"),
        })
    }

    fn rigid(&self, p: &Pickle, id: Id, key: &str, t: usize, mesh_key: &str) -> Result<GrabRigid> {
        let d = self.dict(p, id, key)?;
        let params_key = format!("{key}.params");
        let params = self.dict(p, self.field(&d, "params", key)?, &params_key)?;
        let get = |name: &str| self.field(&params, name, &params_key);
        Ok(GrabRigid {
            transl: self.rows3(p, get("transl")?, &format!("{params_key}.transl"), t)?,
            global_orient: self.rows3(
                p,
                get("global_orient")?,
                &format!("{params_key}.global_orient"),
                t,
            )?,
            mesh: Self::opt_str(p, &d, mesh_key),
        })
    }
}

/// A scalar entry: a 0-d numeric array, or an object array holding a number.
fn scalar(v: &NpzValue) -> Option<f64> {
    match v {
        NpzValue::Array(a) if a.data.len() == 1 => Some(a.data[0]),
        NpzValue::Object(p, items) if items.len() == 1 => match p.get(items[0]) {
            Obj::Int(i) => Some(*i as f64),
            Obj::Float(f) => Some(*f),
            _ => p
                .dense("", items[0])
                .ok()
                .and_then(|d| d.data.first().copied()),
        },
        _ => None,
    }
}

/// A string entry: a 0-d unicode array, or an object array holding a string.
fn text(v: &NpzValue) -> Option<String> {
    match v {
        NpzValue::Text(s) if s.len() == 1 => Some(s[0].clone()),
        NpzValue::Object(p, items) if items.len() == 1 => p.str(items[0]).map(str::to_string),
        _ => None,
    }
}

fn mesh_at(root: &Path, rel: &str) -> Result<PlyMesh> {
    let path = root.join(rel);
    read_ply_mesh(&path).map_err(|e| crate::error::failed(path, "object mesh", e))
}

impl GrabSequence {
    /// The object mesh the sequence names (`object.object_mesh`, e.g.
    /// `tools/object_meshes/contact_meshes/mug.ply`), under the GRAB root `root` (the folder
    /// that holds `tools/`).
    ///
    /// # Errors
    /// [`Error::MissingKey`] if the sequence names no mesh; [`Error::Mesh`] naming the file if
    /// it is missing or not a valid PLY mesh.
    pub fn object_mesh(&self, root: impl AsRef<Path>) -> Result<PlyMesh> {
        let rel = self
            .object
            .mesh
            .as_deref()
            .ok_or_else(|| Error::MissingKey {
                path: self.path.clone(),
                key: "object.object_mesh".into(),
            })?;
        mesh_at(root.as_ref(), rel)
    }

    /// The subject's hand template (`vtemp`, e.g. `tools/subject_meshes/male/s1_rhand.ply`),
    /// the `v_template` of GRAB's MANO, under the GRAB root.
    ///
    /// # Errors
    /// As [`GrabSequence::object_mesh`].
    pub fn hand_template(&self, root: impl AsRef<Path>, hand: Hand) -> Result<Vec<[f32; 3]>> {
        let (h, key) = match hand {
            Hand::Left => (&self.lhand, "lhand.vtemp"),
            Hand::Right => (&self.rhand, "rhand.vtemp"),
        };
        let rel = h.vtemp.as_deref().ok_or_else(|| Error::MissingKey {
            path: self.path.clone(),
            key: key.into(),
        })?;
        Ok(mesh_at(root.as_ref(), rel)?.vertices)
    }

    /// Reads one GRAB sequence file.
    ///
    /// # Errors
    /// [`Error::Io`] / [`Error::Npz`] for an unreadable or corrupt file;
    /// [`Error::UnknownKeys`] for top-level entries outside [`TOP_LEVEL_KEYS`];
    /// [`Error::MissingKey`] naming the dotted key (e.g. `rhand.params.transl`);
    /// [`Error::BadValue`] naming the key for a wrong type, a shape that disagrees with
    /// `n_frames`, a non-finite value or a frame rate that is not positive.
    ///
    /// # Example
    /// ```no_run
    /// let s = flowhoi_data::grab::GrabSequence::read("grab/s1/mug_drink_1.npz")?;
    /// assert_eq!(s.rhand.hand_pose[0].len(), 24);
    /// # Ok::<(), flowhoi_data::Error>(())
    /// ```
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let entries = read_npz(path)?;
        let cx = Ctx { path };
        let unknown: Vec<String> = entries
            .iter()
            .map(|(k, _)| k.clone())
            .filter(|k| !TOP_LEVEL_KEYS.contains(&k.as_str()))
            .collect();
        if !unknown.is_empty() {
            return Err(Error::UnknownKeys {
                path: path.to_path_buf(),
                keys: unknown,
            });
        }
        let get = |k: &str| {
            entries
                .iter()
                .find(|(n, _)| n == k)
                .map(|(_, v)| v)
                .ok_or_else(|| cx.missing(k))
        };
        let num = |k: &str| -> Result<f64> {
            scalar(get(k)?).ok_or_else(|| cx.bad(k, "expected a number"))
        };
        let string = |k: &str| -> Result<String> {
            text(get(k)?).ok_or_else(|| cx.bad(k, "expected a string"))
        };
        let framerate = num("framerate")?;
        if !(framerate.is_finite() && framerate > 0.0) {
            return Err(cx.bad("framerate", format!("{framerate} is not a positive rate")));
        }
        let n_frames = num("n_frames")?;
        if !(n_frames >= 1.0 && n_frames.fract() == 0.0) {
            return Err(cx.bad("n_frames", format!("{n_frames} is not a frame count")));
        }
        let t = n_frames as usize;
        let comps = match entries.iter().find(|(n, _)| n == "n_comps") {
            Some((_, v)) => {
                scalar(v).ok_or_else(|| cx.bad("n_comps", "expected a number"))? as usize
            }
            None => 24,
        };
        let object_dict = |k: &str| -> Result<(&Pickle, Id)> {
            match get(k)? {
                NpzValue::Object(p, items) if items.len() == 1 => Ok((p, items[0])),
                _ => Err(cx.bad(k, "expected a 0-d object array holding a dict")),
            }
        };
        let (p, id) = object_dict("lhand")?;
        let lhand = cx.hand(p, id, "lhand", t, comps)?;
        let (p, id) = object_dict("rhand")?;
        let rhand = cx.hand(p, id, "rhand", t, comps)?;
        let (p, id) = object_dict("object")?;
        let object = cx.rigid(p, id, "object", t, "object_mesh")?;
        let table = match entries.iter().any(|(n, _)| n == "table") {
            true => {
                let (p, id) = object_dict("table")?;
                Some(cx.rigid(p, id, "table", t, "table_mesh")?)
            }
            false => None,
        };
        if entries.iter().any(|(n, _)| n == "body") {
            let (p, id) = object_dict("body")?;
            cx.dict(p, id, "body")?;
        }
        let object_contact = match entries.iter().any(|(n, _)| n == "contact") {
            true => {
                let (p, id) = object_dict("contact")?;
                let d = cx.dict(p, id, "contact")?;
                match d.iter().find(|(k, _)| *k == "object") {
                    Some(&(_, v)) => {
                        let a = p
                            .dense("contact.object", v)
                            .map_err(|e| cx.bad("contact.object", e.to_string()))?;
                        if a.shape.first() != Some(&t) {
                            return Err(cx.bad(
                                "contact.object",
                                format!("shape {:?} does not start with n_frames {t}", a.shape),
                            ));
                        }
                        Some(a)
                    }
                    None => None,
                }
            }
            false => None,
        };
        Ok(GrabSequence {
            path: path.to_path_buf(),
            framerate,
            n_frames: t,
            obj_name: string("obj_name")?,
            motion_intent: string("motion_intent")?,
            sbj_id: string("sbj_id")?,
            gender: string("gender")?,
            lhand,
            rhand,
            object,
            table,
            object_contact,
        })
    }
}
