//! Criterion benchmarks of the T5 encoder: the tiny fixture model and a flan-t5-large-sized
//! one (random weights of the real shape), one 77-token prompt each.

#![allow(missing_docs)]

use burn::tensor::Device;
use criterion::{Criterion, criterion_group, criterion_main};
use flowhoi_kernels::weights::WeightMap;
use flowhoi_text::{T5Config, T5Encoder, Tokens};

fn prompt(batch: usize) -> Tokens {
    let ids: Vec<u32> = (0..batch * 77)
        .map(|i| {
            if i % 77 == 76 {
                1
            } else {
                3 + (i as u32 * 7919) % 300
            }
        })
        .collect();
    Tokens::new(batch, 77, ids, vec![1; batch * 77]).unwrap()
}

fn bench(c: &mut Criterion) {
    let device = Device::default();
    let mut g = c.benchmark_group("t5_encoder");
    g.sample_size(10);
    let mut tiny = T5Config::flan_t5_large();
    (
        tiny.vocab_size,
        tiny.d_model,
        tiny.d_kv,
        tiny.d_ff,
        tiny.num_layers,
        tiny.num_heads,
    ) = (384, 64, 16, 96, 2, 4);
    let m = T5Encoder::from_weights(&tiny, WeightMap::random(0), &device).unwrap();
    let t = prompt(1);
    g.bench_function("tiny_77_tokens", |b| {
        b.iter(|| m.forward(&t).unwrap().into_data())
    });
    let m =
        T5Encoder::from_weights(&T5Config::flan_t5_large(), WeightMap::random(0), &device).unwrap();
    g.bench_function("flan_t5_large_77_tokens", |b| {
        b.iter(|| m.forward(&t).unwrap().into_data())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
