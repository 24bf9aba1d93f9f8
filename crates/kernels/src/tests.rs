//! The kernels against naive products and direct formulas, on every instruction set this CPU
//! has (whichever the process picked) and on the portable code.

use crate::attention::*;
use crate::epilogue::*;
use crate::gemm::*;
use crate::isa::*;
use crate::math::*;
use crate::norm::*;

/// erf in f64 by its Maclaurin series (|x| < 3) or the asymptotic continued fraction.
fn libm_erf(x: f64) -> f64 {
    let a = x.abs();
    let v = if a < 3.0 {
        let mut term = a;
        let mut sum = a;
        for n in 1..200 {
            term *= -a * a / n as f64;
            sum += term / (2 * n + 1) as f64;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    } else {
        // erfc(a) = exp(−a²)/(a√π) · 1/(1 + 1/(2a²)/(1 + 2/(2a²)/(1 + ...)))
        let mut f = 0.0;
        for k in (1..60).rev() {
            f = (k as f64 / 2.0) / (a * a) / (1.0 + f);
        }
        1.0 - (-a * a).exp() / (a * std::f64::consts::PI.sqrt()) / (1.0 + f)
    };
    v.copysign(x)
}

fn naive(x: &[f32], w: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
    let mut y = vec![0.0f32; m * n];
    for i in 0..m {
        for j in 0..n {
            let mut s = 0.0f32;
            for kk in 0..k {
                s = x[i * k + kk].mul_add(w[kk * n + j], s);
            }
            y[i * n + j] = s;
        }
    }
    y
}

/// The instruction sets this CPU has (each is tested, whichever `isa()` picked).
fn detected() -> Vec<Isa> {
    [Isa::AVX512, Isa::AVX2]
        .into_iter()
        .filter(|i| i.detected())
        .collect()
}

#[test]
fn kernel_choice_follows_the_cpu_and_the_request() {
    let widest = detected().first().copied();
    assert_eq!(Isa::choose(None), widest);
    assert_eq!(Isa::choose(Some("")), widest);
    assert_eq!(Isa::choose(Some("avx512")), widest);
    assert_eq!(Isa::choose(Some(" OFF ")), None);
    assert_eq!(Isa::choose(Some("portable")), None);
    let avx2 = Isa::choose(Some("avx2"));
    assert_eq!(avx2.is_some(), Isa::AVX2.detected());
    assert!(avx2.is_none_or(|i| i == Isa::AVX2));
    assert_eq!(PackedMatrix::available(), isa().is_some());
    assert_eq!(instruction_set(), isa().map(Isa::name));
}

#[test]
fn matches_the_naive_product_on_ragged_shapes() {
    let isas = detected();
    if isas.is_empty() {
        return;
    }
    let mut s = 1u32;
    let mut rnd = || {
        s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
    };
    let mut reused = vec![f32::NAN; 7];
    for &(m, k, n) in &[
        (1, 1, 1),
        (5, 7, 33),
        (12, 16, 32),
        (13, 40, 70),
        (77, 64, 96),
        (25, 3, 129),
        (30, 300, 65),
        // Several row blocks (of `block_tiles(k)` tiles of 12 rows), the last one partial.
        (2 * MC_TILES * MR + 31, 130, 70),
        (3 * block_tiles(1030) * MR + 5, 1030, 40),
    ] {
        let x: Vec<f32> = (0..m * k).map(|_| rnd()).collect();
        let w: Vec<f32> = (0..k * n).map(|_| rnd()).collect();
        let b: Vec<f32> = (0..n).map(|_| rnd()).collect();
        let p = PackedMatrix::pack(&w, k, n, Some(&b)).unwrap();
        let mut want = naive(&x, &w, m, k, n);
        for row in want.chunks_exact_mut(n) {
            for (v, bb) in row.iter_mut().zip(&b) {
                *v += bb;
            }
        }
        let ys: Vec<Vec<f32>> = isas
            .iter()
            .map(|&i| {
                let mut y = vec![f32::NAN; 3];
                p.matmul_on(i, &x, &mut y, &(), &()).unwrap();
                y
            })
            .collect();
        for (y, isa) in ys.iter().zip(&isas) {
            for (i, (g, e)) in y.iter().zip(&want).enumerate() {
                assert!(
                    (g - e).abs() <= 1e-5,
                    "{isa:?} ({m},{k},{n})[{i}]: {g} vs {e}"
                );
            }
            // Every instruction set sums in the same order: the same bits.
            assert_eq!(y, &ys[0], "{isa:?} vs {:?} ({m},{k},{n})", isas[0]);
        }
        assert_eq!(p.matmul(&x), isa().map(|_| ys[0].clone()));
        // Into a buffer that still holds the previous shape's product (longer or shorter):
        // the same result, nothing stale left.
        if let Some(i) = isa() {
            assert_eq!(p.matmul_on(i, &x, &mut reused, &(), &()), Some(()));
            assert_eq!(reused, ys[0], "reused buffer ({m},{k},{n})");
        }
    }
}

#[test]
fn finishing_in_the_tasks_equals_a_pass_after() {
    if isa().is_none() {
        return;
    }
    let mut s = 7u32;
    let mut rnd = || {
        s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
    };
    // Several row blocks and panel runs; two samples of 150 rows each.
    let (m, k, n) = (300, 200, 70);
    let x: Vec<f32> = (0..m * k).map(|_| rnd()).collect();
    let w: Vec<f32> = (0..k * n).map(|_| rnd()).collect();
    let b: Vec<f32> = (0..n).map(|_| rnd()).collect();
    let gate: Vec<f32> = (0..2 * n).map(|_| rnd()).collect();
    let h0: Vec<f32> = (0..m * n).map(|_| rnd()).collect();
    let p = PackedMatrix::pack(&w, k, n, Some(&b)).unwrap();
    let y = p.matmul(&x).unwrap();

    let mut act = Vec::new();
    p.matmul_finish(&x, &mut act, &Activation(gelu_erf))
        .unwrap();
    let mut want = y.clone();
    map_in_place(&mut want, gelu_erf);
    assert_eq!(act, want);

    let (mut h, mut out) = (h0.clone(), Vec::new());
    let g = GatedResidual::new(&mut h, &gate, n).unwrap();
    p.matmul_finish(&x, &mut out, &g).unwrap();
    let mut want = h0.clone();
    add_gated_rows(&mut want, &y, &gate, n).unwrap();
    assert_eq!(h, want);
    assert_eq!(out, y);

    // Shapes that do not fit are refused, and `h` is left alone.
    let mut h = h0.clone();
    assert!(GatedResidual::new(&mut h, &gate[1..], n).is_none());
    let g = GatedResidual::new(&mut h, &gate, n).unwrap();
    assert!(p.matmul_finish(&x[k..], &mut out, &g).is_none());
    assert_eq!(h, h0);

    // The layer norm and modulation in the packing tasks: the same bits as the pass
    // before the product, with and without the affine part, with a finish after.
    let (shift, scale): (Vec<f32>, Vec<f32>) = (0..2 * k).map(|_| (rnd(), rnd())).unzip();
    let (gamma, beta): (Vec<f32>, Vec<f32>) = (0..k).map(|_| (rnd() + 1.0, rnd())).unzip();
    for affine in [None, Some((&gamma[..], &beta[..]))] {
        let u = norm_modulate_rows(&x, k, affine, 1e-5, &shift, &scale).unwrap();
        let prep = NormModulate::new(m, k, affine, 1e-5, [&shift, &scale]).unwrap();
        let mut fused = Vec::new();
        p.matmul_fused(&x, &mut fused, &prep, &Activation(gelu_erf))
            .unwrap();
        let mut want = p.matmul(&u).unwrap();
        map_in_place(&mut want, gelu_erf);
        assert_eq!(fused, want);
    }
    // An input that does not fit the norm's rows or width is refused.
    assert!(NormModulate::new(m, k, None, 1e-5, [&shift, &scale[1..]]).is_none());
    let prep = NormModulate::new(m - 2, k, None, 1e-5, [&shift, &scale]).unwrap();
    assert!(p.matmul_fused(&x, &mut out, &prep, &()).is_none());
}

#[test]
fn fast_tanh_and_gelu_match_libm() {
    let mut worst = 0f32;
    for i in -200_000..=200_000 {
        let u = i as f32 * 1e-4;
        worst = worst.max((tanh_f32(u) - u.tanh()).abs());
        let g = 0.5 * u * (1.0 + (0.797_884_6 * (u + 0.044_715 * u * u * u)).tanh());
        assert!((gelu_tanh(u) - g).abs() <= 2e-6 * u.abs().max(1.0), "{u}");
    }
    assert!(worst < 2e-7, "{worst}");
    for u in [-100.0f32, -10.0, 10.0, 100.0, 0.0] {
        assert_eq!(tanh_f32(u), u.tanh());
    }
    assert!((exp_f32(1.0) - std::f32::consts::E).abs() < 1e-6);
    let (mut worst_erf, mut worst_fused) = (0f64, 0f64);
    for i in -100_000..=100_000 {
        let x = i as f32 * 1e-4;
        // erf from the complementary series is not in std; compare the GELU through f64.
        let want = libm_erf(f64::from(x));
        worst_erf = worst_erf.max((f64::from(erf_f32(x)) - want).abs());
        worst_fused = worst_fused.max((f64::from(erf_with::<true>(x)) - want).abs());
        // The fused GELU is the plain one to rounding (of erf's few ulp near 1, which
        // `1 + erf` keeps absolute as x → −∞).
        let (plain, fused) = (gelu_erf(x), gelu_erf_fused(x));
        assert!(
            (plain - fused).abs() <= 4e-7 * x.abs().max(1.0),
            "{x}: {plain} vs {fused}"
        );
        let e = -x.abs() * 40.0;
        let (ep, ef) = (exp_f32(e), exp_with::<true>(e));
        assert!(
            (ep - ef).abs() <= 4.0 * f32::EPSILON * ep,
            "exp({e}): {ep} vs {ef}"
        );
    }
    assert!(worst_erf < 5e-7, "{worst_erf}");
    assert!(worst_fused < 5e-7, "{worst_fused}");
    let mut v = vec![-1.0f32, 0.0, 2.0];
    map_in_place(&mut v, gelu_erf);
    assert!((v[0] + 0.158_655_25).abs() < 1e-6 && v[1] == 0.0 && (v[2] - 1.954_499_7).abs() < 1e-6);
    let g = gated_rows(&[1.0, 2.0, 3.0, 4.0], 2, |x| x);
    assert_eq!(g, vec![3.0, 8.0]);
}

#[test]
fn host_norm_and_attention_match_direct_formulas() {
    let mut st = 7u32;
    let mut rnd = || {
        st = st.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (st >> 8) as f32 / (1u32 << 24) as f32 - 0.5
    };
    let (rows, d) = (37, 24);
    let x: Vec<f32> = (0..rows * d).map(|_| rnd()).collect();
    let w: Vec<f32> = (0..d).map(|_| 1.0 + rnd()).collect();
    let y = rms_norm_rows(&x, &w, 1e-6);
    for r in 0..rows {
        let row = &x[r * d..(r + 1) * d];
        let ms: f64 = row.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>() / d as f64;
        for c in 0..d {
            let want = f64::from(row[c]) / (ms + 1e-6).sqrt() * f64::from(w[c]);
            assert!((f64::from(y[r * d + c]) - want).abs() < 1e-5, "{r},{c}");
        }
    }
    let (b, s, h, dh) = (2, 70, 3, 85);
    let inner = h * dh;
    let qkv: Vec<f32> = (0..b * s * 3 * inner).map(|_| rnd()).collect();
    let bias: Vec<f32> = (0..h * s * s).map(|_| rnd()).collect();
    let mut kb = vec![0.0f32; b * s];
    kb[s + 7] = f32::MIN; // a padding key in sample 1
    kb[s + 8] = f32::MIN;
    let shape = AttentionShape {
        batch: b,
        len: s,
        heads: h,
        d_head: dh,
    };
    let out = attention_rows(&qkv, shape, 0.5, &bias, &kb).unwrap();
    // Into buffers holding something else, longer and shorter: the same result.
    for len in [3, out.len() + 9] {
        let mut stale = vec![f32::NAN; len];
        attention_rows_into(&qkv, shape, 0.5, &bias, &kb, &mut stale).unwrap();
        assert_eq!(stale, out);
    }
    for bb in 0..b {
        for hh in 0..h {
            for i in 0..s {
                let q = |i: usize, c: usize| f64::from(qkv[(bb * s + i) * 3 * inner + hh * dh + c]);
                let k = |j: usize, c: usize| {
                    f64::from(qkv[(bb * s + j) * 3 * inner + inner + hh * dh + c])
                };
                let v = |j: usize, c: usize| {
                    f64::from(qkv[(bb * s + j) * 3 * inner + 2 * inner + hh * dh + c])
                };
                let keys: Vec<usize> = (0..s).filter(|&j| kb[bb * s + j] == 0.0).collect();
                let sc: Vec<f64> = keys
                    .iter()
                    .map(|&j| {
                        0.5 * (0..dh).map(|c| q(i, c) * k(j, c)).sum::<f64>()
                            + f64::from(bias[(hh * s + i) * s + j])
                    })
                    .collect();
                let m = sc.iter().cloned().fold(f64::MIN, f64::max);
                let z: f64 = sc.iter().map(|x| (x - m).exp()).sum();
                for c in 0..dh {
                    let want: f64 = keys
                        .iter()
                        .zip(&sc)
                        .map(|(&j, x)| (x - m).exp() / z * v(j, c))
                        .sum();
                    let got = f64::from(out[(bb * s + i) * inner + hh * dh + c]);
                    assert!(
                        (got - want).abs() < 1e-5,
                        "{bb},{hh},{i},{c}: {got} vs {want}"
                    );
                }
            }
        }
    }
    assert!(attention_rows(&qkv[1..], shape, 1.0, &bias, &kb).is_none());
    // Empty bias slices mean no bias: the same as explicit zeros.
    let zeros = attention_rows(&qkv, shape, 0.5, &vec![0.0; h * s * s], &vec![0.0; b * s]);
    assert_eq!(attention_rows(&qkv, shape, 0.5, &[], &[]), zeros);
    assert!(attention_rows(&qkv, shape, 0.5, &[0.0; 3], &[]).is_none());
}

/// A deterministic stream of values in [-0.5, 0.5).
fn stream(seed: u32) -> impl FnMut() -> f32 {
    let mut st = seed;
    move || {
        st = st.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (st >> 8) as f32 / (1u32 << 24) as f32 - 0.5
    }
}

#[test]
fn cross_attention_matches_the_direct_formula() {
    let mut rnd = stream(11);
    let (h, dh, n_q) = (3, 37, 29);
    let inner = h * dh;
    // Two samples with different numbers of keys; sample 0 has two padded keys.
    let keys = [19usize, 40];
    let q: Vec<f32> = (0..2 * n_q * inner).map(|_| rnd()).collect();
    let k: Vec<Vec<f32>> = keys
        .iter()
        .map(|&n| (0..h * n * dh).map(|_| rnd()).collect())
        .collect();
    let v: Vec<Vec<f32>> = keys
        .iter()
        .map(|&n| (0..h * n * dh).map(|_| rnd()).collect())
        .collect();
    let mut kb0 = vec![0.0f32; keys[0]];
    kb0[3] = -1e30;
    kb0[18] = -1e30;
    let kb: Vec<&[f32]> = vec![&kb0, &[]];
    let ks: Vec<&[f32]> = k.iter().map(|x| &x[..]).collect();
    let vs: Vec<&[f32]> = v.iter().map(|x| &x[..]).collect();
    let out = cross_attention_rows(&q, &ks, &vs, &kb, (h, dh), 0.3).unwrap();
    let mut stale = vec![f32::NAN; out.len() + 5];
    cross_attention_rows_into(&q, &ks, &vs, &kb, (h, dh), 0.3, &mut stale).unwrap();
    assert_eq!(stale, out);
    for b in 0..2 {
        let n_k = keys[b];
        for hh in 0..h {
            for i in 0..n_q {
                let live: Vec<usize> = (0..n_k).filter(|&j| b != 0 || kb0[j] == 0.0).collect();
                let sc: Vec<f64> = live
                    .iter()
                    .map(|&j| {
                        0.3 * (0..dh)
                            .map(|c| {
                                f64::from(q[(b * n_q + i) * inner + hh * dh + c])
                                    * f64::from(k[b][(hh * n_k + j) * dh + c])
                            })
                            .sum::<f64>()
                    })
                    .collect();
                let m = sc.iter().cloned().fold(f64::MIN, f64::max);
                let z: f64 = sc.iter().map(|x| (x - m).exp()).sum();
                for c in 0..dh {
                    let want: f64 = live
                        .iter()
                        .zip(&sc)
                        .map(|(&j, x)| (x - m).exp() / z * f64::from(v[b][(hh * n_k + j) * dh + c]))
                        .sum();
                    let got = f64::from(out[(b * n_q + i) * inner + hh * dh + c]);
                    assert!(
                        (got - want).abs() < 1e-5,
                        "{b},{hh},{i},{c}: {got} vs {want}"
                    );
                }
            }
        }
    }
    // Mismatched lengths are `None`.
    assert!(cross_attention_rows(&q[1..], &ks, &vs, &kb, (h, dh), 0.3).is_none());
    assert!(cross_attention_rows(&q, &ks, &vs[..1], &kb, (h, dh), 0.3).is_none());
    assert!(cross_attention_rows(&q, &ks, &vs, &kb[..1], (h, dh), 0.3).is_none());
    let short = [0.0f32; 5];
    assert!(cross_attention_rows(&q, &ks, &vs, &[&short, &[]], (h, dh), 0.3).is_none());
}

#[test]
fn packed_and_portable_attention_agree() {
    for isa in detected() {
        packed_and_portable_attention_agree_on(isa);
    }
}

fn packed_and_portable_attention_agree_on(isa: Isa) {
    let mut rnd = stream(5);
    let (n_q, n_k, dh) = (45, 77, 64);
    let q: Vec<f32> = (0..n_q * 2 * dh).map(|_| rnd()).collect();
    let kv: Vec<f32> = (0..n_k * 2 * dh).map(|_| rnd()).collect();
    let kb: Vec<f32> = (0..n_k)
        .map(|j| if j % 9 == 4 { -1e30 } else { 0.0 })
        .collect();
    fn view(data: &[f32], stride: usize, col: usize) -> HeadRows<'_> {
        HeadRows { data, stride, col }
    }
    let mut portable = vec![0.0f32; n_q * dh];
    let mut packed = vec![0.0f32; n_q * dh];
    let args = (
        view(&q, 2 * dh, dh),
        view(&kv, 2 * dh, 0),
        view(&kv, 2 * dh, dh),
    );
    attend(
        &mut portable,
        args.0,
        args.1,
        args.2,
        (n_q, n_k),
        dh,
        0.125,
        &[],
        &kb,
    );
    attend_packed(
        isa,
        &mut packed,
        args.0,
        args.1,
        args.2,
        (n_q, n_k),
        dh,
        0.125,
        &[],
        &kb,
    )
    .unwrap();
    let worst = portable
        .iter()
        .zip(&packed)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        worst < 1e-6,
        "portable and packed ({isa:?}) attention differ by {worst}"
    );
    // A buffer too short for its stride is refused, not read past.
    let short = HeadRows {
        data: &kv[..10],
        stride: 2 * dh,
        col: 0,
    };
    assert!(
        attend_packed(
            isa,
            &mut packed,
            args.0,
            short,
            args.2,
            (n_q, n_k),
            dh,
            1.0,
            &[],
            &[]
        )
        .is_none()
    );
}

