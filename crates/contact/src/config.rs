//! The objective's weights and windows.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The weight of each term: each residual is multiplied by its weight, so a term's cost is
/// `weight² · Σ residual²` with residuals in metres (rotations and PCA coefficients are scaled
/// to metres by [`ContactConfig::hand_scale`], the object's radius and
/// [`ContactConfig::pca_scale`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Weights {
    /// Depth of hand probe vertices inside the object.
    pub penetration: f64,
    /// Signed distance of each contact finger's nearest pad vertex to the surface, in the grasp
    /// window and while the object is held.
    pub contact: f64,
    /// Object anchor points in the holding wrist's frame, against their place at the grasp
    /// frame, while the object is held.
    pub carry: f64,
    /// Acceleration of the object and the holding wrists at the grasp frame (the start jump).
    pub transition: f64,
    /// Third differences (jerk) of every optimised channel.
    pub smoothness: f64,
    /// Distance of the holding hands' channels from the sampled motion.
    pub data: f64,
    /// Distance of the object's pose from the sampled motion (the task: the hand adapts to
    /// the object's path more than the path to the hand).
    pub object_data: f64,
    /// Depth of the object's lowest point below where it rests at frame 0 (the table or
    /// ground it stands on; [`crate::refine()`] also lifts any frame still below it).
    pub support: f64,
    /// In the contact frames, the distance beyond [`ContactConfig::tip_distance`] of the
    /// holding hand's nearest fingertip (MANO joints 16–20) to the surface: the joint that
    /// Phy's 5 mm test finds, where a pad on the surface can leave every tip further off.
    /// Default 3.
    pub tip: f64,
}

impl Default for Weights {
    fn default() -> Self {
        Weights {
            penetration: 2.0,
            contact: 1.0,
            carry: 1.0,
            transition: 20.0,
            smoothness: 2.0,
            data: 0.1,
            object_data: 1.0,
            support: 10.0,
            tip: 3.0,
        }
    }
}

/// Settings of [`crate::ContactObjective`] and [`crate::refine()`].
///
/// # Example
/// ```
/// let cfg = flowhoi_contact::ContactConfig::default();
/// assert_eq!(cfg.grasp_frame, 49);
/// cfg.validate()?;
/// # Ok::<(), flowhoi_contact::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactConfig {
    /// Term weights.
    pub weights: Weights,
    /// The transition frame `t_g` (the clamped grasp keyframe of the two-stage sampler: 49).
    pub grasp_frame: usize,
    /// Frames before `t_g` in which the contact term pulls the pads to the surface.
    pub grasp_window: usize,
    /// A hand holds the object when a fingerpad vertex lies within this distance of the surface
    /// at `t_g` (metres).
    pub contact_distance: f64,
    /// A finger of a holding hand is a contact finger when its pad lies within this distance
    /// of the surface at `t_g` (metres; the thumb always is).
    pub finger_distance: f64,
    /// The object is held from `t_g` through the last frame in which it is this far above its
    /// height at `t_g` along [`ContactConfig::up`], or this far (or [`ContactConfig::hold_turn`])
    /// both from its pose at `t_g` and from its pose at the last frame (metres): lifted, or
    /// tilted and turned on the table but not yet put down where it ends.
    pub hold_lift: f64,
    /// The turn of [`ContactConfig::hold_lift`]'s rule (radians).
    pub hold_turn: f64,
    /// The up axis (the 117-D frames and GRAB are z-up).
    pub up: [f64; 3],
    /// Target signed distance of a contact pad (metres; negative presses into the surface).
    pub pad_target: f64,
    /// The fingertip term's distance (metres): 2.5 mm, well inside Phy's 5 mm. The term is a
    /// penalty, so the tip settles beyond its target: at 4 mm (and weight 1) the demo's
    /// refined tips stopped 5.1–6 mm off in whole held windows (`docs/contact.md`).
    pub tip_distance: f64,
    /// A holding hand whose nearest fingertip, in the sampled motion, stays within this
    /// distance of the surface (metres) in every frame after the held ones has not let go:
    /// its fingertip term runs to the last frame. A release (a `pass` or a `place`, whose
    /// hand moves off by 10 cm and more) leaves it. Default 5 cm: the demo's generated hands
    /// that drift 1–5 cm off a resting object in the last frames are pulled back (its
    /// refined Phy 0.450 → 0.525 alone). 0 turns it off.
    pub hold_reach: f64,
    /// Fingerpad vertices per finger used as contact probes (those nearest the fingertip).
    pub pad_probes: usize,
    /// Every `probe_stride`-th other hand vertex is a penetration probe.
    pub probe_stride: usize,
    /// Metres per unit of a rotation-matrix entry of the wrist (the hand's size).
    pub hand_scale: f64,
    /// Metres per PCA coefficient.
    pub pca_scale: f64,
    /// Levenberg–Marquardt iterations of [`crate::refine()`] at most.
    pub iterations: usize,
    /// [`crate::refine()`] also stops after an accepted step that lowers the cost by less
    /// than this fraction of the cost it started from (0: run every iteration). Default
    /// 1e-4: at 1e-3 a sequence whose starting cost is large stopped with its last frames'
    /// fingertips still a few millimetres short (demo Phy 0.600 → 0.675 at 1e-4, for 0.67
    /// → 0.91 s per sequence).
    pub tolerance: f64,
    /// Frames held fixed by [`crate::refine()`] (the sampler's keyframes: 0 and `t_g`).
    pub fix_keyframes: bool,
    /// With [`ContactConfig::fix_keyframes`], let the refinement move the holding hands of the
    /// grasp keyframe `t_g` (the object's pose there and all of frame 0 stay fixed): the
    /// given grasp is corrected too, which Phy tests like every frame after it. On by
    /// default: the synthetic data's own grasp keyframe has no joint within 5 mm in 6 of the
    /// demo's 40 sequences, and freeing its hands raised the refined demo's Phy from 0.525
    /// to 0.600 (its GE rises 3.23 → 3.57 cm: the hand leaves the reference grasp to touch
    /// the object). Freeing the object there too raised the start jump to 1.1 cm.
    pub free_grasp_frame: bool,
}

