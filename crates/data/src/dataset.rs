//! The on-disk HOI dataset: sharded, numpy-compatible `.npz` files with a JSON manifest, the
//! per-object BPS, dataset statistics and splits. GRAB preprocessing and the procedural
//! synthesiser both write it, so nothing downstream can tell the source.
//!
//! ```text
//! <dir>/manifest.json            format, layout, frames, sequences, splits, statistics, objects
//! <dir>/shards/shard_00000.npz   motion [n, N, F] float32 (F: the layout's width, 117), anchor [n, 3] float32
//! <dir>/bps/<object>.npy         [1024, 3] float32 BPS deltas of each object mesh
//! <dir>/meshes/<object>.ply      the object meshes (binary PLY)
//! <dir>/scenes/<scene>.ply       scenes as 3DGS-style PLY (when there are any)
//! <dir>/Mean_<name>_full.npy     117 float64 (Std_…: the standard deviations)
//! <dir>/Mean_<name>_grasp.npy    108 float64, over the grasp frames only
//! ```
//!
//! In Python: `np.load("shards/shard_00000.npz")["motion"]`, `json.load(open("manifest.json"))`.
//!
//! **Statistics.** Means are per dimension over all real frames of the training split. The
//! standard deviations are, by default, shared per group as in DiffH2O's files (wrist
//! positions, PCA, orientations, distances, object translation, object rotation): the pooled
//! `sqrt(mean_d var_d)` over the group's dimensions ([`StdMode::Grouped`]); [`StdMode::PerDim`]
//! keeps one per dimension. A standard deviation below `1e-6` is stored as `1e-6`.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use flowhoi_hoi_repr::bps::BpsBasis;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::npy::{
    NpyArray, atomic_write, read_npy, read_npz_array, write_npy, write_npz,
};
use flowhoi_hoi_repr::staging::{self, Staged};
use flowhoi_hoi_repr::{Field, FrameLayout, HoiSequence};
use flowhoi_mano::hands::{HandModels, HandModelsRecord};
use flowhoi_scene_tokens::ply::{GaussianSplats, write_splats_ply};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The manifest's `format` value.
pub const FORMAT: &str = "flowhoi-hoi-dataset";
/// The manifest's `version`.
pub const VERSION: u32 = 1;

/// DiffH2O's objects-unseen test objects (its GRAB split).
pub const DIFFH2O_TEST_OBJECTS: [&str; 8] = [
    "mug",
    "apple",
    "alarmclock",
    "elephant",
    "train",
    "cylindermedium",
    "toruslarge",
    "pyramidsmall",
];
/// GRAB's official test objects (GRAB's `grab_preprocessing` object split).
pub const GRAB_TEST_OBJECTS: [&str; 6] = [
    "mug",
    "wineglass",
    "camera",
    "binoculars",
    "fryingpan",
    "toothpaste",
];
/// GRAB's official validation objects.
pub const GRAB_VAL_OBJECTS: [&str; 4] = ["apple", "toothbrush", "elephant", "hand"];
/// The subjects held out by the subjects-unseen split (GRAB has `s1`–`s10`).
pub const UNSEEN_SUBJECTS: [&str; 2] = ["s9", "s10"];

/// Which part of a split a sequence belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
pub enum Part {
    /// Training.
    Train,
    /// Validation.
    Val,
    /// Test.
    Test,
}

/// A rule assigning sequences to parts.
///
/// # Example
/// ```
/// use flowhoi_data::dataset::{Part, SplitRule, SequenceMeta};
/// let mut m = SequenceMeta::new("s1/mug_drink_1", "mug", "drink", "s1");
/// assert_eq!(SplitRule::ObjectsUnseen.part(&m), Part::Test);
/// m.object = "cup".into();
/// assert_eq!(SplitRule::ObjectsUnseen.part(&m), Part::Train);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub enum SplitRule {
    /// DiffH2O's objects-unseen split ([`DIFFH2O_TEST_OBJECTS`] are test).
    ObjectsUnseen,
    /// GRAB's official object split ([`GRAB_TEST_OBJECTS`], [`GRAB_VAL_OBJECTS`]).
    GrabOfficial,
    /// Subjects-unseen: these subjects are test ([`UNSEEN_SUBJECTS`] by default).
    SubjectsUnseen(Vec<String>),
    /// These objects are test, the rest train (for synthetic data).
    Objects(Vec<String>),
    /// A deterministic pseudo-random split: `percent` of sequences (by a hash of their id) test.
    Hashed {
        /// Percentage in the test part.
        percent: u32,
    },
}

