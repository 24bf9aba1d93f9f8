//! Object-aware grasp refinement: the retargeted robot hand moved onto the object.
//!
//! Keypoint retargeting knows nothing of the object. At the grasp frame of the synthetic data
//! it leaves the Allegro fingertips 0–2 cm off the surface and other links inside it, so a PD
//! drive executing it presses with some fingers, not at all with others, and the thumb does
//! not oppose them (`docs/simulation.md`, "What limits SR"). DexTrack, the paper's tracker,
//! repairs this with a reward that pulls the fingertips onto the object; here a per-frame
//! projected Levenberg–Marquardt solve does it before the simulation, over the 16 joint angles
//! and a shift of the wrist (3 DOF), in the frames where the reference (human) hand touches
//! the object:
//!
//! | term | residual (metres) | where |
//! |---|---|---|
//! | contact | signed distance of the fingertip pad's centre to the surface − (pad radius − squeeze) | the robot fingers whose human counterparts' tips touch the object |
//! | clearance | min(0, signed distance − clearance) | every other probe: the centre and the 8 corners of each collision box (clearance: the box's smallest half-side at the centre, 0 at the corners), the pads of the other fingers (their radius) |
//! | support | min(0, height above the table top − clearance) | every probe |
//! | balance | `Σ nᵢ` and `Σ (cᵢ − o) × nᵢ` over the pads in contact (unit outward normals nᵢ at their closest points cᵢ, o the object's centre) | two or more pads in contact |
//! | joints | `joint_weight · (q − q_retargeted)` | always |
//! | wrist | `base_weight · shift` | always |
//! | temporal | `temporal_weight · (x − x_previous frame)` | refined frames after the first |
//!
//! Signed distances are positive outside; the gradient of one is the unit vector from the
//! closest surface point (parry's projection on the object's triangle mesh) times the probe's
//! position Jacobian. The correction is ramped in and out over [`GraspRefinement::ramp_frames`]
//! frames around the refined ones, so the approach and the release stay smooth.

use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_retarget::tree::{CollisionShape, KinematicTree};
use nalgebra::{DMatrix, DVector, Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::config::check;
use crate::error::{Error, Result};
use crate::sequence::HandMotion;

/// Settings of the refinement ([`refine_grasp`]). Lengths are in the simulated scene's metres
/// (after [`crate::prepare::PrepareOptions::scene_scale`]), except
/// [`Self::finger_contact`], which is measured on the reference hand.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraspRefinement {
    /// A reference fingertip (MANO's tip keypoint) this close to the object surface, or inside
    /// it, puts the robot's finger in contact (the robot's outer finger follows MANO's ring
    /// or little finger). Metres of the original sequence; default 0.015.
    pub finger_contact: f64,
    /// Radius of the robot's fingertip pads, m (the Allegro's: 0.012). The pad's centre is the
    /// origin of the fingertip link's collision geometry.
    pub pad_radius: f64,
    /// How deep the pads are placed into the surface, m (default 0.002): the PD drives then
    /// press with a force instead of touching with none.
    pub squeeze: f64,
    /// Extra clearance every probe keeps above the support (table top or ground), m (default
    /// 0.01). The probes are points, so a link's edges between them can still reach lower;
    /// measured on a 20-sequence sample, SR was 7.5 % with 0, 15 % with 0.01 and 10 % with
    /// 0.02 (40 trials each: within noise of each other, above none).
    pub support_clearance: f64,
    /// Weight of the contact residuals (default 1).
    pub contact_weight: f64,
    /// Weight of the clearance residuals (default 1).
    pub penetration_weight: f64,
    /// Weight of the force balance of the pads in contact: `Σ nᵢ` (unit outward normals at
    /// their closest surface points; zero when the PD pads' roughly equal pushes cancel).
    /// Default 0.02 (an imbalance of one finger's push costs what 2 cm of gap does).
    pub balance_weight: f64,
    /// Weight of their torque balance about the object's centre, `Σ (cᵢ − o) × nᵢ` (metres).
    /// Default 0.2.
    pub torque_weight: f64,
    /// The thumb is put in contact whenever another finger is, as the grasp hypotheses of
    /// the alignment step require (a thumb and one other finger). Default true.
    pub require_thumb: bool,
    /// Weight of the joint angles' distance from the retargeted ones, per radian (default 0.02:
    /// 1 rad costs what 2 cm of contact gap does).
    pub joint_weight: f64,
    /// Weight of the wrist's shift, per metre (default 0.5).
    pub base_weight: f64,
    /// Weight of the change from the previous refined frame (joints per radian ×
    /// `joint_weight`, wrist per metre × `base_weight`; default 2).
    pub temporal_weight: f64,
    /// Frames over which the correction ramps in before the first refined frame and out after
    /// the last (default 5).
    pub ramp_frames: usize,
    /// Levenberg–Marquardt iterations per frame (default 20).
    pub iterations: usize,
}

