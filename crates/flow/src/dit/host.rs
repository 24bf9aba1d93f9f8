//! The HOIDiT's blocks and final layer on host buffers, for inference on a host-CPU device
//! with the packed kernels ([`HoiDit::use_cpu_kernels`]); the scene model's 12-chunk blocks
//! too (`SceneHoiDit`: the scene cross-attention after the text one, the global token in the
//! time condition of the passes that take it).
//!
//! The burn path runs each block as a chain of tensor operations, each of which allocates,
//! copies layouts (heads split and merged) and synchronises; at the paper sizes on a 2-core
//! CPU those made up about a third of the generation time around the matrix products. Here
//! the activations stay in row-major `[batch·frames, d]` buffers from the first block to the
//! output: layer norm and adaLN modulation run in the packing tasks of the product that
//! reads them (`kernels::NormModulate`), attention reads heads in place
//! (`kernels::attention_rows`, `cross_attention_rows`), and the feed-forward's GELU and
//! every gated residual run inside the products' own tasks (`kernels::Activation`,
//! `kernels::GatedResidual`), all into buffers kept between forwards ([`Buffers`]). The
//! arithmetic is the burn path's (spec §2.4), to `f32` rounding; the fixtures hold both paths
//! to the same tolerance.
//!
//! Classifier-free guidance stacks the conditional and unconditional passes into one batch:
//! the embedded input and the time condition are the same for both (only the text differs),
//! so they are computed once, and every product sees twice the rows.

use std::sync::Arc;

use burn::tensor::Tensor;

use crate::dit::layers::{KeyValue, LayerNorm};
use crate::dit::model::{DitInput, EncodedText, FINAL_LN_EPS, HoiDit, Prediction};
use crate::error::{Error, Result};
use crate::weights::raw;
use flowhoi_kernels::{
    Activation, AttentionShape, Finish, GatedResidual, NormModulate, PackedMatrix, add_gated,
    attention_rows_into, cross_attention_rows_into, gelu_erf_fused,
};

/// Scores of padded keys get this added (their weight underflows to 0).
const MASKED: f32 = -1e30;

/// The text keys and values of every block on the host, per sample.
pub(crate) struct HostText {
    /// Per block, `[batch, heads, keys, d_head]`.
    k: Vec<Vec<f32>>,
    /// Per block, `[batch, heads, keys, d_head]`.
    v: Vec<Vec<f32>>,
    /// `[batch, keys]` (0 or [`MASKED`]), empty without a padding mask.
    key_bias: Vec<f32>,
    batch: usize,
    /// Per sample, if all its text tokens are the same vector (the unconditional text of CFG:
    /// the projection of a zero embedding), every block's cross-attention output, `[d]`.
    /// Identical keys get identical scores, so the softmax is uniform over the unmasked keys
    /// and every query receives the one value row: the attention, and the query projection
    /// before it, need not run.
    uniform: Vec<Option<Vec<Vec<f32>>>>,
}

impl std::fmt::Debug for HostText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HostText")
            .field("blocks", &self.k.len())
            .field("batch", &self.batch)
            .finish_non_exhaustive()
    }
}

impl HostText {
    /// `text`'s keys, values and padding read back from the device, and the outputs of
    /// uniform contexts.
    pub(crate) fn new(model: &HoiDit, text: &EncodedText) -> Result<Self> {
        let mut k = Vec::with_capacity(text.kv.len());
        let mut v = Vec::with_capacity(text.kv.len());
        for kv in &text.kv {
            k.push(raw(&kv.k)?.data);
            v.push(raw(&kv.v)?.data);
        }
        let [batch, keys, d] = text.tokens.dims();
        let key_bias: Vec<f32> = match &text.key_padding {
            Some(m) => m
                .clone()
                .int()
                .to_data()
                .iter::<i64>()
                .map(|p| if p != 0 { MASKED } else { 0.0 })
                .collect(),
            None => Vec::new(),
        };
        let tokens = raw(&text.tokens)?.data;
        let mut uniform = Vec::with_capacity(batch);
        for b in 0..batch {
            let rows = &tokens[b * keys * d..(b + 1) * keys * d];
            let first = &rows[..d.min(rows.len())];
            let same = keys > 0 && rows.chunks_exact(d).all(|r| r == first);
            let live = key_bias.is_empty() || key_bias[b * keys..(b + 1) * keys].contains(&0.0);
            uniform.push(if same && live {
                Some(model.uniform_text_outputs(first)?)
            } else {
                None
            });
        }
        Ok(HostText {
            k,
            v,
            key_bias,
            batch,
            uniform,
        })
    }

