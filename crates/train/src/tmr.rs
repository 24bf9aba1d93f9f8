//! The TMR-style contrastive alignment of supplementary Sec. A (training only).
//!
//! A motion encoder (input projection, a learnable `[CLS]` token, sinusoidal positions, post-norm
//! transformer layers with exact GELU, a projection of the `[CLS]` output) embeds the predicted
//! clean motion `x̂₁`; a text pooler (mean over real tokens, then `Linear → GELU → Linear`)
//! embeds the prompt's features. Both are L2-normalised into the shared space and compared by
//! the symmetric InfoNCE `½(CE(S/τ) + CE(Sᵀ/τ))` with the matching pair on the diagonal;
//! `τ = exp(log τ)` is learnable, starts at 0.7 and is clamped to `[0.01, 100]`.
//!
//! Parameters live under the prefixes the released loader ignores (`motion_encoder.`,
//! `text_pooler.`, `tmr_loss.`), so a checkpoint that carries them still loads for inference.

use burn::module::{Module, Param};
use burn::tensor::activation::{gelu, log_softmax};
use burn::tensor::{Device, Tensor, TensorData};
use flowhoi_flow::dit::{LayerNorm, Linear, MultiheadAttention, positional_table};
use flowhoi_flow::weights::{RawTensor, WeightMap, param, raw};

use crate::config::TmrConfig;
use crate::error::Result;

/// The temperature's parameter key (`log τ`, shape `[1]`).
pub const TEMPERATURE_KEY: &str = "tmr_loss.log_temperature";

/// One post-norm encoder layer.
#[derive(Module, Debug)]
pub struct TmrLayer {
    /// Self-attention.
    pub self_attn: MultiheadAttention,
    /// After attention.
    pub norm1: LayerNorm,
    /// Feed-forward in.
    pub linear1: Linear,
    /// Feed-forward out.
    pub linear2: Linear,
    /// After the feed-forward.
    pub norm2: LayerNorm,
}

/// The alignment heads.
#[derive(Module, Debug)]
pub struct Tmr {
    /// `motion_encoder.input`: frame width → width.
    pub input: Linear,
    /// `motion_encoder.cls`, `[1, width]`.
    pub cls: Param<Tensor<2>>,
    /// `motion_encoder.layers.*`.
    pub layers: Vec<TmrLayer>,
    /// `motion_encoder.proj`: width → shared dim.
    pub motion_proj: Linear,
    /// `text_pooler.0`: text width → shared dim.
    pub text_0: Linear,
    /// `text_pooler.2`: shared dim → shared dim.
    pub text_2: Linear,
    /// `tmr_loss.log_temperature`, `[1]`.
    pub log_temperature: Param<Tensor<1>>,
    /// Positions, `[frames + 1, width]`.
    #[module(skip)]
    pub pe: Tensor<2>,
}

const LN_EPS: f32 = 1e-5;

impl Tmr {
    /// Loads (or, from a [`WeightMap::random`], initialises) the heads for frames of width
    /// `n_feats`, `frames` long, and text features of width `text_dim`.
    pub fn load(
        w: &mut WeightMap,
        cfg: &TmrConfig,
        width: usize,
        n_feats: usize,
        frames: usize,
        text_dim: usize,
        device: &Device,
    ) -> Self {
        let ff = 2 * width;
        let layers = (0..cfg.layers)
            .map(|i| {
                let p = format!("motion_encoder.layers.{i}");
                TmrLayer {
                    self_attn: MultiheadAttention::load(
                        w,
                        &format!("{p}.self_attn"),
                        width,
                        cfg.heads,
                        device,
                    ),
                    norm1: LayerNorm::load(w, &format!("{p}.norm1"), width, LN_EPS, device),
                    linear1: Linear::load(w, &format!("{p}.linear1"), width, ff, device),
                    linear2: Linear::load(w, &format!("{p}.linear2"), ff, width, device),
                    norm2: LayerNorm::load(w, &format!("{p}.norm2"), width, LN_EPS, device),
                }
            })
            .collect();
        let log_t = w.take_optional(TEMPERATURE_KEY, &[1]).unwrap_or(RawTensor {
            shape: vec![1],
            data: vec![(cfg.temperature as f32).ln()],
        });
        Tmr {
            input: Linear::load(w, "motion_encoder.input", n_feats, width, device),
            cls: param(w.take("motion_encoder.cls", &[1, width]), device),
            layers,
            motion_proj: Linear::load(w, "motion_encoder.proj", width, cfg.dim, device),
            text_0: Linear::load(w, "text_pooler.0", text_dim, cfg.dim, device),
            text_2: Linear::load(w, "text_pooler.2", cfg.dim, cfg.dim, device),
            log_temperature: param(log_t, device),
            pe: Tensor::from_data(
                TensorData::new(positional_table(frames + 1, width), [frames + 1, width]),
                device,
            ),
        }
    }

