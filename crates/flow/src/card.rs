//! The model card: what a trained checkpoint needs beside its weights to be used for
//! generation (`model.json`: the HOIDiT's sizes, the prediction target, the text encoder, the
//! stage, the hand models of its data), with the dataset's normalisation statistics, and the
//! state file of a training run that names its newest checkpoint.
//!
//! `flowhoi-train` writes these ([`ModelCard`] for each checkpoint, [`RunState`] for the run);
//! generation reads them ([`TrainedModel::load`]), so the format lives here, beside the model
//! it describes, and inference does not need the training crate.

use std::io::Write;
use std::path::{Path, PathBuf};

use burn::tensor::Device;
use flowhoi_hoi_repr::normalize::Normalizer;
use flowhoi_hoi_repr::npy::atomic_write;
use flowhoi_mano::hands::HandModelsRecord;
use flowhoi_text::TextEncoder;
use serde::{Deserialize, Serialize};

use crate::dit::{DitConfig, HoiDit, Prediction};
use crate::error::{Error, Result};
use crate::weights::{IGNORED_PREFIXES, WeightMap};

/// A checkpoint file or directory that cannot be read or written.
fn ckpt_err(path: impl Into<PathBuf>, reason: impl std::fmt::Display) -> Error {
    Error::Checkpoint {
        path: path.into(),
        reason: reason.to_string(),
    }
}

/// The format tag of `model.json`.
pub const CARD_FORMAT: &str = "flowhoi-model";

/// `model.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    /// [`CARD_FORMAT`].
    pub format: String,
    /// 1.
    pub version: u32,
    /// The stage.
    pub stage: Stage,
    /// Training steps behind the weights.
    pub step: usize,
    /// Sizes.
    pub model: DitConfig,
    /// Prediction target.
    pub prediction: PredictionKind,
    /// `σ_min` of the path.
    pub sigma_min: f64,
    /// The text encoder the model was trained with.
    pub text: TextConfig,
    /// Probability of text dropout in training (1: a text-free model).
    pub cond_drop_prob: f64,
    /// The normalisation mean, inline (compact exports; otherwise `mean.npy` beside it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean: Option<Vec<f64>>,
    /// The normalisation standard deviation, inline.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub std: Option<Vec<f64>>,
    /// The hand models the training data was made with (the dataset's record, copied by
    /// `flowhoi_train::write_card`): the PCA basis the model generates in. `None` in cards written
    /// before flowhoi recorded it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hands: Option<HandModelsRecord>,
}

impl ModelCard {
    /// Reads `dir/model.json`.
    ///
    /// # Errors
    /// [`Error::Checkpoint`] if it is missing, malformed, or of
    /// another format.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join("model.json");
        let text = flowhoi_hoi_repr::npy::read_text(&path).map_err(|e| ckpt_err(&path, e))?;
        Self::from_json(&text).map_err(|e| ckpt_err(&path, e))
    }

    /// Parses `model.json` text.
    ///
    /// # Errors
    /// A message for malformed JSON or another format.
    pub fn from_json(text: &str) -> std::result::Result<Self, String> {
        let card: ModelCard = serde_json::from_str(text).map_err(|e| e.to_string())?;
        if card.format != CARD_FORMAT || card.version != 1 {
            return Err(format!(
                "format {:?} version {}, expected {CARD_FORMAT:?} version 1",
                card.format, card.version
            ));
        }
        Ok(card)
    }

    /// What the network predicts.
    pub fn prediction(&self) -> Prediction {
        match self.prediction {
            PredictionKind::X1 => Prediction::X1,
            PredictionKind::Velocity => Prediction::Velocity {
                sigma_min: self.sigma_min,
            },
        }
    }

    /// The text encoder the model expects (a flan-t5 directory is loaded from disk).
    ///
    /// # Errors
    /// Text encoder loading errors.
    pub fn text_encoder(&self, device: &Device) -> Result<Box<dyn TextEncoder>> {
        Ok(self.text.encoder(device)?)
    }
}

