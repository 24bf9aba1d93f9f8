//! The optimizer: burn's AdamW on the module on the training device, its state saved as burn's
//! optimizer record (burnpack, `optim.bpk`), and the reader of the host optimizer's state files
//! (`optim.safetensors`) that earlier versions wrote, so their runs resume.
//!
//! burn's `AdamW` is PyTorch's `torch.optim.AdamW` update: `p ← p·(1 − lr·λ)`, then
//! `p ← p − lr·m̂/(√v̂ + ε)` with bias-corrected moments and ε outside the square root. Two
//! details differ from PyTorch and are handled or bounded here:
//! - burn's default ε is `1e-5`, PyTorch's `1e-8`: the configured `eps` (default `1e-8`) is
//!   always passed;
//! - burn computes the bias corrections `1 − βᵗ` in `f32` (PyTorch in Python floats, `f64`),
//!   which moves an update by a few `f32` ulps; against a torch-computed fixture the weights
//!   after 50 clipped steps are within `4e-8` relative (the test's bound is `1e-6`).
//!
//! Gradient clipping stays the global-norm clipping of `torch.nn.utils.clip_grad_norm_`
//! (burn's own clipping is per parameter), done by the trainer before the update.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamWConfig, ModuleOptimizer};
use burn::tensor::{Bytes, Tensor};
use flowhoi_flow::dit::DitConfig;
use flowhoi_flow::weights::{RawTensor, WeightMap, raw};
use flowhoi_hoi_repr::npy::atomic_write;

use crate::config::{OptimConfig, TrainConfig};
use crate::error::{Result, ckpt_err};
use crate::model::{Geometry, TrainModel};

/// The state file of the optimizer in a checkpoint directory.
pub const STATE_FILE: &str = "optim.bpk";
/// The host optimizer's state file of earlier versions (read for resuming their runs).
pub const LEGACY_STATE_FILE: &str = "optim.safetensors";

/// burn's AdamW with the run's β₁, β₂, ε and weight decay (no burn-side clipping).
pub fn adamw(cfg: &OptimConfig) -> ModuleOptimizer {
    AdamWConfig::new()
        .with_beta_1(cfg.beta1 as f32)
        .with_beta_2(cfg.beta2 as f32)
        .with_epsilon(cfg.eps as f32)
        .with_weight_decay(cfg.weight_decay as f32)
        .init()
}

/// The number of state tensors AdamW holds for `model` once every parameter has been
/// updated: the two moments of each.
pub fn expected_state_tensors(model: &TrainModel) -> usize {
    2 * model.parameters().len()
}

/// Writes `optim`'s record to `path` atomically, with its tensors sorted by name so that the
/// same state gives the same bytes (burn keeps the states in a hash map).
///
/// # Errors
/// [`Error::Checkpoint`](crate::Error::Checkpoint) naming the file.
pub fn save_state(optim: &ModuleOptimizer, path: &Path) -> Result<()> {
    let err = |e: &dyn std::fmt::Display| ckpt_err(path, e);
    let bytes = optim.into_bytes().map_err(|e| err(&format!("{e:?}")))?;
    let reader = burn_pack::Reader::from_bytes(bytes).map_err(|e| err(&e))?;
    let scalars = reader.scalars().clone();
    let metadata = reader.metadata().clone();
    let mut tensors = reader.into_tensors().map_err(|e| err(&e))?;
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    let mut w = burn_pack::Writer::new(tensors);
    for (k, v) in &scalars {
        w = w.with_scalar(k, *v);
    }
    for (k, v) in &metadata {
        w = w.with_metadata(k, v);
    }
    let out = w.into_bytes().map_err(|e| err(&e))?;
    atomic_write(path, |f| f.write_all(&out)).map_err(|e| err(&e))
}

/// Reads the state [`save_state`] wrote for `model` into a fresh [`adamw`].
///
/// # Errors
/// [`Error::Checkpoint`](crate::Error::Checkpoint) for an unreadable file or one whose state
/// does not cover `model`'s parameters (another model's, or a truncated file).
pub fn load_state(path: &Path, model: &TrainModel, cfg: &OptimConfig) -> Result<ModuleOptimizer> {
    let bytes = flowhoi_hoi_repr::npy::read_file(path).map_err(|e| ckpt_err(path, e))?;
    let optim = adamw(cfg)
        .from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| ckpt_err(path, format!("{e:?}")))?;
    check_covers(path, &optim, model)?;
    Ok(optim)
}

