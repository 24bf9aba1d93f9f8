//! The metrics crate over 117-D sequences: decode both hands with MANO (closed meshes, 21
//! joints, orientations, finger rotations), pose the object, and evaluate — a dataset split
//! itself, or generated sequences against it.
//!
//! Generated sequences are `[T, 117]` `.npy` files in world coordinates named after the
//! dataset ids (`/` replaced by `_`, e.g. `synth_00042.npy`); each is compared with the
//! dataset sequence of that id (GE at the transition, FDE at the last real frame). The ground
//! plane of each sequence (for Phy's lift test) is the lowest point of the object at frame 0,
//! where it rests.

use std::ops::Range;
use std::path::{Path, PathBuf};

use flowhoi_data::dataset::{Dataset, Sample, Selection};
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::progress::{NoProgress, Progress, Ticker};
use flowhoi_hoi_repr::rotation::rotmat_from_axis_angle;
use flowhoi_hoi_repr::sdf::{SignMode, joint_distances};
use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence};
use flowhoi_mano::joints::WRIST_RING;
use flowhoi_mano::{HandModel, HandModels};
use flowhoi_metrics::classifier::LogisticActionClassifier;
use flowhoi_metrics::evaluate::{
    EvalConfig, HandTrack, Reference, SequenceInput, evaluate_sequence,
};
use flowhoi_metrics::report::EvalReport;
use nalgebra::{Matrix3, Point3, Vector3};

use flowhoi_export::decode::decode;

use crate::mesh::load_object_mesh;

/// Why an evaluation could not run. Shown as `path: reason`, the path once: a reason that
/// already begins with it (a reader's error names its file) is shown alone.
#[derive(Debug, thiserror::Error)]
pub struct EvalError {
    /// The file or directory concerned.
    pub path: PathBuf,
    /// What went wrong.
    pub reason: String,
}

impl std::fmt::Display for EvalError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let path = self.path.display().to_string();
        match self.reason.strip_prefix(&path) {
            Some(rest) if rest.starts_with(':') || rest.starts_with('/') => {
                f.write_str(&self.reason)
            }
            _ => write!(f, "{path}: {}", self.reason),
        }
    }
}

/// One hand, decoded for the metrics.
#[derive(Debug, Clone)]
struct Hands {
    faces: Vec<[u32; 3]>,
    area: f64,
    vertices: Vec<Vec<Point3<f32>>>,
    joints: Vec<Vec<Point3<f32>>>,
    orientations: Vec<Matrix3<f32>>,
    local: Vec<Vec<Matrix3<f32>>>,
}

/// A sequence ready for [`evaluate_sequence`].
#[derive(Debug, Clone)]
pub struct Prepared {
    name: String,
    hands: [Hands; 2],
    poses: Vec<ObjectPose>,
    ground: f32,
    transition: usize,
}

fn closed_area(v: &[Point3<f32>], f: &[[u32; 3]]) -> f64 {
    f.iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| v[i as usize]);
            f64::from((b - a).cross(&(c - a)).norm()) / 2.0
        })
        .sum()
}

