//! The T5 v1.1 / flan-t5 encoder stack in burn (spec §6).
//!
//! Per layer, pre-norm residual blocks:
//!
//! ```text
//! h = h + O · softmax(Q Kᵀ + B + M) V        (no 1/√d scaling; Q, K, V of RMSNorm(h))
//! h = h + wo · (act(wi_0 · n) ⊙ wi_1 · n)      (n = RMSNorm(h); gated-GELU = tanh GELU)
//! ```
//!
//! `B` is the relative position bias (32 buckets, max distance 128, bidirectional), looked up
//! by layer 0's `relative_attention_bias` and shared by every layer; `M` adds the most negative
//! `f32` at padding keys, as `transformers` does. No linear layer has a bias; RMSNorm has a scale
//! and no mean or shift; embeddings are not scaled. The output is the final RMSNorm of the last
//! layer, `last_hidden_state`.
//!
//! Parameters are read from the keys Hugging Face writes (`shared.weight` or
//! `encoder.embed_tokens.weight`, `encoder.block.{i}.layer.0.SelfAttention.{q,k,v,o}.weight`,
//! `encoder.block.0.layer.0.SelfAttention.relative_attention_bias.weight`,
//! `encoder.block.{i}.layer.{0,1}.layer_norm.weight`,
//! `encoder.block.{i}.layer.1.DenseReluDense.{wi_0,wi_1,wo}.weight` (or `wi` when not gated),
//! `encoder.final_layer_norm.weight`); the decoder and the LM head are skipped.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::module::{Module, Param};
use burn::tensor::activation::{gelu, gelu_approximate, relu, silu};
use burn::tensor::module::{attention, linear};
use burn::tensor::ops::AttentionModuleOptions;
use burn::tensor::{Device, Int, Tensor, TensorData};

use flowhoi_kernels::weights::{RawTensor, WeightMap, param, raw, tensor};
use flowhoi_kernels::{
    AttentionShape, PackedMatrix, attention_rows, gated_rows, gelu_tanh, is_host_cpu, rms_norm_rows,
};

use crate::config::{Activation, FeedForward, T5Config};
use crate::error::{Error, Result};
use crate::tokenizer::Tokens;

/// Key prefixes of a Hugging Face T5 checkpoint that the encoder never reads.
pub const SKIPPED_PREFIXES: [&str; 2] = ["decoder.", "lm_head."];

/// T5's bucket of a relative position `memory − query` (bidirectional), computed in `f32`
/// exactly as `transformers` does, so that bucket boundaries agree.
pub fn relative_position_bucket(relative: i64, num_buckets: usize, max_distance: usize) -> usize {
    let half = (num_buckets / 2) as i64;
    let mut bucket = if relative > 0 { half } else { 0 };
    let n = relative.unsigned_abs() as i64;
    let max_exact = half / 2;
    if n < max_exact {
        bucket += n;
    } else {
        let scale = ((max_distance as f64) / (max_exact as f64)).ln() as f32;
        let large = ((n as f32 / max_exact as f32).ln() / scale * (half - max_exact) as f32) as i64;
        bucket += (max_exact + large).min(half - 1);
    }
    bucket as usize
}

/// A bias-free linear layer, weight stored `[in, out]` (Hugging Face's `[out, in]` transposed).
#[derive(Module, Debug)]
pub struct T5Linear {
    /// `[in, out]`.
    pub weight: Param<Tensor<2>>,
}

impl T5Linear {
    fn load(w: &mut WeightMap, key: &str, d_in: usize, d_out: usize, device: &Device) -> Self {
        T5Linear {
            weight: param(w.take(key, &[d_out, d_in]).transposed(), device),
        }
    }

    fn save(&self, w: &mut WeightMap, key: &str) -> Result<()> {
        w.insert(key, raw(&self.weight.val())?.transposed());
        Ok(())
    }

    /// `x Wᵀ` over the last axis, leading axes folded into one GEMM.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, s, d_in] = x.dims();
        let d_out = self.weight.val().dims()[1];
        linear(x.reshape([b * s, d_in]), self.weight.val(), None).reshape([b, s, d_out])
    }
}

/// T5's layer norm: `x / √(mean(x²) + ε) · weight` (no mean subtraction, no shift).
#[derive(Module, Debug)]
pub struct RmsNorm {
    /// `[d]`.
    pub weight: Param<Tensor<1>>,
    /// ε.
    pub eps: f64,
}

