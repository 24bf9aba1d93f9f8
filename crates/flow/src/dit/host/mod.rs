//! The compiled host model: the HOIDiT (and the scene model's trunk) on host buffers with the
//! packed kernels, for inference on CPUs with AVX-512F or AVX2 and FMA
//! ([`Execution::Host`](crate::dit::Execution::Host)).
//!
//! [`HoiDit::compile_host`] reads the burn model's parameters once and packs every matrix the
//! forward uses; the [`HostDit`] it returns owns them and its working buffers, and does not
//! follow later changes to the burn model (compile again after changing parameters). The
//! burn model itself has no packed copies and no host shortcut: it runs burn operations on its
//! device, always.
//!
//! The burn path runs each block as a chain of tensor operations, each of which allocates,
//! copies layouts (heads split and merged) and synchronises; at the paper sizes on a 2-core
//! CPU those made up about a third of the generation time around the matrix products. Here
//! the activations stay in row-major `[batch·frames, d]` buffers from the embedding to the
//! output: layer norm and adaLN modulation run in the packing tasks of the product that
//! reads them (`kernels::NormModulate`), attention reads heads in place
//! (`kernels::attention_rows_into`, `cross_attention_rows_into`), and the feed-forward's GELU
//! and every gated residual run inside the products' own tasks (`kernels::Activation`,
//! `kernels::GatedResidual`), all into buffers the model keeps between forwards. The
//! arithmetic is the burn path's (spec §2.3–§2.5), to `f32` rounding; the fixtures hold both
//! paths to the same tolerance, and a randomized test holds them to each other.
//!
//! Classifier-free guidance stacks the conditional and unconditional passes into one batch:
//! the embedded input and the time condition are the same for both (only the text differs),
//! so they are computed once, and every product sees twice the rows.

mod forward;

use std::ops::Range;
use std::sync::Mutex;

use burn::tensor::{Tensor, TensorData};

use crate::dit::config::DitConfig;
use crate::dit::layers::{LayerNorm, Linear, MultiheadAttention};
use crate::dit::model::{DitInput, EncodedText, FINAL_LN_EPS, HoiDit, Prediction, check_scales};
use crate::dit::scene::{EncodedScene, SceneHoiDit};
use crate::error::{Error, Result};
use crate::weights::raw;
use flowhoi_kernels::PackedMatrix;

use forward::{Buffers, Pass, combine_guided, mismatch};

/// Scores of padded keys get this added (their weight underflows to 0).
const MASKED: f32 = -1e30;

/// A layer norm's parameters on the host (none for the final layer's plain norm).
struct Norm {
    affine: Option<(Vec<f32>, Vec<f32>)>,
    eps: f32,
}

impl Norm {
    fn of(n: &LayerNorm) -> Result<Self> {
        let affine = match (&n.weight, &n.bias) {
            (Some(g), Some(b)) => Some((raw(&g.val())?.data, raw(&b.val())?.data)),
            _ => None,
        };
        Ok(Norm { affine, eps: n.eps })
    }

    fn plain(eps: f32) -> Self {
        Norm { affine: None, eps }
    }
}

/// A block's scene cross-attention (scene blocks of the scene model).
struct SceneAttention {
    norm: Norm,
    q: PackedMatrix,
    out: PackedMatrix,
}

/// One block, packed: `ada_ln_modulation` and each attention's and the feed-forward's
/// products, with the norms before them.
struct Block {
    modulation: PackedMatrix,
    norm1: Norm,
    self_qkv: PackedMatrix,
    self_out: PackedMatrix,
    norm_text: Norm,
    text_q: PackedMatrix,
    /// The value part of the text in-projection, for uniform contexts ([`HostText`]).
    text_v: PackedMatrix,
    text_out: PackedMatrix,
    scene: Option<SceneAttention>,
    norm2: Norm,
    linear1: PackedMatrix,
    linear2: PackedMatrix,
}