    /// Sample `b`'s slice of `block`'s keys, values and key bias.
    fn sample(&self, block: usize, b: usize) -> (&[f32], &[f32], &[f32]) {
        let per = self.k[block].len() / self.batch.max(1);
        let keys = self.key_bias.len() / self.batch.max(1);
        (
            &self.k[block][b * per..(b + 1) * per],
            &self.v[block][b * per..(b + 1) * per],
            self.key_bias.get(b * keys..(b + 1) * keys).unwrap_or(&[]),
        )
    }
}

/// The scene keys and values of every scene block on the host, per sample (the scene
/// model, `SceneHoiDit::encode_scene`).
pub(crate) struct HostScene {
    /// Per scene block, `[batch, heads, keys, d_head]`.
    k: Vec<Vec<f32>>,
    /// Per scene block, `[batch, heads, keys, d_head]`.
    v: Vec<Vec<f32>>,
    batch: usize,
}

impl std::fmt::Debug for HostScene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HostScene")
            .field("blocks", &self.k.len())
            .field("batch", &self.batch)
            .finish_non_exhaustive()
    }
}

impl HostScene {
    /// The keys and values `kv` (one per scene block) of `batch` samples, read back from the
    /// device.
    pub(crate) fn new(kv: &[KeyValue], batch: usize) -> Result<Self> {
        let mut k = Vec::with_capacity(kv.len());
        let mut v = Vec::with_capacity(kv.len());
        for kv in kv {
            k.push(raw(&kv.k)?.data);
            v.push(raw(&kv.v)?.data);
        }
        Ok(HostScene { k, v, batch })
    }

    /// Sample `b`'s slice of scene block `block`'s keys and values.
    fn sample(&self, block: usize, b: usize) -> Option<(&[f32], &[f32])> {
        let (k, v) = (self.k.get(block)?, self.v.get(block)?);
        let per = k.len() / self.batch.max(1);
        Some((
            k.get(b * per..(b + 1) * per)?,
            v.get(b * per..(b + 1) * per)?,
        ))
    }
}

/// One pass (copy of the batch) of a stacked host forward: its text (absent for none), and
/// the scene model's global token if it joins this pass's time condition.
#[derive(Clone, Copy)]
pub(crate) struct Pass<'a> {
    pub(crate) text: Option<&'a EncodedText>,
    pub(crate) global: Option<&'a Tensor<2>>,
}

fn mismatch(what: &str) -> Error {
    Error::InvalidConfig {
        reason: format!("host forward: {what} does not match the model's widths"),
    }
}

/// The packed copy of a layer's weights, or an error naming `what`.
fn packed<'a>(p: &'a Option<Arc<PackedMatrix>>, what: &str) -> Result<&'a PackedMatrix> {
    p.as_deref()
        .ok_or_else(|| mismatch(&format!("{what} (no packed copy)")))
}

/// `x` times a layer's packed weights, or an error naming `what`.
fn product(p: &Option<Arc<PackedMatrix>>, x: &[f32], what: &str) -> Result<Vec<f32>> {
    packed(p, what)?.matmul(x).ok_or_else(|| mismatch(what))
}