impl RmsNorm {
    fn load(w: &mut WeightMap, key: &str, d: usize, eps: f64, device: &Device) -> Self {
        RmsNorm {
            weight: param(w.take(key, &[d]), device),
            eps,
        }
    }

    /// Normalises over the last axis.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let d = self.weight.val().dims()[0];
        let var = x.clone().powi_scalar(2).mean_dim(2);
        x * (var.add_scalar(self.eps).sqrt().recip()) * self.weight.val().reshape([1, 1, d])
    }
}

/// One encoder layer.
#[derive(Module, Debug)]
pub struct T5Block {
    /// `layer.0.layer_norm`.
    pub attn_norm: RmsNorm,
    /// `layer.0.SelfAttention.q`.
    pub q: T5Linear,
    /// `layer.0.SelfAttention.k`.
    pub k: T5Linear,
    /// `layer.0.SelfAttention.v`.
    pub v: T5Linear,
    /// `layer.0.SelfAttention.o`.
    pub o: T5Linear,
    /// `layer.1.layer_norm`.
    pub ff_norm: RmsNorm,
    /// `layer.1.DenseReluDense.wi_0` (or `wi` when not gated).
    pub wi_0: T5Linear,
    /// `layer.1.DenseReluDense.wi_1` (gated only).
    pub wi_1: Option<T5Linear>,
    /// `layer.1.DenseReluDense.wo`.
    pub wo: T5Linear,
}

/// One layer on the host: projections packed for [`PackedMatrix`] (`q|k|v` fused into one
/// product, `wi_0|wi_1` into another) and the two norm scales.
#[derive(Debug)]
struct PackedBlock {
    attn_norm: Vec<f32>,
    qkv: PackedMatrix,
    o: PackedMatrix,
    ff_norm: Vec<f32>,
    wi: PackedMatrix,
    wo: PackedMatrix,
}

/// The whole encoder stack on the host (see [`T5Encoder::use_cpu_kernels`]).
#[derive(Debug)]
pub struct PackedEncoder {
    blocks: Vec<PackedBlock>,
    /// `[buckets, heads]`.
    relative_attention_bias: Vec<f32>,
    final_norm: Vec<f32>,
}

fn host_values<const D: usize>(t: &Tensor<D>) -> Result<Vec<f32>> {
    Ok(raw(t).map_err(Error::Weights)?.data)
}

/// Packs `[in, out]` weights side by side into one `[in, Σ out]` matrix.
fn pack_side_by_side(parts: &[&T5Linear]) -> Result<PackedMatrix> {
    let vals = parts
        .iter()
        .map(|l| host_values(&l.weight.val()))
        .collect::<Result<Vec<_>>>()?;
    let d_in = parts[0].weight.val().dims()[0];
    let outs: Vec<usize> = parts.iter().map(|l| l.weight.val().dims()[1]).collect();
    let n: usize = outs.iter().sum();
    let mut w = vec![0.0f32; d_in * n];
    for r in 0..d_in {
        let mut c0 = 0;
        for (v, &o) in vals.iter().zip(&outs) {
            w[r * n + c0..r * n + c0 + o].copy_from_slice(&v[r * o..(r + 1) * o]);
            c0 += o;
        }
    }
    PackedMatrix::pack(&w, d_in, n, None).ok_or_else(|| Error::InvalidInput {
        what: "packed weights",
        reason: format!("[{d_in}, {n}] cannot be packed"),
    })
}

impl T5Block {
    fn pack(&self) -> Result<PackedBlock> {
        let wi: Vec<&T5Linear> = match &self.wi_1 {
            Some(wi_1) => vec![&self.wi_0, wi_1],
            None => vec![&self.wi_0],
        };
        Ok(PackedBlock {
            attn_norm: host_values(&self.attn_norm.weight.val())?,
            qkv: pack_side_by_side(&[&self.q, &self.k, &self.v])?,
            o: pack_side_by_side(&[&self.o])?,
            ff_norm: host_values(&self.ff_norm.weight.val())?,
            wi: pack_side_by_side(&wi)?,
            wo: pack_side_by_side(&[&self.wo])?,
        })
    }
}