impl SplitRule {
    /// The part `meta` falls in.
    pub fn part(&self, meta: &SequenceMeta) -> Part {
        let is = |list: &[&str]| list.contains(&meta.object.as_str());
        match self {
            SplitRule::ObjectsUnseen if is(&DIFFH2O_TEST_OBJECTS) => Part::Test,
            SplitRule::GrabOfficial if is(&GRAB_TEST_OBJECTS) => Part::Test,
            SplitRule::GrabOfficial if is(&GRAB_VAL_OBJECTS) => Part::Val,
            SplitRule::SubjectsUnseen(s) if s.contains(&meta.subject) => Part::Test,
            SplitRule::Objects(o) if o.contains(&meta.object) => Part::Test,
            SplitRule::Hashed { percent }
                if fnv1a(meta.id.as_bytes()) % 100 < u64::from(*percent) =>
            {
                Part::Test
            }
            _ => Part::Train,
        }
    }
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf29ce484222325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x100000001b3)
    })
}

/// What the manifest records of one sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceMeta {
    /// Unique id, e.g. `s1/mug_drink_1` or `synth/00042`.
    pub id: String,
    /// Object name (a key of the manifest's `objects`).
    pub object: String,
    /// Motion intent / action, e.g. `drink`.
    pub intent: String,
    /// The instruction.
    pub text: String,
    /// Subject (GRAB) or generator (synthetic).
    pub subject: String,
    /// Where it came from (the GRAB file, or `synthetic`).
    pub source: String,
    /// Real frames (the rest repeat the last one).
    pub length: usize,
    /// Index of the window's first frame in the source sequence (negative when padded).
    pub start: i64,
    /// The transition frame in the source sequence.
    pub transition: usize,
    /// The anchor subtracted from the wrists.
    pub anchor: [f32; 3],
    /// Whether the joint distances are signed.
    pub signed: bool,
    /// Whether the sequence is a mirror image of another.
    pub mirrored: bool,
    /// The scene (a key of the manifest's `scenes`), if any.
    #[serde(default)]
    pub scene: Option<String>,
    /// Shard file index.
    pub shard: usize,
    /// Row in the shard.
    pub row: usize,
}

impl SequenceMeta {
    /// A record with the given names; text `"<intent> the <object>"`, everything else default.
    pub fn new(id: &str, object: &str, intent: &str, subject: &str) -> Self {
        SequenceMeta {
            id: id.into(),
            object: object.into(),
            intent: intent.into(),
            text: default_text(intent, object),
            subject: subject.into(),
            source: String::new(),
            length: 0,
            start: 0,
            transition: 0,
            anchor: [0.0; 3],
            signed: true,
            mirrored: false,
            scene: None,
            shard: 0,
            row: 0,
        }
    }
}

/// `"<intent> the <object>"` with underscores as spaces (GRAB's intents are `drink`, `pass`,
/// `lift`, `inspect`, `use`, …); DiffH2O's own descriptions can replace it.
///
/// # Example
/// ```
/// assert_eq!(flowhoi_data::dataset::default_text("offhand_pass", "mug"), "offhand pass the mug");
/// ```
pub fn default_text(intent: &str, object: &str) -> String {
    format!(
        "{} the {}",
        intent.replace('_', " "),
        object.replace('_', " ")
    )
}

/// How standard deviations are pooled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StdMode {
    /// One value per feature group (DiffH2O's files).
    #[default]
    Grouped,
    /// One value per dimension.
    PerDim,
}

/// The manifest's record of an object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectEntry {
    /// The BPS file, relative to the dataset directory.
    pub bps: String,
    /// The mesh file, relative to the dataset directory.
    pub mesh: String,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`FORMAT`].
    pub format: String,
    /// [`VERSION`].
    pub version: u32,
    /// Frame layout name ([`FrameLayout::name`]: `grab117`, `hot3d117`).
    pub layout: String,
    /// Frames per window.
    pub frames: usize,
    /// Grasp frames.
    pub grasp_frames: usize,
    /// Frame rate, Hz.
    pub fps: f64,
    /// Statistics name (`Mean_<name>_full.npy`).
    pub stats_name: String,
    /// How the standard deviations were pooled.
    pub std_mode: StdMode,
    /// Which split the statistics are computed on.
    pub stats_split: String,
    /// Shard files, relative paths, and their row counts.
    pub shards: Vec<(String, usize)>,
    /// All sequences.
    pub sequences: Vec<SequenceMeta>,
    /// Split name → part of each sequence, in sequence order.
    pub splits: BTreeMap<String, Vec<Part>>,
    /// Object name → files.
    pub objects: BTreeMap<String, ObjectEntry>,
    /// Scene name → 3DGS-style PLY file (relative).
    #[serde(default)]
    pub scenes: BTreeMap<String, String>,
    /// Files that failed to convert, with the error.
    pub failures: Vec<(String, String)>,
    /// The hand models the sequences were made with (their PCA coefficients are in those
    /// models' bases). `None` only in manifests written before flowhoi recorded it.
    #[serde(default)]
    pub hands: Option<HandModelsRecord>,
}

