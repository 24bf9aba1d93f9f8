//! Animated rigid bodies (a simulated robot's links and the object): an animated `.glb` where
//! each body is a mesh node with translation and rotation channels, and a contact sheet of
//! key frames with a coloured timeline bar per tile.

use std::io::Write;
use std::path::Path;

use flowhoi_hoi_repr::npy::atomic_write;
use nalgebra::{Isometry3, Point3};
use serde_json::{Value, json};

use crate::error::{Error, Result};
use crate::glb::{Builder, container};
use crate::sheet::{Camera, Canvas, Image};

/// One rigid body and its pose per frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RigidTrack {
    /// The node's name.
    pub name: String,
    /// Vertices in the body frame.
    pub vertices: Vec<Point3<f32>>,
    /// Triangles.
    pub faces: Vec<[u32; 3]>,
    /// Base colour, linear RGB in `[0, 1]`.
    pub colour: [f32; 3],
    /// `world_T_body` per frame.
    pub poses: Vec<Isometry3<f32>>,
}

fn check(tracks: &[RigidTrack], fps: f32) -> Result<usize> {
    let n = tracks.first().map_or(0, |t| t.poses.len());
    if n == 0 || !fps.is_finite() || fps <= 0.0 {
        return Err(Error::Input(format!("{n} frames at {fps} fps")));
    }
    for t in tracks {
        if t.poses.len() != n {
            return Err(Error::Input(format!(
                "body `{}` has {} poses, the first has {n}",
                t.name,
                t.poses.len()
            )));
        }
        if t.vertices.is_empty() || t.faces.is_empty() {
            return Err(Error::Input(format!("body `{}` has no mesh", t.name)));
        }
        let nv = t.vertices.len() as u64;
        if t.faces.iter().flatten().any(|&i| u64::from(i) >= nv) {
            return Err(Error::Input(format!(
                "body `{}`: a face indexes past its {nv} vertices",
                t.name
            )));
        }
        let finite_pose = |p: &Isometry3<f32>| {
            p.translation.vector.iter().all(|v| v.is_finite())
                && p.rotation.coords.iter().all(|v| v.is_finite())
        };
        if !t
            .vertices
            .iter()
            .all(|v| v.coords.iter().all(|c| c.is_finite()))
            || !t.poses.iter().all(finite_pose)
            || !t.colour.iter().all(|c| c.is_finite())
        {
            return Err(Error::Input(format!("body `{}` is not finite", t.name)));
        }
    }
    Ok(n)
}

