//! Retargeting 21 MANO keypoints per frame to a robot hand (supplementary Sec. D).
//!
//! # The problem
//! Per frame `t` the unknowns are the robot's root pose `world_T_base` (6 DOF) and its joint
//! angles `q_t`. The targets are the MANO keypoints (OpenPose order) scaled about the wrist by
//! [`RetargetConfig::keypoint_scale`] (the Allegro is about 1.6× a human hand). The cost is
//! `½ Σ ‖w · r‖²` over these residuals, each weight a field of [`CostWeights`]:
//!
//! | term | residual | paper intent |
//! |---|---|---|
//! | global | link origin − target keypoint, for every mapped keypoint but the wrist | link positions against keypoints |
//! | local vectors | (p_b − p_a) − (k_b − k_a) for wrist→tip, thumb→tip, tip→tip pairs | keep inter-keypoint vectors |
//! | local angles | unit bone direction − target bone direction (the chord `2 sin(θ/2)` of the angle θ between them) | keep the angles between bones |
//! | wrist position | robot wrist link − MANO wrist | anchor the wrist |
//! | wrist rotation | `log(R*ᵀ R_base)`, R* the hand frame of the MANO wrist and knuckles mapped onto the robot's | SO(3) geodesic on the wrist |
//! | smoothness | first and second differences of `q`, of the root translation and (`log`) of the root rotation | suppress jitter |
//! | joint prior | `q − q_rest` (tiny) | fixes joints that keypoints cannot see |
//!
//! Joint limits are **hard**: every iterate is projected onto the box, and the variables at an
//! active bound are held fixed in the step (projected Levenberg–Marquardt).
//!
//! The MANO wrist rotation enters through the keypoints: MANO's five knuckles are children of
//! the wrist joint only, so the frame they span with the wrist is the MANO global orientation up
//! to a constant rotation. Using that frame makes the calibration between MANO's wrist axes and
//! the robot's base axes automatic (and handedness-correct).
//!
//! # Whole trajectory
//! Smoothness couples only neighbouring frames, so the Gauss–Newton normal equations are banded
//! (half-bandwidth `(k + 1) · n_v − 1` for stencil length `k + 1`, `n_v = 6 + dofs`); they are
//! factorised by banded Cholesky in `O(T n_v³)` per iteration. [`HandRetargeter::streaming`]
//! solves one frame at a time instead, warm-started, with the smoothness terms against the
//! frames already solved (for teleoperation).
//!
//! # The fourth finger
//! The Allegro has three fingers beside the thumb. The paper approximates the missing finger's
//! targets by offsetting the ring keypoints laterally; here the robot's outer finger tracks the
//! MANO ring keypoints moved away from the middle finger by [`RingOffset`] (by default, by as much
//! as makes the knuckle spacing equal the robot's).

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::error::{Error, Result};
use crate::so3;
use crate::tree::KinematicTree;

mod window;

use window::FrameBlock;

/// Distance from a bound (radians or metres) within which a joint pushed outwards is held by
/// the projected Newton step.
const BOUND_EPS: f64 = 1e-4;

/// Keypoints per hand (MANO joints plus fingertips, OpenPose order).
pub const NUM_KEYPOINTS: usize = 21;

/// OpenPose keypoint indices used to build the hand frame: wrist, index, middle and ring
/// knuckles (MCP joints).
pub const FRAME_KEYPOINTS: [usize; 4] = [0, 5, 9, 13];

/// Inter-keypoint vector pairs of the local-alignment cost (wrist→tips, thumb→tips, neighbouring
/// tips).
pub const LOCAL_PAIRS: [(usize, usize); 9] = [
    (0, 4),
    (0, 8),
    (0, 12),
    (0, 16),
    (4, 8),
    (4, 12),
    (4, 16),
    (8, 12),
    (12, 16),
];

/// Bones whose directions the angle cost keeps (thumb, index, middle, ring).
pub const BONES: [(usize, usize); 12] = [
    (1, 2),
    (2, 3),
    (3, 4),
    (5, 6),
    (6, 7),
    (7, 8),
    (9, 10),
    (10, 11),
    (11, 12),
    (13, 14),
    (14, 15),
    (15, 16),
];

/// A robot hand: its kinematic tree and which link tracks which MANO keypoint.
#[derive(Debug, Clone)]
pub struct RobotHand {
    tree: KinematicTree,
    /// `links[k]`: the link that tracks OpenPose keypoint `k`, if any.
    links: [Option<usize>; NUM_KEYPOINTS],
    /// The hand frame (wrist and knuckle links) in the base frame at the rest pose.
    rest_frame: UnitQuaternion<f64>,
    rest_q: Vec<f64>,
    /// Knuckle spacing middle→ring of the robot at rest, metres.
    ring_spacing: f64,
}

