//! The action classifier behind the AR metric: multinomial logistic regression on motion
//! features of the manipulation part, trained on the same data as the generators
//! (`flowhoi_train::classifier::train_classifier` fits it on a dataset; `flowhoi classifier`
//! is the command).
//!
//! Features (all relative to the transition frame `t_g`, so the absolute placement does not
//! matter): over six equal segments of the frames after `t_g`, the mean object translation
//! change (3), the mean change of the object's 6D rotation (6), the mean wrist displacement of
//! each hand (6) and the mean object speed (1); then the object's largest height gain, total
//! path length and largest rotation change. Features are standardised with the training set's
//! mean and deviation; the weights are fitted by full-batch gradient descent on the softmax
//! cross-entropy with an L2 penalty (deterministic: no sampling).
//!
//! Optionally ([`ClassifierConfig::smoothing_sigma`]) the wrist and object channels after
//! `t_g` are first smoothed with a Gaussian kernel over time (σ in frames; scipy's
//! `gaussian_filter1d`, truncated at 4σ, reflected at the ends), as the paper smooths wrist
//! trajectories before reading speeds off them (supp. Sec. C). Path length and the largest height gain or rotation change read
//! frame-to-frame noise as motion; smoothed, they read the movement. The transition frame
//! itself is never smoothed (it is the reference every feature is relative to).
//!
//! # Robustness
//!
//! Fitted on the clean synthetic sequences alone, the classifier is a brittle judge. No
//! synthetic action turns the object in its first ~25 frames after the transition, so the
//! first segment's rotation features spread only by float rounding in the training data
//! (deviations of 1e-9 to 1e-8); after standardisation a turn of a fraction of a degree there
//! is a z-score in the millions, and the prediction is whatever those weights, fitted to
//! rounding noise, say. Measured with `examples/classifier_robustness` on the first 100
//! held-out sequences of `flowhoi synth` (10 draws each): the ground truth with its object
//! turned by up to 5° (uniform angle, random axis) after the transition is recognised 14.5 %
//! of the time (chance is 12.5 %), against 99.1 % for a shift of up to 5 cm and 99 % unchanged.
//! Generated motions carry exactly such offsets (a model that does not carry the transition
//! pose exactly into the manipulation performs the whole action a few degrees off), so this
//! classifier measured the start pose rather than the action.
//!
//! So by default ([`ClassifierConfig::default`]) the fit also sees
//! [`ClassifierConfig::augment_copies`] perturbed copies of every training sequence
//! ([`offset_object`]: the object after the transition turned by up to 15° about a random axis
//! and shifted by up to 5 cm), which teaches it that a constant offset is not an action.
//! [`ClassifierConfig::unaugmented`] is the earlier classifier.

use std::io::Write;
use std::path::Path;

use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;
use flowhoi_hoi_repr::rotation::{
    Rot6d, rot6d_from_rotmat, rotmat_from_axis_angle, rotmat_from_rot6d,
};
use flowhoi_hoi_repr::signal::gaussian_smooth;
use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::diversity::ActionClassifier;
use crate::error::{Error, Result};

