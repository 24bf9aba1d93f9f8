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

#[test]
fn eval_reports_a_dataset_and_a_copy_of_it_has_zero_grasp_and_final_errors() {
    use flowhoi::data::dataset::Dataset;
    use flowhoi::hoi_repr::canonical::uncanonicalize;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("ds");
    let out = flowhoi(&[
        "preprocess-grab",
        "--grab",
        fixtures().to_str().unwrap(),
        "--mano",
        mano().to_str().unwrap(),
        "--out",
        data.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let report = dir.path().join("gt.json");
    let out = flowhoi(&[
        "eval",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        report.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(json["rows"].as_array().unwrap().len(), 2);
    assert!(json["rows"][0]["physical"]["iv_cm3"].as_f64().unwrap() >= 0.0);
    assert!(json["rows"][0]["ge_m"].is_null());
    // The distributions plot next to the report.
    let png = std::fs::read(dir.path().join("gt.png")).unwrap();
    let info = png::Decoder::new(std::io::Cursor::new(&png))
        .read_info()
        .unwrap();
    assert_eq!(info.info().width, 3 * 360);
    // "Generated" = the dataset's own sequences in world coordinates: GE and FDE are zero.
    let generated = dir.path().join("gen");
    std::fs::create_dir_all(&generated).unwrap();
    let ds = Dataset::open(&data).unwrap();
    for s in ds.load(None).unwrap() {
        let real = s.sequence.slice_frames(0..s.meta.length).unwrap();
        uncanonicalize(&real, &s.meta.anchor.into())
            .write_npy(generated.join(format!("{}.npy", s.meta.id.replace('/', "_"))))
            .unwrap();
    }
    let csv = dir.path().join("gen.csv");
    let out = flowhoi(&[
        "eval",
        "--dataset",
        data.to_str().unwrap(),
        "--generated",
        generated.to_str().unwrap(),
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for row in json["rows"].as_array().unwrap() {
        assert!(row["ge_m"].as_f64().unwrap() < 1e-6, "{row}");
        assert!(row["fde_m"].as_f64().unwrap() < 1e-6, "{row}");
    }
    assert!(std::fs::read_to_string(&csv).unwrap().starts_with("name,"));
    // A generated file that is missing is an error naming it.
    std::fs::remove_file(generated.join("s1_ellipsoid_pass_1.npy")).unwrap();
    let out = flowhoi(&[
        "eval",
        "--dataset",
        data.to_str().unwrap(),
        "--generated",
        generated.to_str().unwrap(),
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("s1_ellipsoid_pass_1.npy"));
}
