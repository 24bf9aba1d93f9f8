//! Host-CPU kernels for inference: a matrix product for constant weights, `y = x W (+ b)` with
//! `W` packed once, and the row-wise pieces of a transformer block around it.
//!
//! Inference multiplies the same weight matrices again and again by small activation
//! matrices (77 text tokens, 200 frames). A general GEMM re-packs `W` on every call and, for
//! so few rows, does not reach the machine's FMA peak; measured on a 2-core Zen 4 machine,
//! burn-flex's `gemm` gave 60–95 GFLOP/s on `[77, 1024] × [1024, 1024]` against PyTorch's
//! 145–240. [`PackedMatrix`] stores `W` in 32-column panels (`[k][32]`, 64-byte aligned), packs
//! the activations into 12-row tiles, and runs a register-tile kernel over them, panels split
//! across the rayon pool: one 12 × 32 tile with AVX-512, four 6 × 16 tiles with AVX2.
//!
//! Attention ([`attention_rows`], [`cross_attention_rows`]) runs each head's `Q Kᵀ` and `P V`
//! through the same tile kernel, with `Kᵀ` and `V` packed per head and the queries read in
//! place; [`norm_modulate_rows`] (layer norm with adaLN shift and scale) and
//! [`add_gated_rows`] (the gated residual) are single passes over row-major buffers, so that a
//! whole DiT block runs on host buffers without layout copies.
//!
//! The kernels need AVX-512F and FMA, or AVX2 and FMA (checked at run time,
//! [`PackedMatrix::available`], [`instruction_set`]); callers keep a portable path for other
//! CPUs and for GPU devices. The environment variable `FLOWHOI_KERNELS` (read once) narrows the
//! choice: `avx2` uses the AVX2 kernels on an AVX-512 machine, `off` turns the kernels off (the
//! portable path runs), anything else picks the widest the CPU has. Results equal the naive
//! product to `f32` rounding (the sum over `k` is accumulated in order, one FMA per term, in
//! blocks of 128 terms), and are the same, bit for bit, on both instruction sets.

use burn::tensor::Device;
use rayon::prelude::*;

/// True if `device` is a host-CPU burn device (burn-flex or burn-ndarray), whose tensors live
/// in this process's memory, so that [`PackedMatrix`] can stand in for its matmul.
pub fn is_host_cpu(device: &Device) -> bool {
    #[cfg(feature = "flex")]
    if *device == Device::flex() {
        return true;
    }
    #[cfg(feature = "ndarray")]
    #[allow(deprecated)]
    if *device == Device::ndarray() {
        return true;
    }
    let _ = device;
    false
}

/// The instruction set the kernels run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Isa {
    /// AVX-512F and FMA: a 12 × 32 register tile.
    Avx512,
    /// AVX2 and FMA: four 6 × 16 register tiles per 12 × 32 tile.
    Avx2,
}

impl Isa {
    /// True if this CPU has the instruction set.
    fn detected(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            let fma = std::arch::is_x86_feature_detected!("fma");
            match self {
                Isa::Avx512 => fma && std::arch::is_x86_feature_detected!("avx512f"),
                Isa::Avx2 => fma && std::arch::is_x86_feature_detected!("avx2"),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = self;
            false
        }
    }

    /// The instruction set for a `FLOWHOI_KERNELS` value: `off` (or `portable`) none, `avx2`
    /// AVX2 where the CPU has it, anything else (or unset) the widest the CPU has.
    fn choose(request: Option<&str>) -> Option<Isa> {
        let request = request.map(|r| r.trim().to_ascii_lowercase());
        match request.as_deref() {
            Some("off" | "portable" | "none") => None,
            Some("avx2") => Isa::Avx2.detected().then_some(Isa::Avx2),
            _ => [Isa::Avx512, Isa::Avx2].into_iter().find(|i| i.detected()),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2 => "avx2",
        }
    }
}

/// The instruction set of this process's kernels, chosen once from the CPU and
/// `FLOWHOI_KERNELS`.
fn isa() -> Option<Isa> {
    static CHOICE: std::sync::OnceLock<Option<Isa>> = std::sync::OnceLock::new();
    *CHOICE.get_or_init(|| Isa::choose(std::env::var("FLOWHOI_KERNELS").ok().as_deref()))
}

/// The instruction set the host kernels run on in this process: `Some("avx512")`,
/// `Some("avx2")`, or `None` where the CPU has neither (or `FLOWHOI_KERNELS=off`) and callers
/// take their portable path.
pub fn instruction_set() -> Option<&'static str> {
    isa().map(Isa::name)
}

/// Runs `$f` compiled for `isa` (an `Option<Isa>`; the `compiled_for!` modules), or the
/// portable `$f` of the same name and arguments for `None`.
macro_rules! on_isa {
    ($isa:expr, $f:ident($($arg:expr),* $(,)?)) => {{
        #[cfg(target_arch = "x86_64")]
        let r = match $isa {
            // SAFETY: an `Isa` value comes from `isa()` (or a test that checked
            // `detected()`), so the CPU has its instruction set.
            Some(Isa::Avx512) => unsafe { wide_avx512::$f($($arg),*) },
            // SAFETY: as above.
            Some(Isa::Avx2) => unsafe { wide_avx2::$f($($arg),*) },
            None => $f($($arg),*),
        };
        #[cfg(not(target_arch = "x86_64"))]
        let r = {
            let _: Option<Isa> = $isa;
            $f($($arg),*)
        };
        r
    }};
}

/// Columns per panel (two 16-lane vectors).
const NR: usize = 32;
/// Rows per register tile (24 accumulators).
const MR: usize = 12;
/// Depth of one pass over a panel: a 128 × 32 block of it (16 KB) stays in L1 while every
/// row tile uses it.
const KC: usize = 128;
/// At most this many row tiles per task of [`PackedMatrix::matmul`] (without row blocks,
/// 6400 rows — a guided batch of 16 — streamed the whole activation matrix from memory once
/// per panel).
const MC_TILES: usize = 16;
/// Bytes of packed activations per row block: a task passes every one of its panels over
/// its block, so the block (all of `k`) must stay in L2 between panels. 192 KB leaves room
/// for the panels and the output in a 512 KB L2 (Zen 3); measured there (`bench_kernels`,
/// median of six alternated runs), a block of 16 tiles (384 KB at `k = 512`, 768 KB at
/// `k = 1024`) ran the `[400, 1024] × [1024, 512]` product at 78 GFLOP/s and this one at 97,
/// the `k = 512` products 5–15% faster.
const MC_BYTES: usize = 192 * 1024;

/// Row tiles per row block of [`PackedMatrix::matmul`] for depth `k`.
fn block_tiles(k: usize) -> usize {
    (MC_BYTES / (k.max(1) * MR * 4)).clamp(1, MC_TILES)
}

