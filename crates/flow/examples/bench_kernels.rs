//! Times the host-CPU kernels at the paper-size DiT shapes and prints JSON (GFLOP/s).
//!
//! ```text
//! cargo run --release -p flowhoi-flow --example bench_kernels -- [--batch N]
//! ```
//!
//! The packed matmul on the interaction model's products (200 frames, CFG-stacked to 400
//! rows) and the attention of one forward (self-attention over 200 frames, text attention over
//! 77 tokens, 8 heads of 64), so that a profile of `bench_sampler` can be read against what
//! each kernel reaches alone. `--batch N` (default 1) sizes them for a guided batch of `N`
//! sequences (`2N × 200` rows).

use std::time::Instant;

use flowhoi_flow::kernels::{
    AttentionShape, PackedMatrix, attention_rows_into, cross_attention_rows_into, instruction_set,
};

fn fill(n: usize, seed: u32) -> Vec<f32> {
    // A small LCG: the timing does not depend on the values.
    let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        })
        .collect()
}

/// Median seconds of `reps` calls of `f` after one warm-up.
fn time(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[reps / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let batch: usize = args
        .iter()
        .position(|a| a == "--batch")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(1)
        .max(1);
    let reps = if batch > 1 { 11 } else { 51 };
    if !PackedMatrix::available() {
        println!("{{\"error\": \"the packed kernels need AVX-512F or AVX2, and FMA\"}}");
        return;
    }
    let mut rows = vec![format!(
        "{{\"instruction_set\": \"{}\"}}",
        instruction_set().unwrap_or("portable")
    )];
    for (name, m, k, n) in [
        ("qkv", 400 * batch, 512, 1536),
        ("out_proj", 400 * batch, 512, 512),
        ("linear1", 400 * batch, 512, 1024),
        ("linear2", 400 * batch, 1024, 512),
        ("qkv_one_pass", 200 * batch, 512, 1536),
    ] {
        let w = fill(k * n, 1);
        let b = fill(n, 2);
        let x = fill(m * k, 3);
        let p = PackedMatrix::pack(&w, k, n, Some(&b)).expect("shapes match");
        // Into one buffer, as the host forward multiplies (a fresh output would be faulted in
        // page by page on every call).
        let mut out = Vec::new();
        let s = time(reps, || {
            p.matmul_into(&x, &mut out).expect("shapes match");
            std::hint::black_box(&out);
        });
        let gflops = 2.0 * (m * k * n) as f64 / s / 1e9;
        rows.push(format!(
            "{{\"kernel\": \"matmul {name} [{m}x{k}]x[{k}x{n}]\", \"ms\": {:.3}, \"gflop_per_s\": {gflops:.1}}}",
            s * 1e3
        ));
    }
    let (heads, dh, t, s_len, batch) = (8, 64, 200, 77, 2 * batch);
    let inner = heads * dh;
    let qkv = fill(batch * t * 3 * inner, 4);
    let shape = AttentionShape {
        batch,
        len: t,
        heads,
        d_head: dh,
    };
    let mut out = Vec::new();
    let sec = time(reps, || {
        attention_rows_into(&qkv, shape, 0.125, &[], &[], &mut out).expect("shapes match");
        std::hint::black_box(&out);
    });
    let flops = 2.0 * 2.0 * (batch * heads * t * t * dh) as f64;
    rows.push(format!(
        "{{\"kernel\": \"self-attention {batch}x{t} tokens, {heads} heads of {dh}\", \"ms\": {:.3}, \"gflop_per_s\": {:.1}}}",
        sec * 1e3,
        flops / sec / 1e9
    ));
    let q = fill(batch * t * inner, 5);
    let k = fill(heads * s_len * dh, 6);
    let v = fill(heads * s_len * dh, 7);
    let ks = vec![&k[..]; batch];
    let vs = vec![&v[..]; batch];
    let sec = time(reps, || {
        cross_attention_rows_into(&q, &ks, &vs, &[], (heads, dh), 0.125, &mut out)
            .expect("shapes match");
        std::hint::black_box(&out);
    });
    let flops = 2.0 * 2.0 * (batch * heads * t * s_len * dh) as f64;
    rows.push(format!(
        "{{\"kernel\": \"text attention {batch}x{t} queries over {s_len} keys\", \"ms\": {:.3}, \"gflop_per_s\": {:.1}}}",
        sec * 1e3,
        flops / sec / 1e9
    ));
    println!("[\n  {}\n]", rows.join(",\n  "));
}
