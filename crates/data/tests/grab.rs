//! The GRAB reader against files numpy wrote with GRAB's structure
//! (`scripts/make_grab_fixtures.py`).
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

use std::path::PathBuf;

use flowhoi_data::Error;
use flowhoi_data::grab::GrabSequence;
use flowhoi_hoi_repr::npy::read_npz_array;

fn fixture(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/grab")
        .join(p)
}

fn expected(name: &str) -> Vec<f64> {
    read_npz_array::<f64>(fixture("s1/expected.npz"), name)
        .unwrap()
        .data()
        .to_vec()
}

fn flat3(v: &[[f32; 3]]) -> Vec<f64> {
    v.iter().flatten().map(|&x| f64::from(x)).collect()
}

fn flatn(v: &[Vec<f32>]) -> Vec<f64> {
    v.iter().flatten().map(|&x| f64::from(x)).collect()
}

fn same(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (i, (a, b)) in got.iter().zip(want).enumerate() {
        // f64 object/table poses are narrowed to f32.
        assert!(
            (a - b).abs() <= 1e-6 * b.abs().max(1.0),
            "{what}[{i}]: {a} vs {b}"
        );
    }
}

#[test]
fn a_grab_sequence_reads_exactly() {
    let s = GrabSequence::read(fixture("s1/mug_drink_1.npz")).unwrap();
    assert_eq!((s.framerate, s.n_frames), (120.0, 12));
    assert_eq!(
        (
            s.obj_name.as_str(),
            s.motion_intent.as_str(),
            s.sbj_id.as_str(),
            s.gender.as_str()
        ),
        ("mug", "drink", "s1", "male")
    );
    for (name, hand) in [("lhand", &s.lhand), ("rhand", &s.rhand)] {
        same(
            &flat3(&hand.global_orient),
            &expected(&format!("{name}_global_orient")),
            name,
        );
        same(
            &flatn(&hand.hand_pose),
            &expected(&format!("{name}_hand_pose")),
            name,
        );
        same(
            &flat3(&hand.transl),
            &expected(&format!("{name}_transl")),
            name,
        );
        same(
            &flatn(hand.fullpose.as_ref().unwrap()),
            &expected(&format!("{name}_fullpose")),
            name,
        );
    }
    assert_eq!(
        s.rhand.vtemp.as_deref(),
        Some("tools/subject_meshes/male/s1_rhand.ply")
    );
    same(
        &flat3(&s.object.transl),
        &expected("object_transl"),
        "object",
    );
    same(
        &flat3(&s.object.global_orient),
        &expected("object_global_orient"),
        "object",
    );
    assert_eq!(
        s.object.mesh.as_deref(),
        Some("tools/object_meshes/contact_meshes/mug.ply")
    );
    let table = s.table.as_ref().unwrap();
    same(&flat3(&table.transl), &expected("table_transl"), "table");
    let c = s.object_contact.as_ref().unwrap();
    assert_eq!(c.shape, vec![12, 30]);
    assert_eq!(c.data, expected("object_contact"));
}

#[test]
fn the_named_meshes_load() {
    let s = GrabSequence::read(fixture("s1/mug_drink_1.npz")).unwrap();
    let root = fixture("");
    let m = s.object_mesh(&root).unwrap();
    // 10 triangles and a quad, fan-triangulated.
    assert_eq!((m.vertices.len(), m.faces.len()), (8, 12));
    assert_eq!(m.faces[2], [4, 6, 7]);
    assert_eq!(m.faces[3], [4, 7, 5]);
    let t = s
        .hand_template(&root, flowhoi_hoi_repr::Hand::Right)
        .unwrap();
    assert_eq!(t.len(), 10);
    // A mesh file that does not parse names the file and keeps the reader's error.
    match s.object_mesh(fixture("bad")) {
        Err(e @ Error::Failed { .. }) => {
            assert!(std::error::Error::source(&e).is_some());
            let Error::Failed { path, stage, .. } = e else {
                unreachable!()
            };
            assert!(path.ends_with("mug.ply") && stage == "object mesh");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn bad_files_name_the_file_and_key() {
    match GrabSequence::read(fixture("bad/missing_rhand.npz")) {
        Err(Error::MissingKey { key, path }) => {
            assert_eq!(key, "rhand");
            assert!(path.ends_with("missing_rhand.npz"));
        }
        other => panic!("{other:?}"),
    }
    match GrabSequence::read(fixture("bad/unknown_key.npz")) {
        Err(Error::UnknownKeys { keys, .. }) => assert_eq!(keys, vec!["extra".to_string()]),
        other => panic!("{other:?}"),
    }
    match GrabSequence::read(fixture("bad/short_transl.npz")) {
        Err(Error::BadValue { key, reason, .. }) => {
            assert_eq!(key, "rhand.params.transl");
            assert!(reason.contains("[11, 3]"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    match GrabSequence::read(fixture("bad/nan_pose.npz")) {
        Err(Error::BadValue { key, reason, .. }) => {
            assert_eq!(key, "lhand.params.hand_pose");
            assert!(reason.contains("frame 4"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    // A truncated archive and a missing file.
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(fixture("s1/mug_drink_1.npz")).unwrap();
    let cut = dir.path().join("cut.npz");
    std::fs::write(&cut, &good[..good.len() / 2]).unwrap();
    assert!(matches!(GrabSequence::read(&cut), Err(Error::Npz { .. })));
    assert!(matches!(
        GrabSequence::read(dir.path().join("none.npz")),
        Err(Error::Io { .. })
    ));
}
