//! One sequence's trials: the world built from the sequence, the robot driven along the
//! interpolated targets at the physics rate, and what each trial measured.

use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;
use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use rapier3d::prelude::SharedShape;
use serde::Serialize;

use crate::config::{ObjectShape, SimConfig, SuccessRule};
use crate::error::{Error, Result};
use crate::robot::RobotModel;
use crate::sequence::SimSequence;
use crate::world::{BodyId, Gains, RobotId, RobotSetup, World};

/// Why a trial failed, at the first frame it did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum FailureCause {
    /// The object was never lifted off its support with the hand on it.
    NeverLifted,
    /// The object was in the air but the hand no longer touched it.
    LostContact,
    /// The object was held, then fell back onto the table or the ground.
    Dropped,
    /// Held, but further than the tolerance from the reference ([`SuccessRule::Track`]).
    OffTarget,
    /// Lifted high enough while touching the hand, but never held there
    /// ([`SuccessRule::LiftHeld`]): slipping faster than the slip rate, or still touching a
    /// support.
    NotHeld,
    /// The simulation exploded: the object moved faster than the blow-up speed, left the
    /// scene, or its pose stopped being finite (deep penetrations do this).
    Blowup,
}

/// Where and why a trial failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Failure {
    /// The 20 Hz frame (the sequence's rate).
    pub frame: usize,
    /// Why.
    pub cause: FailureCause,
}

/// The randomised values of one trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Drawn {
    /// Friction scale.
    pub friction: f64,
    /// Object mass scale.
    pub object_mass: f64,
    /// Hand mass scale.
    pub hand_mass: f64,
    /// Stiffness scale.
    pub stiffness: f64,
    /// Damping scale.
    pub damping: f64,
}

impl Drawn {
    /// No randomisation: every scale 1.
    pub const NOMINAL: Drawn = Drawn {
        friction: 1.0,
        object_mass: 1.0,
        hand_mass: 1.0,
        stiffness: 1.0,
        damping: 1.0,
    };
}

/// What one trial measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrialOutcome {
    /// Trial index.
    pub trial: usize,
    /// Success under the configured rule.
    pub success: bool,
    /// Seconds the object was held stably (see [`crate::ProtocolConfig::slip_speed`]).
    pub holding_time: f64,
    /// Highest lift above the resting height, m.
    pub max_lift: f64,
    /// Largest displacement of the object in the holding wrist's frame from where it was when
    /// first held, over the held frames, m.
    pub slip: f64,
    /// Frames with hand–object contact.
    pub contact_frames: usize,
    /// The first failure (none for a success).
    pub failure: Option<Failure>,
    /// RMS of the joint tracking error over all joints and frames, rad.
    pub joint_rms: f64,
    /// Largest wrist (root) position error, m.
    pub wrist_error: f64,
    /// Object mass in this trial, kg.
    pub object_mass: f64,
    /// The randomised scales.
    pub drawn: Drawn,
}

/// One recorded frame (for `.glb` export and contact sheets).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedFrame {
    /// `world_T_object`.
    pub object: Isometry3<f64>,
    /// Per hand, `world_T_body` of every robot body.
    pub robots: Vec<Vec<Isometry3<f64>>>,
    /// Robot bodies touching the object.
    pub contact_bodies: usize,
    /// Whether the object touches the table or the ground.
    pub support: bool,
    /// Normal force of the robot on the object, N.
    pub force: f64,
}

/// The result of [`Scenario::hold_test`] (lengths of the original sequence).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HoldOutcome {
    /// Robot bodies touching the object before the release.
    pub grip_bodies: usize,
    /// The robot's total normal force on it before the release, N.
    pub grip_force: f64,
    /// How far the object moved from where it was released, m.
    pub displacement: f64,
    /// Robot bodies touching it at the end.
    pub contact_bodies: usize,
    /// When it had moved 1 cm, s after the release.
    pub moved_1cm_at: Option<f64>,
    /// When it first touched no robot body, s after the release.
    pub lost_contact_at: Option<f64>,
    /// Never lost contact, and moved less than 2 cm.
    pub held: bool,
}

