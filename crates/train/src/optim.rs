//! AdamW (Loshchilov & Hutter; PyTorch's `torch.optim.AdamW` update) on host tensors keyed by
//! the model's state-dict names, so the optimizer state is a plain `.safetensors` file beside
//! the weights and a resumed run continues bit for bit.

use std::collections::BTreeMap;
use std::path::Path;

use flowhoi_flow::weights::{RawTensor, WeightMap};

use crate::config::OptimConfig;
use crate::error::{Result, ckpt_err};

/// AdamW's moments and step count.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AdamW {
    /// Updates applied so far.
    pub step: u64,
    /// First moments by parameter key.
    pub m: BTreeMap<String, Vec<f32>>,
    /// Second moments by parameter key.
    pub v: BTreeMap<String, Vec<f32>>,
}

impl AdamW {
    /// An optimizer with no state yet (moments start at zero).
    pub fn new() -> Self {
        AdamW::default()
    }

    /// One update of every parameter of `params` that has a gradient in `grads` (same key,
    /// same length), at learning rate `lr`:
    /// `p ← p − lr·λ·p`, then `p ← p − lr·m̂/(√v̂ + ε)` with bias-corrected moments.
    /// Keys without a gradient are left alone. Returns the number of parameters updated.
    pub fn update(
        &mut self,
        params: &mut WeightMap,
        grads: &WeightMap,
        lr: f64,
        cfg: &OptimConfig,
    ) -> usize {
        self.step += 1;
        let t = self.step as f64;
        let (b1, b2) = (cfg.beta1, cfg.beta2);
        let bc1 = 1.0 - b1.powf(t);
        let bc2 = 1.0 - b2.powf(t);
        let step_size = lr / bc1;
        let mut n = 0;
        for (key, g) in grads.iter() {
            let Some(p) = params.get_mut(key) else {
                continue;
            };
            if p.data.len() != g.data.len() {
                continue;
            }
            let m = self
                .m
                .entry(key.to_string())
                .or_insert_with(|| vec![0.0; g.data.len()]);
            let v = self
                .v
                .entry(key.to_string())
                .or_insert_with(|| vec![0.0; g.data.len()]);
            let decay = (1.0 - lr * cfg.weight_decay) as f32;
            for i in 0..g.data.len() {
                let gi = f64::from(g.data[i]);
                let mi = b1 * f64::from(m[i]) + (1.0 - b1) * gi;
                let vi = b2 * f64::from(v[i]) + (1.0 - b2) * gi * gi;
                m[i] = mi as f32;
                v[i] = vi as f32;
                let denom = (f64::from(v[i]) / bc2).sqrt() + cfg.eps;
                let pi = f64::from(p.data[i] * decay);
                p.data[i] = (pi - step_size * f64::from(m[i]) / denom) as f32;
            }
            n += 1;
        }
        n
    }

    /// Writes the moments (`m.<key>`, `v.<key>`) and the step (metadata) as `.safetensors`,
    /// atomically.
    ///
    /// # Errors
    /// [`Error::Checkpoint`](crate::Error::Checkpoint) if the file cannot be written.
    pub fn save(&self, path: &Path, params: &WeightMap) -> Result<()> {
        let mut names = Vec::new();
        for (k, m) in &self.m {
            names.push((format!("m.{k}"), k, m));
        }
        for (k, v) in &self.v {
            names.push((format!("v.{k}"), k, v));
        }
        let shapes: Vec<Vec<usize>> = names
            .iter()
            .map(|(_, k, d)| {
                params
                    .get(k)
                    .filter(|p| p.data.len() == d.len())
                    .map_or_else(|| vec![d.len()], |p| p.shape.clone())
            })
            .collect();
        let tensors: Vec<(&str, &[usize], &[f32])> = names
            .iter()
            .zip(&shapes)
            .map(|((n, _, d), s)| (n.as_str(), s.as_slice(), d.as_slice()))
            .collect();
        let meta = [("step".to_string(), self.step.to_string())]
            .into_iter()
            .collect();
        flowhoi_flow::weights::write_f32_safetensors(path, &tensors, Some(meta))
            .map_err(|e| ckpt_err(path, e))
    }

    /// Reads what [`AdamW::save`] wrote.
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
        let mut opt = AdamW {
            step,
            ..AdamW::default()
        };
        for (k, RawTensor { data, .. }) in w.iter() {
            if let Some(key) = k.strip_prefix("m.") {
                opt.m.insert(key.to_string(), data.clone());
            } else if let Some(key) = k.strip_prefix("v.") {
                opt.v.insert(key.to_string(), data.clone());
            } else {
                return Err(ckpt_err(path, format!("unexpected tensor {k}")));
            }
        }
        Ok(opt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(v: Vec<f32>) -> WeightMap {
        let mut w = WeightMap::new("t");
        w.insert(
            "p",
            RawTensor {
                shape: vec![v.len()],
                data: v,
            },
        );
        w
    }

    /// Closed form: with a constant gradient g, m̂ = g and v̂ = g² at every step, so each
    /// step moves by lr·g/(|g| + ε) after the decay factor.
    #[test]
    fn constant_gradient_closed_form() {
        let cfg = OptimConfig {
            weight_decay: 0.1,
            ..OptimConfig::default()
        };
        let mut p = one(vec![1.0, -2.0]);
        let g = one(vec![0.5, -4.0]);
        let mut opt = AdamW::new();
        let (lr, mut expect) = (0.01f64, [1.0f64, -2.0]);
        for _ in 0..5 {
            opt.update(&mut p, &g, lr, &cfg);
            for (e, gi) in expect.iter_mut().zip([0.5f64, -4.0]) {
                *e = *e * (1.0 - lr * 0.1) - lr * gi / (gi.abs() + 1e-8);
            }
        }
        let got = &p.get("p").unwrap().data;
        assert!(
            (f64::from(got[0]) - expect[0]).abs() < 1e-6,
            "{got:?} {expect:?}"
        );
        assert!((f64::from(got[1]) - expect[1]).abs() < 1e-6);
    }

    #[test]
    fn state_round_trips() {
        let cfg = OptimConfig::default();
        let mut p = one(vec![1.0, 2.0, 3.0]);
        let mut opt = AdamW::new();
        opt.update(&mut p, &one(vec![0.1, -0.2, 0.3]), 1e-3, &cfg);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("optim.safetensors");
        opt.save(&path, &p).unwrap();
        assert_eq!(AdamW::load(&path).unwrap(), opt);
        std::fs::write(&path, b"garbage").unwrap();
        assert!(
            AdamW::load(&path)
                .unwrap_err()
                .to_string()
                .contains("optim.safetensors")
        );
    }
}
