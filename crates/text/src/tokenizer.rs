//! The T5 tokenizer: a Hugging Face `tokenizer.json` run by the `tokenizers` crate, with the
//! released settings (spec §6): max length 77, right padding with `<pad>`, truncation that keeps
//! the template's `</s>`, and the attention mask.

use std::path::{Path, PathBuf};

use tokenizers::{
    PaddingDirection, PaddingParams, PaddingStrategy, Tokenizer, TruncationDirection,
    TruncationParams, TruncationStrategy,
};

use crate::error::{Error, Result};

/// The released text length (`text_max_length`).
pub const MAX_LENGTH: usize = 77;

/// A tokenised batch: `batch × len` ids and mask, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tokens {
    batch: usize,
    len: usize,
    ids: Vec<u32>,
    mask: Vec<u32>,
}

impl Tokens {
    /// A batch from row-major ids and mask (1 = token, 0 = padding).
    ///
    /// # Errors
    /// [`Error::InvalidInput`] if the lengths do not match `batch × len` or the mask is not 0/1.
    pub fn new(batch: usize, len: usize, ids: Vec<u32>, mask: Vec<u32>) -> Result<Self> {
        if ids.len() != batch * len || mask.len() != batch * len {
            return Err(Error::InvalidInput {
                what: "token batch",
                reason: format!(
                    "{} ids and {} mask values for {batch} prompts of {len} tokens",
                    ids.len(),
                    mask.len()
                ),
            });
        }
        if let Some(i) = mask.iter().position(|&m| m > 1) {
            return Err(Error::InvalidInput {
                what: "attention mask",
                reason: format!(
                    "value {} at prompt {}, position {} is not 0 or 1",
                    mask[i],
                    i / len,
                    i % len
                ),
            });
        }
        Ok(Tokens {
            batch,
            len,
            ids,
            mask,
        })
    }

    /// One unpadded prompt (mask all ones).
    pub fn single(ids: Vec<u32>) -> Self {
        let len = ids.len();
        Tokens {
            batch: 1,
            len,
            mask: vec![1; len],
            ids,
        }
    }

    /// The number of prompts.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Tokens per prompt.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True if there are no tokens.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Row-major ids.
    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// Row-major mask.
    pub fn mask(&self) -> &[u32] {
        &self.mask
    }

    /// The ids of prompt `i`.
    pub fn row(&self, i: usize) -> &[u32] {
        &self.ids[i * self.len..(i + 1) * self.len]
    }
}

/// A T5 tokenizer with fixed-length padding and truncation.
///
/// # Example
/// ```no_run
/// let tok = flowhoi_text::T5Tokenizer::from_file("flan-t5-large/tokenizer.json", 77)?;
/// let batch = tok.encode_batch(&["pick up the mug", "pass the apple"])?;
/// assert_eq!((batch.batch(), batch.len()), (2, 77));
/// # Ok::<(), flowhoi_text::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct T5Tokenizer {
    padded: Tokenizer,
    unpadded: Tokenizer,
    max_length: usize,
    source: PathBuf,
}

/// `tokenizer.json` as tokenizers reads it, without the two inputs on which tokenizers 0.22
/// panics instead of returning an error (found by fuzzing, `fuzz/regressions/tokenizer/`):
/// - a JSON syntax error inside the `decoder` object (`expect("Helper")` on the streaming
///   deserializer): the file is parsed into a `serde_json::Value` first, and a value cannot
///   fail that way;
/// - a `Precompiled` normaliser whose `precompiled_charsmap` does not decode
///   (`expect("Precompiled")`): each one is decoded here first, and an error returned.
///
/// - a `TemplateProcessing` post-processor read from JSON is not validated the way its
///   builder validates one, and encoding then indexes a special token that is not there, the
///   B sequence of a single prompt, or ids and tokens of different lengths: each template is
///   checked here first ([`check_template`]).
///
/// Any other panic inside tokenizers is caught and returned as an error too.
fn parse_tokenizer(bytes: &[u8]) -> std::result::Result<Tokenizer, String> {
    let value: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| format!("not JSON: {e}"))?;
    check_nested(&value)?;
    guarded(move || serde_json::from_value::<Tokenizer>(value))
}

/// What the builder of a `TemplateProcessing` would refuse, and what encoding a single prompt
/// would index out of bounds: a special token of `single` or `pair` missing from
/// `special_tokens`, a special token with different numbers of ids and tokens, and the B
/// sequence in the `single` template. Parts that are not of the expected JSON type are left for
/// tokenizers' own deserialization to refuse.
fn check_template(
    map: &serde_json::Map<String, serde_json::Value>,
) -> std::result::Result<(), String> {
    use serde_json::Value;
    let special = map.get("special_tokens").and_then(Value::as_object);
    if let Some(special) = special {
        for (name, tok) in special {
            let len = |k: &str| tok.get(k).and_then(Value::as_array).map(Vec::len);
            if let (Some(ids), Some(tokens)) = (len("ids"), len("tokens"))
                && ids != tokens
            {
                return Err(format!(
                    "post_processor: special token {name:?} has {ids} ids but {tokens} tokens"
                ));
            }
        }
    }
    for (template, b_allowed) in [("single", false), ("pair", true)] {
        let Some(pieces) = map.get(template).and_then(Value::as_array) else {
            continue;
        };
        for piece in pieces {
            if let Some(id) = piece.pointer("/SpecialToken/id").and_then(Value::as_str)
                && !special.is_some_and(|s| s.contains_key(id))
            {
                return Err(format!(
                    "post_processor: the {template} template uses special token {id:?}, which \
                     special_tokens does not define"
                ));
            }
            if !b_allowed && piece.pointer("/Sequence/id").and_then(Value::as_str) == Some("B") {
                return Err(format!(
                    "post_processor: the {template} template uses sequence B"
                ));
            }
        }
    }
    Ok(())
}

