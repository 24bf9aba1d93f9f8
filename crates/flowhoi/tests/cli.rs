//! The `flowhoi` binary end to end on the GRAB-format fixtures of flowhoi-data.
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

use std::path::PathBuf;
use std::process::Command;

mod common;

use common::{flowhoi, grab_dataset, mano, tiny_config};

#[test]
fn preprocess_then_render_and_bad_files_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("grab_ds");
    let out = grab_dataset(&data);
    // Three good files written, four bad ones listed, exit code 2.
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
    assert_eq!(ds.manifest.sequences.len(), 3);
    assert_eq!(ds.manifest.failures.len(), 4);
    let render = dir.path().join("render");
    let out = flowhoi(&[
        "render",
        "--dataset",
        data.to_str().unwrap(),
        "--id",
        "s1/ellipsoid_lift_1",
        "--mano",
        mano().to_str().unwrap(),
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
    let out = grab_dataset(&data);
    assert_eq!(out.status.code(), Some(2));
    let report = dir.path().join("gt.json");
    let out = flowhoi(&[
        "eval",
        "--dataset",
        data.to_str().unwrap(),
        "--mano",
        mano().to_str().unwrap(),
        "--out",
        report.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(json["rows"].as_array().unwrap().len(), 3);
    assert!(json["rows"][0]["physical"]["iv_cm3"].as_f64().unwrap() >= 0.0);
    assert!(json["rows"][0]["ge_m"].is_null());
    assert!(json["aggregate"]["ar"].is_null());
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
    // With an action classifier trained on the dataset, AR over the copies: both actions
    // recognised.
    let classifier = dir.path().join("classifier.json");
    let out = flowhoi(&[
        "classifier",
        "--dataset",
        data.to_str().unwrap(),
        "--mano",
        mano().to_str().unwrap(),
        "--out",
        classifier.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = dir.path().join("gen.csv");
    let eval_generated = |classifier: &std::path::Path| {
        flowhoi(&[
            "eval",
            "--dataset",
            data.to_str().unwrap(),
            "--generated",
            generated.to_str().unwrap(),
            "--classifier",
            classifier.to_str().unwrap(),
            "--mano",
            mano().to_str().unwrap(),
            "--out",
            csv.to_str().unwrap(),
            // Each call replaces the last one's report.
            "--force",
        ])
    };
    let out = eval_generated(&classifier);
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
    assert_eq!(json["aggregate"]["ar"].as_f64(), Some(1.0));
    assert!(std::fs::read_to_string(&csv).unwrap().starts_with("name,"));
    // A classifier that does not know an action of the dataset is an error naming it; so is
    // an unreadable classifier file. Both fail before anything is evaluated.
    let mut c = flowhoi::train::classifier::LogisticActionClassifier::load(&classifier).unwrap();
    assert_eq!(c.labels, ["lift", "pass"]);
    c.labels[1] = "shake".into();
    let other = dir.path().join("other.json");
    c.save(&other).unwrap();
    let out = eval_generated(&other);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("\"pass\"") && stderr.contains("shake"),
        "{stderr}"
    );
    std::fs::write(&other, "{").unwrap();
    let out = eval_generated(&other);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("other.json"));
    // A generated file that is missing is an error naming it.
    std::fs::remove_file(generated.join("s1_ellipsoid_pass_1.npy")).unwrap();
    let out = flowhoi(&[
        "eval",
        "--dataset",
        data.to_str().unwrap(),
        "--generated",
        generated.to_str().unwrap(),
        "--mano",
        mano().to_str().unwrap(),
        "--out",
        csv.to_str().unwrap(),
        "--force",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("s1_ellipsoid_pass_1.npy"));
}

/// A run killed mid-way and resumed ends with the same weights, optimizer state and metrics
/// as the run that was never interrupted.
#[test]
fn training_killed_and_resumed_matches_the_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("ds");
    let out = grab_dataset(&data);
    assert_eq!(out.status.code(), Some(2));
    let steps = 60;
    let cfg = tiny_config(dir.path(), &data, "interaction", steps);
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let run = |out: &std::path::Path, extra: &[&str]| {
        let mut args = vec!["train", "--quiet", "--out", out.to_str().unwrap()];
        args.extend_from_slice(extra);
        flowhoi(&args)
    };
    let o = run(&a, &["--config", cfg.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // Start b, kill it (SIGKILL) once its first checkpoint is complete.
    let mut child = Command::new(env!("CARGO_BIN_EXE_flowhoi"))
        .args([
            "train",
            "--quiet",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
        ])
        .arg(&b)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    loop {
        if let Ok(s) = flowhoi::train::trainer::read_state(&b)
            && s.step >= 5
        {
            break;
        }
        assert!(
            t0.elapsed().as_secs() < 300,
            "no checkpoint within 5 minutes"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let killed_at = flowhoi::train::trainer::read_state(&b).unwrap().step;
    assert!(killed_at < steps, "the run finished before it was killed");

    // Without --resume the directory is refused; with it the run completes.
    let o = run(&b, &["--config", cfg.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("resume"));
    let o = run(&b, &["--resume"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let last = format!("checkpoints/step-{steps:08}");
    for f in ["model.safetensors", "optim.bpk", "model.json"] {
        let (x, y) = (
            std::fs::read(a.join(&last).join(f)).unwrap(),
            std::fs::read(b.join(&last).join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs after resuming from step {killed_at}");
    }
    // The metrics agree row for row (bar the wall time).
    let rows = |p: PathBuf| -> Vec<String> {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string())
            .collect()
    };
    let (ra, rb) = (rows(a.join("metrics.csv")), rows(b.join("metrics.csv")));
    assert_eq!(ra.len(), steps + 1);
    assert_eq!(ra, rb);
    // Only the newest two checkpoints are kept.
    assert_eq!(std::fs::read_dir(a.join("checkpoints")).unwrap().count(), 2);
    // The card records the hand models the (MANO-format) dataset was made with.
    let card = flowhoi::train::card::ModelCard::read(&a.join(&last)).unwrap();
    let ds = flowhoi::data::dataset::Dataset::open(&data).unwrap();
    assert!(card.hands.is_some());
    assert_eq!(card.hands, ds.hands());
    assert_eq!(
        card.hands.unwrap().kind,
        flowhoi::mano::hands::HandModelsKind::Mano
    );
}

#[test]
fn a_bad_training_config_names_the_file_and_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "stage = \"grasp\"\nsteps = 10\nbatchsize = 3\n").unwrap();
    let o = flowhoi(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        dir.path().join("run").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("bad.toml") && e.contains("batchsize"), "{e}");
    assert!(!dir.path().join("run").exists());
}

/// The main job with no model arguments: the embedded demo writes the three outputs (and the
/// retargeted trajectories), deterministically per seed.
#[test]
fn generate_writes_the_three_outputs_and_retargets() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("gen");
    let o = flowhoi(&[
        "generate",
        "--steps",
        "6",
        "--seed",
        "3",
        "--retarget",
        "allegro",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in [
        "sequence_0.npz",
        "sequence_0.glb",
        "sequence_0_sheet.png",
        "sequence_0_allegro_left.npz",
        "sequence_0_allegro_right.npz",
    ] {
        assert!(std::fs::metadata(out.join(f)).unwrap().len() > 1000, "{f}");
    }
    let again = dir.path().join("again");
    let o = flowhoi(&[
        "generate",
        "--steps",
        "6",
        "--seed",
        "3",
        "--out",
        again.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    assert_eq!(
        std::fs::read(out.join("sequence_0.npz")).unwrap(),
        std::fs::read(again.join("sequence_0.npz")).unwrap()
    );
}

/// `--refine` and `--contact-guidance`: the outputs change, deterministically, the refinement
/// is reported; a bad contact config names its file and key before anything is written.
#[test]
fn generate_refines_and_guides_on_the_contact_objective() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut a = vec![
            "generate",
            "--steps",
            "6",
            "--seed",
            "3",
            "--out",
            out.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        let o = flowhoi(&a);
        (o, out)
    };
    let (o, plain) = run("plain", &[]);
    assert!(o.status.success());
    let (o, refined) = run("refined", &["--refine", "--contact-guidance"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{e}");
    assert!(e.contains("refined sequence_0:"), "{e}");
    let bytes = |d: &std::path::Path| std::fs::read(d.join("sequence_0.npy")).unwrap();
    assert_ne!(bytes(&plain), bytes(&refined));
    let (o, again) = run("again", &["--refine", "--contact-guidance"]);
    assert!(o.status.success());
    assert_eq!(bytes(&refined), bytes(&again));
    // Bad settings: named, nothing written.
    let bad = dir.path().join("contact.toml");
    std::fs::write(&bad, "[weights]\ncarry = -1.0\n").unwrap();
    let (o, out) = run(
        "bad",
        &["--refine", "--contact-config", bad.to_str().unwrap()],
    );
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("weights.carry"), "{e}");
    assert!(!out.exists());
    std::fs::write(&bad, "[weights]\ncary = 1.0\n").unwrap();
    let (o, out) = run(
        "typo",
        &["--refine", "--contact-config", bad.to_str().unwrap()],
    );
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("contact.toml") && e.contains("cary"),
        "{e}"
    );
    assert!(!out.exists());
    let (o, _) = run("alone", &["--contact-config", bad.to_str().unwrap()]);
    assert!(!o.status.success());
}

#[test]
fn generate_rejects_bad_inputs_before_writing_anything() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("gen");
    let bad_state = dir.path().join("state.json");
    std::fs::write(&bad_state, r#"{"frame0": [0.0, 1.0], "grasp": []}"#).unwrap();
    let not_a_mesh = dir.path().join("mug.obj");
    std::fs::write(&not_a_mesh, "this is not an obj file\n").unwrap();
    for (args, needle) in [
        (vec!["--object", "/nonexistent/mug.obj"], "mug.obj"),
        (vec!["--object", not_a_mesh.to_str().unwrap()], "mug.obj"),
        (vec!["--init", bad_state.to_str().unwrap()], "117"),
        (
            vec!["--checkpoint", dir.path().to_str().unwrap()],
            "model.json",
        ),
        (vec!["--retarget", "shadow"], "allegro"),
        (vec!["--text", "  "], "empty"),
        // The embedded demo's interaction model is a base HOIDiT.
        (
            vec!["--scene", not_a_mesh.to_str().unwrap()],
            "not scene-conditioned",
        ),
    ] {
        let mut a = vec!["generate", "--steps", "2", "--out", out.to_str().unwrap()];
        a.extend(args.iter().copied());
        let o = flowhoi(&a);
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && e.contains(needle), "{args:?}: {e}");
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
}

/// `train --device` names the backends; one this build lacks is refused before anything is
/// read or written, saying which feature builds it.
#[test]
fn train_refuses_a_device_this_build_lacks() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = flowhoi(&["train", "--device", "tpu", "--out", out.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("cpu, wgpu or cuda"));
    // Data parallel needs several GPUs; the CPU backend is one device.
    let o = flowhoi(&["train", "--devices", "0,1", "--out", out.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("one device"), "{err}");
    for d in ["wgpu", "cuda"] {
        if cfg!(feature = "wgpu") && d == "wgpu" || cfg!(feature = "cuda") && d == "cuda" {
            continue;
        }
        let o = flowhoi(&["train", "--device", d, "--out", out.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success());
        assert!(
            err.contains("--device") && err.contains(&format!("`{d}` feature")),
            "{err}"
        );
        assert!(!out.exists(), "{} was created", out.display());
    }
}
