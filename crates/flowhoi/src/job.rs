//! The main job as the CLI runs it: models, inputs and outputs checked before any work
//! (hand models, ranges, the memory budget, outputs against inputs), then generation for one
//! request or for a dataset's sequences, written in world coordinates. Re-exported from
//! [`crate::generate`].

use std::path::{Path, PathBuf};

use flowhoi_flow::dit::Execution;
use flowhoi_flow::pipeline::{GenerationConfig, GenerationRecorder, Stage, TRANSITION_FRAME};
use flowhoi_flow::sampler::StepRecord;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::progress::{NoProgress, Progress, Ticker};
use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
use flowhoi_mano::hands::{HandModels, HandModelsRecord};

use crate::generate::{
    DemoInputs, GenerateError, Generator, InitialState, Request, input, not_a_scene_model,
};
use crate::mesh::MeshUnit;
use crate::preset::SamplerSettings;

/// Robot hands `--retarget` can target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RetargetTarget {
    /// The Allegro hand (left and right URDFs of `flowhoi-retarget`).
    Allegro,
}

/// The main job's options; [`JobOptions::default`] is the embedded demo.
#[derive(Debug, Clone, PartialEq)]
pub struct JobOptions {
    /// The instruction (the demo's if absent).
    pub text: Option<String>,
    /// An object mesh (`.obj` or `.ply`; the demo's if absent).
    pub object: Option<PathBuf>,
    /// The unit of `object`'s coordinates (metres by default), scaled to metres on load.
    pub mesh_unit: MeshUnit,
    /// A scene for a scene-conditioned interaction model ([`load_scene`](crate::scene::load_scene): a bundle
    /// directory, a `.safetensors` of point features, a `.ply` or a `.npy` occupancy grid).
    pub scene: Option<PathBuf>,
    /// An initial state JSON ([`InitialState`]; the demo's if absent).
    pub init: Option<PathBuf>,
    /// A model pair directory ([`Generator::from_dir`]; the embedded demo if absent).
    pub checkpoint: Option<PathBuf>,
    /// The grasp and interaction models given apart ([`Generator::from_stages`]: `flowhoi
    /// train` run directories as they are), instead of `checkpoint`.
    pub stages: Option<(PathBuf, PathBuf)>,
    /// Generate for a dataset's sequences (their instructions, objects and keyframes),
    /// written under their ids for `eval --generated`, instead of one request.
    pub dataset: Option<DatasetJob>,
    /// A flan-t5 directory.
    pub text_encoder: Option<PathBuf>,
    /// The sampler configuration (by default the models' own preset,
    /// [`Generator::default_mode`]).
    pub sampler: Sampler,
    /// The hand models to decode with; they must be the ones the models were trained with
    /// ([`Generator::check_hands`]). Default: the embedded hand, which the demo was trained
    /// with.
    pub hands: HandModels,
    /// Decode with `hands` even where the model cards record other hand models.
    pub allow_hand_mismatch: bool,
    /// The path the networks run on (`None`: [`Execution::auto`], the compiled host model
    /// where this CPU runs its kernels).
    pub execution: Option<Execution>,
    /// Load and check everything, resolve the sampler configuration, and stop before
    /// sampling: nothing is written.
    pub dry_run: bool,
    /// Replace output files that already exist (otherwise the job refuses before it starts).
    /// Outputs that are inputs are refused either way.
    pub force: bool,
    /// Seed.
    pub seed: u32,
    /// Sequences.
    pub batch: usize,
    /// Also retarget both hands.
    pub retarget: Option<RetargetTarget>,
    /// Refine every generated sequence on the contact objective before writing it
    /// ([`flowhoi_contact::refine()`], in world coordinates): `None` writes the sampler's
    /// output as it is.
    pub refine: Option<flowhoi_contact::ContactConfig>,
    /// Contact guidance during sampling ([`crate::contact_guidance`]), or none.
    pub contact_guidance: Option<crate::contact_guidance::ContactGuidanceConfig>,
    /// Output directory.
    pub out: PathBuf,
}

impl Default for JobOptions {
    fn default() -> Self {
        JobOptions {
            text: None,
            object: None,
            mesh_unit: MeshUnit::M,
            scene: None,
            init: None,
            checkpoint: None,
            stages: None,
            dataset: None,
            text_encoder: None,
            sampler: Sampler::default(),
            hands: HandModels::embedded(),
            allow_hand_mismatch: false,
            execution: None,
            dry_run: false,
            force: false,
            seed: 0,
            batch: 1,
            retarget: None,
            refine: None,
            contact_guidance: None,
            out: PathBuf::from("target/generate"),
        }
    }
}

