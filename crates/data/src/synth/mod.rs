//! The procedural HOI synthesiser: plausible grasp-and-manipulate sequences in the same
//! dataset format as preprocessed GRAB, for tests, benchmarks, the demo model and pipeline
//! checks. Seeded and deterministic: every sequence draws from its own generator seeded by
//! `(seed, index)`, so the output does not depend on the number of threads.
//!
//! - **Objects** ([`ObjectKind`]): mug (a body and a handle, two closed shells), bottle,
//!   box, bowl (a lathed closed wall), cylinder and sphere, at sizes drawn per instance. Each
//!   stands on its base; its frame has `z` up with the origin at the bottom centre.
//! - **Scenes**: a table (its height varies), optionally a shelf behind it and clutter away
//!   from the workspace, as surface point clouds written as 3DGS-style PLY.
//! - **Grasps**: per object and hand, side grasps from the person's side and from the hand's
//!   outer side, found by the alignment optimiser ([`crate::align`]) from a closed-hand
//!   initialisation, so fingers really touch and do not penetrate (the contact hypotheses are
//!   checked and reported).
//! - **Motion** at 20 Hz, `N = 200`, `N_g = 50`: the hand (or both hands for large boxes and
//!   bowls) approaches from rest to a pre-grasp 8 cm back and closes in by frame 49; then one of
//!   the [`ACTIONS`] moves the object, the grasping hand rigidly attached; `place` and `pass`
//!   release (the hand opens and withdraws). The free hand rests with a slight sway.
//! - **Output**: 117-D windows (joint distances computed against the posed object,
//!   canonicalised at the transition), BPS, meshes, scenes, splits, statistics, with varied
//!   instructions ([`instruction`]).

use std::path::Path;
use std::sync::OnceLock;

use flowhoi_hoi_repr::canonical::canonicalize;
use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::progress::{NoProgress, Progress, Ticker};
use flowhoi_hoi_repr::rotation::rot6d_from_rotmat;
use flowhoi_hoi_repr::sdf::{SignMode, joint_distances_into};
use flowhoi_hoi_repr::{FrameLayout, Hand, HoiSequence};
use flowhoi_mano::{HandModel, HandModels, HandParams, HandPose};
use flowhoi_scene_tokens::ply::{GaussianSplats, SH_C0};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

mod objects;

pub use objects::{ObjectKind, SynthObject, make_object};

use crate::align::{AlignConfig, PenetrationSet, align_grasp};
use crate::dataset::{DatasetWriter, Manifest, SequenceMeta, SplitRule, StdMode};
use crate::error::{Error, Result};

/// Frames the action timelines take after the transition (the last keyframe is at
/// `N_g − 1 + 130`; a release withdraws over 25 more).
pub const MANIPULATION_FRAMES: usize = 150;

/// The manipulation vocabulary.
pub const ACTIONS: [&str; 8] = [
    "lift", "place", "pour", "drink", "tilt", "shake", "rotate", "pass",
];

/// Synthesiser settings.
///
/// # Example
/// ```
/// let c = flowhoi_data::synth::SynthConfig::default();
/// assert_eq!((c.sequences, c.frames, c.grasp_frames), (2000, 200, 50));
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    /// Sequences to write.
    pub sequences: usize,
    /// Object instances per kind.
    pub objects_per_kind: usize,
    /// Scenes.
    pub scenes: usize,
    /// Points per scene.
    pub scene_points: usize,
    /// Seed.
    pub seed: u32,
    /// Frames per sequence.
    pub frames: usize,
    /// Grasp frames.
    pub grasp_frames: usize,
    /// Probability of a two-handed grasp for large boxes and bowls.
    pub bimanual: f64,
    /// Sequences per shard.
    pub shard_size: usize,
    /// Test percentage of the `random` split.
    pub test_percent: u32,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            sequences: 2000,
            objects_per_kind: 6,
            scenes: 8,
            scene_points: 4096,
            seed: 2026,
            frames: 200,
            grasp_frames: 50,
            bimanual: 0.5,
            shard_size: 256,
            test_percent: 10,
        }
    }
}

