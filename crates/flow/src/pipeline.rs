//! The two-stage generation of the released sampler (spec §5; paper Sec. IV-C): stage 1 grasps
//! (108-D, 50 frames, keyframes 0 and 49), stage 2 manipulates (117-D, `T₂` frames) with the
//! grasp as prefix, then un-normalisation and post-processing into `HoiSequence`s.
//!
//! Two configurations: [`GenerationConfig::released`] (the demo: keyframe guidance on,
//! inpainting off, CFG 1) and [`GenerationConfig::paper`] (clean-target inpainting of the grasp
//! prefix for `τ ≤ 0.9`, the transition frame clamped at every step, CFG 2.5).

use burn::tensor::{Device, Tensor, TensorData};
use flowhoi_hoi_repr::normalize::{Normalizer, ProjectionUse};
use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;
use flowhoi_hoi_repr::{FrameLayout, HoiSequence};

use crate::dit::{
    DitInput, EncodedScene, EncodedText, Execution, HoiDit, HostDit, HostScene, HostSceneDit,
    HostText, SceneHoiDit,
};
use crate::error::{Error, Result};
use crate::sampler::{
    Constraints, EulerSampler, FrameClamp, GuidanceLoss, InpaintPhase, Inpainting,
    KeyframeGuidance, StepRecord, XPredictor,
};

/// Frames of the grasp stage, `N_g`.
pub const GRASP_FRAMES: usize = 50;
/// The transition frame `t_g = N_g − 1`.
pub const TRANSITION_FRAME: usize = GRASP_FRAMES - 1;
/// The two stages' frame layouts: stage 1 generates the hand part of stage 2's frame.
const GRASP_LAYOUT: &FrameLayout = &FrameLayout::GRASP_108;
const FULL_LAYOUT: &FrameLayout = &FrameLayout::GRAB_117;

/// How the grasp prefix is inpainted into stage 2 (and the keyframes into stage 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InpaintStyle {
    /// The released code: the target noised to the current time with a fixed noise.
    Noised,
    /// The paper's Eq. 11: the clean target.
    Clean,
}

/// Options of a two-stage run.
///
/// # Example
/// ```
/// use flowhoi_flow::pipeline::GenerationConfig;
/// let r = GenerationConfig::released();
/// assert!(r.guidance.is_some() && r.inpainting.is_none() && r.interaction_cfg == 1.0);
/// let p = GenerationConfig::paper();
/// assert!(p.clamp_transition && p.interaction_cfg == 2.5);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct GenerationConfig {
    /// Euler steps per stage (50).
    pub steps: usize,
    /// `σ_min` of the path (1e-4).
    pub sigma_min: f64,
    /// Keyframe guidance `(λ, loss)`, or none.
    pub guidance: Option<(f32, GuidanceLoss)>,
    /// `cond_until`: guidance cut-off and the stage-1 second inpainting threshold (0.98).
    pub cond_until: f64,
    /// Inpainting, or none.
    pub inpainting: Option<InpaintStyle>,
    /// Stage-1 inpainting threshold (0.9).
    pub impute_until_grasp: f64,
    /// Stage-2 inpainting threshold (0.9).
    pub impute_until_interaction: f64,
    /// CFG scale of stage 1.
    pub grasp_cfg: f32,
    /// CFG scale of stage 2.
    pub interaction_cfg: f32,
    /// Clamp stage 2's transition frame to the generated grasp at every step.
    pub clamp_transition: bool,
    /// Frames of stage 2, `T₂` (50..=200).
    pub interaction_frames: usize,
}

impl GenerationConfig {
    /// The released demo configuration (`--guidance`, no `--inpainting`, `guidance_param` 1).
    pub fn released() -> Self {
        GenerationConfig {
            steps: 50,
            sigma_min: 1e-4,
            guidance: Some((10.0, GuidanceLoss::Mse)),
            cond_until: 0.98,
            inpainting: None,
            impute_until_grasp: 0.9,
            impute_until_interaction: 0.9,
            grasp_cfg: 1.0,
            interaction_cfg: 1.0,
            clamp_transition: false,
            interaction_frames: 200,
        }
    }

