//! Exact derivatives of posed MANO vertices with respect to the variables of a FlowHOI frame:
//! the wrist position, the global orientation and the pose coefficients (forward mode through
//! [`crate::lbs`]: Rodrigues, the kinematic chain, the pose blend shapes and the skinning).
//!
//! The variables are those the 117-D frame stores (paper Sec. IV-A):
//!
//! | columns | variable | perturbation |
//! |---|---|---|
//! | `0..3` | wrist position `p` (MANO joint 0, metres) | `p + δ` |
//! | `3..6` | global orientation `R` | `exp([δ]×) · R` (a rotation about the wrist, in the world frame) |
//! | `6..6 + n` | the `n` pose coefficients (PCA, or 45 axis-angle values) | `c + δ` |
//!
//! A rotation is perturbed in its tangent space rather than through the 6D slots, so a solver
//! can step on it and re-project; the chain rule to the 6D slots is `∂R/∂d6`, which the caller
//! has. Everything is evaluated in `f64`, so central differences of [`HandModel::vertex_jacobian`]'s
//! own positions check it to 1e-7 (`tests`).

use flowhoi_hoi_repr::rotation::{rotmat_from_axis_angle_f64 as rodrigues, skew};
use nalgebra::{Matrix3, Point3, Vector3};

use crate::error::{Error, Result};
use crate::joints::SKELETON_JOINTS;
use crate::lbs::HandPose;
use crate::model::{HandModel, NUM_BETAS, POSE_DIM, POSE_FEATURES};

/// A hand's pose in the variables of a FlowHOI frame, in `f64`.
///
/// # Example
/// ```
/// use flowhoi_mano::{embedded::embedded_hand, jacobian::HandState, lbs::HandPose};
/// let hand = embedded_hand(flowhoi_hoi_repr::Hand::Right);
/// let state = HandState::new(HandPose::Pca(vec![0.2; 24]), true);
/// let j = hand.vertex_jacobian(&state, &[0, 100, 744])?;
/// assert_eq!((j.points.len(), j.columns()), (3, 6 + 24));
/// # Ok::<(), flowhoi_mano::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct HandState {
    /// The wrist (MANO joint 0), metres.
    pub wrist: Vector3<f64>,
    /// The global orientation, a rotation matrix.
    pub rotation: Matrix3<f64>,
    /// The finger articulation: 1 to 45 PCA coefficients, or 45 axis-angle values.
    pub pose: Vec<f64>,
    /// Whether [`HandState::pose`] holds PCA coefficients (`true`) or axis-angle values.
    pub pca: bool,
    /// If `true`, the pose is taken as is (GRAB); if `false`, `hands_mean` is added.
    pub flat_hand_mean: bool,
    /// Shape coefficients (held fixed: no derivative).
    pub betas: [f32; NUM_BETAS],
}

impl HandState {
    /// The wrist at the origin, identity orientation, zero betas; `pose` as [`HandPose`] says.
    pub fn new(pose: HandPose, flat_hand_mean: bool) -> Self {
        let (pose, pca) = match pose {
            HandPose::AxisAngle(p) => (p.iter().map(|&x| f64::from(x)).collect(), false),
            HandPose::Pca(c) => (c.iter().map(|&x| f64::from(x)).collect(), true),
        };
        HandState {
            wrist: Vector3::zeros(),
            rotation: Matrix3::identity(),
            pose,
            pca,
            flat_hand_mean,
            betas: [0.0; NUM_BETAS],
        }
    }

    /// The number of pose coefficients.
    pub fn pose_len(&self) -> usize {
        self.pose.len()
    }
}

/// Positions of selected vertices and their derivatives.
#[derive(Debug, Clone, PartialEq)]
pub struct VertexJacobian {
    /// The selected vertices, posed, world frame, metres.
    pub points: Vec<Point3<f64>>,
    /// Row-major `3 × columns` block per point: `d[k][r * columns + c] = ∂ pointₖ[r] / ∂ varᵢ`.
    pub d: Vec<Vec<f64>>,
    /// `6 + pose_len`.
    columns: usize,
}

