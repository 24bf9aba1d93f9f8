//! The embedded default hand: **not MANO; MANO-compatible format.**
//!
//! MANO may not be redistributed, so flowhoi ships a hand generated here, deterministically,
//! from anatomical facts, in exactly MANO's format (778 vertices, 16 joints, the MANO kinematic
//! tree, fingertips at MANO's tip vertices, MANO's wrist ring, 10 shape directions, pose blend
//! shapes, a 45 × 45 pose PCA). Everything that takes a MANO model takes it.
//!
//! How it is built (right hand; the left is its mirror image across `z = 0`):
//! - **Frame.** Wrist joint at the origin, fingers along `+x`, palm facing `−y`, thumb toward
//!   `−z`; metres.
//! - **Skeleton.** Adult bone lengths (metacarpal plus phalanges, in the range reported for adult
//!   hands): index 85 + 40/23/18 mm, middle 88 + 45/27/19 mm, ring 82 + 42/26/19 mm,
//!   pinky 74 + 33/18/17 mm; the thumb's CMC, MCP and IP joints 32, 37 and 35 mm apart with a
//!   24 mm distal segment, angled 35° off the fingers toward `−z`.
//! - **Surface.** A palm tube of 8 rings × 16 vertices, open at the wrist (its first ring is
//!   MANO's wrist ring) and closed at the knuckles, and one closed tube per finger of 16 rings ×
//!   8 vertices with a base cap and a tip vertex: 778 vertices, each part a closed, outward
//!   surface once the wrist is capped. Vertices are then renumbered so that the fingertips are
//!   MANO's tip vertices and the wrist ring is MANO's 16-vertex ring.
//! - **Skinning.** Each finger vertex follows the bone it lies on, blended linearly over 6 mm
//!   across each joint; the palm follows the wrist, blending into the knuckles over its last
//!   two rings. The joint regressor averages the ring that sits at each joint.
//! - **Blend shapes.** Ten shape directions (overall size, finger length, palm width,
//!   thickness, thumb length, finger girth, palm length, finger spread, knuckle height, wrist
//!   width), each a few millimetres per unit. Pose blend shapes are zero.
//! - **Pose PCA.** Fitted to 4000 samples of a synthetic grasp-pose distribution: a grasp
//!   closure `c ~ U(0, 1)`, per finger `c_f = clip(c + N(0, 0.15²), 0, 1)`, flexion
//!   `(1.2, 1.5, 1.0)·c_f` rad at (MCP, PIP, DIP) plus `N(0, 0.05²)` each, MCP spread
//!   `N(0, 0.08²)` about the palm normal, and a thumb with opposition `0.8c + N(0, 0.1²)`, MCP
//!   flexion `0.6c` and IP flexion `0.8c` (plus the same noise), all drawn from numpy's legacy
//!   generator seeded with 2026. `hands_mean` is the sample mean and `hands_components` the
//!   unit eigenvectors of the sample covariance, largest variance first.

use std::sync::OnceLock;

use flowhoi_hoi_repr::Hand;
use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;
use nalgebra::{DMatrix, SymmetricEigen, Vector3};

use crate::joints::{SKELETON_JOINTS, WRIST_RING, tip_vertices};
use crate::model::{HandModel, HandModelParts, MANO_VERTICES, NUM_BETAS, POSE_DIM, POSE_FEATURES};

const PALM_RINGS: usize = 8;
const PALM_RING_SIZE: usize = 16;
const FINGER_RINGS: usize = 16;
const FINGER_RING_SIZE: usize = 8;
/// Half-width of the linear skinning blend across a joint, metres.
const BLEND: f64 = 0.006;
const PCA_SAMPLES: usize = 4000;
const PCA_SEED: u32 = 2026;

/// A finger: its MANO joint ids (proximal to distal), joint positions, tip, base, and radii.
struct Finger {
    joints: [usize; 3],
    points: [Vector3<f64>; 3],
    tip: Vector3<f64>,
    base: Vector3<f64>,
    radius: (f64, f64),
}

