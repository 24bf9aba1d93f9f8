//! [`T5TextEncoder`]: tokenizer plus encoder, the production text path (a Hugging Face
//! flan-t5 directory), as a [`TextEncoder`] for the flow crate.

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};

use crate::features::{TextEncoder, TextFeatures};

use crate::config::T5Config;
use crate::error::{Error, Result};
use crate::t5::T5Encoder;
use crate::tokenizer::{MAX_LENGTH, T5Tokenizer, Tokens};

/// flan-t5 as the released code runs it (spec §6): `T5Tokenizer` padding/truncating to 77
/// tokens, the encoder's `last_hidden_state` in float32, and the attention mask.
///
/// # Example
/// ```no_run
/// use flowhoi_text::TextEncoder;
/// let device = burn::tensor::Device::default();
/// let t5 = flowhoi_text::T5TextEncoder::from_dir("flan-t5-large", &device)?;
/// let text = t5.encode(&["pick up the mug"], &device)?;
/// assert_eq!(text.features.dims(), [1, 77, 1024]);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug)]
pub struct T5TextEncoder {
    tokenizer: T5Tokenizer,
    model: T5Encoder,
    name: String,
}

/// The model file of a Hugging Face directory: `model.safetensors`, else the shard index
/// `model.safetensors.index.json`.
fn model_file(dir: &Path) -> Result<PathBuf> {
    for name in ["model.safetensors", "model.safetensors.index.json"] {
        let p = dir.join(name);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(Error::Io {
        path: dir.join("model.safetensors"),
        source: std::io::Error::new(
            std::io::ErrorKind::NotFound,
            "neither model.safetensors nor model.safetensors.index.json is in the directory",
        ),
    })
}

impl T5TextEncoder {
    /// Loads a Hugging Face directory: `config.json`, `model.safetensors` (or its shard
    /// index) and `tokenizer.json`, with the released 77-token length.
    ///
    /// # Errors
    /// The errors of [`T5Config::from_file`], [`T5Encoder::from_safetensors`] and
    /// [`T5Tokenizer::from_file`].
    pub fn from_dir(dir: impl AsRef<Path>, device: &Device) -> Result<Self> {
        Self::from_dir_with_length(dir, MAX_LENGTH, device)
    }

    /// [`T5TextEncoder::from_dir`] with another token length.
    ///
    /// # Errors
    /// As [`T5TextEncoder::from_dir`].
    pub fn from_dir_with_length(
        dir: impl AsRef<Path>,
        max_length: usize,
        device: &Device,
    ) -> Result<Self> {
        let dir = dir.as_ref();
        let config = T5Config::from_file(dir.join("config.json"))?;
        let tokenizer = T5Tokenizer::from_file(dir.join("tokenizer.json"), max_length)?;
        let model = T5Encoder::from_safetensors(&config, model_file(dir)?, device)?;
        Ok(T5TextEncoder {
            tokenizer,
            model,
            name: format!("t5 encoder {}", dir.display()),
        })
    }

    /// From parts already loaded.
    pub fn new(tokenizer: T5Tokenizer, model: T5Encoder, name: impl Into<String>) -> Self {
        T5TextEncoder {
            tokenizer,
            model,
            name: name.into(),
        }
    }

    /// The tokenizer.
    pub fn tokenizer(&self) -> &T5Tokenizer {
        &self.tokenizer
    }

    /// The encoder.
    pub fn model(&self) -> &T5Encoder {
        &self.model
    }

    /// A description (the directory it came from).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Features and mask of a tokenised batch.
    ///
    /// # Errors
    /// As [`T5Encoder::forward`].
    pub fn encode_tokens(&self, tokens: &Tokens, device: &Device) -> Result<TextFeatures> {
        let features = self.model.forward(tokens)?.to_device(device);
        let mask: Vec<f32> = tokens.mask().iter().map(|&m| m as f32).collect();
        let mask = Tensor::from_data(
            TensorData::new(mask, [tokens.batch(), tokens.len()]),
            device,
        );
        TextFeatures::new(features, mask)
    }
}

impl TextEncoder for T5TextEncoder {
    fn dim(&self) -> usize {
        self.model.config.d_model
    }

    fn max_tokens(&self) -> usize {
        self.tokenizer.max_length()
    }

    fn encode(&self, prompts: &[&str], device: &Device) -> Result<TextFeatures> {
        let tokens = self.tokenizer.encode_batch(prompts)?;
        self.encode_tokens(&tokens, device)
    }
}