/// The T5 encoder: token embedding, layers, final RMSNorm.
#[derive(Module, Debug)]
pub struct T5Encoder {
    /// `shared` / `encoder.embed_tokens`, `[vocab, d_model]`.
    pub embed_tokens: Param<Tensor<2>>,
    /// `encoder.block.0.layer.0.SelfAttention.relative_attention_bias`, `[buckets, heads]`.
    pub relative_attention_bias: Param<Tensor<2>>,
    /// `encoder.block.*`.
    pub blocks: Vec<T5Block>,
    /// `encoder.final_layer_norm`.
    pub final_layer_norm: RmsNorm,
    /// The configuration.
    #[module(skip)]
    pub config: T5Config,
    /// The host-CPU copy of the stack, when in use.
    #[module(skip)]
    pub packed: Option<Arc<PackedEncoder>>,
}

fn block_prefix(i: usize) -> String {
    format!("encoder.block.{i}.layer")
}

impl T5Encoder {
    /// Builds the encoder from Hugging Face-keyed weights (decoder and LM-head keys are
    /// skipped).
    ///
    /// # Errors
    /// [`Error::Config`] for an invalid configuration; [`Error::Weights`] listing every
    /// missing, unexpected or mis-shaped key.
    pub fn from_weights(config: &T5Config, mut w: WeightMap, device: &Device) -> Result<Self> {
        config.validate()?;
        let c = config;
        let (d, inner, ff) = (c.d_model, c.inner_dim(), c.d_ff);
        let FeedForward { gated, .. } = c.feed_forward()?;
        for p in SKIPPED_PREFIXES {
            w.skip_prefix(p);
        }
        let embed = match w.take_optional("encoder.embed_tokens.weight", &[c.vocab_size, d]) {
            Some(t) => {
                // The tied copy; `shared.weight` is the same tensor when present.
                w.skip_prefix("shared.weight");
                t
            }
            None => w.take("shared.weight", &[c.vocab_size, d]),
        };
        let bias = w.take(
            "encoder.block.0.layer.0.SelfAttention.relative_attention_bias.weight",
            &[c.relative_attention_num_buckets, c.num_heads],
        );
        let eps = c.layer_norm_epsilon;
        let blocks = (0..c.num_layers)
            .map(|i| {
                let p = block_prefix(i);
                let lin = |w: &mut WeightMap, name: &str, a: usize, b: usize| {
                    T5Linear::load(w, &format!("{p}.{name}.weight"), a, b, device)
                };
                let attn_norm =
                    RmsNorm::load(&mut w, &format!("{p}.0.layer_norm.weight"), d, eps, device);
                let q = lin(&mut w, "0.SelfAttention.q", d, inner);
                let k = lin(&mut w, "0.SelfAttention.k", d, inner);
                let v = lin(&mut w, "0.SelfAttention.v", d, inner);
                let o = lin(&mut w, "0.SelfAttention.o", inner, d);
                let ff_norm =
                    RmsNorm::load(&mut w, &format!("{p}.1.layer_norm.weight"), d, eps, device);
                let (wi_0, wi_1) = if gated {
                    (
                        lin(&mut w, "1.DenseReluDense.wi_0", d, ff),
                        Some(lin(&mut w, "1.DenseReluDense.wi_1", d, ff)),
                    )
                } else {
                    (lin(&mut w, "1.DenseReluDense.wi", d, ff), None)
                };
                let wo = lin(&mut w, "1.DenseReluDense.wo", ff, d);
                T5Block {
                    attn_norm,
                    q,
                    k,
                    v,
                    o,
                    ff_norm,
                    wi_0,
                    wi_1,
                    wo,
                }
            })
            .collect();
        let final_layer_norm =
            RmsNorm::load(&mut w, "encoder.final_layer_norm.weight", d, eps, device);
        w.finish()?;
        let mut model = T5Encoder {
            embed_tokens: param(embed, device),
            relative_attention_bias: param(bias, device),
            blocks,
            final_layer_norm,
            config: c.clone(),
            packed: None,
        };
        model.use_cpu_kernels(true)?;
        Ok(model)
    }

