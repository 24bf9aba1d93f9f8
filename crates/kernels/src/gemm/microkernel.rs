//! The register-tile kernel of the packed product, written once over [`Simd`], with one
//! implementation of the trait per instruction set (AVX-512F; AVX2 + FMA) and a scalar loop
//! where neither exists.
//!
//! A tile is up to 12 rows × 32 columns (one panel). An instruction set covers it with
//! register blocks of up to [`Simd::MAX_ROWS`] rows × two vectors: AVX-512 one 12 × 32 block
//! (24 accumulators of its 32 registers), AVX2 up to four 6 × 16 blocks (12 accumulators, two
//! `b` vectors and a broadcast: 15 of its 16). Every block sums over `k` in order, one FMA
//! per term, so both instruction sets give the same bits.

use crate::gemm::{MR, NR};
use crate::isa::{Isa, Kind};

/// Where the tile kernel reads the activations `A[r][kk]` of a tile.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Rows {
    /// Packed `[k][12]`: `a[kk·12 + r]`.
    Packed,
    /// In place, row-major with row stride `lda`: `a[r·lda + kk]`.
    Strided(usize),
}

/// Where `A[r][kk]` of a tile sits (see [`Rows`]): `kk·12 + r` packed, `r·lda + kk` strided.
/// The tile kernels take `strided` as a constant, so this folds to one of the two.
#[inline(always)]
pub(crate) fn a_offset(strided: bool, lda: usize, r: usize, kk: usize) -> usize {
    if strided { r * lda + kk } else { kk * MR + r }
}

/// One tile of up to 12 rows × 32 columns, the arguments of [`tile`]:
/// `c[r, j] = Σ_k A[r][k] · b[k][j] (+ bias[j])` for `r < rows`, `j < valid`, added to the
/// current `c` if `accumulate`; columns from `valid` to 32 are neither read nor written.
/// `A[r][kk]` is read as `layout` says.
#[derive(Clone, Copy)]
pub(crate) struct Tile {
    /// Terms of the sum.
    pub(crate) k: usize,
    /// The activations.
    pub(crate) a: *const f32,
    /// Where `A[r][kk]` is in `a`.
    pub(crate) layout: Rows,
    /// The panel, `[k][32]`.
    pub(crate) b: *const f32,
    /// The output's first element.
    pub(crate) c: *mut f32,
    /// The output's row stride.
    pub(crate) ldc: usize,
    /// Rows of the tile.
    pub(crate) rows: usize,
    /// Columns written.
    pub(crate) valid: usize,
    /// Null, or 32 floats added to every row.
    pub(crate) bias: *const f32,
    /// Add to the output instead of overwriting it.
    pub(crate) accumulate: bool,
}