/// A classifier file that cannot be read or written.
fn classifier_err(path: &Path, reason: impl std::fmt::Display) -> Error {
    Error::ClassifierFile {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

const SEGMENTS: usize = 6;
const PER_SEGMENT: usize = 3 + 6 + 6 + 1;
/// The feature width.
pub const FEATURES: usize = SEGMENTS * PER_SEGMENT + 3;
/// The transition frame.
const TG: usize = flowhoi_hoi_repr::canonical::GRASP_FRAMES - 1;

/// The channels the features read: both wrists (0..6) and the object pose (108..117).
const CHANNELS: [std::ops::Range<usize>; 2] = [0..6, 108..117];

/// The rows `0..n` of a 117-D sequence with [`CHANNELS`] of frames after the transition
/// smoothed over time: each channel's track over frames `t_g..n` goes through
/// [`gaussian_smooth`] (scipy's `gaussian_filter1d`) and frame `t_g` keeps its raw value.
/// A `sigma` of zero or less copies.
fn smoothed_rows(data: &[f32], n: usize, sigma: f64) -> Vec<f32> {
    let mut out = data[..n * 117].to_vec();
    if sigma <= 0.0 || !sigma.is_finite() {
        return out;
    }
    for c in CHANNELS.iter().cloned().flatten() {
        let track: Vec<f64> = (TG..n).map(|t| f64::from(data[t * 117 + c])).collect();
        for (k, v) in gaussian_smooth(&track, sigma)
            .into_iter()
            .enumerate()
            .skip(1)
        {
            out[(TG + k) * 117 + c] = v as f32;
        }
    }
    out
}

/// Refuses sequences of another layout than GRAB 117-D.
fn check_layout(seq: &HoiSequence) -> std::result::Result<(), String> {
    if seq.layout() == &FrameLayout::GRAB_117 {
        Ok(())
    } else {
        Err(format!(
            "layout {}, expected GRAB 117-D",
            seq.layout().name()
        ))
    }
}

/// The classifier's motion features of a 117-D sequence (`length` real frames), the wrist and
/// object channels after the transition smoothed with a Gaussian of `smoothing_sigma` frames
/// (0: unsmoothed).
///
/// # Errors
/// [`Error`]-compatible message for a sequence of another layout or shorter
/// than the transition frame plus one segment per feature block.
pub fn features(
    seq: &HoiSequence,
    length: usize,
    smoothing_sigma: f64,
) -> std::result::Result<Vec<f64>, String> {
    check_layout(seq)?;
    let n = length.min(seq.frames());
    if n < TG + 1 + SEGMENTS {
        return Err(format!(
            "{n} frames; the classifier needs at least {}",
            TG + 1 + SEGMENTS
        ));
    }
    let rows = smoothed_rows(seq.as_slice(), n, smoothing_sigma);
    let row = |t: usize| &rows[t * 117..(t + 1) * 117];
    let base = row(TG);
    let wrist = |r: &[f32], h: Hand| -> [f64; 3] {
        let o = if h == Hand::Left { 0 } else { 3 };
        [f64::from(r[o]), f64::from(r[o + 1]), f64::from(r[o + 2])]
    };
    let mut f = Vec::with_capacity(FEATURES);
    let span = n - (TG + 1);
    let (mut max_up, mut path, mut max_rot) = (0.0f64, 0.0f64, 0.0f64);
    for s in 0..SEGMENTS {
        let a = TG + 1 + s * span / SEGMENTS;
        let b = (TG + 1 + (s + 1) * span / SEGMENTS).max(a + 1);
        let mut acc = [0.0f64; PER_SEGMENT];
        for t in a..b {
            let r = row(t);
            for k in 0..3 {
                acc[k] += f64::from(r[108 + k] - base[108 + k]);
            }
            for k in 0..6 {
                acc[3 + k] += f64::from(r[111 + k] - base[111 + k]);
            }
            for (h, o) in [(Hand::Left, 9), (Hand::Right, 12)] {
                let (w, w0) = (wrist(r, h), wrist(base, h));
                for k in 0..3 {
                    acc[o + k] += w[k] - w0[k];
                }
            }
            let p = row(t - 1);
            let step = (0..3)
                .map(|k| f64::from(r[108 + k] - p[108 + k]).powi(2))
                .sum::<f64>()
                .sqrt();
            acc[15] += step;
            path += step;
            max_up = max_up.max(f64::from(r[110] - base[110]));
            let rot = (0..6)
                .map(|k| f64::from(r[111 + k] - base[111 + k]).powi(2))
                .sum::<f64>()
                .sqrt();
            max_rot = max_rot.max(rot);
        }
        f.extend(acc.iter().map(|v| v / (b - a) as f64));
    }
    f.extend([max_up, path, max_rot]);
    Ok(f)
}

/// Training settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClassifierConfig {
    /// Gradient-descent iterations (2000).
    pub iterations: usize,
    /// Step size (0.5).
    pub step: f64,
    /// L2 penalty on the weights (1e-3).
    pub l2: f64,
    /// Temporal smoothing of the motion before the features, in frames (0: none; the
    /// default). See the [module docs](self).
    pub smoothing_sigma: f64,
    /// Perturbed copies of each training sequence added to the fit (4; 0: none). See
    /// [Robustness](self#robustness).
    pub augment_copies: usize,
    /// Largest constant rotation offset of a perturbed copy's object after the transition,
    /// in degrees (15).
    pub augment_rotation_deg: f64,
    /// Largest constant translation offset of a perturbed copy's object after the
    /// transition, in metres (0.05).
    pub augment_translation_m: f64,
    /// Seed of the perturbations (0).
    pub augment_seed: u32,
}

impl Default for ClassifierConfig {
    fn default() -> Self {
        ClassifierConfig {
            iterations: 2000,
            step: 0.5,
            l2: 1e-3,
            smoothing_sigma: 0.0,
            augment_copies: 4,
            augment_rotation_deg: 15.0,
            augment_translation_m: 0.05,
            augment_seed: 0,
        }
    }
}

impl ClassifierConfig {
    /// The classifier as it was fitted before the [robustness](self#robustness)
    /// augmentation: on the clean training sequences only.
    pub fn unaugmented() -> Self {
        ClassifierConfig {
            augment_copies: 0,
            ..ClassifierConfig::default()
        }
    }
}

/// A copy of `seq` whose object, on every frame after the transition, is turned by one
/// rotation (random axis, angle uniform in `0..=max_deg`, applied in the world frame) and
/// shifted by one translation (random direction, length uniform in `0..=max_shift`). The
/// transition frame and the hands are left alone.
///
/// This is the error a generator makes when it does not carry the transition state exactly
/// into the manipulation: the whole action is performed, slightly off the start pose.
///
/// # Errors
/// A message for a sequence of another layout.
pub fn offset_object(
    seq: &HoiSequence,
    max_deg: f64,
    max_shift: f64,
    rng: &mut LegacyRandomState,
) -> std::result::Result<HoiSequence, String> {
    check_layout(seq)?;
    let mut unit = || {
        let v = Vector3::new(
            rng.standard_normal(),
            rng.standard_normal(),
            rng.standard_normal(),
        );
        v / v.norm().max(1e-12)
    };
    let (axis, dir) = (unit(), unit());
    let angle = rng.uniform(0.0, max_deg).to_radians();
    let shift = rng.uniform(0.0, max_shift);
    let turn = rotmat_from_axis_angle(&(axis * angle).cast::<f32>());
    let shift = (dir * shift).cast::<f32>();
    let mut data = seq.as_slice().to_vec();
    for row in data.chunks_exact_mut(117).skip(TG + 1) {
        let r = Rot6d::from_slice(&row[111..117]).map_err(|e| e.to_string())?;
        row[111..117].copy_from_slice(&rot6d_from_rotmat(&(turn * rotmat_from_rot6d(&r))).0);
        for k in 0..3 {
            row[108 + k] += shift[k];
        }
    }
    HoiSequence::new(seq.layout(), data).map_err(|e| e.to_string())
}

/// A trained classifier (saved as JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogisticActionClassifier {
    /// Class names, in label order.
    pub labels: Vec<String>,
    /// Feature means.
    pub mean: Vec<f64>,
    /// Feature deviations.
    pub std: Vec<f64>,
    /// `[classes][FEATURES + 1]` (bias last).
    pub weights: Vec<Vec<f64>>,
    /// The smoothing the features were computed with (frames; absent in files from before
    /// it existed, which were unsmoothed).
    #[serde(default)]
    pub smoothing_sigma: f64,
}

