//! Hand–object alignment at the transition frame (FlowHOI supplementary Sec. C, step 3).
//!
//! Two hypotheses hold at grasp completion: (i) the fingerpads of at least three fingers,
//! the thumb among them, touch the object; (ii) nothing penetrates deeply. The alignment
//! 1. fits an object translation offset `Δpᵒ` minimising the weighted fingerpad-to-surface
//!    distances `L_dist` (with the penetration term) by gradient descent (Adam, analytic
//!    gradients), then
//! 2. if the hypotheses fail, jointly refines `Δpᵒ` and a 24-D PCA correction `Δθ` on
//!    `L_dist + λ_pen L_pen + λ_reg L_reg` (`L_reg = ‖Δθ‖²`, deviation from the fitted pose;
//!    pose gradients by central differences through the MANO forward pass), and
//! 3. [`propagate`] applies `Δpᵒ` and `Δθ` to every frame up to the transition, with the
//!    joint distances recomputed.
//!
//! Definitions (the paper names the terms, not their exact form):
//! - a finger's **fingerpad vertices** are the template vertices whose largest skinning weight
//!   is on that finger's distal joint (MANO joints 15, 3, 6, 12, 9 for thumb, index, middle,
//!   ring, pinky) — model-independent, so official MANO and the embedded hand both work;
//! - `L_dist = Σ_f w_f d_f²` with `d_f` the smallest unsigned distance of finger `f`'s pad
//!   vertices to the surface;
//! - `L_pen = Σ_v max(0, −sd(v))²` over all pad vertices (`sd` negative inside), and
//!   optionally over the rest of the hand ([`PenetrationSet`]);
//! - a finger is **in contact** when `d_f ≤ contact_tol` (5 mm); penetration is **deep** when
//!   a pad vertex lies more than `max_penetration` (5 mm) inside.

use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::object_pose::ObjectPose;
use flowhoi_hoi_repr::sdf::{SignMode, joint_distances_into};
use flowhoi_hoi_repr::{Hand, HoiSequence};
use flowhoi_mano::{HandModel, HandParams, HandPose};
use nalgebra::{Point3, Vector3};

/// Why an alignment could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AlignError {
    /// Inputs the alignment does not take (an axis-angle pose, a sequence too short).
    #[error("hand-object alignment: {0}")]
    Invalid(String),
    /// The sequence refused a value (its cause is the source).
    #[error("hand-object alignment: {0}")]
    Sequence(#[from] flowhoi_hoi_repr::Error),
    /// The hand model's forward pass failed (its cause is the source).
    #[error("hand-object alignment: {0}")]
    Hand(#[from] flowhoi_mano::Error),
}

type AResult<T> = Result<T, AlignError>;

/// Fingers, in the order of every per-finger array here.
pub const FINGERS: [&str; 5] = ["thumb", "index", "middle", "ring", "pinky"];

/// Alignment settings.
///
/// # Example
/// ```
/// let c = flowhoi_data::align::AlignConfig::default();
/// assert_eq!((c.contact_tol, c.max_penetration), (0.005, 0.005));
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct AlignConfig {
    /// Per-finger weights `w_f` of `L_dist` (thumb first).
    pub finger_weights: [f32; 5],
    /// `λ_pen`.
    pub lambda_pen: f32,
    /// `λ_reg`.
    pub lambda_reg: f32,
    /// Contact threshold, metres.
    pub contact_tol: f32,
    /// Deepest allowed penetration, metres.
    pub max_penetration: f32,
    /// Fingers (thumb included) that must touch.
    pub min_fingers: usize,
    /// Adam steps of the offset-only stage.
    pub offset_steps: usize,
    /// Adam steps of the joint stage.
    pub pose_steps: usize,
    /// Adam learning rate for the offset, metres.
    pub lr_offset: f32,
    /// Adam learning rate for the PCA correction.
    pub lr_pose: f32,
    /// Which vertices the penetration term and check cover.
    pub penetration: PenetrationSet,
    /// Whether the offset is optimised (false: only the pose is refined, e.g. when the
    /// object must stay where it is).
    pub optimise_offset: bool,
}

impl Default for AlignConfig {
    fn default() -> Self {
        AlignConfig {
            finger_weights: [2.0, 1.0, 1.0, 0.5, 0.5],
            lambda_pen: 10.0,
            lambda_reg: 1e-4,
            contact_tol: 0.005,
            max_penetration: 0.005,
            min_fingers: 3,
            offset_steps: 150,
            pose_steps: 80,
            lr_offset: 0.002,
            lr_pose: 0.05,
            penetration: PenetrationSet::Fingerpads,
            optimise_offset: true,
        }
    }
}

/// The vertices whose penetration counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PenetrationSet {
    /// The fingerpad vertices only (the paper's `L_pen`).
    Fingerpads,
    /// Also every `stride`-th other hand vertex (palm and finger backs; the synthesiser uses
    /// this so that palms do not sink into large objects).
    Hand {
        /// Take every `stride`-th vertex (1 = all).
        stride: usize,
    },
}

