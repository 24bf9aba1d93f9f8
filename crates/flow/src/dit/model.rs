//! `HoiDit`: the released HOIDiT (spec §2.2–§2.5), an x1-predicting DiT with adaLN-Zero blocks
//! and text cross-attention (paper Sec. IV-C, supplementary Sec. A).

use burn::module::Module;
use burn::tensor::activation::{gelu, relu, silu};
use burn::tensor::{Bool, Device, Tensor, TensorData};

use crate::dit::config::{DitConfig, PoseCondType};
use crate::dit::layers::{KeyValue, LayerNorm, Linear, MultiheadAttention};
use crate::dit::modulation::Chunk;
use crate::error::{Error, Result};
use crate::weights::{RawTensor, WeightMap, raw, tensor};

/// Rows of the positional table (`max_len` upstream).
const PE_ROWS: usize = 5000;
/// `max_period` of the sinusoidal embeddings.
const MAX_PERIOD: f64 = 10000.0;
/// LayerNorm eps of blocks and projections.
pub(crate) const LN_EPS: f32 = 1e-5;
/// LayerNorm eps of the final layer (no affine).
pub(crate) const FINAL_LN_EPS: f32 = 1e-6;

/// The timestep embedding `[cos(t·ω) | sin(t·ω)]`, `ω_k = exp(−ln(10⁴)·k/half)`, evaluated in
/// `f32` in the released order (spec §2.3 step 1). `t` is the raw flow time.
///
/// # Example
/// ```
/// let e = flowhoi_flow::dit::timestep_embedding(&[0.0, 0.5], 4);
/// assert_eq!(e.len(), 8);
/// assert_eq!(&e[..4], &[1.0, 1.0, 0.0, 0.0]); // t = 0: cos = 1, sin = 0
/// ```
pub fn timestep_embedding(t: &[f32], dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let neg_log = -(MAX_PERIOD.ln()) as f32;
    let freqs: Vec<f32> = (0..half)
        .map(|k| (neg_log * k as f32 / half as f32).exp())
        .collect();
    let mut out = Vec::with_capacity(t.len() * dim);
    for &tb in t {
        let args: Vec<f32> = freqs.iter().map(|f| tb * f).collect();
        out.extend(args.iter().map(|a| a.cos()));
        out.extend(args.iter().map(|a| a.sin()));
        if dim % 2 == 1 {
            out.push(0.0);
        }
    }
    out
}

/// The sinusoidal positional table, interleaved: `pe[p, 2k] = sin(p·div_k)`,
/// `pe[p, 2k+1] = cos(p·div_k)`, `div_k = exp(2k · (−ln(10⁴)/D))` (spec §2.3 step 6), `f32`.
///
/// # Example
/// ```
/// let pe = flowhoi_flow::dit::positional_table(3, 4);
/// assert_eq!(&pe[..4], &[0.0, 1.0, 0.0, 1.0]); // position 0
/// ```
pub fn positional_table(rows: usize, dim: usize) -> Vec<f32> {
    let scale = (-(MAX_PERIOD.ln()) / dim as f64) as f32;
    let div: Vec<f32> = (0..dim)
        .step_by(2)
        .map(|k| (k as f32 * scale).exp())
        .collect();
    let mut out = vec![0.0; rows * dim];
    for p in 0..rows {
        for (k, d) in div.iter().enumerate() {
            let a = p as f32 * d;
            out[p * dim + 2 * k] = a.sin();
            if 2 * k + 1 < dim {
                out[p * dim + 2 * k + 1] = a.cos();
            }
        }
    }
    out
}

/// `l2(GELU(l1(u)))` with the exact GELU.
pub(crate) fn feed_forward(l1: &Linear, l2: &Linear, u: Tensor<3>) -> Tensor<3> {
    l2.forward(gelu(l1.forward(u)))
}