impl LogisticActionClassifier {
    /// Fits the classifier to feature rows and labels (indices into `labels`).
    ///
    /// The rows must be [`features`] computed with `cfg.smoothing_sigma`: the classifier
    /// records that σ and applies it to every sequence it classifies. `flowhoi_train::classifier::train_classifier`
    /// computes them so.
    ///
    /// # Errors
    /// A message for no rows, rows of the wrong width, labels out of range or non-finite
    /// features.
    pub fn fit(
        rows: &[Vec<f64>],
        targets: &[usize],
        labels: Vec<String>,
        cfg: &ClassifierConfig,
    ) -> std::result::Result<Self, String> {
        let (n, k) = (rows.len(), labels.len());
        if n == 0 || n != targets.len() || k == 0 {
            return Err(format!("{n} rows, {} targets, {k} labels", targets.len()));
        }
        if let Some(r) = rows.iter().position(|r| r.len() != FEATURES) {
            return Err(format!(
                "row {r} has {} features, expected {FEATURES}",
                rows[r].len()
            ));
        }
        if let Some(t) = targets.iter().find(|&&t| t >= k) {
            return Err(format!("label {t} out of range ({k} classes)"));
        }
        if rows.iter().flatten().any(|v| !v.is_finite()) {
            return Err("non-finite feature".into());
        }
        let mean: Vec<f64> = (0..FEATURES)
            .map(|j| rows.iter().map(|r| r[j]).sum::<f64>() / n as f64)
            .collect();
        let std: Vec<f64> = (0..FEATURES)
            .map(|j| {
                let v = rows.iter().map(|r| (r[j] - mean[j]).powi(2)).sum::<f64>() / n as f64;
                v.sqrt().max(1e-9)
            })
            .collect();
        let x: Vec<Vec<f64>> = rows
            .iter()
            .map(|r| {
                let mut z: Vec<f64> = (0..FEATURES).map(|j| (r[j] - mean[j]) / std[j]).collect();
                z.push(1.0);
                z
            })
            .collect();
        let d = FEATURES + 1;
        // Weights and gradients feature-major (`[j * k + c]`): the per-row logits and gradient
        // updates then run over the classes in the innermost loop, which vectorises.
        let mut wt = vec![0.0f64; d * k];
        let (mut gt, mut z) = (vec![0.0f64; d * k], vec![0.0f64; k]);
        for _ in 0..cfg.iterations {
            gt.iter_mut().for_each(|v| *v = 0.0);
            for (xi, &yi) in x.iter().zip(targets) {
                z.iter_mut().for_each(|v| *v = 0.0);
                for (xj, wj) in xi.iter().zip(wt.chunks_exact(k)) {
                    for (zc, wc) in z.iter_mut().zip(wj) {
                        *zc += wc * xj;
                    }
                }
                softmax_in_place(&mut z);
                z[yi] -= 1.0;
                for (xj, gj) in xi.iter().zip(gt.chunks_exact_mut(k)) {
                    for (gc, ec) in gj.iter_mut().zip(&z) {
                        *gc += ec * xj;
                    }
                }
            }
            for (j, (wj, gj)) in wt.chunks_exact_mut(k).zip(gt.chunks_exact(k)).enumerate() {
                let l2 = if j + 1 < d { cfg.l2 } else { 0.0 };
                for (wc, gc) in wj.iter_mut().zip(gj) {
                    *wc -= cfg.step * (gc / n as f64 + l2 * *wc);
                }
            }
        }
        let w: Vec<Vec<f64>> = (0..k)
            .map(|c| (0..d).map(|j| wt[j * k + c]).collect())
            .collect();
        Ok(LogisticActionClassifier {
            labels,
            mean,
            std,
            weights: w,
            smoothing_sigma: cfg.smoothing_sigma,
        })
    }