/// How well a grasp meets the hypotheses.
#[derive(Debug, Clone, PartialEq)]
pub struct ContactReport {
    /// Smallest pad-vertex distance to the surface per finger (thumb first), metres.
    pub finger_distance: [f32; 5],
    /// Deepest pad-vertex penetration, metres (0 if none).
    pub max_penetration: f32,
    /// Fingers within the contact threshold.
    pub fingers_in_contact: usize,
    /// Whether the thumb is one of them.
    pub thumb_in_contact: bool,
    /// Both hypotheses hold.
    pub ok: bool,
}

/// The result of [`align_grasp`].
#[derive(Debug, Clone, PartialEq)]
pub struct Alignment {
    /// `Δpᵒ`, added to the object translation.
    pub offset: Vector3<f32>,
    /// `Δθ`, added to the PCA coefficients (empty if the pose was not refined).
    pub pca_delta: Vec<f32>,
    /// Before alignment.
    pub before: ContactReport,
    /// After.
    pub after: ContactReport,
    /// The final loss.
    pub loss: f32,
}

/// The fingerpad vertices of each finger (thumb first): vertices whose largest skinning weight
/// is on the finger's distal joint.
///
/// # Example
/// ```
/// use flowhoi_mano::{embedded::embedded_hand, joints::tip_vertices};
/// use flowhoi_hoi_repr::Hand;
/// let pads = flowhoi_data::align::fingerpad_vertices(embedded_hand(Hand::Right));
/// // Each fingertip vertex is a pad vertex of its own finger (thumb, index, middle, ring, pinky).
/// let tips = tip_vertices(Hand::Right);
/// for (f, tip) in [(0, tips[0]), (1, tips[1]), (2, tips[2]), (3, tips[3]), (4, tips[4])] {
///     assert!(pads[f].contains(&tip));
/// }
/// ```
pub fn fingerpad_vertices(model: &HandModel) -> [Vec<usize>; 5] {
    model.fingerpad_vertices()
}

struct Problem<'a> {
    model: &'a HandModel,
    base: HandParams,
    base_pca: Vec<f32>,
    pads: [Vec<usize>; 5],
    extra: Vec<usize>,
    mesh: &'a ObjectMesh,
    pose: &'a ObjectPose,
    cfg: &'a AlignConfig,
}

/// Signed distance and its gradient wrt the query point (world frame), object moved by `dp`.
fn sd_grad(
    mesh: &ObjectMesh,
    pose: &ObjectPose,
    dp: &Vector3<f32>,
    q: &Point3<f32>,
) -> (f32, Vector3<f32>) {
    let local = pose.inverse_transform_point(&(q - dp));
    let s = mesh.closest_point(&local);
    let diff = local - s.point;
    let d = diff.norm();
    let sign = if s.inside { -1.0 } else { 1.0 };
    let n_local = if d > 1e-9 { diff / d } else { Vector3::zeros() };
    let n_world = pose.world_r_obj() * n_local;
    (sign * d, sign * n_world)
}

