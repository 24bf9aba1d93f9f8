//! Multi-head attention on host buffers: each head's `Q Kᵀ` and `P V` through the packed
//! tile kernel, with `Kᵀ` and `V` packed per head and the queries read in place.

use rayon::prelude::*;

use crate::buffers::{SharedOut, fit, with_scratch};
use crate::gemm::pack::{pack_rows, pack_transposed};
use crate::gemm::{Line, panel_product};
use crate::isa::{Isa, isa};
use crate::math::{exp_with, lane_reduce};

/// Per-thread buffers of [`attend_packed`], kept between calls (the attention of one
/// forward runs hundreds of head products; fresh zeroed buffers cost more than the softmax).
#[derive(Default)]
pub(crate) struct AttendScratch {
    pub(crate) kt: Vec<Line>,
    pub(crate) vp: Vec<Line>,
    pub(crate) scores: Vec<f32>,
}

thread_local! {
    static ATTEND_SCRATCH: std::cell::RefCell<AttendScratch> =
        std::cell::RefCell::new(AttendScratch::default());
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
/// kept (see [`PackedMatrix::matmul_into`](crate::PackedMatrix::matmul_into)). Returns `None` (and leaves `out` alone) if a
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
pub(crate) fn per_head(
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
pub(crate) fn attend_head(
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
/// allocation kept (see [`PackedMatrix::matmul_into`](crate::PackedMatrix::matmul_into)). Returns `None` (and leaves `out`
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

/// Where one head's rows sit in a buffer: row `j` is `data[j·stride + col ..][..d_head]`.
#[derive(Clone, Copy)]
pub(crate) struct HeadRows<'a> {
    pub(crate) data: &'a [f32],
    pub(crate) stride: usize,
    pub(crate) col: usize,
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
pub(crate) fn attend(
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
pub(crate) fn attend_packed(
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
pub(crate) struct AttendHeads<'a> {
    pub(crate) q: HeadRows<'a>,
    pub(crate) k: HeadRows<'a>,
    pub(crate) v: HeadRows<'a>,
    pub(crate) n_q: usize,
    pub(crate) n_k: usize,
    pub(crate) d_head: usize,
}

/// The body of [`attend_packed`] (inlined into its wrappers compiled for `isa`, so that the
/// softmax and the packing loops vectorise).
#[inline(always)]
pub(crate) fn attend_in(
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
pub(crate) fn softmax_row<const FUSED: bool>(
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
pub(crate) fn score_block<const W: usize>(
    scores: &mut [f32],
    q: &[f32],
    kt: &[f32],
    lp: usize,
    j0: usize,
) {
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
pub(crate) fn out_block<const W: usize>(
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
