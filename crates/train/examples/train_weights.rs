//! Trains a small model for a few steps and writes its weights, so that two builds of the
//! trainer can be compared weight for weight (`scripts/train_before_after.sh`).
//!
//! `cargo run --release -p flowhoi-train --example train_weights -- <dataset> <stage> <steps> <out.safetensors> [cpu|wgpu|cuda]`
//!
//! The run: latent 64, feed-forward 128, 2 layers, batch 8, seed 5, lr 1e-3 with 5 warm-up
//! steps and linear annealing, gradient clipping at 1.0, TMR alignment on. It prints one JSON
//! line with the losses of the first and last steps.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use flowhoi_data::dataset::Part;
use flowhoi_text::HashedTextEncoder;
use flowhoi_train::data::TrainSet;
use flowhoi_train::{TrainConfig, Trainer};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let (dir, stage, steps, out, device) = match a.as_slice() {
        [d, s, n, o] => (d, s, n, o, flowhoi_train::TrainDevice::Cpu),
        [d, s, n, o, dev] => (d, s, n, o, dev.parse().map_err(anyhow::Error::msg)?),
        _ => anyhow::bail!(
            "usage: train_weights <dataset> <stage> <steps> <out.safetensors> [cpu|wgpu|cuda]"
        ),
    };
    let c: TrainConfig = toml::from_str(&format!(
        r#"
        stage = "{stage}"
        steps = {steps}
        batch = 8
        seed = 5
        [data]
        dir = "{dir}"
        [model]
        latent_dim = 64
        ff_size = 128
        layers = 2
        heads = 4
        [optim]
        lr = 1e-3
        warmup_steps = 5
        grad_clip = 1.0
        [tmr]
        dim = 32
        layers = 1
        heads = 4
        [text]
        encoder = "hashed"
        dim = 32
        tokens = 8
        "#
    ))?;
    c.validate()?;
    let set = TrainSet::load(&c, Part::Train, &HashedTextEncoder::new(32, 8, 0))?;
    let start = std::time::Instant::now();
    let mut t = Trainer::new(c.clone(), set, &device.device()?)?;
    let mut losses = Vec::new();
    while t.step < c.steps {
        losses.push(t.step()?.loss);
    }
    t.weights()?.write_safetensors(out)?;
    println!(
        "{}",
        serde_json::json!({
            "stage": stage, "steps": c.steps, "device": device.to_string(),
            "seconds_per_step": start.elapsed().as_secs_f64() / c.steps as f64,
            "first_loss": losses.first(), "last_loss": losses.last(),
        })
    );
    Ok(())
}