/// One simulated hand: its side, robot, and base and joint targets per frame.
struct SimHand(Hand, RobotModel, Vec<Isometry3<f64>>, Vec<Vec<f64>>);

/// A sequence ready to simulate: the object's collision shape (one convex decomposition for
/// all trials), the robot models, the support and the reference measures.
pub struct Scenario {
    name: String,
    fps: f64,
    config: SimConfig,
    shape: SharedShape,
    object_poses: Vec<Isometry3<f64>>,
    hands: Vec<SimHand>,
    /// Per hand and frame, the grip bias weight in `[0, 1]`.
    grip: Vec<Vec<f64>>,
    grasp_frame: usize,
    /// Height of the support under the object (its lowest point at frame 0).
    support: f64,
    /// The reference object's lift above frame 0, per frame.
    reference_lift: Vec<f64>,
    /// The hand holding the object (closest root at the grasp frame).
    holder: usize,
    /// The sequence's scene scale.
    scale: f64,
    /// The object mesh (simulated size).
    mesh: (Vec<Point3<f32>>, Vec<[u32; 3]>),
}

impl std::fmt::Debug for Scenario {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scenario")
            .field("name", &self.name)
            .field("frames", &self.object_poses.len())
            .field("hands", &self.hands.len())
            .field("support", &self.support)
            .finish()
    }
}

/// A 64-bit FNV-1a hash (a stable per-sequence seed).
fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The object's collision shape: convex decomposition or hull, refusing a shape of no volume.
pub fn object_shape(
    name: &str,
    mesh: &flowhoi_hoi_repr::mesh::ObjectMesh,
    config: &SimConfig,
) -> Result<SharedShape> {
    let bad = |reason: String| Error::Mesh {
        sequence: name.into(),
        reason,
    };
    let v: Vec<Point3<f32>> = mesh.vertices().to_vec();
    let f: Vec<[u32; 3]> = mesh.faces().to_vec();
    let shape = match config.object.shape {
        ObjectShape::ConvexHull => SharedShape::convex_hull(&v)
            .ok_or_else(|| bad("the vertices have no convex hull (flat or degenerate)".into()))?,
        ObjectShape::ConvexDecomposition => {
            if f.is_empty() {
                return Err(bad("no faces to decompose".into()));
            }
            let params = rapier3d::parry::transformation::vhacd::VHACDParameters {
                resolution: config.object.vhacd_resolution,
                ..Default::default()
            };
            // VHACD reads only the slices; a panic inside it on a degenerate mesh is an error.
            std::panic::catch_unwind(|| {
                SharedShape::convex_decomposition_with_params(&v, &f, &params)
            })
            .map_err(|_| bad("the convex decomposition failed (degenerate mesh)".into()))?
        }
    };
    let volume = f64::from(shape.mass_properties(1.0).mass());
    // A cubic millimetre: anything smaller cannot be grasped and makes the solver explode.
    if !(volume.is_finite() && volume > 1e-9) {
        return Err(bad(format!(
            "its collision shape has no volume ({volume:.3e} m³): a flat or open surface"
        )));
    }
    Ok(shape)
}

fn lerp_iso(a: &Isometry3<f64>, b: &Isometry3<f64>, t: f64) -> Isometry3<f64> {
    let p = a.translation.vector.lerp(&b.translation.vector, t);
    let r = a
        .rotation
        .try_slerp(&b.rotation, t, 1e-12)
        .unwrap_or(b.rotation);
    Isometry3::from_parts(Translation3::from(p), r)
}

/// Uniform draw in `[lo, hi]`.
fn draw(rng: &mut LegacyRandomState, r: [f64; 2]) -> f64 {
    if r[0] == r[1] {
        r[0]
    } else {
        rng.uniform(r[0], r[1])
    }
}

