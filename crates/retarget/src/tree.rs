//! Kinematic trees built from URDF: forward kinematics, analytic Jacobians, joint limits and mesh
//! paths.
//!
//! Frames: every pose returned here is the pose of a link frame in the **root link's frame**.
//! Joint values are addressed by name ([`KinematicTree::dof_index`]); the default order of the
//! degrees of freedom is the order in which the movable joints appear in the URDF file, and
//! nothing relies on it being anything in particular.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::error::{Error, Result};

/// The motion a joint allows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum JointKind {
    /// No motion; not a degree of freedom (urdf-rs reports limits `[0, 0]` for these, which are
    /// ignored).
    Fixed,
    /// Rotation about the axis, within limits.
    Revolute,
    /// Rotation about the axis, unlimited.
    Continuous,
    /// Translation along the axis, within limits.
    Prismatic,
}

/// One joint of the tree.
#[derive(Debug, Clone)]
pub struct Joint {
    /// The joint's name in the URDF.
    pub name: String,
    /// Its type.
    pub kind: JointKind,
    /// Index of the parent link.
    pub parent: usize,
    /// Index of the child link.
    pub child: usize,
    /// `parent_T_joint`: the joint frame in the parent link's frame (URDF `<origin>`).
    pub origin: Isometry3<f64>,
    /// The unit axis, in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// `(lower, upper)`: radians or metres; infinite for continuous joints.
    pub limits: (f64, f64),
    /// The degree of freedom this joint drives, if it is movable.
    pub dof: Option<usize>,
    /// URDF `<limit effort>`: the actuator's force (N) or torque (N·m) bound; 0 when absent.
    pub effort: f64,
    /// URDF `<limit velocity>`: the speed bound (rad/s or m/s); 0 when absent.
    pub velocity: f64,
}

/// A visual mesh of a link, with its file resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct VisualMesh {
    /// The resolved path on disk.
    pub path: PathBuf,
    /// Per-axis scale from the URDF (`[1, 1, 1]` when absent).
    pub scale: [f64; 3],
    /// `link_T_mesh`.
    pub origin: Isometry3<f64>,
}

/// The geometry of a collision element (URDF `<collision><geometry>`), in metres.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum CollisionShape {
    /// A box with these full side lengths, centred on the origin.
    Box {
        /// Side lengths along x, y, z.
        size: [f64; 3],
    },
    /// A sphere about the origin.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// A cylinder along the origin's z axis, centred on it.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Full length.
        length: f64,
    },
    /// A capsule along z: a cylinder of `length` capped by hemispheres.
    Capsule {
        /// Radius.
        radius: f64,
        /// Length of the cylindrical part.
        length: f64,
    },
    /// A mesh file, resolved like the visual meshes.
    Mesh {
        /// The resolved path on disk.
        path: PathBuf,
        /// Per-axis scale.
        scale: [f64; 3],
    },
}

/// A collision element of a link.
#[derive(Debug, Clone, PartialEq)]
pub struct Collision {
    /// Its geometry.
    pub shape: CollisionShape,
    /// `link_T_geometry`.
    pub origin: Isometry3<f64>,
}

/// The mass properties of a link (URDF `<inertial>`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertial {
    /// Mass, kg.
    pub mass: f64,
    /// `link_T_inertial`: the centre of mass and the frame of [`Self::inertia`].
    pub origin: Isometry3<f64>,
    /// The inertia tensor about the centre of mass, kg·m², in the inertial frame.
    pub inertia: nalgebra::Matrix3<f64>,
}

#[derive(Debug, Clone)]
enum RawShape {
    Resolved(CollisionShape),
    Mesh(String, [f64; 3]),
}

#[derive(Debug, Clone)]
struct Link {
    name: String,
    parent_joint: Option<usize>,
    meshes: Vec<(String, [f64; 3], Isometry3<f64>)>,
    collisions: Vec<(RawShape, Isometry3<f64>)>,
    inertial: Option<Inertial>,
    /// Degrees of freedom on the path from the root to this link, root first.
    dof_chain: Vec<usize>,
}

