//! The contact objective: its plan (which hands hold, which fingers touch, which frames are
//! held), its residuals with their exact Jacobians, and its value and gradient on the frame's
//! channels.

use std::ops::RangeInclusive;

use flowhoi_hoi_repr::layout::ManoConvention;
use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::{Field, FrameLayout, Hand, HoiSequence};
use flowhoi_mano::jacobian::HandState;
use flowhoi_mano::joints::tip_vertices;
use flowhoi_mano::{HandModel, HandModels};
use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use crate::config::ContactConfig;
use crate::error::{Error, Result};
use crate::geometry::{expm, rot6d_with_derivative, signed_distance, skew, vee};

/// The objective's terms, in the order of [`TermCosts`]'s fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Term {
    Penetration = 0,
    Contact = 1,
    Carry = 2,
    Transition = 3,
    Smoothness = 4,
    Data = 5,
    Support = 6,
    Tip = 7,
}

/// The cost of each term (`weight² · Σ residual²`, metres²).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TermCosts {
    /// Hand probes inside the object.
    pub penetration: f64,
    /// Contact pads off the surface.
    pub contact: f64,
    /// Object moving in the holding wrist's frame.
    pub carry: f64,
    /// Acceleration at the transition frame.
    pub transition: f64,
    /// Jerk.
    pub smoothness: f64,
    /// Distance from the sampled motion.
    pub data: f64,
    /// The object's lowest point below where it rests at frame 0.
    pub support: f64,
    /// The nearest fingertip further than `tip_distance` from the surface.
    pub tip: f64,
}

impl TermCosts {
    /// The sum of the terms.
    pub fn total(&self) -> f64 {
        self.penetration
            + self.contact
            + self.carry
            + self.transition
            + self.smoothness
            + self.data
            + self.support
            + self.tip
    }

    fn add(&mut self, term: u8, v: f64) {
        match term {
            0 => self.penetration += v,
            1 => self.contact += v,
            2 => self.carry += v,
            3 => self.transition += v,
            4 => self.smoothness += v,
            5 => self.data += v,
            6 => self.support += v,
            _ => self.tip += v,
        }
    }
}

/// Who holds the object, with what, and when: read once from the reference sequence (for
/// generation, the sampled motion, whose transition frame is the given grasp) and then fixed, so
/// that the objective is a smooth function of the channels.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plan {
    /// Hands with a fingerpad within `contact_distance` of the surface at `t_g`, left first.
    #[serde(serialize_with = "hand_names")]
    pub hands: Vec<Hand>,
    /// Per holding hand, its contact fingers (0 thumb … 4 pinky): those touching at `t_g`, the
    /// thumb always, and the nearest other finger if no other touches.
    pub fingers: Vec<Vec<usize>>,
    /// `t_g`.
    pub grasp_frame: usize,
    /// The frames in which the object is held: `t_g` through the last frame where it is
    /// `hold_lift` above its height at `t_g`.
    pub held: RangeInclusive<usize>,
    /// The frames of the contact term: the grasp window and the held frames.
    pub contact: RangeInclusive<usize>,
    /// Per holding hand, whether its fingertip term runs past the held frames to the last
    /// frame: a hand that has not let go ([`crate::ContactConfig::hold_reach`]). Otherwise the
    /// term ends with the contact frames.
    pub holds_to_end: Vec<bool>,
}

fn hand_names<S: serde::Serializer>(hands: &[Hand], s: S) -> std::result::Result<S::Ok, S::Error> {
    s.collect_seq(hands.iter().map(|h| h.name()))
}

/// A hand's probes: the pad vertices nearest each fingertip, then every `stride`-th other
/// vertex; `finger[k]` is the finger of probe `k` (`None` for a penetration-only probe).
#[derive(Debug, Clone)]
struct Probes {
    vertices: Vec<usize>,
    finger: Vec<Option<usize>>,
    /// The probe index of each fingertip vertex (MANO's joints 16–20, which Phy measures).
    tips: [usize; 5],
}

fn probes(model: &HandModel, side: Hand, cfg: &ContactConfig) -> Probes {
    let pads = model.fingerpad_vertices();
    let tips = tip_vertices(side);
    let t = model.v_template();
    let at = |v: usize| Vector3::new(t[3 * v], t[3 * v + 1], t[3 * v + 2]);
    let mut vertices = Vec::new();
    let mut finger = Vec::new();
    let mut taken = vec![false; model.num_vertices()];
    for (f, pad) in pads.iter().enumerate() {
        let tip = at(tips[f]);
        let mut sorted = pad.clone();
        sorted.sort_by(|&a, &b| {
            (at(a) - tip)
                .norm_squared()
                .total_cmp(&(at(b) - tip).norm_squared())
                .then(a.cmp(&b))
        });
        for &v in sorted.iter().take(cfg.pad_probes) {
            vertices.push(v);
            finger.push(Some(f));
            taken[v] = true;
        }
    }
    for (v, &was) in taken.iter().enumerate() {
        if !was && (v % cfg.probe_stride == 0 || tips.contains(&v)) {
            vertices.push(v);
            finger.push(None);
        }
    }
    let tips = tips.map(|tip| vertices.iter().position(|&v| v == tip).unwrap_or(0));
    Probes {
        vertices,
        finger,
        tips,
    }
}

