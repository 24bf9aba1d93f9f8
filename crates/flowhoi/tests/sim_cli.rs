//! `flowhoi sim` and `flowhoi eval --sim` end to end on the preprocessed GRAB fixtures.
#![allow(clippy::unwrap_used)]

mod common;
use common::{flowhoi, grab_dataset, mano, s, stderr};

#[test]
fn sim_writes_its_three_files_refuses_to_overwrite_them_and_eval_gets_sr_and_ht() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("ds");
    assert_eq!(grab_dataset(&data).status.code(), Some(2));
    let out = dir.path().join("sim");
    let mano = mano();
    let run = |extra: &[&str]| {
        let mut a = vec![
            "sim",
            "--dataset",
            s(&data),
            "--index",
            "0",
            "--mano",
            s(&mano),
            "--out",
            s(&out),
            "--sim-trials",
            "2",
        ];
        a.extend_from_slice(extra);
        flowhoi(&a)
    };
    let o = run(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let listed: Vec<String> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(String::from)
        .collect();
    assert_eq!(listed.len(), 3, "{listed:?}");
    for f in &listed {
        assert!(std::path::Path::new(f).is_file(), "{f}");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&listed[0]).unwrap()).unwrap();
    assert_eq!(json["trials"].as_array().unwrap().len(), 2);
    let sr = json["success_rate"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&sr));
    let glb = std::fs::read(&listed[1]).unwrap();
    assert_eq!(&glb[..4], b"glTF");
    // Again without --force: refused, the files untouched.
    let before = std::fs::read(&listed[0]).unwrap();
    let o = run(&[]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--force"), "{}", stderr(&o));
    assert_eq!(std::fs::read(&listed[0]).unwrap(), before);
    // Same seed, same bits.
    let o = run(&["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read(&listed[0]).unwrap(), before);
    // The lift-held rule judges the same trials (same seed) more strictly.
    let o = run(&["--force", "--sim-rule", "lift-held"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let held: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&listed[0]).unwrap()).unwrap();
    assert!(held["success_rate"].as_f64().unwrap() <= sr, "{held}");
    // Bad values name their flag.
    let o = run(&["--force", "--sim-trials", "0"]);
    assert!(stderr(&o).contains("--sim-trials"), "{}", stderr(&o));
    let o = run(&["--force", "--sim-rule", "float"]);
    assert!(stderr(&o).contains("--sim-rule"), "{}", stderr(&o));
    let o = run(&["--force", "--sim-grasp", "squeeze"]);
    assert!(stderr(&o).contains("--sim-grasp"), "{}", stderr(&o));
    // The grasp refinement's settings from the --sim-config TOML, checked before any work.
    let toml = dir.path().join("sim.toml");
    for (text, expect) in [
        ("[grasp]\nsqueeze = 0.5\n", "grasp.squeeze"),
        ("[grasp]\nsqeeze = 0.001\n", "[grasp]"),
        ("[robot]\nstiffness = -1.0\n", "robot.stiffness"),
    ] {
        std::fs::write(&toml, text).unwrap();
        let o = run(&["--force", "--sim-config", s(&toml)]);
        assert!(!o.status.success());
        assert!(stderr(&o).contains(expect), "{text}: {}", stderr(&o));
    }
    std::fs::write(&toml, "[grasp]\nsqueeze = 0.003\n").unwrap();
    let o = run(&["--force", "--sim-config", s(&toml)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("grasp refinement"), "{}", stderr(&o));

    let report = dir.path().join("gt.csv");
    let o = flowhoi(&[
        "eval",
        "--dataset",
        s(&data),
        "--mano",
        s(&mano),
        "--out",
        s(&report),
        "--sim",
        "--sim-trials",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(&report).unwrap();
    assert!(csv.lines().next().unwrap().ends_with(",sr,ht_s"), "{csv}");
    for line in csv.lines().skip(1) {
        let sr: f64 = line.split(',').nth(14).unwrap().parse().unwrap();
        assert!((0.0..=1.0).contains(&sr), "{line}");
    }
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(json["aggregate"]["sr"].as_f64().is_some());
}
