//! Packs trained checkpoints into the embedded demo (`crates/flowhoi/assets/demo`): compact
//! half-float copies of both models and `inputs.json` (a held-out sequence's instruction,
//! object mesh and keyframes).
//!
//! `cargo run --release -p flowhoi-train --example pack_demo -- <grasp ckpt> <interaction ckpt> <dataset> <out> [sequence id]`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use anyhow::Context;
use burn::tensor::Device;
use flowhoi_data::dataset::{Dataset, Part};
use flowhoi_train::TrainedModel;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(
        a.len() >= 4,
        "usage: pack_demo <grasp> <interaction> <dataset> <out> [id]"
    );
    let (g, i, data, out) = (
        PathBuf::from(&a[0]),
        PathBuf::from(&a[1]),
        PathBuf::from(&a[2]),
        PathBuf::from(&a[3]),
    );
    let dev = Device::default();
    TrainedModel::load(&g, &dev)?.write_compact(&out.join("grasp"))?;
    TrainedModel::load(&i, &dev)?.write_compact(&out.join("interaction"))?;
    let ds = Dataset::open(&data)?;
    let test = ds.load(Some(("random", Part::Test)))?;
    let pick = match a.get(4) {
        Some(id) => test.iter().find(|s| &s.meta.id == id),
        None => test
            .iter()
            .find(|s| s.meta.intent == "pour" && s.meta.object.starts_with("mug")),
    }
    .context("no such held-out sequence")?;
    let mesh = flowhoi_scene_tokens::ply::read_ply_mesh(ds.object_mesh_path(&pick.meta.object)?)?;
    let f = |k: usize| pick.sequence.frame(k).map(|v| v.as_slice().to_vec());
    let inputs = serde_json::json!({
        "text": pick.meta.text,
        "object_name": pick.meta.object,
        "vertices": mesh.vertices,
        "faces": mesh.faces,
        "state": { "frame0": f(0)?, "grasp": f(49)? },
        "source": format!("{} (random split, test part) of `flowhoi synth`", pick.meta.id),
    });
    std::fs::write(out.join("inputs.json"), serde_json::to_string(&inputs)?)?;
    println!(
        "packed {} / {} with {:?}",
        g.display(),
        i.display(),
        pick.meta.id
    );
    Ok(())
}
