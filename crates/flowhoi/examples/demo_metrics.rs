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
//! `FLOWHOI_REFINE=1` adds the contact refinement (`flowhoi-contact`, default config): the
//! demo's sequences refined, the ground truth refined, the ground truth with noise added
//! (every frame but the keyframes 0 and 49: wrists and object σ = 5 mm, hand and object
//! rotations σ = 2°, PCA coefficients σ = 0.1, seeded per sequence) and that refined.
//! `FLOWHOI_GUIDANCE=1` (with `FLOWHOI_REFINE=1`) also samples the demo with contact
//! guidance (`flowhoi::contact_guidance`, default settings, the same noise): that and that
//! refined.
//! `FLOWHOI_SIM=<trials>` also simulates every method's sequences on the Allegro hand
//! (`flowhoi-sim`, default protocol, that many trials each): SR and HT per method.
//! `FLOWHOI_CONTACT=<file.toml>` sets the contact refinement and guidance
//! (`flowhoi::contact::ContactConfig`).
//!
//! `per_sequence[k].phy_by_method` and `phy_misses_by_method` follow the order ground truth,
//! demo, retrieval, keyframe-only retrieval, text-free, then (with `FLOWHOI_REFINE`) demo
//! refined, ground truth refined, ground truth noisy, noisy refined, and (with
//! `FLOWHOI_GUIDANCE`) guided, guided and refined; a miss lists the frames without a joint
//! within 5 mm and each one's nearest joint distance (`flowhoi::metrics::report::PhyMisses`).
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
    id: f64,
    cr: f64,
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
        self.id += row.physical.as_ref().map_or(0.0, |p| p.id_cm);
        self.cr += row.physical.as_ref().map_or(0.0, |p| p.cr);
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
            "id_cm": self.id / n,
            "cr": self.cr / n,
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

