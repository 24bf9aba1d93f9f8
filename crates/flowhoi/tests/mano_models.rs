//! The user's own MANO files end to end: GRAB preprocessed with MANO-format models that differ
//! from the embedded hand (flowhoi-mano's fixture pickles, built the way the official files
//! are), then `render`, `eval` and `generate` with `--mano` decode with those models, and the
//! same commands without it refuse the data with the typed error.
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

use std::path::{Path, PathBuf};
use std::process::Command;

use flowhoi::data::dataset::Dataset;
use flowhoi::hoi_repr::npy::{NpyArray, read_npz_array};
use flowhoi::hoi_repr::{Field, FrameLayout, Hand};
use flowhoi::mano::hands::HandModels;
use flowhoi::mano::load::LoadOptions;
use flowhoi::mano::{HandModel, HandParams, HandPose};
use nalgebra::Vector3;

mod common;

use common::{flowhoi, here, mano, stderr};

fn pkl_models() -> [HandModel; 2] {
    let o = LoadOptions::default();
    [
        HandModel::from_pkl(mano().join("MANO_LEFT.pkl"), Hand::Left, &o).unwrap(),
        HandModel::from_pkl(mano().join("MANO_RIGHT.pkl"), Hand::Right, &o).unwrap(),
    ]
}

/// The GRAB fixtures of flowhoi-data preprocessed with the MANO fixture models.
fn mano_dataset(dir: &Path) -> PathBuf {
    let data = dir.join("grab_mano");
    let out = common::grab_dataset(&data);
    // Exit 2: the fixtures' bad files are reported; the good ones are written.
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    data
}

fn f32s(path: &Path, key: &str) -> NpyArray<f32> {
    read_npz_array::<f32>(path, key).unwrap()
}

/// Largest distance between the `{side}_vertices` in `npz` and `model`'s forward pass of the
/// `.npz`'s own decoded parameters (PCA, orientation, `transl`), over all frames.
fn vertex_error(npz: &Path, side: Hand, model: &HandModel) -> f64 {
    let name = side.name();
    let verts = f32s(npz, &format!("{name}_vertices"));
    let pca = f32s(npz, &format!("{name}_hand_pose_pca"));
    let orient = f32s(npz, &format!("{name}_global_orient"));
    let transl = f32s(npz, &format!("{name}_transl"));
    let frames = verts.shape()[0];
    let w = pca.shape()[1];
    let mut worst = 0.0f64;
    for t in 0..frames {
        let v3 = |a: &NpyArray<f32>| Vector3::from_column_slice(&a.data()[t * 3..t * 3 + 3]);
        let params = HandParams::new(HandPose::Pca(pca.data()[t * w..(t + 1) * w].to_vec()))
            .flat_hand_mean(true)
            .global_orient(v3(&orient))
            .transl(v3(&transl));
        let out = model.forward(&params).unwrap();
        let want = &verts.data()[t * 778 * 3..(t + 1) * 778 * 3];
        for (p, w) in out.vertices.iter().zip(want.chunks_exact(3)) {
            let d = ((p.x - w[0]).powi(2) + (p.y - w[1]).powi(2) + (p.z - w[2]).powi(2)).sqrt();
            worst = worst.max(f64::from(d));
        }
    }
    worst
}

/// The `.npz` PCA coefficients are the 117-D frames' own (nothing is re-projected).
fn assert_pca_is_the_motions(npz: &Path) {
    let motion = f32s(npz, "motion");
    let dim = motion.shape()[1];
    for side in Hand::BOTH {
        let span = FrameLayout::GRAB_117
            .span(Field::PosePca(side))
            .unwrap()
            .range();
        let pca = f32s(npz, &format!("{}_hand_pose_pca", side.name()));
        let w = span.len();
        for t in 0..motion.shape()[0] {
            assert_eq!(
                &pca.data()[t * w..(t + 1) * w],
                &motion.data()[t * dim + span.start..t * dim + span.end]
            );
        }
    }
}