/// The dataset sequences a job generates for.
///
/// Sequence `k` of the selection (before sharding) draws its noise from seed `seed + k`, so
/// the shards `0/N .. N-1/N` of a job write exactly the files of the unsharded job.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetJob {
    /// The dataset directory.
    pub dir: PathBuf,
    /// The sequences: a split's part or all, at most a limit, a shard.
    pub selection: flowhoi_data::dataset::Selection,
}

/// How a job chooses its sampler configuration.
#[derive(Debug, Clone, PartialEq)]
pub enum Sampler {
    /// A preset and flags over it ([`SamplerSettings::resolve`] with the models' own preset).
    Settings(SamplerSettings),
    /// Exactly this configuration.
    Config(GenerationConfig),
}

impl Default for Sampler {
    /// The models' own preset, no flags.
    fn default() -> Self {
        Sampler::Settings(SamplerSettings::default())
    }
}

/// The files one job wrote, per sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct JobOutput {
    /// The sampler configuration the job ran (or, for a dry run, would run).
    pub config: GenerationConfig,
    /// The hand models it decoded with.
    pub hands: HandModelsRecord,
    /// The path the networks ran on (or, for a dry run, would run on).
    pub execution: Execution,
    /// What the job corrected or doubts about its inputs (re-orthonormalised rotations, an
    /// object size that suggests other units, a CFG scale far outside the trained range).
    pub warnings: Vec<String>,
    /// `.npz` (117-D sequence and decoded MANO parameters), `.glb`, contact-sheet `.png`.
    pub files: Vec<flowhoi_export::Outputs>,
    /// Retargeted joint trajectories (`_allegro_left.npz`, `_allegro_right.npz`) per sequence.
    pub retargeted: Vec<[PathBuf; 2]>,
    /// The instruction used.
    pub text: String,
    /// Seconds spent sampling.
    pub sampling_seconds: f64,
    /// Per written sequence, what the contact refinement did (empty without
    /// [`JobOptions::refine`]).
    pub refined: Vec<(String, flowhoi_contact::RefineReport)>,
}

/// Runs the main job: loads the models and inputs (everything is checked before any file is
/// written, the hand models against the model cards included), generates, and writes per
/// sequence, in world coordinates, `<out>/sequence_<k>.npz`, `.glb` and `_sheet.png` (and the
/// retargeted trajectories), decoded with [`JobOptions::hands`].
///
/// # Errors
/// [`GenerateError::Input`] naming the file or option at fault; model and sampler errors;
/// export errors as [`GenerateError::Input`] naming the output.
pub fn run_job(opts: &JobOptions) -> Result<JobOutput, GenerateError> {
    run_job_with_progress(opts, &NoProgress)
}

