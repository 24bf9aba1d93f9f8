//! The building blocks of the HOIDiT, named after the released PyTorch modules so that every
//! parameter sits at its state-dict key (spec §2.2): `Linear` (`weight`, `bias`), `LayerNorm`
//! (`weight`, `bias`) and PyTorch's `nn.MultiheadAttention` (`in_proj_weight`, `in_proj_bias`,
//! `out_proj`).
//!
//! Tensors are batch-first: `[batch, tokens, features]`.

use burn::module::{Module, Param};
use burn::tensor::module::{attention, linear};
use burn::tensor::ops::AttentionModuleOptions;
use burn::tensor::{Bool, Device, Tensor};

use crate::error::Result;
use crate::weights::{WeightMap, param, raw};

/// `y = x Wᵀ + b` with `W` stored as burn does, `[in, out]` (the PyTorch `[out, in]` is
/// transposed on load and on save).
#[derive(Module, Debug)]
pub struct Linear {
    /// `[in, out]`.
    pub weight: Param<Tensor<2>>,
    /// `[out]`.
    pub bias: Param<Tensor<1>>,
}

impl Linear {
    /// Loads `{prefix}.weight` (`[out, in]`) and `{prefix}.bias` (missing or mis-shaped keys
    /// are recorded in `w` and reported by [`WeightMap::finish`]).
    pub fn load(
        w: &mut WeightMap,
        prefix: &str,
        d_in: usize,
        d_out: usize,
        device: &Device,
    ) -> Self {
        let weight = w
            .take(&format!("{prefix}.weight"), &[d_out, d_in])
            .transposed();
        let bias = w.take(&format!("{prefix}.bias"), &[d_out]);
        Linear {
            weight: param(weight, device),
            bias: param(bias, device),
        }
    }

    /// Writes the parameters back in the PyTorch layout.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`](crate::Error::InvalidConfig) if a value cannot be read back.
    pub fn save(&self, w: &mut WeightMap, prefix: &str) -> Result<()> {
        w.insert(
            format!("{prefix}.weight"),
            raw(&self.weight.val())?.transposed(),
        );
        w.insert(format!("{prefix}.bias"), raw(&self.bias.val())?);
        Ok(())
    }

    /// `x Wᵀ + b` over the last axis. Leading axes are folded into one, so the product is a
    /// single large GEMM (which the CPU backend parallelises) rather than a batch of small ones.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let dims = x.dims();
        if D <= 2 {
            return linear(x, self.weight.val(), Some(self.bias.val()));
        }
        let [d_in, d_out] = self.weight.val().dims();
        let rows: usize = dims[..D - 1].iter().product();
        let y = linear(
            x.reshape([rows, d_in]),
            self.weight.val(),
            Some(self.bias.val()),
        );
        let mut out = dims;
        out[D - 1] = d_out;
        y.reshape(out)
    }
}

/// Layer normalisation over the last axis, optionally without affine parameters.
#[derive(Module, Debug)]
pub struct LayerNorm {
    /// Scale, `[d]` (absent for the final layer's parameter-free norm).
    pub weight: Option<Param<Tensor<1>>>,
    /// Shift, `[d]`.
    pub bias: Option<Param<Tensor<1>>>,
    /// Variance floor.
    pub eps: f32,
}

impl LayerNorm {
    /// Loads `{prefix}.weight` and `{prefix}.bias`.
    pub fn load(w: &mut WeightMap, prefix: &str, d: usize, eps: f32, device: &Device) -> Self {
        LayerNorm {
            weight: Some(param(w.take(&format!("{prefix}.weight"), &[d]), device)),
            bias: Some(param(w.take(&format!("{prefix}.bias"), &[d]), device)),
            eps,
        }
    }

    /// A norm without parameters.
    pub(crate) fn plain(eps: f32) -> Self {
        LayerNorm {
            weight: None,
            bias: None,
            eps,
        }
    }

    /// Writes `{prefix}.weight` and `{prefix}.bias` (nothing for a parameter-free norm).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`](crate::Error::InvalidConfig) if a value cannot be read back.
    pub fn save(&self, w: &mut WeightMap, prefix: &str) -> Result<()> {
        if let (Some(g), Some(b)) = (&self.weight, &self.bias) {
            w.insert(format!("{prefix}.weight"), raw(&g.val())?);
            w.insert(format!("{prefix}.bias"), raw(&b.val())?);
        }
        Ok(())
    }

    /// Normalises over the last axis.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let (var, mean) = x.clone().var_mean_bias(D - 1);
        let y = (x - mean) / var.add_scalar(self.eps).sqrt();
        match (&self.weight, &self.bias) {
            (Some(g), Some(b)) => {
                let d = g.val().dims()[0];
                let mut shape = [1usize; D];
                shape[D - 1] = d;
                y * g.val().reshape(shape) + b.val().reshape(shape)
            }
            _ => y,
        }
    }
}

