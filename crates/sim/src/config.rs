//! Every constant of the simulation, with its default, its unit and its allowed range.
//!
//! [`SimConfig::validate`] checks each value and names the field it refuses, so a config read
//! from a file (it is `serde`-compatible: TOML or JSON) fails before any simulation starts.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The physical world.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldConfig {
    /// Gravity, m/s², along −z (the 117-D frames and GRAB are z-up). Default 9.81; `[0, 100]`.
    pub gravity: f64,
    /// Physics rate, Hz, rounded to a whole number of steps per frame of the sequence.
    /// Default 240 (12 steps per 20 Hz frame); `[60, 10000]`.
    pub physics_hz: f64,
    /// Solver iterations (rapier's soft-TGS substeps) per physics step. Default 8: at 4, a
    /// cube pinched with 1.5x the friction it needs crept down 8 mm/s (friction not
    /// converged); at 8 it stays (`tests/physics.rs`). `1..=64`.
    pub solver_iterations: usize,
    /// Friction of the ground and the table. Default 0.5; `[0, 10]`.
    pub support_friction: f64,
    /// A support under the object higher than this above `z = 0` is a table (a finite box
    /// of [`Self::table_half_extent`] centred under the object, on the ground); lower, the
    /// ground itself is moved to the support height. Default 0.05 m; `[0, 10]`.
    pub table_min_height: f64,
    /// Half extents of the table top in x and y, m. Default `[0.6, 0.4]`; each `(0, 100]`.
    pub table_half_extent: [f64; 2],
    /// Whether the robot collides with the table and the ground. Default true.
    pub robot_touches_support: bool,
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            gravity: 9.81,
            physics_hz: 240.0,
            solver_iterations: 8,
            support_friction: 0.5,
            table_min_height: 0.05,
            table_half_extent: [0.6, 0.4],
            robot_touches_support: true,
        }
    }
}

/// How the object's collision shape is built from its mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum ObjectShape {
    /// Parry's VHACD convex decomposition (concave objects, such as a mug's handle, keep their
    /// shape). The default.
    ConvexDecomposition,
    /// One convex hull of the vertices (fast; fills every concavity).
    ConvexHull,
}

/// The manipulated object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObjectConfig {
    /// Density, kg/m³, of the solid the mesh encloses (its convex parts' volume). Default 400
    /// (a 0.25 L mug body weighs 0.1 kg; household objects of GRAB weigh 0.05–0.5 kg);
    /// `[10, 20000]`.
    pub density: f64,
    /// Friction coefficient. Default 0.9 (rapier averages it with the other body's); `[0, 10]`.
    pub friction: f64,
    /// Restitution. Default 0 (no bounce); `[0, 1]`.
    pub restitution: f64,
    /// The collision shape.
    pub shape: ObjectShape,
    /// VHACD voxel resolution. Default 48; `8..=256`.
    pub vhacd_resolution: u32,
}

impl Default for ObjectConfig {
    fn default() -> Self {
        ObjectConfig {
            density: 400.0,
            friction: 0.9,
            restitution: 0.0,
            shape: ObjectShape::ConvexDecomposition,
            vhacd_resolution: 48,
        }
    }
}

/// The robot hand's joint controller and surface.
///
/// Each of the 16 joints is a PD drive toward the interpolated retargeted angle, with the
/// interpolated joint velocity as the velocity target: `τ = k (q* − q) + d (q̇* − q̇)`, clamped
/// to `±max_torque` (rapier's implicit, force-based joint motor). The defaults follow the
/// real Allegro hand: its motors give about 0.7 N·m at the joint (Wonik's datasheet), the
/// URDF's `effort = 10` is a placeholder; a stiffness of 3 N·m/rad and damping 0.1 N·m·s/rad
/// are the gains IsaacGym's and DexTrack's Allegro environments use, critically damped for
/// the finger's ~4e-4 kg·m² about its base joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    /// Joint stiffness, N·m/rad. Default 3; `(0, 1e4]`.
    pub stiffness: f64,
    /// Joint damping, N·m·s/rad. Default 0.1; `[0, 1e3]`.
    pub damping: f64,
    /// Torque bound of each joint motor, N·m. Default 0.7; `(0, 1e3]`.
    pub max_torque: f64,
    /// Friction of the robot's links. Default 1.0 (rubber fingertips); `[0, 10]`.
    pub friction: f64,
    /// The smallest principal moment of inertia of a link, kg·m². The URDF gives the
    /// proximal links (`link_0.0`, `link_12.0`) about 1e-6 kg·m², next to 8e-5 for the link
    /// they carry; an iterative solver does not converge on a chain with that ratio (the
    /// index finger then missed its targets by 0.4 rad). Raising the floor to 1e-5 is what
    /// the real hand's gearbox does anyway (a motor's reflected inertia, MuJoCo's
    /// `armature`). Default 1e-5; `[0, 1e-2]`.
    pub min_inertia: f64,
    /// The grip bias, rad: while the reference hand touches the object, the targets of the
    /// flexion joints ([`crate::RobotModel::flexion`]) are moved this far toward closing
    /// (ramped in and out over 4 frames), so a finger stopped by the surface presses on it
    /// with `stiffness × grip_offset` more (0.3 N·m by default). Kinematic retargeting puts
    /// the fingers *on* the surface, where a PD drive pushes with no force at all;
    /// DexTrack's learned residuals close the grasp the same way. 0 turns it off. Default
    /// 0.1 (0, 0.1 and 0.25 gave the same SR on a sample of the synthetic data; 0.1 the longest HT);
    /// `[0, 1]`.
    pub grip_offset: f64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            stiffness: 3.0,
            damping: 0.1,
            max_torque: 0.7,
            friction: 1.0,
            min_inertia: 1e-5,
            grip_offset: 0.1,
        }
    }
}

