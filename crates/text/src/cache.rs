//! Precomputed text features: encode prompts once, look them up at sampling time.
//!
//! Two file formats:
//! - **ours**, `.safetensors`: per prompt a `[tokens, dim]` f32 tensor `embeddings/<prompt>` and
//!   a `[tokens]` f32 mask `masks/<prompt>`, with metadata `format = flowhoi-text-features`,
//!   `version = 1`, `tokens`, `dim` and `encoder` (a free-form description). Readable from
//!   Python with `safetensors.safe_open`.
//! - **the released code's**, `t5_features_<suffix>.pt` (spec §1.10): a torch dict
//!   `{"embeddings": {caption: tensor}, "masks": {caption: tensor}}`, masks optional.
//!   Per-caption shapes `[77, 1024]` and `[77]` (a leading 1 is accepted).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use burn::tensor::Device;

use crate::features::{TextEncoder, TextFeatures, stack_features};
use flowhoi_kernels::weights::write_f32_safetensors;

use crate::error::{Error, Result};
use crate::tokenizer::T5Tokenizer;

const FORMAT: &str = "flowhoi-text-features";
const VERSION: &str = "1";
const EMB: &str = "embeddings/";
const MASK: &str = "masks/";

/// Features and mask of one prompt.
#[derive(Debug, Clone, PartialEq)]
struct Entry {
    features: Vec<f32>,
    mask: Vec<f32>,
}

/// A map from prompt to `[tokens, dim]` features and `[tokens]` mask. It is itself a
/// [`TextEncoder`] (a prompt it does not hold is an [`Error::UnknownPrompt`]).
///
/// # Example
/// ```
/// use flowhoi_text::FeatureCache;
/// let mut cache = FeatureCache::new(4, 2, "hand-made");
/// cache.insert("lift the mug", vec![0.5; 8], vec![1.0, 1.0, 0.0, 0.0])?;
/// let (f, m) = cache.get("lift the mug").unwrap();
/// assert_eq!((f.len(), m[2]), (8, 0.0));
/// # Ok::<(), flowhoi_text::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureCache {
    tokens: usize,
    dim: usize,
    encoder: String,
    entries: BTreeMap<String, Entry>,
}

/// The released file name for a text directory (spec §1.10): `t5_features_grasp.pt` if the
/// directory's name contains `grasp`, `t5_features_detailed.pt` if it contains `detailed`,
/// else `t5_features_simple.pt`.
pub fn released_feature_file(text_dir: &Path) -> &'static str {
    let name = text_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    if name.contains("grasp") {
        "t5_features_grasp.pt"
    } else if name.contains("detailed") {
        "t5_features_detailed.pt"
    } else {
        "t5_features_simple.pt"
    }
}

impl FeatureCache {
    /// An empty cache of `tokens × dim` features; `encoder` says what produced them.
    pub fn new(tokens: usize, dim: usize, encoder: impl Into<String>) -> Self {
        FeatureCache {
            tokens,
            dim,
            encoder: encoder.into(),
            entries: BTreeMap::new(),
        }
    }

    /// Encodes `prompts` with `encoder`, `batch` prompts at a time, and caches them
    /// (duplicates are encoded once).
    ///
    /// # Errors
    /// The encoder's error, or [`Error::InvalidInput`] if it returns non-finite features.
    pub fn build(
        encoder: &dyn TextEncoder,
        name: impl Into<String>,
        prompts: &[&str],
        batch: usize,
        device: &Device,
    ) -> Result<Self> {
        let mut cache = FeatureCache::new(encoder.max_tokens(), encoder.dim(), name);
        let mut todo: Vec<&str> = prompts.to_vec();
        todo.sort_unstable();
        todo.dedup();
        for chunk in todo.chunks(batch.max(1)) {
            let t = encoder.encode(chunk, device)?;
            let f = values(&t.features)?;
            let m = values(&t.mask)?;
            let per = cache.tokens * cache.dim;
            for (i, p) in chunk.iter().enumerate() {
                cache.insert(
                    p,
                    f[i * per..(i + 1) * per].to_vec(),
                    m[i * cache.tokens..(i + 1) * cache.tokens].to_vec(),
                )?;
            }
        }
        Ok(cache)
    }

