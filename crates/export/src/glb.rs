//! An animated binary glTF 2.0 (`.glb`) of both hands and the object, which any glTF viewer
//! (Blender, three.js, the Khronos sample viewer) plays.
//!
//! Each hand is a **skinned mesh**: the MANO template (zero betas), a 16-joint skeleton whose
//! nodes sit at the rest joints (`translation = J_j − J_parent`), inverse bind matrices
//! `T(−J_j)`, and per vertex the four largest MANO skinning weights (renormalised). The
//! animation drives the root node's translation (the wrist, `J_0 + transl`) and every joint's
//! rotation (the global orientation and the 15 articulated joints, PCA expanded). This is
//! exactly MANO's linear blend skinning without pose blend shapes (zero for the embedded hand;
//! a few millimetres for official MANO) and with at most four influences per vertex; the
//! `.npz` carries the exact vertices. The object is a rigid node with translation and
//! rotation channels. Time runs at the sequence's frame rate (linear interpolation).

use std::io::Write;
use std::path::Path;

use flowhoi_hoi_repr::mesh::ObjectMesh;
use flowhoi_hoi_repr::npy::atomic_write;
use flowhoi_hoi_repr::rotation::rotmat_from_axis_angle;
use flowhoi_mano::{HandModel, HandParams, HandPose};
use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};

use crate::decode::Decoded;
use crate::error::{Error, Result};

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;

#[derive(Default)]
pub(crate) struct Builder {
    pub(crate) bin: Vec<u8>,
    pub(crate) views: Vec<Value>,
    pub(crate) accessors: Vec<Value>,
}

impl Builder {
    pub(crate) fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut v = json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    pub(crate) fn floats(
        &mut self,
        data: &[f32],
        ty: &str,
        width: usize,
        target: Option<u32>,
        bounds: bool,
    ) -> usize {
        let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, target);
        let mut a = json!({
            "bufferView": view, "componentType": FLOAT, "count": data.len() / width, "type": ty,
        });
        if bounds {
            let mut lo = vec![f32::INFINITY; width];
            let mut hi = vec![f32::NEG_INFINITY; width];
            for row in data.chunks_exact(width) {
                for k in 0..width {
                    lo[k] = lo[k].min(row[k]);
                    hi[k] = hi[k].max(row[k]);
                }
            }
            a["min"] = json!(lo);
            a["max"] = json!(hi);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    fn u16s(&mut self, data: &[u16], ty: &str, width: usize) -> usize {
        let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, Some(ARRAY_BUFFER));
        self.accessors.push(json!({
            "bufferView": view, "componentType": UNSIGNED_SHORT, "count": data.len() / width, "type": ty,
        }));
        self.accessors.len() - 1
    }

    pub(crate) fn indices(&mut self, faces: &[[u32; 3]]) -> usize {
        let bytes: Vec<u8> = faces
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let view = self.view(&bytes, Some(ELEMENT_ARRAY_BUFFER));
        self.accessors.push(json!({
            "bufferView": view, "componentType": UNSIGNED_INT, "count": faces.len() * 3, "type": "SCALAR",
        }));
        self.accessors.len() - 1
    }
}

/// The four largest weights of each vertex, renormalised, and their joints.
fn top4(weights: &[f32]) -> (Vec<u16>, Vec<f32>) {
    let mut joints = Vec::new();
    let mut out = Vec::new();
    for row in weights.chunks_exact(16) {
        let mut idx: Vec<usize> = (0..16).collect();
        idx.sort_by(|&a, &b| row[b].total_cmp(&row[a]));
        let sum: f32 = idx[..4].iter().map(|&j| row[j].max(0.0)).sum();
        for &j in &idx[..4] {
            joints.push(j as u16);
            out.push(if sum > 0.0 {
                row[j].max(0.0) / sum
            } else {
                0.0
            });
        }
    }
    (joints, out)
}

fn quat_xyzw(aa: &Vector3<f32>) -> [f32; 4] {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        rotmat_from_axis_angle(aa),
    ));
    [q.i, q.j, q.k, q.w]
}

/// Rest joints at zero pose and zero betas.
fn rest_joints(model: &HandModel) -> Result<Vec<Vector3<f32>>> {
    let out = model
        .forward(&HandParams::new(HandPose::AxisAngle([0.0; 45])).flat_hand_mean(true))
        .map_err(|e| Error::Input(e.to_string()))?;
    Ok(out.joints.iter().map(|p| p.coords).collect())
}