    /// Turns the host-CPU path on or off. On, the layers run on host buffers with the packed
    /// matmul of [`flowhoi_kernels`] (weights packed once, `q|k|v` and `wi_0|wi_1`
    /// fused) instead of burn ops; the results agree to `f32` rounding (the tiny-T5 parity
    /// tests run both paths). It is on by default where it applies: a host-CPU device
    /// (burn-flex, burn-ndarray), a CPU with AVX-512F or AVX2, and an activation other than the exact
    /// erf GELU; elsewhere burn runs every op. The packed copy costs as much memory again as
    /// the projections (1.2 GB for flan-t5-large).
    ///
    /// # Errors
    /// [`Error::Weights`] if the weights cannot be read back from the device.
    pub fn use_cpu_kernels(&mut self, on: bool) -> Result<()> {
        let act = self.config.feed_forward()?.activation;
        let applies = on
            && act != Activation::Gelu
            && PackedMatrix::available()
            && is_host_cpu(&self.embed_tokens.val().device());
        self.packed = if applies {
            Some(Arc::new(PackedEncoder {
                blocks: self
                    .blocks
                    .iter()
                    .map(T5Block::pack)
                    .collect::<Result<_>>()?,
                relative_attention_bias: host_values(&self.relative_attention_bias.val())?,
                final_norm: host_values(&self.final_layer_norm.weight.val())?,
            }))
        } else {
            None
        };
        Ok(())
    }

    /// True if the host-CPU path is in use.
    pub fn uses_cpu_kernels(&self) -> bool {
        self.packed.is_some()
    }

    /// Reads `model.safetensors` (or every shard listed by `model.safetensors.index.json`),
    /// converting only the encoder's tensors.
    ///
    /// # Errors
    /// [`Error::Io`] / [`Error::Weights`] if a file cannot be read or parsed, or the weights do
    /// not match `config`.
    pub fn from_safetensors(
        config: &T5Config,
        path: impl AsRef<Path>,
        device: &Device,
    ) -> Result<Self> {
        let w = read_encoder_weights(path.as_ref())?;
        Self::from_weights(config, w, device)
    }

    /// The weights under their Hugging Face keys (encoder only; `shared.weight` for the
    /// embedding).
    ///
    /// # Errors
    /// [`Error::Weights`] if the backend cannot hand a tensor back.
    pub fn to_weights(&self, name: &str) -> Result<WeightMap> {
        let mut w = WeightMap::new(name);
        let err = |e: flowhoi_kernels::Error| Error::Weights(e);
        w.insert("shared.weight", raw(&self.embed_tokens.val()).map_err(err)?);
        w.insert(
            "encoder.block.0.layer.0.SelfAttention.relative_attention_bias.weight",
            raw(&self.relative_attention_bias.val()).map_err(err)?,
        );
        for (i, b) in self.blocks.iter().enumerate() {
            let p = block_prefix(i);
            w.insert(
                format!("{p}.0.layer_norm.weight"),
                raw(&b.attn_norm.weight.val()).map_err(err)?,
            );
            b.q.save(&mut w, &format!("{p}.0.SelfAttention.q.weight"))?;
            b.k.save(&mut w, &format!("{p}.0.SelfAttention.k.weight"))?;
            b.v.save(&mut w, &format!("{p}.0.SelfAttention.v.weight"))?;
            b.o.save(&mut w, &format!("{p}.0.SelfAttention.o.weight"))?;
            w.insert(
                format!("{p}.1.layer_norm.weight"),
                raw(&b.ff_norm.weight.val()).map_err(err)?,
            );
            match &b.wi_1 {
                Some(wi_1) => {
                    b.wi_0
                        .save(&mut w, &format!("{p}.1.DenseReluDense.wi_0.weight"))?;
                    wi_1.save(&mut w, &format!("{p}.1.DenseReluDense.wi_1.weight"))?;
                }
                None => b
                    .wi_0
                    .save(&mut w, &format!("{p}.1.DenseReluDense.wi.weight"))?,
            }
            b.wo.save(&mut w, &format!("{p}.1.DenseReluDense.wo.weight"))?;
        }
        w.insert(
            "encoder.final_layer_norm.weight",
            raw(&self.final_layer_norm.weight.val()).map_err(err)?,
        );
        Ok(w)
    }