/// An instruction for `action` on `object`, one of several phrasings chosen by `k`.
///
/// # Example
/// ```
/// use flowhoi_data::synth::instruction;
/// assert_eq!(instruction("pour", "bottle", 0), "pour from the bottle");
/// assert_ne!(instruction("lift", "mug", 0), instruction("lift", "mug", 1));
/// ```
pub fn instruction(action: &str, object: &str, k: usize) -> String {
    let forms: &[&str] = match action {
        "lift" => &[
            "lift the {}",
            "pick up the {}",
            "raise the {} off the table",
            "hold the {} up",
        ],
        "place" => &[
            "move the {} to another spot",
            "put the {} down somewhere else",
            "place the {} to the side",
        ],
        "pour" => &["pour from the {}", "pour out the {}", "tip the {} to pour"],
        "drink" => &[
            "drink from the {}",
            "take a sip from the {}",
            "bring the {} to the mouth",
        ],
        "tilt" => &["tilt the {}", "lean the {} sideways", "tip the {} a little"],
        "shake" => &[
            "shake the {}",
            "shake the {} up and down",
            "give the {} a shake",
        ],
        "rotate" => &[
            "rotate the {}",
            "turn the {} around",
            "spin the {} in the air",
        ],
        "pass" => &[
            "pass the {} to the other hand",
            "hand the {} over to the other hand",
            "switch the {} to the other hand",
        ],
        _ => &["use the {}"],
    };
    forms[k % forms.len()].replace("{}", object)
}

/// A grasp searched once per object and hand, shared by every sequence that uses it (its
/// error too).
type GraspSlot = OnceLock<std::result::Result<Grasp, std::sync::Arc<Error>>>;

/// A grasp in the object frame.
#[derive(Debug, Clone)]
struct Grasp {
    pca: Vec<f32>,
    orient: Matrix3<f32>,
    wrist: Vector3<f32>,
    ok: bool,
}

/// Hand-frame directions read off a model.
struct HandAxes {
    finger: Vector3<f32>,
    palm: Vector3<f32>,
    thumb: Vector3<f32>,
    palm_centre: Vector3<f32>,
    wrist: Vector3<f32>,
}

fn closure_pca(model: &HandModel, alpha: f32) -> Vec<f32> {
    let c = model.hands_components();
    let mean = model.hands_mean();
    (0..24)
        .map(|k| (0..45).map(|i| c[k * 45 + i] * mean[i] * alpha).sum())
        .collect()
}

fn axes(model: &HandModel) -> Result<HandAxes> {
    let pose = |p: Vec<f32>| {
        model
            .forward(&HandParams::new(HandPose::Pca(p)).flat_hand_mean(true))
            .map_err(|e| crate::error::failed("synthesiser", "hand axes", e))
    };
    let open = pose(vec![0.0; 24])?;
    let closed = pose(closure_pca(model, 1.0))?;
    let w = open.joints21[0].coords;
    let mcp = open.joints21[9].coords; // middle MCP
    let finger = (mcp - w).normalize();
    let curl = closed.joints21[12].coords - open.joints21[12].coords;
    let palm = (curl - finger * curl.dot(&finger)).normalize();
    let t = open.joints21[4].coords - w;
    let thumb = (t - finger * t.dot(&finger) - palm * t.dot(&palm)).normalize();
    Ok(HandAxes {
        finger,
        palm,
        thumb,
        palm_centre: w + (mcp - w) * 0.55 + palm * 0.012,
        wrist: w,
    })
}

/// The rotation taking the hand's (finger, palm) axes to world (f, a).
fn frame_rotation(ax: &HandAxes, f: &Vector3<f32>, a: &Vector3<f32>) -> Matrix3<f32> {
    let l = Matrix3::from_columns(&[ax.finger, ax.palm, ax.finger.cross(&ax.palm)]);
    let w = Matrix3::from_columns(&[*f, *a, f.cross(a)]);
    w * l.transpose()
}