/// The HOIDiT compiled for the host CPU ([`HoiDit::compile_host`]): packed weights, the
/// positional table and the working buffers, owned.
///
/// It takes the same inputs as the burn model, with its text prepared once by
/// [`HostDit::prepare_text`], and returns tensors on the inputs' device. `Send + Sync`:
/// forwards may run at once from several threads, each with its own buffers.
///
/// # Example
/// ```
/// use burn::tensor::{Device, Tensor};
/// use flowhoi_flow::dit::{DitConfig, DitInput, Execution, HoiDit};
/// use flowhoi_flow::weights::WeightMap;
///
/// let device = Device::default();
/// let config = DitConfig { latent_dim: 16, ff_size: 32, layers: 1, heads: 2, text_dim: 8,
///     ..DitConfig::flowhoi_interaction() };
/// let model = HoiDit::from_weights(&config, WeightMap::random(0), &device)?;
/// let emb = Tensor::<3>::ones([1, 3, 8], &device);
/// let x = Tensor::<3>::zeros([1, 4, config.n_feats], &device);
/// let burn = {
///     let text = model.encode_text(emb.clone(), None, false)?;
///     model.forward(&DitInput::new(x.clone(), vec![0.5]).text(&text))?
/// };
/// if Execution::auto(&device) == Execution::Host {
///     let host = model.compile_host()?;
///     let text = host.prepare_text(&model.encode_text(emb, None, false)?)?;
///     let out = host.forward(&DitInput::new(x, vec![0.5]).text(&text))?;
///     assert_eq!(out.dims(), burn.dims());
/// }
/// # Ok::<(), flowhoi_flow::Error>(())
/// ```
pub struct HostDit {
    config: DitConfig,
    prediction: Prediction,
    time: [PackedMatrix; 2],
    pose_embedding: PackedMatrix,
    bps: Option<[PackedMatrix; 2]>,
    /// `[PE_ROWS, d]`.
    pe: Vec<f32>,
    blocks: Vec<Block>,
    final_modulation: PackedMatrix,
    final_linear: PackedMatrix,
    final_norm: Norm,
    /// Working buffers not in use (see [`Buffers`]): a forward takes one (or starts a fresh
    /// one) and puts it back, so there are as many as forwards have run at once.
    spare: Mutex<Vec<Buffers>>,
}

impl std::fmt::Debug for HostDit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HostDit")
            .field("config", &self.config)
            .field("prediction", &self.prediction)
            .field("scene_blocks", &self.scene_blocks())
            .finish_non_exhaustive()
    }
}

/// `l`'s `[in, out]` weights and bias, packed.
fn pack(l: &Linear, what: &str) -> Result<PackedMatrix> {
    let w = raw(&l.weight.val())?;
    let b = raw(&l.bias.val())?;
    let (k, n) = (w.shape[0], w.shape.get(1).copied().unwrap_or(0));
    PackedMatrix::pack(&w.data, k, n, Some(&b.data)).ok_or_else(|| mismatch(what))
}

/// Columns `cols` of an attention's `[d, 3d]` in-projection (`q|k|v`) and its bias, packed.
fn pack_in_proj(a: &MultiheadAttention, cols: Range<usize>, what: &str) -> Result<PackedMatrix> {
    let w = raw(&a.in_proj_weight.val())?;
    let b = raw(&a.in_proj_bias.val())?;
    let n = w.shape.get(1).copied().unwrap_or(0);
    if cols.end > n || b.data.len() != n {
        return Err(mismatch(what));
    }
    let part: Vec<f32> = w
        .data
        .chunks_exact(n)
        .flat_map(|row| row[cols.clone()].iter().copied())
        .collect();
    PackedMatrix::pack(&part, w.shape[0], cols.len(), Some(&b.data[cols]))
        .ok_or_else(|| mismatch(what))
}

impl HoiDit {
    /// Compiles the model for the host CPU ([`Execution::Host`](crate::dit::Execution::Host)):
    /// reads every parameter the forward uses back from the device once and packs it. The
    /// result does not follow later changes to `self`.
    ///
    /// # Errors
    /// [`Error::HostUnavailable`] where the CPU cannot run the kernels;
    /// [`Error::InvalidConfig`] if a parameter cannot be read back.
    pub fn compile_host(&self) -> Result<HostDit> {
        HostDit::compile(self)
    }
}

