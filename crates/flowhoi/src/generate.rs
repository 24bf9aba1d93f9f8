//! The main job: an instruction, an object and an initial state in; a two-stage hand–object
//! motion out (grasp, then manipulation), through [`flowhoi_flow::pipeline::generate`].
//!
//! [`Generator::demo`] is the embedded demo (small grasp and interaction models trained on the
//! procedural synthesiser's data, with the word-hash text encoder; see `docs/demo.md`);
//! [`Generator::from_dir`] loads a trained pair (`grasp/`, `interaction/`, each a directory
//! written by `flowhoi train` or the released `args.json` + `.pt` with its `Mean.npy` and
//! `Std.npy`). Outputs are in the canonical frame of the training data (the transition frame's
//! wrist centroid at the origin).

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use flowhoi_flow::card::TrainedModel;
pub use flowhoi_flow::dit::Execution;
use flowhoi_flow::dit::{
    DitConfig, HoiDit, HostDit, HostSceneDit, ReleasedConfig, SceneConfig, SceneHoiDit, SceneInputs,
};
use flowhoi_flow::pipeline::{
    GenerationConfig, GenerationNoise, GenerationRecorder, GenerationRequest, Keyframes,
    NoRecorder, StageNetwork, TRANSITION_FRAME,
};
use flowhoi_flow::text::TextEncoder;
use flowhoi_flow::weights::WeightMap;
use flowhoi_hoi_repr::bps::BpsBasis;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::normalize::Normalizer;
use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
use flowhoi_mano::hands::{HandModels, HandModelsRecord};

use crate::preset::SamplerMode;
use crate::scene::SceneInput;
use nalgebra::Point3;
use serde::{Deserialize, Serialize};