impl Default for GraspRefinement {
    fn default() -> Self {
        GraspRefinement {
            finger_contact: 0.015,
            pad_radius: 0.012,
            squeeze: 0.002,
            support_clearance: 0.01,
            contact_weight: 1.0,
            penetration_weight: 1.0,
            balance_weight: 0.05,
            torque_weight: 0.5,
            require_thumb: true,
            joint_weight: 0.02,
            base_weight: 0.5,
            temporal_weight: 2.0,
            ramp_frames: 5,
            iterations: 20,
        }
    }
}

impl GraspRefinement {
    /// Checks every value.
    ///
    /// # Errors
    /// [`Error::Config`] naming the field (`grasp.<name>`) that is not finite or out of range.
    pub fn validate(&self) -> Result<()> {
        check("grasp.finger_contact", self.finger_contact, 0.0, 0.1, false)?;
        check("grasp.pad_radius", self.pad_radius, 0.0, 0.1, false)?;
        check("grasp.squeeze", self.squeeze, 0.0, 0.02, false)?;
        check(
            "grasp.support_clearance",
            self.support_clearance,
            0.0,
            0.1,
            false,
        )?;
        check("grasp.contact_weight", self.contact_weight, 0.0, 1e6, false)?;
        check(
            "grasp.penetration_weight",
            self.penetration_weight,
            0.0,
            1e6,
            false,
        )?;
        check("grasp.balance_weight", self.balance_weight, 0.0, 1e6, false)?;
        check("grasp.torque_weight", self.torque_weight, 0.0, 1e6, false)?;
        check("grasp.joint_weight", self.joint_weight, 0.0, 1e6, false)?;
        check("grasp.base_weight", self.base_weight, 0.0, 1e6, false)?;
        check(
            "grasp.temporal_weight",
            self.temporal_weight,
            0.0,
            1e6,
            false,
        )?;
        check(
            "grasp.ramp_frames",
            self.ramp_frames as f64,
            0.0,
            1000.0,
            false,
        )?;
        check(
            "grasp.iterations",
            self.iterations as f64,
            1.0,
            1000.0,
            false,
        )?;
        Ok(())
    }
}

/// What [`refine_grasp`] did to one hand.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GraspReport {
    /// Frames solved (the reference hand touches the object).
    pub frames: usize,
    /// Finger contacts over those frames (a finger in one frame counts once).
    pub finger_contacts: usize,
    /// Mean |pad surface distance − target| over the finger contacts before and after, m.
    pub contact_gap: [f64; 2],
    /// Deepest probe inside the object (beyond its clearance) before and after, m.
    pub penetration: [f64; 2],
    /// Largest wrist shift, m.
    pub max_shift: f64,
}

/// Points of the robot that the refinement keeps out of the object (or puts on it).
#[derive(Debug, Clone)]
struct Probe {
    link: usize,
    local: Vector3<f64>,
    clearance: f64,
    /// `Some(finger)` for a fingertip pad (0 thumb, 1 index, 2 middle, 3 outer).
    pad: Option<usize>,
}

fn probes(tree: &KinematicTree, tips: &[usize; 4], pad_radius: f64) -> Result<Vec<Probe>> {
    let mut out = Vec::new();
    for link in 0..tree.num_links() {
        if let Some(finger) = tips.iter().position(|&t| t == link) {
            let centre = tree
                .collisions(link)?
                .first()
                .map_or(Vector3::zeros(), |c| c.origin.translation.vector);
            out.push(Probe {
                link,
                local: centre,
                clearance: pad_radius,
                pad: Some(finger),
            });
            continue;
        }
        for c in tree.collisions(link)? {
            if let CollisionShape::Box { size } = c.shape {
                let h = Vector3::new(size[0], size[1], size[2]) / 2.0;
                out.push(Probe {
                    link,
                    local: c.origin.translation.vector,
                    clearance: h.min(),
                    pad: None,
                });
                for corner in 0..8 {
                    let s = |bit: usize| if corner & (1 << bit) != 0 { 1.0 } else { -1.0 };
                    let p = Point3::new(s(0) * h.x, s(1) * h.y, s(2) * h.z);
                    out.push(Probe {
                        link,
                        local: (c.origin * p).coords,
                        clearance: 0.0,
                        pad: None,
                    });
                }
            }
        }
    }
    Ok(out)
}

