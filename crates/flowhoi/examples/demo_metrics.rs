//! The embedded demo's quality on the held-out synthetic test part, against a
//! nearest-neighbour retrieval baseline and the ground truth, printed as JSON (the numbers in
//! `docs/demo.md`).
//!
//! ```sh
//! cargo run --release -p flowhoi --example demo_metrics -- target/synth [limit] [model dir|demo] [ablation grasp dir]
//! ```
//! For each held-out sequence the generator gets its instruction, object and keyframes
//! (frame 0 and the grasp keyframe); the retrieval baseline returns the training window with
//! the same instruction whose keyframes are nearest (any training window if no instruction
//! matches); the keyframe-only retrieval baseline returns the nearest training window whatever
//! its instruction. The text-free baseline is the same model sampled with the null condition only
//! (CFG scale 0 in both stages: the unconditional branch that the 10% condition dropout
//! trains). AR uses the action classifier trained on the training part (with its default
//! offset augmentation; see `flowhoi::train::classifier`); `ar_smoothed` uses the same
//! classifier on motion smoothed over time (Gaussian, σ = 2 frames), which reads movement
//! rather than frame-to-frame jitter; `ar_unaugmented_classifier` the classifier fitted on the
//! clean sequences only (the AR `docs/demo.md` reported before), which a few degrees of object offset
//! fool.
//! `FLOWHOI_CFG=<scale>` overrides the CFG scale of both stages (default: the paper's 2.5).
//! `FLOWHOI_SIM=<trials>` also simulates every method's sequences on the Allegro hand
//! (`flowhoi-sim`, default protocol, that many trials each): SR and HT per method.
//!
//! `start_jump_cm` / `start_turn_deg`: how far the object moves and turns from the
//! transition frame (49, the given state) to the next, the start-pose error of a generator
//! that does not carry the transition state into the manipulation (the data: 0).
//! `carry_drift_cm`: how far the object moves, on average over frames 50–140 (before any
//! synthetic action lets go of it), in the frame of the wrist that holds it at the transition:
//! 0 when the hand carries it rigidly, as in the data; a generator whose object floats away
//! from the hand scores centimetres.
//!
//! With an ablation grasp model (e.g. `[model] prediction = "velocity"`, otherwise trained as
//! the demo's grasp model), the grasp stage (frames 0..=49) of both grasp models is compared
//! under the same noise: jerk, accelerations and the grasp error at the transition frame
//! (supp. Table B).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use flowhoi::data::dataset::{Dataset, Part, Sample};
use flowhoi::eval::{carry_drift, evaluate_prepared, prepare};
use flowhoi::flow::pipeline::GenerationConfig;
use flowhoi::generate::{Generator, InitialState, Request, StageModel, trained_config};
use flowhoi::hoi_repr::canonical::uncanonicalize;
use flowhoi::hoi_repr::rotation::{Rot6d, geodesic_distance, rotmat_from_rot6d};
use flowhoi::hoi_repr::{Hand, HoiSequence};
use flowhoi::mano::embedded::embedded_hand;
use flowhoi::metrics::report::SequenceRow;
use flowhoi::train::card::TrainedModel;
use flowhoi::train::classifier::{ClassifierConfig, train_classifier};
use nalgebra::Vector3;
use serde_json::json;

fn keyframes(s: &Sample) -> InitialState {
    InitialState::from_sequence(&s.sequence, 49).expect("a 200-frame window")
}

fn dist(a: &InitialState, b: &InitialState) -> f64 {
    a.keyframe_distance(b)
}

#[derive(Default)]
struct Agg {
    n: usize,
    correct: usize,
    correct_smoothed: usize,
    correct_unaugmented: usize,
    fde: f64,
    ge: f64,
    iv: f64,
    phy: usize,
    jerk: f64,
    ang_jerk: f64,
    acc_local: f64,
    start_jump: f64,
    start_turn: f64,
    carry_drift: f64,
    predicted: std::collections::BTreeMap<String, usize>,
    predicted_smoothed: std::collections::BTreeMap<String, usize>,
}

/// The three classifiers' answers for one sequence, (label, correct): the default
/// (augmented) one, the same smoothed, and the unaugmented one.
type Verdicts<'a> = [(&'a str, bool); 3];

