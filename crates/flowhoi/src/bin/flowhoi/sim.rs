//! `flowhoi sim`: one sequence on the Allegro hand, and the simulation options `eval --sim`
//! shares.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;
use flowhoi::outputs::check_outputs;

use crate::HandArgs;
use crate::sequence::SequenceArgs;

/// Options of the physics simulation.
#[derive(Args, Debug, Clone)]
pub(crate) struct SimArgs {
    /// Trials per sequence (domain randomisation drawn per trial).
    #[arg(long, default_value_t = 10)]
    sim_trials: usize,
    /// The randomisation seed.
    #[arg(long, default_value_t = 0)]
    sim_seed: u64,
    /// A TOML file of flowhoi_sim::SimConfig values (any subset; the rest default), and
    /// optionally a [grasp] table of flowhoi_sim::GraspRefinement values.
    #[arg(long)]
    sim_config: Option<PathBuf>,
    /// The success rule: lift (the paper's SR), lift-held (lifted while held: touching,
    /// off the supports, not slipping) or track (within 5 cm of the reference).
    #[arg(long, default_value = "lift", value_name = "lift|lift-held|track")]
    sim_rule: String,
    /// Scale of the scene for the Allegro hand (1.6: its size over a human hand's; 1: none).
    #[arg(long, default_value_t = 1.6)]
    sim_scene_scale: f64,
    /// The retargeted grasp as simulated: refine (the object-aware refinement: pads onto
    /// the surface, links out of the object and off the table, the pads' pushes balanced)
    /// or none (the keypoint retargeting as it is).
    #[arg(long, default_value = "refine", value_name = "refine|none")]
    sim_grasp: String,
}

impl SimArgs {
    pub(crate) fn config(
        &self,
    ) -> anyhow::Result<(
        flowhoi::sim::SimConfig,
        flowhoi::sim::prepare::PrepareOptions,
    )> {
        // The TOML holds SimConfig's tables and, optionally, a [grasp] table of
        // GraspRefinement values.
        let (mut c, grasp_config) = match &self.sim_config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("--sim-config {}", p.display()))?;
                let mut table = toml::from_str::<toml::Table>(&text)
                    .with_context(|| format!("--sim-config {}", p.display()))?;
                let grasp = table
                    .remove("grasp")
                    .map(|g| g.try_into::<flowhoi::sim::GraspRefinement>())
                    .transpose()
                    .with_context(|| format!("--sim-config {}: [grasp]", p.display()))?;
                let sim = toml::Value::Table(table)
                    .try_into::<flowhoi::sim::SimConfig>()
                    .with_context(|| format!("--sim-config {}", p.display()))?;
                (sim, grasp)
            }
            None => (flowhoi::sim::SimConfig::default(), None),
        };
        c.protocol.trials = self.sim_trials;
        c.protocol.seed = self.sim_seed;
        c.protocol.rule = match self.sim_rule.as_str() {
            "lift" => flowhoi::sim::SuccessRule::Lift,
            "lift-held" => flowhoi::sim::SuccessRule::LiftHeld,
            "track" => flowhoi::sim::SuccessRule::Track,
            other => bail!("--sim-rule {other:?}: use lift, lift-held or track"),
        };
        c.validate().map_err(|e| match e {
            flowhoi::sim::Error::Config {
                field,
                value,
                reason,
            } if field == "protocol.trials" => {
                anyhow::anyhow!("--sim-trials {value}: {reason}")
            }
            other => anyhow::anyhow!("{other}"),
        })?;
        let grasp = match self.sim_grasp.as_str() {
            "refine" => Some(grasp_config.unwrap_or_default()),
            "none" => None,
            other => bail!("--sim-grasp {other:?}: use refine or none"),
        };
        if let (Some(g), Some(p)) = (&grasp, &self.sim_config) {
            g.validate()
                .with_context(|| format!("--sim-config {}", p.display()))?;
        }
        let options = flowhoi::sim::prepare::PrepareOptions {
            scene_scale: self.sim_scene_scale,
            grasp,
            ..Default::default()
        };
        if !(options.scene_scale.is_finite() && (0.1..=10.0).contains(&options.scene_scale)) {
            bail!(
                "--sim-scene-scale {}: use a value in [0.1, 10]",
                options.scene_scale
            );
        }
        Ok((c, options))
    }
}

/// Runs `flowhoi sim`.
pub(crate) fn run(
    sequence: &SequenceArgs,
    grasp_frame: usize,
    out: &Path,
    force: bool,
    sim_args: &SimArgs,
    hands: &HandArgs,
) -> anyhow::Result<ExitCode> {
    let (config, options) = sim_args.config()?;
    let models = sequence.models(hands)?;
    let loaded = sequence.load(grasp_frame)?;
    let stem = loaded.stem.clone();
    let paths = flowhoi::sim::output::SimOutputs::paths(out, &stem);
    let outputs: Vec<PathBuf> = vec![paths.json.clone(), paths.glb.clone(), paths.png.clone()];
    check_outputs(&outputs, &sequence.inputs(), force)?;
    let retargeters =
        flowhoi::sim::prepare::allegro_retargeters(&flowhoi::sim::prepare::sim_retarget_config())?;
    let t0 = std::time::Instant::now();
    let (sim, reports) = flowhoi::sim::prepare::from_hoi_reported(
        &stem,
        &loaded.seq,
        models.pair(),
        &loaded.mesh,
        loaded.grasp_frame,
        &options,
        &retargeters,
    )?;
    for (side, r) in &reports {
        eprintln!(
            "grasp refinement ({side:?} hand, {} frames): pads {:.2} -> {:.2} cm from their \
             targets, deepest link {:.2} -> {:.2} cm inside, wrist moved <= {:.2} cm",
            r.frames,
            100.0 * r.contact_gap[0],
            100.0 * r.contact_gap[1],
            100.0 * r.penetration[0],
            100.0 * r.penetration[1],
            100.0 * r.max_shift
        );
    }
    let scenario = flowhoi::sim::Scenario::new(&sim, &config)?;
    let hold = scenario.hold_test(sim.grasp_frame, 2.0)?;
    eprintln!(
        "static hold of the grasp at frame {} (no table, hands still, 2 s): {}",
        sim.grasp_frame,
        if hold.held {
            format!("held (moved {:.1} cm)", 100.0 * hold.displacement)
        } else {
            format!(
                "not held (lost contact after {})",
                hold.lost_contact_at
                    .map_or("-".into(), |t| format!("{t:.2} s"))
            )
        }
    );
    let (first, frames) = scenario.run_trial_recorded(0);
    let mut trials = vec![first.clone()];
    trials.extend((1..config.protocol.trials).map(|k| scenario.run_trial(k)));
    let result = flowhoi::sim::SequenceResult::new(stem.clone(), trials);
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let written =
        flowhoi::sim::output::write_outputs(out, &stem, &scenario, &result, &first, &frames)?;
    eprintln!(
        "{} trials in {:.1} s: SR {:.2}, HT {}",
        result.trials.len(),
        t0.elapsed().as_secs_f64(),
        result.success_rate,
        result
            .holding_time
            .map_or("- (no success)".into(), |h| format!("{h:.2} s"))
    );
    println!(
        "{}\n{}\n{}",
        written.json.display(),
        written.glb.display(),
        written.png.display()
    );
    Ok(ExitCode::SUCCESS)
}
