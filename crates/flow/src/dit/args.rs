//! Building a [`DitConfig`] from a released `args.json` (spec §7.1–§7.4), and checking it
//! against the checkpoint's tensor shapes.

use std::path::Path;

use flowhoi_hoi_repr::FrameLayout;
use serde_json::Value;

use crate::dit::config::{BPS_ENCODER_HIDDEN, DitConfig, PoseCondType};
use crate::dit::scene::{FusionConfig, SceneConfig, VitConfig};
use crate::error::{Error, Result};
use crate::weights::WeightMap;

fn get_bool(v: &Value, key: &str, default: bool) -> bool {
    v.get(key).and_then(Value::as_bool).unwrap_or(default)
}

fn get_usize(v: &Value, key: &str, default: usize) -> Result<usize> {
    match v.get(key) {
        None | Some(Value::Null) => Ok(default),
        Some(x) => x
            .as_u64()
            .map(|n| n as usize)
            .ok_or_else(|| Error::InvalidConfig {
                reason: format!("args.json: `{key}` is not a non-negative integer: {x}"),
            }),
    }
}

fn get_str<'a>(v: &'a Value, key: &str, default: &'a str) -> &'a str {
    v.get(key).and_then(Value::as_str).unwrap_or(default)
}

/// `E_txt` from the T5 model name (spec §2.1).
fn text_dim(t5: &str) -> usize {
    if t5.contains("xxl") {
        4096
    } else if t5.contains("xl") {
        2048
    } else if t5.contains("large") {
        1024
    } else if t5.contains("base") {
        768
    } else if t5.contains("small") {
        512
    } else {
        1024
    }
}

/// Reads an `args.json` file as JSON.
fn read_args(path: &Path) -> Result<Value> {
    let err = |reason: String| Error::Checkpoint {
        path: path.to_path_buf(),
        reason,
    };
    let text = flowhoi_hoi_repr::npy::read_text(path).map_err(|e| err(e.to_string()))?;
    serde_json::from_str(&text).map_err(|e| err(format!("not JSON: {e}")))
}

/// The text width a checkpoint takes: the input width of `text_proj.0.weight`
/// (`[latent, E_txt]`).
fn text_width(weights: &WeightMap) -> Option<usize> {
    match weights.get("text_proj.0.weight")?.shape[..] {
        [_, width] => Some(width),
        _ => None,
    }
}

impl DitConfig {
    /// Reads a released `args.json`.
    ///
    /// # Errors
    /// [`Error::Checkpoint`] if unreadable or not JSON; as [`DitConfig::from_args_value`].
    pub fn from_args_json(path: impl AsRef<Path>) -> Result<Self> {
        DitConfig::from_args_value(&read_args(path.as_ref())?)
    }

    /// The configuration of a released run: [`DitConfig::from_args_json`], except that the
    /// text width is read off the checkpoint's `text_proj.0.weight` (`[latent, E_txt]`).
    ///
    /// The released factory derives `E_txt` from `t5_model_name` (spec §2.1), and for the
    /// published flan-t5 checkpoints the two agree. A checkpoint trained with another encoder
    /// carries its true width in the projection, which is the only width it can take.
    ///
    /// # Errors
    /// As [`DitConfig::from_args_json`].
    ///
    /// # Example
    /// ```
    /// use flowhoi_flow::dit::DitConfig;
    /// use flowhoi_flow::weights::{RawTensor, WeightMap};
    /// let dir = tempfile::tempdir()?;
    /// let args = dir.path().join("args.json");
    /// std::fs::write(&args, r#"{"arch": "dit", "t5_model_name": "google/flan-t5-large"}"#)?;
    /// let mut w = WeightMap::new("model000000300.pt");
    /// w.insert("text_proj.0.weight", RawTensor { shape: vec![512, 64], data: vec![0.0; 512 * 64] });
    /// assert_eq!(DitConfig::from_args_json(&args)?.text_dim, 1024);
    /// assert_eq!(DitConfig::from_released(&args, &w)?.text_dim, 64);
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn from_released(args: impl AsRef<Path>, weights: &WeightMap) -> Result<Self> {
        let mut config = DitConfig::from_args_json(args)?;
        config.text_dim = text_width(weights).unwrap_or(config.text_dim);
        Ok(config)
    }

    /// The configuration the released model factory builds from these options, with the
    /// parser defaults for absent keys (spec §7.2).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for an architecture that is not a DiT, the scene variant (see
    /// [`SceneConfig::from_args_value`]), a bad `pose_cond_type`, or a malformed number.
    ///
    /// # Example
    /// ```
    /// use flowhoi_flow::dit::DitConfig;
    /// let v = serde_json::json!({"arch": "dit_v12_prenorm", "dataset": "grab", "traj_only": true,
    ///     "hands_only": true, "latent_dim": 256, "ff_size": 512, "use_bps": true});
    /// let c = DitConfig::from_args_value(&v)?;
    /// assert_eq!((c.n_feats, c.latent_dim, c.heads, c.text_dim), (108, 256, 8, 1024));
    /// # Ok::<(), flowhoi_flow::Error>(())
    /// ```
    pub fn from_args_value(v: &Value) -> Result<Self> {
        let version = get_str(v, "dit_version", "base");
        if version != "base" {
            return Err(Error::InvalidConfig {
                reason: format!(
                    "dit_version `{version}`: not the base DiT (the scene DiT is built by \
                     SceneConfig::from_args_value)"
                ),
            });
        }
        base_config(v)
    }

