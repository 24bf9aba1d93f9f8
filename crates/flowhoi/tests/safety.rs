//! Safety rails of the CLI: hostile headers fail without aborting, runs and datasets are never
//! overwritten, absurd inputs are refused before anything is written.
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

use std::path::{Path, PathBuf};
use std::process::Output;

use flowhoi::hoi_repr::{FrameLayout, HoiSequence};

mod common;

use common::{flowhoi, grab_dataset, here, mano, s, tiny_config};

fn err(o: &Output) -> String {
    common::stderr(o)
}

/// The GRAB fixtures preprocessed (MANO-format test models) into `dir/ds`.
fn dataset(dir: &Path) -> PathBuf {
    let data = dir.join("ds");
    let o = grab_dataset(&data);
    assert_eq!(o.status.code(), Some(2), "{}", err(&o));
    data
}

/// A 200-byte PLY declaring 4e9 vertices (or faces) aborted the process (SIGABRT, exit 134)
/// with a 48 GB allocation; now it is a typed error, exit 1.
#[test]
fn a_ply_header_with_a_huge_count_is_an_error_not_an_abort() {
    let dir = tempfile::tempdir().unwrap();
    let motion = dir.path().join("m.npy");
    HoiSequence::zeros(&FrameLayout::GRAB_117, 4)
        .unwrap()
        .write_npy(&motion)
        .unwrap();
    for (name, elements) in [
        ("vertices.ply", "element vertex 4000000000\n"),
        ("faces.ply", "element vertex 3\n"),
    ] {
        let mut text = format!(
            "ply\nformat binary_little_endian 1.0\n{elements}property float x\n\
             property float y\nproperty float z\n"
        );
        if name == "faces.ply" {
            text.push_str("element face 4000000000\nproperty list uchar int vertex_indices\n");
        }
        text.push_str("end_header\n");
        let mut bytes = text.into_bytes();
        bytes.extend_from_slice(&[0u8; 40]);
        let ply = dir.path().join(name);
        std::fs::write(&ply, &bytes).unwrap();
        let out = dir.path().join("render");
        for args in [
            vec![
                "render",
                "--motion",
                s(&motion),
                "--object",
                s(&ply),
                "--out",
                s(&out),
            ],
            vec![
                "generate",
                "--object",
                s(&ply),
                "--out",
                s(&out),
                "--dry-run",
            ],
        ] {
            let o = flowhoi(&args);
            assert_eq!(o.status.code(), Some(1), "{args:?}: {}", err(&o));
            assert!(err(&o).contains(name), "{}", err(&o));
            assert!(!out.exists());
        }
    }
}