fn check_covers(path: &Path, optim: &ModuleOptimizer, model: &TrainModel) -> Result<()> {
    let want = expected_state_tensors(model);
    let record = optim.to_record();
    let ids: std::collections::BTreeSet<u64> =
        model.parameters().iter().map(|(_, id)| id.val()).collect();
    let got = record.len();
    // burn keeps states of ids it does not know; those of another model are caught by the
    // count and by the ids that `model` has.
    let bytes = record
        .into_bytes()
        .map_err(|e| ckpt_err(path, format!("{e:?}")))?;
    let reader = burn_pack::Reader::from_bytes(bytes).map_err(|e| ckpt_err(path, e))?;
    let known = reader
        .into_tensors()
        .map_err(|e| ckpt_err(path, e))?
        .iter()
        .filter(|t| t.param_id.is_some_and(|id| ids.contains(&id)))
        .count();
    if got != want || known != want {
        return Err(ckpt_err(
            path,
            format!(
                "holds {got} optimizer state tensors ({known} of this model's parameters); the \
                 model has {} parameters, 2 moments each: the file belongs to another model or \
                 is truncated",
                want / 2
            ),
        ));
    }
    Ok(())
}

/// The host optimizer's state of earlier versions: moments by state-dict key and the step.
#[derive(Debug, Clone)]
pub struct LegacyState {
    /// Updates applied so far.
    pub step: u64,
    /// First moments by parameter key (released layout).
    pub m: WeightMap,
    /// Second moments by parameter key (released layout).
    pub v: WeightMap,
}

impl LegacyState {
    /// Reads an `optim.safetensors` (`m.<key>`, `v.<key>` and the step in the metadata).
    ///
    /// # Errors
    /// [`Error::Checkpoint`](crate::Error::Checkpoint) for an unreadable file, a missing step
    /// or a key that is neither `m.` nor `v.`.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = flowhoi_hoi_repr::npy::read_file(path).map_err(|e| ckpt_err(path, e))?;
        let (_, meta) =
            safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| ckpt_err(path, e))?;
        let step = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get("step"))
            .and_then(|s| s.parse::<u64>().ok())
            .ok_or_else(|| ckpt_err(path, "no `step` in the metadata"))?;
        let w = WeightMap::from_safetensors_bytes(&path.display().to_string(), &bytes)
            .map_err(|e| ckpt_err(path, e))?;
        let mut s = LegacyState {
            step,
            m: WeightMap::new("m"),
            v: WeightMap::new("v"),
        };
        for (k, t) in w.iter() {
            if let Some(key) = k.strip_prefix("m.") {
                s.m.insert(key, t.clone());
            } else if let Some(key) = k.strip_prefix("v.") {
                s.v.insert(key, t.clone());
            } else {
                return Err(ckpt_err(path, format!("unexpected tensor {k}")));
            }
        }
        Ok(s)
    }

    /// Writes the file [`LegacyState::load`] reads (what earlier versions wrote), atomically.
    ///
    /// # Errors
    /// [`Error::Checkpoint`](crate::Error::Checkpoint) naming the file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut names = Vec::new();
        for (prefix, map) in [("m", &self.m), ("v", &self.v)] {
            for (k, t) in map.iter() {
                names.push((format!("{prefix}.{k}"), t));
            }
        }
        let tensors: Vec<(&str, &[usize], &[f32])> = names
            .iter()
            .map(|(n, t)| (n.as_str(), t.shape.as_slice(), t.data.as_slice()))
            .collect();
        let meta = [("step".to_string(), self.step.to_string())]
            .into_iter()
            .collect();
        flowhoi_flow::weights::write_f32_safetensors(path, &tensors, Some(meta))
            .map_err(|e| ckpt_err(path, e))
    }

    /// The same state as burn's AdamW record for `model` (whose parameter ids it uses): each
    /// moment is laid out as its parameter is, by building the model from the moments.
    ///
    /// # Errors
    /// [`Error::Checkpoint`](crate::Error::Checkpoint) (for `path`, the file it came from) if
    /// the moments do not fit the model.
    pub fn to_optimizer(
        &self,
        path: &Path,
        config: &TrainConfig,
        dit_config: &DitConfig,
        geometry: Geometry,
        model: &TrainModel,
    ) -> Result<ModuleOptimizer> {
        let host = crate::device::host();
        let bad = |e: &dyn std::fmt::Display| {
            ckpt_err(path, format!("its moments do not fit the model: {e}"))
        };
        let as_model = |w: &WeightMap| {
            TrainModel::from_weights(config, dit_config, geometry, w.clone(), &host)
                .map_err(|e| bad(&e))
        };
        let (m, v) = (as_model(&self.m)?, as_model(&self.v)?);
        let ids = model.parameters();
        let (m, v) = (tensors_by_path(&m)?, tensors_by_path(&v)?);
        let mut tensors = Vec::new();
        let mut scalars = Vec::new();
        let mut metadata = Vec::new();
        for (path_key, id) in &ids {
            let (Some(mt), Some(vt)) = (m.get(path_key), v.get(path_key)) else {
                return Err(bad(&format!("no moments for {path_key}")));
            };
            let id = id.val();
            for (leaf, t) in [("moment_1", mt), ("moment_2", vt)] {
                tensors.push(burn_pack::Tensor::new(
                    format!("{id}.momentum.{leaf}"),
                    burn_pack::DType::F32,
                    t.shape.clone(),
                    Some(id),
                    Bytes::from_elems(t.data.clone()),
                ));
            }
            scalars.push((
                format!("{id}.__rank"),
                burn_pack::Scalar::from(mt.shape.len()),
            ));
            scalars.push((
                format!("{id}.momentum.time"),
                burn_pack::Scalar::from(self.step),
            ));
            metadata.push((id.to_string(), path_key.clone()));
        }
        tensors.sort_by(|a, b| a.name.cmp(&b.name));
        let mut w = burn_pack::Writer::new(tensors);
        for (k, s) in scalars {
            w = w.with_scalar(&k, s);
        }
        for (k, p) in metadata {
            w = w.with_metadata(&k, &p);
        }
        let bytes = w.into_bytes().map_err(|e| ckpt_err(path, e))?;
        let optim = adamw(&config.optim)
            .from_bytes(bytes)
            .map_err(|e| ckpt_err(path, format!("{e:?}")))?;
        check_covers(path, &optim, model)?;
        Ok(optim)
    }
}

