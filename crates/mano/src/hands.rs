//! The hand models a piece of data was made with: left and right, where they came from, and a
//! content digest, so that data, models and decoders can check they use the same hands.
//!
//! A 117-D frame stores PCA coefficients in one model's basis. Decoded with another model's
//! `hands_components`, the same numbers are another hand: every vertex, every metric and
//! every exported mesh changes, silently. [`HandModels`] carries both models with their
//! [`HandModelsRecord`]; datasets and model cards store the record, and
//! [`HandModelsRecord::check`] refuses a mismatch with an error naming both.
//!
//! ```
//! use flowhoi_mano::hands::HandModels;
//! let embedded = HandModels::embedded();
//! assert!(embedded.is_embedded());
//! // What a dataset made with these hands records, and checks against later.
//! let record = embedded.record().clone();
//! record.check(HandModels::embedded().record(), "dataset")?;
//! # Ok::<(), flowhoi_mano::Error>(())
//! ```

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use flowhoi_hoi_repr::Hand;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::embedded::embedded_hand;
use crate::error::{Error, Result};
use crate::load::LoadOptions;
use crate::model::HandModel;

/// The environment variable the command line reads when `--mano` is not given: a directory
/// laid out as [`HandModels::from_dir`] reads it.
pub const MANO_DIR_ENV: &str = "FLOWHOI_MANO_DIR";

/// Which family a pair of hand models belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HandModelsKind {
    /// flowhoi's embedded, license-free hand ([`crate::embedded`]): not MANO.
    Embedded,
    /// MANO-format model files (the official `MANO_*.pkl`, or files in their format).
    Mano,
}

/// What a dataset or a model card records of the hand models its data was made with.
///
/// # Example
/// ```
/// use flowhoi_mano::hands::{HandModels, HandModelsRecord};
/// let r = HandModels::embedded().record().clone();
/// let json = serde_json::to_string(&r).unwrap();
/// assert_eq!(serde_json::from_str::<HandModelsRecord>(&json).unwrap(), r);
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct HandModelsRecord {
    /// Embedded or MANO.
    pub kind: HandModelsKind,
    /// Where the models were read from, for people: `embedded`, or the two files.
    pub source: String,
    /// `sha256:<hex>` of both models' arrays as loaded ([`content_digest`]); `None` where the
    /// maker recorded none (the released FlowHOI checkpoints: any MANO-format pair is taken).
    pub digest: Option<String>,
    /// Whether the left model's `shapedirs[:, 0, :]` was negated on loading
    /// ([`LoadOptions::fix_left_shapedirs`]); also inside the digest.
    #[serde(default)]
    pub fix_left_shapedirs: bool,
}

impl HandModelsRecord {
    /// What the released FlowHOI checkpoints were trained with: the official MANO release,
    /// with no digest recorded (any MANO-format pair passes [`HandModelsRecord::check`]).
    pub fn official_unrecorded() -> Self {
        HandModelsRecord {
            kind: HandModelsKind::Mano,
            source: "the official MANO release (MANO_RIGHT.pkl, MANO_LEFT.pkl)".into(),
            digest: None,
            fix_left_shapedirs: false,
        }
    }

    /// One line for messages: kind, source, the digest's first 12 hex digits, the left fix.
    ///
    /// # Example
    /// ```
    /// let r = flowhoi_mano::hands::HandModelsRecord::official_unrecorded();
    /// assert!(r.describe().starts_with("MANO hand models from the official MANO release"));
    /// ```
    pub fn describe(&self) -> String {
        let digest = match &self.digest {
            Some(d) => d.get(..19).unwrap_or(d).to_string(),
            None => "no digest recorded".into(),
        };
        let fix = if self.fix_left_shapedirs {
            ", left shapedirs fixed"
        } else {
            ""
        };
        match self.kind {
            HandModelsKind::Embedded => format!("the embedded hand (not MANO; {digest}{fix})"),
            HandModelsKind::Mano => {
                format!("MANO hand models from {} ({digest}{fix})", self.source)
            }
        }
    }

    /// Whether `given` may decode data made with `self`: the same digest, or, where `self`
    /// records none, the same kind.
    pub fn accepts(&self, given: &HandModelsRecord) -> bool {
        match &self.digest {
            Some(d) => given.digest.as_ref() == Some(d),
            None => given.kind == self.kind,
        }
    }

