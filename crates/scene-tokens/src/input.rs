//! Scene inputs of scene-conditioned interaction models (the released HOT3D variant, spec
//! §1.9 and §3): the files a user hands over, read into points with features and an occupancy
//! grid of the widths the model takes ([`SceneNeeds`]).
//!
//! A scene is given as one path:
//! - a **bundle directory** in the released FPS layout (`features.npy` `[N, E_sp]`,
//!   `semantic.npy` `[N, E_se]`, `coords.npy` `[N, 3]`), optionally with `occupancy.npy`
//!   (the released `[Z, Y, X]` float32 grid) beside them;
//! - a **`.safetensors`** of aligned point features (`coords`, `spatial`, `semantic`, optional
//!   `mask`; see [`PointFeatures::from_safetensors`]);
//! - a **`.ply`** (3DGS or point cloud). It carries positions (and colours), not the
//!   Concerto/SceneSplat features of the released model, so it serves the point fusion only of
//!   models trained on the substitute features (the 8-D [`geometric_descriptor`] and RGB at
//!   [`FPS_POINTS`] farthest points), and the occupancy grid of any model;
//! - a **`.npy`** occupancy grid alone (for models with the global ViT only).
//!
//! Coordinates are world coordinates (metres, `z` up); the sequence's anchor (the
//! transition-frame object position) is subtracted, as the released loader subtracts its
//! per-interaction anchor. Where the model takes an occupancy grid and none is given, it is
//! computed from the scene's points over a box of [`OCCUPANCY_EXTENT`] centred on the anchor.
//! How the released maps were made is not in the release (spec §1.9), so that box is this
//! crate's documented choice, not theirs.
//!
//! The model's batch tensors are made from a [`SceneInput`] by `flowhoi-flow`
//! (`SceneInputs::from_scene`).

use std::path::Path;

use crate::error::{Error, Result};
use crate::features::{DESCRIPTOR_DIM, PointFeatures, geometric_descriptor};
use crate::fps::{Start, farthest_point_sampling};
use crate::occupancy::{OccupancySpec, occupancy, read_occupancy_npy};
use crate::ply::{Scene, read_ply};

/// What a scene-conditioned model takes: point features of these widths (the point fusion),
/// an occupancy grid of this shape (the global ViT), or both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SceneNeeds {
    /// `(spatial, semantic)` feature widths per point, if the model fuses points.
    pub point_features: Option<(usize, usize)>,
    /// The `[Z, Y, X]` grid shape, if the model has the occupancy ViT.
    pub occupancy: Option<[usize; 3]>,
}

/// Points sampled from a `.ply` for the substitute features (the released option
/// `concerto_fps_points` defaults to 2000).
pub const FPS_POINTS: usize = 2000;

/// Neighbourhood radius of the substitute geometric descriptor, metres.
pub const DESCRIPTOR_RADIUS: f32 = 0.05;

/// The box an occupancy grid is computed over, `(x, y, z)` metres, centred on the anchor
/// (5 cm cells at the released `[24, 48, 48]`).
pub const OCCUPANCY_EXTENT: [f32; 3] = [2.4, 2.4, 1.2];

/// A scene, ready for a scene-conditioned model: its points with features (anchor
/// subtracted) and its occupancy grid, whichever the model takes.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneInput {
    /// Points with features, for the point fusion.
    pub points: Option<PointFeatures>,
    /// The `[Z, Y, X]` occupancy grid, for the global ViT.
    pub occupancy: Option<(Vec<f32>, [usize; 3])>,
    /// Where it came from.
    pub source: String,
}

fn bad(path: &Path, reason: impl std::fmt::Display) -> Error {
    Error::SceneInput {
        path: path.display().to_string(),
        reason: reason.to_string(),
    }
}

/// `e`, from reading a file of the scene at `path`.
fn failed(path: &Path, e: Error) -> Error {
    Error::SceneFile {
        path: path.display().to_string(),
        source: Box::new(e),
    }
}

