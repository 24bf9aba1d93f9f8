//! The training loop: one step = a batch from `(seed, step)`, the forward and backward on
//! burn's autodiff device, the global gradient norm and clipping on the device, and burn's
//! AdamW on the module. The model stays on the training device for the whole run; what comes
//! back to the host each step is the loss terms and the gradient norm (for the log), and the
//! weights only when a checkpoint is written.
//!
//! A run directory holds `config.toml`, `metrics.csv` (or `.jsonl`), `checkpoints/step-N/`
//! (`model.safetensors` in the released key layout plus the alignment heads, `optim.bpk` (burn's
//! optimizer record), `model.json`) and `state.json`, which names the last complete checkpoint and is written
//! (atomically) only after that checkpoint's files are. A run killed at any moment therefore
//! resumes from the previous complete checkpoint and, because every random draw of a step is
//! derived from `(seed, step)`, continues exactly as the uninterrupted run would have.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use flowhoi_flow::dit::{DitConfig, HoiDit};
use flowhoi_flow::weights::WeightMap;
use flowhoi_hoi_repr::npy::atomic_write;
use serde::{Deserialize, Serialize};

pub use flowhoi_flow::card::{RunState, read_state};

use crate::card::{new_card, write_card};
use crate::config::{LogFormat, Stage, TrainConfig};
use crate::data::{GRASP_FRAMES, TrainSet, draw};
use crate::error::{Error, Result, ckpt_err};
use crate::model::{Geometry, TrainModel};
use crate::optim::{LEGACY_STATE_FILE, LegacyState, STATE_FILE, adamw, load_state, save_state};
use crate::replica::{Group, Replica, ReplicaOut, StepContext};
use crate::tmr::Tmr;

/// The transition frame `t_g`.
const TG: usize = GRASP_FRAMES - 1;
/// Batches the loader thread of [`Trainer::run`] prepares ahead of the step.
const PREFETCH: usize = 2;
/// Checkpoints kept besides the newest.
const KEEP_OLD: usize = 1;

/// What one step measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepStats {
    /// The step just finished (1-based: the number of updates applied).
    pub step: usize,
    /// Total loss.
    pub loss: f64,
    /// The flow-matching term.
    pub flow_loss: f64,
    /// The alignment term (before `λ`; 0 without TMR).
    pub align_loss: f64,
    /// Learning rate used.
    pub lr: f64,
    /// Global gradient norm (before clipping).
    pub grad_norm: f64,
    /// The alignment temperature (0 without TMR).
    pub temperature: f64,
    /// Wall seconds of the step.
    pub seconds: f64,
    /// Where the step's time went (not in the CSV log; JSONL has it).
    #[serde(default)]
    pub times: StepTimes,
}

/// Wall seconds of the parts of one step, in order: what `bench_train` prints.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StepTimes {
    /// Drawing the batch and assembling its host arrays (noise, times, masks, text, BPS); in
    /// [`Trainer::run`], which prepares batches on a loader thread, the wait for the batch.
    pub data: f64,
    /// Uploading the batch's arrays to the device.
    pub upload: f64,
    /// The forward pass and the loss, up to the loss's value on the host.
    pub forward: f64,
    /// Backpropagation.
    pub backward: f64,
    /// Gathering the gradients by parameter, their global norm (one download) and clipping.
    pub gradients: f64,
    /// burn's AdamW update of the module.
    pub optimizer: f64,
}

/// The host arrays of one step's batch, a pure function of `(config, data, step)`: what the
/// loader thread prepares while the previous step runs.
pub(crate) struct HostBatch {
    pub(crate) step: usize,
    /// Flow times, `[batch]`.
    pub(crate) t: Vec<f32>,
    /// Targets, `[batch, frames, F]`.
    pub(crate) x1: Vec<f32>,
    /// The noisy inputs (the grasp prefix clean for the interaction stage).
    pub(crate) xt: Vec<f32>,
    /// The loss mask.
    pub(crate) mask: Vec<f32>,
    /// Text features with the CFG-dropped samples zeroed, `[batch, tokens, E]`.
    pub(crate) feats: Vec<f32>,
    /// Token mask, `[batch, tokens]`.
    pub(crate) tmask: Vec<f32>,
    /// Text features before dropout (TMR's text side).
    pub(crate) pooled_feats: Vec<f32>,
    /// BPS of each sample's object.
    pub(crate) bps: Vec<f32>,
}