impl Scenario {
    /// Prepares `seq` under `config`.
    ///
    /// # Errors
    /// [`Error::Config`] for a bad config; [`Error::Sequence`], [`Error::NonFinite`] for a bad
    /// sequence; [`Error::Mesh`] for a mesh with no volume; [`Error::Robot`] /
    /// [`Error::Retarget`] for the robot.
    pub fn new(seq: &SimSequence, config: &SimConfig) -> Result<Self> {
        config.validate()?;
        let dofs = flowhoi_retarget::allegro::tree(Hand::Right)?.num_dofs();
        seq.validate(dofs)?;
        // A scene enlarged by `scale`: lengths measured against thresholds scale with it, the
        // object's mass stays that of the original.
        let k = seq.scale;
        let mut config = *config;
        config.protocol.lift_height *= k;
        config.protocol.hold_min_lift *= k;
        config.protocol.target_tolerance *= k;
        config.protocol.slip_speed *= k;
        config.object.density /= k * k * k;
        let config = &config;
        let mut hands = Vec::with_capacity(seq.hands.len());
        for h in &seq.hands {
            let tree = flowhoi_retarget::allegro::tree(h.side)?;
            let model = RobotModel::from_tree(&tree)?;
            hands.push(SimHand(h.side, model, h.base.clone(), h.joints.clone()));
        }
        let shape = object_shape(&seq.name, &seq.object, config)?;
        let t = seq.object_poses.len();
        let grip = seq
            .hands
            .iter()
            .map(|h| {
                // Ramped in and out over RAMP frames around the reference's contact.
                const RAMP: usize = 4;
                (0..t)
                    .map(|f| {
                        (0..=RAMP)
                            .filter_map(|k| {
                                let touching =
                                    |g: usize| h.contact.get(g).copied().unwrap_or(false);
                                let near = (f >= k && touching(f - k)) || touching(f + k);
                                near.then(|| 1.0 - k as f64 / (RAMP + 1) as f64)
                            })
                            .fold(0.0, f64::max)
                    })
                    .collect()
            })
            .collect();
        let p0 = seq.object_poses[0];
        let support = seq
            .object
            .vertices()
            .iter()
            .map(|v| (p0 * v.cast::<f64>()).z)
            .fold(f64::INFINITY, f64::min);
        let z0 = p0.translation.vector.z;
        let reference_lift = seq
            .object_poses
            .iter()
            .map(|p| p.translation.vector.z - z0)
            .collect();
        let g = seq.grasp_frame;
        let at = seq.object_poses[g].translation.vector;
        let holder = hands
            .iter()
            .enumerate()
            .map(|(i, h)| (i, (h.2[g].translation.vector - at).norm()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(0, |(i, _)| i);
        Ok(Scenario {
            name: seq.name.clone(),
            fps: seq.fps,
            config: *config,
            shape,
            object_poses: seq.object_poses.clone(),
            hands,
            grip,
            grasp_frame: g,
            support,
            reference_lift,
            holder,
            scale: k,
            mesh: (seq.object.vertices().to_vec(), seq.object.faces().to_vec()),
        })
    }

    /// The sequence's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The frame rate, Hz.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// The object mesh as simulated (vertices, triangles).
    pub fn object_mesh(&self) -> (&[Point3<f32>], &[[u32; 3]]) {
        (&self.mesh.0, &self.mesh.1)
    }

    /// The scale the scene was simulated at ([`SimSequence::scale`]).
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// The transition frame.
    pub fn grasp_frame(&self) -> usize {
        self.grasp_frame
    }

    /// Frames of the sequence.
    pub fn frames(&self) -> usize {
        self.object_poses.len()
    }

    /// The robot models, one per hand, in input order.
    pub fn robots(&self) -> impl Iterator<Item = (Hand, &RobotModel)> {
        self.hands.iter().map(|h| (h.0, &h.1))
    }

    /// The support height under the object (table top or ground), m.
    pub fn support_height(&self) -> f64 {
        self.support
    }

    fn seed(&self, trial: usize) -> u32 {
        let h = fnv(self.name.as_bytes())
            ^ self
                .config
                .protocol
                .seed
                .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (trial as u64).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        (h ^ (h >> 32)) as u32
    }

    /// Runs trial `trial` (its randomisation drawn from the protocol seed, the sequence name
    /// and the trial index: the same bits every time).
    pub fn run_trial(&self, trial: usize) -> TrialOutcome {
        self.simulate(trial, false).0
    }

    /// [`Self::run_trial`] and every frame's poses.
    pub fn run_trial_recorded(&self, trial: usize) -> (TrialOutcome, Vec<RecordedFrame>) {
        self.simulate(trial, true)
    }

    /// How deep each robot link sits inside the object in the reference pose of `frame`
    /// (the retargeted wrist and joint angles, the object at its reference pose), m, per
    /// hand and link in the model's body order (the root first). The root is kinematic
    /// and, while the protocol holds the object still, so is the object: nothing resolves
    /// their overlap until the release.
    ///
    /// # Errors
    /// [`Error::Sequence`] for a frame past the end.
    pub fn reference_penetration(&self, frame: usize) -> Result<Vec<Vec<f64>>> {
        if frame >= self.frames() {
            return Err(Error::Sequence {
                sequence: self.name.clone(),
                reason: format!("frame {frame}: the sequence has {} frames", self.frames()),
            });
        }
        let mut world = World::new(&self.config.world)?;
        let object = self.add_object(&mut world, self.object_poses[frame], &Drawn::NOMINAL);
        world.set_dynamic(object, false);
        let setup = self.robot_setup(&Drawn::NOMINAL);
        let mut out = Vec::with_capacity(self.hands.len());
        for SimHand(_, model, base, q) in &self.hands {
            let r = world.add_robot(model, base[frame], &q[frame], &setup)?;
            out.push(world.robot_penetration(r, object));
        }
        Ok(out)
    }

    /// The static hold test of the grasp at `frame`: in a world with gravity and no table
    /// or ground, the object is held still in the hands' pose of that frame (targets with
    /// the grip bias where the reference touches) for 0.25 s so the fingers settle on it,
    /// then released while the hands stay still, for `seconds`. A force closure keeps it;
    /// this separates the grasp from the motion that follows it. Nominal parameters, no
    /// randomisation.
    ///
    /// # Errors
    /// [`Error::Sequence`] for a frame past the end or a duration that is not in (0, 60] s.
    pub fn hold_test(&self, frame: usize, seconds: f64) -> Result<HoldOutcome> {
        let bad = |reason: String| Error::Sequence {
            sequence: self.name.clone(),
            reason,
        };
        if frame >= self.frames() {
            return Err(bad(format!(
                "hold test at frame {frame}: the sequence has {} frames",
                self.frames()
            )));
        }
        if !(seconds.is_finite() && seconds > 0.0 && seconds <= 60.0) {
            return Err(bad(format!("hold test for {seconds} s: not in (0, 60]")));
        }
        let cfg = &self.config;
        let mut world = World::new(&cfg.world)?;
        let pose = self.object_poses[frame];
        let object = self.add_object(&mut world, pose, &Drawn::NOMINAL);
        world.set_dynamic(object, false);
        // The world has no support, so whether the robot touches one does not matter.
        let setup = self.robot_setup(&Drawn::NOMINAL);
        let mut robots = Vec::with_capacity(self.hands.len());
        let mut targets = Vec::with_capacity(self.hands.len());
        for (k, SimHand(_, model, base, q)) in self.hands.iter().enumerate() {
            robots.push(world.add_robot(model, base[frame], &q[frame], &setup)?);
            let bias = cfg.robot.grip_offset * self.grip[k][frame];
            let t: Vec<f64> = q[frame]
                .iter()
                .zip(model.flexion())
                .map(|(v, &flex)| if flex { v + bias } else { *v })
                .collect();
            targets.push(t);
        }
        let zero = vec![0.0; targets.first().map_or(0, Vec::len)];
        let drive = |world: &mut World| {
            for (k, SimHand(_, _, base, _)) in self.hands.iter().enumerate() {
                world.drive_robot(robots[k], &base[frame], &targets[k], &zero);
            }
        };
        let settle = (0.25 / world.dt()).round() as usize;
        for _ in 0..settle {
            drive(&mut world);
            world.step();
        }
        let settled = world.contacts(object);
        world.set_dynamic(object, true);
        let start = world.pose(object).translation.vector;
        let steps = (seconds / world.dt()).round() as usize;
        let mut moved_at = None;
        let mut lost_at = None;
        let k = self.scale;
        for s in 0..steps {
            drive(&mut world);
            world.step();
            let d = (world.pose(object).translation.vector - start).norm() / k;
            let t = (s + 1) as f64 * world.dt();
            if moved_at.is_none() && d > 0.01 {
                moved_at = Some(t);
            }
            if lost_at.is_none() && world.contacts(object).robot_bodies == 0 {
                lost_at = Some(t);
            }
            if !d.is_finite() || d > 2.0 {
                break;
            }
        }
        let c = world.contacts(object);
        let displacement = (world.pose(object).translation.vector - start).norm() / k;
        Ok(HoldOutcome {
            grip_bodies: settled.robot_bodies,
            grip_force: settled.robot_force,
            displacement,
            contact_bodies: c.robot_bodies,
            moved_1cm_at: moved_at,
            lost_contact_at: lost_at,
            held: lost_at.is_none() && displacement < 0.02,
        })
    }

    fn simulate(&self, trial: usize, record: bool) -> (TrialOutcome, Vec<RecordedFrame>) {
        let cfg = &self.config;
        let rnd = &cfg.randomization;
        let mut rng = LegacyRandomState::new(self.seed(trial));
        let drawn = if rnd.enabled {
            Drawn {
                friction: draw(&mut rng, rnd.friction),
                object_mass: draw(&mut rng, rnd.object_mass),
                hand_mass: draw(&mut rng, rnd.hand_mass),
                stiffness: draw(&mut rng, rnd.stiffness),
                damping: draw(&mut rng, rnd.damping),
            }
        } else {
            Drawn::NOMINAL
        };
        let (obs_sigma, act_sigma) = if rnd.enabled {
            (rnd.observation_noise, rnd.action_noise)
        } else {
            (0.0, 0.0)
        };
        // A whole number of physics steps per frame: the rate is rounded to a multiple of the
        // frame rate (240 Hz at 20 fps is 12 steps).
        let steps_per_frame = (cfg.world.physics_hz / self.fps).round().max(1.0) as usize;
        let mut world_config = cfg.world;
        world_config.physics_hz = self.fps * steps_per_frame as f64;
        // The world cannot fail here: its config was validated in `new`.
        let mut world = match World::new(&world_config) {
            Ok(w) => w,
            Err(_) => return (self.failed(trial, drawn), Vec::new()),
        };
        let sf = cfg.world.support_friction * drawn.friction;
        let p0 = self.object_poses[0];
        if self.support > cfg.world.table_min_height {
            world.add_ground(Point3::origin(), Vector3::z(), sf);
            let [hx, hy] = cfg.world.table_half_extent;
            let hz = self.support / 2.0;
            let c = p0.translation.vector;
            world.add_static_box(
                Vector3::new(hx, hy, hz),
                Isometry3::translation(c.x, c.y, hz),
                sf,
            );
        } else {
            world.add_ground(Point3::new(0.0, 0.0, self.support), Vector3::z(), sf);
        }
        let object = self.add_object(&mut world, p0, &drawn);
        let setup = self.robot_setup(&drawn);
        let release = self.grasp_frame;
        let held_still = cfg.protocol.fix_object_until_grasp && release > 0;
        if held_still {
            world.set_dynamic(object, false);
        }
        let mut robots: Vec<RobotId> = Vec::with_capacity(self.hands.len());
        for SimHand(_, model, base, q) in &self.hands {
            match world.add_robot(model, base[0], &q[0], &setup) {
                Ok(r) => robots.push(r),
                Err(_) => return (self.failed(trial, drawn), Vec::new()),
            }
        }
        let fps = self.fps;
        let frames = self.frames();
        let mut m = Meter::new(self, object, &world, &robots);
        let mut recorded = Vec::new();
        if record {
            recorded.push(self.record(&world, object, &robots));
        }
        let mut target = vec![0.0; self.hands.first().map_or(0, |h| h.3[0].len())];
        let mut velocity = target.clone();
        'frames: for f in 0..frames - 1 {
            if held_still && f == release {
                world.set_dynamic(object, true);
            }
            for s in 0..steps_per_frame {
                let a = (s + 1) as f64 / steps_per_frame as f64;
                for (k, SimHand(_, model, base, q)) in self.hands.iter().enumerate() {
                    let next = lerp_iso(&base[f], &base[f + 1], a);
                    let w = self.grip[k][f] + (self.grip[k][f + 1] - self.grip[k][f]) * a;
                    let bias = cfg.robot.grip_offset * w;
                    for (j, (t, v)) in target.iter_mut().zip(velocity.iter_mut()).enumerate() {
                        let (q0, q1) = (q[f][j], q[f + 1][j]);
                        *t = q0 + (q1 - q0) * a;
                        if model.flexion()[j] {
                            *t += bias;
                        }
                        *v = (q1 - q0) * fps;
                        if obs_sigma > 0.0 || act_sigma > 0.0 {
                            *t += act_sigma * rng.standard_normal()
                                - obs_sigma * rng.standard_normal();
                        }
                    }
                    world.drive_robot(robots[k], &next, &target, &velocity);
                }
                world.step();
            }
            m.frame(self, f + 1, &world, object, &robots);
            if record {
                recorded.push(self.record(&world, object, &robots));
            }
            if m.blowup.is_some() {
                break 'frames;
            }
        }
        (m.finish(self, trial, drawn, world.mass(object)), recorded)
    }

    /// The object at `pose`, its density and friction scaled by the draw.
    fn add_object(&self, world: &mut World, pose: Isometry3<f64>, drawn: &Drawn) -> BodyId {
        let cfg = &self.config;
        world.add_object(
            self.shape.clone(),
            pose,
            cfg.object.density * drawn.object_mass,
            cfg.object.friction * drawn.friction,
            cfg.object.restitution,
        )
    }

    /// The robots' gains, friction and masses, scaled by the draw.
    fn robot_setup(&self, drawn: &Drawn) -> RobotSetup {
        let cfg = &self.config;
        RobotSetup {
            gains: Gains {
                stiffness: cfg.robot.stiffness * drawn.stiffness,
                damping: cfg.robot.damping * drawn.damping,
                max_torque: cfg.robot.max_torque,
            },
            friction: cfg.robot.friction * drawn.friction,
            mass_scale: drawn.hand_mass,
            touches_support: cfg.world.robot_touches_support,
            min_inertia: cfg.robot.min_inertia,
        }
    }

    fn record(&self, world: &World, object: BodyId, robots: &[RobotId]) -> RecordedFrame {
        let c = world.contacts(object);
        RecordedFrame {
            object: world.pose(object),
            robots: robots.iter().map(|r| world.robot_bodies(*r)).collect(),
            contact_bodies: c.robot_bodies,
            support: c.support,
            force: c.robot_force,
        }
    }

    fn failed(&self, trial: usize, drawn: Drawn) -> TrialOutcome {
        TrialOutcome {
            trial,
            success: false,
            holding_time: 0.0,
            max_lift: 0.0,
            slip: 0.0,
            contact_frames: 0,
            failure: Some(Failure {
                frame: 0,
                cause: FailureCause::Blowup,
            }),
            joint_rms: f64::NAN,
            wrist_error: f64::NAN,
            object_mass: 0.0,
            drawn,
        }
    }
}

/// Per-frame state of the measurement.
#[derive(Debug, Clone, Copy)]
struct FrameState {
    lift: f64,
    contact: bool,
    support: bool,
    held: bool,
    position: Vector3<f64>,
}

/// The lift rule's test: the first frame more than `lift_height` up while touching the hand
/// (and held, with `require_held`; a held frame touches the hand by definition).
fn first_lift(states: &[FrameState], lift_height: f64, require_held: bool) -> Option<usize> {
    states
        .iter()
        .position(|st| st.lift > lift_height && st.contact && (st.held || !require_held))
}

struct Meter {
    z0: f64,
    start: Vector3<f64>,
    states: Vec<FrameState>,
    /// The object in the holder's root frame at the previous frame.
    previous_in_wrist: Option<Vector3<f64>>,
    first_held_in_wrist: Option<Vector3<f64>>,
    slip: f64,
    held_frames: usize,
    sq_error: f64,
    n_error: usize,
    wrist_error: f64,
    blowup: Option<usize>,
}

impl Meter {
    fn new(s: &Scenario, object: BodyId, world: &World, robots: &[RobotId]) -> Self {
        let p = world.pose(object).translation.vector;
        let mut m = Meter {
            z0: s.object_poses[0].translation.vector.z,
            start: p,
            states: Vec::with_capacity(s.frames()),
            previous_in_wrist: None,
            first_held_in_wrist: None,
            slip: 0.0,
            held_frames: 0,
            sq_error: 0.0,
            n_error: 0,
            wrist_error: 0.0,
            blowup: None,
        };
        m.frame(s, 0, world, object, robots);
        m
    }

