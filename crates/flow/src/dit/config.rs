//! `DitConfig`: the HOIDiT's construction parameters (spec §2.1), with the paper's presets.

use flowhoi_hoi_repr::FrameLayout;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Which frames of `x_start` the pose condition keeps (spec §2.3 step 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseCondType {
    /// Frame 0 and the grasp (transition) frame.
    #[default]
    Full,
    /// Frame 0 only.
    Grasp,
}

/// HOIDiT hyper-parameters.
///
/// # Example
/// ```
/// use flowhoi_flow::dit::DitConfig;
/// let c = DitConfig::flowhoi_interaction();
/// assert_eq!((c.n_feats, c.latent_dim, c.ff_size, c.layers), (117, 512, 1024, 8));
/// assert_eq!(c.input_width(), 117 + 117 + 256);
/// c.validate()?;
/// # Ok::<(), flowhoi_flow::Error>(())
/// ```
///
/// It serialises with serde under the field names below (`pose_cond_type` defaults to
/// `"full"` when absent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DitConfig {
    /// Frame width `F` (117 interaction, 108 grasp).
    pub n_feats: usize,
    /// Model width `D` (`latent_dim`).
    pub latent_dim: usize,
    /// Feed-forward width (`ff_size`).
    pub ff_size: usize,
    /// Number of DiT blocks (`layers`).
    pub layers: usize,
    /// Attention heads (`heads`); not recoverable from weights.
    pub heads: usize,
    /// Text feature width `E_txt` (1024 for flan-t5-large).
    pub text_dim: usize,
    /// Whether the pose-condition branch exists (`use_pose_cond`).
    pub use_pose_cond: bool,
    /// Which frames it keeps (`pose_cond_type`).
    #[serde(default)]
    pub pose_cond_type: PoseCondType,
    /// The grasp (transition) frame (`grasp_frame`, 49).
    pub grasp_frame: usize,
    /// Whether the BPS branch exists (`use_bps`).
    pub use_bps: bool,
    /// BPS input width (`bps_dim`, 3072).
    pub bps_dim: usize,
    /// BPS embedding width (`bps_hidden_dim`, 256).
    pub bps_hidden: usize,
    /// Hidden width of the BPS encoder, between `bps_encoder.0` and `bps_encoder.2`.
    ///
    /// The released code hard-codes [`BPS_ENCODER_HIDDEN`] (512), and so do
    /// [`DitConfig::from_args_json`] and serde when the field is absent. It is a flowhoi
    /// option for small models: at 512 the first BPS layer alone (`512 × 3072`) is half of
    /// the embedded demo models' weights.
    #[serde(default = "default_bps_encoder_hidden")]
    pub bps_encoder_hidden: usize,
}

/// Hidden width of the BPS encoder, hard-coded upstream.
pub const BPS_ENCODER_HIDDEN: usize = 512;

fn default_bps_encoder_hidden() -> usize {
    BPS_ENCODER_HIDDEN
}

impl DitConfig {
    /// The paper's interaction model (Sec. V-B: d = 512, ff = 1024, 8 layers; 8 heads, the
    /// parser default), with pose condition and BPS.
    pub fn flowhoi_interaction() -> Self {
        DitConfig {
            n_feats: FrameLayout::GRAB_117.dim(),
            latent_dim: 512,
            ff_size: 1024,
            layers: 8,
            heads: 8,
            text_dim: 1024,
            use_pose_cond: true,
            pose_cond_type: PoseCondType::Full,
            grasp_frame: 49,
            use_bps: true,
            bps_dim: 3072,
            bps_hidden: 256,
            bps_encoder_hidden: BPS_ENCODER_HIDDEN,
        }
    }

    /// The paper's grasp model (d = 256, ff = 512, 8 layers), 108-D, with BPS and no pose
    /// condition (spec §5.4).
    pub fn flowhoi_grasp() -> Self {
        DitConfig {
            n_feats: FrameLayout::GRASP_108.dim(),
            latent_dim: 256,
            ff_size: 512,
            use_pose_cond: false,
            ..DitConfig::flowhoi_interaction()
        }
    }

    /// Width of the input embedding: `F (+F) (+H_bps)`.
    pub fn input_width(&self) -> usize {
        self.n_feats
            + if self.use_pose_cond { self.n_feats } else { 0 }
            + if self.use_bps { self.bps_hidden } else { 0 }
    }

    /// Checks that the configuration can be built.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a zero size, an odd width (the positional table needs an
    /// even `D`, spec §13.6) or heads that do not divide the width.
    pub fn validate(&self) -> Result<()> {
        let bad = |reason: String| Err(Error::InvalidConfig { reason });
        if self.n_feats == 0
            || self.latent_dim == 0
            || self.ff_size == 0
            || self.layers == 0
            || self.heads == 0
        {
            return bad(format!("sizes must be positive: {self:?}"));
        }
        if !self.latent_dim.is_multiple_of(2) {
            return bad(format!("latent_dim {} must be even", self.latent_dim));
        }
        if !self.latent_dim.is_multiple_of(self.heads) {
            return bad(format!(
                "heads {} must divide latent_dim {}",
                self.heads, self.latent_dim
            ));
        }
        if self.use_bps
            && (self.bps_dim == 0 || self.bps_hidden == 0 || self.bps_encoder_hidden == 0)
        {
            return bad("BPS widths must be positive".into());
        }
        Ok(())
    }
}
