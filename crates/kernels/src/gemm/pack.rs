//! Packing: activation rows into 12-row tiles, matrices (or their transposes) into
//! 32-column panels.

use crate::gemm::{Line, MR, NR};

/// One row tile of the activations, `at[kk·12 + r] = x[r·k + kk]` for the (at most 12) rows
/// of `x`.
#[inline(always)]
pub(crate) fn pack_tile(at: &mut [f32], x: &[f32], k: usize) {
    // Eight `k` at a time: every row's eight values are read together, and the 8 × 12 block
    // of `at` they fill is written in order.
    let rows = x.len() / k.max(1);
    let mut kk = 0;
    while kk + 8 <= k {
        let mut block = [[0.0f32; MR]; 8];
        for r in 0..rows {
            let src = &x[r * k + kk..r * k + kk + 8];
            for (j, v) in src.iter().enumerate() {
                block[j][r] = *v;
            }
        }
        for (j, b) in block.iter().enumerate() {
            at[(kk + j) * MR..(kk + j + 1) * MR].copy_from_slice(b);
        }
        kk += 8;
    }
    for kk in kk..k {
        for r in 0..rows {
            at[kk * MR + r] = x[r * k + kk];
        }
    }
}

/// Packs the rows of a `[k, n]` matrix (row `r` at `x[r·stride + col ..][..n]`) into
/// 32-column panels, reusing `panels`. Padding columns keep whatever they held: the kernel
/// computes them but never stores them, and lanes do not mix.
pub(crate) fn pack_rows(
    panels: &mut Vec<Line>,
    x: &[f32],
    (k, n): (usize, usize),
    stride: usize,
    col: usize,
) {
    let n_panels = n.div_ceil(NR);
    if panels.len() < n_panels * k * 2 {
        panels.resize(n_panels * k * 2, Line::default());
    }
    for r in 0..k {
        let row = &x[r * stride + col..r * stride + col + n];
        for p in 0..n_panels {
            let part = &row[p * NR..(p * NR + NR).min(n)];
            let (lo, hi) = part.split_at(part.len().min(16));
            let at = (p * k + r) * 2;
            panels[at].0[..lo.len()].copy_from_slice(lo);
            panels[at + 1].0[..hi.len()].copy_from_slice(hi);
        }
    }
}

/// Packs the transpose of an `[n, k]` matrix (row `j` at `x[j·stride + col ..][..k]`), i.e.
/// the `[k, n]` matrix whose column `j` is that row, into 32-column panels, reusing `panels`.
pub(crate) fn pack_transposed(
    panels: &mut Vec<Line>,
    x: &[f32],
    (k, n): (usize, usize),
    stride: usize,
    col: usize,
) {
    let n_panels = n.div_ceil(NR);
    if panels.len() < n_panels * k * 2 {
        panels.resize(n_panels * k * 2, Line::default());
    }
    for j in 0..n {
        let row = &x[j * stride + col..j * stride + col + k];
        let (p, lane) = (j / NR, j % NR);
        for (r, v) in row.iter().enumerate() {
            panels[(p * k + r) * 2 + lane / 16].0[lane % 16] = *v;
        }
    }
}
