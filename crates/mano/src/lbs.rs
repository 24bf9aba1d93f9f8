//! MANO forward kinematics: linear blend skinning with shape and pose blend shapes
//! (Romero et al. 2017, Eq. 1–4; the smplx `lbs` order of operations).
//!
//! 1. `v_shaped = v_template + shapedirs · β`, `J = J_regressor · v_shaped`;
//! 2. `pose = [global_orient | hand_pose + (hands_mean unless flat_hand_mean)]`, where a PCA
//!    hand pose is `coeffs · hands_components[:n]`;
//! 3. `v_posed = v_shaped + posedirs · vec(R_1..15 − I)`;
//! 4. rigid transforms down the kinematic tree, then `v = Σ_j w_j A_j v_posed`;
//! 5. `+ transl` on vertices and joints.
//!
//! Rotations and the kinematic chain are evaluated in `f64`; the large per-vertex products in
//! `f32`, which keeps results within 1e-6 m of a float64 reference.

use flowhoi_hoi_repr::rotation::rotmat_from_axis_angle_f64 as rodrigues;
use nalgebra::{Matrix3, Point3, Vector3};

use crate::error::{Error, Result, check_finite};
use crate::joints::{
    JOINTS_WITH_TIPS, OPENPOSE_FROM_MANO, SKELETON_JOINTS, WRIST_RING, tip_vertices,
};
use crate::model::{HandModel, NUM_BETAS, POSE_DIM, POSE_FEATURES};

/// The articulation of the 15 finger joints.
///
/// # Example
/// ```
/// use flowhoi_mano::{HandParams, HandPose, embedded::embedded_hand};
/// let hand = embedded_hand(flowhoi_hoi_repr::Hand::Right);
/// // 45 PCA coefficients are the axis-angle pose `coeffs · components`.
/// let coeffs: Vec<f32> = (0..45).map(|k| (k as f32 * 0.1).sin()).collect();
/// let mut aa = [0.0f32; 45];
/// for (k, c) in coeffs.iter().enumerate() {
///     for i in 0..45 {
///         aa[i] += c * hand.hands_components()[k * 45 + i];
///     }
/// }
/// let a = hand.forward(&HandParams::new(HandPose::Pca(coeffs)))?;
/// let b = hand.forward(&HandParams::new(HandPose::AxisAngle(aa)))?;
/// assert!((a.vertices[300] - b.vertices[300]).norm() < 1e-6);
/// # Ok::<(), flowhoi_mano::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub enum HandPose {
    /// 45 axis-angle values (15 joints × 3), radians.
    AxisAngle([f32; POSE_DIM]),
    /// `n ≤ 45` PCA coefficients (24 for GRAB, 15 for HOT3D): `pose = coeffs · components[:n]`.
    Pca(Vec<f32>),
}

/// The inputs of one forward pass.
///
/// # Example
/// ```
/// use flowhoi_mano::lbs::{HandParams, HandPose};
/// let p = HandParams::new(HandPose::Pca(vec![0.0; 24]))
///     .flat_hand_mean(true)
///     .transl([0.0, 0.0, 0.5].into());
/// assert!(p.flat_hand_mean);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct HandParams {
    /// Shape coefficients.
    pub betas: [f32; NUM_BETAS],
    /// Finger articulation.
    pub pose: HandPose,
    /// If `true`, the pose is taken as is (GRAB); if `false`, `hands_mean` is added (HOT3D and
    /// the MANO default).
    pub flat_hand_mean: bool,
    /// Root rotation, axis-angle, radians.
    pub global_orient: Vector3<f32>,
    /// Root translation, metres (MANO's `transl`: added after skinning).
    pub transl: Vector3<f32>,
}

impl HandParams {
    /// Zero shape, identity orientation, zero translation, `flat_hand_mean = false`.
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{HandParams, HandPose};
    /// let p = HandParams::new(HandPose::AxisAngle([0.0; 45]))
    ///     .betas([0.5; 10])
    ///     .global_orient([0.0, 0.0, 1.0].into())
    ///     .transl([0.1, 0.0, 0.0].into());
    /// assert_eq!((p.betas[0], p.global_orient.z, p.transl.x), (0.5, 1.0, 0.1));
    /// ```
    pub fn new(pose: HandPose) -> Self {
        HandParams {
            betas: [0.0; NUM_BETAS],
            pose,
            flat_hand_mean: false,
            global_orient: Vector3::zeros(),
            transl: Vector3::zeros(),
        }
    }

