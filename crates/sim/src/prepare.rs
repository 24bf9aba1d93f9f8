//! From a 117-D sequence (world frame) to a [`SimSequence`]: MANO forward pass, the
//! whole-trajectory Allegro retargeting of `flowhoi-retarget`, the object trajectory.

use flowhoi_export::decode::{HandTrack, decode};
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::{Hand, HoiSequence};
use flowhoi_mano::HandModel;
use flowhoi_retarget::{HandRetargeter, HandTargets, RetargetConfig};
use nalgebra::Isometry3;

use crate::error::{Error, Result};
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
    /// at some frame from the transition on; the other hand rests away.
    Active,
}

/// A reference hand touches the object when one of its MANO vertices is this close to the
/// surface (or inside), m.
pub const CONTACT_M: f32 = 0.01;

/// Prepares `seq` (world coordinates, 117-D) for simulation.
///
/// # Errors
/// [`Error::Sequence`] naming `name` for a failed decode, a sequence shorter than the grasp
/// frame or with no active hand; the retarget crate's errors.
pub fn from_hoi(
    name: &str,
    seq: &HoiSequence,
    [left, right]: [&HandModel; 2],
    object: &ObjectMesh,
    grasp_frame: usize,
    hands: HandSelection,
    retargeters: &[HandRetargeter; 2],
) -> Result<SimSequence> {
    let bad = |reason: String| Error::Sequence {
        sequence: name.into(),
        reason,
    };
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
    let mut motions = Vec::with_capacity(2);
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
        if !active {
            continue;
        }
        let targets = hand_targets(track)?;
        let r = solver.solve_trajectory(&targets)?;
        let mut m = HandMotion::from_retargeted(track.hand, &r);
        m.contact = contact;
        motions.push(m);
    }
    if motions.is_empty() {
        return Err(bad(
            "no hand comes near the object after the transition: nothing to simulate".into(),
        ));
    }
    Ok(SimSequence {
        name: name.into(),
        fps: 20.0,
        object: object.clone(),
        object_poses,
        hands: motions,
        grasp_frame,
    })
}
