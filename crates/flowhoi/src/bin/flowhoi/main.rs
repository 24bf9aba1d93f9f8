//! The `flowhoi` command line.
//!
//! ```text
//! flowhoi generate                      # the embedded demo: instruction, object, state, models
//! flowhoi generate --text "lift the mug" --object mug.obj --init state.json --seed 3
//! flowhoi synth --out target/synth --sequences 2000
//! flowhoi preprocess-grab --grab <grab_root> --mano <mano_dir> --out <dataset> [--mirror]
//! flowhoi preprocess-grab --grab <grab_root> --mano <mano_dir> --shard 0/4 --out part_0   # .. 3/4
//! flowhoi preprocess-grab --merge part_0 part_1 part_2 part_3 --out <dataset>
//! flowhoi eval --dataset <dataset> --mano <mano_dir> --out report.json   # data made with MANO
//! flowhoi render --dataset target/synth --index 0 --out target/render
//! flowhoi render --motion seq.npy --object mug.obj --out target/render
//! flowhoi eval --dataset target/synth --split random --part test --out report.json
//! flowhoi classifier --dataset target/synth --split random --out target/classifier.json
//! flowhoi eval --dataset target/synth --split random --generated gen/ --classifier target/classifier.json --out report.json
//! flowhoi eval --dataset target/synth --split random --shard 0/3 --out shard_0.json   # and 1/3, 2/3
//! flowhoi eval --merge shard_0.json shard_1.json shard_2.json --out report.json
//! flowhoi train --config configs/demo_interaction.toml --out target/runs/interaction
//! flowhoi train --resume --out target/runs/interaction
//! flowhoi train --resume-from target/runs/interaction/checkpoints/step-00000400 --out target/runs/interaction
//! ```
#![forbid(unsafe_code)]
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Mutex;

use anyhow::{Context, bail};
use clap::{Args, Parser, Subcommand};
use flowhoi::data::dataset::{Dataset, Part, Selection};
use flowhoi::data::shard::Shard;
use flowhoi::data::synth::{SynthConfig, synthesize_with_progress};
use flowhoi::eval::{action_judgements, evaluate_dataset_with_progress, plot_distributions};
use flowhoi::export::sheet::SheetConfig;
use flowhoi::export::write_all;
use flowhoi::hoi_repr::progress::Progress;
use flowhoi::hoi_repr::staging;
use flowhoi::mano::HandModels;
use flowhoi::mano::load::LoadOptions;
use flowhoi::mesh::MeshUnit;
use flowhoi::outputs::check_outputs;
use flowhoi::train::classifier::{ClassifierConfig, LogisticActionClassifier, train_classifier};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

#[derive(Parser)]
#[command(
    name = "flowhoi",
    version,
    about = "FlowHOI in Rust: generates hand-object interaction (grasp, then manipulation) from \
             an instruction, an object and an initial state; and its data, training, evaluation \
             and outputs. `flowhoi generate` runs the embedded demo"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Which hand models decode the frames (every command that reads or writes them).
#[derive(Args, Debug, Clone)]
struct HandArgs {
    /// A MANO download: a directory with MANO_RIGHT.pkl and MANO_LEFT.pkl (or mano/MANO_*.pkl,
    /// smplx's layout, or .npz conversions). Default: $FLOWHOI_MANO_DIR, else the embedded
    /// hand (not MANO), which only decodes data made with it.
    #[arg(long, value_name = "DIR")]
    mano: Option<PathBuf>,
    /// Negate the x component of the left model's shapedirs (the official MANO_LEFT.pkl's
    /// quirk, smplx issue #48). Off by default, as in smplx; datasets record the choice.
    #[arg(long)]
    fix_left_shapedirs: bool,
    /// Decode with these hand models even where the data or model cards record others.
    #[arg(long)]
    allow_hand_mismatch: bool,
}

impl HandArgs {
    fn load(&self) -> anyhow::Result<HandModels> {
        let options = LoadOptions::default().fix_left_shapedirs(self.fix_left_shapedirs);
        Ok(flowhoi::hands::resolve(self.mano.as_deref(), &options)?)
    }

    /// The hand models, checked against the dataset in `dir`.
    fn for_dataset(&self, dir: &std::path::Path) -> anyhow::Result<HandModels> {
        let hands = self.load()?;
        Dataset::open(dir)?.check_hands(hands.record(), self.allow_hand_mismatch)?;
        Ok(hands)
    }
}