impl LegacyState {
    /// The moments of `optim` for `model` by state-dict key, in the released layout (what
    /// earlier versions wrote, and the layout of PyTorch's `exp_avg`/`exp_avg_sq`), with
    /// `step` updates applied.
    ///
    /// # Errors
    /// [`Error::Checkpoint`](crate::Error::Checkpoint) (for `<optimizer>`) if `optim` holds no
    /// state for one of `model`'s parameters.
    pub fn from_optimizer(model: &TrainModel, optim: &ModuleOptimizer, step: u64) -> Result<Self> {
        let at = Path::new("<optimizer>");
        let bytes = optim
            .into_bytes()
            .map_err(|e| ckpt_err(at, format!("{e:?}")))?;
        let reader = burn_pack::Reader::from_bytes(bytes).map_err(|e| ckpt_err(at, e))?;
        let mut moments: BTreeMap<String, (Vec<usize>, Vec<f32>)> = BTreeMap::new();
        for t in reader.into_tensors().map_err(|e| ckpt_err(at, e))? {
            let (name, _, shape, _, bytes) = t.into_parts().map_err(|e| ckpt_err(at, e))?;
            // Views into the pack need not be aligned for f32: read little-endian words.
            let data: Vec<f32> = bytes
                .chunks_exact(4)
                .map(|w| f32::from_le_bytes([w[0], w[1], w[2], w[3]]))
                .collect();
            moments.insert(name, (shape.to_vec(), data));
        }
        let mut out = Vec::new();
        for leaf in ["moment_1", "moment_2"] {
            let mut mapper = Replace {
                moments: &moments,
                leaf,
                missing: None,
            };
            let m = model.clone().map(&mut mapper);
            if let Some(id) = mapper.missing {
                return Err(ckpt_err(at, format!("no {leaf} for parameter {id}")));
            }
            out.push(m.to_weights()?);
        }
        let v = out.pop().unwrap_or_else(|| WeightMap::new("v"));
        let m = out.pop().unwrap_or_else(|| WeightMap::new("m"));
        let drop_buffers = |mut w: WeightMap| {
            let keys: Vec<String> = w
                .keys()
                .filter(|k| k.ends_with(".pe"))
                .map(String::from)
                .collect();
            for k in keys {
                w.remove(&k);
            }
            w
        };
        Ok(LegacyState {
            step,
            m: drop_buffers(m),
            v: drop_buffers(v),
        })
    }
}

/// Replaces every parameter's value by its moment `leaf` from a record's tensors.
struct Replace<'a> {
    moments: &'a BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    leaf: &'a str,
    missing: Option<u64>,
}

impl burn::module::ModuleMapper for Replace<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let id = param.id.val();
        match self.moments.get(&format!("{id}.momentum.{}", self.leaf)) {
            Some((shape, data)) => param.map(|t| {
                let device = t.device();
                Tensor::from_data(
                    burn::tensor::TensorData::new(data.clone(), shape.clone()),
                    &device,
                )
            }),
            None => {
                self.missing = Some(id);
                param
            }
        }
    }
}