fn fingers() -> [Finger; 5] {
    let straight = |x: f64, z: f64, lens: [f64; 3], ids: [usize; 3], r: (f64, f64)| {
        let p0 = Vector3::new(x, 0.0, z);
        let p1 = p0 + Vector3::x() * lens[0];
        let p2 = p1 + Vector3::x() * lens[1];
        Finger {
            joints: ids,
            points: [p0, p1, p2],
            tip: p2 + Vector3::x() * lens[2],
            base: p0 - Vector3::x() * 0.02,
            radius: r,
        }
    };
    let thumb_dir =
        Vector3::new(35f64.to_radians().cos(), -0.08, -35f64.to_radians().sin()).normalize();
    let cmc = Vector3::new(0.022, -0.006, -0.018);
    let thumb = Finger {
        joints: [13, 14, 15],
        points: [cmc, cmc + thumb_dir * 0.032, cmc + thumb_dir * 0.069],
        tip: cmc + thumb_dir * 0.104,
        base: cmc - thumb_dir * 0.015,
        radius: (0.0115, 0.0085),
    };
    // Order: thumb, index, middle, ring, pinky (the order of the tip-vertex table).
    [
        thumb,
        straight(
            0.085,
            -0.024,
            [0.040, 0.023, 0.018],
            [1, 2, 3],
            (0.0095, 0.0075),
        ),
        straight(
            0.088,
            -0.004,
            [0.045, 0.027, 0.019],
            [4, 5, 6],
            (0.0098, 0.0078),
        ),
        straight(
            0.082,
            0.014,
            [0.042, 0.026, 0.019],
            [10, 11, 12],
            (0.0092, 0.0072),
        ),
        straight(
            0.074,
            0.030,
            [0.033, 0.018, 0.017],
            [7, 8, 9],
            (0.0082, 0.0064),
        ),
    ]
}

/// The procedural mesh before renumbering.
struct Raw {
    verts: Vec<Vector3<f64>>,
    faces: Vec<[u32; 3]>,
    /// Per vertex: `(joint, weight)`.
    skin: Vec<Vec<(usize, f64)>>,
    /// Per joint: the raw vertex ids it regresses from (equal weights).
    regress: Vec<Vec<usize>>,
    /// Per vertex: the finger it belongs to (`None` for the palm) and its arc position.
    part: Vec<Option<(usize, f64)>>,
    tips: [usize; 5],
    wrist_ring: Vec<usize>,
}

fn tube_faces(first: usize, rings: usize, n: usize, faces: &mut Vec<[u32; 3]>) {
    for r in 0..rings - 1 {
        for k in 0..n {
            let a = (first + r * n + k) as u32;
            let b = (first + r * n + (k + 1) % n) as u32;
            let c = (first + (r + 1) * n + (k + 1) % n) as u32;
            let d = (first + (r + 1) * n + k) as u32;
            faces.push([a, b, c]);
            faces.push([a, c, d]);
        }
    }
}

/// Flips `faces[range]` if the closed surface they form (with `extra` faces that close it)
/// encloses a negative volume.
fn orient_outward(
    verts: &[Vector3<f64>],
    faces: &mut [[u32; 3]],
    extra: &[[u32; 3]],
    extra_verts: &[Vector3<f64>],
) {
    let at = |i: u32| -> Vector3<f64> {
        let i = i as usize;
        if i < verts.len() {
            verts[i]
        } else {
            extra_verts[i - verts.len()]
        }
    };
    let vol: f64 = faces
        .iter()
        .chain(extra)
        .map(|f| at(f[0]).dot(&at(f[1]).cross(&at(f[2]))))
        .sum();
    if vol < 0.0 {
        for f in faces.iter_mut() {
            f.swap(1, 2);
        }
    }
}

