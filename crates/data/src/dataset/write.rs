//! Writing a dataset directory: [`DatasetWriter`] (sequences, meshes, scenes, statistics,
//! splits and the manifest, each file written to a temporary and renamed, nothing visible until
//! the manifest) and [`write_ply_mesh`].

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use flowhoi_hoi_repr::bps::BpsBasis;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::npy::{NpyArray, atomic_write, write_npy, write_npz};
use flowhoi_hoi_repr::staging::{self, Staged};
use flowhoi_hoi_repr::{Field, FrameLayout, HoiSequence};
use flowhoi_mano::hands::HandModelsRecord;
use flowhoi_scene_tokens::ply::{GaussianSplats, write_splats_ply};

use super::{
    FORMAT, Manifest, ObjectEntry, Part, SequenceMeta, ShardRecord, SplitRule, StdMode, VERSION,
};
use crate::error::{Error, Result};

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
    shard: Option<ShardRecord>,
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
            shard: None,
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

    /// Marks the dataset as one shard of a conversion (recorded in the manifest).
    pub fn with_shard(mut self, shard: Option<ShardRecord>) -> Self {
        self.shard = shard;
        self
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
            .map_err(|e| self.failed("object BPS", e))?;
        write_npy(self.dir.join(&rel_bps), &arr).map_err(|e| self.failed("object BPS", e))?;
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
        write_splats_ply(self.dir.join(&rel), splats).map_err(|e| self.failed("scene", e))?;
        self.scenes.insert(name.into(), rel);
        Ok(())
    }

    /// Records a file that failed, for the manifest.
    pub fn add_failure(&mut self, path: &Path, error: &Error) {
        self.failures
            .push((path.display().to_string(), error.to_string()));
    }

    /// Records a failure as another manifest has it (`path`, the error's text).
    pub fn add_failure_record(&mut self, path: &str, error: &str) {
        self.failures.push((path.into(), error.into()));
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

    /// [`Error::Failed`] for `stage` of writing this dataset.
    fn failed(
        &self,
        stage: &'static str,
        e: impl std::error::Error + Send + Sync + 'static,
    ) -> Error {
        crate::error::failed(&self.dir, stage, e)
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
            .map_err(|e| self.failed("motion shard", e))?;
        let anchor =
            NpyArray::new(vec![n, 3], anchor).map_err(|e| self.failed("motion shard", e))?;
        write_npz(
            self.dir.join(&rel),
            &[("motion", &motion), ("anchor", &anchor)],
        )
        .map_err(|e| self.failed("motion shard", e))?;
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
        // A shard of a conversion may hold no training sequence (or none at all); its
        // statistics are the merge's to compute, so it is written without them.
        if picked.is_empty() && self.shard.is_none() {
            return Err(self.bad("no training sequences for the statistics".into()));
        }
        let stats: &[_] = if picked.is_empty() {
            &[]
        } else {
            &[
                ("full", self.layout, false),
                ("grasp", self.layout.grasp_part(), true),
            ]
        };
        for &(suffix, layout, grasp) in stats {
            let (mean, std) = statistics(&picked, layout, grasp, std_mode);
            for (kind, v) in [("Mean", mean), ("Std", std)] {
                let arr =
                    NpyArray::new(vec![v.len()], v).map_err(|e| self.failed("statistics", e))?;
                write_npy(
                    self.dir.join(format!("{kind}_{}_{suffix}.npy", self.name)),
                    &arr,
                )
                .map_err(|e| self.failed("statistics", e))?;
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
            shard: self.shard,
        };
        let json = serde_json::to_vec_pretty(&manifest).map_err(|e| self.failed("manifest", e))?;
        let path = self.dir.join("manifest.json");
        atomic_write(&path, |f| f.write_all(&json)).map_err(|e| self.failed("manifest", e))?;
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
    atomic_write(path, |w| w.write_all(&bytes))
        .map_err(|e| crate::error::failed(path.to_path_buf(), "dataset file", e))
}
