//! The `flowhoi` binary end to end on the GRAB-format fixtures of flowhoi-data.
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

use std::path::PathBuf;
use std::process::Command;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/tests/fixtures/grab117")
}

fn mano() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../mano/tests/fixtures")
}

fn flowhoi(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_flowhoi"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn preprocess_then_render_and_bad_files_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("grab_ds");
    let out = flowhoi(&[
        "preprocess-grab",
        "--grab",
        fixtures().to_str().unwrap(),
        "--mano",
        mano().to_str().unwrap(),
        "--out",
        data.to_str().unwrap(),
    ]);
    // Two good files written, four bad ones listed, exit code 2.
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    for name in [
        "corrupt_lift_1.npz",
        "ellipsoid_rate_1.npz",
        "ellipsoid_short_1.npz",
        "ghost.ply",
    ] {
        assert!(stderr.contains(name), "{stderr}");
    }
    let ds = flowhoi::data::dataset::Dataset::open(&data).unwrap();
    assert_eq!(ds.manifest.sequences.len(), 2);
    assert_eq!(ds.manifest.failures.len(), 4);
    let render = dir.path().join("render");
    let out = flowhoi(&[
        "render",
        "--dataset",
        data.to_str().unwrap(),
        "--id",
        "s1/ellipsoid_lift_1",
        "--out",
        render.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "s1_ellipsoid_lift_1.npz",
        "s1_ellipsoid_lift_1.glb",
        "s1_ellipsoid_lift_1_sheet.png",
    ] {
        assert!(render.join(f).exists(), "{f}");
    }
}

#[test]
fn a_missing_file_is_a_clear_error_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let render = dir.path().join("render");
    let out = flowhoi(&[
        "render",
        "--motion",
        dir.path().join("nope.npy").to_str().unwrap(),
        "--object",
        "mug.obj",
        "--out",
        render.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("nope.npy"), "{stderr}");
    assert!(!render.exists());
    let out = flowhoi(&[
        "render",
        "--dataset",
        dir.path().to_str().unwrap(),
        "--index",
        "0",
        "--out",
        render.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("manifest.json"));
}
