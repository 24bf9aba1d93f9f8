//! Motion quality (paper supplementary Sec. G.2): sample diversity SD, overall diversity OD,
//! and action-recognition accuracy AR through any [`ActionClassifier`].

use flowhoi_hoi_repr::HoiSequence;

use crate::error::{Error, Result};

/// Mean pairwise `‖h_i − h_j‖₂ / T'` over flattened joint trajectories (`2J · 3 · T'` floats
/// each, all the same length): OD over a whole test set, or SD over the `K` samples of one
/// condition.
///
/// # Errors
/// [`Error::LengthMismatch`] for fewer than 2 trajectories or unequal lengths;
/// [`Error::OutOfDomain`] for zero frames; [`Error::NonFinite`] for NaN.
///
/// # Example
/// ```
/// use flowhoi_metrics::diversity::pairwise_diversity;
/// let a = [0.0f32, 0.0];
/// let b = [3.0f32, 4.0];
/// // One pair, distance 5, over 1 frame.
/// assert_eq!(pairwise_diversity(&[&a, &b], 1)?, 5.0);
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn pairwise_diversity(trajectories: &[&[f32]], frames: usize) -> Result<f64> {
    let n = trajectories.len();
    if n < 2 {
        return Err(Error::LengthMismatch {
            what: "trajectories".into(),
            expected: 2,
            got: n,
        });
    }
    if frames == 0 {
        return Err(Error::OutOfDomain {
            what: "frames",
            value: 0.0,
            domain: "at least 1",
        });
    }
    let len = trajectories[0].len();
    for (i, t) in trajectories.iter().enumerate() {
        if t.len() != len {
            return Err(Error::LengthMismatch {
                what: format!("trajectory {i}"),
                expected: len,
                got: t.len(),
            });
        }
        if let Some(k) = t.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: format!("trajectory {i}"),
                index: k,
            });
        }
    }
    let mut sum = 0.0f64;
    for i in 0..n {
        for j in i + 1..n {
            let d2: f64 = trajectories[i]
                .iter()
                .zip(trajectories[j])
                .map(|(a, b)| f64::from(a - b).powi(2))
                .sum();
            sum += d2.sqrt() / frames as f64;
        }
    }
    Ok(2.0 * sum / (n * (n - 1)) as f64)
}

/// SD: the mean over conditions of the [`pairwise_diversity`] of each condition's `K`
/// samples (paper: `K = 4`).
///
/// # Errors
/// As [`pairwise_diversity`], plus [`Error::LengthMismatch`] when there is no condition.
///
/// # Example
/// ```
/// use flowhoi_metrics::diversity::sample_diversity;
/// let (a, b, c, d) = ([0.0f32], [2.0f32], [1.0f32], [1.0f32]);
/// let sd = sample_diversity(&[vec![&a[..], &b[..]], vec![&c[..], &d[..]]], 1)?;
/// assert_eq!(sd, 1.0); // (2 + 0) / 2
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn sample_diversity(groups: &[Vec<&[f32]>], frames: usize) -> Result<f64> {
    if groups.is_empty() {
        return Err(Error::LengthMismatch {
            what: "conditions".into(),
            expected: 1,
            got: 0,
        });
    }
    let total = groups
        .iter()
        .map(|g| pairwise_diversity(g, frames))
        .sum::<Result<f64>>()?;
    Ok(total / groups.len() as f64)
}

/// A motion classifier for the AR metric (trained in the training issue).
pub trait ActionClassifier {
    /// The predicted action label of a sequence.
    ///
    /// # Errors
    /// Whatever the classifier reports (e.g. a layout it was not trained on).
    fn classify(&self, sequence: &HoiSequence) -> Result<usize>;
}

/// AR: the fraction of sequences whose predicted label equals their target label.
///
/// # Errors
/// [`Error::LengthMismatch`] for an empty set; classifier errors.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
/// use flowhoi_metrics::diversity::{ActionClassifier, action_recognition_accuracy};
/// /// Test-only stand-in: "label 1 if the sequence is longer than 10 frames".
/// struct ByLength;
/// impl ActionClassifier for ByLength {
///     fn classify(&self, s: &HoiSequence) -> flowhoi_metrics::Result<usize> {
///         Ok(usize::from(s.frames() > 10))
///     }
/// }
/// let short = HoiSequence::zeros(&FrameLayout::GRAB_117, 5).unwrap();
/// let long = HoiSequence::zeros(&FrameLayout::GRAB_117, 20).unwrap();
/// let ar = action_recognition_accuracy(&ByLength, &[(&short, 0), (&long, 0)])?;
/// assert_eq!(ar, 0.5);
/// # Ok::<(), flowhoi_metrics::Error>(())
/// ```
pub fn action_recognition_accuracy(
    classifier: &dyn ActionClassifier,
    labelled: &[(&HoiSequence, usize)],
) -> Result<f64> {
    if labelled.is_empty() {
        return Err(Error::LengthMismatch {
            what: "labelled sequences".into(),
            expected: 1,
            got: 0,
        });
    }
    let mut correct = 0usize;
    for (seq, label) in labelled {
        if classifier.classify(seq)? == *label {
            correct += 1;
        }
    }
    Ok(correct as f64 / labelled.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diversity_matches_the_paper_formula() {
        // Three 2-frame trajectories; pairwise distances 1, 2, 1 → mean 4/3, over 2 frames.
        let (a, b, c) = ([0.0f32, 0.0], [1.0f32, 0.0], [2.0f32, 0.0]);
        let od = pairwise_diversity(&[&a, &b, &c], 2).unwrap();
        assert!((od - 4.0 / 3.0 / 2.0).abs() < 1e-12);
        assert!(pairwise_diversity(&[&a], 2).is_err());
        assert!(pairwise_diversity(&[&a, &[0.0f32][..]], 2).is_err());
        assert!(pairwise_diversity(&[&a, &b], 0).is_err());
        assert!(sample_diversity(&[], 1).is_err());
    }
}