/// Every parameter's values (burn layout) by module path.
fn tensors_by_path(model: &TrainModel) -> Result<BTreeMap<String, RawTensor>> {
    struct Collect {
        path: Vec<String>,
        out: BTreeMap<String, RawTensor>,
        err: Option<crate::Error>,
    }
    impl ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            match raw(&param.val()) {
                Ok(t) => {
                    self.out.insert(self.path.join("."), t);
                }
                Err(e) => self.err = Some(e.into()),
            }
        }
    }
    let mut c = Collect {
        path: Vec::new(),
        out: BTreeMap::new(),
        err: None,
    };
    model.visit(&mut c);
    match c.err {
        Some(e) => Err(e),
        None => Ok(c.out),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{grad_norm, scale_grads};
    use burn::module::ParamId;
    use burn::optim::GradientsParams;
    use burn::tensor::{Device, TensorData};
    use flowhoi_hoi_repr::npy::read_npz_array;

    #[derive(Module, Debug)]
    struct Three {
        a: Param<Tensor<2>>,
        b: Param<Tensor<1>>,
        c: Param<Tensor<3>>,
    }

    fn fixture() -> std::path::PathBuf {
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/adamw_torch.npz")
    }

    fn f32s(name: &str) -> (Vec<usize>, Vec<f32>) {
        let a = read_npz_array::<f32>(fixture(), name).unwrap();
        (a.shape().to_vec(), a.data().to_vec())
    }

    fn f64s(name: &str) -> Vec<f64> {
        read_npz_array::<f64>(fixture(), name).unwrap().into_data()
    }

    fn param<const D: usize>(name: &str, device: &Device) -> Param<Tensor<D>> {
        let (shape, data) = f32s(name);
        let t = Tensor::<D>::from_data(TensorData::new(data, shape), device).require_grad();
        Param::initialized(ParamId::new(), t)
    }

    fn grad<const D: usize>(name: &str, step: usize, device: &Device) -> Tensor<D> {
        let (shape, data) = f32s(name);
        let n: usize = shape[1..].iter().product();
        let v = data[step * n..(step + 1) * n].to_vec();
        Tensor::from_data(TensorData::new(v, shape[1..].to_vec()), device)
    }

    /// burn's AdamW as the trainer drives it (global-norm clipping first, then the update)
    /// against `torch.optim.AdamW` with `clip_grad_norm_` on the same 50 gradient sets
    /// (`scripts/make_adamw_fixtures.py`): the norms to 1e-6 relative and the parameters to
    /// 1e-6 relative (measured: 4e-8), the room that burn's `f32` bias corrections take.
    #[test]
    fn burn_adamw_with_global_clipping_matches_torch() {
        let device = Device::default().autodiff();
        let host = Device::default();
        let h = f64s("hyper");
        let cfg = OptimConfig {
            beta1: h[0],
            beta2: h[1],
            eps: h[2],
            weight_decay: h[3],
            ..OptimConfig::default()
        };
        let max_norm = h[4];
        let mut m = Three {
            a: param("p0_init", &device),
            b: param("p1_init", &device),
            c: param("p2_init", &device),
        };
        let mut optim = adamw(&cfg);
        let (lrs, norms) = (f64s("lr"), f64s("norm"));
        let mut clipped = 0;
        for (k, (&lr, &want)) in lrs.iter().zip(&norms).enumerate() {
            let mut g = GradientsParams::new();
            g.register(m.a.id, grad::<2>("g0", k, &host));
            g.register(m.b.id, grad::<1>("g1", k, &host));
            g.register(m.c.id, grad::<3>("g2", k, &host));
            let norm = grad_norm(&m, &g).unwrap();
            assert!(
                (norm - want).abs() <= 1e-6 * want,
                "step {k}: {norm} vs {want}"
            );
            if norm > max_norm {
                scale_grads(&m, &mut g, (max_norm / norm) as f32);
                clipped += 1;
            }
            m = optim.step(lr, m, g);
        }
        assert!(
            clipped > 0 && clipped < lrs.len(),
            "{clipped} steps clipped"
        );
        let mut worst = 0.0f64;
        for (got, name) in [
            (raw(&m.a.val()).unwrap(), "p0_final"),
            (raw(&m.b.val()).unwrap(), "p1_final"),
            (raw(&m.c.val()).unwrap(), "p2_final"),
        ] {
            let (shape, want) = f32s(name);
            assert_eq!(got.shape, shape);
            let d: f64 = got
                .data
                .iter()
                .zip(&want)
                .map(|(&a, &b)| (f64::from(a) - f64::from(b)).powi(2))
                .sum::<f64>()
                .sqrt();
            let n: f64 = want
                .iter()
                .map(|&b| f64::from(b).powi(2))
                .sum::<f64>()
                .sqrt();
            worst = worst.max(d / n);
        }
        eprintln!("burn AdamW vs torch after 50 steps: {worst:.2e} relative");
        assert!(worst < 1e-6, "{worst}");
    }
}
