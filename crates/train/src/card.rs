//! Writing the model card of a checkpoint (`model.json`, and the dataset's statistics beside
//! it). The format itself, and its reader, are `flowhoi_flow::card` (re-exported here), so that
//! generation does not need this crate.

use std::io::Write;
use std::path::Path;

pub use flowhoi_flow::card::{CARD_FORMAT, ModelCard, TrainedModel};

use flowhoi_data::dataset::Dataset;
use flowhoi_flow::dit::DitConfig;
use flowhoi_hoi_repr::npy::atomic_write;

use crate::config::TrainConfig;
use crate::data::TrainSet;
use crate::error::{Result, ckpt_err};

/// The card of a run's current state.
pub fn new_card(config: &TrainConfig, dit: &DitConfig, step: usize) -> ModelCard {
    ModelCard {
        format: CARD_FORMAT.into(),
        version: 1,
        stage: config.stage,
        step,
        model: dit.clone(),
        prediction: config.model.prediction,
        sigma_min: config.sigma_min,
        text: config.text.clone(),
        cond_drop_prob: config.cond_drop_prob,
        mean: None,
        std: None,
        hands: None,
    }
}

/// Writes `dir/model.json` and copies the set's statistics to `dir/mean.npy`,
/// `dir/std.npy` (atomically). The written card records the dataset's hand models
/// ([`Dataset::hands`]) in `ModelCard::hands`.
///
/// # Errors
/// [`Error::Checkpoint`](crate::Error::Checkpoint) naming the file.
pub fn write_card(card: &ModelCard, dir: &Path, set: &TrainSet) -> Result<()> {
    let ds = Dataset::open(set.dir())?;
    let (mean, std) = ds.stats_paths(card.stage.stats_kind());
    for (from, to) in [(mean, "mean.npy"), (std, "std.npy")] {
        let bytes = flowhoi_hoi_repr::npy::read_file(&from).map_err(|e| ckpt_err(&from, e))?;
        let to = dir.join(to);
        atomic_write(&to, |f| f.write_all(&bytes)).map_err(|e| ckpt_err(&to, e))?;
    }
    let card = ModelCard {
        hands: ds.hands(),
        ..card.clone()
    };
    let path = dir.join("model.json");
    let text = serde_json::to_string_pretty(&card).map_err(|e| ckpt_err(&path, e))?;
    atomic_write(&path, |f| f.write_all(text.as_bytes())).map_err(|e| ckpt_err(&path, e))
}
