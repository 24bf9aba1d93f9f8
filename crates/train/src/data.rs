//! The training set in memory: normalised windows, object BPS, text features per prompt, and
//! the batches drawn from them, each from `(seed, step)` alone so a resumed run sees the same
//! batches as an uninterrupted one.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use flowhoi_data::dataset::{Dataset, Part};
use flowhoi_flow::text::TextEncoder;
use flowhoi_hoi_repr::normalize::{Normalizer, ProjectionUse};
use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;

use crate::config::{Stage, TrainConfig};
use crate::error::{Error, Result};

/// Frames of the grasp stage.
pub const GRASP_FRAMES: usize = flowhoi_flow::pipeline::GRASP_FRAMES;

/// Sequences of one split part, ready to batch.
#[derive(Debug, Clone)]
pub struct TrainSet {
    /// The stage the windows are cut for.
    pub stage: Stage,
    /// Frames per window (50 grasp, the dataset's 200 interaction).
    pub frames: usize,
    /// Frame width (108 or 117).
    pub width: usize,
    /// Normalised windows, `[n, frames, width]`.
    pub x1: Vec<f32>,
    /// Real frames of each window (the rest repeats the last frame).
    pub lengths: Vec<usize>,
    /// Index into `objects` per window.
    pub object_of: Vec<usize>,
    /// Object names.
    pub objects: Vec<String>,
    /// BPS per object, `[bps_dim]`.
    pub bps: Vec<Vec<f32>>,
    /// Prompt per window.
    pub texts: Vec<String>,
    /// Intent (action label) per window.
    pub intents: Vec<String>,
    /// Text features per window: `[tokens · dim]` and the mask `[tokens]`.
    pub text_features: Vec<(Vec<f32>, Vec<f32>)>,
    /// Text tokens and width.
    pub text_shape: (usize, usize),
    /// The dataset directory.
    pub dir: PathBuf,
}

/// The normaliser of `stage` from a dataset's statistics.
///
/// # Errors
/// As [`Normalizer::from_npy`].
pub fn normalizer(dataset: &Dataset, stage: Stage) -> Result<Normalizer> {
    let (mean, std) = dataset.stats_paths(stage.stats_kind());
    Ok(Normalizer::from_npy(mean, std, (1.0, 0.0))?)
}

impl TrainSet {
    /// Loads `part` of the configured split and encodes every distinct prompt once.
    ///
    /// # Errors
    /// Dataset errors; [`Error::Dataset`] for an empty part, windows shorter than the grasp
    /// stage, or BPS widths that differ between objects.
    pub fn load(config: &TrainConfig, part: Part, encoder: &dyn TextEncoder) -> Result<Self> {
        let dataset = Dataset::open(&config.data.dir)?;
        Self::from_dataset(&dataset, &config.data.split, part, config.stage, encoder)
    }

    /// [`TrainSet::load`] on an opened dataset.
    ///
    /// # Errors
    /// As [`TrainSet::load`].
    pub fn from_dataset(
        dataset: &Dataset,
        split: &str,
        part: Part,
        stage: Stage,
        encoder: &dyn TextEncoder,
    ) -> Result<Self> {
        let bad = |reason: String| Error::Dataset {
            path: dataset.dir().to_path_buf(),
            reason,
        };
        let samples = dataset.load(Some((split, part)))?;
        if samples.is_empty() {
            return Err(bad(format!("split {split:?} has no {part:?} sequences")));
        }
        let norm = normalizer(dataset, stage)?;
        let width = stage.width();
        let frames = match stage {
            Stage::Grasp => GRASP_FRAMES,
            Stage::Interaction => dataset.manifest.frames,
        };
        if dataset.manifest.frames < GRASP_FRAMES {
            return Err(bad(format!(
                "windows of {} frames are shorter than the grasp stage",
                dataset.manifest.frames
            )));
        }
        let mut x1 = Vec::with_capacity(samples.len() * frames * width);
        let mut objects: BTreeMap<String, usize> = BTreeMap::new();
        let (mut object_of, mut texts, mut intents, mut lengths) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for s in &samples {
            let seq = match stage {
                Stage::Grasp => s.sequence.slice_frames(0..GRASP_FRAMES)?.to_grasp(),
                Stage::Interaction => s.sequence.clone(),
            };
            x1.extend(norm.transform(seq.as_slice(), ProjectionUse::Off)?);
            let next = objects.len();
            object_of.push(*objects.entry(s.meta.object.clone()).or_insert(next));
            texts.push(s.meta.text.clone());
            intents.push(s.meta.intent.clone());
            lengths.push(s.meta.length.min(frames));
        }
        let mut names = vec![String::new(); objects.len()];
        for (n, &i) in &objects {
            names[i] = n.clone();
        }
        let bps = names
            .iter()
            .map(|n| dataset.object_bps(n))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        if let Some(b) = bps.iter().find(|b| b.len() != bps[0].len()) {
            return Err(bad(format!(
                "BPS widths differ ({} and {})",
                bps[0].len(),
                b.len()
            )));
        }
        let text_features = encode_all(&texts, encoder)?;
        Ok(TrainSet {
            stage,
            frames,
            width,
            x1,
            lengths,
            object_of,
            objects: names,
            bps,
            texts,
            intents,
            text_features,
            text_shape: (encoder.max_tokens(), encoder.dim()),
            dir: dataset.dir().to_path_buf(),
        })
    }