/// Finds a side grasp of `obj` by `model`, approaching along `a` (object frame, horizontal).
fn find_grasp(
    model: &HandModel,
    ax: &HandAxes,
    obj: &SynthObject,
    a: Vector3<f32>,
) -> Result<Grasp> {
    let up = Vector3::z();
    let (r, h) = obj.size;
    let zg = match obj.kind {
        ObjectKind::Sphere => h * 0.5,
        ObjectKind::Bowl => h * 0.7,
        ObjectKind::Bottle => h * 0.4,
        _ => h * 0.5,
    };
    // Fingers horizontal around the object, thumb up.
    let mut f = up.cross(&a).normalize();
    if (frame_rotation(ax, &f, &a) * ax.thumb).dot(&up) < 0.0 {
        f = -f;
    }
    let orient = frame_rotation(ax, &f, &a);
    // The object's extent toward the hand at grasp height.
    let reach = obj
        .mesh
        .vertices()
        .iter()
        .filter(|v| (v.z - zg).abs() < 0.25 * h.max(0.04))
        .map(|v| -a.dot(&v.coords))
        .fold(r * 0.5, f32::max);
    let target = Vector3::new(0.0, 0.0, zg) - a * (reach + 0.012);
    let cfg = AlignConfig {
        pose_steps: 60,
        penetration: PenetrationSet::Hand { stride: 2 },
        ..AlignConfig::default()
    };
    let mut best: Option<(Grasp, f32)> = None;
    for alpha in [0.9f32, 1.4, 0.5] {
        let pca = closure_pca(model, alpha);
        // Place the palm centre at the target: wrist = J0 + transl.
        let transl = target - orient * (ax.palm_centre - ax.wrist) - ax.wrist;
        let params = HandParams::new(HandPose::Pca(pca.clone()))
            .flat_hand_mean(true)
            .global_orient(Rotation3::from_matrix_unchecked(orient).scaled_axis())
            .transl(transl);
        let al = align_grasp(model, &params, &obj.mesh, &ObjectPose::identity(), &cfg)
            .map_err(|e| crate::error::failed(obj.name.clone(), "grasp", e))?;
        let mut pca = pca;
        for (p, d) in pca.iter_mut().zip(&al.pca_delta) {
            *p += d;
        }
        // Moving the object by Δp is moving the hand by −Δp.
        let g = Grasp {
            pca,
            orient,
            wrist: ax.wrist + transl - al.offset,
            ok: al.after.ok,
        };
        let score = al.loss + if al.after.ok { 0.0 } else { 1.0 };
        if best.as_ref().is_none_or(|b| score < b.1) {
            best = Some((g, score));
        }
        if al.after.ok {
            break;
        }
    }
    best.map(|b| b.0).ok_or_else(|| Error::Process {
        path: obj.name.clone().into(),
        stage: "grasp",
        reason: "no grasp candidate".into(),
    })
}

/// Min-jerk blend `10s³ − 15s⁴ + 6s⁵`.
fn mj(s: f32) -> f32 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

/// A keyframed rigid trajectory.
#[derive(Clone)]
struct Key {
    frame: usize,
    pos: Vector3<f32>,
    rot: UnitQuaternion<f32>,
}

fn sample(keys: &[Key], t: usize) -> (Vector3<f32>, UnitQuaternion<f32>) {
    if t <= keys[0].frame {
        return (keys[0].pos, keys[0].rot);
    }
    for w in keys.windows(2) {
        if t <= w[1].frame {
            let s = mj((t - w[0].frame) as f32 / (w[1].frame - w[0].frame).max(1) as f32);
            let pos = w[0].pos * (1.0 - s) + w[1].pos * s;
            let rot = w[0].rot.try_slerp(&w[1].rot, s, 1e-6).unwrap_or(w[1].rot);
            return (pos, rot);
        }
    }
    let last = &keys[keys.len() - 1];
    (last.pos, last.rot)
}

struct Rng(LegacyRandomState);

impl Rng {
    fn u(&mut self, lo: f32, hi: f32) -> f32 {
        self.0.uniform(f64::from(lo), f64::from(hi)) as f32
    }
    fn pick(&mut self, n: usize) -> usize {
        ((self.0.next_double() * n as f64) as usize).min(n.saturating_sub(1))
    }
    fn chance(&mut self, p: f64) -> bool {
        self.0.next_double() < p
    }
}

fn seed_for(seed: u32, index: u64) -> u32 {
    let mut h: u64 = 0xcbf29ce484222325;
    for b in seed.to_le_bytes().into_iter().chain(index.to_le_bytes()) {
        h = (h ^ u64::from(b)).wrapping_mul(0x100000001b3);
    }
    (h ^ (h >> 32)) as u32
}

/// One hand's state per frame.
#[derive(Clone)]
struct HandTrack {
    wrist: Vec<Vector3<f32>>,
    rot: Vec<UnitQuaternion<f32>>,
    pca: Vec<Vec<f32>>,
}

struct Scene {
    name: String,
    table_z: f32,
}

struct Ctx<'a> {
    cfg: &'a SynthConfig,
    left: &'a HandModel,
    right: &'a HandModel,
    objects: &'a [SynthObject],
    /// The left and right hands' axes.
    axes: [&'a HandAxes; 2],
    /// Per object: [left from the person, left from the outside, right …, right …], each
    /// searched the first time a sequence needs it (a few sequences need a few grasps).
    grasps: &'a [[GraspSlot; 4]],
    scenes: &'a [Scene],
}

