//! Sampler presets and the flags that change them: what `flowhoi generate --mode … --steps …`
//! runs.
//!
//! A preset is a whole [`GenerationConfig`]; a flag that is given replaces its one field, a
//! flag that is not given leaves the preset's value. So `--mode released` alone runs exactly
//! [`GenerationConfig::released`], `--mode paper` exactly [`GenerationConfig::paper`].
//! Without `--mode`, the models choose: released checkpoints run the released preset (as the
//! released code does), models trained by `flowhoi train` (the embedded demo included) the
//! [`SamplerMode::Trained`] preset.

use flowhoi_flow::pipeline::GenerationConfig;

use crate::generate::{GenerateError, trained_config};

/// CFG scales above this draw a warning: the paper samples with 2.5, and far larger scales
/// extrapolate the guided velocity out of the training distribution (`--cfg 1e9` put hands
/// 7e7 m away).
pub const CFG_WARN: f32 = 10.0;

/// A whole sampler configuration by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SamplerMode {
    /// [`GenerationConfig::paper`]: inpainting with the transition clamped, CFG 2.5.
    Paper,
    /// [`GenerationConfig::released`]: keyframe guidance, the released demo's settings.
    Released,
    /// [`trained_config`]: the paper's sampler with the grasp prefix inpainted to the end,
    /// for models trained by `flowhoi train`.
    Trained,
}

impl SamplerMode {
    /// `paper`, `released` or `trained`.
    ///
    /// # Errors
    /// [`GenerateError::Input`] naming `--mode` for another name.
    ///
    /// # Example
    /// ```
    /// use flowhoi::preset::SamplerMode;
    /// assert_eq!(SamplerMode::parse("released")?, SamplerMode::Released);
    /// assert!(SamplerMode::parse("fast").is_err());
    /// # Ok::<(), flowhoi::generate::GenerateError>(())
    /// ```
    pub fn parse(name: &str) -> Result<Self, GenerateError> {
        Ok(match name {
            "paper" => SamplerMode::Paper,
            "released" => SamplerMode::Released,
            "trained" => SamplerMode::Trained,
            other => {
                return Err(GenerateError::Input {
                    what: "`mode`".into(),
                    reason: format!("{other:?}: use paper, released or trained"),
                });
            }
        })
    }

    /// The preset's configuration.
    pub fn config(self) -> GenerationConfig {
        match self {
            SamplerMode::Paper => GenerationConfig::paper(),
            SamplerMode::Released => GenerationConfig::released(),
            SamplerMode::Trained => trained_config(),
        }
    }
}

/// A preset and the flags given over it; `None` leaves the preset's value.
///
/// # Example
/// ```
/// use flowhoi::flow::pipeline::GenerationConfig;
/// use flowhoi::preset::{SamplerMode, SamplerSettings};
/// let released = SamplerSettings { mode: Some(SamplerMode::Released), ..Default::default() };
/// assert_eq!(released.resolve(SamplerMode::Trained)?, GenerationConfig::released());
/// let fewer = SamplerSettings { steps: Some(10), ..released };
/// assert_eq!(fewer.resolve(SamplerMode::Trained)?.steps, 10);
/// # Ok::<(), flowhoi::generate::GenerateError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SamplerSettings {
    /// The preset (`None`: the models' own, see [`SamplerSettings::resolve`]).
    pub mode: Option<SamplerMode>,
    /// Euler steps per stage.
    pub steps: Option<usize>,
    /// The CFG scale of both stages.
    pub cfg: Option<f32>,
    /// Stage 2's inpainting threshold, a flow time in `[0, 1]`.
    pub impute_until: Option<f64>,
}

impl SamplerSettings {
    /// The configuration: `mode` (or `model_default` when none is given) with the given
    /// flags applied.
    ///
    /// # Errors
    /// [`GenerateError::Input`] naming the flag for 0 steps, a CFG scale that is not finite
    /// or is negative, or an inpainting threshold outside `[0, 1]`.
    pub fn resolve(&self, model_default: SamplerMode) -> Result<GenerationConfig, GenerateError> {
        let bad = |what: &str, reason: String| GenerateError::Input {
            what: what.into(),
            reason,
        };
        let mut config = self.mode.unwrap_or(model_default).config();
        if let Some(steps) = self.steps {
            if steps == 0 {
                return Err(bad("`steps`", "must be at least 1".into()));
            }
            config.steps = steps;
        }
        if let Some(cfg) = self.cfg {
            if !cfg.is_finite() || cfg < 0.0 {
                return Err(bad("`cfg`", format!("{cfg}: use a finite scale ≥ 0")));
            }
            (config.grasp_cfg, config.interaction_cfg) = (cfg, cfg);
        }
        if let Some(t) = self.impute_until {
            if !(0.0..=1.0).contains(&t) {
                return Err(bad(
                    "`impute_until`",
                    format!("{t}: use a flow time in [0, 1]"),
                ));
            }
            config.impute_until_interaction = t;
        }
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_preset_alone_is_the_preset_and_flags_change_one_field_each() {
        for mode in [
            SamplerMode::Paper,
            SamplerMode::Released,
            SamplerMode::Trained,
        ] {
            let s = SamplerSettings {
                mode: Some(mode),
                ..Default::default()
            };
            assert_eq!(s.resolve(SamplerMode::Trained).unwrap(), mode.config());
        }
        assert_eq!(
            SamplerSettings::default()
                .resolve(SamplerMode::Released)
                .unwrap(),
            GenerationConfig::released()
        );
        let s = SamplerSettings {
            mode: Some(SamplerMode::Released),
            cfg: Some(3.0),
            ..Default::default()
        };
        let c = s.resolve(SamplerMode::Trained).unwrap();
        assert_eq!(
            c,
            GenerationConfig {
                grasp_cfg: 3.0,
                interaction_cfg: 3.0,
                ..GenerationConfig::released()
            }
        );
        for bad in [
            SamplerSettings {
                steps: Some(0),
                ..Default::default()
            },
            SamplerSettings {
                cfg: Some(f32::NAN),
                ..Default::default()
            },
            SamplerSettings {
                impute_until: Some(1.5),
                ..Default::default()
            },
        ] {
            assert!(bad.resolve(SamplerMode::Paper).is_err());
        }
    }
}