    /// Measures frame `f`.
    fn frame(&mut self, s: &Scenario, f: usize, world: &World, object: BodyId, robots: &[RobotId]) {
        let p = &s.config.protocol;
        let pose = world.pose(object);
        let pos = pose.translation.vector;
        let speed = world.linvel(object).norm();
        let finite = pos.iter().all(|v| v.is_finite()) && speed.is_finite();
        if !finite || speed > p.blowup_speed || (pos - self.start).norm() > 2.0 {
            self.blowup.get_or_insert(f);
        }
        let c = world.contacts(object);
        let contact = c.robot_bodies > 0;
        let lift = pos.z - self.z0;
        let wrist = world.robot_base(robots[s.holder]);
        let in_wrist = wrist.inverse_transform_point(&Point3::from(pos)).coords;
        let slip_speed = self
            .previous_in_wrist
            .map_or(0.0, |prev| (in_wrist - prev).norm() * s.fps);
        self.previous_in_wrist = Some(in_wrist);
        let held = contact && !c.support && lift >= p.hold_min_lift && slip_speed < p.slip_speed;
        if held {
            self.held_frames += 1;
            let first = *self.first_held_in_wrist.get_or_insert(in_wrist);
            self.slip = self.slip.max((in_wrist - first).norm());
        }
        for (k, r) in robots.iter().enumerate() {
            let SimHand(_, _, base, q) = &s.hands[k];
            let e = (world.robot_base(*r).translation.vector - base[f].translation.vector).norm();
            self.wrist_error = self.wrist_error.max(e);
            for (a, b) in world.robot_q(*r).iter().zip(&q[f]) {
                self.sq_error += (a - b) * (a - b);
                self.n_error += 1;
            }
        }
        self.states.push(FrameState {
            lift,
            contact,
            support: c.support,
            held,
            position: pos,
        });
    }