/// A checkpoint loaded for generation.
#[derive(Debug)]
pub struct TrainedModel {
    /// Its card.
    pub card: ModelCard,
    /// The network.
    pub model: HoiDit,
    /// The normalisation of its stage.
    pub normalizer: Normalizer,
}

impl TrainedModel {
    /// Loads `dir/model.json`, `dir/model.safetensors` and the statistics (inline in the card,
    /// or `dir/mean.npy` and `dir/std.npy`).
    ///
    /// # Errors
    /// [`Error::Checkpoint`] for missing or malformed files; key and
    /// shape mismatches listed by the flow crate.
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let card = ModelCard::read(dir)?;
        let wpath = dir.join("model.safetensors");
        let w = WeightMap::from_safetensors(&wpath).map_err(|e| ckpt_err(&wpath, e))?;
        let normalizer = match (&card.mean, &card.std) {
            (Some(m), Some(s)) => Normalizer::new(m, s, (1.0, 0.0))
                .map_err(|e| ckpt_err(dir.join("model.json"), e))?,
            _ => Normalizer::from_npy(dir.join("mean.npy"), dir.join("std.npy"), (1.0, 0.0))
                .map_err(|e| ckpt_err(dir, e))?,
        };
        Self::build(card, w, normalizer, device).map_err(|e| ckpt_err(&wpath, e))
    }

    /// From a `model.json` with inline statistics and the bytes of its `.safetensors` (an
    /// embedded model); `name` names it in errors.
    ///
    /// # Errors
    /// [`Error::Checkpoint`] for a malformed card, a card without
    /// statistics, or weights that do not match it.
    pub fn from_bytes(name: &str, card: &str, weights: &[u8], device: &Device) -> Result<Self> {
        let card = ModelCard::from_json(card).map_err(|e| ckpt_err(name, e))?;
        let (Some(m), Some(s)) = (&card.mean, &card.std) else {
            return Err(ckpt_err(name, "the card carries no statistics"));
        };
        let normalizer = Normalizer::new(m, s, (1.0, 0.0)).map_err(|e| ckpt_err(name, e))?;
        let w = WeightMap::from_safetensors_bytes(name, weights).map_err(|e| ckpt_err(name, e))?;
        Self::build(card, w, normalizer, device).map_err(|e| ckpt_err(name, e))
    }

    fn build(
        card: ModelCard,
        w: WeightMap,
        normalizer: Normalizer,
        device: &Device,
    ) -> Result<Self> {
        let model =
            HoiDit::from_weights(&card.model, w, device)?.with_prediction(card.prediction());
        Ok(TrainedModel {
            card,
            model,
            normalizer,
        })
    }

    /// Writes a compact copy for inference to `dir`: the alignment heads and the positional
    /// buffers (regenerated on load) dropped, weights stored as IEEE half floats, the
    /// statistics inline in `model.json`. The loaded copy computes with these rounded weights.
    ///
    /// # Errors
    /// [`Error::Checkpoint`] naming the file that failed.
    pub fn write_compact(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| ckpt_err(dir, e))?;
        let w = self.model.to_weights("compact")?;
        let mut names = Vec::new();
        let mut bytes = Vec::new();
        for (k, t) in w.iter() {
            if k.ends_with(".pe") || IGNORED_PREFIXES.iter().any(|p| k.starts_with(p)) {
                continue;
            }
            let b: Vec<u8> = t
                .data
                .iter()
                .flat_map(|&v| half::f16::from_f32(v).to_le_bytes())
                .collect();
            names.push((k.to_string(), t.shape.clone()));
            bytes.push(b);
        }
        let path = dir.join("model.safetensors");
        let views = names
            .iter()
            .zip(&bytes)
            .map(|((k, s), b)| {
                safetensors::tensor::TensorView::new(safetensors::Dtype::F16, s.clone(), b)
                    .map(|v| (k.clone(), v))
            })
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| ckpt_err(&path, e))?;
        let out = safetensors::tensor::serialize(views, None).map_err(|e| ckpt_err(&path, e))?;
        atomic_write(&path, |f| f.write_all(&out)).map_err(|e| ckpt_err(&path, e))?;
        let mut card = self.card.clone();
        card.mean = Some(
            self.normalizer
                .mean()
                .iter()
                .map(|&v| f64::from(v))
                .collect(),
        );
        card.std = Some(
            self.normalizer
                .std()
                .iter()
                .map(|&v| f64::from(v))
                .collect(),
        );
        let path = dir.join("model.json");
        let text = serde_json::to_string_pretty(&card).map_err(|e| ckpt_err(&path, e))?;
        atomic_write(&path, |f| f.write_all(text.as_bytes())).map_err(|e| ckpt_err(&path, e))
    }
}