impl Problem<'_> {
    fn params(&self, dtheta: &[f32]) -> HandParams {
        let pca: Vec<f32> = self
            .base_pca
            .iter()
            .zip(dtheta.iter().chain(std::iter::repeat(&0.0)))
            .map(|(a, b)| a + b)
            .collect();
        HandParams {
            pose: HandPose::Pca(pca),
            ..self.base.clone()
        }
    }

    fn vertices(&self, dtheta: &[f32]) -> Option<Vec<Point3<f32>>> {
        self.model
            .forward(&self.params(dtheta))
            .ok()
            .map(|o| o.vertices)
    }

    /// Loss (without the regulariser) and its gradient wrt the offset.
    fn loss(&self, verts: &[Point3<f32>], dp: &Vector3<f32>) -> (f32, Vector3<f32>, ContactReport) {
        let mut loss = 0.0;
        let mut grad = Vector3::zeros();
        let mut dist = [f32::INFINITY; 5];
        let mut pen_max = 0.0f32;
        for (f, pads) in self.pads.iter().enumerate() {
            let mut best: Option<(f32, f32, Vector3<f32>)> = None;
            for &v in pads {
                let (sd, g) = sd_grad(self.mesh, self.pose, dp, &verts[v]);
                if sd < 0.0 {
                    loss += self.cfg.lambda_pen * sd * sd;
                    // d(sd)/d(dp) = −∇sd.
                    grad += self.cfg.lambda_pen * 2.0 * sd * -g;
                    pen_max = pen_max.max(-sd);
                }
                if best.is_none_or(|b| sd.abs() < b.0) {
                    best = Some((sd.abs(), sd, g));
                }
            }
            if let Some((d, sd, g)) = best {
                dist[f] = d;
                let w = self.cfg.finger_weights[f];
                loss += w * d * d;
                // d|sd|²/d(dp) = 2 sd · (−∇sd).
                grad += w * 2.0 * sd * -g;
            }
        }
        for &v in &self.extra {
            let (sd, g) = sd_grad(self.mesh, self.pose, dp, &verts[v]);
            if sd < 0.0 {
                loss += self.cfg.lambda_pen * sd * sd;
                grad += self.cfg.lambda_pen * 2.0 * sd * -g;
                pen_max = pen_max.max(-sd);
            }
        }
        let in_contact: Vec<bool> = dist.iter().map(|&d| d <= self.cfg.contact_tol).collect();
        let n = in_contact.iter().filter(|&&c| c).count();
        let report = ContactReport {
            finger_distance: dist,
            max_penetration: pen_max,
            fingers_in_contact: n,
            thumb_in_contact: in_contact[0],
            ok: in_contact[0] && n >= self.cfg.min_fingers && pen_max <= self.cfg.max_penetration,
        };
        (loss, grad, report)
    }
}

/// Adam on a flat parameter vector.
struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    t: i32,
}

