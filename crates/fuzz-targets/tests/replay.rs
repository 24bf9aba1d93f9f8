//! Replays every committed fuzz input (the seed corpora under `fuzz/corpus/<target>/` and the
//! inputs that once crashed, hung or blew up under `fuzz/regressions/<target>/`) through the
//! targets' bodies, on stable: CI checks what fuzzing found without fuzzing.
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

use std::path::PathBuf;

fn fuzz_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz")
}

fn inputs(kind: &str, target: &str) -> Vec<PathBuf> {
    let dir = fuzz_dir().join(kind).join(target);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = entries
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    v
}

#[test]
fn every_target_has_a_fuzz_binary_and_a_seed_corpus() {
    for (name, _) in flowhoi_fuzz_targets::TARGETS {
        let bin = fuzz_dir().join(format!("fuzz_targets/{name}.rs"));
        assert!(bin.exists(), "{} is missing", bin.display());
        assert!(
            !inputs("corpus", name).is_empty(),
            "fuzz/corpus/{name}/ has no seeds"
        );
    }
}

#[test]
fn committed_corpora_and_regressions_replay_without_a_panic() {
    let mut total = 0;
    for (name, body) in flowhoi_fuzz_targets::TARGETS {
        let t0 = std::time::Instant::now();
        let before = total;
        for kind in ["corpus", "regressions"] {
            for p in inputs(kind, name) {
                let bytes = std::fs::read(&p).unwrap();
                let t = std::time::Instant::now();
                body(&bytes);
                // The fuzzing limit is 1 s (-timeout=1) in release; a debug replay gets 20x.
                assert!(
                    t.elapsed().as_secs_f64() < 20.0,
                    "{}: {:?}",
                    p.display(),
                    t.elapsed()
                );
                total += 1;
            }
        }
        eprintln!(
            "{name}: {} inputs in {:.2} s",
            total - before,
            t0.elapsed().as_secs_f64()
        );
    }
    assert!(total > 0);
}

/// The seeds of the heavy targets are valid files of their format, so that fuzzing starts
/// past the parsers' first checks.
#[cfg(feature = "heavy")]
#[test]
fn the_heavy_seeds_load() {
    use flowhoi::flow::dit::ReleasedConfig;
    use flowhoi::flow::weights::WeightMap;
    use flowhoi::generate::InitialState;
    use flowhoi::mesh::load_object_mesh;
    use flowhoi::scene_tokens::features::PointFeatures;
    use flowhoi::text::{T5Config, T5Tokenizer};
    use flowhoi::train::TrainConfig;
    let all = |t: &str| inputs("corpus", t);
    let dir = tempfile::tempdir().unwrap();
    // The mode byte off, then the file.
    let unwrapped = |p: &PathBuf, ext: &str| {
        let q = dir.path().join(format!(
            "{}.{ext}",
            p.file_name().unwrap().to_string_lossy()
        ));
        std::fs::write(&q, &std::fs::read(p).unwrap()[1..]).unwrap();
        q
    };
    for p in all("safetensors") {
        let w = WeightMap::from_safetensors(&p).unwrap();
        assert_eq!(w.len(), 4);
    }
    for p in all("scene_features") {
        assert_eq!(PointFeatures::from_safetensors(&p).unwrap().len(), 4);
    }
    let pts: Vec<_> = all("pt")
        .into_iter()
        .filter(|p| p.to_string_lossy().ends_with(".m1"))
        .collect();
    assert_eq!(pts.len(), 2);
    for p in &pts {
        let w = WeightMap::from_pt(unwrapped(p, "pt")).unwrap();
        assert!(w.get("w").is_some(), "{}", p.display());
    }
    for p in all("args_json") {
        ReleasedConfig::from_released(&p, &WeightMap::new("none")).unwrap();
    }
    for p in all("tokenizer") {
        let t = T5Tokenizer::from_file(&p, 12).unwrap();
        assert!(t.encode_unpadded("pick up the mug").unwrap().len() > 1);
    }
    for p in all("t5_config") {
        T5Config::from_file(&p).unwrap();
    }
    for p in all("train_toml") {
        TrainConfig::from_file(&p).unwrap();
    }
    for p in all("init_state") {
        InitialState::from_json(&p).unwrap();
    }
    for p in all("obj") {
        assert!(!load_object_mesh(&p).unwrap().faces().is_empty());
    }
}
