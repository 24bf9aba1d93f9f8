//! Times the full two-stage, 50-step generation at the paper sizes and prints JSON.
//!
//! ```text
//! cargo run --release -p flowhoi-flow --example bench_sampler -- [--batch N] [--cfg S] [--steps N] [--reps N] [--warmup N] [--execution burn|host] [--burn-only]
//! ```
//!
//! The generation runs `--warmup` times (default 1) untimed, then `--reps` times (default 3);
//! `median_s` is the median of those (`--reps 1 --warmup 0` for one 50-step run of a batch of
//! 16, which takes minutes on two cores).
//!
//! Grasp DiT d = 256 / ff 512 / 8 layers on 50 × 108 frames; interaction DiT d = 512 / ff 1024 /
//! 8 layers on 200 × 117 frames; 77 text tokens of 1024; BPS 3072; random weights (timing does
//! not depend on them). FLOPs are counted analytically (2 per multiply-add of every matmul), so
//! GFLOP/s is comparable with `scripts/bench_sampler_torch.py`.

use std::time::Instant;

use burn::tensor::{Device, Tensor, TensorData};
use flowhoi_flow::dit::{DitConfig, DitInput, Execution, HoiDit, HostDit};
use flowhoi_flow::pipeline::{GenerationConfig, GenerationNoise, GenerationRequest, generate};
use flowhoi_flow::weights::WeightMap;
use flowhoi_hoi_repr::normalize::Normalizer;
use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;

const TOKENS: usize = 77;

/// Multiply-adds of one DiT forward on `batch` sequences of `frames` frames, ×2 for FLOPs.
/// With cached text keys/values the cross-attention K/V projections are not repeated; without
/// `text_attention` (the unconditional pass on the host path, whose text context is uniform)
/// the query projection, the attention and its output projection are not run either.
fn forward_flops(
    c: &DitConfig,
    batch: usize,
    frames: usize,
    cached_kv: bool,
    text_attention: bool,
) -> f64 {
    let (d, ff, t, s) = (
        c.latent_dim as f64,
        c.ff_size as f64,
        frames as f64,
        TOKENS as f64,
    );
    let per_layer = t * d * 3.0 * d          // self-attention in-projection
        + 2.0 * t * t * d                     // scores and weighted sum
        + t * d * d                           // self-attention out-projection
        + if text_attention { t * d * d + 2.0 * t * s * d + t * d * d } else { 0.0 } // cross query, scores and sum, out-projection
        + if cached_kv { 0.0 } else { 2.0 * s * d * d } // cross-attention keys/values
        + 2.0 * t * d * ff                    // feed-forward
        + 9.0 * d * d; // modulation
    let embed =
        t * c.input_width() as f64 * d + t * d * c.n_feats as f64 + 2.0 * d * d + 2.0 * d * d;
    let bps = if c.use_bps {
        c.bps_dim as f64 * 512.0 + 512.0 * c.bps_hidden as f64
    } else {
        0.0
    };
    2.0 * batch as f64 * (c.layers as f64 * per_layer + embed + bps)
}

