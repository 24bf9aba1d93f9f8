//! One replica of the trained module on one device, and the step it takes: upload its share of
//! the batch, forward, backward, (with several replicas) the gradients all-reduced over the
//! devices, the global norm and clipping, burn's AdamW.
//!
//! Data parallelism: the global batch of `B` samples is split into `n` contiguous shares of
//! `B / n`, one replica per device, each in its own thread. (Two replicas may share a device:
//! the test suite runs two on the CPU.) Replica `r`'s flow loss is its share's masked squared error divided by the mask
//! count of the whole batch, so the sum of the replicas' gradients (the all-reduce) is the
//! gradient of the one-device loss; every replica then applies the same update to the same
//! weights, and the replicas stay equal. The TMR alignment loss is contrastive over a batch:
//! each replica's sees its own share's negatives (as PyTorch's DDP does), weighted by its
//! share, so with TMR on, `n` devices train a slightly different objective than one.
//!
//! The all-reduce goes through the host: every replica downloads its gradients, each sums
//! the replicas' in rank order (so all get the same bits), and uploads the sum to its device.
//! burn 0.22.1's device collectives (`burn::tensor::distributed::all_reduce`) are not used:
//! on wgpu they panic ("Can't use `all_reduce` on `wgpu<wgsl>`, which has no transport
//! between its devices", cubecl-runtime 0.11.4), and the CUDA runtime that has them does not build
//! offline. The host reduce works on every backend and costs one gradient round trip a step.

use std::sync::{Barrier, Mutex};
use std::time::Instant;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use flowhoi_flow::dit::{DitConfig, DitInput};
use flowhoi_flow::weights::{RawTensor, raw};

use crate::config::TrainConfig;
use crate::data::TrainSet;
use crate::error::{Error, Result};
use crate::model::{TrainModel, grad_norm, scale_grads};
use crate::trainer::{HostBatch, StepTimes};

/// The module, its optimizer and its (autodiff) device.
pub(crate) struct Replica {
    pub(crate) model: TrainModel,
    pub(crate) optim: ModuleOptimizer,
    pub(crate) device: Device,
}

/// What the replicas of a data-parallel run share during a step.
pub(crate) struct Group {
    barrier: Barrier,
    losses: Mutex<Vec<f64>>,
    /// Each replica's gradients on the host, in module order (`None`: its download failed).
    grads: Mutex<Vec<Option<Vec<RawTensor>>>>,
}

impl Group {
    pub(crate) fn new(n: usize) -> Self {
        Group {
            barrier: Barrier::new(n),
            losses: Mutex::new(vec![0.0; n]),
            grads: Mutex::new(vec![None; n]),
        }
    }
}

/// What a step needs besides its replica and its share of the batch.
pub(crate) struct StepContext<'a> {
    pub(crate) cfg: &'a TrainConfig,
    pub(crate) dit_config: &'a DitConfig,
    pub(crate) set: &'a TrainSet,
    pub(crate) step: usize,
    /// The mask count of the whole batch.
    pub(crate) count: f32,
    /// Samples in the whole batch.
    pub(crate) batch: usize,
    /// With several replicas.
    pub(crate) group: Option<&'a Group>,
}

/// What a replica's step measured (its share's loss terms; the norm is the global one).
pub(crate) struct ReplicaOut {
    pub(crate) loss: f64,
    pub(crate) flow: f64,
    pub(crate) align: f64,
    pub(crate) temperature: f64,
    pub(crate) norm: f64,
    pub(crate) lr: f64,
    pub(crate) times: StepTimes,
}

/// Replaces every gradient of `model`'s parameters by the sum over the group's replicas (see
/// the module docs). Every replica calls it at the same point of a step.
///
/// # Errors
/// [`Error::Config`] if a replica's gradients could not be read (every replica returns it).
fn all_reduce_grads(
    model: &TrainModel,
    grads: &mut GradientsParams,
    group: &Group,
    rank: usize,
) -> Result<()> {
    struct Download<'a> {
        grads: &'a GradientsParams,
        out: Option<Vec<RawTensor>>,
    }
    impl ModuleVisitor for Download<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let (Some(g), Some(out)) = (self.grads.get::<D>(param.id), self.out.as_mut()) {
                match raw(&g) {
                    Ok(t) => out.push(t),
                    Err(_) => self.out = None,
                }
            }
        }
    }
    struct Upload<'a> {
        grads: &'a mut GradientsParams,
        sums: std::vec::IntoIter<RawTensor>,
    }
    impl ModuleVisitor for Upload<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id)
                && let Some(sum) = self.sums.next()
            {
                let device = g.device();
                let t = Tensor::<D>::from_data(TensorData::new(sum.data, sum.shape), &device);
                self.grads.register(param.id, t);
            }
        }
    }
    let mut d = Download {
        grads,
        out: Some(Vec::new()),
    };
    model.visit(&mut d);
    if let Ok(mut slots) = group.grads.lock() {
        slots[rank] = d.out;
    }
    group.barrier.wait();
    let sums = group.grads.lock().ok().and_then(|slots| {
        let mut it = slots.iter();
        let mut sum: Vec<RawTensor> = it.next()?.clone()?;
        for other in it {
            let other = other.as_ref()?;
            if other.len() != sum.len() {
                return None;
            }
            for (s, o) in sum.iter_mut().zip(other) {
                if s.data.len() != o.data.len() {
                    return None;
                }
                s.data.iter_mut().zip(&o.data).for_each(|(a, b)| *a += b);
            }
        }
        Some(sum)
    });
    group.barrier.wait();
    let Some(sums) = sums else {
        return Err(Error::Config {
            path: "<trainer>".into(),
            reason: "a replica's gradients could not be read for the all-reduce".into(),
        });
    };
    model.visit(&mut Upload {
        grads,
        sums: sums.into_iter(),
    });
    Ok(())
}