    /// [`HandModelsRecord::accepts`] as an error: `what` names the data (`dataset target/x`,
    /// `model card …`) in the message.
    ///
    /// # Errors
    /// [`Error::HandModelsMismatch`] naming both records.
    pub fn check(&self, given: &HandModelsRecord, what: &str) -> Result<()> {
        if self.accepts(given) {
            Ok(())
        } else {
            Err(Error::HandModelsMismatch {
                what: what.to_string(),
                recorded: self.describe(),
                given: given.describe(),
            })
        }
    }
}

/// A left and a right hand model with their [`HandModelsRecord`].
///
/// # Example
/// ```
/// use flowhoi_mano::hands::HandModels;
/// use flowhoi_hoi_repr::Hand;
/// let hands = HandModels::embedded();
/// let [left, right] = hands.pair();
/// assert_eq!((left.side(), right.side()), (Hand::Left, Hand::Right));
/// assert_eq!(hands.get(Hand::Right), right);
/// ```
#[derive(Debug, Clone)]
pub struct HandModels {
    left: Cow<'static, HandModel>,
    right: Cow<'static, HandModel>,
    record: HandModelsRecord,
}

impl PartialEq for HandModels {
    /// Equal records: the same kind, source, digest and left fix.
    fn eq(&self, other: &Self) -> bool {
        self.record == other.record
    }
}

/// `sha256:<hex>` over both models' arrays as loaded (float32 values, faces, parents; right
/// first): the same models give the same digest whether read from `.pkl` or from an `.npz`
/// conversion, and the left `shapedirs` fix changes it.
pub fn content_digest(left: &HandModel, right: &HandModel) -> String {
    let mut h = Sha256::new();
    for model in [right, left] {
        let p = model.to_parts();
        h.update([u8::from(p.side == Hand::Right)]);
        for a in [
            &p.v_template,
            &p.shapedirs,
            &p.posedirs,
            &p.j_regressor,
            &p.weights,
            &p.hands_components,
            &p.hands_mean,
        ] {
            h.update((a.len() as u64).to_le_bytes());
            for x in a.iter() {
                h.update(x.to_le_bytes());
            }
        }
        for parent in &p.parents {
            h.update(parent.to_le_bytes());
        }
        h.update((p.faces.len() as u64).to_le_bytes());
        for f in &p.faces {
            for i in f {
                h.update(i.to_le_bytes());
            }
        }
    }
    let hex: String = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
    format!("sha256:{hex}")
}

/// The files [`HandModels::from_dir`] looks for, in order, for one side.
fn candidates(dir: &Path, side: Hand) -> [PathBuf; 4] {
    let stem = match side {
        Hand::Left => "MANO_LEFT",
        Hand::Right => "MANO_RIGHT",
    };
    [
        dir.join(format!("{stem}.pkl")),
        dir.join("mano").join(format!("{stem}.pkl")),
        dir.join(format!("{stem}.npz")),
        dir.join("mano").join(format!("{stem}.npz")),
    ]
}

impl HandModels {
    /// The embedded hand ([`embedded_hand`]), both sides; cheap (no copy).
    pub fn embedded() -> HandModels {
        static RECORD: OnceLock<HandModelsRecord> = OnceLock::new();
        let (left, right) = (embedded_hand(Hand::Left), embedded_hand(Hand::Right));
        let record = RECORD
            .get_or_init(|| HandModelsRecord {
                kind: HandModelsKind::Embedded,
                source: "embedded".into(),
                digest: Some(content_digest(left, right)),
                fix_left_shapedirs: false,
            })
            .clone();
        HandModels {
            left: Cow::Borrowed(left),
            right: Cow::Borrowed(right),
            record,
        }
    }