/// Decodes `seq` (world coordinates) for the metrics.
///
/// # Errors
/// [`EvalError`] (naming `name`) for a failed forward pass or a bad object pose.
pub fn prepare(
    name: &str,
    seq: &HoiSequence,
    [left, right]: [&HandModel; 2],
    object: &ObjectMesh,
    transition: usize,
) -> Result<Prepared, EvalError> {
    let bad = |reason: String| EvalError {
        path: name.into(),
        reason,
    };
    // The same decoding as the exported files (parameters, vertices, joints, full poses).
    let decoded = decode(seq, left, right).map_err(|e| bad(e.to_string()))?;
    let mut hands = Vec::with_capacity(2);
    for (track, model) in decoded.hands.into_iter().zip([left, right]) {
        let mut faces = model.faces().to_vec();
        faces.extend_from_slice(model.wrist_cap_faces());
        let vertices: Vec<Vec<Point3<f32>>> = track
            .vertices
            .into_iter()
            .map(|mut v| {
                let c = WRIST_RING
                    .iter()
                    .fold(Vector3::zeros(), |a, &i| a + v[i].coords)
                    / WRIST_RING.len() as f32;
                v.push(Point3::from(c));
                v
            })
            .collect();
        let area = vertices.first().map_or(0.0, |v| closed_area(v, &faces));
        let local = track
            .fullpose
            .iter()
            .map(|full| {
                full.chunks_exact(3)
                    .map(|a| rotmat_from_axis_angle(&Vector3::new(a[0], a[1], a[2])))
                    .collect()
            })
            .collect();
        let hand = track.hand;
        hands.push(Hands {
            faces,
            area,
            vertices,
            joints: track.joints,
            orientations: seq.iter_frames().map(|f| f.orientation(hand)).collect(),
            local,
        });
    }
    let poses = seq
        .iter_frames()
        .map(|f| f.object_pose().map_err(|e| bad(e.to_string())))
        .collect::<Result<Vec<_>, _>>()?;
    let ground = poses.first().map_or(0.0, |p| {
        object
            .vertices()
            .iter()
            .map(|v| p.transform_point(v).z)
            .fold(f32::INFINITY, f32::min)
    });
    let right_h = hands.pop();
    let left_h = hands.pop();
    match (left_h, right_h) {
        (Some(l), Some(r)) => Ok(Prepared {
            name: name.into(),
            hands: [l, r],
            poses,
            ground,
            transition,
        }),
        _ => Err(bad("decoding lost a hand".into())),
    }
}

impl Prepared {
    fn track(&self, k: usize) -> HandTrack<'_> {
        let h = &self.hands[k];
        HandTrack {
            faces: &h.faces,
            vertices: &h.vertices,
            area: h.area,
            joints: &h.joints,
            orientations: &h.orientations,
            local_rotations: Some(&h.local),
        }
    }
}

/// Evaluates one prepared sequence, against a reference when given (its joints at the
/// transition and its object position at `reference_last`).
///
/// # Errors
/// [`EvalError`] naming the sequence for a metric failure (an open mesh, NaN).
pub fn evaluate_prepared(
    p: &Prepared,
    object: &ObjectMesh,
    reference: Option<(&Prepared, usize)>,
) -> Result<flowhoi_metrics::report::SequenceRow, EvalError> {
    let bad = |reason: String| EvalError {
        path: p.name.clone().into(),
        reason,
    };
    let tg = p.transition.min(p.poses.len().saturating_sub(1));
    let ref_dist: Option<[Vec<f32>; 2]> = match reference {
        Some((r, _)) => {
            let mode = if object.is_watertight() {
                SignMode::Signed
            } else {
                SignMode::Unsigned
            };
            let d = |k: usize| joint_distances(object, &r.poses[tg], &r.hands[k].joints[tg], mode);
            Some([
                d(0).map_err(|e| bad(e.to_string()))?,
                d(1).map_err(|e| bad(e.to_string()))?,
            ])
        }
        None => None,
    };
    let reference = match (reference, &ref_dist) {
        (Some((r, last)), Some(d)) => Some(Reference {
            transition_joints: [&r.hands[0].joints[tg], &r.hands[1].joints[tg]],
            transition_distances: [&d[0], &d[1]],
            final_object_position: *r.poses[last.min(r.poses.len() - 1)].world_t_obj(),
        }),
        _ => None,
    };
    let input = SequenceInput {
        name: &p.name,
        hands: [p.track(0), p.track(1)],
        object,
        object_poses: &p.poses,
        fps: 20.0,
        transition_frame: p.transition,
        reference,
    };
    let config = EvalConfig {
        ground_height: p.ground,
        ..EvalConfig::default()
    };
    evaluate_sequence(&input, &config).map_err(|e| bad(e.to_string()))
}