impl RobotHand {
    /// Builds a hand from a tree and `(keypoint, link name)` pairs.
    ///
    /// The keypoints of [`FRAME_KEYPOINTS`] must all be mapped; link names are looked up by
    /// name and unknown names are errors.
    pub fn new(tree: KinematicTree, mapping: &[(usize, &str)]) -> Result<Self> {
        let mut links = [None; NUM_KEYPOINTS];
        for &(k, name) in mapping {
            if k >= NUM_KEYPOINTS {
                return Err(Error::ShapeMismatch {
                    what: format!("keypoint index for link `{name}`"),
                    expected: format!("< {NUM_KEYPOINTS}"),
                    got: k.to_string(),
                });
            }
            links[k] = Some(tree.link_index(name)?);
        }
        for k in FRAME_KEYPOINTS {
            if links[k].is_none() {
                return Err(Error::InvalidConfig {
                    field: "mapping",
                    reason: format!(
                        "keypoint {k} (wrist or index/middle/ring knuckle) must map to a link"
                    ),
                });
            }
        }
        let rest_q: Vec<f64> = tree
            .limits()
            .iter()
            .map(|&(lo, hi)| 0.0f64.clamp(lo, hi))
            .collect();
        let poses = tree.link_poses(&rest_q)?;
        let pos = |k: usize| -> Vector3<f64> {
            links[k].map_or(Vector3::zeros(), |l| poses[l].translation.vector)
        };
        let rest_frame = so3::frame_from_directions(&(pos(9) - pos(0)), &(pos(5) - pos(13)))
            .ok_or_else(|| Error::InvalidConfig {
                field: "mapping",
                reason: "the wrist and knuckle links are collinear at the rest pose".into(),
            })?;
        let z = rest_frame * Vector3::z();
        let d = pos(13) - pos(9);
        let ring_spacing = (d - z * z.dot(&d)).norm();
        Ok(Self {
            tree,
            links,
            rest_frame,
            rest_q,
            ring_spacing,
        })
    }

    /// The kinematic tree.
    pub fn tree(&self) -> &KinematicTree {
        &self.tree
    }

    /// The link tracking each OpenPose keypoint.
    pub fn keypoint_links(&self) -> &[Option<usize>; NUM_KEYPOINTS] {
        &self.links
    }

    /// The mapped keypoints, in increasing order.
    pub fn mapped_keypoints(&self) -> Vec<usize> {
        (0..NUM_KEYPOINTS)
            .filter(|&k| self.links[k].is_some())
            .collect()
    }

    /// Joint values at rest: zero clamped into the limits.
    pub fn rest_q(&self) -> &[f64] {
        &self.rest_q
    }

    /// Positions of the mapped links in the world for a root pose and joint values, `None` for
    /// unmapped keypoints.
    pub fn keypoints(
        &self,
        base: &Isometry3<f64>,
        q: &[f64],
    ) -> Result<[Option<Vector3<f64>>; NUM_KEYPOINTS]> {
        let poses = self.tree.link_poses(q)?;
        Ok(std::array::from_fn(|k| {
            self.links[k].map(|l| (base * poses[l]).translation.vector)
        }))
    }
}

/// How the robot's outer (fourth) finger targets are made from the MANO ring finger.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[non_exhaustive]
pub enum RingOffset {
    /// Track the MANO ring keypoints unchanged.
    None,
    /// Move them laterally (away from the middle finger) by this many metres (after scaling).
    Fixed(f64),
    /// Move them laterally just enough that the middle→ring knuckle spacing equals the robot's
    /// (never towards the middle finger).
    MatchRobotSpacing,
}

/// Weights of the cost terms (each multiplies its residual; the cost is `½ Σ ‖w r‖²`).
/// Position residuals are in metres and angular ones in radians, so a weight ratio of 0.02
/// between a rotation and a position term equates 1 rad with 2 cm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CostWeights {
    /// Global alignment: each mapped link against its keypoint (wrist excluded).
    pub global: f64,
    /// Local alignment: inter-keypoint vectors ([`LOCAL_PAIRS`]).
    pub local_vector: f64,
    /// Local alignment: bone directions ([`BONES`]), unit vectors.
    pub local_angle: f64,
    /// Robot wrist link against the MANO wrist.
    pub wrist_position: f64,
    /// Geodesic root rotation against the MANO hand frame, radians.
    pub wrist_rotation: f64,
    /// First difference of the joint angles between frames.
    pub joint_velocity: f64,
    /// Second difference of the joint angles.
    pub joint_acceleration: f64,
    /// First difference of the root translation.
    pub root_velocity: f64,
    /// Second difference of the root translation.
    pub root_acceleration: f64,
    /// First difference of the root rotation (log map).
    pub root_angular_velocity: f64,
    /// Second difference of the root rotation.
    pub root_angular_acceleration: f64,
    /// Pull towards the rest joint values; keep tiny.
    pub joint_prior: f64,
}