/// Sixteen floats, 64-byte aligned (one cache line, one AVX-512 vector).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
struct Line([f32; 16]);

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

/// An output buffer shared by the tasks that write its disjoint parts (the matmul's row
/// blocks × panel runs, `per_head`'s head columns, `GatedResidual`'s residual stream).
struct SharedOut(*mut f32);

// SAFETY: tasks write disjoint parts of the buffer (see each user), and the buffer outlives
// them (rayon's `for_each` returns after every task has finished; `GatedResidual` borrows its
// buffer for its own lifetime).
unsafe impl Sync for SharedOut {}

impl PackedMatrix {
    /// True if this CPU can run the kernels (AVX-512F or AVX2, with FMA; see
    /// [`instruction_set`]).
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
    pub(crate) fn matmul_finish(
        &self,
        x: &[f32],
        out: &mut Vec<f32>,
        finish: &impl Finish,
    ) -> Option<()> {
        self.matmul_fused(x, out, &(), finish)
    }

    /// [`PackedMatrix::matmul_finish`] of `prepare`'s transform of `x`: each task that packs
    /// a tile of rows first runs `prepare` on them into a small per-thread buffer (in L1),
    /// so the transformed input is never written out whole and read back (a layer norm
    /// before a product). Returns `None` as `matmul_finish`, or if `prepare` does not fit an
    /// `[m, k]` input ([`Prepare::fits`]).
    pub(crate) fn matmul_fused(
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
    fn matmul_on(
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
                            tile(
                                isa,
                                kc,
                                at.as_ptr(),
                                Rows::Packed,
                                bt.as_ptr().cast(),
                                dst.0.add(r0 * n + p * NR),
                                n,
                                rows,
                                valid,
                                match (k0, bias) {
                                    (0, Some(bias)) => bias.as_ptr(),
                                    _ => std::ptr::null(),
                                },
                                k0 > 0,
                            );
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

/// Work done on a part of a product's output by the task that computed it
/// ([`PackedMatrix::matmul_finish`]).
pub(crate) trait Finish: Sync {
    /// False for the no-op (the tasks then skip the call).
    const ACTS: bool = true;

    /// True if this applies to an `[m, n]` output.
    fn fits(&self, m: usize, n: usize) -> bool;

    /// `seg` is row `row` of the output from column `col0` on.
    fn finish(&self, isa: Isa, row: usize, col0: usize, seg: &mut [f32]);
}

impl Finish for () {
    const ACTS: bool = false;

    fn fits(&self, _: usize, _: usize) -> bool {
        true
    }

    fn finish(&self, _: Isa, _: usize, _: usize, _: &mut [f32]) {}
}

/// An activation applied to every output value, as [`map_in_place`] would.
pub(crate) struct Activation<F>(pub F);

impl<F: Fn(f32) -> f32 + Sync> Finish for Activation<F> {
    fn fits(&self, _: usize, _: usize) -> bool {
        true
    }

    fn finish(&self, isa: Isa, _: usize, _: usize, seg: &mut [f32]) {
        on_isa!(Some(isa), map(seg, &self.0))
    }
}

/// The gated residual of adaLN-Zero fed by the product, `h += gate_b ⊙ y`, as
/// [`add_gated_rows`] computes it, with `y` the product's output (which is kept).
pub(crate) struct GatedResidual<'a> {
    h: SharedOut,
    len: usize,
    gate: &'a [f32],
    /// Output rows per sample (per row of `gate`).
    rows: usize,
    d: usize,
    _h: std::marker::PhantomData<&'a mut [f32]>,
}

impl<'a> GatedResidual<'a> {
    /// `h` is `[batch·rows, d]`, `gate` `[batch, d]`; `None` if those do not fit together.
    pub(crate) fn new(h: &'a mut [f32], gate: &'a [f32], d: usize) -> Option<Self> {
        if d == 0 || gate.is_empty() || !gate.len().is_multiple_of(d) {
            return None;
        }
        if !h.len().is_multiple_of(gate.len()) {
            return None;
        }
        Some(GatedResidual {
            rows: h.len() / gate.len(),
            len: h.len(),
            h: SharedOut(h.as_mut_ptr()),
            gate,
            d,
            _h: std::marker::PhantomData,
        })
    }
}

impl Finish for GatedResidual<'_> {
    fn fits(&self, m: usize, n: usize) -> bool {
        n == self.d && self.len == m * n
    }

    fn finish(&self, _: Isa, row: usize, col0: usize, seg: &mut [f32]) {
        let (d, b) = (self.d, row / self.rows.max(1));
        let g = &self.gate[b * d + col0..b * d + col0 + seg.len()];
        // SAFETY: `fits` held (the output is `[len / d, d]`, as `h`), so row `row`, columns
        // `col0 .. col0 + seg.len()` lie inside `h`; the task calling this is the only one
        // given these rows and columns of the output, hence of `h`.
        let hs = unsafe { std::slice::from_raw_parts_mut(self.h.0.add(row * d + col0), seg.len()) };
        add_gated(hs, seg, g);
    }
}

/// Work done on the rows of a product's input by the task that packs them
/// ([`PackedMatrix::matmul_fused`]), before the product reads them.
pub(crate) trait Prepare: Sync {
    /// False for the identity (the rows are then packed as they are).
    const ACTS: bool = true;

    /// True if this applies to an `[m, k]` input.
    fn fits(&self, m: usize, k: usize) -> bool;

    /// Rows `row0 ..` of the input, `x` (whole rows), transformed into `out` (as long).
    fn prepare(&self, isa: Isa, row0: usize, x: &[f32], out: &mut [f32]);
}

impl Prepare for () {
    const ACTS: bool = false;

    fn fits(&self, _: usize, _: usize) -> bool {
        true
    }

    fn prepare(&self, _: Isa, _: usize, _: &[f32], _: &mut [f32]) {}
}

/// The layer norm and adaLN modulation of [`norm_modulate_rows`] (the same function on each
/// row, so the same bits) as a [`Prepare`].
pub(crate) struct NormModulate<'a> {
    d: usize,
    affine: Option<(&'a [f32], &'a [f32])>,
    eps: f32,
    shift: &'a [f32],
    scale: &'a [f32],
    /// Input rows per sample (per row of `shift`).
    rows: usize,
    /// Input rows in all.
    m: usize,
}

