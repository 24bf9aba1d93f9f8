//! The matrix product for constant weights, `y = x W (+ b)` with `W` packed once
//! ([`PackedMatrix`]), and the head-sized products of attention (`panel_product`).

pub(crate) mod microkernel;
pub(crate) mod pack;

use rayon::prelude::*;

use crate::buffers::{PREPARE_SCRATCH, SharedOut, TILE_SCRATCH, fit, with_scratch};
use crate::epilogue::{Finish, Prepare};
use crate::isa::{Isa, isa};
use microkernel::{Rows, Tile, tile};
use pack::pack_tile;

/// Columns per panel (two 16-lane vectors).
pub(crate) const NR: usize = 32;
/// Rows per register tile (24 accumulators).
pub(crate) const MR: usize = 12;
/// Depth of one pass over a panel: a 128 × 32 block of it (16 KB) stays in L1 while every
/// row tile uses it.
pub(crate) const KC: usize = 128;
/// At most this many row tiles per task of [`PackedMatrix::matmul`] (without row blocks,
/// 6400 rows — a guided batch of 16 — streamed the whole activation matrix from memory once
/// per panel).
pub(crate) const MC_TILES: usize = 16;
/// Bytes of packed activations per row block: a task passes every one of its panels over
/// its block, so the block (all of `k`) must stay in L2 between panels. 192 KB leaves room
/// for the panels and the output in a 512 KB L2 (Zen 3); measured there (`bench_kernels`,
/// median of six alternated runs), a block of 16 tiles (384 KB at `k = 512`, 768 KB at
/// `k = 1024`) ran the `[400, 1024] × [1024, 512]` product at 78 GFLOP/s and this one at 97,
/// the `k = 512` products 5–15% faster.
pub(crate) const MC_BYTES: usize = 192 * 1024;

/// Row tiles per row block of [`PackedMatrix::matmul`] for depth `k`.
pub(crate) fn block_tiles(k: usize) -> usize {
    (MC_BYTES / (k.max(1) * MR * 4)).clamp(1, MC_TILES)
}

/// Sixteen floats, 64-byte aligned (one cache line, one AVX-512 vector).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
pub(crate) struct Line(pub(crate) [f32; 16]);

/// A `[k, n]` weight matrix packed for [`PackedMatrix::matmul`].
#[derive(Debug, Clone)]
pub struct PackedMatrix {
    k: usize,
    n: usize,
    /// `ceil(n / 32)` panels of `k` rows of 32 columns (zero-padded), as lines.
    panels: Vec<Line>,
    /// `[ceil(n / 32) · 32]`, zero-padded.
    bias: Option<Vec<f32>>,
}

impl PackedMatrix {
    /// True if this CPU can run the kernels (AVX-512F or AVX2, with FMA; see
    /// [`instruction_set`](crate::instruction_set)).
    pub fn available() -> bool {
        isa().is_some()
    }

    /// Packs a row-major `[k, n]` matrix (`y = x W`) and an optional `[n]` bias.
    ///
    /// Returns `None` if the lengths do not match `k × n` and `n`.
    pub fn pack(w: &[f32], k: usize, n: usize, bias: Option<&[f32]>) -> Option<Self> {
        if w.len() != k * n || bias.is_some_and(|b| b.len() != n) || k == 0 || n == 0 {
            return None;
        }
        let n_panels = n.div_ceil(NR);
        let mut panels = vec![Line::default(); n_panels * k * 2];
        for p in 0..n_panels {
            for kk in 0..k {
                for j in 0..NR {
                    let col = p * NR + j;
                    if col < n {
                        panels[(p * k + kk) * 2 + j / 16].0[j % 16] = w[kk * n + col];
                    }
                }
            }
        }
        let bias = bias.map(|b| {
            let mut v = b.to_vec();
            v.resize(n_panels * NR, 0.0);
            v
        });
        Some(PackedMatrix { k, n, panels, bias })
    }

    /// Input width `k`.
    pub fn k(&self) -> usize {
        self.k
    }

    /// Output width `n`.
    pub fn n(&self) -> usize {
        self.n
    }

    /// `x W (+ b)` for a row-major `[m, k]` `x`; returns row-major `[m, n]`.
    ///
    /// Returns `None` if `x.len()` is not a multiple of `k` or the CPU has neither AVX-512F
    /// nor AVX2.
    pub fn matmul(&self, x: &[f32]) -> Option<Vec<f32>> {
        let mut out = Vec::new();
        self.matmul_on(isa()?, x, &mut out, &(), &())?;
        Some(out)
    }

    /// [`PackedMatrix::matmul`] into `out`, which is resized to `[m, n]` and keeps its
    /// allocation: a caller that multiplies the same shapes again and again (the blocks of a
    /// forward, the steps of a sampler) reuses the memory instead of faulting in fresh pages
    /// (at a guided batch of 16 a product's output is 13–39 MB).
    ///
    /// Returns `None` (and leaves `out` alone) if `x.len()` is not a multiple of `k` or the
    /// CPU has neither AVX-512F nor AVX2.
    pub fn matmul_into(&self, x: &[f32], out: &mut Vec<f32>) -> Option<()> {
        self.matmul_on(isa()?, x, out, &(), &())
    }