impl Ctx<'_> {
    /// Grasp `k` of object `o` (searched now if no sequence needed it before).
    fn grasp(&self, o: usize, k: usize) -> Result<&Grasp> {
        let cell = &self.grasps[o][k];
        let found = cell.get_or_init(|| {
            let (model, ax, sgn) = if k < 2 {
                (self.left, self.axes[0], -1.0f32)
            } else {
                (self.right, self.axes[1], 1.0)
            };
            // Person side: approach +y. Outer side: the hand comes from its own side
            // (right: +x).
            let a = if k.is_multiple_of(2) {
                Vector3::y()
            } else {
                Vector3::new(-sgn, 0.0, 0.0)
            };
            find_grasp(model, ax, &self.objects[o], a).map_err(std::sync::Arc::new)
        });
        // The search runs once per object and hand; every sequence that needs the grasp
        // gets its error, shared.
        found.as_ref().map_err(|e| {
            crate::error::failed(
                self.objects[o].name.clone(),
                "grasp",
                std::sync::Arc::clone(e),
            )
        })
    }

    /// (grasps meeting the contact hypotheses, grasps searched).
    fn grasps_ok(&self) -> (usize, usize) {
        let searched: Vec<&Grasp> = self
            .grasps
            .iter()
            .flatten()
            .filter_map(|c| c.get().and_then(|g| g.as_ref().ok()))
            .collect();
        (searched.iter().filter(|g| g.ok).count(), searched.len())
    }
}

/// One generated sequence.
struct Generated {
    meta: SequenceMeta,
    sequence: HoiSequence,
}

fn quat(m: &Matrix3<f32>) -> UnitQuaternion<f32> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*m))
}

