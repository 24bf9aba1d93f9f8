//! Times scene encoding of the released-size scene model (gated fusion 1536/768 → 512,
//! Perceiver with 256 latents at D = 512, occupancy ViT 1024 × 6 on 24 × 48 × 48) for 1k, 5k
//! and 25k points, random weights, batch 1, and prints JSON. The fusion and the Perceiver's
//! cross-attention grow linearly with the number of points; the ViT is constant.
//!
//! Then one guided interaction forward (`forward_cfg`, CFG 2.5: the conditional pass with text,
//! scene tokens and global token, the unconditional one with the scene tokens only) on 200
//! frames with 77 text tokens, the per-step cost of a scene-conditioned generation: on the
//! compiled host model ([`SceneHoiDit::compile_host`], `Execution::Host`) and on the burn
//! model (`Execution::Burn`), alternated, median of 7 each.
//!
//! ```text
//! cargo run --release -p flowhoi-flow --example bench_scene
//! ```
#![allow(clippy::unwrap_used, missing_docs)]

use std::time::Instant;

use burn::tensor::{Device, Tensor, TensorData};
use flowhoi_flow::dit::{DitConfig, DitInput, SceneConfig, SceneHoiDit, SceneInputs};
use flowhoi_flow::weights::WeightMap;
use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;

fn main() {
    let device = Device::default();
    let config = SceneConfig::released(DitConfig::flowhoi_interaction());
    let t0 = Instant::now();
    let model = SceneHoiDit::from_weights(&config, WeightMap::random(1), &device).unwrap();
    let load_s = t0.elapsed().as_secs_f64();
    let mut rng = LegacyRandomState::new(2);
    let mut randn = |shape: Vec<usize>| {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| rng.standard_normal() as f32).collect();
        TensorData::new(v, shape)
    };
    let noise: Tensor<4> = Tensor::from_data(randn(vec![1, 24, 48, 48]), &device);
    let occ = noise.greater_elem(1.0).float();
    let t = Instant::now();
    let vit_only = model
        .encode_scene(&SceneInputs {
            occupancy: Some(occ.clone()),
            ..SceneInputs::default()
        })
        .unwrap();
    let _ = vit_only.global().unwrap().clone().into_data();
    let vit_s = t.elapsed().as_secs_f64();
    let mut rows = Vec::new();
    for n in [1_000usize, 5_000, 25_000] {
        let s = SceneInputs {
            spatial: Some(Tensor::from_data(randn(vec![1, n, 1536]), &device)),
            semantic: Some(Tensor::from_data(randn(vec![1, n, 768]), &device)),
            coords: Some(Tensor::from_data(randn(vec![1, n, 3]), &device)),
            mask: None,
            occupancy: None,
        };
        let mut times = Vec::new();
        for _ in 0..3 {
            let t = Instant::now();
            let e = model.encode_scene(&s).unwrap();
            let _ = e.tokens().unwrap().clone().into_data();
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        rows.push(serde_json::json!({"points": n, "median_s": times[1], "per_1k_points_s": times[1] / (n as f64 / 1000.0)}));
    }
    // One guided forward, host path against burn path.
    let scene = model
        .encode_scene(&SceneInputs {
            spatial: Some(Tensor::from_data(randn(vec![1, 1000, 1536]), &device)),
            semantic: Some(Tensor::from_data(randn(vec![1, 1000, 768]), &device)),
            coords: Some(Tensor::from_data(randn(vec![1, 1000, 3]), &device)),
            mask: None,
            occupancy: Some(occ),
        })
        .unwrap();
    let emb = Tensor::<3>::from_data(randn(vec![1, 77, 1024]), &device) * 0.1;
    let x: Tensor<3> = Tensor::from_data(randn(vec![1, 200, 117]), &device);
    let bps = Tensor::<2>::from_data(randn(vec![1, 3072]), &device) * 0.05;
    let text = model.encode_text(emb.clone(), None, false).unwrap();
    let uncond = model.encode_text(emb.clone(), None, true).unwrap();
    let input = DitInput::new(x.clone(), vec![0.5])
        .text(&text)
        .x_start(x.clone())
        .bps(bps.clone());
    let compiled = model.compile_host().unwrap();
    let host_text = compiled.prepare_text(&text).unwrap();
    let host_uncond = compiled.prepare_text(&uncond).unwrap();
    let host_scene = compiled.prepare_scene(&scene).unwrap();
    let host_input = input.clone().with_text(Some(&host_text));
    let time_ms = |f: &dyn Fn() -> Tensor<3>| -> f64 {
        let once = || {
            let t = Instant::now();
            let _ = f().into_data();
            t.elapsed().as_secs_f64() * 1e3
        };
        once();
        once()
    };
    let (mut host, mut burn) = (Vec::new(), Vec::new());
    for _ in 0..7 {
        host.push(time_ms(&|| {
            compiled
                .forward_cfg(&host_input, Some(&host_uncond), Some(&host_scene), &[2.5])
                .unwrap()
        }));
        burn.push(time_ms(&|| {
            model
                .forward_cfg(&input, Some(&uncond), Some(&scene), &[2.5])
                .unwrap()
        }));
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (host, burn) = (median(host), median(burn));
    println!(
        "{}",
        serde_json::json!({
            "model": "released scene widths (D 512, H_s 512, K 256, ViT 1024x6)",
            "load_random_s": load_s,
            "vit_global_token_s": vit_s,
            "points": rows,
            "forward_cfg_ms": {"host": host, "burn": burn, "speedup": burn / host},
        })
    );
}