fn build_raw() -> Raw {
    let mut verts = Vec::with_capacity(MANO_VERTICES);
    let mut faces = Vec::new();
    let mut skin: Vec<Vec<(usize, f64)>> = Vec::new();
    let mut part = Vec::new();
    let mut regress = vec![Vec::new(); SKELETON_JOINTS];
    let fs = fingers();

    // Palm: rings from the wrist (x = 0) to the knuckles.
    for r in 0..PALM_RINGS {
        let s = r as f64 / (PALM_RINGS - 1) as f64;
        let x = 0.078 * s;
        let (a, b) = (0.028 + 0.017 * s, 0.018 - 0.005 * s);
        let zc = 0.003 * s;
        for k in 0..PALM_RING_SIZE {
            let phi = std::f64::consts::TAU * k as f64 / PALM_RING_SIZE as f64;
            let v = Vector3::new(x, b * phi.sin(), zc + a * phi.cos());
            // Wrist, blending into the nearest knuckle over the last two rings.
            let mut w = vec![(0usize, 1.0)];
            if r >= PALM_RINGS - 2 {
                let nearest = fs[1..]
                    .iter()
                    .min_by(|p, q| {
                        (p.points[0].z - v.z)
                            .abs()
                            .total_cmp(&(q.points[0].z - v.z).abs())
                    })
                    .map_or(4, |f| f.joints[0]);
                let t = if r == PALM_RINGS - 1 { 0.5 } else { 0.25 };
                w = vec![(0, 1.0 - t), (nearest, t)];
            }
            skin.push(w);
            part.push(None);
            verts.push(v);
        }
    }
    let wrist_ring: Vec<usize> = (0..PALM_RING_SIZE).collect();
    regress[0] = wrist_ring.clone();
    tube_faces(0, PALM_RINGS, PALM_RING_SIZE, &mut faces);
    let last = (PALM_RINGS - 1) * PALM_RING_SIZE;
    for k in 1..PALM_RING_SIZE - 1 {
        faces.push([last as u32, (last + k) as u32, (last + k + 1) as u32]);
    }
    // Orient the palm with a temporary wrist cap at the ring centre (the origin).
    let cap: Vec<[u32; 3]> = (0..PALM_RING_SIZE)
        .map(|k| {
            [
                k as u32,
                ((k + 1) % PALM_RING_SIZE) as u32,
                verts.len() as u32,
            ]
        })
        .collect();
    let palm_faces = faces.len();
    orient_outward(&verts, &mut faces[..palm_faces], &cap, &[Vector3::zeros()]);
    // The cap's own orientation is not used; check it agrees with the palm after orienting.

    let mut tips = [0usize; 5];
    for (fi, f) in fs.iter().enumerate() {
        // Ring stations along base → j0 → j1 → j2 → tip, with rings exactly at the joints.
        let nodes = [f.base, f.points[0], f.points[1], f.points[2], f.tip];
        let seg_len: Vec<f64> = nodes.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
        let arc_at: Vec<f64> = std::iter::once(0.0)
            .chain(seg_len.iter().scan(0.0, |acc, l| {
                *acc += l;
                Some(*acc)
            }))
            .collect();
        // Rings per segment: 3 + 5 + 4 + 4 = 16 (the last segment stops 40% short of the tip).
        let per_seg = [3usize, 5, 4, 4];
        let mut stations: Vec<(f64, Option<usize>)> = Vec::new();
        for (s, &n) in per_seg.iter().enumerate() {
            let end = if s == 3 { 0.6 } else { 1.0 };
            for i in 0..n {
                let t = i as f64 / n as f64
                    * if s == 3 {
                        end * n as f64 / (n as f64 - 1.0)
                    } else {
                        1.0
                    };
                let t = t.min(end);
                let joint = if i == 0 && s > 0 { Some(s - 1) } else { None };
                stations.push((arc_at[s] + t * seg_len[s], joint));
            }
        }
        debug_assert_eq!(stations.len(), FINGER_RINGS);
        let point_at = |arc: f64| -> (Vector3<f64>, Vector3<f64>) {
            let s = (0..4).find(|&s| arc <= arc_at[s + 1] + 1e-12).unwrap_or(3);
            let d = (nodes[s + 1] - nodes[s]).normalize();
            (nodes[s] + d * (arc - arc_at[s]), d)
        };
        let total = arc_at[4];
        let first = verts.len();
        let chain = [0usize, f.joints[0], f.joints[1], f.joints[2]];
        let joint_arc = [arc_at[1], arc_at[2], arc_at[3]];
        let weight_at = |arc: f64| -> Vec<(usize, f64)> {
            // Owner: the last joint at or before arc (the wrist before the first joint).
            let mut w = vec![(chain[0], 1.0)];
            for (k, &ja) in joint_arc.iter().enumerate() {
                if arc >= ja + BLEND {
                    w = vec![(chain[k + 1], 1.0)];
                } else if arc > ja - BLEND {
                    let t = 0.5 + (arc - ja) / (2.0 * BLEND);
                    w = vec![(chain[k], 1.0 - t), (chain[k + 1], t)];
                    break;
                } else {
                    break;
                }
            }
            w
        };
        for &(arc, joint) in &stations {
            let (c, d) = point_at(arc);
            let up = (Vector3::y() - d * d.y).normalize();
            let side = d.cross(&up);
            let taper = arc / total;
            let r = f.radius.0 + (f.radius.1 - f.radius.0) * taper;
            let ring_start = verts.len();
            for k in 0..FINGER_RING_SIZE {
                let phi = std::f64::consts::TAU * k as f64 / FINGER_RING_SIZE as f64;
                verts.push(c + (up * phi.sin() + side * phi.cos()) * r);
                skin.push(weight_at(arc));
                part.push(Some((fi, arc)));
            }
            if let Some(j) = joint {
                regress[f.joints[j]] = (ring_start..ring_start + FINGER_RING_SIZE).collect();
            }
        }
        let base_v = verts.len();
        verts.push(f.base);
        skin.push(vec![(0, 1.0)]);
        part.push(Some((fi, 0.0)));
        let tip_v = verts.len();
        verts.push(f.tip);
        skin.push(vec![(f.joints[2], 1.0)]);
        part.push(Some((fi, total)));
        tips[fi] = tip_v;
        let start_faces = faces.len();
        tube_faces(first, FINGER_RINGS, FINGER_RING_SIZE, &mut faces);
        let last_ring = first + (FINGER_RINGS - 1) * FINGER_RING_SIZE;
        for k in 0..FINGER_RING_SIZE {
            let k1 = (k + 1) % FINGER_RING_SIZE;
            faces.push([base_v as u32, (first + k1) as u32, (first + k) as u32]);
            faces.push([
                tip_v as u32,
                (last_ring + k) as u32,
                (last_ring + k1) as u32,
            ]);
        }
        orient_outward(&verts, &mut faces[start_faces..], &[], &[]);
    }
    debug_assert_eq!(verts.len(), MANO_VERTICES);
    Raw {
        verts,
        faces,
        skin,
        regress,
        part,
        tips,
        wrist_ring,
    }
}