fn generate(cx: &Ctx<'_>, index: usize) -> Result<Generated> {
    let cfg = cx.cfg;
    let mut rng = Rng(LegacyRandomState::new(seed_for(cfg.seed, index as u64)));
    let oi = rng.pick(cx.objects.len());
    let obj = &cx.objects[oi];
    let si = rng.pick(cx.scenes.len());
    let scene = &cx.scenes[si];
    let acts = obj.kind.actions();
    let action = acts[rng.pick(acts.len())];
    let large = matches!(obj.kind, ObjectKind::Box | ObjectKind::Bowl) && obj.size.0 > 0.06;
    let bimanual = action != "pass" && large && rng.chance(cfg.bimanual);
    let main = if bimanual || action == "pass" || rng.chance(0.7) {
        Hand::Right
    } else {
        Hand::Left
    };
    let other = match main {
        Hand::Left => Hand::Right,
        Hand::Right => Hand::Left,
    };
    let n = cfg.frames;
    let tg = cfg.grasp_frames - 1;
    // The object on the table, its grasp side facing the person (−y).
    let yaw = if bimanual || action == "pass" {
        rng.u(-0.1, 0.1)
    } else {
        rng.u(-0.5, 0.5)
    };
    let base_rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
    let p0 = Vector3::new(rng.u(-0.12, 0.12), rng.u(0.0, 0.12), scene.table_z);
    let side = |h: Hand| if h == Hand::Right { 1.0f32 } else { -1.0 };
    let grasp_of = |h: Hand, outside: bool| {
        let k = usize::from(h == Hand::Right) * 2 + usize::from(outside);
        cx.grasp(oi, k)
    };
    // Object keyframes (frames ≥ tg).
    let up = Vector3::z();
    let k = |frame: usize, d: Vector3<f32>, r: UnitQuaternion<f32>| Key {
        frame,
        pos: p0 + d,
        rot: r * base_rot,
    };
    let id = UnitQuaternion::identity();
    let lift = rng.u(0.12, 0.25);
    let horiz = |deg: f32, axis: Vector3<f32>| {
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians())
    };
    let sgn = side(main);
    let mut release: Option<(Hand, usize)> = None;
    let mut receive: Option<(Hand, usize)> = None;
    let mut keys = vec![k(tg, Vector3::zeros(), id), k(tg + 1, Vector3::zeros(), id)];
    match action {
        "lift" => {
            keys.push(k(tg + 40, up * lift, id));
            keys.push(k(
                n - 1,
                up * lift + Vector3::new(rng.u(-0.03, 0.03), rng.u(-0.03, 0.03), 0.0),
                id,
            ));
        }
        "place" => {
            let d = Vector3::new(sgn * rng.u(0.15, 0.3), rng.u(-0.05, 0.1), 0.0);
            keys.push(k(tg + 30, up * 0.1, id));
            keys.push(k(tg + 80, up * 0.1 + d, id));
            keys.push(k(tg + 110, d, id));
            release = Some((main, tg + 115));
        }
        "pour" => {
            let tilt = horiz(-sgn * rng.u(90.0, 120.0), Vector3::y());
            let at = up * lift + Vector3::new(-sgn * 0.1, 0.05, 0.0);
            keys.push(k(tg + 30, at, id));
            keys.push(k(tg + 70, at, tilt));
            keys.push(k(tg + 100, at, tilt));
            keys.push(k(tg + 130, up * lift * 0.5, id));
        }
        "drink" => {
            let mouth = Vector3::new(-p0.x * 0.8, -0.25 - p0.y, 0.35);
            let tilt = horiz(rng.u(55.0, 80.0), Vector3::x());
            keys.push(k(tg + 40, mouth, id));
            keys.push(k(tg + 70, mouth, tilt));
            keys.push(k(tg + 100, mouth, tilt));
            keys.push(k(tg + 125, mouth, id));
            keys.push(k(n - 1, up * 0.05, id));
        }
        "tilt" => {
            let a = rng.u(0.0, std::f32::consts::TAU);
            let tilt = horiz(rng.u(30.0, 55.0), Vector3::new(a.cos(), a.sin(), 0.0));
            keys.push(k(tg + 25, up * 0.06, id));
            keys.push(k(tg + 60, up * 0.06, tilt));
            keys.push(k(tg + 95, up * 0.06, id));
            keys.push(k(tg + 120, Vector3::zeros(), id));
        }
        "shake" => {
            let at = up * lift;
            keys.push(k(tg + 25, at, id));
            let amp = rng.u(0.03, 0.05);
            // Three shakes a second (20 Hz: a period of ~7 frames), for 4 s.
            for j in 0..24 {
                let z = if j % 2 == 0 { amp } else { -amp };
                keys.push(k(tg + 28 + j * 4, at + up * z, id));
            }
            keys.push(k(tg + 130, at, id));
        }
        "rotate" => {
            let dir = if rng.chance(0.5) { 1.0 } else { -1.0 };
            keys.push(k(tg + 25, up * 0.1, id));
            keys.push(k(tg + 60, up * 0.1, horiz(dir * 90.0, up)));
            keys.push(k(tg + 95, up * 0.1, horiz(dir * 180.0, up)));
            keys.push(k(tg + 125, Vector3::zeros(), horiz(dir * 180.0, up)));
        }
        _ => {
            // pass: the main hand carries it toward the middle, the other takes it.
            let mid = up * lift + Vector3::new(-sgn * 0.12, -0.05, 0.0);
            keys.push(k(tg + 40, mid, id));
            keys.push(k(tg + 95, mid, id));
            keys.push(k(n - 1, mid + Vector3::new(-sgn * 0.12, 0.0, 0.05), id));
            receive = Some((other, tg + 80));
            release = Some((main, tg + 92));
        }
    }
    let obj_at: Vec<(Vector3<f32>, UnitQuaternion<f32>)> =
        (0..n).map(|t| sample(&keys, t)).collect();

    // Hand tracks.
    let rest_rot = |h: Hand, model: &HandModel| -> Result<UnitQuaternion<f32>> {
        let ax = axes(model)?;
        let f = Vector3::new(-side(h) * 0.3, 1.0, 0.0).normalize();
        Ok(quat(&frame_rotation(&ax, &f, &(-up))))
    };
    let rest_pos = |h: Hand| Vector3::new(p0.x + side(h) * 0.28, -0.32, scene.table_z + 0.06);
    let model_of = |h: Hand| if h == Hand::Left { cx.left } else { cx.right };
    let open_pca = |model: &HandModel| closure_pca(model, 0.25);
    let attached = |g: &Grasp, t: usize| {
        let (p, r) = obj_at[t];
        (p + r * g.wrist, r * quat(&g.orient))
    };
    let mut tracks = Vec::new();
    for h in Hand::BOTH {
        let model = model_of(h);
        let rest_r = rest_rot(h, model)?;
        let sway = rng.u(0.0, 6.0);
        let rest = |t: usize| {
            let s = (t as f32 * 0.07 + sway).sin() * 0.01;
            rest_pos(h) + Vector3::new(0.0, s, 0.5 * s)
        };
        let mut tr = HandTrack {
            wrist: vec![Vector3::zeros(); n],
            rot: vec![rest_r; n],
            pca: vec![open_pca(model); n],
        };
        // Which grasp, from which frame (the approach ends there), until which frame.
        let plan: Option<(&Grasp, usize, usize, usize)> = if h == main || bimanual {
            let g = grasp_of(h, bimanual)?;
            let end = release.filter(|r| r.0 == h).map_or(n, |r| r.1);
            Some((g, 0, tg, end))
        } else if let Some((rh, at)) = receive.filter(|r| r.0 == h) {
            Some((grasp_of(rh, true)?, at - 35, at, n))
        } else {
            None
        };
        for t in 0..n {
            tr.wrist[t] = rest(t);
        }
        if let Some((g, from, at, end)) = plan {
            let (gw, gr) = attached(g, at);
            let back = gr * (axes(model)?.palm) * -0.08;
            let pre = gw + back;
            let (w0, r0) = (rest(from), rest_r);
            for t in from..=at.min(n - 1) {
                let s = (t - from) as f32 / (at - from).max(1) as f32;
                let (w, r) = if s < 0.7 {
                    let u = mj(s / 0.7);
                    (
                        w0 * (1.0 - u) + pre * u,
                        r0.try_slerp(&gr, u, 1e-6).unwrap_or(gr),
                    )
                } else {
                    let u = mj((s - 0.7) / 0.3);
                    (pre * (1.0 - u) + gw * u, gr)
                };
                tr.wrist[t] = w;
                tr.rot[t] = r;
                let c = mj((s - 0.45) / 0.55);
                tr.pca[t] = open_pca(model)
                    .iter()
                    .zip(&g.pca)
                    .map(|(o, gp)| o * (1.0 - c) + gp * c)
                    .collect();
            }
            for t in at..end.min(n) {
                let (w, r) = attached(g, t);
                tr.wrist[t] = w;
                tr.rot[t] = r;
                tr.pca[t] = g.pca.clone();
            }
            // Release: open and withdraw 10 cm along the palm normal and up.
            if end < n {
                let (w1, r1) = attached(g, end - 1);
                let away = w1 - r1 * axes(model)?.palm * 0.1 + up * 0.05;
                for t in end..n {
                    let u = mj((t - end) as f32 / 25.0);
                    tr.wrist[t] = w1 * (1.0 - u) + away * u;
                    tr.rot[t] = r1;
                    tr.pca[t] = g
                        .pca
                        .iter()
                        .zip(open_pca(model))
                        .map(|(gp, o)| gp * (1.0 - u) + o * u)
                        .collect();
                }
            }
        }
        tracks.push(tr);
    }

    // 117-D frames.
    let mut seq = HoiSequence::zeros(&FrameLayout::GRAB_117, n).map_err(|e| proc_err(index, e))?;
    let mode = if obj.mesh.is_watertight() {
        SignMode::Signed
    } else {
        SignMode::Unsigned
    };
    for (h, tr) in Hand::BOTH.into_iter().zip(&tracks) {
        let model = model_of(h);
        let j0 = model.rest_wrist();
        let params: Vec<HandParams> = (0..n)
            .map(|t| {
                HandParams::new(HandPose::Pca(tr.pca[t].clone()))
                    .flat_hand_mean(true)
                    .global_orient(tr.rot[t].scaled_axis())
                    .transl(tr.wrist[t] - j0)
            })
            .collect();
        let outs = model
            .forward_batch(&params)
            .map_err(|(_, e)| proc_err(index, e))?;
        for t in 0..n {
            let (p, r) = obj_at[t];
            let pose = ObjectPose::from_column_rotation(r.to_rotation_matrix().matrix(), p);
            let mut d = [0.0f32; 21];
            joint_distances_into(&obj.mesh, &pose, &outs[t].joints21, mode, &mut d)
                .map_err(|e| proc_err(index, e))?;
            let mut f = seq.frame_mut(t).map_err(|e| proc_err(index, e))?;
            f.set_wrist_position(h, outs[t].joints21[0].coords);
            f.set_orientation_6d(
                h,
                &rot6d_from_rotmat(tr.rot[t].to_rotation_matrix().matrix()),
            );
            f.set_pose_pca(h, &tr.pca[t])
                .map_err(|e| proc_err(index, e))?;
            f.set_joint_distances(h, &d)
                .map_err(|e| proc_err(index, e))?;
            f.set_object_pose(&pose).map_err(|e| proc_err(index, e))?;
        }
    }
    let c = canonicalize(&seq, tg).map_err(|e| proc_err(index, e))?;
    let mut meta = SequenceMeta::new(&format!("synth/{index:05}"), &obj.name, action, "synthetic");
    meta.text = instruction(action, obj.kind.name(), rng.pick(4));
    meta.source = "synthetic".into();
    meta.length = n;
    meta.transition = tg;
    meta.anchor = c.anchor.into();
    meta.signed = mode == SignMode::Signed;
    meta.scene = Some(scene.name.clone());
    Ok(Generated {
        meta,
        sequence: c.sequence,
    })
}