/// The ground truth with seeded Gaussian noise on every frame but the keyframes (0 and 49).
fn noisy(seq: &HoiSequence, seed: u64) -> HoiSequence {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(1);
    let mut uniform = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (((state >> 11) as f64) + 0.5) / ((1u64 << 53) as f64)
    };
    let mut gauss = move |s: f64| {
        let (u, v) = (uniform(), uniform());
        (s * (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
    };
    let mut out = seq.clone();
    let turn = |g: &mut dyn FnMut(f64) -> f32| {
        let s = 2f64.to_radians();
        flowhoi::hoi_repr::rotation::rotmat_from_axis_angle(&Vector3::new(g(s), g(s), g(s)))
    };
    for t in (0..seq.frames()).filter(|&t| t != 0 && t != 49) {
        let v = seq.frame(t).expect("in range");
        let mut f = out.frame_mut(t).expect("in range");
        for h in Hand::BOTH {
            let w = v.wrist_position(h) + Vector3::new(gauss(0.005), gauss(0.005), gauss(0.005));
            f.set_wrist_position(h, w);
            let r = turn(&mut gauss) * v.orientation(h);
            f.set_orientation_6d(h, &flowhoi::hoi_repr::rotation::rot6d_from_rotmat(&r));
            let pca: Vec<f32> = v.pose_pca(h).iter().map(|&c| c + gauss(0.1)).collect();
            f.set_pose_pca(h, &pca).expect("24 values");
        }
        let p = v.object_pose().expect("117-D");
        let moved = flowhoi::hoi_repr::object_pose::ObjectPose::from_column_rotation(
            &(turn(&mut gauss) * p.world_r_obj()),
            p.world_t_obj() + Vector3::new(gauss(0.005), gauss(0.005), gauss(0.005)),
        );
        f.set_object_pose(&moved).expect("117-D");
    }
    out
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
    let refine_on = std::env::var("FLOWHOI_REFINE").is_ok_and(|v| v == "1");
    let hand_models = flowhoi::mano::HandModels::embedded();
    // `FLOWHOI_CONTACT=<file.toml>`: other contact-objective settings.
    let contact: flowhoi::contact::ContactConfig = match std::env::var("FLOWHOI_CONTACT") {
        Ok(p) => toml::from_str(&std::fs::read_to_string(p)?)?,
        Err(_) => flowhoi::contact::ContactConfig::default(),
    };
    let mut refine_seconds = 0.0;
    let mut refine_reports = Vec::new();
    // flowhoi refined, ground truth refined, noisy ground truth, noisy ground truth refined.
    let mut refined_aggs: [Agg; 4] = Default::default();
    let guidance_on = std::env::var("FLOWHOI_GUIDANCE").is_ok_and(|v| v == "1");
    let mut guidance = flowhoi::contact_guidance::ContactGuidanceConfig {
        objective: contact.clone(),
        ..Default::default()
    };
    // `FLOWHOI_GUIDANCE_SCALE=<λ>`, `FLOWHOI_GUIDANCE_FROM=<t>`: other guidance settings.
    if let Ok(v) = std::env::var("FLOWHOI_GUIDANCE_SCALE") {
        guidance.scale = v.parse()?;
    }
    if let Ok(v) = std::env::var("FLOWHOI_GUIDANCE_FROM") {
        guidance.from = v.parse()?;
    }
    let mut guided_sampling = 0.0;
    // guided, guided + refined.
    let mut guided_aggs: [Agg; 2] = Default::default();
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
    let mut to_simulate: [Vec<flowhoi::sim::SimSequence>; 11] = Default::default();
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
            contact_guidance: None,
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
        let mut guided: Vec<HoiSequence> = Vec::new();
        if guidance_on {
            let t = std::time::Instant::now();
            let g = generator
                .generate(
                    &Request {
                        contact_guidance: Some((&guidance, &hand_models)),
                        ..request
                    },
                    &config,
                )?
                .remove(0)
                .slice_frames(0..len)?;
            guided_sampling += t.elapsed().as_secs_f64();
            let (r, _) = flowhoi::contact::refine(&world(&g), &hand_models, &mesh, &contact)?;
            let r = flowhoi::hoi_repr::canonical::canonicalize_with_anchor(&r, anchor)?.sequence;
            guided.extend([g, r]);
        }
        let mut extra: Vec<HoiSequence> = Vec::new();
        if refine_on {
            let noisy_gt = noisy(&real, k as u64);
            for (src, source) in [
                (&generated, "flowhoi_demo"),
                (&real, "ground_truth"),
                (&noisy_gt, "ground_truth_noisy"),
            ] {
                let t = std::time::Instant::now();
                // The objective needs hands and object in one frame: refine in world
                // coordinates, then canonicalise again with the same anchor.
                let (r, report) =
                    flowhoi::contact::refine(&world(src), &hand_models, &mesh, &contact)?;
                let r =
                    flowhoi::hoi_repr::canonical::canonicalize_with_anchor(&r, anchor)?.sequence;
                if source == "flowhoi_demo" {
                    refine_seconds += t.elapsed().as_secs_f64();
                }
                {
                    refine_reports.push(json!({
                        "id": s.meta.id,
                        "source": source,
                        "fingers": report.plan.fingers,
                        "iterations": report.iterations,
                        "seconds": report.seconds,
                        "hands": report.plan.hands.iter().map(|h| h.name()).collect::<Vec<_>>(),
                        "held": [report.plan.held.start(), report.plan.held.end()],
                        "before": report.before,
                        "after": report.after,
                    }));
                }
                extra.push(r);
            }
            extra.insert(2, noisy_gt);
        }
        let mut names = Vec::with_capacity(5);
        let mut phy_by_method = Vec::with_capacity(9);
        let mut phy_misses_by_method = Vec::with_capacity(9);
        let [r_model, r_gt, r_noisy, r_noisy_refined] = &mut refined_aggs;
        let mut methods: Vec<(&mut Agg, &HoiSequence)> = vec![
            (&mut gt, &real),
            (&mut model, &generated),
            (&mut nn, &retrieved),
            (&mut nn_keys, &retrieved_keys),
            (&mut free, &unconditional),
        ];
        if let [a, b, c, d] = &extra[..] {
            methods.extend([(r_model, a), (r_gt, b), (r_noisy, c), (r_noisy_refined, d)]);
        }
        let [g_only, g_refined] = &mut guided_aggs;
        if let [a, b] = &guided[..] {
            methods.extend([(g_only, a), (g_refined, b)]);
        }
        for (m, (agg, seq)) in methods.into_iter().enumerate() {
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
            phy_by_method.push(row.phy == Some(true));
            phy_misses_by_method.push(row.phy_misses.clone());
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
            "phy_by_method": phy_by_method,
            // Per method, the frames that failed Phy and their nearest joint's distance.
            "phy_misses_by_method": phy_misses_by_method,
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
                "flowhoi_demo_refined",
                "ground_truth_refined",
                "ground_truth_noisy",
                "ground_truth_noisy_refined",
                "flowhoi_demo_guided",
                "flowhoi_demo_guided_refined",
            ];
            let mut out = serde_json::Map::new();
            for (name, seqs) in names.iter().zip(&to_simulate) {
                if seqs.is_empty() {
                    continue;
                }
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
            "contact_refinement": refine_on.then(|| json!({
                "config": contact,
                "seconds_per_generated_sequence": refine_seconds / test.len().max(1) as f64,
                "flowhoi_demo_refined": refined_aggs[0].json(),
                "ground_truth_refined": refined_aggs[1].json(),
                "ground_truth_noisy": refined_aggs[2].json(),
                "ground_truth_noisy_refined": refined_aggs[3].json(),
                "per_sequence": refine_reports,
            })),
            "contact_guidance": guidance_on.then(|| json!({
                "config": guidance,
                "seconds_per_generated_sequence": guided_sampling / test.len().max(1) as f64,
                "flowhoi_demo_guided": guided_aggs[0].json(),
                "flowhoi_demo_guided_refined": guided_aggs[1].json(),
            })),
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