/// Evaluates the sequences `selection` names (a split's part or all, at most a limit, a
/// shard), or the generated sequences in `generated` against them, on all cores, decoding both
/// with
/// `hands`: the hand models the dataset records ([`Dataset::check_hands`]; a mismatch is an
/// error unless `allow_hand_mismatch`).
///
/// # Errors
/// [`EvalError`] for an unreadable dataset, hand models other than the dataset's, a missing
/// generated file, a bad mesh or a metric failure, naming the file or sequence.
pub fn evaluate_dataset(
    dataset: &Path,
    selection: &Selection,
    generated: Option<&Path>,
    hands: &HandModels,
    allow_hand_mismatch: bool,
) -> Result<EvalReport, EvalError> {
    evaluate_dataset_with_progress(
        dataset,
        selection,
        generated,
        hands,
        allow_hand_mismatch,
        &NoProgress,
    )
}

/// [`evaluate_dataset`], reporting each sequence evaluated to `progress` (stage
/// `"sequences"`).
///
/// # Errors
/// As [`evaluate_dataset`].
pub fn evaluate_dataset_with_progress(
    dataset: &Path,
    selection: &Selection,
    generated: Option<&Path>,
    hands: &HandModels,
    allow_hand_mismatch: bool,
    progress: &dyn Progress,
) -> Result<EvalReport, EvalError> {
    let (ds, samples) = open_checked(dataset, selection, hands, allow_hand_mismatch)?;
    let models = hands.pair();
    let ticker = Ticker::new(progress, "sequences", samples.len());
    let evaluate_one = |s: &Sample| -> Result<flowhoi_metrics::report::SequenceRow, EvalError> {
        let mesh_path = ds.object_mesh_path(&s.meta.object).map_err(|e| EvalError {
            path: dataset.into(),
            reason: e.to_string(),
        })?;
        let mesh = load_object_mesh(&mesh_path).map_err(|e| EvalError {
            path: mesh_path.clone(),
            reason: e.to_string(),
        })?;
        // Windows put the transition at N_g - 1.
        let tg = ds.manifest.grasp_frames - 1;
        let world = s.world_sequence().map_err(|e| EvalError {
            path: s.meta.id.clone().into(),
            reason: e.to_string(),
        })?;
        let reference = prepare(&s.meta.id, &world, models, &mesh, tg)?;
        match generated {
            None => evaluate_prepared(&reference, &mesh, None),
            Some(dir) => {
                let seq = read_generated(dir, s, ds.manifest.frames)?;
                let p = prepare(&s.meta.id, &seq, models, &mesh, tg)?;
                evaluate_prepared(&p, &mesh, Some((&reference, s.meta.length - 1)))
            }
        }
    };
    let one = |s: &Sample| {
        let row = evaluate_one(s);
        ticker.tick();
        row
    };
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .max(1);
    let chunk = samples.len().div_ceil(threads).max(1);
    let parts: Vec<Result<Vec<_>, EvalError>> = std::thread::scope(|sc| {
        let hs: Vec<_> = samples
            .chunks(chunk)
            .map(|c| sc.spawn(move || c.iter().map(one).collect::<Result<Vec<_>, _>>()))
            .collect();
        hs.into_iter()
            .map(|h| {
                // A worker that panicked re-raises its panic here, with its own message.
                h.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            })
            .collect()
    });
    let mut rows = Vec::with_capacity(samples.len());
    for p in parts {
        rows.extend(p?);
    }
    Ok(EvalReport::new(rows))
}

/// [`open_samples`], the dataset's hand models checked against `hands`, and refused when the
/// selection is empty.
pub(crate) fn open_checked(
    dataset: &Path,
    selection: &Selection,
    hands: &HandModels,
    allow_hand_mismatch: bool,
) -> Result<(Dataset, Vec<Sample>), EvalError> {
    let (ds, samples) = open_samples(dataset, selection)?;
    ds.check_hands(hands.record(), allow_hand_mismatch)
        .map_err(|e| EvalError {
            path: dataset.into(),
            reason: e.to_string(),
        })?;
    if samples.is_empty() {
        return Err(EvalError {
            path: dataset.into(),
            reason: format!("no sequences in the selection ({})", describe(selection)),
        });
    }
    Ok((ds, samples))
}