/// A robot as an immutable kinematic tree.
///
/// # Example
/// ```
/// use flowhoi_retarget::tree::KinematicTree;
/// let urdf = r#"<robot name="arm">
///   <link name="base"/><link name="tip"/>
///   <joint name="j" type="revolute">
///     <parent link="base"/><child link="tip"/>
///     <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
///     <limit lower="-1" upper="1" effort="1" velocity="1"/>
///   </joint>
/// </robot>"#;
/// let tree = KinematicTree::from_urdf_str(urdf, None)?;
/// assert_eq!(tree.num_dofs(), 1);
/// let poses = tree.link_poses(&[0.5])?;
/// let tip = tree.link_index("tip")?;
/// assert!((poses[tip].translation.vector.z - 0.1).abs() < 1e-12);
/// # Ok::<(), flowhoi_retarget::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct KinematicTree {
    name: String,
    /// Links in topological order (every parent before its children); index 0 is the root.
    links: Vec<Link>,
    /// `joints[k]` is the parent joint of `links[k + 1]`.
    joints: Vec<Joint>,
    /// `dofs[d]` = index into `joints`.
    dofs: Vec<usize>,
    base_dir: Option<PathBuf>,
    package_roots: HashMap<String, PathBuf>,
}

fn isometry_from_pose(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [r, p, yaw] = pose.rpy.0;
    // URDF rpy: fixed-axis roll about x, then pitch about y, then yaw about z: R = Rz Ry Rx.
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, p, yaw),
    )
}

fn finite_isometry(p: &Isometry3<f64>) -> bool {
    p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite())
}

fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() && v >= 0.0 { v } else { 0.0 }
}

/// The deepest element nesting a URDF may have. Real ones nest 5 to 8 deep (robot, link,
/// visual, geometry, mesh; gazebo and transmission blocks); urdf-rs converts elements
/// recursively and overflows the stack at a few thousand levels (a stack overflow aborts the
/// process: no error can be returned from it).
pub const MAX_URDF_DEPTH: usize = 64;

/// `urdf_rs::read_from_string` after [`xml_depth`] has bounded the nesting.
fn parse_urdf(text: &str, origin: &str) -> Result<urdf_rs::Robot> {
    let depth = xml_depth(text.as_bytes(), MAX_URDF_DEPTH);
    if depth > MAX_URDF_DEPTH {
        return Err(Error::UrdfParse {
            origin: origin.into(),
            message: format!("elements nested more than {MAX_URDF_DEPTH} deep"),
        });
    }
    // urdf-rs parses with RustyXML, reorders the elements and prints them back before serde
    // reads them; RustyXML's printer `expect`s a namespace prefix that some namespaced inputs
    // lack (found by fuzzing, `fuzz/regressions/urdf/namespace_prefix_panic`). The call only
    // reads `text`, so a panic inside it is caught and returned as a parse error.
    let parsed = std::panic::catch_unwind(|| urdf_rs::read_from_string(text)).map_err(|_| {
        Error::UrdfParse {
            origin: origin.into(),
            message: "urdf-rs panicked on this file (an XML namespace its printer cannot \
                      bind)"
                .into(),
        }
    })?;
    parsed.map_err(|e| Error::UrdfParse {
        origin: origin.into(),
        message: e.to_string(),
    })
}