/// The variables of one frame.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FrameVars {
    pub(crate) hands: Vec<HandState>,
    pub(crate) obj_p: Vector3<f64>,
    pub(crate) obj_r: Matrix3<f64>,
}

/// A scaled channel and its derivative along up to three variables (`usize::MAX`: none).
type Quantity = (f64, [(usize, f64); 3]);

/// Residuals, with their sparse Jacobian rows when asked for.
#[derive(Debug, Default)]
pub(crate) struct Rows {
    pub(crate) r: Vec<f64>,
    pub(crate) term: Vec<u8>,
    /// Row `i`'s entries are `entries[start[i]..start[i + 1]]` (only with Jacobians).
    pub(crate) start: Vec<usize>,
    pub(crate) entries: Vec<(usize, f64)>,
    jac: bool,
}

impl Rows {
    fn new(jac: bool) -> Self {
        Rows {
            start: vec![0],
            jac,
            ..Default::default()
        }
    }

    fn push(&mut self, term: Term, r: f64, entries: impl IntoIterator<Item = (usize, f64)>) {
        self.r.push(r);
        self.term.push(term as u8);
        if self.jac {
            // Sorted by column, each column once (the normal equations add pairs).
            let from = self.entries.len();
            self.entries.extend(entries);
            let tail = &mut self.entries[from..];
            tail.sort_by_key(|e| e.0);
            let mut merged: Vec<(usize, f64)> = Vec::with_capacity(tail.len());
            for &(c, v) in tail.iter() {
                match merged.last_mut() {
                    Some(last) if last.0 == c => last.1 += v,
                    _ => merged.push((c, v)),
                }
            }
            merged.retain(|e| e.1 != 0.0);
            self.entries.truncate(from);
            self.entries.extend(merged);
            self.start.push(self.entries.len());
        }
    }

    fn append(&mut self, other: Rows) {
        let base = self.entries.len();
        self.r.extend(other.r);
        self.term.extend(other.term);
        if self.jac {
            self.start
                .extend(other.start.iter().skip(1).map(|s| s + base));
            self.entries.extend(other.entries);
        }
    }

    pub(crate) fn row(&self, i: usize) -> &[(usize, f64)] {
        &self.entries[self.start[i]..self.start[i + 1]]
    }

    pub(crate) fn costs(&self) -> TermCosts {
        let mut c = TermCosts::default();
        for (r, &t) in self.r.iter().zip(&self.term) {
            c.add(t, r * r);
        }
        c
    }
}

/// The value and gradient of the objective at a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Each term's cost.
    pub terms: TermCosts,
    /// `∂E/∂x` for every channel of every frame, `frames × dim` row-major (`E` =
    /// [`TermCosts::total`]). Zero on the joint-distance slots (the objective recomputes contact
    /// from the mesh) and on the hands that do not hold the object.
    pub gradient: Vec<f64>,
}

/// The contact objective of one sequence: the plan, the probes and the sampled motion that the
/// data term keeps close.
#[derive(Debug, Clone)]
pub struct ContactObjective<'a> {
    pub(crate) models: &'a HandModels,
    pub(crate) mesh: &'a ObjectMesh,
    pub(crate) cfg: ContactConfig,
    pub(crate) layout: &'static FrameLayout,
    pub(crate) plan: Plan,
    probes: Vec<Probes>,
    /// The reference's values (the data term's targets).
    pub(crate) sampled: Vec<FrameVars>,
    /// Per holding hand, the object's anchors in its wrist frame at `t_g`.
    carry_ref: Vec<[Vector3<f64>; 4]>,
    anchors: [Vector3<f64>; 4],
    pub(crate) radius: f64,
    /// The mesh's vertices, object frame.
    vertices: Vec<Vector3<f64>>,
    /// The mesh's bounding box, object frame: a probe outside it cannot penetrate.
    aabb: (Vector3<f64>, Vector3<f64>),
    /// The unit up axis.
    pub(crate) up: Vector3<f64>,
    /// Height along `up` of the object's lowest point at frame 0 of the reference (where it
    /// rests; the ground of Phy's test).
    pub(crate) floor: f64,
    n_pca: usize,
    flat: bool,
    /// Variables per frame.
    pub(crate) nv: usize,
}