impl SceneInput {
    /// Reads the scene at `path` (see the module docs for the forms) for a model that takes
    /// `needs`, with `anchor` subtracted from its coordinates.
    ///
    /// # Errors
    /// [`Error::SceneInput`] naming the path for a form the model cannot use (a `.ply` for a
    /// model whose fusion takes Concerto/SceneSplat features, features of other widths, a
    /// grid of another shape, a grid for a model without the ViT), no valid point, a missing
    /// path or a model that takes no scene at all; [`Error::SceneFile`] naming the file, with
    /// the reader's error as its source, for a malformed file.
    pub fn load(path: &Path, anchor: [f32; 3], needs: &SceneNeeds) -> Result<Self> {
        if needs.point_features.is_none() && needs.occupancy.is_none() {
            return Err(bad(
                path,
                "the interaction model has neither the point fusion nor the occupancy ViT",
            ));
        }
        if !path.exists() {
            return Err(bad(path, "no such file or directory"));
        }
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        // Scene points in the anchored frame (for the occupancy grid).
        let mut cloud: Option<Vec<[f32; 3]>> = None;
        let mut points: Option<PointFeatures> = None;
        let mut grid: Option<(Vec<f32>, [usize; 3])> = None;
        if path.is_dir() {
            points = Some(PointFeatures::load_bundle(path, anchor).map_err(|e| failed(path, e))?);
            let occ = path.join("occupancy.npy");
            if occ.exists() {
                grid = Some(read_occupancy_npy(&occ).map_err(|e| failed(&occ, e))?);
            }
        } else {
            match ext.as_str() {
                "ply" => {
                    let scene = read_ply(path).map_err(|e| failed(path, e))?;
                    let world = scene.positions();
                    if let Some((spatial, semantic)) = needs.point_features {
                        if spatial != DESCRIPTOR_DIM || semantic != 3 {
                            return Err(bad(
                                path,
                                format!(
                                    "the model's point fusion takes {spatial}-D geometric and \
                                     {semantic}-D semantic features per point (Concerto and \
                                     SceneSplat for the released model), which a .ply does not \
                                     carry: give a bundle directory (features.npy, semantic.npy, \
                                     coords.npy) or a .safetensors of them"
                                ),
                            ));
                        }
                        points = Some(substitute_features(path, &scene, anchor)?);
                    }
                    cloud = Some(world.iter().map(|&p| anchored(p, anchor)).collect());
                }
                "safetensors" => {
                    let mut f =
                        PointFeatures::from_safetensors(path).map_err(|e| failed(path, e))?;
                    f.coords.iter_mut().for_each(|c| *c = anchored(*c, anchor));
                    points = Some(f);
                }
                "npy" => grid = Some(read_occupancy_npy(path).map_err(|e| failed(path, e))?),
                _ => {
                    return Err(bad(
                        path,
                        "expected a bundle directory, a .safetensors of point features, a \
                         .ply or a .npy occupancy grid",
                    ));
                }
            }
        }
        match (needs.point_features, &points) {
            (Some((spatial, semantic)), Some(p)) => {
                if (p.spatial_dim, p.semantic_dim) != (spatial, semantic) {
                    return Err(bad(
                        path,
                        format!(
                            "{}-D geometric and {}-D semantic features; the model takes \
                             {spatial}-D and {semantic}-D",
                            p.spatial_dim, p.semantic_dim
                        ),
                    ));
                }
                if !p.mask.iter().any(|&m| m) {
                    // The masked Perceiver would give NaN for the whole sample (spec §13.3).
                    return Err(bad(path, "no valid scene point"));
                }
            }
            (Some(_), None) => {
                return Err(bad(
                    path,
                    "the model's point fusion needs per-point features, which this file does \
                     not hold: give a bundle directory (with occupancy.npy beside it for the \
                     grid) or a .safetensors",
                ));
            }
            (None, _) => {}
        }
        let occupancy = match needs.occupancy {
            Some(shape) => {
                let g = match grid {
                    Some((g, _)) if g.iter().any(|v| !v.is_finite()) => {
                        return Err(bad(path, "the occupancy grid holds a non-finite value"));
                    }
                    Some((g, s)) if s == shape => g,
                    Some((_, s)) => {
                        return Err(bad(
                            path,
                            format!("occupancy grid of shape {s:?}; the model takes {shape:?}"),
                        ));
                    }
                    None => {
                        let pts = match (&cloud, &points) {
                            (Some(c), _) => c.clone(),
                            (None, Some(p)) => p
                                .coords
                                .iter()
                                .zip(&p.mask)
                                .filter(|(_, m)| **m)
                                .map(|(c, _)| *c)
                                .collect(),
                            (None, None) => Vec::new(),
                        };
                        let [ex, ey, ez] = OCCUPANCY_EXTENT;
                        let spec = OccupancySpec {
                            min: [-ex / 2.0, -ey / 2.0, -ez / 2.0],
                            max: [ex / 2.0, ey / 2.0, ez / 2.0],
                            shape,
                            min_points: 1,
                        };
                        occupancy(&pts, &spec).map_err(|e| failed(path, e))?
                    }
                };
                Some((g, shape))
            }
            None if grid.is_some() => {
                return Err(bad(
                    path,
                    "an occupancy grid, but the model has no occupancy ViT (use_scene_global is \
                     off)",
                ));
            }
            None => None,
        };
        Ok(SceneInput {
            points: if needs.point_features.is_some() {
                points
            } else {
                None
            },
            occupancy,
            source: path.display().to_string(),
        })
    }
}