/// The element nesting depth of XML text, counted conservatively (never less than a parser
/// sees): comments, CDATA, processing instructions and declarations are skipped, quoted
/// attribute values may hold `>`, and `<a/>` opens nothing. Stops as soon as the depth passes
/// `limit` (so it returns `limit + 1` at most) or the text ends inside a construct (the parser
/// then reports the error). Linear in the text.
fn xml_depth(text: &[u8], limit: usize) -> usize {
    let find = |from: usize, pat: &[u8]| {
        text.get(from..)
            .and_then(|rest| rest.windows(pat.len()).position(|w| w == pat))
            .map(|i| from + i + pat.len())
    };
    let (mut i, mut depth, mut deepest) = (0, 0usize, 0usize);
    while let Some(lt) = text
        .get(i..)
        .and_then(|r| r.iter().position(|&b| b == b'<'))
    {
        let at = i + lt;
        let rest = &text[at..];
        let next = if rest.starts_with(b"<!--") {
            find(at + 4, b"-->")
        } else if rest.starts_with(b"<![CDATA[") {
            find(at + 9, b"]]>")
        } else if rest.starts_with(b"<?") {
            find(at + 2, b"?>")
        } else if rest.starts_with(b"<!") {
            // A declaration; an internal DTD subset in [...] may hold '>'.
            let mut brackets = 0i64;
            text[at..].iter().enumerate().find_map(|(k, &b)| {
                match b {
                    b'[' => brackets += 1,
                    b']' => brackets -= 1,
                    b'>' if brackets <= 0 => return Some(at + k + 1),
                    _ => {}
                }
                None
            })
        } else if rest.starts_with(b"</") {
            depth = depth.saturating_sub(1);
            find(at + 2, b">")
        } else {
            // An opening tag: to its '>' outside quotes.
            let mut quote = None;
            let end = text[at + 1..].iter().enumerate().find_map(|(k, &b)| {
                match (quote, b) {
                    (None, b'"' | b'\'') => quote = Some(b),
                    (Some(q), _) if b == q => quote = None,
                    (None, b'>') => return Some(at + 1 + k),
                    _ => {}
                }
                None
            });
            if let Some(e) = end
                && text[e - 1] != b'/'
            {
                depth += 1;
                deepest = deepest.max(depth);
                if deepest > limit {
                    return deepest;
                }
            }
            end.map(|e| e + 1)
        };
        match next {
            Some(n) => i = n,
            None => break,
        }
    }
    deepest
}

impl KinematicTree {
    /// Reads a URDF file. Relative mesh paths resolve against the file's folder.
    pub fn from_urdf_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = flowhoi_hoi_repr::npy::read_text(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let robot = parse_urdf(&text, &path.display().to_string())?;
        Self::from_robot(&robot, path.parent().map(Path::to_path_buf))
    }

    /// Parses URDF text. `base_dir` is where relative mesh paths resolve (None: meshes with
    /// relative paths cannot be resolved, kinematics still work).
    pub fn from_urdf_str(text: &str, base_dir: Option<&Path>) -> Result<Self> {
        let robot = parse_urdf(text, "<string>")?;
        Self::from_robot(&robot, base_dir.map(Path::to_path_buf))
    }

