//! Which hand models a command decodes with: `--mano DIR`, else the `FLOWHOI_MANO_DIR`
//! environment variable, else the embedded hand.
//!
//! The 117-D frames store PCA coefficients in the basis of the hand models the data was made
//! with. Datasets ([`flowhoi_data::dataset::Manifest::hands`]) and model cards
//! ([`flowhoi_flow::card::ModelCard::hands`]) record those models, and every command checks
//! the models it was given against the record, so that data made with MANO is never decoded
//! with the embedded hand (or the reverse) without a word. `--allow-hand-mismatch` turns the
//! check off for users who know two sets agree.

use std::path::{Path, PathBuf};

use flowhoi_mano::hands::{HandModels, MANO_DIR_ENV};
use flowhoi_mano::load::LoadOptions;

/// The directory the hand models come from: `mano`, else `$FLOWHOI_MANO_DIR` (when set and
/// not empty), else `None` (the embedded hand).
pub fn mano_dir(mano: Option<&Path>) -> Option<PathBuf> {
    mano.map(Path::to_path_buf).or_else(|| {
        std::env::var_os(MANO_DIR_ENV)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    })
}

/// Loads the hand models of [`mano_dir`]: a MANO directory ([`HandModels::from_dir`], with
/// `options` for the left model) or the embedded hand.
///
/// # Errors
/// What [`HandModels::from_dir`] returns: no model files in the directory, or a file that
/// does not load.
///
/// # Example
/// ```
/// let hands = flowhoi::hands::resolve(None, &Default::default())?;
/// # if std::env::var_os("FLOWHOI_MANO_DIR").is_none() {
/// assert!(hands.is_embedded());
/// # }
/// # Ok::<(), flowhoi::mano::Error>(())
/// ```
pub fn resolve(mano: Option<&Path>, options: &LoadOptions) -> flowhoi_mano::Result<HandModels> {
    match mano_dir(mano) {
        Some(dir) => HandModels::from_dir(&dir, options),
        None => {
            if options.fix_left_shapedirs {
                return Err(flowhoi_mano::Error::InvalidValue {
                    what: "`fix_left_shapedirs`".into(),
                    reason: "applies to MANO files; give `mano` (a MANO directory; the embedded hand has \
                             no such quirk)"
                        .into(),
                });
            }
            Ok(HandModels::embedded())
        }
    }
}