fn proc_err(index: usize, e: impl std::error::Error + Send + Sync + 'static) -> Error {
    crate::error::failed(format!("synth/{index:05}"), "synthesis", e)
}

/// A table (and maybe a shelf and clutter) as a 3DGS-style splat cloud.
fn make_scene(rng: &mut Rng, points: usize, table_z: f32) -> GaussianSplats {
    let mut boxes: Vec<(Vector3<f32>, Vector3<f32>, [f32; 3])> = vec![(
        Vector3::new(0.0, 0.15, table_z - 0.03),
        Vector3::new(rng.u(1.0, 1.6), rng.u(0.7, 1.0), 0.03),
        [0.55, 0.4, 0.25],
    )];
    if rng.chance(0.5) {
        boxes.push((
            Vector3::new(0.0, 0.75, table_z + 0.25),
            Vector3::new(1.2, 0.3, 0.02),
            [0.8, 0.8, 0.78],
        ));
    }
    for _ in 0..rng.pick(5) {
        boxes.push((
            Vector3::new(rng.u(-0.6, 0.6), rng.u(0.35, 0.55), table_z),
            Vector3::new(rng.u(0.04, 0.12), rng.u(0.04, 0.12), rng.u(0.05, 0.2)),
            [rng.u(0.1, 0.9), rng.u(0.1, 0.9), rng.u(0.1, 0.9)],
        ));
    }
    // Surface samples, area-weighted over the boxes' faces.
    let area = |e: &Vector3<f32>| 2.0 * (e.x * e.y + e.y * e.z + e.x * e.z);
    let total: f32 = boxes.iter().map(|b| area(&b.1)).sum();
    let mut s = GaussianSplats {
        positions: Vec::with_capacity(points),
        opacity_logits: Vec::with_capacity(points),
        log_scales: Vec::with_capacity(points),
        rotations: Vec::with_capacity(points),
        sh_dc: Vec::with_capacity(points),
        sh_rest: Vec::new(),
        sh_rest_per_splat: 0,
    };
    for (c, e, col) in &boxes {
        let k = ((area(e) / total) * points as f32).round() as usize;
        for _ in 0..k {
            let face = rng.pick(6);
            let (ax, sg) = (face / 2, if face.is_multiple_of(2) { -0.5 } else { 0.5 });
            let mut p = Vector3::new(rng.u(-0.5, 0.5), rng.u(-0.5, 0.5), rng.u(-0.5, 0.5));
            p[ax] = sg;
            let q = c + p.component_mul(e) + Vector3::new(0.0, 0.0, e.z * 0.5);
            s.positions.push([q.x, q.y, q.z]);
            s.opacity_logits.push(3.0);
            s.log_scales.push([-5.3; 3]);
            s.rotations.push([1.0, 0.0, 0.0, 0.0]);
            s.sh_dc.push([
                (col[0] - 0.5) / SH_C0,
                (col[1] - 0.5) / SH_C0,
                (col[2] - 0.5) / SH_C0,
            ]);
        }
    }
    s
}