/// A dataset and the samples `selection` names.
fn open_samples(
    dataset: &Path,
    selection: &Selection,
) -> Result<(Dataset, Vec<Sample>), EvalError> {
    let bad = |e: flowhoi_data::Error| EvalError {
        path: dataset.into(),
        reason: e.to_string(),
    };
    let ds = Dataset::open(dataset).map_err(bad)?;
    let samples = ds.select(selection).map_err(bad)?.samples;
    Ok((ds, samples))
}

/// A selection in words, for errors: `split random (test), limit 5, shard 2/4`.
pub(crate) fn describe(selection: &Selection) -> String {
    let mut parts = vec![match &selection.split {
        Some((s, p)) => format!("split {s} ({p:?})").to_lowercase(),
        None => "all sequences".to_string(),
    }];
    if let Some(n) = selection.limit {
        parts.push(format!("limit {n}"));
    }
    if !selection.shard.is_whole() {
        parts.push(format!("shard {}", selection.shard));
    }
    parts.join(", ")
}

/// The generated `[T, 117]` sequence of dataset sample `s` in `dir` (see the
/// [module docs](self)). `T` must be the dataset's window (`frames`, what `generate` writes)
/// or the reference's real length: a file of another length would be scored against frames
/// it does not have.
pub(crate) fn read_generated(
    dir: &Path,
    s: &Sample,
    frames: usize,
) -> Result<HoiSequence, EvalError> {
    let file = dir.join(format!("{}.npy", s.meta.id.replace('/', "_")));
    let seq = HoiSequence::read_npy(&file, &FrameLayout::GRAB_117).map_err(|e| EvalError {
        path: file.clone(),
        reason: e.to_string(),
    })?;
    if seq.frames() != frames && seq.frames() != s.meta.length {
        return Err(EvalError {
            path: file,
            reason: format!(
                "{} frames; the reference {} has {frames} ({} real)",
                seq.frames(),
                s.meta.id,
                s.meta.length
            ),
        });
    }
    Ok(seq)
}

/// How far the object drifts in the hand that holds it, in metres: the mean over `frames` of
/// `|R(t)ᵀ (o(t) − w(t)) − R(g)ᵀ (o(g) − w(g))|`, where `w` and `R` are the wrist position
/// and orientation of the hand whose wrist is nearer the object at the grasp frame `g`, and
/// `o` is the object's position.
///
/// It is 0 for an object the hand carries rigidly, as the synthetic data's grasping hand does
/// until it lets go. A generator whose object floats away from the hand scores centimetres.
/// `seq` is in world coordinates: canonicalisation (paper Eq. 5) moves only the wrists, so
/// uncanonicalise a canonical sequence first. This is a flowhoi diagnostic, not one of the
/// paper's metrics.
///
/// # Errors
/// [`EvalError`] (naming `name`) for a layout without an object, or for an empty `frames` or
/// one (or `grasp_frame`) past the end of the sequence.
pub fn carry_drift(
    name: &str,
    seq: &HoiSequence,
    grasp_frame: usize,
    frames: Range<usize>,
) -> Result<f64, EvalError> {
    let at = |reason: String| EvalError {
        path: name.into(),
        reason,
    };
    if frames.is_empty() || frames.end > seq.frames() || grasp_frame >= seq.frames() {
        return Err(at(format!(
            "carry drift over frames {frames:?} from grasp frame {grasp_frame}: the sequence \
             has {} frames",
            seq.frames()
        )));
    }
    // The object's position in the wrist frame of `hand` at frame `t`.
    let held = |t: usize, hand: Hand| -> Result<Vector3<f32>, EvalError> {
        let f = seq.frame(t).map_err(|e| at(e.to_string()))?;
        let o = f.object_translation().map_err(|e| at(e.to_string()))?;
        Ok(f.orientation(hand).transpose() * (o - f.wrist_position(hand)))
    };
    // A rotation keeps lengths: the norm is the wrist-to-object distance.
    let (left, right) = (
        held(grasp_frame, Hand::Left)?,
        held(grasp_frame, Hand::Right)?,
    );
    let (hand, at_grasp) = if left.norm() < right.norm() {
        (Hand::Left, left)
    } else {
        (Hand::Right, right)
    };
    let mut sum = 0.0;
    for t in frames.clone() {
        sum += f64::from((held(t, hand)? - at_grasp).norm());
    }
    Ok(sum / frames.len() as f64)
}

