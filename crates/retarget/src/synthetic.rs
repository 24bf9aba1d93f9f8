//! Synthetic inputs for tests, examples and benchmarks: a MANO hand closing from open to a fist
//! while the wrist translates and rotates, and reachable robot trajectories.

use flowhoi_hoi_repr::Hand;
use flowhoi_mano::{HandModel, HandParams, HandPose, embedded::embedded_hand};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::error::{Error, Result};
use crate::hand::{HandTargets, NUM_KEYPOINTS, RobotHand};

/// Fist flexion (radians) of the MCP, PIP and DIP joints of the four fingers, and of the three
/// thumb joints.
const FINGER_FLEX: [f32; 3] = [1.2, 1.4, 0.9];
const THUMB_FLEX: [f32; 3] = [0.4, 0.5, 0.7];

/// MANO axis-angle pose (flat hand mean) for closure `alpha ∈ [0, 1]` (0 open, 1 fist).
///
/// Fingers flex about the palm's lateral axis (−z in MANO's rest frame, towards the palm at
/// −y); the thumb about the axis across the palm. The left hand uses the mirrored axes.
pub fn fist_pose(side: Hand, alpha: f32) -> [f32; 45] {
    let mut pose = [0.0f32; 45];
    let finger_axis = [0.0f32, 0.0, -1.0];
    let thumb_axis = match side {
        Hand::Right => [-0.57f32, 0.0, -0.82],
        Hand::Left => [0.57f32, 0.0, -0.82],
    };
    // MANO joints 1..=15: index 1-3, middle 4-6, pinky 7-9, ring 10-12, thumb 13-15.
    for j in 0..15 {
        let (axis, flex) = if j >= 12 {
            (thumb_axis, THUMB_FLEX[j - 12])
        } else {
            (finger_axis, FINGER_FLEX[j % 3])
        };
        for c in 0..3 {
            pose[3 * j + c] = axis[c] * flex * alpha;
        }
    }
    pose
}

/// `frames` frames of 21 keypoints (OpenPose order) of `model` closing from open to a fist
/// (cosine ease) while the wrist moves 10 cm and turns up to 0.5 rad.
pub fn open_to_fist(model: &HandModel, frames: usize) -> Result<HandTargets> {
    let side = model.side();
    let mut out = Vec::with_capacity(frames);
    for t in 0..frames {
        let s = if frames > 1 {
            t as f32 / (frames - 1) as f32
        } else {
            0.0
        };
        let alpha = 0.5 - 0.5 * (std::f32::consts::PI * s).cos();
        let phase = 2.0 * std::f32::consts::PI * s;
        let orient = Vector3::new(0.3, 1.0, 0.2).normalize() * (0.5 * phase.sin());
        let transl = Vector3::new(0.06 * phase.sin(), 0.03 * (1.0 - phase.cos()), 0.04 * s);
        let params = HandParams::new(HandPose::AxisAngle(fist_pose(side, alpha)))
            .flat_hand_mean(true)
            .global_orient(orient)
            .transl(transl);
        let o = model.forward(&params).map_err(|e| Error::InvalidConfig {
            field: "model",
            reason: e.to_string(),
        })?;
        out.push(std::array::from_fn(|k| {
            let p = o.joints21[k];
            [p.x as f64, p.y as f64, p.z as f64]
        }));
    }
    HandTargets::new(out)
}

/// [`open_to_fist`] on the embedded (procedural, MANO-format) hand.
pub fn embedded_open_to_fist(side: Hand, frames: usize) -> Result<HandTargets> {
    open_to_fist(embedded_hand(side), frames)
}

/// A reachable robot trajectory: every joint moves smoothly inside `[lo + m, hi − m]` with
/// `m = margin · (hi − lo)`, flexion joints staying bent (so that the abduction joints are
/// observable from keypoints), and the root moves and turns. Returns the joint angles, the root
/// poses and the keypoints of the robot's own mapped links (unmapped keypoints get the nearest
/// mapped finger's tip, they carry no cost).
#[allow(clippy::type_complexity)]
pub fn reachable_trajectory(
    hand: &RobotHand,
    frames: usize,
    margin: f64,
) -> Result<(Vec<Vec<f64>>, Vec<Isometry3<f64>>, HandTargets)> {
    let tree = hand.tree();
    let limits = tree.limits();
    let n = tree.num_dofs();
    let mut joints = Vec::with_capacity(frames);
    let mut bases = Vec::with_capacity(frames);
    let mut kps = Vec::with_capacity(frames);
    for t in 0..frames {
        let s = t as f64 / frames.max(2) as f64;
        let q: Vec<f64> = (0..n)
            .map(|d| {
                let (lo, hi) = limits[d];
                let (lo, hi) = (lo.max(-3.0), hi.min(3.0));
                let m = margin * (hi - lo);
                let u = 0.5
                    + 0.5
                        * (2.0 * std::f64::consts::PI * (s * (1.0 + 0.3 * d as f64))
                            + 0.7 * d as f64)
                            .sin();
                let (lo, hi) = (lo + m, hi - m);
                // Keep flexion joints (whose range is mostly positive) away from straight.
                let lo = if hi > 1.0 && lo < 0.25 { 0.25 } else { lo };
                lo + (hi - lo) * u
            })
            .collect();
        let phase = 2.0 * std::f64::consts::PI * s;
        let base = Isometry3::from_parts(
            Translation3::new(0.1 * phase.sin(), 0.05 * phase.cos(), 0.02 * s),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.2, -0.4, 0.3) * phase.sin()),
        );
        let k = hand.keypoints(&base, &q)?;
        let frame: [[f64; 3]; NUM_KEYPOINTS] = std::array::from_fn(|i| {
            let p = k[i]
                .or_else(|| k[16])
                .or_else(|| k[12])
                .unwrap_or_else(Vector3::zeros);
            [p.x, p.y, p.z]
        });
        joints.push(q);
        bases.push(base);
        kps.push(frame);
    }
    Ok((joints, bases, HandTargets::new(kps)?))
}