/// One adaLN-Zero DiT block with text cross-attention (spec §2.4), and, in the scene model,
/// a scene cross-attention after it (spec §3.6).
///
/// The scene model's blocks store the text attention under other keys (`text_cross_attn`,
/// `norm_text` instead of `cross_attn`, `norm_ca`) and have 12 modulation chunks instead of 9;
/// the fields here keep the base names.
#[derive(Module, Debug)]
pub struct DitBlock {
    /// Self-attention.
    pub self_attn: MultiheadAttention,
    /// Norm before self-attention.
    pub norm1: LayerNorm,
    /// Text cross-attention (`cross_attn`; `text_cross_attn` in a scene block).
    pub cross_attn: MultiheadAttention,
    /// Norm before cross-attention (`norm_ca`; `norm_text` in a scene block).
    pub norm_ca: LayerNorm,
    /// Scene cross-attention (scene blocks only).
    pub scene_cross_attn: Option<MultiheadAttention>,
    /// Norm before scene cross-attention (scene blocks only).
    pub norm_scene: Option<LayerNorm>,
    /// FFN in.
    pub linear1: Linear,
    /// FFN out.
    pub linear2: Linear,
    /// Norm before the FFN.
    pub norm2: LayerNorm,
    /// `adaLN_modulation.1`: `D → 9D` (`12D` in a scene block).
    pub ada_ln_modulation: Linear,
}

pub(crate) fn modulate(u: Tensor<3>, shift: &Tensor<3>, scale: &Tensor<3>) -> Tensor<3> {
    u * scale.clone().add_scalar(1.0) + shift.clone()
}

impl DitBlock {
    /// Key names of the text attention and its norm.
    fn text_keys(scene: bool) -> (&'static str, &'static str) {
        if scene {
            ("text_cross_attn", "norm_text")
        } else {
            ("cross_attn", "norm_ca")
        }
    }

    /// Loads a base block, or (with `scene`) a scene block, at `p`.
    pub(crate) fn load(
        w: &mut WeightMap,
        p: &str,
        c: &DitConfig,
        scene: bool,
        device: &Device,
    ) -> Self {
        let d = c.latent_dim;
        let mha = |w: &mut WeightMap, n: &str| {
            MultiheadAttention::load(w, &format!("{p}.{n}"), d, c.heads, device)
        };
        let norm =
            |w: &mut WeightMap, n: &str| LayerNorm::load(w, &format!("{p}.{n}"), d, LN_EPS, device);
        let (ta, tn) = Self::text_keys(scene);
        DitBlock {
            self_attn: mha(w, "self_attn"),
            norm1: norm(w, "norm1"),
            cross_attn: mha(w, ta),
            norm_ca: norm(w, tn),
            scene_cross_attn: scene.then(|| mha(w, "scene_cross_attn")),
            norm_scene: scene.then(|| norm(w, "norm_scene")),
            linear1: Linear::load(w, &format!("{p}.linear1"), d, c.ff_size, device),
            linear2: Linear::load(w, &format!("{p}.linear2"), c.ff_size, d, device),
            norm2: norm(w, "norm2"),
            ada_ln_modulation: Linear::load(
                w,
                &format!("{p}.adaLN_modulation.1"),
                d,
                Chunk::count(scene) * d,
                device,
            ),
        }
    }

    fn save(&self, w: &mut WeightMap, p: &str) -> Result<()> {
        let (ta, tn) = Self::text_keys(self.scene_cross_attn.is_some());
        self.self_attn.save(w, &format!("{p}.self_attn"))?;
        self.norm1.save(w, &format!("{p}.norm1"))?;
        self.cross_attn.save(w, &format!("{p}.{ta}"))?;
        self.norm_ca.save(w, &format!("{p}.{tn}"))?;
        if let (Some(a), Some(n)) = (&self.scene_cross_attn, &self.norm_scene) {
            a.save(w, &format!("{p}.scene_cross_attn"))?;
            n.save(w, &format!("{p}.norm_scene"))?;
        }
        self.linear1.save(w, &format!("{p}.linear1"))?;
        self.linear2.save(w, &format!("{p}.linear2"))?;
        self.norm2.save(w, &format!("{p}.norm2"))?;
        self.ada_ln_modulation
            .save(w, &format!("{p}.adaLN_modulation.1"))
    }

    /// The modulation chunks of `c` (`[batch, d]`), each `[batch, 1, d]`, in the released
    /// order: shift/scale/gate for self-attention, text cross-attention, (scene
    /// cross-attention,) and the FFN — 9, or 12 in a scene block.
    pub fn modulation(&self, c_act: &Tensor<2>) -> Vec<Tensor<3>> {
        let [b, _] = c_act.dims();
        let m = self.ada_ln_modulation.forward(c_act.clone());
        let k = Chunk::count(self.scene_cross_attn.is_some());
        let d = m.dims()[1] / k;
        (0..k)
            .map(|i| m.clone().narrow(1, i * d, d).reshape([b, 1, d]))
            .collect()
    }