/// Signed distance of `p` (world) to the object at `pose`, and its gradient (unit, world).
fn signed_distance(
    object: &ObjectMesh,
    pose: &Isometry3<f64>,
    p: &Vector3<f64>,
) -> (f64, Vector3<f64>) {
    let local = pose.inverse_transform_point(&Point3::from(*p));
    let sp = object.closest_point(&local.cast::<f32>());
    let c = pose * sp.point.cast::<f64>();
    let d = p - c.coords;
    let n = d.norm();
    let sd = if sp.inside { -n } else { n };
    let grad = if n > 1e-12 { d / sd } else { Vector3::zeros() };
    (sd, grad)
}

struct Frame<'a> {
    tree: &'a KinematicTree,
    probes: &'a [Probe],
    object: &'a ObjectMesh,
    pose: Isometry3<f64>,
    /// The object's centre (mean vertex), object frame.
    centre: Vector3<f64>,
    base: Isometry3<f64>,
    q_ref: &'a [f64],
    previous: Option<&'a [f64]>,
    fingers: [bool; 4],
    /// Height of the table top (or ground) under the object, world z.
    support: Option<f64>,
    cfg: &'a GraspRefinement,
    limits: &'a [(f64, f64)],
}

/// Residuals and (optionally) their Jacobian at `x` = (q, shift).
struct Eval {
    r: Vec<f64>,
    jac: Vec<Vec<f64>>,
    gap: (f64, usize),
    penetration: f64,
}