    /// The paper's configuration (Sec. IV-C and V-B): clean-target inpainting of the grasp
    /// prefix for `τ ≤ 0.9`, the transition state clamped, CFG 2.5, no keyframe guidance.
    pub fn paper() -> Self {
        GenerationConfig {
            guidance: None,
            inpainting: Some(InpaintStyle::Clean),
            grasp_cfg: 2.5,
            interaction_cfg: 2.5,
            clamp_transition: true,
            ..GenerationConfig::released()
        }
    }
}

/// The keyframes of a request: per sample frame 0 (initial hands and object) and frame 49
/// (the grasp keyframe; its hand part is what stage 1 reaches), physical, `[batch, 2, 117]`.
///
/// The released sampler does not use a dataset's frames as they are stored: it takes its
/// ground-truth keyframes from the normalised batch, un-normalised again (spec §5.2,
/// `Inv_I(Tf_I(raw))`). [`Keyframes::Raw`] makes the pipeline do that round trip
/// ([`Normalizer::round_trip`] with the interaction transform), so that frames read from a
/// dataset land where the released pipeline's do; without a projection it moves them by
/// float32 rounding, with the shipped projection by up to ~5e-4.
#[derive(Debug, Clone)]
pub enum Keyframes {
    /// Frames as a dataset stores them (an `.npy` row, an initial-state file): round-tripped
    /// through the interaction transform first.
    Raw(Tensor<3>),
    /// Frames that already went through that round trip (or are wanted exactly as given):
    /// used as they are.
    RoundTripped(Tensor<3>),
}

impl Keyframes {
    fn tensor(&self) -> &Tensor<3> {
        match self {
            Keyframes::Raw(t) | Keyframes::RoundTripped(t) => t,
        }
    }
}

/// Conditioning of one batch.
#[derive(Debug, Clone)]
pub struct GenerationRequest<'a> {
    /// The keyframes, `[batch, 2, 117]`.
    pub keyframes: Keyframes,
    /// Grasp caption, encoded by the grasp model (conditional and unconditional).
    pub grasp_text: (&'a EncodedText, &'a EncodedText),
    /// Interaction caption, encoded by the interaction model.
    pub interaction_text: (&'a EncodedText, &'a EncodedText),
    /// Object BPS, `[batch, bps_dim]`.
    pub bps: Tensor<2>,
    /// A guidance term on stage 2's `x̂₁` ([`crate::sampler::SampleGuidance`]; the facade's
    /// contact guidance), or none.
    pub interaction_guidance: Option<&'a dyn crate::sampler::SampleGuidance>,
}

/// The random inputs of a run: the initial noises, and the fixed inpainting noises that only
/// [`InpaintStyle::Noised`] uses.
#[derive(Debug, Clone)]
pub struct GenerationNoise {
    /// Stage-1 `x₀`, `[batch, 50, 108]`.
    pub grasp: Tensor<3>,
    /// Stage-1 inpainting noises (phase 1, phase 2), `[batch, 50, 108]` each.
    pub grasp_inpaint: Option<(Tensor<3>, Tensor<3>)>,
    /// Stage-2 `x₀`, `[batch, T₂, 117]`.
    pub interaction: Tensor<3>,
    /// Stage-2 inpainting noise, `[batch, T₂, 117]`.
    pub interaction_inpaint: Option<Tensor<3>>,
}

fn normal(rng: &mut LegacyRandomState, shape: [usize; 3], device: &Device) -> Tensor<3> {
    let n = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.standard_normal() as f32).collect();
    Tensor::from_data(TensorData::new(v, shape), device)
}

impl GenerationNoise {
    /// The initial noises alone: enough for every configuration but noised inpainting.
    pub fn new(grasp: Tensor<3>, interaction: Tensor<3>) -> Self {
        GenerationNoise {
            grasp,
            grasp_inpaint: None,
            interaction,
            interaction_inpaint: None,
        }
    }

