//! Training the action classifier of the AR metric
//! ([`flowhoi_metrics::classifier`], re-exported here) on a
//! dataset.

use std::path::Path;

pub use flowhoi_metrics::classifier::*;

use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;

use crate::error::Result;

/// Trains the classifier on `part` of `split` of a dataset (all its sequences for `None`;
/// labels: the sequences' intents),
/// with `cfg.augment_copies` [`offset_object`] copies of each sequence (seeded by
/// `cfg.augment_seed`, so the fit is deterministic).
///
/// # Errors
/// Dataset errors; [`Error::Dataset`](crate::Error::Dataset) for sequences the features cannot
/// be computed on.
pub fn train_classifier(
    dir: &Path,
    split: Option<(&str, flowhoi_data::dataset::Part)>,
    cfg: &ClassifierConfig,
) -> Result<LogisticActionClassifier> {
    if !(cfg.smoothing_sigma.is_finite() && cfg.smoothing_sigma >= 0.0) {
        return Err(crate::Error::Config {
            path: dir.to_path_buf(),
            reason: format!(
                "smoothing sigma {} frames: use a finite value ≥ 0 (0: no smoothing)",
                cfg.smoothing_sigma
            ),
        });
    }
    let ds = flowhoi_data::dataset::Dataset::open(dir)?;
    let samples = ds.load(split)?;
    let mut labels: Vec<String> = samples.iter().map(|s| s.meta.intent.clone()).collect();
    labels.sort();
    labels.dedup();
    let bad = |reason: String| crate::Error::Dataset {
        path: dir.to_path_buf(),
        reason,
    };
    let copies = 1 + cfg.augment_copies;
    let mut rows = Vec::with_capacity(samples.len() * copies);
    let mut targets = Vec::with_capacity(samples.len() * copies);
    let mut rng = LegacyRandomState::new(cfg.augment_seed);
    for s in &samples {
        let label = labels.iter().position(|l| *l == s.meta.intent).unwrap_or(0);
        let at = |e: String| bad(format!("{}: {e}", s.meta.id));
        rows.push(features(&s.sequence, s.meta.length, cfg.smoothing_sigma).map_err(at)?);
        targets.push(label);
        for _ in 0..cfg.augment_copies {
            let q = offset_object(
                &s.sequence,
                cfg.augment_rotation_deg,
                cfg.augment_translation_m,
                &mut rng,
            )
            .map_err(at)?;
            rows.push(features(&q, s.meta.length, cfg.smoothing_sigma).map_err(at)?);
            targets.push(label);
        }
    }
    LogisticActionClassifier::fit(&rows, &targets, labels, cfg).map_err(bad)
}