/// Ten shape directions: per vertex, the displacement of each beta (metres per unit).
fn shape_dirs(raw: &Raw) -> Vec<[Vector3<f64>; NUM_BETAS]> {
    let fs = fingers();
    raw.verts
        .iter()
        .zip(&raw.part)
        .map(|(v, part)| {
            let mut d = [Vector3::zeros(); NUM_BETAS];
            d[0] = v * 0.06; // overall size, 6% per unit
            d[2] = Vector3::new(0.0, 0.0, v.z * 0.08); // palm width
            d[3] = Vector3::new(0.0, v.y * 0.10, 0.0); // thickness
            d[9] = Vector3::new(0.0, 0.0, v.z * 0.05 * (1.0 - (v.x / 0.08).clamp(0.0, 1.0))); // wrist width
            match part {
                Some((fi, arc)) => {
                    let f = &fs[*fi];
                    let dir = (f.tip - f.base).normalize();
                    d[1] = dir * (arc * 0.05); // finger length
                    if *fi == 0 {
                        d[4] = dir * (arc * 0.06); // thumb length
                    }
                    // Girth: radial offset from the finger axis.
                    let axis_p = f.base + dir * (v - f.base).dot(&dir);
                    d[5] = (v - axis_p) * 0.08;
                    d[6] = Vector3::x() * 0.004 * f64::from(u8::from(*fi != 0)); // palm length moves fingers
                    d[7] = Vector3::z() * (f.points[0].z * 0.08); // finger spread
                    d[8] = Vector3::y() * (0.002 * (-(arc - 0.02).powi(2) / 2e-4).exp()); // knuckle height
                }
                None => {
                    d[6] = Vector3::x() * (v.x * 0.05); // palm length
                }
            }
            d
        })
        .collect()
}

