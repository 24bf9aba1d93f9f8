//! The module a run trains, kept on the training device for the whole run: the HOIDiT and,
//! with TMR alignment, the alignment heads.
//!
//! Every parameter gets a [`ParamId`] derived from its module path (FNV-1a of, e.g.,
//! `dit.blocks.3.ada_ln_modulation.weight`), not burn's random one, so the optimizer record
//! that burn keys by parameter id stays valid for the same model built again in another
//! process: a resumed run rebuilds the module from `model.safetensors` and picks up
//! `optim.bpk` as it was written.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use flowhoi_flow::dit::{DitConfig, HoiDit};
use flowhoi_flow::weights::WeightMap;

use crate::config::TrainConfig;
use crate::error::{Error, Result};
use crate::tmr::Tmr;

/// The trained module: the HOIDiT and the optional alignment heads.
#[derive(Module, Debug)]
pub struct TrainModel {
    /// The model (released state-dict keys).
    pub dit: HoiDit,
    /// The TMR alignment heads, when the run uses them.
    pub tmr: Option<Tmr>,
}

/// FNV-1a, 64 bits.
pub(crate) fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Sets every parameter's id to the hash of its path; records the paths.
struct StableIds {
    path: Vec<String>,
    params: Vec<(u64, String)>,
}

impl ModuleMapper for StableIds {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let path = self.path.join(".");
        let id = fnv1a(&path);
        self.params.push((id, path));
        let (_, value, mapper) = param.consume();
        Param::from_mapped_value(ParamId::from(id), value, mapper)
    }
}

/// Visits the parameters in module order with their paths.
struct Paths<F> {
    path: Vec<String>,
    f: F,
}

impl<F: FnMut(&str, ParamId, usize)> ModuleVisitor for Paths<F> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        (self.f)(&self.path.join("."), param.id, D);
    }
}

impl TrainModel {
    /// Builds the module on `device` from weights in the checkpoint layout (the released keys
    /// and the alignment heads'), with stable parameter ids.
    ///
    /// # Errors
    /// [`Error::Flow`] for weights that do not fit the configuration; [`Error::Config`] if two
    /// parameter paths hash to the same id (never for the models of this crate).
    pub fn from_weights(
        config: &TrainConfig,
        dit_config: &DitConfig,
        geometry: Geometry,
        mut w: WeightMap,
        device: &Device,
    ) -> Result<Self> {
        let tmr = config.tmr.as_ref().map(|tc| {
            Tmr::load(
                &mut w,
                tc,
                tc.width.unwrap_or(config.model.latent_dim),
                geometry.width,
                geometry.frames,
                geometry.text_dim,
                device,
            )
        });
        let dit = HoiDit::from_weights(dit_config, w, device)?.with_prediction(config.prediction());
        let mut ids = StableIds {
            path: Vec::new(),
            params: Vec::new(),
        };
        let model = TrainModel { dit, tmr }.map(&mut ids);
        let mut seen = std::collections::BTreeMap::new();
        for (id, path) in ids.params {
            if let Some(other) = seen.insert(id, path.clone()) {
                return Err(Error::Config {
                    path: "<model>".into(),
                    reason: format!("parameters {other} and {path} hash to the same id {id}"),
                });
            }
        }
        Ok(model)
    }

    /// The weights in the checkpoint layout (downloaded from the device).
    ///
    /// # Errors
    /// Download errors.
    pub fn to_weights(&self) -> Result<WeightMap> {
        let mut w = self.dit.to_weights("training")?;
        if let Some(t) = &self.tmr {
            let mut tw = WeightMap::new("tmr");
            t.save(&mut tw)?;
            for (k, t) in tw.iter() {
                w.insert(k, t.clone());
            }
        }
        Ok(w)
    }

    /// `(path, id)` of every parameter, in module order.
    pub fn parameters(&self) -> Vec<(String, ParamId)> {
        let mut out = Vec::new();
        self.visit(&mut Paths {
            path: Vec::new(),
            f: |p: &str, id, _| out.push((p.to_string(), id)),
        });
        out
    }
}

/// The shapes of the data a model is built for.
#[derive(Debug, Clone, Copy)]
pub struct Geometry {
    /// Frame width (117 or 99).
    pub width: usize,
    /// Frames per window.
    pub frames: usize,
    /// Text feature width.
    pub text_dim: usize,
}

/// The global L2 norm (`torch.nn.utils.clip_grad_norm_`'s) of the gradients of `model`'s parameters: one squared sum per tensor
/// on the device, gathered into one tensor, downloaded once and summed in `f64`.
///
/// # Errors
/// Download errors.
pub(crate) fn grad_norm<M: Module>(model: &M, grads: &GradientsParams) -> Result<f64> {
    struct Sums<'a> {
        grads: &'a GradientsParams,
        sums: Vec<Tensor<1>>,
    }
    impl ModuleVisitor for Sums<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                self.sums.push(g.square().sum());
            }
        }
    }
    let mut v = Sums {
        grads,
        sums: Vec::new(),
    };
    model.visit(&mut v);
    if v.sums.is_empty() {
        return Ok(0.0);
    }
    let all = Tensor::cat(v.sums, 0);
    let host = flowhoi_flow::weights::raw(&all)?;
    Ok(host.data.iter().map(|&s| f64::from(s)).sum::<f64>().sqrt())
}

/// Multiplies every gradient of `model`'s parameters by `s` (on the device).
pub(crate) fn scale_grads<M: Module>(model: &M, grads: &mut GradientsParams, s: f32) {
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        s: f32,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id) {
                self.grads.register(param.id, g.mul_scalar(self.s));
            }
        }
    }
    model.visit(&mut Scale { grads, s });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference values of FNV-1a 64 (Fowler/Noll/Vo test vectors).
    #[test]
    fn fnv1a_matches_the_published_vectors() {
        assert_eq!(fnv1a(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a("a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a("foobar"), 0x8594_4171_f739_67e8);
    }
}
