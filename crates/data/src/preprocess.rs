//! GRAB to 117-D frames: the conversion neither DiffH2O nor FlowHOI released, written down.
//!
//! For one sequence ([`preprocess_sequence`]):
//! 1. **Resample** 120 Hz to 20 Hz by keeping every 6th frame, starting at frame 0
//!    ([`resample_indices`]; a rate the target does not divide is [`Error::FrameRate`]).
//! 2. **MANO forward with GRAB's conventions**: `flat_hand_mean = true`, the 24 PCA coefficients
//!    of `params.hand_pose`, `params.global_orient`, `params.transl`, zero betas and the
//!    subject's hand template (`vtemp`) as `v_template` ([`subject_hand`]).
//! 3. **The frame** ([`FrameLayout::GRAB_117`]): the wrist position is the posed MANO joint 0
//!    (so a renderer's `transl = pos − J0_rest` recovers GRAB's `transl` exactly), the PCA
//!    coefficients are copied, the orientation is the 6D of `rotmat(global_orient)`, the 21 + 21
//!    per-joint distances are the signed distances (negative inside) of the posed 21 joints
//!    (OpenPose order, with fingertips) to the posed object mesh, and the object pose is
//!    GRAB's row-vector rotation `V·R + t` turned into FlowHOI's column convention.
//! 4. **The transition frame** by the DiffH2O-lineage rule ([`TransitionRule`]): the first
//!    frame at which the object has risen more than 1 cm, or moved more than 1 cm sideways,
//!    from its frame-0 position, or has more than 6 object vertices in contact.
//! 5. **The window** ([`cut_window`]): `N = 200` frames with the transition at frame
//!    `N_g − 1 = 49`. Missing frames before the sequence start repeat frame 0 (the object is
//!    still at rest there); missing frames after its end repeat the last frame, and `length`
//!    says how many are real.
//! 6. Optionally **canonicalise** (paper Eq. 5): wrists relative to the object position at the
//!    transition frame, with the anchor kept so the inverse is exact.
//!
//! [`preprocess_dir`] runs this over `grab/s*/*.npz`, continuing past bad files and listing them.

use std::path::{Path, PathBuf};

use flowhoi_hoi_repr::canonical::canonicalize;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::progress::{NoProgress, Progress, Ticker};
use flowhoi_hoi_repr::rotation::{rot6d_from_rotmat, rotmat_from_axis_angle};
use flowhoi_hoi_repr::sdf::{SignMode, joint_distances_into};
use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence};
use flowhoi_mano::{HandModel, HandModels, HandParams, HandPose};
use nalgebra::{Point3, Vector3};

use crate::dataset::{
    Dataset, DatasetWriter, Manifest, SequenceMeta, ShardRecord, SplitRule, StdMode,
    UNSEEN_SUBJECTS,
};
use crate::error::{Error, Result};
use crate::grab::{GrabHand, GrabSequence};
use crate::mirror::{MirrorError, mirror_mesh, mirror_sequence};
use crate::shard::Shard;

/// The DiffH2O-lineage grasp-to-manipulation rule: the first frame where the object lifts,
/// slides, or is touched enough.
///
/// # Example
/// ```
/// use flowhoi_data::preprocess::TransitionRule;
/// let rule = TransitionRule::default();
/// let t = [[0.0, 0.0, 0.8], [0.0, 0.0, 0.805], [0.0, 0.0, 0.82]];
/// assert_eq!(rule.first_frame(&t, None), Some(2)); // 2 cm up
/// assert_eq!(rule.first_frame(&t[..2], Some(&[0, 7])), Some(1)); // 7 contacts
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct TransitionRule {
    /// Rise along the up axis beyond which the object counts as lifted, metres (0.01).
    pub lift: f64,
    /// Displacement in the horizontal plane beyond which it counts as moved, metres (0.01).
    pub lateral: f64,
    /// Contact vertices beyond which it counts as grasped (6: "more than 6 contacts").
    pub contacts: usize,
    /// The up axis (2: GRAB and FlowHOI are Z-up).
    pub up_axis: usize,
}

impl Default for TransitionRule {
    fn default() -> Self {
        TransitionRule {
            lift: 0.01,
            lateral: 0.01,
            contacts: 6,
            up_axis: 2,
        }
    }
}