    /// One block: `h` is `[batch, frames, d]`, `c_act = SiLU(c)` is `[batch, d]`. Text and
    /// scene attention are skipped when their context is absent (or the block has no scene
    /// attention).
    pub fn forward(
        &self,
        h: Tensor<3>,
        c_act: &Tensor<2>,
        text: Option<(&KeyValue, Option<&Tensor<2, Bool>>)>,
        scene: Option<&KeyValue>,
    ) -> Tensor<3> {
        let m = self.modulation(c_act);
        let with_scene = self.scene_cross_attn.is_some();
        // Every chunk but a scene one exists in every block; a scene chunk is only asked
        // for in a block with scene attention.
        let at = |c: Chunk| &m[c.index(with_scene).unwrap_or(0)];
        let u = modulate(
            self.norm1.forward(h.clone()),
            at(Chunk::SelfShift),
            at(Chunk::SelfScale),
        );
        let mut h = h + at(Chunk::SelfGate).clone() * self.self_attn.forward_self(u);
        if let Some((kv, kpm)) = text {
            let u = modulate(
                self.norm_ca.forward(h.clone()),
                at(Chunk::TextShift),
                at(Chunk::TextScale),
            );
            h = h + at(Chunk::TextGate).clone() * self.cross_attn.forward_kv(u, kv, kpm);
        }
        if let (Some(kv), Some(attn), Some(norm)) =
            (scene, &self.scene_cross_attn, &self.norm_scene)
        {
            let u = modulate(
                norm.forward(h.clone()),
                at(Chunk::SceneShift),
                at(Chunk::SceneScale),
            );
            h = h + at(Chunk::SceneGate).clone() * attn.forward_kv(u, kv, None);
        }
        let u = modulate(
            self.norm2.forward(h.clone()),
            at(Chunk::FfnShift),
            at(Chunk::FfnScale),
        );
        h + at(Chunk::FfnGate).clone() * feed_forward(&self.linear1, &self.linear2, u)
    }
}

/// Text conditioning, projected once and reused across sampling steps: the projected tokens,
/// the key-padding mask and every block's cross-attention keys and values
/// ([`HoiDit::encode_text`]). The compiled host model reads its keys and values once
/// ([`HostDit::prepare_text`](crate::dit::HostDit::prepare_text)).
#[derive(Debug, Clone)]
pub struct EncodedText {
    /// `LayerNorm(Linear(emb))`, `[batch, tokens, d]`.
    pub(crate) tokens: Tensor<3>,
    /// `true` where a token is padding, `[batch, tokens]` (absent: attend to all).
    pub(crate) key_padding: Option<Tensor<2, Bool>>,
    /// Per block, the cross-attention keys and values.
    pub(crate) kv: Vec<KeyValue>,
}

impl EncodedText {
    /// `LayerNorm(Linear(emb))`, `[batch, tokens, d]`.
    pub fn tokens(&self) -> &Tensor<3> {
        &self.tokens
    }

    /// `true` where a token is padding, `[batch, tokens]` (`None`: attend to all).
    pub fn key_padding(&self) -> Option<&Tensor<2, Bool>> {
        self.key_padding.as_ref()
    }

    /// Per block, the cross-attention keys and values.
    pub fn kv(&self) -> &[KeyValue] {
        &self.kv
    }
}

/// Inputs of one forward pass (batch-first, frame-major).
///
/// `T` is the text conditioning of the model that runs it: [`EncodedText`] for the burn
/// models, [`HostText`](crate::dit::HostText) for the compiled host model.
#[derive(Debug)]
pub struct DitInput<'a, T = EncodedText> {
    /// The flow state `x_t`, `[batch, frames, F]`.
    pub x: Tensor<3>,
    /// Flow time per sample, `[batch]`, in `[0, 1)`.
    pub t: Vec<f32>,
    /// Encoded text, conditional or unconditional (see [`HoiDit::encode_text`]).
    pub text: Option<&'a T>,
    /// Pose-condition source `x_start`, `[batch, frames, F]`.
    pub x_start: Option<Tensor<3>>,
    /// `cond_mask`, `[batch, frames]`: 0 keeps `x_start` at that frame. Default: 0 at frame 0
    /// and (for [`PoseCondType::Full`]) at the grasp frame.
    pub cond_mask: Option<Tensor<2>>,
    /// Object BPS, `[batch, bps_dim]`.
    pub bps: Option<Tensor<2>>,
}