    /// Standard normal noises from a seed, identical on every backend (drawn on the CPU with
    /// numpy's legacy generator, in field order). All four are drawn, so that a seed gives
    /// the same `x₀` whichever phases are on.
    pub fn from_seed(seed: u32, batch: usize, interaction_frames: usize, device: &Device) -> Self {
        let mut rng = LegacyRandomState::new(seed);
        let g = [batch, GRASP_FRAMES, GRASP_LAYOUT.dim()];
        let i = [batch, interaction_frames, FULL_LAYOUT.dim()];
        GenerationNoise {
            grasp: normal(&mut rng, g, device),
            grasp_inpaint: Some((normal(&mut rng, g, device), normal(&mut rng, g, device))),
            interaction: normal(&mut rng, i, device),
            interaction_inpaint: Some(normal(&mut rng, i, device)),
        }
    }
}

/// Which stage a recorded value belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Stage 1, the grasp (108-D, 50 frames).
    Grasp,
    /// Stage 2, the manipulation (117-D, `T₂` frames).
    Interaction,
}

/// Observes a run of [`generate_recorded`]: each stage's constraints (targets, masks, the
/// clamped state, `x_start`) before its first step, and every Euler step. All values are in
/// the model's (normalised) space, as the sampler sees them.
pub trait GenerationRecorder {
    /// A stage's constraints and the model's `x_start` (stage 2 with pose conditioning).
    fn constraints(
        &mut self,
        stage: Stage,
        constraints: &Constraints<'_>,
        x_start: Option<&Tensor<3>>,
    ) {
        let _ = (stage, constraints, x_start);
    }

    /// One Euler step (`index` from 0) of a stage.
    fn step(&mut self, stage: Stage, index: usize, record: &StepRecord) {
        let _ = (stage, index, record);
    }
}

/// A recorder that keeps everything: per stage the guidance target and mask, the inpainting
/// phases' targets and masks, the clamped state, `x_start`, and every step's record.
///
/// # Example
/// ```no_run
/// # fn run(grasp: &flowhoi_flow::dit::HoiDit, inter: &flowhoi_flow::dit::HoiDit,
/// #        tg: &flowhoi_hoi_repr::normalize::Normalizer, ti: &flowhoi_hoi_repr::normalize::Normalizer,
/// #        req: &flowhoi_flow::pipeline::GenerationRequest<'_>,
/// #        noise: &flowhoi_flow::pipeline::GenerationNoise) -> flowhoi_flow::Result<()> {
/// use flowhoi_flow::pipeline::{GenerationConfig, GenerationTrace, Stage, generate_recorded};
/// let mut trace = GenerationTrace::default();
/// generate_recorded(grasp, inter, tg, ti, &GenerationConfig::paper(), req, noise, &mut trace)?;
/// let stage2 = trace.stage(Stage::Interaction);
/// println!("{} steps, inpainting target {:?}", stage2.steps.len(), stage2.inpainting[0].0.dims());
/// # Ok(()) }
/// ```
#[derive(Debug, Clone, Default)]
pub struct GenerationTrace {
    /// Stage 1.
    pub grasp: StageTrace,
    /// Stage 2.
    pub interaction: StageTrace,
}

/// One stage of a [`GenerationTrace`].
#[derive(Debug, Clone, Default)]
pub struct StageTrace {
    /// Keyframe guidance `(target, mask)` (physical target), if on.
    pub guidance: Option<(Tensor<3>, Tensor<3>)>,
    /// Inpainting phases `(target, mask, until)`: one, or two for stage 1; empty if off.
    pub inpainting: Vec<(Tensor<3>, Tensor<3>, f64)>,
    /// The clamped frame and its state, if on.
    pub clamp: Option<(usize, Tensor<3>)>,
    /// The model's `x_start`, if it takes one.
    pub x_start: Option<Tensor<3>>,
    /// Every Euler step, in order.
    pub steps: Vec<StepRecord>,
}