/// Computes the tile `t` on the kernels of `isa`.
///
/// # Safety
/// The CPU must have `isa`; `1 <= rows <= 12`, `valid <= 32`; `a` must hold `k·12` floats
/// (`(rows − 1)·lda + k` when strided), `b` `k·32` 64-byte-aligned floats, `bias` null or 32
/// floats, and rows `0..rows` of stride `ldc` from `c` must be writable for `valid` floats
/// each.
#[inline]
pub(crate) unsafe fn tile(isa: Isa, t: Tile) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the CPU has `isa` and the buffers are as `tile` requires (the caller's promise).
    unsafe {
        match isa.0 {
            Kind::Avx512 => x86::tile_avx512(t),
            Kind::Avx2 => x86::tile_avx2(t),
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = isa;
        // SAFETY: forwarded from the caller.
        unsafe { scalar(t) }
    }
}

/// [`tile`] without vector instructions (CPUs other than x86-64), in the order of the vector
/// kernels.
///
/// # Safety
/// As [`tile`].
#[cfg(not(target_arch = "x86_64"))]
unsafe fn scalar(t: Tile) {
    let (strided, lda) = match t.layout {
        Rows::Packed => (false, 0),
        Rows::Strided(lda) => (true, lda),
    };
    for r in 0..t.rows {
        for j in 0..t.valid {
            // SAFETY: inside the buffers the caller vouched for.
            unsafe {
                let o = t.c.add(r * t.ldc + j);
                // The running sum continues from `c`, as in the vector kernels.
                let mut acc = if t.accumulate { *o } else { 0.0 };
                for kk in 0..t.k {
                    let av = *t.a.add(a_offset(strided, lda, r, kk));
                    acc = av.mul_add(*t.b.add(kk * NR + j), acc);
                }
                *o = acc
                    + if t.bias.is_null() {
                        0.0
                    } else {
                        *t.bias.add(j)
                    };
            }
        }
    }
}

/// The vector operations the tile kernel needs, on vectors of `LANES` floats.
///
/// # Safety
/// An implementation's methods use its instruction set: they may only run (inlined into a
/// function compiled with the target features) where the CPU has it.
// Implemented only on x86-64 so far (NEON can follow); the trait and the kernel over it are
// target-independent.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
unsafe trait Simd {
    /// A vector of `LANES` floats.
    type V: Copy;
    /// A lane mask for partial loads and stores.
    type M: Copy;
    /// Floats per vector.
    const LANES: usize;
    /// Rows per register block (two accumulators per row).
    const MAX_ROWS: usize;
    /// Terms of the sum over `k` per loop iteration (1 or 4); the order of the FMAs into each
    /// accumulator is the same either way.
    const UNROLL: usize;

    /// All lanes 0.
    unsafe fn zero() -> Self::V;
    /// All lanes `x`.
    unsafe fn splat(x: f32) -> Self::V;
    /// An aligned load.
    unsafe fn load(p: *const f32) -> Self::V;
    /// An unaligned load.
    unsafe fn loadu(p: *const f32) -> Self::V;
    /// An unaligned store.
    unsafe fn storeu(p: *mut f32, v: Self::V);
    /// `a·b + c`, one rounding.
    unsafe fn fmadd(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// `a + b`.
    unsafe fn add(a: Self::V, b: Self::V) -> Self::V;
    /// The first `min(n, LANES)` lanes.
    unsafe fn mask(n: usize) -> Self::M;
    /// A load of the masked lanes (the others 0); the others are not read.
    unsafe fn load_masked(p: *const f32, m: Self::M) -> Self::V;
    /// A store of the masked lanes; the others are not written.
    unsafe fn store_masked(p: *mut f32, m: Self::M, v: Self::V);
}

/// [`tile`] on the register blocks of `S`: rows in at most two near-equal halves of at most
/// `S::MAX_ROWS`, columns in blocks of two vectors.
///
/// # Safety
/// As [`tile`], on a CPU that has `S`'s instruction set; inlined into a function compiled
/// with its target features.
#[inline(always)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
unsafe fn tile_on<S: Simd>(t: Tile) {
    let block_cols = 2 * S::LANES;
    let first = if t.rows > S::MAX_ROWS {
        t.rows.div_ceil(2)
    } else {
        t.rows
    };
    for (r0, n_rows) in [(0, first), (first, t.rows - first)] {
        if n_rows == 0 {
            continue;
        }
        let a = match t.layout {
            // SAFETY: row r0 < rows of the tile.
            Rows::Packed => unsafe { t.a.add(r0) },
            // SAFETY: row r0 < rows of the tile, each `lda` apart.
            Rows::Strided(lda) => unsafe { t.a.add(r0 * lda) },
        };
        for c0 in (0..NR).step_by(block_cols) {
            if t.valid <= c0 {
                continue;
            }
            // SAFETY: the block lies inside the tile the caller vouched for (a non-null
            // `bias` holds 32 floats).
            let block = unsafe {
                Tile {
                    a,
                    b: t.b.add(c0),
                    c: t.c.add(r0 * t.ldc + c0),
                    rows: n_rows,
                    valid: (t.valid - c0).min(block_cols),
                    bias: if t.bias.is_null() {
                        t.bias
                    } else {
                        t.bias.add(c0)
                    },
                    ..t
                }
            };
            // SAFETY: as above; `n_rows <= S::MAX_ROWS`.
            unsafe { block_on::<S>(block) };
        }
    }
}

/// [`block`] with the row count and the layout as constants, so that exactly `rows`
/// accumulator pairs live in registers.
///
/// # Safety
/// As [`block`], with `1 <= t.rows <= S::MAX_ROWS`.
#[inline(always)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
unsafe fn block_on<S: Simd>(t: Tile) {
    macro_rules! run {
        ($($r:literal)*) => {
            match (t.rows, t.layout) {
                $(
                    // Arms past `MAX_ROWS` are constant-false and compiled out.
                    ($r, Rows::Packed) if $r <= S::MAX_ROWS => block::<S, $r, false>(t, 0),
                    ($r, Rows::Strided(lda)) if $r <= S::MAX_ROWS => block::<S, $r, true>(t, lda),
                )*
                _ => {}
            }
        };
    }
    // SAFETY: forwarded from the caller.
    unsafe { run!(1 2 3 4 5 6 7 8 9 10 11 12) }
}

/// One `R` × `2·LANES` register block: `c[r, j] = Σ_k A[r][k] · b[k·32 + j] (+ bias[j])` for
/// `r < R`, `j < valid`, added to the current `c` if `accumulate`; columns from `valid` on are
/// neither read nor written. `A[r][kk]` is `a[kk·12 + r]`, or with `STRIDED`
/// `a[r·lda + kk]` (the rows read in place, no packing).
///
/// # Safety
/// The CPU must have `S`'s instruction set; `a` must hold what the layout reads for `R` rows
/// and `k` terms, `b` `k` rows of stride 32 floats aligned to the vector width, `bias` null
/// or `2·LANES` floats, and rows `0..R` of stride `ldc` from `c` must be writable for
/// `valid ≤ 2·LANES` floats each.
#[inline(always)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
unsafe fn block<S: Simd, const R: usize, const STRIDED: bool>(t: Tile, lda: usize) {
    let (a, b, c, ldc, valid) = (t.a, t.b, t.c, t.ldc, t.valid);
    let full = valid == 2 * S::LANES;
    // SAFETY: the CPU has `S`'s instruction set (the caller's promise); every pointer below
    // stays inside the buffers the caller vouched for, as each comment says.
    unsafe {
        let (m0, m1) = (S::mask(valid), S::mask(valid.saturating_sub(S::LANES)));
        let mut acc = [[S::zero(); 2]; R];
        if t.accumulate {
            for (r, acc_r) in acc.iter_mut().enumerate() {
                // Row r < R of the block; partial rows load only `valid` columns.
                let row = c.add(r * ldc);
                if full {
                    acc_r[0] = S::loadu(row);
                    acc_r[1] = S::loadu(row.add(S::LANES));
                } else {
                    acc_r[0] = S::load_masked(row, m0);
                    acc_r[1] = S::load_masked(row.add(S::LANES), m1);
                }
            }
        }
        // One term of the sum over k for every accumulator, in order: kk < k, so the reads of
        // `b` and of `a` (r < R) are inside the buffers.
        // (A macro rather than a closure: a closure is a function of its own, compiled
        // without the target features, and must not stand between the kernel and its
        // intrinsics.)
        macro_rules! step {
            ($kk:expr) => {{
                let kk = $kk;
                let (b0, b1) = (S::load(b.add(kk * NR)), S::load(b.add(kk * NR + S::LANES)));
                for (r, acc_r) in acc.iter_mut().enumerate() {
                    let av = S::splat(*a.add(a_offset(STRIDED, lda, r, kk)));
                    acc_r[0] = S::fmadd(av, b0, acc_r[0]);
                    acc_r[1] = S::fmadd(av, b1, acc_r[1]);
                }
            }};
        }
        // Four terms per iteration with AVX2: on Zen 3 the loop one term at a time ran the
        // 6 × 16 block at 74–78 GFLOP/s on one core (L1-resident operands), four at a time at
        // 87–89, of an FMA peak of 97–100.
        let mut kk = 0;
        if S::UNROLL == 4 {
            while kk + 4 <= t.k {
                step!(kk);
                step!(kk + 1);
                step!(kk + 2);
                step!(kk + 3);
                kk += 4;
            }
        }
        while kk < t.k {
            step!(kk);
            kk += 1;
        }
        let (bias0, bias1) = if t.bias.is_null() {
            (S::zero(), S::zero())
        } else {
            // A non-null `bias` holds 2·LANES floats.
            (S::loadu(t.bias), S::loadu(t.bias.add(S::LANES)))
        };
        for (r, acc_r) in acc.iter().enumerate() {
            // Row r < R of the block; partial rows store only `valid` columns.
            let row = c.add(r * ldc);
            let (v0, v1) = (S::add(acc_r[0], bias0), S::add(acc_r[1], bias1));
            if full {
                S::storeu(row, v0);
                S::storeu(row.add(S::LANES), v1);
            } else {
                S::store_masked(row, m0, v0);
                S::store_masked(row.add(S::LANES), m1, v1);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::{Simd, Tile, tile_on};

    /// One instruction set: its [`Simd`] implementation from its intrinsics, and the entry
    /// point of the tile kernel compiled with its target features.
    macro_rules! isa {
        (
            $(#[$doc:meta])* $isa:ident, $entry:ident, $features:literal,
            vector = $v:ty, mask = $m:ty, lanes = $lanes:literal, rows = $rows:literal,
            unroll = $unroll:literal,
            zero = $zero:ident, splat = $splat:ident, load = $load:ident, loadu = $loadu:ident,
            storeu = $storeu:ident, fmadd = $fmadd:ident, add = $add:ident,
            mask_of = |$n:ident| $mask:expr,
            load_masked = |$lp:ident, $lm:ident| $load_masked:expr,
            store_masked = |$sp:ident, $sm:ident, $sv:ident| $store_masked:expr $(,)?
        ) => {
            $(#[$doc])*
            struct $isa;

            #[doc = concat!("[`super::tile`] compiled for ", $features, ".")]
            ///
            /// # Safety
            /// As [`super::tile`], on a CPU with these features.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn $entry(t: Tile) {
                // SAFETY: forwarded from the caller.
                unsafe { tile_on::<$isa>(t) }
            }

            // SAFETY: every method is one intrinsic of the instruction set (the pointers are
            // the caller's); they are inlined into the entry point compiled for it.
            unsafe impl Simd for $isa {
                type V = $v;
                type M = $m;
                const LANES: usize = $lanes;
                const MAX_ROWS: usize = $rows;
                const UNROLL: usize = $unroll;

                #[inline(always)]
                unsafe fn zero() -> $v {
                    // SAFETY: the trait's contract.
                    unsafe { $zero() }
                }
                #[inline(always)]
                unsafe fn splat(x: f32) -> $v {
                    // SAFETY: the trait's contract.
                    unsafe { $splat(x) }
                }
                #[inline(always)]
                unsafe fn load(p: *const f32) -> $v {
                    // SAFETY: the caller's pointer, aligned to the vector width.
                    unsafe { $load(p) }
                }
                #[inline(always)]
                unsafe fn loadu(p: *const f32) -> $v {
                    // SAFETY: the caller's pointer.
                    unsafe { $loadu(p) }
                }
                #[inline(always)]
                unsafe fn storeu(p: *mut f32, v: $v) {
                    // SAFETY: the caller's pointer.
                    unsafe { $storeu(p, v) }
                }
                #[inline(always)]
                unsafe fn fmadd(a: $v, b: $v, c: $v) -> $v {
                    // SAFETY: the trait's contract.
                    unsafe { $fmadd(a, b, c) }
                }
                #[inline(always)]
                unsafe fn add(a: $v, b: $v) -> $v {
                    // SAFETY: the trait's contract.
                    unsafe { $add(a, b) }
                }
                #[inline(always)]
                #[allow(unused_unsafe)] // AVX-512's mask is plain integer arithmetic.
                unsafe fn mask($n: usize) -> $m {
                    // SAFETY: the trait's contract.
                    unsafe { $mask }
                }
                #[inline(always)]
                unsafe fn load_masked($lp: *const f32, $lm: $m) -> $v {
                    // SAFETY: the caller's pointer; masked-off lanes are not read.
                    unsafe { $load_masked }
                }
                #[inline(always)]
                unsafe fn store_masked($sp: *mut f32, $sm: $m, $sv: $v) {
                    // SAFETY: the caller's pointer; masked-off lanes are not written.
                    unsafe { $store_masked }
                }
            }
        };
    }

    isa!(
        /// AVX-512F: 16 lanes, a 12-row block.
        Avx512, tile_avx512, "avx512f",
        vector = __m512, mask = __mmask16, lanes = 16, rows = 12, unroll = 1,
        zero = _mm512_setzero_ps, splat = _mm512_set1_ps, load = _mm512_load_ps,
        loadu = _mm512_loadu_ps, storeu = _mm512_storeu_ps, fmadd = _mm512_fmadd_ps,
        add = _mm512_add_ps,
        mask_of = |n| ((1u32 << n.min(16)) - 1) as __mmask16,
        load_masked = |p, m| _mm512_maskz_loadu_ps(m, p),
        store_masked = |p, m, v| _mm512_mask_storeu_ps(p, m, v),
    );

    isa!(
        /// AVX2 + FMA: 8 lanes, a 6-row block, the sum over `k` four terms per iteration.
        Avx2, tile_avx2, "avx2,fma",
        vector = __m256, mask = __m256i, lanes = 8, rows = 6, unroll = 4,
        zero = _mm256_setzero_ps, splat = _mm256_set1_ps, load = _mm256_load_ps,
        loadu = _mm256_loadu_ps, storeu = _mm256_storeu_ps, fmadd = _mm256_fmadd_ps,
        add = _mm256_add_ps,
        mask_of = |n| _mm256_cmpgt_epi32(
            _mm256_set1_epi32(n.min(8) as i32),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        ),
        load_masked = |p, m| _mm256_maskload_ps(p, m),
        store_masked = |p, m, v| _mm256_maskstore_ps(p, m, v),
    );
}