/// The first value written to the file that is not finite, named: a NaN or infinity in a
/// glTF animation or mesh is garbage to every viewer (and `null` in a JSON bound).
fn check_finite(decoded: &Decoded, object: &ObjectMesh) -> Result<()> {
    let bad = |what: String| Err(Error::Input(format!("{what} is not finite")));
    let n = decoded.frames;
    let lengths = decoded
        .hands
        .iter()
        .flat_map(|h| [h.params.len(), h.fullpose.len()])
        .chain([
            decoded.object_rotation.len(),
            decoded.object_translation.len(),
        ]);
    if let Some(len) = lengths.into_iter().find(|&len| len != n) {
        return Err(Error::Input(format!(
            "a track of {len} frames in a sequence of {n}"
        )));
    }
    for track in &decoded.hands {
        let name = track.hand.name();
        for (t, (p, full)) in track.params.iter().zip(&track.fullpose).enumerate() {
            if !p.transl.iter().all(|v| v.is_finite()) {
                return bad(format!("the {name} wrist translation at frame {t}"));
            }
            if !p.global_orient.iter().all(|v| v.is_finite()) {
                return bad(format!("the {name} wrist rotation at frame {t}"));
            }
            if let Some(j) = full.iter().position(|v| !v.is_finite()) {
                return bad(format!("{name} pose value {j} at frame {t}"));
            }
        }
    }
    for (t, (r, x)) in decoded
        .object_rotation
        .iter()
        .zip(&decoded.object_translation)
        .enumerate()
    {
        if !(r.iter().all(|v| v.is_finite()) && x.iter().all(|v| v.is_finite())) {
            return bad(format!("the object pose at frame {t}"));
        }
    }
    if let Some(i) = object
        .vertices()
        .iter()
        .position(|p| !p.coords.iter().all(|v| v.is_finite()))
    {
        return bad(format!("object vertex {i}"));
    }
    Ok(())
}

/// Writes the `.glb` of a decoded sequence (atomically).
///
/// # Errors
/// [`Error::Input`] for mismatched frame counts or a value that is not finite;
/// [`Error::Write`] on write.
pub fn write_glb(
    path: &Path,
    decoded: &Decoded,
    models: [&HandModel; 2],
    object: &ObjectMesh,
    fps: f32,
) -> Result<()> {
    let bytes = glb_bytes(decoded, models, object, fps)?;
    Ok(atomic_write(path, |f| f.write_all(&bytes))?)
}