// Parsed once per process: the size of the largest variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Generates hand-object motion (the embedded demo with no arguments) and writes the
    /// sequence (.npz), an animated .glb and a PNG contact sheet per sample.
    Generate {
        /// The instruction (default: the demo's).
        #[arg(long)]
        text: Option<String>,
        /// The object mesh, .obj or .ply (default: the demo's mug).
        #[arg(long)]
        object: Option<PathBuf>,
        /// The unit of --object's coordinates: m (default), cm or mm.
        #[arg(long, default_value = "m", value_name = "m|cm|mm")]
        mesh_unit: String,
        /// A scene for a scene-conditioned interaction model: a bundle directory
        /// (features.npy, semantic.npy, coords.npy [, occupancy.npy]), a .safetensors of
        /// point features, a .ply or a .npy occupancy grid.
        #[arg(long)]
        scene: Option<PathBuf>,
        /// Initial state JSON: {"frame0": [117 numbers], "grasp": [117 numbers]}.
        #[arg(long)]
        init: Option<PathBuf>,
        /// A model pair directory with grasp/ and interaction/ (flowhoi train checkpoints, or
        /// released args.json + .pt + Mean.npy + Std.npy). Default: the embedded demo.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// The grasp model alone: a `flowhoi train` run directory (its newest checkpoint), a
        /// checkpoints/step-N directory or a released stage directory (with
        /// --interaction-checkpoint, instead of --checkpoint).
        #[arg(
            long,
            requires = "interaction_checkpoint",
            conflicts_with = "checkpoint"
        )]
        grasp_checkpoint: Option<PathBuf>,
        /// The interaction model alone (see --grasp-checkpoint).
        #[arg(long, requires = "grasp_checkpoint")]
        interaction_checkpoint: Option<PathBuf>,
        /// Generate for a dataset's sequences (each one's instruction, object and keyframes)
        /// and write them under their ids, as `eval --generated` reads them.
        #[arg(long, conflicts_with_all = ["text", "object", "init"])]
        dataset: Option<PathBuf>,
        /// With --dataset: a split (e.g. objects_unseen); all sequences if absent.
        #[arg(long, requires = "dataset")]
        split: Option<String>,
        /// With --split: train, val or test.
        #[arg(long, default_value = "test")]
        part: String,
        /// With --dataset: at most this many sequences.
        #[arg(long, requires = "dataset")]
        limit: Option<usize>,
        /// With --dataset: only shard I of N of the (limited) selection, 0-based (e.g.
        /// --shard $SLURM_ARRAY_TASK_ID/8); the N shards together write the unsharded job's
        /// files (each sequence's seed is --seed + its position in the whole selection).
        #[arg(long, requires = "dataset", value_name = "I/N")]
        shard: Option<Shard>,
        /// A flan-t5 directory (config.json, tokenizer.json, weights).
        #[arg(long)]
        text_encoder: Option<PathBuf>,
        /// Sampler preset: paper (inpainting + clamped transition, CFG 2.5), released
        /// (keyframe guidance, the released demo's settings) or trained (paper, the prefix
        /// inpainted to the end, for `flowhoi train` models). Default: released for a released
        /// checkpoint pair, trained otherwise. Flags below override single fields.
        #[arg(long)]
        mode: Option<String>,
        /// Euler steps per stage (preset: 50).
        #[arg(long)]
        steps: Option<usize>,
        /// Classifier-free guidance scale of both stages (preset: paper 2.5, released 1).
        #[arg(long)]
        cfg: Option<f32>,
        /// Inpaint the grasp prefix of stage 2 while the flow time is at most this (preset:
        /// paper 0.9, trained 1).
        #[arg(long)]
        impute_until: Option<f64>,
        /// Which implementation runs the networks: host (the compiled CPU model: packed
        /// weights, AVX-512F or AVX2 kernels) or burn (burn's CPU backend). Default: host where
        /// this CPU runs its kernels, burn elsewhere.
        #[arg(long)]
        execution: Option<String>,
        /// Check every input and print the sampler configuration; write nothing.
        #[arg(long)]
        dry_run: bool,
        /// Replace output files that exist.
        #[arg(long)]
        force: bool,
        #[command(flatten)]
        hands: HandArgs,
        /// Seed of the noises.
        #[arg(long, default_value_t = 0)]
        seed: u32,
        /// Sequences to draw. A batch's noises are drawn together from --seed, so sequence k
        /// of --batch N is not --batch 1's sequence for another seed; the same seed and batch
        /// always give the same sequences.
        #[arg(long, default_value_t = 1)]
        batch: usize,
        /// Also write robot joint trajectories (allegro).
        #[arg(long)]
        retarget: Option<String>,
        /// Refine each generated sequence on the contact objective before writing it
        /// (penetration, fingerpad contact, rigid carry, the transition, jerk; about 0.9 s
        /// per 200-frame sequence on 2 cores, up to 3 s when both hands hold;
        /// docs/contact.md).
        #[arg(long)]
        refine: bool,
        /// Guide stage 2's sampling with the contact objective (a guidance term on x̂₁ beside
        /// the keyframe guidance, for flow times 0.7..0.98; docs/contact.md).
        #[arg(long)]
        contact_guidance: bool,
        /// λ of --contact-guidance (default 10).
        #[arg(long, requires = "contact_guidance")]
        contact_guidance_scale: Option<f64>,
        /// A TOML file of contact-objective settings for --refine and --contact-guidance
        /// (`[weights]`, windows, `iterations`; the fields of flowhoi::contact::ContactConfig).
        #[arg(long)]
        contact_config: Option<PathBuf>,
        /// Output directory.
        #[arg(long, default_value = "target/generate")]
        out: PathBuf,
    },
    /// Writes a procedural HOI dataset (117-D windows, splits, statistics, BPS, scenes).
    Synth {
        /// Output dataset directory.
        #[arg(long)]
        out: PathBuf,
        /// Sequences.
        #[arg(long, default_value_t = 2000)]
        sequences: usize,
        /// Seed.
        #[arg(long, default_value_t = 2026)]
        seed: u32,
    },
    /// Converts a GRAB download (grab/ and tools/) into a dataset directory.
    PreprocessGrab {
        /// The GRAB root (holds grab/s1.. and tools/).
        #[arg(long, required_unless_present = "merge")]
        grab: Option<PathBuf>,
        /// The MANO models GRAB is posed with (--mano DIR or $FLOWHOI_MANO_DIR; required).
        #[command(flatten)]
        hands: HandArgs,
        /// Output dataset directory.
        #[arg(long)]
        out: PathBuf,
        /// Also write mirrored copies (hands swapped, mirrored objects).
        #[arg(long)]
        mirror: bool,
        /// Keep wrists in world coordinates.
        #[arg(long)]
        no_canonicalize: bool,
        /// Convert only shard I of N of the sorted GRAB files, 0-based (e.g. --shard
        /// $SLURM_ARRAY_TASK_ID/8), into a shard dataset; merge the shards with --merge.
        #[arg(long, value_name = "I/N")]
        shard: Option<Shard>,
        /// Merge these shard datasets of one conversion (any order, every shard once) into
        /// the dataset of the whole at --out: the unsharded conversion's sequences, splits and
        /// statistics.
        #[arg(long, num_args = 1.., value_name = "SHARD_DIR", conflicts_with_all = ["grab", "shard", "mirror", "no_canonicalize"])]
        merge: Vec<PathBuf>,
    },
    /// Runs the metrics over a dataset split, or generated sequences against it; or merges
    /// the JSON reports of its shards (--merge).
    Eval {
        /// The dataset directory.
        #[arg(long, required_unless_present = "merge")]
        dataset: Option<PathBuf>,
        /// Split name (e.g. random, objects_unseen); all sequences if absent.
        #[arg(long)]
        split: Option<String>,
        /// Part of the split: train, val or test.
        #[arg(long, default_value = "test")]
        part: String,
        /// A directory of generated [T, 117] .npy files named after the dataset ids.
        #[arg(long)]
        generated: Option<PathBuf>,
        /// Evaluate at most this many sequences.
        #[arg(long)]
        limit: Option<usize>,
        /// Only shard I of N of the (limited) selection, 0-based (e.g. --shard
        /// $SLURM_ARRAY_TASK_ID/8); merge the shards' JSON reports with --merge.
        #[arg(long, value_name = "I/N")]
        shard: Option<Shard>,
        /// Merge these JSON reports of the shards of one evaluation (in shard order) into the
        /// report of the whole, written to --out: the same report as the unsharded run.
        #[arg(
            long,
            num_args = 1..,
            value_name = "REPORT",
            conflicts_with_all = ["dataset", "split", "generated", "limit", "shard", "classifier", "sim"]
        )]
        merge: Vec<PathBuf>,
        /// An action classifier (`flowhoi classifier`) for the set-level AR.
        #[arg(long)]
        classifier: Option<PathBuf>,
        /// The report: .json or .csv (the histograms go next to it as .png).
        #[arg(long)]
        out: PathBuf,
        /// Replace the report and plot if they exist.
        #[arg(long)]
        force: bool,
        /// Also simulate every sequence on the Allegro hand (flowhoi-sim): SR and HT columns.
        #[arg(long)]
        sim: bool,
        #[command(flatten)]
        sim_args: SimArgs,
        #[command(flatten)]
        hands: HandArgs,
    },
    /// Simulates one sequence on the Allegro hand (rapier physics): SR and HT of its trials,
    /// and the first trial as an animated .glb and a PNG contact sheet.
    Sim {
        #[command(flatten)]
        sequence: SequenceArgs,
        /// The transition frame of --motion (a dataset gives its own).
        #[arg(long, default_value_t = 49)]
        grasp_frame: usize,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Replace the output files if they exist.
        #[arg(long)]
        force: bool,
        #[command(flatten)]
        sim_args: SimArgs,
        #[command(flatten)]
        hands: HandArgs,
    },
    /// Trains the action classifier behind AR on a dataset (its intents are the labels).
    Classifier {
        /// The dataset directory.
        #[arg(long)]
        dataset: PathBuf,
        /// Split name; all sequences if absent.
        #[arg(long)]
        split: Option<String>,
        /// Part of the split: train, val or test.
        #[arg(long, default_value = "train")]
        part: String,
        /// Smooth the motion over time before the features (Gaussian σ, frames; 0: none).
        #[arg(long, default_value_t = 0.0)]
        smoothing: f64,
        /// Fit on the clean sequences only, without the object-offset copies (the judge
        /// before that augmentation; see flowhoi::train::classifier).
        #[arg(long)]
        unaugmented: bool,
        /// The classifier file (.json), written atomically.
        #[arg(long)]
        out: PathBuf,
        /// Replace the classifier file if it exists.
        #[arg(long)]
        force: bool,
        #[command(flatten)]
        hands: HandArgs,
    },
    /// Trains a grasp or interaction model from a TOML configuration.
    Train {
        /// The configuration (optional with --resume: the run's own is used).
        #[arg(long)]
        config: Option<PathBuf>,
        /// The run directory (checkpoints, metrics, state.json).
        #[arg(long)]
        out: PathBuf,
        /// Continue the run in --out from its last complete checkpoint.
        #[arg(long)]
        resume: bool,
        /// Continue the run in --out from this checkpoint (its newest checkpoints/step-N)
        /// when the run's state.json is gone (a run killed before writing it).
        #[arg(long, value_name = "CHECKPOINT", conflicts_with = "resume")]
        resume_from: Option<PathBuf>,
        /// No progress bar (one line per logged step on stderr instead).
        #[arg(long)]
        quiet: bool,
        /// Where to train: cpu, wgpu (a build with the `wgpu` feature) or cuda (the `cuda`
        /// feature). A run may resume on another device than it started on.
        #[arg(long, default_value = "cpu", value_name = "DEVICE")]
        device: flowhoi::train::TrainDevice,
        /// Data parallel over these GPUs of --device (e.g. 0,1): one replica each, the batch
        /// split evenly, gradients all-reduced. Needs wgpu or cuda (the CPU is one device).
        #[arg(long, value_delimiter = ',', value_name = "I,J,...")]
        devices: Vec<usize>,
        /// Hand models to check the dataset against (the model cards record the dataset's).
        #[command(flatten)]
        hands: HandArgs,
    },
    /// Writes the decoded .npz, an animated .glb and a PNG contact sheet of a sequence.
    Render {
        #[command(flatten)]
        sequence: SequenceArgs,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Frame rate of the sequence.
        #[arg(long, default_value_t = 20.0)]
        fps: f32,
        /// Replace the output files if they exist.
        #[arg(long)]
        force: bool,
        #[command(flatten)]
        hands: HandArgs,
    },
}