/// How far the object jumps between the transition frame (49, clamped to the given state)
/// and the next: (metres, degrees).
fn start_jump(seq: &HoiSequence) -> (f64, f64) {
    let pose = |t: usize| {
        let r = &seq.as_slice()[t * 117..(t + 1) * 117];
        let rot = rotmat_from_rot6d(&Rot6d::from_slice(&r[111..117]).expect("6 values"));
        (Vector3::new(r[108], r[109], r[110]), rot)
    };
    let ((p0, r0), (p1, r1)) = (pose(49), pose(50));
    (
        f64::from((p1 - p0).norm()),
        f64::from(geodesic_distance(&r0, &r1).to_degrees()),
    )
}

/// Frames 50..141: after the transition and before any synthetic action lets go of the object
/// (`pass` releases at frame 49 + 92, `place` at 49 + 115); the data carries it rigidly there.
const CARRIED: std::ops::Range<usize> = 50..141;

impl Agg {
    /// `seq` is canonical (wrists relative to the object at frame 49).
    fn add(&mut self, row: &SequenceRow, verdicts: Option<Verdicts<'_>>, seq: &HoiSequence) {
        self.n += 1;
        let (jump, turn) = start_jump(seq);
        self.start_jump += jump;
        self.start_turn += turn;
        // The anchor of a canonical sequence is its own object position at frame 49 (the test
        // sequence's for a generated one, clamped there; the training window's for a
        // retrieved one).
        let anchor = seq
            .frame(49)
            .and_then(|f| f.object_translation())
            .expect("117-D");
        let carried = CARRIED.start..CARRIED.end.min(seq.frames());
        self.carry_drift +=
            carry_drift("", &uncanonicalize(seq, &anchor), 49, carried).expect("a 117-D sequence");
        if let Some([(name, correct), (name_s, correct_s), (_, correct_u)]) = verdicts {
            self.correct += usize::from(correct);
            self.correct_smoothed += usize::from(correct_s);
            self.correct_unaugmented += usize::from(correct_u);
            *self.predicted.entry(name.to_string()).or_default() += 1;
            *self
                .predicted_smoothed
                .entry(name_s.to_string())
                .or_default() += 1;
        }
        self.fde += row.fde_m.unwrap_or(0.0);
        self.ge += row.ge_m.unwrap_or(0.0);
        self.iv += row.physical.as_ref().map_or(0.0, |p| p.iv_cm3);
        self.phy += usize::from(row.phy == Some(true));
        self.jerk += row.jerk_m_s3.unwrap_or(0.0);
        self.ang_jerk += row.angular_jerk_rad_s3.unwrap_or(0.0);
        self.acc_local += row.acc_local_m_s2.unwrap_or(0.0);
    }

