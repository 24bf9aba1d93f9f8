//! The Euler sampler of the released code (spec §4.2–§4.4; paper Sec. III, IV-C), with
//! classifier-free guidance through the predictor, keyframe guidance and replacement
//! inpainting, and the paper's clamped transition state.
//!
//! Conventions that matter for parity (spec §13.1): the model sees `t_i = f32(i/N)`; `dt`,
//! `1 − i/N` and `1 − σ` are computed in `f64` and rounded to `f32` before they meet a tensor;
//! guidance is off when `f64(t_i) > τ_g` (so the last of 50 steps, `f32(0.98) > 0.98`, has
//! none); inpainting phases compare the `f64` value `(i+1)/N` with their thresholds.

use burn::tensor::{Device, Tensor, TensorData};

use crate::error::{Error, Result};
use crate::path::time_grid;

/// Floor of the velocity denominator.
const DENOMINATOR_FLOOR: f32 = 1e-6;

/// A model that predicts the clean sample `x̂₁` from `x_t` (`[batch, frames, F]`) and the flow
/// time of each sample.
pub trait XPredictor {
    /// `x̂₁ = f(x_t, t)`.
    ///
    /// # Errors
    /// Whatever the model reports (shape errors).
    fn predict_x1(&self, x_t: &Tensor<3>, t: &[f32]) -> Result<Tensor<3>>;
}

/// The guidance loss (spec §4.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GuidanceLoss {
    /// `Σ Mk (x_pose − G)²`.
    Mse,
    /// `Σ Mk |x_pose − G|`.
    L1,
}

/// Keyframe guidance: pull the un-normalised sample toward pose-space keyframes
/// (`CondKeyLocationsFlowMatching`).
#[derive(Debug, Clone)]
pub struct KeyframeGuidance {
    /// Pose-space target `G`, `[batch, frames, F]`.
    pub target: Tensor<3>,
    /// Which entries are targeted (1) or free (0), same shape.
    pub mask: Tensor<3>,
    /// Dataset mean `μ`, `[F]` (no projection is used by guidance).
    pub mean: Vec<f32>,
    /// Dataset std `σ'` (after scale/shift), `[F]`.
    pub std: Vec<f32>,
    /// `classifier_scale λ` (released default 10).
    pub scale: f32,
    /// MSE (released default) or L1.
    pub loss: GuidanceLoss,
    /// Frames `0..cut_frame` are guided.
    pub cut_frame: usize,
    /// `τ_g`: no guidance once `t > τ_g` (released default 0.98).
    pub stop_from: f64,
}

impl KeyframeGuidance {
    /// The raw gradient `λ ∂(−ℓ)/∂x` at `x` (closed form; zeros once `t > τ_g`), before the
    /// sampler's clamp and `(1 − t)` scaling.
    ///
    /// # Errors
    /// [`Error::TensorShape`] if the target, mask or statistics do not match `x`.
    pub fn gradient(&self, x: &Tensor<3>, t: f32) -> Result<Tensor<3>> {
        let [b, frames, f] = x.dims();
        if self.target.dims() != [b, frames, f]
            || self.mask.dims() != [b, frames, f]
            || self.mean.len() != f
            || self.std.len() != f
        {
            return Err(Error::TensorShape {
                what: "guidance target/mask/stats".into(),
                expected: vec![b, frames, f],
                got: self.target.dims().to_vec(),
            });
        }
        let device = x.device();
        if f64::from(t) > self.stop_from {
            return Ok(x.zeros_like());
        }
        let stat = |v: &[f32]| -> Tensor<3> {
            Tensor::from_data(TensorData::new(v.to_vec(), [1, 1, f]), &device)
        };
        let (mu, sd) = (stat(&self.mean), stat(&self.std));
        let diff = x.clone() * sd.clone() + mu - self.target.clone();
        let mut frame_keep = vec![0.0f32; frames];
        for v in frame_keep.iter_mut().take(self.cut_frame.min(frames)) {
            *v = 1.0;
        }
        let keep: Tensor<3> =
            Tensor::from_data(TensorData::new(frame_keep, [1, frames, 1]), &device);
        let m = self.mask.clone() * keep;
        let g = match self.loss {
            GuidanceLoss::Mse => diff.mul_scalar(-2.0 * self.scale) * sd * m,
            GuidanceLoss::L1 => diff.sign().mul_scalar(-self.scale) * sd * m,
        };
        Ok(g)
    }
}

/// A guidance term on the model's clean-sample prediction `x̂₁`, applied where the step reads
/// the prediction: `x̂₁ ← x̂₁ + clamp(δ, −1, 1)` before the velocity `(x̂₁ − (1 − σ) x) / (1 −
/// (1 − σ) t)` is formed, so a correction of the predicted motion carries into the sample
/// whatever the step (the keyframe guidance's additive velocity term, scaled by `1 − i/N`,
/// fades away at the late steps where a clean-sample objective means something). What it
/// pulls toward is the caller's (the facade's contact objective, through the normalisation's
/// stored inverse).
pub trait SampleGuidance: std::fmt::Debug + Sync {
    /// The correction `δ = −λ ∂E/∂x̂₁` in the model's (normalised) space, the shape of `x1`,
    /// at flow time `t`; `None` where the term is off (outside its time window).
    ///
    /// # Errors
    /// Whatever the term reports (a shape mismatch, an objective that cannot be evaluated).
    fn gradient(&self, x1: &Tensor<3>, t: f32) -> Result<Option<Tensor<3>>>;
}

