//! The one-sequence input of `render` and `sim`: a dataset entry or a motion file and a mesh.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use flowhoi::data::dataset::Dataset;
use flowhoi::hoi_repr::mesh::ObjectMesh;
use flowhoi::hoi_repr::{FrameLayout, HoiSequence};
use flowhoi::mano::HandModels;
use flowhoi::mesh::{MeshUnit, load_object_mesh, load_object_mesh_in};

use crate::HandArgs;

/// Which sequence: `--dataset` with `--index` or `--id`, or `--motion` with `--object`.
#[derive(Args, Debug, Clone)]
pub(crate) struct SequenceArgs {
    /// A dataset directory (with --index or --id).
    #[arg(long, conflicts_with = "motion")]
    dataset: Option<PathBuf>,
    /// The sequence's position in the dataset.
    #[arg(long)]
    index: Option<usize>,
    /// The sequence's id in the dataset.
    #[arg(long)]
    id: Option<String>,
    /// A [T, 117] sequence in world coordinates (with --object): an .npy, or an .npz
    /// with a `motion` array (what `generate` and `render` write).
    #[arg(long, requires = "object")]
    motion: Option<PathBuf>,
    /// The object mesh (.obj or .ply).
    #[arg(long)]
    object: Option<PathBuf>,
    /// The unit of --object's coordinates: m (default), cm or mm.
    #[arg(long, default_value = "m", value_name = "m|cm|mm")]
    mesh_unit: String,
}

/// A loaded sequence.
pub(crate) struct Loaded {
    /// World coordinates, the real frames only.
    pub seq: HoiSequence,
    pub mesh: ObjectMesh,
    /// A file stem: the dataset id (`/` as `_`) or the motion file's stem.
    pub stem: String,
    /// The dataset's transition frame, else the one given.
    pub grasp_frame: usize,
}

impl SequenceArgs {
    /// The hand models: the dataset's (checked), else the given ones.
    pub(crate) fn models(&self, hands: &HandArgs) -> anyhow::Result<HandModels> {
        match &self.dataset {
            Some(dir) => hands.for_dataset(dir),
            None => hands.load(),
        }
    }

    /// The files this reads (which no output may be).
    pub(crate) fn inputs(&self) -> Vec<&Path> {
        [&self.dataset, &self.motion, &self.object]
            .into_iter()
            .filter_map(|p| p.as_deref())
            .collect()
    }

    /// Reads the sequence and its mesh; `grasp_frame` is the transition of a motion file.
    pub(crate) fn load(&self, grasp_frame: usize) -> anyhow::Result<Loaded> {
        let unit = MeshUnit::parse(&self.mesh_unit)?;
        if unit != MeshUnit::M && self.object.is_none() {
            bail!(
                "--mesh-unit {}: it applies to --object, and none was given",
                self.mesh_unit
            );
        }
        match (&self.dataset, &self.motion) {
            (Some(dir), None) => {
                let ds = Dataset::open(dir)?;
                let all = ds.load(None)?;
                let s = match (self.index, &self.id) {
                    (Some(i), None) => all
                        .get(i)
                        .with_context(|| format!("index {i} of {} sequences", all.len()))?,
                    (None, Some(id)) => all
                        .iter()
                        .find(|s| &s.meta.id == id)
                        .with_context(|| format!("no sequence {id:?} in {}", dir.display()))?,
                    _ => bail!("give one of --index or --id with --dataset"),
                };
                let mesh = match &self.object {
                    Some(p) => load_object_mesh_in(p, unit)?,
                    None => load_object_mesh(ds.object_mesh_path(&s.meta.object)?)?,
                };
                Ok(Loaded {
                    seq: s.world_sequence()?,
                    mesh,
                    stem: s.meta.id.replace('/', "_"),
                    grasp_frame: ds.manifest.grasp_frames.saturating_sub(1),
                })
            }
            (None, Some(m)) => {
                let seq = if m.extension().is_some_and(|e| e == "npz") {
                    let a: flowhoi::hoi_repr::npy::NpyArray<f32> =
                        flowhoi::hoi_repr::npy::read_npz_array(m, "motion")?;
                    HoiSequence::new(&FrameLayout::GRAB_117, a.into_data())
                        .with_context(|| format!("{}: motion", m.display()))?
                } else {
                    HoiSequence::read_npy(m, &FrameLayout::GRAB_117)?
                };
                let obj = self.object.as_deref().context("--motion needs --object")?;
                let stem = m
                    .file_stem()
                    .map_or("sequence".into(), |s| s.to_string_lossy().into_owned());
                Ok(Loaded {
                    seq,
                    mesh: load_object_mesh_in(obj, unit)?,
                    stem,
                    grasp_frame,
                })
            }
            _ => bail!("give --dataset or --motion"),
        }
    }
}
