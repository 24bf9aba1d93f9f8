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
use std::path::{Path, PathBuf};

use flowhoi_hoi_repr::npy::{read_npy, read_npz_array};
use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
use flowhoi_mano::hands::{HandModels, HandModelsRecord};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::shard::Shard;

mod write;

pub use write::{DatasetWriter, UNFINISHED_MARKER, write_ply_mesh};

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
    /// For the dataset of one shard of a conversion (`preprocess-grab --shard`): which shard,
    /// of how many source files. Its statistics are over all its sequences (it has none when it
    /// holds no sequence: every file of the shard failed); merging the shards
    /// ([`crate::preprocess::merge_grab_shards`]) gives the whole conversion.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardRecord>,
}

/// What a shard's dataset records of its conversion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardRecord {
    /// The shard.
    pub shard: Shard,
    /// The source files of the whole conversion (all shards).
    pub files: usize,
}

/// A dataset directory opened for reading.
#[derive(Debug, Clone)]
pub struct Dataset {
    dir: PathBuf,
    /// The manifest.
    pub manifest: Manifest,
}

/// Which sequences of a dataset a job takes ([`Dataset::select`]): `part` of split `split`
/// (all sequences for `None`), the first `limit` of those, and of those shard `shard`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Selection {
    /// A split and its part; all sequences for `None`.
    pub split: Option<(String, Part)>,
    /// At most this many sequences (before sharding).
    pub limit: Option<usize>,
    /// The shard of the limited selection ([`Shard::WHOLE`] for all of it).
    pub shard: Shard,
}

impl Selection {
    /// All sequences of `part` of `split` (all sequences for `None`).
    pub fn split(split: Option<(&str, Part)>) -> Self {
        Selection {
            split: split.map(|(s, p)| (s.to_string(), p)),
            limit: None,
            shard: Shard::WHOLE,
        }
    }

    /// The same, at most `limit` sequences.
    pub fn with_limit(mut self, limit: Option<usize>) -> Self {
        self.limit = limit;
        self
    }

    /// The same, only shard `shard`.
    pub fn with_shard(mut self, shard: Shard) -> Self {
        self.shard = shard;
        self
    }
}

/// What [`Dataset::select`] read.
#[derive(Debug, Clone)]
pub struct Selected {
    /// The shard's sequences, in manifest order.
    pub samples: Vec<Sample>,
    /// The position of the first of them in the unsharded selection.
    pub offset: usize,
    /// The number of sequences of the unsharded selection.
    pub total: usize,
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
        FrameLayout::by_name(&self.manifest.layout)
            .map_err(|e| crate::error::failed(self.dir.join("manifest.json"), "dataset file", e))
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
                         recorded them): re-run the conversion, or pass `allow_hand_mismatch` \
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
        let want = self.metas(split)?;
        self.read_samples(want)
    }

    /// The sequences a [`Selection`] names: its split's part, the first `limit` of them, and
    /// of those its shard, with the position of the shard's first sequence among the
    /// selection before sharding (see [`crate::shard`]). Only the shard's sequences are read.
    ///
    /// # Errors
    /// As [`Dataset::load`].
    pub fn select(&self, selection: &Selection) -> Result<Selected> {
        let mut want = self.metas(selection.split.as_ref().map(|(s, p)| (s.as_str(), *p)))?;
        if let Some(n) = selection.limit {
            want.truncate(n);
        }
        let total = want.len();
        let (offset, want) = selection.shard.take(want);
        Ok(Selected {
            samples: self.read_samples(want)?,
            offset,
            total,
        })
    }

    /// The records of `part` of split `split` (all for `None`), in manifest order.
    fn metas(&self, split: Option<(&str, Part)>) -> Result<Vec<&SequenceMeta>> {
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
        Ok(want)
    }

    /// The windows of `want`, read shard file by shard file.
    fn read_samples(&self, want: Vec<&SequenceMeta>) -> Result<Vec<Sample>> {
        let mut out = Vec::with_capacity(want.len());
        let mut cache: Option<(usize, Vec<f32>)> = None;
        let layout = self.layout()?;
        let f = self.manifest.frames * layout.dim();
        for m in want {
            if cache.as_ref().is_none_or(|(s, _)| *s != m.shard) {
                let (rel, rows) = &self.manifest.shards[m.shard];
                let path = self.dir.join(rel);
                let arr = read_npz_array::<f32>(&path, "motion")
                    .map_err(|e| crate::error::failed(path.clone(), "dataset file", e))?;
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
            let sequence = HoiSequence::new(layout, data.to_vec()).map_err(|e| {
                crate::error::failed(
                    self.dir.join(&self.manifest.shards[m.shard].0),
                    "dataset file",
                    e,
                )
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
        let a = read_npy::<f32>(&path)
            .map_err(|err| crate::error::failed(path.clone(), "dataset file", err))?;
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