/// What [`synthesize`] wrote.
#[derive(Debug, Clone)]
pub struct SynthReport {
    /// The manifest.
    pub manifest: Manifest,
    /// Grasps that met the contact hypotheses, of the grasps searched (only those some
    /// sequence needed: at most 4 per object).
    pub grasps_ok: (usize, usize),
}

/// Writes a synthetic dataset to `dir` with the given hand models (e.g.
/// [`HandModels::embedded`]), which the manifest records.
///
/// # Errors
/// [`Error::Process`] for settings with no grasp frames or fewer than
/// `grasp_frames + MANIPULATION_FRAMES` frames, or if generation fails; [`Error::Io`] /
/// [`Error::Dataset`] on write.
pub fn synthesize(dir: &Path, hands: &HandModels, cfg: &SynthConfig) -> Result<SynthReport> {
    synthesize_with_progress(dir, hands, cfg, &NoProgress)
}

/// [`synthesize`], reporting each sequence done to `progress` (stage `"sequences"`).
///
/// # Errors
/// As [`synthesize`].
pub fn synthesize_with_progress(
    dir: &Path,
    hands: &HandModels,
    cfg: &SynthConfig,
    progress: &dyn Progress,
) -> Result<SynthReport> {
    let (left, right) = (hands.left(), hands.right());
    if cfg.grasp_frames == 0 || cfg.frames < cfg.grasp_frames + MANIPULATION_FRAMES {
        return Err(Error::Process {
            path: dir.to_path_buf(),
            stage: "synthesiser settings",
            reason: format!(
                "{} frames with {} grasp frames: the action timelines need at least \
                 {MANIPULATION_FRAMES} frames after the grasp",
                cfg.frames, cfg.grasp_frames
            ),
        });
    }
    if cfg.sequences == 0 {
        return Err(Error::Process {
            path: dir.to_path_buf(),
            stage: "synthesiser settings",
            reason: "0 sequences: ask for at least 1".into(),
        });
    }
    // The output first: a bad directory fails now, not after minutes of grasp search (and an
    // error later removes what the writer made).
    let mut w = DatasetWriter::create(
        dir,
        "synth",
        cfg.shard_size,
        cfg.frames,
        cfg.grasp_frames,
        20.0,
        hands.record(),
    )?;
    let mut rng = Rng(LegacyRandomState::new(cfg.seed));
    let mut objects = Vec::new();
    for kind in ObjectKind::ALL {
        for i in 0..cfg.objects_per_kind.max(1) {
            let (r, h) = match kind {
                ObjectKind::Mug => (rng.u(0.035, 0.045), rng.u(0.08, 0.11)),
                ObjectKind::Bottle => (rng.u(0.03, 0.04), rng.u(0.16, 0.24)),
                ObjectKind::Box => (rng.u(0.04, 0.09), rng.u(0.06, 0.14)),
                ObjectKind::Bowl => (rng.u(0.05, 0.09), rng.u(0.05, 0.08)),
                ObjectKind::Cylinder => (rng.u(0.025, 0.045), rng.u(0.08, 0.2)),
                ObjectKind::Sphere => {
                    let d = rng.u(0.05, 0.09);
                    (d / 2.0, d)
                }
            };
            objects.push(make_object(kind, r, h, &format!("{}_{i:02}", kind.name()))?);
        }
    }
    let scenes: Vec<(Scene, GaussianSplats)> = (0..cfg.scenes.max(1))
        .map(|i| {
            let table_z = rng.u(0.7, 0.85);
            let splats = make_scene(&mut rng, cfg.scene_points, table_z);
            (
                Scene {
                    name: format!("scene_{i:02}"),
                    table_z,
                },
                splats,
            )
        })
        .collect();
    let (ax_l, ax_r) = (axes(left)?, axes(right)?);
    let grasps: Vec<[GraspSlot; 4]> = objects
        .iter()
        .map(|_| std::array::from_fn(|_| OnceLock::new()))
        .collect();
    let scene_list: Vec<Scene> = scenes
        .iter()
        .map(|(s, _)| Scene {
            name: s.name.clone(),
            table_z: s.table_z,
        })
        .collect();
    let cx = Ctx {
        cfg,
        left,
        right,
        objects: &objects,
        axes: [&ax_l, &ax_r],
        grasps: &grasps,
        scenes: &scene_list,
    };
    for o in &objects {
        w.add_object(&o.name, &o.mesh)?;
    }
    for (s, splats) in &scenes {
        w.add_scene(&s.name, splats)?;
    }
    let ids: Vec<usize> = (0..cfg.sequences).collect();
    let ticker = Ticker::new(progress, "sequences", ids.len());
    for chunk in ids.chunks(256) {
        let made = parallel_map(chunk, |&i| {
            let g = generate(&cx, i);
            ticker.tick();
            g
        })?;
        for g in made {
            w.push(g.meta, g.sequence)?;
        }
    }
    let unseen: Vec<String> = objects
        .iter()
        .enumerate()
        .filter(|(i, _)| i % cfg.objects_per_kind.max(1) == cfg.objects_per_kind.max(1) - 1)
        .map(|(_, o)| o.name.clone())
        .collect();
    let manifest = w.finish(
        &[
            (
                "random",
                SplitRule::Hashed {
                    percent: cfg.test_percent,
                },
            ),
            ("objects_unseen", SplitRule::Objects(unseen)),
        ],
        Some("random"),
        StdMode::Grouped,
    )?;
    Ok(SynthReport {
        manifest,
        grasps_ok: cx.grasps_ok(),
    })
}

/// `f` over `items` on all cores, results in order; the first error wins.
fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    f: impl Fn(&T) -> Result<R> + Sync,
) -> Result<Vec<R>> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .max(1);
    let chunk = items.len().div_ceil(threads).max(1);
    let f = &f;
    let parts: Vec<Result<Vec<R>>> = std::thread::scope(|s| {
        let hs: Vec<_> = items
            .chunks(chunk)
            .map(|c| s.spawn(move || c.iter().map(f).collect::<Result<Vec<R>>>()))
            .collect();
        hs.into_iter()
            .map(|h| {
                // A worker that panicked re-raises its panic here, with its own message.
                h.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            })
            .collect()
    });
    let mut out = Vec::with_capacity(items.len());
    for p in parts {
        out.extend(p?);
    }
    Ok(out)
}