/// `x` times a layer's packed weights into `out`, then `finish` on it (an activation, or
/// the gated residual into `h`), or an error naming `what`.
fn product_finish(
    p: &Option<Arc<PackedMatrix>>,
    x: &[f32],
    out: &mut Vec<f32>,
    finish: &impl Finish,
    what: &str,
) -> Result<()> {
    packed(p, what)?
        .matmul_finish(x, out, finish)
        .ok_or_else(|| mismatch(what))
}

/// `h += gate ⊙ (x W + b)` with a layer's packed weights (`out` holds the product), or an
/// error naming `what`.
fn product_gated(
    p: &Option<Arc<PackedMatrix>>,
    x: &[f32],
    out: &mut Vec<f32>,
    (h, gate, d): (&mut [f32], &[f32], usize),
    what: &str,
) -> Result<()> {
    let finish = GatedResidual::new(h, gate, d).ok_or_else(|| mismatch(what))?;
    product_finish(p, x, out, &finish, what)
}

/// `finish` on `(LN(x)·γ + β)·(1 + scale) + shift` times a layer's packed weights, into
/// `out`, with `norm`'s parameters (read back from the device) and eps; the norm runs in the
/// product's packing tasks ([`NormModulate`]). Or an error naming `what`.
#[allow(clippy::too_many_arguments)]
fn normed_product(
    p: &Option<Arc<PackedMatrix>>,
    x: &[f32],
    d: usize,
    norm: &LayerNorm,
    mods: [&[f32]; 2],
    out: &mut Vec<f32>,
    finish: &impl Finish,
    what: &str,
) -> Result<()> {
    let affine = match (&norm.weight, &norm.bias) {
        (Some(g), Some(b)) => Some((raw(&g.val())?.data, raw(&b.val())?.data)),
        _ => None,
    };
    let affine = affine.as_ref().map(|(g, b)| (&g[..], &b[..]));
    let m = x.len().checked_div(d).unwrap_or(0);
    let prepare = NormModulate::new(m, d, affine, norm.eps, mods).ok_or_else(|| mismatch(what))?;
    packed(p, what)?
        .matmul_fused(x, out, &prepare, finish)
        .ok_or_else(|| mismatch(what))
}

/// The host forward's working buffers: the residual stream `h`, the wide products `w` (q|k|v,
/// the feed-forward's hidden layer), the self-attention output `a`, the text attention's
/// queries `tq` and output `ta`, and a product `o` (each used at one length, so that none is
/// regrown and cleared from block to block). Kept between forwards ([`SPARE_BUFFERS`]): a
/// sampler runs the same shapes a hundred times, and at a guided batch of 16 these are
/// 13–39 MB each, which fresh allocations would fault in page by page on every product (a
/// fifth of the run's time was the kernel clearing pages).
#[derive(Default)]
struct Buffers {
    h: Vec<f32>,
    w: Vec<f32>,
    a: Vec<f32>,
    tq: Vec<f32>,
    ta: Vec<f32>,
    o: Vec<f32>,
}

/// [`Buffers`] not in use. A forward takes one (or starts a fresh one) and puts it back, so
/// there are as many as forwards have run at once — one for a sampler — whichever pool
/// thread ran them (a per-thread buffer would have been kept once per worker).
static SPARE_BUFFERS: std::sync::Mutex<Vec<Buffers>> = std::sync::Mutex::new(Vec::new());

/// The spare buffers, also after a panic elsewhere left the lock poisoned (a `Vec` of
/// buffers whose contents every forward overwrites cannot be left inconsistent).
fn spare_buffers() -> std::sync::MutexGuard<'static, Vec<Buffers>> {
    SPARE_BUFFERS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Frees the working buffers that host forwards ([`HoiDit::use_cpu_kernels`]) keep between
/// calls (about 90 MB after a guided batch of 16 at the paper's interaction size, 5 MB after
/// one sequence). The next forward allocates them again.
pub fn release_host_buffers() {
    spare_buffers().clear();
}

