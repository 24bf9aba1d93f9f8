//! `SceneHoiDit`: the released scene-conditioned interaction model (spec §3), in burn.
//!
//! On top of the HOIDiT (§2): per-point gated fusion of geometric and semantic features with a
//! Fourier encoding of the coordinates (§3.3), a Perceiver that compresses the points into `K`
//! latent scene tokens (§3.4), an occupancy ViT whose class token is added to the timestep
//! condition (§3.5), and blocks with 12 modulation chunks that attend to text and scene tokens
//! in turn (§3.6). Parameters sit at the released state-dict keys.
//!
//! The paper's supplementary Sec. A describes the scene fusion as bidirectional cross-attention;
//! the released code (and so the released checkpoint) uses the gated fusion + Perceiver here.

use burn::module::{Module, Param};
use burn::tensor::activation::{gelu, sigmoid, softmax};
use burn::tensor::module::linear;
use burn::tensor::{Bool, Device, Tensor, TensorData};

use flowhoi_scene_tokens::fourier::fourier_features;
use flowhoi_scene_tokens::input::{SceneInput, SceneNeeds};

use crate::dit::config::DitConfig;
use crate::dit::layers::{KeyValue, LayerNorm, Linear, MultiheadAttention};
use crate::dit::model::{
    DitBlock, DitInput, EncodedText, HoiDit, LN_EPS, check_dims, feed_forward, guided,
};
use crate::error::{Error, Result};
use crate::weights::{WeightMap, param, raw};

/// The gated point fusion's widths (spec §3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FusionConfig {
    /// Geometric (Concerto) feature width `E_sp` (1536).
    pub spatial_dim: usize,
    /// Semantic (SceneSplat) feature width `E_se` (768).
    pub semantic_dim: usize,
    /// Fusion hidden and output width `H_s` (512).
    pub hidden_dim: usize,
    /// Fourier frequencies `n_f` (16).
    pub xyz_freqs: usize,
    /// Coordinate encoding width `E_xyz` (64).
    pub xyz_enc_dim: usize,
    /// Perceiver latents `K` (256 in every released model, spec §3.1 note).
    pub latents: usize,
    /// Perceiver layers `L_p` (2).
    pub perceiver_layers: usize,
    /// Perceiver heads `H_p` (8).
    pub perceiver_heads: usize,
}

/// The occupancy ViT (vit_pytorch 1.4.4 `ViT`, spec §3.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VitConfig {
    /// Grid side (`scene_size`, 48).
    pub image_size: usize,
    /// Patch side (`scene_size / 4`, 12).
    pub patch_size: usize,
    /// Input channels, the grid's height cells (`scene_channels`, 24).
    pub channels: usize,
    /// Token width (`vit_dim`, 1024).
    pub dim: usize,
    /// Transformer layers (`vit_depth`, 6).
    pub depth: usize,
    /// Heads (`vit_heads`, 16).
    pub heads: usize,
    /// Width per head (64, the library default).
    pub dim_head: usize,
    /// MLP width (`vit_mlp_dim`, 2048).
    pub mlp_dim: usize,
}

impl VitConfig {
    /// The released HOT3D scene ViT.
    pub fn released() -> Self {
        VitConfig {
            image_size: 48,
            patch_size: 12,
            channels: 24,
            dim: 1024,
            depth: 6,
            heads: 16,
            dim_head: 64,
            mlp_dim: 2048,
        }
    }

    /// Checks that the ViT can be built.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for zero sizes or a patch that does not tile the grid.
    pub fn validate(&self) -> Result<()> {
        if self.patch_size == 0 || !self.image_size.is_multiple_of(self.patch_size) {
            return Err(Error::InvalidConfig {
                reason: format!(
                    "ViT patch {} must tile {}",
                    self.patch_size, self.image_size
                ),
            });
        }
        if [
            self.channels,
            self.dim,
            self.depth,
            self.heads,
            self.dim_head,
            self.mlp_dim,
        ]
        .contains(&0)
        {
            return Err(Error::InvalidConfig {
                reason: format!("ViT sizes must be positive: {self:?}"),
            });
        }
        Ok(())
    }

    fn patches(&self) -> usize {
        (self.image_size / self.patch_size).pow(2)
    }

    fn patch_dim(&self) -> usize {
        self.channels * self.patch_size * self.patch_size
    }
}

impl FusionConfig {
    /// The released widths.
    pub fn released() -> Self {
        FusionConfig {
            spatial_dim: 1536,
            semantic_dim: 768,
            hidden_dim: 512,
            xyz_freqs: 16,
            xyz_enc_dim: 64,
            latents: 256,
            perceiver_layers: 2,
            perceiver_heads: 8,
        }
    }
}