impl<'a> NormModulate<'a> {
    /// For an input of `m` rows of `d`, with [`norm_modulate_rows`]' arguments; `None` if
    /// they do not fit together.
    pub(crate) fn new(
        m: usize,
        d: usize,
        affine: Option<(&'a [f32], &'a [f32])>,
        eps: f32,
        [shift, scale]: [&'a [f32]; 2],
    ) -> Option<Self> {
        if d == 0
            || shift.len() != scale.len()
            || !shift.len().is_multiple_of(d)
            || shift.is_empty()
            || !m.is_multiple_of(shift.len() / d)
            || affine.is_some_and(|(g, b)| g.len() != d || b.len() != d)
        {
            return None;
        }
        Some(NormModulate {
            d,
            affine,
            eps,
            shift,
            scale,
            rows: m / (shift.len() / d),
            m,
        })
    }

    /// Input row `r`, `x`, normalised and modulated with its sample's shift and scale into
    /// `o`, on the kernels of `isa` (portable if `None`).
    #[inline]
    fn row(&self, isa: Option<Isa>, r: usize, x: &[f32], o: &mut [f32]) {
        let (d, b) = (self.d, r / self.rows.max(1));
        let (sh, sc) = (
            &self.shift[b * d..(b + 1) * d],
            &self.scale[b * d..(b + 1) * d],
        );
        on_isa!(isa, norm_modulate(o, x, self.affine, self.eps, sh, sc));
    }
}

impl Prepare for NormModulate<'_> {
    fn fits(&self, m: usize, k: usize) -> bool {
        k == self.d && m == self.m
    }

    fn prepare(&self, isa: Isa, row0: usize, x: &[f32], out: &mut [f32]) {
        let d = self.d;
        for (i, (o, xr)) in out.chunks_exact_mut(d).zip(x.chunks_exact(d)).enumerate() {
            self.row(Some(isa), row0 + i, xr, o);
        }
    }
}

/// Sets `out`'s length to `len`, keeping its allocation; the contents are the caller's to
/// overwrite (growth is zero-filled, a shrink only truncates).
fn fit(out: &mut Vec<f32>, len: usize) {
    if out.len() > len {
        out.truncate(len);
    } else {
        out.resize(len, 0.0);
    }
}

/// Runs `f` on this thread's buffer `key`, kept between calls, or on a fresh one if the
/// buffer is in use (a nested call: a rayon task started on this thread while it is borrowed).
pub(crate) fn with_scratch<T: Default + 'static, R>(
    key: &'static std::thread::LocalKey<std::cell::RefCell<T>>,
    f: impl FnOnce(&mut T) -> R,
) -> R {
    key.with(|cell| match cell.try_borrow_mut() {
        Ok(mut t) => f(&mut t),
        Err(_) => f(&mut T::default()),
    })
}

thread_local! {
    /// The prepared rows of one tile ([`PackedMatrix::matmul_fused`]), per thread.
    static PREPARE_SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
    /// Row tiles of [`PackedMatrix::matmul`], per calling thread.
    static TILE_SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// One row tile of the activations, `at[kk·12 + r] = x[r·k + kk]` for the (at most 12) rows
/// of `x`.
#[inline(always)]
fn pack_tile(at: &mut [f32], x: &[f32], k: usize) {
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
fn pack_rows(panels: &mut Vec<Line>, x: &[f32], (k, n): (usize, usize), stride: usize, col: usize) {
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
fn pack_transposed(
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

/// `out[r·ldo ..][..n] = x[r·xs + xc ..][..k] · W` for rows `r < m`, `W` `[k, n]` in the
/// panels of [`pack_rows`] / [`pack_transposed`], on the calling thread. The rows of `x` are
/// read in place (measured faster than packing them for these head-sized products), on the
/// kernels of `isa`, which the CPU must have. Returns `None` if a buffer is too short for the
/// strides.
fn panel_product(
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
                    tile(
                        isa,
                        kc,
                        x.as_ptr().add(r0 * xs + xc + k0),
                        Rows::Strided(xs),
                        bt.as_ptr().cast(),
                        out.as_mut_ptr().add(r0 * ldo + p * NR),
                        ldo,
                        rows,
                        valid,
                        std::ptr::null(),
                        k0 > 0,
                    );
                }
            }
        }
    }
    Some(())
}

/// Per-thread buffers of [`attend_packed`], kept between calls (the attention of one
/// forward runs hundreds of head products; fresh zeroed buffers cost more than the softmax).
#[derive(Default)]
struct AttendScratch {
    kt: Vec<Line>,
    vp: Vec<Line>,
    scores: Vec<f32>,
}

thread_local! {
    static ATTEND_SCRATCH: std::cell::RefCell<AttendScratch> =
        std::cell::RefCell::new(AttendScratch::default());
}