    /// Builds the tree from a parsed urdf-rs robot.
    ///
    /// Checks: unique link and joint names, joints refer to declared links, each link has at
    /// most one parent joint, exactly one root, every link reachable (no cycles), supported joint
    /// types, finite non-zero axes and ordered limits.
    pub fn from_robot(robot: &urdf_rs::Robot, base_dir: Option<PathBuf>) -> Result<Self> {
        let mut index: HashMap<&str, usize> = HashMap::new();
        for (i, link) in robot.links.iter().enumerate() {
            if index.insert(link.name.as_str(), i).is_some() {
                return Err(Error::DuplicateLink {
                    name: link.name.clone(),
                });
            }
        }
        let mut joint_names: HashMap<&str, usize> = HashMap::new();
        let mut parent_of: Vec<Option<usize>> = vec![None; robot.links.len()];
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
        for (j, joint) in robot.joints.iter().enumerate() {
            if joint_names.insert(joint.name.as_str(), j).is_some() {
                return Err(Error::DuplicateJoint {
                    name: joint.name.clone(),
                });
            }
            let find = |name: &str| {
                index.get(name).copied().ok_or_else(|| Error::MissingLink {
                    joint: joint.name.clone(),
                    link: name.to_string(),
                })
            };
            let p = find(&joint.parent.link)?;
            let c = find(&joint.child.link)?;
            if let Some(prev) = parent_of[c] {
                return Err(Error::MultipleParents {
                    link: joint.child.link.clone(),
                    first: robot.joints[prev].name.clone(),
                    second: joint.name.clone(),
                });
            }
            parent_of[c] = Some(j);
            children[p].push(j);
        }
        let roots: Vec<usize> = (0..robot.links.len())
            .filter(|&i| parent_of[i].is_none())
            .collect();
        let root = match roots.as_slice() {
            [] => return Err(Error::NoRoot),
            [r] => *r,
            many => {
                return Err(Error::MultipleRoots {
                    roots: many.iter().map(|&i| robot.links[i].name.clone()).collect(),
                });
            }
        };

        // Breadth-first from the root: topological order; children in joint declaration order.
        let mut order = vec![root];
        let mut new_index = vec![usize::MAX; robot.links.len()];
        new_index[root] = 0;
        let mut head = 0;
        while head < order.len() {
            let l = order[head];
            head += 1;
            for &j in &children[l] {
                let c = index[robot.joints[j].child.link.as_str()];
                new_index[c] = order.len();
                order.push(c);
            }
        }
        if let Some(unreached) = (0..robot.links.len()).find(|&i| new_index[i] == usize::MAX) {
            return Err(Error::Cycle {
                link: robot.links[unreached].name.clone(),
            });
        }

        // Degrees of freedom in URDF declaration order of the movable joints.
        let mut dof_of_joint: Vec<Option<usize>> = vec![None; robot.joints.len()];
        let mut next_dof = 0;
        for (j, joint) in robot.joints.iter().enumerate() {
            match joint.joint_type {
                urdf_rs::JointType::Fixed => {}
                urdf_rs::JointType::Revolute
                | urdf_rs::JointType::Continuous
                | urdf_rs::JointType::Prismatic => {
                    dof_of_joint[j] = Some(next_dof);
                    next_dof += 1;
                }
                ref other => {
                    return Err(Error::UnsupportedJoint {
                        joint: joint.name.clone(),
                        kind: format!("{other:?}").to_lowercase(),
                    });
                }
            }
        }

        let mut links = Vec::with_capacity(order.len());
        let mut joints = Vec::with_capacity(order.len().saturating_sub(1));
        let mut dofs = vec![0usize; next_dof];
        for &old in &order {
            let src = &robot.links[old];
            let mut meshes = Vec::new();
            for visual in &src.visual {
                if let urdf_rs::Geometry::Mesh { filename, scale } = &visual.geometry {
                    let scale = scale.map(|s| s.0).unwrap_or([1.0; 3]);
                    meshes.push((filename.clone(), scale, isometry_from_pose(&visual.origin)));
                }
            }
            let mut collisions = Vec::new();
            for c in &src.collision {
                let bad = |what: &str| Error::InvalidLink {
                    link: src.name.clone(),
                    reason: format!("collision {what} is not positive and finite"),
                };
                let positive = |v: f64| v.is_finite() && v > 0.0;
                let shape = match &c.geometry {
                    urdf_rs::Geometry::Box { size } => {
                        if !size.0.iter().all(|&v| positive(v)) {
                            return Err(bad("box size"));
                        }
                        RawShape::Resolved(CollisionShape::Box { size: size.0 })
                    }
                    urdf_rs::Geometry::Sphere { radius } => {
                        if !positive(*radius) {
                            return Err(bad("sphere radius"));
                        }
                        RawShape::Resolved(CollisionShape::Sphere { radius: *radius })
                    }
                    urdf_rs::Geometry::Cylinder { radius, length } => {
                        if !positive(*radius) || !positive(*length) {
                            return Err(bad("cylinder size"));
                        }
                        RawShape::Resolved(CollisionShape::Cylinder {
                            radius: *radius,
                            length: *length,
                        })
                    }
                    urdf_rs::Geometry::Capsule { radius, length } => {
                        if !(positive(*radius) && length.is_finite() && *length >= 0.0) {
                            return Err(bad("capsule size"));
                        }
                        RawShape::Resolved(CollisionShape::Capsule {
                            radius: *radius,
                            length: *length,
                        })
                    }
                    urdf_rs::Geometry::Mesh { filename, scale } => {
                        let scale = scale.map(|s| s.0).unwrap_or([1.0; 3]);
                        if !scale.iter().all(|v| v.is_finite() && *v != 0.0) {
                            return Err(bad("mesh scale"));
                        }
                        RawShape::Mesh(filename.clone(), scale)
                    }
                };
                let origin = isometry_from_pose(&c.origin);
                if !finite_isometry(&origin) {
                    return Err(bad("origin"));
                }
                collisions.push((shape, origin));
            }
            let inertial = {
                let i = &src.inertial;
                let t = &i.inertia;
                let inertia = nalgebra::Matrix3::new(
                    t.ixx, t.ixy, t.ixz, t.ixy, t.iyy, t.iyz, t.ixz, t.iyz, t.izz,
                );
                let origin = isometry_from_pose(&i.origin);
                let m = i.mass.value;
                let valid = m.is_finite()
                    && m >= 0.0
                    && inertia.iter().all(|v| v.is_finite())
                    && finite_isometry(&origin);
                if !valid {
                    return Err(Error::InvalidLink {
                        link: src.name.clone(),
                        reason: "inertial mass, origin or tensor is negative or not finite".into(),
                    });
                }
                // urdf-rs fills an absent <inertial> with zeros: no mass properties.
                (m > 0.0).then_some(Inertial {
                    mass: m,
                    origin,
                    inertia,
                })
            };
            let (parent_joint, dof_chain) = match parent_of[old] {
                None => (None, Vec::new()),
                Some(j) => {
                    let uj = &robot.joints[j];
                    let kind = match uj.joint_type {
                        urdf_rs::JointType::Fixed => JointKind::Fixed,
                        urdf_rs::JointType::Revolute => JointKind::Revolute,
                        urdf_rs::JointType::Continuous => JointKind::Continuous,
                        _ => JointKind::Prismatic,
                    };
                    let axis_v = Vector3::from(uj.axis.xyz.0);
                    let axis = if kind == JointKind::Fixed {
                        Unit::new_normalize(Vector3::z())
                    } else {
                        let n = axis_v.norm();
                        if !(n.is_finite() && n > 1e-12) {
                            return Err(Error::InvalidJoint {
                                joint: uj.name.clone(),
                                reason: format!("axis {:?} is zero or not finite", uj.axis.xyz.0),
                            });
                        }
                        Unit::new_normalize(axis_v)
                    };
                    let limits = match kind {
                        JointKind::Fixed => (0.0, 0.0),
                        JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
                        _ => {
                            let (lo, hi) = (uj.limit.lower, uj.limit.upper);
                            if lo.is_nan() || hi.is_nan() || lo > hi {
                                return Err(Error::InvalidJoint {
                                    joint: uj.name.clone(),
                                    reason: format!("limits [{lo}, {hi}] are not ordered"),
                                });
                            }
                            (lo, hi)
                        }
                    };
                    let origin = isometry_from_pose(&uj.origin);
                    if !origin.translation.vector.iter().all(|v| v.is_finite())
                        || !origin.rotation.coords.iter().all(|v| v.is_finite())
                    {
                        return Err(Error::InvalidJoint {
                            joint: uj.name.clone(),
                            reason: "origin is not finite".into(),
                        });
                    }
                    let parent = new_index[index[uj.parent.link.as_str()]];
                    let mut chain = links
                        .get(parent)
                        .map(|l: &Link| l.dof_chain.clone())
                        .unwrap_or_default();
                    if let Some(d) = dof_of_joint[j] {
                        dofs[d] = joints.len();
                        chain.push(d);
                    }
                    joints.push(Joint {
                        name: uj.name.clone(),
                        kind,
                        parent,
                        child: new_index[old],
                        origin,
                        axis,
                        limits,
                        dof: dof_of_joint[j],
                        effort: finite_or_zero(uj.limit.effort),
                        velocity: finite_or_zero(uj.limit.velocity),
                    });
                    (Some(joints.len() - 1), chain)
                }
            };
            links.push(Link {
                name: src.name.clone(),
                parent_joint,
                meshes,
                collisions,
                inertial,
                dof_chain,
            });
        }
        Ok(Self {
            name: robot.name.clone(),
            links,
            joints,
            dofs,
            base_dir,
            package_roots: HashMap::new(),
        })
    }