/// Chunk `i` of every sample's modulation row (`[batch, k·d]` → `[batch, d]`).
fn chunk(m: &[f32], k: usize, d: usize, i: usize) -> Vec<f32> {
    m.chunks_exact(k * d)
        .flat_map(|row| row[i * d..(i + 1) * d].iter().copied())
        .collect()
}

impl HoiDit {
    /// Every block's text cross-attention output for a context whose tokens all equal
    /// `token`: the output projection of that token's value row.
    fn uniform_text_outputs(&self, token: &[f32]) -> Result<Vec<Vec<f32>>> {
        let d = token.len();
        self.blocks
            .iter()
            .map(|blk| {
                let kv = product(&blk.cross_attn.packed_qkv, token, "text keys and values")?;
                product(
                    &blk.cross_attn.out_proj.packed,
                    &kv[2 * d..3 * d],
                    "cross-attention output",
                )
            })
            .collect()
    }

    /// True if every layer the host forward uses is packed (scene blocks' scene attention
    /// included).
    pub(crate) fn host_ready(&self) -> bool {
        self.final_linear.packed.is_some()
            && self.final_ada_ln_modulation.packed.is_some()
            && self.blocks.iter().all(|b| {
                b.scene_cross_attn
                    .as_ref()
                    .is_none_or(|a| a.packed_q.is_some() && a.out_proj.packed.is_some())
                    && b.norm_scene.is_some() == b.scene_cross_attn.is_some()
                    && b.self_attn.packed_qkv.is_some()
                    && b.self_attn.out_proj.packed.is_some()
                    && b.cross_attn.packed_q.is_some()
                    && b.cross_attn.packed_qkv.is_some()
                    && b.cross_attn.out_proj.packed.is_some()
                    && b.linear1.packed.is_some()
                    && b.linear2.packed.is_some()
                    && b.ada_ln_modulation.packed.is_some()
            })
    }

    /// `x̂₁` for `input` once per entry of `texts` (sample `j` of copy `c` at row block
    /// `c·batch + j`), `[copies·batch·frames·F]` row-major. `None` if the host path does not
    /// apply (layers not packed, or some copies with text and some without).
    pub(crate) fn forward_host(
        &self,
        input: &DitInput<'_>,
        texts: &[Option<&EncodedText>],
    ) -> Result<Option<Vec<f32>>> {
        let passes: Vec<Pass<'_>> = texts
            .iter()
            .map(|&text| Pass { text, global: None })
            .collect();
        self.forward_host_with(input, &passes, None)
    }