/// Errors of generation, naming the input at fault.
///
/// An option is named by its [`JobOptions`] field in backticks (`` `batch` ``,
/// `` `text_encoder` ``; `` `grasp_checkpoint` `` and `` `interaction_checkpoint` `` are the two
/// halves of `stages`, `` `mano` `` the hand-model directory of `hands`); the `flowhoi` CLI
/// shows each as its flag (`--batch`).
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    /// An input file or value is wrong.
    #[error("{what}: {reason}")]
    Input {
        /// The file or option.
        what: String,
        /// What is wrong.
        reason: String,
    },
    /// The sampler failed.
    #[error(transparent)]
    Flow(#[from] flowhoi_flow::Error),
    /// A representation error.
    #[error(transparent)]
    Repr(#[from] flowhoi_hoi_repr::Error),
    /// Hand models that do not load, or are not the ones the models were trained with.
    #[error(transparent)]
    Hands(#[from] flowhoi_mano::Error),
    /// A scene that does not load or does not fit the model (the error names its path).
    #[error(transparent)]
    Scene(#[from] flowhoi_scene_tokens::Error),
}

impl From<flowhoi_flow::kernels::Error> for GenerateError {
    /// A checkpoint's tensors that cannot be read or do not match the model.
    fn from(e: flowhoi_flow::kernels::Error) -> Self {
        GenerateError::Flow(e.into())
    }
}

impl From<flowhoi_text::Error> for GenerateError {
    /// A text encoder's error.
    fn from(e: flowhoi_text::Error) -> Self {
        GenerateError::Flow(e.into())
    }
}

pub(crate) fn input(what: impl Into<String>, reason: impl std::fmt::Display) -> GenerateError {
    GenerateError::Input {
        what: what.into(),
        reason: reason.to_string(),
    }
}

pub(crate) fn not_a_scene_model(scene: String) -> GenerateError {
    input(
        scene,
        "the interaction model is not scene-conditioned (a base HOIDiT); scene inputs are for \
         a scene DiT (dit_version = \"scene\", the released HOT3D model)",
    )
}

/// One stage's network and normalisation.
#[derive(Debug)]
pub struct StageModel<M = HoiDit> {
    /// The network.
    pub model: M,
    /// The dataset normalisation of its width.
    pub normalizer: Normalizer,
    /// Where it came from.
    pub source: String,
}

/// The stage-2 network: the base HOIDiT, or the scene-conditioned one (the released HOT3D
/// variant, spec §3).
#[derive(Debug)]
pub enum InteractionNetwork {
    /// The base HOIDiT (GRAB, and every model `flowhoi train` writes).
    Base(Box<HoiDit>),
    /// The scene HOIDiT.
    Scene(Box<SceneHoiDit>),
}

impl InteractionNetwork {
    /// The DiT's sizes (the trunk's, for the scene model).
    pub fn config(&self) -> &DitConfig {
        &self.trunk().config
    }

    /// The HOIDiT (the scene model's trunk: embeddings, blocks, final layer).
    pub fn trunk(&self) -> &HoiDit {
        match self {
            InteractionNetwork::Base(m) => m,
            InteractionNetwork::Scene(m) => &m.trunk,
        }
    }

    /// The scene branches, for the scene model.
    pub fn scene_config(&self) -> Option<&SceneConfig> {
        match self {
            InteractionNetwork::Base(_) => None,
            InteractionNetwork::Scene(m) => Some(&m.config),
        }
    }

    /// The weights in the released layout and key names.
    ///
    /// # Errors
    /// As [`HoiDit::to_weights`].
    pub fn to_weights(&self, name: &str) -> Result<WeightMap, GenerateError> {
        Ok(match self {
            InteractionNetwork::Base(m) => m.to_weights(name)?,
            InteractionNetwork::Scene(m) => m.to_weights(name)?,
        })
    }
}

/// Both stages' networks compiled for the host ([`Execution::Host`]).
struct Compiled {
    grasp: HostDit,
    interaction: CompiledInteraction,
}

enum CompiledInteraction {
    Base(HostDit),
    Scene(HostSceneDit),
}

/// A grasp model, an interaction model and the text encoder they were trained with.
///
/// The networks run on one [`Execution`] path, chosen when the generator is made
/// ([`Execution::auto`]: the compiled host model on a CPU that runs its kernels, burn
/// elsewhere) or by [`Generator::set_execution`], and reported by [`Generator::execution`].
/// On the host path the networks are compiled on the first generation and the compiled copy
/// is kept; after changing `grasp` or `interaction` in place, call
/// [`Generator::set_execution`] to compile them again.
pub struct Generator {
    /// Stage 1.
    pub grasp: StageModel,
    /// Stage 2.
    pub interaction: StageModel<InteractionNetwork>,
    text: Box<dyn TextEncoder>,
    device: Device,
    /// The hand models the pair's training data was made with (`None`: not recorded).
    hands: Option<HandModelsRecord>,
    /// Whether the pair is a released checkpoint (its own preset is the released one).
    released: bool,
    execution: Execution,
    /// The compiled networks, for [`Execution::Host`], once made.
    compiled: std::sync::Mutex<Option<std::sync::Arc<Compiled>>>,
}

impl std::fmt::Debug for Generator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Generator")
            .field("grasp", &self.grasp.source)
            .field("interaction", &self.interaction.source)
            .field("text_dim", &self.text.dim())
            .field("execution", &self.execution)
            .finish()
    }
}

const DEMO_GRASP_CARD: &str = include_str!("../assets/demo/grasp/model.json");
const DEMO_GRASP_WEIGHTS: &[u8] = include_bytes!("../assets/demo/grasp/model.safetensors");
const DEMO_INTER_CARD: &str = include_str!("../assets/demo/interaction/model.json");
const DEMO_INTER_WEIGHTS: &[u8] = include_bytes!("../assets/demo/interaction/model.safetensors");
const DEMO_INPUTS: &str = include_str!("../assets/demo/inputs.json");

fn from_trained(t: TrainedModel, source: String) -> StageModel {
    StageModel {
        model: t.model,
        normalizer: t.normalizer,
        source,
    }
}

fn base_interaction(m: StageModel) -> StageModel<InteractionNetwork> {
    StageModel {
        model: InteractionNetwork::Base(Box::new(m.model)),
        normalizer: m.normalizer,
        source: m.source,
    }
}

/// A loaded stage directory; for a model trained here its own text encoder; the hand models
/// its card records (released checkpoints: the official MANO release, no digest).
type LoadedStage = (
    StageModel<InteractionNetwork>,
    Option<(Box<dyn TextEncoder>, flowhoi_flow::card::TextConfig)>,
    Option<HandModelsRecord>,
);

/// Loads one stage directory: ours (`model.json`) or the released layout (`args.json` with
/// its `dit_version`, one `.pt`, the latest step if several, `Mean.npy`, `Std.npy`).
/// A stage directory as users hand it over: a `flowhoi train` run directory (its
/// `state.json` names the newest complete checkpoint) is its checkpoint; anything else is
/// itself.
fn stage_dir(dir: &Path) -> Result<PathBuf, GenerateError> {
    if dir.join("model.json").exists() || !dir.join("state.json").exists() {
        return Ok(dir.to_path_buf());
    }
    let state = flowhoi_flow::card::read_state(dir)?;
    Ok(dir.join(state.checkpoint))
}

fn load_stage(dir: &Path, device: &Device) -> Result<LoadedStage, GenerateError> {
    let dir = &stage_dir(dir)?;
    if dir.join("model.json").exists() {
        let t = TrainedModel::load(dir, device)?;
        let enc = t.card.text_encoder(device)?;
        let text = t.card.text.clone();
        let hands = t.card.hands.clone();
        let m = from_trained(t, dir.display().to_string());
        return Ok((base_interaction(m), Some((enc, text)), hands));
    }
    let args = dir.join("args.json");
    if !args.exists() {
        return Err(input(
            dir.display().to_string(),
            "neither model.json (flowhoi train) nor args.json + .pt (released) found",
        ));
    }
    // Released runs save `model{step:09}.pt`; with several, the latest step serves.
    let step = |p: &Path| -> u64 {
        let stem = p
            .file_stem()
            .map(|s| s.to_string_lossy())
            .unwrap_or_default();
        // The trailing run of digits ("model000200000" → 200000); none reads as step 0.
        stem.rsplit(|c: char| !c.is_ascii_digit())
            .next()
            .and_then(|d| d.parse().ok())
            .unwrap_or(0)
    };
    let pt = std::fs::read_dir(dir)
        .map_err(|e| input(dir.display().to_string(), e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "pt"))
        .max_by(|a, b| step(a).cmp(&step(b)).then_with(|| a.cmp(b)))
        .ok_or_else(|| {
            input(
                dir.display().to_string(),
                "no .pt checkpoint beside args.json",
            )
        })?;
    let weights = WeightMap::from_pt(&pt)?;
    let model = match ReleasedConfig::from_released(&args, &weights)? {
        ReleasedConfig::Base(c) => {
            InteractionNetwork::Base(Box::new(HoiDit::from_weights(&c, weights, device)?))
        }
        ReleasedConfig::Scene(c) => {
            InteractionNetwork::Scene(Box::new(SceneHoiDit::from_weights(&c, weights, device)?))
        }
    };
    let normalizer = Normalizer::from_npy(dir.join("Mean.npy"), dir.join("Std.npy"), (1.0, 0.0))?;
    Ok((
        StageModel {
            model,
            normalizer,
            source: pt.display().to_string(),
        },
        None,
        Some(HandModelsRecord::official_unrecorded()),
    ))
}

impl Generator {
    /// The embedded demo models (CPU).
    ///
    /// # Errors
    /// Only if the embedded files were damaged at build time.
    pub fn demo() -> Result<Self, GenerateError> {
        let device = Device::default();
        let execution = Execution::auto(&device);
        let g =
            TrainedModel::from_bytes("demo grasp", DEMO_GRASP_CARD, DEMO_GRASP_WEIGHTS, &device)?;
        let i = TrainedModel::from_bytes(
            "demo interaction",
            DEMO_INTER_CARD,
            DEMO_INTER_WEIGHTS,
            &device,
        )?;
        let text = i.card.text_encoder(&device)?;
        Ok(Generator {
            grasp: from_trained(g, "embedded demo grasp".into()),
            interaction: base_interaction(from_trained(i, "embedded demo interaction".into())),
            text,
            device,
            // Trained on the synthesiser's data, made with the embedded hand.
            hands: Some(HandModels::embedded().record().clone()),
            released: false,
            execution,
            compiled: std::sync::Mutex::new(None),
        })
    }

    /// Loads `dir/grasp` and `dir/interaction` ([`Generator::from_stages`]). `text_encoder` is
    /// a flan-t5 directory; it is required for released checkpoints and replaces a trained
    /// model's own encoder. A released interaction model may be the scene DiT
    /// (`dit_version = "scene"`); it then takes [`Request::scene`].
    ///
    /// # Errors
    /// [`GenerateError::Input`] naming the directory for a missing model, a scene DiT as the
    /// grasp model, or a text encoder whose width does not match the models; checkpoint errors.
    pub fn from_dir(dir: &Path, text_encoder: Option<&Path>) -> Result<Self, GenerateError> {
        Generator::from_stages(&dir.join("grasp"), &dir.join("interaction"), text_encoder)
    }

    /// Loads a grasp and an interaction model, each a `flowhoi train` run directory (its
    /// newest complete checkpoint), one of its `checkpoints/step-N` directories, or a released
    /// stage directory (`args.json` + `.pt` + `Mean.npy` + `Std.npy`).
    ///
    /// # Errors
    /// As [`Generator::from_dir`].
    pub fn from_stages(
        grasp_dir: &Path,
        interaction_dir: &Path,
        text_encoder: Option<&Path>,
    ) -> Result<Self, GenerateError> {
        let dir = interaction_dir;
        let device = Device::default();
        let released = !stage_dir(interaction_dir)?.join("model.json").exists();
        let (grasp, _, grasp_hands) = load_stage(grasp_dir, &device)?;
        let grasp = match grasp.model {
            InteractionNetwork::Base(model) => StageModel {
                model: *model,
                normalizer: grasp.normalizer,
                source: grasp.source,
            },
            InteractionNetwork::Scene(_) => {
                return Err(input(
                    grasp.source,
                    "a scene DiT cannot be the grasp model (released grasp models are base \
                     HOIDiTs)",
                ));
            }
        };
        let (interaction, own, hands) = load_stage(interaction_dir, &device)?;
        // Each stage's frame width says which it is: name both paths when they are swapped.
        for (source, got, layout, flag) in [
            (
                &grasp.source,
                grasp.model.config.n_feats,
                &FrameLayout::GRASP_108,
                "`grasp_checkpoint`",
            ),
            (
                &interaction.source,
                interaction.model.config().n_feats,
                &FrameLayout::GRAB_117,
                "`interaction_checkpoint`",
            ),
        ] {
            if got != layout.dim() {
                return Err(input(
                    source.clone(),
                    format!(
                        "a {got}-D model given as {flag}, which takes {}-D frames ({}): are \
                         the grasp ({}) and interaction ({}) models swapped?",
                        layout.dim(),
                        layout.name(),
                        grasp_dir.display(),
                        interaction_dir.display()
                    ),
                ));
            }
        }
        if let (Some(g), Some(i)) = (&grasp_hands, &hands)
            && !g.accepts(i)
        {
            return Err(input(
                dir.display().to_string(),
                format!(
                    "the grasp model was trained on data made with {}, the interaction model \
                     with {}",
                    g.describe(),
                    i.describe()
                ),
            ));
        }
        let hands = hands.or(grasp_hands);
        let text: Box<dyn TextEncoder> = match (text_encoder, own) {
            // A model trained here with the word-hash encoder would read flan-t5 features of
            // the same width as garbage: --text-encoder only relocates a T5 encoder.
            (Some(_), Some((_, flowhoi_flow::card::TextConfig::Hashed { .. }))) => {
                return Err(input(
                    "`text_encoder`",
                    format!(
                        "{} was trained with the word-hash text encoder its card names; a \
                         flan-t5 encoder gives other features. Leave `text_encoder` out",
                        interaction.source
                    ),
                ));
            }
            (Some(p), _) => Box::new(
                flowhoi_text::T5TextEncoder::from_dir(p, &device)
                    .map_err(|e| input(p.display().to_string(), e))?,
            ),
            (None, Some((e, _))) => e,
            (None, None) => {
                return Err(input(
                    dir.display().to_string(),
                    "released checkpoints need `text_encoder` (a flan-t5 directory)",
                ));
            }
        };
        let g = Generator {
            grasp,
            interaction,
            text,
            execution: Execution::auto(&device),
            device,
            hands,
            released,
            compiled: std::sync::Mutex::new(None),
        };
        g.check_text()?;
        Ok(g)
    }

    /// The path the networks run on.
    pub fn execution(&self) -> Execution {
        self.execution
    }

    /// Runs the networks on `execution` from the next generation on (and compiles them again
    /// for [`Execution::Host`], after changes to `grasp` or `interaction`).
    ///
    /// # Errors
    /// [`GenerateError::Flow`] with [`flowhoi_flow::Error::HostUnavailable`] for
    /// [`Execution::Host`] on a CPU that cannot run the kernels.
    pub fn set_execution(&mut self, execution: Execution) -> Result<(), GenerateError> {
        if execution == Execution::Host && !Execution::host_available() {
            return Err(flowhoi_flow::Error::HostUnavailable.into());
        }
        self.execution = execution;
        *self
            .compiled
            .get_mut()
            .unwrap_or_else(std::sync::PoisonError::into_inner) = None;
        Ok(())
    }

    /// The networks compiled for the host, made on first use; `None` on the burn path.
    fn compiled(&self) -> Result<Option<std::sync::Arc<Compiled>>, GenerateError> {
        if self.execution != Execution::Host {
            return Ok(None);
        }
        let mut slot = self
            .compiled
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if slot.is_none() {
            let interaction = match &self.interaction.model {
                InteractionNetwork::Base(m) => CompiledInteraction::Base(m.compile_host()?),
                InteractionNetwork::Scene(m) => CompiledInteraction::Scene(m.compile_host()?),
            };
            *slot = Some(std::sync::Arc::new(Compiled {
                grasp: self.grasp.model.compile_host()?,
                interaction,
            }));
        }
        Ok(slot.clone())
    }

    /// The hand models the pair's training data was made with, as the model cards record
    /// them (released checkpoints: the official MANO release); `None` for cards written
    /// before flowhoi recorded them.
    pub fn hands(&self) -> Option<&HandModelsRecord> {
        self.hands.as_ref()
    }

    /// The preset these models sample with when none is asked for: the released one for a
    /// released checkpoint pair, [`SamplerMode::Trained`] for models of `flowhoi train`.
    pub fn default_mode(&self) -> SamplerMode {
        if self.released {
            SamplerMode::Released
        } else {
            SamplerMode::Trained
        }
    }

    /// Checks that `given` are the hand models the pair was trained with (their PCA basis is
    /// the one the models generate in); `allow_mismatch` skips the check.
    ///
    /// # Errors
    /// [`GenerateError::Hands`] naming both, or [`GenerateError::Input`] for cards that
    /// record no hand models.
    pub fn check_hands(
        &self,
        given: &HandModelsRecord,
        allow_mismatch: bool,
    ) -> Result<(), GenerateError> {
        if allow_mismatch {
            return Ok(());
        }
        let what = format!(
            "the training data of the model pair ({})",
            self.interaction.source
        );
        match &self.hands {
            Some(r) => Ok(r.check(given, &what)?),
            None => Err(input(
                what,
                "its model cards record no hand models (written before flowhoi recorded \
                 them): pass `allow_hand_mismatch` with the `mano` models its data was made with",
            )),
        }
    }

    fn check_text(&self) -> Result<(), GenerateError> {
        for (name, c) in [
            ("grasp", &self.grasp.model.config),
            ("interaction", self.interaction.model.config()),
        ] {
            if c.text_dim != self.text.dim() {
                return Err(input(
                    "text encoder",
                    format!(
                        "gives {}-D features, the {name} model takes {}-D",
                        self.text.dim(),
                        c.text_dim
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Generates `request.batch` sequences, in the canonical frame of the training data
    /// (wrists relative to the transition-frame object position; see
    /// [`InitialState::to_world`]).
    ///
    /// A scene-conditioned interaction model attends to `request.scene` when one is given and
    /// runs without scene inputs otherwise (scene cross-attention skipped, no global token: the
    /// released sampler's behaviour without `feed_scene_inputs`).
    ///
    /// # Errors
    /// [`GenerateError::Input`] for keyframes that are not 117-D and finite, an empty prompt,
    /// an object BPS the models do not take, or a scene for a model that takes none; sampler
    /// errors.
    pub fn generate(
        &self,
        request: &Request<'_>,
        config: &GenerationConfig,
    ) -> Result<Vec<HoiSequence>, GenerateError> {
        self.generate_recorded(request, config, &mut NoRecorder)
    }

    /// [`Generator::generate`], reporting each stage's targets, masks and Euler steps to
    /// `recorder` (a [`flowhoi_flow::pipeline::GenerationTrace`] keeps them all; see
    /// [`flowhoi_flow::pipeline::generate_recorded`]).
    ///
    /// # Errors
    /// As [`Generator::generate`].
    pub fn generate_recorded(
        &self,
        request: &Request<'_>,
        config: &GenerationConfig,
        recorder: &mut dyn GenerationRecorder,
    ) -> Result<Vec<HoiSequence>, GenerateError> {
        let b = request.batch.max(1);
        if request.text.trim().is_empty() {
            return Err(input("`text`", "the instruction is empty"));
        }
        request.state.check("initial state")?;
        let dev = &self.device;
        let bps = BpsBasis::flowhoi()
            .encode_mesh(request.object)
            .deltas_flat();
        for c in [&self.grasp.model.config, self.interaction.model.config()] {
            if c.use_bps && c.bps_dim != bps.len() {
                return Err(input(
                    "object",
                    format!("BPS of {} values; the model takes {}", bps.len(), c.bps_dim),
                ));
            }
        }
        if let (Some(scene), InteractionNetwork::Base(_)) = (request.scene, &self.interaction.model)
        {
            return Err(not_a_scene_model(scene.source.clone()));
        }
        let prompts: Vec<&str> = vec![request.text; b];
        let feats = self.text.encode(&prompts, dev)?;
        let gt = self.grasp.model.encode_features(&feats)?;
        let it = self.interaction.model.trunk().encode_features(&feats)?;
        let full = &FrameLayout::GRAB_117;
        let mut kf = Vec::with_capacity(b * 2 * full.dim());
        for _ in 0..b {
            kf.extend_from_slice(&request.state.frame0);
            kf.extend_from_slice(&request.state.grasp);
        }
        let keyframes = Keyframes::Raw(Tensor::<3>::from_data(
            TensorData::new(kf, [b, 2, full.dim()]),
            dev,
        ));
        let bps_t = Tensor::<2>::from_data(
            TensorData::new(
                bps.iter()
                    .copied()
                    .cycle()
                    .take(b * bps.len())
                    .collect::<Vec<_>>(),
                [b, bps.len()],
            ),
            dev,
        );
        let contact = request.contact_guidance.map(|(config, hands)| {
            crate::contact_guidance::ContactGuidance {
                config,
                normalizer: &self.interaction.normalizer,
                anchor: request.state.anchor(),
                hands,
                mesh: request.object,
            }
        });
        if let Some((c, _)) = request.contact_guidance {
            c.validate().map_err(|e| input("contact guidance", e))?;
            if !request.object.is_watertight() {
                return Err(input(
                    "object",
                    "contact guidance needs a watertight mesh (penetration is undefined without \
                     an inside)",
                ));
            }
        }
        let req = GenerationRequest {
            keyframes,
            grasp_text: (&gt.0, &gt.1),
            interaction_text: (&it.0, &it.1),
            bps: bps_t,
            interaction_guidance: contact
                .as_ref()
                .map(|g| g as &dyn flowhoi_flow::sampler::SampleGuidance),
        };
        let noise = GenerationNoise::from_seed(request.seed, b, config.interaction_frames, dev);
        let encoded_scene = match &self.interaction.model {
            InteractionNetwork::Scene(m) => Some(
                m.encode_scene(
                    &request
                        .scene
                        .map(|s| SceneInputs::from_scene(s, b, dev))
                        .unwrap_or_default(),
                )?,
            ),
            InteractionNetwork::Base(_) => None,
        };
        let compiled = self.compiled()?;
        let (stage1, stage2) = match compiled.as_deref() {
            Some(c) => (
                StageNetwork::Host(&c.grasp),
                match (&c.interaction, &encoded_scene) {
                    (CompiledInteraction::Scene(m), Some(s)) => StageNetwork::HostScene(m, s),
                    (CompiledInteraction::Scene(m), None) => StageNetwork::Host(m.trunk()),
                    (CompiledInteraction::Base(m), _) => StageNetwork::Host(m),
                },
            ),
            None => (
                StageNetwork::Base(&self.grasp.model),
                match (&self.interaction.model, &encoded_scene) {
                    (InteractionNetwork::Scene(m), Some(s)) => StageNetwork::Scene(m, s),
                    _ => StageNetwork::Base(self.interaction.model.trunk()),
                },
            ),
        };
        let out = flowhoi_flow::pipeline::generate_recorded(
            stage1,
            stage2,
            &self.grasp.normalizer,
            &self.interaction.normalizer,
            config,
            &req,
            &noise,
            recorder,
        )?;
        Ok(out.interaction)
    }
}

/// What the sampler starts from: the first frame (both hands and the object, 117-D) and the
/// grasp keyframe at the transition frame (its hand part is what stage 1 reaches; the released
/// demo takes it from the dataset), in the canonical frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InitialState {
    /// Frame 0, 117 values (GRAB layout).
    pub frame0: Vec<f32>,
    /// The grasp keyframe (frame 49), 117 values.
    pub grasp: Vec<f32>,
}

impl InitialState {
    /// Frame 0 and frame `grasp_frame` of `seq` (a dataset window, canonical coordinates).
    ///
    /// # Errors
    /// The sequence's error for a frame past its end.
    pub fn from_sequence(
        seq: &HoiSequence,
        grasp_frame: usize,
    ) -> Result<Self, flowhoi_hoi_repr::Error> {
        let row = |t: usize| seq.frame(t).map(|f| f.as_slice().to_vec());
        Ok(InitialState {
            frame0: row(0)?,
            grasp: row(grasp_frame)?,
        })
    }

    /// The squared distance between two states over both keyframes (the nearest-keyframe
    /// retrieval baseline's measure).
    pub fn keyframe_distance(&self, other: &InitialState) -> f64 {
        self.frame0
            .iter()
            .zip(&other.frame0)
            .chain(self.grasp.iter().zip(&other.grasp))
            .map(|(x, y)| f64::from(x - y).powi(2))
            .sum()
    }

    /// The canonicalisation anchor of sequences generated from this state: the object
    /// position at the transition frame (paper Eq. 5 moves only the wrists, so the grasp
    /// keyframe still holds it).
    pub fn anchor(&self) -> nalgebra::Vector3<f32> {
        let at = FrameLayout::GRAB_117
            .range(flowhoi_hoi_repr::Field::ObjectTranslation)
            .map_or(0, |r| r.start);
        nalgebra::Vector3::new(self.grasp[at], self.grasp[at + 1], self.grasp[at + 2])
    }

    /// A generated (canonical) sequence in world coordinates: the wrists moved back by
    /// [`InitialState::anchor`].
    pub fn to_world(&self, seq: &HoiSequence) -> HoiSequence {
        flowhoi_hoi_repr::canonical::uncanonicalize(seq, &self.anchor())
    }

    /// Reads `{"frame0": [117 numbers], "grasp": [117 numbers]}`.
    ///
    /// # Errors
    /// [`GenerateError::Input`] naming the file for unreadable JSON, a missing field, a wrong
    /// length or a non-finite value.
    pub fn from_json(path: &Path) -> Result<Self, GenerateError> {
        let what = path.display().to_string();
        let text = flowhoi_hoi_repr::npy::read_text(path).map_err(|e| input(&what, e))?;
        let s: InitialState = serde_json::from_str(&text).map_err(|e| input(&what, e))?;
        s.check(&what)?;
        Ok(s)
    }

    fn check(&self, what: &str) -> Result<(), GenerateError> {
        for (name, v) in [("frame0", &self.frame0), ("grasp", &self.grasp)] {
            if v.len() != FrameLayout::GRAB_117.dim() {
                return Err(input(
                    what,
                    format!(
                        "`{name}` has {} values, expected {} ({})",
                        v.len(),
                        FrameLayout::GRAB_117.dim(),
                        FrameLayout::GRAB_117.name()
                    ),
                ));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(input(what, format!("`{name}`[{i}] is not finite")));
            }
        }
        self.checked(what).map(|_| ())
    }

    /// The state with out-of-range values refused and its 6D rotations re-orthonormalised
    /// where they are off ([`crate::checks::check_frame`]), and the warnings for those.
    ///
    /// # Errors
    /// [`GenerateError::Input`] naming `what`, the frame and the field for a value out of range
    /// or a degenerate rotation.
    pub fn checked(&self, what: &str) -> Result<(Self, Vec<String>), GenerateError> {
        let mut s = self.clone();
        let mut warnings =
            crate::checks::check_frame("frame0", &mut s.frame0).map_err(|e| input(what, e))?;
        warnings
            .extend(crate::checks::check_frame("grasp", &mut s.grasp).map_err(|e| input(what, e))?);
        Ok((s, warnings))
    }
}

/// A generation request.
#[derive(Debug, Clone, Copy)]
pub struct Request<'a> {
    /// The instruction.
    pub text: &'a str,
    /// The object (object frame).
    pub object: &'a ObjectMesh,
    /// The initial state.
    pub state: &'a InitialState,
    /// Sequences to draw.
    pub batch: usize,
    /// Seed of the noises.
    pub seed: u32,
    /// The scene, for a scene-conditioned interaction model
    /// ([`load_scene`](crate::scene::load_scene)).
    pub scene: Option<&'a SceneInput>,
    /// Contact guidance on stage 2 ([`crate::contact_guidance`]) with the hand models the
    /// objective decodes with, or none (the released sampler).
    pub contact_guidance: Option<(
        &'a crate::contact_guidance::ContactGuidanceConfig,
        &'a flowhoi_mano::HandModels,
    )>,
}

/// The embedded demo's inputs: a held-out synthetic sequence's instruction, object and
/// keyframes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoInputs {
    /// The instruction.
    pub text: String,
    /// The object's name in the synthetic dataset.
    pub object_name: String,
    /// The object's vertices (object frame, metres).
    pub vertices: Vec<[f32; 3]>,
    /// Its triangles.
    pub faces: Vec<[u32; 3]>,
    /// The initial state.
    pub state: InitialState,
    /// The held-out sequence these come from.
    pub source: String,
}

impl DemoInputs {
    /// The embedded inputs.
    ///
    /// # Errors
    /// Only if the embedded file was damaged at build time.
    pub fn embedded() -> Result<Self, GenerateError> {
        serde_json::from_str(DEMO_INPUTS).map_err(|e| input("embedded demo inputs", e))
    }

    /// The object mesh.
    ///
    /// # Errors
    /// [`GenerateError::Repr`] for a degenerate mesh.
    pub fn object(&self) -> Result<ObjectMesh, GenerateError> {
        let v = self
            .vertices
            .iter()
            .map(|p| Point3::new(p[0], p[1], p[2]))
            .collect();
        Ok(ObjectMesh::new(v, self.faces.clone())?)
    }
}

/// Where the embedded demo's assets live in a checkout (`crates/flowhoi/assets/demo`).
pub fn demo_asset_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/demo")
}

/// The transition frame of the two-stage layout.
pub const TRANSITION: usize = TRANSITION_FRAME;

/// The sampler configuration for models trained by `flowhoi train` (the embedded demo
/// included): [`GenerationConfig::paper`] with the grasp prefix inpainted through the last
/// step (`impute_until_interaction = 1`). The trainer always shows the interaction model a
/// clean prefix and puts no loss on it (paper Eq. 13), so its own prefix predictions are
/// untrained; the paper's `τ < 0.9` cut-off would let them replace the generated grasp in the
/// final steps. Released checkpoints keep [`GenerationConfig::paper`] or
/// [`GenerationConfig::released`].
pub fn trained_config() -> GenerationConfig {
    GenerationConfig {
        impute_until_interaction: 1.0,
        ..GenerationConfig::paper()
    }
}

pub use crate::job::{
    DatasetJob, JobOptions, JobOutput, RetargetTarget, START_DRIFT_WARN_M, Sampler, hand_targets,
    run_job, run_job_with_progress,
};

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn released_pair() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/released_pair")
    }

    /// Copies a stage directory's files into `to` (created).
    fn copy_stage(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }

    fn tiny_t5() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../text/tests/fixtures/tiny-t5")
    }

    /// The demo pair on both paths: the path is chosen when the generator is made, can be
    /// switched, is reported, and both give the same sequences to the sampler's rounding.
    #[test]
    fn the_generator_runs_the_path_it_reports_and_both_paths_agree() {
        let mut g = Generator::demo().unwrap();
        assert_eq!(g.execution(), Execution::auto(&Device::default()));
        let inputs = DemoInputs::embedded().unwrap();
        let mesh = inputs.object().unwrap();
        let request = Request {
            text: "lift the mug",
            object: &mesh,
            state: &inputs.state,
            batch: 1,
            seed: 5,
            scene: None,
            contact_guidance: None,
        };
        let config = GenerationConfig {
            steps: 4,
            ..trained_config()
        };
        g.set_execution(Execution::Burn).unwrap();
        let burn = g.generate(&request, &config).unwrap();
        if !Execution::host_available() {
            let e = g.set_execution(Execution::Host).unwrap_err();
            assert!(e.to_string().contains("host execution path"), "{e}");
            assert_eq!(g.execution(), Execution::Burn);
            return;
        }
        g.set_execution(Execution::Host).unwrap();
        assert_eq!(g.execution(), Execution::Host);
        let host = g.generate(&request, &config).unwrap();
        assert_eq!(
            host,
            g.generate(&request, &config).unwrap(),
            "deterministic"
        );
        assert_ne!(host, burn, "the host path ran");
        for (h, b) in host.iter().zip(&burn) {
            let err = h
                .as_slice()
                .iter()
                .zip(b.as_slice())
                .map(|(x, y)| (x - y).abs() / (1.0 + y.abs()))
                .fold(0.0f32, f32::max);
            assert!(err < 1e-3, "host vs burn: {err}");
        }
    }

    /// Contact guidance acts on either path: on each, the guided sample differs from the
    /// unguided one and repeats itself, and the two paths' guided samples agree far more
    /// closely than guidance moves them.
    #[test]
    fn contact_guidance_runs_on_both_paths() {
        let mut g = Generator::demo().unwrap();
        let inputs = DemoInputs::embedded().unwrap();
        let mesh = inputs.object().unwrap();
        let hands = flowhoi_mano::HandModels::embedded();
        let guidance = crate::contact_guidance::ContactGuidanceConfig::default();
        // Ten steps: t = 0.7, 0.8 and 0.9 fall in the guidance window [0.7, 0.98].
        let config = GenerationConfig {
            steps: 10,
            ..trained_config()
        };
        let mut paths = vec![Execution::Burn];
        if Execution::host_available() {
            paths.push(Execution::Host);
        }
        let max_diff = |a: &HoiSequence, b: &HoiSequence| {
            a.as_slice()
                .iter()
                .zip(b.as_slice())
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max)
        };
        let mut guided_by_path = Vec::new();
        for path in paths {
            g.set_execution(path).unwrap();
            let run = |guided: bool| {
                let request = Request {
                    text: "lift the mug",
                    object: &mesh,
                    state: &inputs.state,
                    batch: 1,
                    seed: 3,
                    scene: None,
                    contact_guidance: guided.then_some((&guidance, &hands)),
                };
                g.generate(&request, &config).unwrap().remove(0)
            };
            let plain = run(false);
            let guided = run(true);
            assert_eq!(guided, run(true), "{path:?}: deterministic");
            let moved = max_diff(&guided, &plain);
            assert!(
                moved > 1e-2,
                "{path:?}: guidance moved the sample by {moved}"
            );
            guided_by_path.push((guided, moved));
        }
        if let [(burn, moved), (host, _)] = &guided_by_path[..] {
            let apart = max_diff(burn, host);
            assert!(
                apart < 0.01 * moved,
                "host vs burn {apart}, guidance {moved}"
            );
        }
    }

    /// The released layout (args.json, `model*.pt`, Mean/Std, a flan-t5 directory) end to end:
    /// the weights arrive unchanged, both configurations generate, and the same seed repeats.
    #[test]
    fn a_released_checkpoint_pair_loads_and_generates() {
        let err = Generator::from_dir(&released_pair(), None).unwrap_err();
        assert!(err.to_string().contains("`text_encoder`"), "{err}");

        let g = Generator::from_dir(&released_pair(), Some(&tiny_t5())).unwrap();
        assert!(
            g.grasp.source.ends_with("model000000300.pt"),
            "{}",
            g.grasp.source
        );
        let (gc, ic) = (&g.grasp.model.config, g.interaction.model.config());
        assert_eq!(
            (gc.n_feats, gc.use_pose_cond, gc.use_bps),
            (108, false, false)
        );
        assert_eq!(
            (ic.n_feats, ic.use_pose_cond, ic.grasp_frame),
            (117, true, 49)
        );
        assert_eq!((gc.text_dim, ic.text_dim), (64, 64));
        // A tensor the fixture script copied from the official interaction fixture.
        let official = WeightMap::from_safetensors(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../tests/fixtures/flowhoi-official/A_base_dit/weights.safetensors"),
        )
        .unwrap();
        let key = "seqTransEncoder.layers.1.adaLN_modulation.1.weight";
        let loaded = g.interaction.model.to_weights("loaded").unwrap();
        assert_eq!(loaded.get(key).unwrap(), official.get(key).unwrap());

        let inputs = DemoInputs::embedded().unwrap();
        let mesh = inputs.object().unwrap();
        let request = Request {
            text: "lift the mug",
            object: &mesh,
            state: &inputs.state,
            batch: 2,
            seed: 3,
            scene: None,
            contact_guidance: None,
        };
        for base in [GenerationConfig::released(), GenerationConfig::paper()] {
            let config = GenerationConfig { steps: 3, ..base };
            let a = g.generate(&request, &config).unwrap();
            assert_eq!(a.len(), 2);
            for s in &a {
                assert_eq!((s.frames(), s.layout().dim()), (200, 117));
                assert!(s.as_slice().iter().all(|v| v.is_finite()));
            }
            assert_ne!(
                a[0].as_slice(),
                a[1].as_slice(),
                "two samples of a batch differ"
            );
            assert_eq!(a, g.generate(&request, &config).unwrap());
        }
    }

    /// A released scene interaction model (`dit_version = "scene"`, point fusion and
    /// occupancy ViT) beside a released grasp model: it loads from args.json + .pt, takes a
    /// scene of point features, and the scene changes the motion; bad scenes are errors.
    #[test]
    fn a_released_scene_model_generates_in_a_scene() {
        use flowhoi_scene_tokens::features::PointFeatures;
        let dir = tempfile::tempdir().unwrap();
        let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
        copy_stage(
            &fixtures.join("released_pair/grasp"),
            &dir.path().join("grasp"),
        );
        copy_stage(
            &fixtures.join("released_scene/interaction"),
            &dir.path().join("interaction"),
        );
        let g = Generator::from_dir(dir.path(), Some(&tiny_t5())).unwrap();
        let c = g.interaction.model.scene_config().unwrap().clone();
        let (f, v) = (c.fusion.unwrap(), c.vit.unwrap());
        assert_eq!(
            (f.spatial_dim, f.semantic_dim, f.latents, f.perceiver_layers),
            (12, 10, 4, 2)
        );
        assert_eq!((v.image_size, v.patch_size, v.channels), (8, 2, 3));
        // The weights arrive unchanged (a scene tensor of the official fixture).
        let official = WeightMap::from_safetensors(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../tests/fixtures/flowhoi-official/C_scene_dit/weights.safetensors"),
        )
        .unwrap();
        let loaded = g.interaction.model.to_weights("loaded").unwrap();
        for key in [
            "scene_fusion.gate",
            "scene_encoder.latent_queries",
            "embed_scene_global.vit.cls_token",
        ] {
            assert_eq!(
                loaded.get(key).unwrap(),
                official.get(key).unwrap(),
                "{key}"
            );
        }

        // A scene of 40 points with 12 + 10 features, in world coordinates.
        let inputs = DemoInputs::embedded().unwrap();
        let anchor: [f32; 3] = inputs.state.anchor().into();
        let n = 40;
        let coords: Vec<[f32; 3]> = (0..n)
            .map(|i| {
                let a = i as f32 * 0.4;
                [
                    anchor[0] + 0.5 * a.cos(),
                    anchor[1] + 0.5 * a.sin(),
                    anchor[2] - 0.1,
                ]
            })
            .collect();
        let spatial: Vec<f32> = (0..n * 12).map(|k| ((k * 7) % 13) as f32 / 13.0).collect();
        let semantic: Vec<f32> = (0..n * 10).map(|k| ((k * 5) % 11) as f32 / 11.0).collect();
        let features = PointFeatures::from_arrays(coords, spatial, 12, semantic, 10).unwrap();
        let path = dir.path().join("scene.safetensors");
        features.write_safetensors(&path).unwrap();
        let scene = crate::scene::load_scene(&path, anchor, &c).unwrap();
        let (grid, shape) = scene.occupancy.clone().unwrap();
        assert_eq!(shape, [3, 8, 8]);
        assert!(grid.iter().any(|&x| x > 0.0), "the points fill some cells");
        let p = scene.points.as_ref().unwrap();
        assert!(
            (p.coords[0][2] + 0.1).abs() < 1e-6,
            "the anchor is subtracted"
        );

        let mesh = inputs.object().unwrap();
        let mut request = Request {
            text: "lift the mug",
            object: &mesh,
            state: &inputs.state,
            batch: 2,
            seed: 3,
            scene: Some(&scene),
            contact_guidance: None,
        };
        let config = GenerationConfig {
            steps: 3,
            ..GenerationConfig::paper()
        };
        let with_scene = g.generate(&request, &config).unwrap();
        assert_eq!(with_scene.len(), 2);
        assert!(with_scene[0].as_slice().iter().all(|v| v.is_finite()));
        assert_eq!(with_scene, g.generate(&request, &config).unwrap());
        request.scene = None;
        let without = g.generate(&request, &config).unwrap();
        assert_ne!(
            without[0].as_slice(),
            with_scene[0].as_slice(),
            "the scene matters"
        );

        // Bad scenes.
        let err = |p: &Path| {
            crate::scene::load_scene(p, anchor, &c)
                .unwrap_err()
                .to_string()
        };
        let ply = dir.path().join("room.ply");
        flowhoi_scene_tokens::ply::write_splats_ply(
            &ply,
            &flowhoi_scene_tokens::ply::GaussianSplats {
                positions: vec![[0.0; 3]],
                opacity_logits: vec![0.0],
                log_scales: vec![[0.0; 3]],
                rotations: vec![[1.0, 0.0, 0.0, 0.0]],
                sh_dc: vec![[0.0; 3]],
                ..Default::default()
            },
        )
        .unwrap();
        let e = err(&ply);
        assert!(
            e.contains("room.ply") && e.contains("bundle directory"),
            "{e}"
        );
        let e = err(&dir.path().join("missing.safetensors"));
        assert!(e.contains("no such file"), "{e}");
        let txt = dir.path().join("scene.txt");
        std::fs::write(&txt, "not a scene").unwrap();
        let e = err(&txt);
        assert!(e.contains("expected a bundle directory"), "{e}");
        let narrow =
            PointFeatures::from_arrays(vec![[0.0; 3]], vec![0.0; 8], 8, vec![0.0; 3], 3).unwrap();
        let path8 = dir.path().join("narrow.safetensors");
        narrow.write_safetensors(&path8).unwrap();
        let e = err(&path8);
        assert!(e.contains("8-D geometric") && e.contains("12-D"), "{e}");
        // A base model refuses a scene.
        let demo = Generator::demo().unwrap();
        request.scene = Some(&scene);
        let e = demo.generate(&request, &config).unwrap_err().to_string();
        assert!(e.contains("not scene-conditioned"), "{e}");
    }

    /// The job reports every Euler step of both stages, then every sequence written, in
    /// order within each stage and ending at its total.
    #[test]
    fn the_job_reports_its_progress() {
        use crate::preset::SamplerSettings;
        let dir = tempfile::tempdir().unwrap();
        let seen = std::sync::Mutex::new(Vec::new());
        let progress = |stage: &str, done: usize, total: usize| {
            seen.lock().unwrap().push((stage.to_string(), done, total));
        };
        let o = run_job_with_progress(
            &JobOptions {
                sampler: Sampler::Settings(SamplerSettings {
                    steps: Some(3),
                    ..SamplerSettings::default()
                }),
                batch: 2,
                out: dir.path().join("out"),
                ..JobOptions::default()
            },
            &progress,
        )
        .unwrap();
        assert_eq!(o.files.len(), 2);
        let seen = seen.into_inner().unwrap();
        for (stage, total) in [("sampling", 6), ("writing", 2)] {
            let done: Vec<usize> = seen
                .iter()
                .filter(|r| r.0 == stage)
                .map(|r| {
                    assert_eq!(r.2, total, "{stage}");
                    r.1
                })
                .collect();
            assert_eq!(done, (0..=total).collect::<Vec<_>>(), "{stage}");
        }
    }

    /// With several `.pt` files beside args.json, the latest step is loaded.
    #[test]
    fn the_latest_released_checkpoint_is_loaded() {
        let dir = tempfile::tempdir().unwrap();
        for stage in ["grasp", "interaction"] {
            copy_stage(&released_pair().join(stage), &dir.path().join(stage));
        }
        let grasp = dir.path().join("grasp");
        std::fs::write(grasp.join("model000000100.pt"), b"an older, damaged file").unwrap();
        let g = Generator::from_dir(dir.path(), Some(&tiny_t5())).unwrap();
        assert!(g.grasp.source.ends_with("model000000300.pt"));
        std::fs::write(grasp.join("model000001000.pt"), b"a newer, damaged file").unwrap();
        let err = Generator::from_dir(dir.path(), Some(&tiny_t5())).unwrap_err();
        assert!(err.to_string().contains("model000001000.pt"), "{err}");
    }

    /// What the README's contact sheet shows: the embedded demo grasps the mug and carries it.
    /// Over frames 50..141 (after the transition; the synthetic data carries the object
    /// rigidly there) the mug moves by more than 10 cm, and on average it stays within
    /// 10.5 cm of where it sat in the grasping hand at the transition
    /// ([`crate::eval::carry_drift`]; the data: 0; the embedded models before 2026-12-20:
    /// 12.4 cm on this input, 9.0 cm now; 50 steps give the same).
    #[test]
    fn the_embedded_demo_carries_the_object() {
        let generator = Generator::demo().unwrap();
        let inputs = DemoInputs::embedded().unwrap();
        let object = inputs.object().unwrap();
        let request = Request {
            text: &inputs.text,
            object: &object,
            state: &inputs.state,
            batch: 1,
            seed: 0,
            scene: None,
            contact_guidance: None,
        };
        let config = GenerationConfig {
            steps: 12,
            ..trained_config()
        };
        let canonical = generator.generate(&request, &config).unwrap().remove(0);
        let world = inputs.state.to_world(&canonical);
        let at = |t: usize| world.frame(t).unwrap().object_translation().unwrap();
        let travel = (50..141)
            .map(|t| (at(t) - at(49)).norm())
            .fold(0.0, f32::max);
        let drift = crate::eval::carry_drift("demo", &world, 49, 50..141).unwrap();
        assert!(
            travel > 0.10 && drift < 0.105,
            "the mug moves {travel} m and drifts {drift} m in the hand"
        );
    }
}