    /// The relative position bias `[1, heads, len, len]` for a sequence of `len` tokens.
    pub fn position_bias(&self, len: usize) -> Tensor<4> {
        let c = &self.config;
        let device = self.embed_tokens.val().device();
        let buckets: Vec<i64> = (0..len)
            .flat_map(|q| {
                (0..len).map(move |k| {
                    relative_position_bucket(
                        k as i64 - q as i64,
                        c.relative_attention_num_buckets,
                        c.relative_attention_max_distance,
                    ) as i64
                })
            })
            .collect();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(buckets, [len * len]), &device);
        // [len·len, heads] -> [heads, len, len]
        self.relative_attention_bias
            .val()
            .select(0, idx)
            .reshape([len, len, c.num_heads])
            .permute([2, 0, 1])
            .unsqueeze::<4>()
    }

    /// `last_hidden_state`, `[batch, len, d_model]`, of a tokenised batch.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] if a token id is outside the vocabulary or the batch is empty.
    pub fn forward(&self, tokens: &Tokens) -> Result<Tensor<3>> {
        let c = &self.config;
        let (b, s) = (tokens.batch(), tokens.len());
        if b == 0 || s == 0 {
            return Err(Error::InvalidInput {
                what: "token batch",
                reason: format!("{b} prompts of {s} tokens: nothing to encode"),
            });
        }
        if let Some((i, id)) = tokens
            .ids()
            .iter()
            .enumerate()
            .find(|(_, id)| **id as usize >= c.vocab_size)
        {
            return Err(Error::InvalidInput {
                what: "token ids",
                reason: format!(
                    "id {id} at prompt {}, position {} is outside the vocabulary of {}",
                    i / s,
                    i % s,
                    c.vocab_size
                ),
            });
        }
        if let Some(p) = &self.packed {
            return self.forward_host(p, tokens);
        }
        let device = self.embed_tokens.val().device();
        let ids: Vec<i64> = tokens.ids().iter().map(|&i| i64::from(i)).collect();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(ids, [b * s]), &device);
        let mut h = self
            .embed_tokens
            .val()
            .select(0, idx)
            .reshape([b, s, c.d_model]);

        // Position bias plus the padding mask (the most negative f32 at padding keys).
        let pad: Vec<f32> = tokens
            .mask()
            .iter()
            .map(|&m| if m == 0 { f32::MIN } else { 0.0 })
            .collect();
        let pad = tensor::<2>(
            RawTensor {
                shape: vec![b, s],
                data: pad,
            },
            &device,
        );
        let bias = self.position_bias(s).expand([b, c.num_heads, s, s])
            + pad.reshape([b, 1, 1, s]).expand([b, c.num_heads, s, s]);
        let act = c.feed_forward()?.activation;
        for blk in &self.blocks {
            h = self.block_forward(blk, h, &bias, act);
        }
        Ok(self.final_layer_norm.forward(h))
    }

    fn block_forward(
        &self,
        blk: &T5Block,
        h: Tensor<3>,
        bias: &Tensor<4>,
        act: Activation,
    ) -> Tensor<3> {
        let c = &self.config;
        let [b, s, _] = h.dims();
        let heads = |t: Tensor<3>| t.reshape([b, s, c.num_heads, c.d_kv]).swap_dims(1, 2);
        let n = blk.attn_norm.forward(h.clone());
        let q = heads(blk.q.forward(n.clone()));
        let k = heads(blk.k.forward(n.clone()));
        let v = heads(blk.v.forward(n));
        let o = attention(
            q,
            k,
            v,
            None,
            Some(bias.clone()),
            AttentionModuleOptions {
                scale: Some(1.0),
                ..AttentionModuleOptions::default()
            },
        );
        let o = o.swap_dims(1, 2).reshape([b, s, c.inner_dim()]);
        let h = h + blk.o.forward(o);
        let n = blk.ff_norm.forward(h.clone());
        let a = activate(blk.wi_0.forward(n.clone()), act);
        let a = match &blk.wi_1 {
            Some(wi_1) => a * wi_1.forward(n),
            None => a,
        };
        h + blk.wo.forward(a)
    }
}