/// The `.glb` of `tracks` as bytes (every body a node; time at `fps`, linear interpolation).
///
/// # Errors
/// [`Error::Input`] for no frames, tracks of different lengths, an empty mesh, an index past
/// the vertices or a value that is not finite.
pub fn rigid_glb_bytes(tracks: &[RigidTrack], fps: f32) -> Result<Vec<u8>> {
    let n = check(tracks, fps)?;
    let mut b = Builder::default();
    let times: Vec<f32> = (0..n).map(|t| t as f32 / fps).collect();
    let time_acc = b.floats(&times, "SCALAR", 1, None, true);
    let (mut nodes, mut meshes, mut materials) = (Vec::new(), Vec::new(), Vec::new());
    let (mut samplers, mut channels) = (Vec::<Value>::new(), Vec::<Value>::new());
    for (k, t) in tracks.iter().enumerate() {
        let flat: Vec<f32> = t.vertices.iter().flat_map(|v| [v.x, v.y, v.z]).collect();
        let pos = b.floats(&flat, "VEC3", 3, Some(34962), true);
        let idx = b.indices(&t.faces);
        let [r, g, bl] = t.colour;
        materials.push(json!({"name": t.name, "pbrMetallicRoughness": {"baseColorFactor": [r, g, bl, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.6}}));
        meshes.push(json!({"name": t.name, "primitives": [{"attributes": {"POSITION": pos}, "indices": idx, "material": k}]}));
        nodes.push(json!({"name": t.name, "mesh": k}));
        let tr: Vec<f32> = t
            .poses
            .iter()
            .flat_map(|p| {
                let v = p.translation.vector;
                [v.x, v.y, v.z]
            })
            .collect();
        let q: Vec<f32> = t
            .poses
            .iter()
            .flat_map(|p| {
                let q = p.rotation;
                [q.i, q.j, q.k, q.w]
            })
            .collect();
        for (data, ty, width, path) in [(tr, "VEC3", 3, "translation"), (q, "VEC4", 4, "rotation")]
        {
            let acc = b.floats(&data, ty, width, None, false);
            samplers.push(json!({"input": time_acc, "output": acc, "interpolation": "LINEAR"}));
            channels
                .push(json!({"sampler": samplers.len() - 1, "target": {"node": k, "path": path}}));
        }
    }
    let doc = json!({
        "asset": {"version": "2.0", "generator": concat!("flowhoi-export ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [{"name": "simulation", "nodes": (0..tracks.len()).collect::<Vec<_>>()}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": materials,
        "animations": [{"name": "simulation", "samplers": samplers, "channels": channels}],
    });
    container(doc, b)
}

/// Writes [`rigid_glb_bytes`] to `path` atomically.
///
/// # Errors
/// As [`rigid_glb_bytes`]; [`Error::Write`] on write.
pub fn write_rigid_glb(path: &Path, tracks: &[RigidTrack], fps: f32) -> Result<()> {
    let bytes = rigid_glb_bytes(tracks, fps)?;
    Ok(atomic_write(path, |f| f.write_all(&bytes))?)
}

/// A contact sheet of `tracks` at frames `keys`: tiles of `tile` pixels, `columns` per row,
/// under each a bar filled up to the frame's time in `bars[k]`'s colour (e.g. green while the
/// hand holds the object, red after a failure).
///
/// # Errors
/// As [`rigid_glb_bytes`]; [`Error::Input`] for no keys, a key past the end, `bars` of
/// another length or a tile under 8 pixels.
pub fn render_rigid_sheet(
    tracks: &[RigidTrack],
    keys: &[usize],
    bars: &[[u8; 3]],
    tile: usize,
    columns: usize,
) -> Result<Image> {
    let n = check(tracks, 1.0)?;
    if keys.is_empty() || bars.len() != keys.len() || tile < 8 || columns == 0 {
        return Err(Error::Input(format!(
            "{} keys, {} bars, tile {tile}, {columns} columns",
            keys.len(),
            bars.len()
        )));
    }
    if let Some(k) = keys.iter().find(|&&k| k >= n) {
        return Err(Error::Input(format!("key frame {k} of {n} frames")));
    }
    let posed = |t: &RigidTrack, f: usize| -> Vec<Point3<f32>> {
        t.vertices.iter().map(|v| t.poses[f] * v).collect()
    };
    let mut all = Vec::new();
    for &f in keys {
        for t in tracks {
            all.extend(posed(t, f));
        }
    }
    let cam = Camera::framing(&all);
    let cols = columns.min(keys.len());
    let rows = keys.len().div_ceil(cols);
    let bar = 6;
    let (w, h) = (cols * tile, rows * (tile + bar));
    let mut rgb = vec![255u8; w * h * 3];
    for (k, &f) in keys.iter().enumerate() {
        let mut c = Canvas::new(tile * 2);
        for t in tracks {
            c.mesh(&cam, &posed(t, f), &t.faces, t.colour);
        }
        let img = c.downsample();
        let (ox, oy) = ((k % cols) * tile, (k / cols) * (tile + bar));
        for y in 0..tile {
            let dst = ((oy + y) * w + ox) * 3;
            rgb[dst..dst + tile * 3].copy_from_slice(&img[y * tile * 3..(y + 1) * tile * 3]);
        }
        let filled = ((f + 1) * tile).div_ceil(n);
        for y in tile..tile + bar - 1 {
            for x in 0..tile {
                let i = ((oy + y) * w + ox + x) * 3;
                let col = if x < filled { bars[k] } else { [220, 220, 220] };
                rgb[i..i + 3].copy_from_slice(&col);
            }
        }
    }
    Ok(Image {
        width: w,
        height: h,
        rgb,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetra(poses: Vec<Isometry3<f32>>) -> RigidTrack {
        RigidTrack {
            name: "t".into(),
            vertices: vec![
                Point3::origin(),
                Point3::new(0.1, 0.0, 0.0),
                Point3::new(0.0, 0.1, 0.0),
                Point3::new(0.0, 0.0, 0.1),
            ],
            faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
            colour: [0.5, 0.5, 0.5],
            poses,
        }
    }

    #[test]
    fn a_rigid_glb_reads_back_with_its_poses() {
        let poses: Vec<Isometry3<f32>> = (0..5)
            .map(|i| Isometry3::translation(0.1 * i as f32, 0.0, 0.0))
            .collect();
        let bytes = rigid_glb_bytes(&[tetra(poses)], 20.0).unwrap();
        let g = gltf::Gltf::from_slice(&bytes).unwrap();
        let blob = g.blob.as_deref().unwrap();
        let anim = g.animations().next().unwrap();
        let ch = anim
            .channels()
            .find(|c| c.target().property() == gltf::animation::Property::Translation)
            .unwrap();
        let r = ch.reader(|_| Some(blob));
        let out: Vec<[f32; 3]> = match r.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Translations(t) => t.collect(),
            _ => panic!("not translations"),
        };
        assert_eq!(out.len(), 5);
        assert!((out[4][0] - 0.4).abs() < 1e-6);
    }

    #[test]
    fn bad_rigid_tracks_are_refused() {
        let mut t = tetra(vec![Isometry3::identity(); 3]);
        t.poses[1].translation.vector.x = f32::NAN;
        assert!(rigid_glb_bytes(&[t], 20.0).is_err());
        let mut t = tetra(vec![Isometry3::identity(); 3]);
        t.faces.push([0, 1, 9]);
        assert!(rigid_glb_bytes(&[t], 20.0).is_err());
        let t = tetra(vec![Isometry3::identity(); 3]);
        assert!(render_rigid_sheet(std::slice::from_ref(&t), &[5], &[[0, 0, 0]], 64, 2).is_err());
        assert!(rigid_glb_bytes(&[t, tetra(vec![Isometry3::identity(); 2])], 20.0).is_err());
    }

    #[test]
    fn a_rigid_sheet_has_one_tile_per_key() {
        let t = tetra(vec![Isometry3::identity(); 4]);
        let img = render_rigid_sheet(&[t], &[0, 1, 2, 3], &[[0, 200, 0]; 4], 32, 2).unwrap();
        assert_eq!((img.width, img.height), (64, 2 * (32 + 6)));
    }
}
