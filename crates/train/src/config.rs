//! Training configuration, read from TOML (every field but `stage`, `data.dir` and `steps` has
//! the paper's default, supplementary Sec. A).

use std::path::{Path, PathBuf};

use flowhoi_flow::dit::{DitConfig, PoseCondType, Prediction};
use flowhoi_flow::path::TimeSampling;
use serde::{Deserialize, Serialize};

pub use flowhoi_flow::card::{PredictionKind, Stage, TextConfig};

use crate::error::{Error, Result};

/// Where the data comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// A dataset directory (`flowhoi-data`'s `manifest.json` layout).
    pub dir: PathBuf,
    /// The split (`random`).
    #[serde(default = "default_split")]
    pub split: String,
}

fn default_split() -> String {
    "random".into()
}

/// The HOIDiT's size (the frame width and BPS width come from the stage and the data).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Width `d` (paper: 256 grasp, 512 interaction).
    pub latent_dim: usize,
    /// Feed-forward width (paper: 512, 1024).
    pub ff_size: usize,
    /// Blocks (8).
    #[serde(default = "default_layers")]
    pub layers: usize,
    /// Heads (8).
    #[serde(default = "default_heads")]
    pub heads: usize,
    /// The object BPS branch (on).
    #[serde(default = "yes")]
    pub use_bps: bool,
    /// BPS embedding width (256).
    #[serde(default = "default_bps_hidden")]
    pub bps_hidden: usize,
    /// Hidden width of the BPS encoder (512, hard-coded in the released code; the demo models
    /// use 128 to stay small).
    #[serde(default = "default_bps_encoder_hidden")]
    pub bps_encoder_hidden: usize,
    /// The pose-condition branch (interaction only; on).
    #[serde(default = "yes")]
    pub use_pose_cond: bool,
    /// `x1` (the paper) or `velocity` (the Table B ablation).
    #[serde(default)]
    pub prediction: PredictionKind,
}

fn default_layers() -> usize {
    8
}
fn default_heads() -> usize {
    8
}
fn default_bps_hidden() -> usize {
    256
}
fn default_bps_encoder_hidden() -> usize {
    flowhoi_flow::dit::BPS_ENCODER_HIDDEN
}
fn yes() -> bool {
    true
}

/// AdamW and the learning-rate schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimConfig {
    /// Peak learning rate (1e-4).
    #[serde(default = "default_lr")]
    pub lr: f64,
    /// Decoupled weight decay (0.01).
    #[serde(default = "default_wd")]
    pub weight_decay: f64,
    /// Adam β₁ (0.9).
    #[serde(default = "default_beta1")]
    pub beta1: f64,
    /// Adam β₂ (0.999).
    #[serde(default = "default_beta2")]
    pub beta2: f64,
    /// Adam ε (1e-8).
    #[serde(default = "default_eps")]
    pub eps: f64,
    /// Linear warm-up steps (0).
    #[serde(default)]
    pub warmup_steps: usize,
    /// Linear annealing to 0 at the last step (on; off keeps the peak rate).
    #[serde(default = "yes")]
    pub anneal: bool,
    /// Clip the global gradient norm to this (off).
    #[serde(default)]
    pub grad_clip: Option<f64>,
}

fn default_lr() -> f64 {
    1e-4
}
fn default_wd() -> f64 {
    0.01
}
fn default_beta1() -> f64 {
    0.9
}
fn default_beta2() -> f64 {
    0.999
}
fn default_eps() -> f64 {
    1e-8
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig {
            lr: default_lr(),
            weight_decay: default_wd(),
            beta1: default_beta1(),
            beta2: default_beta2(),
            eps: default_eps(),
            warmup_steps: 0,
            anneal: true,
            grad_clip: None,
        }
    }
}

/// Flow-time sampling.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TimeConfig {
    /// `U(0, 1)` (the released code).
    Uniform,
    /// `sigmoid(N(mean, std²))` (the paper).
    LogitNormal {
        /// Mean (0).
        #[serde(default)]
        mean: f64,
        /// Standard deviation (1).
        #[serde(default = "one")]
        std: f64,
    },
}

fn one() -> f64 {
    1.0
}

impl Default for TimeConfig {
    fn default() -> Self {
        TimeConfig::LogitNormal {
            mean: 0.0,
            std: 1.0,
        }
    }
}

impl TimeConfig {
    /// As the flow crate's sampler.
    pub fn sampling(self) -> TimeSampling {
        match self {
            TimeConfig::Uniform => TimeSampling::Uniform,
            TimeConfig::LogitNormal { mean, std } => TimeSampling::LogitNormal { mean, std },
        }
    }
}