/// The same rule in the other readers: an OBJ naming `mtllib /dev/zero` made tobj read
/// without end (8.8 GB in 20 s); an `--init` that is a link to a device was read the same way.
/// Both are refused at once now.
#[cfg(unix)]
#[test]
fn obj_materials_and_device_files_are_never_read_without_end() {
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("mtl.obj");
    std::fs::write(
        &obj,
        "mtllib /dev/zero\nv 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
    )
    .unwrap();
    let t = std::time::Instant::now();
    let o = flowhoi(&[
        "generate",
        "--dry-run",
        "--object",
        s(&obj),
        "--out",
        s(&dir.path().join("g")),
    ]);
    assert!(o.status.success(), "{}", err(&o));
    let zero = dir.path().join("state.json");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    let o = flowhoi(&[
        "generate",
        "--dry-run",
        "--init",
        s(&zero),
        "--out",
        s(&dir.path().join("g")),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("not a regular file"), "{}", err(&o));
    assert!(t.elapsed().as_secs() < 30, "took {:?}", t.elapsed());
}

/// `train --resume` in a directory with checkpoints but no state.json restarted from step 0,
/// deleting the checkpoints and rewriting the metrics; now it refuses and changes nothing.
#[test]
fn resume_refuses_checkpoints_without_a_state_and_touches_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    for step in [380, 400] {
        let ck = run.join(format!("checkpoints/step-{step:08}"));
        std::fs::create_dir_all(&ck).unwrap();
        std::fs::write(ck.join("model.safetensors"), b"weights").unwrap();
    }
    std::fs::write(run.join("metrics.csv"), b"step,loss\n400,0.1\n").unwrap();
    let cfg = tiny_config(dir.path(), &dir.path().join("nowhere"), "interaction", 10);
    let before = common::files(&run);
    for args in [
        vec!["train", "--resume", "--config", s(&cfg), "--out", s(&run)],
        vec!["train", "--config", s(&cfg), "--out", s(&run)],
    ] {
        let o = flowhoi(&args);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        let e = err(&o);
        assert!(
            e.contains("no state.json") && e.contains("step-00000400"),
            "{e}"
        );
        assert_eq!(common::files(&run), before, "{args:?} changed the run");
    }
    // A run that never checkpointed is kept too unless --resume says to restart it.
    let fresh = dir.path().join("fresh");
    std::fs::create_dir_all(&fresh).unwrap();
    std::fs::write(fresh.join("metrics.csv"), b"step,loss\n3,0.5\n").unwrap();
    let o = flowhoi(&["train", "--config", s(&cfg), "--out", s(&fresh)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("never checkpointed"), "{}", err(&o));
    assert_eq!(
        std::fs::read(fresh.join("metrics.csv")).unwrap(),
        b"step,loss\n3,0.5\n"
    );
}

/// `--resume-from`: the recovery the refusal above names. A run whose state.json is gone
/// continues from its newest checkpoint to the same weights as a run never interrupted;
/// an older checkpoint (newer ones would be replaced) or one of another run is refused.
#[test]
fn resume_from_continues_a_run_whose_state_is_gone() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("synth");
    let o = flowhoi(&["synth", "--sequences", "6", "--out", s(&data)]);
    assert!(o.status.success(), "{}", err(&o));
    let cfg = tiny_config(dir.path(), &data, "grasp", 10);
    let train = |run: &Path, extra: &[&str]| {
        let mut a = vec!["train", "--quiet", "--out", s(run)];
        a.extend_from_slice(extra);
        flowhoi(&a)
    };
    let whole = dir.path().join("whole");
    let o = train(&whole, &["--config", s(&cfg)]);
    assert!(o.status.success(), "{}", err(&o));
    // The same run, killed after its step-5 checkpoint and before its state was written.
    let cut = dir.path().join("cut");
    let o = train(&cut, &["--config", s(&cfg)]);
    assert!(o.status.success(), "{}", err(&o));
    std::fs::remove_dir_all(cut.join("checkpoints/step-00000010")).unwrap();
    std::fs::remove_file(cut.join("state.json")).unwrap();
    let o = train(&cut, &["--resume"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("--resume-from"), "{}", err(&o));
    // Another run's checkpoint, and (below) an older one of this run, are refused untouched.
    let before = common::files(&cut);
    let o = train(
        &cut,
        &["--resume-from", s(&whole.join("checkpoints/step-00000010"))],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("is not one of"), "{}", err(&o));
    assert_eq!(common::files(&cut), before);
    let five = cut.join("checkpoints/step-00000005");
    let o = train(&cut, &["--resume-from", s(&five)]);
    assert!(o.status.success(), "{}", err(&o));
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(cut.join("state.json")).unwrap()).unwrap();
    assert_eq!(state["step"], 10);
    let o = train(
        &dir.path().join("whole"),
        &["--resume-from", s(&whole.join("checkpoints/step-00000005"))],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("has its state"), "{}", err(&o));
    let weights = |run: &Path| {
        std::fs::read(run.join("checkpoints/step-00000010/model.safetensors")).unwrap()
    };
    assert_eq!(
        weights(&cut),
        weights(&whole),
        "resumed and whole runs differ"
    );
    // With its state gone too, the whole run refuses its older checkpoint: step-10 is newer.
    std::fs::remove_file(whole.join("state.json")).unwrap();
    let o = train(
        &whole,
        &["--resume-from", s(&whole.join("checkpoints/step-00000005"))],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("newer checkpoints exist"), "{}", err(&o));
}

