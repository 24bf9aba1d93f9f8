//! Converts a GRAB download into a flowhoi dataset directory (117-D windows, splits, Mean/Std,
//! BPS, meshes), continuing past bad files and listing them at the end.
//!
//! ```text
//! cargo run --release -p flowhoi-data --example preprocess_grab -- \
//!     <grab_root> <mano_dir> <out_dir> [--mirror] [--no-canonicalize]
//! ```
//! `grab_root` holds `grab/s1..s10/*.npz` and `tools/` (object and subject meshes);
//! `mano_dir` holds `MANO_LEFT.pkl` and `MANO_RIGHT.pkl`.
use std::path::PathBuf;

use anyhow::Context;
use flowhoi_data::dataset::{DatasetWriter, SequenceMeta, SplitRule, StdMode, UNSEEN_SUBJECTS};
use flowhoi_data::mirror::{mirror_mesh, mirror_sequence};
use flowhoi_data::preprocess::{BaseHands, PreprocessConfig, preprocess_dir};
use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_mano::HandModel;
use flowhoi_mano::load::LoadOptions;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let pos: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    let [root, mano, out] = pos[..] else {
        anyhow::bail!(
            "usage: preprocess_grab <grab_root> <mano_dir> <out_dir> [--mirror] [--no-canonicalize]"
        );
    };
    let (root, mano, out) = (PathBuf::from(root), PathBuf::from(mano), PathBuf::from(out));
    let mirror = args.iter().any(|a| a == "--mirror");
    let config = PreprocessConfig {
        canonicalize: !args.iter().any(|a| a == "--no-canonicalize"),
        ..PreprocessConfig::default()
    };
    let o = LoadOptions::default();
    let hands = BaseHands {
        left: HandModel::from_pkl(mano.join("MANO_LEFT.pkl"), Hand::Left, &o)?,
        right: HandModel::from_pkl(mano.join("MANO_RIGHT.pkl"), Hand::Right, &o)?,
    };
    let report = preprocess_dir(&root, &hands, &config)?;
    let mut w = DatasetWriter::create(
        &out,
        "grab",
        256,
        config.frames,
        config.grasp_frames,
        config.target_fps,
    )?;
    for p in &report.processed {
        if !w.has_object(&p.object) {
            let seq = flowhoi_data::grab::GrabSequence::read(&p.path)?;
            let m = seq.object_mesh(&root)?;
            let mesh = ObjectMesh::new(m.vertices.iter().map(|&v| v.into()).collect(), m.faces)
                .with_context(|| format!("object mesh of {}", p.path.display()))?;
            w.add_object(&p.object, &mesh)?;
            if mirror {
                w.add_object(&format!("{}_mirrored", p.object), &mirror_mesh(&mesh, 0)?)?;
            }
        }
        let mut meta = SequenceMeta::new(&p.id, &p.object, &p.intent, &p.subject);
        meta.source = p.path.display().to_string();
        meta.length = p.window.length;
        meta.start = p.window.start as i64;
        meta.transition = p.transition;
        meta.anchor = p.anchor;
        meta.signed = p.signed;
        if mirror {
            let mut m = meta.clone();
            m.id = format!("{}_mirrored", p.id);
            m.object = format!("{}_mirrored", p.object);
            m.mirrored = true;
            m.anchor[0] = -m.anchor[0];
            let seq = mirror_sequence(&p.window.sequence, &hands.left, &hands.right, 0)?;
            w.push(meta, p.window.sequence.clone())?;
            w.push(m, seq)?;
        } else {
            w.push(meta, p.window.sequence.clone())?;
        }
    }
    for (path, e) in &report.failures {
        w.add_failure(path, e);
    }
    let subjects = UNSEEN_SUBJECTS.iter().map(|s| s.to_string()).collect();
    let manifest = w.finish(
        &[
            ("objects_unseen", SplitRule::ObjectsUnseen),
            ("grab_official", SplitRule::GrabOfficial),
            ("subjects_unseen", SplitRule::SubjectsUnseen(subjects)),
        ],
        Some("objects_unseen"),
        StdMode::Grouped,
    )?;
    println!(
        "{} sequences written to {}",
        manifest.sequences.len(),
        out.display()
    );
    if !report.failures.is_empty() {
        eprintln!("{} files failed:", report.failures.len());
        for (p, e) in &report.failures {
            eprintln!("  {}: {e}", p.display());
        }
        std::process::exit(2);
    }
    Ok(())
}
