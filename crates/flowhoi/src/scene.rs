//! Scene inputs of scene-conditioned interaction models (the released HOT3D variant, spec
//! §1.9 and §3): what `--scene` reads, and how it becomes the model's [`SceneInputs`].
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
//! transition-frame object position, [`crate::generate::InitialState::anchor`]) is subtracted,
//! as the released loader subtracts its per-interaction anchor. Where the model takes an
//! occupancy grid and none is given, it is computed from the scene's points over a box of
//! [`OCCUPANCY_EXTENT`] centred on the anchor. How the released maps were made is not in the
//! release (spec §1.9), so that box is this crate's documented choice, not theirs.

use std::path::Path;

use burn::tensor::{Bool, Device, Tensor, TensorData};
use flowhoi_flow::dit::{SceneConfig, SceneInputs};
use flowhoi_scene_tokens::features::{DESCRIPTOR_DIM, PointFeatures, geometric_descriptor};
use flowhoi_scene_tokens::fps::{Start, farthest_point_sampling};
use flowhoi_scene_tokens::occupancy::{OccupancySpec, occupancy, read_occupancy_npy};
use flowhoi_scene_tokens::ply::{Scene, read_ply};

use crate::generate::GenerateError;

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

fn bad(path: &Path, reason: impl std::fmt::Display) -> GenerateError {
    GenerateError::Input {
        what: path.display().to_string(),
        reason: reason.to_string(),
    }
}

