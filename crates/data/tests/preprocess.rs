//! GRAB → 117-D against smplx + scipy + trimesh (`scripts/make_grab117_fixtures.py`), the
//! directory run past bad files, and the dataset round trip.
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

use std::path::{Path, PathBuf};

use flowhoi_data::Error;
use flowhoi_data::dataset::{Dataset, DatasetWriter, Part, SequenceMeta, SplitRule, StdMode};
use flowhoi_data::grab::GrabSequence;
use flowhoi_data::preprocess::{PreprocessConfig, preprocess_dir, preprocess_sequence};
use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::npy::{read_npy, read_npz_array};
use flowhoi_mano::HandModels;
use flowhoi_mano::load::LoadOptions;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/grab117")
}

/// The MANO-format test models of flowhoi-mano (random, not MANO), which the script posed
/// with smplx.
fn hands() -> HandModels {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../mano/tests/fixtures");
    HandModels::from_dir(&dir, &LoadOptions::default()).unwrap()
}

fn expected(name: &str) -> (Vec<usize>, Vec<f64>) {
    let a = read_npz_array::<f64>(root().join("expected.npz"), name).unwrap();
    (a.shape().to_vec(), a.data().to_vec())
}

fn max_abs_diff(a: &[f32], b: &[f64]) -> (f64, usize) {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .enumerate()
        .map(|(i, (&x, &y))| ((f64::from(x) - y).abs(), i))
        .fold((0.0, 0), |m, v| if v.0 > m.0 { v } else { m })
}

fn convert(name: &str) -> flowhoi_data::preprocess::Processed {
    let seq = GrabSequence::read(root().join(format!("grab/s1/{name}.npz"))).unwrap();
    preprocess_sequence(&seq, &root(), &hands(), &PreprocessConfig::default()).unwrap()
}

#[test]
fn grab_fixtures_convert_to_the_reference_117d_frames() {
    let mut sdf: Vec<f32> = Vec::new();
    for name in ["ellipsoid_brief_1", "ellipsoid_lift_1", "ellipsoid_pass_1"] {
        let p = convert(name);
        let (shape, full) = expected(&format!("{name}_full"));
        assert_eq!(shape, [p.full.frames(), 117], "{name}");
        let (d, i) = max_abs_diff(p.full.as_slice(), &full);
        assert!(
            d < 1e-6,
            "{name}: full frames differ by {d} at frame {} dim {}",
            i / 117,
            i % 117
        );
        let (_, window) = expected(&format!("{name}_window"));
        let (d, i) = max_abs_diff(p.window.sequence.as_slice(), &window);
        assert!(
            d < 1e-6,
            "{name}: window differs by {d} at frame {} dim {}",
            i / 117,
            i % 117
        );
        let (_, meta) = expected(&format!("{name}_meta"));
        assert_eq!(
            [
                p.transition as f64,
                p.window.start as f64,
                p.window.length as f64
            ],
            [meta[0], meta[1], meta[2]],
            "{name}"
        );
        let (_, anchor) = expected(&format!("{name}_anchor"));
        let (d, _) = max_abs_diff(&p.anchor, &anchor);
        assert!(d < 1e-6, "{name}: anchor");
        assert!(p.signed);
        assert_eq!(
            (p.id.as_str(), p.object.as_str()),
            (format!("s1/{name}").as_str(), "ellipsoid")
        );
        sdf.extend(
            (0..p.full.frames())
                .flat_map(|t| p.full.frame(t).unwrap().as_slice()[66..108].to_vec()),
        );
    }
    // Both signs occur over the fixtures, so the inside test is exercised.
    assert!(sdf.iter().any(|&v| v < 0.0) && sdf.iter().any(|&v| v > 0.0));
}