/// Action-recognition accuracy (AR, paper Sec. V-A): the fraction of sequences that
/// `classifier` labels with their dataset action (`intent`) — the generated sequences in
/// `generated` (see the [module docs](self)), or the dataset's own for `None`. Each is judged
/// over its real frames (`length`). The mean of [`action_judgements`].
///
/// # Errors
/// As [`action_judgements`].
pub fn action_recognition(
    dataset: &Path,
    selection: &Selection,
    generated: Option<&Path>,
    classifier: &LogisticActionClassifier,
) -> Result<f64, EvalError> {
    let judged = action_judgements(dataset, selection, generated, classifier)?;
    let correct = judged.iter().filter(|(_, ok)| *ok).count();
    Ok(correct as f64 / judged.len() as f64)
}

/// Whether `classifier` labels each selected sequence with its dataset action, by dataset id
/// (the report rows' names: [`EvalReport::attach_actions`] makes AR of them, and a merge of
/// shard reports keeps it exact).
///
/// # Errors
/// [`EvalError`] for an unreadable dataset or generated file, a sequence the classifier's
/// features cannot be computed on, an action the classifier does not know (it names the
/// labels it has), or no sequences.
pub fn action_judgements(
    dataset: &Path,
    selection: &Selection,
    generated: Option<&Path>,
    classifier: &LogisticActionClassifier,
) -> Result<Vec<(String, bool)>, EvalError> {
    let (ds, samples) = open_samples(dataset, selection)?;
    let frames = ds.manifest.frames;
    if samples.is_empty() {
        return Err(EvalError {
            path: dataset.into(),
            reason: format!("no sequences to classify ({})", describe(selection)),
        });
    }
    let mut judged = Vec::with_capacity(samples.len());
    for s in &samples {
        let at = |reason: String| EvalError {
            path: s.meta.id.clone().into(),
            reason,
        };
        let label = classifier.label_index(&s.meta.intent).ok_or_else(|| {
            at(format!(
                "action {:?} is not among the classifier's labels {:?}",
                s.meta.intent, classifier.labels
            ))
        })?;
        let predicted = match generated {
            None => classifier.predict(&s.sequence, s.meta.length),
            Some(dir) => classifier.predict(&read_generated(dir, s, frames)?, s.meta.length),
        }
        .map_err(at)?;
        judged.push((s.meta.id.clone(), predicted == label));
    }
    Ok(judged)
}

