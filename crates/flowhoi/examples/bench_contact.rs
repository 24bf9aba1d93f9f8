//! How long the contact refinement takes and where the time goes, on the embedded demo's
//! sequences for held-out synthetic inputs, printed as JSON (the numbers in `docs/contact.md`).
//!
//! ```sh
//! cargo run --release -p flowhoi --example bench_contact -- target/synth [sequences] [rounds]
//! ```
//! Per sequence: the frames held, the LM steps, and the wall time of `flowhoi_contact::refine`
//! split into the normal equations (residuals with their Jacobians, assembly), the trial
//! points' residuals and the rest (the banded Cholesky solves, the write-back); the best of
//! `rounds` runs (default 3). Also the sampling time of the same sequence, for scale.
//! `FLOWHOI_CONTACT=<file.toml>` times other contact-objective settings.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use flowhoi::contact::{ContactConfig, refine};
use flowhoi::data::dataset::{Dataset, Part};
use flowhoi::generate::{Generator, InitialState, Request, trained_config};
use flowhoi::hoi_repr::canonical::uncanonicalize;
use serde_json::json;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(a.first().map_or("target/synth", String::as_str));
    let limit: usize = a.get(1).map_or(Ok(10), |s| s.parse())?;
    let rounds: usize = a.get(2).map_or(Ok(3), |s| s.parse())?;
    let ds = Dataset::open(&dir)?;
    let mut test = ds.load(Some(("random", Part::Test)))?;
    test.truncate(limit);
    let generator = Generator::demo()?;
    let hands = flowhoi::mano::HandModels::embedded();
    // `FLOWHOI_CONTACT=<file.toml>`: other contact-objective settings (as demo_metrics).
    let cfg: ContactConfig = match std::env::var("FLOWHOI_CONTACT") {
        Ok(p) => toml::from_str(&std::fs::read_to_string(p)?)?,
        Err(_) => ContactConfig::default(),
    };
    let config = trained_config();
    let mut rows = Vec::new();
    let (mut total, mut sampling) = (0.0, 0.0);
    for (k, s) in test.iter().enumerate() {
        let mesh = flowhoi::mesh::load_object_mesh(ds.object_mesh_path(&s.meta.object)?)?;
        let state = InitialState::from_sequence(&s.sequence, 49)?;
        let t = std::time::Instant::now();
        let seq = generator
            .generate(
                &Request {
                    text: &s.meta.text,
                    object: &mesh,
                    state: &state,
                    batch: 1,
                    seed: k as u32,
                    scene: None,
                    contact_guidance: None,
                },
                &config,
            )?
            .remove(0);
        sampling += t.elapsed().as_secs_f64();
        let world = uncanonicalize(&seq, &s.meta.anchor.into());
        let mut best: Option<flowhoi::contact::RefineReport> = None;
        for _ in 0..rounds.max(1) {
            let (_, r) = refine(&world, &hands, &mesh, &cfg)?;
            if best.as_ref().is_none_or(|b| r.seconds < b.seconds) {
                best = Some(r);
            }
        }
        let r = best.expect("one round");
        total += r.seconds;
        rows.push(json!({
            "id": s.meta.id,
            "frames": seq.frames(),
            "held": [r.plan.held.start(), r.plan.held.end()],
            "hands": r.plan.hands.len(),
            "iterations": r.iterations,
            "stop": r.stop,
            "cost_history": r.cost_history,
            "seconds": r.seconds,
            "normal_equations_s": r.seconds_normal_equations,
            "trials_s": r.seconds_trials,
            "solve_and_rest_s": r.seconds - r.seconds_normal_equations - r.seconds_trials,
        }));
        eprint!("\r{}/{}", k + 1, test.len());
    }
    eprintln!();
    let n = rows.len().max(1) as f64;
    println!(
        "{}",
        serde_json::to_string_pretty(&json!({
            "dataset": dir.display().to_string(),
            "threads": std::thread::available_parallelism().map_or(1, |n| n.get()),
            "mean_refine_seconds": total / n,
            "mean_sampling_seconds": sampling / n,
            "sequences": rows,
        }))?
    );
    Ok(())
}