impl TransitionRule {
    /// The first frame that meets the rule, given the object translation per frame and, when
    /// known, the number of object vertices in contact per frame.
    pub fn first_frame(&self, object_t: &[[f32; 3]], contacts: Option<&[usize]>) -> Option<usize> {
        let first = object_t.first()?;
        let up = self.up_axis.min(2);
        (0..object_t.len()).find(|&t| {
            let d: Vec<f64> = (0..3)
                .map(|k| f64::from(object_t[t][k]) - f64::from(first[k]))
                .collect();
            let lateral = (0..3)
                .filter(|&k| k != up)
                .map(|k| d[k] * d[k])
                .sum::<f64>()
                .sqrt();
            let touched = contacts.is_some_and(|c| c.get(t).is_some_and(|&n| n > self.contacts));
            d[up] > self.lift || lateral > self.lateral || touched
        })
    }

    fn describe(&self) -> String {
        format!(
            "no frame lifts the object more than {} m, moves it more than {} m sideways or has more than {} contacts",
            self.lift, self.lateral, self.contacts
        )
    }
}

/// How a sequence becomes training windows.
///
/// # Example
/// ```
/// let c = flowhoi_data::preprocess::PreprocessConfig::default();
/// assert_eq!((c.target_fps, c.frames, c.grasp_frames), (20.0, 200, 50));
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct PreprocessConfig {
    /// Output frame rate (20 Hz, paper supplementary Sec. D).
    pub target_fps: f64,
    /// Window length `N` (200).
    pub frames: usize,
    /// Grasp frames `N_g` (50); the transition sits at `N_g − 1`.
    pub grasp_frames: usize,
    /// How the transition frame is found.
    pub rule: TransitionRule,
    /// Express wrists relative to the object at the transition frame (paper Eq. 5).
    pub canonicalize: bool,
    /// Signed distances (negative inside, the default) or unsigned.
    pub sign: SignMode,
    /// Whether an open object mesh falls back to unsigned distances (recorded per sequence)
    /// instead of failing.
    pub unsigned_fallback: bool,
    /// The fewest frames (after resampling) a sequence may have: 20, the minimum of the
    /// DiffH2O-lineage loader the released code keeps (`MotionDataset` skips motions shorter
    /// than 20 frames; 8 for its hands-only grasp data). A shorter sequence is
    /// [`Error::TooShort`]. The window does not need `grasp_frames` of source: before the
    /// source's first frame it repeats frame 0 (the object at rest), so a transition at frame
    /// 10 of a 30-frame sequence still gives a 200-frame window whose frame 49 is the
    /// transition.
    pub min_frames: usize,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        PreprocessConfig {
            target_fps: 20.0,
            frames: 200,
            grasp_frames: 50,
            rule: TransitionRule::default(),
            canonicalize: true,
            sign: SignMode::Signed,
            unsigned_fallback: true,
            min_frames: 20,
        }
    }
}

/// The frames kept when resampling `n` frames from `framerate` to `target` Hz: every
/// `framerate / target`-th, from frame 0.
///
/// # Errors
/// [`Error::FrameRate`] (naming `path`) if `framerate / target` is not a whole number ≥ 1.
///
/// # Example
/// ```
/// use flowhoi_data::preprocess::resample_indices;
/// assert_eq!(resample_indices("a.npz".as_ref(), 120.0, 13, 20.0)?, vec![0, 6, 12]);
/// assert!(resample_indices("a.npz".as_ref(), 100.0, 13, 30.0).is_err());
/// # Ok::<(), flowhoi_data::Error>(())
/// ```
pub fn resample_indices(path: &Path, framerate: f64, n: usize, target: f64) -> Result<Vec<usize>> {
    let ratio = framerate / target;
    let step = ratio.round();
    if !(ratio.is_finite() && step >= 1.0 && (ratio - step).abs() <= 1e-6 * step) {
        return Err(Error::FrameRate {
            path: path.to_path_buf(),
            framerate,
            target,
        });
    }
    Ok((0..n).step_by(step as usize).collect())
}

