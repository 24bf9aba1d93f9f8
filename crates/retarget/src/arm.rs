//! 7-DOF arm inverse kinematics for the wrist pose (supplementary Sec. E: the MANO wrist pose is
//! the end-effector target of a Franka arm carrying the Allegro hand).
//!
//! [`PANDA_URDF`] is a kinematic model of the Franka Emika Panda written here from its published
//! modified Denavit–Hartenberg parameters and joint limits (Franka Control Interface
//! documentation: `d1 = 0.333`, `d3 = 0.316`, `a4 = 0.0825`, `a5 = −0.0825`, `d5 = 0.384`,
//! `a7 = 0.088`, flange `d = 0.107`, metres). Each joint's URDF origin is
//! `rpy = (α_{i−1}, 0, 0)`, `xyz = (a_{i−1}, −d_i sin α_{i−1}, d_i cos α_{i−1})`. A user's own
//! URDF loads through [`ArmIk::new`].
//!
//! The solver is projected Levenberg–Marquardt on position and SO(3) log-map residuals, with the
//! joint limits as hard bounds and a small posture term towards the seed that picks a solution
//! in the redundant 7th dimension. Trajectories are solved warm-started frame to frame.

use nalgebra::{DMatrix, DVector, Isometry3, Vector3};
use serde::Serialize;

use crate::error::{Error, Result};
use crate::lm;
use crate::so3;
use crate::tree::KinematicTree;

/// Franka Emika Panda arm (links `panda_link0` … `panda_link8`, flange at `panda_link8`).
pub const PANDA_URDF: &str = r#"<?xml version="1.0"?>
<robot name="panda">
  <link name="panda_link0"/>
  <link name="panda_link1"/>
  <link name="panda_link2"/>
  <link name="panda_link3"/>
  <link name="panda_link4"/>
  <link name="panda_link5"/>
  <link name="panda_link6"/>
  <link name="panda_link7"/>
  <link name="panda_link8"/>
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/><child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/><child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/><child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/><child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/><child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/><child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/><child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint8" type="fixed">
    <parent link="panda_link7"/><child link="panda_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>
</robot>
"#;

/// Arm IK settings.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ArmConfig {
    /// Weight of the position residual (metres).
    pub position_weight: f64,
    /// Weight of the rotation residual (radians).
    pub rotation_weight: f64,
    /// Weight of the pull towards the seed (redundancy resolution); keep small.
    pub posture_weight: f64,
    /// Iterations per attempt.
    pub max_iterations: usize,
    /// Success when the position error is below this (metres) …
    pub position_tolerance: f64,
    /// … and the rotation error below this (radians).
    pub rotation_tolerance: f64,
    /// Extra deterministic seeds tried when the first attempt misses the tolerances.
    pub restarts: usize,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            position_weight: 1.0,
            rotation_weight: 0.3,
            posture_weight: 1e-4,
            max_iterations: 100,
            position_tolerance: 1e-5,
            rotation_tolerance: 1e-4,
            restarts: 8,
        }
    }
}

/// One IK solution.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ArmSolution {
    /// Joint angles in the tree's dof order.
    pub q: Vec<f64>,
    /// Position error at the solution, metres.
    pub position_error: f64,
    /// Geodesic rotation error, radians.
    pub rotation_error: f64,
    /// Iterations used (all attempts).
    pub iterations: usize,
    /// Both errors within tolerance.
    pub converged: bool,
}

/// Inverse kinematics for one end-effector frame of an arm.
#[derive(Debug, Clone)]
pub struct ArmIk {
    tree: KinematicTree,
    ee: usize,
    /// `ee_T_tool`: the frame whose pose is the target (for example the hand base on the
    /// flange).
    tool: Isometry3<f64>,
    limits: Vec<(f64, f64)>,
    config: ArmConfig,
}

impl ArmIk {
    /// The Franka Panda ([`PANDA_URDF`]) with its flange `panda_link8` as end effector and
    /// `tool` mounted on it.
    pub fn panda(tool: Isometry3<f64>, config: ArmConfig) -> Result<Self> {
        let tree = KinematicTree::from_urdf_str(PANDA_URDF, None)?;
        Self::new(tree, "panda_link8", tool, config)
    }

