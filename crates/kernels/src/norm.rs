//! Row normalisations: T5's RMS norm, the layer norm with adaLN modulation, and the gated
//! residual of adaLN-Zero.

use rayon::prelude::*;

use crate::buffers::fit;
use crate::epilogue::NormModulate;
use crate::isa::isa;
use crate::math::lane_reduce;

/// Root-mean-square normalisation of each row of a row-major `[rows, d]` buffer, T5's layer
/// norm: `x / √(mean(x²) + ε) · w`. Rows run on the rayon pool.
pub fn rms_norm_rows(x: &[f32], w: &[f32], eps: f32) -> Vec<f32> {
    let d = w.len().max(1);
    let mut out = vec![0.0f32; x.len()];
    let wide = isa();
    out.par_chunks_mut(d * 16)
        .zip(x.par_chunks(d * 16))
        .for_each(|(o, x)| on_isa!(wide, rms(o, x, w, eps)));
    out
}

#[inline(always)]
pub(crate) fn rms(o: &mut [f32], x: &[f32], w: &[f32], eps: f32) {
    let d = w.len();
    for (o, x) in o.chunks_exact_mut(d).zip(x.chunks_exact(d)) {
        let mut lanes = [0.0f32; 16];
        let mut chunks = x.chunks_exact(16);
        for c in &mut chunks {
            for (l, v) in lanes.iter_mut().zip(c) {
                *l += v * v;
            }
        }
        let tail: f32 = chunks.remainder().iter().map(|v| v * v).sum();
        let ms = (lanes.iter().sum::<f32>() + tail) / d as f32;
        let inv = 1.0 / (ms + eps).sqrt();
        for ((o, x), w) in o.iter_mut().zip(x).zip(w) {
            *o = x * inv * w;
        }
    }
}

/// Layer normalisation of each row of a row-major `[batch·rows, d]` buffer, then the adaLN
/// modulation of its sample: `(LN(x)·γ + β)·(1 + scale_b) + shift_b`, where `shift`, `scale`
/// are `[batch, d]` and `affine` (`γ`, `β`, each `[d]`) is optional (the final layer's norm
/// has none). The variance is the biased one, as in PyTorch's `LayerNorm`. Rows run on the
/// rayon pool.
///
/// Returns `None` if a length does not match.
pub fn norm_modulate_rows(
    x: &[f32],
    d: usize,
    affine: Option<(&[f32], &[f32])>,
    eps: f32,
    shift: &[f32],
    scale: &[f32],
) -> Option<Vec<f32>> {
    let mut out = Vec::new();
    norm_modulate_rows_into(x, d, affine, eps, [shift, scale], &mut out)?;
    Some(out)
}

/// [`norm_modulate_rows`] into `out`, resized to `x.len()` with its allocation kept (see
/// [`PackedMatrix::matmul_into`](crate::PackedMatrix::matmul_into)). Returns `None` (and leaves `out` alone) if a length does
/// not match.
pub fn norm_modulate_rows_into(
    x: &[f32],
    d: usize,
    affine: Option<(&[f32], &[f32])>,
    eps: f32,
    mods: [&[f32]; 2],
    out: &mut Vec<f32>,
) -> Option<()> {
    if d == 0 || !x.len().is_multiple_of(d) {
        return None;
    }
    let norm = NormModulate::new(x.len() / d, d, affine, eps, mods)?;
    fit(out, x.len());
    let wide = isa();
    out.par_chunks_mut(d)
        .zip(x.par_chunks(d))
        .enumerate()
        .for_each(|(r, (o, xr))| norm.row(wide, r, xr, o));
    Some(())
}

#[inline(always)]
pub(crate) fn norm_modulate(
    o: &mut [f32],
    x: &[f32],
    affine: Option<(&[f32], &[f32])>,
    eps: f32,
    shift: &[f32],
    scale: &[f32],
) {
    let n = x.len() as f32;
    let mean = lane_reduce(x, 0.0, |a, b| a + b) / n;
    for (o, x) in o.iter_mut().zip(x) {
        *o = x - mean;
    }
    let var = {
        let mut lanes = [0.0f32; 16];
        let mut chunks = o.chunks_exact(16);
        for c in &mut chunks {
            for (l, v) in lanes.iter_mut().zip(c) {
                *l += v * v;
            }
        }
        let tail: f32 = chunks.remainder().iter().map(|v| v * v).sum();
        (lanes.iter().sum::<f32>() + tail) / n
    };
    let inv = 1.0 / (var + eps).sqrt();
    match affine {
        Some((g, b)) => {
            for ((((o, g), b), sh), sc) in o.iter_mut().zip(g).zip(b).zip(shift).zip(scale) {
                *o = (*o * inv * g + b) * (sc + 1.0) + sh;
            }
        }
        None => {
            for ((o, sh), sc) in o.iter_mut().zip(shift).zip(scale) {
                *o = (*o * inv) * (sc + 1.0) + sh;
            }
        }
    }
}

/// The gated residual of adaLN-Zero, in place: `h += gate_b ⊙ y` for each row of the
/// row-major `[batch·rows, d]` buffers `h` and `y`, with `gate` `[batch, d]`. Rows run on the
/// rayon pool.
///
/// Returns `None` (and leaves `h` alone) if a length does not match.
pub fn add_gated_rows(h: &mut [f32], y: &[f32], gate: &[f32], d: usize) -> Option<()> {
    if d == 0
        || h.len() != y.len()
        || gate.is_empty()
        || !gate.len().is_multiple_of(d)
        || !h.len().is_multiple_of(gate.len())
    {
        return None;
    }
    let rows = h.len() / gate.len();
    h.par_chunks_mut(d)
        .zip(y.par_chunks(d))
        .enumerate()
        .for_each(|(r, (hr, yr))| {
            let b = r / rows;
            add_gated(hr, yr, &gate[b * d..(b + 1) * d]);
        });
    Some(())
}

/// `h += g ⊙ y` over one row (or part of one): the gated residual's arithmetic, shared by
/// [`add_gated_rows`], [`GatedResidual`](crate::GatedResidual) and the host forward's constant text output, so
/// that all give the same bits.
#[inline(always)]
pub fn add_gated(h: &mut [f32], y: &[f32], g: &[f32]) {
    for ((h, y), g) in h.iter_mut().zip(y).zip(g) {
        *h += g * y;
    }
}