    /// Sets the shape.
    pub fn betas(mut self, betas: [f32; NUM_BETAS]) -> Self {
        self.betas = betas;
        self
    }

    /// Sets `flat_hand_mean`.
    pub fn flat_hand_mean(mut self, flat: bool) -> Self {
        self.flat_hand_mean = flat;
        self
    }

    /// Sets the root rotation (axis-angle).
    pub fn global_orient(mut self, global_orient: Vector3<f32>) -> Self {
        self.global_orient = global_orient;
        self
    }

    /// Sets the root translation.
    pub fn transl(mut self, transl: Vector3<f32>) -> Self {
        self.transl = transl;
        self
    }
}

/// The outputs of one forward pass, metres.
///
/// # Example
/// ```
/// use flowhoi_mano::{HandParams, HandPose, embedded::embedded_hand, joints::RIGHT_TIP_VERTICES};
/// let out = embedded_hand(flowhoi_hoi_repr::Hand::Right).forward(&HandParams::new(HandPose::Pca(vec![0.0; 15])))?;
/// // OpenPose joint 4 is the thumb tip, a mesh vertex.
/// assert_eq!(out.joints21[4], out.vertices[RIGHT_TIP_VERTICES[0]]);
/// # Ok::<(), flowhoi_mano::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct HandOutput {
    /// Posed vertices, `V`.
    pub vertices: Vec<Point3<f32>>,
    /// The 16 skeleton joints, MANO order.
    pub joints: Vec<Point3<f32>>,
    /// The 21 joints with fingertips, manopth / OpenPose order.
    pub joints21: Vec<Point3<f32>>,
}

impl HandOutput {
    /// The watertight mesh: the vertices plus the wrist barycentre, and the faces plus the 16
    /// cap triangles (for volume-based metrics).
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{embedded::embedded_hand, lbs::{HandParams, HandPose}};
    /// use flowhoi_hoi_repr::{Hand, mesh::edge_defects};
    /// let hand = embedded_hand(Hand::Left);
    /// let out = hand.forward(&HandParams::new(HandPose::Pca(vec![0.5; 24])))?;
    /// let (v, f) = out.closed_mesh(&hand);
    /// assert_eq!(v.len(), 779);
    /// assert!(edge_defects(&f).is_empty());
    /// # Ok::<(), flowhoi_mano::Error>(())
    /// ```
    pub fn closed_mesh(&self, model: &HandModel) -> (Vec<Point3<f32>>, Vec<[u32; 3]>) {
        let centre = WRIST_RING
            .iter()
            .fold(Vector3::zeros(), |acc, &i| acc + self.vertices[i].coords)
            / WRIST_RING.len() as f32;
        let mut v = self.vertices.clone();
        v.push(Point3::from(centre));
        let mut f = model.faces.clone();
        f.extend_from_slice(&model.cap_faces);
        (v, f)
    }
}

/// Per-frame rotations and pose features.
#[derive(Debug, Clone)]
struct Posed {
    rots: [Matrix3<f64>; SKELETON_JOINTS],
    features: [f32; POSE_FEATURES],
}

/// `v += Σ_k c_k · rows_k`, one pass over `v` for nine blend shapes.
fn blend9(rows: &[&[f32]; 9], c: &[f32; 9], v: &mut [f32]) {
    let n = v.len();
    let r: [&[f32]; 9] = std::array::from_fn(|k| &rows[k][..n]);
    for i in 0..n {
        v[i] += c[0] * r[0][i]
            + c[1] * r[1][i]
            + c[2] * r[2][i]
            + c[3] * r[3][i]
            + c[4] * r[4][i]
            + c[5] * r[5][i]
            + c[6] * r[6][i]
            + c[7] * r[7][i]
            + c[8] * r[8][i];
    }
}

/// Frames per tile in batched forward passes (pose blend shapes are reused across a tile).
const TILE: usize = 8;

