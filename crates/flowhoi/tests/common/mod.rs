//! What the CLI test files share: the binary, the fixtures, a tiny training configuration.
#![allow(dead_code, unreachable_pub, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// This crate's directory.
pub fn here() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// flowhoi-mano's MANO-format test models (not MANO; pickled the way the official files are).
pub fn mano() -> PathBuf {
    here().join("../mano/tests/fixtures")
}

/// flowhoi-data's GRAB-format fixtures, posed with [`mano`]'s models.
pub fn grab_fixtures() -> PathBuf {
    here().join("../data/tests/fixtures/grab117")
}

/// Runs the `flowhoi` binary, without a `FLOWHOI_MANO_DIR` from the environment.
pub fn flowhoi(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flowhoi"))
        .args(args)
        .env_remove("FLOWHOI_MANO_DIR")
        .output()
        .unwrap()
}

/// A run's standard error.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `p` as `&str`.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Preprocesses the GRAB fixtures (three good files, four bad ones) into `data` with the
/// MANO-format models, so every later command on it takes `--mano`.
pub fn grab_dataset(data: &Path) -> Output {
    flowhoi(&[
        "preprocess-grab",
        "--grab",
        s(&grab_fixtures()),
        "--mano",
        s(&mano()),
        "--out",
        s(data),
    ])
}

/// A tiny `stage` run on `data` (`objects_unseen`), `steps` steps, a checkpoint every 5
/// (and at the end), written to `dir/<stage>.toml`.
pub fn tiny_config(dir: &Path, data: &Path, stage: &str, steps: usize) -> PathBuf {
    let path = dir.join(format!("{stage}.toml"));
    std::fs::write(
        &path,
        format!(
            r#"
stage = "{stage}"
steps = {steps}
batch = 4
seed = 3
checkpoint_every = 5
log_every = 1
[data]
dir = "{}"
split = "objects_unseen"
[model]
latent_dim = 16
ff_size = 32
layers = 1
heads = 2
bps_hidden = 8
[text]
encoder = "hashed"
dim = 8
tokens = 6
[optim]
lr = 1e-3
[tmr]
dim = 8
width = 8
layers = 1
heads = 2
"#,
            data.display()
        ),
    )
    .unwrap();
    path
}

/// Every file under `dir`, by its path relative to `dir`, with its bytes: a snapshot to
/// compare two outputs, or one directory before and after a command that must not touch it.
pub fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}