    /// Class probabilities of a feature row.
    pub fn probabilities(&self, row: &[f64]) -> Vec<f64> {
        let mut z: Vec<f64> = row
            .iter()
            .zip(self.mean.iter().zip(&self.std))
            .map(|(v, (m, s))| (v - m) / s)
            .collect();
        z.push(1.0);
        softmax(&self.weights, &z)
    }

    /// The label index of a sequence with `length` real frames.
    ///
    /// # Errors
    /// As [`features`].
    pub fn predict(&self, seq: &HoiSequence, length: usize) -> std::result::Result<usize, String> {
        let p = self.probabilities(&features(seq, length, self.smoothing_sigma)?);
        Ok(p.iter()
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |best, (i, &v)| {
                if v > best.1 { (i, v) } else { best }
            })
            .0)
    }

    /// The index of a label name.
    pub fn label_index(&self, name: &str) -> Option<usize> {
        self.labels.iter().position(|l| l == name)
    }

    /// Writes the classifier as JSON, atomically.
    ///
    /// # Errors
    /// [`Error::ClassifierFile`] naming the file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string(self).map_err(|e| classifier_err(path, e))?;
        flowhoi_hoi_repr::npy::atomic_write(path, |f| f.write_all(text.as_bytes()))
            .map_err(|e| classifier_err(path, e))
    }

    /// Reads what [`LogisticActionClassifier::save`] wrote.
    ///
    /// # Errors
    /// [`Error::ClassifierFile`] for an unreadable file or inconsistent
    /// sizes.
    pub fn load(path: &Path) -> Result<Self> {
        let text = flowhoi_hoi_repr::npy::read_text(path).map_err(|e| classifier_err(path, e))?;
        let c: LogisticActionClassifier =
            serde_json::from_str(&text).map_err(|e| classifier_err(path, e))?;
        let ok = c.mean.len() == FEATURES
            && c.std.len() == FEATURES
            && c.weights.len() == c.labels.len()
            && c.weights.iter().all(|w| w.len() == FEATURES + 1);
        if !ok {
            return Err(classifier_err(
                path,
                "sizes do not match the feature layout",
            ));
        }
        // The features are z-scored with these: a zero, negative or non-finite standard
        // deviation turns every prediction into NaN (AR 0, silently).
        if let Some(j) = c.std.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(classifier_err(
                path,
                format!(
                    "std[{j}] is {}: standard deviations must be finite and > 0",
                    c.std[j]
                ),
            ));
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&c.mean) || !c.weights.iter().all(|w| finite(w)) {
            return Err(classifier_err(path, "non-finite mean or weights"));
        }
        if !(c.smoothing_sigma.is_finite() && c.smoothing_sigma >= 0.0) {
            return Err(classifier_err(
                path,
                format!(
                    "smoothing_sigma {} must be finite and ≥ 0",
                    c.smoothing_sigma
                ),
            ));
        }
        Ok(c)
    }
}

