//! Named weight tensors in the released PyTorch layout, with bookkeeping of which keys the
//! model used, so that a checkpoint that does not match the model is an error listing every
//! missing, unexpected and mis-shaped key (spec §2.2, §7.3).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

#[cfg(feature = "burn")]
use burn::module::Param;
#[cfg(feature = "burn")]
use burn::tensor::{Device, Tensor, TensorData};

use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;

use crate::error::{Error, Result};

/// One tensor: shape and row-major `f32` values.
#[derive(Debug, Clone, PartialEq)]
pub struct RawTensor {
    /// The shape.
    pub shape: Vec<usize>,
    /// The values, row-major.
    pub data: Vec<f32>,
}

impl RawTensor {
    /// The transpose of a matrix (`[r, c]` → `[c, r]`): PyTorch's `[out, in]` linear weights
    /// to burn's `[in, out]` and back. A tensor that is not 2-D is returned unchanged.
    pub fn transposed(&self) -> RawTensor {
        let [r, c] = self.shape[..] else {
            return self.clone();
        };
        let mut data = vec![0.0; r * c];
        for (i, row) in self.data.chunks_exact(c.max(1)).enumerate() {
            for (j, v) in row.iter().enumerate() {
                data[j * r + i] = *v;
            }
        }
        RawTensor {
            shape: vec![c, r],
            data,
        }
    }
}

/// Key prefixes the released loader tolerates and inference never uses (spec §2.2).
pub const IGNORED_PREFIXES: [&str; 6] = [
    "text_model.",
    "clip_model.",
    "motion_encoder.",
    "text_pooler.",
    "tmr_loss.",
    "output_process2.",
];

/// A checkpoint's tensors by state-dict key.
///
/// # Example
/// ```
/// use flowhoi_kernels::weights::{RawTensor, WeightMap};
/// let mut w = WeightMap::new("example");
/// w.insert("a.weight", RawTensor { shape: vec![2, 3], data: vec![0.0; 6] });
/// assert_eq!(w.keys().count(), 1);
/// ```
#[derive(Debug, Clone)]
pub struct WeightMap {
    /// When set, missing keys are drawn instead of reported (random initialisation).
    init: Option<LegacyRandomState>,
    name: String,
    tensors: BTreeMap<String, RawTensor>,
    used: BTreeSet<String>,
    missing: Vec<String>,
    mismatched: Vec<String>,
}

impl WeightMap {
    /// An empty map; `name` names the checkpoint in errors.
    pub fn new(name: impl Into<String>) -> Self {
        WeightMap {
            init: None,
            name: name.into(),
            tensors: BTreeMap::new(),
            used: BTreeSet::new(),
            missing: Vec::new(),
            mismatched: Vec::new(),
        }
    }

    /// A map that initialises every tensor the model asks for: matrices `N(0, 1/fan_in)`,
    /// vector `weight`s (LayerNorm scales) 1, biases 0, drawn in the order the model loads
    /// them from numpy's legacy generator seeded with `seed` (deterministic on every backend).
    ///
    /// # Example
    /// ```
    /// use flowhoi_kernels::weights::WeightMap;
    /// let (mut a, mut b) = (WeightMap::random(7), WeightMap::random(7));
    /// let w = a.take("proj.weight", &[4, 8]);
    /// assert_eq!(w, b.take("proj.weight", &[4, 8]));
    /// assert_eq!(a.take("norm.weight", &[8]).data, vec![1.0; 8]);
    /// assert_eq!(a.take("proj.bias", &[4]).data, vec![0.0; 4]);
    /// ```
    pub fn random(seed: u32) -> Self {
        let mut w = WeightMap::new(format!("random init (seed {seed})"));
        w.init = Some(LegacyRandomState::new(seed));
        w
    }

    /// Adds a tensor.
    pub fn insert(&mut self, key: impl Into<String>, tensor: RawTensor) {
        self.tensors.insert(key.into(), tensor);
    }

    /// Moves every tensor of `other` into this map (a later key replaces an earlier one):
    /// e.g. the shards of a sharded checkpoint.
    pub fn extend(&mut self, other: WeightMap) {
        self.tensors.extend(other.tensors);
    }

    /// The keys, sorted.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// A tensor by key, without marking it used.
    pub fn get(&self, key: &str) -> Option<&RawTensor> {
        self.tensors.get(key)
    }

    /// A tensor by key, to change in place (an optimizer step).
    pub fn get_mut(&mut self, key: &str) -> Option<&mut RawTensor> {
        self.tensors.get_mut(key)
    }

    /// Removes a tensor.
    pub fn remove(&mut self, key: &str) -> Option<RawTensor> {
        self.tensors.remove(key)
    }