impl<T> Clone for DitInput<'_, T> {
    fn clone(&self) -> Self {
        DitInput {
            x: self.x.clone(),
            t: self.t.clone(),
            text: self.text,
            x_start: self.x_start.clone(),
            cond_mask: self.cond_mask.clone(),
            bps: self.bps.clone(),
        }
    }
}

impl<'a, T> DitInput<'a, T> {
    /// The flow state and times; everything else absent.
    pub fn new(x: Tensor<3>, t: Vec<f32>) -> Self {
        DitInput {
            x,
            t,
            text: None,
            x_start: None,
            cond_mask: None,
            bps: None,
        }
    }

    /// Sets the text conditioning.
    pub fn text(mut self, text: &'a T) -> Self {
        self.text = Some(text);
        self
    }

    /// The same inputs with another text conditioning (or none), of this or another kind.
    pub fn with_text<'b, U>(self, text: Option<&'b U>) -> DitInput<'b, U> {
        DitInput {
            x: self.x,
            t: self.t,
            text,
            x_start: self.x_start,
            cond_mask: self.cond_mask,
            bps: self.bps,
        }
    }

    /// Sets the pose-condition source.
    pub fn x_start(mut self, x_start: Tensor<3>) -> Self {
        self.x_start = Some(x_start);
        self
    }

    /// Sets an explicit `cond_mask`.
    pub fn cond_mask(mut self, cond_mask: Tensor<2>) -> Self {
        self.cond_mask = Some(cond_mask);
        self
    }

    /// Sets the object BPS.
    pub fn bps(mut self, bps: Tensor<2>) -> Self {
        self.bps = Some(bps);
        self
    }
}

/// The HOIDiT.
///
/// Parameters live at the released state-dict keys (snake-cased field names; the loader maps
/// them one to one, e.g. `seqTransEncoder.layers.3.adaLN_modulation.1.weight` is
/// `blocks[3].ada_ln_modulation.weight`), so released checkpoints load without a remap table.
#[derive(Module, Debug)]
pub struct HoiDit {
    /// `embed_timestep.time_embed.0`.
    pub time_embed_0: Linear,
    /// `embed_timestep.time_embed.2`.
    pub time_embed_2: Linear,
    /// `text_proj.0`.
    pub text_proj_0: Linear,
    /// `text_proj.1`.
    pub text_proj_1: LayerNorm,
    /// `input_process.poseEmbedding`.
    pub pose_embedding: Linear,
    /// `bps_encoder.0` (if `use_bps`).
    pub bps_encoder_0: Option<Linear>,
    /// `bps_encoder.2` (if `use_bps`).
    pub bps_encoder_2: Option<Linear>,
    /// `seqTransEncoder.layers.*`.
    pub blocks: Vec<DitBlock>,
    /// `output_process.poseFinal.adaLN_modulation.1`.
    pub final_ada_ln_modulation: Linear,
    /// `output_process.poseFinal.linear`.
    pub final_linear: Linear,
    /// `sequence_pos_encoder.pe`, `[5000, D]`.
    #[module(skip)]
    pub pe: Tensor<2>,
    /// The configuration.
    #[module(skip)]
    pub config: DitConfig,
    /// What the network's output means ([`Prediction::X1`] for every released model).
    #[module(skip)]
    pub prediction: Prediction,
}

/// What the network predicts. [`HoiDit::forward`] always returns `x̂₁`; a velocity network's
/// output `v̂` is turned into `x̂₁ = (1 − (1 − σ_min)·t)·v̂ + (1 − σ_min)·x_t` (the inverse of
/// the paper's Eq. 3), so samplers and pipelines serve both. Training a velocity network
/// against `x₁` through this map is v-prediction training with the path's weighting.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Prediction {
    /// The clean sample `x₁` (the paper's choice, Sec. IV-C; the released models).
    #[default]
    X1,
    /// The velocity `v` (the supplementary Table B ablation).
    Velocity {
        /// `σ_min` of the path the network was trained on.
        sigma_min: f64,
    },
}