/// `a·b + c`, fused (one rounding) if `FUSED`. The fused form is one instruction, with half
/// the latency of a multiply and an add, where the calling code is compiled with FMA (the
/// kernels of [`instruction_set`]), but a libm call elsewhere on baseline x86-64; so the
/// public functions below use the plain form, and the kernels' own loops the fused one.
#[inline(always)]
fn madd<const FUSED: bool>(a: f32, b: f32, c: f32) -> f32 {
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
fn exp_with<const FUSED: bool>(x: f32) -> f32 {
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
fn erf_with<const FUSED: bool>(x: f32) -> f32 {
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

/// [`gelu_erf`] with fused multiply-adds (see [`madd`]): for code compiled with FMA, such as
/// the feed-forward's activation inside the product's tasks ([`Activation`]), where it runs
/// about twice as fast (a shorter dependency chain per vector). Agrees with [`gelu_erf`] to
/// a few ulp.
#[inline(always)]
pub(crate) fn gelu_erf_fused(x: f32) -> f32 {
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
fn map(c: &mut [f32], act: &impl Fn(f32) -> f32) {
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
fn rms(o: &mut [f32], x: &[f32], w: &[f32], eps: f32) {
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

/// The shape of a batched multi-head attention.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AttentionShape {
    /// Samples.
    pub batch: usize,
    /// Tokens per sample (queries = keys).
    pub len: usize,
    /// Heads.
    pub heads: usize,
    /// Width of one head.
    pub d_head: usize,
}

/// Multi-head self-attention of a batch on the host, `softmax(s·QKᵀ + B + M) V` per head.
///
/// - `qkv`: row-major `[batch·len, 3·heads·d_head]`, each row `q | k | v`, heads side by side;
/// - `bias`: `[heads, len, len]`, added to every sample's scores (a relative position bias),
///   or empty for none;
/// - `key_bias`: `[batch, len]`, added per key (0, or a large negative value at padding), or
///   empty for none;
/// - returns `[batch·len, heads·d_head]`.
///
/// (sample, head) pairs run on the rayon pool. Returns `None` if a length does not match.
pub fn attention_rows(
    qkv: &[f32],
    shape: AttentionShape,
    scale: f32,
    bias: &[f32],
    key_bias: &[f32],
) -> Option<Vec<f32>> {
    let mut out = Vec::new();
    attention_rows_into(qkv, shape, scale, bias, key_bias, &mut out)?;
    Some(out)
}

/// [`attention_rows`] into `out`, resized to `[batch·len, heads·d_head]` with its allocation
/// kept (see [`PackedMatrix::matmul_into`]). Returns `None` (and leaves `out` alone) if a
/// length does not match.
pub fn attention_rows_into(
    qkv: &[f32],
    shape: AttentionShape,
    scale: f32,
    bias: &[f32],
    key_bias: &[f32],
    out: &mut Vec<f32>,
) -> Option<()> {
    let AttentionShape {
        batch,
        len,
        heads,
        d_head,
    } = shape;
    let inner = heads * d_head;
    if qkv.len() != batch * len * 3 * inner
        || (!bias.is_empty() && bias.len() != heads * len * len)
        || (!key_bias.is_empty() && key_bias.len() != batch * len)
    {
        return None;
    }
    per_head((batch, heads, len, d_head), out, |b, h, out| {
        let rows = &qkv[b * len * 3 * inner..(b + 1) * len * 3 * inner];
        let hb = bias.get(h * len * len..(h + 1) * len * len).unwrap_or(&[]);
        let kb = key_bias.get(b * len..(b + 1) * len).unwrap_or(&[]);
        let head = |part: usize| HeadRows {
            data: rows,
            stride: 3 * inner,
            col: part * inner + h * d_head,
        };
        attend_head(
            out,
            [head(0), head(1), head(2)],
            (len, len),
            d_head,
            scale,
            hb,
            kb,
        );
    });
    Some(())
}

/// Runs `head(b, h, block)` for every (sample, head) pair on the rayon pool, each filling a
/// `[n_q, d_head]` block (a per-thread buffer), and writes the block into its columns of
/// `out`, resized to `[batch·n_q, heads·d_head]`, in the same task.
fn per_head(
    (batch, heads, n_q, d_head): (usize, usize, usize, usize),
    out: &mut Vec<f32>,
    head: impl Fn(usize, usize, &mut [f32]) + Sync,
) {
    let inner = heads * d_head;
    fit(out, batch * n_q * inner);
    let dst = SharedOut(out.as_mut_ptr());
    let dst = &dst;
    (0..batch * heads).into_par_iter().for_each(|bh| {
        let (b, h) = (bh / heads, bh % heads);
        with_scratch(&HEAD_BLOCK, |blk| {
            fit(blk, n_q * d_head);
            blk.fill(0.0);
            head(b, h, blk);
            for (i, row) in blk.chunks_exact(d_head).enumerate() {
                // SAFETY: row `b·n_q + i` < batch·n_q, columns `h·d_head ..` `(h+1)·d_head`
                // ≤ inner: inside `out` (its length was set above), and task `(b, h)` is the
                // only one writing these columns of these rows.
                unsafe {
                    let at = dst.0.add((b * n_q + i) * inner + h * d_head);
                    std::ptr::copy_nonoverlapping(row.as_ptr(), at, d_head);
                }
            }
        });
    });
}

thread_local! {
    /// The `[n_q, d_head]` block of [`per_head`], per thread.
    static HEAD_BLOCK: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// One head through [`attend_packed`] where the CPU has the kernels, else [`attend`].
fn attend_head(
    out: &mut [f32],
    [q, k, v]: [HeadRows<'_>; 3],
    lens: (usize, usize),
    d_head: usize,
    scale: f32,
    bias: &[f32],
    key_bias: &[f32],
) {
    on_isa!(
        isa(),
        attend(out, q, k, v, lens, d_head, scale, bias, key_bias)
    )
}

/// Multi-head attention of a batch of queries over per-sample keys and values held head by
/// head, on the host.
///
/// - `q`: row-major `[batch·n_q, heads·d_head]`, heads side by side (`n_q = q.len() /
///   (batch·heads·d_head)`, with `batch = k.len()`);
/// - `k[b]`, `v[b]`: sample `b`'s keys and values, `[heads, n_k, d_head]` (burn's
///   `[batch, heads, keys, d_head]` layout, one sample);
/// - `key_bias[b]`: `[n_k]`, added per key (0, or a large negative value at padding), or
///   empty for none; `key_bias` itself may be empty;
/// - returns `[batch·n_q, heads·d_head]`.
///
/// Returns `None` if a length does not match.
pub fn cross_attention_rows(
    q: &[f32],
    k: &[&[f32]],
    v: &[&[f32]],
    key_bias: &[&[f32]],
    (heads, d_head): (usize, usize),
    scale: f32,
) -> Option<Vec<f32>> {
    let mut out = Vec::new();
    cross_attention_rows_into(q, k, v, key_bias, (heads, d_head), scale, &mut out)?;
    Some(out)
}

/// [`cross_attention_rows`] into `out`, resized to `[batch·n_q, heads·d_head]` with its
/// allocation kept (see [`PackedMatrix::matmul_into`]). Returns `None` (and leaves `out`
/// alone) if a length does not match.
pub fn cross_attention_rows_into(
    q: &[f32],
    k: &[&[f32]],
    v: &[&[f32]],
    key_bias: &[&[f32]],
    (heads, d_head): (usize, usize),
    scale: f32,
    out: &mut Vec<f32>,
) -> Option<()> {
    let batch = k.len();
    let inner = heads * d_head;
    if batch == 0 || inner == 0 || v.len() != batch || !q.len().is_multiple_of(batch * inner) {
        return None;
    }
    if !key_bias.is_empty() && key_bias.len() != batch {
        return None;
    }
    let n_q = q.len() / (batch * inner);
    for b in 0..batch {
        let n_k = k[b].len() / inner;
        if k[b].len() != n_k * inner
            || v[b].len() != k[b].len()
            || key_bias
                .get(b)
                .is_some_and(|kb| !kb.is_empty() && kb.len() != n_k)
        {
            return None;
        }
    }
    per_head((batch, heads, n_q, d_head), out, |b, h, out| {
        let n_k = k[b].len() / inner;
        let kb = key_bias.get(b).copied().unwrap_or(&[]);
        let qh = HeadRows {
            data: &q[b * n_q * inner..(b + 1) * n_q * inner],
            stride: inner,
            col: h * d_head,
        };
        let span = h * n_k * d_head..(h + 1) * n_k * d_head;
        let (kh, vh) = (
            HeadRows {
                data: &k[b][span.clone()],
                stride: d_head,
                col: 0,
            },
            HeadRows {
                data: &v[b][span],
                stride: d_head,
                col: 0,
            },
        );
        attend_head(out, [qh, kh, vh], (n_q, n_k), d_head, scale, &[], kb);
    });
    Some(())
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
/// [`PackedMatrix::matmul_into`]). Returns `None` (and leaves `out` alone) if a length does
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
fn norm_modulate(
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
/// [`add_gated_rows`], [`GatedResidual`] and the host forward's constant text output, so
/// that all give the same bits.
#[inline(always)]
pub(crate) fn add_gated(h: &mut [f32], y: &[f32], g: &[f32]) {
    for ((h, y), g) in h.iter_mut().zip(y).zip(g) {
        *h += g * y;
    }
}

/// Where one head's rows sit in a buffer: row `j` is `data[j·stride + col ..][..d_head]`.
#[derive(Clone, Copy)]
struct HeadRows<'a> {
    data: &'a [f32],
    stride: usize,
    col: usize,
}

impl HeadRows<'_> {
    #[inline(always)]
    fn at(&self, j: usize) -> usize {
        j * self.stride + self.col
    }
}

/// One head of one sample: `out[i, :] = Σ_j softmax_j(s·q_i·k_j + bias[i, j] + key_bias[j]) v_j`
/// for `n_q` queries over `n_k` keys.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn attend(
    out: &mut [f32],
    q: HeadRows<'_>,
    k: HeadRows<'_>,
    v: HeadRows<'_>,
    (n_q, n_k): (usize, usize),
    d_head: usize,
    scale: f32,
    bias: &[f32],
    key_bias: &[f32],
) {
    // Kᵀ, `[d_head, lp]` with keys padded to a multiple of 16, so that the score loop runs
    // over whole vectors of contiguous keys.
    let lp = n_k.next_multiple_of(16);
    let mut kt = vec![0.0f32; d_head * lp];
    for j in 0..n_k {
        let kj = &k.data[k.at(j)..k.at(j) + d_head];
        for (d, val) in kj.iter().enumerate() {
            kt[d * lp + j] = *val;
        }
    }
    let mut scores = vec![0.0f32; lp];
    for i in 0..n_q {
        let qi = &q.data[q.at(i)..q.at(i) + d_head];
        // Scores 64 keys at a time (four independent register chains), then 16 at a time.
        let mut j0 = 0;
        while j0 + 64 <= lp {
            score_block::<64>(&mut scores, qi, &kt, lp, j0);
            j0 += 64;
        }
        while j0 < lp {
            score_block::<16>(&mut scores, qi, &kt, lp, j0);
            j0 += 16;
        }
        let sc = &mut scores[..n_k];
        let inv = softmax_row::<false>(sc, scale, bias.get(i * n_k..(i + 1) * n_k), key_bias);
        let o = &mut out[i * d_head..(i + 1) * d_head];
        let v_at = |j: usize| v.at(j);
        // The output 64 channels at a time, then 16, accumulated in registers across keys.
        let mut d0 = 0;
        while d0 + 64 <= d_head {
            out_block::<64>(o, sc, inv, v.data, &v_at, d0);
            d0 += 64;
        }
        while d0 + 16 <= d_head {
            out_block::<16>(o, sc, inv, v.data, &v_at, d0);
            d0 += 16;
        }
        let whole = d0;
        for (j, p) in sc.iter().enumerate() {
            let p = p * inv;
            let vj = &v.data[v.at(j) + whole..v.at(j) + d_head];
            for (o, val) in o[whole..].iter_mut().zip(vj) {
                *o = p.mul_add(*val, *o);
            }
        }
    }
}

/// [`attend`] through the packed tile kernel: `S = Q Kᵀ` with `Kᵀ` packed, the softmax of
/// each row, then `P V` with `V` packed. Each key (value) is read once per 12 queries instead
/// of once per query, so the products run at the matmul's speed. The sums over the head width
/// and over the keys are accumulated in the same order as in [`attend`], the exponentials
/// with fused multiply-adds (so the two agree to rounding); the CPU must have `isa`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn attend_packed(
    isa: Isa,
    out: &mut [f32],
    q: HeadRows<'_>,
    k: HeadRows<'_>,
    v: HeadRows<'_>,
    (n_q, n_k): (usize, usize),
    d_head: usize,
    scale: f32,
    bias: &[f32],
    key_bias: &[f32],
) -> Option<()> {
    if n_k == 0 || (n_k - 1) * k.stride + k.col + d_head > k.data.len() {
        return None;
    }
    if (n_k - 1) * v.stride + v.col + d_head > v.data.len() {
        return None;
    }
    ATTEND_SCRATCH.with(|cell| {
        let mut guard = cell.try_borrow_mut().ok()?;
        let heads = AttendHeads {
            q,
            k,
            v,
            n_q,
            n_k,
            d_head,
        };
        on_isa!(
            Some(isa),
            attend_in(isa, &mut guard, out, heads, scale, bias, key_bias)
        )
    })
}

/// One head's queries, keys and values for [`attend_packed`].
#[derive(Clone, Copy)]
struct AttendHeads<'a> {
    q: HeadRows<'a>,
    k: HeadRows<'a>,
    v: HeadRows<'a>,
    n_q: usize,
    n_k: usize,
    d_head: usize,
}

/// The body of [`attend_packed`] (inlined into its wrappers compiled for `isa`, so that the
/// softmax and the packing loops vectorise).
#[inline(always)]
fn attend_in(
    isa: Isa,
    scratch: &mut AttendScratch,
    out: &mut [f32],
    AttendHeads {
        q,
        k,
        v,
        n_q,
        n_k,
        d_head,
    }: AttendHeads<'_>,
    scale: f32,
    bias: &[f32],
    key_bias: &[f32],
) -> Option<()> {
    let AttendScratch { kt, vp, scores } = scratch;
    pack_transposed(kt, k.data, (d_head, n_k), k.stride, k.col);
    if scores.len() < n_q * n_k {
        scores.resize(n_q * n_k, 0.0);
    }
    let scores = &mut scores[..n_q * n_k];
    panel_product(
        isa,
        kt,
        (d_head, n_k),
        q.data,
        (n_q, q.stride, q.col),
        scores,
        n_k,
    )?;
    for (i, sc) in scores.chunks_exact_mut(n_k).enumerate() {
        let inv = softmax_row::<true>(sc, scale, bias.get(i * n_k..(i + 1) * n_k), key_bias);
        for s in sc.iter_mut() {
            *s *= inv;
        }
    }
    pack_rows(vp, v.data, (n_k, d_head), v.stride, v.col);
    panel_product(isa, vp, (n_k, d_head), scores, (n_q, n_k, 0), out, d_head)
}

/// One row of attention scores in place: `s·x + bias + key_bias` (each bias skipped when
/// absent or empty), then `exp(x − max)` (with fused multiply-adds if `FUSED`, see [`madd`]);
/// returns `1 / Σ exp`, the normalisation left to the caller.
#[inline(always)]
fn softmax_row<const FUSED: bool>(
    sc: &mut [f32],
    scale: f32,
    bias: Option<&[f32]>,
    key_bias: &[f32],
) -> f32 {
    if scale != 1.0 {
        for s in sc.iter_mut() {
            *s *= scale;
        }
    }
    if let Some(bias) = bias.filter(|b| !b.is_empty()) {
        for (s, b) in sc.iter_mut().zip(bias) {
            *s += b;
        }
    }
    if !key_bias.is_empty() {
        for (s, kb) in sc.iter_mut().zip(key_bias) {
            *s += kb;
        }
    }
    let max = lane_reduce(sc, f32::NEG_INFINITY, f32::max);
    for s in sc.iter_mut() {
        *s = exp_with::<FUSED>(*s - max);
    }
    1.0 / lane_reduce(sc, 0.0, |a, b| a + b)
}

/// `scores[j0..j0+W] = Σ_d q[d] · kt[d][j0..j0+W]`, the `W` sums in registers.
#[inline(always)]
fn score_block<const W: usize>(scores: &mut [f32], q: &[f32], kt: &[f32], lp: usize, j0: usize) {
    let mut acc = [0.0f32; W];
    for (d, qd) in q.iter().enumerate() {
        let k = &kt[d * lp + j0..d * lp + j0 + W];
        for (a, k) in acc.iter_mut().zip(k) {
            *a = qd.mul_add(*k, *a);
        }
    }
    scores[j0..j0 + W].copy_from_slice(&acc);
}

/// `o[d0..d0+W] = Σ_j (p_j · inv) · v_j[d0..d0+W]`, the `W` sums in registers.
#[inline(always)]
fn out_block<const W: usize>(
    o: &mut [f32],
    p: &[f32],
    inv: f32,
    rows: &[f32],
    v_at: &impl Fn(usize) -> usize,
    d0: usize,
) {
    let mut acc = [0.0f32; W];
    for (j, p) in p.iter().enumerate() {
        let p = p * inv;
        let v = &rows[v_at(j) + d0..v_at(j) + d0 + W];
        for (a, v) in acc.iter_mut().zip(v) {
            *a = p.mul_add(*v, *a);
        }
    }
    o[d0..d0 + W].copy_from_slice(&acc);
}

/// A reduction in 16 interleaved lanes (which vectorises, unlike a strict left fold).
#[inline(always)]
fn lane_reduce(x: &[f32], init: f32, f: impl Fn(f32, f32) -> f32) -> f32 {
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
fn gate(o: &mut [f32], a: &[f32], g: &[f32], act: &impl Fn(f32) -> f32) {
    for ((o, a), g) in o.iter_mut().zip(a).zip(g) {
        *o = act(*a) * g;
    }
}

/// The row-wise kernels compiled for one instruction set, so that their loops vectorise to
/// its width: each is the portable function of the same name, with the target features on.
macro_rules! compiled_for {
    ($module:ident, $features:literal, $isa:ident) => {
        #[cfg(target_arch = "x86_64")]
        mod $module {
            use super::{AttendHeads, AttendScratch, HeadRows, Isa};

            /// [`super::gate`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn gate(
                o: &mut [f32],
                a: &[f32],
                g: &[f32],
                act: &impl Fn(f32) -> f32,
            ) {
                super::gate(o, a, g, act);
            }

            /// [`super::map`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn map(c: &mut [f32], act: &impl Fn(f32) -> f32) {
                super::map(c, act);
            }

            /// [`super::rms`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn rms(o: &mut [f32], x: &[f32], w: &[f32], eps: f32) {
                super::rms(o, x, w, eps);
            }

            /// [`super::norm_modulate`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn norm_modulate(
                o: &mut [f32],
                x: &[f32],
                affine: Option<(&[f32], &[f32])>,
                eps: f32,
                shift: &[f32],
                scale: &[f32],
            ) {
                super::norm_modulate(o, x, affine, eps, shift, scale);
            }

            /// [`super::pack_tile`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn pack_tile(at: &mut [f32], x: &[f32], k: usize) {
                super::pack_tile(at, x, k);
            }

            /// [`super::attend_in`].
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn attend_in(
                isa: Isa,
                scratch: &mut AttendScratch,
                out: &mut [f32],
                heads: AttendHeads<'_>,
                scale: f32,
                bias: &[f32],
                key_bias: &[f32],
            ) -> Option<()> {
                super::attend_in(isa, scratch, out, heads, scale, bias, key_bias)
            }

            /// [`super::attend_packed`] ([`super::attend`] if it cannot run).
            ///
            /// # Safety
            /// The CPU must have the module's instruction set.
            #[target_feature(enable = $features)]
            #[allow(clippy::too_many_arguments)]
            pub(super) unsafe fn attend(
                out: &mut [f32],
                q: HeadRows<'_>,
                k: HeadRows<'_>,
                v: HeadRows<'_>,
                lens: (usize, usize),
                d_head: usize,
                scale: f32,
                bias: &[f32],
                key_bias: &[f32],
            ) {
                if super::attend_packed(
                    Isa::$isa,
                    out,
                    q,
                    k,
                    v,
                    lens,
                    d_head,
                    scale,
                    bias,
                    key_bias,
                )
                .is_none()
                {
                    super::attend(out, q, k, v, lens, d_head, scale, bias, key_bias);
                }
            }
        }
    };
}