    /// IK for link `ee_link` of `tree`, targeting the frame `ee_T_tool`.
    pub fn new(
        tree: KinematicTree,
        ee_link: &str,
        tool: Isometry3<f64>,
        config: ArmConfig,
    ) -> Result<Self> {
        let ee = tree.link_index(ee_link)?;
        for (field, v) in [
            ("position_weight", config.position_weight),
            ("rotation_weight", config.rotation_weight),
            ("posture_weight", config.posture_weight),
            ("position_tolerance", config.position_tolerance),
            ("rotation_tolerance", config.rotation_tolerance),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidConfig {
                    field,
                    reason: format!("{v} is not a finite non-negative number"),
                });
            }
        }
        let limits = tree.limits();
        Ok(Self {
            tree,
            ee,
            tool,
            limits,
            config,
        })
    }

    /// The arm's tree.
    pub fn tree(&self) -> &KinematicTree {
        &self.tree
    }

    /// `base_T_tool` at joint values `q`.
    pub fn forward(&self, q: &[f64]) -> Result<Isometry3<f64>> {
        Ok(self.tree.link_poses(q)?[self.ee] * self.tool)
    }

    fn check_target(target: &Isometry3<f64>, frame: usize) -> Result<()> {
        let vals = target
            .translation
            .vector
            .iter()
            .chain(target.rotation.coords.iter());
        if let Some(i) = vals.clone().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: "arm target pose".into(),
                frame,
                index: i,
            });
        }
        Ok(())
    }

    /// Solves for `base_T_tool = target`, starting from `seed` (clamped into the limits).
    pub fn solve(&self, target: &Isometry3<f64>, seed: &[f64]) -> Result<ArmSolution> {
        Self::check_target(target, 0)?;
        self.tree.link_poses(seed)?; // validates the seed's size and values
        let mut best = self.attempt(target, seed);
        let mut iterations = best.iterations;
        let n = self.tree.num_dofs();
        for r in 0..self.config.restarts {
            if best.converged {
                break;
            }
            // Deterministic spread over the joint box (golden-ratio sequence per joint).
            let s: Vec<f64> = (0..n)
                .map(|d| {
                    let (lo, hi) = self.limits[d];
                    let (lo, hi) = (lo.max(-3.0), hi.min(3.0));
                    let u = ((r + 1) as f64 * 0.618_033_988_75 + d as f64 * 0.414_213_562).fract();
                    lo + (hi - lo) * (0.1 + 0.8 * u)
                })
                .collect();
            let cand = self.attempt(target, &s);
            iterations += cand.iterations;
            let score = |a: &ArmSolution| a.position_error + 0.1 * a.rotation_error;
            if cand.converged || score(&cand) < score(&best) {
                best = cand;
            }
        }
        best.iterations = iterations;
        Ok(best)
    }

    /// Solves a pose trajectory, each frame warm-started from the previous solution.
    pub fn solve_trajectory(
        &self,
        targets: &[Isometry3<f64>],
        seed: &[f64],
    ) -> Result<Vec<ArmSolution>> {
        if targets.is_empty() {
            return Err(Error::EmptyTrajectory {
                what: "arm targets".into(),
            });
        }
        for (t, target) in targets.iter().enumerate() {
            Self::check_target(target, t)?;
        }
        let mut out: Vec<ArmSolution> = Vec::with_capacity(targets.len());
        let mut prev = seed.to_vec();
        for target in targets {
            let sol = self.solve(target, &prev)?;
            prev.clone_from(&sol.q);
            out.push(sol);
        }
        Ok(out)
    }

    fn errors(&self, target: &Isometry3<f64>, pose: &Isometry3<f64>) -> (f64, f64) {
        (
            (pose.translation.vector - target.translation.vector).norm(),
            so3::geodesic(&pose.rotation, &target.rotation),
        )
    }

    fn attempt(&self, target: &Isometry3<f64>, seed: &[f64]) -> ArmSolution {
        let c = &self.config;
        let seed: Vec<f64> = seed
            .iter()
            .zip(&self.limits)
            .map(|(v, &(lo, hi))| v.clamp(lo, hi))
            .collect();
        let mut problem = ArmProblem {
            ik: self,
            target,
            poses: vec![Isometry3::identity(); self.tree.num_links()],
            current: Point::default(),
            trial: Point::default(),
            seed,
        };
        problem.current = problem.eval(problem.seed.clone());
        let options = lm::Options {
            initial_damping: 1e-3,
            max_iterations: c.max_iterations,
            damping: lm::Damping::Fixed,
            held: lm::HeldStep::Zero,
            relative_tolerance: 0.0,
            absolute_tolerance: 1e-18,
        };
        let outcome = lm::minimize(&mut problem, &options);
        let (position_error, rotation_error) = self.errors(target, &problem.current.pose);
        ArmSolution {
            converged: position_error <= c.position_tolerance
                && rotation_error <= c.rotation_tolerance,
            q: problem.current.q,
            position_error,
            rotation_error,
            iterations: outcome.iterations,
        }
    }
}