impl Prediction {
    /// `(a_j, k)` of `x̂₁ = a_j·out + k·x` for the samples' times `t_j`; `None` for
    /// [`Prediction::X1`], whose output is `x̂₁` already.
    fn x1_map(self, t: &[f32]) -> Option<(Vec<f32>, f32)> {
        match self {
            Prediction::X1 => None,
            Prediction::Velocity { sigma_min } => {
                let k = (1.0 - sigma_min) as f32;
                Some((t.iter().map(|&t| 1.0 - k * t).collect(), k))
            }
        }
    }

    /// `x̂₁` from the head's output `out` for the inputs `x` (`[batch, frames, F]`) at the
    /// per-sample times `t`: the one place both models' burn paths convert.
    pub(crate) fn x1_from_head(self, out: Tensor<3>, x: &Tensor<3>, t: &[f32]) -> Tensor<3> {
        match self.x1_map(t) {
            None => out,
            Some((a, k)) => {
                let a: Tensor<3> =
                    Tensor::from_data(TensorData::new(a, [t.len(), 1, 1]), &out.device());
                out * a + x.clone() * k
            }
        }
    }

    /// [`Prediction::x1_from_head`] on host values: `out` holds one or more stacked passes
    /// of `[batch, frames, F]` (each converted against the same `x`), `x` is `[batch, frames,
    /// F]` and `t` has one time per sample.
    pub(crate) fn x1_from_head_host(self, out: &mut [f32], x: &[f32], t: &[f32]) {
        let Some((a, k)) = self.x1_map(t) else {
            return;
        };
        let per = x.len() / t.len().max(1);
        for (r, o) in out.chunks_exact_mut(per).enumerate() {
            let j = r % t.len();
            for (o, x) in o.iter_mut().zip(&x[j * per..(j + 1) * per]) {
                *o = *o * a[j] + x * k;
            }
        }
    }
}

/// The checks every path makes of a forward's `x` and `t`: `[batch, frames, n_feats]`, one
/// time per sample, at most the positional table's rows of frames. Returns `x`'s dims.
pub(crate) fn check_input<T>(c: &DitConfig, input: &DitInput<'_, T>) -> Result<[usize; 3]> {
    let [b, t, f] = input.x.dims();
    check_dims("x", &[b, t, f], &[0, 0, c.n_feats])?;
    if input.t.len() != b {
        return Err(Error::TensorShape {
            what: "t".into(),
            expected: vec![b],
            got: vec![input.t.len()],
        });
    }
    if t > PE_ROWS {
        return Err(Error::TensorShape {
            what: "frames".into(),
            expected: vec![PE_ROWS],
            got: vec![t],
        });
    }
    Ok([b, t, f])
}

/// One CFG scale per sample of a batch of `b`.
pub(crate) fn check_scales(scales: &[f32], b: usize) -> Result<()> {
    if scales.len() == b {
        Ok(())
    } else {
        Err(Error::TensorShape {
            what: "CFG scales".into(),
            expected: vec![b],
            got: vec![scales.len()],
        })
    }
}

pub(crate) fn check_dims(what: &str, got: &[usize], expected: &[usize]) -> Result<()> {
    let ok =
        got.len() == expected.len() && got.iter().zip(expected).all(|(g, e)| *e == 0 || g == e);
    if ok {
        Ok(())
    } else {
        Err(Error::TensorShape {
            what: what.to_string(),
            expected: expected.to_vec(),
            got: got.to_vec(),
        })
    }
}

impl HoiDit {
    /// Builds the model from released-layout weights.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a bad configuration; [`Error::KeyMismatch`] listing every
    /// missing, unexpected or mis-shaped key (keys under the ignored training-only prefixes
    /// are allowed).
    pub fn from_weights(config: &DitConfig, mut w: WeightMap, device: &Device) -> Result<Self> {
        let model = Self::load_trunk(config, &mut w, device, true)?;
        w.finish()?;
        Ok(model)
    }