    /// Cross-checks the sizes against a checkpoint's tensors (spec §7.4): width, input width,
    /// frame width, feed-forward width, layer count and the base DiT's 9 modulation chunks.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming every size that disagrees.
    pub fn check_against(&self, w: &WeightMap) -> Result<()> {
        let shape = |k: &str| w.get(k).map(|t| t.shape.clone());
        let mut problems = Vec::new();
        let mut expect = |what: &str, got: Option<usize>, want: usize| match got {
            Some(g) if g == want => {}
            Some(g) => problems.push(format!("{what}: options say {want}, checkpoint has {g}")),
            None => problems.push(format!("{what}: tensor missing")),
        };
        let pe = shape("input_process.poseEmbedding.weight");
        expect("latent_dim", pe.as_ref().map(|s| s[0]), self.latent_dim);
        expect(
            "input width",
            pe.as_ref().and_then(|s| s.get(1).copied()),
            self.input_width(),
        );
        expect(
            "njoints",
            shape("output_process.poseFinal.linear.weight").map(|s| s[0]),
            self.n_feats,
        );
        expect(
            "ff_size",
            shape("seqTransEncoder.layers.0.linear1.weight").map(|s| s[0]),
            self.ff_size,
        );
        let layers = (0..)
            .take_while(|i| {
                w.get(&format!("seqTransEncoder.layers.{i}.linear1.weight"))
                    .is_some()
            })
            .count();
        expect("layers", Some(layers), self.layers);
        expect(
            "modulation chunks",
            shape("seqTransEncoder.layers.0.adaLN_modulation.1.weight")
                .map(|s| s[0] / self.latent_dim.max(1)),
            9,
        );
        if problems.is_empty() {
            Ok(())
        } else {
            Err(Error::InvalidConfig {
                reason: problems.join("; "),
            })
        }
    }
}

/// The base DiT options shared by both versions (spec §2.1, §7.2).
fn base_config(v: &Value) -> Result<DitConfig> {
    let bad = |reason: String| Err(Error::InvalidConfig { reason });
    let arch = get_str(v, "arch", "trans_enc");
    if !arch.starts_with("dit") {
        return bad(format!("arch `{arch}` is not a DiT"));
    }
    // The released option logic: the full frame, or the parts its flags keep.
    let mut njoints = FrameLayout::GRAB_117.dim();
    if get_bool(v, "wrist_only", false) {
        njoints = 27;
    } else if get_bool(v, "drop_redundant", false) {
        njoints = 81;
    }
    if get_bool(v, "use_contacts", false) {
        njoints += 42;
    }
    if get_bool(v, "traj_only", false) {
        njoints = if get_bool(v, "hands_only", false) || get_bool(v, "pre_grasp", false) {
            FrameLayout::GRASP_108.dim()
        } else if get_bool(v, "obj_only", false) {
            9
        } else {
            99
        };
    }
    let pose_cond_type = match get_str(v, "pose_cond_type", "full") {
        "full" => PoseCondType::Full,
        "grasp" => PoseCondType::Grasp,
        other => return bad(format!("pose_cond_type `{other}`")),
    };
    let config = DitConfig {
        n_feats: njoints,
        latent_dim: get_usize(v, "latent_dim", 512)?,
        ff_size: get_usize(v, "ff_size", 1024)?,
        layers: get_usize(v, "layers", 8)?,
        heads: get_usize(v, "heads", 8)?,
        text_dim: text_dim(get_str(v, "t5_model_name", "google/flan-t5-large")),
        use_pose_cond: get_bool(v, "use_pose_cond", false),
        pose_cond_type,
        grasp_frame: get_usize(v, "grasp_frame", 49)?,
        use_bps: get_bool(v, "use_bps", false),
        bps_dim: get_usize(v, "bps_dim", 3072)?,
        bps_hidden: get_usize(v, "bps_hidden_dim", 256)?,
        bps_encoder_hidden: BPS_ENCODER_HIDDEN,
    };
    config.validate()?;
    Ok(config)
}