    /// Lets `package://name/...` mesh paths resolve under `root`.
    pub fn with_package_root(mut self, name: impl Into<String>, root: impl Into<PathBuf>) -> Self {
        self.package_roots.insert(name.into(), root.into());
        self
    }

    /// The robot's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of links.
    pub fn num_links(&self) -> usize {
        self.links.len()
    }

    /// Number of degrees of freedom (movable joints).
    pub fn num_dofs(&self) -> usize {
        self.dofs.len()
    }

    /// Link names, in the tree's topological order (root first).
    pub fn link_names(&self) -> impl Iterator<Item = &str> {
        self.links.iter().map(|l| l.name.as_str())
    }

    /// The joints, `joints()[k]` being the parent joint of link `k + 1`.
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// Names of the movable joints in degree-of-freedom order.
    pub fn dof_names(&self) -> Vec<String> {
        self.dofs
            .iter()
            .map(|&j| self.joints[j].name.clone())
            .collect()
    }

    /// `(lower, upper)` limits per degree of freedom.
    pub fn limits(&self) -> Vec<(f64, f64)> {
        self.dofs.iter().map(|&j| self.joints[j].limits).collect()
    }

    /// Index of the link called `name`.
    pub fn link_index(&self, name: &str) -> Result<usize> {
        self.links
            .iter()
            .position(|l| l.name == name)
            .ok_or_else(|| Error::UnknownLink {
                name: name.to_string(),
                robot: self.name.clone(),
                available: self
                    .links
                    .iter()
                    .map(|l| l.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Degree-of-freedom index of the movable joint called `name`.
    pub fn dof_index(&self, name: &str) -> Result<usize> {
        self.dofs
            .iter()
            .position(|&j| self.joints[j].name == name)
            .ok_or_else(|| Error::UnknownJoint {
                name: name.to_string(),
                robot: self.name.clone(),
                available: self.dof_names().join(", "),
            })
    }

    /// The degrees of freedom that move link `link`, root first.
    pub fn dof_chain(&self, link: usize) -> &[usize] {
        self.links.get(link).map_or(&[], |l| l.dof_chain.as_slice())
    }

    /// Reorders `values`, given in the order of `names`, into this tree's dof order.
    pub fn dofs_from_named(&self, names: &[&str], values: &[f64]) -> Result<Vec<f64>> {
        if names.len() != self.num_dofs() || values.len() != self.num_dofs() {
            return Err(Error::ShapeMismatch {
                what: "named joint values".into(),
                expected: format!("{} names and values", self.num_dofs()),
                got: format!("{} names, {} values", names.len(), values.len()),
            });
        }
        let mut out = vec![f64::NAN; self.num_dofs()];
        for (name, &v) in names.iter().zip(values) {
            out[self.dof_index(name)?] = v;
        }
        if let Some(d) = out.iter().position(|v| v.is_nan()) {
            return Err(Error::ShapeMismatch {
                what: "named joint values".into(),
                expected: format!("every joint once; `{}` missing", self.dof_names()[d]),
                got: "a repeated name".into(),
            });
        }
        Ok(out)
    }

    fn check_q(&self, q: &[f64]) -> Result<()> {
        if q.len() != self.num_dofs() {
            return Err(Error::ShapeMismatch {
                what: format!("joint values of `{}`", self.name),
                expected: format!("{} values", self.num_dofs()),
                got: format!("{} values", q.len()),
            });
        }
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: format!("joint values of `{}`", self.name),
                frame: 0,
                index: i,
            });
        }
        Ok(())
    }

    /// `root_T_link` for every link (indexed like [`Self::link_names`]).
    pub fn link_poses(&self, q: &[f64]) -> Result<Vec<Isometry3<f64>>> {
        self.check_q(q)?;
        let mut out = vec![Isometry3::identity(); self.links.len()];
        self.link_poses_into(q, &mut out);
        Ok(out)
    }

    /// Forward kinematics into a caller-owned buffer; `q` and `out` must have the tree's sizes.
    pub(crate) fn link_poses_into(&self, q: &[f64], out: &mut [Isometry3<f64>]) {
        out[0] = Isometry3::identity();
        for (k, joint) in self.joints.iter().enumerate() {
            let parent = out[joint.parent];
            let motion = match (joint.kind, joint.dof) {
                (JointKind::Revolute | JointKind::Continuous, Some(d)) => Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_axis_angle(&joint.axis, q[d]),
                ),
                (JointKind::Prismatic, Some(d)) => Isometry3::from_parts(
                    Translation3::from(joint.axis.into_inner() * q[d]),
                    UnitQuaternion::identity(),
                ),
                _ => Isometry3::identity(),
            };
            out[k + 1] = parent * joint.origin * motion;
        }
    }