/// The scene model's configuration: the base DiT plus the optional scene branches.
///
/// # Example
/// ```
/// use flowhoi_flow::dit::{DitConfig, SceneConfig};
/// let c = SceneConfig::released(DitConfig::flowhoi_interaction());
/// assert_eq!(c.fusion.unwrap().latents, 256);
/// assert_eq!(c.vit.unwrap().patch_size, 12);
/// c.validate()?;
/// # Ok::<(), flowhoi_flow::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    /// The DiT itself (`layers` scene blocks).
    pub base: DitConfig,
    /// Point fusion and Perceiver (`use_scene_fusion`).
    pub fusion: Option<FusionConfig>,
    /// Occupancy ViT (`use_scene_global`).
    pub vit: Option<VitConfig>,
}

impl SceneConfig {
    /// What scene inputs a model of this configuration takes, for
    /// [`SceneInput::load`](flowhoi_scene_tokens::input::SceneInput::load).
    pub fn scene_needs(&self) -> SceneNeeds {
        SceneNeeds {
            point_features: self.fusion.map(|f| (f.spatial_dim, f.semantic_dim)),
            occupancy: self.vit.map(|v| [v.channels, v.image_size, v.image_size]),
        }
    }

    /// Both scene branches with the released widths around `base`.
    pub fn released(base: DitConfig) -> Self {
        SceneConfig {
            base,
            fusion: Some(FusionConfig::released()),
            vit: Some(VitConfig::released()),
        }
    }

    /// Checks that the configuration can be built.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for zero sizes, heads that do not divide their width, or a
    /// patch that does not tile the grid.
    pub fn validate(&self) -> Result<()> {
        self.base.validate()?;
        let bad = |reason: String| Err(Error::InvalidConfig { reason });
        if let Some(f) = &self.fusion {
            if [
                f.spatial_dim,
                f.semantic_dim,
                f.hidden_dim,
                f.xyz_freqs,
                f.xyz_enc_dim,
            ]
            .contains(&0)
                || f.latents == 0
                || f.perceiver_heads == 0
            {
                return bad(format!("scene fusion sizes must be positive: {f:?}"));
            }
            if !self.base.latent_dim.is_multiple_of(f.perceiver_heads) {
                return bad("Perceiver heads must divide latent_dim".into());
            }
            if f.xyz_freqs > 24 {
                return bad(format!("xyz_freqs {} > 24", f.xyz_freqs));
            }
        }
        if let Some(v) = &self.vit {
            v.validate()?;
        }
        Ok(())
    }
}

/// Gated fusion of per-point features (spec §3.3), `scene_fusion.*`.
#[derive(Module, Debug)]
pub struct GatedSceneFusion {
    /// `spatial_proj.0`.
    pub spatial_proj_0: Linear,
    /// `spatial_proj.1`.
    pub spatial_proj_1: LayerNorm,
    /// `semantic_proj.0`.
    pub semantic_proj_0: Linear,
    /// `semantic_proj.1`.
    pub semantic_proj_1: LayerNorm,
    /// `gate`: the channel gate's logits, `[H_s]`.
    pub gate: Param<Tensor<1>>,
    /// `xyz_proj.0`.
    pub xyz_proj_0: Linear,
    /// `xyz_proj.2`.
    pub xyz_proj_2: Linear,
    /// `output_proj.0`.
    pub output_proj_0: Linear,
    /// `output_proj.1`.
    pub output_proj_1: LayerNorm,
    /// Fourier frequencies.
    #[module(skip)]
    pub xyz_freqs: usize,
}

impl GatedSceneFusion {
    fn load(w: &mut WeightMap, p: &str, f: &FusionConfig, device: &Device) -> Self {
        let h = f.hidden_dim;
        GatedSceneFusion {
            spatial_proj_0: Linear::load(
                w,
                &format!("{p}.spatial_proj.0"),
                f.spatial_dim,
                h,
                device,
            ),
            spatial_proj_1: LayerNorm::load(w, &format!("{p}.spatial_proj.1"), h, LN_EPS, device),
            semantic_proj_0: Linear::load(
                w,
                &format!("{p}.semantic_proj.0"),
                f.semantic_dim,
                h,
                device,
            ),
            semantic_proj_1: LayerNorm::load(w, &format!("{p}.semantic_proj.1"), h, LN_EPS, device),
            gate: param(w.take(&format!("{p}.gate"), &[h]), device),
            xyz_proj_0: Linear::load(
                w,
                &format!("{p}.xyz_proj.0"),
                6 * f.xyz_freqs,
                f.xyz_enc_dim,
                device,
            ),
            xyz_proj_2: Linear::load(
                w,
                &format!("{p}.xyz_proj.2"),
                f.xyz_enc_dim,
                f.xyz_enc_dim,
                device,
            ),
            output_proj_0: Linear::load(
                w,
                &format!("{p}.output_proj.0"),
                h + f.xyz_enc_dim,
                h,
                device,
            ),
            output_proj_1: LayerNorm::load(w, &format!("{p}.output_proj.1"), h, LN_EPS, device),
            xyz_freqs: f.xyz_freqs,
        }
    }

