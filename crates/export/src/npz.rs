//! The decoded sequence as a numpy `.npz`: the 117-D motion and, per hand, MANO parameters,
//! vertices and joints; the object pose.
//!
//! | key | shape |
//! |---|---|
//! | `motion` | `[T, 117]` |
//! | `{left,right}_global_orient`, `_transl` | `[T, 3]` (axis-angle; MANO `transl`) |
//! | `{left,right}_hand_pose_pca` | `[T, 24]` (or 15 for HOT3D) |
//! | `{left,right}_fullpose` | `[T, 45]` (axis-angle, means added where the convention does) |
//! | `{left,right}_vertices` | `[T, 778, 3]` |
//! | `{left,right}_joints` | `[T, 21, 3]` (OpenPose order) |
//! | `object_transl`, `object_global_orient` | `[T, 3]` (column convention: `v_world = R v + t`) |

use std::path::Path;

use flowhoi_hoi_repr::HoiSequence;
use flowhoi_hoi_repr::npy::{NpyArray, write_npz};
use flowhoi_mano::HandPose;

use crate::decode::Decoded;
use crate::error::{Error, Result};

/// Writes the `.npz` (atomically).
///
/// # Errors
/// [`Error::Write`].
pub fn write_sequence_npz(path: &Path, seq: &HoiSequence, decoded: &Decoded) -> Result<()> {
    let n = decoded.frames;
    let bad = Error::Write;
    let mut arrays: Vec<(String, NpyArray<f32>)> = Vec::new();
    arrays.push((
        "motion".into(),
        NpyArray::new(vec![n, seq.dim()], seq.as_slice().to_vec()).map_err(bad)?,
    ));
    for h in &decoded.hands {
        let name = h.hand.name();
        let go: Vec<f32> = h
            .params
            .iter()
            .flat_map(|p| p.global_orient.iter().copied().collect::<Vec<_>>())
            .collect();
        let tr: Vec<f32> = h
            .params
            .iter()
            .flat_map(|p| p.transl.iter().copied().collect::<Vec<_>>())
            .collect();
        let pca: Vec<Vec<f32>> = h
            .params
            .iter()
            .map(|p| match &p.pose {
                HandPose::Pca(c) => c.clone(),
                HandPose::AxisAngle(_) => Vec::new(),
            })
            .collect();
        let width = pca.first().map_or(0, Vec::len);
        let full: Vec<f32> = h.fullpose.iter().flatten().copied().collect();
        let verts: Vec<f32> = h
            .vertices
            .iter()
            .flatten()
            .flat_map(|p| [p.x, p.y, p.z])
            .collect();
        let joints: Vec<f32> = h
            .joints
            .iter()
            .flatten()
            .flat_map(|p| [p.x, p.y, p.z])
            .collect();
        let nv = h.vertices.first().map_or(0, Vec::len);
        arrays.push((
            format!("{name}_global_orient"),
            NpyArray::new(vec![n, 3], go).map_err(bad)?,
        ));
        arrays.push((
            format!("{name}_transl"),
            NpyArray::new(vec![n, 3], tr).map_err(bad)?,
        ));
        arrays.push((
            format!("{name}_hand_pose_pca"),
            NpyArray::new(vec![n, width], pca.concat()).map_err(bad)?,
        ));
        arrays.push((
            format!("{name}_fullpose"),
            NpyArray::new(vec![n, 45], full).map_err(bad)?,
        ));
        arrays.push((
            format!("{name}_vertices"),
            NpyArray::new(vec![n, nv, 3], verts).map_err(bad)?,
        ));
        arrays.push((
            format!("{name}_joints"),
            NpyArray::new(vec![n, 21, 3], joints).map_err(bad)?,
        ));
    }
    let t: Vec<f32> = decoded
        .object_translation
        .iter()
        .flat_map(|v| [v.x, v.y, v.z])
        .collect();
    let r: Vec<f32> = decoded
        .object_axis_angle()
        .iter()
        .flat_map(|v| [v.x, v.y, v.z])
        .collect();
    arrays.push((
        "object_transl".into(),
        NpyArray::new(vec![n, 3], t).map_err(bad)?,
    ));
    arrays.push((
        "object_global_orient".into(),
        NpyArray::new(vec![n, 3], r).map_err(bad)?,
    ));
    let refs: Vec<(&str, &NpyArray<f32>)> = arrays.iter().map(|(k, a)| (k.as_str(), a)).collect();
    write_npz(path, &refs).map_err(bad)
}
