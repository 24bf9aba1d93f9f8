//! What a simulation reads: the object (mesh and reference trajectory) and the retargeted
//! robot hands, at the sequence's frame rate; checked on construction.

use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_retarget::Retargeted;
use nalgebra::Isometry3;

use crate::error::{Error, Result};

/// One robot hand's retargeted trajectory: `world_T_base` and the joint angles (the URDF
/// tree's dof order) per frame.
#[derive(Debug, Clone, PartialEq)]
pub struct HandMotion {
    /// Which Allegro hand.
    pub side: Hand,
    /// `world_T_base` per frame.
    pub base: Vec<Isometry3<f64>>,
    /// Joint angles per frame, radians.
    pub joints: Vec<Vec<f64>>,
    /// Per frame, whether the reference (human) hand touches the object: where the controller
    /// adds its grip bias ([`crate::RobotConfig::grip_offset`]). Empty: never.
    pub contact: Vec<bool>,
}

impl HandMotion {
    /// The motion of a [`Retargeted`] trajectory.
    pub fn from_retargeted(side: Hand, r: &Retargeted) -> Self {
        HandMotion {
            side,
            base: r.base.clone(),
            joints: r.joints.clone(),
            contact: Vec::new(),
        }
    }

    /// Parses a side name (`left` / `right`, any case).
    ///
    /// # Errors
    /// [`Error::UnknownSide`].
    pub fn parse_side(name: &str) -> Result<Hand> {
        match name.to_ascii_lowercase().as_str() {
            "left" | "l" => Ok(Hand::Left),
            "right" | "r" => Ok(Hand::Right),
            _ => Err(Error::UnknownSide(name.into())),
        }
    }
}

/// A sequence to simulate.
#[derive(Debug, Clone)]
pub struct SimSequence {
    /// Its name (in errors and reports).
    pub name: String,
    /// Frame rate of the trajectories, Hz (20 for the 117-D data).
    pub fps: f64,
    /// The object mesh, in the object frame (metres).
    pub object: ObjectMesh,
    /// The reference `world_T_object` per frame (frame 0 places the object).
    pub object_poses: Vec<Isometry3<f64>>,
    /// The robot hands (one or two; at most one per side).
    pub hands: Vec<HandMotion>,
    /// The transition frame `t_g` (end of the grasp stage).
    pub grasp_frame: usize,
    /// The scale the scene was enlarged by ([`crate::prepare::PrepareOptions::scene_scale`];
    /// 1 for none). Lengths the protocol measures or thresholds (lift, slip, tolerances) are
    /// divided by it, and the object's density too by its cube, so the results are those of
    /// the original sequence.
    pub scale: f64,
}

fn finite_iso(p: &Isometry3<f64>) -> bool {
    p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite())
}

impl SimSequence {
    /// Checks lengths, finiteness, the grasp frame and the hands.
    ///
    /// # Errors
    /// [`Error::Sequence`] for disagreeing lengths, fewer than two frames, a grasp frame past
    /// the end, no hand or two hands of one side, a rate that is not positive;
    /// [`Error::NonFinite`] naming the first bad pose or joint value and its frame.
    pub fn validate(&self, dofs: usize) -> Result<()> {
        let bad = |reason: String| Error::Sequence {
            sequence: self.name.clone(),
            reason,
        };
        if !(self.scale.is_finite() && (0.1..=10.0).contains(&self.scale)) {
            return Err(bad(format!("scale {} is not in [0.1, 10]", self.scale)));
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 1000.0) {
            return Err(bad(format!(
                "frame rate {} is not in (0, 1000] Hz",
                self.fps
            )));
        }
        let t = self.object_poses.len();
        if t < 2 {
            return Err(bad(format!("{t} frames: at least 2 are needed")));
        }
        if self.grasp_frame >= t {
            return Err(bad(format!(
                "the grasp frame {} is past the end of the sequence ({t} frames)",
                self.grasp_frame
            )));
        }
        if self.hands.is_empty() {
            return Err(bad("no robot hand".into()));
        }
        if self.hands.len() == 2 && self.hands[0].side == self.hands[1].side {
            return Err(bad(format!("two {:?} hands", self.hands[0].side)));
        }
        if self.hands.len() > 2 {
            return Err(bad(format!("{} hands: at most two", self.hands.len())));
        }
        for (f, p) in self.object_poses.iter().enumerate() {
            if !finite_iso(p) {
                return Err(Error::NonFinite {
                    sequence: self.name.clone(),
                    what: "object pose".into(),
                    frame: f,
                });
            }
        }
        for h in &self.hands {
            let side = format!("{:?}", h.side).to_lowercase();
            if !h.contact.is_empty() && h.contact.len() != t {
                return Err(bad(format!(
                    "{side} hand: {} contact flags for {t} frames",
                    h.contact.len()
                )));
            }
            if h.base.len() != t || h.joints.len() != t {
                return Err(bad(format!(
                    "{side} hand: {} base poses and {} joint rows for {t} object frames",
                    h.base.len(),
                    h.joints.len()
                )));
            }
            for (f, (b, q)) in h.base.iter().zip(&h.joints).enumerate() {
                if !finite_iso(b) {
                    return Err(Error::NonFinite {
                        sequence: self.name.clone(),
                        what: format!("{side} base pose"),
                        frame: f,
                    });
                }
                if q.len() != dofs {
                    return Err(bad(format!(
                        "{side} hand frame {f}: {} joint values, the robot has {dofs}",
                        q.len()
                    )));
                }
                if let Some(j) = q.iter().position(|v| !v.is_finite()) {
                    return Err(Error::NonFinite {
                        sequence: self.name.clone(),
                        what: format!("{side} joint {j}"),
                        frame: f,
                    });
                }
            }
        }
        Ok(())
    }
}