    fn finish(self, s: &Scenario, trial: usize, drawn: Drawn, object_mass: f64) -> TrialOutcome {
        let p = &s.config.protocol;
        let max_lift = self
            .states
            .iter()
            .map(|st| st.lift)
            .fold(f64::NEG_INFINITY, f64::max);
        let contact_frames = self.states.iter().filter(|st| st.contact).count();
        let (success, failure) = match self.blowup {
            Some(frame) => (
                false,
                Some(Failure {
                    frame,
                    cause: FailureCause::Blowup,
                }),
            ),
            None => match p.rule {
                SuccessRule::Lift => self.lift_rule(s, false),
                SuccessRule::LiftHeld => self.lift_rule(s, true),
                SuccessRule::Track => self.track_rule(s),
            },
        };
        let holding_time = self.held_frames as f64 / s.fps;
        TrialOutcome {
            trial,
            success,
            holding_time,
            max_lift: max_lift / s.scale,
            slip: self.slip / s.scale,
            contact_frames,
            failure,
            joint_rms: (self.sq_error / self.n_error.max(1) as f64).sqrt(),
            wrist_error: self.wrist_error,
            object_mass,
            drawn,
        }
    }

    fn lift_rule(&self, s: &Scenario, require_held: bool) -> (bool, Option<Failure>) {
        let lh = s.config.protocol.lift_height;
        if first_lift(&self.states, lh, require_held).is_some() {
            return (true, None);
        }
        if require_held && let Some(f) = first_lift(&self.states, lh, false) {
            return (
                false,
                Some(Failure {
                    frame: f,
                    cause: FailureCause::NotHeld,
                }),
            );
        }
        // Where it went wrong.
        if let Some(f) = self.states.iter().position(|st| st.lift > lh) {
            return (
                false,
                Some(Failure {
                    frame: f,
                    cause: FailureCause::LostContact,
                }),
            );
        }
        if let Some(last_held) = self.states.iter().rposition(|st| st.held) {
            return (
                false,
                Some(Failure {
                    frame: (last_held + 1).min(self.states.len() - 1),
                    cause: FailureCause::Dropped,
                }),
            );
        }
        let should = s
            .reference_lift
            .iter()
            .position(|&l| l > lh)
            .unwrap_or(s.grasp_frame);
        (
            false,
            Some(Failure {
                frame: should,
                cause: FailureCause::NeverLifted,
            }),
        )
    }

