//! Simulates the procedural data's ground truth on the Allegro hand: SR and HT of held-out
//! sequences (issue 27's protocol check), and the controls that must fail.
//!
//! ```text
//! cargo run --release --example sim_synth -- [SEQUENCES] [TRIALS] [DATASET_DIR]
//! ```
//! Synthesises 1000 sequences (seed 2026, 10 % held out) into `target/sim_synth/dataset`
//! unless DATASET_DIR is given, takes the first SEQUENCES (default 100) of the test part, and
//! prints one JSON line per sequence, a summary, and the three controls that must fail.
//!
//! The knobs of the investigation in `docs/simulation.md` ("What limits SR"), as environment
//! variables: retargeting `SIM_SCALE` (keypoint scale), `SIM_SCENE` (scene scale),
//! `SIM_WRIST` / `SIM_WROT` / `SIM_LOCAL` (cost weights), `SIM_TIPS` (fingertips and knuckles
//! only); the simulation `SIM_GRIP`, `SIM_K`, `SIM_TAU`, `SIM_MU`, `SIM_DENSITY`, `SIM_HZ`,
//! `SIM_ITERS`, `SIM_HULL`, `SIM_NOTABLE` (robot ignores the table), `SIM_APPROACH` (the object
//! free from frame 0); diagnostics `SIM_DIAG` (fingertip distances at the grasp frame),
//! `SIM_RETDIAG` (retargeting errors), `SIM_TRACE=<k>` (frame by frame, sequence k),
//! `SIM_FREE` (the object moved 5 m away: free-space tracking); the grasp refinement
//! `SIM_NOREFINE` (off), `SIM_SQUEEZE`, `SIM_JW` / `SIM_BW` (joint and wrist weights),
//! `SIM_BAL` (balance weight; torque 10x), `SIM_NOTHUMB`, `SIM_PEN` (penetration weight),
//! `SIM_TCLEAR` (table clearance); `SIM_HOLD` (the static hold test of each grasp instead of
//! the protocol), `SIM_NOCONTROLS` (skip the controls); `SIM_HELD` (the lift-held success
//! rule); `SIM_FREEZE` (the grasp's joint angles kept while the reference hand touches);
//! `SIM_DEPTH` (how deep the reference grasp's links sit in the object at `t_g`).
use std::path::PathBuf;