/// The `.glb` file as bytes.
///
/// # Errors
/// As [`write_glb`].
pub fn glb_bytes(
    decoded: &Decoded,
    models: [&HandModel; 2],
    object: &ObjectMesh,
    fps: f32,
) -> Result<Vec<u8>> {
    let n = decoded.frames;
    if n == 0 || !fps.is_finite() || fps <= 0.0 {
        return Err(Error::Input(format!("{n} frames at {fps} fps")));
    }
    check_finite(decoded, object)?;
    let mut b = Builder::default();
    let times: Vec<f32> = (0..n).map(|t| t as f32 / fps).collect();
    let time_acc = b.floats(&times, "SCALAR", 1, None, true);
    let mut nodes: Vec<Value> = Vec::new();
    let mut meshes = Vec::new();
    let mut skins = Vec::new();
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    let mut scene_nodes = Vec::new();
    let materials = json!([
        {"name": "left_hand", "pbrMetallicRoughness": {"baseColorFactor": [0.93, 0.72, 0.6, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.7}},
        {"name": "right_hand", "pbrMetallicRoughness": {"baseColorFactor": [0.85, 0.62, 0.5, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.7}},
        {"name": "object", "pbrMetallicRoughness": {"baseColorFactor": [0.25, 0.5, 0.85, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.5}},
    ]);
    for (k, (track, model)) in decoded.hands.iter().zip(models).enumerate() {
        if track.params.len() != n {
            return Err(Error::Input(
                "hand track length differs from the frame count".into(),
            ));
        }
        let rest = rest_joints(model)?;
        let name = track.hand.name();
        // Skeleton nodes.
        let first = nodes.len();
        let parents = model.parents();
        for j in 0..16 {
            let t = match parents[j] {
                Some(p) => rest[j] - rest[p],
                None => rest[j],
            };
            let children: Vec<usize> = (0..16)
                .filter(|&c| parents[c] == Some(j))
                .map(|c| first + c)
                .collect();
            let mut node =
                json!({"name": format!("{name}_joint_{j}"), "translation": [t.x, t.y, t.z]});
            if !children.is_empty() {
                node["children"] = json!(children);
            }
            nodes.push(node);
        }
        let ibm: Vec<f32> = rest
            .iter()
            .flat_map(|j| {
                [
                    1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -j.x, -j.y, -j.z,
                    1.0,
                ]
            })
            .collect();
        let ibm_acc = b.floats(&ibm, "MAT4", 16, None, false);
        skins.push(json!({"name": format!("{name}_skeleton"), "joints": (first..first + 16).collect::<Vec<_>>(), "skeleton": first, "inverseBindMatrices": ibm_acc}));
        let pos = b.floats(model.v_template(), "VEC3", 3, Some(ARRAY_BUFFER), true);
        let (jt, wt) = top4(model.weights());
        let joints_acc = b.u16s(&jt, "VEC4", 4);
        let weights_acc = b.floats(&wt, "VEC4", 4, Some(ARRAY_BUFFER), false);
        let idx = b.indices(model.faces());
        meshes.push(json!({"name": format!("{name}_hand"), "primitives": [{
            "attributes": {"POSITION": pos, "JOINTS_0": joints_acc, "WEIGHTS_0": weights_acc},
            "indices": idx, "material": k,
        }]}));
        nodes.push(json!({"name": format!("{name}_hand"), "mesh": meshes.len() - 1, "skin": skins.len() - 1}));
        scene_nodes.push(nodes.len() - 1);
        scene_nodes.push(first);
        // Animation: root translation (the wrist) and every joint's rotation.
        let wrist: Vec<f32> = track
            .params
            .iter()
            .flat_map(|p| {
                let w = rest[0] + p.transl;
                [w.x, w.y, w.z]
            })
            .collect();
        let acc = b.floats(&wrist, "VEC3", 3, None, false);
        samplers.push(json!({"input": time_acc, "output": acc, "interpolation": "LINEAR"}));
        channels.push(json!({"sampler": samplers.len() - 1, "target": {"node": first, "path": "translation"}}));
        for j in 0..16 {
            let q: Vec<f32> = track
                .params
                .iter()
                .zip(&track.fullpose)
                .flat_map(|(p, full)| {
                    let aa = if j == 0 {
                        p.global_orient
                    } else {
                        Vector3::new(
                            full[3 * (j - 1)],
                            full[3 * (j - 1) + 1],
                            full[3 * (j - 1) + 2],
                        )
                    };
                    quat_xyzw(&aa)
                })
                .collect();
            let acc = b.floats(&q, "VEC4", 4, None, false);
            samplers.push(json!({"input": time_acc, "output": acc, "interpolation": "LINEAR"}));
            channels.push(json!({"sampler": samplers.len() - 1, "target": {"node": first + j, "path": "rotation"}}));
        }
    }
    // The object.
    let ov: Vec<f32> = object
        .vertices()
        .iter()
        .flat_map(|p| [p.x, p.y, p.z])
        .collect();
    let pos = b.floats(&ov, "VEC3", 3, Some(ARRAY_BUFFER), true);
    let idx = b.indices(object.faces());
    meshes.push(json!({"name": "object", "primitives": [{"attributes": {"POSITION": pos}, "indices": idx, "material": 2}]}));
    nodes.push(json!({"name": "object", "mesh": meshes.len() - 1}));
    let obj_node = nodes.len() - 1;
    scene_nodes.push(obj_node);
    let t: Vec<f32> = decoded
        .object_translation
        .iter()
        .flat_map(|v| [v.x, v.y, v.z])
        .collect();
    let acc = b.floats(&t, "VEC3", 3, None, false);
    samplers.push(json!({"input": time_acc, "output": acc, "interpolation": "LINEAR"}));
    channels.push(
        json!({"sampler": samplers.len() - 1, "target": {"node": obj_node, "path": "translation"}}),
    );
    let q: Vec<f32> = decoded
        .object_rotation
        .iter()
        .flat_map(|r| {
            let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
            [q.i, q.j, q.k, q.w]
        })
        .collect();
    let acc = b.floats(&q, "VEC4", 4, None, false);
    samplers.push(json!({"input": time_acc, "output": acc, "interpolation": "LINEAR"}));
    channels.push(
        json!({"sampler": samplers.len() - 1, "target": {"node": obj_node, "path": "rotation"}}),
    );
    let doc = json!({
        "asset": {"version": "2.0", "generator": concat!("flowhoi-export ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [{"name": "flowhoi", "nodes": scene_nodes}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": materials,
        "skins": skins,
        "animations": [{"name": "interaction", "samplers": samplers, "channels": channels}],
    });
    container(doc, b)
}

/// The binary glTF container of `doc` (its accessors, views and buffer added from `b`).
pub(crate) fn container(mut doc: Value, mut b: Builder) -> Result<Vec<u8>> {
    while !b.bin.len().is_multiple_of(4) {
        b.bin.push(0);
    }
    doc["accessors"] = json!(b.accessors);
    doc["bufferViews"] = json!(b.views);
    doc["buffers"] = json!([{"byteLength": b.bin.len()}]);
    let mut js = serde_json::to_vec(&doc).map_err(Error::Json)?;
    while !js.len().is_multiple_of(4) {
        js.push(b' ');
    }
    let total = 12 + 8 + js.len() + 8 + b.bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(js.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&js);
    out.extend_from_slice(&(b.bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b.bin);
    Ok(out)
}