/// The file a [`DatasetWriter`] keeps in its directory until [`DatasetWriter::finish`]: it
/// holds the writer's process id, so that a directory left by a killed writer is named as
/// such.
pub const UNFINISHED_MARKER: &str = ".flowhoi-unfinished";

/// Builds a dataset directory; nothing is visible there until [`DatasetWriter::finish`]
/// writes the manifest (each file is written to a temporary and renamed). The directory must
/// be new or empty, so everything in it is the writer's: a writer dropped before `finish`
/// (an error on the way) removes what it wrote, and the directory if it made it.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    name: String,
    shard_size: usize,
    frames: usize,
    grasp_frames: usize,
    fps: f64,
    pending: Vec<(SequenceMeta, HoiSequence)>,
    metas: Vec<SequenceMeta>,
    shards: Vec<(String, usize)>,
    objects: BTreeMap<String, ObjectEntry>,
    scenes: BTreeMap<String, String>,
    failures: Vec<(String, String)>,
    hands: HandModelsRecord,
    layout: &'static FrameLayout,
    /// What a signal handler, or dropping it unfinished, removes: `Dir` if this writer made
    /// `dir`, `Contents` if `dir` was empty before.
    staged: Staged,
    finished: bool,
    /// Per-sequence sums for the statistics, kept so that a split can be chosen at the end.
    sums: Vec<Moments>,
}

#[derive(Debug, Clone)]
struct Moments {
    full: Vec<(f64, f64)>,
    full_n: usize,
    grasp: Vec<(f64, f64)>,
    grasp_n: usize,
}