impl HostBatch {
    /// Samples `lo..hi` of the batch (a replica's share).
    fn share(&self, lo: usize, hi: usize) -> HostBatch {
        let b = self.t.len().max(1);
        let cut = |v: &[f32]| {
            let per = v.len() / b;
            v[lo * per..hi * per].to_vec()
        };
        HostBatch {
            step: self.step,
            t: self.t[lo..hi].to_vec(),
            x1: cut(&self.x1),
            xt: cut(&self.xt),
            mask: cut(&self.mask),
            feats: cut(&self.feats),
            tmask: cut(&self.tmask),
            pooled_feats: cut(&self.pooled_feats),
            bps: cut(&self.bps),
        }
    }

    fn assemble(cfg: &TrainConfig, set: &TrainSet, step: usize) -> Self {
        let d = draw(cfg, set, step);
        let (b, t, f) = (cfg.batch, set.frames, set.width);
        let sigma = cfg.sigma_min as f32;
        let mut x1 = Vec::with_capacity(b * t * f);
        for &i in &d.index {
            x1.extend_from_slice(set.window(i));
        }
        let mut xt: Vec<f32> = x1
            .iter()
            .zip(&d.noise)
            .enumerate()
            .map(|(k, (&a, &z))| {
                let tau = d.t[k / (t * f)];
                (1.0 - (1.0 - sigma) * tau) * z + tau * a
            })
            .collect();
        let mut mask = vec![1.0f32; b * t * f];
        if cfg.stage == Stage::Interaction {
            // The grasp prefix is known (clean-target inpainting, paper Eq. 11) and carries no
            // loss (Eq. 13).
            for s in 0..b {
                let r = s * t * f..(s * t + TG + 1) * f;
                xt[r.clone()].copy_from_slice(&x1[r.clone()]);
                mask[r].iter_mut().for_each(|m| *m = 0.0);
            }
        }
        let (tokens, e) = set.text_shape;
        let mut feats = Vec::with_capacity(b * tokens * e);
        let mut tmask = Vec::with_capacity(b * tokens);
        let mut pooled_feats = Vec::with_capacity(b * tokens * e);
        for (s, &i) in d.index.iter().enumerate() {
            let (fe, m) = &set.text_features[i];
            pooled_feats.extend_from_slice(fe);
            if d.drop_text[s] {
                feats.extend(std::iter::repeat_n(0.0, fe.len()));
            } else {
                feats.extend_from_slice(fe);
            }
            tmask.extend_from_slice(m);
        }
        let mut bps = Vec::with_capacity(b * set.bps_dim());
        for &i in &d.index {
            bps.extend_from_slice(&set.bps[set.object_of[i]]);
        }
        HostBatch {
            step,
            t: d.t,
            x1,
            xt,
            mask,
            feats,
            tmask,
            pooled_feats,
            bps,
        }
    }
}

/// A training run in progress.
pub struct Trainer {
    /// The configuration.
    pub config: TrainConfig,
    /// The data (shared with the loader thread of [`Trainer::run`]).
    pub set: Arc<TrainSet>,
    /// The model's configuration.
    pub dit_config: DitConfig,
    /// Updates applied.
    pub step: usize,
    /// The trained module, its optimizer and its device, one per training device (the first
    /// is the one checkpoints are written from; the others hold the same weights).
    replicas: Vec<Replica>,
    /// With several devices: what the replicas share during a step.
    group: Option<Group>,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("config", &self.config)
            .field("dit_config", &self.dit_config)
            .field("step", &self.step)
            .field("parameters", &self.replicas[0].model.parameters().len())
            .field(
                "devices",
                &self.replicas.iter().map(|r| &r.device).collect::<Vec<_>>(),
            )
            .finish_non_exhaustive()
    }
}

