//! Simulation speed, printed as JSON: one trial of a 200-frame (10 s) sequence on one core,
//! and a set of sequences × 10 trials on one thread and on all cores.
//!
//! ```text
//! cargo run --release --example sim_bench -- [SEQUENCES] [DATASET_DIR]
//! ```
//! Uses the synthetic test part of `target/sim_synth/dataset` (written by the `sim_synth`
//! example, or synthesised here: 1000 sequences, seed 2026).
use std::path::PathBuf;
use std::time::Instant;

use flowhoi::data::dataset::{Dataset, Part};
use flowhoi::data::synth::{SynthConfig, synthesize};
use flowhoi::mano::HandModels;
use flowhoi::mesh::load_object_mesh;
use flowhoi::sim::prepare::{PrepareOptions, allegro_retargeters, from_hoi, sim_retarget_config};
use flowhoi::sim::{Scenario, SimConfig, simulate_all};
use serde_json::json;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.first().map_or(Ok(20), |a| a.parse())?;
    let dir = args
        .get(1)
        .map_or_else(|| PathBuf::from("target/sim_synth/dataset"), PathBuf::from);
    let hands = HandModels::embedded();
    if !dir.join("manifest.json").is_file() {
        let cfg = SynthConfig {
            sequences: 1000,
            ..SynthConfig::default()
        };
        synthesize(&dir, &hands, &cfg)?;
    }
    let ds = Dataset::open(&dir)?;
    let samples = ds.load(Some(("random", Part::Test)))?;
    let tg = ds.manifest.grasp_frames - 1;
    let retargeters = allegro_retargeters(&sim_retarget_config())?;
    let options = PrepareOptions::default();
    let t0 = Instant::now();
    let mut seqs = Vec::new();
    for s in samples.iter().take(n) {
        let mesh = load_object_mesh(ds.object_mesh_path(&s.meta.object)?)?;
        let world = s.world_sequence()?;
        seqs.push(from_hoi(
            &s.meta.id,
            &world,
            hands.pair(),
            &mesh,
            tg,
            &options,
            &retargeters,
        )?);
    }
    let prepare_s = t0.elapsed().as_secs_f64() / seqs.len().max(1) as f64;
    let config = SimConfig::default();
    // One trial at a time on this thread: the scenario (VHACD) built outside the timing.
    let mut trial_s = Vec::new();
    let mut scenario_s = Vec::new();
    for s in seqs.iter().take(5) {
        let t = Instant::now();
        let sc = Scenario::new(s, &config)?;
        scenario_s.push(t.elapsed().as_secs_f64());
        for k in 0..3 {
            let t = Instant::now();
            std::hint::black_box(sc.run_trial(k));
            trial_s.push((
                t.elapsed().as_secs_f64(),
                s.object_poses.len(),
                s.hands.len(),
            ));
        }
    }
    let frames = trial_s.first().map_or(0, |t| t.1);
    let mean = trial_s.iter().map(|t| t.0).sum::<f64>() / trial_s.len().max(1) as f64;
    let mut by_hands = [0.0f64; 3];
    let mut counts = [0usize; 3];
    for (t, _, h) in &trial_s {
        by_hands[*h] += t;
        counts[*h] += 1;
    }
    let timed = |threads| {
        let t = Instant::now();
        let r = simulate_all(&seqs, &config, threads);
        let s = t.elapsed().as_secs_f64();
        (s, r.iter().filter(|r| r.is_ok()).count())
    };
    let (one, ok1) = timed(1);
    let (all, ok2) = timed(0);
    println!(
        "{}",
        json!({
            "frames_per_trial": frames,
            "simulated_seconds_per_trial": (frames.saturating_sub(1)) as f64 / 20.0,
            "physics_hz": config.world.physics_hz,
            "solver_iterations": config.world.solver_iterations,
            "one_trial_one_core_s": mean,
            "one_trial_one_hand_s": (counts[1] > 0).then(|| by_hands[1] / counts[1] as f64),
            "one_trial_two_hands_s": (counts[2] > 0).then(|| by_hands[2] / counts[2] as f64),
            "real_time_factor": (frames.saturating_sub(1)) as f64 / 20.0 / mean,
            "scenario_build_s": scenario_s.iter().sum::<f64>() / scenario_s.len().max(1) as f64,
            "prepare_per_sequence_s": prepare_s,
            "sequences": seqs.len(),
            "trials_per_sequence": config.protocol.trials,
            "all_trials_one_thread_s": one,
            "all_trials_all_cores_s": all,
            "cores": std::thread::available_parallelism().map_or(1, |n| n.get()),
            "speedup": one / all,
            "ok": [ok1, ok2],
        })
    );
    Ok(())
}