    fn save(&self, w: &mut WeightMap, p: &str) -> Result<()> {
        self.spatial_proj_0
            .save(w, &format!("{p}.spatial_proj.0"))?;
        self.spatial_proj_1
            .save(w, &format!("{p}.spatial_proj.1"))?;
        self.semantic_proj_0
            .save(w, &format!("{p}.semantic_proj.0"))?;
        self.semantic_proj_1
            .save(w, &format!("{p}.semantic_proj.1"))?;
        w.insert(format!("{p}.gate"), raw(&self.gate.val())?);
        self.xyz_proj_0.save(w, &format!("{p}.xyz_proj.0"))?;
        self.xyz_proj_2.save(w, &format!("{p}.xyz_proj.2"))?;
        self.output_proj_0.save(w, &format!("{p}.output_proj.0"))?;
        self.output_proj_1.save(w, &format!("{p}.output_proj.1"))
    }

    /// Fourier features of `coords` `[B, N, 3]`, `[B, N, 6·n_f]`, formed on the host exactly
    /// as the released code forms them (`flowhoi_scene_tokens::fourier`).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] if the coordinates cannot be read back.
    pub fn fourier(&self, coords: &Tensor<3>) -> Result<Tensor<3>> {
        let [b, n, _] = coords.dims();
        let xyz = raw(coords)?;
        let f = fourier_features(&xyz.data, self.xyz_freqs).map_err(|e| Error::InvalidConfig {
            reason: format!("Fourier features: {e}"),
        })?;
        Ok(Tensor::from_data(
            TensorData::new(f, [b, n, 6 * self.xyz_freqs]),
            &coords.device(),
        ))
    }

    /// `[B, N, H_s]` from geometric `[B, N, E_sp]`, semantic `[B, N, E_se]` features and
    /// coordinates `[B, N, 3]` (the validity mask is not used here, as released).
    ///
    /// # Errors
    /// As [`GatedSceneFusion::fourier`].
    pub fn forward(
        &self,
        spatial: Tensor<3>,
        semantic: Tensor<3>,
        coords: &Tensor<3>,
    ) -> Result<Tensor<3>> {
        let s = self
            .spatial_proj_1
            .forward(self.spatial_proj_0.forward(spatial));
        let m = self
            .semantic_proj_1
            .forward(self.semantic_proj_0.forward(semantic));
        let h = s.dims()[2];
        let fused = s + sigmoid(self.gate.val()).reshape([1, 1, h]) * m;
        let x = self
            .xyz_proj_2
            .forward(gelu(self.xyz_proj_0.forward(self.fourier(coords)?)));
        Ok(self
            .output_proj_1
            .forward(self.output_proj_0.forward(Tensor::cat(vec![fused, x], 2))))
    }
}

/// One Perceiver layer (spec §3.4), `scene_encoder.layers.j.*`.
#[derive(Module, Debug)]
pub struct PerceiverLayer {
    /// Latents attend to the points.
    pub cross_attn: MultiheadAttention,
    /// Latents attend to each other.
    pub self_attn: MultiheadAttention,
    /// `ffn.0`: `D → 4D`.
    pub ffn_0: Linear,
    /// `ffn.2`: `4D → D`.
    pub ffn_2: Linear,
    /// Before cross-attention.
    pub norm1: LayerNorm,
    /// Before self-attention.
    pub norm2: LayerNorm,
    /// Before the FFN.
    pub norm3: LayerNorm,
}

/// The Perceiver bottleneck (spec §3.4), `scene_encoder.*`.
#[derive(Module, Debug)]
pub struct SceneEncoder {
    /// `input_proj` (absent, the identity, when `H_s = D`).
    pub input_proj: Option<Linear>,
    /// `latent_queries`, `[K, D]`.
    pub latent_queries: Param<Tensor<2>>,
    /// `layers.*`.
    pub layers: Vec<PerceiverLayer>,
    /// `norm`.
    pub norm: LayerNorm,
}