#[test]
fn norm_modulate_and_gated_residual_match_direct_formulas() {
    let mut rnd = stream(3);
    let (batch, rows, d) = (2, 13, 40);
    let x: Vec<f32> = (0..batch * rows * d).map(|_| 3.0 * rnd() + 1.0).collect();
    let g: Vec<f32> = (0..d).map(|_| 1.0 + rnd()).collect();
    let be: Vec<f32> = (0..d).map(|_| rnd()).collect();
    let shift: Vec<f32> = (0..batch * d).map(|_| rnd()).collect();
    let scale: Vec<f32> = (0..batch * d).map(|_| rnd()).collect();
    for affine in [Some((&g[..], &be[..])), None] {
        let y = norm_modulate_rows(&x, d, affine, 1e-5, &shift, &scale).unwrap();
        let mut stale = vec![f32::NAN; 2];
        norm_modulate_rows_into(&x, d, affine, 1e-5, [&shift, &scale], &mut stale).unwrap();
        assert_eq!(stale, y);
        for r in 0..batch * rows {
            let b = r / rows;
            let row: Vec<f64> = x[r * d..(r + 1) * d]
                .iter()
                .map(|v| f64::from(*v))
                .collect();
            let mean = row.iter().sum::<f64>() / d as f64;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / d as f64;
            for c in 0..d {
                let mut n = (row[c] - mean) / (var + 1e-5).sqrt();
                if affine.is_some() {
                    n = n * f64::from(g[c]) + f64::from(be[c]);
                }
                let want = n * (1.0 + f64::from(scale[b * d + c])) + f64::from(shift[b * d + c]);
                let got = f64::from(y[r * d + c]);
                assert!((got - want).abs() < 1e-5, "{r},{c}: {got} vs {want}");
            }
        }
    }
    assert!(norm_modulate_rows(&x[1..], d, None, 1e-5, &shift, &scale).is_none());
    assert!(norm_modulate_rows(&x, d, Some((&g[1..], &be[1..])), 1e-5, &shift, &scale).is_none());
    assert!(norm_modulate_rows(&x, d, None, 1e-5, &shift, &scale[1..]).is_none());

    let mut h = x.clone();
    let y: Vec<f32> = (0..x.len()).map(|_| rnd()).collect();
    add_gated_rows(&mut h, &y, &shift, d).unwrap();
    for (i, got) in h.iter().enumerate() {
        let b = i / (rows * d);
        assert_eq!(*got, x[i] + shift[b * d + i % d] * y[i]);
    }
    let before = h.clone();
    assert!(add_gated_rows(&mut h, &y[1..], &shift, d).is_none());
    assert!(add_gated_rows(&mut h, &y, &shift[1..], d).is_none());
    assert_eq!(h, before);
}

#[test]
fn rejects_mismatched_lengths() {
    assert!(PackedMatrix::pack(&[0.0; 5], 2, 3, None).is_none());
    assert!(PackedMatrix::pack(&[0.0; 6], 2, 3, Some(&[0.0; 2])).is_none());
    let p = PackedMatrix::pack(&[0.0; 6], 2, 3, None).unwrap();
    assert!(p.matmul(&[0.0; 3]).is_none());
}