    /// Loads everything but (unless `with_blocks`) the blocks: the scene model reuses the
    /// embeddings and the final layer and brings its own blocks.
    pub(crate) fn load_trunk(
        config: &DitConfig,
        w: &mut WeightMap,
        device: &Device,
        with_blocks: bool,
    ) -> Result<Self> {
        config.validate()?;
        let c = config;
        let d = c.latent_dim;
        let pe = match w.take_optional("sequence_pos_encoder.pe", &[PE_ROWS, 1, d]) {
            Some(t) => RawTensor {
                shape: vec![PE_ROWS, d],
                data: t.data,
            },
            None => RawTensor {
                shape: vec![PE_ROWS, d],
                data: positional_table(PE_ROWS, d),
            },
        };
        // The timestep embedder holds the same buffer a second time.
        w.skip_prefix("embed_timestep.sequence_pos_encoder.");
        let (bps0, bps2) = if c.use_bps {
            (
                Some(Linear::load(
                    w,
                    "bps_encoder.0",
                    c.bps_dim,
                    c.bps_encoder_hidden,
                    device,
                )),
                Some(Linear::load(
                    w,
                    "bps_encoder.2",
                    c.bps_encoder_hidden,
                    c.bps_hidden,
                    device,
                )),
            )
        } else {
            (None, None)
        };
        let model = HoiDit {
            time_embed_0: Linear::load(w, "embed_timestep.time_embed.0", d, d, device),
            time_embed_2: Linear::load(w, "embed_timestep.time_embed.2", d, d, device),
            text_proj_0: Linear::load(w, "text_proj.0", c.text_dim, d, device),
            text_proj_1: LayerNorm::load(w, "text_proj.1", d, LN_EPS, device),
            pose_embedding: Linear::load(
                w,
                "input_process.poseEmbedding",
                c.input_width(),
                d,
                device,
            ),
            bps_encoder_0: bps0,
            bps_encoder_2: bps2,
            blocks: if with_blocks {
                (0..c.layers)
                    .map(|i| {
                        DitBlock::load(w, &format!("seqTransEncoder.layers.{i}"), c, false, device)
                    })
                    .collect()
            } else {
                Vec::new()
            },
            final_ada_ln_modulation: Linear::load(
                w,
                "output_process.poseFinal.adaLN_modulation.1",
                d,
                2 * d,
                device,
            ),
            final_linear: Linear::load(w, "output_process.poseFinal.linear", d, c.n_feats, device),
            pe: tensor(pe, device),
            config: c.clone(),
            prediction: Prediction::X1,
        };
        Ok(model)
    }

    /// The weights in the released layout and key names (PyTorch `[out, in]` matrices, packed
    /// attention projections, both copies of the positional table).
    pub fn to_weights(&self, name: &str) -> Result<WeightMap> {
        let mut w = WeightMap::new(name);
        let d = self.config.latent_dim;
        let pe = raw(&self.pe)?;
        let pe3 = RawTensor {
            shape: vec![PE_ROWS, 1, d],
            data: pe.data,
        };
        w.insert("sequence_pos_encoder.pe", pe3.clone());
        w.insert("embed_timestep.sequence_pos_encoder.pe", pe3);
        self.time_embed_0
            .save(&mut w, "embed_timestep.time_embed.0")?;
        self.time_embed_2
            .save(&mut w, "embed_timestep.time_embed.2")?;
        self.text_proj_0.save(&mut w, "text_proj.0")?;
        self.text_proj_1.save(&mut w, "text_proj.1")?;
        self.pose_embedding
            .save(&mut w, "input_process.poseEmbedding")?;
        if let (Some(a), Some(b)) = (&self.bps_encoder_0, &self.bps_encoder_2) {
            a.save(&mut w, "bps_encoder.0")?;
            b.save(&mut w, "bps_encoder.2")?;
        }
        for (i, blk) in self.blocks.iter().enumerate() {
            blk.save(&mut w, &format!("seqTransEncoder.layers.{i}"))?;
        }
        self.final_ada_ln_modulation
            .save(&mut w, "output_process.poseFinal.adaLN_modulation.1")?;
        self.final_linear
            .save(&mut w, "output_process.poseFinal.linear")?;
        Ok(w)
    }

    pub(crate) fn device(&self) -> Device {
        self.final_linear.bias.val().device()
    }

    /// `c = W2·SiLU(W1·e + b1) + b2` for flow times `t`, `[batch, D]`.
    pub fn time_condition(&self, t: &[f32]) -> Tensor<2> {
        let d = self.config.latent_dim;
        let e = timestep_embedding(t, d);
        let e: Tensor<2> = Tensor::from_data(TensorData::new(e, [t.len(), d]), &self.device());
        self.time_embed_2
            .forward(silu(self.time_embed_0.forward(e)))
    }

