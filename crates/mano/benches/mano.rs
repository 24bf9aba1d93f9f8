//! MANO forward-kinematics benchmarks.
//!
//! ```text
//! cargo bench -p flowhoi-mano --bench mano
//! python3 scripts/compare_smplx_speed.py     # the smplx side, same model and inputs
//! ```
//!
//! Runs on the MANO-format fixture model (`tests/fixtures/MANO_RIGHT.pkl`: dense, non-zero
//! pose blend shapes, like the official file), PCA 24, `flat_hand_mean = true` (GRAB).
#![allow(missing_docs, clippy::unwrap_used)]

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use flowhoi_hoi_repr::Hand;
use flowhoi_mano::load::LoadOptions;
use flowhoi_mano::{HandModel, HandParams, HandPose};
use nalgebra::Vector3;

fn params(i: usize) -> HandParams {
    let s = i as f32 * 0.01;
    let pca: Vec<f32> = (0..24)
        .map(|k| ((k as f32 * 0.37 + s).sin()) * 0.8)
        .collect();
    HandParams::new(HandPose::Pca(pca))
        .flat_hand_mean(true)
        .global_orient(Vector3::new(0.3 + s, -0.2, 0.5))
        .transl(Vector3::new(0.1, 0.2 + s, 0.8))
}

fn forward(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/MANO_RIGHT.pkl");
    let model = HandModel::from_pkl(path, Hand::Right, &LoadOptions::default()).unwrap();
    let one = params(0);
    let seq: Vec<HandParams> = (0..200).map(params).collect();
    let mut g = c.benchmark_group("mano_forward");
    g.bench_function("batch1_pca24", |b| {
        b.iter(|| model.forward(black_box(&one)).unwrap())
    });
    g.throughput(Throughput::Elements(200));
    g.bench_function("batch200_pca24", |b| {
        b.iter(|| model.forward_batch(black_box(&seq)).unwrap())
    });
    g.finish();
    c.bench_function("mano_load_pkl", |b| {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/MANO_RIGHT.pkl");
        b.iter(|| HandModel::from_pkl(&path, Hand::Right, &LoadOptions::default()).unwrap())
    });
}

criterion_group!(benches, forward);
criterion_main!(benches);