/// [`run_job`], reporting to `progress` each sampler step (stage `"sampling"`: the Euler steps
/// of both stages over all requests) and each sequence written (stage `"writing"`).
///
/// # Errors
/// As [`run_job`].
pub fn run_job_with_progress(
    opts: &JobOptions,
    progress: &dyn Progress,
) -> Result<JobOutput, GenerateError> {
    let demo = DemoInputs::embedded()?;
    let generator = match (&opts.checkpoint, &opts.stages) {
        (Some(_), Some(_)) => {
            return Err(input(
                "`checkpoint`",
                "give a model pair directory or `grasp_checkpoint` and `interaction_checkpoint`, \
                 not both",
            ));
        }
        (Some(dir), None) => Generator::from_dir(dir, opts.text_encoder.as_deref())?,
        (None, Some((g, i))) => Generator::from_stages(g, i, opts.text_encoder.as_deref())?,
        (None, None) => {
            if opts.text_encoder.is_some() {
                return Err(input(
                    "`text_encoder`",
                    "the embedded demo uses its own word-hash encoder; give `checkpoint` too",
                ));
            }
            Generator::demo()?
        }
    };
    let mut generator = generator;
    if let Some(e) = opts.execution {
        generator.set_execution(e)?;
    }
    generator.check_hands(opts.hands.record(), opts.allow_hand_mismatch)?;
    let config = match &opts.sampler {
        Sampler::Settings(s) => s.resolve(generator.default_mode())?,
        Sampler::Config(c) => c.clone(),
    };
    if opts.batch == 0 {
        return Err(input("`batch`", "must be at least 1"));
    }
    if opts.mesh_unit != MeshUnit::M && opts.object.is_none() {
        return Err(input(
            "`mesh_unit`",
            "it scales `object`, and none was given (the demo's and datasets' meshes are in \
             metres)",
        ));
    }
    let mut warnings = Vec::new();
    let items = match &opts.dataset {
        Some(d) => dataset_items(opts, d)?,
        None => {
            let object = match &opts.object {
                Some(p) => crate::mesh::load_object_mesh_in(p, opts.mesh_unit)
                    .map_err(|e| input("`object`", e))?,
                None => demo.object()?,
            };
            let state = match &opts.init {
                Some(p) => InitialState::from_json(p)?,
                None => demo.state.clone(),
            };
            let what = opts
                .init
                .as_ref()
                .map_or("the demo state".to_string(), |p| p.display().to_string());
            let (state, w) = state.checked(&what)?;
            warnings.extend(w);
            let object_name = opts
                .object
                .as_ref()
                .map_or("the demo object".to_string(), |p| p.display().to_string());
            vec![Item {
                position: 0,
                stems: (0..opts.batch).map(|k| format!("sequence_{k}")).collect(),
                text: opts.text.clone().unwrap_or_else(|| demo.text.clone()),
                object,
                object_name,
                state,
            }]
        }
    };
    for item in &items {
        if let Some(w) = crate::checks::mesh_scale_warning(&item.object_name, &item.object) {
            warnings.push(w);
        }
    }
    if let Some(c) = &opts.contact_guidance {
        c.validate().map_err(|e| input("`contact_guidance`", e))?;
        if let Some(item) = items.iter().find(|i| !i.object.is_watertight()) {
            return Err(input(
                item.object_name.clone(),
                "contact guidance needs a watertight object mesh (penetration is undefined \
                 without an inside); run without it, or close the mesh",
            ));
        }
    }
    if let Some(c) = &opts.refine {
        c.validate().map_err(|e| input("`refine`", e))?;
        if let Some(item) = items.iter().find(|i| !i.object.is_watertight()) {
            return Err(input(
                item.object_name.clone(),
                "the contact refinement needs a watertight object mesh (penetration is \
                 undefined without an inside); run without `refine`, or close the mesh",
            ));
        }
    }
    if let Sampler::Settings(SamplerSettings { cfg: Some(c), .. }) = &opts.sampler
        && *c > crate::preset::CFG_WARN
    {
        warnings.push(format!(
            "`cfg` {c} is far above the trained range (the paper uses 2.5; outputs drift out of \
             the scene above ~{})",
            crate::preset::CFG_WARN
        ));
    }
    let scene = match (&opts.scene, generator.interaction.model.scene_config()) {
        (None, _) => None,
        (Some(p), Some(c)) => {
            let anchor = items
                .first()
                .map_or_else(nalgebra::Vector3::zeros, |i| i.state.anchor());
            Some(crate::scene::load_scene(p, anchor.into(), c)?)
        }
        (Some(p), None) => {
            return Err(not_a_scene_model(p.display().to_string()));
        }
    };
    // The memory budget first: it is cheap, and a huge --batch must not list its outputs.
    let largest = items.iter().map(|i| i.stems.len()).max().unwrap_or(1);
    let guided = config.grasp_cfg != 1.0 || config.interaction_cfg != 1.0;
    crate::memory::check_batch(
        generator.interaction.model.config(),
        config.interaction_frames,
        largest,
        guided,
    )
    .map_err(|e| input("`batch`", e))?;
    let hands = opts.hands.pair();
    let robots = match opts.retarget {
        Some(RetargetTarget::Allegro) => {
            let mk = |side| {
                flowhoi_retarget::allegro::hand(side)
                    .and_then(|h| {
                        flowhoi_retarget::HandRetargeter::new(
                            h,
                            flowhoi_retarget::RetargetConfig::default(),
                        )
                    })
                    .map_err(|e| input("`retarget` allegro", e))
            };
            Some([
                mk(flowhoi_hoi_repr::Hand::Left)?,
                mk(flowhoi_hoi_repr::Hand::Right)?,
            ])
        }
        None => None,
    };
    let mut outputs = Vec::new();
    for stem in items.iter().flat_map(|i| &i.stems) {
        for name in [".npy", ".npz", ".glb", "_sheet.png"] {
            outputs.push(opts.out.join(format!("{stem}{name}")));
        }
        if robots.is_some() {
            for side in ["left", "right"] {
                outputs.push(opts.out.join(format!("{stem}_allegro_{side}.npz")));
            }
        }
    }
    let mut inputs: Vec<&Path> = [
        &opts.object,
        &opts.scene,
        &opts.init,
        &opts.checkpoint,
        &opts.text_encoder,
    ]
    .into_iter()
    .filter_map(|p| p.as_deref())
    .collect();
    inputs.extend(opts.dataset.as_ref().map(|d| d.dir.as_path()));
    if let Some((g, i)) = &opts.stages {
        inputs.extend([g.as_path(), i.as_path()]);
    }
    crate::outputs::check_outputs(&outputs, &inputs, opts.force).map_err(|e| input("`out`", e))?;
    let text = items.first().map(|i| i.text.clone()).unwrap_or_default();
    if opts.dry_run {
        return Ok(JobOutput {
            config,
            hands: opts.hands.record().clone(),
            execution: generator.execution(),
            warnings,
            files: Vec::new(),
            retargeted: Vec::new(),
            text,
            sampling_seconds: 0.0,
            refined: Vec::new(),
        });
    }
    let out_err = |e: &dyn std::fmt::Display| input(opts.out.display().to_string(), e);
    let mut files = Vec::new();
    let mut retargeted = Vec::new();
    let mut sampling_seconds = 0.0;
    let mut refined = Vec::new();
    let mut steps = StepProgress {
        progress,
        done: 0,
        total: items.len() * 2 * config.steps,
    };
    progress.update("sampling", 0, steps.total);
    let writing = Ticker::new(
        progress,
        "writing",
        items.iter().map(|i| i.stems.len()).sum(),
    );
    for item in &items {
        let t0 = std::time::Instant::now();
        // Dataset sequences each draw from their own seed (seed + position in the unsharded
        // selection).
        let seed = opts
            .seed
            .wrapping_add(u32::try_from(item.position).unwrap_or(u32::MAX));
        let seqs = generator.generate_recorded(
            &Request {
                text: &item.text,
                object: &item.object,
                state: &item.state,
                batch: item.stems.len(),
                seed,
                scene: scene.as_ref(),
                contact_guidance: opts.contact_guidance.as_ref().map(|c| (c, &opts.hands)),
            },
            &config,
            &mut steps,
        )?;
        sampling_seconds += t0.elapsed().as_secs_f64();
        for (seq, stem) in seqs.iter().zip(&item.stems) {
            if let Some(w) = start_drift(stem, seq, &item.state) {
                warnings.push(w);
            }
            let mut seq = item.state.to_world(seq);
            if let Some(c) = &opts.refine {
                let (r, report) = flowhoi_contact::refine(&seq, &opts.hands, &item.object, c)
                    .map_err(|e| input(format!("`refine` of {stem}"), e))?;
                seq = r;
                refined.push((stem.clone(), report));
            }
            let seq = &seq;
            let o = flowhoi_export::write_all(
                &opts.out,
                stem,
                seq,
                hands,
                &item.object,
                20.0,
                &flowhoi_export::sheet::SheetConfig::default(),
            )
            .map_err(|e| out_err(&e))?;
            // What `eval --generated` and `render --motion` read: [T, 117], world frame.
            seq.write_npy(opts.out.join(format!("{stem}.npy")))
                .map_err(|e| out_err(&e))?;
            if let Some(robots) = &robots {
                let decoded = flowhoi_export::decode::decode(seq, hands[0], hands[1])
                    .map_err(|e| out_err(&e))?;
                let mut paths = [PathBuf::new(), PathBuf::new()];
                for (h, (track, solver)) in decoded.hands.iter().zip(robots).enumerate() {
                    let targets = hand_targets(track).map_err(|e| out_err(&e))?;
                    let r = solver.solve_trajectory(&targets).map_err(|e| out_err(&e))?;
                    let side = if h == 0 { "left" } else { "right" };
                    let p = opts.out.join(format!("{stem}_allegro_{side}.npz"));
                    r.write_npz(&p).map_err(|e| out_err(&e))?;
                    paths[h] = p;
                }
                retargeted.push(paths);
            }
            files.push(o);
            writing.tick();
        }
    }
    Ok(JobOutput {
        config,
        hands: opts.hands.record().clone(),
        execution: generator.execution(),
        warnings,
        files,
        retargeted,
        text,
        sampling_seconds,
        refined,
    })
}