/// Runs a tokenizers call, its error or a panic inside it turned into a message.
fn guarded<T, E: std::fmt::Display>(
    f: impl FnOnce() -> std::result::Result<T, E>,
) -> std::result::Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f))
        .map_err(|_| "the tokenizers crate panicked on this file".to_string())?
        .map_err(|e| e.to_string())
}

/// Checks every object of `v` that can deserialize as a `TemplateProcessing` as
/// [`check_template`] and decodes every
/// `Precompiled` one (serde_json bounds the nesting at 128, so the recursion is shallow).
fn check_nested(v: &serde_json::Value) -> std::result::Result<(), String> {
    match v {
        serde_json::Value::Object(map) => {
            // tokenizers reads post-processors untagged ("serde does not validate tags"): an
            // object with any `type`, or none, becomes a template if its fields fit.
            if map.contains_key("single") || map.contains_key("pair") {
                check_template(map)?;
            }
            if map.get("type").and_then(|t| t.as_str()) == Some("Precompiled") {
                // As tokenizers decodes it: from the object's text (the charsmap is read as
                // borrowed bytes, which a `Value` cannot lend).
                let text = v.to_string();
                serde_json::from_str::<tokenizers::normalizers::Precompiled>(&text)
                    .map_err(|e| format!("Precompiled normaliser: {e}"))?;
            }
            map.values().try_for_each(check_nested)
        }
        serde_json::Value::Array(items) => items.iter().try_for_each(check_nested),
        _ => Ok(()),
    }
}

impl T5Tokenizer {
    /// Loads `tokenizer.json`; prompts are padded and truncated to `max_length` tokens.
    ///
    /// # Errors
    /// [`Error::Io`] if the file cannot be read, [`Error::Tokenizer`] if it is not a valid
    /// tokenizer file or has no `<pad>` token.
    pub fn from_file(path: impl AsRef<Path>, max_length: usize) -> Result<Self> {
        let path = path.as_ref();
        let bytes = flowhoi_hoi_repr::npy::read_file(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, max_length, path)
    }

    /// [`T5Tokenizer::from_file`] on the file's bytes; `source` names it in errors.
    ///
    /// # Errors
    /// As [`T5Tokenizer::from_file`].
    pub fn from_bytes(bytes: &[u8], max_length: usize, source: impl AsRef<Path>) -> Result<Self> {
        let source = source.as_ref().to_path_buf();
        let bad = |reason: String| Error::Tokenizer {
            path: source.clone(),
            reason,
        };
        if max_length < 2 {
            return Err(bad(format!(
                "max_length = {max_length} leaves no room for a token and </s>"
            )));
        }
        let base = parse_tokenizer(bytes).map_err(bad)?;
        let pad_id = base
            .token_to_id("<pad>")
            .ok_or_else(|| bad("no <pad> token in the vocabulary".into()))?;
        let truncation = TruncationParams {
            max_length,
            strategy: TruncationStrategy::LongestFirst,
            stride: 0,
            direction: TruncationDirection::Right,
        };
        let mut unpadded = base.clone();
        unpadded
            .with_truncation(Some(truncation.clone()))
            .map_err(|e| bad(e.to_string()))?;
        unpadded.with_padding(None);
        let mut padded = unpadded.clone();
        padded.with_padding(Some(PaddingParams {
            strategy: PaddingStrategy::Fixed(max_length),
            direction: PaddingDirection::Right,
            pad_to_multiple_of: None,
            pad_id,
            pad_type_id: 0,
            pad_token: "<pad>".into(),
        }));
        Ok(T5Tokenizer {
            padded,
            unpadded,
            max_length,
            source,
        })
    }

    /// Tokens per prompt after padding.
    pub fn max_length(&self) -> usize {
        self.max_length
    }

    /// Tokenises a batch: each prompt's pieces, then `</s>`, truncated to keep `</s>`, padded
    /// with `<pad>` to `max_length`, with the attention mask.
    ///
    /// # Errors
    /// [`Error::Tokenizer`] if the tokenizer fails, [`Error::InvalidInput`] for an empty batch.
    pub fn encode_batch(&self, prompts: &[&str]) -> Result<Tokens> {
        if prompts.is_empty() {
            return Err(Error::InvalidInput {
                what: "prompts",
                reason: "no prompts to tokenise".into(),
            });
        }
        let enc =
            guarded(|| self.padded.encode_batch(prompts.to_vec(), true)).map_err(|reason| {
                Error::Tokenizer {
                    path: self.source.clone(),
                    reason,
                }
            })?;
        let mut ids = Vec::with_capacity(prompts.len() * self.max_length);
        let mut mask = Vec::with_capacity(prompts.len() * self.max_length);
        for e in &enc {
            ids.extend_from_slice(e.get_ids());
            mask.extend_from_slice(e.get_attention_mask());
        }
        Tokens::new(prompts.len(), self.max_length, ids, mask)
    }

    /// One prompt without padding (truncated to `max_length`, `</s>` kept).
    ///
    /// # Errors
    /// [`Error::Tokenizer`] if the tokenizer fails.
    pub fn encode_unpadded(&self, prompt: &str) -> Result<Tokens> {
        let e =
            guarded(|| self.unpadded.encode(prompt, true)).map_err(|reason| Error::Tokenizer {
                path: self.source.clone(),
                reason,
            })?;
        Ok(Tokens::single(e.get_ids().to_vec()))
    }
}
