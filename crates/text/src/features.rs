//! Text conditioning from any encoder: what a text encoder hands the HOIDiT.
//!
//! The HOIDiT consumes per-token text features and a token mask (spec §6): `[batch, tokens,
//! text_dim]` features and `[batch, tokens]` with 1 for a real token (EOS included) and 0 for
//! padding. [`TextEncoder`] is what produces them: flan-t5 ([`T5TextEncoder`]), a cache of
//! precomputed features ([`FeatureCache`]), or the small encoder a demo model was trained
//! with ([`HashedTextEncoder`]). `flowhoi-flow` re-exports these items as
//! `flowhoi_flow::text` and turns an encoder's output into the conditional and unconditional
//! text of its samplers (`HoiDit::encode_prompts`); this crate does not depend on the DiT.
//!
//! [`T5TextEncoder`]: crate::T5TextEncoder
//! [`FeatureCache`]: crate::FeatureCache
//! [`HashedTextEncoder`]: crate::HashedTextEncoder

use burn::tensor::{Device, Tensor, TensorData};

use crate::error::{Error, Result};

/// Per-token text features of a batch of prompts.
#[derive(Debug, Clone)]
pub struct TextFeatures {
    /// `[batch, tokens, dim]`.
    pub features: Tensor<3>,
    /// `[batch, tokens]`: 1 for a token the model attends to, 0 for padding.
    pub mask: Tensor<2>,
}

impl TextFeatures {
    /// Checks that the mask matches the features.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] if `mask` is not `[batch, tokens]` of `features`.
    pub fn new(features: Tensor<3>, mask: Tensor<2>) -> Result<Self> {
        let [b, s, _] = features.dims();
        if mask.dims() != [b, s] {
            return Err(Error::InvalidInput {
                what: "text mask",
                reason: format!("expected shape {:?}, got {:?}", [b, s], mask.dims()),
            });
        }
        Ok(TextFeatures { features, mask })
    }

    /// The number of prompts.
    pub fn batch(&self) -> usize {
        self.features.dims()[0]
    }
}

/// Anything that turns prompts into per-token features for the HOIDiT.
///
/// Implementations must be deterministic: the same prompts give the same features.
pub trait TextEncoder {
    /// The feature width (1024 for flan-t5-large).
    fn dim(&self) -> usize;

    /// The number of tokens per prompt (77 in the released code).
    fn max_tokens(&self) -> usize;

    /// Encodes a batch of prompts on `device`.
    ///
    /// # Errors
    /// Whatever the encoder reports.
    fn encode(&self, prompts: &[&str], device: &Device) -> Result<TextFeatures>;
}

/// Stacks per-prompt features `[tokens, dim]` and masks `[tokens]` into a batch.
///
/// # Errors
/// [`Error::InvalidInput`] if an item's features are not `tokens × dim` values or its mask
/// not `tokens`.
pub fn stack_features(
    items: &[(Vec<f32>, Vec<f32>)],
    tokens: usize,
    dim: usize,
    device: &Device,
) -> Result<TextFeatures> {
    let mut feats = Vec::with_capacity(items.len() * tokens * dim);
    let mut mask = Vec::with_capacity(items.len() * tokens);
    for (i, (f, m)) in items.iter().enumerate() {
        if f.len() != tokens * dim {
            return Err(Error::InvalidInput {
                what: "text features of one prompt",
                reason: format!(
                    "prompt {i}: expected {} values, got {}",
                    tokens * dim,
                    f.len()
                ),
            });
        }
        if m.len() != tokens {
            return Err(Error::InvalidInput {
                what: "text mask of one prompt",
                reason: format!("prompt {i}: expected {tokens} values, got {}", m.len()),
            });
        }
        feats.extend_from_slice(f);
        mask.extend_from_slice(m);
    }
    let b = items.len();
    TextFeatures::new(
        Tensor::from_data(TensorData::new(feats, [b, tokens, dim]), device),
        Tensor::from_data(TensorData::new(mask, [b, tokens]), device),
    )
}
