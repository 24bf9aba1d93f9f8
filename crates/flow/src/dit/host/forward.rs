//! The compiled model's forward: the embedding, the blocks and the final layer on host
//! buffers, for one or more stacked passes.

use flowhoi_kernels::{
    Activation, AttentionShape, Finish, GatedResidual, NormModulate, PackedMatrix, add_gated,
    attention_rows_into, cross_attention_rows_into, gelu_erf_fused,
};

use super::{HostDit, HostScene, HostText, Norm};
use crate::dit::config::PoseCondType;
use crate::dit::model::{DitInput, Prediction, check_dims, check_input, timestep_embedding};
use crate::dit::modulation::Chunk;
use crate::error::{Error, Result};
use crate::weights::raw;

/// One pass (copy of the batch) of a stacked forward: its text (absent for none), and the
/// scene model's global token (`[batch, d]`) if it joins this pass's time condition.
#[derive(Clone, Copy)]
pub(super) struct Pass<'a> {
    pub(super) text: Option<&'a HostText>,
    pub(super) global: Option<&'a [f32]>,
}

/// The forward's working buffers: the residual stream `h`, the wide products `w` (q|k|v,
/// the feed-forward's hidden layer), the self-attention output `a`, the text attention's
/// queries `tq` and output `ta`, and a product `o` (each used at one length, so that none is
/// regrown and cleared from block to block). Kept between forwards by the model: a sampler
/// runs the same shapes a hundred times, and at a guided batch of 16 these are 13–39 MB each,
/// which fresh allocations would fault in page by page on every product (a fifth of the run's
/// time was the kernel clearing pages).
#[derive(Default)]
pub(super) struct Buffers {
    h: Vec<f32>,
    w: Vec<f32>,
    a: Vec<f32>,
    tq: Vec<f32>,
    ta: Vec<f32>,
    o: Vec<f32>,
}

pub(super) fn mismatch(what: &str) -> Error {
    Error::InvalidConfig {
        reason: format!("host model: {what} does not match the model's widths"),
    }
}

/// `x` times `p`, or an error naming `what`.
fn product(p: &PackedMatrix, x: &[f32], what: &str) -> Result<Vec<f32>> {
    p.matmul(x).ok_or_else(|| mismatch(what))
}

/// `h += gate ⊙ (x W + b)` (`out` holds the product), or an error naming `what`.
fn product_gated(
    p: &PackedMatrix,
    x: &[f32],
    out: &mut Vec<f32>,
    (h, gate, d): (&mut [f32], &[f32], usize),
    what: &str,
) -> Result<()> {
    let finish = GatedResidual::new(h, gate, d).ok_or_else(|| mismatch(what))?;
    p.matmul_finish(x, out, &finish)
        .ok_or_else(|| mismatch(what))
}

/// `finish` on `(LN(x)·γ + β)·(1 + scale) + shift` times `p`, into `out`; the norm runs in
/// the product's packing tasks ([`NormModulate`]). Or an error naming `what`.
fn normed_product(
    p: &PackedMatrix,
    (x, d): (&[f32], usize),
    norm: &Norm,
    mods: [&[f32]; 2],
    (out, finish): (&mut Vec<f32>, &impl Finish),
    what: &str,
) -> Result<()> {
    let affine = norm.affine.as_ref().map(|(g, b)| (&g[..], &b[..]));
    let m = x.len().checked_div(d).unwrap_or(0);
    let prepare = NormModulate::new(m, d, affine, norm.eps, mods).ok_or_else(|| mismatch(what))?;
    p.matmul_fused(x, out, &prepare, finish)
        .ok_or_else(|| mismatch(what))
}

/// Chunk `i` of every sample's modulation row (`[batch, k·d]` → `[batch, d]`).
fn chunk(m: &[f32], k: usize, d: usize, i: usize) -> Vec<f32> {
    m.chunks_exact(k * d)
        .flat_map(|row| row[i * d..(i + 1) * d].iter().copied())
        .collect()
}