/// One inpainting phase: after each step whose `t_n = (i+1)/N` lies in the phase,
/// `x ← x ⊙ ¬M + y ⊙ M` with `y = x_t(target, ε, t_n)` (the released code, `noise` given) or
/// `y = target` (the paper's Eq. 11, `noise = None`).
#[derive(Debug, Clone)]
pub struct InpaintPhase {
    /// The (already normalised) target, `[batch, frames, F]`.
    pub target: Tensor<3>,
    /// 1 where the target replaces the sample, 0 elsewhere.
    pub mask: Tensor<3>,
    /// The fixed noise `ε` of this phase, drawn once before the loop; `None` replaces with the
    /// clean target.
    pub noise: Option<Tensor<3>>,
}

/// Replacement inpainting (spec §4.3): phase 1 for `t_n ≤ τ₁`, the optional phase 2 for
/// `τ₁ < t_n ≤ τ₂`.
#[derive(Debug, Clone)]
pub struct Inpainting {
    /// Phase 1 and its threshold `τ₁` (`impute_until`).
    pub first: (InpaintPhase, f64),
    /// Phase 2 and its threshold `τ₂` (`impute_until_second_stage`).
    pub second: Option<(InpaintPhase, f64)>,
}

impl Inpainting {
    fn phase_at(&self, t_next: f64) -> Option<&InpaintPhase> {
        let (p1, tau1) = &self.first;
        if let Some((p2, tau2)) = &self.second
            && *tau1 < t_next
            && t_next <= *tau2
        {
            return Some(p2);
        }
        (t_next <= *tau1).then_some(p1)
    }
}

/// The paper's hard constraint (Sec. IV-C, Eq. 12): frame `frame` is set to `state`
/// (`[batch, 1, F]`, normalised) after every step.
#[derive(Debug, Clone)]
pub struct FrameClamp {
    /// The clamped frame (the transition frame `t_g`).
    pub frame: usize,
    /// Its value.
    pub state: Tensor<3>,
}

/// Everything that steers a sampling run besides the model.
///
/// # Example
/// ```
/// let c = flowhoi_flow::sampler::Constraints::default();
/// assert!(c.guidance.is_none() && c.inpainting.is_none() && c.clamp.is_none());
/// ```
#[derive(Debug, Clone, Copy, Default)]
pub struct Constraints<'a> {
    /// Keyframe guidance (spec §4.4).
    pub guidance: Option<&'a KeyframeGuidance>,
    /// Replacement inpainting (spec §4.3, paper Eq. 11).
    pub inpainting: Option<&'a Inpainting>,
    /// Hard frame clamp (paper Eq. 12).
    pub clamp: Option<&'a FrameClamp>,
    /// A guidance term on `x̂₁` ([`SampleGuidance`]).
    pub sample: Option<&'a dyn SampleGuidance>,
}

/// What one Euler step saw and produced (for parity checks and debugging).
#[derive(Debug, Clone)]
pub struct StepRecord {
    /// The time the model saw.
    pub t: f32,
    /// `x` before the step.
    pub x_in: Tensor<3>,
    /// The model's `x̂₁`.
    pub x1_pred: Tensor<3>,
    /// The raw guidance gradient (zeros without guidance).
    pub guidance_grad: Option<Tensor<3>>,
    /// `x` after the update and inpainting.
    pub x_out: Tensor<3>,
}

/// The Euler sampler on the grid `t_i = i/N`.
///
/// # Example
/// ```
/// use burn::tensor::{Device, Tensor};
/// use flowhoi_flow::sampler::{EulerSampler, XPredictor};
/// struct Toward(f32);
/// impl XPredictor for Toward {
///     fn predict_x1(&self, x: &Tensor<3>, _t: &[f32]) -> flowhoi_flow::Result<Tensor<3>> {
///         Ok(x.zeros_like().add_scalar(self.0))
///     }
/// }
/// let device = Device::default();
/// let x0: Tensor<3> = Tensor::zeros([1, 4, 2], &device);
/// let out = EulerSampler::new(50, 0.0)?.sample(&Toward(3.0), x0, &Default::default())?;
/// // A constant x1-prediction is reached exactly at t = 1.
/// let v = out.to_data().try_to_vec::<f32>().unwrap();
/// assert!(v.iter().all(|x| (x - 3.0).abs() < 1e-4));
/// # Ok::<(), flowhoi_flow::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct EulerSampler {
    steps: usize,
    sigma_min: f64,
}