impl SceneInput {
    /// Reads the scene at `path` (see the module docs for the forms) for a model of `config`,
    /// with `anchor` subtracted from its coordinates.
    ///
    /// # Errors
    /// [`GenerateError::Input`] naming the path: a missing or malformed file, a form the model
    /// cannot use (a `.ply` for a model whose fusion takes Concerto/SceneSplat features,
    /// features of other widths, a grid of another shape, a grid for a model without the ViT),
    /// no valid point, or a model that takes no scene at all.
    pub fn load(
        path: &Path,
        anchor: [f32; 3],
        config: &SceneConfig,
    ) -> Result<Self, GenerateError> {
        if config.fusion.is_none() && config.vit.is_none() {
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
            points = Some(PointFeatures::load_bundle(path, anchor).map_err(|e| bad(path, e))?);
            let occ = path.join("occupancy.npy");
            if occ.exists() {
                grid = Some(read_occupancy_npy(&occ).map_err(|e| bad(&occ, e))?);
            }
        } else {
            match ext.as_str() {
                "ply" => {
                    let scene = read_ply(path).map_err(|e| bad(path, e))?;
                    let world = scene.positions();
                    if let Some(f) = &config.fusion {
                        if f.spatial_dim != DESCRIPTOR_DIM || f.semantic_dim != 3 {
                            return Err(bad(
                                path,
                                format!(
                                    "the model's point fusion takes {}-D geometric and {}-D \
                                     semantic features per point (Concerto and SceneSplat for \
                                     the released model), which a .ply does not carry: give a \
                                     bundle directory (features.npy, semantic.npy, coords.npy) \
                                     or a .safetensors of them",
                                    f.spatial_dim, f.semantic_dim
                                ),
                            ));
                        }
                        points = Some(substitute_features(path, &scene, anchor)?);
                    }
                    cloud = Some(world.iter().map(|&p| anchored(p, anchor)).collect());
                }
                "safetensors" => {
                    let mut f = PointFeatures::from_safetensors(path).map_err(|e| bad(path, e))?;
                    f.coords.iter_mut().for_each(|c| *c = anchored(*c, anchor));
                    points = Some(f);
                }
                "npy" => grid = Some(read_occupancy_npy(path).map_err(|e| bad(path, e))?),
                _ => {
                    return Err(bad(
                        path,
                        "expected a bundle directory, a .safetensors of point features, a \
                         .ply or a .npy occupancy grid",
                    ));
                }
            }
        }
        match (&config.fusion, &points) {
            (Some(f), Some(p)) => {
                if (p.spatial_dim, p.semantic_dim) != (f.spatial_dim, f.semantic_dim) {
                    return Err(bad(
                        path,
                        format!(
                            "{}-D geometric and {}-D semantic features; the model takes {}-D \
                             and {}-D",
                            p.spatial_dim, p.semantic_dim, f.spatial_dim, f.semantic_dim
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
        let occupancy = match &config.vit {
            Some(v) => {
                let shape = [v.channels, v.image_size, v.image_size];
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
                        occupancy(&pts, &spec).map_err(|e| bad(path, e))?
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
            points: if config.fusion.is_some() {
                points
            } else {
                None
            },
            occupancy,
            source: path.display().to_string(),
        })
    }

    /// The batch tensors (`batch` copies of the scene).
    pub fn to_inputs(&self, batch: usize, device: &Device) -> SceneInputs {
        let rep = |v: &[f32]| -> Vec<f32> { (0..batch).flat_map(|_| v.iter().copied()).collect() };
        let mut s = SceneInputs::default();
        if let Some(p) = &self.points {
            let n = p.len();
            let t3 = |v: Vec<f32>, d: usize| {
                Tensor::<3>::from_data(TensorData::new(v, [batch, n, d]), device)
            };
            s.spatial = Some(t3(rep(&p.spatial), p.spatial_dim));
            s.semantic = Some(t3(rep(&p.semantic), p.semantic_dim));
            let xyz: Vec<f32> = p.coords.iter().flatten().copied().collect();
            s.coords = Some(t3(rep(&xyz), 3));
            let mask: Vec<bool> = (0..batch).flat_map(|_| p.mask.iter().copied()).collect();
            s.mask = Some(Tensor::<2, Bool>::from_data(
                TensorData::new(mask, [batch, n]),
                device,
            ));
        }
        if let Some((g, [z, y, x])) = &self.occupancy {
            s.occupancy = Some(Tensor::<4>::from_data(
                TensorData::new(rep(g), [batch, *z, *y, *x]),
                device,
            ));
        }
        s
    }
}

/// `p` relative to the anchor.
fn anchored(p: [f32; 3], anchor: [f32; 3]) -> [f32; 3] {
    [p[0] - anchor[0], p[1] - anchor[1], p[2] - anchor[2]]
}

/// The substitute point features of a `.ply`: [`FPS_POINTS`] farthest points (seeded start 0),
/// the geometric descriptor of each over the whole cloud (ground at `z = 0`) and its RGB.
fn substitute_features(
    path: &Path,
    scene: &Scene,
    anchor: [f32; 3],
) -> Result<PointFeatures, GenerateError> {
    let world = scene.positions();
    if world.is_empty() {
        return Err(bad(path, "no points"));
    }
    let idx = farthest_point_sampling(world, FPS_POINTS.min(world.len()), Start::Seeded(0))
        .map_err(|e| bad(path, e))?;
    let spatial =
        geometric_descriptor(world, &idx, DESCRIPTOR_RADIUS, 0.0).map_err(|e| bad(path, e))?;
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
        .map_err(|e| bad(path, e))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use flowhoi_flow::dit::{DitConfig, FusionConfig};
    use flowhoi_scene_tokens::ply::{GaussianSplats, write_splats_ply};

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
        let mut c = SceneConfig::released(DitConfig::flowhoi_interaction());
        c.fusion = Some(FusionConfig {
            spatial_dim: DESCRIPTOR_DIM,
            semantic_dim: 3,
            ..FusionConfig::released()
        });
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
        let released = SceneConfig::released(DitConfig::flowhoi_interaction());
        let e = SceneInput::load(&path, anchor, &released)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("1536-D geometric") && e.contains("bundle directory"),
            "{e}"
        );
        let global_only = SceneConfig {
            fusion: None,
            ..released.clone()
        };
        let s2 = SceneInput::load(&path, anchor, &global_only).unwrap();
        assert!(s2.points.is_none());
        assert_eq!(s2.occupancy, s.occupancy);
        // A grid file of the wrong shape, and one with NaN.
        let npy = dir.path().join("occ.npy");
        flowhoi_scene_tokens::occupancy::write_occupancy_npy(&npy, &[0.0; 8], [2, 2, 2]).unwrap();
        let e = SceneInput::load(&npy, anchor, &global_only)
            .unwrap_err()
            .to_string();
        assert!(e.contains("[2, 2, 2]") && e.contains("[24, 48, 48]"), "{e}");
        let mut nan = vec![0.0; 24 * 48 * 48];
        nan[5] = f32::NAN;
        flowhoi_scene_tokens::occupancy::write_occupancy_npy(&npy, &nan, [24, 48, 48]).unwrap();
        let e = SceneInput::load(&npy, anchor, &global_only)
            .unwrap_err()
            .to_string();
        assert!(e.contains("non-finite"), "{e}");
        // A grid alone cannot feed the point fusion.
        let e = SceneInput::load(&npy, anchor, &c).unwrap_err().to_string();
        assert!(e.contains("per-point features"), "{e}");

        // Batch tensors.
        let inputs = s.to_inputs(2, &Device::default());
        assert_eq!(inputs.spatial.unwrap().dims(), [2, 2000, 8]);
        assert_eq!(inputs.mask.unwrap().dims(), [2, 2000]);
        assert_eq!(inputs.occupancy.unwrap().dims(), [2, 24, 48, 48]);
    }
}
