//! From a 117-D sequence (world frame) to a [`SimSequence`]: MANO forward pass, the
//! whole-trajectory Allegro retargeting of `flowhoi-retarget`, the object trajectory.

use flowhoi_export::decode::{HandTrack, decode};
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::{Hand, HoiSequence};
use flowhoi_mano::HandModel;
use flowhoi_retarget::{HandRetargeter, HandTargets, RetargetConfig};
use nalgebra::Isometry3;

use crate::error::{Error, Result};
use crate::grasp::{GraspRefinement, GraspReport, refine_grasp};
use crate::sequence::{HandMotion, SimSequence};

/// A decoded hand's 21 joints per frame (OpenPose order) as retargeting targets.
///
/// # Errors
/// The retarget crate's error for an empty track or non-finite joints.
pub fn hand_targets(track: &HandTrack) -> flowhoi_retarget::Result<HandTargets> {
    let frames: Vec<[[f64; 3]; 21]> = track
        .joints
        .iter()
        .map(|j| {
            let mut f = [[0.0; 3]; 21];
            for (d, p) in f.iter_mut().zip(j) {
                *d = [f64::from(p.x), f64::from(p.y), f64::from(p.z)];
            }
            f
        })
        .collect();
    HandTargets::new(frames)
}

/// The two Allegro retargeters (left, right) with `config` (the paper's:
/// `RetargetConfig::default()`).
///
/// # Errors
/// The retarget crate's errors for a bad config (the bundled URDFs parse).
pub fn allegro_retargeters(config: &RetargetConfig) -> Result<[HandRetargeter; 2]> {
    let mk = |side| -> Result<HandRetargeter> {
        let hand = flowhoi_retarget::allegro::hand(side)?;
        Ok(HandRetargeter::new(hand, config.clone())?)
    };
    Ok([mk(Hand::Left)?, mk(Hand::Right)?])
}

/// Which hands to simulate.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum HandSelection {
    /// Both hands, always.
    Both,
    /// The hands that touch the object (a MANO vertex within [`CONTACT_M`] of its surface)
    /// at some frame from the transition on; the other hand rests away. When neither does
    /// (a generated sequence that misses the object), both.
    Active,
}

/// A reference hand touches the object when one of its MANO vertices is this close to the
/// surface (or inside), m.
pub const CONTACT_M: f32 = 0.01;

/// How [`from_hoi`] turns a 117-D sequence into a simulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrepareOptions {
    /// Which hands.
    pub hands: HandSelection,
    /// The whole scene (hand keypoints, object mesh and trajectory) is scaled by this about
    /// the object's resting point before retargeting, so the Allegro hand, 1.6x a human
    /// hand (the paper's retargeting scale), grasps an object of its own size in the same
    /// configuration. With the paper's alternative, scaling only the keypoints about the
    /// wrist, the retargeted Allegro fingertips end 9–11 cm from the object surface at the
    /// grasp frame (measured on the synthetic data), and nothing can be held. Retarget with
    /// [`sim_retarget_config`] (keypoint scale 1: the keypoints are already scaled). The
    /// simulation scales its thresholds and the object's mass back, so SR, HT and the
    /// reported lifts are those of the original sequence. Default 1.6; 1 turns it off.
    pub scene_scale: f64,
    /// The object-aware refinement of the retargeted grasp ([`crate::grasp`]): fingertips of
    /// the fingers that touch the object in the reference placed on its surface, every link
    /// kept out of it. `None` simulates the keypoint retargeting as it is. Default on.
    pub grasp: Option<GraspRefinement>,
}

impl Default for PrepareOptions {
    fn default() -> Self {
        PrepareOptions {
            hands: HandSelection::Active,
            scene_scale: 1.6,
            grasp: Some(GraspRefinement::default()),
        }
    }
}

/// OpenPose indices of the MANO fingertips: thumb, index, middle, ring, little.
const MANO_TIPS: [usize; 5] = [4, 8, 12, 16, 20];

/// The retargeting configuration for a scene scaled by [`PrepareOptions::scene_scale`]: the
/// defaults with a keypoint scale of 1.
pub fn sim_retarget_config() -> RetargetConfig {
    RetargetConfig {
        keypoint_scale: 1.0,
        ..RetargetConfig::default()
    }
}

/// Prepares `seq` (world coordinates, 117-D) for simulation.
///
/// # Errors
/// [`Error::Sequence`] naming `name` for a failed decode, a sequence shorter than the grasp
/// frame, a scene scale that is not in `[0.1, 10]`; the retarget
/// crate's errors.
pub fn from_hoi(
    name: &str,
    seq: &HoiSequence,
    [left, right]: [&HandModel; 2],
    object: &ObjectMesh,
    grasp_frame: usize,
    options: &PrepareOptions,
    retargeters: &[HandRetargeter; 2],
) -> Result<SimSequence> {
    from_hoi_reported(
        name,
        seq,
        [left, right],
        object,
        grasp_frame,
        options,
        retargeters,
    )
    .map(|(s, _)| s)
}

