//! The synthesiser's objects: mugs, bottles, boxes, bowls, cylinders and spheres as closed
//! triangle meshes (lathed profiles, cuboids and a torus handle), at sizes drawn per instance.

use flowhoi_hoi_repr::mesh::ObjectMesh;
use nalgebra::{Point3, Vector3};

use super::ACTIONS;
use crate::error::Result;

/// Object families.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectKind {
    /// A cylinder body with a torus-like handle.
    Mug,
    /// A body, shoulder and neck.
    Bottle,
    /// A rectangular box.
    Box,
    /// An open bowl with a wall of finite thickness.
    Bowl,
    /// A plain cylinder.
    Cylinder,
    /// A sphere.
    Sphere,
}

impl ObjectKind {
    /// All kinds.
    pub const ALL: [ObjectKind; 6] = [
        ObjectKind::Mug,
        ObjectKind::Bottle,
        ObjectKind::Box,
        ObjectKind::Bowl,
        ObjectKind::Cylinder,
        ObjectKind::Sphere,
    ];

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            ObjectKind::Mug => "mug",
            ObjectKind::Bottle => "bottle",
            ObjectKind::Box => "box",
            ObjectKind::Bowl => "bowl",
            ObjectKind::Cylinder => "cylinder",
            ObjectKind::Sphere => "sphere",
        }
    }

    pub(super) fn actions(self) -> &'static [&'static str] {
        match self {
            ObjectKind::Mug | ObjectKind::Bottle => &ACTIONS,
            ObjectKind::Bowl => &["lift", "place", "pour", "tilt", "rotate", "pass"],
            ObjectKind::Box | ObjectKind::Cylinder => {
                &["lift", "place", "tilt", "shake", "rotate", "pass"]
            }
            ObjectKind::Sphere => &["lift", "place", "shake", "rotate", "pass"],
        }
    }
}

/// Vertices and triangles.
type RawMesh = (Vec<Point3<f32>>, Vec<[u32; 3]>);

/// A surface of revolution about `z` through the profile `(r, z)`, which starts and ends on
/// the axis (`r = 0`), so the result is closed.
fn lathe(profile: &[(f32, f32)], segments: usize) -> RawMesh {
    let n = profile.len();
    let mut v = vec![Point3::new(0.0, 0.0, profile[0].1)];
    for &(r, z) in &profile[1..n - 1] {
        for j in 0..segments {
            let a = std::f32::consts::TAU * j as f32 / segments as f32;
            v.push(Point3::new(r * a.cos(), r * a.sin(), z));
        }
    }
    v.push(Point3::new(0.0, 0.0, profile[n - 1].1));
    let s = segments as u32;
    let ring = |i: u32, j: u32| 1 + i * s + (j % s);
    let rings = (n - 2) as u32;
    let top = v.len() as u32 - 1;
    let mut f = Vec::new();
    for j in 0..s {
        f.push([0, ring(0, j + 1), ring(0, j)]);
        f.push([top, ring(rings - 1, j), ring(rings - 1, j + 1)]);
    }
    for i in 0..rings - 1 {
        for j in 0..s {
            f.push([ring(i, j), ring(i, j + 1), ring(i + 1, j + 1)]);
            f.push([ring(i, j), ring(i + 1, j + 1), ring(i + 1, j)]);
        }
    }
    (v, f)
}

/// A closed box with its base at `z = 0`.
fn cuboid(ex: f32, ey: f32, ez: f32, at: Vector3<f32>) -> RawMesh {
    let v: Vec<Point3<f32>> = (0..8)
        .map(|i| {
            Point3::new(
                if i & 1 == 0 { -ex / 2.0 } else { ex / 2.0 },
                if i & 2 == 0 { -ey / 2.0 } else { ey / 2.0 },
                if i & 4 == 0 { 0.0 } else { ez },
            ) + at
        })
        .collect();
    let f = vec![
        [0, 2, 3],
        [0, 3, 1],
        [4, 5, 7],
        [4, 7, 6],
        [0, 1, 5],
        [0, 5, 4],
        [2, 6, 7],
        [2, 7, 3],
        [0, 4, 6],
        [0, 6, 2],
        [1, 3, 7],
        [1, 7, 5],
    ];
    (v, f)
}