    /// [`PackedMatrix::matmul_into`], then `finish` on every part of the output, by the task
    /// that computed it while it is still in cache (instead of another pass over the whole
    /// output on the pool). Returns `None` as `matmul_into`, or if `finish` does not fit an
    /// `[m, n]` output ([`Finish::fits`]).
    pub fn matmul_finish(&self, x: &[f32], out: &mut Vec<f32>, finish: &impl Finish) -> Option<()> {
        self.matmul_fused(x, out, &(), finish)
    }

    /// [`PackedMatrix::matmul_finish`] of `prepare`'s transform of `x`: each task that packs
    /// a tile of rows first runs `prepare` on them into a small per-thread buffer (in L1),
    /// so the transformed input is never written out whole and read back (a layer norm
    /// before a product). Returns `None` as `matmul_finish`, or if `prepare` does not fit an
    /// `[m, k]` input ([`Prepare::fits`]).
    pub fn matmul_fused(
        &self,
        x: &[f32],
        out: &mut Vec<f32>,
        prepare: &impl Prepare,
        finish: &impl Finish,
    ) -> Option<()> {
        if !x.len().is_multiple_of(self.k) {
            return None;
        }
        let m = x.len() / self.k;
        if !prepare.fits(m, self.k) || !finish.fits(m, self.n) {
            return None;
        }
        self.matmul_on(isa()?, x, out, prepare, finish)
    }

    /// [`PackedMatrix::matmul_fused`] on the kernels of `isa`, which the CPU must have.
    pub(crate) fn matmul_on(
        &self,
        isa: Isa,
        x: &[f32],
        out: &mut Vec<f32>,
        prepare: &impl Prepare,
        finish: &impl Finish,
    ) -> Option<()> {
        if !x.len().is_multiple_of(self.k) {
            return None;
        }
        // The row tiles go in this thread's scratch buffer, kept between calls.
        with_scratch(&TILE_SCRATCH, |a| {
            self.matmul_with(isa, a, x, out, prepare, finish)
        });
        Some(())
    }

    /// [`PackedMatrix::matmul_on`] with `a` as the row-tile buffer (grown as needed).
    fn matmul_with<P: Prepare, F: Finish>(
        &self,
        isa: Isa,
        a: &mut Vec<f32>,
        x: &[f32],
        out: &mut Vec<f32>,
        prepare: &P,
        finish: &F,
    ) {
        let m = x.len() / self.k;
        // Every element of `out` is stored by the first pass over `k` (below) before anything
        // reads it, so it is not cleared: `clear` keeps the allocation, `reserve` grows it if
        // needed, and the length is set once the products have run.
        out.clear();
        if m == 0 {
            return;
        }
        out.reserve(m * self.n);
        let k = self.k;
        // Activations in tiles of at most 12 rows, `[tile][k][12]`. Rows are spread evenly
        // (77 rows: 7 tiles of 11, not 6 of 12 and one of 5, which would compute 84 rows);
        // rows past a tile's count are never read, so the buffer is not cleared.
        let tiles = m.div_ceil(MR);
        let tile_rows = m.div_ceil(tiles);
        if a.len() < tiles * k * MR {
            a.resize(tiles * k * MR, 0.0);
        }
        let a = &mut a[..tiles * k * MR];
        a.par_chunks_mut(k * MR).enumerate().for_each(|(t, at)| {
            let rows = tile_rows.min(m - t * tile_rows);
            let x = &x[t * tile_rows * k..(t * tile_rows + rows) * k];
            if P::ACTS {
                with_scratch(&PREPARE_SCRATCH, |buf| {
                    fit(buf, x.len());
                    prepare.prepare(isa, t * tile_rows, x, buf);
                    on_isa!(Some(isa), pack_tile(at, buf, k));
                });
            } else {
                on_isa!(Some(isa), pack_tile(at, x, k));
            }
        });
        let a = &*a;
        let n = self.n;
        let n_panels = n.div_ceil(NR);
        // Tasks take a block of row tiles (`block_tiles(k)` tiles, so that the block's
        // activations stay in L2 while the task's panels pass over them) and a run
        // of panels: disjoint rows × columns of `out`. With few rows (one block) the panels
        // are split finer so that every thread has work.
        let mc_tiles = block_tiles(k);
        let row_blocks = tiles.div_ceil(mc_tiles);
        let threads = rayon::current_num_threads().max(1);
        let runs = (threads * 4).div_ceil(row_blocks).max(1);
        let per = n_panels.div_ceil(runs).max(1);
        let tasks: Vec<(usize, usize)> = (0..row_blocks)
            .flat_map(|rb| (0..n_panels).step_by(per).map(move |p0| (rb, p0)))
            .collect();
        let dst = SharedOut(out.as_mut_ptr());
        let dst = &dst;
        tasks.into_par_iter().for_each(|(rb, p0)| {
            let block = rb * mc_tiles..((rb + 1) * mc_tiles).min(tiles);
            for p in p0..(p0 + per).min(n_panels) {
                let b = &self.panels[p * k * 2..(p + 1) * k * 2];
                let valid = NR.min(n - p * NR);
                let bias = self.bias.as_ref().map(|v| &v[p * NR..(p + 1) * NR]);
                // `k` in blocks of KC, so that a block of the panel (16 KB) stays in L1
                // while every row tile of the block passes over it.
                for k0 in (0..k).step_by(KC) {
                    let kc = KC.min(k - k0);
                    for t in block.clone() {
                        let r0 = t * tile_rows;
                        let rows = tile_rows.min(m - r0);
                        let at = &a[(t * k + k0) * MR..(t * k + k0 + kc) * MR];
                        let bt = &b[k0 * 2..(k0 + kc) * 2];
                        // SAFETY: the CPU has `isa` (the caller's promise). `at` holds kc·12
                        // floats and `bt` kc·2 aligned lines. The kernel reads and writes
                        // rows `r0 .. r0+rows` (< m) and columns `p·32 .. p·32+valid` (≤ n)
                        // of the `[m, n]` output: inside it, and no other task touches this
                        // row block of panel `p`.
                        unsafe {
                            let t = Tile {
                                k: kc,
                                a: at.as_ptr(),
                                layout: Rows::Packed,
                                b: bt.as_ptr().cast(),
                                c: dst.0.add(r0 * n + p * NR),
                                ldc: n,
                                rows,
                                valid,
                                bias: match (k0, bias) {
                                    (0, Some(bias)) => bias.as_ptr(),
                                    _ => std::ptr::null(),
                                },
                                accumulate: k0 > 0,
                            };
                            tile(isa, t);
                        }
                    }
                }
            }
            if F::ACTS {
                let cols = p0 * NR..((p0 + per) * NR).min(n);
                let r1 = (block.end * tile_rows).min(m);
                for r in block.start * tile_rows..r1 {
                    // SAFETY: this task has stored rows `block` × columns `cols` of `out`
                    // (every pass over `k` is done) and no other task touches them.
                    let seg = unsafe {
                        std::slice::from_raw_parts_mut(dst.0.add(r * n + cols.start), cols.len())
                    };
                    finish.finish(isa, r, cols.start, seg);
                }
            }
        });
        // SAFETY: the pass with `k0 == 0` stored every row `0..m` (all tiles) of every column
        // `0..n` (all panels, `valid` columns each), and the later passes only add to them.
        unsafe { out.set_len(m * self.n) };
    }
}

