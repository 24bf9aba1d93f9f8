//! SR and HT (`flowhoi-sim`) of the embedded demo's generated sequences, the ground truth and
//! the instruction-matched retrieval baseline, on the held-out synthetic sequences of
//! `docs/demo.md` (the same sequences, seeds and keyframes as `demo_metrics`), as JSON.
//!
//! ```sh
//! cargo run --release -p flowhoi --example demo_sim -- target/synth [limit] [trials]
//! ```
//! `demo_metrics` with `FLOWHOI_SIM=<trials>` gives the same columns beside all its others;
//! this one skips the classifiers and the other baselines.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use flowhoi::data::dataset::{Dataset, Part, Sample};
use flowhoi::generate::{Generator, InitialState, Request, trained_config};
use flowhoi::hoi_repr::canonical::uncanonicalize;
use flowhoi::hoi_repr::{Hand, HoiSequence};
use flowhoi::mano::embedded::embedded_hand;
use flowhoi::sim::prepare::{PrepareOptions, allegro_retargeters, from_hoi, sim_retarget_config};
use flowhoi::sim::{SimConfig, SimSequence, Summary, simulate_all};
use serde_json::json;

fn keyframes(s: &Sample) -> InitialState {
    InitialState::from_sequence(&s.sequence, 49).expect("a 200-frame window")
}

fn dist(a: &InitialState, b: &InitialState) -> f64 {
    a.keyframe_distance(b)
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(a.first().map_or("target/synth", String::as_str));
    let limit: usize = a.get(1).map_or(Ok(40), |s| s.parse())?;
    let trials: usize = a.get(2).map_or(Ok(10), |s| s.parse())?;
    let generator = Generator::demo()?;
    let ds = Dataset::open(&dir)?;
    let train = ds.load(Some(("random", Part::Train)))?;
    let mut test = ds.load(Some(("random", Part::Test)))?;
    test.truncate(limit);
    let hands = [embedded_hand(Hand::Left), embedded_hand(Hand::Right)];
    let config = trained_config();
    let train_keys: Vec<InitialState> = train.iter().map(keyframes).collect();
    let retargeters = allegro_retargeters(&sim_retarget_config())?;
    let options = PrepareOptions::default();
    let mut methods: [Vec<SimSequence>; 3] = Default::default();
    let t0 = std::time::Instant::now();
    for (k, s) in test.iter().enumerate() {
        let mesh = flowhoi::mesh::load_object_mesh(ds.object_mesh_path(&s.meta.object)?)?;
        let len = s.meta.length;
        let state = keyframes(s);
        let request = Request {
            text: &s.meta.text,
            object: &mesh,
            state: &state,
            batch: 1,
            seed: k as u32,
            scene: None,
            contact_guidance: None,
        };
        let generated = generator
            .generate(&request, &config)?
            .remove(0)
            .slice_frames(0..len)?;
        let same_text: Vec<usize> = (0..train.len())
            .filter(|&i| train[i].meta.text == s.meta.text)
            .collect();
        let pool: Vec<usize> = if same_text.is_empty() {
            (0..train.len()).collect()
        } else {
            same_text
        };
        let best = pool
            .into_iter()
            .min_by(|&i, &j| dist(&train_keys[i], &state).total_cmp(&dist(&train_keys[j], &state)))
            .expect("a training set");
        let retrieved = train[best]
            .sequence
            .slice_frames(0..len.min(train[best].meta.length))?;
        let real = s.sequence.slice_frames(0..len)?;
        let anchor = s.meta.anchor.into();
        let world = |q: &HoiSequence| uncanonicalize(q, &anchor);
        for (m, seq) in [&real, &generated, &retrieved].into_iter().enumerate() {
            methods[m].push(from_hoi(
                &s.meta.id,
                &world(seq),
                hands,
                &mesh,
                49,
                &options,
                &retargeters,
            )?);
        }
        eprint!("\r{}/{}", k + 1, test.len());
    }
    eprintln!();
    let prepare_s = t0.elapsed().as_secs_f64();
    let mut c = SimConfig::default();
    c.protocol.trials = trials;
    let mut out = serde_json::Map::new();
    let mut per_sequence = Vec::new();
    for (name, seqs) in [
        "ground_truth",
        "flowhoi_demo",
        "nearest_neighbour_retrieval",
    ]
    .iter()
    .zip(&methods)
    {
        let results = simulate_all(seqs, &c, 0)
            .into_iter()
            .collect::<Result<Vec<_>, _>>()?;
        per_sequence.push(json!({
            "method": name,
            "sr": results.iter().map(|r| r.success_rate).collect::<Vec<_>>(),
        }));
        out.insert(
            name.to_string(),
            serde_json::to_value(Summary::of(&results))?,
        );
    }
    println!(
        "{}",
        serde_json::to_string_pretty(&json!({
            "dataset": dir.display().to_string(),
            "split": "random/test",
            "sequences": test.len(),
            "trials": trials,
            "generation_and_preparation_s": prepare_s,
            "summary": out,
            "per_sequence": per_sequence,
        }))?
    );
    Ok(())
}