#[test]
fn the_contact_rule_fires_before_the_lift_and_six_contacts_are_not_enough() {
    // Contacts pass 6 at raw frame 150 (20 Hz frame 25); exactly 6 from raw frame 144 (24)
    // must not count; the lift starts at raw frame 240 (40).
    assert_eq!(convert("ellipsoid_lift_1").transition, 25);
    // No contact entry: the sideways motion decides (raw 300 → 20 Hz 50; > 1 cm at 55).
    assert_eq!(convert("ellipsoid_pass_1").transition, 55);
}

#[test]
fn a_directory_run_reports_every_bad_file_and_keeps_every_good_one() {
    let report = preprocess_dir(&root(), &hands(), &PreprocessConfig::default()).unwrap();
    let ids: Vec<&str> = report.processed.iter().map(|p| p.id.as_str()).collect();
    assert_eq!(
        ids,
        [
            "s1/ellipsoid_brief_1",
            "s1/ellipsoid_lift_1",
            "s1/ellipsoid_pass_1"
        ]
    );
    let names: Vec<String> = report
        .failures
        .iter()
        .map(|(p, _)| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "corrupt_lift_1.npz",
            "ellipsoid_rate_1.npz",
            "ellipsoid_short_1.npz",
            "ghost_lift_1.npz"
        ]
    );
    let errs: Vec<&Error> = report.failures.iter().map(|(_, e)| e).collect();
    assert!(
        matches!(errs[0], Error::Npz { path, .. } | Error::Io { path, .. } if path.ends_with("corrupt_lift_1.npz")),
        "{}",
        errs[0]
    );
    assert!(
        matches!(errs[1], Error::FrameRate { framerate, .. } if *framerate == 90.0),
        "{}",
        errs[1]
    );
    assert!(
        matches!(
            errs[2],
            Error::TooShort {
                frames: 19,
                needed: 20,
                ..
            }
        ),
        "{}",
        errs[2]
    );
    assert!(
        matches!(errs[3], Error::Failed { path, stage: "object mesh", .. } if path.ends_with("ghost.ply")),
        "{}",
        errs[3]
    );
    for (p, e) in &report.failures {
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let msg = e.to_string();
        assert!(msg.contains(&name) || msg.contains("ghost.ply"), "{msg}");
    }
}

fn mesh_of(root: &Path) -> ObjectMesh {
    let m = flowhoi_scene_tokens::ply::read_ply_mesh(
        root.join("tools/object_meshes/contact_meshes/ellipsoid.ply"),
    )
    .unwrap();
    ObjectMesh::new(m.vertices.iter().map(|&v| v.into()).collect(), m.faces).unwrap()
}

