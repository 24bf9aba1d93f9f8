//! How the AR judge reacts to a constant offset of the object after the transition, with and
//! without the offset augmentation of its fit (the figures in `flowhoi::train::classifier`'s
//! docs), printed as JSON.
//!
//! ```sh
//! cargo run --release -p flowhoi --example classifier_robustness -- target/synth [limit] [draws]
//! ```
//! For each of the first `limit` (100) held-out sequences of the `random` split and each
//! offset — the object after the transition turned by 5°, 10° or 20° about a random axis, or
//! shifted by 5 or 10 cm in a random direction — `draws` (10) seeded offsets are classified by
//! the default (augmented) classifier and by [`ClassifierConfig::unaugmented`]; the JSON gives
//! the fraction recognised as the sequence's action.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use flowhoi::data::dataset::{Dataset, Part};
use flowhoi::hoi_repr::numpy_rng::LegacyRandomState;
use flowhoi::train::classifier::{ClassifierConfig, offset_object, train_classifier};
use serde_json::json;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(a.first().map_or("target/synth", String::as_str));
    let limit: usize = a.get(1).map_or(Ok(100), |s| s.parse())?;
    let draws: usize = a.get(2).map_or(Ok(10), |s| s.parse())?;
    let ds = Dataset::open(&dir)?;
    let mut test = ds.load(Some(("random", Part::Test)))?;
    test.truncate(limit);
    let judges = [
        ("augmented", ClassifierConfig::default()),
        ("unaugmented", ClassifierConfig::unaugmented()),
    ];
    let offsets = [
        (0.0, 0.0),
        (5.0, 0.0),
        (10.0, 0.0),
        (20.0, 0.0),
        (0.0, 0.05),
        (0.0, 0.1),
    ];
    let mut report = serde_json::Map::new();
    for (name, cfg) in judges {
        let c = train_classifier(&dir, Some(("random", Part::Train)), &cfg)?;
        let mut rows = Vec::new();
        for &(deg, shift) in &offsets {
            let (mut ok, mut n) = (0usize, 0usize);
            for (k, s) in test.iter().enumerate() {
                let label = c.label_index(&s.meta.intent);
                // The same draws for both classifiers.
                let mut rng = LegacyRandomState::new(k as u32);
                for _ in 0..draws {
                    let q = offset_object(&s.sequence, deg, shift, &mut rng)
                        .map_err(anyhow::Error::msg)?;
                    let p = c.predict(&q, s.meta.length).map_err(anyhow::Error::msg)?;
                    ok += usize::from(Some(p) == label);
                    n += 1;
                }
            }
            rows.push(json!({
                "rotation_up_to_deg": deg,
                "shift_up_to_m": shift,
                "recognised": ok as f64 / n.max(1) as f64,
                "trials": n,
            }));
        }
        report.insert(name.into(), rows.into());
    }
    println!(
        "{}",
        serde_json::to_string_pretty(&json!({
            "dataset": dir.display().to_string(),
            "split": "random/test",
            "sequences": test.len(),
            "note": "offsets are drawn uniformly up to the bound (angle and length), random axis and direction",
            "classifiers": report,
        }))?
    );
    Ok(())
}
