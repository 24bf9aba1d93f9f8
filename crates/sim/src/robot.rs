//! A robot of a URDF tree as a rapier multibody: links joined by fixed joints are merged into
//! one body (their colliders and mass properties combined), every revolute joint becomes a
//! multibody joint with its URDF limits and a force-based PD motor.

use std::collections::HashMap;
use std::path::Path;

use flowhoi_retarget::tree::{CollisionShape, JointKind, KinematicTree};
use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rapier3d::prelude::{MassProperties, SharedShape};

use crate::error::{Error, Result};

/// Vertices and triangles.
pub type TriangleMesh = (Vec<Point3<f32>>, Vec<[u32; 3]>);

/// One rigid body of the robot: one URDF link and the links fixed to it.
#[derive(Clone)]
pub(crate) struct BodySpec {
    /// The URDF link this body is made of (the first of the merged ones).
    pub name: String,
    /// Index of the parent body.
    pub parent: Option<usize>,
    /// The joint to the parent.
    pub joint: Option<JointSpec>,
    /// Colliders in the body frame.
    pub colliders: Vec<(SharedShape, Isometry3<f32>)>,
    /// Mass properties in the body frame.
    pub mass: MassProperties,
    /// `body_T_link` for each URDF link merged into this body (tree link index → pose).
    pub links: Vec<(usize, Isometry3<f64>)>,
}

/// A revolute joint to the parent body.
#[derive(Debug, Clone, Copy)]
pub(crate) struct JointSpec {
    /// The joint frame in the parent body, its x axis the rotation axis.
    pub frame1: Isometry3<f32>,
    /// The joint frame in the child body, its x axis the rotation axis.
    pub frame2: Isometry3<f32>,
    /// Limits, rad.
    pub limits: [f32; 2],
    /// The tree's degree of freedom it drives.
    pub dof: usize,
}

/// A robot ready to be put into a [`crate::World`]: bodies in topological order (0 is the
/// root, which follows the base trajectory), each actuated joint in the tree's dof order.
#[derive(Clone)]
pub struct RobotModel {
    name: String,
    pub(crate) bodies: Vec<BodySpec>,
    /// The body of each dof.
    pub(crate) dof_body: Vec<usize>,
    /// `root_body_T_tree_root`: the tree's root frame in the root body (identity: the root
    /// body is the tree's root link).
    dof_names: Vec<String>,
    /// Tree link index → (body, `body_T_link`).
    link_body: HashMap<usize, (usize, Isometry3<f64>)>,
    flexion: Vec<bool>,
}

impl std::fmt::Debug for RobotModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RobotModel")
            .field("name", &self.name)
            .field("bodies", &self.bodies.len())
            .field("dofs", &self.dof_names)
            .finish()
    }
}

fn to_f32(p: &Isometry3<f64>) -> Isometry3<f32> {
    p.cast::<f32>()
}

/// The rotation taking `x` to `axis`.
fn x_to(axis: &Unit<Vector3<f64>>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(&Vector3::x(), axis).unwrap_or_else(|| {
        // axis = −x: half a turn about z.
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
    })
}