/// The shaped rest mesh and its joints, which depend on the betas only.
#[derive(Debug, Clone)]
pub(crate) struct Shaped {
    pub(crate) betas: [f32; NUM_BETAS],
    pub(crate) v_shaped: Vec<f32>,
    pub(crate) joints: [Vector3<f64>; SKELETON_JOINTS],
}

impl HandModel {
    pub(crate) fn shaped(&self, betas: &[f32; NUM_BETAS]) -> Shaped {
        let mut v_shaped = self.v_template.clone();
        let n3 = v_shaped.len();
        for (b, &beta) in betas.iter().enumerate() {
            if beta != 0.0 {
                let dirs = &self.shapedirs_t[b * n3..(b + 1) * n3];
                for (v, d) in v_shaped.iter_mut().zip(dirs) {
                    *v += beta * d;
                }
            }
        }
        let mut joints = [Vector3::zeros(); SKELETON_JOINTS];
        for (j, row) in self.j_regressor.iter().enumerate() {
            for &(i, w) in row {
                let i = i as usize * 3;
                joints[j] += Vector3::new(v_shaped[i], v_shaped[i + 1], v_shaped[i + 2])
                    .cast::<f64>()
                    * f64::from(w);
            }
        }
        Shaped {
            betas: *betas,
            v_shaped,
            joints,
        }
    }

    /// The 45-D articulation that `params` describes (PCA expanded, mean added unless flat).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] for more than 45 or zero PCA coefficients.
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{embedded::embedded_hand, lbs::{HandParams, HandPose}};
    /// let hand = embedded_hand(flowhoi_hoi_repr::Hand::Right);
    /// let flat = HandParams::new(HandPose::AxisAngle([0.0; 45])).flat_hand_mean(true);
    /// assert_eq!(hand.full_hand_pose(&flat)?, [0.0; 45]);
    /// let mean = hand.full_hand_pose(&flat.flat_hand_mean(false))?;
    /// assert_eq!(&mean[..], hand.hands_mean());
    /// # Ok::<(), flowhoi_mano::Error>(())
    /// ```
    pub fn full_hand_pose(&self, params: &HandParams) -> Result<[f32; POSE_DIM]> {
        let mut pose = match &params.pose {
            HandPose::AxisAngle(p) => *p,
            HandPose::Pca(c) => {
                if c.is_empty() || c.len() > POSE_DIM {
                    return Err(Error::ShapeMismatch {
                        what: "PCA hand pose".into(),
                        expected: "1 to 45 coefficients".into(),
                        got: c.len().to_string(),
                    });
                }
                let mut p = [0.0f32; POSE_DIM];
                for (k, &ck) in c.iter().enumerate() {
                    let row = &self.hands_components[k * POSE_DIM..(k + 1) * POSE_DIM];
                    for (pi, r) in p.iter_mut().zip(row) {
                        *pi += ck * r;
                    }
                }
                p
            }
        };
        if !params.flat_hand_mean {
            for (p, m) in pose.iter_mut().zip(&self.hands_mean) {
                *p += m;
            }
        }
        Ok(pose)
    }

    fn check_params(params: &HandParams) -> Result<()> {
        check_finite("betas", &params.betas)?;
        check_finite("global_orient", params.global_orient.as_slice())?;
        check_finite("transl", params.transl.as_slice())?;
        match &params.pose {
            HandPose::AxisAngle(p) => check_finite("hand pose", p),
            HandPose::Pca(c) => check_finite("PCA hand pose", c),
        }
    }

    /// Joint rotations (root first) and the 135 pose features `vec(R_1..15 − I)`.
    fn pose_stage(&self, params: &HandParams) -> Result<Posed> {
        let pose = self.full_hand_pose(params)?;
        let mut rots = [Matrix3::<f64>::identity(); SKELETON_JOINTS];
        rots[0] = rodrigues(&params.global_orient.cast::<f64>());
        for j in 1..SKELETON_JOINTS {
            let w = Vector3::new(pose[3 * j - 3], pose[3 * j - 2], pose[3 * j - 1]).cast::<f64>();
            rots[j] = rodrigues(&w);
        }
        let mut features = [0.0f32; POSE_FEATURES];
        for j in 1..SKELETON_JOINTS {
            let d = rots[j] - Matrix3::identity();
            for r in 0..3 {
                for c in 0..3 {
                    features[(j - 1) * 9 + r * 3 + c] = d[(r, c)] as f32;
                }
            }
        }
        Ok(Posed { rots, features })
    }