/// Zeroes what upstream zero-initialises (adaLN-Zero): every block's and the final layer's
/// modulation, and the final projection.
fn zero_init(w: &mut WeightMap) {
    let keys: Vec<String> = w
        .keys()
        .filter(|k| {
            k.contains("adaLN_modulation") || k.starts_with("output_process.poseFinal.linear")
        })
        .map(String::from)
        .collect();
    for k in keys {
        if let Some(t) = w.get_mut(&k) {
            t.data.iter_mut().for_each(|v| *v = 0.0);
        }
    }
}

impl Trainer {
    /// A fresh run: weights from `config.seed` (adaLN-Zero as upstream), no optimizer state.
    /// `device` is the backend device (autodiff is added here).
    ///
    /// # Errors
    /// [`Error::Config`] for a model that cannot be built on this data.
    pub fn new(config: TrainConfig, set: TrainSet, device: &Device) -> Result<Self> {
        Self::new_on(config, set, std::slice::from_ref(device))
    }

    /// [`Trainer::new`] data-parallel over `devices` (one replica each, the global batch
    /// split evenly, gradients all-reduced; see [`crate::replica`]'s rules). One device is
    /// [`Trainer::new`].
    ///
    /// # Errors
    /// [`Error::Config`] for no device or a batch that the devices do not divide; model
    /// errors. (A device given twice holds two replicas, which is slower than one and gives
    /// the same model.)
    pub fn new_on(config: TrainConfig, set: TrainSet, devices: &[Device]) -> Result<Self> {
        check_devices(&config, devices)?;
        let dit_config = config.dit_config(set.text_shape.1, set.bps_dim());
        let host = crate::device::host();
        let model = HoiDit::from_weights(&dit_config, WeightMap::random(config.seed), &host)?;
        let mut weights = model.to_weights("training")?;
        zero_init(&mut weights);
        if let Some(tc) = &config.tmr {
            let mut w = WeightMap::random(config.seed ^ 0x7a11);
            let tmr = Tmr::load(
                &mut w,
                tc,
                tc.width.unwrap_or(config.model.latent_dim),
                set.width,
                set.frames,
                set.text_shape.1,
                &host,
            );
            let mut tw = WeightMap::new("tmr");
            tmr.save(&mut tw)?;
            for (k, t) in tw.iter() {
                weights.insert(k, t.clone());
            }
        }
        let geometry = geometry(&set);
        let mut replicas = Vec::with_capacity(devices.len());
        for d in devices {
            let device = d.clone().autodiff();
            replicas.push(Replica {
                model: TrainModel::from_weights(
                    &config,
                    &dit_config,
                    geometry,
                    weights.clone(),
                    &device,
                )?,
                optim: adamw(&config.optim),
                device,
            });
        }
        let group = (devices.len() > 1).then(|| Group::new(devices.len()));
        Ok(Trainer {
            config,
            set: Arc::new(set),
            dit_config,
            step: 0,
            replicas,
            group,
        })
    }

    /// The current weights in the released key layout, with the alignment heads' under their
    /// own prefixes (what a checkpoint's `model.safetensors` holds).
    ///
    /// # Errors
    /// Download errors.
    pub fn weights(&self) -> Result<WeightMap> {
        self.replicas[0].model.to_weights()
    }

    /// The trained module on the (first) training device.
    pub fn module(&self) -> &TrainModel {
        &self.replicas[0].model
    }

    /// burn's AdamW with the run's state (the first device's).
    pub fn optimizer(&self) -> &ModuleOptimizer {
        &self.replicas[0].optim
    }

    /// The training devices (autodiff), one per replica.
    pub fn devices(&self) -> Vec<Device> {
        self.replicas.iter().map(|r| r.device.clone()).collect()
    }

    /// The model with the current weights on `device` (for sampling).
    ///
    /// # Errors
    /// Model construction errors.
    pub fn model(&self, device: &Device) -> Result<HoiDit> {
        Ok(
            HoiDit::from_weights(&self.dit_config, self.weights()?, device)?
                .with_prediction(self.config.prediction()),
        )
    }