/// 45-D hand poses drawn from the documented synthetic grasp distribution (right hand).
fn grasp_pose_samples() -> Vec<[f64; POSE_DIM]> {
    let fs = fingers();
    let palm = -Vector3::y();
    let mut rng = LegacyRandomState::new(PCA_SEED);
    (0..PCA_SAMPLES)
        .map(|_| {
            let c = rng.uniform(0.0, 1.0);
            let mut pose = [0.0; POSE_DIM];
            let mut set = |joint: usize, w: Vector3<f64>| {
                let o = 3 * (joint - 1);
                pose[o..o + 3].copy_from_slice(w.as_slice());
            };
            for (fi, f) in fs.iter().enumerate() {
                let dir = (f.points[1] - f.points[0]).normalize();
                let flex_axis = dir.cross(&palm).normalize();
                let cf = (c + 0.15 * rng.standard_normal()).clamp(0.0, 1.0);
                let flex = if fi == 0 {
                    [0.0, 0.6 * c, 0.8 * c]
                } else {
                    [1.2 * cf, 1.5 * cf, 1.0 * cf]
                };
                for (k, &joint) in f.joints.iter().enumerate() {
                    let mut w = flex_axis * (flex[k] + 0.05 * rng.standard_normal());
                    if k == 0 {
                        if fi == 0 {
                            // Thumb opposition: about the fingers' direction.
                            w += Vector3::x() * (0.8 * c + 0.1 * rng.standard_normal());
                        } else {
                            w += palm * (0.08 * rng.standard_normal());
                        }
                    }
                    set(joint, w);
                }
            }
            pose
        })
        .collect()
}

fn pose_pca() -> (Vec<f64>, Vec<f64>) {
    let samples = grasp_pose_samples();
    let n = samples.len() as f64;
    let mut mean = [0.0; POSE_DIM];
    for s in &samples {
        for (m, v) in mean.iter_mut().zip(s) {
            *m += v / n;
        }
    }
    let mut cov = DMatrix::<f64>::zeros(POSE_DIM, POSE_DIM);
    for s in &samples {
        let d: Vec<f64> = s.iter().zip(&mean).map(|(v, m)| v - m).collect();
        for i in 0..POSE_DIM {
            for j in 0..POSE_DIM {
                cov[(i, j)] += d[i] * d[j] / (n - 1.0);
            }
        }
    }
    let eig = SymmetricEigen::new(cov);
    let mut order: Vec<usize> = (0..POSE_DIM).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let mut components = Vec::with_capacity(POSE_DIM * POSE_DIM);
    for &k in &order {
        let col = eig.eigenvectors.column(k);
        // Sign convention: the largest-magnitude entry is positive.
        let big = col
            .iter()
            .copied()
            .max_by(|a, b| a.abs().total_cmp(&b.abs()))
            .unwrap_or(1.0);
        let sign = if big < 0.0 { -1.0 } else { 1.0 };
        components.extend(col.iter().map(|v| v * sign));
    }
    (mean.to_vec(), components)
}