impl T5Encoder {
    /// The host-CPU forward: the same computation as the burn path, on host buffers.
    fn forward_host(&self, p: &PackedEncoder, tokens: &Tokens) -> Result<Tensor<3>> {
        let c = &self.config;
        let (b, s, d) = (tokens.batch(), tokens.len(), c.d_model);
        let (heads, ff) = (c.num_heads, c.d_ff);
        let eps = c.layer_norm_epsilon as f32;
        let device = self.embed_tokens.val().device();
        let ids: Vec<i64> = tokens.ids().iter().map(|&i| i64::from(i)).collect();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(ids, [b * s]), &device);
        let mut h = host_values(&self.embed_tokens.val().select(0, idx))?;
        // [heads, s, s] relative position bias; the padding mask per key.
        let mut bias = vec![0.0f32; heads * s * s];
        for q in 0..s {
            for k in 0..s {
                let bucket = relative_position_bucket(
                    k as i64 - q as i64,
                    c.relative_attention_num_buckets,
                    c.relative_attention_max_distance,
                );
                for hh in 0..heads {
                    bias[(hh * s + q) * s + k] = p.relative_attention_bias[bucket * heads + hh];
                }
            }
        }
        let key_bias: Vec<f32> = tokens
            .mask()
            .iter()
            .map(|&m| if m == 0 { f32::MIN } else { 0.0 })
            .collect();
        let FeedForward {
            gated,
            activation: act,
        } = c.feed_forward()?;
        let mm = |w: &PackedMatrix, x: &[f32]| {
            w.matmul(x).ok_or_else(|| Error::InvalidInput {
                what: "packed matmul",
                reason: format!("{} values do not make rows of {}", x.len(), w.k()),
            })
        };
        let add = |h: &mut [f32], y: &[f32]| {
            for (h, y) in h.iter_mut().zip(y) {
                *h += y;
            }
        };
        for blk in &p.blocks {
            let qkv = mm(&blk.qkv, &rms_norm_rows(&h, &blk.attn_norm, eps))?;
            let shape = AttentionShape {
                batch: b,
                len: s,
                heads,
                d_head: c.d_kv,
            };
            let a = attention_rows(&qkv, shape, 1.0, &bias, &key_bias).ok_or_else(|| {
                Error::InvalidInput {
                    what: "attention",
                    reason: "inconsistent buffer sizes".into(),
                }
            })?;
            add(&mut h, &mm(&blk.o, &a)?);
            let wi = mm(&blk.wi, &rms_norm_rows(&h, &blk.ff_norm, eps))?;
            let g = match (gated, act) {
                (true, Activation::GeluNew) => gated_rows(&wi, ff, gelu_tanh),
                (true, Activation::Relu) => gated_rows(&wi, ff, |x| x.max(0.0)),
                (true, _) => gated_rows(&wi, ff, silu_f32),
                (false, Activation::GeluNew) => wi.into_iter().map(gelu_tanh).collect(),
                (false, Activation::Relu) => wi.into_iter().map(|x| x.max(0.0)).collect(),
                (false, _) => wi.into_iter().map(silu_f32).collect(),
            };
            add(&mut h, &mm(&blk.wo, &g)?);
        }
        let h = rms_norm_rows(&h, &p.final_norm, eps);
        Ok(Tensor::from_data(TensorData::new(h, [b, s, d]), &device))
    }
}

fn silu_f32(x: f32) -> f32 {
    x / (1.0 + (-x).exp())
}

fn activate(x: Tensor<3>, act: Activation) -> Tensor<3> {
    match act {
        Activation::Relu => relu(x),
        Activation::GeluNew => gelu_approximate(x),
        Activation::Gelu => gelu(x),
        Activation::Silu => silu(x),
    }
}

/// The encoder tensors of a Hugging Face checkpoint: one `model.safetensors`, or the shards
/// that a `*.safetensors.index.json` lists.
fn read_encoder_weights(path: &Path) -> Result<WeightMap> {
    let keep = |k: &str| !SKIPPED_PREFIXES.iter().any(|p| k.starts_with(p));
    let is_index = path
        .file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.ends_with(".index.json"));
    if !is_index {
        return Ok(WeightMap::from_safetensors_filtered(path, keep)?);
    }
    let text = flowhoi_hoi_repr::npy::read_text(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |reason: String| {
        Error::Weights(flowhoi_kernels::Error::Checkpoint {
            path: path.to_path_buf(),
            reason,
        })
    };
    let index: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let map = index
        .get("weight_map")
        .and_then(|m| m.as_object())
        .ok_or_else(|| bad("no `weight_map` object".into()))?;
    let mut shards: Vec<&str> = map.values().filter_map(|v| v.as_str()).collect();
    shards.sort_unstable();
    shards.dedup();
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut all = WeightMap::new(path.display().to_string());
    for shard in shards {
        let file: PathBuf = dir.join(shard);
        all.extend(WeightMap::from_safetensors_filtered(&file, keep)?);
    }
    Ok(all)
}