impl SceneEncoder {
    fn load(w: &mut WeightMap, p: &str, f: &FusionConfig, d: usize, device: &Device) -> Self {
        let input_proj = (f.hidden_dim != d)
            .then(|| Linear::load(w, &format!("{p}.input_proj"), f.hidden_dim, d, device));
        let layers = (0..f.perceiver_layers)
            .map(|j| {
                let q = format!("{p}.layers.{j}");
                PerceiverLayer {
                    cross_attn: MultiheadAttention::load(
                        w,
                        &format!("{q}.cross_attn"),
                        d,
                        f.perceiver_heads,
                        device,
                    ),
                    self_attn: MultiheadAttention::load(
                        w,
                        &format!("{q}.self_attn"),
                        d,
                        f.perceiver_heads,
                        device,
                    ),
                    ffn_0: Linear::load(w, &format!("{q}.ffn.0"), d, 4 * d, device),
                    ffn_2: Linear::load(w, &format!("{q}.ffn.2"), 4 * d, d, device),
                    norm1: LayerNorm::load(w, &format!("{q}.norm1"), d, LN_EPS, device),
                    norm2: LayerNorm::load(w, &format!("{q}.norm2"), d, LN_EPS, device),
                    norm3: LayerNorm::load(w, &format!("{q}.norm3"), d, LN_EPS, device),
                }
            })
            .collect();
        SceneEncoder {
            input_proj,
            latent_queries: param(
                w.take(&format!("{p}.latent_queries"), &[f.latents, d]),
                device,
            ),
            layers,
            norm: LayerNorm::load(w, &format!("{p}.norm"), d, LN_EPS, device),
        }
    }

    fn save(&self, w: &mut WeightMap, p: &str) -> Result<()> {
        if let Some(l) = &self.input_proj {
            l.save(w, &format!("{p}.input_proj"))?;
        }
        w.insert(
            format!("{p}.latent_queries"),
            raw(&self.latent_queries.val())?,
        );
        for (j, l) in self.layers.iter().enumerate() {
            let q = format!("{p}.layers.{j}");
            l.cross_attn.save(w, &format!("{q}.cross_attn"))?;
            l.self_attn.save(w, &format!("{q}.self_attn"))?;
            l.ffn_0.save(w, &format!("{q}.ffn.0"))?;
            l.ffn_2.save(w, &format!("{q}.ffn.2"))?;
            l.norm1.save(w, &format!("{q}.norm1"))?;
            l.norm2.save(w, &format!("{q}.norm2"))?;
            l.norm3.save(w, &format!("{q}.norm3"))?;
        }
        self.norm.save(w, &format!("{p}.norm"))
    }

    /// The Perceiver context `input_proj(points)`, `[B, N, D]`.
    pub fn context(&self, points: Tensor<3>) -> Tensor<3> {
        match &self.input_proj {
            Some(l) => l.forward(points),
            None => points,
        }
    }

    /// Scene tokens `[B, K, D]` from fused points `[B, N, H_s]`; `mask` is `[B, N]` with
    /// `true` for a valid point (absent: all valid). Returns the latents after each layer too.
    pub fn forward(
        &self,
        points: Tensor<3>,
        mask: Option<&Tensor<2, Bool>>,
    ) -> (Tensor<3>, Vec<Tensor<3>>) {
        let ctx = self.context(points);
        let b = ctx.dims()[0];
        let [k, d] = self.latent_queries.val().dims();
        let padding = mask.map(|m| m.clone().bool_not());
        let mut z = self
            .latent_queries
            .val()
            .reshape([1, k, d])
            .expand([b, k, d]);
        let mut per_layer = Vec::with_capacity(self.layers.len());
        for l in &self.layers {
            let kv = l.cross_attn.key_value(ctx.clone());
            z = z.clone()
                + l.cross_attn
                    .forward_kv(l.norm1.forward(z), &kv, padding.as_ref());
            z = z.clone() + l.self_attn.forward_self(l.norm2.forward(z));
            z = z.clone() + feed_forward(&l.ffn_0, &l.ffn_2, l.norm3.forward(z));
            per_layer.push(z.clone());
        }
        (self.norm.forward(z), per_layer)
    }
}

/// One ViT layer: attention then MLP, each pre-normed with a residual.
#[derive(Module, Debug)]
pub struct VitLayer {
    /// `0.norm`.
    pub attn_norm: LayerNorm,
    /// `0.to_qkv.weight`, stored `[dim, 3·inner]` (no bias).
    pub to_qkv: Param<Tensor<2>>,
    /// `0.to_out.0`.
    pub to_out: Linear,
    /// `1.net.0`.
    pub ff_norm: LayerNorm,
    /// `1.net.1`.
    pub ff_1: Linear,
    /// `1.net.4`.
    pub ff_4: Linear,
}