impl Default for ContactConfig {
    fn default() -> Self {
        ContactConfig {
            weights: Weights::default(),
            grasp_frame: 49,
            grasp_window: 5,
            contact_distance: 0.02,
            finger_distance: 0.02,
            hold_lift: 0.01,
            hold_turn: 10f64.to_radians(),
            up: [0.0, 0.0, 1.0],
            pad_target: -0.0005,
            tip_distance: 0.0025,
            hold_reach: 0.05,
            pad_probes: 12,
            probe_stride: 4,
            hand_scale: 0.1,
            pca_scale: 0.02,
            iterations: 10,
            tolerance: 1e-4,
            fix_keyframes: true,
            free_grasp_frame: true,
        }
    }
}

fn check(field: &'static str, value: f64, ok: bool, reason: &'static str) -> Result<()> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(Error::Config {
            field,
            value,
            reason,
        })
    }
}

impl ContactConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// [`Error::Config`] naming the first bad field: a NaN, infinite or negative weight, a
    /// non-positive distance or scale, a zero-length up axis, a zero probe count or stride.
    pub fn validate(&self) -> Result<()> {
        let w = &self.weights;
        for (f, v) in [
            ("weights.penetration", w.penetration),
            ("weights.contact", w.contact),
            ("weights.carry", w.carry),
            ("weights.transition", w.transition),
            ("weights.smoothness", w.smoothness),
            ("weights.data", w.data),
            ("weights.object_data", w.object_data),
            ("weights.support", w.support),
            ("weights.tip", w.tip),
        ] {
            check(f, v, v >= 0.0, "must be finite and at least 0")?;
        }
        check(
            "weights.data",
            w.data,
            w.data > 0.0,
            "must be positive (it keeps the problem well posed)",
        )?;
        for (f, v) in [
            ("contact_distance", self.contact_distance),
            ("finger_distance", self.finger_distance),
            ("hold_lift", self.hold_lift),
            ("hold_turn", self.hold_turn),
            ("hand_scale", self.hand_scale),
            ("pca_scale", self.pca_scale),
            ("tip_distance", self.tip_distance),
        ] {
            check(f, v, v > 0.0, "must be finite and positive")?;
        }
        check(
            "hold_reach",
            self.hold_reach,
            (0.0..=1.0).contains(&self.hold_reach),
            "must be finite, at least 0 and at most 1 m",
        )?;
        check(
            "tolerance",
            self.tolerance,
            (0.0..1.0).contains(&self.tolerance),
            "must be finite, at least 0 and below 1",
        )?;
        check(
            "pad_target",
            self.pad_target,
            self.pad_target.abs() < 0.05,
            "must be finite and within 5 cm of the surface",
        )?;
        let up = nalgebra::Vector3::from(self.up);
        check(
            "up",
            up.norm(),
            up.norm() > 1e-9,
            "must be a finite, non-zero vector",
        )?;
        check(
            "pad_probes",
            self.pad_probes as f64,
            self.pad_probes > 0,
            "must be at least 1",
        )?;
        check(
            "probe_stride",
            self.probe_stride as f64,
            self.probe_stride > 0,
            "must be at least 1",
        )?;
        Ok(())
    }
}