impl Frame<'_> {
    fn eval(&self, x: &[f64], with_jac: bool) -> Result<Eval> {
        let nq = self.q_ref.len();
        let n = nq + 3;
        let q = &x[..nq];
        let shift = Vector3::new(x[nq], x[nq + 1], x[nq + 2]);
        let poses = self.tree.link_poses(q)?;
        let rot = self.base.rotation;
        let mut e = Eval {
            r: Vec::new(),
            jac: Vec::new(),
            gap: (0.0, 0),
            penetration: 0.0,
        };
        let cfg = self.cfg;
        for probe in self.probes {
            let p_root = poses[probe.link] * Point3::from(probe.local);
            let p = (self.base * p_root).coords + shift;
            let (sd, grad) = signed_distance(self.object, &self.pose, &p);
            // This probe's residuals: (value, weight, the world direction whose
            // displacement of p changes the value at unit rate).
            let mut items: Vec<(f64, f64, Vector3<f64>)> = Vec::with_capacity(2);
            if let Some(h) = self.support {
                // The support is a plane: keep the probe above it.
                let above = p.z - h - cfg.support_clearance;
                if above < probe.clearance {
                    e.penetration = e.penetration.max(probe.clearance - above);
                    items.push((
                        above - probe.clearance,
                        cfg.penetration_weight,
                        Vector3::z(),
                    ));
                }
            }
            if probe.pad.is_some_and(|f| self.fingers[f]) {
                let target = cfg.pad_radius - cfg.squeeze;
                e.gap.0 += (sd - target).abs();
                e.gap.1 += 1;
                items.push((sd - target, cfg.contact_weight, grad));
            } else if sd < probe.clearance {
                e.penetration = e.penetration.max(probe.clearance - sd);
                items.push((sd - probe.clearance, cfg.penetration_weight, grad));
            }
            if items.is_empty() {
                continue;
            }
            // One point Jacobian (world frame) for all of the probe's rows.
            let cols = if with_jac {
                self.tree
                    .point_jacobian(&poses, probe.link, &p_root.coords)?
                    .into_iter()
                    .map(|(d, col)| (d, rot * col))
                    .collect()
            } else {
                Vec::new()
            };
            for (value, w, dir) in items {
                e.r.push(w * value);
                if with_jac {
                    let mut row = vec![0.0; n];
                    for (d, col) in &cols {
                        row[*d] = w * dir.dot(col);
                    }
                    for k in 0..3 {
                        row[nq + k] = w * dir[k];
                    }
                    e.jac.push(row);
                }
            }
        }
        if cfg.balance_weight > 0.0 || cfg.torque_weight > 0.0 {
            let b = self.balance(x)?;
            if let Some(b) = b {
                let jac = if with_jac {
                    // Forward differences: the normals move with the closest points.
                    let h = 1e-4;
                    let mut cols = Vec::with_capacity(n);
                    for k in 0..n {
                        let mut xp = x.to_vec();
                        xp[k] += h;
                        let bp = self.balance(&xp)?.unwrap_or(b);
                        cols.push((bp - b) / h);
                    }
                    Some(cols)
                } else {
                    None
                };
                for i in 0..6 {
                    let w = if i < 3 {
                        cfg.balance_weight
                    } else {
                        cfg.torque_weight
                    };
                    e.r.push(w * b[i]);
                    if let Some(cols) = &jac {
                        e.jac.push(cols.iter().map(|c| w * c[i]).collect());
                    }
                }
            }
        }
        let mut push = |value: f64, index: usize, w: f64| {
            e.r.push(w * value);
            if with_jac {
                let mut row = vec![0.0; n];
                row[index] = w;
                e.jac.push(row);
            }
        };
        // Per variable: its weight toward the retargeted value (joints) or zero (the shift).
        let weight = |k: usize| {
            if k < nq {
                cfg.joint_weight
            } else {
                cfg.base_weight
            }
        };
        let reference = |k: usize| if k < nq { self.q_ref[k] } else { 0.0 };
        for (k, v) in x.iter().enumerate() {
            push(v - reference(k), k, weight(k));
        }
        if let Some(prev) = self.previous {
            for (k, (v, p)) in x.iter().zip(prev).enumerate() {
                push(v - p, k, cfg.temporal_weight * weight(k));
            }
        }
        Ok(e)
    }

    /// `Σ nᵢ` and `Σ (cᵢ − o) × nᵢ` over the pads in contact (world frame), `None` with
    /// fewer than two.
    fn balance(&self, x: &[f64]) -> Result<Option<nalgebra::Vector6<f64>>> {
        let nq = self.q_ref.len();
        let shift = Vector3::new(x[nq], x[nq + 1], x[nq + 2]);
        let poses = self.tree.link_poses(&x[..nq])?;
        let o = self.pose * Point3::from(self.centre);
        let mut b = nalgebra::Vector6::zeros();
        let mut count = 0;
        for probe in self.probes {
            if !probe.pad.is_some_and(|f| self.fingers[f]) {
                continue;
            }
            let p = (self.base * (poses[probe.link] * Point3::from(probe.local))).coords + shift;
            let (sd, n) = signed_distance(self.object, &self.pose, &p);
            let c = p - n * sd;
            let t = (c - o.coords).cross(&n);
            for i in 0..3 {
                b[i] += n[i];
                b[i + 3] += t[i];
            }
            count += 1;
        }
        Ok((count >= 2).then_some(b))
    }

    fn project(&self, x: &mut [f64]) {
        for (v, &(lo, hi)) in x.iter_mut().zip(self.limits) {
            *v = v.clamp(lo, hi);
        }
    }

    /// Projected Levenberg–Marquardt from `x`.
    fn solve(&self, mut x: Vec<f64>) -> Result<Vec<f64>> {
        let n = x.len();
        let cost = |e: &Eval| e.r.iter().map(|v| v * v).sum::<f64>();
        let mut cur = self.eval(&x, true)?;
        let mut c = cost(&cur);
        let mut lambda = 1e-3;
        for _ in 0..self.cfg.iterations {
            let m = cur.r.len();
            let j = DMatrix::from_fn(m, n, |i, k| cur.jac[i][k]);
            let r = DVector::from_vec(cur.r.clone());
            let jtj = j.transpose() * &j;
            let g = j.transpose() * r;
            let mut accepted = false;
            for _ in 0..8 {
                // Marquardt's scaling per joint; one isotropic damping for the shift, so the
                // iterates do not depend on the world's axes (a rigid motion of the scene
                // gives the same solution).
                let mut a = jtj.clone();
                let nq = n - 3;
                let shift_diag = (nq..n).map(|k| jtj[(k, k)]).sum::<f64>() / 3.0;
                for k in 0..n {
                    let d = if k < nq { jtj[(k, k)] } else { shift_diag };
                    a[(k, k)] += lambda * (d + 1e-9);
                }
                let Some(step) = a.cholesky().map(|ch| ch.solve(&(-&g))) else {
                    lambda *= 10.0;
                    continue;
                };
                let mut trial: Vec<f64> = x.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
                self.project(&mut trial);
                let e = self.eval(&trial, true)?;
                let ct = cost(&e);
                if ct < c {
                    let done = (c - ct) <= 1e-9 * c;
                    x = trial;
                    cur = e;
                    c = ct;
                    lambda = (lambda / 3.0).max(1e-9);
                    accepted = true;
                    if done {
                        return Ok(x);
                    }
                    break;
                }
                lambda *= 4.0;
            }
            if !accepted {
                break;
            }
        }
        Ok(x)
    }
}

