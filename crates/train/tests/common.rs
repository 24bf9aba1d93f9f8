use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use flowhoi_data::synth::{SynthConfig, synthesize};
use flowhoi_mano::HandModels;
use flowhoi_train::TrainConfig;

/// A 24-sequence synthetic dataset, written once per test binary.
pub(crate) fn dataset() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = SynthConfig {
            sequences: 24,
            objects_per_kind: 1,
            scenes: 1,
            scene_points: 256,
            shard_size: 12,
            ..SynthConfig::default()
        };
        synthesize(dir.path(), &HandModels::embedded(), &cfg).unwrap();
        let p = dir.path().to_path_buf();
        (dir, p)
    })
    .1
}

/// A tiny run configuration on [`dataset`].
pub(crate) fn tiny(stage: &str, steps: usize) -> TrainConfig {
    let c: TrainConfig = toml::from_str(&format!(
        r#"
        stage = "{stage}"
        steps = {steps}
        batch = 8
        seed = 5
        checkpoint_every = 3
        log_every = 1
        [data]
        dir = "{}"
        [model]
        latent_dim = 32
        ff_size = 64
        layers = 2
        heads = 4
        bps_hidden = 16
        [optim]
        lr = 1e-3
        [text]
        encoder = "hashed"
        dim = 16
        tokens = 8
        "#,
        dataset().display()
    ))
    .unwrap();
    c.validate().unwrap();
    c
}