    /// The tensors by key, sorted.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &RawTensor)> {
        self.tensors.iter().map(|(k, v)| (k.as_str(), v))
    }

    /// The number of tensors.
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    /// True if the map holds no tensor.
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    /// Reads every tensor of a `.safetensors` file (f32, f16, bf16 or f64 are converted to f32).
    ///
    /// # Errors
    /// [`Error::Checkpoint`] if the file cannot be read or parsed, or holds an integer tensor.
    pub fn from_safetensors(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = flowhoi_hoi_repr::npy::read_file(path).map_err(|e| Error::Checkpoint {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Self::from_safetensors_bytes(&path.display().to_string(), &bytes)
    }

    /// [`WeightMap::from_safetensors`] on bytes in memory.
    ///
    /// # Errors
    /// As [`WeightMap::from_safetensors`].
    pub fn from_safetensors_bytes(name: &str, bytes: &[u8]) -> Result<Self> {
        Self::from_safetensors_bytes_filtered(name, bytes, |_| true)
    }

    /// [`WeightMap::from_safetensors`], converting only the tensors whose key `keep` accepts
    /// (the others are neither converted nor stored): e.g. the encoder half of a Hugging Face
    /// encoder-decoder checkpoint.
    ///
    /// # Errors
    /// As [`WeightMap::from_safetensors`].
    pub fn from_safetensors_filtered(
        path: impl AsRef<Path>,
        keep: impl Fn(&str) -> bool,
    ) -> Result<Self> {
        let path = path.as_ref();
        let bytes = flowhoi_hoi_repr::npy::read_file(path).map_err(|e| Error::Checkpoint {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Self::from_safetensors_bytes_filtered(&path.display().to_string(), &bytes, keep)
    }

    /// [`WeightMap::from_safetensors_filtered`] on bytes in memory.
    ///
    /// # Errors
    /// As [`WeightMap::from_safetensors`].
    pub fn from_safetensors_bytes_filtered(
        name: &str,
        bytes: &[u8],
        keep: impl Fn(&str) -> bool,
    ) -> Result<Self> {
        let err = |reason: String| Error::Checkpoint {
            path: name.into(),
            reason,
        };
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| err(e.to_string()))?;
        let mut map = WeightMap::new(name);
        for (key, view) in st.tensors() {
            if !keep(&key) {
                continue;
            }
            let data = view.data();
            let kind = match view.dtype() {
                safetensors::Dtype::F32 => FloatKind::F32,
                safetensors::Dtype::F64 => FloatKind::F64,
                safetensors::Dtype::F16 => FloatKind::F16,
                safetensors::Dtype::BF16 => FloatKind::Bf16,
                other => return Err(err(format!("tensor {key} has unsupported dtype {other:?}"))),
            };
            let values = floats_from_le_bytes(kind, data);
            map.insert(
                key,
                RawTensor {
                    shape: view.shape().to_vec(),
                    data: values,
                },
            );
        }
        Ok(map)
    }

    /// Reads a PyTorch checkpoint (`.pt` / `.pth`, ZIP or legacy container) without Python,
    /// the way the released loader selects its state dict (spec §7.3): the `model_avg` entry if
    /// there is one, else `model`, else the file's top-level dict.
    ///
    /// # Errors
    /// [`Error::Checkpoint`] if the file cannot be read, or holds a non-float tensor.
    pub fn from_pt(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let err = |reason: String| Error::Checkpoint {
            path: path.to_path_buf(),
            reason,
        };
        let reader = pytorch_reader::PytorchReader::new(path).map_err(|e| err(e.to_string()))?;
        let file_len = std::fs::metadata(path)
            .map_err(|e| err(e.to_string()))?
            .len();
        let keys = reader.keys();
        let prefix = ["model_avg.", "model."]
            .into_iter()
            .find(|p| keys.iter().any(|k| k.starts_with(p)));
        let mut map = WeightMap::new(path.display().to_string());
        for (key, t) in reader.tensors() {
            let key = match prefix {
                Some(p) => match key.strip_prefix(p) {
                    Some(k) => k,
                    None => continue,
                },
                None => key.as_str(),
            };
            // A strided view may repeat a small storage (stride 0) into any shape: the
            // reader would gather it into a buffer of the full shape. Weights are stored
            // densely, so a tensor larger than the file is refused before that allocation.
            let declared = t
                .shape()
                .iter()
                .try_fold(t.dtype().size() as u64, |n, &d| n.checked_mul(d as u64));
            if declared.is_none_or(|n| n > file_len) {
                return Err(err(format!(
                    "tensor {key} declares shape {:?} ({} bytes), more than the file's {file_len}",
                    t.shape(),
                    declared.map_or("over 2^64".into(), |n| n.to_string())
                )));
            }
            let bytes = t.read().map_err(|e| err(format!("{key}: {e}")))?;
            let kind = match t.dtype() {
                pytorch_reader::DType::F32 => FloatKind::F32,
                pytorch_reader::DType::F64 => FloatKind::F64,
                pytorch_reader::DType::F16 => FloatKind::F16,
                pytorch_reader::DType::BF16 => FloatKind::Bf16,
                other => return Err(err(format!("tensor {key} has unsupported dtype {other:?}"))),
            };
            let data = floats_from_le_bytes(kind, &bytes);
            map.insert(
                key,
                RawTensor {
                    shape: t.shape().to_vec(),
                    data,
                },
            );
        }
        Ok(map)
    }

    /// Writes the tensors to a `.safetensors` file (f32), atomically.
    ///
    /// # Errors
    /// [`Error::Checkpoint`] if the file cannot be written.
    pub fn write_safetensors(&self, path: impl AsRef<Path>) -> Result<()> {
        let tensors: Vec<(&str, &[usize], &[f32])> = self
            .tensors
            .iter()
            .map(|(k, t)| (k.as_str(), t.shape.as_slice(), t.data.as_slice()))
            .collect();
        write_f32_safetensors(path.as_ref(), &tensors, None)
    }

    /// Takes `key`, checking its shape (`expected`); records a problem instead of failing, so
    /// that [`WeightMap::finish`] can list every problem at once. Returns zeros on a problem.
    ///
    /// This is the building block of the model loaders of `flowhoi-flow` and `flowhoi-text`:
    /// take every key the model needs, then call [`WeightMap::finish`].
    pub fn take(&mut self, key: &str, expected: &[usize]) -> RawTensor {
        let zeros = RawTensor {
            shape: expected.to_vec(),
            data: vec![0.0; expected.iter().product()],
        };
        match self.tensors.get(key) {
            None if self.init.is_some() => {
                let n: usize = expected.iter().product();
                let data = match (self.init.as_mut(), expected.len()) {
                    (Some(rng), 2..) => {
                        let std = 1.0 / (expected[expected.len() - 1] as f64).sqrt();
                        (0..n)
                            .map(|_| (rng.standard_normal() * std) as f32)
                            .collect()
                    }
                    _ if key.ends_with("weight") => vec![1.0; n],
                    _ => vec![0.0; n],
                };
                RawTensor {
                    shape: expected.to_vec(),
                    data,
                }
            }
            None => {
                self.missing.push(key.to_string());
                zeros
            }
            Some(t) if t.shape != expected => {
                self.mismatched
                    .push(format!("{key}: expected {expected:?}, got {:?}", t.shape));
                self.used.insert(key.to_string());
                zeros
            }
            Some(t) => {
                self.used.insert(key.to_string());
                t.clone()
            }
        }
    }

    /// Takes `key` if present (optional buffers such as `pe`).
    pub fn take_optional(&mut self, key: &str, expected: &[usize]) -> Option<RawTensor> {
        if self.tensors.contains_key(key) {
            Some(self.take(key, expected))
        } else {
            None
        }
    }

    /// Marks keys under `prefix` as used without loading them (duplicate buffers).
    pub fn skip_prefix(&mut self, prefix: &str) {
        let keys: Vec<String> = self
            .tensors
            .keys()
            .filter(|k| k.starts_with(prefix))
            .cloned()
            .collect();
        self.used.extend(keys);
    }

    /// Checks that every key was used (besides [`IGNORED_PREFIXES`]) and none was missing or
    /// mis-shaped.
    ///
    /// # Errors
    /// [`Error::KeyMismatch`] listing every missing, unexpected and mis-shaped key.
    pub fn finish(self) -> Result<()> {
        let unexpected: Vec<String> = self
            .tensors
            .keys()
            .filter(|k| {
                !self.used.contains(*k) && !IGNORED_PREFIXES.iter().any(|p| k.starts_with(p))
            })
            .cloned()
            .collect();
        if self.missing.is_empty() && unexpected.is_empty() && self.mismatched.is_empty() {
            return Ok(());
        }
        Err(Error::KeyMismatch {
            source_name: self.name,
            missing: self.missing,
            unexpected,
            mismatched: self.mismatched,
        })
    }
}

/// Writes named f32 tensors `(name, shape, values)` and optional string metadata as a
/// `.safetensors` file, atomically (a temporary file beside `path`, then a rename), so that a
/// failed write never leaves a half-written file.
///
/// # Errors
/// [`Error::Checkpoint`] if a shape does not match its values or the file cannot be written.
pub fn write_f32_safetensors(
    path: &Path,
    tensors: &[(&str, &[usize], &[f32])],
    metadata: Option<std::collections::HashMap<String, String>>,
) -> Result<()> {
    let err = |reason: String| Error::Checkpoint {
        path: path.to_path_buf(),
        reason,
    };
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect())
        .collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((k, s, _), b)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.to_vec(), b)
                .map(|v| (k.to_string(), v))
        })
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| err(e.to_string()))?;
    let out = safetensors::tensor::serialize(views, metadata).map_err(|e| err(e.to_string()))?;
    flowhoi_hoi_repr::npy::atomic_write(path, |f| std::io::Write::write_all(f, &out))
        .map_err(|e| err(e.to_string()))?;
    Ok(())
}