/// Moves `motion` onto the object in the frames where `motion.contact` is set (the reference
/// hand touches the object), with the fingers of `fingers[frame]` (thumb, index, middle,
/// outer: the reference fingertips that touch it) placed on the surface and every link kept
/// out of it and above `support` (the height of the table top or ground under the object,
/// world z, when there is one); see the module documentation. `tips` are the robot's
/// fingertip links in that order; `object_poses` are `world_T_object` per frame, in the
/// simulated scene.
///
/// # Errors
/// [`Error::Config`] for a bad setting; [`Error::Sequence`] when the lengths disagree;
/// the retarget crate's errors for joint vectors that do not fit the tree.
#[allow(clippy::too_many_arguments)]
pub fn refine_grasp(
    name: &str,
    motion: &mut HandMotion,
    tree: &KinematicTree,
    tips: &[usize; 4],
    object: &ObjectMesh,
    object_poses: &[Isometry3<f64>],
    fingers: &[[bool; 4]],
    support: Option<f64>,
    cfg: &GraspRefinement,
) -> Result<GraspReport> {
    cfg.validate()?;
    let t = motion.joints.len();
    if motion.base.len() != t
        || object_poses.len() != t
        || fingers.len() != t
        || motion.contact.len() != t
    {
        return Err(Error::Sequence {
            sequence: name.into(),
            reason: format!(
                "grasp refinement: {t} joint frames, {} base poses, {} object poses, {} finger \
                 contact frames, {} contact flags",
                motion.base.len(),
                object_poses.len(),
                fingers.len(),
                motion.contact.len()
            ),
        });
    }
    let probes = probes(tree, tips, cfg.pad_radius)?;
    let nv = object.vertices().len().max(1) as f64;
    let centre = object
        .vertices()
        .iter()
        .fold(Vector3::zeros(), |a, v| a + v.coords.cast::<f64>())
        / nv;
    let mut limits = tree.limits();
    limits.extend([(f64::NEG_INFINITY, f64::INFINITY); 3]);
    let nq = tree.num_dofs();
    let mut report = GraspReport {
        frames: 0,
        finger_contacts: 0,
        contact_gap: [0.0; 2],
        penetration: [0.0; 2],
        max_shift: 0.0,
    };
    // The correction per frame (joint deltas, then the shift), for the solved frames.
    let mut delta: Vec<Option<Vec<f64>>> = vec![None; t];
    let mut previous: Option<(usize, Vec<f64>)> = None;
    let (mut gap_before, mut gap_after) = (0.0, 0.0);
    for f in 0..t {
        if !motion.contact[f] {
            continue;
        }
        let prev = previous
            .as_ref()
            .filter(|(g, _)| *g + 1 == f)
            .map(|(_, x)| x.as_slice());
        let frame = Frame {
            tree,
            probes: &probes,
            object,
            pose: object_poses[f],
            centre,
            base: motion.base[f],
            q_ref: &motion.joints[f],
            previous: prev,
            fingers: {
                let mut fs = fingers[f];
                if cfg.require_thumb && fs[1..].iter().any(|&c| c) {
                    fs[0] = true;
                }
                fs
            },
            support,
            cfg,
            limits: &limits,
        };
        let start: Vec<f64> = match prev {
            Some(p) => {
                // Warm start: the previous frame's correction on this frame's targets.
                let mut x: Vec<f64> = (0..nq)
                    .map(|d| motion.joints[f][d] + (p[d] - motion.joints[f - 1][d]))
                    .collect();
                x.extend_from_slice(&p[nq..]);
                frame.project(&mut x);
                x
            }
            None => {
                let mut x = motion.joints[f].clone();
                x.extend([0.0; 3]);
                x
            }
        };
        let mut zero = motion.joints[f].clone();
        zero.extend([0.0; 3]);
        let before = frame.eval(&zero, false)?;
        let x = frame.solve(start)?;
        let after = frame.eval(&x, false)?;
        report.frames += 1;
        report.finger_contacts += before.gap.1;
        gap_before += before.gap.0;
        gap_after += after.gap.0;
        report.penetration[0] = report.penetration[0].max(before.penetration);
        report.penetration[1] = report.penetration[1].max(after.penetration);
        let shift = Vector3::new(x[nq], x[nq + 1], x[nq + 2]);
        report.max_shift = report.max_shift.max(shift.norm());
        let mut d: Vec<f64> = (0..nq).map(|k| x[k] - motion.joints[f][k]).collect();
        d.extend_from_slice(&x[nq..]);
        delta[f] = Some(d);
        previous = Some((f, x));
    }
    if report.finger_contacts > 0 {
        let n = report.finger_contacts as f64;
        report.contact_gap = [gap_before / n, gap_after / n];
    }
    // Apply, ramping the nearest solved frame's correction in and out.
    let ramp = cfg.ramp_frames;
    let solved: Vec<usize> = (0..t).filter(|&f| delta[f].is_some()).collect();
    for f in 0..t {
        let (d, alpha) = match &delta[f] {
            Some(d) => (d, 1.0),
            None => {
                let Some(&g) = solved.iter().min_by_key(|&&g| g.abs_diff(f)) else {
                    break;
                };
                let gap = g.abs_diff(f);
                if gap > ramp {
                    continue;
                }
                let Some(d) = &delta[g] else { continue };
                (d, 1.0 - gap as f64 / (ramp + 1) as f64)
            }
        };
        for k in 0..nq {
            let (lo, hi) = limits[k];
            motion.joints[f][k] = (motion.joints[f][k] + alpha * d[k]).clamp(lo, hi);
        }
        motion.base[f].translation.vector += alpha * Vector3::new(d[nq], d[nq + 1], d[nq + 2]);
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use flowhoi_hoi_repr::Hand;
    use flowhoi_hoi_repr::mesh::unit_cube;
    use nalgebra::{Rotation3, UnitQuaternion};

    /// The right Allegro hand half closed with the thumb opposed, and a box between its
    /// thumb and index pads, each pad `gap` off the surface.
    pub(super) fn scene(
        gap: f64,
    ) -> (
        KinematicTree,
        [usize; 4],
        Vec<f64>,
        ObjectMesh,
        Isometry3<f64>,
    ) {
        let tree = flowhoi_retarget::allegro::tree(Hand::Right).unwrap();
        let names = [
            "link_15.0_tip",
            "link_3.0_tip",
            "link_7.0_tip",
            "link_11.0_tip",
        ];
        let tips = names.map(|n| tree.link_index(n).unwrap());
        let mut q = vec![0.3; tree.num_dofs()];
        q[tree.dof_index("joint_12.0").unwrap()] = 1.2;
        q[tree.dof_index("joint_13.0").unwrap()] = 0.4;
        let poses = tree.link_poses(&q).unwrap();
        let pad = |l: usize| {
            let c = tree.collisions(l).unwrap()[0].origin.translation.vector;
            (poses[l] * Point3::from(c)).coords
        };
        let (a, b) = (pad(tips[0]), pad(tips[1]));
        let axis = (b - a).normalize();
        let half = (b - a).norm() / 2.0 - 0.012 - gap;
        assert!(half > 0.01, "the pads are {} m apart", (b - a).norm());
        let rot = Rotation3::rotation_between(&Vector3::x(), &axis).unwrap();
        let pose = Isometry3::from_parts(
            ((a + b) / 2.0).into(),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        let (v, f) = unit_cube();
        let size = Vector3::new(2.0 * half, 0.03, 0.03);
        let v = v
            .iter()
            .map(|p| {
                Point3::new(
                    p.x * size.x as f32,
                    p.y * size.y as f32,
                    p.z * size.z as f32,
                )
            })
            .collect();
        (tree, tips, q, ObjectMesh::new(v, f).unwrap(), pose)
    }

    #[test]
    fn the_analytic_jacobian_matches_central_differences() {
        let (tree, tips, q, object, pose) = scene(0.01);
        // The balance rows are forward-difference secants by design (the normals of a
        // triangle mesh are piecewise constant); every other row is analytic.
        let cfg = GraspRefinement {
            balance_weight: 0.0,
            torque_weight: 0.0,
            ..GraspRefinement::default()
        };
        let probes = probes(&tree, &tips, cfg.pad_radius).unwrap();
        let mut limits = tree.limits();
        limits.extend([(f64::NEG_INFINITY, f64::INFINITY); 3]);
        let mut previous: Vec<f64> = q.iter().map(|v| v - 0.01).collect();
        previous.extend([0.0; 3]);
        let frame = Frame {
            tree: &tree,
            probes: &probes,
            object: &object,
            pose,
            centre: Vector3::zeros(),
            base: Isometry3::identity(),
            q_ref: &q,
            previous: Some(&previous),
            fingers: [true, true, false, false],
            support: None,
            cfg: &cfg,
            limits: &limits,
        };
        let mut x = q.clone();
        x.extend([0.001, -0.002, 0.0015]);
        // A support plane 3 mm above the lowest probe's allowance, so its row is active.
        let poses = tree.link_poses(&q).unwrap();
        let lowest = probes
            .iter()
            .map(|p| (poses[p.link] * Point3::from(p.local)).z + x[q.len() + 2] - p.clearance)
            .fold(f64::INFINITY, f64::min);
        let frame = Frame {
            support: Some(lowest - cfg.support_clearance + 0.003),
            ..frame
        };
        let e = frame.eval(&x, true).unwrap();
        assert!(e.penetration > 0.002, "the support row is not active");
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for k in 0..x.len() {
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[k] += h;
            xm[k] -= h;
            let (ep, em) = (
                frame.eval(&xp, false).unwrap(),
                frame.eval(&xm, false).unwrap(),
            );
            assert_eq!(
                ep.r.len(),
                e.r.len(),
                "the active set changed at variable {k}"
            );
            assert_eq!(
                em.r.len(),
                e.r.len(),
                "the active set changed at variable {k}"
            );
            for i in 0..e.r.len() {
                let fd = (ep.r[i] - em.r[i]) / (2.0 * h);
                let an = e.jac[i][k];
                let err = (fd - an).abs() / an.abs().max(fd.abs()).max(1e-2);
                worst = worst.max(err);
                assert!(
                    err < 1e-3,
                    "residual {i}, variable {k}: analytic {an}, central {fd}"
                );
            }
        }
        eprintln!("worst relative Jacobian error {worst:.2e}");
    }

    /// A still motion of `frames` frames at `q`, the reference touching throughout.
    fn still(q: &[f64], base: Isometry3<f64>, frames: usize) -> HandMotion {
        HandMotion {
            side: Hand::Right,
            base: vec![base; frames],
            joints: vec![q.to_vec(); frames],
            contact: vec![true; frames],
        }
    }

    #[test]
    fn the_pads_end_on_the_surface_and_nothing_inside() {
        let (tree, tips, q, object, pose) = scene(0.01);
        let mut m = still(&q, Isometry3::identity(), 8);
        let fingers = vec![[true, true, false, false]; 8];
        let cfg = GraspRefinement::default();
        let r = refine_grasp(
            "box", &mut m, &tree, &tips, &object, &[pose; 8], &fingers, None, &cfg,
        )
        .unwrap();
        eprintln!("{r:?}");
        assert_eq!(r.frames, 8);
        assert_eq!(r.finger_contacts, 16);
        // 1 cm off, the target 2 mm (the squeeze) inside.
        assert!((0.0115..0.0125).contains(&r.contact_gap[0]), "{r:?}");
        assert!(r.contact_gap[1] < 0.0015, "{r:?}");
        assert!(r.penetration[1] < 0.002, "{r:?}");
        for f in &m.joints {
            for (v, (lo, hi)) in f.iter().zip(tree.limits()) {
                assert!((lo..=hi).contains(v));
            }
        }
        // The frames are solved alike (still input, temporal term).
        let spread = m.joints[7]
            .iter()
            .zip(&m.joints[1])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(spread < 1e-3, "{spread}");
    }

    #[test]
    fn the_objective_is_invariant_to_a_rigid_motion_of_the_scene() {
        let (tree, tips, q, object, pose) = scene(0.008);
        let cfg = GraspRefinement::default();
        let probes = probes(&tree, &tips, cfg.pad_radius).unwrap();
        let mut limits = tree.limits();
        limits.extend([(f64::NEG_INFINITY, f64::INFINITY); 3]);
        let support = pose.translation.vector.z - 0.03;
        let frame = |g: Isometry3<f64>| Frame {
            tree: &tree,
            probes: &probes,
            object: &object,
            pose: g * pose,
            centre: Vector3::zeros(),
            base: g,
            q_ref: &q,
            previous: None,
            fingers: [true, true, false, true],
            support: Some(support + g.translation.vector.z),
            cfg: &cfg,
            limits: &limits,
        };
        // Rigid motions that keep the support horizontal: a turn about z and a translation.
        let g = Isometry3::new(Vector3::new(0.7, -1.3, 0.25), Vector3::z() * 0.6);
        let (a, b) = (frame(Isometry3::identity()), frame(g));
        let cost = |e: &Eval| e.r.iter().map(|v| v * v).sum::<f64>();
        for k in 0..5 {
            let t = k as f64;
            let mut xa: Vec<f64> = q.iter().map(|v| v + 0.05 * (t + 1.0).sin()).collect();
            let shift = Vector3::new(0.002 * t, -0.001, 0.003 - 0.001 * t);
            xa.extend(shift.iter());
            let mut xb = xa.clone();
            let moved = g.rotation * shift;
            xb[q.len()..].copy_from_slice(moved.as_slice());
            let (ea, eb) = (a.eval(&xa, false).unwrap(), b.eval(&xb, false).unwrap());
            let (ca, cb) = (cost(&ea), cost(&eb));
            assert!((ca - cb).abs() <= 1e-9 * ca.max(1e-12), "{ca} vs {cb}");
            assert!((ea.penetration - eb.penetration).abs() < 1e-7);
        }
        // Refined in both scenes, the grasps are equally good: the solver's path through a
        // shallow valley (16 joints and a shift against a few contacts) depends on rounding,
        // its result's quality does not.
        let fingers = vec![[true, true, false, false]; 4];
        let run = |g: Isometry3<f64>| {
            let mut m = still(&q, g, 4);
            refine_grasp(
                "box",
                &mut m,
                &tree,
                &tips,
                &object,
                &[g * pose; 4],
                &fingers,
                Some(support + g.translation.vector.z),
                &cfg,
            )
            .unwrap()
        };
        let (ra, rb) = (run(Isometry3::identity()), run(g));
        eprintln!("{ra:?}\n{rb:?}");
        assert!((ra.contact_gap[0] - rb.contact_gap[0]).abs() < 1e-6);
        assert!((ra.contact_gap[1] - rb.contact_gap[1]).abs() < 5e-4);
        assert!(ra.contact_gap[1] < 0.002 && rb.contact_gap[1] < 0.002);
        assert!((ra.penetration[1] - rb.penetration[1]).abs() < 1e-3);
    }

    #[test]
    fn bad_settings_and_lengths_are_typed_errors() {
        let (tree, tips, q, object, pose) = scene(0.01);
        let fingers = vec![[true; 4]; 3];
        for (field, cfg) in [
            (
                "grasp.balance_weight",
                GraspRefinement {
                    balance_weight: f64::NAN,
                    ..GraspRefinement::default()
                },
            ),
            (
                "grasp.joint_weight",
                GraspRefinement {
                    joint_weight: -1.0,
                    ..GraspRefinement::default()
                },
            ),
            (
                "grasp.iterations",
                GraspRefinement {
                    iterations: 0,
                    ..GraspRefinement::default()
                },
            ),
        ] {
            let mut m = still(&q, Isometry3::identity(), 3);
            let e = refine_grasp(
                "s", &mut m, &tree, &tips, &object, &[pose; 3], &fingers, None, &cfg,
            )
            .unwrap_err();
            assert!(
                matches!(&e, Error::Config { field: f, .. } if f == field),
                "{e}"
            );
        }
        let mut m = still(&q, Isometry3::identity(), 3);
        let e = refine_grasp(
            "short",
            &mut m,
            &tree,
            &tips,
            &object,
            &[pose; 2],
            &fingers,
            None,
            &GraspRefinement::default(),
        )
        .unwrap_err();
        assert!(
            matches!(&e, Error::Sequence { sequence, .. } if sequence == "short"),
            "{e}"
        );
        // Nothing was changed by the refused calls.
        assert_eq!(m.joints, vec![q.clone(); 3]);
    }

    #[test]
    fn a_refined_pinch_holds_where_the_retargeted_one_does_not() {
        use crate::{Scenario, SimConfig, SimSequence};
        // 2 cm gaps: more than the grip bias closes (0.1 rad, about 8 mm at the pad).
        let (tree, tips, q, object, pose) = scene(0.02);
        let frames = 30;
        let base = Isometry3::translation(0.0, 0.0, 0.5);
        let hold = |refine: bool| {
            let mut m = still(&q, base, frames);
            if refine {
                let fingers = vec![[true, true, false, false]; frames];
                let poses = vec![base * pose; frames];
                let cfg = GraspRefinement::default();
                refine_grasp(
                    "pinch", &mut m, &tree, &tips, &object, &poses, &fingers, None, &cfg,
                )
                .unwrap();
            }
            let seq = SimSequence {
                name: "pinch".into(),
                fps: 20.0,
                object: object.clone(),
                object_poses: vec![base * pose; frames],
                hands: vec![m],
                grasp_frame: 10,
                scale: 1.0,
            };
            let mut c = SimConfig::default();
            c.randomization.enabled = false;
            Scenario::new(&seq, &c).unwrap().hold_test(10, 1.0).unwrap()
        };
        let (before, after) = (hold(false), hold(true));
        eprintln!("retargeted: {before:?}\nrefined: {after:?}");
        assert!(!before.held, "{before:?}");
        assert!(after.held && after.grip_bodies >= 2, "{after:?}");
    }
}