    /// Runs one step and applies the update.
    ///
    /// # Errors
    /// [`Error::NonFinite`] if the loss or the gradient norm is not finite (the weights are
    /// left as they were); model errors.
    pub fn step(&mut self) -> Result<StepStats> {
        let start = Instant::now();
        let batch = HostBatch::assemble(&self.config, &self.set, self.step);
        self.apply(batch, start)
    }

    /// One step on `batch` (which must be the batch of the current step), timed from
    /// `start`.
    fn apply(&mut self, batch: HostBatch, start: Instant) -> Result<StepStats> {
        if batch.step != self.step {
            return Err(Error::Config {
                path: "<trainer>".into(),
                reason: format!(
                    "the batch of step {} was given at step {}",
                    batch.step, self.step
                ),
            });
        }
        let count: f32 = batch.mask.iter().sum::<f32>().max(1.0);
        let ctx = StepContext {
            cfg: &self.config,
            dit_config: &self.dit_config,
            set: &self.set,
            step: self.step,
            count,
            batch: batch.t.len(),
            group: self.group.as_ref(),
        };
        let outs: Vec<ReplicaOut> = if self.replicas.len() == 1 {
            vec![self.replicas[0].step(&ctx, batch, 0, start)?]
        } else {
            let n = self.replicas.len();
            let per = batch.t.len() / n;
            let shares: Vec<HostBatch> = (0..n)
                .map(|r| batch.share(r * per, (r + 1) * per))
                .collect();
            let ctx = &ctx;
            let results: Vec<Result<ReplicaOut>> = std::thread::scope(|scope| {
                let handles: Vec<_> = self
                    .replicas
                    .iter_mut()
                    .zip(shares)
                    .enumerate()
                    .map(|(r, (rep, share))| scope.spawn(move || rep.step(ctx, share, r, start)))
                    .collect();
                handles
                    .into_iter()
                    .map(|h| {
                        h.join().unwrap_or_else(|_| {
                            Err(Error::Config {
                                path: "<trainer>".into(),
                                reason: "a replica's thread panicked".into(),
                            })
                        })
                    })
                    .collect()
            });
            results.into_iter().collect::<Result<Vec<_>>>()?
        };
        let first = &outs[0];
        self.step += 1;
        Ok(StepStats {
            step: self.step,
            loss: outs.iter().map(|o| o.loss).sum(),
            flow_loss: outs.iter().map(|o| o.flow).sum(),
            align_loss: outs.iter().map(|o| o.align).sum(),
            lr: first.lr,
            grad_norm: first.norm,
            temperature: first.temperature,
            seconds: start.elapsed().as_secs_f64(),
            times: first.times,
        })
    }

    /// Writes the checkpoint of the current step and then `state.json` pointing at it, and
    /// removes older checkpoints (the previous one is kept).
    ///
    /// # Errors
    /// [`Error::Checkpoint`] naming the file that could not be written.
    pub fn save(&self, run_dir: &Path) -> Result<PathBuf> {
        let rel = format!("checkpoints/step-{:08}", self.step);
        let dir = run_dir.join(&rel);
        std::fs::create_dir_all(&dir).map_err(|e| ckpt_err(&dir, e))?;
        self.weights()?
            .write_safetensors(dir.join("model.safetensors"))
            .map_err(|e| ckpt_err(dir.join("model.safetensors"), e))?;
        save_state(self.optimizer(), &dir.join(STATE_FILE))?;
        let card = new_card(&self.config, &self.dit_config, self.step);
        write_card(&card, &dir, &self.set)?;
        let state = RunState {
            step: self.step,
            checkpoint: rel,
        };
        write_json(&run_dir.join("state.json"), &state)?;
        prune(run_dir, self.step)?;
        Ok(dir)
    }

    /// Continues the run in `run_dir` from its `state.json`, with its `config.toml`.
    ///
    /// # Errors
    /// [`Error::Checkpoint`] if the state, configuration or checkpoint files are missing or
    /// unreadable (the message names the file); data errors.
    pub fn resume(run_dir: &Path, set: TrainSet, device: &Device) -> Result<Self> {
        Self::resume_on(run_dir, set, std::slice::from_ref(device))
    }