    /// Column `d` of the position Jacobian of a point `p` (root frame) fixed to a link whose
    /// chain contains dof `d`, given the link poses from forward kinematics.
    pub(crate) fn point_jacobian_column(
        &self,
        poses: &[Isometry3<f64>],
        dof: usize,
        p: &Vector3<f64>,
    ) -> Vector3<f64> {
        let joint = &self.joints[self.dofs[dof]];
        let child = &poses[joint.child];
        let axis = child.rotation * joint.axis.into_inner();
        match joint.kind {
            JointKind::Prismatic => axis,
            _ => axis.cross(&(p - child.translation.vector)),
        }
    }

    /// Angular-velocity column of dof `d` (zero for prismatic joints).
    pub(crate) fn angular_jacobian_column(
        &self,
        poses: &[Isometry3<f64>],
        dof: usize,
    ) -> Vector3<f64> {
        let joint = &self.joints[self.dofs[dof]];
        match joint.kind {
            JointKind::Prismatic => Vector3::zeros(),
            _ => poses[joint.child].rotation * joint.axis.into_inner(),
        }
    }

    /// The position Jacobian of a point fixed to `link`, from the link poses of
    /// [`Self::link_poses`]: `(dof, ∂p/∂q_dof)` for each dof of the link's chain, root first
    /// (every other column is zero). `p` is in the root frame.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when `poses` is not one pose per link or `link` is out of range.
    pub fn point_jacobian(
        &self,
        poses: &[Isometry3<f64>],
        link: usize,
        p: &Vector3<f64>,
    ) -> Result<Vec<(usize, Vector3<f64>)>> {
        if poses.len() != self.links.len() {
            return Err(Error::ShapeMismatch {
                what: "link poses".into(),
                expected: self.links.len().to_string(),
                got: poses.len().to_string(),
            });
        }
        let l = self.link(link)?;
        Ok(l.dof_chain
            .iter()
            .map(|&d| (d, self.point_jacobian_column(poses, d, p)))
            .collect())
    }