    /// Projects text features once: `emb` is `[batch, tokens, E_txt]` (T5 features), `mask`
    /// `[batch, tokens]` with 1 for a token and 0 for padding (absent: no padding mask). With
    /// `uncond`, the embedding is replaced by zeros before the projection and the mask is
    /// kept, as the released CFG does.
    ///
    /// # Errors
    /// [`Error::TensorShape`] for a wrong width or mismatched mask.
    pub fn encode_text(
        &self,
        emb: Tensor<3>,
        mask: Option<Tensor<2>>,
        uncond: bool,
    ) -> Result<EncodedText> {
        let [b, s, e] = emb.dims();
        check_dims("text features", &[b, s, e], &[0, 0, self.config.text_dim])?;
        if let Some(m) = &mask {
            check_dims("text mask", &m.dims(), &[b, s])?;
        }
        let emb = if uncond { emb.zeros_like() } else { emb };
        let tokens = self.text_proj_1.forward(self.text_proj_0.forward(emb));
        let kv = self
            .blocks
            .iter()
            .map(|blk| blk.cross_attn.key_value(tokens.clone()))
            .collect();
        Ok(EncodedText {
            tokens,
            key_padding: mask.map(|m| m.equal_elem(0.0)),
            kv,
        })
    }

    /// The predicted clean sample `x̂₁`, `[batch, frames, F]` (spec §2.3).
    ///
    /// # Errors
    /// [`Error::TensorShape`] for inputs whose shapes do not match `x` and the configuration.
    pub fn forward(&self, input: &DitInput<'_>) -> Result<Tensor<3>> {
        let (mut h, c_act) = self.embed(input, None)?;
        for (i, blk) in self.blocks.iter().enumerate() {
            let ctx = input.text.map(|tx| (&tx.kv[i], tx.key_padding.as_ref()));
            h = blk.forward(h, &c_act, ctx, None);
        }
        let out = self.head(h, c_act);
        Ok(self.prediction.x1_from_head(out, &input.x, &input.t))
    }

    /// Sets what the network's output means (see [`Prediction`]).
    pub fn with_prediction(mut self, prediction: Prediction) -> Self {
        self.prediction = prediction;
        self
    }

    /// Everything before the blocks (spec §2.3 steps 1–6): `SiLU(c)` (with `c_extra`, the
    /// scene model's global token, added to `c` first) and the embedded tokens
    /// `[batch, frames, d]` with the positional table added.
    pub(crate) fn embed(
        &self,
        input: &DitInput<'_>,
        c_extra: Option<Tensor<2>>,
    ) -> Result<(Tensor<3>, Tensor<2>)> {
        let c = &self.config;
        let [b, t, f] = check_input(c, input)?;
        let device = self.device();
        let c_act = self.condition(&input.t, c_extra)?;
        let mut parts = vec![input.x.clone()];
        if c.use_pose_cond {
            let pose_cond = match &input.x_start {
                Some(xs) => {
                    check_dims("x_start", &xs.dims(), &[b, t, f])?;
                    let keep = match &input.cond_mask {
                        Some(m) => {
                            check_dims("cond_mask", &m.dims(), &[b, t])?;
                            m.clone().neg().add_scalar(1.0)
                        }
                        None => {
                            let mut k = vec![0.0f32; t];
                            k[0] = 1.0;
                            if c.pose_cond_type == PoseCondType::Full && c.grasp_frame < t {
                                k[c.grasp_frame] = 1.0;
                            }
                            let row: Tensor<2> =
                                Tensor::from_data(TensorData::new(k, [1, t]), &device);
                            row.expand([b, t])
                        }
                    };
                    xs.clone() * keep.reshape([b, t, 1])
                }
                None => Tensor::zeros([b, t, f], &device),
            };
            parts.push(pose_cond);
        }
        if c.use_bps {
            let feat = match (&input.bps, &self.bps_encoder_0, &self.bps_encoder_2) {
                (Some(bps), Some(l0), Some(l2)) => {
                    check_dims("bps", &bps.dims(), &[b, c.bps_dim])?;
                    l2.forward(relu(l0.forward(bps.clone())))
                }
                _ => Tensor::zeros([b, c.bps_hidden], &device),
            };
            parts.push(
                feat.reshape([b, 1, c.bps_hidden])
                    .expand([b, t, c.bps_hidden]),
            );
        }
        let x_cat = Tensor::cat(parts, 2);
        let d = c.latent_dim;
        let h =
            self.pose_embedding.forward(x_cat) + self.pe.clone().narrow(0, 0, t).reshape([1, t, d]);
        if let Some(text) = input.text {
            check_dims("text tokens", &text.tokens.dims(), &[b, 0, d])?;
        }
        Ok((h, c_act))
    }