    /// [`Trainer::resume`] data-parallel over `devices` (as [`Trainer::new_on`]; a run may
    /// resume on other devices, or another number of them, than it started on).
    ///
    /// # Errors
    /// As [`Trainer::resume`] and [`Trainer::new_on`].
    pub fn resume_on(run_dir: &Path, set: TrainSet, devices: &[Device]) -> Result<Self> {
        let state = read_state(run_dir)?;
        Self::resume_state(run_dir, &state, set, devices)
    }

    /// [`Trainer::resume`] from `state` instead of the run's `state.json`.
    fn resume_state(
        run_dir: &Path,
        state: &RunState,
        set: TrainSet,
        devices: &[Device],
    ) -> Result<Self> {
        let config = run_config(run_dir)?;
        let dir = run_dir.join(&state.checkpoint);
        let model_path = dir.join("model.safetensors");
        let weights =
            WeightMap::from_safetensors(&model_path).map_err(|e| ckpt_err(&model_path, e))?;
        let mut t = Trainer::new_on(config, set, devices)?;
        let expected: Vec<String> = t.weights()?.keys().map(String::from).collect();
        let got: Vec<String> = weights.keys().map(String::from).collect();
        if expected != got {
            return Err(ckpt_err(
                &model_path,
                "its tensors do not match the configured model",
            ));
        }
        let geometry = geometry(&t.set);
        let (state_path, legacy) = (dir.join(STATE_FILE), dir.join(LEGACY_STATE_FILE));
        for r in &mut t.replicas {
            r.model = TrainModel::from_weights(
                &t.config,
                &t.dit_config,
                geometry,
                weights.clone(),
                &r.device,
            )?;
            r.optim = if state_path.exists() || !legacy.exists() {
                load_state(&state_path, &r.model, &t.config.optim)?
            } else {
                // A checkpoint of an earlier version's host optimizer: the same moments, as
                // burn's record.
                LegacyState::load(&legacy)?.to_optimizer(
                    &legacy,
                    &t.config,
                    &t.dit_config,
                    geometry,
                    &r.model,
                )?
            };
        }
        t.step = state.step;
        Ok(t)
    }

    /// Trains to `config.steps`, checkpointing every `checkpoint_every` steps and at the end,
    /// and logging every `log_every` steps to the run directory's metrics file. `on_step` sees
    /// every step (a progress bar). A loader thread assembles the next batches while a step
    /// runs ([`StepTimes::data`] is then the time the step waited for its batch); the result is
    /// the same as calling [`Trainer::step`] in a loop.
    ///
    /// # Errors
    /// Step and checkpoint errors; [`Error::Checkpoint`] if the metrics file cannot be
    /// written.
    pub fn run(&mut self, run_dir: &Path, mut on_step: impl FnMut(&StepStats)) -> Result<()> {
        std::fs::create_dir_all(run_dir).map_err(|e| ckpt_err(run_dir, e))?;
        let cfg_path = run_dir.join("config.toml");
        if !cfg_path.exists() {
            let text = self.config.clone().with_absolute_paths().to_toml()?;
            atomic_write(&cfg_path, |f| f.write_all(text.as_bytes()))
                .map_err(|e| ckpt_err(&cfg_path, e))?;
        }
        let mut log = MetricsLog::open(run_dir, self.config.log, self.step)?;
        let (first, last) = (self.step, self.config.steps);
        let (cfg, set) = (self.config.clone(), Arc::clone(&self.set));
        std::thread::scope(|scope| {
            // The loader: the next PREFETCH batches are assembled while a step runs. Each is a
            // pure function of (config, data, step), so the run is the same as step() in a loop.
            let (tx, rx) = std::sync::mpsc::sync_channel::<HostBatch>(PREFETCH);
            scope.spawn(move || {
                for k in first..last {
                    if tx.send(HostBatch::assemble(&cfg, &set, k)).is_err() {
                        break;
                    }
                }
            });
            while self.step < last {
                let start = Instant::now();
                let batch = rx.recv().map_err(|_| Error::Config {
                    path: "<trainer>".into(),
                    reason: format!("the batch loader stopped before step {}", self.step),
                })?;
                let s = self.apply(batch, start)?;
                if s.step % self.config.log_every == 0 || s.step == self.config.steps {
                    log.write(&s)?;
                }
                on_step(&s);
                if s.step % self.config.checkpoint_every == 0 || s.step == self.config.steps {
                    self.save(run_dir)?;
                }
            }
            Ok(())
        })
    }
}