/// The TMR-style contrastive alignment (supplementary Sec. A).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TmrConfig {
    /// Shared embedding width (512).
    #[serde(default = "default_tmr_dim")]
    pub dim: usize,
    /// Width of the motion encoder's transformer (the model's `latent_dim` if absent).
    #[serde(default)]
    pub width: Option<usize>,
    /// Motion encoder layers (4).
    #[serde(default = "default_tmr_layers")]
    pub layers: usize,
    /// Motion encoder heads (4).
    #[serde(default = "default_tmr_heads")]
    pub heads: usize,
    /// Initial temperature (0.7), learnable, clamped to `[0.01, 100]`.
    #[serde(default = "default_tmr_temperature")]
    pub temperature: f64,
    /// Weight `λ_align` (0.1).
    #[serde(default = "default_tmr_weight")]
    pub weight: f64,
}

fn default_tmr_dim() -> usize {
    512
}
fn default_tmr_layers() -> usize {
    4
}
fn default_tmr_heads() -> usize {
    4
}
fn default_tmr_temperature() -> f64 {
    0.7
}
fn default_tmr_weight() -> f64 {
    0.1
}

/// Where metrics go.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    /// `metrics.csv`.
    #[default]
    Csv,
    /// `metrics.jsonl`.
    Jsonl,
}

/// A training run.
///
/// # Example
/// ```
/// let c: flowhoi_train::TrainConfig = toml::from_str(r#"
///     stage = "grasp"
///     steps = 1000
///     [data]
///     dir = "target/synth"
///     [model]
///     latent_dim = 64
///     ff_size = 128
///     [text]
///     encoder = "hashed"
///     dim = 32
///     tokens = 12
/// "#)?;
/// assert_eq!((c.batch, c.optim.lr, c.cond_drop_prob), (64, 1e-4, 0.1));
/// c.validate()?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The model trained.
    pub stage: Stage,
    /// Optimizer steps.
    pub steps: usize,
    /// Sequences per step (64).
    #[serde(default = "default_batch")]
    pub batch: usize,
    /// Seed of initialisation, batches, times, noise and dropout.
    #[serde(default)]
    pub seed: u32,
    /// Probability of dropping the text of a sample (0.1; 1 trains a text-free model).
    #[serde(default = "default_drop")]
    pub cond_drop_prob: f64,
    /// `σ_min` (1e-4).
    #[serde(default = "default_sigma")]
    pub sigma_min: f64,
    /// Write a checkpoint every this many steps (and at the end).
    #[serde(default = "default_ckpt")]
    pub checkpoint_every: usize,
    /// Write a metrics row every this many steps.
    #[serde(default = "default_log_every")]
    pub log_every: usize,
    /// CSV or JSONL metrics.
    #[serde(default)]
    pub log: LogFormat,
    /// The data.
    pub data: DataConfig,
    /// The model.
    pub model: ModelConfig,
    /// The text encoder.
    pub text: TextConfig,
    /// The optimizer.
    #[serde(default)]
    pub optim: OptimConfig,
    /// Flow-time sampling (logit-normal).
    #[serde(default)]
    pub time: TimeConfig,
    /// Contrastive alignment (off if absent).
    #[serde(default)]
    pub tmr: Option<TmrConfig>,
}

fn default_batch() -> usize {
    64
}
fn default_drop() -> f64 {
    0.1
}
fn default_sigma() -> f64 {
    1e-4
}
fn default_ckpt() -> usize {
    1000
}
fn default_log_every() -> usize {
    10
}

