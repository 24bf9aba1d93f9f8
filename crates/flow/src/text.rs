//! Text conditioning from any encoder.
//!
//! The HOIDiT consumes per-token text features and a token mask (spec §6): `[batch, tokens,
//! text_dim]` features and `[batch, tokens]` with 1 for a real token (EOS included) and 0 for
//! padding. [`TextEncoder`] is what produces them; the flow crate does not care whether that is
//! flan-t5, a cache of precomputed features, or the small encoder a demo model was trained
//! with. The interface and those encoders live in `flowhoi-text` (re-exported here);
//! [`HoiDit::encode_prompts`] turns an encoder's output into the conditional and unconditional
//! [`EncodedText`] pair the samplers take.

use burn::tensor::Device;

pub use flowhoi_text::features::{TextEncoder, TextFeatures, stack_features};

use crate::dit::{EncodedText, HoiDit};
use crate::error::Result;

impl HoiDit {
    /// Encodes `prompts` with `encoder` and projects them for sampling: the conditional text
    /// and the unconditional (zeroed, spec §2.5) text, as the samplers and the two-stage
    /// pipeline take them.
    ///
    /// # Errors
    /// [`Error::TensorShape`](crate::Error::TensorShape) if the encoder's width is not the model's `text_dim`, or the
    /// encoder's own error.
    pub fn encode_prompts(
        &self,
        encoder: &dyn TextEncoder,
        prompts: &[&str],
        device: &Device,
    ) -> Result<(EncodedText, EncodedText)> {
        let t = encoder.encode(prompts, device)?;
        self.encode_features(&t)
    }

    /// [`HoiDit::encode_prompts`] on features already at hand (a cache, a file).
    ///
    /// # Errors
    /// [`Error::TensorShape`](crate::Error::TensorShape) if the features are not `[batch, tokens, text_dim]`.
    pub fn encode_features(&self, text: &TextFeatures) -> Result<(EncodedText, EncodedText)> {
        let cond = self.encode_text(text.features.clone(), Some(text.mask.clone()), false)?;
        let uncond = self.encode_text(text.features.clone(), Some(text.mask.clone()), true)?;
        Ok((cond, uncond))
    }
}