impl<'a> ContactObjective<'a> {
    /// Reads the plan from `reference` (module docs) and keeps its motion as the data term's
    /// target.
    ///
    /// # Errors
    /// [`Error::Config`] for a bad config; [`Error::Mesh`] for an open mesh or one smaller than
    /// a millimetre; [`Error::Sequence`] for a layout without an object pose, or a sequence too
    /// short for its grasp frame; [`Error::NonFinite`] for NaN channels or a degenerate 6D
    /// rotation.
    pub fn new(
        reference: &HoiSequence,
        models: &'a HandModels,
        mesh: &'a ObjectMesh,
        cfg: &ContactConfig,
    ) -> Result<Self> {
        cfg.validate()?;
        if !mesh.is_watertight() {
            return Err(Error::Mesh(
                "is open (not watertight): it has no inside, so penetration is undefined".into(),
            ));
        }
        let radius = mesh
            .vertices()
            .iter()
            .map(|v| f64::from(v.coords.norm()))
            .fold(0.0, f64::max);
        let aabb = {
            let (mut lo, mut hi) = (Vector3::repeat(f64::MAX), Vector3::repeat(f64::MIN));
            for v in mesh.vertices() {
                let v = v.coords.cast::<f64>();
                lo = lo.inf(&v);
                hi = hi.sup(&v);
            }
            (lo, hi)
        };
        let extent = (aabb.1 - aabb.0).min();
        if extent.is_nan() || extent <= 1e-3 {
            return Err(Error::Mesh(format!(
                "is degenerate: its smallest extent is {extent:.2e} m (at least 1 mm needed)"
            )));
        }
        let layout = reference.layout();
        if layout.range(Field::ObjectTranslation).is_none() {
            return Err(Error::Sequence(format!(
                "the {}-D layout has no object pose (a grasp-stage sequence?)",
                layout.dim()
            )));
        }
        let t_g = cfg.grasp_frame;
        let frames = reference.frames();
        if t_g + 1 >= frames || t_g == 0 {
            return Err(Error::Sequence(format!(
                "{frames} frames: the grasp frame {t_g} needs a frame before and after it"
            )));
        }
        let (n_pca, flat) = match layout.mano_convention() {
            ManoConvention::Grab => (24, true),
            ManoConvention::Hot3d => (15, false),
        };
        let n_pca = n_pca.min(layout.pca_len());
        let mut obj = Self {
            models,
            mesh,
            cfg: cfg.clone(),
            layout,
            plan: Plan {
                hands: vec![],
                fingers: vec![],
                grasp_frame: t_g,
                held: t_g..=t_g,
                contact: t_g..=t_g,
                holds_to_end: vec![],
            },
            probes: vec![],
            sampled: vec![],
            carry_ref: vec![],
            anchors: [
                Vector3::zeros(),
                Vector3::x() * radius,
                Vector3::y() * radius,
                Vector3::z() * radius,
            ],
            radius,
            aabb,
            vertices: mesh
                .vertices()
                .iter()
                .map(|v| v.coords.cast::<f64>())
                .collect(),
            up: Vector3::from(cfg.up).normalize(),
            floor: 0.0,
            n_pca,
            flat,
            nv: 6,
        };
        // Which hands hold at t_g: decode both, then keep those touching.
        let both = obj.decode_hands(&channels(reference), &Hand::BOTH)?;
        let g = &both[t_g];
        let mut hands = Vec::new();
        let mut fingers = Vec::new();
        for (i, side) in Hand::BOTH.into_iter().enumerate() {
            let model = models.get(side);
            let pads = model.fingerpad_vertices();
            let all: Vec<usize> = pads.iter().flatten().copied().collect();
            let pos = model.vertex_positions(&g.hands[i], &all)?;
            let mut dist = [f64::INFINITY; 5];
            let mut k = 0;
            for (f, pad) in pads.iter().enumerate() {
                for _ in pad {
                    let (sd, _) = signed_distance(mesh, &g.obj_r, &g.obj_p, &pos[k]);
                    dist[f] = dist[f].min(sd.abs());
                    k += 1;
                }
            }
            if dist.iter().all(|&d| d > cfg.contact_distance) {
                continue;
            }
            let mut touch: Vec<usize> = (0..5)
                .filter(|&f| f == 0 || dist[f] <= cfg.finger_distance)
                .collect();
            if touch.len() < 2 {
                let nearest = (1..5)
                    .min_by(|&a, &b| dist[a].total_cmp(&dist[b]))
                    .unwrap_or(1);
                touch.push(nearest);
            }
            hands.push(side);
            fingers.push(touch);
        }
        let up = obj.up;
        obj.floor = obj.lowest(&both[0]).0;
        let h_g = up.dot(&g.obj_p);
        // Held while lifted, or while moved from where it was grasped and not yet where it
        // ends (a tilt or a turn on the table; a placed object rests at its final pose).
        let last = &both[frames - 1];
        let turn = |a: &Matrix3<f64>, b: &Matrix3<f64>| {
            (((a.transpose() * b).trace() - 1.0) / 2.0)
                .clamp(-1.0, 1.0)
                .acos()
        };
        let moved = |v: &FrameVars, from: &FrameVars| {
            (v.obj_p - from.obj_p).norm() > cfg.hold_lift
                || turn(&v.obj_r, &from.obj_r) > cfg.hold_turn
        };
        let t_end = (t_g..frames)
            .rev()
            .find(|&t| {
                let v = &both[t];
                up.dot(&v.obj_p) - h_g > cfg.hold_lift || (moved(v, g) && moved(v, last))
            })
            .unwrap_or(t_g);
        obj.plan = Plan {
            fingers,
            grasp_frame: t_g,
            held: t_g..=t_end,
            contact: t_g.saturating_sub(cfg.grasp_window)..=t_end,
            holds_to_end: vec![false; hands.len()],
            hands: hands.clone(),
        };
        obj.probes = hands
            .iter()
            .map(|&h| probes(models.get(h), h, cfg))
            .collect();
        obj.nv = hands.len() * (6 + n_pca) + 6;
        let hs = obj.plan.hands.clone();
        obj.sampled = obj.decode_hands(&channels(reference), &hs)?;
        if cfg.hold_reach > 0.0 && t_end + 1 < frames {
            for (i, &side) in hs.iter().enumerate() {
                let p = &obj.probes[i];
                let ids: Vec<usize> = p.tips.iter().map(|&k| p.vertices[k]).collect();
                let mut stays = true;
                for v in &obj.sampled[t_end + 1..] {
                    let pos = models.get(side).vertex_positions(&v.hands[i], &ids)?;
                    let nearest = pos
                        .iter()
                        .map(|q| signed_distance(mesh, &v.obj_r, &v.obj_p, q).0)
                        .fold(f64::INFINITY, f64::min);
                    if nearest > cfg.hold_reach {
                        stays = false;
                        break;
                    }
                }
                if stays {
                    obj.plan.holds_to_end[i] = true;
                }
            }
        }
        let anchors = obj.anchors;
        let gs = &obj.sampled[t_g];
        obj.carry_ref = gs
            .hands
            .iter()
            .map(|h| anchors.map(|a| h.rotation.transpose() * (gs.obj_r * a + gs.obj_p - h.wrist)))
            .collect();
        Ok(obj)
    }