/// Outputs that are inputs, or inside them, are refused before any work; an existing output
/// needs --force; the report and its plot cannot be one file.
#[test]
fn outputs_never_overwrite_inputs_and_existing_files_need_force() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let mano = mano();
    let generated = dir.path().join("gen");
    std::fs::create_dir_all(&generated).unwrap();
    std::fs::write(generated.join("x.npy"), b"not touched").unwrap();
    let before = common::files(&data);
    let manifest = data.join("manifest.json");
    let report_png = dir.path().join("rep.png");
    let generated_x = generated.join("x.npy");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["eval", "--dataset", s(&data), "--out", s(&manifest)],
            "inside the input",
        ),
        (
            vec!["classifier", "--dataset", s(&data), "--out", s(&manifest)],
            "inside the input",
        ),
        (
            vec![
                "eval",
                "--dataset",
                s(&data),
                "--generated",
                s(&generated),
                "--out",
                s(&generated_x),
            ],
            "inside the input",
        ),
        (
            vec!["eval", "--dataset", s(&data), "--out", s(&report_png)],
            "written twice",
        ),
    ];
    for (args, needle) in &cases {
        for force in [false, true] {
            let mut a = args.clone();
            if force {
                a.push("--force");
            }
            let o = flowhoi(&a);
            assert_eq!(o.status.code(), Some(1), "{a:?}: {}", err(&o));
            assert!(err(&o).contains(needle), "{a:?}: {}", err(&o));
        }
    }
    assert_eq!(common::files(&data), before, "the dataset changed");
    assert_eq!(
        std::fs::read(generated.join("x.npy")).unwrap(),
        b"not touched"
    );
    assert!(!report_png.exists());

    // An existing report is replaced only with --force.
    let report = dir.path().join("report.json");
    std::fs::write(&report, b"my notes").unwrap();
    let eval = |force: bool| {
        let mut a = vec![
            "eval",
            "--dataset",
            s(&data),
            "--mano",
            s(&mano),
            "--out",
            s(&report),
        ];
        if force {
            a.push("--force");
        }
        flowhoi(&a)
    };
    let o = eval(false);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("--force"), "{}", err(&o));
    assert_eq!(std::fs::read(&report).unwrap(), b"my notes");
    let o = eval(true);
    assert!(o.status.success(), "{}", err(&o));
    assert!(std::fs::read(&report).unwrap().starts_with(b"{"));
    // An empty selection is an error, and writes no report.
    let empty = dir.path().join("empty.json");
    let o = flowhoi(&[
        "eval",
        "--dataset",
        s(&data),
        "--mano",
        s(&mano),
        "--limit",
        "0",
        "--out",
        s(&empty),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("no sequences"), "{}", err(&o));
    assert!(!empty.exists() && !empty.with_extension("png").exists());
}