impl SceneHoiDit {
    /// Compiles the scene model's trunk (embeddings, the blocks with their scene attention,
    /// the final layer) for the host CPU. The scene encoders (fusion, Perceiver, ViT) run once
    /// per batch and stay with the burn model ([`SceneHoiDit::encode_scene`]).
    ///
    /// # Errors
    /// As [`HoiDit::compile_host`].
    pub fn compile_host(&self) -> Result<HostSceneDit> {
        Ok(HostSceneDit {
            trunk: HostDit::compile(&self.trunk)?,
        })
    }
}

impl HostDit {
    fn compile(m: &HoiDit) -> Result<Self> {
        if !PackedMatrix::available() {
            return Err(Error::HostUnavailable);
        }
        let d = m.config.latent_dim;
        let blocks = m
            .blocks
            .iter()
            .map(|b| {
                let scene = match (&b.scene_cross_attn, &b.norm_scene) {
                    (Some(a), Some(n)) => Some(SceneAttention {
                        norm: Norm::of(n)?,
                        q: pack_in_proj(a, 0..d, "scene query")?,
                        out: pack(&a.out_proj, "scene cross-attention output")?,
                    }),
                    (None, None) => None,
                    _ => return Err(mismatch("a scene block without its norm")),
                };
                Ok(Block {
                    modulation: pack(&b.ada_ln_modulation, "adaLN modulation")?,
                    norm1: Norm::of(&b.norm1)?,
                    self_qkv: pack_in_proj(&b.self_attn, 0..3 * d, "self-attention q|k|v")?,
                    self_out: pack(&b.self_attn.out_proj, "self-attention output")?,
                    norm_text: Norm::of(&b.norm_ca)?,
                    text_q: pack_in_proj(&b.cross_attn, 0..d, "text query")?,
                    text_v: pack_in_proj(&b.cross_attn, 2 * d..3 * d, "text values")?,
                    text_out: pack(&b.cross_attn.out_proj, "text cross-attention output")?,
                    scene,
                    norm2: Norm::of(&b.norm2)?,
                    linear1: pack(&b.linear1, "linear1")?,
                    linear2: pack(&b.linear2, "linear2")?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let bps = match (&m.bps_encoder_0, &m.bps_encoder_2) {
            (Some(a), Some(b)) => Some([pack(a, "bps_encoder.0")?, pack(b, "bps_encoder.2")?]),
            _ => None,
        };
        Ok(HostDit {
            config: m.config.clone(),
            prediction: m.prediction,
            time: [
                pack(&m.time_embed_0, "time_embed.0")?,
                pack(&m.time_embed_2, "time_embed.2")?,
            ],
            pose_embedding: pack(&m.pose_embedding, "poseEmbedding")?,
            bps,
            pe: raw(&m.pe)?.data,
            blocks,
            final_modulation: pack(&m.final_ada_ln_modulation, "final modulation")?,
            final_linear: pack(&m.final_linear, "final linear")?,
            final_norm: Norm::plain(FINAL_LN_EPS),
            spare: Mutex::new(Vec::new()),
        })
    }

    /// The configuration it was compiled from.
    pub fn config(&self) -> &DitConfig {
        &self.config
    }

    /// What the network's output means (the burn model's, at compile time).
    pub fn prediction(&self) -> Prediction {
        self.prediction
    }

    /// Sets what the network's output means (see [`Prediction`]).
    pub fn with_prediction(mut self, prediction: Prediction) -> Self {
        self.prediction = prediction;
        self
    }

    fn scene_blocks(&self) -> usize {
        self.blocks.iter().filter(|b| b.scene.is_some()).count()
    }

    /// Frees the working buffers kept between forwards (about 90 MB after a guided batch of
    /// 16 at the paper's interaction size, 5 MB after one sequence); the next forward
    /// allocates them again. Dropping the model frees them too.
    pub fn release_buffers(&self) {
        self.spare_buffers().clear();
    }

    /// The spare buffers, also after a panic elsewhere left the lock poisoned (buffers whose
    /// contents every forward overwrites cannot be left inconsistent).
    fn spare_buffers(&self) -> std::sync::MutexGuard<'_, Vec<Buffers>> {
        self.spare
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// `text`'s keys, values and padding on the host, and the outputs of uniform contexts.
    /// `text` must come from the burn model this one was compiled from
    /// ([`HoiDit::encode_text`]); prepare it once per generation, not per step.
    ///
    /// # Errors
    /// [`Error::TensorShape`] if `text` has another number of blocks or width than this
    /// model; [`Error::InvalidConfig`] if it cannot be read back.
    pub fn prepare_text(&self, text: &EncodedText) -> Result<HostText> {
        let [batch, keys, d] = text.tokens.dims();
        let width = self.config.latent_dim;
        if text.kv.len() != self.blocks.len() || d != width {
            return Err(Error::TensorShape {
                what: "encoded text (blocks, width)".into(),
                expected: vec![self.blocks.len(), width],
                got: vec![text.kv.len(), d],
            });
        }
        let mut k = Vec::with_capacity(text.kv.len());
        let mut v = Vec::with_capacity(text.kv.len());
        for kv in &text.kv {
            k.push(raw(&kv.k)?.data);
            v.push(raw(&kv.v)?.data);
        }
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
                Some(self.uniform_text_outputs(first)?)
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

    /// Every block's text cross-attention output for a context whose tokens all equal
    /// `token`: the output projection of that token's value row.
    fn uniform_text_outputs(&self, token: &[f32]) -> Result<Vec<Vec<f32>>> {
        self.blocks
            .iter()
            .map(|blk| {
                let v = blk
                    .text_v
                    .matmul(token)
                    .ok_or_else(|| mismatch("text values"))?;
                blk.text_out
                    .matmul(&v)
                    .ok_or_else(|| mismatch("text cross-attention output"))
            })
            .collect()
    }

    /// The predicted clean sample `x̂₁`, `[batch, frames, F]` (spec §2.3), on `input.x`'s
    /// device: [`HoiDit::forward`] on the host.
    ///
    /// # Errors
    /// As [`HoiDit::forward`], and [`Error::TensorShape`] for a text prepared for another
    /// batch.
    pub fn forward(&self, input: &DitInput<'_, HostText>) -> Result<Tensor<3>> {
        let pass = Pass {
            text: input.text,
            global: None,
        };
        let out = self.run(input, &[pass], None)?;
        Ok(output(out, input))
    }

    /// Classifier-free guidance (spec §2.5), [`HoiDit::forward_cfg`] on the host: `f_u +
    /// s·(f_c − f_u)` per sample, one conditional forward when every scale is 1, else both
    /// passes stacked into one batch.
    ///
    /// # Errors
    /// As [`HostDit::forward`], plus [`Error::TensorShape`] if `scales` is not one per
    /// sample.
    pub fn forward_cfg(
        &self,
        input: &DitInput<'_, HostText>,
        uncond_text: Option<&HostText>,
        scales: &[f32],
    ) -> Result<Tensor<3>> {
        let passes = [
            Pass {
                text: input.text,
                global: None,
            },
            Pass {
                text: uncond_text,
                global: None,
            },
        ];
        self.guided(input, &passes, None, scales)
    }

    /// The guided combination of `passes` (conditional, unconditional) for `scales`.
    fn guided(
        &self,
        input: &DitInput<'_, HostText>,
        passes: &[Pass<'_>; 2],
        scene: Option<&HostScene>,
        scales: &[f32],
    ) -> Result<Tensor<3>> {
        let [b, t, f] = input.x.dims();
        check_scales(scales, b)?;
        if scales.iter().all(|&s| s == 1.0) {
            return Ok(output(self.run(input, &passes[..1], scene)?, input));
        }
        // Stacked where both passes attend to text or neither does; otherwise (a CFG without
        // an unconditional text) one after the other.
        let out = if passes[0].text.is_some() == passes[1].text.is_some() {
            self.run(input, passes, scene)?
        } else {
            let mut out = self.run(input, &passes[..1], scene)?;
            out.extend(self.run(input, &passes[1..], scene)?);
            out
        };
        Ok(output(combine_guided(&out, scales, t * f), input))
    }
}

/// Host values `[batch, frames, F]` as a tensor on the device of `input.x`.
fn output(v: Vec<f32>, input: &DitInput<'_, HostText>) -> Tensor<3> {
    Tensor::from_data(TensorData::new(v, input.x.dims()), &input.x.device())
}

/// The text keys and values of every block on the host, per sample
/// ([`HostDit::prepare_text`]).
pub struct HostText {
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
            .field("padded", &!self.key_bias.is_empty())
            .finish_non_exhaustive()
    }
}

impl HostText {
    /// The number of samples.
    pub fn batch(&self) -> usize {
        self.batch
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

/// The scene model compiled for the host CPU ([`SceneHoiDit::compile_host`]): its trunk, with
/// the scene blocks' cross-attention.
#[derive(Debug)]
pub struct HostSceneDit {
    trunk: HostDit,
}

/// One buffer per block.
type PerBlock = Vec<Vec<f32>>;

/// A scene encoded by the burn scene model, on the host ([`HostSceneDit::prepare_scene`]):
/// every scene block's keys and values (absent without scene tokens) and the global token
/// (absent without an occupancy grid).
pub struct HostScene {
    /// Per scene block, `[batch, heads, keys, d_head]` keys and values.
    kv: Option<(PerBlock, PerBlock)>,
    /// `[batch, d]`.
    global: Option<Vec<f32>>,
    batch: usize,
}

impl std::fmt::Debug for HostScene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HostScene")
            .field("tokens", &self.kv.is_some())
            .field("global", &self.global.is_some())
            .field("batch", &self.batch)
            .finish_non_exhaustive()
    }
}

impl HostScene {
    /// Sample `b`'s slice of scene block `block`'s keys and values.
    fn sample(&self, block: usize, b: usize) -> Option<(&[f32], &[f32])> {
        let (k, v) = self.kv.as_ref()?;
        let (k, v) = (k.get(block)?, v.get(block)?);
        let per = k.len() / self.batch.max(1);
        Some((
            k.get(b * per..(b + 1) * per)?,
            v.get(b * per..(b + 1) * per)?,
        ))
    }
}

impl HostSceneDit {
    /// The compiled trunk.
    pub fn trunk(&self) -> &HostDit {
        &self.trunk
    }

    /// [`HostDit::prepare_text`] on the trunk.
    ///
    /// # Errors
    /// As [`HostDit::prepare_text`].
    pub fn prepare_text(&self, text: &EncodedText) -> Result<HostText> {
        self.trunk.prepare_text(text)
    }

    /// `scene` (from the burn model this one was compiled from,
    /// [`SceneHoiDit::encode_scene`]) on the host; once per generation.
    ///
    /// # Errors
    /// [`Error::TensorShape`] if its widths or number of scene blocks are not this model's;
    /// [`Error::InvalidConfig`] if it cannot be read back.
    pub fn prepare_scene(&self, scene: &EncodedScene) -> Result<HostScene> {
        let d = self.trunk.config.latent_dim;
        let (kv, batch) = match &scene.tokens {
            Some(t) => {
                let [b, _, w] = t.dims();
                if w != d || scene.kv.len() != self.trunk.scene_blocks() {
                    return Err(Error::TensorShape {
                        what: "scene tokens (width, scene blocks)".into(),
                        expected: vec![d, self.trunk.scene_blocks()],
                        got: vec![w, scene.kv.len()],
                    });
                }
                let mut k = Vec::with_capacity(scene.kv.len());
                let mut v = Vec::with_capacity(scene.kv.len());
                for kv in &scene.kv {
                    k.push(raw(&kv.k)?.data);
                    v.push(raw(&kv.v)?.data);
                }
                (Some((k, v)), Some(b))
            }
            None => (None, None),
        };
        let global = match &scene.global {
            Some(g) => {
                let [b, w] = g.dims();
                if w != d || batch.is_some_and(|n| n != b) {
                    return Err(Error::TensorShape {
                        what: "global scene token".into(),
                        expected: vec![batch.unwrap_or(b), d],
                        got: vec![b, w],
                    });
                }
                Some((raw(g)?.data, b))
            }
            None => None,
        };
        let batch = batch.or(global.as_ref().map(|g| g.1)).unwrap_or(0);
        Ok(HostScene {
            kv,
            global: global.map(|g| g.0),
            batch,
        })
    }

    /// [`SceneHoiDit::forward`] on the host: `x̂₁`, `[batch, frames, F]`; with `uncond` the
    /// global token is left out.
    ///
    /// # Errors
    /// As [`SceneHoiDit::forward`], and [`Error::TensorShape`] for a text or scene prepared
    /// for another batch.
    pub fn forward(
        &self,
        input: &DitInput<'_, HostText>,
        scene: Option<&HostScene>,
        uncond: bool,
    ) -> Result<Tensor<3>> {
        let pass = Pass {
            text: input.text,
            global: scene.and_then(|s| s.global.as_deref()).filter(|_| !uncond),
        };
        Ok(output(self.trunk.run(input, &[pass], scene)?, input))
    }

    /// [`SceneHoiDit::forward_cfg`] on the host: the conditional pass with text and global
    /// token, the unconditional one without either, stacked.
    ///
    /// # Errors
    /// As [`HostSceneDit::forward`], plus [`Error::TensorShape`] for a wrong number of
    /// scales.
    pub fn forward_cfg(
        &self,
        input: &DitInput<'_, HostText>,
        uncond_text: Option<&HostText>,
        scene: Option<&HostScene>,
        scales: &[f32],
    ) -> Result<Tensor<3>> {
        let passes = [
            Pass {
                text: input.text,
                global: scene.and_then(|s| s.global.as_deref()),
            },
            Pass {
                text: uncond_text,
                global: None,
            },
        ];
        self.trunk.guided(input, &passes, scene, scales)
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::{Device, Tensor, TensorData};

    use super::*;
    use crate::dit::PoseCondType;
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
        let Ok(h) = m.compile_host() else {
            return; // Neither AVX-512F nor AVX2 here: the host model does not run.
        };
        let (b, s) = (2, 5);
        let emb: Vec<f32> = (0..b * s * 16)
            .map(|i| ((i * 37 % 23) as f32 - 11.0) / 7.0)
            .collect();
        let emb: Tensor<3> = Tensor::from_data(TensorData::new(emb, [b, s, 16]), &m.device());
        // Sample 1 pads its last two tokens.
        let mask = vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0];
        let mask: Tensor<2> = Tensor::from_data(TensorData::new(mask, [b, s]), &m.device());
        let cond = h
            .prepare_text(
                &m.encode_text(emb.clone(), Some(mask.clone()), false)
                    .unwrap(),
            )
            .unwrap();
        let host = h
            .prepare_text(&m.encode_text(emb, Some(mask), true).unwrap())
            .unwrap();
        assert!(cond.uniform.iter().all(Option::is_none));
        assert!(host.uniform.iter().all(Option::is_some));
        // The shortcut equals attending for real: every query gets the value row.
        let d = 32;
        for (i, blk) in h.blocks.iter().enumerate() {
            let q: Vec<f32> = (0..b * 4 * d)
                .map(|j| (j % 13) as f32 / 13.0 - 0.4)
                .collect();
            let (k0, v0, kb0) = host.sample(i, 0);
            let (k1, v1, kb1) = host.sample(i, 1);
            let a =
                cross_attention_rows(&q, &[k0, k1], &[v0, v1], &[kb0, kb1], (2, 16), 0.25).unwrap();
            let o = blk.text_out.matmul(&a).unwrap();
            for (j, row) in o.chunks_exact(d).enumerate() {
                let want = host.uniform[j / 4].as_ref().unwrap()[i].clone();
                for (g, w) in row.iter().zip(&want) {
                    assert!((g - w).abs() < 1e-5, "block {i} row {j}: {g} vs {w}");
                }
            }
        }
    }

    #[test]
    fn a_text_from_another_model_is_refused() {
        let m = model();
        let Ok(h) = m.compile_host() else {
            return;
        };
        let mut c = m.config.clone();
        c.layers = 1;
        let other = HoiDit::from_weights(&c, WeightMap::random(4), &Device::default()).unwrap();
        let emb = Tensor::<3>::ones([1, 3, 16], &m.device());
        let text = other.encode_text(emb, None, false).unwrap();
        let e = h.prepare_text(&text).unwrap_err();
        assert!(e.to_string().contains("encoded text"), "{e}");
    }
}