    /// Adds the pose blend shapes of several frames to their shaped vertices, joint by joint, so
    /// that each joint's 9 blend shapes (84 KB for MANO) are read from memory once per tile of
    /// frames instead of once per frame.
    fn add_pose_blend(&self, posed: &[Posed], v_posed: &mut [Vec<f32>]) {
        let n3 = self.v_template.len();
        for j in 0..SKELETON_JOINTS - 1 {
            let rows: [&[f32]; 9] = std::array::from_fn(|k| {
                let f = j * 9 + k;
                &self.posedirs_t[f * n3..(f + 1) * n3]
            });
            for (p, v) in posed.iter().zip(v_posed.iter_mut()) {
                let c: [f32; 9] = std::array::from_fn(|k| p.features[j * 9 + k]);
                if c.iter().all(|&x| x == 0.0) {
                    continue;
                }
                blend9(&rows, &c, &mut v[..n3]);
            }
        }
    }

    fn forward_shaped(&self, shaped: &Shaped, params: &HandParams) -> Result<HandOutput> {
        let posed = self.pose_stage(params)?;
        let mut v_posed = shaped.v_shaped.clone();
        self.add_pose_blend(
            std::slice::from_ref(&posed),
            std::slice::from_mut(&mut v_posed),
        );
        Ok(self.skin(shaped, &posed, &v_posed, params))
    }

    /// Rigid transforms down the tree: each joint's world rotation `G_j` and position `t_j`
    /// from the joint rotations and the rest joints.
    pub(crate) fn chain(
        &self,
        rots: &[Matrix3<f64>; SKELETON_JOINTS],
        joints: &[Vector3<f64>; SKELETON_JOINTS],
    ) -> (
        [Matrix3<f64>; SKELETON_JOINTS],
        [Vector3<f64>; SKELETON_JOINTS],
    ) {
        let mut g_rot = [Matrix3::<f64>::identity(); SKELETON_JOINTS];
        let mut g_t = [Vector3::<f64>::zeros(); SKELETON_JOINTS];
        for j in 0..SKELETON_JOINTS {
            match self.parents[j] {
                None => {
                    g_rot[j] = rots[j];
                    g_t[j] = joints[j];
                }
                Some(p) => {
                    g_rot[j] = g_rot[p] * rots[j];
                    g_t[j] = g_rot[p] * (joints[j] - joints[p]) + g_t[p];
                }
            }
        }
        (g_rot, g_t)
    }

    fn skin(
        &self,
        shaped: &Shaped,
        posed: &Posed,
        v_posed: &[f32],
        params: &HandParams,
    ) -> HandOutput {
        let rots = &posed.rots;
        let (g_rot, g_t) = self.chain(rots, &shaped.joints);
        // Skinning transforms A_j = [G_j | t_j − G_j J_j], in f32.
        let mut a = [[0.0f32; 12]; SKELETON_JOINTS];
        for j in 0..SKELETON_JOINTS {
            let t = g_t[j] - g_rot[j] * shaped.joints[j];
            for r in 0..3 {
                for c in 0..3 {
                    a[j][r * 4 + c] = g_rot[j][(r, c)] as f32;
                }
                a[j][r * 4 + 3] = t[r] as f32;
            }
        }
        let transl = params.transl;
        let vertices = v_posed
            .chunks_exact(3)
            .zip(&self.weights_sparse)
            .map(|(p, ws)| {
                let mut m = [0.0f32; 12];
                for &(j, w) in ws {
                    for (mi, ai) in m.iter_mut().zip(&a[j as usize]) {
                        *mi += w * ai;
                    }
                }
                Point3::new(
                    m[0] * p[0] + m[1] * p[1] + m[2] * p[2] + m[3] + transl.x,
                    m[4] * p[0] + m[5] * p[1] + m[6] * p[2] + m[7] + transl.y,
                    m[8] * p[0] + m[9] * p[1] + m[10] * p[2] + m[11] + transl.z,
                )
            })
            .collect::<Vec<_>>();
        let joints: Vec<Point3<f32>> = g_t
            .iter()
            .map(|t| Point3::from(t.cast::<f32>() + transl))
            .collect();
        let tips = tip_vertices(self.side);
        let joints21 = (0..JOINTS_WITH_TIPS)
            .map(|i| {
                let k = OPENPOSE_FROM_MANO[i];
                if k < SKELETON_JOINTS {
                    joints[k]
                } else {
                    vertices[tips[k - SKELETON_JOINTS]]
                }
            })
            .collect();
        HandOutput {
            vertices,
            joints,
            joints21,
        }
    }