impl SceneConfig {
    /// The scene DiT the released factory builds from these options (`dit_version = "scene"`,
    /// spec §3.1): the base sizes as [`DitConfig::from_args_value`] reads them, the point fusion
    /// with `use_scene_fusion` and the occupancy ViT with `use_scene_global`, each with its
    /// option widths and the parser defaults. The Perceiver is always 256 latents, 2 layers and
    /// 8 heads (the factory ignores `scene_perceiver_*` options, spec §3.1 note); use
    /// [`SceneConfig::from_released`] to take the latents and layers off a checkpoint.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for another `dit_version`, or as
    /// [`DitConfig::from_args_value`] and [`SceneConfig::validate`].
    ///
    /// # Example
    /// ```
    /// use flowhoi_flow::dit::SceneConfig;
    /// let v = serde_json::json!({"arch": "dit", "dataset": "hot3d", "dit_version": "scene",
    ///     "use_scene_fusion": true, "use_scene_global": true, "use_bps": true});
    /// let c = SceneConfig::from_args_value(&v)?;
    /// assert_eq!(c.fusion.unwrap().spatial_dim, 1536);
    /// assert_eq!((c.vit.unwrap().image_size, c.vit.unwrap().patch_size), (48, 12));
    /// # Ok::<(), flowhoi_flow::Error>(())
    /// ```
    pub fn from_args_value(v: &Value) -> Result<Self> {
        let version = get_str(v, "dit_version", "base");
        if version != "scene" {
            return Err(Error::InvalidConfig {
                reason: format!("dit_version `{version}`: not the scene DiT"),
            });
        }
        let base = base_config(v)?;
        let fusion = if get_bool(v, "use_scene_fusion", false) {
            let d = FusionConfig::released();
            Some(FusionConfig {
                spatial_dim: get_usize(v, "scene_fusion_spatial_dim", d.spatial_dim)?,
                semantic_dim: get_usize(v, "scene_fusion_semantic_dim", d.semantic_dim)?,
                hidden_dim: get_usize(v, "scene_fusion_hidden_dim", d.hidden_dim)?,
                xyz_freqs: get_usize(v, "scene_fusion_xyz_freqs", d.xyz_freqs)?,
                xyz_enc_dim: get_usize(v, "scene_fusion_xyz_enc_dim", d.xyz_enc_dim)?,
                ..d
            })
        } else {
            None
        };
        let vit = if get_bool(v, "use_scene_global", false) {
            let d = VitConfig::released();
            let size = get_usize(v, "scene_size", d.image_size)?;
            Some(VitConfig {
                image_size: size,
                patch_size: size / 4,
                channels: get_usize(v, "scene_channels", d.channels)?,
                dim: get_usize(v, "vit_dim", d.dim)?,
                depth: get_usize(v, "vit_depth", d.depth)?,
                heads: get_usize(v, "vit_heads", d.heads)?,
                mlp_dim: get_usize(v, "vit_mlp_dim", d.mlp_dim)?,
                ..d
            })
        } else {
            None
        };
        let config = SceneConfig { base, fusion, vit };
        config.validate()?;
        Ok(config)
    }

    /// The configuration of a released scene run: [`SceneConfig::from_args_value`] on its
    /// `args.json`, with the text width read off `text_proj.0.weight` (as
    /// [`DitConfig::from_released`]) and the Perceiver's latents and layers off
    /// `scene_encoder.latent_queries` and `scene_encoder.layers.*` (256 and 2 in every
    /// released checkpoint; the heads, which no tensor shape shows, stay 8).
    ///
    /// # Errors
    /// As [`DitConfig::from_args_json`] and [`SceneConfig::from_args_value`].
    pub fn from_released(args: impl AsRef<Path>, weights: &WeightMap) -> Result<Self> {
        let mut config = SceneConfig::from_args_value(&read_args(args.as_ref())?)?;
        config.base.text_dim = text_width(weights).unwrap_or(config.base.text_dim);
        if let Some(f) = &mut config.fusion {
            if let Some(q) = weights.get("scene_encoder.latent_queries")
                && let [k, _] = q.shape[..]
            {
                f.latents = k;
            }
            let layers = (0..)
                .take_while(|j| {
                    weights
                        .get(&format!("scene_encoder.layers.{j}.norm1.weight"))
                        .is_some()
                })
                .count();
            if layers > 0 {
                f.perceiver_layers = layers;
            }
        }
        config.validate()?;
        Ok(config)
    }
}

/// A released run's network, by the `dit_version` of its `args.json`.
#[derive(Debug, Clone, PartialEq)]
pub enum ReleasedConfig {
    /// `base`: the HOIDiT (spec §2).
    Base(DitConfig),
    /// `scene`: the scene-conditioned HOIDiT (spec §3).
    Scene(SceneConfig),
}

impl ReleasedConfig {
    /// [`DitConfig::from_released`] or [`SceneConfig::from_released`], whichever the options'
    /// `dit_version` names.
    ///
    /// # Errors
    /// As those two; [`Error::InvalidConfig`] for an unknown `dit_version`.
    pub fn from_released(args: impl AsRef<Path>, weights: &WeightMap) -> Result<Self> {
        let args = args.as_ref();
        match get_str(&read_args(args)?, "dit_version", "base") {
            "base" => DitConfig::from_released(args, weights).map(ReleasedConfig::Base),
            "scene" => SceneConfig::from_released(args, weights).map(ReleasedConfig::Scene),
            other => Err(Error::InvalidConfig {
                reason: format!(
                    "{}: dit_version `{other}` (known: base, scene)",
                    args.display()
                ),
            }),
        }
    }
}