impl VertexJacobian {
    /// `6 + n` (wrist, orientation, pose coefficients).
    pub fn columns(&self) -> usize {
        self.columns
    }

    /// `∂ pointₖ[r] / ∂ var_c`.
    pub fn get(&self, k: usize, r: usize, c: usize) -> f64 {
        self.d[k][r * self.columns + c]
    }
}

/// `∂R/∂wᵢ` of `R = exp([w]×)` (Gallego & Yezzi 2015, Eq. 9):
/// `(wᵢ[w]× + [w × (I − R)eᵢ]×) R / |w|²`; near zero its first-order series.
fn rodrigues_derivatives(w: &Vector3<f64>, r: &Matrix3<f64>) -> [Matrix3<f64>; 3] {
    let theta2 = w.norm_squared();
    let wx = skew(w);
    std::array::from_fn(|i| {
        let mut e = Vector3::zeros();
        e[i] = 1.0;
        if theta2 < 1e-8 {
            let ex = skew(&e);
            ex + (ex * wx + wx * ex) * 0.5
        } else {
            let v = w.cross(&((Matrix3::identity() - r) * e));
            (wx * w[i] + skew(&v)) * r / theta2
        }
    })
}

impl HandModel {
    /// Posed positions of `vertices` and their exact derivatives with respect to the frame's
    /// variables (module docs).
    ///
    /// Cost: `O(n · (16 + |vertices| · 135))` for `n` pose coefficients, so a solver asks for
    /// the vertices it needs (fingerpads, those near the object), not all 778.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for a PCA pose with 0 or more than 45 coefficients;
    /// [`Error::InvalidValue`] for a vertex index past the mesh or a non-finite input.
    pub fn vertex_jacobian(&self, state: &HandState, vertices: &[usize]) -> Result<VertexJacobian> {
        self.evaluate_state(state, vertices, true)
    }

    /// Posed positions of `vertices` in `f64`, the same values as
    /// [`HandModel::vertex_jacobian`]'s points, without the derivatives.
    ///
    /// # Errors
    /// As [`HandModel::vertex_jacobian`].
    pub fn vertex_positions(
        &self,
        state: &HandState,
        vertices: &[usize],
    ) -> Result<Vec<Point3<f64>>> {
        Ok(self.evaluate_state(state, vertices, false)?.points)
    }