impl GenerationTrace {
    /// The trace of `stage`.
    pub fn stage(&self, stage: Stage) -> &StageTrace {
        match stage {
            Stage::Grasp => &self.grasp,
            Stage::Interaction => &self.interaction,
        }
    }

    fn stage_mut(&mut self, stage: Stage) -> &mut StageTrace {
        match stage {
            Stage::Grasp => &mut self.grasp,
            Stage::Interaction => &mut self.interaction,
        }
    }
}

impl GenerationRecorder for GenerationTrace {
    fn constraints(
        &mut self,
        stage: Stage,
        constraints: &Constraints<'_>,
        x_start: Option<&Tensor<3>>,
    ) {
        let s = self.stage_mut(stage);
        s.guidance = constraints
            .guidance
            .map(|g| (g.target.clone(), g.mask.clone()));
        s.inpainting = constraints
            .inpainting
            .map(|i| {
                std::iter::once(&i.first)
                    .chain(i.second.as_ref())
                    .map(|(p, until)| (p.target.clone(), p.mask.clone(), *until))
                    .collect()
            })
            .unwrap_or_default();
        s.clamp = constraints.clamp.map(|c| (c.frame, c.state.clone()));
        s.x_start = x_start.cloned();
        s.steps.clear();
    }

    fn step(&mut self, stage: Stage, _index: usize, record: &StepRecord) {
        self.stage_mut(stage).steps.push(record.clone());
    }
}

/// A recorder that keeps nothing (what [`generate`] uses).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoRecorder;

impl GenerationRecorder for NoRecorder {}

/// What a run produced.
#[derive(Debug, Clone)]
pub struct GenerationOutput {
    /// Stage-1 grasps, physical, 108-D × 50 frames, per sample.
    pub grasp: Vec<HoiSequence>,
    /// The final interactions, physical, 117-D × `T₂` frames, hand orientations
    /// re-orthonormalised (spec §5.7), per sample.
    pub interaction: Vec<HoiSequence>,
    /// The path each stage ran on (grasp, interaction).
    pub execution: [Execution; 2],
}

/// A stage's network, and so the path it runs on: a burn model ([`Execution::Burn`]), or one
/// compiled for the host CPU ([`Execution::Host`], [`HoiDit::compile_host`]). The base HOIDiT
/// serves both stages; the scene model (the HOT3D variant, spec §3) the interaction stage,
/// with its encoded scene.
#[derive(Debug, Clone, Copy)]
pub enum StageNetwork<'a> {
    /// The base HOIDiT, on burn.
    Base(&'a HoiDit),
    /// The scene-conditioned HOIDiT and the scene it attends to (encode it once with
    /// [`SceneHoiDit::encode_scene`]), on burn.
    Scene(&'a SceneHoiDit, &'a EncodedScene),
    /// The base HOIDiT compiled for the host.
    Host(&'a HostDit),
    /// The scene HOIDiT compiled for the host, and the scene its burn model encoded.
    HostScene(&'a HostSceneDit, &'a EncodedScene),
}

/// The earlier name of [`StageNetwork`], when only stage 2 could be chosen.
pub type InteractionModel<'a> = StageNetwork<'a>;

impl<'a> From<&'a HoiDit> for StageNetwork<'a> {
    fn from(m: &'a HoiDit) -> Self {
        StageNetwork::Base(m)
    }
}

impl<'a> From<&'a HostDit> for StageNetwork<'a> {
    fn from(m: &'a HostDit) -> Self {
        StageNetwork::Host(m)
    }
}

impl StageNetwork<'_> {
    fn use_pose_cond(&self) -> bool {
        match self {
            StageNetwork::Base(m) => m.config.use_pose_cond,
            StageNetwork::Scene(m, _) => m.config.base.use_pose_cond,
            StageNetwork::Host(m) => m.config().use_pose_cond,
            StageNetwork::HostScene(m, _) => m.trunk().config().use_pose_cond,
        }
    }

    /// The path this network runs on.
    pub fn execution(&self) -> Execution {
        match self {
            StageNetwork::Base(_) | StageNetwork::Scene(..) => Execution::Burn,
            StageNetwork::Host(_) | StageNetwork::HostScene(..) => Execution::Host,
        }
    }
}