    /// [`HoiDit::forward_host`] for the scene model's trunk: each copy with its text and
    /// (optionally) the global token added to its time condition, and every copy attending
    /// to `scene`'s tokens in the scene blocks (none without `scene`, as the burn path).
    pub(crate) fn forward_host_with(
        &self,
        input: &DitInput<'_>,
        passes: &[Pass<'_>],
        scene: Option<&HostScene>,
    ) -> Result<Option<Vec<f32>>> {
        let with_text = passes.iter().filter(|c| c.text.is_some()).count();
        if !self.host_ready() || passes.is_empty() || (with_text != 0 && with_text != passes.len())
        {
            return Ok(None);
        }
        let run = || {
            let mut bufs = spare_buffers().pop().unwrap_or_default();
            let out = self.forward_host_in(&mut bufs, input, passes, scene);
            spare_buffers().push(bufs);
            out
        };
        // Called from outside the pool (the sampler's thread), every parallel step of the
        // forward — a dozen per block — would be injected into the pool while this thread
        // sleeps on a latch, then woken: at one sequence, 5–6% of the run went to the
        // scheduler (perf). Run the whole forward on a worker instead, which takes part in
        // its own parallel steps; the caller sleeps once. (A guided grasp forward, one
        // sequence: 18–27 → 13–14 ms.)
        if rayon::current_thread_index().is_some() {
            return run().map(Some);
        }
        let (out, ()) = rayon::join(run, || ());
        out.map(Some)
    }

    /// [`HoiDit::forward_host`] on `bufs`.
    fn forward_host_in(
        &self,
        bufs: &mut Buffers,
        input: &DitInput<'_>,
        passes: &[Pass<'_>],
        scene: Option<&HostScene>,
    ) -> Result<Vec<f32>> {
        let (h0, c_plain) = self.embed(input, None)?;
        let [b, t, d] = h0.dims();
        let copies = passes.len();
        let Buffers { h, w, a, tq, ta, o } = bufs;
        if let Some(s) = scene
            && s.batch != b
        {
            return Err(Error::TensorShape {
                what: "scene batch".into(),
                expected: vec![b],
                got: vec![s.batch],
            });
        }
        let c_plain = raw(&c_plain)?.data;
        let mut c_act = Vec::with_capacity(copies * c_plain.len());
        for c in passes {
            match c.global {
                Some(g) => c_act.extend(raw(&self.condition(&input.t, Some(g.clone()))?)?.data),
                None => c_act.extend_from_slice(&c_plain),
            }
        }
        // Until the first text cross-attention every copy holds the same rows (only the
        // text differs), so `h` starts as one copy: the first block's self-attention runs
        // once, and its result is repeated (every row's products are computed alike whatever
        // the other rows, so this is the same, bit for bit, as running every copy). Not so
        // when a global token changes some copies' time condition (the scene model's
        // conditional pass): then every copy runs from the start.
        h.clear();
        h.extend_from_slice(&raw(&h0)?.data);
        if passes.iter().any(|c| c.global.is_some()) {
            repeat_in_place(h, copies);
        }
        let hosts = passes
            .iter()
            .filter_map(|c| c.text)
            .map(|tx| match &tx.host {
                Some(x) if x.k.len() == self.blocks.len() => Ok(Arc::clone(x)),
                _ => HostText::new(self, tx).map(Arc::new),
            })
            .collect::<Result<Vec<_>>>()?;
        if hosts.iter().any(|x| x.batch != b) {
            return Err(Error::TensorShape {
                what: "text batch".into(),
                expected: vec![b],
                got: hosts.iter().map(|x| x.batch).collect(),
            });
        }
        let heads = self.config.heads;
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        let one_copy = b * t * d;
        let mut scene_block = 0;
        for (i, blk) in self.blocks.iter().enumerate() {
            let m = product(&blk.ada_ln_modulation.packed, &c_act, "adaLN modulation")?;
            let k = if blk.scene_cross_attn.is_some() {
                12
            } else {
                9
            };
            let ch = |j: usize| chunk(&m, k, d, j);
            // Self-attention, over the samples `h` holds (one copy in the first block).
            let held = h.len() / (t * d).max(1);
            let shape = AttentionShape {
                batch: held,
                len: t,
                heads,
                d_head: dh,
            };
            let mods = [&ch(0)[..held * d], &ch(1)[..held * d]];
            let (p, what) = (&blk.self_attn.packed_qkv, "norm1 and self-attention q|k|v");
            normed_product(p, h, d, &blk.norm1, mods, w, &(), what)?;
            attention_rows_into(w, shape, scale, &[], &[], a)
                .ok_or_else(|| mismatch("self-attention"))?;
            let gate = &ch(2)[..held * d];
            let what = "self-attention output";
            product_gated(&blk.self_attn.out_proj.packed, a, o, (h, gate, d), what)?;
            if h.len() == one_copy && copies > 1 {
                repeat_in_place(h, copies);
            }
            // Text cross-attention: the samples with real text attend; those whose context
            // is uniform (see `HostText::uniform`) add their constant output. The stacked
            // CFG batch puts the unconditional copies last, so the attending samples are a
            // prefix; otherwise every sample attends.
            if !hosts.is_empty() {
                let per: Vec<(&HostText, usize)> = hosts
                    .iter()
                    .flat_map(|x| (0..b).map(move |j| (&**x, j)))
                    .collect();
                let constant: Vec<Option<&[f32]>> = per
                    .iter()
                    .map(|(x, j)| x.uniform[*j].as_ref().map(|o| &o[i][..]))
                    .collect();
                let attend = constant
                    .iter()
                    .rposition(|c| c.is_none())
                    .map_or(0, |last| last + 1);
                let (gate, rows) = (ch(5), attend * t * d);
                if attend > 0 {
                    let (shift_ca, scale_ca) = (ch(3), ch(4));
                    let mods = [&shift_ca[..attend * d], &scale_ca[..attend * d]];
                    let (p, what) = (
                        &blk.cross_attn.packed_q,
                        "norm_ca and cross-attention query",
                    );
                    normed_product(p, &h[..rows], d, &blk.norm_ca, mods, tq, &(), what)?;
                    let kv: Vec<_> = per[..attend].iter().map(|(x, j)| x.sample(i, *j)).collect();
                    let ks: Vec<&[f32]> = kv.iter().map(|p| p.0).collect();
                    let vs: Vec<&[f32]> = kv.iter().map(|p| p.1).collect();
                    let kbs: Vec<&[f32]> = kv.iter().map(|p| p.2).collect();
                    cross_attention_rows_into(tq, &ks, &vs, &kbs, (heads, dh), scale, ta)
                        .ok_or_else(|| mismatch("text keys and values"))?;
                    let (p, gate) = (&blk.cross_attn.out_proj.packed, &gate[..attend * d]);
                    let what = "cross-attention output";
                    product_gated(p, ta, o, (&mut h[..rows], gate, d), what)?;
                }
                for (s, c) in constant.iter().enumerate().skip(attend) {
                    let o = c.ok_or_else(|| mismatch("a uniform text context"))?;
                    let g = &gate[s * d..(s + 1) * d];
                    for row in h[s * t * d..(s + 1) * t * d].chunks_exact_mut(d) {
                        add_gated(row, o, g);
                    }
                }
            }
            // Scene cross-attention (scene blocks, with scene tokens): every copy attends to
            // its sample's tokens, without padding.
            if let (Some(attn), Some(norm)) = (&blk.scene_cross_attn, &blk.norm_scene) {
                if let Some(s) = scene {
                    let mods = [&ch(6)[..], &ch(7)[..]];
                    let (p, what) = (&attn.packed_q, "norm_scene and scene query");
                    normed_product(p, h, d, norm, mods, tq, &(), what)?;
                    let kv = (0..copies * b)
                        .map(|r| s.sample(scene_block, r % b))
                        .collect::<Option<Vec<_>>>()
                        .ok_or_else(|| mismatch("scene keys and values (blocks)"))?;
                    let ks: Vec<&[f32]> = kv.iter().map(|p| p.0).collect();
                    let vs: Vec<&[f32]> = kv.iter().map(|p| p.1).collect();
                    cross_attention_rows_into(tq, &ks, &vs, &[], (heads, dh), scale, ta)
                        .ok_or_else(|| mismatch("scene keys and values"))?;
                    let what = "scene cross-attention output";
                    product_gated(&attn.out_proj.packed, ta, o, (h, &ch(8), d), what)?;
                }
                scene_block += 1;
            }
            // Feed-forward.
            let (p, gelu) = (&blk.linear1.packed, Activation(gelu_erf_fused));
            let mods = [&ch(k - 3)[..], &ch(k - 2)[..]];
            normed_product(p, h, d, &blk.norm2, mods, w, &gelu, "norm2 and linear1")?;
            product_gated(&blk.linear2.packed, w, o, (h, &ch(k - 1), d), "linear2")?;
        }
        if h.len() == one_copy && copies > 1 {
            repeat_in_place(h, copies); // A model without blocks.
        }
        // The final layer: `Linear(LN(h)·(1 + scale) + shift)`.
        let fm = product(
            &self.final_ada_ln_modulation.packed,
            &c_act,
            "final modulation",
        )?;
        let plain = LayerNorm::plain(FINAL_LN_EPS);
        let mods = [&chunk(&fm, 2, d, 0)[..], &chunk(&fm, 2, d, 1)[..]];
        let mut out = Vec::new();
        let (p, what) = (&self.final_linear.packed, "final norm and linear");
        normed_product(p, h, d, &plain, mods, &mut out, &(), what)?;
        if self.prediction != Prediction::X1 {
            let x = raw(&input.x)?.data;
            self.prediction.x1_from_head_host(&mut out, &x, &input.t);
        }
        Ok(out)
    }
}

/// `v` followed by `copies − 1` more copies of itself, in place.
fn repeat_in_place(v: &mut Vec<f32>, copies: usize) {
    let len = v.len();
    v.reserve(len * copies.saturating_sub(1));
    for _ in 1..copies {
        v.extend_from_within(..len);
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Tensor, TensorData};

    use super::*;
    use crate::dit::{DitConfig, PoseCondType};
    use crate::kernels::cross_attention_rows;
    use crate::weights::WeightMap;

    fn model() -> HoiDit {
        let config = DitConfig {
            n_feats: 9,
            latent_dim: 32,
            ff_size: 64,
            layers: 2,
            heads: 2,
            text_dim: 16,
            use_pose_cond: true,
            pose_cond_type: PoseCondType::Full,
            grasp_frame: 3,
            use_bps: false,
            bps_dim: 12,
            bps_hidden: 8,
            bps_encoder_hidden: 512,
        };
        HoiDit::from_weights(&config, WeightMap::random(3), &Device::default())
            .expect("a valid configuration")
    }

    #[test]
    fn only_the_unconditional_text_is_uniform_and_its_shortcut_is_the_attention() {
        let m = model();
        if !m.host_ready() {
            return; // Neither AVX-512F nor AVX2 here: the host path does not run.
        }
        let (b, s) = (2, 5);
        let emb: Vec<f32> = (0..b * s * 16)
            .map(|i| ((i * 37 % 23) as f32 - 11.0) / 7.0)
            .collect();
        let emb: Tensor<3> = Tensor::from_data(TensorData::new(emb, [b, s, 16]), &m.device());
        // Sample 1 pads its last two tokens.
        let mask = vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0];
        let mask: Tensor<2> = Tensor::from_data(TensorData::new(mask, [b, s]), &m.device());
        let cond = HostText::new(
            &m,
            &m.encode_text(emb.clone(), Some(mask.clone()), false)
                .unwrap(),
        )
        .unwrap();
        let uncond = m.encode_text(emb, Some(mask), true).unwrap();
        let host = HostText::new(&m, &uncond).unwrap();
        assert!(cond.uniform.iter().all(Option::is_none));
        assert!(host.uniform.iter().all(Option::is_some));
        // The shortcut equals attending for real: every query gets the value row.
        let d = 32;
        for (i, blk) in m.blocks.iter().enumerate() {
            let q: Vec<f32> = (0..b * 4 * d)
                .map(|j| (j % 13) as f32 / 13.0 - 0.4)
                .collect();
            let (k0, v0, kb0) = host.sample(i, 0);
            let (k1, v1, kb1) = host.sample(i, 1);
            let a =
                cross_attention_rows(&q, &[k0, k1], &[v0, v1], &[kb0, kb1], (2, 16), 0.25).unwrap();
            let o = blk
                .cross_attn
                .out_proj
                .packed
                .as_deref()
                .unwrap()
                .matmul(&a)
                .unwrap();
            for (j, row) in o.chunks_exact(d).enumerate() {
                let want = host.uniform[j / 4].as_ref().unwrap()[i].clone();
                for (g, w) in row.iter().zip(&want) {
                    assert!((g - w).abs() < 1e-5, "block {i} row {j}: {g} vs {w}");
                }
            }
        }
    }
}