/// `p` relative to the anchor.
fn anchored(p: [f32; 3], anchor: [f32; 3]) -> [f32; 3] {
    [p[0] - anchor[0], p[1] - anchor[1], p[2] - anchor[2]]
}

/// The substitute point features of a `.ply`: [`FPS_POINTS`] farthest points (seeded start 0),
/// the geometric descriptor of each over the whole cloud (ground at `z = 0`) and its RGB.
fn substitute_features(path: &Path, scene: &Scene, anchor: [f32; 3]) -> Result<PointFeatures> {
    let world = scene.positions();
    if world.is_empty() {
        return Err(bad(path, "no points"));
    }
    let idx = farthest_point_sampling(world, FPS_POINTS.min(world.len()), Start::Seeded(0))
        .map_err(|e| failed(path, e))?;
    let spatial =
        geometric_descriptor(world, &idx, DESCRIPTOR_RADIUS, 0.0).map_err(|e| failed(path, e))?;
    let rgb = |i: usize| -> Option<[f32; 3]> {
        match scene {
            Scene::Splats(s) => s.rgb(i),
            Scene::Points(p) => p
                .colors
                .as_ref()
                .and_then(|c| c.get(i))
                .map(|c| c.map(|v| f32::from(v) / 255.0)),
        }
    };
    let mut semantic = Vec::with_capacity(idx.len() * 3);
    for &i in &idx {
        semantic.extend(rgb(i).ok_or_else(|| {
            bad(
                path,
                "the model's substitute features need a colour per point (red, green, blue \
                 or 3DGS f_dc_*), which this file lacks",
            )
        })?);
    }
    let coords = idx.iter().map(|&i| anchored(world[i], anchor)).collect();
    PointFeatures::from_arrays(coords, spatial, DESCRIPTOR_DIM, semantic, 3)
        .map_err(|e| failed(path, e))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::ply::{GaussianSplats, write_splats_ply};

    /// A floor of splats at z = 0 and a red box top at z = 0.7 around (0.5, 0.5).
    fn room(path: &Path) {
        let mut s = GaussianSplats::default();
        for i in 0..60 {
            for j in 0..60 {
                let (x, y) = (i as f32 * 0.04 - 0.7, j as f32 * 0.04 - 0.7);
                let top = (0.3..0.7).contains(&x) && (0.3..0.7).contains(&y);
                s.positions.push([x, y, if top { 0.7 } else { 0.0 }]);
                s.sh_dc.push(if top { [1.5, -1.5, -1.5] } else { [0.0; 3] });
                s.opacity_logits.push(1.0);
                s.log_scales.push([-4.0; 3]);
                s.rotations.push([1.0, 0.0, 0.0, 0.0]);
            }
        }
        write_splats_ply(path, &s).unwrap();
    }

    #[test]
    fn a_ply_gives_substitute_features_and_the_occupancy_grid() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("room.ply");
        room(&path);
        // The released model's grid, with fusion widths of the substitute features.
        let c = SceneNeeds {
            point_features: Some((DESCRIPTOR_DIM, 3)),
            occupancy: Some([24, 48, 48]),
        };
        let anchor = [0.5, 0.5, 0.52];
        let s = SceneInput::load(&path, anchor, &c).unwrap();
        let p = s.points.as_ref().unwrap();
        assert_eq!((p.len(), p.spatial_dim, p.semantic_dim), (2000, 8, 3));
        // Every sampled point lies in the room, anchored; box-top points are red and face up.
        for (k, q) in p.coords.iter().enumerate() {
            let z = q[2] + anchor[2];
            assert!(z.abs() < 1e-6 || (z - 0.7).abs() < 1e-6, "{q:?}");
            let rgb = &p.semantic[3 * k..3 * k + 3];
            if (z - 0.7).abs() < 1e-6 {
                assert!(rgb[0] > 0.9 && rgb[1] < 0.1, "{rgb:?}");
            }
            let d = &p.spatial[8 * k..8 * k + 8];
            // Height above the floor (descriptor entry 6) is the world z.
            assert!((d[6] - z).abs() < 1e-6);
        }
        // Occupancy over the 2.4 × 2.4 × 1.2 m box centred on the anchor (5 cm cells): the
        // floor sits 0.52 m below the anchor, in z cell ⌊(0.6 − 0.52) / 0.05⌋ = 1; the top,
        // 0.18 m above it, in cell ⌊0.78 / 0.05⌋ = 15.
        let (g, shape) = s.occupancy.clone().unwrap();
        assert_eq!(shape, [24, 48, 48]);
        let layer = |z: usize| g[z * 48 * 48..(z + 1) * 48 * 48].iter().sum::<f32>();
        assert!(
            layer(1) > 0.0 && layer(15) > 0.0,
            "{} {}",
            layer(1),
            layer(15)
        );
        let filled: f32 = g.iter().sum();
        assert!(
            (layer(1) + layer(15) - filled).abs() < 1e-6,
            "only those two layers"
        );

        // The same file for a model whose fusion takes the released widths is refused, naming
        // what to give instead; with the fusion off, it gives the grid only.
        let released = SceneNeeds {
            point_features: Some((1536, 768)),
            ..c
        };
        let e = SceneInput::load(&path, anchor, &released)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("1536-D geometric") && e.contains("bundle directory"),
            "{e}"
        );
        let global_only = SceneNeeds {
            point_features: None,
            ..released
        };
        let s2 = SceneInput::load(&path, anchor, &global_only).unwrap();
        assert!(s2.points.is_none());
        assert_eq!(s2.occupancy, s.occupancy);
        // A grid file of the wrong shape, and one with NaN.
        let npy = dir.path().join("occ.npy");
        crate::occupancy::write_occupancy_npy(&npy, &[0.0; 8], [2, 2, 2]).unwrap();
        let e = SceneInput::load(&npy, anchor, &global_only)
            .unwrap_err()
            .to_string();
        assert!(e.contains("[2, 2, 2]") && e.contains("[24, 48, 48]"), "{e}");
        let mut nan = vec![0.0; 24 * 48 * 48];
        nan[5] = f32::NAN;
        crate::occupancy::write_occupancy_npy(&npy, &nan, [24, 48, 48]).unwrap();
        let e = SceneInput::load(&npy, anchor, &global_only)
            .unwrap_err()
            .to_string();
        assert!(e.contains("non-finite"), "{e}");
        // A grid alone cannot feed the point fusion.
        let e = SceneInput::load(&npy, anchor, &c).unwrap_err().to_string();
        assert!(e.contains("per-point features"), "{e}");
        // A file that does not parse keeps its reader's error as the source.
        let junk = dir.path().join("junk.ply");
        std::fs::write(&junk, b"not a ply").unwrap();
        let e = SceneInput::load(&junk, anchor, &c).unwrap_err();
        assert!(matches!(e, Error::SceneFile { .. }), "{e}");
        assert!(std::error::Error::source(&e).is_some());
        assert!(e.to_string().contains("junk.ply"), "{e}");
    }
}