/// A stage's network with its conditioning in the form its path reads: the host models'
/// text and scene are read back once per stage, not per step.
enum Prepared<'a> {
    Burn(StageNetwork<'a>),
    Host(&'a HostDit, [HostText; 2]),
    HostScene(&'a HostSceneDit, [HostText; 2], HostScene),
}

impl<'a> Prepared<'a> {
    fn new(net: StageNetwork<'a>, text: (&EncodedText, &EncodedText)) -> Result<Self> {
        Ok(match net {
            StageNetwork::Base(_) | StageNetwork::Scene(..) => Prepared::Burn(net),
            StageNetwork::Host(m) => {
                Prepared::Host(m, [m.prepare_text(text.0)?, m.prepare_text(text.1)?])
            }
            StageNetwork::HostScene(m, scene) => Prepared::HostScene(
                m,
                [m.prepare_text(text.0)?, m.prepare_text(text.1)?],
                m.prepare_scene(scene)?,
            ),
        })
    }
}

struct Predictor<'a> {
    model: Prepared<'a>,
    text: (&'a EncodedText, &'a EncodedText),
    x_start: Option<Tensor<3>>,
    bps: Tensor<2>,
    scales: Vec<f32>,
}

impl XPredictor for Predictor<'_> {
    fn predict_x1(&self, x: &Tensor<3>, t: &[f32]) -> Result<Tensor<3>> {
        let mut input = DitInput::new(x.clone(), t.to_vec()).bps(self.bps.clone());
        if let Some(xs) = &self.x_start {
            input = input.x_start(xs.clone());
        }
        let s = &self.scales;
        match &self.model {
            Prepared::Burn(StageNetwork::Base(m)) => {
                m.forward_cfg(&input.text(self.text.0), Some(self.text.1), s)
            }
            Prepared::Burn(StageNetwork::Scene(m, scene)) => {
                m.forward_cfg(&input.text(self.text.0), Some(self.text.1), Some(scene), s)
            }
            Prepared::Host(m, [c, u]) => m.forward_cfg(&input.with_text(Some(c)), Some(u), s),
            Prepared::HostScene(m, [c, u], scene) => {
                m.forward_cfg(&input.with_text(Some(c)), Some(u), Some(scene), s)
            }
            Prepared::Burn(StageNetwork::Host(_) | StageNetwork::HostScene(..)) => {
                Err(Error::InvalidConfig {
                    reason: "a host network was not prepared for the host path".into(),
                })
            }
        }
    }
}

fn values(t: &Tensor<3>) -> Result<Vec<f32>> {
    Ok(crate::weights::raw(t)?.data)
}

fn tensor3(v: Vec<f32>, shape: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(v, shape), device)
}

fn check(what: &str, got: &[usize], expected: &[usize]) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(Error::TensorShape {
            what: what.into(),
            expected: expected.to_vec(),
            got: got.to_vec(),
        })
    }
}

fn norm_err(e: flowhoi_hoi_repr::Error) -> Error {
    Error::InvalidConfig {
        reason: format!("dataset transform: {e}"),
    }
}

/// Runs both stages. Each stage's network is a `&HoiDit`, a `&HostDit` or another
/// [`StageNetwork`] (the scene models, for stage 2); each runs on its own path, reported in
/// [`GenerationOutput::execution`].
///
/// `grasp_transform` is the 108-D grasp dataset transform (its projection is never used,
/// spec §1.5); `interaction_transform` the 117-D interaction transform (with its projection,
/// if the dataset has one). [`Keyframes::Raw`] keyframes are round-tripped through
/// `interaction_transform` first (spec §5.2).
///
/// # Errors
/// [`Error::TensorShape`] for inputs that do not match the batch; [`Error::InvalidConfig`] for
/// transforms of the wrong width, a `T₂` outside `50..=200`, or noised inpainting without its
/// noises; model errors.
pub fn generate<'g, 'm>(
    grasp_model: impl Into<StageNetwork<'g>>,
    interaction_model: impl Into<StageNetwork<'m>>,
    grasp_transform: &Normalizer,
    interaction_transform: &Normalizer,
    config: &GenerationConfig,
    request: &GenerationRequest<'_>,
    noise: &GenerationNoise,
) -> Result<GenerationOutput> {
    generate_recorded(
        grasp_model,
        interaction_model,
        grasp_transform,
        interaction_transform,
        config,
        request,
        noise,
        &mut NoRecorder,
    )
}