impl DatasetWriter {
    /// A writer into `dir` (created), statistics named `name` (e.g. `grab`, `synth`),
    /// `shard_size` sequences per shard, windows of `frames` with `grasp_frames`, at `fps`,
    /// made with the hand models `hands` (recorded in the manifest).
    ///
    /// # Errors
    /// [`Error::Io`] if the directories cannot be created; [`Error::Dataset`] for a zero
    /// shard size or frame count, or a `dir` that is a file or holds anything already (a
    /// dataset is never written over another).
    pub fn create(
        dir: impl AsRef<Path>,
        name: &str,
        shard_size: usize,
        frames: usize,
        grasp_frames: usize,
        fps: f64,
        hands: &HandModelsRecord,
    ) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        if shard_size == 0 || frames == 0 || grasp_frames == 0 || grasp_frames > frames {
            return Err(Error::Dataset {
                path: dir,
                reason: format!(
                    "shard size {shard_size}, {frames} frames with {grasp_frames} grasp frames"
                ),
            });
        }
        let made_dir = match std::fs::read_dir(&dir) {
            Ok(mut entries) => {
                if entries.next().is_some() {
                    let marker = dir.join(UNFINISHED_MARKER);
                    let reason = if marker.exists() && !dir.join("manifest.json").exists() {
                        let pid = std::fs::read_to_string(&marker).unwrap_or_default();
                        format!(
                            "holds an unfinished dataset (no manifest.json) left by a writer \
                             that was killed (process {}): remove the directory and run again",
                            pid.trim()
                        )
                    } else {
                        "exists and is not empty: a dataset is written into a new or empty \
                         directory, never over another"
                            .into()
                    };
                    return Err(Error::Dataset { path: dir, reason });
                }
                false
            }
            Err(_) if dir.exists() => {
                return Err(Error::Dataset {
                    path: dir,
                    reason: "exists and is not a directory".into(),
                });
            }
            Err(_) => true,
        };
        // Staged from here: a signal handler removes what this writer made (the directory if
        // it made it, else what it put into it). A kill leaves the marker, so that the next
        // writer says what the directory holds.
        let staged = if made_dir {
            Staged::Dir(dir.clone())
        } else {
            Staged::Contents(dir.clone())
        };
        staging::stage(staged.clone()).map_err(|e| Error::Io {
            path: dir.clone(),
            source: e,
        })?;
        let made = (|| {
            std::fs::create_dir_all(&dir).map_err(|e| Error::Io {
                path: dir.clone(),
                source: e,
            })?;
            let marker = dir.join(UNFINISHED_MARKER);
            std::fs::write(&marker, std::process::id().to_string()).map_err(|e| Error::Io {
                path: marker,
                source: e,
            })?;
            for sub in ["shards", "bps", "meshes", "scenes"] {
                let d = dir.join(sub);
                std::fs::create_dir_all(&d).map_err(|e| Error::Io { path: d, source: e })?;
            }
            Ok(())
        })();
        if let Err(e) = made {
            staging::unstage(&staged);
            if made_dir {
                let _ = std::fs::remove_dir_all(&dir);
            } else {
                let _ = std::fs::remove_file(dir.join(UNFINISHED_MARKER));
            }
            return Err(e);
        }
        Ok(DatasetWriter {
            dir,
            name: name.into(),
            shard_size,
            frames,
            grasp_frames,
            fps,
            pending: Vec::new(),
            metas: Vec::new(),
            shards: Vec::new(),
            objects: BTreeMap::new(),
            scenes: BTreeMap::new(),
            failures: Vec::new(),
            hands: hands.clone(),
            layout: &FrameLayout::GRAB_117,
            staged,
            finished: false,
            sums: Vec::new(),
        })
    }

    /// The frame layout of the windows (default [`FrameLayout::GRAB_117`]; e.g.
    /// [`FrameLayout::HOT3D_117`]). The grasp statistics cover its hand part
    /// ([`FrameLayout::grasp_part`]).
    ///
    /// # Errors
    /// [`Error::Dataset`] for a layout without the object pose.
    pub fn with_layout(mut self, layout: &'static FrameLayout) -> Result<Self> {
        if !layout.has_object() {
            return Err(self.bad(format!(
                "layout {} has no object pose; datasets hold whole frames",
                layout.name()
            )));
        }
        self.layout = layout;
        Ok(self)
    }

    /// Whether an object has been added.
    pub fn has_object(&self, name: &str) -> bool {
        self.objects.contains_key(name)
    }

    /// Adds an object: its BPS (FlowHOI's basis) and mesh.
    ///
    /// # Errors
    /// [`Error::Dataset`] for a name that is not a plain file name; [`Error::Io`] on write.
    pub fn add_object(&mut self, name: &str, mesh: &ObjectMesh) -> Result<()> {
        if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
            return Err(self.bad(format!("object name {name:?} is not a plain file name")));
        }
        let bps = BpsBasis::flowhoi().encode_mesh(mesh);
        let rel_bps = format!("bps/{name}.npy");
        let arr = NpyArray::new(vec![bps.deltas.len(), 3], bps.deltas_flat())
            .map_err(|e| self.bad(e.to_string()))?;
        write_npy(self.dir.join(&rel_bps), &arr).map_err(|e| self.bad(e.to_string()))?;
        let rel_mesh = format!("meshes/{name}.ply");
        write_ply_mesh(&self.dir.join(&rel_mesh), mesh)?;
        self.objects.insert(
            name.into(),
            ObjectEntry {
                bps: rel_bps,
                mesh: rel_mesh,
            },
        );
        Ok(())
    }

    /// Adds a scene as a 3DGS-style PLY (`scenes/<name>.ply`).
    ///
    /// # Errors
    /// [`Error::Dataset`] for a name that is not a plain file name or a failed write.
    pub fn add_scene(&mut self, name: &str, splats: &GaussianSplats) -> Result<()> {
        if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
            return Err(self.bad(format!("scene name {name:?} is not a plain file name")));
        }
        let rel = format!("scenes/{name}.ply");
        write_splats_ply(self.dir.join(&rel), splats).map_err(|e| self.bad(e.to_string()))?;
        self.scenes.insert(name.into(), rel);
        Ok(())
    }

    /// Records a file that failed, for the manifest.
    pub fn add_failure(&mut self, path: &Path, error: &Error) {
        self.failures
            .push((path.display().to_string(), error.to_string()));
    }

    /// Adds one window. Its object must have been added.
    ///
    /// # Errors
    /// [`Error::Dataset`] for a sequence of the wrong layout or length, an unknown object, a
    /// length out of range or a duplicate id; [`Error::Io`] when a full shard is written.
    pub fn push(&mut self, mut meta: SequenceMeta, sequence: HoiSequence) -> Result<()> {
        if sequence.layout() != self.layout || sequence.frames() != self.frames {
            return Err(self.bad(format!(
                "{}: a {} sequence of {} frames, expected {} × {}",
                meta.id,
                sequence.layout().name(),
                sequence.frames(),
                self.layout.name(),
                self.frames
            )));
        }
        if let Some(sc) = &meta.scene
            && !self.scenes.contains_key(sc)
        {
            return Err(self.bad(format!("{}: scene {sc:?} was not added", meta.id)));
        }
        if !self.objects.contains_key(&meta.object) {
            return Err(self.bad(format!(
                "{}: object {:?} was not added",
                meta.id, meta.object
            )));
        }
        if meta.length == 0 || meta.length > self.frames {
            return Err(self.bad(format!(
                "{}: length {} of {}",
                meta.id, meta.length, self.frames
            )));
        }
        if let Some(i) = sequence.as_slice().iter().position(|v| !v.is_finite()) {
            return Err(self.bad(format!("{}: non-finite value at {i}", meta.id)));
        }
        meta.shard = self.shards.len();
        meta.row = self.pending.len();
        self.sums.push(self.moments(&sequence, meta.length));
        self.metas.push(meta.clone());
        self.pending.push((meta, sequence));
        if self.pending.len() == self.shard_size {
            self.flush()?;
        }
        Ok(())
    }

    fn moments(&self, seq: &HoiSequence, length: usize) -> Moments {
        let dim = seq.dim();
        let sum = |frames: std::ops::Range<usize>, width: usize| {
            let mut m = vec![(0.0f64, 0.0f64); width];
            for t in frames {
                let row = &seq.as_slice()[t * dim..t * dim + width];
                for (acc, &v) in m.iter_mut().zip(row) {
                    acc.0 += f64::from(v);
                    acc.1 += f64::from(v) * f64::from(v);
                }
            }
            m
        };
        let g = self.grasp_frames.min(length);
        Moments {
            full: sum(0..length, dim),
            full_n: length,
            grasp: sum(0..g, self.layout.grasp_part().dim()),
            grasp_n: g,
        }
    }

    fn bad(&self, reason: String) -> Error {
        Error::Dataset {
            path: self.dir.clone(),
            reason,
        }
    }

    fn flush(&mut self) -> Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let n = self.pending.len();
        let rel = format!("shards/shard_{:05}.npz", self.shards.len());
        let dim = self.layout.dim();
        let mut motion = Vec::with_capacity(n * self.frames * dim);
        let mut anchor = Vec::with_capacity(n * 3);
        for (m, s) in &self.pending {
            motion.extend_from_slice(s.as_slice());
            anchor.extend_from_slice(&m.anchor);
        }
        let motion = NpyArray::new(vec![n, self.frames, dim], motion)
            .map_err(|e| self.bad(e.to_string()))?;
        let anchor = NpyArray::new(vec![n, 3], anchor).map_err(|e| self.bad(e.to_string()))?;
        write_npz(
            self.dir.join(&rel),
            &[("motion", &motion), ("anchor", &anchor)],
        )
        .map_err(|e| self.bad(e.to_string()))?;
        self.shards.push((rel, n));
        self.pending.clear();
        Ok(())
    }

    /// Writes the last shard, the statistics over the `stats_split` training part (all
    /// sequences if `None`), and the manifest with every split of `splits`.
    ///
    /// # Errors
    /// [`Error::Dataset`] if no sequence is in the statistics' training part; [`Error::Io`].
    pub fn finish(
        mut self,
        splits: &[(&str, SplitRule)],
        stats_split: Option<&str>,
        std_mode: StdMode,
    ) -> Result<Manifest> {
        self.flush()?;
        let mut split_parts = BTreeMap::new();
        for (name, rule) in splits {
            split_parts.insert(
                (*name).to_string(),
                self.metas.iter().map(|m| rule.part(m)).collect::<Vec<_>>(),
            );
        }
        let in_stats: Vec<bool> = match stats_split {
            Some(s) => split_parts
                .get(s)
                .ok_or_else(|| self.bad(format!("statistics split {s:?} is not among the splits")))?
                .iter()
                .map(|&p| p == Part::Train)
                .collect(),
            None => vec![true; self.metas.len()],
        };
        let picked: Vec<&Moments> = self
            .sums
            .iter()
            .zip(&in_stats)
            .filter_map(|(m, &keep)| keep.then_some(m))
            .collect();
        if picked.is_empty() {
            return Err(self.bad("no training sequences for the statistics".into()));
        }
        for (suffix, layout, grasp) in [
            ("full", self.layout, false),
            ("grasp", self.layout.grasp_part(), true),
        ] {
            let (mean, std) = statistics(&picked, layout, grasp, std_mode);
            for (kind, v) in [("Mean", mean), ("Std", std)] {
                let arr = NpyArray::new(vec![v.len()], v).map_err(|e| self.bad(e.to_string()))?;
                write_npy(
                    self.dir.join(format!("{kind}_{}_{suffix}.npy", self.name)),
                    &arr,
                )
                .map_err(|e| self.bad(e.to_string()))?;
            }
        }
        let manifest = Manifest {
            format: FORMAT.into(),
            version: VERSION,
            layout: self.layout.name().into(),
            frames: self.frames,
            grasp_frames: self.grasp_frames,
            fps: self.fps,
            stats_name: self.name.clone(),
            std_mode,
            stats_split: stats_split.unwrap_or("all").into(),
            shards: self.shards.clone(),
            sequences: self.metas.clone(),
            splits: split_parts,
            objects: self.objects.clone(),
            scenes: self.scenes.clone(),
            failures: self.failures.clone(),
            hands: Some(self.hands.clone()),
        };
        let json = serde_json::to_vec_pretty(&manifest).map_err(|e| self.bad(e.to_string()))?;
        let path = self.dir.join("manifest.json");
        atomic_write(&path, |f| f.write_all(&json)).map_err(|e| self.bad(e.to_string()))?;
        self.finished = true;
        staging::unstage(&self.staged);
        // The manifest makes it a dataset; a marker that would not go is harmless after it.
        let _ = std::fs::remove_file(self.dir.join(UNFINISHED_MARKER));
        Ok(manifest)
    }
}