    /// The number of windows.
    pub fn len(&self) -> usize {
        self.lengths.len()
    }

    /// True if there are none.
    pub fn is_empty(&self) -> bool {
        self.lengths.is_empty()
    }

    /// The BPS width.
    pub fn bps_dim(&self) -> usize {
        self.bps.first().map_or(0, Vec::len)
    }

    /// Window `i`, `[frames · width]`.
    pub fn window(&self, i: usize) -> &[f32] {
        let n = self.frames * self.width;
        &self.x1[i * n..(i + 1) * n]
    }

    /// The dataset directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// Encodes each distinct prompt once (on the host CPU).
fn encode_all(texts: &[String], encoder: &dyn TextEncoder) -> Result<Vec<(Vec<f32>, Vec<f32>)>> {
    let device = crate::device::host();
    let mut cache: BTreeMap<&str, (Vec<f32>, Vec<f32>)> = BTreeMap::new();
    let distinct: Vec<&str> = {
        let mut d: Vec<&str> = texts.iter().map(String::as_str).collect();
        d.sort_unstable();
        d.dedup();
        d
    };
    for chunk in distinct.chunks(32) {
        let f = encoder.encode(chunk, &device)?;
        let feats = flowhoi_flow::weights::raw(&f.features)?.data;
        let mask = flowhoi_flow::weights::raw(&f.mask)?.data;
        let (s, e) = (encoder.max_tokens(), encoder.dim());
        for (k, p) in chunk.iter().enumerate() {
            cache.insert(
                p,
                (
                    feats[k * s * e..(k + 1) * s * e].to_vec(),
                    mask[k * s..(k + 1) * s].to_vec(),
                ),
            );
        }
    }
    Ok(texts
        .iter()
        .map(|t| cache.get(t.as_str()).cloned().unwrap_or_default())
        .collect())
}

/// The random draws of one step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepDraw {
    /// Window per batch entry.
    pub index: Vec<usize>,
    /// Flow time per entry.
    pub t: Vec<f32>,
    /// `x₀ ~ N(0, I)`, `[batch, frames, width]`.
    pub noise: Vec<f32>,
    /// True where the text is dropped (CFG training).
    pub drop_text: Vec<bool>,
}

/// numpy's 32-bit seed for `(seed, step)` (splitmix64 of both).
pub fn step_seed(seed: u32, step: usize) -> u32 {
    let mut z = (u64::from(seed) << 32 ^ step as u64).wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    (z ^ (z >> 32)) as u32
}

/// Draws step `step`'s batch: windows uniformly with replacement, times from `config.time`,
/// standard normal noise, text dropped with `config.cond_drop_prob`. Depends on
/// `(config.seed, step)` only.
pub fn draw(config: &TrainConfig, set: &TrainSet, step: usize) -> StepDraw {
    let mut rng = LegacyRandomState::new(step_seed(config.seed, step));
    let b = config.batch;
    let n = set.len().max(1);
    let index: Vec<usize> = (0..b)
        .map(|_| ((rng.next_double() * n as f64) as usize).min(n - 1))
        .collect();
    let sampling = config.time.sampling();
    let t: Vec<f32> = (0..b)
        .map(|_| {
            let (u1, u2) = (rng.next_double(), rng.next_double());
            (sampling.draw(u1, u2) as f32).clamp(0.0, 1.0 - 1e-6)
        })
        .collect();
    let drop_text: Vec<bool> = (0..b)
        .map(|_| rng.next_double() < config.cond_drop_prob)
        .collect();
    let noise: Vec<f32> = (0..b * set.frames * set.width)
        .map(|_| rng.standard_normal() as f32)
        .collect();
    StepDraw {
        index,
        t,
        noise,
        drop_text,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_seeds_differ_and_repeat() {
        assert_eq!(step_seed(1, 5), step_seed(1, 5));
        let s: std::collections::BTreeSet<u32> = (0..1000).map(|k| step_seed(3, k)).collect();
        assert_eq!(s.len(), 1000);
        assert_ne!(step_seed(1, 5), step_seed(2, 5));
    }
}