    /// The `3 × num_dofs` position Jacobian (row-major `[row][dof]`) of the origin of `link`.
    ///
    /// # Example
    /// ```
    /// # use flowhoi_retarget::tree::KinematicTree;
    /// # let tree = flowhoi_retarget::allegro::tree(flowhoi_hoi_repr::Hand::Right)?;
    /// let q = vec![0.2; tree.num_dofs()];
    /// let tip = tree.link_index("link_3.0_tip")?;
    /// let jac = tree.link_position_jacobian(&q, tip)?;
    /// // A finite-difference check on one joint.
    /// let d = tree.dof_index("joint_2.0")?;
    /// let mut q2 = q.clone();
    /// q2[d] += 1e-6;
    /// let (a, b) = (tree.link_poses(&q)?[tip], tree.link_poses(&q2)?[tip]);
    /// let fd = (b.translation.vector - a.translation.vector) / 1e-6;
    /// assert!((fd.x - jac[0][d]).abs() < 1e-5);
    /// # Ok::<(), flowhoi_retarget::Error>(())
    /// ```
    pub fn link_position_jacobian(&self, q: &[f64], link: usize) -> Result<Vec<Vec<f64>>> {
        self.check_q(q)?;
        if link >= self.links.len() {
            return Err(Error::ShapeMismatch {
                what: "link index".into(),
                expected: format!("< {}", self.links.len()),
                got: link.to_string(),
            });
        }
        let mut poses = vec![Isometry3::identity(); self.links.len()];
        self.link_poses_into(q, &mut poses);
        let p = poses[link].translation.vector;
        let mut jac = vec![vec![0.0; self.num_dofs()]; 3];
        for &d in &self.links[link].dof_chain {
            let c = self.point_jacobian_column(&poses, d, &p);
            for r in 0..3 {
                jac[r][d] = c[r];
            }
        }
        Ok(jac)
    }

    fn link(&self, link: usize) -> Result<&Link> {
        self.links.get(link).ok_or_else(|| Error::ShapeMismatch {
            what: "link index".into(),
            expected: format!("< {}", self.links.len()),
            got: link.to_string(),
        })
    }

    /// A URDF mesh filename of `link` as a path on disk.
    fn resolve(&self, link: &Link, filename: &str) -> Result<PathBuf> {
        let fail = |reason: String| Error::UnresolvedMesh {
            link: link.name.clone(),
            filename: filename.to_string(),
            reason,
        };
        let path = if let Some(rest) = filename.strip_prefix("package://") {
            let (pkg, sub) = rest.split_once('/').unwrap_or((rest, ""));
            let root = self.package_roots.get(pkg).ok_or_else(|| {
                fail(format!(
                    "no root for package `{pkg}` (use with_package_root)"
                ))
            })?;
            root.join(sub)
        } else if let Some(abs) = filename.strip_prefix("file://") {
            PathBuf::from(abs)
        } else if Path::new(filename).is_absolute() {
            PathBuf::from(filename)
        } else {
            let base = self
                .base_dir
                .as_ref()
                .ok_or_else(|| fail("relative path and the URDF was read from a string".into()))?;
            base.join(filename)
        };
        if !path.is_file() {
            return Err(fail(format!("{} does not exist", path.display())));
        }
        Ok(path)
    }