use flowhoi::data::dataset::{Dataset, Part};
use flowhoi::data::synth::{SynthConfig, synthesize};
use flowhoi::hoi_repr::mesh::ObjectMesh;
use flowhoi::mano::HandModels;
use flowhoi::scene_tokens::ply::read_ply_mesh;
use flowhoi::sim::prepare::{
    PrepareOptions, allegro_retargeters, from_hoi_reported, sim_retarget_config,
};
use flowhoi::sim::{SequenceResult, SimConfig, SimSequence, Summary, simulate_all};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.first().map_or(Ok(100), |a| a.parse())?;
    let trials: usize = args.get(1).map_or(Ok(10), |a| a.parse())?;
    let dir = match args.get(2) {
        Some(d) => PathBuf::from(d),
        None => {
            let d = PathBuf::from("target/sim_synth/dataset");
            if !d.join("manifest.json").is_file() {
                let cfg = SynthConfig {
                    sequences: 1000,
                    ..SynthConfig::default()
                };
                synthesize(&d, &HandModels::embedded(), &cfg)?;
            }
            d
        }
    };
    let hands = HandModels::embedded();
    let ds = Dataset::open(&dir)?;
    let samples = ds.load(Some(("random", Part::Test)))?;
    let tg = ds.manifest.grasp_frames - 1;
    let env = |k: &str| std::env::var(k).ok();
    let mut rc = sim_retarget_config();
    if let Some(v) = env("SIM_SCALE") {
        rc.keypoint_scale = v.parse()?;
    }
    if let Some(v) = env("SIM_WRIST") {
        rc.weights.wrist_position = v.parse()?;
    }
    if let Some(v) = env("SIM_WROT") {
        rc.weights.wrist_rotation = v.parse()?;
    }
    if let Some(v) = env("SIM_LOCAL") {
        rc.weights.local_vector = v.parse()?;
    }
    let retargeters = if env("SIM_TIPS").is_some() {
        let mk = |side| -> anyhow::Result<flowhoi::retarget::HandRetargeter> {
            let m = flowhoi::retarget::allegro::mapping(side);
            let keep = [0usize, 4, 5, 8, 9, 12, 13, 16];
            let pairs: Vec<(usize, &str)> = m
                .iter()
                .filter(|(k, _)| keep.contains(k))
                .map(|(k, n)| (*k, n.as_str()))
                .collect();
            let hand =
                flowhoi::retarget::RobotHand::new(flowhoi::retarget::allegro::tree(side)?, &pairs)?;
            Ok(flowhoi::retarget::HandRetargeter::new(hand, rc.clone())?)
        };
        [
            mk(flowhoi::hoi_repr::Hand::Left)?,
            mk(flowhoi::hoi_repr::Hand::Right)?,
        ]
    } else {
        allegro_retargeters(&rc)?
    };
    let mut options = PrepareOptions::default();
    if let Some(v) = env("SIM_SCENE") {
        options.scene_scale = v.parse()?;
    }
    if env("SIM_NOREFINE").is_some() {
        options.grasp = None;
    }
    if let Some(g) = options.grasp.as_mut() {
        if let Some(v) = env("SIM_SQUEEZE") {
            g.squeeze = v.parse()?;
        }
        if let Some(v) = env("SIM_JW") {
            g.joint_weight = v.parse()?;
        }
        if let Some(v) = env("SIM_BW") {
            g.base_weight = v.parse()?;
        }
        if let Some(v) = env("SIM_BAL") {
            g.balance_weight = v.parse()?;
            g.torque_weight = 10.0 * g.balance_weight;
        }
        if let Some(v) = env("SIM_PEN") {
            g.penetration_weight = v.parse()?;
        }
        if let Some(v) = env("SIM_TCLEAR") {
            g.support_clearance = v.parse()?;
        }
        if env("SIM_NOTHUMB").is_some() {
            g.require_thumb = false;
        }
    }
    let t0 = std::time::Instant::now();
    let mut seqs: Vec<SimSequence> = Vec::new();
    for s in samples.iter().take(n) {
        let m = read_ply_mesh(ds.object_mesh_path(&s.meta.object)?)?;
        let mesh = ObjectMesh::new(m.vertices.iter().map(|&v| v.into()).collect(), m.faces)?;
        let world = s.world_sequence()?;
        let name = format!("{} {} {}", s.meta.id, s.meta.intent, s.meta.object);
        let (seq, reports) = from_hoi_reported(
            &name,
            &world,
            hands.pair(),
            &mesh,
            tg,
            &options,
            &retargeters,
        )?;
        if env("SIM_DIAG").is_some() {
            for (side, r) in reports {
                println!(
                    "{name} {side:?} grasp refinement {}",
                    serde_json::to_string(&r)?
                );
            }
        }
        seqs.push(seq);
    }
    if env("SIM_DIAG").is_some() {
        for s in &seqs {
            let g = s.grasp_frame;
            let pose = s.object_poses[g].cast::<f32>();
            for h in &s.hands {
                let tree = flowhoi::retarget::allegro::tree(h.side)?;
                let poses = tree.link_poses(&h.joints[g])?;
                let mut line = format!("{} {:?}:", s.name, h.side);
                for name in [
                    "link_3.0_tip",
                    "link_7.0_tip",
                    "link_11.0_tip",
                    "link_15.0_tip",
                    "base_link",
                ] {
                    let l = tree.link_index(name)?;
                    let w = (h.base[g] * poses[l]).translation.vector.cast::<f32>();
                    let local = pose.inverse_transform_point(&nalgebra::Point3::from(w));
                    let sp = s.object.closest_point(&local);
                    let d = (sp.point - local).norm() * if sp.inside { -1.0 } else { 1.0 };
                    line += &format!(" {name}={:.1}cm", d * 100.0);
                }
                println!("{line}");
            }
        }
    }
    if env("SIM_FREE").is_some() {
        for s in &mut seqs {
            for p in &mut s.object_poses {
                p.translation.vector.x += 5.0;
            }
        }
    }
    if env("SIM_RETDIAG").is_some() {
        for s in samples.iter().take(n) {
            let world = s.world_sequence()?;
            let d = flowhoi::export::decode::decode(&world, hands.pair()[0], hands.pair()[1])?;
            for (h, tr) in d.hands.iter().enumerate() {
                let t = flowhoi::sim::prepare::hand_targets(tr)?;
                let r = retargeters[h].solve_trajectory(&t)?;
                let rot: f64 = r.wrist_rotation_errors.iter().sum::<f64>()
                    / r.wrist_rotation_errors.len() as f64;
                let tg = r.keypoint_errors[tg]
                    .iter()
                    .map(|e| format!("{:.1}", e * 100.0))
                    .collect::<Vec<_>>()
                    .join(" ");
                println!(
                    "{} hand {h}: mean kp err {:.1} cm, wrist rot {:.1} deg; at tg per kp cm: {tg}",
                    s.meta.id,
                    r.mean_keypoint_error() * 100.0,
                    rot.to_degrees()
                );
            }
        }
    }
    if env("SIM_FREEZE").is_some() {
        // Experiment: the grasp's joint angles kept while the reference hand touches.
        for s in &mut seqs {
            let g = s.grasp_frame;
            for h in &mut s.hands {
                let grasp = h.joints[g].clone();
                for f in g + 1..h.joints.len() {
                    if h.contact.get(f).copied().unwrap_or(false) {
                        h.joints[f] = grasp.clone();
                    }
                }
            }
        }
    }
    let prep = t0.elapsed().as_secs_f64();
    let mut config = SimConfig::default();
    config.protocol.trials = trials;
    if let Some(v) = env("SIM_K") {
        config.robot.stiffness = v.parse()?;
    }
    if let Some(v) = env("SIM_TAU") {
        config.robot.max_torque = v.parse()?;
    }
    if let Some(v) = env("SIM_MU") {
        config.robot.friction = v.parse()?;
        config.object.friction = v.parse()?;
    }
    if let Some(v) = env("SIM_DENSITY") {
        config.object.density = v.parse()?;
    }
    if env("SIM_NOTABLE").is_some() {
        config.world.robot_touches_support = false;
    }
    if env("SIM_APPROACH").is_some() {
        config.protocol.fix_object_until_grasp = false;
    }
    if env("SIM_HELD").is_some() {
        config.protocol.rule = flowhoi::sim::SuccessRule::LiftHeld;
    }
    if let Some(v) = env("SIM_GRIP") {
        config.robot.grip_offset = v.parse()?;
    }
    if env("SIM_HULL").is_some() {
        config.object.shape = flowhoi::sim::ObjectShape::ConvexHull;
    }
    if let Some(v) = env("SIM_ITERS") {
        config.world.solver_iterations = v.parse()?;
    }
    if let Some(v) = env("SIM_HZ") {
        config.world.physics_hz = v.parse()?;
    }
    if env("SIM_DEPTH").is_some() {
        // How deep the reference grasp at t_g sits in the object: root and deepest link.
        let (mut root, mut deepest, mut inside) = (Vec::new(), Vec::new(), 0usize);
        for s in &seqs {
            let sc = flowhoi::sim::Scenario::new(s, &config)?;
            for d in sc.reference_penetration(s.grasp_frame)? {
                root.push(d[0] / s.scale);
                deepest.push(d.iter().copied().fold(0.0, f64::max) / s.scale);
                inside += d.iter().filter(|&&x| x > 0.0).count();
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let rooted = root.iter().filter(|&&d| d > 0.0).count();
        println!(
            "{{\"hands\":{},\"root_inside\":{rooted},\"root_mean_mm\":{:.2},\"deepest_mean_mm\":{:.2},\"deepest_max_mm\":{:.2},\"links_inside_per_hand\":{:.2}}}",
            root.len(),
            mean(&root) * 1e3,
            mean(&deepest) * 1e3,
            deepest.iter().copied().fold(0.0, f64::max) * 1e3,
            inside as f64 / root.len().max(1) as f64
        );
        return Ok(());
    }
    if env("SIM_HOLD").is_some() {
        let mut held = 0;
        for s in &seqs {
            let sc = flowhoi::sim::Scenario::new(s, &config)?;
            let o = sc.hold_test(s.grasp_frame, 2.0)?;
            held += usize::from(o.held);
            println!("{} hold {}", s.name, serde_json::to_string(&o)?);
        }
        println!("{{\"held\":{held},\"of\":{}}}", seqs.len());
        return Ok(());
    }
    if let Some(k) = env("SIM_TRACE") {
        let k: usize = k.parse()?;
        let s = &seqs[k];
        let sc = flowhoi::sim::Scenario::new(s, &config)?;
        let (o, frames) = sc.run_trial_recorded(0);
        for (h, depths) in sc.reference_penetration(s.grasp_frame)?.iter().enumerate() {
            let mm: Vec<String> = depths.iter().map(|d| format!("{:.1}", d * 1e3)).collect();
            println!(
                "hand {h}: link depth in the object at t_g, mm: {}",
                mm.join(" ")
            );
        }
        println!(
            "{} support {:.3} outcome {:?}",
            s.name,
            sc.support_height(),
            o.failure
        );
        let z0 = s.object_poses[0].translation.vector.z;
        for (f, fr) in frames.iter().enumerate().skip(40).take(30) {
            let r = s.object_poses[f].translation.vector;
            let p = fr.object.translation.vector;
            let wrist = fr.robots[0][0].translation.vector;
            println!(
                "f{f:3} ref_lift {:+.3} sim_lift {:+.3} dist {:.3} contact {} force {:.1} support {} grip {} wrist-obj {:.3} tilt {:.0}deg",
                r.z - z0,
                p.z - z0,
                (p - r).norm(),
                fr.contact_bodies,
                fr.force,
                fr.support,
                s.hands[0].contact[f],
                (wrist - p).norm(),
                fr.object
                    .rotation
                    .angle_to(&s.object_poses[f].rotation)
                    .to_degrees()
            );
        }
        return Ok(());
    }
    let t1 = std::time::Instant::now();
    let results = simulate_all(&seqs, &config, 0);
    let sim = t1.elapsed().as_secs_f64();
    let mut ok = Vec::new();
    for r in results {
        let r = r?;
        let causes: Vec<String> = r
            .trials
            .iter()
            .filter_map(|t| t.failure.map(|f| format!("{:?}@{}", f.cause, f.frame)))
            .collect();
        let t = &r.trials[0];
        println!(
            "{{\"sequence\":\"{}\",\"sr\":{:.2},\"ht\":{},\"max_lift\":{:.3},\"slip\":{:.3},\"joint_rms\":{:.3},\"wrist_err\":{:.4},\"mass\":{:.3},\"failures\":{:?}}}",
            r.name,
            r.success_rate,
            r.holding_time.map_or("null".into(), |h| format!("{h:.2}")),
            t.max_lift,
            t.slip,
            t.joint_rms,
            t.wrist_error,
            t.object_mass,
            causes
        );
        ok.push(r);
    }
    let s = Summary::of(&ok);
    println!(
        "{{\"summary\":{},\"prepare_s\":{prep:.1},\"simulate_s\":{sim:.1},\"one_handed\":{},\"two_handed\":{}}}",
        serde_json::to_string(&s)?,
        serde_json::to_string(&with_hands(&ok, &seqs, 1))?,
        serde_json::to_string(&with_hands(&ok, &seqs, 2))?
    );
    if env("SIM_NOCONTROLS").is_some() {
        return Ok(());
    }
    // The controls that must fail.
    for (name, f) in [
        (
            "fingers_open_from_60",
            open_from as fn(&SimSequence) -> SimSequence,
        ),
        ("object_4cm_away", moved_away),
        ("time_reversed", reversed),
    ] {
        let controls: Vec<SimSequence> = seqs.iter().map(f).collect();
        let results: Vec<_> = simulate_all(&controls, &config, 0)
            .into_iter()
            .collect::<Result<_, _>>()?;
        let held_late = results
            .iter()
            .flat_map(|r| &r.trials)
            .filter(|t| t.success && t.failure.is_none() && t.holding_time > 60.0 / 20.0)
            .count();
        // One-handed and two-handed sequences apart: an open hand under a bowl still
        // carries it, and moving the object away from one hand moves it toward the other.
        println!(
            "{{\"control\":\"{name}\",\"summary\":{},\"trials_holding_past_3s\":{held_late},\"one_handed\":{},\"two_handed\":{}}}",
            serde_json::to_string(&Summary::of(&results))?,
            serde_json::to_string(&with_hands(&results, &seqs, 1))?,
            serde_json::to_string(&with_hands(&results, &seqs, 2))?
        );
    }
    Ok(())
}

/// SR and HT of the results whose sequence (same order) simulates `hands` hands.
fn with_hands(results: &[SequenceResult], seqs: &[SimSequence], hands: usize) -> Summary {
    let picked: Vec<SequenceResult> = results
        .iter()
        .zip(seqs)
        .filter(|(_, s)| s.hands.len() == hands)
        .map(|(r, _)| r.clone())
        .collect();
    Summary::of(&picked)
}

/// The hands open (their frame-0 joint angles, no grip) from frame 60 on.
fn open_from(s: &SimSequence) -> SimSequence {
    let mut s = s.clone();
    for h in &mut s.hands {
        let open = h.joints[0].clone();
        for f in 60..h.joints.len() {
            h.joints[f] = open.clone();
            if let Some(c) = h.contact.get_mut(f) {
                *c = false;
            }
        }
    }
    s
}

/// The object 4 cm further from the holding wrist at the transition, throughout.
fn moved_away(s: &SimSequence) -> SimSequence {
    let mut s = s.clone();
    let g = s.grasp_frame;
    let o = s.object_poses[g].translation.vector;
    let w = s
        .hands
        .iter()
        .map(|h| h.base[g].translation.vector)
        .min_by(|a, b| (a - o).norm().total_cmp(&(b - o).norm()))
        .unwrap_or(o);
    let mut d = o - w;
    d.z = 0.0;
    let shift = d.try_normalize(1e-9).unwrap_or_else(nalgebra::Vector3::x) * 0.04 * s.scale;
    for p in &mut s.object_poses {
        p.translation.vector += shift;
    }
    s
}

/// The whole sequence played backwards.
fn reversed(s: &SimSequence) -> SimSequence {
    let mut s = s.clone();
    s.object_poses.reverse();
    for h in &mut s.hands {
        h.base.reverse();
        h.joints.reverse();
        h.contact.reverse();
    }
    s.grasp_frame = s.object_poses.len() - 1 - s.grasp_frame;
    s
}