    fn evaluate_state(
        &self,
        state: &HandState,
        vertices: &[usize],
        derivatives: bool,
    ) -> Result<VertexJacobian> {
        let nv = self.num_vertices();
        if let Some(&bad) = vertices.iter().find(|&&v| v >= nv) {
            return Err(Error::InvalidValue {
                what: "vertex index".into(),
                reason: format!("{bad} is past the mesh's {nv} vertices"),
            });
        }
        let finite = state.wrist.iter().all(|x| x.is_finite())
            && state.rotation.iter().all(|x| x.is_finite())
            && state.betas.iter().all(|x| x.is_finite())
            && state.pose.iter().all(|x| x.is_finite());
        if !finite {
            return Err(Error::InvalidValue {
                what: "hand state".into(),
                reason: "a wrist, rotation, pose or shape value is NaN or infinite".into(),
            });
        }
        let n = state.pose_len();
        if (state.pca && (n == 0 || n > POSE_DIM)) || (!state.pca && n != POSE_DIM) {
            return Err(Error::ShapeMismatch {
                what: if state.pca {
                    "PCA hand pose".into()
                } else {
                    "axis-angle hand pose".into()
                },
                expected: if state.pca {
                    "1 to 45 coefficients".into()
                } else {
                    "45 values".into()
                },
                got: n.to_string(),
            });
        }
        // The 45-D articulation and its derivative along each coefficient.
        let mut theta = [0.0f64; POSE_DIM];
        let mut dtheta = vec![[0.0f64; POSE_DIM]; n];
        if state.pca {
            for (k, &ck) in state.pose.iter().enumerate() {
                let row = &self.hands_components[k * POSE_DIM..(k + 1) * POSE_DIM];
                for (i, &r) in row.iter().enumerate() {
                    theta[i] += ck * f64::from(r);
                    dtheta[k][i] = f64::from(r);
                }
            }
        } else {
            for (i, (t, &x)) in theta.iter_mut().zip(&state.pose).enumerate() {
                *t = x;
                dtheta[i][i] = 1.0;
            }
        }
        if !state.flat_hand_mean {
            for (t, &m) in theta.iter_mut().zip(&self.hands_mean) {
                *t += f64::from(m);
            }
        }
        let shaped = self.shaped(&state.betas);
        let jr = &shaped.joints;
        // Directions differentiated along (none for positions only).
        let nd = if derivatives { n } else { 0 };

        // Joint rotations, their axis-angle derivatives, pose features.
        let mut rots = [Matrix3::<f64>::identity(); SKELETON_JOINTS];
        let mut drot = [[Matrix3::<f64>::zeros(); 3]; SKELETON_JOINTS];
        rots[0] = state.rotation;
        for j in 1..SKELETON_JOINTS {
            let w = Vector3::new(theta[3 * j - 3], theta[3 * j - 2], theta[3 * j - 1]);
            rots[j] = rodrigues(&w);
            drot[j] = rodrigues_derivatives(&w, &rots[j]);
        }
        let mut features = [0.0f64; POSE_FEATURES];
        for j in 1..SKELETON_JOINTS {
            for r in 0..3 {
                for c in 0..3 {
                    let id = if r == c { 1.0 } else { 0.0 };
                    features[(j - 1) * 9 + r * 3 + c] = rots[j][(r, c)] - id;
                }
            }
        }
        // The chain and its derivative along each coefficient.
        let (g_rot, g_t) = self.chain(&rots, jr);
        let transl = state.wrist - g_t[0];
        // Per direction: skinning transform derivatives (rotation, translation).
        let mut da =
            vec![[(Matrix3::<f64>::zeros(), Vector3::<f64>::zeros()); SKELETON_JOINTS]; nd];
        for k in 0..nd {
            let mut dg = [Matrix3::<f64>::zeros(); SKELETON_JOINTS];
            let mut dt = [Vector3::<f64>::zeros(); SKELETON_JOINTS];
            for j in 0..SKELETON_JOINTS {
                let dr = if j == 0 {
                    Matrix3::zeros()
                } else {
                    let d = &dtheta[k][3 * j - 3..3 * j];
                    drot[j][0] * d[0] + drot[j][1] * d[1] + drot[j][2] * d[2]
                };
                match self.parents[j] {
                    None => {}
                    Some(p) => {
                        dg[j] = dg[p] * rots[j] + g_rot[p] * dr;
                        dt[j] = dg[p] * (jr[j] - jr[p]) + dt[p];
                    }
                }
                da[k][j] = (dg[j], dt[j] - dg[j] * jr[j]);
            }
        }
        let columns = 6 + n;
        let mut points = Vec::with_capacity(vertices.len());
        let mut d = Vec::with_capacity(if derivatives { vertices.len() } else { 0 });
        for &v in vertices {
            // Posed rest vertex and its derivative along each coefficient.
            let mut vp = Vector3::new(
                f64::from(shaped.v_shaped[3 * v]),
                f64::from(shaped.v_shaped[3 * v + 1]),
                f64::from(shaped.v_shaped[3 * v + 2]),
            );
            let mut dir = [Vector3::<f64>::zeros(); POSE_FEATURES];
            let rows = &self.posedirs[3 * v * POSE_FEATURES..3 * (v + 1) * POSE_FEATURES];
            let (px, rest) = rows.split_at(POSE_FEATURES);
            let (py, pz) = rest.split_at(POSE_FEATURES);
            for (f, d) in dir.iter_mut().enumerate() {
                *d = Vector3::new(f64::from(px[f]), f64::from(py[f]), f64::from(pz[f]));
                vp += *d * features[f];
            }
            // The blend shapes' derivative along each axis-angle value, through the 9 features
            // of its joint, then along each coefficient: 45 · 9 + 45 · n products instead of
            // 135 · n.
            let mut dvp = vec![Vector3::<f64>::zeros(); nd];
            if derivatives {
                let mut q = [Vector3::<f64>::zeros(); POSE_DIM];
                for j in 1..SKELETON_JOINTS {
                    let dirs = &dir[(j - 1) * 9..j * 9];
                    for a in 0..3 {
                        let dr = &drot[j][a];
                        let mut acc = Vector3::zeros();
                        for r in 0..3 {
                            for c in 0..3 {
                                acc += dirs[r * 3 + c] * dr[(r, c)];
                            }
                        }
                        q[3 * (j - 1) + a] = acc;
                    }
                }
                for (dv, dt) in dvp.iter_mut().zip(&dtheta) {
                    for (qi, &ti) in q.iter().zip(dt) {
                        if ti != 0.0 {
                            *dv += qi * ti;
                        }
                    }
                }
            }
            let mut m_rot = Matrix3::<f64>::zeros();
            let mut m_t = Vector3::<f64>::zeros();
            for &(j, w) in &self.weights_sparse[v] {
                let (j, w) = (j as usize, f64::from(w));
                m_rot += g_rot[j] * w;
                m_t += (g_t[j] - g_rot[j] * jr[j]) * w;
            }
            let p = m_rot * vp + m_t + transl;
            points.push(Point3::from(p));
            if !derivatives {
                continue;
            }
            let mut block = vec![0.0; 3 * columns];
            let arm = p - state.wrist;
            for r in 0..3 {
                block[r * columns + r] = 1.0;
            }
            for c in 0..3 {
                let mut e = Vector3::zeros();
                e[c] = 1.0;
                let col = e.cross(&arm);
                for r in 0..3 {
                    block[r * columns + 3 + c] = col[r];
                }
            }
            for k in 0..n {
                let mut dm_rot = Matrix3::<f64>::zeros();
                let mut dm_t = Vector3::<f64>::zeros();
                for &(j, w) in &self.weights_sparse[v] {
                    let (j, w) = (j as usize, f64::from(w));
                    dm_rot += da[k][j].0 * w;
                    dm_t += da[k][j].1 * w;
                }
                let col = dm_rot * vp + dm_t + m_rot * dvp[k];
                for r in 0..3 {
                    block[r * columns + 6 + k] = col[r];
                }
            }
            d.push(block);
        }
        Ok(VertexJacobian { points, d, columns })
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::embedded::embedded_hand;
    use crate::lbs::HandParams;
    use flowhoi_hoi_repr::Hand;
    use flowhoi_hoi_repr::rotation::axis_angle_from_rotmat;

    fn state(side_seed: usize) -> HandState {
        let coeffs: Vec<f32> = (0..24)
            .map(|k| ((k * 7 + side_seed) as f32 * 0.37).sin() * 0.8)
            .collect();
        let mut s = HandState::new(HandPose::Pca(coeffs), side_seed.is_multiple_of(2));
        s.wrist = Vector3::new(0.1, -0.2, 0.8);
        s.rotation = rodrigues(&Vector3::new(0.4, -1.1, 0.7));
        s
    }

    const VERTS: [usize; 6] = [0, 45, 320, 444, 600, 777];

    #[test]
    fn positions_match_the_forward_pass() {
        for side in Hand::BOTH {
            let hand = embedded_hand(side);
            let s = state(3);
            let j = hand.vertex_jacobian(&s, &VERTS).unwrap();
            let c: Vec<f32> = s.pose.iter().map(|&x| x as f32).collect();
            let orient = axis_angle_from_rotmat(&s.rotation.cast::<f32>());
            let params = HandParams::new(HandPose::Pca(c))
                .flat_hand_mean(s.flat_hand_mean)
                .global_orient(orient)
                .transl(s.wrist.cast::<f32>() - hand.rest_wrist());
            let out = hand.forward(&params).unwrap();
            for (k, &v) in VERTS.iter().enumerate() {
                let err = (j.points[k].cast::<f32>() - out.vertices[v]).norm();
                assert!(err < 2e-6, "{side:?} vertex {v}: {err}");
            }
        }
    }

    fn positions(hand: &HandModel, s: &HandState) -> Vec<Point3<f64>> {
        let p = hand.vertex_positions(s, &VERTS).unwrap();
        assert_eq!(p, hand.vertex_jacobian(s, &VERTS).unwrap().points);
        p
    }

    #[test]
    fn derivatives_match_central_differences() {
        for (side, seed) in [(Hand::Right, 3), (Hand::Left, 4)] {
            let hand = embedded_hand(side);
            let s = state(seed);
            let j = hand.vertex_jacobian(&s, &VERTS).unwrap();
            let h = 1e-5;
            let mut worst: f64 = 0.0;
            for c in 0..j.columns() {
                let perturb = |sign: f64| {
                    let mut t = s.clone();
                    if c < 3 {
                        t.wrist[c] += sign * h;
                    } else if c >= 6 {
                        t.pose[c - 6] += sign * h;
                    } else {
                        let mut e = Vector3::zeros();
                        e[c - 3] = sign * h;
                        t.rotation = rodrigues(&e) * t.rotation;
                    }
                    positions(hand, &t)
                };
                let (a, b) = (perturb(1.0), perturb(-1.0));
                for k in 0..VERTS.len() {
                    for r in 0..3 {
                        let fd = (a[k][r] - b[k][r]) / (2.0 * h);
                        worst = worst.max((fd - j.get(k, r, c)).abs());
                    }
                }
            }
            assert!(worst < 1e-7, "{side:?}: {worst}");
        }
    }

    /// The pose columns, in f64: the same state with an axis-angle pose, whose 45 values are
    /// the PCA expansion, differentiated along each of the 45 directions; the PCA columns are
    /// then `components · ∂/∂θ`.
    #[test]
    fn pose_derivatives_match_central_differences() {
        let hand = embedded_hand(Hand::Right);
        let s = state(5);
        let c = s.pose.clone();
        let mut aa = [0.0f64; POSE_DIM];
        for (k, &ck) in c.iter().enumerate() {
            for i in 0..POSE_DIM {
                aa[i] += ck * f64::from(hand.hands_components[k * POSE_DIM + i]);
            }
        }
        let mut t = s.clone();
        t.pose = aa.to_vec();
        t.pca = false;
        let jpca = hand.vertex_jacobian(&s, &VERTS).unwrap();
        let jaa = hand.vertex_jacobian(&t, &VERTS).unwrap();
        // Chain rule: the PCA columns from the axis-angle ones.
        for k in 0..VERTS.len() {
            for r in 0..3 {
                for (ci, _) in c.iter().enumerate() {
                    let want: f64 = (0..POSE_DIM)
                        .map(|i| {
                            f64::from(hand.hands_components[ci * POSE_DIM + i])
                                * jaa.get(k, r, 6 + i)
                        })
                        .sum();
                    let got = jpca.get(k, r, 6 + ci);
                    assert!((want - got).abs() < 1e-10, "{want} {got}");
                }
            }
        }
        // The axis-angle columns by central differences on an f64 evaluation of the chain.
        let h = 1e-4;
        let mut worst: f64 = 0.0;
        let mut scale: f64 = 0.0;
        for i in 0..POSE_DIM {
            let eval = |sign: f64| {
                let mut theta: Vec<f64> = aa.to_vec();
                theta[i] += sign * h;
                if !t.flat_hand_mean {
                    for (x, &m) in theta.iter_mut().zip(&hand.hands_mean) {
                        *x += f64::from(m);
                    }
                }
                reference_positions(hand, &t, &theta)
            };
            let (a, b) = (eval(1.0), eval(-1.0));
            for k in 0..VERTS.len() {
                for r in 0..3 {
                    let fd = (a[k][r] - b[k][r]) / (2.0 * h);
                    worst = worst.max((fd - jaa.get(k, r, 6 + i)).abs());
                    scale = scale.max(fd.abs());
                }
            }
        }
        assert!(worst < 1e-6 * scale.max(1e-3), "{worst} of {scale}");
    }

    /// An independent f64 forward pass (rotations by matrix exponential series, no shared code
    /// with the Jacobian beyond the model's arrays).
    fn reference_positions(hand: &HandModel, s: &HandState, theta: &[f64]) -> Vec<Point3<f64>> {
        let expm = |w: Vector3<f64>| {
            let k = skew(&w);
            let mut term = Matrix3::identity();
            let mut sum = Matrix3::identity();
            for n in 1..30 {
                term = term * k / n as f64;
                sum += term;
            }
            sum
        };
        let shaped = hand.shaped(&s.betas);
        let jr = shaped.joints;
        let mut rots = [Matrix3::<f64>::identity(); SKELETON_JOINTS];
        rots[0] = s.rotation;
        for j in 1..SKELETON_JOINTS {
            rots[j] = expm(Vector3::new(
                theta[3 * j - 3],
                theta[3 * j - 2],
                theta[3 * j - 1],
            ));
        }
        let mut g = [Matrix3::<f64>::identity(); SKELETON_JOINTS];
        let mut t = [Vector3::<f64>::zeros(); SKELETON_JOINTS];
        for j in 0..SKELETON_JOINTS {
            match hand.parents[j] {
                None => {
                    g[j] = rots[j];
                    t[j] = jr[j];
                }
                Some(p) => {
                    g[j] = g[p] * rots[j];
                    t[j] = g[p] * (jr[j] - jr[p]) + t[p];
                }
            }
        }
        let n3 = hand.v_template.len();
        VERTS
            .iter()
            .map(|&v| {
                let mut vp = Vector3::new(
                    f64::from(shaped.v_shaped[3 * v]),
                    f64::from(shaped.v_shaped[3 * v + 1]),
                    f64::from(shaped.v_shaped[3 * v + 2]),
                );
                for j in 1..SKELETON_JOINTS {
                    for r in 0..3 {
                        for c in 0..3 {
                            let f = (j - 1) * 9 + r * 3 + c;
                            let x = rots[j][(r, c)] - if r == c { 1.0 } else { 0.0 };
                            for a in 0..3 {
                                vp[a] += f64::from(hand.posedirs_t[f * n3 + 3 * v + a]) * x;
                            }
                        }
                    }
                }
                let mut p = Vector3::zeros();
                for &(j, w) in &hand.weights_sparse[v] {
                    let j = j as usize;
                    p += (g[j] * (vp - jr[j]) + t[j]) * f64::from(w);
                }
                Point3::from(p + s.wrist - t[0])
            })
            .collect()
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let hand = embedded_hand(Hand::Right);
        let s = state(1);
        assert!(hand.vertex_jacobian(&s, &[778]).is_err());
        let mut t = s.clone();
        t.wrist.x = f64::NAN;
        assert!(hand.vertex_jacobian(&t, &[0]).is_err());
        t = s.clone();
        t.pose = vec![];
        assert!(hand.vertex_jacobian(&t, &[0]).is_err());
    }
}