    /// One forward pass.
    ///
    /// # Errors
    /// [`Error::NonFinite`] naming the input with NaN or infinite values;
    /// [`Error::ShapeMismatch`] for a PCA pose with 0 or more than 45 coefficients.
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{embedded::embedded_hand, lbs::{HandParams, HandPose}};
    /// let hand = embedded_hand(flowhoi_hoi_repr::Hand::Right);
    /// let out = hand.forward(&HandParams::new(HandPose::Pca(vec![0.0; 24])).transl([0.0, 0.0, 1.0].into()))?;
    /// assert_eq!((out.vertices.len(), out.joints.len(), out.joints21.len()), (778, 16, 21));
    /// assert_eq!(out.joints21[0], out.joints[0]); // the wrist comes first in both orders
    /// # Ok::<(), flowhoi_mano::Error>(())
    /// ```
    pub fn forward(&self, params: &HandParams) -> Result<HandOutput> {
        Self::check_params(params)?;
        self.forward_shaped(&self.shaped(&params.betas), params)
    }

    /// Forward passes over a sequence (what training and metrics call).
    ///
    /// Faster per frame than [`HandModel::forward`]: the shaped template is reused while the
    /// betas do not change, pose blend shapes are applied to tiles of 8 frames at a time (each
    /// blend shape is read once per tile), and the frames are split over the available cores.
    /// The results equal [`HandModel::forward`] on each frame, bit for bit.
    ///
    /// # Errors
    /// As [`HandModel::forward`]; the `usize` is the index of the first failing frame.
    ///
    /// # Example
    /// ```
    /// use flowhoi_mano::{embedded::embedded_hand, lbs::{HandParams, HandPose}};
    /// let hand = embedded_hand(flowhoi_hoi_repr::Hand::Right);
    /// let frames: Vec<_> = (0..10)
    ///     .map(|t| HandParams::new(HandPose::Pca(vec![0.1 * t as f32; 24])))
    ///     .collect();
    /// let outs = hand.forward_batch(&frames).map_err(|(_, e)| e)?;
    /// assert_eq!(outs.len(), 10);
    /// assert_eq!(outs[3], hand.forward(&frames[3])?);
    /// # Ok::<(), flowhoi_mano::Error>(())
    /// ```
    pub fn forward_batch(
        &self,
        params: &[HandParams],
    ) -> std::result::Result<Vec<HandOutput>, (usize, Error)> {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let per_thread = params.len().div_ceil(threads.max(1)).max(4 * TILE);
        if params.len() <= per_thread {
            return self.forward_serial(params, 0);
        }
        let parts: Vec<_> = std::thread::scope(|scope| {
            let handles: Vec<_> = params
                .chunks(per_thread)
                .enumerate()
                .map(|(k, chunk)| scope.spawn(move || self.forward_serial(chunk, k * per_thread)))
                .collect();
            handles.into_iter().map(|h| h.join()).collect()
        });
        let mut out = Vec::with_capacity(params.len());
        for part in parts {
            match part {
                Ok(Ok(v)) => out.extend(v),
                Ok(Err(e)) => return Err(e),
                // A worker's panic is a bug: re-raise it here with its own message.
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        Ok(out)
    }

    fn forward_serial(
        &self,
        params: &[HandParams],
        offset: usize,
    ) -> std::result::Result<Vec<HandOutput>, (usize, Error)> {
        let mut out = Vec::with_capacity(params.len());
        let mut shaped: Option<Shaped> = None;
        for (t, tile) in params.chunks(TILE).enumerate() {
            let base = offset + t * TILE;
            let mut posed = Vec::with_capacity(tile.len());
            for (i, p) in tile.iter().enumerate() {
                Self::check_params(p).map_err(|e| (base + i, e))?;
                posed.push(self.pose_stage(p).map_err(|e| (base + i, e))?);
            }
            // Frames of a tile may differ in betas: group by shape as they come.
            let mut start = 0;
            while start < tile.len() {
                let betas = tile[start].betas;
                let end = start
                    + tile[start..]
                        .iter()
                        .take_while(|p| p.betas == betas)
                        .count();
                if shaped.as_ref().is_none_or(|s| s.betas != betas) {
                    shaped = Some(self.shaped(&betas));
                }
                let Some(s) = shaped.as_ref() else {
                    unreachable!("set just above")
                };
                let mut v: Vec<Vec<f32>> = (start..end).map(|_| s.v_shaped.clone()).collect();
                self.add_pose_blend(&posed[start..end], &mut v);
                for (k, vp) in (start..end).zip(&v) {
                    out.push(self.skin(s, &posed[k], vp, &tile[k]));
                }
                start = end;
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::embedded::embedded_hand;
    use flowhoi_hoi_repr::Hand;

    #[test]
    fn rest_pose_reproduces_the_template() {
        let hand = embedded_hand(Hand::Right);
        let out = hand
            .forward(&HandParams::new(HandPose::AxisAngle([0.0; 45])).flat_hand_mean(true))
            .unwrap();
        for (p, t) in out.vertices.iter().zip(hand.v_template().chunks_exact(3)) {
            assert!((p - Point3::new(t[0], t[1], t[2])).norm() < 1e-6);
        }
    }

    #[test]
    fn global_rotation_and_translation_are_rigid() {
        let hand = embedded_hand(Hand::Right);
        let base = HandParams::new(HandPose::Pca(vec![0.3; 24]));
        let a = hand.forward(&base).unwrap();
        let w = Vector3::new(0.2f32, -0.7, 0.4);
        let b = hand
            .forward(
                &base
                    .clone()
                    .global_orient(w)
                    .transl(Vector3::new(0.1, 0.2, 0.3)),
            )
            .unwrap();
        // b = R (a − J0) + J0 + t for every vertex (MANO rotates about the root joint).
        let r = rodrigues(&w.cast::<f64>()).cast::<f32>();
        let j0 = a.joints[0].coords;
        for (pa, pb) in a.vertices.iter().zip(&b.vertices) {
            let want = r * (pa.coords - j0) + j0 + Vector3::new(0.1, 0.2, 0.3);
            assert!((pb.coords - want).norm() < 2e-6);
        }
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let hand = embedded_hand(Hand::Right);
        assert!(
            hand.forward(&HandParams::new(HandPose::Pca(vec![0.0; 46])))
                .is_err()
        );
        assert!(
            hand.forward(&HandParams::new(HandPose::Pca(vec![])))
                .is_err()
        );
        let mut p = HandParams::new(HandPose::Pca(vec![0.0; 24]));
        p.betas[3] = f32::NAN;
        match hand.forward(&p) {
            Err(Error::NonFinite { what, index: 3 }) => assert_eq!(what, "betas"),
            other => panic!("{other:?}"),
        }
        let frames = vec![HandParams::new(HandPose::Pca(vec![0.0; 24])), p.clone()];
        assert_eq!(hand.forward_batch(&frames).unwrap_err().0, 1);
        // Across threads too.
        let mut many = vec![HandParams::new(HandPose::Pca(vec![0.0; 24])); 150];
        many[117] = p;
        assert_eq!(hand.forward_batch(&many).unwrap_err().0, 117);
    }

    #[test]
    fn batch_equals_single_forwards_bit_for_bit() {
        let hand = embedded_hand(Hand::Left);
        let frames: Vec<HandParams> = (0..77)
            .map(|t| {
                let mut b = [0.0f32; 10];
                b[0] = if t < 40 { 0.5 } else { -1.0 }; // a shape change mid-sequence
                HandParams::new(HandPose::Pca(
                    (0..15).map(|k| ((t * 7 + k) as f32 * 0.1).sin()).collect(),
                ))
                .betas(b)
                .global_orient(Vector3::new(0.1 * t as f32, 0.0, 0.3))
            })
            .collect();
        let batch = hand.forward_batch(&frames).unwrap();
        for (p, b) in frames.iter().zip(&batch) {
            assert_eq!(&hand.forward(p).unwrap(), b);
        }
    }
}