/// The occupancy ViT (spec §3.5), `embed_scene_global.vit.*`.
#[derive(Module, Debug)]
pub struct OccupancyVit {
    /// `to_patch_embedding.1` (LayerNorm over a patch).
    pub patch_norm_in: LayerNorm,
    /// `to_patch_embedding.2`.
    pub patch_linear: Linear,
    /// `to_patch_embedding.3`.
    pub patch_norm_out: LayerNorm,
    /// `pos_embedding`, `[1, P + 1, dim]`.
    pub pos_embedding: Param<Tensor<3>>,
    /// `cls_token`, `[1, 1, dim]`.
    pub cls_token: Param<Tensor<3>>,
    /// `transformer.layers.*`.
    pub layers: Vec<VitLayer>,
    /// `transformer.norm`.
    pub norm: LayerNorm,
    /// `mlp_head`: `dim → D`.
    pub mlp_head: Linear,
    /// The configuration.
    #[module(skip)]
    pub config: VitConfig,
}

impl OccupancyVit {
    /// Loads the ViT at `prefix` (`embed_scene_global.vit` in the scene model).
    ///
    /// # Errors
    /// [`Error::KeyMismatch`] listing every missing, unexpected or mis-shaped key under
    /// `prefix`, when called through [`OccupancyVit::from_weights`].
    pub(crate) fn load(
        w: &mut WeightMap,
        p: &str,
        v: &VitConfig,
        out_dim: usize,
        device: &Device,
    ) -> Self {
        let inner = v.heads * v.dim_head;
        let pd = v.patch_dim();
        let layers = (0..v.depth)
            .map(|l| {
                let q = format!("{p}.transformer.layers.{l}");
                VitLayer {
                    attn_norm: LayerNorm::load(w, &format!("{q}.0.norm"), v.dim, LN_EPS, device),
                    to_qkv: param(
                        w.take(&format!("{q}.0.to_qkv.weight"), &[3 * inner, v.dim])
                            .transposed(),
                        device,
                    ),
                    to_out: Linear::load(w, &format!("{q}.0.to_out.0"), inner, v.dim, device),
                    ff_norm: LayerNorm::load(w, &format!("{q}.1.net.0"), v.dim, LN_EPS, device),
                    ff_1: Linear::load(w, &format!("{q}.1.net.1"), v.dim, v.mlp_dim, device),
                    ff_4: Linear::load(w, &format!("{q}.1.net.4"), v.mlp_dim, v.dim, device),
                }
            })
            .collect();
        OccupancyVit {
            patch_norm_in: LayerNorm::load(
                w,
                &format!("{p}.to_patch_embedding.1"),
                pd,
                LN_EPS,
                device,
            ),
            patch_linear: Linear::load(w, &format!("{p}.to_patch_embedding.2"), pd, v.dim, device),
            patch_norm_out: LayerNorm::load(
                w,
                &format!("{p}.to_patch_embedding.3"),
                v.dim,
                LN_EPS,
                device,
            ),
            pos_embedding: param(
                w.take(&format!("{p}.pos_embedding"), &[1, v.patches() + 1, v.dim]),
                device,
            ),
            cls_token: param(w.take(&format!("{p}.cls_token"), &[1, 1, v.dim]), device),
            layers,
            norm: LayerNorm::load(w, &format!("{p}.transformer.norm"), v.dim, LN_EPS, device),
            mlp_head: Linear::load(w, &format!("{p}.mlp_head"), v.dim, out_dim, device),
            config: *v,
        }
    }

    /// A stand-alone ViT from weights at `prefix` (e.g. `""` for a bare `ViT` state dict).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a bad configuration; [`Error::KeyMismatch`] listing every
    /// missing, unexpected or mis-shaped key.
    pub fn from_weights(
        config: &VitConfig,
        out_dim: usize,
        mut w: WeightMap,
        prefix: &str,
        device: &Device,
    ) -> Result<Self> {
        config.validate()?;
        let m = Self::load(&mut w, prefix, config, out_dim, device);
        w.finish()?;
        Ok(m)
    }

    fn save(&self, w: &mut WeightMap, p: &str) -> Result<()> {
        self.patch_norm_in
            .save(w, &format!("{p}.to_patch_embedding.1"))?;
        self.patch_linear
            .save(w, &format!("{p}.to_patch_embedding.2"))?;
        self.patch_norm_out
            .save(w, &format!("{p}.to_patch_embedding.3"))?;
        w.insert(
            format!("{p}.pos_embedding"),
            raw(&self.pos_embedding.val())?,
        );
        w.insert(format!("{p}.cls_token"), raw(&self.cls_token.val())?);
        for (l, layer) in self.layers.iter().enumerate() {
            let q = format!("{p}.transformer.layers.{l}");
            layer.attn_norm.save(w, &format!("{q}.0.norm"))?;
            w.insert(
                format!("{q}.0.to_qkv.weight"),
                raw(&layer.to_qkv.val())?.transposed(),
            );
            layer.to_out.save(w, &format!("{q}.0.to_out.0"))?;
            layer.ff_norm.save(w, &format!("{q}.1.net.0"))?;
            layer.ff_1.save(w, &format!("{q}.1.net.1"))?;
            layer.ff_4.save(w, &format!("{q}.1.net.4"))?;
        }
        self.norm.save(w, &format!("{p}.transformer.norm"))?;
        self.mlp_head.save(w, &format!("{p}.mlp_head"))
    }