    /// Reads a MANO download: `dir/MANO_RIGHT.pkl` and `dir/MANO_LEFT.pkl` (the official
    /// files), else smplx's layout `dir/mano/MANO_*.pkl`, else `.npz` conversions with the same
    /// stems ([`HandModel::from_npz`]). `options` applies to the left model.
    ///
    /// # Errors
    /// [`Error::HandModelsNotFound`] listing the paths tried; any loader error, naming the file.
    ///
    /// # Example
    /// ```no_run
    /// use flowhoi_mano::{hands::HandModels, load::LoadOptions};
    /// let hands = HandModels::from_dir("models/mano".as_ref(), &LoadOptions::default())?;
    /// println!("{}", hands.record().describe());
    /// # Ok::<(), flowhoi_mano::Error>(())
    /// ```
    pub fn from_dir(dir: &Path, options: &LoadOptions) -> Result<HandModels> {
        let load =
            |side: Hand| -> Result<(HandModel, PathBuf)> {
                let tried = candidates(dir, side);
                let path = tried.iter().find(|p| p.is_file()).ok_or_else(|| {
                    Error::HandModelsNotFound {
                        dir: dir.to_path_buf(),
                        tried: tried.to_vec(),
                    }
                })?;
                let model = if path.extension().is_some_and(|e| e == "npz") {
                    HandModel::from_npz(path, side, options)?
                } else {
                    HandModel::from_pkl(path, side, options)?
                };
                Ok((model, path.clone()))
            };
        let (left, left_path) = load(Hand::Left)?;
        let (right, right_path) = load(Hand::Right)?;
        let source = format!("{}, {}", right_path.display(), left_path.display());
        HandModels::from_models(left, right, &source, options)
    }

    /// A pair loaded some other way; `source` says where from (for messages) and `options` is
    /// what the left model was loaded with (recorded).
    ///
    /// # Errors
    /// [`Error::InvalidValue`] if `left` is not a left model or `right` not a right one.
    pub fn from_models(
        left: HandModel,
        right: HandModel,
        source: &str,
        options: &LoadOptions,
    ) -> Result<HandModels> {
        if left.side() != Hand::Left || right.side() != Hand::Right {
            return Err(Error::InvalidValue {
                what: "hand models".into(),
                reason: format!(
                    "expected a left and a right model, got {:?} and {:?}",
                    left.side(),
                    right.side()
                ),
            });
        }
        let record = HandModelsRecord {
            kind: HandModelsKind::Mano,
            source: source.to_string(),
            digest: Some(content_digest(&left, &right)),
            fix_left_shapedirs: options.fix_left_shapedirs,
        };
        Ok(HandModels {
            left: Cow::Owned(left),
            right: Cow::Owned(right),
            record,
        })
    }

    /// The left model.
    pub fn left(&self) -> &HandModel {
        &self.left
    }

    /// The right model.
    pub fn right(&self) -> &HandModel {
        &self.right
    }

    /// The model of `side`.
    pub fn get(&self, side: Hand) -> &HandModel {
        match side {
            Hand::Left => &self.left,
            Hand::Right => &self.right,
        }
    }

    /// `[left, right]`, the order the decoders take.
    pub fn pair(&self) -> [&HandModel; 2] {
        [&self.left, &self.right]
    }

    /// What data made with these models records.
    pub fn record(&self) -> &HandModelsRecord {
        &self.record
    }

    /// Whether these are the embedded hand's models.
    pub fn is_embedded(&self) -> bool {
        self.record.kind == HandModelsKind::Embedded
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_accept_their_own_digest_and_refuse_others() {
        let e = HandModels::embedded();
        let digest = e.record().digest.clone().unwrap();
        assert!(digest.starts_with("sha256:") && digest.len() == 7 + 64);
        let mut parts = e.right().to_parts();
        parts.v_template[0] += 1e-3;
        let moved = HandModels::from_models(
            e.left().clone(),
            HandModel::new(parts).unwrap(),
            "test",
            &LoadOptions::default(),
        )
        .unwrap();
        assert_ne!(moved.record().digest, e.record().digest);
        assert!(e.record().check(e.record(), "x").is_ok());
        let err = e.record().check(moved.record(), "dataset d").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("dataset d") && msg.contains("embedded") && msg.contains("test"));
        // A record without a digest takes any pair of its kind.
        let official = HandModelsRecord::official_unrecorded();
        assert!(official.accepts(moved.record()));
        assert!(!official.accepts(e.record()));
        // Sides are checked.
        assert!(
            HandModels::from_models(
                e.right().clone(),
                e.left().clone(),
                "swapped",
                &LoadOptions::default()
            )
            .is_err()
        );
    }

    #[test]
    fn a_directory_without_models_lists_what_was_tried() {
        let dir = std::env::temp_dir().join("flowhoi-mano-none-here");
        match HandModels::from_dir(&dir, &LoadOptions::default()) {
            Err(Error::HandModelsNotFound { tried, .. }) => assert_eq!(tried.len(), 4),
            other => panic!("{other:?}"),
        }
    }
}