/// The rules of [`Trainer::new_on`]'s devices.
fn check_devices(config: &TrainConfig, devices: &[Device]) -> Result<()> {
    let bad = |reason: String| Error::Config {
        path: "<devices>".into(),
        reason,
    };
    if devices.is_empty() {
        return Err(bad("no training device given".into()));
    }
    if devices.len() == 1 {
        return Ok(());
    }
    if !config.batch.is_multiple_of(devices.len()) {
        return Err(bad(format!(
            "`batch` {} does not split evenly over {} devices",
            config.batch,
            devices.len()
        )));
    }
    Ok(())
}

fn geometry(set: &TrainSet) -> Geometry {
    Geometry {
        width: set.width,
        frames: set.frames,
        text_dim: set.text_shape.1,
    }
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| ckpt_err(path, e))?;
    atomic_write(path, |f| f.write_all(text.as_bytes())).map_err(|e| ckpt_err(path, e))
}

/// Reads `run_dir/config.toml`. Runs write their input paths absolute; a relative one (a
/// hand-edited file) is taken from `run_dir`, as [`TrainConfig::from_file`] does.
///
/// # Errors
/// As [`TrainConfig::from_file`].
pub fn run_config(run_dir: &Path) -> Result<TrainConfig> {
    let path = run_dir.join("config.toml");
    let text = flowhoi_hoi_repr::npy::read_text(&path).map_err(|e| ckpt_err(&path, e))?;
    let mut c: TrainConfig = toml::from_str(&text).map_err(|e| Error::Config {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    c.resolve_paths(run_dir);
    c.validate()?;
    Ok(c.with_absolute_paths())
}

/// The `step-N` checkpoint directories of a run, oldest first.
fn checkpoint_steps(run_dir: &Path) -> Vec<usize> {
    let Ok(entries) = std::fs::read_dir(run_dir.join("checkpoints")) else {
        return Vec::new();
    };
    let mut steps: Vec<usize> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            e.file_name()
                .to_str()
                .and_then(|n| n.strip_prefix("step-"))
                .and_then(|n| n.parse().ok())
        })
        .collect();
    steps.sort_unstable();
    steps
}

/// A new run must not start over files of another: checkpoints without a `state.json` (a
/// start from step 0 would prune them and rewrite the metrics), or, without `resume`, the
/// configuration and metrics of a run that never checkpointed.
fn refuse_leftovers(run_dir: &Path, resume: bool) -> Result<()> {
    let steps = checkpoint_steps(run_dir);
    if let Some(&newest) = steps.last() {
        return Err(Error::Config {
            path: run_dir.to_path_buf(),
            reason: format!(
                "holds {} checkpoint(s) (newest checkpoints/step-{newest:08}) but no state.json; \
                 nothing was changed. To continue from that checkpoint, pass \
                 `resume_from` {}; to start over, choose another `out`",
                steps.len(),
                run_dir
                    .join("checkpoints")
                    .join(format!("step-{newest:08}"))
                    .display()
            ),
        });
    }
    let found: Vec<&str> = ["config.toml", "metrics.csv", "metrics.jsonl"]
        .into_iter()
        .filter(|f| run_dir.join(f).exists())
        .collect();
    if !resume && !found.is_empty() {
        return Err(Error::Config {
            path: run_dir.to_path_buf(),
            reason: format!(
                "holds {} of a run that never checkpointed; `resume` restarts it from step 0 \
                 with its config.toml, or choose another `out`",
                found.join(", ")
            ),
        });
    }
    Ok(())
}