    /// Patch tokens `[B, P, dim]` of an occupancy grid `[B, C, H, W]` (rearranged, normed,
    /// projected, normed).
    ///
    /// # Errors
    /// [`Error::TensorShape`] for a grid of the wrong shape.
    pub fn patch_tokens(&self, occ: Tensor<4>) -> Result<Tensor<3>> {
        let v = &self.config;
        let [b, c, h, w] = occ.dims();
        check_dims(
            "occupancy grid",
            &[b, c, h, w],
            &[0, v.channels, v.image_size, v.image_size],
        )?;
        let p = v.patch_size;
        let (nh, nw) = (h / p, w / p);
        // b c (h p1) (w p2) -> b (h w) (p1 p2 c)
        let x = occ
            .reshape([b, c, nh, p, nw * p])
            .reshape([b * c, nh, p, nw, p])
            .permute([0, 1, 3, 2, 4])
            .reshape([b, c, nh * nw, p * p])
            .permute([0, 2, 3, 1])
            .reshape([b, nh * nw, p * p * c]);
        Ok(self
            .patch_norm_out
            .forward(self.patch_linear.forward(self.patch_norm_in.forward(x))))
    }

    /// The transformer's normed output `[B, P + 1, dim]` (token 0 is the class token) and the
    /// global token `mlp_head(cls)`, `[B, D]`.
    ///
    /// # Errors
    /// As [`OccupancyVit::patch_tokens`].
    pub fn forward(&self, occ: Tensor<4>) -> Result<(Tensor<3>, Tensor<2>)> {
        let v = &self.config;
        let tokens = self.patch_tokens(occ)?;
        let [b, n, d] = tokens.dims();
        let cls = self.cls_token.val().expand([b, 1, d]);
        let mut x =
            Tensor::cat(vec![cls, tokens], 1) + self.pos_embedding.val().narrow(1, 0, n + 1);
        let (heads, dh) = (v.heads, v.dim_head);
        let scale = (dh as f64).powf(-0.5) as f32;
        for l in &self.layers {
            let u = l.attn_norm.forward(x.clone());
            let qkv = linear(u, l.to_qkv.val(), None);
            let split = |k: usize| {
                qkv.clone()
                    .narrow(2, k * heads * dh, heads * dh)
                    .reshape([b, n + 1, heads, dh])
                    .swap_dims(1, 2)
            };
            let (q, k, vv) = (split(0), split(1), split(2));
            let att = softmax(q.matmul(k.swap_dims(2, 3)).mul_scalar(scale), 3);
            let o = att
                .matmul(vv)
                .swap_dims(1, 2)
                .reshape([b, n + 1, heads * dh]);
            x = x + l.to_out.forward(o);
            x = x.clone() + feed_forward(&l.ff_1, &l.ff_4, l.ff_norm.forward(x));
        }
        let out = self.norm.forward(x);
        let cls = out.clone().narrow(1, 0, 1).reshape([b, d]);
        let g = self.mlp_head.forward(cls);
        Ok((out, g))
    }
}

/// The scene inputs of one batch (spec §1.9), batch-first.
#[derive(Debug, Clone, Default)]
pub struct SceneInputs {
    /// Geometric point features `[B, N, E_sp]`.
    pub spatial: Option<Tensor<3>>,
    /// Semantic point features `[B, N, E_se]`.
    pub semantic: Option<Tensor<3>>,
    /// Coordinates `[B, N, 3]` (anchor subtracted).
    pub coords: Option<Tensor<3>>,
    /// `true` for a valid point, `[B, N]`.
    pub mask: Option<Tensor<2, Bool>>,
    /// Occupancy grids `[B, Z, Y, X]`.
    pub occupancy: Option<Tensor<4>>,
}