/// `base` with the subject's template as `v_template` (GRAB's MANO layers).
///
/// # Errors
/// [`Error::Process`] if the template's vertex count differs from the model's, or a vertex is
/// not finite.
pub fn subject_hand(base: &HandModel, template: &[[f32; 3]], path: &Path) -> Result<HandModel> {
    let bad = |reason: String| Error::Process {
        path: path.to_path_buf(),
        stage: "subject hand template",
        reason,
    };
    if template.len() != base.num_vertices() {
        return Err(bad(format!(
            "{} vertices, the MANO model has {}",
            template.len(),
            base.num_vertices()
        )));
    }
    let mut parts = base.to_parts();
    parts.v_template = template.iter().flatten().copied().collect();
    HandModel::new(parts).map_err(|e| crate::error::failed(path, "subject hand template", e))
}

/// The 117-D frames of `frames` (indices into the sequence) with the given hand models (already
/// carrying the subject templates) and object mesh.
///
/// Returns the sequence and whether its distances are signed.
///
/// # Errors
/// [`Error::Process`] naming the sequence file for a PCA width other than 24, a failed forward
/// pass or an open mesh when signs are required.
pub fn frames_117(
    seq: &GrabSequence,
    frames: &[usize],
    left: &HandModel,
    right: &HandModel,
    object: &ObjectMesh,
    config: &PreprocessConfig,
) -> Result<(HoiSequence, bool)> {
    let fail = |stage: &'static str, reason: String| Error::Process {
        path: seq.path.clone(),
        stage,
        reason,
    };
    let layout = &FrameLayout::GRAB_117;
    let signed = match config.sign {
        SignMode::Unsigned => false,
        SignMode::Signed if object.is_watertight() => true,
        SignMode::Signed if config.unsigned_fallback => false,
        SignMode::Signed => {
            return Err(fail(
                "signed distances",
                "the object mesh is not watertight (set unsigned_fallback or SignMode::Unsigned)"
                    .into(),
            ));
        }
    };
    let mode = if signed {
        SignMode::Signed
    } else {
        SignMode::Unsigned
    };
    let mut out = HoiSequence::zeros(layout, frames.len())
        .map_err(|e| crate::error::failed(&seq.path, "frames", e))?;
    for (hand, model, data) in [
        (Hand::Left, left, &seq.lhand),
        (Hand::Right, right, &seq.rhand),
    ] {
        let params = hand_params(data, frames).map_err(|r| fail("MANO parameters", r))?;
        let outs = model
            .forward_batch(&params)
            .map_err(|(i, e)| fail("MANO forward", format!("frame {}: {e}", frames[i])))?;
        for (k, (&t, o)) in frames.iter().zip(&outs).enumerate() {
            let pose = object_pose(seq, t);
            let joints: Vec<Point3<f32>> = o.joints21.clone();
            let mut d = [0.0f32; 21];
            joint_distances_into(object, &pose, &joints, mode, &mut d)
                .map_err(|e| fail("joint distances", format!("frame {t}: {e}")))?;
            let r = rotmat_from_axis_angle(&Vector3::from(data.global_orient[t]));
            let mut f = out
                .frame_mut(k)
                .map_err(|e| crate::error::failed(&seq.path, "frames", e))?;
            f.set_wrist_position(hand, o.joints21[0].coords);
            f.set_orientation_6d(hand, &rot6d_from_rotmat(&r));
            f.set_pose_pca(hand, &data.hand_pose[t])
                .map_err(|e| crate::error::failed(&seq.path, "PCA pose", e))?;
            f.set_joint_distances(hand, &d)
                .map_err(|e| crate::error::failed(&seq.path, "joint distances", e))?;
            f.set_object_pose(&pose)
                .map_err(|e| crate::error::failed(&seq.path, "object pose", e))?;
        }
    }
    Ok((out, signed))
}

fn hand_params(h: &GrabHand, frames: &[usize]) -> std::result::Result<Vec<HandParams>, String> {
    frames
        .iter()
        .map(|&t| {
            let pca = &h.hand_pose[t];
            if pca.len() != 24 {
                return Err(format!(
                    "{} PCA coefficients, the 117-D layout holds 24",
                    pca.len()
                ));
            }
            Ok(HandParams::new(HandPose::Pca(pca.clone()))
                .flat_hand_mean(true)
                .global_orient(Vector3::from(h.global_orient[t]))
                .transl(Vector3::from(h.transl[t])))
        })
        .collect()
}

