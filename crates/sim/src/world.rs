//! The rapier world: supports (ground, table), dynamic bodies, robots, stepping and contact
//! queries. z is up; gravity points along −z.

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rapier3d::prelude::{
    BroadPhaseBvh, CCDSolver, ColliderBuilder, ColliderHandle, ColliderSet, GenericJointBuilder,
    Group, ImpulseJointHandle, ImpulseJointSet, IntegrationParameters, InteractionGroups,
    InteractionTestMode, IslandManager, JointAxesMask, JointAxis, MassProperties, MotorModel,
    MultibodyJointSet, NarrowPhase, PhysicsPipeline, RigidBodyBuilder, RigidBodyHandle,
    RigidBodySet, RigidBodyType, SharedShape,
};

use crate::config::WorldConfig;
use crate::error::{Error, Result};
use crate::robot::RobotModel;

const SUPPORT: Group = Group::GROUP_1;
const OBJECT: Group = Group::GROUP_2;
/// Robot `k` is in group `4 + k`.
const MAX_ROBOTS: usize = 8;
const ROBOTS: Group = Group::from_bits_truncate(0xff << 3);

fn robot_group(k: usize) -> Group {
    Group::from_bits_truncate(1 << (3 + k))
}

/// A dynamic or static body of the world.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BodyId(RigidBodyHandle);

/// A robot of the world.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RobotId(usize);

/// PD gains of a robot's joint motors (see [`crate::RobotConfig`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// N·m/rad.
    pub stiffness: f64,
    /// N·m·s/rad.
    pub damping: f64,
    /// N·m.
    pub max_torque: f64,
}

/// How a robot is put into the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotSetup {
    /// Joint gains.
    pub gains: Gains,
    /// Friction of its links.
    pub friction: f64,
    /// Scale of every link's mass and inertia.
    pub mass_scale: f64,
    /// Whether it collides with the supports.
    pub touches_support: bool,
    /// The smallest principal moment of inertia of a link, kg·m² (see
    /// [`crate::RobotConfig::min_inertia`]).
    pub min_inertia: f64,
}

struct Robot {
    /// Body handles, in the model's body order.
    bodies: Vec<RigidBodyHandle>,
    /// The joint of each non-root body and the dof it drives (None for the root).
    joints: Vec<Option<(ImpulseJointHandle, usize)>>,
    /// `dof → body`.
    dof_body: Vec<usize>,
    /// The joint frames of each non-root body (frame1 in the parent, frame2 in the body).
    frames: Vec<Option<(Isometry3<f32>, Isometry3<f32>)>>,
    parents: Vec<Option<usize>>,
    gains: Gains,
}

/// Contacts of one body in the current step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ContactSummary {
    /// Robot bodies touching it.
    pub robot_bodies: usize,
    /// Whether it touches a support (table or ground).
    pub support: bool,
    /// Magnitude of the summed normal impulses from robot bodies over the step, over the
    /// step: N.
    pub robot_force: f64,
}

/// A physics world.
pub struct World {
    gravity: Vector3<f32>,
    params: IntegrationParameters,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad: BroadPhaseBvh,
    narrow: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    ccd: CCDSolver,
    robots: Vec<Robot>,
    time: f64,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("bodies", &self.bodies.len())
            .field("robots", &self.robots.len())
            .field("time", &self.time)
            .finish()
    }
}

fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}

/// Angle of a rotation about x (the joint axis of rapier's revolute frames), in `(−π, π]`.
fn angle_about_x(q: &UnitQuaternion<f32>) -> f64 {
    let q = q.quaternion();
    let (w, x) = if q.w < 0.0 { (-q.w, -q.i) } else { (q.w, q.i) };
    2.0 * f64::from(x).atan2(f64::from(w))
}