    /// The visual meshes of `link`, with `package://` paths resolved through
    /// [`Self::with_package_root`] and relative paths against the URDF's folder.
    pub fn visual_meshes(&self, link: usize) -> Result<Vec<VisualMesh>> {
        let l = self.link(link)?;
        l.meshes
            .iter()
            .map(|(filename, scale, origin)| {
                Ok(VisualMesh {
                    path: self.resolve(l, filename)?,
                    scale: *scale,
                    origin: *origin,
                })
            })
            .collect()
    }

    /// The collision elements of `link`, mesh paths resolved as in [`Self::visual_meshes`].
    pub fn collisions(&self, link: usize) -> Result<Vec<Collision>> {
        let l = self.link(link)?;
        l.collisions
            .iter()
            .map(|(raw, origin)| {
                let shape = match raw {
                    RawShape::Resolved(s) => s.clone(),
                    RawShape::Mesh(filename, scale) => CollisionShape::Mesh {
                        path: self.resolve(l, filename)?,
                        scale: *scale,
                    },
                };
                Ok(Collision {
                    shape,
                    origin: *origin,
                })
            })
            .collect()
    }

    /// The mass properties of `link`; `None` when its URDF has no `<inertial>` or a zero mass.
    pub fn inertial(&self, link: usize) -> Result<Option<Inertial>> {
        Ok(self.link(link)?.inertial)
    }

    /// The name of `link`.
    pub fn link_name(&self, link: usize) -> Result<&str> {
        Ok(self.link(link)?.name.as_str())
    }

    /// Index of the parent joint of `link` in [`Self::joints`] (None for the root).
    pub fn parent_joint(&self, link: usize) -> Option<usize> {
        self.links.get(link).and_then(|l| l.parent_joint)
    }

    /// The origin of each link in the root frame, as points.
    pub fn link_origins(&self, q: &[f64]) -> Result<Vec<Point3<f64>>> {
        Ok(self
            .link_poses(q)?
            .iter()
            .map(|p| Point3::from(p.translation.vector))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xml_depth_counts_elements_not_markup() {
        let d = |s: &str| xml_depth(s.as_bytes(), 100);
        assert_eq!(d("<robot><link><visual/></link></robot>"), 2);
        assert_eq!(
            d("<?xml version=\"1.0\"?><!-- <a><b><c> --><r><![CDATA[<x><y>]]></r>"),
            1
        );
        assert_eq!(
            d("<!DOCTYPE r [<!ENTITY e \"<a>\">]><r a=\"x>y\" b='<z>'><s/></r>"),
            1
        );
        assert_eq!(d("<r><a><b>"), 3);
        assert_eq!(d("<r a=\"unterminated"), 0);
        assert_eq!(d(""), 0);
        // Stops just past the limit.
        assert_eq!(xml_depth("<a>".repeat(1000).as_bytes(), 10), 11);
    }

    /// 5,000 nested elements (80 KB) overflowed urdf-rs's stack, which aborts the process.
    #[test]
    fn deeply_nested_urdf_is_an_error_not_a_stack_overflow() {
        let text = format!(
            "<robot name=\"r\">{}{}</robot>",
            "<link name=\"a\">".repeat(5000),
            "</link>".repeat(5000)
        );
        let e = KinematicTree::from_urdf_str(&text, None)
            .err()
            .map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.contains("nested more than 64")));
        // A namespace RustyXML's printer cannot bind panicked inside urdf-rs.
        let crash = include_str!("../../../fuzz/regressions/urdf/namespace_prefix_panic");
        let e = KinematicTree::from_urdf_str(crash, None)
            .err()
            .map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.contains("panicked")));
        // A real hand still parses.
        let hand = include_str!("../assets/allegro/allegro_hand_right.urdf");
        assert!(KinematicTree::from_urdf_str(hand, None).is_ok());
    }
}