#[test]
fn a_written_dataset_reads_back_with_splits_statistics_and_bps() {
    let dir = tempfile::tempdir().unwrap();
    let report = preprocess_dir(&root(), &hands(), &PreprocessConfig::default()).unwrap();
    let hands = hands();
    let mut w =
        DatasetWriter::create(dir.path(), "grab", 1, 200, 50, 20.0, hands.record()).unwrap();
    w.add_object("ellipsoid", &mesh_of(&root())).unwrap();
    for p in &report.processed {
        let mut m = SequenceMeta::new(&p.id, &p.object, &p.intent, &p.subject);
        m.length = p.window.length;
        m.anchor = p.anchor;
        m.transition = p.transition;
        m.start = p.window.start as i64;
        w.push(m, p.window.sequence.clone()).unwrap();
    }
    for (path, e) in &report.failures {
        w.add_failure(path, e);
    }
    let manifest = w
        .finish(
            &[
                ("objects_unseen", SplitRule::ObjectsUnseen),
                ("hashed", SplitRule::Hashed { percent: 50 }),
            ],
            Some("objects_unseen"),
            StdMode::Grouped,
        )
        .unwrap();
    assert_eq!(manifest.shards.len(), 3);
    assert_eq!(manifest.failures.len(), 4);
    let ds = Dataset::open(dir.path()).unwrap();
    // The manifest records the hand models; others are refused with both named.
    assert_eq!(ds.hands().as_ref(), Some(hands.record()));
    ds.check_hands(hands.record(), false).unwrap();
    let e = ds
        .check_hands(HandModels::embedded().record(), false)
        .unwrap_err();
    assert!(
        matches!(
            &e,
            Error::Hands(flowhoi_mano::Error::HandModelsMismatch { .. })
        ) && e.to_string().contains("embedded")
            && e.to_string().contains("MANO_RIGHT.pkl"),
        "{e}"
    );
    ds.check_hands(HandModels::embedded().record(), true)
        .unwrap();
    let all = ds.load(None).unwrap();
    assert_eq!(all.len(), 3);
    assert_eq!(all[1].sequence, report.processed[1].window.sequence);
    assert_eq!(all[0].meta.text, "lift the ellipsoid");
    assert_eq!(
        ds.load(Some(("objects_unseen", Part::Train)))
            .unwrap()
            .len(),
        3
    );
    assert!(ds.load(Some(("nope", Part::Train))).is_err());
    assert_eq!(ds.object_bps("ellipsoid").unwrap().len(), 1024 * 3);
    // Statistics: per-dim means over real frames; grouped standard deviations.
    let (mean, std) = ds.stats_paths("full");
    let mean = read_npy::<f64>(mean).unwrap().into_data();
    let std = read_npy::<f64>(std).unwrap().into_data();
    let mut s = 0.0f64;
    let mut n = 0usize;
    for smp in &all {
        for t in 0..smp.meta.length {
            s += f64::from(smp.sequence.frame(t).unwrap().as_slice()[70]);
            n += 1;
        }
    }
    assert!((mean[70] - s / n as f64).abs() < 1e-9);
    assert!((66..108).all(|i| std[i] == std[66]) && std[66] > 0.0);
    assert_ne!(std[0], std[6]);
    let (gm, _) = ds.stats_paths("grasp");
    assert_eq!(read_npy::<f64>(gm).unwrap().shape(), [108]);
    // A damaged manifest is a typed error naming it.
    std::fs::write(dir.path().join("manifest.json"), b"{\"format\": 3").unwrap();
    let e = Dataset::open(dir.path()).unwrap_err();
    assert!(
        matches!(e, Error::Dataset { .. }) && e.to_string().contains("manifest.json"),
        "{e}"
    );
}

#[test]
fn the_wrist_smoothing_is_scipys_gaussian_filter1d() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/gaussian.npz");
    for name in ["long", "short"] {
        let x = read_npz_array::<f64>(&path, &format!("{name}_x"))
            .unwrap()
            .into_data();
        let y = read_npz_array::<f64>(&path, &format!("{name}_y"))
            .unwrap()
            .into_data();
        let got = flowhoi_data::transition::gaussian_smooth(&x, 2.0);
        for (a, b) in got.iter().zip(&y) {
            assert!((a - b).abs() < 1e-12, "{name}: {a} vs {b}");
        }
    }
}

#[test]
fn the_wrist_cue_needs_both_a_speed_minimum_and_a_turn() {
    use flowhoi_data::transition::{WristCue, candidates};
    use nalgebra::{Rotation3, Vector3};
    let track = |turn_deg: f64| -> (Vec<Vector3<f64>>, Vec<nalgebra::Matrix3<f64>>) {
        (0..80)
            .map(|t| {
                let s = (t as f64 - 40.25) / 20.0;
                let a = turn_deg.to_radians() / (1.0 + (-12.0 * s).exp());
                (
                    Vector3::new(s * s * s, 0.1 * s, 0.0),
                    *Rotation3::from_euler_angles(a, 0.0, 0.0).matrix(),
                )
            })
            .unzip()
    };
    let (p, r) = track(90.0);
    assert_eq!(candidates(&p, &r, 20.0, &WristCue::default()), vec![40]);
    // A 20° turn is not enough; a 90° turn without a stop (constant speed) neither.
    let (p, r) = track(20.0);
    assert!(candidates(&p, &r, 20.0, &WristCue::default()).is_empty());
    let (_, r) = track(90.0);
    let line: Vec<Vector3<f64>> = (0..80)
        .map(|t| Vector3::new(0.01 * t as f64, 0.0, 0.0))
        .collect();
    assert!(candidates(&line, &r, 20.0, &WristCue::default()).is_empty());
}