/// `out[r·ldo ..][..n] = x[r·xs + xc ..][..k] · W` for rows `r < m`, `W` `[k, n]` in the
/// panels of [`pack_rows`] / [`pack_transposed`], on the calling thread. The rows of `x` are
/// read in place (measured faster than packing them for these head-sized products), on the
/// kernels of `isa`, which the CPU must have. Returns `None` if a buffer is too short for the
/// strides.
pub(crate) fn panel_product(
    isa: Isa,
    panels: &[Line],
    (k, n): (usize, usize),
    x: &[f32],
    (m, xs, xc): (usize, usize, usize),
    out: &mut [f32],
    ldo: usize,
) -> Option<()> {
    let n_panels = n.div_ceil(NR);
    if ldo < n || panels.len() < n_panels * k * 2 {
        return None;
    }
    if m == 0 || k == 0 {
        return Some(());
    }
    if (m - 1) * xs + xc + k > x.len() || (m - 1) * ldo + n > out.len() {
        return None;
    }
    let tiles = m.div_ceil(MR);
    let tile_rows = m.div_ceil(tiles);
    for p in 0..n_panels {
        let b = &panels[p * k * 2..(p + 1) * k * 2];
        let valid = NR.min(n - p * NR);
        for k0 in (0..k).step_by(KC) {
            let kc = KC.min(k - k0);
            for t in 0..tiles {
                let r0 = t * tile_rows;
                let rows = tile_rows.min(m - r0);
                let bt = &b[k0 * 2..(k0 + kc) * 2];
                // SAFETY: the CPU has `isa` (the caller's promise). The kernel reads rows
                // `r0 .. r0+rows` (< m) of `x` at columns `xc+k0 .. xc+k0+kc` (≤ xc+k), inside
                // `x` by the length check above; `bt` holds kc·2 aligned lines. It writes rows
                // `r0 .. r0+rows` of stride `ldo` and columns `p·32 .. p·32+valid` (≤ n ≤ ldo),
                // inside `out` by the same check.
                unsafe {
                    let t = Tile {
                        k: kc,
                        a: x.as_ptr().add(r0 * xs + xc + k0),
                        layout: Rows::Strided(xs),
                        b: bt.as_ptr().cast(),
                        c: out.as_mut_ptr().add(r0 * ldo + p * NR),
                        ldc: ldo,
                        rows,
                        valid,
                        bias: std::ptr::null(),
                        accumulate: k0 > 0,
                    };
                    tile(isa, t);
                }
            }
        }
    }
    Some(())
}