/// Reports the sampler's Euler steps as they run.
struct StepProgress<'a> {
    progress: &'a dyn Progress,
    done: usize,
    total: usize,
}

impl GenerationRecorder for StepProgress<'_> {
    fn step(&mut self, _: Stage, _: usize, _: &StepRecord) {
        self.done += 1;
        self.progress
            .update("sampling", self.done.min(self.total), self.total);
    }
}

/// How far a generated sequence's first frame starts from the initial state it was given: a
/// warning past [`START_DRIFT_WARN_M`] (the released preset guides frame 0 softly; with models
/// it does not suit, the hands start elsewhere).
fn start_drift(stem: &str, seq: &HoiSequence, state: &InitialState) -> Option<String> {
    let first = seq.frame(0).ok()?;
    let given = HoiSequence::new(&FrameLayout::GRAB_117, state.frame0.clone()).ok()?;
    let given = given.frame(0).ok()?;
    let d = flowhoi_hoi_repr::Hand::BOTH
        .iter()
        .map(|&h| (first.wrist_position(h) - given.wrist_position(h)).norm())
        .fold(0.0f32, f32::max);
    (d > START_DRIFT_WARN_M).then(|| {
        format!(
            "{stem}: the generated hands start {d:.2} m from the given initial state; a preset \
             that inpaints the grasp prefix (`mode` paper or trained) holds frame 0"
        )
    })
}