impl Default for CostWeights {
    fn default() -> Self {
        Self {
            global: 1.0,
            local_vector: 0.5,
            local_angle: 0.01,
            wrist_position: 1.0,
            wrist_rotation: 0.02,
            joint_velocity: 0.0,
            joint_acceleration: 0.02,
            root_velocity: 0.0,
            root_acceleration: 0.5,
            root_angular_velocity: 0.0,
            root_angular_acceleration: 0.02,
            joint_prior: 1e-3,
        }
    }
}

/// Retargeting settings.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RetargetConfig {
    /// Uniform scale of the keypoints about the wrist (paper: 1.6 for the Allegro).
    pub keypoint_scale: f64,
    /// The fourth-finger targets.
    pub ring_offset: RingOffset,
    /// The cost weights.
    pub weights: CostWeights,
    /// Maximum Levenberg–Marquardt iterations per solve.
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    pub tolerance: f64,
    /// Initial damping `λ` (relative to the diagonal of the normal matrix).
    pub initial_damping: f64,
}

impl Default for RetargetConfig {
    fn default() -> Self {
        Self {
            keypoint_scale: 1.6,
            ring_offset: RingOffset::MatchRobotSpacing,
            weights: CostWeights::default(),
            max_iterations: 100,
            tolerance: 1e-6,
            initial_damping: 1e-3,
        }
    }
}