/// The feature groups whose standard deviation DiffH2O shares.
fn groups(layout: &FrameLayout) -> Vec<Vec<usize>> {
    use flowhoi_hoi_repr::Hand::{Left, Right};
    let g = |fields: &[Field]| -> Vec<usize> {
        fields
            .iter()
            .filter_map(|&f| layout.range(f))
            .flatten()
            .collect()
    };
    let mut out = vec![
        g(&[Field::WristPosition(Left), Field::WristPosition(Right)]),
        g(&[Field::PosePca(Left), Field::PosePca(Right)]),
        g(&[Field::Orientation(Left), Field::Orientation(Right)]),
        g(&[Field::JointDistances(Left), Field::JointDistances(Right)]),
        g(&[Field::ObjectTranslation]),
        g(&[Field::ObjectRotation]),
    ];
    out.retain(|v| !v.is_empty());
    out
}

fn statistics(
    picked: &[&Moments],
    layout: &FrameLayout,
    grasp: bool,
    mode: StdMode,
) -> (Vec<f64>, Vec<f64>) {
    let dim = layout.dim();
    let mut s = vec![(0.0f64, 0.0f64); dim];
    let mut n = 0usize;
    for m in picked {
        let (src, k) = if grasp {
            (&m.grasp, m.grasp_n)
        } else {
            (&m.full, m.full_n)
        };
        for (a, b) in s.iter_mut().zip(src.iter()) {
            a.0 += b.0;
            a.1 += b.1;
        }
        n += k;
    }
    let n = n.max(1) as f64;
    let mean: Vec<f64> = s.iter().map(|&(a, _)| a / n).collect();
    let var: Vec<f64> = s
        .iter()
        .zip(&mean)
        .map(|(&(_, b), &m)| (b / n - m * m).max(0.0))
        .collect();
    let mut std: Vec<f64> = var.iter().map(|v| v.sqrt()).collect();
    if mode == StdMode::Grouped {
        for g in groups(layout) {
            let pooled = (g.iter().map(|&i| var[i]).sum::<f64>() / g.len() as f64).sqrt();
            for i in g {
                std[i] = pooled;
            }
        }
    }
    for v in &mut std {
        *v = v.max(1e-6);
    }
    (mean, std)
}