    /// The plan read from the reference.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// Height along `up` of the object's lowest point in frame `v`, and that point relative to
    /// the object's origin, world frame.
    pub(crate) fn lowest(&self, v: &FrameVars) -> (f64, Vector3<f64>) {
        let mut best = (f64::INFINITY, Vector3::zeros());
        for p in &self.vertices {
            let a = v.obj_r * p;
            let h = self.up.dot(&(a + v.obj_p));
            if h < best.0 {
                best = (h, a);
            }
        }
        best
    }

    fn decode_hands(&self, data: &[f64], hands: &[Hand]) -> Result<Vec<FrameVars>> {
        let (n, flat) = (self.n_pca, self.flat);
        let d = self.layout.dim();
        let layout = self.layout;
        data.chunks_exact(d)
            .enumerate()
            .map(|(t, row)| {
                if let Some(k) = row.iter().position(|x| !x.is_finite()) {
                    return Err(Error::NonFinite {
                        frame: t,
                        what: format!("channel {k}"),
                    });
                }
                decode_frame(row, layout, hands, n, flat).ok_or_else(|| Error::NonFinite {
                    frame: t,
                    what: "a 6D rotation (degenerate rows)".into(),
                })
            })
            .collect()
    }

    /// The holding hands' and the object's variables of every frame of `data`
    /// (`frames × dim` channels).
    pub(crate) fn decode_channels(&self, data: &[f64]) -> Result<Vec<FrameVars>> {
        let d = self.layout.dim();
        let frames = self.sampled.len();
        if data.len() != frames * d {
            return Err(Error::Sequence(format!(
                "{} channels, but the objective was built for {frames} frames of {d}-D",
                data.len()
            )));
        }
        let hands = self.plan.hands.clone();
        self.decode_hands(data, &hands)
    }

    pub(crate) fn decode(&self, seq: &HoiSequence) -> Result<Vec<FrameVars>> {
        if seq.layout() != self.layout {
            return Err(Error::Sequence(format!(
                "a {}-D sequence, but the objective was built for {}-D frames",
                seq.dim(),
                self.layout.dim()
            )));
        }
        self.decode_channels(&channels(seq))
    }

    /// Variable offset of holding hand `i` within a frame, and of the object.
    fn hand_offset(&self, i: usize) -> usize {
        i * (6 + self.n_pca)
    }

    pub(crate) fn obj_offset(&self) -> usize {
        self.plan.hands.len() * (6 + self.n_pca)
    }