fn generate(side: Hand) -> HandModel {
    let raw = build_raw();
    let dirs = shape_dirs(&raw);
    let (mean, components) = pose_pca();
    let mirror = side == Hand::Left;
    let m = |v: Vector3<f64>| {
        if mirror {
            Vector3::new(v.x, v.y, -v.z)
        } else {
            v
        }
    };
    // Axis-angle vectors are pseudo-vectors: a mirror across z = 0 maps w to (−wx, −wy, wz).
    let mirror_pose = |p: &[f64]| -> Vec<f64> {
        p.chunks_exact(3)
            .flat_map(|w| {
                if mirror {
                    [-w[0], -w[1], w[2]]
                } else {
                    [w[0], w[1], w[2]]
                }
            })
            .collect()
    };

    // Renumber: tips and the wrist ring go to MANO's ids, everything else fills the rest in order.
    let mut new_of_old = vec![usize::MAX; MANO_VERTICES];
    let tip_ids = tip_vertices(side);
    for (f, &old) in raw.tips.iter().enumerate() {
        new_of_old[old] = tip_ids[f];
    }
    for (k, &old) in raw.wrist_ring.iter().enumerate() {
        new_of_old[old] = WRIST_RING[k];
    }
    let mut taken = vec![false; MANO_VERTICES];
    for &n in new_of_old.iter().filter(|&&n| n != usize::MAX) {
        taken[n] = true;
    }
    let mut free = (0..MANO_VERTICES).filter(|&n| !taken[n]);
    for slot in new_of_old.iter_mut().filter(|s| **s == usize::MAX) {
        *slot = free.next().unwrap_or(0);
    }

    let mut v_template = vec![0.0f32; MANO_VERTICES * 3];
    let mut shapedirs = vec![0.0f32; MANO_VERTICES * 3 * NUM_BETAS];
    let mut weights = vec![0.0f32; MANO_VERTICES * SKELETON_JOINTS];
    for old in 0..MANO_VERTICES {
        let new = new_of_old[old];
        let p = m(raw.verts[old]);
        for c in 0..3 {
            v_template[new * 3 + c] = p[c] as f32;
            for b in 0..NUM_BETAS {
                shapedirs[(new * 3 + c) * NUM_BETAS + b] = m(dirs[old][b])[c] as f32;
            }
        }
        for &(j, w) in &raw.skin[old] {
            weights[new * SKELETON_JOINTS + j] += w as f32;
        }
    }
    let mut j_regressor = vec![0.0f32; SKELETON_JOINTS * MANO_VERTICES];
    for (j, olds) in raw.regress.iter().enumerate() {
        for &old in olds {
            j_regressor[j * MANO_VERTICES + new_of_old[old]] = 1.0 / olds.len() as f32;
        }
    }
    let faces = raw
        .faces
        .iter()
        .map(|f| {
            let g = f.map(|i| new_of_old[i as usize] as u32);
            if mirror { [g[0], g[2], g[1]] } else { g }
        })
        .collect();
    let hands_mean = mirror_pose(&mean).into_iter().map(|v| v as f32).collect();
    let hands_components = components
        .chunks_exact(POSE_DIM)
        .flat_map(mirror_pose)
        .map(|v| v as f32)
        .collect();
    let parts = HandModelParts {
        side,
        v_template,
        shapedirs,
        posedirs: vec![0.0; MANO_VERTICES * 3 * POSE_FEATURES],
        j_regressor,
        weights,
        parents: vec![-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14],
        faces,
        hands_components,
        hands_mean,
    };
    match HandModel::new(parts) {
        Ok(model) => model,
        // The generator's output is fixed; the tests check it validates.
        Err(e) => unreachable!("embedded hand failed validation: {e}"),
    }
}