/// A point of an IK solve: joint values, weighted residuals `[position, rotation, posture]`,
/// their Jacobian and the tool pose.
#[derive(Debug, Clone, Default)]
struct Point {
    q: Vec<f64>,
    r: DVector<f64>,
    j: DMatrix<f64>,
    pose: Isometry3<f64>,
}

/// One IK solve as a least-squares problem for [`lm::minimize`]: dense normal equations, the
/// joint limits as bounds, held joints stay put, and it is done when both errors are a tenth
/// of their tolerances.
struct ArmProblem<'a> {
    ik: &'a ArmIk,
    target: &'a Isometry3<f64>,
    seed: Vec<f64>,
    poses: Vec<Isometry3<f64>>,
    current: Point,
    trial: Point,
}

impl ArmProblem<'_> {
    fn eval(&mut self, q: Vec<f64>) -> Point {
        let (ik, c, target) = (self.ik, &self.ik.config, self.target);
        let n = ik.tree.num_dofs();
        ik.tree.link_poses_into(&q, &mut self.poses);
        let poses = &self.poses;
        let pose = poses[ik.ee] * ik.tool;
        let p = pose.translation.vector;
        let e = so3::log(&(target.rotation.inverse() * pose.rotation));
        let mut r = DVector::zeros(6 + n);
        r.fixed_rows_mut::<3>(0)
            .copy_from(&((p - target.translation.vector) * c.position_weight));
        r.fixed_rows_mut::<3>(3).copy_from(&(e * c.rotation_weight));
        for d in 0..n {
            r[6 + d] = (q[d] - self.seed[d]) * c.posture_weight;
        }
        let mut j = DMatrix::zeros(6 + n, n);
        let jr =
            so3::right_jacobian_inv(&e) * pose.rotation.inverse().to_rotation_matrix().matrix();
        for &d in ik.tree.dof_chain(ik.ee) {
            let lin = ik.tree.point_jacobian_column(poses, d, &p);
            let ang: Vector3<f64> = jr * ik.tree.angular_jacobian_column(poses, d);
            j.fixed_view_mut::<3, 1>(0, d)
                .copy_from(&(lin * c.position_weight));
            j.fixed_view_mut::<3, 1>(3, d)
                .copy_from(&(ang * c.rotation_weight));
        }
        for d in 0..n {
            j[(6 + d, d)] = c.posture_weight;
        }
        Point { q, r, j, pose }
    }
}

impl lm::Problem for ArmProblem<'_> {
    type Matrix = lm::Dense;

    fn dim(&self) -> usize {
        self.ik.tree.num_dofs()
    }

    fn cost(&self) -> f64 {
        0.5 * self.current.r.norm_squared()
    }

    fn new_matrix(&self) -> lm::Dense {
        lm::Dense::zeros(self.dim())
    }

    fn normal_equations(&mut self, h: &mut lm::Dense, g: &mut [f64]) {
        let Point { r, j, .. } = &self.current;
        h.a = j.tr_mul(j);
        g.copy_from_slice(j.tr_mul(r).as_slice());
    }

    fn held(&self, d: usize, gd: f64) -> bool {
        let (lo, hi) = self.ik.limits[d];
        let q = self.current.q[d];
        (q <= lo + 1e-12 && gd > 0.0) || (q >= hi - 1e-12 && gd < 0.0)
    }

    fn satisfied(&self, _: f64) -> bool {
        let c = &self.ik.config;
        let (pe, re) = self.ik.errors(self.target, &self.current.pose);
        pe < c.position_tolerance * 0.1 && re < c.rotation_tolerance * 0.1
    }

    fn try_step(&mut self, step: &[f64]) -> f64 {
        let trial: Vec<f64> = (0..step.len())
            .map(|d| {
                let (lo, hi) = self.ik.limits[d];
                (self.current.q[d] + step[d]).clamp(lo, hi)
            })
            .collect();
        self.trial = self.eval(trial);
        0.5 * self.trial.r.norm_squared()
    }

    fn accept(&mut self) {
        std::mem::swap(&mut self.current, &mut self.trial);
    }
}