fn object_pose(seq: &GrabSequence, t: usize) -> ObjectPose {
    let r = rotmat_from_axis_angle(&Vector3::from(seq.object.global_orient[t]));
    ObjectPose::from_grab_row_rotation(&r, Vector3::from(seq.object.transl[t]))
}

/// A training window cut from a longer sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Window {
    /// `frames` frames.
    pub sequence: HoiSequence,
    /// Frames that are real (the rest repeat the last real frame).
    pub length: usize,
    /// Index in the source of the window's frame 0 (negative when it starts before the
    /// source, whose frame 0 then repeats).
    pub start: isize,
}

/// The `frames`-frame window of `full` with `transition` at `grasp_frames − 1`.
///
/// # Errors
/// [`Error::TooShort`] (naming `path`) if `full` has no frames, or [`Error::Process`] if
/// `transition` is not a frame of `full` or `grasp_frames` is 0 or exceeds `frames`. A
/// source shorter than `grasp_frames` is fine: the frames before its start repeat frame 0.
///
/// # Example
/// ```
/// use flowhoi_data::preprocess::cut_window;
/// use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
/// let data: Vec<f32> = (0..60).flat_map(|t| vec![t as f32; 117]).collect();
/// let full = HoiSequence::new(&FrameLayout::GRAB_117, data)?;
/// let w = cut_window(&full, 20, 200, 50, "a.npz".as_ref())?;
/// assert_eq!((w.start, w.length), (-29, 89));
/// let at = |t: usize| w.sequence.frame(t).unwrap().as_slice()[0];
/// assert_eq!((at(0), at(28), at(49), at(88), at(199)), (0.0, 0.0, 20.0, 59.0, 59.0));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn cut_window(
    full: &HoiSequence,
    transition: usize,
    frames: usize,
    grasp_frames: usize,
    path: &Path,
) -> Result<Window> {
    let n = full.frames();
    if n == 0 {
        return Err(Error::TooShort {
            path: path.to_path_buf(),
            frames: 0,
            needed: 1,
        });
    }
    if transition >= n || grasp_frames == 0 || grasp_frames > frames {
        return Err(Error::Process {
            path: path.to_path_buf(),
            stage: "window",
            reason: format!(
                "transition {transition} of {n} frames, {grasp_frames} grasp frames of {frames}"
            ),
        });
    }
    let start = transition as isize - (grasp_frames as isize - 1);
    let dim = full.dim();
    let src = full.as_slice();
    let mut data = Vec::with_capacity(frames * dim);
    for k in 0..frames {
        let t = (start + k as isize).clamp(0, n as isize - 1) as usize;
        data.extend_from_slice(&src[t * dim..(t + 1) * dim]);
    }
    let length = ((n as isize - start).max(0) as usize).min(frames);
    let sequence = HoiSequence::new(full.layout(), data)
        .map_err(|e| crate::error::failed(path.to_path_buf(), "window", e))?;
    Ok(Window {
        sequence,
        length,
        start,
    })
}

/// One GRAB sequence, converted.
#[derive(Debug, Clone, PartialEq)]
pub struct Processed {
    /// The source file.
    pub path: PathBuf,
    /// `sN/<obj>_<intent>` (the file's name under `grab/`, without extension).
    pub id: String,
    /// Object name.
    pub object: String,
    /// Motion intent.
    pub intent: String,
    /// Subject.
    pub subject: String,
    /// All frames at the target rate, world coordinates.
    pub full: HoiSequence,
    /// The transition frame in `full`.
    pub transition: usize,
    /// The training window (canonicalised if asked).
    pub window: Window,
    /// The anchor subtracted from the wrists (zero if not canonicalised).
    pub anchor: [f32; 3],
    /// Whether the distances are signed.
    pub signed: bool,
}

/// Number of object vertices in contact at each of `frames`.
fn contact_counts(seq: &GrabSequence, frames: &[usize]) -> Option<Vec<usize>> {
    let c = seq.object_contact.as_ref()?;
    let per = c.data.len() / c.shape.first().copied().filter(|&t| t > 0)?;
    Some(
        frames
            .iter()
            .map(|&t| {
                c.data[t * per..(t + 1) * per]
                    .iter()
                    .filter(|&&v| v != 0.0)
                    .count()
            })
            .collect(),
    )
}