#[test]
fn a_mano_dataset_records_its_models_and_render_decodes_with_them() {
    let dir = tempfile::tempdir().unwrap();
    let data = mano_dataset(dir.path());
    let ds = Dataset::open(&data).unwrap();
    let given = HandModels::from_dir(&mano(), &LoadOptions::default()).unwrap();
    assert_eq!(ds.hands().as_ref(), Some(given.record()));
    assert!(!given.is_embedded());

    // With --mano: the exported vertices are the MANO models' forward pass.
    let m = mano();
    let render = dir.path().join("render");
    let args = [
        "render",
        "--dataset",
        data.to_str().unwrap(),
        "--id",
        "s1/ellipsoid_lift_1",
        "--out",
        render.to_str().unwrap(),
    ];
    let with: Vec<&str> = args
        .iter()
        .copied()
        .chain(["--mano", m.to_str().unwrap()])
        .collect();
    let out = flowhoi(&with);
    assert!(out.status.success(), "{}", stderr(&out));
    let npz = render.join("s1_ellipsoid_lift_1.npz");
    assert_pca_is_the_motions(&npz);
    let [left, right] = pkl_models();
    let embedded = HandModels::embedded();
    for (side, model) in [(Hand::Left, &left), (Hand::Right, &right)] {
        let e = vertex_error(&npz, side, model);
        assert!(e < 1e-6, "{side:?}: {e} m from the MANO forward pass");
        // The embedded hand puts the same numbers centimetres away: the check can fail.
        let wrong = vertex_error(&npz, side, embedded.get(side));
        assert!(wrong > 0.01, "{side:?}: embedded hand only {wrong} m away");
    }

    // The same files through $FLOWHOI_MANO_DIR.
    let env_out = dir.path().join("render_env");
    let mut env_args = args.to_vec();
    env_args[6] = env_out.to_str().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_flowhoi"))
        .args(&env_args)
        .env("FLOWHOI_MANO_DIR", &m)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        std::fs::read(env_out.join("s1_ellipsoid_lift_1.npz")).unwrap(),
        std::fs::read(&npz).unwrap()
    );

    // Without --mano: refused, naming both models, nothing written.
    let bare = dir.path().join("render_bare");
    let mut bare_args = args.to_vec();
    bare_args[6] = bare.to_str().unwrap();
    let out = flowhoi(&bare_args);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains("was made with MANO hand models")
            && err.contains("the embedded hand")
            && err.contains("--mano"),
        "{err}"
    );
    assert!(!bare.exists());
    // --allow-hand-mismatch lets a user who knows better through.
    bare_args.push("--allow-hand-mismatch");
    assert!(flowhoi(&bare_args).status.success());
}

#[test]
fn eval_with_mano_gives_the_metrics_of_the_mano_decode() {
    use flowhoi::hoi_repr::canonical::uncanonicalize;
    let dir = tempfile::tempdir().unwrap();
    let data = mano_dataset(dir.path());
    let m = mano();
    let report = dir.path().join("report.json");
    let args = [
        "eval",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        report.to_str().unwrap(),
    ];
    let out = flowhoi(&args);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("was made with MANO hand models"));
    assert!(!report.exists());
    let with: Vec<&str> = args
        .iter()
        .copied()
        .chain(["--mano", m.to_str().unwrap()])
        .collect();
    let out = flowhoi(&with);
    assert!(out.status.success(), "{}", stderr(&out));
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();

    // The metrics called directly (flowhoi::eval's decode for the metrics, then
    // flowhoi-metrics) with the MANO models, sequence by sequence.
    let ds = Dataset::open(&data).unwrap();
    let samples = ds.load(None).unwrap();
    assert_eq!(rows.len(), samples.len());
    let [left, right] = pkl_models();
    let embedded = HandModels::embedded();
    let mut differs = false;
    for (row, s) in rows.iter().zip(&samples) {
        let mesh =
            flowhoi::mesh::load_object_mesh(ds.object_mesh_path(&s.meta.object).unwrap()).unwrap();
        let real = s.sequence.slice_frames(0..s.meta.length).unwrap();
        let world = uncanonicalize(&real, &s.meta.anchor.into());
        let tg = ds.manifest.grasp_frames - 1;
        let direct = |models: [&HandModel; 2]| {
            let p = flowhoi::eval::prepare(&s.meta.id, &world, models, &mesh, tg).unwrap();
            flowhoi::eval::evaluate_prepared(&p, &mesh, None).unwrap()
        };
        let want = serde_json::to_value(direct([&left, &right])).unwrap();
        assert_eq!(row, &want, "{}", s.meta.id);
        let embedded_row = serde_json::to_value(direct(embedded.pair())).unwrap();
        differs |= embedded_row["physical"] != want["physical"];
    }
    assert!(differs, "the embedded hand gives the same physical metrics");
}