/// The vertices of an OBJ file, scaled.
fn obj_points(path: &Path, scale: [f64; 3]) -> Result<Vec<Point3<f32>>> {
    let (models, _) =
        tobj::load_obj(path, &tobj::GPU_LOAD_OPTIONS).map_err(|e| Error::MeshFile {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    let mut points = Vec::new();
    for m in &models {
        for p in m.mesh.positions.chunks_exact(3) {
            points.push(Point3::new(
                (f64::from(p[0]) * scale[0]) as f32,
                (f64::from(p[1]) * scale[1]) as f32,
                (f64::from(p[2]) * scale[2]) as f32,
            ));
        }
    }
    Ok(points)
}

fn shape_of(robot: &str, link: &str, shape: &CollisionShape) -> Result<SharedShape> {
    let bad = |reason: String| Error::Robot {
        robot: robot.into(),
        reason: format!("link `{link}`: {reason}"),
    };
    Ok(match shape {
        CollisionShape::Box { size } => SharedShape::cuboid(
            (size[0] / 2.0) as f32,
            (size[1] / 2.0) as f32,
            (size[2] / 2.0) as f32,
        ),
        CollisionShape::Sphere { radius } => SharedShape::ball(*radius as f32),
        // Along z in URDF; rapier's cylinder is along y. The caller rotates it.
        CollisionShape::Cylinder { radius, length } => {
            SharedShape::cylinder((length / 2.0) as f32, *radius as f32)
        }
        CollisionShape::Capsule { radius, length } => {
            SharedShape::capsule_z((length / 2.0) as f32, *radius as f32)
        }
        CollisionShape::Mesh { path, scale } => {
            let points = obj_points(path, *scale)?;
            SharedShape::convex_hull(&points).ok_or_else(|| {
                bad(format!(
                    "collision mesh {} has no convex hull (fewer than 4 points or flat)",
                    path.display()
                ))
            })?
        }
        other => return Err(bad(format!("unsupported collision shape {other:?}"))),
    })
}

impl RobotModel {
    /// Builds the robot of `tree`. Only revolute (and fixed) joints are supported: the Allegro
    /// hand has 16 revolute joints.
    ///
    /// # Errors
    /// [`Error::Robot`] for a prismatic or continuous joint, a collision mesh without volume or
    /// a body without mass; [`Error::MeshFile`] for an unreadable collision mesh.
    pub fn from_tree(tree: &KinematicTree) -> Result<Self> {
        let robot = tree.name().to_string();
        let n = tree.num_links();
        // body index and body_T_link per tree link.
        let mut body_of: Vec<(usize, Isometry3<f64>)> = Vec::with_capacity(n);
        let mut bodies: Vec<BodySpec> = Vec::new();
        let mut dof_body = vec![usize::MAX; tree.num_dofs()];
        for link in 0..n {
            let name = tree.link_name(link)?.to_string();
            let (body, body_t_link) = match tree.parent_joint(link) {
                None => {
                    bodies.push(BodySpec {
                        name: name.clone(),
                        parent: None,
                        joint: None,
                        colliders: Vec::new(),
                        mass: MassProperties::default(),
                        links: Vec::new(),
                    });
                    (0, Isometry3::identity())
                }
                Some(j) => {
                    let joint = &tree.joints()[j];
                    let (pb, pb_t_parent) = body_of[joint.parent];
                    let at = pb_t_parent * joint.origin;
                    match joint.kind {
                        JointKind::Fixed => (pb, at),
                        JointKind::Revolute => {
                            let a =
                                Isometry3::from_parts(Translation3::identity(), x_to(&joint.axis));
                            let dof = joint.dof.ok_or_else(|| Error::Robot {
                                robot: robot.clone(),
                                reason: format!("revolute joint `{}` drives no dof", joint.name),
                            })?;
                            bodies.push(BodySpec {
                                name: name.clone(),
                                parent: Some(pb),
                                joint: Some(JointSpec {
                                    frame1: to_f32(&(at * a)),
                                    frame2: to_f32(&a),
                                    limits: [joint.limits.0 as f32, joint.limits.1 as f32],
                                    dof,
                                }),
                                colliders: Vec::new(),
                                mass: MassProperties::default(),
                                links: Vec::new(),
                            });
                            dof_body[dof] = bodies.len() - 1;
                            (bodies.len() - 1, Isometry3::identity())
                        }
                        other => {
                            return Err(Error::Robot {
                                robot,
                                reason: format!(
                                    "joint `{}` is {other:?}: only revolute and fixed joints \
                                     are simulated",
                                    joint.name
                                ),
                            });
                        }
                    }
                }
            };
            body_of.push((body, body_t_link));
            let b = &mut bodies[body];
            b.links.push((link, body_t_link));
            for c in tree.collisions(link)? {
                let mut origin = body_t_link * c.origin;
                if matches!(c.shape, CollisionShape::Cylinder { .. }) {
                    origin *= UnitQuaternion::from_axis_angle(
                        &Vector3::x_axis(),
                        std::f64::consts::FRAC_PI_2,
                    );
                }
                b.colliders
                    .push((shape_of(&robot, &name, &c.shape)?, to_f32(&origin)));
            }
            if let Some(i) = tree.inertial(link)? {
                let frame = body_t_link * i.origin;
                let r = frame.rotation.to_rotation_matrix();
                let inertia: Matrix3<f64> = r.matrix() * i.inertia * r.matrix().transpose();
                b.mass += MassProperties::with_inertia_matrix(
                    Point3::from(frame.translation.vector.cast::<f32>()),
                    i.mass as f32,
                    inertia.cast::<f32>(),
                );
            }
        }
        for b in &bodies {
            if b.mass.mass().partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                return Err(Error::Robot {
                    robot,
                    reason: format!("body `{}` has no mass (no <inertial> on its links)", b.name),
                });
            }
        }
        let link_body = body_of.iter().copied().enumerate().collect();
        let flexion = tree
            .limits()
            .iter()
            .map(|&(lo, hi)| hi - lo > 1.0 && hi > 0.9)
            .collect();
        Ok(RobotModel {
            name: robot,
            bodies,
            dof_body,
            dof_names: tree.dof_names(),
            link_body,
            flexion,
        })
    }

    /// The robot's name (the URDF's).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of rigid bodies (links merged through fixed joints count once).
    pub fn num_bodies(&self) -> usize {
        self.bodies.len()
    }

    /// The actuated joints, in the tree's dof order.
    pub fn dof_names(&self) -> &[String] {
        &self.dof_names
    }

    /// Per dof, whether it is a flexion joint: a range over 1 rad that closes toward positive
    /// angles (on the Allegro: joints 1–3 of each finger and all four thumb joints; not the
    /// three ±0.47 rad abduction joints). The grip bias moves these.
    pub fn flexion(&self) -> &[bool] {
        &self.flexion
    }

    /// Total mass, kg.
    pub fn mass(&self) -> f64 {
        self.bodies.iter().map(|b| f64::from(b.mass.mass())).sum()
    }

    /// The body carrying tree link `link`, and `body_T_link`.
    pub fn link_body(&self, link: usize) -> Option<(usize, Isometry3<f64>)> {
        self.link_body.get(&link).copied()
    }

    /// The collision geometry of every body as one triangle mesh each, in the body frame
    /// (what the physics sees: boxes, convex hulls, spheres; for `.glb` export and sheets).
    pub fn body_meshes(&self) -> Vec<TriangleMesh> {
        self.bodies
            .iter()
            .map(|b| {
                let (mut v, mut f) = (Vec::new(), Vec::new());
                for (shape, origin) in &b.colliders {
                    let (pv, pf) = if let Some(c) = shape.as_cuboid() {
                        c.to_trimesh()
                    } else if let Some(c) = shape.as_convex_polyhedron() {
                        c.to_trimesh()
                    } else if let Some(c) = shape.as_ball() {
                        c.to_trimesh(12, 6)
                    } else if let Some(c) = shape.as_cylinder() {
                        c.to_trimesh(16)
                    } else if let Some(c) = shape.as_capsule() {
                        c.to_trimesh(12, 6)
                    } else {
                        continue;
                    };
                    let base = v.len() as u32;
                    v.extend(pv.iter().map(|p| origin * p));
                    f.extend(pf.iter().map(|t| t.map(|i| i + base)));
                }
                (v, f)
            })
            .collect()
    }

    /// The name of body `i` (its first URDF link).
    pub fn body_name(&self, i: usize) -> Option<&str> {
        self.bodies.get(i).map(|b| b.name.as_str())
    }
}