    fn json(&self) -> serde_json::Value {
        let n = self.n.max(1) as f64;
        json!({
            "sequences": self.n,
            "ar": self.correct as f64 / n,
            "ar_smoothed": self.correct_smoothed as f64 / n,
            "ar_unaugmented_classifier": self.correct_unaugmented as f64 / n,
            "fde_cm": 100.0 * self.fde / n,
            "ge_cm": 100.0 * self.ge / n,
            "iv_cm3": self.iv / n,
            "phy": self.phy as f64 / n,
            "jerk_m_s3": self.jerk / n,
            "angular_jerk_rad_s3": self.ang_jerk / n,
            "acc_local_m_s2": self.acc_local / n,
            "start_jump_cm": 100.0 * self.start_jump / n,
            "start_turn_deg": self.start_turn / n,
            "carry_drift_cm": 100.0 * self.carry_drift / n,
            "predicted_actions": self.predicted,
            "predicted_actions_smoothed": self.predicted_smoothed,
        })
    }
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(a.first().map_or("target/synth", String::as_str));
    let limit: usize = a.get(1).map_or(Ok(usize::MAX), |s| s.parse())?;
    let generator = match a.get(2).map(String::as_str) {
        Some(d) if d != "demo" => Generator::from_dir(std::path::Path::new(d), None)?,
        _ => Generator::demo()?,
    };
    let ablation = match a.get(3) {
        Some(d) => {
            let mut g = Generator::demo()?;
            let t = TrainedModel::load(std::path::Path::new(d), &Default::default())?;
            g.grasp = StageModel {
                model: t.model,
                normalizer: t.normalizer,
                source: d.clone(),
            };
            Some(g)
        }
        None => None,
    };
    let ds = Dataset::open(&dir)?;
    let train = ds.load(Some(("random", Part::Train)))?;
    let mut test = ds.load(Some(("random", Part::Test)))?;
    test.truncate(limit);
    let t0 = std::time::Instant::now();
    let classifier = train_classifier(
        &dir,
        Some(("random", Part::Train)),
        &ClassifierConfig::default(),
    )?;
    let classifier_s = t0.elapsed().as_secs_f64();
    let smoothed = train_classifier(
        &dir,
        Some(("random", Part::Train)),
        &ClassifierConfig {
            smoothing_sigma: 2.0,
            ..ClassifierConfig::default()
        },
    )?;
    let unaugmented = train_classifier(
        &dir,
        Some(("random", Part::Train)),
        &ClassifierConfig::unaugmented(),
    )?;
    let hands = [embedded_hand(Hand::Left), embedded_hand(Hand::Right)];
    let mut config = trained_config();
    if let Ok(v) = std::env::var("FLOWHOI_CFG") {
        let scale: f32 = v.parse()?;
        (config.grasp_cfg, config.interaction_cfg) = (scale, scale);
    }
    let text_free = GenerationConfig {
        grasp_cfg: 0.0,
        interaction_cfg: 0.0,
        ..trained_config()
    };
    let train_keys: Vec<InitialState> = train.iter().map(keyframes).collect();
    let [mut gt, mut model, mut nn, mut nn_keys, mut free] = <[Agg; 5]>::default();
    let [mut grasp_gt, mut grasp_x1, mut grasp_ablation] = <[Agg; 3]>::default();
    let mut sampling = 0.0;
    let mut per_sequence = Vec::new();
    let sim_trials: Option<usize> = std::env::var("FLOWHOI_SIM")
        .ok()
        .map(|v| v.parse())
        .transpose()?;
    let retargeters =
        flowhoi::sim::prepare::allegro_retargeters(&flowhoi::sim::prepare::sim_retarget_config())?;
    let sim_options = flowhoi::sim::prepare::PrepareOptions::default();
    // Per method (the order of the loop below), the sequences to simulate.
    let mut to_simulate: [Vec<flowhoi::sim::SimSequence>; 5] = Default::default();
    for (k, s) in test.iter().enumerate() {
        let mesh = flowhoi::mesh::load_object_mesh(ds.object_mesh_path(&s.meta.object)?)?;
        let label = classifier.label_index(&s.meta.intent).unwrap_or(usize::MAX);
        let len = s.meta.length;
        let state = keyframes(s);
        let t = std::time::Instant::now();
        let request = Request {
            text: &s.meta.text,
            object: &mesh,
            state: &state,
            batch: 1,
            seed: k as u32,
            scene: None,
        };
        let generated = generator
            .generate(&request, &config)?
            .remove(0)
            .slice_frames(0..len)?;
        sampling += t.elapsed().as_secs_f64();
        let unconditional = generator
            .generate(&request, &text_free)?
            .remove(0)
            .slice_frames(0..len)?;
        let same_text: Vec<usize> = (0..train.len())
            .filter(|&i| train[i].meta.text == s.meta.text)
            .collect();
        let nearest = |pool: &mut dyn Iterator<Item = usize>| -> anyhow::Result<HoiSequence> {
            let best = pool
                .min_by(|&i, &j| {
                    dist(&train_keys[i], &state).total_cmp(&dist(&train_keys[j], &state))
                })
                .expect("a training set");
            Ok(train[best]
                .sequence
                .slice_frames(0..len.min(train[best].meta.length))?)
        };
        let retrieved = if same_text.is_empty() {
            nearest(&mut (0..train.len()))?
        } else {
            nearest(&mut same_text.into_iter())?
        };
        let retrieved_keys = nearest(&mut (0..train.len()))?;
        let real = s.sequence.slice_frames(0..len)?;
        let anchor = s.meta.anchor.into();
        let world = |q: &HoiSequence| uncanonicalize(q, &anchor);
        let reference = prepare(&s.meta.id, &world(&real), hands, &mesh, 49)?;
        if let Some(g) = &ablation {
            let other = g.generate(&request, &config)?.remove(0);
            let grasp_ref = prepare(
                &s.meta.id,
                &world(&real.slice_frames(0..50)?),
                hands,
                &mesh,
                49,
            )?;
            for (agg, seq) in [
                (&mut grasp_gt, &real),
                (&mut grasp_x1, &generated),
                (&mut grasp_ablation, &other),
            ] {
                let p = prepare(
                    &s.meta.id,
                    &world(&seq.slice_frames(0..50)?),
                    hands,
                    &mesh,
                    49,
                )?;
                let row = evaluate_prepared(&p, &mesh, Some((&grasp_ref, 49)))?;
                agg.add(&row, None, seq);
            }
        }
        let displacement = |q: &HoiSequence| -> Vec<f32> {
            let o = |t: usize| &q.as_slice()[t * 117 + 108..t * 117 + 111];
            (0..3).map(|k| o(len - 1)[k] - o(49)[k]).collect()
        };
        let mut names = Vec::with_capacity(5);
        for (m, (agg, seq)) in [
            (&mut gt, &real),
            (&mut model, &generated),
            (&mut nn, &retrieved),
            (&mut nn_keys, &retrieved_keys),
            (&mut free, &unconditional),
        ]
        .into_iter()
        .enumerate()
        {
            if sim_trials.is_some() {
                to_simulate[m].push(flowhoi::sim::prepare::from_hoi(
                    &s.meta.id,
                    &world(seq),
                    hands,
                    &mesh,
                    49,
                    &sim_options,
                    &retargeters,
                )?);
            }
            let p = prepare(&s.meta.id, &world(seq), hands, &mesh, 49)?;
            let row = evaluate_prepared(&p, &mesh, Some((&reference, len - 1)))?;
            let plain = classifier.predict(seq, len).map_err(anyhow::Error::msg)?;
            let smooth = smoothed.predict(seq, len).map_err(anyhow::Error::msg)?;
            let old = unaugmented.predict(seq, len).map_err(anyhow::Error::msg)?;
            agg.add(
                &row,
                Some([
                    (&classifier.labels[plain], plain == label),
                    (&smoothed.labels[smooth], smooth == label),
                    (&unaugmented.labels[old], old == label),
                ]),
                seq,
            );
            names.push([&classifier.labels[plain], &smoothed.labels[smooth]]);
        }
        // `names` follows the order above: ground truth, model, two retrievals, text-free.
        per_sequence.push(json!({
            "id": s.meta.id,
            "intent": s.meta.intent,
            "text": s.meta.text,
            "object_displacement_after_grasp_m": {
                "ground_truth": displacement(&real),
                "flowhoi": displacement(&generated),
                "text_free": displacement(&unconditional),
            },
            "flowhoi_predicted": names[1],
            "text_free_predicted": names[4],
        }));
        eprint!("\r{}/{}", k + 1, test.len());
    }
    eprintln!();
    let sim = match sim_trials {
        None => None,
        Some(trials) => {
            let mut c = flowhoi::sim::SimConfig::default();
            c.protocol.trials = trials;
            let names = [
                "ground_truth",
                "flowhoi_demo",
                "nearest_neighbour_retrieval",
                "nearest_neighbour_keyframes_only",
                "text_free",
            ];
            let mut out = serde_json::Map::new();
            for (name, seqs) in names.iter().zip(&to_simulate) {
                let results = flowhoi::sim::simulate_all(seqs, &c, 0)
                    .into_iter()
                    .collect::<Result<Vec<_>, _>>()?;
                out.insert(
                    name.to_string(),
                    serde_json::to_value(flowhoi::sim::Summary::of(&results))?,
                );
            }
            Some(serde_json::Value::Object(out))
        }
    };
    println!(
        "{}",
        serde_json::to_string_pretty(&json!({
            "dataset": dir.display().to_string(),
            "split": "random/test",
            "sampler": "paper: 50 Euler steps, clamped transition; grasp prefix inpainted to t = 1 (trained_config)",
            "cfg_scale": [config.grasp_cfg, config.interaction_cfg],
            "seconds_per_generated_sequence": sampling / test.len().max(1) as f64,
            "classifier_training_seconds": classifier_s,
            "ground_truth": gt.json(),
            "flowhoi_demo": model.json(),
            "nearest_neighbour_retrieval": nn.json(),
            "nearest_neighbour_keyframes_only": nn_keys.json(),
            "text_free": free.json(),
            "simulation": sim,
            "grasp_stage_ablation": ablation.as_ref().map(|g| json!({
                "frames": "0..=49 (stage 1), same noise per sequence",
                "ablation_grasp_model": g.grasp.source,
                "ground_truth": grasp_gt.json(),
                "x1_prediction": grasp_x1.json(),
                "ablation": grasp_ablation.json(),
            })),
            "per_sequence": per_sequence,
        }))?
    );
    Ok(())
}