/// `render --fps 0|NaN|-5|inf` wrote `.npz` before failing (or an invalid glTF); PCA
/// coefficients of 3e38 wrote NaN into both. Now nothing is written.
#[test]
fn render_refuses_bad_frame_rates_and_non_finite_hands_before_writing() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let mano = mano();
    let out = dir.path().join("render");
    for fps in ["0", "NaN", "-5", "inf"] {
        let o = flowhoi(&[
            "render",
            "--dataset",
            s(&data),
            "--index",
            "0",
            "--mano",
            s(&mano),
            &format!("--fps={fps}"),
            "--out",
            s(&out),
        ]);
        assert_eq!(o.status.code(), Some(1), "--fps {fps}");
        assert!(err(&o).contains("--fps"), "{}", err(&o));
        assert!(!out.exists(), "--fps {fps} wrote {}", out.display());
    }
    // A motion whose PCA coefficients are 3e38: the hands decode to infinities.
    let ds = flowhoi::data::dataset::Dataset::open(&data).unwrap();
    let sample = &ds.load(None).unwrap()[0];
    let mut v = sample.sequence.as_slice().to_vec();
    let pca = FrameLayout::GRAB_117
        .range(flowhoi::hoi_repr::Field::PosePca(
            flowhoi::hoi_repr::Hand::Right,
        ))
        .unwrap();
    for frame in v.chunks_exact_mut(117) {
        for x in &mut frame[pca.clone()] {
            *x = 3e38;
        }
    }
    let motion = dir.path().join("huge_pca.npy");
    HoiSequence::new(&FrameLayout::GRAB_117, v)
        .unwrap()
        .write_npy(&motion)
        .unwrap();
    let mesh = ds.object_mesh_path(&sample.meta.object).unwrap();
    let o = flowhoi(&[
        "render",
        "--motion",
        s(&motion),
        "--object",
        s(&mesh),
        "--mano",
        s(&mano),
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", err(&o));
    assert!(err(&o).contains("non-finite"), "{}", err(&o));
    assert!(!out.exists());
}

/// `eval --generated` with files of 2, 49 or 50 frames against 200-frame references reported
/// metrics; now the length is checked.
#[test]
fn eval_refuses_generated_sequences_of_another_length() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path());
    let mano = mano();
    let ds = flowhoi::data::dataset::Dataset::open(&data).unwrap();
    for frames in [2usize, 49] {
        let generated = dir.path().join(format!("gen{frames}"));
        std::fs::create_dir_all(&generated).unwrap();
        for smp in ds.load(None).unwrap() {
            smp.sequence
                .slice_frames(0..frames)
                .unwrap()
                .write_npy(generated.join(format!("{}.npy", smp.meta.id.replace('/', "_"))))
                .unwrap();
        }
        let report = dir.path().join(format!("r{frames}.json"));
        let o = flowhoi(&[
            "eval",
            "--dataset",
            s(&data),
            "--generated",
            s(&generated),
            "--mano",
            s(&mano),
            "--out",
            s(&report),
        ]);
        assert_eq!(o.status.code(), Some(1), "{frames} frames");
        assert!(err(&o).contains(&format!("{frames} frames")), "{}", err(&o));
        assert!(!report.exists());
    }
}