fn arg(name: &str, default: f64) -> f64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() -> anyhow::Result<()> {
    let batch = arg("--batch", 1.0) as usize;
    let cfg = arg("--cfg", 2.5) as f32;
    let steps = arg("--steps", 50.0) as usize;
    let reps = (arg("--reps", 3.0) as usize).max(1);
    let warmup = arg("--warmup", 1.0) as usize;
    let device = Device::default();
    let gc = DitConfig::flowhoi_grasp();
    let ic = DitConfig::flowhoi_interaction();
    let grasp = HoiDit::from_weights(&gc, WeightMap::random(1), &device)?;
    let inter = HoiDit::from_weights(&ic, WeightMap::random(2), &device)?;
    // `--execution burn|host` (default: the faster one that applies here); `--burn-only` is
    // `--execution burn`.
    let args: Vec<String> = std::env::args().collect();
    let execution = match args.iter().position(|a| a == "--execution") {
        Some(i) => args.get(i + 1).map_or("", String::as_str).parse()?,
        None if args.iter().any(|a| a == "--burn-only") => Execution::Burn,
        None => Execution::auto(&device),
    };
    let t0 = Instant::now();
    let compiled = match execution {
        Execution::Host => Some((grasp.compile_host()?, inter.compile_host()?)),
        Execution::Burn => None,
    };
    let compile_s = t0.elapsed().as_secs_f64();
    let mut rng = LegacyRandomState::new(3);
    let mut randn = |n: usize, s: f64| -> Vec<f32> {
        (0..n).map(|_| (rng.standard_normal() * s) as f32).collect()
    };
    let emb: Tensor<3> = Tensor::from_data(
        TensorData::new(randn(batch * TOKENS * 1024, 0.1), [batch, TOKENS, 1024]),
        &device,
    );
    let bps: Tensor<2> = Tensor::from_data(
        TensorData::new(randn(batch * 3072, 0.05), [batch, 3072]),
        &device,
    );
    let keyframes: Tensor<3> = Tensor::from_data(
        TensorData::new(randn(batch * 2 * 117, 0.3), [batch, 2, 117]),
        &device,
    );
    let inter_t = Normalizer::new(&vec![0.0; 117], &vec![0.25; 117], (1.0, 0.0))?;
    let grasp_t = inter_t.subset(0..108)?;
    let mut config = GenerationConfig::paper();
    config.steps = steps;
    config.grasp_cfg = cfg;
    config.interaction_cfg = cfg;
    let noise = GenerationNoise::from_seed(4, batch, 200, &device);

    let run = || -> anyhow::Result<f64> {
        let start = Instant::now();
        let g_text = (
            grasp.encode_text(emb.clone(), None, false)?,
            grasp.encode_text(emb.clone(), None, true)?,
        );
        let i_text = (
            inter.encode_text(emb.clone(), None, false)?,
            inter.encode_text(emb.clone(), None, true)?,
        );
        let request = GenerationRequest {
            keyframes: flowhoi_flow::pipeline::Keyframes::Raw(keyframes.clone()),
            grasp_text: (&g_text.0, &g_text.1),
            interaction_text: (&i_text.0, &i_text.1),
            bps: bps.clone(),
            interaction_guidance: None,
        };
        let out = match &compiled {
            Some((g, i)) => generate(g, i, &grasp_t, &inter_t, &config, &request, &noise)?,
            None => generate(
                &grasp, &inter, &grasp_t, &inter_t, &config, &request, &noise,
            )?,
        };
        std::hint::black_box(out);
        Ok(start.elapsed().as_secs_f64())
    };
    for _ in 0..warmup {
        run()?;
    }
    let times: Vec<f64> = (0..reps).map(|_| run()).collect::<anyhow::Result<_>>()?;
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[reps / 2];
    // One guided forward (conditional and unconditional pass) of each model alone.
    let mut forward_s = |model: &HoiDit,
                         host: Option<&HostDit>,
                         frames: usize,
                         feats: usize|
     -> anyhow::Result<f64> {
        let text = model.encode_text(emb.clone(), None, false)?;
        let uncond = model.encode_text(emb.clone(), None, true)?;
        let x: Tensor<3> = Tensor::from_data(
            TensorData::new(randn(batch * frames * feats, 1.0), [batch, frames, feats]),
            &device,
        );
        let mut input = DitInput::new(x.clone(), vec![0.5; batch]).text(&text);
        if model.config.use_pose_cond {
            input = input.x_start(x);
        }
        if model.config.use_bps {
            input = input.bps(bps.clone());
        }
        let scales = vec![cfg; batch];
        let host = match host {
            Some(h) => Some((h, h.prepare_text(&text)?, h.prepare_text(&uncond)?)),
            None => None,
        };
        let once = || -> anyhow::Result<f64> {
            let start = Instant::now();
            match &host {
                Some((h, c, u)) => std::hint::black_box(h.forward_cfg(
                    &input.clone().with_text(Some(c)),
                    Some(u),
                    &scales,
                )?),
                None => std::hint::black_box(model.forward_cfg(&input, Some(&uncond), &scales)?),
            };
            Ok(start.elapsed().as_secs_f64())
        };
        once()?;
        let mut t: Vec<f64> = (0..7).map(|_| once()).collect::<anyhow::Result<_>>()?;
        t.sort_by(f64::total_cmp);
        Ok(t[3])
    };
    let grasp_forward_s = forward_s(&grasp, compiled.as_ref().map(|c| &c.0), 50, 108)?;
    let inter_forward_s = forward_s(&inter, compiled.as_ref().map(|c| &c.1), 200, 117)?;
    // Executed work: the conditional pass in full, the unconditional one without text
    // attention on the host path; PyTorch's (released-style) work: both in full, uncached.
    let host = execution == Execution::Host;
    let pass = |c: &DitConfig, frames: usize, cached: bool, full: bool| {
        forward_flops(c, batch, frames, cached, true)
            + if cfg == 1.0 {
                0.0
            } else {
                forward_flops(c, batch, frames, cached, full)
            }
    };
    let one_forward_flops = pass(&ic, 200, true, !host);
    let flops = steps as f64 * (pass(&gc, 50, true, !host) + pass(&ic, 200, true, !host));
    let flops_uncached = steps as f64 * (pass(&gc, 50, false, true) + pass(&ic, 200, false, true));
    println!(
        "{{\"backend\": \"flex\", \"execution\": \"{execution}\", \"compile_s\": {compile_s:.3}, \"instruction_set\": \"{}\", \"batch\": {batch}, \"steps\": {steps}, \"cfg\": {cfg}, \"median_s\": {median:.3}, \
         \"per_sequence_s\": {:.3}, \"times_s\": {times:?}, \"gflop_executed\": {:.1}, \"gflop_uncached_equivalent\": {:.1}, \
         \"gflop_per_s\": {:.1}, \"grasp_forward_cfg_ms\": {:.1}, \"interaction_forward_cfg_ms\": {:.1}, \"interaction_forward_gflop_per_s\": {:.1}}}",
        flowhoi_flow::kernels::instruction_set().unwrap_or("portable"),
        median / batch as f64,
        flops / 1e9,
        flops_uncached / 1e9,
        flops / 1e9 / median,
        grasp_forward_s * 1e3,
        inter_forward_s * 1e3,
        one_forward_flops / 1e9 / inter_forward_s
    );
    Ok(())
}
