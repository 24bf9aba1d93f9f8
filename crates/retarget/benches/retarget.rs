//! Retargeting benchmarks.
//!
//! ```text
//! cargo bench -p flowhoi-retarget --bench retarget
//! cargo run --release -p flowhoi-retarget --example retarget_mano   # JSON report, writes keypoints
//! python3 scripts/compare_dex_retargeting.py                         # dex-retargeting, same keypoints
//! ```
//!
//! Input: the synthetic MANO sequence (embedded hand closing to a fist while the wrist moves),
//! 200 frames, default config (scale 1.6), right Allegro hand.
#![allow(missing_docs, clippy::unwrap_used)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use flowhoi_hoi_repr::Hand;
use flowhoi_retarget::arm::{ArmConfig, ArmIk};
use flowhoi_retarget::{HandRetargeter, RetargetConfig, allegro, synthetic};
use nalgebra::Isometry3;

fn benches(c: &mut Criterion) {
    let frames = 200;
    let targets = synthetic::embedded_open_to_fist(Hand::Right, frames).unwrap();
    let solver = HandRetargeter::new(allegro::right().unwrap(), RetargetConfig::default()).unwrap();
    let tree = solver.hand().tree().clone();

    let mut g = c.benchmark_group("allegro");
    let q = vec![0.3; 16];
    g.bench_function("fk_all_links", |b| {
        b.iter(|| black_box(tree.link_poses(black_box(&q)).unwrap()))
    });
    g.finish();

    let mut g = c.benchmark_group("retarget_200_frames");
    g.sample_size(10);
    g.throughput(Throughput::Elements(frames as u64));
    g.bench_function("whole_trajectory", |b| {
        b.iter(|| black_box(solver.solve_trajectory(black_box(&targets)).unwrap()))
    });
    g.bench_function("streaming", |b| {
        b.iter(|| black_box(solver.solve_streaming(black_box(&targets)).unwrap()))
    });
    g.finish();

    let ik = ArmIk::panda(Isometry3::identity(), ArmConfig::default()).unwrap();
    let home = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
    let near: Vec<f64> = home.iter().map(|v| v + 0.05).collect();
    let target = ik.forward(&near).unwrap();
    let mut g = c.benchmark_group("panda");
    g.bench_function("ik_warm_start", |b| {
        b.iter(|| black_box(ik.solve(black_box(&target), &home).unwrap()))
    });
    g.finish();
}

criterion_group!(group, benches);
criterion_main!(group);