/// What makes a trial a success.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum SuccessRule {
    /// The paper's SR (supplementary, "Evaluation Metrics"): at some frame the object is more
    /// than [`ProtocolConfig::lift_height`] above its resting height while touching the hand.
    Lift,
    /// [`SuccessRule::Lift`] in a frame where the object is also *held* (HT's condition:
    /// touching the hand, off the table and the ground, moving in the holding wrist's frame
    /// slower than [`ProtocolConfig::slip_speed`]). The paper's rule also counts an object
    /// that a squeezing hand flings upward while a link still grazes it; this one does not.
    LiftHeld,
    /// The supplementary's episode rule: through the reference's carry window (the frames
    /// after the transition where the reference object is off its support) the simulated
    /// object stays within [`ProtocolConfig::target_tolerance`] of the reference position and
    /// in contact with the hand.
    Track,
}

/// The evaluation protocol.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProtocolConfig {
    /// The success rule. Default [`SuccessRule::Lift`] (the paper's SR).
    pub rule: SuccessRule,
    /// Lift for success, m. Default 0.05; `(0, 10]`.
    pub lift_height: f64,
    /// Distance to the reference object position for [`SuccessRule::Track`], m. Default 0.05;
    /// `(0, 10]`.
    pub target_tolerance: f64,
    /// A frame counts as held when the object touches the hand, touches neither table nor
    /// ground, is at least this high above its resting height (m; default 0.01, `[0, 10]`) ...
    pub hold_min_lift: f64,
    /// ... and moves in the holding wrist's frame slower than this (m/s; the slip rate; default
    /// 0.1, i.e. 5 mm per 20 Hz frame; `(0, 100]`). HT is the number of held frames over the
    /// frame rate.
    pub slip_speed: f64,
    /// Trials per sequence. Default 10 (the paper's); `1..=1000`.
    pub trials: usize,
    /// The seed of the domain randomisation.
    pub seed: u64,
    /// An object faster than this (m/s) or further than 2 m from where it started has blown up:
    /// the trial fails with [`crate::FailureCause::Blowup`]. Default 20; `(0, 1e4]`.
    pub blowup_speed: f64,
    /// Hold the object still (kinematic, at its frame-0 pose) until the grasp frame `t_g`,
    /// then release it to the dynamics: SR then measures the grasp and the manipulation, as
    /// grasp benchmarks do (they start from the grasp pose), not whether the robot's bigger
    /// fingers knock the object over on the way in. Off: the approach is simulated too
    /// (`docs/simulation.md` gives SR both ways). Default true.
    pub fix_object_until_grasp: bool,
}

impl Default for ProtocolConfig {
    fn default() -> Self {
        ProtocolConfig {
            rule: SuccessRule::Lift,
            lift_height: 0.05,
            target_tolerance: 0.05,
            hold_min_lift: 0.01,
            slip_speed: 0.1,
            trials: 10,
            seed: 0,
            blowup_speed: 20.0,
            fix_object_until_grasp: true,
        }
    }
}

/// Domain randomisation, drawn per trial (the paper's list: friction, object and hand masses,
/// joint stiffness and damping, observation and action noise). Scales are uniform in
/// `[lo, hi]`; noises are zero-mean Gaussian per joint and physics step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Randomization {
    /// Off: every trial uses the nominal values (and the trials are identical).
    pub enabled: bool,
    /// Friction scale (object, robot and support alike). Default `[0.8, 1.2]`.
    pub friction: [f64; 2],
    /// Object mass scale. Default `[0.8, 1.2]`.
    pub object_mass: [f64; 2],
    /// Robot link mass scale. Default `[0.9, 1.1]`.
    pub hand_mass: [f64; 2],
    /// Joint stiffness scale. Default `[0.8, 1.2]`.
    pub stiffness: [f64; 2],
    /// Joint damping scale. Default `[0.8, 1.2]`.
    pub damping: [f64; 2],
    /// Standard deviation of the joint-angle observation noise, rad. Default 0.005.
    pub observation_noise: f64,
    /// Standard deviation of the joint-target action noise, rad. Default 0.01.
    pub action_noise: f64,
}

