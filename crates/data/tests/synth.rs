//! The procedural synthesiser: determinism, the dataset it writes, and contact at the grasp.
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

use flowhoi_data::dataset::{Dataset, Part};
use flowhoi_data::synth::{ACTIONS, SynthConfig, synthesize};
use flowhoi_hoi_repr::Hand;
use flowhoi_mano::HandModels;

fn small() -> SynthConfig {
    SynthConfig {
        sequences: 12,
        objects_per_kind: 1,
        scenes: 2,
        scene_points: 512,
        shard_size: 5,
        ..SynthConfig::default()
    }
}

#[test]
fn the_synthesiser_is_deterministic_and_writes_a_loadable_dataset() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let hands = HandModels::embedded();
    let ra = synthesize(a.path(), &hands, &small()).unwrap();
    let rb = synthesize(b.path(), &hands, &small()).unwrap();
    assert_eq!(ra.manifest, rb.manifest);
    // Every grasp the optimiser found meets the contact hypotheses.
    assert_eq!(ra.grasps_ok.0, ra.grasps_ok.1);
    let (da, db) = (
        Dataset::open(a.path()).unwrap(),
        Dataset::open(b.path()).unwrap(),
    );
    let (sa, sb) = (da.load(None).unwrap(), db.load(None).unwrap());
    assert_eq!(sa.len(), 12);
    assert_eq!(sa, sb);
    assert_eq!(da.manifest.shards.len(), 3);
    assert_eq!(da.manifest.scenes.len(), 2);
    for s in &sa {
        assert!(
            ACTIONS.contains(&s.meta.intent.as_str()),
            "{}",
            s.meta.intent
        );
        assert!(!s.meta.text.is_empty());
        // Canonicalised at the transition: the anchor is the object position there.
        let f = s.sequence.frame(49).unwrap();
        let t = f.object_translation().unwrap();
        for k in 0..3 {
            assert!((t[k] - s.meta.anchor[k]).abs() < 1e-6);
        }
        // At the transition some hand touches the object: a joint within 1.5 cm of it.
        let near = Hand::BOTH
            .iter()
            .map(|&h| {
                f.joint_distances(h)
                    .iter()
                    .map(|d| d.abs())
                    .fold(f32::MAX, f32::min)
            })
            .fold(f32::MAX, f32::min);
        assert!(
            near < 0.015,
            "{}: nearest joint {near} m at the transition",
            s.meta.id
        );
        // Before the transition the object rests.
        let t0 = s.sequence.frame(0).unwrap().object_translation().unwrap();
        assert!((t0 - t).norm() < 1e-6, "{}", s.meta.id);
    }
    // Splits and statistics are there for training.
    let train = da.load(Some(("random", Part::Train))).unwrap();
    let test = da.load(Some(("random", Part::Test))).unwrap();
    assert_eq!(train.len() + test.len(), 12);
    let (m, sd) = da.stats_paths("full");
    assert!(m.exists() && sd.exists());
    assert_eq!(da.object_bps(&sa[0].meta.object).unwrap().len(), 3072);
    assert!(da.object_mesh_path(&sa[0].meta.object).unwrap().exists());
}

#[test]
fn settings_too_short_for_the_actions_are_a_typed_error() {
    let dir = tempfile::tempdir().unwrap();
    let hands = HandModels::embedded();
    for (frames, grasp) in [(100, 50), (200, 0)] {
        let cfg = SynthConfig {
            frames,
            grasp_frames: grasp,
            ..small()
        };
        let e = synthesize(dir.path(), &hands, &cfg).unwrap_err();
        assert!(
            matches!(e, flowhoi_data::Error::Process { .. }) && e.to_string().contains("frames"),
            "{e}"
        );
    }
}

#[test]
fn grasps_are_searched_only_for_the_sequences_written() {
    let hands = HandModels::embedded();
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let few = SynthConfig {
        sequences: 3,
        ..small()
    };
    let reports = std::sync::Mutex::new(Vec::new());
    let progress = |stage: &str, done: usize, total: usize| {
        reports
            .lock()
            .unwrap()
            .push((stage.to_string(), done, total));
    };
    let r3 =
        flowhoi_data::synth::synthesize_with_progress(a.path(), &hands, &few, &progress).unwrap();
    // One hand's grasp per sequence, two for a bimanual or handed-over one.
    assert!(
        (1..=6).contains(&r3.grasps_ok.1),
        "{:?} grasps searched for 3 sequences",
        r3.grasps_ok
    );
    let reports = reports.into_inner().unwrap();
    assert_eq!(reports.first(), Some(&("sequences".to_string(), 0, 3)));
    assert_eq!(reports.iter().map(|r| r.1).max(), Some(3));
    assert_eq!(reports.len(), 4);
    // The first sequences of a larger set are the same: which grasps were searched does not
    // change a sequence.
    let r12 = synthesize(b.path(), &hands, &small()).unwrap();
    assert!(r12.grasps_ok.1 >= r3.grasps_ok.1 && r12.grasps_ok.1 <= 4 * 6);
    let s3 = Dataset::open(a.path()).unwrap().load(None).unwrap();
    let s12 = Dataset::open(b.path()).unwrap().load(None).unwrap();
    for (x, y) in s3.iter().zip(&s12) {
        assert_eq!(x.meta.id, y.meta.id);
        assert_eq!(x.meta.text, y.meta.text);
        assert_eq!(x.sequence, y.sequence, "{}", x.meta.id);
    }
}