/// Float encodings found in checkpoints.
#[derive(Debug, Clone, Copy)]
enum FloatKind {
    F32,
    F64,
    F16,
    Bf16,
}

/// Little-endian float bytes to `f32` (the checkpoint formats are all little-endian).
fn floats_from_le_bytes(kind: FloatKind, bytes: &[u8]) -> Vec<f32> {
    match kind {
        FloatKind::F32 => bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        FloatKind::F64 => bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
            .collect(),
        FloatKind::F16 => bytes
            .chunks_exact(2)
            .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
            .collect(),
        FloatKind::Bf16 => bytes
            .chunks_exact(2)
            .map(|c| f32::from_bits(u32::from(u16::from_le_bytes([c[0], c[1]])) << 16))
            .collect(),
    }
}

fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h >> 15) << 31;
    let exp = u32::from((h >> 10) & 0x1f);
    let frac = u32::from(h & 0x3ff);
    let bits = match (exp, frac) {
        (0, 0) => sign,
        (0, f) => {
            // Subnormal: normalise.
            let mut e = 127 - 15 + 1;
            let mut f = f;
            while f & 0x400 == 0 {
                f <<= 1;
                e -= 1;
            }
            sign | (e << 23) | ((f & 0x3ff) << 13)
        }
        (0x1f, f) => sign | 0x7f80_0000 | (f << 13),
        (e, f) => sign | ((e + 127 - 15) << 23) | (f << 13),
    };
    f32::from_bits(bits)
}

