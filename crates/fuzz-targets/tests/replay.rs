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
    }
    assert!(total > 0);
}
