//! The main job on the embedded defaults: the demo instruction, object and initial state, the
//! embedded demo models, the paper's sampler (50 Euler steps, CFG 2.5, inpainted grasp prefix,
//! clamped transition). Writes `target/generate/sequence_0.npz`, `.glb` and `_sheet.png`.
//!
//! ```sh
//! cargo run --release --example generate
//! ```
//! The same with options: `cargo run --release -p flowhoi --bin flowhoi -- generate --help`.

use flowhoi::generate::{JobOptions, run_job};

fn main() -> anyhow::Result<()> {
    // target/generate is this example's own output folder: each run replaces what the last
    // run wrote there (the CLI refuses to without --force).
    let o = run_job(&JobOptions {
        force: true,
        ..JobOptions::default()
    })?;
    eprintln!("{:?}: sampled in {:.2} s", o.text, o.sampling_seconds);
    for f in &o.files {
        println!(
            "{}\n{}\n{}",
            f.npz.display(),
            f.glb.display(),
            f.png.display()
        );
    }
    Ok(())
}