/// `SiLU(x) = x·σ(x)`, in place.
fn silu(x: &mut [f32]) {
    for v in x {
        *v /= 1.0 + (-*v).exp();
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

/// The released CFG combination `f_u + s·(f_c − f_u)`, in the same order, of a stacked
/// forward's output (`[2·batch, per]`: the conditional samples, then the unconditional).
pub(super) fn combine_guided(out: &[f32], scales: &[f32], per: usize) -> Vec<f32> {
    let (cond, uncond) = out.split_at(scales.len() * per);
    let mut x = Vec::with_capacity(cond.len());
    for ((c, u), s) in cond
        .chunks_exact(per)
        .zip(uncond.chunks_exact(per))
        .zip(scales)
    {
        x.extend(c.iter().zip(u).map(|(c, u)| u + s * (c - u)));
    }
    x
}

/// The embedded input of one forward: `h₀` (`[batch·frames, d]`, the positional table
/// added), the time condition `c` before its SiLU (`[batch, d]`) and `x_t`.
struct Embedded {
    h0: Vec<f32>,
    c_time: Vec<f32>,
    x: Vec<f32>,
    dims: [usize; 3],
}

impl HostDit {
    /// Everything before the blocks (spec §2.3 steps 1–6), as `HoiDit::embed`.
    fn embed(&self, input: &DitInput<'_, HostText>) -> Result<Embedded> {
        let c = &self.config;
        let [b, t, f] = check_input(c, input)?;
        let d = c.latent_dim;
        // c = W2·SiLU(W1·e + b1) + b2.
        let mut c_time = product(
            &self.time[0],
            &timestep_embedding(&input.t, d),
            "time embedding",
        )?;
        silu(&mut c_time);
        let c_time = product(&self.time[1], &c_time, "time embedding")?;
        let x = raw(&input.x)?.data;
        // The pose condition: x_start where cond_mask keeps it (frame 0 and, for the full
        // type, the grasp frame by default), zeros elsewhere.
        let pose = if c.use_pose_cond {
            Some(match &input.x_start {
                Some(xs) => {
                    check_dims("x_start", &xs.dims(), &[b, t, f])?;
                    let keep: Vec<f32> = match &input.cond_mask {
                        Some(m) => {
                            check_dims("cond_mask", &m.dims(), &[b, t])?;
                            raw(m)?.data.iter().map(|m| -m + 1.0).collect()
                        }
                        None => (0..b * t)
                            .map(|i| {
                                let fr = i % t;
                                let kept = fr == 0
                                    || (c.pose_cond_type == PoseCondType::Full
                                        && fr == c.grasp_frame);
                                if kept { 1.0 } else { 0.0 }
                            })
                            .collect(),
                    };
                    let mut xs = raw(xs)?.data;
                    for (row, k) in xs.chunks_exact_mut(f).zip(&keep) {
                        for v in row {
                            *v *= k;
                        }
                    }
                    xs
                }
                None => vec![0.0; b * t * f],
            })
        } else {
            None
        };
        let bps = match (&self.bps, c.use_bps) {
            (Some([l0, l2]), true) => Some(match &input.bps {
                Some(bps) => {
                    check_dims("bps", &bps.dims(), &[b, c.bps_dim])?;
                    let mut hidden = product(l0, &raw(bps)?.data, "bps_encoder.0")?;
                    for v in &mut hidden {
                        *v = v.max(0.0);
                    }
                    product(l2, &hidden, "bps_encoder.2")?
                }
                None => vec![0.0; b * c.bps_hidden],
            }),
            _ => None,
        };
        let width = c.input_width();
        let mut cat = Vec::with_capacity(b * t * width);
        for r in 0..b * t {
            cat.extend_from_slice(&x[r * f..(r + 1) * f]);
            if let Some(p) = &pose {
                cat.extend_from_slice(&p[r * f..(r + 1) * f]);
            }
            if let Some(e) = &bps {
                let s = r / t;
                cat.extend_from_slice(&e[s * c.bps_hidden..(s + 1) * c.bps_hidden]);
            }
        }
        if cat.len() != b * t * width {
            return Err(mismatch("the embedded input"));
        }
        let mut h0 = product(&self.pose_embedding, &cat, "poseEmbedding")?;
        for (r, row) in h0.chunks_exact_mut(d).enumerate() {
            let pe = &self.pe[(r % t) * d..(r % t + 1) * d];
            for (h, p) in row.iter_mut().zip(pe) {
                *h += p;
            }
        }
        Ok(Embedded {
            h0,
            c_time,
            x,
            dims: [b, t, d],
        })
    }

    /// `x̂₁` for `input` once per entry of `passes` (sample `j` of pass `c` at row block
    /// `c·batch + j`), `[passes·batch·frames·F]` row-major. Every pass has text, or none.
    pub(super) fn run(
        &self,
        input: &DitInput<'_, HostText>,
        passes: &[Pass<'_>],
        scene: Option<&HostScene>,
    ) -> Result<Vec<f32>> {
        let with_text = passes.iter().filter(|c| c.text.is_some()).count();
        if passes.is_empty() || (with_text != 0 && with_text != passes.len()) {
            return Err(mismatch(
                "a stacked forward of passes with and without text",
            ));
        }
        let run = || {
            let mut bufs = self.spare_buffers().pop().unwrap_or_default();
            let out = self.run_in(&mut bufs, input, passes, scene);
            self.spare_buffers().push(bufs);
            out
        };
        // Called from outside the pool (the sampler's thread), every parallel step of the
        // forward — a dozen per block — would be injected into the pool while this thread
        // sleeps on a latch, then woken: at one sequence, 5–6% of the run went to the
        // scheduler (perf). Run the whole forward on a worker instead, which takes part in
        // its own parallel steps; the caller sleeps once. (A guided grasp forward, one
        // sequence: 18–27 → 13–14 ms.)
        if rayon::current_thread_index().is_some() {
            return run();
        }
        rayon::join(run, || ()).0
    }

    /// [`HostDit::run`] on `bufs`.
    fn run_in(
        &self,
        bufs: &mut Buffers,
        input: &DitInput<'_, HostText>,
        passes: &[Pass<'_>],
        scene: Option<&HostScene>,
    ) -> Result<Vec<f32>> {
        let Embedded {
            h0,
            c_time,
            x,
            dims: [b, t, d],
        } = self.embed(input)?;
        let copies = passes.len();
        let Buffers { h, w, a, tq, ta, o } = bufs;
        // A scene without tokens or global token (a model with neither branch) conditions
        // nothing, whatever batch it was made for, as on the burn path.
        if let Some(s) = scene
            && (s.kv.is_some() || s.global.is_some())
            && s.batch != b
        {
            return Err(Error::TensorShape {
                what: "scene batch".into(),
                expected: vec![b],
                got: vec![s.batch],
            });
        }
        let mut c_act = Vec::with_capacity(copies * c_time.len());
        for c in passes {
            let start = c_act.len();
            c_act.extend_from_slice(&c_time);
            if let Some(g) = c.global {
                if g.len() != c_time.len() {
                    return Err(Error::TensorShape {
                        what: "global scene token".into(),
                        expected: vec![b, d],
                        got: vec![g.len() / d.max(1), d],
                    });
                }
                for (c, g) in c_act[start..].iter_mut().zip(g) {
                    *c += g;
                }
            }
        }
        silu(&mut c_act);
        // Until the first text cross-attention every copy holds the same rows (only the
        // text differs), so `h` starts as one copy: the first block's self-attention runs
        // once, and its result is repeated (every row's products are computed alike whatever
        // the other rows, so this is the same, bit for bit, as running every copy). Not so
        // when a global token changes some copies' time condition (the scene model's
        // conditional pass): then every copy runs from the start.
        h.clear();
        h.extend_from_slice(&h0);
        if passes.iter().any(|c| c.global.is_some()) {
            repeat_in_place(h, copies);
        }
        let texts: Vec<&HostText> = passes.iter().filter_map(|c| c.text).collect();
        if texts
            .iter()
            .any(|x| x.batch != b || x.k.len() != self.blocks.len())
        {
            return Err(Error::TensorShape {
                what: "text (batch)".into(),
                expected: vec![b],
                got: texts.iter().map(|x| x.batch).collect(),
            });
        }
        let heads = self.config.heads;
        let dh = d / heads;
        let scale = 1.0 / (dh as f32).sqrt();
        let one_copy = b * t * d;
        let mut scene_block = 0;
        for (i, blk) in self.blocks.iter().enumerate() {
            let m = product(&blk.modulation, &c_act, "adaLN modulation")?;
            let with_scene = blk.scene.is_some();
            let k = Chunk::count(with_scene);
            let ch = |c: Chunk| {
                c.index(with_scene)
                    .map(|j| chunk(&m, k, d, j))
                    .ok_or_else(|| mismatch("a scene chunk of a block without scene attention"))
            };
            // Self-attention, over the samples `h` holds (one copy in the first block).
            let held = h.len() / (t * d).max(1);
            let shape = AttentionShape {
                batch: held,
                len: t,
                heads,
                d_head: dh,
            };
            let (shift, scale_m) = (ch(Chunk::SelfShift)?, ch(Chunk::SelfScale)?);
            let mods = [&shift[..held * d], &scale_m[..held * d]];
            let what = "norm1 and self-attention q|k|v";
            normed_product(&blk.self_qkv, (h, d), &blk.norm1, mods, (w, &()), what)?;
            attention_rows_into(w, shape, scale, &[], &[], a)
                .ok_or_else(|| mismatch("self-attention"))?;
            let gate = ch(Chunk::SelfGate)?;
            let what = "self-attention output";
            product_gated(&blk.self_out, a, o, (h, &gate[..held * d], d), what)?;
            if h.len() == one_copy && copies > 1 {
                repeat_in_place(h, copies);
            }
            // Text cross-attention: the samples with real text attend; those whose context
            // is uniform (see `HostText::uniform`) add their constant output. The stacked
            // CFG batch puts the unconditional copies last, so the attending samples are a
            // prefix; otherwise every sample attends.
            if !texts.is_empty() {
                let per: Vec<(&HostText, usize)> = texts
                    .iter()
                    .flat_map(|x| (0..b).map(move |j| (*x, j)))
                    .collect();
                let constant: Vec<Option<&[f32]>> = per
                    .iter()
                    .map(|(x, j)| x.uniform[*j].as_ref().map(|o| &o[i][..]))
                    .collect();
                let attend = constant
                    .iter()
                    .rposition(|c| c.is_none())
                    .map_or(0, |last| last + 1);
                let (gate, rows) = (ch(Chunk::TextGate)?, attend * t * d);
                if attend > 0 {
                    let (shift, scale_m) = (ch(Chunk::TextShift)?, ch(Chunk::TextScale)?);
                    let mods = [&shift[..attend * d], &scale_m[..attend * d]];
                    let what = "norm_ca and cross-attention query";
                    let x = (&h[..rows], d);
                    normed_product(&blk.text_q, x, &blk.norm_text, mods, (tq, &()), what)?;
                    let kv: Vec<_> = per[..attend].iter().map(|(x, j)| x.sample(i, *j)).collect();
                    let ks: Vec<&[f32]> = kv.iter().map(|p| p.0).collect();
                    let vs: Vec<&[f32]> = kv.iter().map(|p| p.1).collect();
                    let kbs: Vec<&[f32]> = kv.iter().map(|p| p.2).collect();
                    cross_attention_rows_into(tq, &ks, &vs, &kbs, (heads, dh), scale, ta)
                        .ok_or_else(|| mismatch("text keys and values"))?;
                    let gated = (&mut h[..rows], &gate[..attend * d], d);
                    product_gated(&blk.text_out, ta, o, gated, "cross-attention output")?;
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
            if let Some(attn) = &blk.scene {
                if let Some(s) = scene.filter(|s| s.kv.is_some()) {
                    let (shift, scale_m) = (ch(Chunk::SceneShift)?, ch(Chunk::SceneScale)?);
                    let mods = [&shift[..], &scale_m[..]];
                    let what = "norm_scene and scene query";
                    normed_product(&attn.q, (h, d), &attn.norm, mods, (tq, &()), what)?;
                    let kv = (0..copies * b)
                        .map(|r| s.sample(scene_block, r % b))
                        .collect::<Option<Vec<_>>>()
                        .ok_or_else(|| mismatch("scene keys and values (blocks)"))?;
                    let ks: Vec<&[f32]> = kv.iter().map(|p| p.0).collect();
                    let vs: Vec<&[f32]> = kv.iter().map(|p| p.1).collect();
                    cross_attention_rows_into(tq, &ks, &vs, &[], (heads, dh), scale, ta)
                        .ok_or_else(|| mismatch("scene keys and values"))?;
                    let gate = ch(Chunk::SceneGate)?;
                    let what = "scene cross-attention output";
                    product_gated(&attn.out, ta, o, (h, &gate, d), what)?;
                }
                scene_block += 1;
            }
            // Feed-forward.
            let gelu = Activation(gelu_erf_fused);
            let (shift, scale_m) = (ch(Chunk::FfnShift)?, ch(Chunk::FfnScale)?);
            let mods = [&shift[..], &scale_m[..]];
            let what = "norm2 and linear1";
            normed_product(&blk.linear1, (h, d), &blk.norm2, mods, (w, &gelu), what)?;
            let gate = ch(Chunk::FfnGate)?;
            product_gated(&blk.linear2, w, o, (h, &gate, d), "linear2")?;
        }
        if h.len() == one_copy && copies > 1 {
            repeat_in_place(h, copies); // A model without blocks.
        }
        // The final layer: `Linear(LN(h)·(1 + scale) + shift)`.
        let fm = product(&self.final_modulation, &c_act, "final modulation")?;
        let (shift, scale_m) = (chunk(&fm, 2, d, 0), chunk(&fm, 2, d, 1));
        let mut out = Vec::new();
        let what = "final norm and linear";
        let mods = [&shift[..], &scale_m[..]];
        normed_product(
            &self.final_linear,
            (h, d),
            &self.final_norm,
            mods,
            (&mut out, &()),
            what,
        )?;
        if self.prediction != Prediction::X1 {
            self.prediction.x1_from_head_host(&mut out, &x, &input.t);
        }
        Ok(out)
    }
}