    /// The residuals at `vars`; with their Jacobian rows when `jac`; rows whose variables are
    /// all `fixed` are left out.
    pub(crate) fn rows(&self, vars: &[FrameVars], jac: bool, fixed: &[bool]) -> Result<Rows> {
        let frames = vars.len();
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .clamp(1, 8);
        let chunk = frames.div_ceil(threads).max(1);
        let parts: Vec<Result<Rows>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..frames)
                .step_by(chunk)
                .map(|start| {
                    s.spawn(move || {
                        let mut rows = Rows::new(jac);
                        for t in start..(start + chunk).min(frames) {
                            if !fixed[t] {
                                self.frame_rows(t, &vars[t], &mut rows)?;
                            }
                        }
                        Ok(rows)
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(Error::Sequence("a worker thread panicked".into())))
                })
                .collect()
        });
        let mut rows = Rows::new(jac);
        for p in parts {
            rows.append(p?);
        }
        self.temporal_rows(vars, fixed, &mut rows);
        Ok(rows)
    }

    /// Penetration, contact and carry rows of frame `t`.
    fn frame_rows(&self, t: usize, v: &FrameVars, rows: &mut Rows) -> Result<()> {
        let w = &self.cfg.weights;
        let nv = self.nv;
        let base = t * nv;
        let oo = base + self.obj_offset();
        let contact_frame = self.plan.contact.contains(&t);
        let rt_obj = v.obj_r.transpose();
        let (lo, hi) = self.aabb;
        let inside_box = |q: &nalgebra::Point3<f64>| {
            let l = rt_obj * (q.coords - v.obj_p);
            (0..3).all(|k| l[k] >= lo[k] - 1e-9 && l[k] <= hi[k] + 1e-9)
        };
        if w.support > 0.0 {
            let (h, a) = self.lowest(v);
            if h < self.floor {
                let d = a.cross(&self.up);
                let e = (0..3).flat_map(|m| {
                    [
                        (oo + m, w.support * self.up[m]),
                        (oo + 3 + m, w.support * d[m]),
                    ]
                });
                rows.push(Term::Support, w.support * (h - self.floor), e);
            }
        }
        for (i, &side) in self.plan.hands.iter().enumerate() {
            let model = self.models.get(side);
            let probes = &self.probes[i];
            let state = &v.hands[i];
            let tip_frame = contact_frame
                || (t > *self.plan.held.end() && self.plan.holds_to_end.get(i) == Some(&true));
            let pos = model.vertex_positions(state, &probes.vertices)?;
            // Signed distances of the probes that matter at this frame.
            let mut sd: Vec<Option<(f64, Vector3<f64>)>> = vec![None; pos.len()];
            for (k, q) in pos.iter().enumerate() {
                let pad = probes.finger[k]
                    .is_some_and(|f| contact_frame && self.plan.fingers[i].contains(&f));
                let tip = tip_frame && w.tip > 0.0 && probes.tips.contains(&k);
                if pad || tip || inside_box(q) {
                    sd[k] = Some(signed_distance(self.mesh, &v.obj_r, &v.obj_p, q));
                }
            }
            // Rows: (probe, term, residual).
            let mut wanted: Vec<(usize, Term, f64, f64)> = Vec::new();
            if w.penetration > 0.0 {
                for (k, s) in sd.iter().enumerate() {
                    if let Some((d, _)) = s
                        && *d < 0.0
                    {
                        wanted.push((k, Term::Penetration, w.penetration * d, w.penetration));
                    }
                }
            }
            if contact_frame && w.contact > 0.0 {
                for &f in &self.plan.fingers[i] {
                    let best = (0..pos.len())
                        .filter(|&k| probes.finger[k] == Some(f))
                        .filter_map(|k| sd[k].map(|(d, _)| (k, d)))
                        .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                    if let Some((k, d)) = best {
                        wanted.push((
                            k,
                            Term::Contact,
                            w.contact * (d - self.cfg.pad_target),
                            w.contact,
                        ));
                    }
                }
            }
            if tip_frame && w.tip > 0.0 {
                let nearest = probes
                    .tips
                    .iter()
                    .filter_map(|&k| sd[k].map(|(d, _)| (k, d)))
                    .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                if let Some((k, d)) = nearest
                    && d > self.cfg.tip_distance
                {
                    wanted.push((k, Term::Tip, w.tip * (d - self.cfg.tip_distance), w.tip));
                }
            }
            if !wanted.is_empty() {
                let ho = base + self.hand_offset(i);
                let jv: Vec<usize> = wanted.iter().map(|x| probes.vertices[x.0]).collect();
                let jac = if rows.jac {
                    Some(model.vertex_jacobian(state, &jv)?)
                } else {
                    None
                };
                for (row, &(k, term, r, weight)) in wanted.iter().enumerate() {
                    let Some((_, grad)) = sd[k] else { continue };
                    let a = pos[k].coords - v.obj_p;
                    let og = grad.cross(&a);
                    let mut e: Vec<(usize, f64)> = Vec::with_capacity(6 + 6 + self.n_pca);
                    if let Some(j) = &jac {
                        for c in 0..j.columns() {
                            let d = (0..3).map(|rr| grad[rr] * j.get(row, rr, c)).sum::<f64>();
                            e.push((ho + c, weight * d));
                        }
                        for c in 0..3 {
                            e.push((oo + c, -weight * grad[c]));
                            e.push((oo + 3 + c, weight * og[c]));
                        }
                    }
                    rows.push(term, r, e);
                }
            }
            // Carry: the object's anchors in this wrist's frame.
            if w.carry > 0.0 && self.plan.held.contains(&t) {
                let ho = base + self.hand_offset(i);
                let rt = state.rotation.transpose();
                for (a, c) in self.anchors.iter().zip(&self.carry_ref[i]) {
                    let ra = v.obj_r * a;
                    let x = ra + v.obj_p;
                    let y = rt * (x - state.wrist);
                    let arm = x - state.wrist;
                    for r in 0..3 {
                        let mut e: Vec<(usize, f64)> = Vec::new();
                        if rows.jac {
                            for m in 0..3 {
                                let mut em = Vector3::zeros();
                                em[m] = 1.0;
                                let dobj = rt * em.cross(&ra);
                                let dwrist = -(rt * em.cross(&arm));
                                e.push((oo + m, w.carry * rt[(r, m)]));
                                e.push((oo + 3 + m, w.carry * dobj[r]));
                                e.push((ho + m, -w.carry * rt[(r, m)]));
                                e.push((ho + 3 + m, w.carry * dwrist[r]));
                            }
                        }
                        rows.push(Term::Carry, w.carry * (y[r] - c[r]), e);
                    }
                }
            }
        }
        Ok(())
    }

    /// The channels the data, smoothness and transition terms see, scaled to metres, each with
    /// its derivative along the frame's variables: `(value, [(variable, derivative)])`.
    fn quantities(&self, v: &FrameVars, out: &mut Vec<Quantity>) {
        out.clear();
        let none = [(usize::MAX, 0.0); 3];
        let rot = |r: &Matrix3<f64>, scale: f64, off: usize, out: &mut Vec<_>| {
            let d: [Matrix3<f64>; 3] = std::array::from_fn(|m| {
                let mut e = Vector3::zeros();
                e[m] = 1.0;
                skew(&e) * r * scale
            });
            for a in 0..3 {
                for b in 0..3 {
                    out.push((
                        scale * r[(a, b)],
                        [
                            (off, d[0][(a, b)]),
                            (off + 1, d[1][(a, b)]),
                            (off + 2, d[2][(a, b)]),
                        ],
                    ));
                }
            }
        };
        for (i, h) in v.hands.iter().enumerate() {
            let ho = self.hand_offset(i);
            for r in 0..3 {
                let mut e = none;
                e[0] = (ho + r, 1.0);
                out.push((h.wrist[r], e));
            }
            rot(&h.rotation, self.cfg.hand_scale, ho + 3, out);
            for (k, &c) in h.pose.iter().enumerate() {
                let mut e = none;
                e[0] = (ho + 6 + k, self.cfg.pca_scale);
                out.push((self.cfg.pca_scale * c, e));
            }
        }
        let oo = self.obj_offset();
        for r in 0..3 {
            let mut e = none;
            e[0] = (oo + r, 1.0);
            out.push((v.obj_p[r], e));
        }
        rot(&v.obj_r, self.radius, oo + 3, out);
    }

    /// Data, jerk and transition rows.
    fn temporal_rows(&self, vars: &[FrameVars], fixed: &[bool], rows: &mut Rows) {
        let w = &self.cfg.weights;
        let nv = self.nv;
        let frames = vars.len();
        let mut q: Vec<Vec<Quantity>> = Vec::with_capacity(frames);
        let mut buf = Vec::new();
        for v in vars {
            self.quantities(v, &mut buf);
            q.push(buf.clone());
        }
        let mut sq = Vec::new();
        for (t, s) in self.sampled.iter().enumerate() {
            if fixed[t] {
                continue;
            }
            self.quantities(s, &mut sq);
            let hand_quantities = q[t].len() - 12;
            for (k, (x, d)) in q[t].iter().enumerate() {
                let wd = if k < hand_quantities {
                    w.data
                } else {
                    w.object_data
                };
                let e = d
                    .iter()
                    .filter(|e| e.0 != usize::MAX)
                    .map(|&(c, g)| (t * nv + c, wd * g));
                rows.push(Term::Data, wd * (x - sq[k].0), e);
            }
        }
        let stencil = |rows: &mut Rows, term: Term, weight: f64, t0: usize, c: &[f64], k: usize| {
            let mut r = 0.0;
            let mut e = Vec::new();
            for (j, &cj) in c.iter().enumerate() {
                let (x, d) = &q[t0 + j][k];
                r += cj * x;
                if rows.jac && !fixed[t0 + j] {
                    e.extend(
                        d.iter()
                            .filter(|e| e.0 != usize::MAX)
                            .map(|&(col, g)| ((t0 + j) * nv + col, weight * cj * g)),
                    );
                }
            }
            rows.push(term, weight * r, e);
        };
        if w.smoothness > 0.0 && frames >= 4 {
            let c = [-1.0, 3.0, -3.0, 1.0];
            for (t0, qt) in q.iter().enumerate().take(frames - 3) {
                if (t0..t0 + 4).all(|t| fixed[t]) {
                    continue;
                }
                for k in 0..qt.len() {
                    stencil(rows, Term::Smoothness, w.smoothness, t0, &c, k);
                }
            }
        }
        let t_g = self.plan.grasp_frame;
        if w.transition > 0.0 && (t_g - 1..=t_g + 1).any(|t| !fixed[t]) {
            // The object's position and rotation, and the holding wrists' positions.
            let nh = self.plan.hands.len();
            let per_hand = 3 + 9 + self.n_pca;
            let mut ks: Vec<usize> = (0..nh)
                .flat_map(|i| i * per_hand..i * per_hand + 3)
                .collect();
            ks.extend(nh * per_hand..nh * per_hand + 12);
            for k in ks {
                stencil(
                    rows,
                    Term::Transition,
                    w.transition,
                    t_g - 1,
                    &[1.0, -2.0, 1.0],
                    k,
                );
            }
        }
    }

    /// The objective and its gradient on the channels of `seq` (module docs; the plan and the
    /// data term's targets are those of the reference this objective was built from).
    ///
    /// # Errors
    /// [`Error::Sequence`] for a sequence of another shape than the reference;
    /// [`Error::NonFinite`] for NaN channels or a degenerate 6D rotation.
    pub fn evaluate(&self, seq: &HoiSequence) -> Result<Evaluation> {
        if seq.layout() != self.layout {
            return Err(Error::Sequence(format!(
                "a {}-D sequence, but the objective was built for {}-D frames",
                seq.dim(),
                self.layout.dim()
            )));
        }
        self.evaluate_channels(&channels(seq))
    }

    /// [`ContactObjective::evaluate`] on `frames × dim` channels in `f64` (what a sampler's
    /// guidance holds, and what central differences check).
    ///
    /// # Errors
    /// As [`ContactObjective::evaluate`].
    pub fn evaluate_channels(&self, data: &[f64]) -> Result<Evaluation> {
        let vars = self.decode_channels(data)?;
        let frames = vars.len();
        let fixed = vec![false; frames];
        let rows = self.rows(&vars, true, &fixed)?;
        // ∂E/∂variables = 2 Jᵀ r.
        let mut gv = vec![0.0; frames * self.nv];
        for (i, &r) in rows.r.iter().enumerate() {
            for &(c, d) in rows.row(i) {
                gv[c] += 2.0 * r * d;
            }
        }
        let d = self.layout.dim();
        let layout = self.layout;
        let mut gradient = vec![0.0; frames * d];
        for t in 0..frames {
            let g = &gv[t * self.nv..(t + 1) * self.nv];
            let out = &mut gradient[t * d..(t + 1) * d];
            let row = &data[t * d..(t + 1) * d];
            let put_rot = |field: Field, gd: &[f64], out: &mut [f64]| {
                let Some(rg) = layout.range(field) else {
                    return;
                };
                let d6: [f64; 6] = std::array::from_fn(|k| row[rg.start + k]);
                if let Some((r, dr)) = rot6d_with_derivative(&d6) {
                    let gdelta = Vector3::new(gd[0], gd[1], gd[2]);
                    for k in 0..6 {
                        out[rg.start + k] = gdelta.dot(&vee(&(dr[k] * r.transpose())));
                    }
                }
            };
            for (i, &side) in self.plan.hands.iter().enumerate() {
                let ho = self.hand_offset(i);
                if let Some(rg) = layout.range(Field::WristPosition(side)) {
                    out[rg].copy_from_slice(&g[ho..ho + 3]);
                }
                put_rot(Field::Orientation(side), &g[ho + 3..ho + 6], out);
                if let Some(rg) = layout.range(Field::PosePca(side)) {
                    let n = self.n_pca;
                    out[rg.start..rg.start + n].copy_from_slice(&g[ho + 6..ho + 6 + n]);
                }
            }
            let oo = self.obj_offset();
            if let Some(rg) = layout.range(Field::ObjectTranslation) {
                out[rg].copy_from_slice(&g[oo..oo + 3]);
            }
            put_rot(Field::ObjectRotation, &g[oo + 3..oo + 6], out);
        }
        Ok(Evaluation {
            terms: rows.costs(),
            gradient,
        })
    }

    /// `vars` moved by `step` (tangent-space retraction); held variables do not move.
    pub(crate) fn retract(&self, vars: &[FrameVars], step: &[f64], out: &mut [FrameVars]) {
        let nv = self.nv;
        for (t, (v, o)) in vars.iter().zip(out.iter_mut()).enumerate() {
            let s = &step[t * nv..(t + 1) * nv];
            o.clone_from(v);
            for (i, h) in o.hands.iter_mut().enumerate() {
                let ho = self.hand_offset(i);
                h.wrist += Vector3::new(s[ho], s[ho + 1], s[ho + 2]);
                h.rotation = expm(&Vector3::new(s[ho + 3], s[ho + 4], s[ho + 5])) * h.rotation;
                for (k, c) in h.pose.iter_mut().enumerate() {
                    *c += s[ho + 6 + k];
                }
            }
            let oo = self.obj_offset();
            o.obj_p += Vector3::new(s[oo], s[oo + 1], s[oo + 2]);
            o.obj_r = expm(&Vector3::new(s[oo + 3], s[oo + 4], s[oo + 5])) * o.obj_r;
        }
    }

    /// Writes `vars` into a copy of `seq`: the holding hands' wrists, orientations and PCA
    /// coefficients, the object pose, and both hands' joint distances recomputed. Frames that
    /// are `fixed` keep their channels bit for bit, and so does the object pose of frame
    /// `object_kept`.
    pub(crate) fn write(
        &self,
        seq: &HoiSequence,
        vars: &[FrameVars],
        fixed: &[bool],
        object_kept: Option<usize>,
    ) -> Result<HoiSequence> {
        use flowhoi_hoi_repr::object_pose::ObjectPose;
        use flowhoi_hoi_repr::rotation::rot6d_from_rotmat;
        use flowhoi_hoi_repr::sdf::{SignMode, joint_distances_into};
        let mut out = seq.clone();
        let mut dist = vec![0.0f32; 21];
        for (t, v) in vars.iter().enumerate() {
            if fixed[t] {
                continue;
            }
            let mut f = out.frame_mut(t)?;
            for (i, &side) in self.plan.hands.iter().enumerate() {
                let h = &v.hands[i];
                f.set_wrist_position(side, h.wrist.cast::<f32>());
                f.set_orientation_6d(side, &rot6d_from_rotmat(&h.rotation.cast::<f32>()));
                let mut pca = f.as_view().pose_pca(side).to_vec();
                for (p, &c) in pca.iter_mut().zip(&h.pose) {
                    *p = c as f32;
                }
                f.set_pose_pca(side, &pca)?;
            }
            let pose = if object_kept == Some(t) {
                f.as_view().object_pose()?
            } else {
                let pose =
                    ObjectPose::from_column_rotation(&v.obj_r.cast::<f32>(), v.obj_p.cast::<f32>());
                f.set_object_pose(&pose)?;
                pose
            };
            if f.as_view()
                .layout()
                .range(Field::JointDistances(Hand::Left))
                .is_some()
            {
                for side in Hand::BOTH {
                    let model = self.models.get(side);
                    let params = model.params_from_frame(&f.as_view(), side);
                    let joints = model.forward(&params)?.joints21;
                    joint_distances_into(self.mesh, &pose, &joints, SignMode::Signed, &mut dist)?;
                    f.set_joint_distances(side, &dist)?;
                }
            }
        }
        if let Some(k) = out.as_slice().iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFinite {
                frame: k / out.dim(),
                what: format!("refined channel {}", k % out.dim()),
            });
        }
        Ok(out)
    }
}