#[test]
fn a_mirrored_sequence_poses_the_mirror_image_of_each_hand_and_the_object() {
    use flowhoi_data::mirror::{mirror_mesh, mirror_sequence};
    use flowhoi_hoi_repr::rotation::{Rot6d, rot6d_from_rotmat, rotmat_from_axis_angle};
    use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
    use flowhoi_mano::embedded::embedded_hand;
    use nalgebra::Vector3;
    let (l, r) = (embedded_hand(Hand::Left), embedded_hand(Hand::Right));
    let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 1).unwrap();
    {
        let mut f = seq.frame_mut(0).unwrap();
        f.set_wrist_position(Hand::Right, Vector3::new(0.2, -0.1, 0.9));
        f.set_wrist_position(Hand::Left, Vector3::new(-0.25, 0.05, 0.85));
        f.set_orientation_6d(
            Hand::Right,
            &rot6d_from_rotmat(&rotmat_from_axis_angle(&Vector3::new(0.3, -0.5, 1.1))),
        );
        f.set_orientation_6d(
            Hand::Left,
            &rot6d_from_rotmat(&rotmat_from_axis_angle(&Vector3::new(-0.7, 0.2, 0.4))),
        );
        let pca: Vec<f32> = (0..24)
            .map(|k| ((k * 7 % 11) as f32 - 5.0) * 0.15)
            .collect();
        f.set_pose_pca(Hand::Right, &pca).unwrap();
        f.set_pose_pca(Hand::Left, &pca.iter().rev().copied().collect::<Vec<_>>())
            .unwrap();
        let d: Vec<f32> = (0..21).map(|k| k as f32 * 0.01).collect();
        f.set_joint_distances(Hand::Right, &d).unwrap();
        f.set_object_pose(&flowhoi_hoi_repr::object_pose::ObjectPose::from_rot6d(
            &rot6d_from_rotmat(&rotmat_from_axis_angle(&Vector3::new(0.1, 0.9, -0.3))),
            Vector3::new(0.05, 0.1, 0.8),
        ))
        .unwrap();
    }
    let m = mirror_sequence(&seq, l, r, 0).unwrap();
    let (f, g) = (seq.frame(0).unwrap(), m.frame(0).unwrap());
    for (from, to, mf, mt) in [
        (Hand::Right, Hand::Left, r, l),
        (Hand::Left, Hand::Right, l, r),
    ] {
        let a = mf.forward(&mf.params_from_frame(&f, from)).unwrap();
        let b = mt.forward(&mt.params_from_frame(&g, to)).unwrap();
        let worst = a
            .joints21
            .iter()
            .zip(&b.joints21)
            .map(|(p, q)| (Vector3::new(-p.x, p.y, p.z) - q.coords).norm())
            .fold(0.0f32, f32::max);
        assert!(worst < 2e-5, "{from:?} → {to:?}: {worst} m");
    }
    assert_eq!(
        g.joint_distances(Hand::Left),
        f.joint_distances(Hand::Right)
    );
    // The mirrored mesh under the mirrored pose is the mirror image of the posed mesh.
    let mesh = mesh_of(&root());
    let mm = mirror_mesh(&mesh, 0).unwrap();
    let (pa, pb) = (f.object_pose().unwrap(), g.object_pose().unwrap());
    for (v, w) in mesh.vertices().iter().zip(mm.vertices()).take(20) {
        let a = pa.transform_point(v);
        let b = pb.transform_point(w);
        assert!((Vector3::new(-a.x, a.y, a.z) - b.coords).norm() < 1e-6);
    }
    // Twice is the identity (up to rounding).
    let back = mirror_sequence(&m, l, r, 0).unwrap();
    for (a, b) in back.as_slice().iter().zip(seq.as_slice()) {
        assert!((a - b).abs() < 1e-4, "{a} vs {b}");
    }
    let _ = Rot6d::IDENTITY;
}