    fn track_rule(&self, s: &Scenario) -> (bool, Option<Failure>) {
        let p = &s.config.protocol;
        let t = self.states.len();
        let g = s.grasp_frame.min(t.saturating_sub(1));
        let window: Vec<usize> = (g..t)
            .filter(|&f| s.reference_lift[f] > p.hold_min_lift)
            .collect();
        let window = if window.is_empty() {
            (g..t).collect()
        } else {
            window
        };
        let mut was_held = false;
        for f in 0..t {
            was_held |= self.states[f].held;
            if !window.contains(&f) {
                continue;
            }
            let st = &self.states[f];
            let reference = s.object_poses[f].translation.vector;
            let far = (st.position - reference).norm() > p.target_tolerance;
            let cause = if !st.contact {
                if st.support {
                    if was_held {
                        FailureCause::Dropped
                    } else {
                        FailureCause::NeverLifted
                    }
                } else {
                    FailureCause::LostContact
                }
            } else if far {
                FailureCause::OffTarget
            } else {
                continue;
            };
            return (false, Some(Failure { frame: f, cause }));
        }
        (true, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(lift: f64, contact: bool, held: bool) -> FrameState {
        FrameState {
            lift,
            contact,
            support: false,
            held,
            position: Vector3::zeros(),
        }
    }

    /// The paper's rule counts a lift while touching; the held variant also asks for the
    /// held condition, so an object flung upward past a grazing link is not a success.
    #[test]
    fn the_lift_rules_tell_a_held_lift_from_a_fling() {
        let rest = state(0.0, true, false);
        let fling = [rest, state(0.06, true, false), state(0.09, false, false)];
        assert!(first_lift(&fling, 0.05, false).is_some());
        assert!(first_lift(&fling, 0.05, true).is_none());
        assert_eq!(first_lift(&fling, 0.05, false), Some(1));
        let carried = [rest, state(0.03, true, true), state(0.06, true, true)];
        assert_eq!(first_lift(&carried, 0.05, false), Some(2));
        assert_eq!(first_lift(&carried, 0.05, true), Some(2));
        let low = [rest, state(0.04, true, true)];
        assert!(first_lift(&low, 0.05, false).is_none() && first_lift(&low, 0.05, true).is_none());
        let untouched = [rest, state(0.2, false, false)];
        assert!(first_lift(&untouched, 0.05, false).is_none());
    }
}
