//! All three outputs of a sequence at once.

use std::path::{Path, PathBuf};

use flowhoi_hoi_repr::HoiSequence;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_mano::HandModel;

use crate::decode::decode;
use crate::error::{Error, Result};
use crate::glb::write_glb;
use crate::npz::write_sequence_npz;
use crate::sheet::{SheetConfig, render_sheet, write_png};

/// The files [`write_all`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    /// `<stem>.npz`.
    pub npz: PathBuf,
    /// `<stem>.glb`.
    pub glb: PathBuf,
    /// `<stem>_sheet.png`.
    pub png: PathBuf,
}

/// Writes `<dir>/<stem>.npz`, `<stem>.glb` and `<stem>_sheet.png` for a sequence, with the
/// `[left, right]` hand models. Each file
/// is written to a temporary and renamed, so a failure leaves no half-written output.
///
/// # Errors
/// [`Error::Input`] for a frame rate that is not finite and positive, a non-finite frame, or
/// a sequence whose decoded hands are not finite (e.g. PCA coefficients of 3e38), all before
/// any file is written; [`Error::Io`] or [`Error::Write`] on write.
pub fn write_all(
    dir: &Path,
    stem: &str,
    seq: &HoiSequence,
    [left, right]: [&HandModel; 2],
    object: &ObjectMesh,
    fps: f32,
    sheet: &SheetConfig,
) -> Result<Outputs> {
    if stem.is_empty() || stem.contains(['/', '\\']) {
        return Err(Error::Input(format!(
            "output name {stem:?} is not a plain file name"
        )));
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(Error::Input(format!(
            "frame rate {fps}: use a finite rate above 0 fps"
        )));
    }
    if let Some(i) = seq.as_slice().iter().position(|v| !v.is_finite()) {
        return Err(Error::Input(format!(
            "non-finite value at frame {} dim {}",
            i / seq.dim(),
            i % seq.dim()
        )));
    }
    let decoded = decode(seq, left, right)?;
    for h in &decoded.hands {
        let bad = h
            .vertices
            .iter()
            .enumerate()
            .find(|(_, v)| v.iter().any(|p| !p.coords.iter().all(|c| c.is_finite())));
        if let Some((t, _)) = bad {
            return Err(Error::Input(format!(
                "the {} hand decodes to non-finite vertices at frame {t} (its pose or position \
                 is out of range)",
                h.hand.name()
            )));
        }
    }
    // Render first: everything that can fail on the input fails before any file is written.
    let img = render_sheet(&decoded, [left.faces(), right.faces()], object, sheet)?;
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let out = Outputs {
        npz: dir.join(format!("{stem}.npz")),
        glb: dir.join(format!("{stem}.glb")),
        png: dir.join(format!("{stem}_sheet.png")),
    };
    write_sequence_npz(&out.npz, seq, &decoded)?;
    write_glb(&out.glb, &decoded, [left, right], object, fps)?;
    write_png(&out.png, &img)?;
    Ok(out)
}