/// Removes checkpoints older than the newest `KEEP_OLD + 1`.
fn prune(run_dir: &Path, newest: usize) -> Result<()> {
    let dir = run_dir.join("checkpoints");
    let steps: Vec<usize> = checkpoint_steps(run_dir)
        .into_iter()
        .filter(|&s| s <= newest)
        .collect();
    let n = steps.len();
    for s in steps.into_iter().take(n.saturating_sub(KEEP_OLD + 1)) {
        let p = dir.join(format!("step-{s:08}"));
        std::fs::remove_dir_all(&p).map_err(|e| ckpt_err(&p, e))?;
    }
    Ok(())
}

/// The metrics file, appended row by row. Rows after the resumed step are dropped on open,
/// so a resumed run's file reads as the uninterrupted run's.
struct MetricsLog {
    path: PathBuf,
    format: LogFormat,
    file: std::fs::File,
}

const CSV_HEADER: &str = "step,loss,flow_loss,align_loss,lr,grad_norm,temperature,seconds";

impl MetricsLog {
    fn open(run_dir: &Path, format: LogFormat, step: usize) -> Result<Self> {
        let path = run_dir.join(match format {
            LogFormat::Csv => "metrics.csv",
            LogFormat::Jsonl => "metrics.jsonl",
        });
        let mut text = String::new();
        if format == LogFormat::Csv {
            text.push_str(CSV_HEADER);
            text.push('\n');
        }
        if let Ok(old) = std::fs::read_to_string(&path) {
            for line in old.lines().filter(|l| !l.is_empty() && *l != CSV_HEADER) {
                let s = match format {
                    LogFormat::Csv => line.split(',').next().and_then(|v| v.parse::<usize>().ok()),
                    LogFormat::Jsonl => {
                        serde_json::from_str::<StepStats>(line).ok().map(|s| s.step)
                    }
                };
                if s.is_some_and(|s| s <= step) {
                    text.push_str(line);
                    text.push('\n');
                }
            }
        }
        atomic_write(&path, |f| f.write_all(text.as_bytes())).map_err(|e| ckpt_err(&path, e))?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(|e| ckpt_err(&path, e))?;
        Ok(MetricsLog { path, format, file })
    }

    fn write(&mut self, s: &StepStats) -> Result<()> {
        let row = match self.format {
            LogFormat::Csv => format!(
                "{},{},{},{},{},{},{},{}",
                s.step,
                s.loss,
                s.flow_loss,
                s.align_loss,
                s.lr,
                s.grad_norm,
                s.temperature,
                s.seconds
            ),
            LogFormat::Jsonl => serde_json::to_string(s).map_err(|e| ckpt_err(&self.path, e))?,
        };
        writeln!(self.file, "{row}")
            .and_then(|()| self.file.flush())
            .map_err(|e| ckpt_err(&self.path, e))
    }
}