impl RetargetConfig {
    fn validate(&self) -> Result<()> {
        let w = &self.weights;
        let fields: [(&'static str, f64); 14] = [
            ("keypoint_scale", self.keypoint_scale),
            ("weights.global", w.global),
            ("weights.local_vector", w.local_vector),
            ("weights.local_angle", w.local_angle),
            ("weights.wrist_position", w.wrist_position),
            ("weights.wrist_rotation", w.wrist_rotation),
            ("weights.joint_velocity", w.joint_velocity),
            ("weights.joint_acceleration", w.joint_acceleration),
            ("weights.root_velocity", w.root_velocity),
            ("weights.root_acceleration", w.root_acceleration),
            ("weights.root_angular_velocity", w.root_angular_velocity),
            (
                "weights.root_angular_acceleration",
                w.root_angular_acceleration,
            ),
            ("weights.joint_prior", w.joint_prior),
            ("tolerance", self.tolerance),
        ];
        for (field, v) in fields {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidConfig {
                    field,
                    reason: format!("{v} is not a finite non-negative number"),
                });
            }
        }
        if self.keypoint_scale <= 0.0 {
            return Err(Error::InvalidConfig {
                field: "keypoint_scale",
                reason: "must be positive".into(),
            });
        }
        if !(self.initial_damping.is_finite() && self.initial_damping > 0.0) {
            return Err(Error::InvalidConfig {
                field: "initial_damping",
                reason: format!("{} is not a finite positive number", self.initial_damping),
            });
        }
        if let RingOffset::Fixed(d) = self.ring_offset
            && !d.is_finite()
        {
            return Err(Error::InvalidConfig {
                field: "ring_offset",
                reason: format!("{d} is not finite"),
            });
        }
        if self.max_iterations == 0 {
            return Err(Error::InvalidConfig {
                field: "max_iterations",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// Validated keypoint targets: `T` frames of 21 points (OpenPose order), metres.
#[derive(Debug, Clone, PartialEq)]
pub struct HandTargets {
    frames: Vec<[[f64; 3]; NUM_KEYPOINTS]>,
}

impl HandTargets {
    /// Checks that every value is finite and that there is at least one frame.
    pub fn new(frames: Vec<[[f64; 3]; NUM_KEYPOINTS]>) -> Result<Self> {
        if frames.is_empty() {
            return Err(Error::EmptyTrajectory {
                what: "hand keypoints".into(),
            });
        }
        for (t, f) in frames.iter().enumerate() {
            for (k, p) in f.iter().enumerate() {
                if let Some(c) = p.iter().position(|v| !v.is_finite()) {
                    return Err(Error::NonFinite {
                        what: "hand keypoints".into(),
                        frame: t,
                        index: 3 * k + c,
                    });
                }
            }
        }
        Ok(Self { frames })
    }

    /// From a flat `T × 21 × 3` buffer (for example a `.npy` of MANO `joints21`).
    pub fn from_flat(data: &[f64]) -> Result<Self> {
        let per = NUM_KEYPOINTS * 3;
        if data.is_empty() || !data.len().is_multiple_of(per) {
            return Err(Error::ShapeMismatch {
                what: "hand keypoints".into(),
                expected: format!("T × {NUM_KEYPOINTS} × 3 values (a multiple of {per})"),
                got: format!("{} values", data.len()),
            });
        }
        let frames = data
            .chunks_exact(per)
            .map(|c| std::array::from_fn(|k| [c[3 * k], c[3 * k + 1], c[3 * k + 2]]))
            .collect();
        Self::new(frames)
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Always false: construction rejects empty trajectories.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The frames.
    pub fn frames(&self) -> &[[[f64; 3]; NUM_KEYPOINTS]] {
        &self.frames
    }
}

/// One frame's solved robot state.
#[derive(Debug, Clone, PartialEq)]
pub struct HandState {
    /// `world_T_base`.
    pub base: Isometry3<f64>,
    /// Joint angles in the tree's dof order.
    pub q: Vec<f64>,
}

/// Why a solve stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[non_exhaustive]
pub enum StopReason {
    /// The relative cost decrease fell below the tolerance.
    CostConverged,
    /// The projected gradient vanished.
    GradientConverged,
    /// No damping produced a decrease: a (constrained) minimum to numerical precision.
    NoDecrease,
    /// The iteration budget ran out.
    MaxIterations,
}

/// Convergence information of one solve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SolveReport {
    /// Accepted iterations.
    pub iterations: usize,
    /// Cost at the initial guess of this solve.
    pub initial_cost: f64,
    /// Cost at the solution.
    pub final_cost: f64,
    /// Why it stopped.
    pub stop: StopReason,
    /// True unless the iteration budget ran out.
    pub converged: bool,
}

/// The result of retargeting a trajectory.
#[derive(Debug, Clone)]
pub struct Retargeted {
    /// Joint names in column order of [`Self::joints`].
    pub joint_names: Vec<String>,
    /// `T × dofs` joint angles, radians.
    pub joints: Vec<Vec<f64>>,
    /// `world_T_base` per frame.
    pub base: Vec<Isometry3<f64>>,
    /// `world_T_wrist` of the robot's wrist link (the one mapped to keypoint 0) per frame.
    pub wrist: Vec<Isometry3<f64>>,
    /// The mapped keypoints (OpenPose indices), in column order of [`Self::keypoint_errors`].
    pub mapped_keypoints: Vec<usize>,
    /// The link names tracking them.
    pub mapped_links: Vec<String>,
    /// `T × mapped` distance between each link and its (scaled) target, metres.
    pub keypoint_errors: Vec<Vec<f64>>,
    /// Geodesic angle between the root rotation and the MANO hand frame per frame, radians.
    pub wrist_rotation_errors: Vec<f64>,
    /// One report for a whole-trajectory solve, one per frame in streaming mode.
    pub reports: Vec<SolveReport>,
}

impl Retargeted {
    /// Mean of all keypoint errors, metres.
    pub fn mean_keypoint_error(&self) -> f64 {
        let (s, n) = self
            .keypoint_errors
            .iter()
            .flatten()
            .fold((0.0, 0usize), |(s, n), e| (s + e, n + 1));
        if n == 0 { 0.0 } else { s / n as f64 }
    }

    /// Mean error per mapped keypoint over the frames, metres.
    pub fn mean_error_per_keypoint(&self) -> Vec<f64> {
        let m = self.mapped_keypoints.len();
        let mut s = vec![0.0; m];
        for row in &self.keypoint_errors {
            for (a, b) in s.iter_mut().zip(row) {
                *a += b;
            }
        }
        let t = self.keypoint_errors.len().max(1) as f64;
        s.iter().map(|v| v / t).collect()
    }
}

/// Mean absolute joint jerk `|Δ³q| · fps³`, rad/s³, over frames and joints (0 for < 4 frames).
pub fn mean_joint_jerk(joints: &[Vec<f64>], fps: f64) -> f64 {
    if joints.len() < 4 {
        return 0.0;
    }
    let mut s = 0.0;
    let mut n = 0usize;
    for w in joints.windows(4) {
        for (((a, b), c), d) in w[3].iter().zip(&w[2]).zip(&w[1]).zip(&w[0]) {
            s += (a - 3.0 * b + 3.0 * c - d).abs();
            n += 1;
        }
    }
    s / n.max(1) as f64 * fps.powi(3)
}

/// Per-frame targets after scaling and offsetting.
#[derive(Debug, Clone)]
struct FrameTargets {
    k: [Vector3<f64>; NUM_KEYPOINTS],
    /// Target root rotation.
    rot: UnitQuaternion<f64>,
    /// Target bone directions ([`BONES`]).
    dirs: [Vector3<f64>; BONES.len()],
}

/// The retargeting solver for one robot hand.
#[derive(Debug, Clone)]
pub struct HandRetargeter {
    hand: RobotHand,
    config: RetargetConfig,
    nv: usize,
    pairs: Vec<(usize, usize)>,
    bones: Vec<(usize, usize)>,
    limits: Vec<(f64, f64)>,
}

impl HandRetargeter {
    /// A solver for `hand` with `config` (validated here).
    pub fn new(hand: RobotHand, config: RetargetConfig) -> Result<Self> {
        config.validate()?;
        let mapped = |k: usize| hand.links[k].is_some();
        let pairs = LOCAL_PAIRS
            .iter()
            .copied()
            .filter(|&(a, b)| mapped(a) && mapped(b))
            .collect();
        let bones = BONES
            .iter()
            .copied()
            .filter(|&(a, b)| mapped(a) && mapped(b))
            .collect();
        let nv = 6 + hand.tree.num_dofs();
        let limits = hand.tree.limits();
        Ok(Self {
            hand,
            config,
            nv,
            pairs,
            bones,
            limits,
        })
    }

    /// The robot hand.
    pub fn hand(&self) -> &RobotHand {
        &self.hand
    }

    /// The configuration.
    pub fn config(&self) -> &RetargetConfig {
        &self.config
    }

    fn frame_targets(&self, frame: usize, raw: &[[f64; 3]; NUM_KEYPOINTS]) -> Result<FrameTargets> {
        let s = self.config.keypoint_scale;
        let w = Vector3::from(raw[0]);
        let mut k: [Vector3<f64>; NUM_KEYPOINTS] =
            std::array::from_fn(|i| w + (Vector3::from(raw[i]) - w) * s);
        let frame_rot =
            so3::frame_from_directions(&(k[9] - k[0]), &(k[5] - k[13])).ok_or_else(|| {
                Error::DegenerateKeypoints {
                    what: "hand keypoints".into(),
                    frame,
                }
            })?;
        let z = frame_rot * Vector3::z();
        let lateral = {
            let d = k[13] - k[9];
            d - z * z.dot(&d)
        };
        let offset = match self.config.ring_offset {
            RingOffset::None => 0.0,
            RingOffset::Fixed(d) => d,
            RingOffset::MatchRobotSpacing => (self.hand.ring_spacing - lateral.norm()).max(0.0),
        };
        if offset != 0.0 {
            // Away from the middle finger; fall back to the frame's −y (ring side) if the ring
            // knuckle sits on the middle one.
            let dir = lateral
                .try_normalize(1e-9)
                .unwrap_or_else(|| -(frame_rot * Vector3::y()));
            for kp in k.iter_mut().take(17).skip(13) {
                *kp += dir * offset;
            }
        }
        let rot = frame_rot * self.hand.rest_frame.inverse();
        let dirs = std::array::from_fn(|b| {
            let (a, c) = BONES[b];
            (k[c] - k[a])
                .try_normalize(1e-12)
                .unwrap_or_else(Vector3::zeros)
        });
        Ok(FrameTargets { k, rot, dirs })
    }

    fn initial_state(&self, target: &FrameTargets) -> HandState {
        let q = self.hand.rest_q.clone();
        let mut poses = vec![Isometry3::identity(); self.hand.tree.num_links()];
        self.hand.tree.link_poses_into(&q, &mut poses);
        let wrist_b = self.hand.links[0].map_or(Vector3::zeros(), |l| poses[l].translation.vector);
        let p = target.k[0] - target.rot * wrist_b;
        HandState {
            base: Isometry3::from_parts(Translation3::from(p), target.rot),
            q,
        }
    }

    fn rows(&self) -> usize {
        let mapped = self
            .hand
            .links
            .iter()
            .skip(1)
            .filter(|l| l.is_some())
            .count();
        3 * mapped + 6 + 3 * self.pairs.len() + 3 * self.bones.len() + self.hand.tree.num_dofs()
    }

    /// Residuals and Jacobian of the per-frame terms; with `jacobian == false` only `r`.
    fn eval_frame(
        &self,
        state: &HandState,
        target: &FrameTargets,
        poses: &mut [Isometry3<f64>],
        block: &mut FrameBlock,
        jacobian: bool,
    ) {
        let tree = &self.hand.tree;
        let w = &self.config.weights;
        let nv = self.nv;
        tree.link_poses_into(&state.q, poses);
        let rb = state.base.rotation;
        let tb = state.base.translation.vector;
        // World positions and 3 × nv Jacobians of the mapped links.
        let mut pos = [Vector3::zeros(); NUM_KEYPOINTS];
        let mut jac: Vec<nalgebra::Matrix3xX<f64>> = Vec::new();
        if jacobian {
            jac = vec![nalgebra::Matrix3xX::zeros(nv); NUM_KEYPOINTS];
        }
        for k in 0..NUM_KEYPOINTS {
            let Some(l) = self.hand.links[k] else {
                continue;
            };
            let pb = poses[l].translation.vector;
            let pw = rb * pb + tb;
            pos[k] = pw;
            if jacobian {
                let jk = &mut jac[k];
                jk.fixed_view_mut::<3, 3>(0, 0)
                    .copy_from(&Matrix3::identity());
                jk.fixed_view_mut::<3, 3>(0, 3)
                    .copy_from(&(-so3::hat(&(pw - tb))));
                for &d in tree.dof_chain(l) {
                    let c = rb * tree.point_jacobian_column(poses, d, &pb);
                    jk.fixed_view_mut::<3, 1>(0, 6 + d).copy_from(&c);
                }
            }
        }
        let r = &mut block.r;
        let j = &mut block.j;
        if jacobian {
            j.fill(0.0);
        }
        let mut row = 0;
        let put3 = |row: &mut usize,
                    r: &mut DVector<f64>,
                    j: &mut DMatrix<f64>,
                    res: Vector3<f64>,
                    jm: Option<nalgebra::Matrix3xX<f64>>| {
            r.fixed_rows_mut::<3>(*row).copy_from(&res);
            if let Some(jm) = jm {
                j.view_mut((*row, 0), (3, nv)).copy_from(&jm);
            }
            *row += 3;
        };
        for k in 1..NUM_KEYPOINTS {
            if self.hand.links[k].is_none() {
                continue;
            }
            let res = (pos[k] - target.k[k]) * w.global;
            let jm = jacobian.then(|| &jac[k] * w.global);
            put3(&mut row, r, j, res, jm);
        }
        // Wrist position.
        let res = (pos[0] - target.k[0]) * w.wrist_position;
        let jm = jacobian.then(|| &jac[0] * w.wrist_position);
        put3(&mut row, r, j, res, jm);
        // Wrist rotation: log(R*ᵀ R_base); R_base ← exp(δ) R_base.
        let e = so3::log(&(target.rot.inverse() * rb));
        r.fixed_rows_mut::<3>(row)
            .copy_from(&(e * w.wrist_rotation));
        if jacobian {
            let jr = so3::right_jacobian_inv(&e) * rb.inverse().to_rotation_matrix().matrix();
            j.view_mut((row, 3), (3, 3))
                .copy_from(&(jr * w.wrist_rotation));
        }
        row += 3;
        for &(a, b) in &self.pairs {
            let res = ((pos[b] - pos[a]) - (target.k[b] - target.k[a])) * w.local_vector;
            let jm = jacobian.then(|| (&jac[b] - &jac[a]) * w.local_vector);
            put3(&mut row, r, j, res, jm);
        }
        for &(a, b) in &self.bones {
            let v = pos[b] - pos[a];
            let n = v.norm().max(1e-12);
            let u = v / n;
            let bi = BONES.iter().position(|&x| x == (a, b)).unwrap_or(0);
            let res = (u - target.dirs[bi]) * w.local_angle;
            let jm = jacobian.then(|| {
                let p = (Matrix3::identity() - u * u.transpose()) / n * w.local_angle;
                p * (&jac[b] - &jac[a])
            });
            put3(&mut row, r, j, res, jm);
        }
        for (d, (&q, &q0)) in state.q.iter().zip(&self.hand.rest_q).enumerate() {
            r[row] = (q - q0) * w.joint_prior;
            if jacobian {
                j[(row, 6 + d)] = w.joint_prior;
            }
            row += 1;
        }
        debug_assert_eq!(row, r.len());
    }

    fn all_targets(&self, targets: &HandTargets) -> Result<Vec<FrameTargets>> {
        targets
            .frames()
            .iter()
            .enumerate()
            .map(|(t, f)| self.frame_targets(t, f))
            .collect()
    }

    /// Solves the whole trajectory jointly (banded normal equations).
    ///
    /// # Example
    /// ```
    /// use flowhoi_retarget::{allegro, hand::{HandRetargeter, HandTargets, RetargetConfig}};
    /// let hand = allegro::right()?;
    /// // Targets: the robot's own keypoints at a bent pose, at robot scale.
    /// let q: Vec<f64> = hand.tree().limits().iter().map(|(lo, hi)| 0.3 * lo + 0.7 * hi).collect();
    /// let kp = hand.keypoints(&nalgebra::Isometry3::identity(), &q)?;
    /// let frame: [[f64; 3]; 21] = std::array::from_fn(|k| {
    ///     let p = kp[k].unwrap_or_else(|| kp[16].unwrap_or_default());
    ///     [p.x, p.y, p.z]
    /// });
    /// let config = RetargetConfig { keypoint_scale: 1.0, ..RetargetConfig::default() };
    /// let solver = HandRetargeter::new(hand, config)?;
    /// let out = solver.solve_trajectory(&HandTargets::new(vec![frame; 3])?)?;
    /// assert!(out.mean_keypoint_error() < 1e-3);
    /// # Ok::<(), flowhoi_retarget::Error>(())
    /// ```
    pub fn solve_trajectory(&self, targets: &HandTargets) -> Result<Retargeted> {
        let ft = self.all_targets(targets)?;
        // Initial guess per frame: the rest pose placed on the MANO wrist frame. (A streaming
        // pass as the initial guess was tried and is slower overall: its causal lag must be
        // undone by many small joint iterations.)
        let mut states: Vec<HandState> = ft.iter().map(|t| self.initial_state(t)).collect();
        let report = self.solve_window(&mut states, &ft, 0);
        Ok(self.package(&states, &ft, vec![report]))
    }

    /// Solves frame by frame, each warm-started from the previous solution and smoothed only
    /// against the frames already solved (streaming / teleoperation mode).
    pub fn solve_streaming(&self, targets: &HandTargets) -> Result<Retargeted> {
        let mut stream = self.streaming();
        let ft = self.all_targets(targets)?;
        let mut states = Vec::with_capacity(ft.len());
        let mut reports = Vec::with_capacity(ft.len());
        for target in &ft {
            let (state, report) = stream.step_targets(target.clone());
            states.push(state);
            reports.push(report);
        }
        Ok(self.package(&states, &ft, reports))
    }

    /// A streaming solver that takes one frame at a time.
    pub fn streaming(&self) -> StreamingRetargeter<'_> {
        StreamingRetargeter {
            solver: self,
            history: Vec::new(),
            frames: 0,
            iterations: 0,
        }
    }

    fn package(
        &self,
        states: &[HandState],
        targets: &[FrameTargets],
        reports: Vec<SolveReport>,
    ) -> Retargeted {
        let tree = &self.hand.tree;
        let mapped = self.hand.mapped_keypoints();
        let mut poses = vec![Isometry3::identity(); tree.num_links()];
        let mut keypoint_errors = Vec::with_capacity(states.len());
        let mut wrist = Vec::with_capacity(states.len());
        let mut rot_err = Vec::with_capacity(states.len());
        for (s, t) in states.iter().zip(targets) {
            tree.link_poses_into(&s.q, &mut poses);
            keypoint_errors.push(
                mapped
                    .iter()
                    .map(|&k| {
                        let l = self.hand.links[k].unwrap_or(0);
                        ((s.base * poses[l]).translation.vector - t.k[k]).norm()
                    })
                    .collect(),
            );
            let wl = self.hand.links[0].unwrap_or(0);
            wrist.push(s.base * poses[wl]);
            rot_err.push(so3::geodesic(&s.base.rotation, &t.rot));
        }
        let names: Vec<String> = tree.link_names().map(str::to_string).collect();
        Retargeted {
            joint_names: tree.dof_names(),
            joints: states.iter().map(|s| s.q.clone()).collect(),
            base: states.iter().map(|s| s.base).collect(),
            wrist,
            mapped_links: mapped
                .iter()
                .map(|&k| names[self.hand.links[k].unwrap_or(0)].clone())
                .collect(),
            mapped_keypoints: mapped,
            keypoint_errors,
            wrist_rotation_errors: rot_err,
            reports,
        }
    }
}

/// Frame-at-a-time retargeting (see [`HandRetargeter::streaming`]).
#[derive(Debug)]
pub struct StreamingRetargeter<'a> {
    solver: &'a HandRetargeter,
    /// The last (up to two) solved frames with their targets.
    history: Vec<(HandState, FrameTargets)>,
    frames: usize,
    iterations: usize,
}

impl StreamingRetargeter<'_> {
    /// Solves the next frame from its 21 keypoints.
    pub fn step(
        &mut self,
        keypoints: &[[f64; 3]; NUM_KEYPOINTS],
    ) -> Result<(HandState, SolveReport)> {
        let checked = HandTargets::new(vec![*keypoints]).map_err(|e| match e {
            Error::NonFinite { what, index, .. } => Error::NonFinite {
                what,
                frame: self.frames,
                index,
            },
            other => other,
        })?;
        let target = self.solver.frame_targets(self.frames, &checked.frames[0])?;
        Ok(self.step_targets(target))
    }

    fn step_targets(&mut self, target: FrameTargets) -> (HandState, SolveReport) {
        let init = match self.history.last() {
            Some((prev, prev_t)) => {
                // Carry the previous solution, moved rigidly with the wrist target.
                let delta_rot = target.rot * prev_t.rot.inverse();
                let rot = delta_rot * prev.base.rotation;
                let p = prev.base.translation.vector + (target.k[0] - prev_t.k[0]);
                HandState {
                    base: Isometry3::from_parts(Translation3::from(p), rot),
                    q: prev.q.clone(),
                }
            }
            None => self.solver.initial_state(&target),
        };
        let mut states: Vec<HandState> = self.history.iter().map(|(s, _)| s.clone()).collect();
        let mut targets: Vec<FrameTargets> = self.history.iter().map(|(_, t)| t.clone()).collect();
        let n_fixed = states.len();
        states.push(init);
        targets.push(target.clone());
        let report = self.solver.solve_window(&mut states, &targets, n_fixed);
        let state = states
            .pop()
            .unwrap_or_else(|| self.solver.initial_state(&target));
        self.history.push((state.clone(), target));
        if self.history.len() > 2 {
            self.history.remove(0);
        }
        self.frames += 1;
        self.iterations += report.iterations;
        (state, report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::allegro;

    fn perturbed(state: &HandState, i: usize, h: f64) -> HandState {
        let mut s = state.clone();
        if i < 3 {
            s.base.translation.vector[i] += h;
        } else if i < 6 {
            let mut w = Vector3::zeros();
            w[i - 3] = h;
            s.base.rotation = so3::exp(&w) * s.base.rotation;
        } else {
            s.q[i - 6] += h;
        }
        s
    }

    #[test]
    fn frame_jacobian_matches_finite_differences() {
        let hand = allegro::right().unwrap();
        let targets =
            crate::synthetic::embedded_open_to_fist(flowhoi_hoi_repr::Hand::Right, 5).unwrap();
        let solver = HandRetargeter::new(hand, RetargetConfig::default()).unwrap();
        let ft = solver.frame_targets(3, &targets.frames()[3]).unwrap();
        let mut state = solver.initial_state(&ft);
        for (d, q) in state.q.iter_mut().enumerate() {
            *q += 0.3 + 0.05 * d as f64;
        }
        state.base.rotation = so3::exp(&Vector3::new(0.2, -0.3, 0.1)) * state.base.rotation;
        let rows = solver.rows();
        let nv = solver.nv;
        let mut poses = vec![Isometry3::identity(); solver.hand.tree.num_links()];
        let mut b = FrameBlock::zeros(rows, nv);
        solver.eval_frame(&state, &ft, &mut poses, &mut b, true);
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for i in 0..nv {
            let mut bp = b.clone();
            let mut bm = b.clone();
            solver.eval_frame(&perturbed(&state, i, h), &ft, &mut poses, &mut bp, false);
            solver.eval_frame(&perturbed(&state, i, -h), &ft, &mut poses, &mut bm, false);
            for r in 0..rows {
                let fd = (bp.r[r] - bm.r[r]) / (2.0 * h);
                let err = (fd - b.j[(r, i)]).abs();
                if err > 1e-6 {
                    println!("row {r} var {i}: fd {fd} analytic {}", b.j[(r, i)]);
                }
                worst = worst.max(err);
            }
        }
        assert!(worst < 1e-6, "worst Jacobian error {worst}");
    }
}
