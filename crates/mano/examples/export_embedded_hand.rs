//! Writes the embedded hand (not MANO; MANO-compatible format) as MANO-key `.npz` files and as
//! posed, watertight OBJ meshes for viewing.
//!
//! ```text
//! cargo run -p flowhoi-mano --example export_embedded_hand -- [OUT_DIR]
//! ```

use std::io::Write;
use std::path::PathBuf;

use flowhoi_hoi_repr::Hand;
use flowhoi_mano::embedded::embedded_hand;
use flowhoi_mano::{HandParams, HandPose};

fn main() -> anyhow::Result<()> {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "target/embedded_hand".into()),
    );
    std::fs::create_dir_all(&out)?;
    for side in Hand::BOTH {
        let hand = embedded_hand(side);
        hand.write_npz(out.join(format!("embedded_{}.npz", side.name())))?;
        for (name, pca) in [("flat", 0.0f32), ("grasp", 1.0)] {
            // Zero PCA with the mean added is the mean grasp; "flat" is the rest pose.
            let params = HandParams::new(HandPose::Pca(vec![0.0; 24])).flat_hand_mean(pca == 0.0);
            let o = hand.forward(&params)?;
            let (v, f) = o.closed_mesh(hand);
            let path = out.join(format!("embedded_{}_{name}.obj", side.name()));
            let mut w = std::io::BufWriter::new(std::fs::File::create(&path)?);
            writeln!(
                w,
                "# flowhoi embedded hand: not MANO; MANO-compatible format"
            )?;
            for p in &v {
                writeln!(w, "v {} {} {}", p.x, p.y, p.z)?;
            }
            for t in &f {
                writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
            }
            println!("{}", path.display());
        }
    }
    Ok(())
}