/// Absurd inputs with exit 0 before: `--init` with 1e30, all-zero 6D rotations, a mesh in
/// millimetres, `--cfg 1e9`, a classifier with zero standard deviations, a negative
/// smoothing. Now errors (or warnings for what can be right), before anything is written.
#[test]
fn absurd_inputs_are_refused_or_flagged_before_any_work() {
    use flowhoi::generate::DemoInputs;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("gen");
    let demo = DemoInputs::embedded().unwrap();
    let write_state = |name: &str, edit: &dyn Fn(&mut Vec<f32>)| {
        let mut st = demo.state.clone();
        edit(&mut st.frame0);
        let p = dir.path().join(name);
        std::fs::write(&p, serde_json::to_string(&st).unwrap()).unwrap();
        p
    };
    let huge = write_state("huge.json", &|f| f[0] = 1e30);
    let zero_rot = write_state("zero_rot.json", &|f| f[30..36].fill(0.0));
    let skew = write_state("skew.json", &|f| f[31] += 0.05);
    let dry = |extra: &[&str]| {
        let mut a = vec!["generate", "--dry-run", "--out", s(&out)];
        a.extend_from_slice(extra);
        flowhoi(&a)
    };
    for (p, needle) in [(&huge, "outside"), (&zero_rot, "degenerate")] {
        let o = dry(&["--init", s(p)]);
        assert_eq!(o.status.code(), Some(1), "{}", err(&o));
        assert!(
            err(&o).contains(needle) && err(&o).contains("frame0"),
            "{}",
            err(&o)
        );
    }
    let o = dry(&["--init", s(&skew)]);
    assert!(o.status.success(), "{}", err(&o));
    assert!(err(&o).contains("re-orthonormalised"), "{}", err(&o));
    let o = dry(&["--cfg", "1e9"]);
    assert!(o.status.success() && err(&o).contains("warning: --cfg"));
    // The demo mug scaled to millimetres.
    let mm = dir.path().join("mug_mm.obj");
    let mut obj = String::new();
    for v in &demo.vertices {
        obj.push_str(&format!(
            "v {} {} {}\n",
            v[0] * 1000.0,
            v[1] * 1000.0,
            v[2] * 1000.0
        ));
    }
    for f in &demo.faces {
        obj.push_str(&format!("f {} {} {}\n", f[0] + 1, f[1] + 1, f[2] + 1));
    }
    std::fs::write(&mm, obj).unwrap();
    let o = dry(&["--object", s(&mm)]);
    assert!(
        err(&o).contains("warning:")
            && err(&o).contains("millimetres")
            && err(&o).contains("--mesh-unit mm"),
        "{}",
        err(&o)
    );
    // Said so, it is scaled to metres: no warning. A unit without --object is refused.
    let o = dry(&["--object", s(&mm), "--mesh-unit", "mm"]);
    assert!(o.status.success(), "{}", err(&o));
    assert!(!err(&o).contains("warning:"), "{}", err(&o));
    for args in [
        &["--mesh-unit", "mm"][..],
        &["--object", s(&mm), "--mesh-unit", "in"],
    ] {
        let o = dry(args);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        assert!(err(&o).contains("--mesh-unit"), "{}", err(&o));
    }
    assert!(!out.exists());

    // Classifier files with zero standard deviations, and a negative smoothing.
    let data = dataset(dir.path());
    let mano = mano();
    let classifier = |out: &Path| {
        flowhoi(&[
            "classifier",
            "--dataset",
            s(&data),
            "--mano",
            s(&mano),
            "--out",
            s(out),
        ])
    };
    let good = dir.path().join("c.json");
    let o = classifier(&good);
    assert!(o.status.success(), "{}", err(&o));
    // Into a directory that does not exist yet, as eval's --out may be.
    let nested = dir.path().join("new/dir/c.json");
    let o = classifier(&nested);
    assert!(o.status.success() && nested.exists(), "{}", err(&o));
    let mut c = flowhoi::train::classifier::LogisticActionClassifier::load(&good).unwrap();
    c.std.iter_mut().for_each(|x| *x = 0.0);
    let zero = dir.path().join("zero_std.json");
    std::fs::write(&zero, serde_json::to_string(&c).unwrap()).unwrap();
    let report = dir.path().join("r.json");
    let o = flowhoi(&[
        "eval",
        "--dataset",
        s(&data),
        "--mano",
        s(&mano),
        "--classifier",
        s(&zero),
        "--out",
        s(&report),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("std[0]"), "{}", err(&o));
    assert!(!report.exists());
    let o = flowhoi(&[
        "classifier",
        "--dataset",
        s(&data),
        "--mano",
        s(&mano),
        "--smoothing=-1",
        "--out",
        s(&dir.path().join("neg.json")),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("smoothing"), "{}", err(&o));
    assert!(!dir.path().join("neg.json").exists());
}

/// `synth --sequences 0` and `synth --out <file>/ds` failed after two minutes of grasp search;
/// `preprocess-grab` on a root of junk left `bps/ meshes/ scenes/ shards/` without a manifest;
/// nothing refused writing a dataset over another. Now: immediate errors, nothing left.
#[test]
fn datasets_fail_early_leave_nothing_and_are_never_written_over() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a_file");
    std::fs::write(&file, b"x").unwrap();
    let t = std::time::Instant::now();
    for (args, needle) in [
        (
            vec![
                "synth",
                "--sequences",
                "0",
                "--out",
                s(&dir.path().join("zero")),
            ],
            "0 sequences",
        ),
        (
            vec!["synth", "--sequences", "1", "--out", s(&file.join("ds"))],
            "a_file",
        ),
    ] {
        let o = flowhoi(&args);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        assert!(err(&o).contains(needle), "{}", err(&o));
    }
    assert!(t.elapsed().as_secs() < 20, "took {:?}", t.elapsed());
    assert!(!dir.path().join("zero").exists());

    // A GRAB root with nothing convertible.
    let junk = dir.path().join("junk");
    std::fs::create_dir_all(junk.join("grab/s1")).unwrap();
    std::fs::write(junk.join("grab/s1/x.npz"), b"not a zip").unwrap();
    let mano = mano();
    let out = dir.path().join("grab_out");
    let o = flowhoi(&[
        "preprocess-grab",
        "--grab",
        s(&junk),
        "--mano",
        s(&mano),
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", err(&o));
    assert!(!out.exists(), "left {:?}", std::fs::read_dir(&out).ok());

    // A dataset is never written over another.
    let data = dataset(dir.path());
    let before = common::files(&data);
    let o = flowhoi(&["synth", "--sequences", "1", "--out", s(&data)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("not empty"), "{}", err(&o));
    assert_eq!(common::files(&data), before);
}

/// SIGINT or SIGTERM during a run removed nothing (a dataset directory without a manifest,
/// hidden temporary files); now the handler removes what the run staged and exits 130. After a
/// SIGKILL (no handler runs) the next run names the unfinished dataset, and sweeps the stale
/// temporary files of dead processes from a directory it writes into.
#[test]
fn interrupted_runs_leave_nothing_and_killed_ones_are_swept_next_time() {
    let dir = tempfile::tempdir().unwrap();
    // A synth long enough to be interrupted while it writes.
    let start = |out: &Path| {
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_flowhoi"))
            .args(["synth", "--sequences", "2000", "--out", s(out)])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let marker = out.join(flowhoi::data::dataset::UNFINISHED_MARKER);
        let t = std::time::Instant::now();
        while !marker.exists() {
            assert!(t.elapsed().as_secs() < 60, "synth never started writing");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        child
    };
    let signal = |child: &std::process::Child, sig: &str| {
        let ok = std::process::Command::new("kill")
            .args([sig, &child.id().to_string()])
            .status()
            .unwrap();
        assert!(ok.success());
    };
    for sig in ["-INT", "-TERM"] {
        // A directory synth makes goes; an empty one the user made is emptied and kept.
        for made_by_user in [false, true] {
            let out = dir.path().join(format!("ds{sig}{made_by_user}"));
            if made_by_user {
                std::fs::create_dir(&out).unwrap();
            }
            let child = start(&out);
            signal(&child, sig);
            let o = child.wait_with_output().unwrap();
            assert_eq!(o.status.code(), Some(130), "{sig}: {}", err(&o));
            assert!(err(&o).contains("interrupted"), "{}", err(&o));
            if made_by_user {
                assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0, "{sig}");
            } else {
                assert!(!out.exists(), "{sig}: left {out:?}");
            }
        }
    }
    // A SIGKILL leaves the directory: the next run says what it is and touches nothing.
    let out = dir.path().join("killed");
    let mut child = start(&out);
    signal(&child, "-KILL");
    child.wait().unwrap();
    let before = common::files(&out);
    let o = flowhoi(&["synth", "--sequences", "1", "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        err(&o).contains("unfinished dataset") && err(&o).contains("killed"),
        "{}",
        err(&o)
    );
    assert_eq!(common::files(&out), before);

    // Stale temporary files of a dead process are swept by the next write into their
    // directory; a live process's, and a user's files that look alike, are kept.
    let gen_dir = dir.path().join("gen");
    std::fs::create_dir(&gen_dir).unwrap();
    let stale = gen_dir.join(".flowhoi-999999999-a1B2c3.tmp");
    let live = gen_dir.join(".flowhoi-1-a1B2c3.tmp");
    let users = [gen_dir.join(".tmpAbC123"), gen_dir.join("notes.tmp")];
    for p in [&stale, &live].into_iter().chain(&users) {
        std::fs::write(p, b"x").unwrap();
    }
    let o = flowhoi(&["generate", "--steps", "2", "--out", s(&gen_dir)]);
    assert!(o.status.success(), "{}", err(&o));
    assert!(!stale.exists());
    assert!(live.exists() && users.iter().all(|p| p.exists()));
    assert!(
        err(&o).contains("left by a run that was killed") && err(&o).contains("a1B2c3"),
        "{}",
        err(&o)
    );
    // Nothing of this run's is left either.
    let leftovers: Vec<_> = std::fs::read_dir(&gen_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".flowhoi-") && n != ".flowhoi-1-a1B2c3.tmp")
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// The CLI alone, end to end: `synth`, two trained stages passed as their run directories,
/// generation for the dataset's sequences, their evaluation, and a render of one of them.
#[test]
fn the_cli_chains_synth_train_generate_eval_render() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("synth");
    let o = flowhoi(&["synth", "--sequences", "8", "--out", s(&data)]);
    assert!(o.status.success(), "{}", err(&o));
    let mut runs = Vec::new();
    for stage in ["grasp", "interaction"] {
        let cfg = tiny_config(dir.path(), &data, stage, 4);
        let run = dir.path().join(format!("run_{stage}"));
        let o = flowhoi(&["train", "--quiet", "--config", s(&cfg), "--out", s(&run)]);
        assert!(o.status.success(), "{stage}: {}", err(&o));
        runs.push(run);
    }
    // `generate` on the two runs, in the given order (the data and cards record the embedded
    // hand, the default).
    let never = dir.path().join("never");
    let generate = |grasp: &Path, interaction: &Path, extra: &[&str]| {
        let mut a = vec![
            "generate",
            "--grasp-checkpoint",
            s(grasp),
            "--interaction-checkpoint",
            s(interaction),
        ];
        a.extend_from_slice(extra);
        flowhoi(&a)
    };
    // The runs' cards name the word-hash encoder: a flan-t5 directory is refused, not swapped
    // in.
    let t5 = here().join("../text/tests/fixtures/tiny-t5");
    let dry = ["--dry-run", "--out", s(&never)];
    let o = generate(
        &runs[0],
        &runs[1],
        &[&["--text-encoder", s(&t5)][..], &dry].concat(),
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("word-hash"), "{}", err(&o));
    // Swapped stages are named, with both paths.
    let o = generate(&runs[1], &runs[0], &dry);
    assert_eq!(o.status.code(), Some(1));
    let e = err(&o);
    assert!(
        e.contains("swapped") && e.contains("run_grasp") && e.contains("run_interaction"),
        "{e}"
    );
    let gen_dir = dir.path().join("generated");
    let o = generate(
        &runs[0],
        &runs[1],
        &[
            "--dataset",
            s(&data),
            "--limit",
            "2",
            "--steps",
            "2",
            "--out",
            s(&gen_dir),
        ],
    );
    assert!(o.status.success(), "{}", err(&o));
    let ds = flowhoi::data::dataset::Dataset::open(&data).unwrap();
    let samples = ds.load(None).unwrap()[..2].to_vec();
    for smp in &samples {
        let stem = smp.meta.id.replace('/', "_");
        for ext in ["npy", "npz", "glb"] {
            assert!(
                gen_dir.join(format!("{stem}.{ext}")).exists(),
                "{stem}.{ext}"
            );
        }
    }
    let report = dir.path().join("report.json");
    let o = flowhoi(&[
        "eval",
        "--dataset",
        s(&data),
        "--generated",
        s(&gen_dir),
        "--limit",
        "2",
        "--out",
        s(&report),
    ]);
    assert!(o.status.success(), "{}", err(&o));
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), samples.len());
    assert!(rows.iter().all(|r| r["ge_m"].as_f64().is_some()));
    // Render the generated .npz of the first sequence with its object.
    let stem = samples[0].meta.id.replace('/', "_");
    let mesh = ds.object_mesh_path(&samples[0].meta.object).unwrap();
    let render = dir.path().join("render");
    let o = flowhoi(&[
        "render",
        "--motion",
        s(&gen_dir.join(format!("{stem}.npz"))),
        "--object",
        s(&mesh),
        "--out",
        s(&render),
    ]);
    assert!(o.status.success(), "{}", err(&o));
    assert!(render.join(format!("{stem}.glb")).exists());
    // The render's motion is the generated one.
    let a: flowhoi::hoi_repr::npy::NpyArray<f32> =
        flowhoi::hoi_repr::npy::read_npz_array(render.join(format!("{stem}.npz")), "motion")
            .unwrap();
    let b =
        HoiSequence::read_npy(gen_dir.join(format!("{stem}.npy")), &FrameLayout::GRAB_117).unwrap();
    assert_eq!(a.data(), b.as_slice());
}

/// `--mode released` with the demo models started 0.6 m from the given state without a word.
#[test]
fn a_start_far_from_the_given_state_is_flagged() {
    let dir = tempfile::tempdir().unwrap();
    let run = |mode: &str, out: &str| {
        flowhoi(&[
            "generate",
            "--mode",
            mode,
            "--steps",
            "4",
            "--out",
            s(&dir.path().join(out)),
        ])
    };
    let o = run("released", "released");
    assert!(o.status.success(), "{}", err(&o));
    assert!(err(&o).contains("start") && err(&o).contains("from the given initial state"));
    let o = run("trained", "trained");
    assert!(o.status.success());
    assert!(
        !err(&o).contains("from the given initial state"),
        "{}",
        err(&o)
    );
}

/// Messages name the cause: a missing `.obj` said only "open file failed", a broken one "read
/// error", and `train --out X` without a config "checkpoint X/config.toml: No such file".
#[test]
fn messages_name_the_cause_and_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let broken = dir.path().join("broken.obj");
    std::fs::write(&broken, "v 1\n").unwrap();
    for (obj, needle) in [
        (dir.path().join("missing.obj"), "No such file"),
        (broken, "Wavefront OBJ"),
    ] {
        let o = flowhoi(&[
            "generate",
            "--dry-run",
            "--object",
            s(&obj),
            "--out",
            s(&dir.path().join("g")),
        ]);
        assert_eq!(o.status.code(), Some(1));
        assert!(err(&o).contains(needle), "{}", err(&o));
    }
    let o = flowhoi(&["train", "--out", s(&dir.path().join("run"))]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        err(&o).contains("--config") && err(&o).contains("no run to resume"),
        "{}",
        err(&o)
    );
    for (flag, value) in [("--steps", "0"), ("--cfg", "nan"), ("--impute-until", "2")] {
        let o = flowhoi(&["generate", "--dry-run", flag, value]);
        assert_eq!(o.status.code(), Some(1));
        assert!(err(&o).contains(flag), "{flag}: {}", err(&o));
    }
    // Each path once (it was `gen/x.npy: gen/x.npy: …`), and a classifier file is called so,
    // not a "checkpoint".
    let data = dir.path().join("synth");
    let o = flowhoi(&["synth", "--sequences", "1", "--out", s(&data)]);
    assert!(o.status.success(), "{}", err(&o));
    let gen_dir = dir.path().join("gen");
    std::fs::create_dir(&gen_dir).unwrap();
    let report = dir.path().join("r.json");
    let eval = |extra: &[&str]| {
        let mut a = vec!["eval", "--dataset", s(&data), "--out", s(&report)];
        a.extend_from_slice(extra);
        flowhoi(&a)
    };
    let generated = gen_dir.join("synth_00000.npy");
    for contents in [None, Some(&b"junk"[..])] {
        if let Some(c) = contents {
            std::fs::write(&generated, c).unwrap();
        }
        let o = eval(&["--generated", s(&gen_dir)]);
        assert_eq!(o.status.code(), Some(1));
        let e = err(&o);
        assert_eq!(e.matches("synth_00000.npy").count(), 1, "{e}");
    }
    let classifier = dir.path().join("c.json");
    std::fs::write(&classifier, "{}").unwrap();
    let o = eval(&["--classifier", s(&classifier)]);
    assert_eq!(o.status.code(), Some(1));
    let e = err(&o);
    assert!(
        e.contains("classifier") && e.contains("labels") && !e.contains("checkpoint"),
        "{e}"
    );
    assert!(!report.exists());
}

/// `generate --batch 100000` passed 8 GB of RSS in 38 s before anything came out; now the
/// working set is estimated first and a batch over the budget is refused at once.
#[test]
fn a_batch_over_the_memory_budget_is_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("g");
    let t = std::time::Instant::now();
    let o = flowhoi(&["generate", "--batch", "100000", "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(1));
    let e = err(&o);
    assert!(
        e.contains("--batch") && e.contains("MiB") && e.contains("fit"),
        "{e}"
    );
    assert!(t.elapsed().as_secs() < 30, "took {:?}", t.elapsed());
    assert!(!out.exists());
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_flowhoi"))
        .args(["generate", "--dry-run", "--out", s(&out)])
        .env("FLOWHOI_MEMORY_LIMIT_MB", "1")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("FLOWHOI_MEMORY_LIMIT_MB"), "{}", err(&o));
}