    /// Adds (or replaces) one prompt.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] if the lengths are not `tokens × dim` and `tokens`, a feature is
    /// not finite, or a mask value is not 0 or 1.
    pub fn insert(&mut self, prompt: &str, features: Vec<f32>, mask: Vec<f32>) -> Result<()> {
        let bad = |reason: String| Error::InvalidInput {
            what: "cached text features",
            reason: format!("prompt {prompt:?}: {reason}"),
        };
        if features.len() != self.tokens * self.dim {
            return Err(bad(format!(
                "{} feature values, expected {} × {}",
                features.len(),
                self.tokens,
                self.dim
            )));
        }
        if mask.len() != self.tokens {
            return Err(bad(format!(
                "{} mask values, expected {}",
                mask.len(),
                self.tokens
            )));
        }
        if let Some(i) = features.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!(
                "non-finite feature {} at token {}, channel {}",
                features[i],
                i / self.dim,
                i % self.dim
            )));
        }
        if let Some(i) = mask.iter().position(|&v| v != 0.0 && v != 1.0) {
            return Err(bad(format!(
                "mask value {} at token {i} is not 0 or 1",
                mask[i]
            )));
        }
        self.entries
            .insert(prompt.to_string(), Entry { features, mask });
        Ok(())
    }

    /// The features and mask of `prompt`.
    pub fn get(&self, prompt: &str) -> Option<(&[f32], &[f32])> {
        self.entries
            .get(prompt)
            .map(|e| (e.features.as_slice(), e.mask.as_slice()))
    }

    /// True if every prompt is cached.
    pub fn contains_all(&self, prompts: &[&str]) -> bool {
        prompts.iter().all(|p| self.entries.contains_key(*p))
    }

    /// The cached prompts, sorted.
    pub fn prompts(&self) -> impl Iterator<Item = &str> {
        self.entries.keys().map(String::as_str)
    }

    /// The number of cached prompts.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True if nothing is cached.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// What produced the features.
    pub fn encoder(&self) -> &str {
        &self.encoder
    }

    /// Writes the cache as `.safetensors` (temp file, then rename).
    ///
    /// # Errors
    /// [`Error::Cache`] if the file cannot be written.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let bad = |reason: String| Error::Cache {
            path: path.to_path_buf(),
            reason,
        };
        let names: Vec<(String, String)> = self
            .entries
            .keys()
            .map(|p| (format!("{EMB}{p}"), format!("{MASK}{p}")))
            .collect();
        let (feat_shape, mask_shape) = ([self.tokens, self.dim], [self.tokens]);
        let tensors: Vec<(&str, &[usize], &[f32])> = self
            .entries
            .values()
            .zip(&names)
            .flat_map(|(e, (fe, ma))| {
                [
                    (fe.as_str(), &feat_shape[..], e.features.as_slice()),
                    (ma.as_str(), &mask_shape[..], e.mask.as_slice()),
                ]
            })
            .collect();
        let meta: HashMap<String, String> = [
            ("format", FORMAT.to_string()),
            ("version", VERSION.to_string()),
            ("tokens", self.tokens.to_string()),
            ("dim", self.dim.to_string()),
            ("encoder", self.encoder.clone()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        write_f32_safetensors(path, &tensors, Some(meta)).map_err(|e| match e {
            flowhoi_kernels::Error::Checkpoint { reason, .. } => bad(reason),
            other => Error::Weights(other),
        })
    }

    /// Reads a cache written by [`FeatureCache::save`].
    ///
    /// # Errors
    /// [`Error::Io`] if the file cannot be read; [`Error::Cache`] if it is not a feature cache
    /// (wrong metadata, a tensor without its mask, a wrong shape or dtype);
    /// [`Error::InvalidInput`] for non-finite features or a mask that is not 0/1.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = flowhoi_hoi_repr::npy::read_file(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let bad = |reason: String| Error::Cache {
            path: path.to_path_buf(),
            reason,
        };
        let (_, header) =
            safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let field = |k: &str| {
            meta.get(k).cloned().ok_or_else(|| {
                bad(format!(
                    "metadata lacks `{k}` (not a flowhoi feature cache)"
                ))
            })
        };
        if field("format")? != FORMAT {
            return Err(bad(format!("metadata format is not {FORMAT:?}")));
        }
        let version = field("version")?;
        if version != VERSION {
            return Err(bad(format!(
                "version {version} is not supported (expected {VERSION})"
            )));
        }
        let parse = |k: &str| -> Result<usize> {
            let v = field(k)?;
            v.parse()
                .map_err(|_| bad(format!("metadata `{k}` = {v:?} is not a count")))
        };
        let mut cache = FeatureCache::new(parse("tokens")?, parse("dim")?, field("encoder")?);
        let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
        let read = |key: &str, shape: &[usize]| -> Result<Vec<f32>> {
            let v = st
                .tensor(key)
                .map_err(|_| bad(format!("tensor {key:?} is missing")))?;
            if v.dtype() != safetensors::Dtype::F32 || v.shape() != shape {
                return Err(bad(format!(
                    "tensor {key:?} is {:?} {:?}, expected F32 {shape:?}",
                    v.dtype(),
                    v.shape()
                )));
            }
            Ok(v.data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        };
        for name in st.names() {
            if let Some(prompt) = name.strip_prefix(EMB) {
                let f = read(name, &[cache.tokens, cache.dim])?;
                let m = read(&format!("{MASK}{prompt}"), &[cache.tokens])?;
                cache.insert(prompt, f, m)?;
            } else if let Some(prompt) = name.strip_prefix(MASK) {
                if st.tensor(&format!("{EMB}{prompt}")).is_err() {
                    return Err(bad(format!("mask {name:?} has no embeddings")));
                }
            } else {
                return Err(bad(format!("unexpected tensor {name:?}")));
            }
        }
        Ok(cache)
    }

    /// Reads the released code's `t5_features_<suffix>.pt` (spec §1.10). Masks come from the
    /// file; where it has none, from `tokenizer` (the mask of the caption's own tokenisation),
    /// and without a tokenizer that is an error rather than a guess.
    ///
    /// # Errors
    /// [`Error::Cache`] if the file cannot be parsed, a caption's shape is not `[tokens, dim]`
    /// (or `[1, tokens, dim]`), captions disagree in shape, or masks are absent and no
    /// tokenizer is given.
    pub fn load_released(path: impl AsRef<Path>, tokenizer: Option<&T5Tokenizer>) -> Result<Self> {
        let path = path.as_ref();
        let bad = |reason: String| Error::Cache {
            path: path.to_path_buf(),
            reason,
        };
        let reader = pytorch_reader::PytorchReader::new(path).map_err(|e| bad(e.to_string()))?;
        let tensors = reader.tensors();
        let mut shape: Option<(usize, usize)> = None;
        let mut captions: Vec<&str> = tensors
            .keys()
            .filter_map(|k| k.strip_prefix("embeddings."))
            .collect();
        captions.sort_unstable();
        if captions.is_empty() {
            return Err(bad("no `embeddings` entries".into()));
        }
        let mut entries = Vec::with_capacity(captions.len());
        for cap in captions {
            let t = &tensors[&format!("embeddings.{cap}")];
            let (s, d) = match t.shape() {
                [s, d] | [1, s, d] => (*s, *d),
                other => {
                    return Err(bad(format!(
                        "embeddings of {cap:?} have shape {other:?}, expected [tokens, dim]"
                    )));
                }
            };
            match shape {
                None => shape = Some((s, d)),
                Some(sd) if sd != (s, d) => {
                    return Err(bad(format!(
                        "embeddings of {cap:?} are [{s}, {d}], others [{}, {}]",
                        sd.0, sd.1
                    )));
                }
                Some(_) => {}
            }
            let f = pt_floats(t).map_err(|e| bad(format!("embeddings of {cap:?}: {e}")))?;
            let mask = match tensors.get(&format!("masks.{cap}")) {
                Some(m) => {
                    if m.num_elements() != s {
                        return Err(bad(format!(
                            "mask of {cap:?} has shape {:?}, expected [{s}]",
                            m.shape()
                        )));
                    }
                    pt_floats(m).map_err(|e| bad(format!("mask of {cap:?}: {e}")))?
                }
                None => match tokenizer {
                    Some(tok) => {
                        if tok.max_length() != s {
                            return Err(bad(format!(
                                "no mask for {cap:?}, and the tokenizer pads to {} tokens, not {s}",
                                tok.max_length()
                            )));
                        }
                        let row = tok.encode_batch(&[cap])?;
                        row.mask().iter().map(|&m| m as f32).collect()
                    }
                    None => {
                        return Err(bad(format!(
                            "no mask for {cap:?}; pass the tokenizer to derive masks"
                        )));
                    }
                },
            };
            entries.push((cap.to_string(), f, mask));
        }
        let (s, d) = shape.unwrap_or((0, 0));
        let mut cache = FeatureCache::new(s, d, format!("released features {}", path.display()));
        for (cap, f, m) in entries {
            cache.insert(&cap, f, m)?;
        }
        Ok(cache)
    }

    /// The features of `prompts` as one batch.
    ///
    /// # Errors
    /// [`Error::UnknownPrompt`] naming the first prompt that is not cached.
    pub fn lookup(&self, prompts: &[&str], device: &Device) -> Result<TextFeatures> {
        let items = prompts
            .iter()
            .map(|p| {
                self.entries
                    .get(*p)
                    .map(|e| (e.features.clone(), e.mask.clone()))
                    .ok_or_else(|| Error::UnknownPrompt {
                        prompt: (*p).to_string(),
                        cached: self.entries.len(),
                    })
            })
            .collect::<Result<Vec<_>>>()?;
        stack_features(&items, self.tokens, self.dim, device)
    }
}