impl TrainConfig {
    /// Reads and validates a TOML file; relative data paths are taken from the file's
    /// directory.
    ///
    /// # Errors
    /// [`Error::Config`] naming the file for unreadable TOML, an unknown key, or a bad value.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = flowhoi_hoi_repr::npy::read_text(path).map_err(|e| Error::Config {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        let mut c: TrainConfig = toml::from_str(&text).map_err(|e| Error::Config {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        if let Some(base) = path.parent() {
            c.resolve_paths(base);
        }
        c.validate().map_err(|e| match e {
            Error::Config { reason, .. } => Error::Config {
                path: path.to_path_buf(),
                reason,
            },
            other => other,
        })?;
        Ok(c)
    }

    /// Takes relative input paths (the data directory, a T5 directory) from `base`.
    pub fn resolve_paths(&mut self, base: &Path) {
        if self.data.dir.is_relative() {
            self.data.dir = base.join(&self.data.dir);
        }
        if let TextConfig::T5 { dir, .. } = &mut self.text
            && dir.is_relative()
        {
            *dir = base.join(&*dir);
        }
    }

    /// The same configuration with its input paths absolute (canonical where they exist), so
    /// that a copy saved in a run directory reads the same data from any working directory.
    #[must_use]
    pub fn with_absolute_paths(mut self) -> Self {
        let abs = |p: &Path| {
            std::fs::canonicalize(p).unwrap_or_else(|_| match std::env::current_dir() {
                Ok(cwd) => cwd.join(p),
                Err(_) => p.to_path_buf(),
            })
        };
        self.data.dir = abs(&self.data.dir);
        if let TextConfig::T5 { dir, .. } = &mut self.text {
            *dir = abs(dir);
        }
        self
    }

    /// The configuration as TOML.
    ///
    /// # Errors
    /// [`Error::Config`] if it cannot be serialised (it always can).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| Error::Config {
            path: PathBuf::from("<config>"),
            reason: e.to_string(),
        })
    }

    /// Checks the values.
    ///
    /// # Errors
    /// [`Error::Config`] for a zero size, a probability outside `[0, 1]`, a negative rate, or a
    /// model that cannot be built.
    pub fn validate(&self) -> Result<()> {
        let bad = |reason: String| {
            Err(Error::Config {
                path: PathBuf::from("<config>"),
                reason,
            })
        };
        if self.steps == 0 || self.batch == 0 || self.checkpoint_every == 0 || self.log_every == 0 {
            return bad("steps, batch, checkpoint_every and log_every must be positive".into());
        }
        if !(0.0..=1.0).contains(&self.cond_drop_prob) {
            return bad(format!(
                "cond_drop_prob {} outside [0, 1]",
                self.cond_drop_prob
            ));
        }
        if !(self.sigma_min >= 0.0 && self.sigma_min < 1.0) {
            return bad(format!("sigma_min {} outside [0, 1)", self.sigma_min));
        }
        let o = &self.optim;
        let finite_nonneg = |v: f64| v.is_finite() && v >= 0.0;
        if !(finite_nonneg(o.lr) && finite_nonneg(o.weight_decay) && o.eps > 0.0) {
            return bad("optim: lr, weight_decay must be finite and >= 0, eps > 0".into());
        }
        if !((0.0..1.0).contains(&o.beta1) && (0.0..1.0).contains(&o.beta2)) {
            return bad("optim: betas must lie in [0, 1)".into());
        }
        if let Some(c) = o.grad_clip
            && !(c > 0.0 && c.is_finite())
        {
            return bad(format!("optim.grad_clip {c} must be positive"));
        }
        if let TimeConfig::LogitNormal { mean, std } = self.time
            && !(mean.is_finite() && std > 0.0 && std.is_finite())
        {
            return bad(format!("time: logit-normal mean {mean}, std {std}"));
        }
        match &self.text {
            TextConfig::Hashed { dim, tokens, .. } if *dim == 0 || *tokens == 0 => {
                return bad("text: dim and tokens must be positive".into());
            }
            TextConfig::T5 { tokens: 0, .. } => return bad("text: tokens must be positive".into()),
            _ => {}
        }
        if let Some(t) = &self.tmr {
            let w = t.width.unwrap_or(self.model.latent_dim);
            if t.dim == 0 || t.layers == 0 || t.heads == 0 || w == 0 || !w.is_multiple_of(t.heads) {
                return bad(format!("tmr: sizes must be positive and heads divide {w}"));
            }
            if !((0.01..=100.0).contains(&t.temperature) && t.weight.is_finite() && t.weight >= 0.0)
            {
                return bad("tmr: temperature in [0.01, 100], weight >= 0".into());
            }
        }
        self.dit_config(1024, 3072)
            .validate()
            .or_else(|e| bad(e.to_string()))
    }

    /// The HOIDiT configuration for text features of width `text_dim` and BPS of `bps_dim`.
    pub fn dit_config(&self, text_dim: usize, bps_dim: usize) -> DitConfig {
        let m = &self.model;
        DitConfig {
            n_feats: self.stage.width(),
            latent_dim: m.latent_dim,
            ff_size: m.ff_size,
            layers: m.layers,
            heads: m.heads,
            text_dim,
            use_pose_cond: self.stage == Stage::Interaction && m.use_pose_cond,
            pose_cond_type: PoseCondType::Full,
            grasp_frame: flowhoi_flow::pipeline::TRANSITION_FRAME,
            use_bps: m.use_bps,
            bps_dim,
            bps_hidden: m.bps_hidden,
            bps_encoder_hidden: m.bps_encoder_hidden,
        }
    }

    /// What the network's output means.
    pub fn prediction(&self) -> Prediction {
        match self.model.prediction {
            PredictionKind::X1 => Prediction::X1,
            PredictionKind::Velocity => Prediction::Velocity {
                sigma_min: self.sigma_min,
            },
        }
    }

    /// The learning rate at step `step` (0-based): linear warm-up, then linear annealing to 0
    /// at `steps` (or constant).
    pub fn lr_at(&self, step: usize) -> f64 {
        let o = &self.optim;
        let peak = o.lr;
        if step < o.warmup_steps {
            return peak * (step + 1) as f64 / o.warmup_steps as f64;
        }
        if !o.anneal {
            return peak;
        }
        let span = self.steps.saturating_sub(o.warmup_steps).max(1) as f64;
        let k = (step - o.warmup_steps) as f64;
        peak * (1.0 - k / span).max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> TrainConfig {
        toml::from_str(
            r#"
            stage = "interaction"
            steps = 100
            [data]
            dir = "d"
            [model]
            latent_dim = 32
            ff_size = 64
            layers = 2
            heads = 4
            [text]
            encoder = "hashed"
            dim = 16
            tokens = 8
            "#,
        )
        .unwrap()
    }

    #[test]
    fn schedule_is_linear_to_zero() {
        let mut c = base();
        assert_eq!(c.lr_at(0), 1e-4);
        assert!((c.lr_at(50) - 0.5e-4).abs() < 1e-18);
        assert!((c.lr_at(99) - 1e-6).abs() < 1e-18);
        c.optim.warmup_steps = 10;
        assert!((c.lr_at(0) - 1e-5).abs() < 1e-18);
        assert_eq!(c.lr_at(10), 1e-4);
        c.optim.anneal = false;
        assert_eq!(c.lr_at(99), 1e-4);
    }

    #[test]
    fn bad_values_and_unknown_keys_are_errors() {
        let mut c = base();
        c.cond_drop_prob = 1.5;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("cond_drop_prob")
        );
        let mut c = base();
        c.model.heads = 5;
        assert!(c.validate().unwrap_err().to_string().contains("heads"));
        let e = toml::from_str::<TrainConfig>("stage = \"grasp\"\nsteps = 1\nbogus = 2")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bogus") || e.contains("unknown"), "{e}");
        let c = base();
        let back: TrainConfig = toml::from_str(&c.to_toml().unwrap()).unwrap();
        assert_eq!(back, c);
    }
    #[test]
    fn relative_inputs_are_taken_from_the_file_and_saved_absolute() {
        let tmp = tempfile::tempdir().unwrap();
        let cfg_dir = tmp.path().join("configs");
        std::fs::create_dir_all(cfg_dir.join("d")).unwrap();
        let path = cfg_dir.join("run.toml");
        std::fs::write(&path, base().to_toml().unwrap()).unwrap();
        let c = TrainConfig::from_file(&path).unwrap();
        assert_eq!(c.data.dir, cfg_dir.join("d"));
        let abs = c.with_absolute_paths();
        assert!(abs.data.dir.is_absolute());
        assert_eq!(
            abs.data.dir,
            std::fs::canonicalize(cfg_dir.join("d")).unwrap()
        );
        // A run directory's copy (as `train` writes it) reads back to the same directory.
        let run = tmp.path().join("run");
        std::fs::create_dir_all(&run).unwrap();
        std::fs::write(run.join("config.toml"), abs.to_toml().unwrap()).unwrap();
        assert_eq!(crate::trainer::run_config(&run).unwrap(), abs);
        // A hand-edited relative path in a run's config is taken from the run directory.
        std::fs::write(run.join("config.toml"), base().to_toml().unwrap()).unwrap();
        assert_eq!(
            crate::trainer::run_config(&run).unwrap().data.dir,
            run.join("d")
        );
    }

    /// Every shipped config reads and validates; the paper's have the paper's sizes and
    /// schedule (supplementary Sec. A).
    #[test]
    fn the_shipped_configs_read_and_the_paper_ones_have_the_papers_settings() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                TrainConfig::from_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                n += 1;
            }
        }
        assert!(n >= 6, "{n} configs");
        for (name, stage, steps, d, ff) in [
            ("paper_grasp.toml", Stage::Grasp, 500_000, 256, 512),
            (
                "paper_interaction.toml",
                Stage::Interaction,
                200_000,
                512,
                1024,
            ),
        ] {
            let c = TrainConfig::from_file(dir.join(name)).unwrap();
            assert_eq!((c.stage, c.steps, c.batch), (stage, steps, 64), "{name}");
            assert_eq!((c.model.latent_dim, c.model.ff_size), (d, ff), "{name}");
            assert_eq!((c.model.layers, c.model.heads), (8, 8), "{name}");
            assert_eq!((c.optim.lr, c.optim.weight_decay), (1e-4, 0.01), "{name}");
            assert!(c.optim.anneal && c.tmr.is_some() && c.cond_drop_prob == 0.1);
            assert!(
                matches!(c.text, TextConfig::T5 { tokens: 77, .. }),
                "{name}"
            );
        }
    }
}