impl Adam {
    fn new(n: usize) -> Self {
        Adam {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    fn step(&mut self, x: &mut [f32], g: &[f32], lr: &[f32]) {
        self.t += 1;
        let (b1, b2) = (0.9f32, 0.999f32);
        for i in 0..x.len() {
            self.m[i] = b1 * self.m[i] + (1.0 - b1) * g[i];
            self.v[i] = b2 * self.v[i] + (1.0 - b2) * g[i] * g[i];
            let mh = self.m[i] / (1.0 - b1.powi(self.t));
            let vh = self.v[i] / (1.0 - b2.powi(self.t));
            x[i] -= lr[i] * mh / (vh.sqrt() + 1e-8);
        }
    }
}

/// The contact report of a posed hand against a posed object, without optimising.
///
/// # Errors
/// [`AlignError`] if the forward pass fails (a bad PCA length).
pub fn contact_report(
    model: &HandModel,
    params: &HandParams,
    mesh: &ObjectMesh,
    pose: &ObjectPose,
    cfg: &AlignConfig,
) -> AResult<ContactReport> {
    let p = problem(model, params, mesh, pose, cfg)?;
    let verts = p
        .vertices(&[])
        .ok_or_else(|| AlignError::Invalid("MANO forward failed".into()))?;
    Ok(p.loss(&verts, &Vector3::zeros()).2)
}

fn problem<'a>(
    model: &'a HandModel,
    params: &HandParams,
    mesh: &'a ObjectMesh,
    pose: &'a ObjectPose,
    cfg: &'a AlignConfig,
) -> AResult<Problem<'a>> {
    let base_pca = match &params.pose {
        HandPose::Pca(c) => c.clone(),
        HandPose::AxisAngle(_) => {
            return Err(AlignError::Invalid(
                "alignment refines PCA poses; got axis-angle".into(),
            ));
        }
    };
    model.forward(params).map_err(AlignError::from)?;
    let pads = fingerpad_vertices(model);
    let extra = match cfg.penetration {
        PenetrationSet::Fingerpads => Vec::new(),
        PenetrationSet::Hand { stride } => (0..model.num_vertices())
            .step_by(stride.max(1))
            .filter(|v| !pads.iter().any(|p| p.contains(v)))
            .collect(),
    };
    Ok(Problem {
        model,
        base: params.clone(),
        base_pca,
        pads,
        extra,
        mesh,
        pose,
        cfg,
    })
}

/// Aligns one hand to the object at the transition frame (see the module docs).
///
/// # Errors
/// [`AlignError`] if `params` is not a PCA pose or the forward pass fails.
pub fn align_grasp(
    model: &HandModel,
    params: &HandParams,
    mesh: &ObjectMesh,
    pose: &ObjectPose,
    cfg: &AlignConfig,
) -> AResult<Alignment> {
    let p = problem(model, params, mesh, pose, cfg)?;
    let verts0 = p
        .vertices(&[])
        .ok_or_else(|| AlignError::Invalid("MANO forward failed".into()))?;
    let (_, _, before) = p.loss(&verts0, &Vector3::zeros());
    let mut dp = Vector3::zeros();
    // Stage 1: the offset only.
    if cfg.optimise_offset {
        let mut adam = Adam::new(3);
        let mut x = [0.0f32; 3];
        for _ in 0..cfg.offset_steps {
            let (_, g, _) = p.loss(&verts0, &Vector3::from(x));
            adam.step(&mut x, g.as_slice(), &[cfg.lr_offset; 3]);
        }
        dp = Vector3::from(x);
    }
    let (mut loss, _, mut after) = p.loss(&verts0, &dp);
    let mut delta = Vec::new();
    // Stage 2: offset and pose, when the hypotheses fail.
    if !after.ok {
        let n = p.base_pca.len();
        let mut x = vec![0.0f32; 3 + n];
        x[..3].copy_from_slice(dp.as_slice());
        let mut lr = vec![cfg.lr_pose; 3 + n];
        for l in lr.iter_mut().take(3) {
            *l = if cfg.optimise_offset {
                cfg.lr_offset * 0.5
            } else {
                0.0
            };
        }
        let mut adam = Adam::new(3 + n);
        let h = 1e-3f32;
        let mut best = (f32::INFINITY, x.clone(), after.clone());
        for _ in 0..cfg.pose_steps {
            let off = Vector3::new(x[0], x[1], x[2]);
            let th = &x[3..];
            let verts = p
                .vertices(th)
                .ok_or_else(|| AlignError::Invalid("MANO forward failed".into()))?;
            let reg: f32 = th.iter().map(|v| v * v).sum::<f32>() * cfg.lambda_reg;
            let (l0, g_off, rep) = p.loss(&verts, &off);
            let total = l0 + reg;
            if total < best.0 && (rep.ok || !best.2.ok) {
                best = (total, x.clone(), rep.clone());
            }
            let mut g = vec![0.0f32; 3 + n];
            g[..3].copy_from_slice(g_off.as_slice());
            for k in 0..n {
                let mut tp = th.to_vec();
                tp[k] += h;
                let mut tm = th.to_vec();
                tm[k] -= h;
                let (vp, vm) = match (p.vertices(&tp), p.vertices(&tm)) {
                    (Some(a), Some(b)) => (a, b),
                    _ => return Err(AlignError::Invalid("MANO forward failed".into())),
                };
                let lp = p.loss(&vp, &off).0;
                let lm = p.loss(&vm, &off).0;
                g[3 + k] = (lp - lm) / (2.0 * h) + 2.0 * cfg.lambda_reg * th[k];
            }
            adam.step(&mut x, &g, &lr);
        }
        let off = Vector3::new(x[0], x[1], x[2]);
        let verts = p
            .vertices(&x[3..])
            .ok_or_else(|| AlignError::Invalid("MANO forward failed".into()))?;
        let reg: f32 = x[3..].iter().map(|v| v * v).sum::<f32>() * cfg.lambda_reg;
        let (l0, _, rep) = p.loss(&verts, &off);
        if l0 + reg < best.0 && (rep.ok || !best.2.ok) {
            best = (l0 + reg, x.clone(), rep);
        }
        dp = Vector3::new(best.1[0], best.1[1], best.1[2]);
        delta = best.1[3..].to_vec();
        loss = best.0;
        after = best.2;
    }
    Ok(Alignment {
        offset: dp,
        pca_delta: delta,
        before,
        after,
        loss,
    })
}