impl Default for Randomization {
    fn default() -> Self {
        Randomization {
            enabled: true,
            friction: [0.8, 1.2],
            object_mass: [0.8, 1.2],
            hand_mass: [0.9, 1.1],
            stiffness: [0.8, 1.2],
            damping: [0.8, 1.2],
            observation_noise: 0.005,
            action_noise: 0.01,
        }
    }
}

/// Everything the simulation reads.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// The world.
    pub world: WorldConfig,
    /// The object.
    pub object: ObjectConfig,
    /// The robot.
    pub robot: RobotConfig,
    /// The protocol.
    pub protocol: ProtocolConfig,
    /// The domain randomisation.
    pub randomization: Randomization,
}

pub(crate) fn check(field: &str, value: f64, lo: f64, hi: f64, open_lo: bool) -> Result<()> {
    let ok = value.is_finite() && value <= hi && if open_lo { value > lo } else { value >= lo };
    if ok {
        Ok(())
    } else {
        let l = if open_lo { "(" } else { "[" };
        Err(Error::Config {
            field: field.into(),
            value,
            reason: format!("must be finite and in {l}{lo}, {hi}]"),
        })
    }
}

fn check_range(field: &str, r: [f64; 2], lo: f64, hi: f64) -> Result<()> {
    check(&format!("{field}[0]"), r[0], lo, hi, true)?;
    check(&format!("{field}[1]"), r[1], lo, hi, true)?;
    if r[0] > r[1] {
        return Err(Error::Config {
            field: field.into(),
            value: r[0],
            reason: format!("lower bound above the upper bound {}", r[1]),
        });
    }
    Ok(())
}

impl SimConfig {
    /// Checks every value against its documented range.
    ///
    /// # Errors
    /// [`Error::Config`] naming the first field out of range or not finite.
    pub fn validate(&self) -> Result<()> {
        let w = &self.world;
        check("world.gravity", w.gravity, 0.0, 100.0, false)?;
        check("world.physics_hz", w.physics_hz, 60.0, 10_000.0, false)?;
        check(
            "world.solver_iterations",
            w.solver_iterations as f64,
            1.0,
            64.0,
            false,
        )?;
        check(
            "world.support_friction",
            w.support_friction,
            0.0,
            10.0,
            false,
        )?;
        check(
            "world.table_min_height",
            w.table_min_height,
            0.0,
            10.0,
            false,
        )?;
        check(
            "world.table_half_extent[0]",
            w.table_half_extent[0],
            0.0,
            100.0,
            true,
        )?;
        check(
            "world.table_half_extent[1]",
            w.table_half_extent[1],
            0.0,
            100.0,
            true,
        )?;
        let o = &self.object;
        check("object.density", o.density, 10.0, 20_000.0, false)?;
        check("object.friction", o.friction, 0.0, 10.0, false)?;
        check("object.restitution", o.restitution, 0.0, 1.0, false)?;
        check(
            "object.vhacd_resolution",
            f64::from(o.vhacd_resolution),
            8.0,
            256.0,
            false,
        )?;
        let r = &self.robot;
        check("robot.stiffness", r.stiffness, 0.0, 1e4, true)?;
        check("robot.damping", r.damping, 0.0, 1e3, false)?;
        check("robot.max_torque", r.max_torque, 0.0, 1e3, true)?;
        check("robot.friction", r.friction, 0.0, 10.0, false)?;
        check("robot.min_inertia", r.min_inertia, 0.0, 1e-2, false)?;
        check("robot.grip_offset", r.grip_offset, 0.0, 1.0, false)?;
        let p = &self.protocol;
        check("protocol.lift_height", p.lift_height, 0.0, 10.0, true)?;
        check(
            "protocol.target_tolerance",
            p.target_tolerance,
            0.0,
            10.0,
            true,
        )?;
        check("protocol.hold_min_lift", p.hold_min_lift, 0.0, 10.0, false)?;
        check("protocol.slip_speed", p.slip_speed, 0.0, 100.0, true)?;
        check("protocol.trials", p.trials as f64, 1.0, 1000.0, false)?;
        check("protocol.blowup_speed", p.blowup_speed, 0.0, 1e4, true)?;
        let d = &self.randomization;
        check_range("randomization.friction", d.friction, 0.0, 10.0)?;
        check_range("randomization.object_mass", d.object_mass, 0.0, 10.0)?;
        check_range("randomization.hand_mass", d.hand_mass, 0.0, 10.0)?;
        check_range("randomization.stiffness", d.stiffness, 0.0, 10.0)?;
        check_range("randomization.damping", d.damping, 0.0, 10.0)?;
        check(
            "randomization.observation_noise",
            d.observation_noise,
            0.0,
            1.0,
            false,
        )?;
        check(
            "randomization.action_noise",
            d.action_noise,
            0.0,
            1.0,
            false,
        )?;
        Ok(())
    }
}