impl SceneInputs {
    /// `batch` copies of a scene read by `flowhoi-scene-tokens`
    /// ([`SceneInput::load`](flowhoi_scene_tokens::input::SceneInput::load)) as tensors on
    /// `device`: its points and features (with their mask) and its occupancy grid, whichever
    /// it holds.
    pub fn from_scene(scene: &SceneInput, batch: usize, device: &Device) -> Self {
        let rep = |v: &[f32]| -> Vec<f32> { (0..batch).flat_map(|_| v.iter().copied()).collect() };
        let mut s = SceneInputs::default();
        if let Some(p) = &scene.points {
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
        if let Some((g, [z, y, x])) = &scene.occupancy {
            s.occupancy = Some(Tensor::<4>::from_data(
                TensorData::new(rep(g), [batch, *z, *y, *x]),
                device,
            ));
        }
        s
    }
}

/// Scene conditioning computed once per batch and reused across sampling steps
/// ([`SceneHoiDit::encode_scene`]). The compiled host model reads it once
/// ([`HostSceneDit::prepare_scene`](crate::dit::HostSceneDit::prepare_scene)).
#[derive(Debug, Clone)]
pub struct EncodedScene {
    /// Scene tokens `[B, K, D]` (absent without point features).
    pub(crate) tokens: Option<Tensor<3>>,
    /// Per scene block, the scene cross-attention keys and values.
    pub(crate) kv: Vec<KeyValue>,
    /// The ViT's global token `[B, D]` (absent without an occupancy grid).
    pub(crate) global: Option<Tensor<2>>,
}

impl EncodedScene {
    /// Scene tokens `[B, K, D]` (`None` without point features).
    pub fn tokens(&self) -> Option<&Tensor<3>> {
        self.tokens.as_ref()
    }

    /// Per scene block, the scene cross-attention keys and values (empty without scene
    /// tokens).
    pub fn key_values(&self) -> &[KeyValue] {
        &self.kv
    }

    /// The ViT's global token `[B, D]` (`None` without an occupancy grid).
    pub fn global(&self) -> Option<&Tensor<2>> {
        self.global.as_ref()
    }
}

/// The scene-conditioned HOIDiT (spec §3).
#[derive(Module, Debug)]
pub struct SceneHoiDit {
    /// The HOIDiT with scene blocks (each [`DitBlock`] with its scene cross-attention):
    /// embeddings, `seqTransEncoder.layers.*` and the final layer.
    pub trunk: HoiDit,
    /// `scene_fusion`.
    pub scene_fusion: Option<GatedSceneFusion>,
    /// `scene_encoder`.
    pub scene_encoder: Option<SceneEncoder>,
    /// `embed_scene_global.vit`.
    pub vit: Option<OccupancyVit>,
    /// The configuration.
    #[module(skip)]
    pub config: SceneConfig,
}

impl SceneHoiDit {
    /// Builds the model from released-layout weights.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a bad configuration; [`Error::KeyMismatch`] listing every
    /// missing, unexpected or mis-shaped key.
    pub fn from_weights(config: &SceneConfig, mut w: WeightMap, device: &Device) -> Result<Self> {
        config.validate()?;
        let c = &config.base;
        let mut trunk = HoiDit::load_trunk(c, &mut w, device, false)?;
        trunk.blocks = (0..c.layers)
            .map(|i| {
                DitBlock::load(
                    &mut w,
                    &format!("seqTransEncoder.layers.{i}"),
                    c,
                    true,
                    device,
                )
            })
            .collect();
        let (scene_fusion, scene_encoder) = match &config.fusion {
            Some(f) => (
                Some(GatedSceneFusion::load(&mut w, "scene_fusion", f, device)),
                Some(SceneEncoder::load(
                    &mut w,
                    "scene_encoder",
                    f,
                    c.latent_dim,
                    device,
                )),
            ),
            None => (None, None),
        };
        let vit = config
            .vit
            .as_ref()
            .map(|v| OccupancyVit::load(&mut w, "embed_scene_global.vit", v, c.latent_dim, device));
        w.finish()?;
        Ok(SceneHoiDit {
            trunk,
            scene_fusion,
            scene_encoder,
            vit,
            config: config.clone(),
        })
    }

    /// The weights in the released layout and key names.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] if a parameter cannot be read back.
    pub fn to_weights(&self, name: &str) -> Result<WeightMap> {
        let mut w = self.trunk.to_weights(name)?;
        if let Some(f) = &self.scene_fusion {
            f.save(&mut w, "scene_fusion")?;
        }
        if let Some(e) = &self.scene_encoder {
            e.save(&mut w, "scene_encoder")?;
        }
        if let Some(v) = &self.vit {
            v.save(&mut w, "embed_scene_global.vit")?;
        }
        Ok(w)
    }

    /// Projects text once ([`HoiDit::encode_text`] on the trunk, whose blocks' text
    /// attention is the released `text_cross_attn`).
    ///
    /// # Errors
    /// [`Error::TensorShape`] for a wrong width or mismatched mask.
    pub fn encode_text(
        &self,
        emb: Tensor<3>,
        mask: Option<Tensor<2>>,
        uncond: bool,
    ) -> Result<EncodedText> {
        self.trunk.encode_text(emb, mask, uncond)
    }