/// Applies an alignment of `hand` to frames `0..=transition` of `seq`: the object offset to the
/// object translation, the PCA correction to the hand's coefficients, and recomputes both
/// hands' joint distances there (with `left`/`right` and the object `mesh`).
///
/// # Errors
/// [`AlignError`] for a sequence without an object, a frame out of range, or a failed forward
/// pass.
pub fn propagate(
    seq: &mut HoiSequence,
    hand: Hand,
    alignment: &Alignment,
    transition: usize,
    left: &HandModel,
    right: &HandModel,
    mesh: &ObjectMesh,
) -> AResult<()> {
    if transition >= seq.frames() {
        return Err(AlignError::Invalid(format!(
            "transition {transition} of {} frames",
            seq.frames()
        )));
    }
    let mode = if mesh.is_watertight() {
        SignMode::Signed
    } else {
        SignMode::Unsigned
    };
    for t in 0..=transition {
        let mut f = seq.frame_mut(t).map_err(AlignError::from)?;
        let pose = f.as_view().object_pose().map_err(AlignError::from)?;
        let moved = ObjectPose::from_column_rotation(
            pose.world_r_obj(),
            pose.world_t_obj() + alignment.offset,
        );
        f.set_object_pose(&moved).map_err(AlignError::from)?;
        if !alignment.pca_delta.is_empty() {
            let mut pca = f.as_view().pose_pca(hand).to_vec();
            for (a, d) in pca.iter_mut().zip(&alignment.pca_delta) {
                *a += d;
            }
            f.set_pose_pca(hand, &pca).map_err(AlignError::from)?;
        }
        for (h, m) in [(Hand::Left, left), (Hand::Right, right)] {
            let view = f.as_view();
            let out = m
                .forward(&m.params_from_frame(&view, h))
                .map_err(AlignError::from)?;
            let mut d = [0.0f32; 21];
            joint_distances_into(mesh, &moved, &out.joints21, mode, &mut d)
                .map_err(AlignError::from)?;
            f.set_joint_distances(h, &d).map_err(AlignError::from)?;
        }
    }
    Ok(())
}
