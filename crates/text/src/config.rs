//! The T5 configuration, read from a Hugging Face `config.json`.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The feed-forward activation (`feed_forward_proj` and `dense_act_fn` of the HF config).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// `relu` (T5 v1.0).
    Relu,
    /// `gelu_new`: the tanh approximation (`gated-gelu`, T5 v1.1 and flan-t5).
    GeluNew,
    /// `gelu`: the exact erf form.
    Gelu,
    /// `silu` / `swish`.
    Silu,
}

impl Activation {
    fn from_hf(name: &str) -> Option<Self> {
        match name {
            "relu" => Some(Activation::Relu),
            "gelu_new" | "gelu_pytorch_tanh" => Some(Activation::GeluNew),
            "gelu" => Some(Activation::Gelu),
            "silu" | "swish" => Some(Activation::Silu),
            _ => None,
        }
    }
}

/// The encoder-relevant fields of a T5 `config.json` (other fields are ignored).
///
/// Defaults are those of `transformers.T5Config` for fields a file may omit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct T5Config {
    /// Rows of the token embedding (32128 for flan-t5).
    pub vocab_size: usize,
    /// Model width.
    pub d_model: usize,
    /// Width of one attention head.
    pub d_kv: usize,
    /// Feed-forward width.
    pub d_ff: usize,
    /// Encoder layers.
    pub num_layers: usize,
    /// Attention heads.
    pub num_heads: usize,
    /// Relative-position buckets.
    #[serde(default = "default_buckets")]
    pub relative_attention_num_buckets: usize,
    /// Distances beyond this share the last bucket.
    #[serde(default = "default_max_distance")]
    pub relative_attention_max_distance: usize,
    /// RMS-norm epsilon.
    #[serde(default = "default_eps")]
    pub layer_norm_epsilon: f64,
    /// `relu`, `gated-gelu`, `gated-silu`, ...
    #[serde(default = "default_ff")]
    pub feed_forward_proj: String,
}

fn default_buckets() -> usize {
    32
}
fn default_max_distance() -> usize {
    128
}
fn default_eps() -> f64 {
    1e-6
}
fn default_ff() -> String {
    "relu".into()
}

/// How the feed-forward block is wired, derived from `feed_forward_proj` as `transformers`
/// does: `gated-<act>` is `wo(act(wi_0 x) ⊙ wi_1 x)`, `<act>` is `wo(act(wi x))`; `gated-gelu`
/// means `gelu_new`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FeedForward {
    /// Gated (`wi_0`, `wi_1`) or plain (`wi`).
    pub gated: bool,
    /// The activation.
    pub activation: Activation,
}

impl T5Config {
    /// `google/flan-t5-large`, the released text encoder (spec §6).
    pub fn flan_t5_large() -> Self {
        T5Config {
            vocab_size: 32128,
            d_model: 1024,
            d_kv: 64,
            d_ff: 2816,
            num_layers: 24,
            num_heads: 16,
            relative_attention_num_buckets: 32,
            relative_attention_max_distance: 128,
            layer_norm_epsilon: 1e-6,
            feed_forward_proj: "gated-gelu".into(),
        }
    }

    /// Reads `config.json`.
    ///
    /// # Errors
    /// [`Error::Io`] if the file cannot be read, [`Error::Config`] if it is not a valid T5
    /// configuration.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = flowhoi_hoi_repr::npy::read_text(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&text).map_err(|e| match e {
            Error::Config { reason, .. } => Error::Config {
                path: path.to_path_buf(),
                reason,
            },
            other => other,
        })
    }

    /// Parses `config.json` text.
    ///
    /// # Errors
    /// [`Error::Config`] if it is not valid JSON, lacks a required field, or fails
    /// [`T5Config::validate`].
    pub fn from_json(text: &str) -> Result<Self> {
        let config: T5Config = serde_json::from_str(text).map_err(|e| Error::Config {
            path: "<memory>".into(),
            reason: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Checks the configuration.
    ///
    /// # Errors
    /// [`Error::Config`] for a zero size, fewer than 4 buckets, or an unknown
    /// `feed_forward_proj`.
    pub fn validate(&self) -> Result<()> {
        let bad = |reason: String| {
            Err(Error::Config {
                path: "<memory>".into(),
                reason,
            })
        };
        for (name, v) in [
            ("vocab_size", self.vocab_size),
            ("d_model", self.d_model),
            ("d_kv", self.d_kv),
            ("d_ff", self.d_ff),
            ("num_layers", self.num_layers),
            ("num_heads", self.num_heads),
            (
                "relative_attention_max_distance",
                self.relative_attention_max_distance,
            ),
        ] {
            if v == 0 {
                return bad(format!("{name} must be positive"));
            }
        }
        let b = self.relative_attention_num_buckets;
        if b < 4 {
            // Fewer leave no exact bucket (`transformers` would take the log of n / 0).
            return bad(format!(
                "relative_attention_num_buckets = {b} must be at least 4"
            ));
        }
        if !(self.layer_norm_epsilon.is_finite() && self.layer_norm_epsilon > 0.0) {
            return bad(format!(
                "layer_norm_epsilon = {} must be positive",
                self.layer_norm_epsilon
            ));
        }
        self.feed_forward()?;
        Ok(())
    }

    /// The feed-forward wiring.
    ///
    /// # Errors
    /// [`Error::Config`] for a `feed_forward_proj` that `transformers` would also reject.
    pub fn feed_forward(&self) -> Result<FeedForward> {
        let parts: Vec<&str> = self.feed_forward_proj.split('-').collect();
        let (gated, act) = match parts.as_slice() {
            [act] => (false, *act),
            ["gated", act] => (true, *act),
            // Anything else is rejected below (no activation is named "").
            _ => (false, ""),
        };
        let act = if gated && act == "gelu" {
            "gelu_new"
        } else {
            act
        };
        match Activation::from_hf(act) {
            Some(activation) => Ok(FeedForward { gated, activation }),
            None => Err(Error::Config {
                path: "<memory>".into(),
                reason: format!(
                    "feed_forward_proj = {:?} is not `<act>` or `gated-<act>` with act in relu, gelu, gelu_new, silu",
                    self.feed_forward_proj
                ),
            }),
        }
    }

    /// Attention inner width, `num_heads · d_kv`.
    pub fn inner_dim(&self) -> usize {
        self.num_heads * self.d_kv
    }
}
