//! Times one 77-token prompt through a flan-t5-large-sized encoder (random weights of the real
//! shape) and prints JSON. `scripts/bench_t5_torch.py` runs it beside `transformers`.
//!
//! ```text
//! cargo run --release -p flowhoi-text --example t5_speed -- [runs] [batch]
//! cargo run --release -p flowhoi-text --example t5_speed -- serve
//! ```
//!
//! `serve` loads the model once, then reads run counts from stdin, one per line, and answers
//! each with a JSON line, so that a driver can alternate it with another implementation.

use std::io::BufRead;
use std::time::Instant;

use burn::tensor::Device;
use flowhoi_kernels::weights::WeightMap;
use flowhoi_text::{T5Config, T5Encoder, Tokens};

fn time_runs(model: &T5Encoder, tokens: &Tokens, runs: usize) -> anyhow::Result<Vec<f64>> {
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t = Instant::now();
        let out = model.forward(tokens)?;
        let _ = out.into_data();
        times.push(t.elapsed().as_secs_f64());
    }
    Ok(times)
}

fn summary(times: &[f64]) -> serde_json::Value {
    let mut sorted = times.to_vec();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN);
    serde_json::json!({
        "runs_s": times,
        "median_s": median,
        "min_s": sorted.first().copied().unwrap_or(f64::NAN),
    })
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let serve = args.first().is_some_and(|a| a == "serve");
    let runs: usize = if serve {
        0
    } else {
        args.first().map(|a| a.parse()).transpose()?.unwrap_or(7)
    };
    let batch: usize = args.get(1).map(|a| a.parse()).transpose()?.unwrap_or(1);
    let device = Device::default();
    let config = T5Config::flan_t5_large();
    let t0 = Instant::now();
    let model = T5Encoder::from_weights(&config, WeightMap::random(0), &device)?;
    let init_s = t0.elapsed().as_secs_f64();
    // A full 77-token prompt: 76 pieces and </s>, no padding.
    let ids: Vec<u32> = (0..batch * 77)
        .map(|i| {
            if i % 77 == 76 {
                1
            } else {
                3 + (i as u32 * 7919) % 32000
            }
        })
        .collect();
    let tokens = Tokens::new(batch, 77, ids, vec![1; batch * 77])?;
    let _warm = model.forward(&tokens)?.into_data();
    let head = serde_json::json!({
        "encoder": "flan-t5-large shape (24 layers, d 1024, 16 heads, d_ff 2816), random weights",
        "batch": batch,
        "tokens": 77,
        "packed_cpu_kernels": model.uses_cpu_kernels(),
        "init_s": init_s,
    });
    if !serve {
        let mut out = summary(&time_runs(&model, &tokens, runs)?);
        if let (Some(o), Some(h)) = (out.as_object_mut(), head.as_object()) {
            o.extend(h.clone());
        }
        println!("{out}");
        return Ok(());
    }
    println!("{head}");
    for line in std::io::stdin().lock().lines() {
        let n: usize = line?.trim().parse()?;
        println!("{}", summary(&time_runs(&model, &tokens, n)?));
    }
    Ok(())
}