/// A closed ring (torus) in the `xz` plane centred at `c`.
fn torus(big: f32, small: f32, c: Vector3<f32>, nu: usize, nv: usize) -> RawMesh {
    let mut v = Vec::new();
    for i in 0..nu {
        let u = std::f32::consts::TAU * i as f32 / nu as f32;
        for j in 0..nv {
            let w = std::f32::consts::TAU * j as f32 / nv as f32;
            let r = big + small * w.cos();
            v.push(Point3::new(r * u.cos(), small * w.sin(), r * u.sin()) + c);
        }
    }
    let id = |i: usize, j: usize| ((i % nu) * nv + (j % nv)) as u32;
    let mut f = Vec::new();
    for i in 0..nu {
        for j in 0..nv {
            f.push([id(i, j), id(i, j + 1), id(i + 1, j + 1)]);
            f.push([id(i, j), id(i + 1, j + 1), id(i + 1, j)]);
        }
    }
    (v, f)
}

fn merge(parts: Vec<RawMesh>) -> RawMesh {
    let mut v = Vec::new();
    let mut f = Vec::new();
    for (pv, pf) in parts {
        let o = v.len() as u32;
        v.extend(pv);
        f.extend(pf.into_iter().map(|t| [t[0] + o, t[1] + o, t[2] + o]));
    }
    (v, f)
}

/// One synthetic object instance.
#[derive(Debug, Clone)]
pub struct SynthObject {
    /// Unique name, e.g. `mug_03`.
    pub name: String,
    /// Family.
    pub kind: ObjectKind,
    /// Radius (half-width) and height, metres.
    pub size: (f32, f32),
    /// The mesh (object frame: `z` up, base at `z = 0`).
    pub mesh: ObjectMesh,
}

/// An object of `kind` with half-width `r` and height `h`.
///
/// # Errors
/// [`Error::Failed`](crate::Error::Failed), holding the mesh error, if the mesh cannot be built
/// (sizes that are not positive).
///
/// # Example
/// ```
/// use flowhoi_data::synth::{ObjectKind, make_object};
/// for kind in ObjectKind::ALL {
///     let o = make_object(kind, 0.04, 0.1, "x")?;
///     assert!(o.mesh.is_watertight(), "{kind:?}");
/// }
/// # Ok::<(), flowhoi_data::Error>(())
/// ```
pub fn make_object(kind: ObjectKind, r: f32, h: f32, name: &str) -> Result<SynthObject> {
    let seg = 24;
    let (v, f) = match kind {
        ObjectKind::Cylinder => lathe(&[(0.0, 0.0), (r, 0.0), (r, h), (0.0, h)], seg),
        ObjectKind::Bottle => lathe(
            &[
                (0.0, 0.0),
                (r, 0.0),
                (r, 0.62 * h),
                (0.7 * r, 0.76 * h),
                (0.38 * r, 0.86 * h),
                (0.38 * r, h),
                (0.0, h),
            ],
            seg,
        ),
        ObjectKind::Mug => {
            let body = lathe(&[(0.0, 0.0), (r, 0.0), (r, h), (0.0, h)], seg);
            let handle = torus(
                0.3 * h,
                0.09 * h,
                Vector3::new(r + 0.18 * h, 0.0, 0.5 * h),
                20,
                8,
            );
            merge(vec![body, handle])
        }
        ObjectKind::Bowl => {
            let t = 0.006f32.min(0.2 * r);
            lathe(
                &[
                    (0.0, 0.0),
                    (0.55 * r, 0.0),
                    (0.85 * r, 0.35 * h),
                    (r, h),
                    (r - t, h),
                    (0.85 * r - t, 0.35 * h + t * 0.5),
                    (0.55 * r - t, t),
                    (0.0, t),
                ],
                seg,
            )
        }
        ObjectKind::Sphere => {
            let rr = h / 2.0;
            let n = 12;
            let profile: Vec<(f32, f32)> = (0..=n)
                .map(|i| {
                    let a = std::f32::consts::PI * i as f32 / n as f32;
                    (rr * a.sin(), rr - rr * a.cos())
                })
                .collect();
            lathe(&profile, seg)
        }
        ObjectKind::Box => cuboid(2.0 * r, 1.4 * r, h, Vector3::zeros()),
    };
    let mesh =
        ObjectMesh::new(v, f).map_err(|e| crate::error::failed(name, "synthetic object", e))?;
    Ok(SynthObject {
        name: name.into(),
        kind,
        size: (r, h),
        mesh,
    })
}