impl TextEncoder for FeatureCache {
    fn dim(&self) -> usize {
        self.dim
    }

    fn max_tokens(&self) -> usize {
        self.tokens
    }

    fn encode(&self, prompts: &[&str], device: &Device) -> Result<TextFeatures> {
        self.lookup(prompts, device)
    }
}

/// Cached features when the cache holds every prompt of the batch, the online encoder
/// otherwise: the released code's rule (spec §1.10).
#[derive(Debug)]
pub struct CachedOrOnline<'a, E: TextEncoder + ?Sized> {
    /// The cache.
    pub cache: &'a FeatureCache,
    /// The fallback.
    pub online: &'a E,
}

impl<E: TextEncoder + ?Sized> TextEncoder for CachedOrOnline<'_, E> {
    fn dim(&self) -> usize {
        self.online.dim()
    }

    fn max_tokens(&self) -> usize {
        self.online.max_tokens()
    }

    fn encode(&self, prompts: &[&str], device: &Device) -> Result<TextFeatures> {
        if self.cache.contains_all(prompts)
            && self.cache.dim == self.online.dim()
            && self.cache.tokens == self.online.max_tokens()
        {
            TextEncoder::encode(self.cache, prompts, device)
        } else {
            self.online.encode(prompts, device)
        }
    }
}

fn values<const D: usize>(t: &burn::tensor::Tensor<D>) -> Result<Vec<f32>> {
    Ok(flowhoi_kernels::weights::raw(t)?.data)
}

/// The values of a torch tensor as f32 (floats, integers and bools).
fn pt_floats(t: &pytorch_reader::Tensor) -> std::result::Result<Vec<f32>, String> {
    use pytorch_reader::DType as D;
    let b = t.read().map_err(|e| e.to_string())?;
    let v: Vec<f32> = match t.dtype() {
        D::F32 => b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        D::F64 => b
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
            .collect(),
        D::I64 => b
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
            .collect(),
        D::I32 => b
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f32)
            .collect(),
        D::U8 | D::Bool => b.iter().map(|&x| f32::from(x)).collect(),
        other => return Err(format!("unsupported dtype {other:?}")),
    };
    Ok(v)
}