impl World {
    /// An empty world (no ground).
    ///
    /// # Errors
    /// [`Error::Config`] for a rate or gravity out of range.
    pub fn new(config: &WorldConfig) -> Result<Self> {
        let whole = crate::SimConfig {
            world: *config,
            ..crate::SimConfig::default()
        };
        whole.validate()?;
        let mut params = IntegrationParameters {
            dt: (1.0 / config.physics_hz) as f32,
            ..IntegrationParameters::default()
        };
        params.num_solver_iterations = config.solver_iterations;
        Ok(World {
            gravity: Vector3::new(0.0, 0.0, -(config.gravity as f32)),
            params,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad: BroadPhaseBvh::new(),
            narrow: NarrowPhase::new(),
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            ccd: CCDSolver::new(),
            robots: Vec::new(),
            time: 0.0,
        })
    }

    /// The physics step, s.
    pub fn dt(&self) -> f64 {
        f64::from(self.params.dt)
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// A static half-space (the ground) whose surface is the plane through `point` with the
    /// outward `normal`.
    pub fn add_ground(
        &mut self,
        point: Point3<f64>,
        normal: Vector3<f64>,
        friction: f64,
    ) -> BodyId {
        let n = nalgebra::Unit::new_normalize(normal.cast::<f32>());
        let body = self
            .bodies
            .insert(RigidBodyBuilder::fixed().translation(point.coords.cast::<f32>()));
        let c = ColliderBuilder::new(SharedShape::halfspace(n))
            .friction(friction as f32)
            .collision_groups(groups(SUPPORT, OBJECT | ROBOTS))
            .build();
        self.colliders.insert_with_parent(c, body, &mut self.bodies);
        BodyId(body)
    }

    /// A static box (a table, an incline) of half extents `half`, a support.
    pub fn add_static_box(
        &mut self,
        half: Vector3<f64>,
        pose: Isometry3<f64>,
        friction: f64,
    ) -> BodyId {
        let body = self
            .bodies
            .insert(RigidBodyBuilder::fixed().pose(pose.cast::<f32>()));
        let c = ColliderBuilder::cuboid(half.x as f32, half.y as f32, half.z as f32)
            .friction(friction as f32)
            .collision_groups(groups(SUPPORT, OBJECT | ROBOTS))
            .build();
        self.colliders.insert_with_parent(c, body, &mut self.bodies);
        BodyId(body)
    }

    /// A dynamic body of `shape` (an object: it collides with supports, robots and other
    /// objects). Its mass is `density` times the shape's volume, times `mass_scale`.
    pub fn add_object(
        &mut self,
        shape: SharedShape,
        pose: Isometry3<f64>,
        density: f64,
        friction: f64,
        restitution: f64,
    ) -> BodyId {
        let body = self.bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(pose.cast::<f32>())
                .can_sleep(false),
        );
        let c = ColliderBuilder::new(shape)
            .density(density as f32)
            .friction(friction as f32)
            .restitution(restitution as f32)
            .collision_groups(groups(OBJECT, SUPPORT | ROBOTS | OBJECT))
            .build();
        self.colliders.insert_with_parent(c, body, &mut self.bodies);
        BodyId(body)
    }

    /// A dynamic box of half extents `half`.
    pub fn add_box(
        &mut self,
        half: Vector3<f64>,
        pose: Isometry3<f64>,
        density: f64,
        friction: f64,
    ) -> BodyId {
        let shape = SharedShape::cuboid(half.x as f32, half.y as f32, half.z as f32);
        self.add_object(shape, pose, density, friction, 0.0)
    }

    /// Makes a body dynamic (`true`) or kinematic, holding its pose (`false`).
    pub fn set_dynamic(&mut self, body: BodyId, dynamic: bool) {
        if let Some(b) = self.bodies.get_mut(body.0) {
            let t = if dynamic {
                RigidBodyType::Dynamic
            } else {
                RigidBodyType::KinematicPositionBased
            };
            b.set_body_type(t, true);
        }
    }

    /// Mass of a body, kg.
    pub fn mass(&self, body: BodyId) -> f64 {
        self.bodies.get(body.0).map_or(0.0, |b| f64::from(b.mass()))
    }

