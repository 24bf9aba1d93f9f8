//! Synthesises a few procedural hand-object sequences and writes, for each action, the
//! decoded sequence (`.npz`), an animated glTF (`.glb`) and a PNG contact sheet.
//!
//! ```text
//! cargo run --release --example synth_tour            # writes target/synth_tour/
//! ```
use std::path::Path;

use flowhoi::data::dataset::Dataset;
use flowhoi::data::synth::{SynthConfig, synthesize};
use flowhoi::export::sheet::SheetConfig;
use flowhoi::export::write_all;
use flowhoi::hoi_repr::Hand;
use flowhoi::hoi_repr::canonical::uncanonicalize;
use flowhoi::hoi_repr::mesh::ObjectMesh;
use flowhoi::mano::HandModels;
use flowhoi::mano::embedded::embedded_hand;
use flowhoi::scene_tokens::ply::read_ply_mesh;

fn main() -> anyhow::Result<()> {
    let out = Path::new("target/synth_tour");
    let data = out.join("dataset");
    let (left, right) = (embedded_hand(Hand::Left), embedded_hand(Hand::Right));
    let cfg = SynthConfig {
        sequences: 40,
        objects_per_kind: 1,
        scenes: 2,
        scene_points: 2048,
        ..SynthConfig::default()
    };
    let t = std::time::Instant::now();
    let report = synthesize(&data, &HandModels::embedded(), &cfg)?;
    println!(
        "{} sequences in {:.1} s; grasps meeting the contact hypotheses: {}/{}",
        report.manifest.sequences.len(),
        t.elapsed().as_secs_f64(),
        report.grasps_ok.0,
        report.grasps_ok.1
    );
    let ds = Dataset::open(&data)?;
    let mut done = std::collections::BTreeSet::new();
    for s in ds.load(None)? {
        if !done.insert(s.meta.intent.clone()) {
            continue;
        }
        let m = read_ply_mesh(ds.object_mesh_path(&s.meta.object)?)?;
        let mesh = ObjectMesh::new(m.vertices.iter().map(|&v| v.into()).collect(), m.faces)?;
        // Back to world coordinates: the anchor the canonicalisation subtracted.
        let world = uncanonicalize(&s.sequence, &s.meta.anchor.into());
        let stem = format!("{}_{}", s.meta.intent, s.meta.object);
        let o = write_all(
            out,
            &stem,
            &world,
            [left, right],
            &mesh,
            20.0,
            &SheetConfig::default(),
        )?;
        println!(
            "{:>7}: \"{}\" -> {}",
            s.meta.intent,
            s.meta.text,
            o.png.display()
        );
    }
    Ok(())
}
