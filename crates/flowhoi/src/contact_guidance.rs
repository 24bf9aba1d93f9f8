//! Contact guidance during sampling: `flowhoi-contact`'s objective as a guidance term on stage
//! 2's predicted clean sample `x̂₁`, beside the released keyframe guidance
//! ([`flowhoi_flow::sampler::SampleGuidance`]).
//!
//! At every Euler step with `from ≤ t ≤ until`, each sample's `x̂₁` is un-normalised (the
//! normaliser's stored inverse), put in world coordinates (the canonical wrists plus the
//! anchor), and the objective is built from it (its plan: who holds, which fingers, which
//! frames) and differentiated; the gradient goes back through the inverse
//! ([`Normalizer::inverse_vjp`]) and the step `x̂₁ ← x̂₁ − λ ∂E/∂z` (clamped to `[−1, 1]`) is
//! taken before the Euler velocity is formed from `x̂₁`. The data term is zero there (the
//! reference is `x̂₁` itself), so guidance pulls toward contact, carry, the transition and
//! smoothness only. A sample whose `x̂₁` cannot be decoded at a step (a degenerate 6D rotation
//! early in the integration) is not guided at that step.

use burn::tensor::{Tensor, TensorData};
use flowhoi_contact::{ContactConfig, ContactObjective};
use flowhoi_flow::sampler::SampleGuidance;
use flowhoi_hoi_repr::canonical::uncanonicalize;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::normalize::{Normalizer, ProjectionUse};
use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
use flowhoi_mano::HandModels;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Settings of the contact guidance.
///
/// # Example
/// ```
/// let g = flowhoi::contact_guidance::ContactGuidanceConfig::default();
/// assert!(g.from < g.until);
/// g.validate()?;
/// # Ok::<(), String>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactGuidanceConfig {
    /// The objective (its `data` weights do not act: the reference is `x̂₁` itself).
    pub objective: ContactConfig,
    /// `λ`.
    pub scale: f64,
    /// Guidance starts once the flow time `t ≥ from` (earlier `x̂₁` are too far from a motion
    /// for their contacts to mean anything).
    pub from: f64,
    /// The cut-off `τ`: no guidance once `t > until` (the keyframe guidance's 0.98).
    pub until: f64,
}

impl Default for ContactGuidanceConfig {
    fn default() -> Self {
        ContactGuidanceConfig {
            objective: ContactConfig::default(),
            scale: 10.0,
            from: 0.7,
            until: 0.98,
        }
    }
}

impl ContactGuidanceConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// What is wrong, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        self.objective.validate().map_err(|e| e.to_string())?;
        if !(self.scale.is_finite() && self.scale >= 0.0) {
            return Err(format!(
                "contact guidance: `scale` = {}: must be finite and at least 0",
                self.scale
            ));
        }
        if !(self.from.is_finite()
            && self.until.is_finite()
            && (0.0..=1.0).contains(&self.from)
            && self.from <= self.until)
        {
            return Err(format!(
                "contact guidance: `from` = {}, `until` = {}: need 0 ≤ from ≤ until",
                self.from, self.until
            ));
        }
        Ok(())
    }
}

fn repr(e: flowhoi_hoi_repr::Error) -> flowhoi_flow::Error {
    flowhoi_flow::Error::InvalidConfig {
        reason: format!("contact guidance: {e}"),
    }
}

/// The guidance term of one request.
#[derive(Debug)]
pub(crate) struct ContactGuidance<'a> {
    pub(crate) config: &'a ContactGuidanceConfig,
    pub(crate) normalizer: &'a Normalizer,
    pub(crate) anchor: Vector3<f32>,
    pub(crate) hands: &'a HandModels,
    pub(crate) mesh: &'a ObjectMesh,
}

impl ContactGuidance<'_> {
    /// `∂E/∂z` of one sample's normalised frames (zeros where the objective cannot be built).
    fn sample_gradient(&self, z: &[f32], frames: usize) -> flowhoi_flow::Result<Vec<f64>> {
        let zero = || vec![0.0; z.len()];
        let x = self
            .normalizer
            .inverse(z, ProjectionUse::Default)
            .map_err(repr)?;
        let Ok(seq) = HoiSequence::new(&FrameLayout::GRAB_117, x) else {
            return Ok(zero());
        };
        if seq.frames() != frames {
            return Ok(zero());
        }
        let world = uncanonicalize(&seq, &self.anchor);
        let Ok(obj) = ContactObjective::new(&world, self.hands, self.mesh, &self.config.objective)
        else {
            return Ok(zero());
        };
        if obj.plan().hands.is_empty() {
            return Ok(zero());
        }
        let Ok(e) = obj.evaluate(&world) else {
            return Ok(zero());
        };
        self.normalizer
            .inverse_vjp(&e.gradient, ProjectionUse::Default)
            .map_err(repr)
    }
}

impl SampleGuidance for ContactGuidance<'_> {
    fn gradient(&self, x1: &Tensor<3>, t: f32) -> flowhoi_flow::Result<Option<Tensor<3>>> {
        let tt = f64::from(t);
        if tt < self.config.from || tt > self.config.until || self.config.scale == 0.0 {
            return Ok(None);
        }
        let [b, frames, f] = x1.dims();
        if f != FrameLayout::GRAB_117.dim() {
            return Err(flowhoi_flow::Error::TensorShape {
                what: "contact guidance sample".into(),
                expected: vec![b, frames, FrameLayout::GRAB_117.dim()],
                got: vec![b, frames, f],
            });
        }
        let values: Vec<f32> = x1.clone().into_data().try_into_vec::<f32>().map_err(|e| {
            flowhoi_flow::Error::InvalidConfig {
                reason: format!("contact guidance: x̂₁ could not be read back: {e:?}"),
            }
        })?;
        let per = frames * f;
        let mut out = Vec::with_capacity(values.len());
        for k in 0..b {
            let g = self.sample_gradient(&values[k * per..(k + 1) * per], frames)?;
            out.extend(g.iter().map(|&v| (-self.config.scale * v) as f32));
        }
        if out.iter().any(|v| !v.is_finite()) {
            return Ok(None);
        }
        Ok(Some(Tensor::from_data(
            TensorData::new(out, [b, frames, f]),
            &x1.device(),
        )))
    }
}