/// The embedded hand for `side` (**not MANO; MANO-compatible format**), generated on first use
/// and cached.
///
/// # Example
/// ```
/// use flowhoi_mano::{embedded::embedded_hand, lbs::{HandParams, HandPose}};
/// use flowhoi_hoi_repr::Hand;
/// let right = embedded_hand(Hand::Right);
/// // Zero PCA coefficients without flat_hand_mean: the mean grasp of the fitted distribution,
/// // which curls the index tip toward the palm (−y).
/// let out = right.forward(&HandParams::new(HandPose::Pca(vec![0.0; 24])))?;
/// assert!(out.joints21[8].y < -0.01);
/// # Ok::<(), flowhoi_mano::Error>(())
/// ```
pub fn embedded_hand(side: Hand) -> &'static HandModel {
    static RIGHT: OnceLock<HandModel> = OnceLock::new();
    static LEFT: OnceLock<HandModel> = OnceLock::new();
    match side {
        Hand::Right => RIGHT.get_or_init(|| generate(Hand::Right)),
        Hand::Left => LEFT.get_or_init(|| generate(Hand::Left)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lbs::{HandParams, HandPose};
    use flowhoi_hoi_repr::mesh::{ObjectMesh, edge_defects};
    use nalgebra::Point3;

    #[test]
    fn topology_matches_mano_conventions() {
        for side in Hand::BOTH {
            let hand = embedded_hand(side);
            let v = hand.v_template();
            // Tips are the farthest points of their fingers from the wrist.
            let tips = tip_vertices(side);
            let tip_x: Vec<f32> = tips.iter().map(|&t| v[t * 3]).collect();
            assert!(tip_x.iter().all(|&x| x > 0.09), "{tip_x:?}");
            // The wrist ring is at x = 0.
            for &i in &WRIST_RING {
                assert!(v[i * 3].abs() < 1e-7);
            }
            let rows: Vec<f32> = hand
                .weights()
                .chunks_exact(16)
                .map(|r| r.iter().sum())
                .collect();
            assert!(rows.iter().all(|s| (s - 1.0).abs() < 1e-6));
        }
    }

    #[test]
    fn capped_surface_is_closed_and_outward() {
        for side in Hand::BOTH {
            let hand = embedded_hand(side);
            let out = hand
                .forward(&HandParams::new(HandPose::AxisAngle([0.0; 45])).flat_hand_mean(true))
                .unwrap();
            let (v, f) = out.closed_mesh(hand);
            assert!(edge_defects(&f).is_empty(), "{side:?}");
            assert!(
                !edge_defects(hand.faces()).is_empty(),
                "open at the wrist before capping"
            );
            // Positive volume: consistently outward.
            let vol: f32 = f
                .iter()
                .map(|t| {
                    v[t[0] as usize]
                        .coords
                        .dot(&v[t[1] as usize].coords.cross(&v[t[2] as usize].coords))
                })
                .sum::<f32>()
                / 6.0;
            assert!(vol > 1e-4, "{side:?}: volume {vol}");
            // The palm centre is inside, a point 5 cm above the back of the hand is not.
            let mesh = ObjectMesh::new(v, f).unwrap();
            assert!(mesh.closest_point(&Point3::new(0.04, 0.0, 0.0)).inside);
            assert!(!mesh.closest_point(&Point3::new(0.04, 0.05, 0.0)).inside);
        }
    }

    #[test]
    fn left_is_the_mirror_of_right() {
        let (r, l) = (embedded_hand(Hand::Right), embedded_hand(Hand::Left));
        let p = HandParams::new(HandPose::Pca(vec![0.7, -0.3, 0.2, 0.1]));
        let (or, ol) = (r.forward(&p).unwrap(), l.forward(&p).unwrap());
        for (a, b) in or.joints21.iter().zip(&ol.joints21) {
            assert!(
                (a.x - b.x).abs() < 1e-6 && (a.y - b.y).abs() < 1e-6 && (a.z + b.z).abs() < 1e-6
            );
        }
    }

    #[test]
    fn pca_is_orthonormal_and_sorted() {
        let hand = embedded_hand(Hand::Right);
        let c = hand.hands_components();
        for i in 0..POSE_DIM {
            for j in 0..POSE_DIM {
                let d: f32 = (0..POSE_DIM).map(|k| c[i * 45 + k] * c[j * 45 + k]).sum();
                assert!((d - if i == j { 1.0 } else { 0.0 }).abs() < 1e-5);
            }
        }
        // The first component is the grasp closure: mostly finger flexion, which is about z for
        // the four fingers (every third entry of joints 1..12).
        let flex: f32 = (0..12).map(|j| c[3 * j + 2].powi(2)).sum();
        assert!(flex > 0.6, "flexion share of the first component: {flex}");
    }

    #[test]
    fn generation_is_deterministic() {
        assert_eq!(generate(Hand::Right), generate(Hand::Right));
    }
}