    /// `SiLU(c)` for flow times `t`: the time condition, with `c_extra` (the scene model's
    /// global token, `[t.len(), d]`) added first.
    pub(crate) fn condition(&self, t: &[f32], c_extra: Option<Tensor<2>>) -> Result<Tensor<2>> {
        let c_time = self.time_condition(t);
        Ok(silu(match c_extra {
            Some(g) => {
                check_dims(
                    "global scene token",
                    &g.dims(),
                    &[t.len(), self.config.latent_dim],
                )?;
                c_time + g
            }
            None => c_time,
        }))
    }

    /// The final layer (spec §2.3 step 8): `Linear(LN(h)·(1 + scale) + shift)`.
    pub(crate) fn head(&self, h: Tensor<3>, c_act: Tensor<2>) -> Tensor<3> {
        let [b, _, d] = h.dims();
        let m = self.final_ada_ln_modulation.forward(c_act);
        let shift = m.clone().narrow(1, 0, d).reshape([b, 1, d]);
        let scale = m.narrow(1, d, d).reshape([b, 1, d]);
        let z = modulate(LayerNorm::plain(FINAL_LN_EPS).forward(h), &shift, &scale);
        self.final_linear.forward(z)
    }

    /// Classifier-free guidance (spec §2.5): `x̂ = f_u + s·(f_c − f_u)` per sample, with a
    /// single conditional forward when every scale is 1. `uncond_text` is
    /// [`HoiDit::encode_text`] with `uncond = true`; pose condition and BPS are kept.
    ///
    /// # Errors
    /// As [`HoiDit::forward`], plus [`Error::TensorShape`] if `scales` is not one per sample.
    pub fn forward_cfg(
        &self,
        input: &DitInput<'_>,
        uncond_text: Option<&EncodedText>,
        scales: &[f32],
    ) -> Result<Tensor<3>> {
        let u_in = input.clone().with_text(uncond_text);
        guided(
            scales,
            input.x.dims(),
            &self.device(),
            || self.forward(input),
            || self.forward(&u_in),
        )
    }
}

/// The released CFG combination `f_u + s·(f_c − f_u)` per sample (spec §2.5), shared by the
/// base and the scene model on the burn path: one conditional pass when every scale is 1;
/// otherwise the conditional and unconditional passes run on two threads. On the 2-core CPU
/// that beat one stacked batch through burn (11.9 s against 15.6 s for the paper-size
/// two-stage run): burn-flex's GEMM uses little of the second core on these shapes. (The
/// compiled host model, [`HostDit`](crate::dit::HostDit), stacks them instead: its kernels use
/// both cores.)
pub(crate) fn guided(
    scales: &[f32],
    [b, t, f]: [usize; 3],
    device: &Device,
    cond: impl FnOnce() -> Result<Tensor<3>>,
    uncond: impl FnOnce() -> Result<Tensor<3>> + Send,
) -> Result<Tensor<3>> {
    check_scales(scales, b)?;
    if scales.iter().all(|&s| s == 1.0) {
        return cond();
    }
    let (cond, uncond) = std::thread::scope(|scope| {
        let handle = scope.spawn(uncond);
        (cond(), handle.join())
    });
    let uncond = match uncond {
        Ok(u) => u?,
        // A panic in the other thread is a bug: re-raise it here, as if it had happened here.
        Err(panic) => std::panic::resume_unwind(panic),
    };
    let cond = cond?;
    let s: Tensor<3> = Tensor::from_data(TensorData::new(scales.to_vec(), [b, 1, 1]), device);
    Ok(uncond.clone() + s.expand([b, t, f]) * (cond - uncond))
}