/// `write_grab_dataset` (what `flowhoi preprocess-grab` runs): every window, the object, the
/// failures, the three GRAB splits; mirroring with hand models that are not mirror images of
/// each other (these fixtures') is a typed error naming the sequence. (The mirrored dataset is
/// `flowhoi`'s CLI tests', on hands that are.)
#[test]
fn the_grab_dataset_holds_each_window_the_failures_and_the_three_splits() {
    let dir = tempfile::tempdir().unwrap();
    let (hands, config) = (hands(), PreprocessConfig::default());
    let report = preprocess_dir(&root(), &hands, &config).unwrap();
    let out = dir.path().join("grab");
    let write = flowhoi_data::preprocess::write_grab_dataset;
    let m = write(&out, &root(), &report, &hands, &config, false).unwrap();
    let ids: Vec<&str> = m.sequences.iter().map(|s| s.id.as_str()).collect();
    let want: Vec<&str> = report.processed.iter().map(|p| p.id.as_str()).collect();
    assert_eq!(ids, want);
    for (s, p) in m.sequences.iter().zip(&report.processed) {
        assert_eq!(
            (s.transition, s.length, s.anchor),
            (p.transition, p.window.length, p.anchor)
        );
        assert!(!s.mirrored);
    }
    let objects: Vec<&str> = m.objects.keys().map(String::as_str).collect();
    assert_eq!(objects, ["ellipsoid"]);
    let splits: Vec<&str> = m.splits.keys().map(String::as_str).collect();
    assert_eq!(
        splits,
        ["grab_official", "objects_unseen", "subjects_unseen"]
    );
    assert_eq!(m.failures.len(), report.failures.len());
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(ds.load(None).unwrap().len(), ids.len());
    match write(
        &dir.path().join("mirrored"),
        &root(),
        &report,
        &hands,
        &config,
        true,
    ) {
        Err(e @ Error::Failed { .. }) => {
            // The mirror error is the source, typed.
            let source = std::error::Error::source(&e).unwrap();
            assert!(source.is::<flowhoi_data::mirror::MirrorError>(), "{source}");
            let Error::Failed { path, stage, .. } = e else {
                unreachable!()
            };
            assert_eq!(stage, "mirror");
            assert!(
                path.ends_with("ellipsoid_brief_1.npz"),
                "{}",
                path.display()
            );
        }
        other => panic!("expected a mirror error, got {other:?}"),
    }
}