    /// Writes the parameters under their keys.
    ///
    /// # Errors
    /// If a value cannot be read back.
    pub fn save(&self, w: &mut WeightMap) -> Result<()> {
        self.input.save(w, "motion_encoder.input")?;
        w.insert("motion_encoder.cls", raw(&self.cls.val())?);
        for (i, l) in self.layers.iter().enumerate() {
            let p = format!("motion_encoder.layers.{i}");
            l.self_attn.save(w, &format!("{p}.self_attn"))?;
            l.norm1.save(w, &format!("{p}.norm1"))?;
            l.linear1.save(w, &format!("{p}.linear1"))?;
            l.linear2.save(w, &format!("{p}.linear2"))?;
            l.norm2.save(w, &format!("{p}.norm2"))?;
        }
        self.motion_proj.save(w, "motion_encoder.proj")?;
        self.text_0.save(w, "text_pooler.0")?;
        self.text_2.save(w, "text_pooler.2")?;
        w.insert(TEMPERATURE_KEY, raw(&self.log_temperature.val())?);
        Ok(())
    }

    /// The motion embedding, L2-normalised, `[batch, dim]`.
    pub fn embed_motion(&self, x: Tensor<3>) -> Tensor<2> {
        let [b, t, _] = x.dims();
        let h = self.input.forward(x);
        let w = h.dims()[2];
        let cls = self.cls.val().reshape([1, 1, w]).expand([b, 1, w]);
        let mut h = Tensor::cat(vec![cls, h], 1)
            + self.pe.clone().narrow(0, 0, t + 1).reshape([1, t + 1, w]);
        for l in &self.layers {
            h = l.norm1.forward(h.clone() + l.self_attn.forward_self(h));
            h = l
                .norm2
                .forward(h.clone() + l.linear2.forward(gelu(l.linear1.forward(h))));
        }
        let c = h.narrow(1, 0, 1).reshape([b, w]);
        l2_normalize(self.motion_proj.forward(c))
    }

    /// The text embedding of features `[batch, tokens, E]` with mask `[batch, tokens]`,
    /// L2-normalised, `[batch, dim]`.
    pub fn embed_text(&self, features: Tensor<3>, mask: Tensor<2>) -> Tensor<2> {
        let [b, s, _] = features.dims();
        let m = mask.reshape([b, s, 1]);
        let count = m.clone().sum_dim(1).clamp_min(1.0);
        let pooled = (features * m).sum_dim(1) / count;
        let e = pooled.dims()[2];
        let pooled = pooled.reshape([b, e]);
        l2_normalize(self.text_2.forward(gelu(self.text_0.forward(pooled))))
    }

    /// `τ = exp(clamp(log τ))`, `[1]`.
    pub fn temperature(&self) -> Tensor<1> {
        self.log_temperature
            .val()
            .clamp(0.01f32.ln(), 100f32.ln())
            .exp()
    }

    /// The symmetric InfoNCE of matching rows, a scalar `[1]`.
    pub fn loss(&self, motion: Tensor<2>, text: Tensor<2>) -> Tensor<1> {
        let b = motion.dims()[0];
        let sim = motion.matmul(text.transpose());
        let logits = sim / self.temperature().reshape([1, 1]);
        let eye: Tensor<2> = Tensor::from_data(
            TensorData::new(
                (0..b * b)
                    .map(|k| if k / b == k % b { 1.0f32 } else { 0.0 })
                    .collect::<Vec<_>>(),
                [b, b],
            ),
            &logits.device(),
        );
        let t2m = -(log_softmax(logits.clone(), 1) * eye.clone()).sum() / b as f32;
        let m2t = -(log_softmax(logits, 0) * eye).sum() / b as f32;
        (t2m + m2t) * 0.5
    }
}

fn l2_normalize(x: Tensor<2>) -> Tensor<2> {
    let n = x.clone().powi_scalar(2).sum_dim(1).sqrt().clamp_min(1e-8);
    x / n
}