/// [`from_hoi`], with what the grasp refinement did to each simulated hand (none when
/// [`PrepareOptions::grasp`] is `None`).
///
/// # Errors
/// As [`from_hoi`].
pub fn from_hoi_reported(
    name: &str,
    seq: &HoiSequence,
    [left, right]: [&HandModel; 2],
    object: &ObjectMesh,
    grasp_frame: usize,
    options: &PrepareOptions,
    retargeters: &[HandRetargeter; 2],
) -> Result<(SimSequence, Vec<(Hand, GraspReport)>)> {
    let hands = options.hands;
    let k = options.scene_scale;
    let bad = |reason: String| Error::Sequence {
        sequence: name.into(),
        reason,
    };
    if !(k.is_finite() && (0.1..=10.0).contains(&k)) {
        return Err(bad(format!("scene scale {k} is not in [0.1, 10]")));
    }
    let t = seq.frames();
    if grasp_frame >= t {
        return Err(bad(format!(
            "{t} frames: shorter than the grasp frame {grasp_frame}"
        )));
    }
    let decoded = decode(seq, left, right).map_err(|e| bad(e.to_string()))?;
    let object_poses: Vec<Isometry3<f64>> = seq
        .iter_frames()
        .map(|f| {
            f.object_pose()
                .map(|p| p.to_isometry().cast::<f64>())
                .map_err(|e| bad(e.to_string()))
        })
        .collect::<Result<_>>()?;
    // The centre of the scaling: the object's resting point (its frame-0 position, at the
    // height of its lowest point), so the table keeps its height.
    let p0 = object_poses[0];
    let bottom = object
        .vertices()
        .iter()
        .map(|v| (p0 * v.cast::<f64>()).z)
        .fold(f64::INFINITY, f64::min);
    let centre = nalgebra::Vector3::new(p0.translation.vector.x, p0.translation.vector.y, bottom);
    let scale_point = |p: nalgebra::Vector3<f64>| centre + (p - centre) * k;
    let scaled_object = if k == 1.0 {
        object.clone()
    } else {
        let v = object.vertices().iter().map(|p| p * (k as f32)).collect();
        ObjectMesh::new(v, object.faces().to_vec()).map_err(|e| bad(e.to_string()))?
    };
    let scaled_poses: Vec<Isometry3<f64>> = object_poses
        .iter()
        .map(|p| {
            let mut q = *p;
            q.translation.vector = scale_point(p.translation.vector);
            q
        })
        .collect();
    if let Some(g) = &options.grasp {
        g.validate()?;
    }
    let mut motions = Vec::with_capacity(2);
    let mut reports = Vec::new();
    let mut candidates = Vec::with_capacity(2);
    for (track, solver) in decoded.hands.iter().zip(retargeters) {
        // The reference hand touches the object: a vertex (every fourth) within 1 cm of the
        // surface or inside it.
        let contact: Vec<bool> = (0..t)
            .map(|f| {
                let pose = object_poses[f].cast::<f32>();
                track.vertices[f].iter().step_by(4).any(|v| {
                    let local = pose.inverse_transform_point(v);
                    let sp = object.closest_point(&local);
                    sp.inside || (sp.point - local).norm() < CONTACT_M
                })
            })
            .collect();
        let active = match hands {
            HandSelection::Both => true,
            HandSelection::Active => contact[grasp_frame..].iter().any(|&c| c),
        };
        candidates.push((track, solver, contact, active));
    }
    // A sequence whose hands never reach the object (a generator's miss) is simulated with
    // both hands: nothing lifts the object, and its trials fail as they should.
    let any_active = candidates.iter().any(|c| c.3);
    for (track, solver, contact, active) in candidates {
        if any_active && !active {
            continue;
        }
        let mut scaled = track.clone();
        for frame in &mut scaled.joints {
            for j in frame.iter_mut() {
                let p = scale_point(j.coords.cast::<f64>());
                *j = nalgebra::Point3::from(p.cast::<f32>());
            }
        }
        let targets = hand_targets(&scaled)?;
        let r = solver.solve_trajectory(&targets)?;
        let mut m = HandMotion::from_retargeted(track.hand, &r);
        m.contact = contact;
        let links = solver.hand().keypoint_links();
        let tips = [links[4], links[8], links[12], links[16]];
        if let (Some(g), [Some(a), Some(b), Some(c), Some(d)]) = (&options.grasp, tips) {
            // Which reference fingertips touch the object (the robot's outer finger follows
            // MANO's ring or little finger).
            let fingers: Vec<[bool; 4]> = (0..t)
                .map(|f| {
                    let pose = object_poses[f].cast::<f32>();
                    let touch: Vec<bool> = MANO_TIPS
                        .iter()
                        .map(|&i| {
                            let local = pose.inverse_transform_point(&track.joints[f][i]);
                            let sp = object.closest_point(&local);
                            sp.inside || f64::from((sp.point - local).norm()) < g.finger_contact
                        })
                        .collect();
                    [touch[0], touch[1], touch[2], touch[3] || touch[4]]
                })
                .collect();
            let report = refine_grasp(
                name,
                &mut m,
                solver.hand().tree(),
                &[a, b, c, d],
                &scaled_object,
                &scaled_poses,
                &fingers,
                Some(bottom),
                g,
            )?;
            reports.push((track.hand, report));
        }
        motions.push(m);
    }
    let sim = SimSequence {
        name: name.into(),
        fps: 20.0,
        object: scaled_object,
        object_poses: scaled_poses,
        hands: motions,
        grasp_frame,
        scale: k,
    };
    Ok((sim, reports))
}