/// Which model is trained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// The grasp model: 108-D hand frames, the first 50 frames, loss on every frame.
    Grasp,
    /// The interaction model: 117-D, all frames, the grasp prefix inpainted with the clean
    /// data and the loss on the manipulation frames only (paper Eq. 13).
    Interaction,
}

impl Stage {
    /// The frame width (108 or 117).
    pub fn width(self) -> usize {
        match self {
            Stage::Grasp => 108,
            Stage::Interaction => 117,
        }
    }

    /// The statistics kind of the dataset (`grasp` or `full`).
    pub fn stats_kind(self) -> &'static str {
        match self {
            Stage::Grasp => "grasp",
            Stage::Interaction => "full",
        }
    }
}

/// What the network predicts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PredictionKind {
    /// The clean sample.
    #[default]
    X1,
    /// The velocity.
    Velocity,
}

/// The text encoder the features come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "encoder", rename_all = "lowercase", deny_unknown_fields)]
pub enum TextConfig {
    /// [`flowhoi_text::HashedTextEncoder`] (no download; the demo).
    Hashed {
        /// Feature width.
        dim: usize,
        /// Tokens per prompt.
        tokens: usize,
        /// Seed of the word vectors.
        #[serde(default)]
        seed: u32,
    },
    /// A flan-t5 directory (`config.json`, `tokenizer.json`, weights).
    T5 {
        /// The directory.
        dir: PathBuf,
        /// Tokens per prompt (77).
        #[serde(default = "default_t5_tokens")]
        tokens: usize,
    },
}

fn default_t5_tokens() -> usize {
    77
}

impl TextConfig {
    /// The encoder (a flan-t5 directory is loaded from disk onto `device`).
    ///
    /// # Errors
    /// [`flowhoi_text::Error`] for a flan-t5 directory that cannot be loaded.
    pub fn encoder(&self, device: &Device) -> flowhoi_text::Result<Box<dyn TextEncoder>> {
        Ok(match self {
            TextConfig::Hashed { dim, tokens, seed } => {
                Box::new(flowhoi_text::HashedTextEncoder::new(*dim, *tokens, *seed))
            }
            TextConfig::T5 { dir, tokens } => Box::new(
                flowhoi_text::T5TextEncoder::from_dir_with_length(dir, *tokens, device)?,
            ),
        })
    }
}

/// `state.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    /// Updates applied in the checkpoint.
    pub step: usize,
    /// The checkpoint directory, relative to the run directory.
    pub checkpoint: String,
}

/// Reads `run_dir/state.json`.
///
/// # Errors
/// [`Error::Checkpoint`] if it is missing or malformed.
pub fn read_state(run_dir: &Path) -> Result<RunState> {
    let path = run_dir.join("state.json");
    let text = flowhoi_hoi_repr::npy::read_text(&path).map_err(|e| ckpt_err(&path, e))?;
    serde_json::from_str(&text).map_err(|e| ckpt_err(&path, e))
}