impl Drop for DatasetWriter {
    /// An unfinished writer removes what it wrote (the directory was new or empty, so all of
    /// it), and the directory if it made it: a failed conversion leaves no dataset without a
    /// manifest behind.
    fn drop(&mut self) {
        if self.finished {
            return;
        }
        staging::unstage(&self.staged);
        // What a signal handler would remove: the directory if this writer made it
        // (`Staged::Dir`), else what it put into it (`Staged::Contents`).
        self.staged.remove();
    }
}

/// Writes a binary little-endian PLY with `vertex` (float x, y, z) and `face` (uchar count,
/// int indices), atomically.
///
/// # Errors
/// [`Error::Io`] naming `path`.
pub fn write_ply_mesh(path: &Path, mesh: &ObjectMesh) -> Result<()> {
    let v = mesh.vertices();
    let f = mesh.faces();
    let mut bytes = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by flowhoi-data\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        v.len(),
        f.len()
    )
    .into_bytes();
    for p in v {
        for c in p.iter() {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
    }
    for t in f {
        bytes.push(3);
        for &i in t {
            bytes.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    atomic_write(path, |w| w.write_all(&bytes)).map_err(|e| Error::Dataset {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// A dataset directory opened for reading.
#[derive(Debug, Clone)]
pub struct Dataset {
    dir: PathBuf,
    /// The manifest.
    pub manifest: Manifest,
}

/// One sequence read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Its record.
    pub meta: SequenceMeta,
    /// The window.
    pub sequence: HoiSequence,
}

impl Sample {
    /// The sequence's real frames (`meta.length`; the window repeats the last one after
    /// them) in world coordinates: the canonicalisation's anchor added back to the wrists.
    ///
    /// # Errors
    /// The sequence's error when `meta.length` is past the window.
    pub fn world_sequence(&self) -> std::result::Result<HoiSequence, flowhoi_hoi_repr::Error> {
        let real = self.sequence.slice_frames(0..self.meta.length)?;
        Ok(flowhoi_hoi_repr::canonical::uncanonicalize(
            &real,
            &self.meta.anchor.into(),
        ))
    }
}

impl Dataset {
    /// Opens `dir/manifest.json` and checks it.
    ///
    /// # Errors
    /// [`Error::Io`] if it cannot be read; [`Error::Dataset`] for malformed JSON, another
    /// format or version, or splits and shards that disagree with the sequences.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        let path = dir.join("manifest.json");
        let bytes = flowhoi_hoi_repr::npy::read_file(&path).map_err(|e| Error::Io {
            path: path.clone(),
            source: e,
        })?;
        let bad = |reason: String| Error::Dataset {
            path: path.clone(),
            reason,
        };
        let manifest: Manifest =
            serde_json::from_slice(&bytes).map_err(|e| bad(format!("malformed manifest: {e}")))?;
        if manifest.format != FORMAT || manifest.version != VERSION {
            return Err(bad(format!(
                "format {:?} version {}, expected {FORMAT:?} version {VERSION}",
                manifest.format, manifest.version
            )));
        }
        FrameLayout::by_name(&manifest.layout)
            .map_err(|e| bad(format!("layout {:?}: {e}", manifest.layout)))?;
        let n = manifest.sequences.len();
        if let Some((s, p)) = manifest.splits.iter().find(|(_, p)| p.len() != n) {
            return Err(bad(format!(
                "split {s:?} has {} entries for {n} sequences",
                p.len()
            )));
        }
        for m in &manifest.sequences {
            let ok = manifest
                .shards
                .get(m.shard)
                .is_some_and(|&(_, rows)| m.row < rows)
                && manifest.objects.contains_key(&m.object)
                && (1..=manifest.frames).contains(&m.length);
            if !ok {
                return Err(bad(format!(
                    "sequence {:?}: bad shard, row, object or length",
                    m.id
                )));
            }
        }
        Ok(Dataset { dir, manifest })
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The frame layout of the sequences (the manifest's `layout`).
    ///
    /// # Errors
    /// [`Error::Dataset`] for a layout name flowhoi does not know.
    pub fn layout(&self) -> Result<&'static FrameLayout> {
        FrameLayout::by_name(&self.manifest.layout).map_err(|e| Error::Dataset {
            path: self.dir.join("manifest.json"),
            reason: e.to_string(),
        })
    }

    /// The hand models the data was made with. A manifest written before flowhoi recorded
    /// them reads as the embedded hand if the synthesiser wrote it (it only ever used that
    /// hand), and as unknown (`None`) otherwise.
    pub fn hands(&self) -> Option<HandModelsRecord> {
        match &self.manifest.hands {
            Some(r) => Some(r.clone()),
            None if self.manifest.stats_name == "synth" => {
                Some(HandModels::embedded().record().clone())
            }
            None => None,
        }
    }

    /// Checks that `given` are the hand models this dataset was made with; `allow_mismatch`
    /// skips the check.
    ///
    /// # Errors
    /// [`Error::Hands`] with [`flowhoi_mano::Error::HandModelsMismatch`] naming both; an
    /// [`Error::Dataset`] for a manifest that records no hand models (written before flowhoi
    /// recorded them).
    pub fn check_hands(&self, given: &HandModelsRecord, allow_mismatch: bool) -> Result<()> {
        if allow_mismatch {
            return Ok(());
        }
        match self.hands() {
            Some(r) => Ok(r.check(given, &format!("dataset {}", self.dir.display()))?),
            None => Err(Error::Dataset {
                path: self.dir.join("manifest.json"),
                reason: "the manifest records no hand models (it was written before flowhoi \
                         recorded them): re-run the conversion, or pass --allow-hand-mismatch \
                         if you know which models made it"
                    .into(),
            }),
        }
    }

    /// The sequences of `part` of split `split` (all sequences for `None`), in manifest order.
    ///
    /// # Errors
    /// [`Error::Dataset`] for an unknown split or a shard whose shape disagrees with the
    /// manifest.
    pub fn load(&self, split: Option<(&str, Part)>) -> Result<Vec<Sample>> {
        let parts = match split {
            Some((name, _)) => {
                Some(
                    self.manifest
                        .splits
                        .get(name)
                        .ok_or_else(|| Error::Dataset {
                            path: self.dir.join("manifest.json"),
                            reason: format!(
                                "unknown split {name:?} (have {:?})",
                                self.manifest.splits.keys().collect::<Vec<_>>()
                            ),
                        })?,
                )
            }
            None => None,
        };
        let want: Vec<&SequenceMeta> = self
            .manifest
            .sequences
            .iter()
            .enumerate()
            .filter(|(i, _)| match (parts, split) {
                (Some(p), Some((_, part))) => p[*i] == part,
                _ => true,
            })
            .map(|(_, m)| m)
            .collect();
        let mut out = Vec::with_capacity(want.len());
        let mut cache: Option<(usize, Vec<f32>)> = None;
        let layout = self.layout()?;
        let f = self.manifest.frames * layout.dim();
        for m in want {
            if cache.as_ref().is_none_or(|(s, _)| *s != m.shard) {
                let (rel, rows) = &self.manifest.shards[m.shard];
                let path = self.dir.join(rel);
                let arr = read_npz_array::<f32>(&path, "motion").map_err(|e| Error::Dataset {
                    path: path.clone(),
                    reason: e.to_string(),
                })?;
                if arr.shape() != [*rows, self.manifest.frames, layout.dim()] {
                    return Err(Error::Dataset {
                        path,
                        reason: format!(
                            "motion has shape {:?}, the manifest says [{rows}, {}, {}] ({})",
                            arr.shape(),
                            self.manifest.frames,
                            layout.dim(),
                            layout.name()
                        ),
                    });
                }
                cache = Some((m.shard, arr.into_data()));
            }
            let data = cache
                .as_ref()
                .map(|(_, d)| &d[m.row * f..(m.row + 1) * f])
                .unwrap_or(&[]);
            let sequence = HoiSequence::new(layout, data.to_vec()).map_err(|e| Error::Dataset {
                path: self.dir.join(&self.manifest.shards[m.shard].0),
                reason: e.to_string(),
            })?;
            out.push(Sample {
                meta: m.clone(),
                sequence,
            });
        }
        Ok(out)
    }

    /// The BPS deltas of an object, `[1024 × 3]` row-major.
    ///
    /// # Errors
    /// [`Error::Dataset`] for an unknown object or a bad file.
    pub fn object_bps(&self, object: &str) -> Result<Vec<f32>> {
        let e = self.object(object)?;
        let path = self.dir.join(&e.bps);
        let a = read_npy::<f32>(&path).map_err(|err| Error::Dataset {
            path: path.clone(),
            reason: err.to_string(),
        })?;
        Ok(a.into_data())
    }

    /// The mesh file of an object.
    ///
    /// # Errors
    /// [`Error::Dataset`] for an unknown object.
    pub fn object_mesh_path(&self, object: &str) -> Result<PathBuf> {
        Ok(self.dir.join(&self.object(object)?.mesh))
    }

    fn object(&self, object: &str) -> Result<&ObjectEntry> {
        self.manifest
            .objects
            .get(object)
            .ok_or_else(|| Error::Dataset {
                path: self.dir.join("manifest.json"),
                reason: format!("unknown object {object:?}"),
            })
    }

    /// The statistics files `(Mean, Std)` of `kind` (`full` or `grasp`).
    pub fn stats_paths(&self, kind: &str) -> (PathBuf, PathBuf) {
        let n = &self.manifest.stats_name;
        (
            self.dir.join(format!("Mean_{n}_{kind}.npy")),
            self.dir.join(format!("Std_{n}_{kind}.npy")),
        )
    }
}
