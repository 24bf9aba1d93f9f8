//! A small deterministic text encoder for models trained without flan-t5 (the embedded demo).
//!
//! Each lower-cased word (a run of ASCII letters or digits) gets a fixed Gaussian vector drawn
//! from numpy's legacy generator seeded with a hash of the word and the encoder's seed, scaled
//! to unit RMS; a learned model then attends to these tokens through its text projection and
//! cross-attention. An end-of-sequence token follows the words (as T5's `</s>` does) and the
//! rest is padding (mask 0). Nothing is learned here and nothing is downloaded: the same
//! prompt always gives the same features, on every machine.

use burn::tensor::Device;
use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;

use crate::error::Result;
use crate::features::{TextEncoder, TextFeatures, stack_features};

/// The word-hash encoder.
///
/// # Example
/// ```
/// use flowhoi_text::HashedTextEncoder;
/// let enc = HashedTextEncoder::new(32, 8, 1);
/// let (f, m) = enc.encode_one("Pour from the mug");
/// assert_eq!((f.len(), m), (8 * 32, vec![1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0]));
/// // The same word gives the same token wherever it sits.
/// let (g, _) = enc.encode_one("mug");
/// assert_eq!(&f[3 * 32..4 * 32], &g[..32]);
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HashedTextEncoder {
    dim: usize,
    tokens: usize,
    seed: u32,
}

/// The name recorded in checkpoints for this encoder.
pub const HASHED_ENCODER_NAME: &str = "flowhoi-hashed-words";

impl HashedTextEncoder {
    /// An encoder of width `dim` and `tokens` tokens per prompt (at least 1: the EOS token);
    /// zero sizes are raised to 1.
    pub fn new(dim: usize, tokens: usize, seed: u32) -> Self {
        HashedTextEncoder {
            dim: dim.max(1),
            tokens: tokens.max(1),
            seed,
        }
    }

    /// The seed mixed into every word's hash.
    pub fn seed(&self) -> u32 {
        self.seed
    }

    /// The words of `prompt` as the encoder sees them (lower-cased ASCII alphanumeric runs),
    /// truncated to leave room for the EOS token.
    pub fn words(&self, prompt: &str) -> Vec<String> {
        prompt
            .split(|c: char| !c.is_ascii_alphanumeric())
            .filter(|w| !w.is_empty())
            .map(str::to_ascii_lowercase)
            .take(self.tokens - 1)
            .collect()
    }

    fn token(&self, word: &str) -> Vec<f32> {
        // FNV-1a over the bytes, folded with the seed into numpy's 32-bit seed.
        let h = word.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
        let h = h ^ u64::from(self.seed).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        let mut rng = LegacyRandomState::new((h ^ (h >> 32)) as u32);
        let v: Vec<f64> = (0..self.dim).map(|_| rng.standard_normal()).collect();
        let rms = (v.iter().map(|x| x * x).sum::<f64>() / self.dim as f64)
            .sqrt()
            .max(1e-12);
        v.iter().map(|x| (x / rms) as f32).collect()
    }

    /// One prompt's features `[tokens · dim]` and mask `[tokens]`.
    pub fn encode_one(&self, prompt: &str) -> (Vec<f32>, Vec<f32>) {
        let mut f = vec![0.0f32; self.tokens * self.dim];
        let mut m = vec![0.0f32; self.tokens];
        let words = self.words(prompt);
        for (i, w) in words.iter().map(String::as_str).chain(["</s>"]).enumerate() {
            f[i * self.dim..(i + 1) * self.dim].copy_from_slice(&self.token(w));
            m[i] = 1.0;
        }
        (f, m)
    }
}

impl TextEncoder for HashedTextEncoder {
    fn dim(&self) -> usize {
        self.dim
    }

    fn max_tokens(&self) -> usize {
        self.tokens
    }

    fn encode(&self, prompts: &[&str], device: &Device) -> Result<TextFeatures> {
        let items: Vec<_> = prompts.iter().map(|p| self.encode_one(p)).collect();
        stack_features(&items, self.tokens, self.dim, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_unit_rms_distinct_and_seeded() {
        let e = HashedTextEncoder::new(64, 6, 3);
        let (f, m) = e.encode_one("lift the  BOTTLE!");
        assert_eq!(m, vec![1.0, 1.0, 1.0, 1.0, 0.0, 0.0]);
        for k in 0..4 {
            let t = &f[k * 64..(k + 1) * 64];
            let rms = (t.iter().map(|x| x * x).sum::<f32>() / 64.0).sqrt();
            assert!((rms - 1.0).abs() < 1e-5);
        }
        assert!(f[4 * 64..].iter().all(|&x| x == 0.0));
        assert_ne!(&f[..64], &f[64..128]);
        let (g, _) = e.encode_one("lift the bottle");
        assert_eq!(f, g, "case and punctuation do not matter");
        let (h, _) = HashedTextEncoder::new(64, 6, 4).encode_one("lift the bottle");
        assert_ne!(f, h, "the seed changes the vectors");
        // Long prompts keep room for EOS.
        let (_, m) = e.encode_one("a b c d e f g h");
        assert_eq!(m, vec![1.0; 6]);
        assert_eq!(e.words("a b c d e f g h").len(), 5);
    }
}