/// [`generate`], reporting each stage's constraints and steps to `recorder` (a
/// [`GenerationTrace`] keeps them all).
///
/// # Errors
/// As [`generate`].
#[allow(clippy::too_many_arguments)]
pub fn generate_recorded<'g, 'm>(
    grasp_model: impl Into<StageNetwork<'g>>,
    interaction_model: impl Into<StageNetwork<'m>>,
    grasp_transform: &Normalizer,
    interaction_transform: &Normalizer,
    config: &GenerationConfig,
    request: &GenerationRequest<'_>,
    noise: &GenerationNoise,
    recorder: &mut dyn GenerationRecorder,
) -> Result<GenerationOutput> {
    let grasp_model = grasp_model.into();
    let interaction_model = interaction_model.into();
    let execution = [grasp_model.execution(), interaction_model.execution()];
    let (tg, gd, fd) = (GRASP_FRAMES, GRASP_LAYOUT.dim(), FULL_LAYOUT.dim());
    let [b, two, f] = request.keyframes.tensor().dims();
    check("keyframes", &[two, f], &[2, fd])?;
    let t2 = config.interaction_frames;
    if !(GRASP_FRAMES..=200).contains(&t2) {
        return Err(Error::InvalidConfig {
            reason: format!("interaction_frames {t2} outside 50..=200"),
        });
    }
    if grasp_transform.dim() != gd || interaction_transform.dim() != fd {
        return Err(Error::InvalidConfig {
            reason: format!(
                "transforms must be {gd}-D ({}) and {fd}-D ({})",
                GRASP_LAYOUT.name(),
                FULL_LAYOUT.name()
            ),
        });
    }
    check("grasp noise", &noise.grasp.dims(), &[b, tg, gd])?;
    check("interaction noise", &noise.interaction.dims(), &[b, t2, fd])?;
    let noised = config.inpainting == Some(InpaintStyle::Noised);
    let (grasp_inpaint, interaction_inpaint) =
        match (noised, &noise.grasp_inpaint, &noise.interaction_inpaint) {
            (false, _, _) => (None, None),
            (true, Some((a, c)), Some(d)) => {
                for (what, n, shape) in [
                    ("grasp inpainting noise 1", a, [b, tg, gd]),
                    ("grasp inpainting noise 2", c, [b, tg, gd]),
                    ("interaction inpainting noise", d, [b, t2, fd]),
                ] {
                    check(what, &n.dims(), &shape)?;
                }
                (Some((a, c)), Some(d))
            }
            (true, _, _) => {
                return Err(Error::InvalidConfig {
                    reason: "noised inpainting needs GenerationNoise::grasp_inpaint and \
                         interaction_inpaint (GenerationNoise::from_seed draws them)"
                        .into(),
                });
            }
        };
    let device = request.bps.device();
    let kf = match &request.keyframes {
        Keyframes::Raw(t) => interaction_transform
            .round_trip(&values(t)?)
            .map_err(norm_err)?,
        Keyframes::RoundTripped(t) => values(t)?,
    };
    let kf0 = |s: usize| &kf[s * 2 * fd..s * 2 * fd + fd];
    let kf49 = |s: usize| &kf[s * 2 * fd + fd..(s + 1) * 2 * fd];
    let sampler = EulerSampler::new(config.steps, config.sigma_min)?;

    // Stage 1 references (spec §5.3).
    let mut g1 = vec![0.0f32; b * tg * gd];
    let mut m1 = vec![0.0f32; b * tg * gd];
    let mut r1 = vec![0.0f32; b * tg * gd];
    let mut r2 = vec![0.0f32; b * tg * gd];
    let mut mr2 = vec![0.0f32; b * tg * gd];
    for s in 0..b {
        for fr in 0..tg {
            for j in 0..gd {
                let i = (s * tg + fr) * gd + j;
                let (a, z) = (kf0(s)[j], kf49(s)[j]);
                r1[i] = if fr < TRANSITION_FRAME {
                    a + (z - a) * (fr as f32 / TRANSITION_FRAME as f32)
                } else {
                    z
                };
                if fr == 0 || fr == TRANSITION_FRAME {
                    let v = if fr == 0 { a } else { z };
                    g1[i] = v;
                    r2[i] = v;
                    m1[i] = 1.0;
                    mr2[i] = 1.0;
                }
            }
        }
    }
    let grasp_shape = [b, tg, gd];
    let (mu_g, sd_g) = (
        grasp_transform.mean().to_vec(),
        grasp_transform.std().to_vec(),
    );
    let tf_g = |v: &[f32]| {
        grasp_transform
            .transform(v, ProjectionUse::Off)
            .map_err(norm_err)
    };
    let guidance1 = config.guidance.map(|(scale, loss)| KeyframeGuidance {
        target: tensor3(g1.clone(), grasp_shape, &device),
        mask: tensor3(m1.clone(), grasp_shape, &device),
        mean: mu_g.clone(),
        std: sd_g.clone(),
        scale,
        loss,
        cut_frame: tg,
        stop_from: config.cond_until,
    });
    let inpaint1 = match config.inpainting {
        None => None,
        Some(_) => Some(Inpainting {
            first: (
                InpaintPhase {
                    target: tensor3(tf_g(&r1)?, grasp_shape, &device),
                    mask: tensor3(vec![1.0; b * tg * gd], grasp_shape, &device),
                    noise: grasp_inpaint.map(|n| n.0.clone()),
                },
                config.impute_until_grasp,
            ),
            second: Some((
                InpaintPhase {
                    target: tensor3(tf_g(&r2)?, grasp_shape, &device),
                    mask: tensor3(mr2, grasp_shape, &device),
                    noise: grasp_inpaint.map(|n| n.1.clone()),
                },
                config.cond_until,
            )),
        }),
    };
    let p1 = Predictor {
        model: Prepared::new(grasp_model, request.grasp_text)?,
        text: request.grasp_text,
        x_start: None,
        bps: request.bps.clone(),
        scales: vec![config.grasp_cfg; b],
    };
    let constraints1 = Constraints {
        guidance: guidance1.as_ref(),
        inpainting: inpaint1.as_ref(),
        clamp: None,
        sample: None,
    };
    recorder.constraints(Stage::Grasp, &constraints1, None);
    let mut k = 0;
    let x1 = sampler.sample_recorded(&p1, noise.grasp.clone(), &constraints1, |r| {
        recorder.step(Stage::Grasp, k, &r);
        k += 1;
    })?;
    let s1 = grasp_transform
        .inverse(&values(&x1)?, ProjectionUse::Off)
        .map_err(norm_err)?;

    // Stage 2 (spec §5.5).
    let mut q = vec![0.0f32; b * t2 * fd];
    let mut mq = vec![0.0f32; b * t2 * fd];
    let mut x0c = vec![0.0f32; b * t2 * fd];
    for s in 0..b {
        for fr in 0..tg {
            let dst = (s * t2 + fr) * fd;
            q[dst..dst + gd].copy_from_slice(&s1[(s * tg + fr) * gd..(s * tg + fr + 1) * gd]);
            q[dst + gd..dst + fd].copy_from_slice(&kf0(s)[gd..fd]);
            for m in &mut mq[dst..dst + fd] {
                *m = 1.0;
            }
        }
        x0c[s * t2 * fd..s * t2 * fd + fd].copy_from_slice(kf0(s));
        let at = (s * t2 + TRANSITION_FRAME) * fd;
        x0c[at..at + gd].copy_from_slice(
            &s1[(s * tg + TRANSITION_FRAME) * gd..(s * tg + TRANSITION_FRAME + 1) * gd],
        );
        x0c[at + gd..at + fd].copy_from_slice(&kf0(s)[gd..fd]);
    }
    let inter_shape = [b, t2, fd];
    let tf_i = |v: &[f32]| {
        interaction_transform
            .transform(v, ProjectionUse::Default)
            .map_err(norm_err)
    };
    let q_norm = tf_i(&q)?;
    let (mu_i, sd_i) = (
        interaction_transform.mean().to_vec(),
        interaction_transform.std().to_vec(),
    );
    let mut surrogate = q.clone();
    for row in surrogate.chunks_exact_mut(fd) {
        for v in &mut row[gd..] {
            *v = 0.0;
        }
    }
    let guidance2 = config.guidance.map(|(scale, loss)| KeyframeGuidance {
        target: tensor3(surrogate.clone(), inter_shape, &device),
        mask: tensor3(mq.clone(), inter_shape, &device),
        mean: mu_i.clone(),
        std: sd_i.clone(),
        scale,
        loss,
        cut_frame: t2,
        stop_from: config.cond_until,
    });
    let inpaint2 = config.inpainting.map(|_| Inpainting {
        first: (
            InpaintPhase {
                target: tensor3(q_norm.clone(), inter_shape, &device),
                mask: tensor3(mq.clone(), inter_shape, &device),
                noise: interaction_inpaint.cloned(),
            },
            config.impute_until_interaction,
        ),
        second: None,
    });
    let clamp = config.clamp_transition.then(|| {
        let state: Vec<f32> = (0..b)
            .flat_map(|s| {
                q_norm[(s * t2 + TRANSITION_FRAME) * fd..(s * t2 + TRANSITION_FRAME + 1) * fd]
                    .to_vec()
            })
            .collect();
        FrameClamp {
            frame: TRANSITION_FRAME,
            state: tensor3(state, [b, 1, fd], &device),
        }
    });
    let x_start = interaction_model
        .use_pose_cond()
        .then(|| tf_i(&x0c).map(|v| tensor3(v, inter_shape, &device)))
        .transpose()?;
    let p2 = Predictor {
        model: Prepared::new(interaction_model, request.interaction_text)?,
        text: request.interaction_text,
        x_start,
        bps: request.bps.clone(),
        scales: vec![config.interaction_cfg; b],
    };
    let constraints2 = Constraints {
        guidance: guidance2.as_ref(),
        inpainting: inpaint2.as_ref(),
        clamp: clamp.as_ref(),
        sample: request.interaction_guidance,
    };
    recorder.constraints(Stage::Interaction, &constraints2, p2.x_start.as_ref());
    let mut k = 0;
    let x2 = sampler.sample_recorded(&p2, noise.interaction.clone(), &constraints2, |r| {
        recorder.step(Stage::Interaction, k, &r);
        k += 1;
    })?;
    let p2_phys = interaction_transform
        .inverse(&values(&x2)?, ProjectionUse::Default)
        .map_err(norm_err)?;

    let to_seq = |v: &[f32], layout: &'static FrameLayout| {
        HoiSequence::new(layout, v.to_vec()).map_err(|e| Error::InvalidConfig {
            reason: format!("generated sequence: {e}"),
        })
    };
    let grasp = (0..b)
        .map(|s| to_seq(&s1[s * tg * gd..(s + 1) * tg * gd], GRASP_LAYOUT))
        .collect::<Result<Vec<_>>>()?;
    let interaction = (0..b)
        .map(|s| {
            let mut seq = to_seq(&p2_phys[s * t2 * fd..(s + 1) * t2 * fd], FULL_LAYOUT)?;
            seq.reorthonormalize_hand_orientations();
            Ok(seq)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(GenerationOutput {
        grasp,
        interaction,
        execution,
    })
}
