//! Element-wise math that vectorises: `exp`, `tanh`, `erf` and the GELUs as branch-free
//! polynomials, and the maps and gates applied over rows with them.

use rayon::prelude::*;

use crate::isa::isa;

/// `a·b + c`, fused (one rounding) if `FUSED`. The fused form is one instruction, with half
/// the latency of a multiply and an add, where the calling code is compiled with FMA (the
/// kernels of [`instruction_set`]), but a libm call elsewhere on baseline x86-64; so the
/// public functions below use the plain form, and the kernels' own loops the fused one.
#[inline(always)]
pub(crate) fn madd<const FUSED: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FUSED { a.mul_add(b, c) } else { a * b + c }
}

/// `e^x` in `f32` by Cody–Waite range reduction and a degree-6 polynomial (the Cephes
/// `expf` coefficients): within 2 ulp on `[-87, 88]`, branch-free so that loops over it
/// vectorise. Inputs are clamped to that range.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    exp_with::<false>(x)
}

/// [`exp_f32`], its polynomial and reduction steps fused if `FUSED` (see [`madd`]).
#[inline(always)]
pub(crate) fn exp_with<const FUSED: bool>(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Round to nearest by the 1.5·2²³ trick (|x·log2 e| < 2²² here), not `round()`, which
    // would be a libm call on baseline x86-64 and stop the loop from vectorising.
    const MAGIC: f32 = 12_582_912.0;
    let x0 = x;
    let x = x.clamp(-87.0, 88.0);
    let shifted = madd::<FUSED>(x, LOG2E, MAGIC);
    let n = shifted - MAGIC;
    // The integer `n` is in the low mantissa bits of `shifted` (its ulp is 1): reading it
    // there, rather than by `n as i32` (a saturating cast that LLVM does lane by lane),
    // keeps the whole function in vector registers.
    let ni = (shifted.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    let r = madd::<FUSED>(-n, LN2_LO, madd::<FUSED>(-n, LN2_HI, x));
    let mut p = 1.987_569_1e-4f32;
    p = madd::<FUSED>(p, r, 1.398_199_9e-3);
    p = madd::<FUSED>(p, r, 8.333_452e-3);
    p = madd::<FUSED>(p, r, 4.166_579_6e-2);
    p = madd::<FUSED>(p, r, 1.666_666_5e-1);
    p = madd::<FUSED>(p, r, 5e-1);
    let e = madd::<FUSED>(p * r, r, r) + 1.0;
    let y = e * f32::from_bits((ni.wrapping_add(127) as u32) << 23);
    // Below the clamp (masked attention scores near f32::MIN) the true value is 0 in f32.
    if x0 < -87.0 { 0.0 } else { y }
}

/// `tanh` through [`exp_f32`]: `sign(u) (1 − e) / (1 + e)` with `e = exp(−2|u|)`; absolute
/// error below 2e-7.
#[inline(always)]
pub fn tanh_f32(u: f32) -> f32 {
    let e = exp_f32(-2.0 * u.abs());
    ((1.0 - e) / (1.0 + e)).copysign(u)
}

/// The tanh approximation of GELU (`gelu_new`, T5's activation):
/// `0.5 x (1 + tanh(√(2/π) (x + 0.044715 x³)))`.
#[inline(always)]
pub fn gelu_tanh(x: f32) -> f32 {
    const C: f32 = 0.797_884_6; // √(2/π)
    0.5 * x * (1.0 + tanh_f32(C * (x + 0.044_715 * x * x * x)))
}

/// `erf` by Abramowitz & Stegun 7.1.26 (1.5e-7 in exact arithmetic; below 5e-7 evaluated in
/// `f32`), branch-free.
#[inline(always)]
pub fn erf_f32(x: f32) -> f32 {
    erf_with::<false>(x)
}

/// [`erf_f32`], fused if `FUSED` (see [`madd`]).
#[inline(always)]
pub(crate) fn erf_with<const FUSED: bool>(x: f32) -> f32 {
    let a = x.abs();
    let t = 1.0 / madd::<FUSED>(0.327_591_1, a, 1.0);
    let mut p = 1.061_405_4f32;
    p = madd::<FUSED>(p, t, -1.453_152_1);
    p = madd::<FUSED>(p, t, 1.421_413_8);
    p = madd::<FUSED>(p, t, -0.284_496_72);
    p = madd::<FUSED>(p, t, 0.254_829_6);
    madd::<FUSED>(-(p * t), exp_with::<FUSED>(-a * a), 1.0).copysign(x)
}

/// The exact (erf) GELU, `0.5 x (1 + erf(x / √2))`, through [`erf_f32`].
#[inline(always)]
pub fn gelu_erf(x: f32) -> f32 {
    0.5 * x * (1.0 + erf_f32(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// [`gelu_erf`] with fused multiply-adds (see `madd`): for code compiled with FMA, such as
/// the feed-forward's activation inside the product's tasks ([`Activation`](crate::Activation)), where it runs
/// about twice as fast (a shorter dependency chain per vector). Agrees with [`gelu_erf`] to
/// a few ulp.
#[inline(always)]
pub fn gelu_erf_fused(x: f32) -> f32 {
    0.5 * x * (1.0 + erf_with::<true>(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// Applies `act` to every value, in place, on the rayon pool (vectorised where the CPU has
/// AVX-512F or AVX2).
pub fn map_in_place(buf: &mut [f32], act: impl Fn(f32) -> f32 + Sync) {
    let wide = isa();
    buf.par_chunks_mut(4096)
        .for_each(|c| on_isa!(wide, map(c, &act)));
}

#[inline(always)]
pub(crate) fn map(c: &mut [f32], act: &impl Fn(f32) -> f32) {
    for v in c.iter_mut() {
        *v = act(*v);
    }
}

/// The gated feed-forward input of T5 v1.1, in place over a row-major `[rows, 2·ff]` buffer
/// holding `wi_0 x | wi_1 x` per row: the first `ff` values of each row become
/// `act(wi_0 x) ⊙ wi_1 x`; returns them as `[rows, ff]`. Rows run on the rayon pool.
pub fn gated_rows(buf: &[f32], ff: usize, act: impl Fn(f32) -> f32 + Sync) -> Vec<f32> {
    let rows = if ff == 0 { 0 } else { buf.len() / (2 * ff) };
    let mut out = vec![0.0f32; rows * ff];
    let wide = isa();
    out.par_chunks_mut(ff.max(1))
        .zip(buf.par_chunks(2 * ff.max(1)))
        .for_each(|(o, row)| {
            let (a, g) = row.split_at(ff);
            on_isa!(wide, gate(o, a, g, &act))
        });
    out
}

/// A reduction in 16 interleaved lanes (which vectorises, unlike a strict left fold).
#[inline(always)]
pub(crate) fn lane_reduce(x: &[f32], init: f32, f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut lanes = [init; 16];
    let mut chunks = x.chunks_exact(16);
    for c in &mut chunks {
        for (l, v) in lanes.iter_mut().zip(c) {
            *l = f(*l, *v);
        }
    }
    let mut acc = chunks.remainder().iter().fold(init, |a, v| f(a, *v));
    for l in lanes {
        acc = f(acc, l);
    }
    acc
}

#[inline(always)]
pub(crate) fn gate(o: &mut [f32], a: &[f32], g: &[f32], act: &impl Fn(f32) -> f32) {
    for ((o, a), g) in o.iter_mut().zip(a).zip(g) {
        *o = act(*a) * g;
    }
}