/// Every file under `dir`, relative path → bytes.
fn tree(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// `preprocess-grab --shard I/N` on N machines, then `--merge`: the same dataset, file for
/// file, as the unsharded conversion (sequences, shards, objects, BPS, failures, splits,
/// statistics), whatever order the shards are given in; shards that do not belong together
/// are refused.
#[test]
fn grab_shards_merge_to_the_unsharded_dataset_file_for_file() {
    use flowhoi_data::preprocess::{
        merge_grab_shards, preprocess_shard_with_progress, write_grab_dataset,
    };
    use flowhoi_data::shard::Shard;
    use flowhoi_hoi_repr::progress::NoProgress;
    let dir = tempfile::tempdir().unwrap();
    let (hands, config) = (hands(), PreprocessConfig::default());
    let whole = dir.path().join("whole");
    let report = preprocess_dir(&root(), &hands, &config).unwrap();
    write_grab_dataset(&whole, &root(), &report, &hands, &config, false).unwrap();
    let mut parts = Vec::new();
    let mut sizes = Vec::new();
    for i in 0..3 {
        let shard = Shard::new(i, 3).unwrap();
        let r =
            preprocess_shard_with_progress(&root(), &hands, &config, shard, &NoProgress).unwrap();
        sizes.push(r.processed.len() + r.failures.len());
        assert_eq!(r.shard.files, 7);
        let p = dir.path().join(format!("part_{i}"));
        let m = write_grab_dataset(&p, &root(), &r, &hands, &config, false).unwrap();
        assert_eq!(m.shard.map(|s| s.shard), Some(shard));
        assert_eq!(m.stats_split, "all");
        parts.push(p);
    }
    assert_eq!(sizes, [2, 2, 3]);
    let merged = dir.path().join("merged");
    // Any order.
    let shuffled = [parts[2].clone(), parts[0].clone(), parts[1].clone()];
    let m = merge_grab_shards(&merged, &shuffled).unwrap();
    assert_eq!(m.shard, None);
    assert_eq!(m.sequences.len(), 3);
    let (a, b) = (tree(&whole), tree(&merged));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(v == &b[k], "{k} differs");
    }
    // A missing shard, a repeated one, a part that is not a shard, a shard of another count.
    let e = merge_grab_shards(&dir.path().join("m2"), &parts[..2]).unwrap_err();
    assert!(e.to_string().contains("0..3, each once"), "{e}");
    let twice = [parts[0].clone(), parts[0].clone(), parts[1].clone()];
    let e = merge_grab_shards(&dir.path().join("m3"), &twice).unwrap_err();
    assert!(e.to_string().contains("[0, 0, 1]"), "{e}");
    let e = merge_grab_shards(&dir.path().join("m4"), std::slice::from_ref(&whole)).unwrap_err();
    assert!(e.to_string().contains("not a shard dataset"), "{e}");
    let r = preprocess_shard_with_progress(
        &root(),
        &hands,
        &config,
        Shard::new(0, 2).unwrap(),
        &NoProgress,
    )
    .unwrap();
    let other = dir.path().join("other");
    write_grab_dataset(&other, &root(), &r, &hands, &config, false).unwrap();
    let mixed = [other, parts[1].clone(), parts[2].clone()];
    let e = merge_grab_shards(&dir.path().join("m5"), &mixed).unwrap_err();
    assert!(e.to_string().contains("shard count differs"), "{e}");
    for m in ["m2", "m3", "m4", "m5"] {
        assert!(!dir.path().join(m).exists(), "{m} left behind");
    }
}

/// A selection: the split's part, then the limit, then the shard, with the shard's offset in
/// the limited selection.
#[test]
fn a_selection_takes_the_limit_before_the_shard() {
    use flowhoi_data::dataset::Selection;
    use flowhoi_data::shard::Shard;
    let dir = tempfile::tempdir().unwrap();
    let (hands, config) = (hands(), PreprocessConfig::default());
    let report = preprocess_dir(&root(), &hands, &config).unwrap();
    let out = dir.path().join("ds");
    flowhoi_data::preprocess::write_grab_dataset(&out, &root(), &report, &hands, &config, false)
        .unwrap();
    let ds = Dataset::open(&out).unwrap();
    let ids = |sel: &Selection| {
        let s = ds.select(sel).unwrap();
        let ids: Vec<String> = s.samples.iter().map(|s| s.meta.id.clone()).collect();
        (s.offset, s.total, ids)
    };
    let all: Vec<String> = ds
        .load(None)
        .unwrap()
        .into_iter()
        .map(|s| s.meta.id)
        .collect();
    assert_eq!(ids(&Selection::default()), (0, 3, all.clone()));
    let two = Selection::default().with_limit(Some(2));
    assert_eq!(ids(&two), (0, 2, all[..2].to_vec()));
    let second = two.clone().with_shard(Shard::new(1, 2).unwrap());
    assert_eq!(ids(&second), (1, 2, all[1..2].to_vec()));
    let none = two.with_shard(Shard::new(0, 3).unwrap());
    assert_eq!(ids(&none), (0, 2, Vec::<String>::new()));
    let split = Selection::split(Some(("objects_unseen", Part::Train)));
    assert_eq!(
        ids(&split).2,
        ds.load(Some(("objects_unseen", Part::Train)))
            .unwrap()
            .iter()
            .map(|s| s.meta.id.clone())
            .collect::<Vec<_>>()
    );
}