fn softmax(w: &[Vec<f64>], x: &[f64]) -> Vec<f64> {
    let mut z: Vec<f64> = w
        .iter()
        .map(|wc| wc.iter().zip(x).map(|(a, b)| a * b).sum())
        .collect();
    softmax_in_place(&mut z);
    z
}

/// Logits to probabilities (max-shifted).
fn softmax_in_place(z: &mut [f64]) {
    let m = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    z.iter_mut().for_each(|v| *v = (*v - m).exp());
    let s: f64 = z.iter().sum();
    z.iter_mut().for_each(|v| *v /= s);
}

impl ActionClassifier for LogisticActionClassifier {
    fn classify(&self, sequence: &HoiSequence) -> Result<usize> {
        self.predict(sequence, sequence.frames())
            .map_err(|reason| Error::Classifier { reason })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flowhoi_hoi_repr::rotation::geodesic_distance;

    /// A 120-frame sequence whose object moves along +x after the transition, at constant
    /// speed `v` per frame, plus `±zigzag` alternating in y.
    fn moving(v: f32, zigzag: f32) -> HoiSequence {
        let mut data = vec![0.0f32; 120 * 117];
        for t in TG + 1..120 {
            let k = (t - TG) as f32;
            data[t * 117 + 108] = v * k;
            data[t * 117 + 109] = if t % 2 == 0 { zigzag } else { -zigzag };
        }
        HoiSequence::new(&FrameLayout::GRAB_117, data).unwrap()
    }

    #[test]
    fn offsets_move_only_the_object_after_the_transition_and_keep_it_rigid() {
        let mut data = vec![0.0f32; 120 * 117];
        for (t, r) in data.chunks_exact_mut(117).enumerate() {
            let angle = 0.01 * t as f32;
            r[111..117].copy_from_slice(&[1.0, 0.0, 0.0, 0.0, angle.cos(), -angle.sin()]);
            r[110] = 0.002 * t as f32;
            r[0] = 0.3;
        }
        let seq = HoiSequence::new(&FrameLayout::GRAB_117, data).unwrap();
        let mut rng = LegacyRandomState::new(3);
        let q = offset_object(&seq, 15.0, 0.05, &mut rng).unwrap();
        let (a, b) = (seq.as_slice(), q.as_slice());
        assert_eq!(a[..(TG + 1) * 117], b[..(TG + 1) * 117]);
        let rot = |d: &[f32], t: usize| {
            rotmat_from_rot6d(&Rot6d::from_slice(&d[t * 117 + 111..t * 117 + 117]).unwrap())
        };
        // One rotation and one shift for every later frame, within the bounds.
        let turn = rot(b, TG + 1) * rot(a, TG + 1).transpose();
        let shift =
            Vector3::from_fn(|k, _| b[(TG + 1) * 117 + 108 + k] - a[(TG + 1) * 117 + 108 + k]);
        let angle = geodesic_distance(&rot(a, TG + 1), &rot(b, TG + 1)).to_degrees();
        assert!(angle > 0.1 && angle <= 15.0 + 1e-3, "{angle}");
        assert!(shift.norm() > 0.0 && shift.norm() <= 0.05 + 1e-6);
        for t in TG + 1..120 {
            assert!(
                (rot(b, t) - turn * rot(a, t)).abs().max() < 1e-5,
                "frame {t}"
            );
            for k in 0..3 {
                assert!((b[t * 117 + 108 + k] - a[t * 117 + 108 + k] - shift[k]).abs() < 1e-6);
            }
            assert_eq!(a[t * 117..t * 117 + 108], b[t * 117..t * 117 + 108]);
        }
    }

    #[test]
    fn smoothing_keeps_steady_motion_and_removes_jitter_from_the_path_length() {
        let path = |f: &[f64]| f[FEATURES - 2];
        let (steady, jittery) = (moving(0.002, 0.0), moving(0.002, 0.004));
        // Unsmoothed, the path length is exact for steady motion and jitter inflates it.
        let plain = features(&steady, 120, 0.0).unwrap();
        assert!((path(&plain) - 0.002 * 70.0).abs() < 1e-6);
        assert!(path(&features(&jittery, 120, 0.0).unwrap()) > 3.0 * path(&plain));
        // Smoothed, steady motion keeps its path up to the kernel's end effects (the last 3σ
        // frames are pulled back by the one-sided window) and jitter adds almost nothing.
        let smooth = path(&features(&steady, 120, 2.0).unwrap());
        assert!(
            (smooth - path(&plain)).abs() < 0.1 * path(&plain),
            "{smooth}"
        );
        let smooth_jittery = path(&features(&jittery, 120, 2.0).unwrap());
        assert!(
            (smooth_jittery - smooth).abs() < 0.05 * smooth,
            "{smooth_jittery} vs {smooth}"
        );
        // The transition frame is the reference and is not moved.
        let rows = smoothed_rows(jittery.as_slice(), 120, 2.0);
        assert_eq!(rows[TG * 117 + 109], jittery.as_slice()[TG * 117 + 109]);
        assert_eq!(
            smoothed_rows(jittery.as_slice(), 120, 0.0),
            jittery.as_slice()
        );
    }
}