    /// Scales a dynamic body's mass (and inertia) by `scale`.
    pub fn scale_mass(&mut self, body: BodyId, scale: f64) {
        let Some(b) = self.bodies.get(body.0) else {
            return;
        };
        let colliders: Vec<ColliderHandle> = b.colliders().to_vec();
        for c in colliders {
            if let Some(c) = self.colliders.get_mut(c) {
                let d = c.density();
                c.set_density(d * scale as f32);
            }
        }
        if let Some(b) = self.bodies.get_mut(body.0) {
            b.recompute_mass_properties_from_colliders(&self.colliders);
        }
    }

    /// Pose of a body.
    pub fn pose(&self, body: BodyId) -> Isometry3<f64> {
        self.bodies
            .get(body.0)
            .map_or_else(Isometry3::identity, |b| b.position().cast::<f64>())
    }

    /// Linear velocity of a body's centre of mass, m/s.
    pub fn linvel(&self, body: BodyId) -> Vector3<f64> {
        self.bodies
            .get(body.0)
            .map_or_else(Vector3::zeros, |b| b.linvel().cast::<f64>())
    }

    /// Puts `model` into the world with its root at `base` and joint angles `q` (the tree's dof
    /// order). Each link is a rigid body; the root is a kinematic position-based body that
    /// follows the targets of [`Self::drive_robot`] exactly (an arm that is stiff compared to
    /// the hand); the other links are dynamic, joined by rapier impulse joints (revolute,
    /// URDF limits) whose PD motors track the joint targets.
    ///
    /// Why not a rapier multibody (reduced coordinates), measured on rapier 0.31: a multibody
    /// step of one Allegro hand took 0.7 ms, 5x the impulse joints, its time spent in
    /// `Multibody::update_inertias`; a multibody with a kinematic root panics in its
    /// joint-limit constraints (a dimension mismatch in the LU solve); and with a free root
    /// driven by velocity its joints settled 0.1–0.2 rad off their targets with no load. The
    /// impulse joints reach their targets to 1e-4 rad (`tests/physics.rs`).
    ///
    /// # Errors
    /// [`Error::Robot`] when `q` has the wrong length or the world has eight robots already.
    pub fn add_robot(
        &mut self,
        model: &RobotModel,
        base: Isometry3<f64>,
        q: &[f64],
        setup: &RobotSetup,
    ) -> Result<RobotId> {
        let bad = |reason: String| Error::Robot {
            robot: model.name().into(),
            reason,
        };
        if q.len() != model.dof_body.len() {
            return Err(bad(format!(
                "{} joint values for {} joints",
                q.len(),
                model.dof_body.len()
            )));
        }
        let robot_index = self.robots.len();
        if robot_index >= MAX_ROBOTS {
            return Err(bad(format!("at most {MAX_ROBOTS} robots per world")));
        }
        // Robots collide with objects, supports (optionally) and other robots, not themselves.
        let own = robot_group(robot_index);
        let others = ROBOTS.difference(own);
        let filter = if setup.touches_support {
            OBJECT | SUPPORT | others
        } else {
            OBJECT | others
        };
        let g = setup.gains;
        // World poses of the bodies at `q`.
        let mut world_poses: Vec<Isometry3<f32>> = Vec::with_capacity(model.bodies.len());
        for spec in &model.bodies {
            let pose = match (spec.parent, spec.joint) {
                (Some(p), Some(j)) => {
                    let turn = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), q[j.dof] as f32);
                    world_poses[p]
                        * j.frame1
                        * Isometry3::from_parts(Default::default(), turn)
                        * j.frame2.inverse()
                }
                _ => base.cast::<f32>(),
            };
            world_poses.push(pose);
        }
        let mut handles = Vec::with_capacity(model.bodies.len());
        let mut joints = Vec::with_capacity(model.bodies.len());
        let mut frames = Vec::with_capacity(model.bodies.len());
        let mut parents = Vec::with_capacity(model.bodies.len());
        for (i, spec) in model.bodies.iter().enumerate() {
            let mut mass = spec.mass;
            mass.set_mass(mass.mass() * setup.mass_scale as f32, true);
            let floor = setup.min_inertia as f32;
            let principal = mass.principal_inertia().map(|v| v.max(floor));
            mass = MassProperties::with_principal_inertia_frame(
                mass.local_com,
                mass.mass(),
                principal,
                mass.principal_inertia_local_frame,
            );
            let builder = if spec.parent.is_none() {
                RigidBodyBuilder::kinematic_position_based()
            } else {
                RigidBodyBuilder::dynamic()
            };
            let pose = world_poses[i];
            let h = self.bodies.insert(
                builder
                    .pose(pose)
                    .additional_mass_properties(mass)
                    .can_sleep(false),
            );
            for (shape, origin) in &spec.colliders {
                let c = ColliderBuilder::new(shape.clone())
                    .position(*origin)
                    .density(0.0)
                    .friction(setup.friction as f32)
                    .collision_groups(groups(own, filter))
                    .user_data(robot_index as u128 + 1)
                    .build();
                self.colliders.insert_with_parent(c, h, &mut self.bodies);
            }
            handles.push(h);
            parents.push(spec.parent);
            match (spec.parent, spec.joint) {
                (Some(p), Some(j)) => {
                    let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                        .local_frame1(j.frame1)
                        .local_frame2(j.frame2)
                        .limits(JointAxis::AngX, j.limits)
                        .motor_model(JointAxis::AngX, MotorModel::ForceBased)
                        .motor_position(
                            JointAxis::AngX,
                            q[j.dof] as f32,
                            g.stiffness as f32,
                            g.damping as f32,
                        )
                        .motor_max_force(JointAxis::AngX, g.max_torque as f32)
                        .contacts_enabled(false)
                        .build();
                    let jh = self.impulse_joints.insert(handles[p], h, joint, true);
                    joints.push(Some((jh, j.dof)));
                    frames.push(Some((j.frame1, j.frame2)));
                }
                _ => {
                    joints.push(None);
                    frames.push(None);
                }
            }
        }
        self.robots.push(Robot {
            bodies: handles,
            joints,
            dof_body: model.dof_body.clone(),
            frames,
            parents,
            gains: g,
        });
        Ok(RobotId(robot_index))
    }

    /// Sets the targets of the coming step: the root moves to `base_next` by the end of it;
    /// each joint's motor tracks `q` with velocity `qd` (the tree's dof order).
    pub fn drive_robot(
        &mut self,
        robot: RobotId,
        base_next: &Isometry3<f64>,
        q: &[f64],
        qd: &[f64],
    ) {
        let Some(r) = self.robots.get(robot.0) else {
            return;
        };
        let g = r.gains;
        let next = base_next.cast::<f32>();
        let motor = |data: &mut rapier3d::prelude::GenericJoint, dof: usize| {
            let target = q.get(dof).copied().unwrap_or(0.0) as f32;
            let vel = qd.get(dof).copied().unwrap_or(0.0) as f32;
            data.set_motor(
                JointAxis::AngX,
                target,
                vel,
                g.stiffness as f32,
                g.damping as f32,
            );
        };
        for (h, dof) in r.joints.iter().flatten() {
            if let Some(joint) = self.impulse_joints.get_mut(*h, false) {
                motor(&mut joint.data, *dof);
            }
        }
        if let Some(root) = self.bodies.get_mut(r.bodies[0]) {
            root.set_next_kinematic_position(next);
        }
    }

    /// Changes a robot's gains (the stiffness and damping apply from the next
    /// [`Self::drive_robot`]).
    pub fn set_gains(&mut self, robot: RobotId, gains: Gains) {
        let Some(r) = self.robots.get_mut(robot.0) else {
            return;
        };
        r.gains = gains;
        let m = gains.max_torque as f32;
        for (h, _) in r.joints.iter().flatten() {
            if let Some(joint) = self.impulse_joints.get_mut(*h, false) {
                joint.data.set_motor_max_force(JointAxis::AngX, m);
            }
        }
    }

    /// The root pose of a robot.
    pub fn robot_base(&self, robot: RobotId) -> Isometry3<f64> {
        self.robots
            .get(robot.0)
            .and_then(|r| self.bodies.get(r.bodies[0]))
            .map_or_else(Isometry3::identity, |b| b.position().cast::<f64>())
    }

    /// How deep each of a robot's bodies is inside `body`, m (0 where they are apart), in
    /// the model's body order: the deepest contact over their colliders' pairs, computed
    /// from the shapes whatever the bodies' types (the physics skips a kinematic pair, such
    /// as the robot's root and an object held still).
    pub fn robot_penetration(&self, robot: RobotId, body: BodyId) -> Vec<f64> {
        let Some(r) = self.robots.get(robot.0) else {
            return Vec::new();
        };
        let targets: Vec<_> = self
            .bodies
            .get(body.0)
            .map(|b| {
                b.colliders()
                    .iter()
                    .filter_map(|c| self.colliders.get(*c))
                    .collect()
            })
            .unwrap_or_default();
        r.bodies
            .iter()
            .map(|h| {
                let Some(link) = self.bodies.get(*h) else {
                    return 0.0;
                };
                let mut deepest = 0.0f64;
                for lc in link
                    .colliders()
                    .iter()
                    .filter_map(|c| self.colliders.get(*c))
                {
                    for oc in &targets {
                        if let Ok(Some(c)) = rapier3d::parry::query::contact(
                            lc.position(),
                            lc.shape(),
                            oc.position(),
                            oc.shape(),
                            0.0,
                        ) {
                            deepest = deepest.max(f64::from(-c.dist));
                        }
                    }
                }
                deepest
            })
            .collect()
    }

    /// Poses of a robot's bodies, in the model's body order.
    pub fn robot_bodies(&self, robot: RobotId) -> Vec<Isometry3<f64>> {
        self.robots.get(robot.0).map_or_else(Vec::new, |r| {
            r.bodies
                .iter()
                .map(|h| {
                    self.bodies
                        .get(*h)
                        .map_or_else(Isometry3::identity, |b| b.position().cast::<f64>())
                })
                .collect()
        })
    }

    /// A robot's joint angles (the tree's dof order), measured from its body poses.
    pub fn robot_q(&self, robot: RobotId) -> Vec<f64> {
        let Some(r) = self.robots.get(robot.0) else {
            return Vec::new();
        };
        r.dof_body
            .iter()
            .map(|&b| {
                let (Some((f1, f2)), Some(p)) = (r.frames[b], r.parents[b]) else {
                    return 0.0;
                };
                let (Some(child), Some(parent)) =
                    (self.bodies.get(r.bodies[b]), self.bodies.get(r.bodies[p]))
                else {
                    return 0.0;
                };
                let a = parent.position() * f1;
                let c = child.position() * f2;
                angle_about_x(&(a.rotation.inverse() * c.rotation))
            })
            .collect()
    }

    /// Contacts of `body` with robots and supports after the last step.
    pub fn contacts(&self, body: BodyId) -> ContactSummary {
        let mut s = ContactSummary::default();
        let Some(b) = self.bodies.get(body.0) else {
            return s;
        };
        let dt = f64::from(self.params.dt);
        for &c in b.colliders() {
            for pair in self.narrow.contact_pairs_with(c) {
                if !pair.has_any_active_contact {
                    continue;
                }
                let other = if pair.collider1 == c {
                    pair.collider2
                } else {
                    pair.collider1
                };
                let Some(oc) = self.colliders.get(other) else {
                    continue;
                };
                let member = oc.collision_groups().memberships;
                if member.contains(SUPPORT) {
                    s.support = true;
                } else if member.intersects(ROBOTS) {
                    s.robot_bodies += 1;
                    s.robot_force += f64::from(pair.total_impulse_magnitude()) / dt;
                }
            }
        }
        s
    }

    /// One physics step.
    pub fn step(&mut self) {
        self.pipeline.step(
            &self.gravity,
            &self.params,
            &mut self.islands,
            &mut self.broad,
            &mut self.narrow,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.ccd,
            &(),
            &(),
        );
        self.time += f64::from(self.params.dt);
    }
}

/// Mass properties helper for tests: a point mass.
#[doc(hidden)]
pub fn point_mass(mass: f64) -> MassProperties {
    MassProperties::new(Point3::origin(), mass as f32, Vector3::repeat(1e-6))
}
