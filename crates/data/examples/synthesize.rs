//! Writes a procedural HOI dataset and prints a JSON report (timing, grasp success, contact
//! statistics at the transition frame).
//!
//! ```text
//! cargo run --release -p flowhoi-data --example synthesize -- target/synth [sequences] [seed]
//! ```
use std::time::Instant;

use flowhoi_data::dataset::Dataset;
use flowhoi_data::synth::{SynthConfig, synthesize};
use flowhoi_hoi_repr::Hand;
use flowhoi_mano::HandModels;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = args.next().unwrap_or_else(|| "target/synth".into());
    let mut cfg = SynthConfig::default();
    if let Some(n) = args.next() {
        cfg.sequences = n.parse()?;
    }
    if let Some(s) = args.next() {
        cfg.seed = s.parse()?;
    }
    let t = Instant::now();
    let report = synthesize(dir.as_ref(), &HandModels::embedded(), &cfg)?;
    let secs = t.elapsed().as_secs_f64();
    // Contact at the transition frame: fingertip joint distances (OpenPose 4, 8, 12, 16, 20)
    // of the hand closest to the object; penetration: the deepest joint over all frames.
    let ds = Dataset::open(&dir)?;
    let all = ds.load(None)?;
    let (mut touching, mut deepest, mut mean_pen) = (0usize, 0.0f32, 0.0f64);
    for s in &all {
        let f = s.sequence.frame(cfg.grasp_frames - 1)?;
        let best = Hand::BOTH
            .iter()
            .map(|&h| {
                let d = f.joint_distances(h);
                [4, 8, 12, 16, 20]
                    .iter()
                    .filter(|&&j| d[j].abs() < 0.01)
                    .count()
            })
            .max()
            .unwrap_or(0);
        if best >= 3 {
            touching += 1;
        }
        let mut worst = 0.0f32;
        for t in 0..s.meta.length {
            let fr = s.sequence.frame(t)?;
            for h in Hand::BOTH {
                worst = worst.max(-fr.joint_distances(h).iter().copied().fold(0.0, f32::min));
            }
        }
        deepest = deepest.max(worst);
        mean_pen += f64::from(worst);
    }
    let mut actions = std::collections::BTreeMap::<String, usize>::new();
    for m in &ds.manifest.sequences {
        *actions.entry(m.intent.clone()).or_default() += 1;
    }
    println!(
        "{}",
        serde_json::json!({
            "sequences": all.len(),
            "seconds": secs,
            "grasps_meeting_contact_hypotheses": report.grasps_ok,
            "transition_frames_with_3_tips_within_1cm": touching,
            "deepest_joint_penetration_m": deepest,
            "mean_per_sequence_deepest_joint_penetration_m": mean_pen / all.len().max(1) as f64,
            "actions": actions,
        })
    );
    Ok(())
}
