//! Times training steps on a synthetic dataset and prints JSON: seconds per step and where
//! they go (`breakdown_s`: batch assembly, the batch's upload, forward, backward, the
//! gradients' norm and clipping, the optimizer).
//!
//! `cargo run --release -p flowhoi-train --example bench_train -- <dataset> [stage] [d] [ff] [layers] [batch] [steps]`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use burn::tensor::Device;
use flowhoi_data::dataset::Part;
use flowhoi_text::HashedTextEncoder;
use flowhoi_train::data::TrainSet;
use flowhoi_train::{TrainConfig, Trainer};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, d: &str| a.get(i).cloned().unwrap_or_else(|| d.to_string());
    let dir = arg(0, "target/synth");
    let stage = arg(1, "interaction");
    let (d, ff, layers, batch, steps) = (
        arg(2, "128"),
        arg(3, "256"),
        arg(4, "4"),
        arg(5, "32"),
        arg(6, "5"),
    );
    let c: TrainConfig = toml::from_str(&format!(
        r#"
        stage = "{stage}"
        steps = {steps}
        batch = {batch}
        [data]
        dir = "{dir}"
        [model]
        latent_dim = {d}
        ff_size = {ff}
        layers = {layers}
        heads = 4
        [text]
        encoder = "hashed"
        dim = 64
        tokens = 12
        "#
    ))?;
    let set = TrainSet::load(&c, Part::Train, &HashedTextEncoder::new(64, 12, 0))?;
    let mut t = Trainer::new(c.clone(), set, &Device::default())?;
    t.step()?; // warm-up
    let start = std::time::Instant::now();
    let n: usize = steps.parse()?;
    let mut loss = 0.0;
    let mut parts = [0.0f64; 6];
    for _ in 0..n {
        let st = t.step()?;
        loss = st.loss;
        let p = st.times;
        for (acc, v) in parts.iter_mut().zip([
            p.data,
            p.upload,
            p.forward,
            p.backward,
            p.gradients,
            p.optimizer,
        ]) {
            *acc += v / n as f64;
        }
    }
    let s = start.elapsed().as_secs_f64() / n as f64;
    let params: usize = t
        .weights()?
        .iter()
        .filter(|(k, _)| !k.ends_with(".pe"))
        .map(|(_, v)| v.data.len())
        .sum();
    println!(
        "{}",
        serde_json::json!({
            "stage": stage, "latent_dim": d, "ff_size": ff, "layers": layers, "batch": batch,
            "parameters": params, "seconds_per_step": s, "sequences_per_second": c.batch as f64 / s,
            "last_loss": loss,
            // Mean seconds per step of each part (StepTimes), in order.
            "breakdown_s": {
                "data": parts[0], "upload": parts[1], "forward": parts[2],
                "backward": parts[3], "gradients": parts[4], "optimizer": parts[5],
            },
        })
    );
    Ok(())
}