/// Continues the run in `run_dir` from `checkpoint` (its `checkpoints/step-N`, the newest
/// one) when the run's `state.json` is gone: a run killed before its first state write, or a
/// state deleted by hand. The checkpoint's model and optimiser are checked against the run's
/// `config.toml` (a `config` given too must match it) before anything is written; then the
/// run goes on from step N and writes its `state.json` at its next checkpoint.
///
/// # Errors
/// [`Error::Config`] if the run has a `state.json` (use [`train`] with `resume`), if
/// `checkpoint` is not one of the run's checkpoints, or if newer ones exist (they would be
/// replaced as training reaches their steps: resume from the newest instead); checkpoint,
/// data and step errors.
///
/// # Example
/// ```no_run
/// let run = std::path::Path::new("target/runs/grasp");
/// let t = flowhoi_train::trainer::train_resume_from(
///     None,
///     run,
///     &run.join("checkpoints/step-00000400"),
///     &[flowhoi_train::device::host()],
///     |_| {},
/// )?;
/// assert!(t.step >= 400);
/// # Ok::<(), flowhoi_train::Error>(())
/// ```
pub fn train_resume_from(
    config: Option<TrainConfig>,
    run_dir: &Path,
    checkpoint: &Path,
    devices: &[Device],
    on_step: impl FnMut(&StepStats),
) -> Result<Trainer> {
    let refuse = |path: &Path, reason: String| Error::Config {
        path: path.to_path_buf(),
        reason,
    };
    if run_dir.join("state.json").exists() {
        return Err(refuse(
            &run_dir.join("state.json"),
            "the run has its state: continue it with `resume`".into(),
        ));
    }
    let steps = checkpoint_steps(run_dir);
    let inside = |p: &Path| std::fs::canonicalize(p).ok();
    let step = steps.iter().copied().find(|s| {
        let c = run_dir.join("checkpoints").join(format!("step-{s:08}"));
        inside(&c).is_some() && inside(&c) == inside(checkpoint)
    });
    let Some(step) = step else {
        return Err(refuse(
            checkpoint,
            format!(
                "is not one of {}'s checkpoints ({})",
                run_dir.display(),
                if steps.is_empty() {
                    "it has none".to_string()
                } else {
                    steps
                        .iter()
                        .map(|s| format!("checkpoints/step-{s:08}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                }
            ),
        ));
    };
    let newer: Vec<String> = steps
        .iter()
        .filter(|&&s| s > step)
        .map(|s| format!("checkpoints/step-{s:08}"))
        .collect();
    if !newer.is_empty() {
        return Err(refuse(
            checkpoint,
            format!(
                "newer checkpoints exist ({}), which training would replace as it reaches \
                 their steps; resume from the newest",
                newer.join(", ")
            ),
        ));
    }
    let host = crate::device::host();
    let c = run_config(run_dir)?;
    if let Some(given) = config.map(TrainConfig::with_absolute_paths)
        && given != c
    {
        return Err(refuse(
            &run_dir.join("config.toml"),
            "the run was started with another configuration".into(),
        ));
    }
    let state = RunState {
        step,
        checkpoint: format!("checkpoints/step-{step:08}"),
    };
    let enc = c.text.encoder(&host)?;
    let set = TrainSet::load(&c, flowhoi_data::dataset::Part::Train, enc.as_ref())?;
    let mut trainer = Trainer::resume_state(run_dir, &state, set, devices)?;
    trainer.run(run_dir, on_step)?;
    Ok(trainer)
}

/// Trains `config` into `run_dir` (a new run), or, with `resume`, continues the run already
/// there (with its own `config.toml`; a `config` given too must match it), on `devices`
/// (one: [`TrainDevice::device`](crate::TrainDevice::device); several: data parallel, see
/// [`Trainer::new_on`]; a run may resume on other devices than it started on).
///
/// # Errors
/// [`Error::Config`] for a new run in a directory that already holds one, or a `config` that
/// differs from the resumed run's; data, step and checkpoint errors.
pub fn train(
    config: Option<TrainConfig>,
    run_dir: &Path,
    resume: bool,
    devices: &[Device],
    on_step: impl FnMut(&StepStats),
) -> Result<Trainer> {
    let host = crate::device::host();
    let config = config.map(TrainConfig::with_absolute_paths);
    let existing = run_dir.join("state.json").exists();
    let mut trainer = if resume && existing {
        let c = run_config(run_dir)?;
        if let Some(given) = &config
            && *given != c
        {
            return Err(Error::Config {
                path: run_dir.join("config.toml"),
                reason: "the run was started with another configuration".into(),
            });
        }
        let enc = c.text.encoder(&host)?;
        let set = TrainSet::load(&c, flowhoi_data::dataset::Part::Train, enc.as_ref())?;
        Trainer::resume_on(run_dir, set, devices)?
    } else {
        let Some(c) = config.or_else(|| run_config(run_dir).ok()) else {
            return Err(Error::Config {
                path: run_dir.join("config.toml"),
                reason: "no configuration given and none in the run directory".into(),
            });
        };
        if existing {
            return Err(Error::Config {
                path: run_dir.join("state.json"),
                reason: "the directory already holds a run: resume it or choose another".into(),
            });
        }
        refuse_leftovers(run_dir, resume)?;
        let enc = c.text.encoder(&host)?;
        let set = TrainSet::load(&c, flowhoi_data::dataset::Part::Train, enc.as_ref())?;
        Trainer::new_on(c, set, devices)?
    };
    trainer.run(run_dir, on_step)?;
    Ok(trainer)
}
