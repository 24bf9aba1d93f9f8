//! A 117-D sequence decoded to MANO parameters, vertices and joints per frame (the released
//! renderer's rule, [`HandModel::params_from_frame`]), and the posed object.

use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::rotation::axis_angle_from_rotmat;
use flowhoi_hoi_repr::{Hand, HoiSequence};
use flowhoi_mano::{HandModel, HandParams};
use nalgebra::{Matrix3, Point3, Vector3};

use crate::error::{Error, Result};

/// One hand over the sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct HandTrack {
    /// Which hand.
    pub hand: Hand,
    /// The parameters per frame.
    pub params: Vec<HandParams>,
    /// The full 45-D axis-angle articulation per frame (PCA expanded).
    pub fullpose: Vec<[f32; 45]>,
    /// Posed vertices per frame.
    pub vertices: Vec<Vec<Point3<f32>>>,
    /// The 21 joints (OpenPose order) per frame.
    pub joints: Vec<Vec<Point3<f32>>>,
}

/// The decoded sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    /// Left then right.
    pub hands: [HandTrack; 2],
    /// Object rotation per frame (column convention).
    pub object_rotation: Vec<Matrix3<f32>>,
    /// Object translation per frame.
    pub object_translation: Vec<Vector3<f32>>,
    /// Frames.
    pub frames: usize,
}

/// Decodes both hands with `left` / `right` and the object pose of every frame.
///
/// # Errors
/// [`Error::Input`] for a layout without an object or a failed forward pass.
pub fn decode(seq: &HoiSequence, left: &HandModel, right: &HandModel) -> Result<Decoded> {
    if !seq.layout().has_object() {
        return Err(Error::Input(format!(
            "layout {} has no object pose",
            seq.layout().name()
        )));
    }
    let mut hands = Vec::with_capacity(2);
    for (hand, model) in [(Hand::Left, left), (Hand::Right, right)] {
        let params: Vec<HandParams> = seq
            .iter_frames()
            .map(|f| model.params_from_frame(&f, hand))
            .collect();
        let outs = model
            .forward_batch(&params)
            .map_err(|(t, e)| Error::Input(format!("{} hand, frame {t}: {e}", hand.name())))?;
        let fullpose = params
            .iter()
            .map(|p| {
                model
                    .full_hand_pose(p)
                    .map_err(|e| Error::Input(e.to_string()))
            })
            .collect::<Result<Vec<_>>>()?;
        hands.push(HandTrack {
            hand,
            params,
            fullpose,
            vertices: outs.iter().map(|o| o.vertices.clone()).collect(),
            joints: outs.iter().map(|o| o.joints21.clone()).collect(),
        });
    }
    let mut object_rotation = Vec::with_capacity(seq.frames());
    let mut object_translation = Vec::with_capacity(seq.frames());
    for f in seq.iter_frames() {
        let p = f.object_pose().map_err(|e| Error::Input(e.to_string()))?;
        object_rotation.push(*p.world_r_obj());
        object_translation.push(*p.world_t_obj());
    }
    let right_track = hands.pop();
    let left_track = hands.pop();
    match (left_track, right_track) {
        (Some(l), Some(r)) => Ok(Decoded {
            hands: [l, r],
            object_rotation,
            object_translation,
            frames: seq.frames(),
        }),
        _ => Err(Error::Input("decoding lost a hand".into())),
    }
}

impl Decoded {
    /// The object's world vertices at frame `t`.
    pub fn object_vertices(&self, mesh: &ObjectMesh, t: usize) -> Vec<Point3<f32>> {
        let (r, p) = (&self.object_rotation[t], &self.object_translation[t]);
        mesh.vertices()
            .iter()
            .map(|v| Point3::from(r * v.coords + p))
            .collect()
    }

    /// The object's axis-angle per frame.
    pub fn object_axis_angle(&self) -> Vec<Vector3<f32>> {
        self.object_rotation
            .iter()
            .map(axis_angle_from_rotmat)
            .collect()
    }
}