/// A burn tensor from raw values.
#[cfg(feature = "burn")]
pub fn tensor<const D: usize>(t: RawTensor, device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(t.data, t.shape), device)
}

/// A parameter from raw values.
#[cfg(feature = "burn")]
pub fn param<const D: usize>(t: RawTensor, device: &Device) -> Param<Tensor<D>> {
    Param::from_tensor(tensor(t, device))
}

/// The values of a burn tensor as raw row-major f32.
///
/// # Errors
/// [`Error::Readback`] if the backend cannot hand the values back as f32.
#[cfg(feature = "burn")]
pub fn raw<const D: usize>(t: &Tensor<D>) -> Result<RawTensor> {
    let data = t.to_data();
    let shape = data.shape().to_vec();
    let data = data
        .try_cast_as::<f32>()
        .and_then(|d| d.try_to_vec::<f32>())
        .map_err(|e| Error::Readback {
            reason: format!("{e:?}"),
        })?;
    Ok(RawTensor { shape, data })
}

/// True if `device` is a host-CPU burn device (burn-flex or burn-ndarray, as this crate's
/// `flex` and `ndarray` features enable them), whose tensors live in this process's memory,
/// so that [`PackedMatrix`](crate::PackedMatrix) can stand in for its matmul.
#[cfg(feature = "burn")]
pub fn is_host_cpu(device: &Device) -> bool {
    #[cfg(feature = "flex")]
    if *device == Device::flex() {
        return true;
    }
    #[cfg(feature = "ndarray")]
    #[allow(deprecated)]
    if *device == Device::ndarray() {
        return true;
    }
    let _ = device;
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_conversion_matches_known_values() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
        assert!(f16_to_f32(0x7e00).is_nan());
    }

    #[test]
    fn finish_lists_every_problem() {
        let mut w = WeightMap::new("ckpt");
        w.insert(
            "a",
            RawTensor {
                shape: vec![2],
                data: vec![0.0; 2],
            },
        );
        w.insert(
            "b",
            RawTensor {
                shape: vec![3],
                data: vec![0.0; 3],
            },
        );
        w.insert(
            "text_model.x",
            RawTensor {
                shape: vec![1],
                data: vec![0.0],
            },
        );
        w.take("a", &[3]);
        w.take("c", &[1]);
        let e = w.finish().unwrap_err().to_string();
        assert!(
            e.contains("missing keys [c]")
                && e.contains("unexpected keys [b]")
                && e.contains("a: expected [3], got [2]"),
            "{e}"
        );
    }
}