mod datasets;
mod sequence;
mod sim;

use sequence::SequenceArgs;
use sim::SimArgs;

fn main() -> ExitCode {
    let cli = Cli::parse();
    install_signal_cleanup();
    let result = run(cli);
    // A signal removed what this run staged; whatever failed after that is its consequence.
    // The handler is about to report it and exit with 130: wait for it rather than exit first
    // with another code.
    if staging::interrupted() {
        std::thread::sleep(std::time::Duration::from_secs(10));
        std::process::exit(130);
    }
    let code = match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", as_flags(&once_each(&format!("{e:#}"))));
            ExitCode::FAILURE
        }
    };
    let swept = staging::swept();
    if !swept.is_empty() {
        eprintln!(
            "note: removed {} temporary file(s) left by a run that was killed: {}",
            swept.len(),
            swept
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    code
}

/// The library names options by their `JobOptions` fields in backticks (`` `text_encoder` ``);
/// here they are the flags that set them.
const FLAGS: [(&str, &str); 25] = [
    ("`allow_hand_mismatch`", "--allow-hand-mismatch"),
    ("`batch`", "--batch"),
    ("`cfg`", "--cfg"),
    ("`checkpoint`", "--checkpoint"),
    ("`dataset`", "--dataset"),
    ("`execution`", "--execution"),
    ("`fix_left_shapedirs`", "--fix-left-shapedirs"),
    ("`force`", "--force"),
    ("`grasp_checkpoint`", "--grasp-checkpoint"),
    ("`impute_until`", "--impute-until"),
    ("`init`", "--init"),
    ("`interaction_checkpoint`", "--interaction-checkpoint"),
    ("`mano`", "--mano"),
    ("`mesh_unit`", "--mesh-unit"),
    ("`mode`", "--mode"),
    ("`object`", "--object"),
    ("`out`", "--out"),
    ("`resume`", "--resume"),
    ("`resume_from`", "--resume-from"),
    ("`retarget`", "--retarget"),
    ("`scene`", "--scene"),
    ("`seed`", "--seed"),
    ("`steps`", "--steps"),
    ("`text`", "--text"),
    ("`text_encoder`", "--text-encoder"),
];

/// `message` with every option the library names shown as its flag.
fn as_flags(message: &str) -> String {
    FLAGS
        .iter()
        .fold(message.to_string(), |m, (name, flag)| m.replace(name, flag))
}

/// `a: a: b` → `a: b`: where two layers of an error both name the file, it is shown once.
fn once_each(message: &str) -> String {
    let mut kept: Vec<&str> = Vec::new();
    for part in message.split(": ") {
        if kept.last() != Some(&part) {
            kept.push(part);
        }
    }
    kept.join(": ")
}

/// On SIGINT, SIGTERM or SIGHUP: remove every staged output (temporary files, unfinished
/// dataset directories) and exit with 130, so that an interrupted command leaves nothing
/// half-written. Finished files are never touched: they were renamed into place whole.
fn install_signal_cleanup() {
    let installed = ctrlc::set_handler(|| {
        let n = staging::remove_all();
        eprintln!("interrupted: removed {n} unfinished output(s); finished files are whole");
        std::process::exit(130);
    });
    if let Err(e) = installed {
        eprintln!(
            "warning: no signal handler ({e}): an interrupted run may leave temporary files, \
             which the next run into the same directory removes"
        );
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Synth {
            out,
            sequences,
            seed,
        } => {
            let cfg = SynthConfig {
                sequences,
                seed,
                ..SynthConfig::default()
            };
            let t = std::time::Instant::now();
            // The synthesiser's grasps are fitted for the embedded hand.
            let bars = Bars::new();
            let r = synthesize_with_progress(&out, &HandModels::embedded(), &cfg, &bars);
            bars.finish();
            let r = r?;
            println!(
                "{} sequences in {:.1} s to {} ({}/{} grasps meet the contact hypotheses)",
                r.manifest.sequences.len(),
                t.elapsed().as_secs_f64(),
                out.display(),
                r.grasps_ok.0,
                r.grasps_ok.1
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::PreprocessGrab {
            grab,
            hands,
            out,
            mirror,
            no_canonicalize,
            shard,
            merge,
        } => match grab {
            Some(grab) => datasets::preprocess(
                grab,
                &hands,
                out,
                mirror,
                !no_canonicalize,
                shard.unwrap_or_default(),
            ),
            None => datasets::merge_datasets(&merge, &out),
        },
        Command::Eval {
            dataset,
            split,
            part,
            generated,
            limit,
            shard,
            merge,
            classifier,
            out,
            force,
            sim,
            sim_args,
            hands,
        } => {
            let plot = out.with_extension("png");
            let Some(dataset) = dataset else {
                return datasets::merge_reports(&merge, &out, &plot, force);
            };
            let part = parse_part(&part)?;
            let selection = Selection::split(split.as_deref().map(|s| (s, part)))
                .with_limit(limit)
                .with_shard(shard.unwrap_or_default());
            if !selection.shard.is_whole() && out.extension().is_some_and(|e| e == "csv") {
                bail!(
                    "--shard with a .csv --out: a shard's report is merged from JSON (the CSV \
                     leaves out trial counts); write it as .json"
                );
            }
            let sim_config = if sim { Some(sim_args.config()?) } else { None };
            let mut inputs = vec![dataset.as_path()];
            inputs.extend(generated.as_deref());
            inputs.extend(classifier.as_deref());
            check_outputs(&[out.clone(), plot.clone()], &inputs, force)?;
            // evaluate_dataset checks them against the dataset (once, before any file).
            let models = hands.load()?;
            // AR first: it is quick, so a bad classifier fails before the evaluation runs.
            let judged = match classifier {
                Some(p) => Some(action_judgements(
                    &dataset,
                    &selection,
                    generated.as_deref(),
                    &LogisticActionClassifier::load(&p)?,
                )?),
                None => None,
            };
            let bars = Bars::new();
            let report = evaluate_dataset_with_progress(
                &dataset,
                &selection,
                generated.as_deref(),
                &models,
                hands.allow_hand_mismatch,
                &bars,
            );
            bars.finish();
            let mut report = report?;
            if let Some(judged) = judged {
                let unmatched = report.attach_actions(judged);
                if !unmatched.is_empty() {
                    bail!("classified sequences without a report row: {unmatched:?}");
                }
            }
            if let Some((config, options)) = &sim_config {
                let bars = Bars::new();
                let sims = flowhoi::simulate::simulate_dataset(
                    &dataset,
                    &selection,
                    generated.as_deref(),
                    &models,
                    hands.allow_hand_mismatch,
                    config,
                    options,
                    &bars,
                );
                bars.finish();
                let rows = sims?
                    .iter()
                    .map(|(name, r)| (name.clone(), flowhoi::simulate::sim_row(r)))
                    .collect::<Vec<_>>();
                let unmatched = report.attach_sim(rows);
                if !unmatched.is_empty() {
                    bail!("simulated sequences without a report row: {unmatched:?}");
                }
            }
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            report.write(&out)?;
            flowhoi::export::sheet::write_png(&plot, &plot_distributions(&report)?)?;
            eprintln!(
                "report: {}; distributions: {}",
                out.display(),
                plot.display()
            );
            println!("{}", report.to_json()?);
            Ok(ExitCode::SUCCESS)
        }
        Command::Classifier {
            dataset,
            split,
            part,
            smoothing,
            unaugmented,
            out,
            force,
            hands,
        } => {
            let part = parse_part(&part)?;
            check_outputs(std::slice::from_ref(&out), &[&dataset], force)?;
            // The classifier reads the frames only; the dataset is still checked so that a
            // command given the wrong hand models fails the same way everywhere.
            hands.for_dataset(&dataset)?;
            let base = if unaugmented {
                ClassifierConfig::unaugmented()
            } else {
                ClassifierConfig::default()
            };
            let cfg = ClassifierConfig {
                smoothing_sigma: smoothing,
                ..base
            };
            let t = std::time::Instant::now();
            let c = train_classifier(&dataset, split.as_deref().map(|s| (s, part)), &cfg)?;
            // As eval does: a missing output directory is made.
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            c.save(&out)?;
            eprintln!(
                "{} actions ({}) in {:.1} s: {}",
                c.labels.len(),
                c.labels.join(", "),
                t.elapsed().as_secs_f64(),
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Train {
            config,
            out,
            resume,
            resume_from,
            quiet,
            device,
            devices,
            hands,
        } => train(
            config,
            out,
            resume,
            resume_from,
            quiet,
            (device, &devices),
            &hands,
        ),
        Command::Generate {
            text,
            object,
            mesh_unit,
            scene,
            init,
            checkpoint,
            grasp_checkpoint,
            interaction_checkpoint,
            dataset,
            split,
            part,
            limit,
            shard,
            text_encoder,
            mode,
            steps,
            cfg,
            impute_until,
            execution,
            dry_run,
            force,
            hands,
            seed,
            batch,
            retarget,
            refine,
            contact_guidance,
            contact_guidance_scale,
            contact_config,
            out,
        } => {
            use flowhoi::generate::{
                DatasetJob, JobOptions, RetargetTarget, Sampler, run_job_with_progress,
            };
            let part = parse_part(&part)?;
            let dataset = dataset.map(|dir| DatasetJob {
                dir,
                selection: Selection::split(split.as_deref().map(|s| (s, part)))
                    .with_limit(limit)
                    .with_shard(shard.unwrap_or_default()),
            });
            let stages = grasp_checkpoint.zip(interaction_checkpoint);
            use flowhoi::preset::{SamplerMode, SamplerSettings};
            let settings = SamplerSettings {
                mode: mode.as_deref().map(SamplerMode::parse).transpose()?,
                steps,
                cfg,
                impute_until,
            };
            let retarget = match retarget.as_deref() {
                None => None,
                Some("allegro") => Some(RetargetTarget::Allegro),
                Some(other) => bail!("--retarget {other:?}: only allegro is known"),
            };
            let execution = match execution.as_deref() {
                None => None,
                Some(e) => Some(
                    e.parse::<flowhoi::flow::dit::Execution>()
                        .map_err(|e| anyhow::anyhow!("--execution: {e}"))?,
                ),
            };
            if contact_config.is_some() && !refine && !contact_guidance {
                bail!("--contact-config needs --refine or --contact-guidance");
            }
            let objective = match &contact_config {
                None => flowhoi::contact::ContactConfig::default(),
                Some(p) => {
                    let text = std::fs::read_to_string(p)
                        .map_err(|e| anyhow::anyhow!("--contact-config {}: {e}", p.display()))?;
                    toml::from_str::<flowhoi::contact::ContactConfig>(&text)
                        .map_err(|e| anyhow::anyhow!("--contact-config {}: {e}", p.display()))?
                }
            };
            let contact_guidance = contact_guidance.then(|| {
                let mut g = flowhoi::contact_guidance::ContactGuidanceConfig {
                    objective: objective.clone(),
                    ..Default::default()
                };
                if let Some(s) = contact_guidance_scale {
                    g.scale = s;
                }
                g
            });
            let refine = refine.then_some(objective);
            let bars = Bars::new();
            let o = run_job_with_progress(
                &JobOptions {
                    text,
                    object,
                    mesh_unit: MeshUnit::parse(&mesh_unit)?,
                    scene,
                    init,
                    checkpoint,
                    text_encoder,
                    stages,
                    dataset,
                    sampler: Sampler::Settings(settings),
                    hands: hands.load()?,
                    allow_hand_mismatch: hands.allow_hand_mismatch,
                    execution,
                    dry_run,
                    force,
                    seed,
                    batch,
                    retarget,
                    refine,
                    contact_guidance,
                    out,
                },
                &bars,
            );
            bars.finish();
            let o = o?;
            for w in &o.warnings {
                eprintln!("warning: {}", as_flags(w));
            }
            eprintln!("sampler: {:?}", o.config);
            eprintln!("execution: {}", o.execution.describe());
            eprintln!("hand models: {}", o.hands.describe());
            if dry_run {
                eprintln!("dry run: every input checked, nothing written");
                return Ok(ExitCode::SUCCESS);
            }
            eprintln!(
                "{:?}: {} sequence(s) sampled in {:.2} s",
                o.text,
                o.files.len(),
                o.sampling_seconds
            );
            for f in &o.files {
                println!(
                    "{}\n{}\n{}",
                    f.npz.display(),
                    f.glb.display(),
                    f.png.display()
                );
            }
            for [l, r] in &o.retargeted {
                println!("{}\n{}", l.display(), r.display());
            }
            for (stem, r) in &o.refined {
                let (b, a) = (&r.before, &r.after);
                if r.refined {
                    eprintln!(
                        "refined {stem}: {} LM steps in {:.2} s; penetration {:.2e} -> {:.2e}, \
                         contact {:.2e} -> {:.2e}, carry {:.2e} -> {:.2e}, transition {:.2e} -> {:.2e}",
                        r.iterations,
                        r.seconds,
                        b.penetration,
                        a.penetration,
                        b.contact,
                        a.contact,
                        b.carry,
                        a.carry,
                        b.transition,
                        a.transition
                    );
                } else {
                    eprintln!("refine {stem}: unchanged ({})", r.stop);
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Sim {
            sequence,
            grasp_frame,
            out,
            force,
            sim_args,
            hands,
        } => sim::run(&sequence, grasp_frame, &out, force, &sim_args, &hands),
        Command::Render {
            sequence,
            out,
            fps,
            force,
            hands,
        } => {
            if !(fps.is_finite() && fps > 0.0) {
                bail!("--fps {fps}: use a finite frame rate above 0");
            }
            let models = sequence.models(&hands)?;
            let sequence::Loaded {
                seq, mesh, stem, ..
            } = sequence.load(0)?;
            if let Some(w) = flowhoi::checks::mesh_scale_warning("the object", &mesh) {
                eprintln!("warning: {}", as_flags(&w));
            }
            let outputs = ["npz", "glb"]
                .map(|e| out.join(format!("{stem}.{e}")))
                .into_iter()
                .chain([out.join(format!("{stem}_sheet.png"))])
                .collect::<Vec<_>>();
            check_outputs(&outputs, &sequence.inputs(), force)?;
            let o = write_all(
                &out,
                &stem,
                &seq,
                models.pair(),
                &mesh,
                fps,
                &SheetConfig::default(),
            )?;
            println!(
                "{}\n{}\n{}",
                o.npz.display(),
                o.glb.display(),
                o.png.display()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn train(
    config: Option<PathBuf>,
    out: PathBuf,
    resume: bool,
    resume_from: Option<PathBuf>,
    quiet: bool,
    (device, indices): (flowhoi::train::TrainDevice, &[usize]),
    hands: &HandArgs,
) -> anyhow::Result<ExitCode> {
    let burn_devices = if indices.is_empty() {
        vec![device.device().context("--device")?]
    } else {
        if device == flowhoi::train::TrainDevice::Cpu {
            bail!(
                "--devices: the CPU backend is one device; data parallelism needs several \
                 GPUs (--device wgpu or --device cuda)"
            );
        }
        if let Some(i) = indices
            .iter()
            .enumerate()
            .find_map(|(k, i)| indices[..k].contains(i).then_some(i))
        {
            bail!("--devices: GPU {i} is given twice");
        }
        indices
            .iter()
            .map(|&i| device.device_at(Some(i)))
            .collect::<Result<Vec<_>, _>>()
            .context("--devices")?
    };
    let config = config
        .map(flowhoi::train::TrainConfig::from_file)
        .transpose()?;
    let run = match &config {
        Some(c) => c.clone(),
        None if !out.join("config.toml").exists() => bail!(
            "--config: none given, and {} holds no run to resume (no config.toml); give \
             --config FILE",
            out.display()
        ),
        None => flowhoi::train::trainer::run_config(&out)?,
    };
    let total = run.steps;
    // Training reads the frames only, and the cards record the dataset's hand models; hand
    // models given (--mano or $FLOWHOI_MANO_DIR) must be those.
    if flowhoi::hands::mano_dir(hands.mano.as_deref()).is_some() {
        hands.for_dataset(&run.data.dir)?;
    }
    let bar = ProgressBar::new(total as u64);
    if quiet {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:32} {pos}/{len} steps  loss {msg}  {per_sec}  eta {eta}",
        )
        .map_err(|e| anyhow::anyhow!("progress template: {e}"))?,
    );
    let t0 = std::time::Instant::now();
    let on_step = |s: &flowhoi::train::StepStats| {
        bar.set_position(s.step as u64);
        bar.set_message(format!("{:.4}", s.loss));
        // One line per logged step (the config's log_every) and the last.
        if quiet && (s.step.is_multiple_of(run.log_every.max(1)) || s.step == total) {
            eprintln!("step {} loss {:.5} lr {:.3e}", s.step, s.loss, s.lr);
        }
    };
    let trainer = match resume_from {
        Some(checkpoint) => {
            flowhoi::train::train_resume_from(config, &out, &checkpoint, &burn_devices, on_step)
                .with_context(|| format!("--resume-from {}", checkpoint.display()))?
        }
        None => flowhoi::train::train(config, &out, resume, &burn_devices, on_step)?,
    };
    bar.finish();
    println!(
        "{} steps in {:.1} s; checkpoints in {}",
        trainer.step,
        t0.elapsed().as_secs_f64(),
        out.join("checkpoints").display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Progress bars on stderr, one per stage of a job, drawn only when stderr is a terminal
/// (indicatif hides them otherwise, so logs and pipes get the final lines only).
struct Bars {
    multi: MultiProgress,
    bars: Mutex<BTreeMap<String, ProgressBar>>,
}

impl Bars {
    fn new() -> Self {
        Bars {
            multi: MultiProgress::with_draw_target(ProgressDrawTarget::stderr()),
            bars: Mutex::new(BTreeMap::new()),
        }
    }

    fn finish(&self) {
        let bars = self.bars.lock().unwrap_or_else(|e| e.into_inner());
        for b in bars.values() {
            b.finish_and_clear();
        }
        let _ = self.multi.clear();
    }
}

impl Progress for Bars {
    fn update(&self, stage: &str, done: usize, total: usize) {
        let mut bars = self.bars.lock().unwrap_or_else(|e| e.into_inner());
        let bar = bars.entry(stage.to_string()).or_insert_with(|| {
            let b = self.multi.add(ProgressBar::new(total as u64));
            if let Ok(style) = ProgressStyle::with_template(
                "{prefix:>10} {bar:32} {pos}/{len}  {per_sec}  eta {eta}",
            ) {
                b.set_style(style);
            }
            b.set_prefix(stage.to_string());
            b
        });
        bar.set_length(total as u64);
        // Workers report out of order: keep the furthest.
        if done as u64 > bar.position() {
            bar.set_position(done as u64);
        }
    }
}

/// `--part`'s value.
fn parse_part(part: &str) -> anyhow::Result<Part> {
    Ok(match part {
        "train" => Part::Train,
        "val" => Part::Val,
        "test" => Part::Test,
        other => bail!("--part {other:?}: use train, val or test"),
    })
}