/// One frame's variables from its channels; `None` for a degenerate 6D rotation.
fn decode_frame(
    row: &[f64],
    layout: &FrameLayout,
    hands: &[Hand],
    n_pca: usize,
    flat: bool,
) -> Option<FrameVars> {
    let rot = |f: Field| {
        let rg = layout.range(f)?;
        let d6: [f64; 6] = std::array::from_fn(|k| row[rg.start + k]);
        rot6d_with_derivative(&d6).map(|x| x.0)
    };
    let vec3 = |f: Field| {
        layout
            .range(f)
            .map(|rg| Vector3::new(row[rg.start], row[rg.start + 1], row[rg.start + 2]))
    };
    let mut out_hands = Vec::with_capacity(hands.len());
    for &h in hands {
        let rg = layout.range(Field::PosePca(h))?;
        out_hands.push(HandState {
            wrist: vec3(Field::WristPosition(h))?,
            rotation: rot(Field::Orientation(h))?,
            pose: row[rg.start..rg.start + n_pca].to_vec(),
            pca: true,
            flat_hand_mean: flat,
            betas: [0.0; 10],
        });
    }
    Some(FrameVars {
        hands: out_hands,
        obj_p: vec3(Field::ObjectTranslation)?,
        obj_r: rot(Field::ObjectRotation)?,
    })
}

/// The channels of `seq` in `f64`.
fn channels(seq: &HoiSequence) -> Vec<f64> {
    seq.as_slice().iter().map(|&x| f64::from(x)).collect()
}