/// Start drifts beyond this draw a warning (metres).
pub const START_DRIFT_WARN_M: f32 = 0.10;

/// One request of a job: its output stems (one per sequence), instruction, object and state.
struct Item {
    /// The position in the unsharded selection (0 for a request that is not a dataset's).
    position: usize,
    stems: Vec<String>,
    text: String,
    object: ObjectMesh,
    object_name: String,
    state: InitialState,
}

/// A dataset's sequences as requests: each one's instruction, object and keyframes (frames 0
/// and 49 of its window), written under its id (`/` → `_`), as `eval --generated` reads them.
fn dataset_items(opts: &JobOptions, d: &DatasetJob) -> Result<Vec<Item>, GenerateError> {
    let what = d.dir.display().to_string();
    for (given, flag) in [
        (opts.text.is_some(), "`text`"),
        (opts.object.is_some(), "`object`"),
        (opts.init.is_some(), "`init`"),
        (opts.batch != 1, "`batch`"),
    ] {
        if given {
            return Err(input(
                flag,
                "comes from each dataset sequence with `dataset`; leave it out",
            ));
        }
    }
    let ds = flowhoi_data::dataset::Dataset::open(&d.dir).map_err(|e| input(&what, e))?;
    ds.check_hands(opts.hands.record(), opts.allow_hand_mismatch)
        .map_err(|e| input(&what, e))?;
    let selected = ds.select(&d.selection).map_err(|e| input(&what, e))?;
    if selected.samples.is_empty() {
        return Err(input(
            what,
            format!(
                "no sequences in the selection ({})",
                crate::eval::describe(&d.selection)
            ),
        ));
    }
    let mut meshes: std::collections::BTreeMap<String, ObjectMesh> = Default::default();
    let mut items = Vec::with_capacity(selected.samples.len());
    for (k, s) in selected.samples.into_iter().enumerate() {
        let object = match meshes.get(&s.meta.object) {
            Some(m) => m.clone(),
            None => {
                let path = ds
                    .object_mesh_path(&s.meta.object)
                    .map_err(|e| input(&what, e))?;
                let m = crate::mesh::load_object_mesh(&path)
                    .map_err(|e| input(path.display().to_string(), e))?;
                meshes.insert(s.meta.object.clone(), m.clone());
                m
            }
        };
        let state = InitialState::from_sequence(&s.sequence, TRANSITION_FRAME)
            .map_err(|e| input(&s.meta.id, e))?;
        let (state, _) = state.checked(&s.meta.id)?;
        items.push(Item {
            position: selected.offset + k,
            stems: vec![s.meta.id.replace('/', "_")],
            text: s.meta.text.clone(),
            object,
            object_name: s.meta.object.clone(),
            state,
        });
    }
    Ok(items)
}

pub use flowhoi_sim::prepare::hand_targets;