impl Replica {
    /// One step of this replica (`rank` of the group) on `share`, timed from `start`.
    pub(crate) fn step(
        &mut self,
        ctx: &StepContext<'_>,
        share: HostBatch,
        rank: usize,
        start: Instant,
    ) -> Result<ReplicaOut> {
        let (cfg, set, dev) = (ctx.cfg, ctx.set, &self.device);
        let b = share.t.len();
        let (t, f) = (set.frames, set.width);
        let (tokens, e) = set.text_shape;
        let HostBatch {
            t: times_t,
            x1,
            xt,
            mask,
            feats,
            tmask,
            pooled_feats,
            bps,
            ..
        } = share;
        let mut times = StepTimes::default();
        let mut lap = start;
        let mut split = |slot: &mut f64| {
            let now = Instant::now();
            *slot = (now - lap).as_secs_f64();
            lap = now;
        };
        split(&mut times.data);
        let model = &self.model.dit;
        let t3 = |v: Vec<f32>, s: [usize; 3]| Tensor::<3>::from_data(TensorData::new(v, s), dev);
        let x1_t = t3(x1, [b, t, f]);
        let text_t = t3(feats, [b, tokens, e]);
        let tmask_t = Tensor::<2>::from_data(TensorData::new(tmask, [b, tokens]), dev);
        let xt_t = t3(xt, [b, t, f]);
        let mask_t = t3(mask, [b, t, f]);
        let bps_t = ctx
            .dit_config
            .use_bps
            .then(|| Tensor::<2>::from_data(TensorData::new(bps, [b, set.bps_dim()]), dev));
        let pooled_t = self
            .model
            .tmr
            .is_some()
            .then(|| t3(pooled_feats, [b, tokens, e]));
        split(&mut times.upload);
        let encoded = model.encode_text(text_t, Some(tmask_t.clone()), false)?;
        let mut input = DitInput::new(xt_t, times_t).text(&encoded);
        if let Some(bps) = bps_t {
            input = input.bps(bps);
        }
        if ctx.dit_config.use_pose_cond {
            input = input.x_start(x1_t.clone());
        }
        let x_hat = model.forward(&input)?;
        let flow = ((x_hat.clone() - x1_t).powi_scalar(2) * mask_t).sum() / ctx.count;
        // This share's weight in a batch mean (1 on one device).
        let share_w = b as f32 / ctx.batch.max(1) as f32;
        let (loss, align, temperature) = match (&self.model.tmr, &cfg.tmr, pooled_t) {
            (Some(h), Some(tc), Some(pooled)) => {
                let motion = h.embed_motion(x_hat);
                let text = h.embed_text(pooled, tmask_t);
                let a = h.loss(motion, text);
                let temp = h.temperature();
                let weighted = if share_w == 1.0 {
                    a.clone()
                } else {
                    a.clone() * share_w
                };
                (
                    flow.clone() + weighted * tc.weight as f32,
                    Some(a),
                    Some(temp),
                )
            }
            _ => (flow.clone(), None, None),
        };
        // Read back before the barrier, checked after it (a failed read is a NaN there).
        let read = (|| -> Result<(f64, f64)> {
            let l = scalar(&loss)?;
            let t = match &temperature {
                Some(t) => scalar(t)?,
                None => 0.0,
            };
            Ok((l, t))
        })();
        let loss_r = read.as_ref().map(|&(l, _)| l);
        // Every replica learns whether any share's loss is not finite (or could not be read)
        // before a collective starts, so that all of them stop together: none waits in an
        // all-reduce for the others. (The errors before this point are shape checks, the same
        // for every share.)
        let global = match ctx.group {
            None => loss_r.unwrap_or(f64::NAN),
            Some(g) => {
                if let Ok(mut l) = g.losses.lock() {
                    l[rank] = loss_r.unwrap_or(f64::NAN);
                }
                g.barrier.wait();
                let total = g.losses.lock().map_or(f64::NAN, |l| l.iter().sum::<f64>());
                g.barrier.wait();
                total
            }
        };
        let (loss_v, temperature) = read?;
        if !global.is_finite() {
            return Err(Error::NonFinite {
                step: ctx.step,
                what: "loss".into(),
                value: global,
            });
        }
        let flow_v = scalar(&flow)?;
        let align_v = match &align {
            Some(a) => scalar(a)? * f64::from(share_w),
            None => 0.0,
        };
        split(&mut times.forward);
        let grads = loss.backward();
        split(&mut times.backward);
        let mut grads = GradientsParams::from_grads(grads, &self.model);
        if let Some(g) = ctx.group {
            all_reduce_grads(&self.model, &mut grads, g, rank)?;
        }
        let norm = grad_norm(&self.model, &grads)?;
        if !norm.is_finite() {
            return Err(Error::NonFinite {
                step: ctx.step,
                what: "gradient norm".into(),
                value: norm,
            });
        }
        if let Some(c) = cfg.optim.grad_clip
            && norm > c
        {
            scale_grads(&self.model, &mut grads, (c / norm) as f32);
        }
        split(&mut times.gradients);
        let lr = cfg.lr_at(ctx.step);
        self.model = self.optim.step(lr, self.model.clone(), grads);
        split(&mut times.optimizer);
        Ok(ReplicaOut {
            loss: loss_v,
            flow: flow_v,
            align: align_v,
            temperature,
            norm,
            lr,
            times,
        })
    }
}

pub(crate) fn scalar(t: &Tensor<1>) -> Result<f64> {
    let v = flowhoi_flow::weights::raw(&t.clone().inner())?;
    Ok(v.data.first().copied().map_or(f64::NAN, f64::from))
}