/// The distributions of the per-sequence metrics as histograms (one panel per metric that any
/// row has), for `flowhoi eval`'s PNG.
///
/// # Errors
/// [`EvalError`] if the report has no rows.
pub fn plot_distributions(report: &EvalReport) -> Result<flowhoi_export::sheet::Image, EvalError> {
    type Get = fn(&flowhoi_metrics::report::SequenceRow) -> Option<f64>;
    let metrics: [(&str, Get); 10] = [
        ("IV CM3", |r| r.physical.as_ref().map(|p| p.iv_cm3)),
        ("ID CM", |r| r.physical.as_ref().map(|p| p.id_cm)),
        ("CR", |r| r.physical.as_ref().map(|p| p.cr)),
        ("IVU CM", |r| r.physical.as_ref().map(|p| p.ivu_cm)),
        ("GE M", |r| r.ge_m),
        ("FDE M", |r| r.fde_m),
        ("JERK M/S3", |r| r.jerk_m_s3),
        ("ANG JERK RAD/S3", |r| r.angular_jerk_rad_s3),
        ("ACC GLOBAL M/S2", |r| r.acc_global_m_s2),
        ("ACC LOCAL M/S2", |r| r.acc_local_m_s2),
    ];
    let series: Vec<flowhoi_export::plot::Series> = metrics
        .iter()
        .map(|(title, get)| flowhoi_export::plot::Series {
            title: (*title).into(),
            values: report.rows.iter().filter_map(get).collect(),
        })
        .filter(|s| !s.values.is_empty())
        .collect();
    flowhoi_export::plot::histograms(&series).map_err(|e| EvalError {
        path: "report".into(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use flowhoi_hoi_repr::object_pose::ObjectPose;
    use flowhoi_hoi_repr::rotation::rot6d_from_rotmat;
    use nalgebra::Rotation3;

    use super::*;

    /// A right wrist that moves and turns; the object where `object(t, w, r)` puts it; the
    /// left hand 1 m away.
    fn sequence(object: impl Fn(usize, Vector3<f32>, Matrix3<f32>) -> Vector3<f32>) -> HoiSequence {
        let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 30).unwrap();
        for t in 0..30 {
            let s = t as f32 / 29.0;
            let w = Vector3::new(0.3 * s, 0.1 * s * s, -0.05 * s);
            let r = *Rotation3::from_euler_angles(1.2 * s, -0.4 * s, 0.7 * s).matrix();
            let mut f = seq.frame_mut(t).unwrap();
            f.set_wrist_position(Hand::Right, w);
            f.set_orientation_6d(Hand::Right, &rot6d_from_rotmat(&r));
            f.set_wrist_position(Hand::Left, Vector3::new(-1.0, 0.0, 0.0));
            f.set_orientation_6d(Hand::Left, &rot6d_from_rotmat(&Matrix3::identity()));
            f.set_object_pose(&ObjectPose::from_column_rotation(
                &Matrix3::identity(),
                object(t, w, r),
            ))
            .unwrap();
        }
        seq
    }

    #[test]
    fn carry_drift_is_zero_for_a_carried_object_and_the_wrist_path_for_a_still_one() {
        // Carried: a fixed point of the hand's frame.
        let offset = Vector3::new(0.02, -0.07, 0.04);
        let carried = sequence(|_, w, r| w + r * offset);
        let d = carry_drift("carried", &carried, 5, 5..30).unwrap();
        assert!(d < 1e-6, "{d}");
        // Left where it was at the grasp frame while the hand moves on: the distance of the
        // object from its held position, in closed form from the same poses.
        let still = sequence(|_, _, _| Vector3::new(0.0, 0.0, 0.05));
        let pose = |t: usize| {
            let f = still.frame(t).unwrap();
            (f.wrist_position(Hand::Right), f.orientation(Hand::Right))
        };
        let o = Vector3::new(0.0, 0.0, 0.05);
        let (w5, r5) = pose(5);
        let want = (10..20)
            .map(|t| {
                let (w, r) = pose(t);
                f64::from((r.transpose() * (o - w) - r5.transpose() * (o - w5)).norm())
            })
            .sum::<f64>()
            / 10.0;
        let got = carry_drift("still", &still, 5, 10..20).unwrap();
        assert!((got - want).abs() < 1e-6 && want > 0.05, "{got} vs {want}");
        // The hand nearer the object at the grasp frame is the one measured: next to the
        // left wrist, an object that stays put is carried by nothing that moves.
        let by_left = sequence(|_, _, _| Vector3::new(-1.0, 0.03, 0.0));
        assert!(carry_drift("left", &by_left, 5, 5..30).unwrap() < 1e-6);
    }

    #[test]
    fn carry_drift_names_frames_past_the_end() {
        let seq = sequence(|_, w, _| w);
        for (g, frames) in [(5, 10..31), (30, 0..5), (5, 7..7)] {
            let e = carry_drift("synth/7", &seq, g, frames.clone())
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with("synth/7: ") && e.contains("30 frames"),
                "{frames:?}: {e}"
            );
        }
        let grasp = HoiSequence::zeros(&FrameLayout::GRASP_108, 30).unwrap();
        assert!(carry_drift("g", &grasp, 5, 5..30).is_err());
    }
}