impl EulerSampler {
    /// `steps` Euler steps with the path's `σ_min`.
    ///
    /// # Errors
    /// [`Error::OutOfDomain`] for zero steps or `σ_min ∉ [0, 1)`.
    pub fn new(steps: usize, sigma_min: f64) -> Result<Self> {
        if steps == 0 {
            return Err(Error::OutOfDomain {
                what: "steps",
                value: 0.0,
                domain: "at least 1",
            });
        }
        if !(0.0..1.0).contains(&sigma_min) {
            return Err(Error::OutOfDomain {
                what: "sigma_min",
                value: sigma_min,
                domain: "[0, 1)",
            });
        }
        Ok(EulerSampler { steps, sigma_min })
    }

    /// Integrates from `x0` (`[batch, frames, F]`, the noise at `t = 0`) to `t = 1`.
    ///
    /// # Errors
    /// Whatever the predictor or the guidance report.
    pub fn sample(
        &self,
        model: &dyn XPredictor,
        x0: Tensor<3>,
        constraints: &Constraints<'_>,
    ) -> Result<Tensor<3>> {
        self.sample_recorded(model, x0, constraints, |_| {})
    }

    /// [`EulerSampler::sample`], calling `record` after every step.
    ///
    /// # Errors
    /// As [`EulerSampler::sample`].
    pub fn sample_recorded(
        &self,
        model: &dyn XPredictor,
        x0: Tensor<3>,
        constraints: &Constraints<'_>,
        mut record: impl FnMut(StepRecord),
    ) -> Result<Tensor<3>> {
        let Constraints {
            guidance,
            inpainting,
            clamp,
            sample,
        } = *constraints;
        let n = self.steps;
        let b = x0.dims()[0];
        let one_minus_sigma = (1.0 - self.sigma_min) as f32;
        let dt = (1.0 / n as f64) as f32;
        let mut x = x0;
        for (i, &t) in time_grid(n)?.iter().enumerate() {
            let mut x1 = model.predict_x1(&x, &vec![t; b])?;
            if let Some(g) = sample
                && let Some(step) = g.gradient(&x1, t)?
            {
                if step.dims() != x1.dims() {
                    return Err(Error::TensorShape {
                        what: "sample guidance step".into(),
                        expected: x1.dims().to_vec(),
                        got: step.dims().to_vec(),
                    });
                }
                x1 = x1 + step.clamp(-1.0, 1.0);
            }
            let denom = (1.0 - one_minus_sigma * t).max(DENOMINATOR_FLOOR);
            let mut v = (x1.clone() - x.clone().mul_scalar(one_minus_sigma)).div_scalar(denom);
            let mut grad = None;
            if let Some(g) = guidance {
                let raw = g.gradient(&x, t)?;
                let scale = (1.0 - i as f64 / n as f64) as f32;
                v = v + raw.clone().clamp(-1.0, 1.0).mul_scalar(scale);
                grad = Some(raw);
            }
            let x_in = x.clone();
            x = x + v.mul_scalar(dt);
            if let Some(inp) = inpainting {
                let t_next = (i + 1) as f64 / n as f64;
                if let Some(phase) = inp.phase_at(t_next) {
                    let tn = t_next as f32;
                    let y = match &phase.noise {
                        Some(noise) => {
                            phase.target.clone().mul_scalar(tn)
                                + noise.clone().mul_scalar(1.0 - one_minus_sigma * tn)
                        }
                        None => phase.target.clone(),
                    };
                    let keep = phase.mask.clone().neg().add_scalar(1.0);
                    x = x * keep + y * phase.mask.clone();
                }
            }
            if let Some(c) = clamp {
                x = clamp_frame(x, c.frame, &c.state)?;
            }
            record(StepRecord {
                t,
                x_in,
                x1_pred: x1,
                guidance_grad: grad,
                x_out: x.clone(),
            });
        }
        Ok(x)
    }
}

/// Replaces frame `frame` of `x` by `state` for every sample: the paper's hard clamp of the
/// transition state `x^g_{t_g}` at every ODE step (Sec. IV-C, Eq. 12).
///
/// # Errors
/// [`Error::TensorShape`] if `state` is not `[batch, 1, F]` or `frame` is out of range.
pub fn clamp_frame(x: Tensor<3>, frame: usize, state: &Tensor<3>) -> Result<Tensor<3>> {
    let [b, t, f] = x.dims();
    if state.dims() != [b, 1, f] || frame >= t {
        return Err(Error::TensorShape {
            what: "clamped state".into(),
            expected: vec![b, 1, f],
            got: state.dims().to_vec(),
        });
    }
    let device: Device = x.device();
    let mut sel = vec![0.0f32; t];
    sel[frame] = 1.0;
    let m: Tensor<3> = Tensor::from_data(TensorData::new(sel, [1, t, 1]), &device);
    let keep = m.clone().neg().add_scalar(1.0);
    Ok(x * keep + state.clone().expand([b, t, f]) * m)
}