#[test]
fn generate_with_a_released_pair_decodes_with_the_mano_models() {
    let dir = tempfile::tempdir().unwrap();
    let pair = here().join("tests/fixtures/released_pair");
    let t5 = here().join("../text/tests/fixtures/tiny-t5");
    let m = mano();
    let out_dir = dir.path().join("gen");
    let args = [
        "generate",
        "--checkpoint",
        pair.to_str().unwrap(),
        "--text-encoder",
        t5.to_str().unwrap(),
        "--steps",
        "2",
        "--out",
        out_dir.to_str().unwrap(),
    ];
    // Released checkpoints were trained on the official MANO release: the embedded hand
    // would decode their PCA coefficients in the wrong basis.
    let out = flowhoi(&args);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(
        err.contains("official MANO release") && err.contains("the embedded hand"),
        "{err}"
    );
    assert!(!out_dir.exists());
    let with: Vec<&str> = args
        .iter()
        .copied()
        .chain(["--mano", m.to_str().unwrap()])
        .collect();
    let out = flowhoi(&with);
    assert!(out.status.success(), "{}", stderr(&out));
    let npz = out_dir.join("sequence_0.npz");
    assert_pca_is_the_motions(&npz);
    let [left, right] = pkl_models();
    for (side, model) in [(Hand::Left, &left), (Hand::Right, &right)] {
        let e = vertex_error(&npz, side, model);
        assert!(e < 1e-6, "{side:?}: {e} m from the MANO forward pass");
    }
    // The released preset ran (the models' own), with the one flag given over it.
    let want = flowhoi::flow::pipeline::GenerationConfig {
        steps: 2,
        ..flowhoi::flow::pipeline::GenerationConfig::released()
    };
    assert!(
        stderr(&out).contains(&format!("sampler: {want:?}")),
        "{}",
        stderr(&out)
    );
}

#[test]
fn presets_run_exactly_and_a_dry_run_writes_nothing() {
    use flowhoi::flow::pipeline::GenerationConfig;
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("never");
    for (mode, want) in [
        ("released", GenerationConfig::released()),
        ("paper", GenerationConfig::paper()),
        ("trained", flowhoi::generate::trained_config()),
    ] {
        let out = flowhoi(&[
            "generate",
            "--mode",
            mode,
            "--dry-run",
            "--out",
            out_dir.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        let err = stderr(&out);
        assert!(
            err.contains(&format!("sampler: {want:?}\n")),
            "{mode}: {err}"
        );
        assert!(err.contains("the embedded hand"), "{err}");
    }
    // No --mode: the demo models' own preset.
    let out = flowhoi(&["generate", "--dry-run", "--out", out_dir.to_str().unwrap()]);
    let want = flowhoi::generate::trained_config();
    assert!(stderr(&out).contains(&format!("sampler: {want:?}\n")));
    // The demo was trained with the embedded hand: MANO models are refused.
    let m = mano();
    let out = flowhoi(&[
        "generate",
        "--dry-run",
        "--mano",
        m.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("was made with the embedded hand"));
    assert!(!out_dir.exists());
}