/// Converts one GRAB sequence (the file already read) under the GRAB root `root` (the folder
/// holding `tools/`).
///
/// # Errors
/// [`Error::FrameRate`], [`Error::TooShort`], [`Error::NoTransition`], [`Error::Mesh`] for a
/// missing or bad object mesh or hand template, [`Error::Process`] for the rest; each names
/// the file.
pub fn preprocess_sequence(
    seq: &GrabSequence,
    root: &Path,
    hands: &HandModels,
    config: &PreprocessConfig,
) -> Result<Processed> {
    let frames = resample_indices(&seq.path, seq.framerate, seq.n_frames, config.target_fps)?;
    let needed = config.min_frames.max(1);
    if frames.len() < needed {
        return Err(Error::TooShort {
            path: seq.path.clone(),
            frames: frames.len(),
            needed,
        });
    }
    let mesh = seq.object_mesh(root)?;
    let object = ObjectMesh::new(
        mesh.vertices.iter().map(|&v| Point3::from(v)).collect(),
        mesh.faces.clone(),
    )
    .map_err(|e| {
        crate::error::failed(
            root.join(seq.object.mesh.as_deref().unwrap_or_default()),
            "object mesh",
            e,
        )
    })?;
    let left = subject_hand(
        hands.left(),
        &seq.hand_template(root, Hand::Left)?,
        &seq.path,
    )?;
    let right = subject_hand(
        hands.right(),
        &seq.hand_template(root, Hand::Right)?,
        &seq.path,
    )?;
    let (full, signed) = frames_117(seq, &frames, &left, &right, &object, config)?;
    let object_t: Vec<[f32; 3]> = frames.iter().map(|&t| seq.object.transl[t]).collect();
    let contacts = contact_counts(seq, &frames);
    let transition = config
        .rule
        .first_frame(&object_t, contacts.as_deref())
        .ok_or_else(|| Error::NoTransition {
            path: seq.path.clone(),
            rule: config.rule.describe(),
        })?;
    let mut window = cut_window(
        &full,
        transition,
        config.frames,
        config.grasp_frames,
        &seq.path,
    )?;
    let mut anchor = [0.0; 3];
    if config.canonicalize {
        let c = canonicalize(&window.sequence, config.grasp_frames - 1)
            .map_err(|e| crate::error::failed(seq.path.clone(), "canonicalise", e))?;
        window.sequence = c.sequence;
        anchor = c.anchor.into();
    }
    Ok(Processed {
        path: seq.path.clone(),
        id: sequence_id(&seq.path),
        object: seq.obj_name.clone(),
        intent: seq.motion_intent.clone(),
        subject: seq.sbj_id.clone(),
        full,
        transition,
        window,
        anchor,
        signed,
    })
}

/// `sN/<name>` from `.../sN/<name>.npz`.
fn sequence_id(path: &Path) -> String {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    match path.parent().and_then(Path::file_name) {
        Some(dir) => format!("{}/{stem}", dir.to_string_lossy()),
        None => stem,
    }
}

/// What [`preprocess_dir`] did: every good sequence, and every bad file with its error.
#[derive(Debug)]
pub struct DirReport {
    /// Converted sequences, in file order.
    pub processed: Vec<Processed>,
    /// Files that failed, in file order.
    pub failures: Vec<(PathBuf, Error)>,
    /// Which shard of the GRAB files this is ([`Shard::WHOLE`] for all), and how many files
    /// all shards have.
    pub shard: ShardRecord,
}