/// PyTorch's `nn.MultiheadAttention` (batch-first here): packed `q|k|v` input projection,
/// scaled dot-product attention per head with an optional key-padding mask, output projection.
#[derive(Module, Debug)]
pub struct MultiheadAttention {
    /// The packed `q|k|v` projection, stored `[d, 3d]` (PyTorch's `[3d, d]` transposed).
    pub in_proj_weight: Param<Tensor<2>>,
    /// `[3d]`.
    pub in_proj_bias: Param<Tensor<1>>,
    /// The output projection.
    pub out_proj: Linear,
    /// Number of heads.
    pub heads: usize,
}

/// Keys and values of a context, projected once (they do not change across sampling steps).
#[derive(Debug, Clone)]
pub struct KeyValue {
    /// `[batch, heads, keys, d_head]`.
    pub k: Tensor<4>,
    /// `[batch, heads, keys, d_head]`.
    pub v: Tensor<4>,
}

impl MultiheadAttention {
    /// Loads `{prefix}.in_proj_weight` (`[3d, d]`), `{prefix}.in_proj_bias` and
    /// `{prefix}.out_proj`.
    pub fn load(w: &mut WeightMap, prefix: &str, d: usize, heads: usize, device: &Device) -> Self {
        let weight = w
            .take(&format!("{prefix}.in_proj_weight"), &[3 * d, d])
            .transposed();
        let bias = w.take(&format!("{prefix}.in_proj_bias"), &[3 * d]);
        MultiheadAttention {
            in_proj_weight: param(weight, device),
            in_proj_bias: param(bias, device),
            out_proj: Linear::load(w, &format!("{prefix}.out_proj"), d, d, device),
            heads,
        }
    }

    /// Writes the parameters back in PyTorch's layout.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`](crate::Error::InvalidConfig) if a value cannot be read back.
    pub fn save(&self, w: &mut WeightMap, prefix: &str) -> Result<()> {
        w.insert(
            format!("{prefix}.in_proj_weight"),
            raw(&self.in_proj_weight.val())?.transposed(),
        );
        w.insert(
            format!("{prefix}.in_proj_bias"),
            raw(&self.in_proj_bias.val())?,
        );
        self.out_proj.save(w, &format!("{prefix}.out_proj"))
    }

    fn d(&self) -> usize {
        self.in_proj_weight.val().dims()[0]
    }

    fn project(&self, x: Tensor<3>, part: usize) -> Tensor<4> {
        let d = self.d();
        let w = self.in_proj_weight.val().narrow(1, part * d, d);
        let b = self.in_proj_bias.val().narrow(0, part * d, d);
        let [bsz, n, _] = x.dims();
        // [batch, tokens, d] -> [batch, heads, tokens, d_head]
        linear(x, w, Some(b))
            .reshape([bsz, n, self.heads, d / self.heads])
            .swap_dims(1, 2)
    }

    /// Projects a context to keys and values.
    pub fn key_value(&self, context: Tensor<3>) -> KeyValue {
        KeyValue {
            k: self.project(context.clone(), 1),
            v: self.project(context, 2),
        }
    }

    /// Attention of `query` over precomputed keys/values.
    ///
    /// # Shapes
    /// - `query`: `[batch, tokens, d]`
    /// - `key_padding`: `[batch, keys]`, `true` = ignore that key
    /// - output: `[batch, tokens, d]`
    pub fn forward_kv(
        &self,
        query: Tensor<3>,
        kv: &KeyValue,
        key_padding: Option<&Tensor<2, Bool>>,
    ) -> Tensor<3> {
        let [bsz, n, d] = query.dims();
        let q = self.project(query, 0);
        self.attend(q, kv, key_padding, [bsz, n, d])
    }

    /// Scaled dot-product attention of projected queries `[batch, heads, tokens, d_head]`,
    /// then the output projection.
    fn attend(
        &self,
        q: Tensor<4>,
        kv: &KeyValue,
        key_padding: Option<&Tensor<2, Bool>>,
        [bsz, n, d]: [usize; 3],
    ) -> Tensor<3> {
        let mask = key_padding.map(|m| {
            let [b, s] = m.dims();
            m.clone()
                .reshape([b, 1, 1, s])
                .expand([b, self.heads, n, s])
        });
        // The backend's fused scaled-dot-product attention (scale 1/√d_head, `true` = masked):
        // on burn-flex it runs heads in parallel and tiles long key sequences.
        let o = attention(
            q,
            kv.k.clone(),
            kv.v.clone(),
            mask,
            None,
            AttentionModuleOptions::default(),
        );
        // [batch, heads, tokens, d_head] -> [batch, tokens, d]
        self.out_proj
            .forward(o.swap_dims(1, 2).reshape([bsz, n, d]))
    }

    /// Self-attention.
    pub fn forward_self(&self, x: Tensor<3>) -> Tensor<3> {
        let kv = self.key_value(x.clone());
        self.forward_kv(x, &kv, None)
    }
}
