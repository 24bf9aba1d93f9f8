//! Sharded jobs (`--shard I/N`) and their merges give the unsharded job's outputs: `generate`
//! file for file, `eval` report for report, `preprocess-grab` dataset for dataset.
#![allow(clippy::unwrap_used, clippy::panic, missing_docs)]

use std::collections::BTreeMap;
use std::path::Path;

mod common;

use common::{files, flowhoi, grab_dataset, grab_fixtures, mano, s, stderr};

fn assert_same_files(a: &BTreeMap<String, Vec<u8>>, b: &BTreeMap<String, Vec<u8>>) {
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in a {
        assert!(v == &b[k], "{k} differs");
    }
}

/// Two shards of `generate --dataset` write the unsharded job's files, byte for byte (each
/// sequence's seed is its position in the whole selection); three shards of `eval` (with AR)
/// merge to the unsharded report, byte for byte.
#[test]
fn generate_and_eval_shards_equal_the_unsharded_run() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("ds");
    assert_eq!(grab_dataset(&data).status.code(), Some(2));
    let mano = mano();
    let generate = |out: &Path, shard: Option<&str>| {
        let mut args = vec![
            "generate",
            "--dataset",
            s(&data),
            "--mano",
            s(&mano),
            // The demo models were trained on the embedded hand; this test is about the shards.
            "--allow-hand-mismatch",
            "--steps",
            "3",
            "--seed",
            "11",
            "--out",
            s(out),
        ];
        if let Some(sh) = shard {
            args.extend(["--shard", sh]);
        }
        let o = flowhoi(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        files(out)
    };
    let whole = dir.path().join("gen");
    let all = generate(&whole, None);
    // Three sequences: .npy, .npz, .glb and sheet each.
    assert_eq!(all.len(), 12, "{:?}", all.keys().collect::<Vec<_>>());
    let mut sharded = generate(&dir.path().join("gen_0"), Some("0/2"));
    let second = generate(&dir.path().join("gen_1"), Some("1/2"));
    assert_eq!((sharded.len(), second.len()), (4, 8));
    sharded.extend(second);
    assert_same_files(&all, &sharded);

    let classifier = dir.path().join("classifier.json");
    let o = flowhoi(&[
        "classifier",
        "--dataset",
        s(&data),
        "--mano",
        s(&mano),
        "--out",
        s(&classifier),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let eval = |out: &Path, shard: Option<&str>| {
        let mut args = vec![
            "eval",
            "--dataset",
            s(&data),
            "--generated",
            s(&whole),
            "--classifier",
            s(&classifier),
            "--mano",
            s(&mano),
            "--out",
            s(out),
        ];
        if let Some(sh) = shard {
            args.extend(["--shard", sh]);
        }
        let o = flowhoi(&args);
        assert!(o.status.success(), "{}", stderr(&o));
    };
    let report = dir.path().join("report.json");
    eval(&report, None);
    let mut parts = Vec::new();
    for i in 0..3 {
        let p = dir.path().join(format!("shard_{i}.json"));
        eval(&p, Some(&format!("{i}/3")));
        parts.push(p);
    }
    let merged = dir.path().join("merged.json");
    let mut args = vec!["eval", "--merge"];
    args.extend(parts.iter().map(|p| s(p)));
    args.extend(["--out", s(&merged)]);
    let o = flowhoi(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (
        std::fs::read_to_string(&report).unwrap(),
        std::fs::read_to_string(&merged).unwrap(),
    );
    assert_eq!(a, b);
    let json: serde_json::Value = serde_json::from_str(&a).unwrap();
    assert!(json["aggregate"]["ar"].as_f64().is_some(), "{a}");
    assert_eq!(json["rows"].as_array().unwrap().len(), 3);
    assert!(dir.path().join("merged.png").exists());

    // Refused: a shard that does not exist, a merge of a report with itself, a CSV part, a
    // merge that would write over one of its inputs.
    let o = flowhoi(&[
        "eval",
        "--dataset",
        s(&data),
        "--mano",
        s(&mano),
        "--shard",
        "3/3",
        "--out",
        s(&dir.path().join("x.json")),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("0/3 .. 2/3"), "{}", stderr(&o));
    let twice = dir.path().join("twice.json");
    let o = flowhoi(&[
        "eval",
        "--merge",
        s(&parts[0]),
        s(&parts[0]),
        "--out",
        s(&twice),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("more than one report"),
        "{}",
        stderr(&o)
    );
    assert!(!twice.exists());
    let before = std::fs::read(&parts[0]).unwrap();
    let o = flowhoi(&["eval", "--merge", s(&parts[0]), "--out", s(&parts[0])]);
    assert!(!o.status.success());
    assert_eq!(std::fs::read(&parts[0]).unwrap(), before);
    let o = flowhoi(&[
        "eval",
        "--dataset",
        s(&data),
        "--mano",
        s(&mano),
        "--shard",
        "0/2",
        "--out",
        s(&dir.path().join("shard.csv")),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains(".json"), "{}", stderr(&o));
    // A selection a shard leaves empty is an error naming it.
    let o = flowhoi(&[
        "generate",
        "--dataset",
        s(&data),
        "--mano",
        s(&mano),
        "--allow-hand-mismatch",
        "--limit",
        "1",
        "--shard",
        "0/2",
        "--out",
        s(&dir.path().join("empty")),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("shard 0/2"), "{}", stderr(&o));
}

/// `preprocess-grab --shard` then `--merge`, through the CLI: the unsharded dataset.
#[test]
fn preprocess_shards_merge_to_the_unsharded_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    assert_eq!(grab_dataset(&whole).status.code(), Some(2));
    let mut parts = Vec::new();
    for i in 0..2 {
        let p = dir.path().join(format!("part_{i}"));
        let o = flowhoi(&[
            "preprocess-grab",
            "--grab",
            s(&grab_fixtures()),
            "--mano",
            s(&mano()),
            "--shard",
            &format!("{i}/2"),
            "--out",
            s(&p),
        ]);
        // s1's files are good, s2's bad: shard 1 converts none and lists its failures.
        assert_eq!(o.status.code(), Some(2 * i), "{}", stderr(&o));
        assert!(String::from_utf8_lossy(&o.stdout).contains(&format!("shard {i}/2")));
        parts.push(p);
    }
    let merged = dir.path().join("merged");
    let o = flowhoi(&[
        "preprocess-grab",
        "--merge",
        s(&parts[1]),
        s(&parts[0]),
        "--out",
        s(&merged),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_same_files(&files(&whole), &files(&merged));
    let o = flowhoi(&[
        "preprocess-grab",
        "--merge",
        s(&parts[0]),
        "--out",
        s(&parts[0]),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("is one of the --merge inputs"),
        "{}",
        stderr(&o)
    );
}