    /// Fused points `[B, N, H_s]` (gated fusion), or `None` without all three point inputs.
    ///
    /// # Errors
    /// [`Error::TensorShape`] for inputs whose shapes disagree with each other or the widths.
    pub fn fuse_points(&self, scene: &SceneInputs) -> Result<Option<Tensor<3>>> {
        let (Some(fusion), Some(sp), Some(se), Some(xyz)) = (
            &self.scene_fusion,
            &scene.spatial,
            &scene.semantic,
            &scene.coords,
        ) else {
            return Ok(None);
        };
        let f = self.config.fusion.as_ref().map_or(0, |f| f.spatial_dim);
        let g = self.config.fusion.as_ref().map_or(0, |f| f.semantic_dim);
        let [b, n, _] = sp.dims();
        check_dims("spatial point features", &sp.dims(), &[b, n, f])?;
        check_dims("semantic point features", &se.dims(), &[b, n, g])?;
        check_dims("point coordinates", &xyz.dims(), &[b, n, 3])?;
        if let Some(m) = &scene.mask {
            check_dims("point mask", &m.dims(), &[b, n])?;
        }
        fusion.forward(sp.clone(), se.clone(), xyz).map(Some)
    }

    /// Encodes the scene once: scene tokens and their per-block keys/values (when point
    /// features are given) and the global token (when an occupancy grid is given).
    ///
    /// # Errors
    /// As [`SceneHoiDit::fuse_points`] and [`OccupancyVit::patch_tokens`].
    pub fn encode_scene(&self, scene: &SceneInputs) -> Result<EncodedScene> {
        let tokens = match (self.fuse_points(scene)?, &self.scene_encoder) {
            (Some(points), Some(enc)) => Some(enc.forward(points, scene.mask.as_ref()).0),
            _ => None,
        };
        let kv = match &tokens {
            Some(t) => self
                .trunk
                .blocks
                .iter()
                .filter_map(|blk| blk.scene_cross_attn.as_ref())
                .map(|a| a.key_value(t.clone()))
                .collect(),
            None => Vec::new(),
        };
        let global = match (&self.vit, &scene.occupancy) {
            (Some(v), Some(occ)) => Some(v.forward(occ.clone())?.1),
            _ => None,
        };
        Ok(EncodedScene { tokens, kv, global })
    }

    /// The predicted clean sample `x̂₁`, `[batch, frames, F]` (spec §3.7). With `uncond`, the
    /// global token is left out (pass the unconditional text encoding too); scene tokens,
    /// pose condition and BPS are kept.
    ///
    /// # Errors
    /// [`Error::TensorShape`] for inputs whose shapes do not match.
    pub fn forward(
        &self,
        input: &DitInput<'_>,
        scene: Option<&EncodedScene>,
        uncond: bool,
    ) -> Result<Tensor<3>> {
        let global = scene.and_then(|s| s.global.as_ref()).filter(|_| !uncond);
        let (mut h, c_act) = self.trunk.embed(input, global.cloned())?;
        let scene_kv = scene.filter(|s| s.tokens.is_some()).map(|s| &s.kv);
        if let Some(s) = scene.and_then(|s| s.tokens.as_ref()) {
            check_dims(
                "scene tokens",
                &s.dims(),
                &[input.x.dims()[0], 0, self.config.base.latent_dim],
            )?;
        }
        for (i, blk) in self.trunk.blocks.iter().enumerate() {
            let text = input.text.map(|tx| (&tx.kv[i], tx.key_padding.as_ref()));
            h = blk.forward(h, &c_act, text, scene_kv.map(|kv| &kv[i]));
        }
        let out = self.trunk.head(h, c_act);
        Ok(self.trunk.prediction.x1_from_head(out, &input.x, &input.t))
    }

    /// Classifier-free guidance as the released wrapper (spec §2.5): `f_u + s·(f_c − f_u)`
    /// per sample (the unconditional pass without text and global token), one forward when
    /// every scale is 1, the two passes on two threads otherwise.
    ///
    /// # Errors
    /// As [`SceneHoiDit::forward`], plus [`Error::TensorShape`] for a wrong number of scales.
    pub fn forward_cfg(
        &self,
        input: &DitInput<'_>,
        uncond_text: Option<&EncodedText>,
        scene: Option<&EncodedScene>,
        scales: &[f32],
    ) -> Result<Tensor<3>> {
        let u_in = input.clone().with_text(uncond_text);
        guided(
            scales,
            input.x.dims(),
            &self.trunk.device(),
            || self.forward(input, scene, false),
            || self.forward(&u_in, scene, true),
        )
    }
}