compiled_for!(wide_avx512, "avx512f,fma", Avx512);
compiled_for!(wide_avx2, "avx2,fma", Avx2);

/// Where the tile kernel reads the activations `A[r][kk]` of a tile.
#[derive(Clone, Copy)]
enum Rows {
    /// Packed `[k][12]`: `a[kk·12 + r]`.
    Packed,
    /// In place, row-major with row stride `lda`: `a[r·lda + kk]`.
    Strided(usize),
}

/// Where `A[r][kk]` of a tile sits (see [`Rows`]): `kk·12 + r` packed, `r·lda + kk` strided.
/// The tile kernels take `strided` as a constant, so this folds to one of the two.
#[inline(always)]
fn a_offset(strided: bool, lda: usize, r: usize, kk: usize) -> usize {
    if strided { r * lda + kk } else { kk * MR + r }
}

/// One tile of up to 12 rows × 32 columns: `c[r, j] = Σ_k A[r][k] · b[k][j] (+ bias[j])` for
/// `r < rows`, `j < valid`, added to the current `c` if `accumulate`; columns from `valid` to
/// 32 are neither read nor written. `A[r][kk]` is read as `layout` says.
///
/// # Safety
/// The CPU must have `isa`; `1 <= rows <= 12`, `valid <= 32`; `a` must hold `k·12` floats
/// (`(rows − 1)·lda + k` when strided), `b` `k·32` 64-byte-aligned floats, `bias` null or 32
/// floats, and rows `0..rows` of stride `ldc` from `c` must be writable for `valid` floats
/// each.
#[allow(clippy::too_many_arguments)]
#[inline]
unsafe fn tile(
    isa: Isa,
    k: usize,
    a: *const f32,
    layout: Rows,
    b: *const f32,
    c: *mut f32,
    ldc: usize,
    rows: usize,
    valid: usize,
    bias: *const f32,
    accumulate: bool,
) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: forwarded from the caller.
    unsafe {
        match isa {
            Isa::Avx512 => {
                avx512::tile_dispatch(k, a, layout, b, c, ldc, rows, valid, bias, accumulate)
            }
            Isa::Avx2 => {
                avx2::tile_dispatch(k, a, layout, b, c, ldc, rows, valid, bias, accumulate)
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = isa;
        for r in 0..rows {
            for j in 0..valid {
                // SAFETY: inside the buffers the caller vouched for.
                unsafe {
                    let o = c.add(r * ldc + j);
                    // In the order of the vector kernels: the running sum continues from `c`.
                    let mut acc = if accumulate { *o } else { 0.0 };
                    let (strided, lda) = match layout {
                        Rows::Packed => (false, 0),
                        Rows::Strided(lda) => (true, lda),
                    };
                    for kk in 0..k {
                        let av = *a.add(a_offset(strided, lda, r, kk));
                        acc = av.mul_add(*b.add(kk * NR + j), acc);
                    }
                    *o = acc + if bias.is_null() { 0.0 } else { *bias.add(j) };
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{Rows, a_offset};

    /// [`tile`] with the row count as a constant (1 to 12), so that exactly `rows`
    /// accumulator pairs live in registers.
    ///
    /// # Safety
    /// As [`tile`], with `1 <= rows <= 12`.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn tile_dispatch(
        k: usize,
        a: *const f32,
        layout: Rows,
        b: *const f32,
        c: *mut f32,
        ldc: usize,
        rows: usize,
        valid: usize,
        bias: *const f32,
        accumulate: bool,
    ) {
        macro_rules! run {
            ($($r:literal)*) => {
                match (rows, layout) {
                    $(
                        ($r, Rows::Packed) => tile::<$r, false>(k, a, 0, b, c, ldc, valid, bias, accumulate),
                        ($r, Rows::Strided(lda)) => tile::<$r, true>(k, a, lda, b, c, ldc, valid, bias, accumulate),
                    )*
                    _ => {}
                }
            };
        }
        // SAFETY: forwarded from the caller.
        unsafe { run!(1 2 3 4 5 6 7 8 9 10 11 12) }
    }

    /// One `R` × 32 tile: `c[r, j] = Σ_k A[r][k] · b[k][j] (+ bias[j])` for `r < R`,
    /// `j < valid`, added to the current `c` if `accumulate`; columns from `valid` to 32 are
    /// neither read nor written. `A[r][kk]` is `a[kk·12 + r]`, or with `STRIDED`
    /// `a[r·lda + kk]` (the rows read in place, no packing).
    ///
    /// # Safety
    /// AVX-512F must be available; `a` must hold `k·12` floats (`(R − 1)·lda + k` with
    /// `STRIDED`), `b` `k·32` 64-byte-aligned floats, `bias` null or 32 floats, and rows
    /// `0..R` of stride `ldc` from `c` must be writable for `valid ≤ 32` floats each.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize, const STRIDED: bool>(
        k: usize,
        a: *const f32,
        lda: usize,
        b: *const f32,
        c: *mut f32,
        ldc: usize,
        valid: usize,
        bias: *const f32,
        accumulate: bool,
    ) {
        let lanes = |n: usize| -> __mmask16 { ((1u32 << n.min(16)) - 1) as __mmask16 };
        let (m0, m1) = (lanes(valid), lanes(valid.saturating_sub(16)));
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        if accumulate {
            for (r, acc_r) in acc.iter_mut().enumerate() {
                // SAFETY: row r < R of the tile; the masks limit the loads to `valid` columns.
                unsafe {
                    let row = c.add(r * ldc);
                    acc_r[0] = _mm512_maskz_loadu_ps(m0, row);
                    acc_r[1] = _mm512_maskz_loadu_ps(m1, row.add(16));
                }
            }
        }
        for kk in 0..k {
            // SAFETY: kk < k, so both reads are inside the buffers the caller vouched for.
            let (b0, b1) = unsafe {
                (
                    _mm512_load_ps(b.add(kk * 32)),
                    _mm512_load_ps(b.add(kk * 32 + 16)),
                )
            };
            for (r, acc_r) in acc.iter_mut().enumerate() {
                // SAFETY: r < R ≤ 12 and kk < k, inside `a` as the caller vouched.
                let av = _mm512_set1_ps(unsafe { *a.add(a_offset(STRIDED, lda, r, kk)) });
                acc_r[0] = _mm512_fmadd_ps(av, b0, acc_r[0]);
                acc_r[1] = _mm512_fmadd_ps(av, b1, acc_r[1]);
            }
        }
        let (bias0, bias1) = if bias.is_null() {
            (_mm512_setzero_ps(), _mm512_setzero_ps())
        } else {
            // SAFETY: a non-null `bias` holds 32 floats.
            unsafe { (_mm512_loadu_ps(bias), _mm512_loadu_ps(bias.add(16))) }
        };
        for (r, acc_r) in acc.iter().enumerate() {
            // SAFETY: row r < R of the tile; the masks limit the stores to `valid` columns.
            unsafe {
                let row = c.add(r * ldc);
                _mm512_mask_storeu_ps(row, m0, _mm512_add_ps(acc_r[0], bias0));
                _mm512_mask_storeu_ps(row.add(16), m1, _mm512_add_ps(acc_r[1], bias1));
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{NR, Rows, a_offset};

    /// A 12 × 32 tile as up to four 6 × 16 tiles (12 accumulators, two `b` vectors and a
    /// broadcast: 15 of the 16 vector registers): rows split in two near-equal halves, columns
    /// in the panel's two halves.
    ///
    /// # Safety
    /// As [`super::tile`], with AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn tile_dispatch(
        k: usize,
        a: *const f32,
        layout: Rows,
        b: *const f32,
        c: *mut f32,
        ldc: usize,
        rows: usize,
        valid: usize,
        bias: *const f32,
        accumulate: bool,
    ) {
        let first = if rows > 6 { rows.div_ceil(2) } else { rows };
        for (r0, n_rows) in [(0, first), (first, rows - first)] {
            if n_rows == 0 {
                continue;
            }
            let a = match layout {
                // SAFETY: row r0 < rows of the tile.
                Rows::Packed => unsafe { a.add(r0) },
                // SAFETY: row r0 < rows of the tile, each `lda` apart.
                Rows::Strided(lda) => unsafe { a.add(r0 * lda) },
            };
            for c0 in [0, 16] {
                if valid <= c0 {
                    continue;
                }
                let cols = (valid - c0).min(16);
                let bias = if bias.is_null() {
                    bias
                } else {
                    // SAFETY: a non-null `bias` holds 32 floats.
                    unsafe { bias.add(c0) }
                };
                // SAFETY: the half tile lies inside the tile the caller vouched for.
                unsafe {
                    half_dispatch(
                        k,
                        a,
                        layout,
                        b.add(c0),
                        c.add(r0 * ldc + c0),
                        ldc,
                        n_rows,
                        cols,
                        bias,
                        accumulate,
                    )
                };
            }
        }
    }

    /// [`half`] with the row count as a constant (1 to 6).
    ///
    /// # Safety
    /// As [`half`], with `1 <= rows <= 6`.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn half_dispatch(
        k: usize,
        a: *const f32,
        layout: Rows,
        b: *const f32,
        c: *mut f32,
        ldc: usize,
        rows: usize,
        valid: usize,
        bias: *const f32,
        accumulate: bool,
    ) {
        macro_rules! run {
            ($($r:literal)*) => {
                match (rows, layout) {
                    $(
                        ($r, Rows::Packed) => half::<$r, false>(k, a, 0, b, c, ldc, valid, bias, accumulate),
                        ($r, Rows::Strided(lda)) => half::<$r, true>(k, a, lda, b, c, ldc, valid, bias, accumulate),
                    )*
                    _ => {}
                }
            };
        }
        // SAFETY: forwarded from the caller.
        unsafe { run!(1 2 3 4 5 6) }
    }

    /// One `R` × 16 tile: `c[r, j] = Σ_k A[r][k] · b[k·32 + j] (+ bias[j])` for `r < R`,
    /// `j < valid ≤ 16`, added to the current `c` if `accumulate`. `A[r][kk]` is
    /// `a[kk·12 + r]`, or with `STRIDED` `a[r·lda + kk]`.
    ///
    /// # Safety
    /// AVX2 and FMA must be available; `a` must hold what the layout reads for `R` rows and
    /// `k` terms, `b` `k` rows of stride 32 floats, 32-byte aligned, `bias` null or 16 floats,
    /// and rows `0..R` of stride `ldc` from `c` must be writable for `valid` floats each.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn half<const R: usize, const STRIDED: bool>(
        k: usize,
        a: *const f32,
        lda: usize,
        b: *const f32,
        c: *mut f32,
        ldc: usize,
        valid: usize,
        bias: *const f32,
        accumulate: bool,
    ) {
        let lanes = |n: usize| -> __m256i {
            _mm256_cmpgt_epi32(
                _mm256_set1_epi32(n.min(8) as i32),
                _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
            )
        };
        let full = valid == 16;
        let (m0, m1) = (lanes(valid), lanes(valid.saturating_sub(8)));
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        if accumulate {
            for (r, acc_r) in acc.iter_mut().enumerate() {
                // SAFETY: row r < R of the tile; the masks limit the loads to `valid` columns.
                unsafe {
                    let row = c.add(r * ldc);
                    if full {
                        acc_r[0] = _mm256_loadu_ps(row);
                        acc_r[1] = _mm256_loadu_ps(row.add(8));
                    } else {
                        acc_r[0] = _mm256_maskload_ps(row, m0);
                        acc_r[1] = _mm256_maskload_ps(row.add(8), m1);
                    }
                }
            }
        }
        // One term of the sum over k for every accumulator, in order.
        macro_rules! step {
            ($kk:expr) => {{
                let kk = $kk;
                // SAFETY: kk < k, so both reads are inside the buffers the caller vouched for.
                let (b0, b1) = unsafe {
                    (
                        _mm256_load_ps(b.add(kk * NR)),
                        _mm256_load_ps(b.add(kk * NR + 8)),
                    )
                };
                for (r, acc_r) in acc.iter_mut().enumerate() {
                    // SAFETY: r < R and kk < k, inside `a` as the caller vouched.
                    let av = _mm256_set1_ps(unsafe { *a.add(a_offset(STRIDED, lda, r, kk)) });
                    acc_r[0] = _mm256_fmadd_ps(av, b0, acc_r[0]);
                    acc_r[1] = _mm256_fmadd_ps(av, b1, acc_r[1]);
                }
            }};
        }
        // Four terms per iteration: on Zen 3 the loop one term at a time ran the 6 × 16 tile
        // at 74–78 GFLOP/s on one core (L1-resident operands), four at a time at 87–89, of an
        // FMA peak of 97–100. The order of the FMAs into each accumulator is unchanged.
        let mut kk = 0;
        while kk + 4 <= k {
            step!(kk);
            step!(kk + 1);
            step!(kk + 2);
            step!(kk + 3);
            kk += 4;
        }
        while kk < k {
            step!(kk);
            kk += 1;
        }
        let (bias0, bias1) = if bias.is_null() {
            (_mm256_setzero_ps(), _mm256_setzero_ps())
        } else {
            // SAFETY: a non-null `bias` holds 16 floats.
            unsafe { (_mm256_loadu_ps(bias), _mm256_loadu_ps(bias.add(8))) }
        };
        for (r, acc_r) in acc.iter().enumerate() {
            // SAFETY: row r < R of the tile; the masks limit the stores to `valid` columns.
            unsafe {
                let row = c.add(r * ldc);
                let (v0, v1) = (
                    _mm256_add_ps(acc_r[0], bias0),
                    _mm256_add_ps(acc_r[1], bias1),
                );
                if full {
                    _mm256_storeu_ps(row, v0);
                    _mm256_storeu_ps(row.add(8), v1);
                } else {
                    _mm256_maskstore_ps(row, m0, v0);
                    _mm256_maskstore_ps(row.add(8), m1, v1);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        [Isa::Avx512, Isa::Avx2]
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
        assert_eq!(avx2.is_some(), Isa::Avx2.detected());
        assert!(avx2.is_none_or(|i| i == Isa::Avx2));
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
        assert!(
            (v[0] + 0.158_655_25).abs() < 1e-6 && v[1] == 0.0 && (v[2] - 1.954_499_7).abs() < 1e-6
        );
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
                    let q =
                        |i: usize, c: usize| f64::from(qkv[(bb * s + i) * 3 * inner + hh * dh + c]);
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
                            .map(|(&j, x)| {
                                (x - m).exp() / z * f64::from(v[b][(hh * n_k + j) * dh + c])
                            })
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
                    let want =
                        n * (1.0 + f64::from(scale[b * d + c])) + f64::from(shift[b * d + c]);
                    let got = f64::from(y[r * d + c]);
                    assert!((got - want).abs() < 1e-5, "{r},{c}: {got} vs {want}");
                }
            }
        }
        assert!(norm_modulate_rows(&x[1..], d, None, 1e-5, &shift, &scale).is_none());
        assert!(
            norm_modulate_rows(&x, d, Some((&g[1..], &be[1..])), 1e-5, &shift, &scale).is_none()
        );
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
}