/// The sequence files under `root/grab/`: `s*/*.npz`, sorted.
///
/// # Errors
/// [`Error::Io`] if `root/grab` cannot be listed.
pub fn grab_files(root: &Path) -> Result<Vec<PathBuf>> {
    let grab = root.join("grab");
    let io = |path: &Path, e: std::io::Error| Error::Io {
        path: path.to_path_buf(),
        source: e,
    };
    let mut files = Vec::new();
    let mut subjects: Vec<PathBuf> = std::fs::read_dir(&grab)
        .map_err(|e| io(&grab, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    subjects.sort();
    for dir in subjects {
        let mut here: Vec<PathBuf> = std::fs::read_dir(&dir)
            .map_err(|e| io(&dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "npz"))
            .collect();
        here.sort();
        files.extend(here);
    }
    Ok(files)
}

/// Converts every `root/grab/s*/*.npz`, on all cores, continuing past bad files: each failure
/// is reported with its path, and no good sequence is lost.
///
/// # Errors
/// Only [`Error::Io`] if `root/grab` cannot be listed; per-file errors go to
/// [`DirReport::failures`].
pub fn preprocess_dir(
    root: &Path,
    hands: &HandModels,
    config: &PreprocessConfig,
) -> Result<DirReport> {
    preprocess_dir_with_progress(root, hands, config, &NoProgress)
}

/// [`preprocess_dir`], reporting each file done to `progress` (stage `"files"`).
///
/// # Errors
/// As [`preprocess_dir`].
pub fn preprocess_dir_with_progress(
    root: &Path,
    hands: &HandModels,
    config: &PreprocessConfig,
    progress: &dyn Progress,
) -> Result<DirReport> {
    preprocess_shard_with_progress(root, hands, config, Shard::WHOLE, progress)
}

/// [`preprocess_dir_with_progress`] on shard `shard` of the sorted GRAB files
/// ([`grab_files`]; see [`crate::shard`]): `N` machines each convert one shard,
/// [`write_grab_dataset`] writes each as a shard dataset, and [`merge_grab_shards`] merges
/// them into the dataset of the whole conversion.
///
/// # Errors
/// As [`preprocess_dir`].
pub fn preprocess_shard_with_progress(
    root: &Path,
    hands: &HandModels,
    config: &PreprocessConfig,
    shard: Shard,
    progress: &dyn Progress,
) -> Result<DirReport> {
    let all = grab_files(root)?;
    let record = ShardRecord {
        shard,
        files: all.len(),
    };
    let (_, files) = shard.take(all);
    let ticker = Ticker::new(progress, "files", files.len());
    let one = |p: &PathBuf| {
        let r = GrabSequence::read(p).and_then(|s| preprocess_sequence(&s, root, hands, config));
        ticker.tick();
        r
    };
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .max(1);
    let chunk = files.len().div_ceil(threads).max(1);
    let results: Vec<Result<Processed>> = std::thread::scope(|scope| {
        let handles: Vec<_> = files
            .chunks(chunk)
            .map(|c| scope.spawn(move || c.iter().map(one).collect::<Vec<_>>()))
            .collect();
        handles
            .into_iter()
            .zip(files.chunks(chunk))
            .flat_map(|(h, c)| {
                h.join().unwrap_or_else(|_| {
                    c.iter()
                        .map(|p| {
                            Err(Error::Process {
                                path: p.clone(),
                                stage: "preprocess",
                                reason: "the worker thread panicked".into(),
                            })
                        })
                        .collect()
                })
            })
            .collect()
    });
    let mut report = DirReport {
        processed: Vec::new(),
        failures: Vec::new(),
        shard: record,
    };
    for (path, r) in files.into_iter().zip(results) {
        match r {
            Ok(p) => report.processed.push(p),
            Err(e) => report.failures.push((path, e)),
        }
    }
    Ok(report)
}

/// Writes what [`preprocess_dir`] converted as a dataset under `out` (the `flowhoi
/// preprocess-grab` layout): every object mesh the sequences use (read from the GRAB root
/// `root`), every training window, with `mirror` also the mirror image of each (`<id>_mirrored`
/// on `<object>_mirrored`, left and right hands swapped), the report's failures, the three GRAB
/// splits (`objects_unseen`, the statistics' split; `grab_official`; `subjects_unseen`, the
/// subjects of [`UNSEEN_SUBJECTS`]) and grouped Mean/Std. Returns the manifest.
///
/// The report of a shard ([`preprocess_shard_with_progress`]) is written as a shard dataset:
/// the manifest records the shard, and its statistics are over all its sequences (a shard
/// may hold no training sequence of `objects_unseen`); [`merge_grab_shards`] makes the whole
/// dataset of the shards.
///
/// # Errors
/// [`Error::Mesh`] for an object mesh that cannot be read, the dataset writer's errors, and
/// [`Error::Process`] for a sequence or mesh that cannot be mirrored.
pub fn write_grab_dataset(
    out: &Path,
    root: &Path,
    report: &DirReport,
    hands: &HandModels,
    config: &PreprocessConfig,
    mirror: bool,
) -> Result<Manifest> {
    let mirror_err =
        |path: &Path, e: MirrorError| crate::error::failed(path.to_path_buf(), "mirror", e);
    let sharded = !report.shard.shard.is_whole();
    let mut w = DatasetWriter::create(
        out,
        GRAB_STATS_NAME,
        GRAB_SHARD_ROWS,
        config.frames,
        config.grasp_frames,
        config.target_fps,
        hands.record(),
    )?
    .with_shard(sharded.then_some(report.shard));
    for p in &report.processed {
        if !w.has_object(&p.object) {
            let seq = GrabSequence::read(&p.path)?;
            let ply = seq.object_mesh(root)?;
            let mesh_path = root.join(seq.object.mesh.as_deref().unwrap_or_default());
            let mesh = ObjectMesh::new(
                ply.vertices.iter().map(|&v| Point3::from(v)).collect(),
                ply.faces.clone(),
            )
            .map_err(|e| crate::error::failed(mesh_path.clone(), "object mesh", e))?;
            w.add_object(&p.object, &mesh)?;
            if mirror {
                let mirrored = mirror_mesh(&mesh, 0).map_err(|e| mirror_err(&mesh_path, e))?;
                w.add_object(&format!("{}_mirrored", p.object), &mirrored)?;
            }
        }
        let mut meta = SequenceMeta::new(&p.id, &p.object, &p.intent, &p.subject);
        meta.source = p.path.display().to_string();
        meta.length = p.window.length;
        meta.start = p.window.start as i64;
        meta.transition = p.transition;
        meta.anchor = p.anchor;
        meta.signed = p.signed;
        let mirrored = if mirror {
            let mut m = meta.clone();
            m.id = format!("{}_mirrored", p.id);
            m.object = format!("{}_mirrored", p.object);
            m.mirrored = true;
            m.anchor[0] = -m.anchor[0];
            let seq = mirror_sequence(&p.window.sequence, hands.left(), hands.right(), 0)
                .map_err(|e| mirror_err(&p.path, e))?;
            Some((m, seq))
        } else {
            None
        };
        w.push(meta, p.window.sequence.clone())?;
        if let Some((m, s)) = mirrored {
            w.push(m, s)?;
        }
    }
    for (path, e) in &report.failures {
        w.add_failure(path, e);
    }
    let stats = if sharded {
        None
    } else {
        Some(GRAB_STATS_SPLIT)
    };
    w.finish(&grab_splits(), stats, StdMode::Grouped)
}

/// The statistics' name of a GRAB dataset (`Mean_grab_full.npy`).
const GRAB_STATS_NAME: &str = "grab";
/// Sequences per shard file of a GRAB dataset.
const GRAB_SHARD_ROWS: usize = 256;
/// The split whose training part the statistics are computed on.
const GRAB_STATS_SPLIT: &str = "objects_unseen";

/// The three GRAB splits.
fn grab_splits() -> [(&'static str, SplitRule); 3] {
    let subjects = UNSEEN_SUBJECTS.iter().map(|s| s.to_string()).collect();
    [
        ("objects_unseen", SplitRule::ObjectsUnseen),
        ("grab_official", SplitRule::GrabOfficial),
        ("subjects_unseen", SplitRule::SubjectsUnseen(subjects)),
    ]
}

/// Merges the shard datasets of one GRAB conversion (`preprocess-grab --shard I/N`, each
/// written by [`write_grab_dataset`]) into the dataset of the whole conversion at `out`: the
/// same sequences, objects, failures, splits and statistics as the unsharded conversion
/// writes. `parts` may come in any order; every shard `0/N .. N-1/N` must be there, once.
///
/// # Errors
/// [`Error::Dataset`] for a part that is not a shard dataset, shards of different
/// conversions (counts, file totals, frames, rates, layouts, hand models), a missing or
/// repeated shard, an object two shards disagree on; the parts' read errors and the
/// writer's.
pub fn merge_grab_shards(out: &Path, parts: &[PathBuf]) -> Result<Manifest> {
    let mut opened = Vec::with_capacity(parts.len());
    for p in parts {
        let ds = Dataset::open(p)?;
        let bad = |reason: String| Error::Dataset {
            path: p.join("manifest.json"),
            reason,
        };
        let Some(record) = ds.manifest.shard else {
            return Err(bad(
                "not a shard dataset (written without `shard`); only the shards of one \
                 conversion merge"
                    .into(),
            ));
        };
        if ds.manifest.stats_name != GRAB_STATS_NAME {
            return Err(bad(format!(
                "statistics {:?}: not a GRAB conversion",
                ds.manifest.stats_name
            )));
        }
        opened.push((record, ds));
    }
    let Some((first, head)) = opened.first() else {
        return Err(Error::Dataset {
            path: out.to_path_buf(),
            reason: "no shard datasets to merge".into(),
        });
    };
    let (first, m0) = (*first, &head.manifest);
    for (record, ds) in &opened {
        let m = &ds.manifest;
        let differs = [
            (record.shard.count() != first.shard.count(), "shard count"),
            (record.files != first.files, "number of GRAB files"),
            (m.frames != m0.frames, "frames per window"),
            (m.grasp_frames != m0.grasp_frames, "grasp frames"),
            (m.fps != m0.fps, "frame rate"),
            (m.layout != m0.layout, "frame layout"),
            (m.hands != m0.hands, "hand models"),
            (m.std_mode != m0.std_mode, "statistics mode"),
        ]
        .into_iter()
        .find_map(|(d, what)| d.then_some(what));
        if let Some(what) = differs {
            return Err(Error::Dataset {
                path: ds.dir().join("manifest.json"),
                reason: format!(
                    "its {what} differs from {}'s: shards of different conversions",
                    head.dir().display()
                ),
            });
        }
    }
    let count = first.shard.count();
    opened.sort_by_key(|(r, _)| r.shard.index());
    let (head, m0) = (&opened[0].1, &opened[0].1.manifest);
    let have: Vec<usize> = opened.iter().map(|(r, _)| r.shard.index()).collect();
    if have != (0..count).collect::<Vec<_>>() {
        return Err(Error::Dataset {
            path: out.to_path_buf(),
            reason: format!(
                "the shards of a {count}-shard conversion are 0..{count}, each once; given {have:?}"
            ),
        });
    }
    let layout = head.layout()?;
    let hands = m0.hands.clone().ok_or_else(|| Error::Dataset {
        path: head.dir().join("manifest.json"),
        reason: "the manifest records no hand models".into(),
    })?;
    let mut w = DatasetWriter::create(
        out,
        GRAB_STATS_NAME,
        GRAB_SHARD_ROWS,
        m0.frames,
        m0.grasp_frames,
        m0.fps,
        &hands,
    )?
    .with_layout(layout)?;
    let mut meshes: std::collections::BTreeMap<String, (PathBuf, ObjectMesh)> = Default::default();
    for (_, ds) in &opened {
        for name in ds.manifest.objects.keys() {
            let path = ds.object_mesh_path(name)?;
            let ply = flowhoi_scene_tokens::ply::read_ply_mesh(&path)
                .map_err(|e| crate::error::failed(path.clone(), "object mesh", e))?;
            let mesh = ObjectMesh::new(
                ply.vertices.iter().map(|&v| Point3::from(v)).collect(),
                ply.faces,
            )
            .map_err(|e| crate::error::failed(path.clone(), "object mesh", e))?;
            match meshes.get(name) {
                Some((seen, m)) if m.vertices() != mesh.vertices() || m.faces() != mesh.faces() => {
                    return Err(Error::Dataset {
                        path,
                        reason: format!(
                            "object {name:?} differs from {}: shards of different conversions",
                            seen.display()
                        ),
                    });
                }
                Some(_) => {}
                None => {
                    w.add_object(name, &mesh)?;
                    meshes.insert(name.clone(), (path, mesh));
                }
            }
        }
    }
    for (_, ds) in &opened {
        for s in ds.load(None)? {
            w.push(s.meta, s.sequence)?;
        }
        for (path, error) in &ds.manifest.failures {
            w.add_failure_record(path, error);
        }
    }
    w.finish(&grab_splits(), Some(GRAB_STATS_SPLIT), StdMode::Grouped)
}
