//! SceneHOIDiT forwards against fixture C (gated fusion, Perceiver, occupancy ViT, 12-chunk
//! blocks), and the stand-alone ViT on the real 24 × 48 × 48 grid.

use burn::tensor::{Bool, Tensor, TensorData};
use flowhoi_flow::dit::{
    DitInput, EncodedScene, EncodedText, Execution, FusionConfig, HostSceneDit, OccupancyVit,
    PoseCondType, SceneConfig, SceneHoiDit, SceneInputs, VitConfig,
};
use flowhoi_flow::weights::WeightMap;

use crate::common::{self, Cases, Rng, assert_close, device, fixture_dir, to_released};

const ATOL: f32 = 1e-6;
const RTOL: f32 = 1e-5;

fn config(hidden: usize) -> SceneConfig {
    SceneConfig {
        base: common::tiny(117, Some(PoseCondType::Full), 3, 1024, 12),
        fusion: Some(FusionConfig {
            spatial_dim: 12,
            semantic_dim: 10,
            hidden_dim: hidden,
            xyz_freqs: 3,
            xyz_enc_dim: 8,
            latents: 4,
            perceiver_layers: 2,
            perceiver_heads: 2,
        }),
        vit: Some(VitConfig {
            image_size: 8,
            patch_size: 2,
            channels: 3,
            dim: 16,
            depth: 2,
            heads: 2,
            dim_head: 64,
            mlp_dim: 24,
        }),
    }
}

fn load(file: &str, hidden: usize) -> SceneHoiDit {
    let w = WeightMap::from_safetensors(fixture_dir("C_scene_dit").join(file)).unwrap();
    SceneHoiDit::from_weights(&config(hidden), w, &device()).unwrap()
}

fn vec<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.to_data().try_to_vec::<f32>().unwrap()
}

/// `[T, B, D]` reference → `[B, T, D]` values.
fn seq_first(c: &Cases, key: &str) -> Vec<f32> {
    let (s, v) = c.raw(key);
    let t: Tensor<3> = Tensor::from_data(TensorData::new(v, s), &device());
    vec(&t.swap_dims(0, 1))
}

struct Flags {
    uncond: bool,
    occ: bool,
    points: bool,
    mask: bool,
}

/// Every input the fixture has: the conditional pass with occupancy grid, points and mask.
const ALL: Flags = Flags {
    uncond: false,
    occ: true,
    points: true,
    mask: true,
};

fn scene_inputs(c: &Cases, f: &Flags) -> SceneInputs {
    let mut s = SceneInputs::default();
    if f.points {
        s.spatial = Some(c.tensor("in/concerto_features"));
        s.semantic = Some(c.tensor("in/semantic_features"));
        s.coords = Some(c.tensor("in/concerto_coords"));
        if f.mask {
            let (shape, v) = c.raw_any("in/concerto_mask");
            let m: Tensor<2> = Tensor::from_data(TensorData::new(v, shape), &device());
            s.mask = Some(m.equal_elem(1.0));
        }
    }
    if f.occ {
        s.occupancy = Some(c.tensor("in/occ_map"));
    }
    s
}

/// A scene model on one path: burn, or compiled for the host (its text and scene prepared
/// from the burn model's encodings on every call, as the pipeline does once per stage).
struct OnPath {
    model: SceneHoiDit,
    host: Option<HostSceneDit>,
}

impl OnPath {
    /// `model` on `path`; `None` for the host path where this CPU does not run it.
    fn new(model: SceneHoiDit, path: Execution) -> Option<Self> {
        let host = match path {
            Execution::Burn => None,
            Execution::Host if !Execution::host_available() => return None,
            Execution::Host => Some(model.compile_host().unwrap()),
        };
        Some(OnPath { model, host })
    }

    fn forward(
        &self,
        input: &DitInput<'_>,
        scene: Option<&EncodedScene>,
        uncond: bool,
    ) -> flowhoi_flow::Result<Tensor<3>> {
        let Some(h) = &self.host else {
            return self.model.forward(input, scene, uncond);
        };
        let text = input.text.map(|t| h.prepare_text(t)).transpose()?;
        let scene = scene.map(|s| h.prepare_scene(s)).transpose()?;
        h.forward(
            &input.clone().with_text(text.as_ref()),
            scene.as_ref(),
            uncond,
        )
    }

    fn forward_cfg(
        &self,
        input: &DitInput<'_>,
        uncond_text: Option<&EncodedText>,
        scene: Option<&EncodedScene>,
        scales: &[f32],
    ) -> flowhoi_flow::Result<Tensor<3>> {
        let Some(h) = &self.host else {
            return self.model.forward_cfg(input, uncond_text, scene, scales);
        };
        let text = input.text.map(|t| h.prepare_text(t)).transpose()?;
        let uncond = uncond_text.map(|t| h.prepare_text(t)).transpose()?;
        let scene = scene.map(|s| h.prepare_scene(s)).transpose()?;
        let input = input.clone().with_text(text.as_ref());
        h.forward_cfg(&input, uncond.as_ref(), scene.as_ref(), scales)
    }
}

impl std::ops::Deref for OnPath {
    type Target = SceneHoiDit;
    fn deref(&self) -> &SceneHoiDit {
        &self.model
    }
}

/// Both paths where this machine has both.
const PATHS: [Execution; 2] = [Execution::Host, Execution::Burn];

fn check_case(model: &OnPath, c: &Cases, case: &str, f: &Flags) {
    let scene_in = scene_inputs(c, f);
    let x = c.motion("in/x");
    let b = x.dims()[0];
    let t = c.raw("in/t").1;
    let text = model
        .encode_text(
            c.tensor("in/t5_emb"),
            Some(c.tensor("in/t5_mask")),
            f.uncond,
        )
        .unwrap();
    assert_close(
        &format!("{case} text tokens"),
        &vec(text.tokens()),
        &c.raw(&format!("{case}/int/text_tokens")).1,
        ATOL,
        RTOL,
    );
    // Intermediates of the scene branches.
    if f.points {
        let fusion = model.scene_fusion.as_ref().unwrap();
        let fourier = fusion.fourier(scene_in.coords.as_ref().unwrap()).unwrap();
        assert_close(
            &format!("{case} fourier"),
            &vec(&fourier),
            &c.raw(&format!("{case}/int/fourier")).1,
            ATOL,
            RTOL,
        );
        let fused = model.fuse_points(&scene_in).unwrap().unwrap();
        assert_close(
            &format!("{case} fused points"),
            &vec(&fused),
            &c.raw(&format!("{case}/int/fused_points")).1,
            ATOL,
            RTOL,
        );
        let enc = model.scene_encoder.as_ref().unwrap();
        if enc.input_proj.is_some() {
            assert_close(
                &format!("{case} perceiver ctx"),
                &vec(&enc.context(fused.clone())),
                &c.raw(&format!("{case}/int/perceiver_ctx")).1,
                ATOL,
                RTOL,
            );
        }
        let (tokens, layers) = enc.forward(fused, scene_in.mask.as_ref());
        for (j, l) in layers.iter().enumerate() {
            // The reference's batch-first self-attention took PyTorch's fused MHA path,
            // about 2e-6 absolute away from the explicit one (fixture README).
            let e = assert_close(
                &format!("{case} perceiver layer {j}"),
                &vec(l),
                &c.raw(&format!("{case}/int/perceiver_layer{j}")).1,
                5e-6,
                RTOL,
            );
            eprintln!("{case}: perceiver layer {j} max error {e:.2e}");
        }
        assert_close(
            &format!("{case} scene tokens"),
            &vec(&tokens),
            &seq_first(c, &format!("{case}/int/scene_tokens")),
            5e-6,
            RTOL,
        );
    }
    let scene = model.encode_scene(&scene_in).unwrap();
    if f.occ {
        let vit = model.vit.as_ref().unwrap();
        let occ: Tensor<4> = c.tensor("in/occ_map");
        assert_close(
            &format!("{case} vit patches"),
            &vec(&vit.patch_tokens(occ.clone()).unwrap()),
            &c.raw(&format!("{case}/int/vit_patch_tokens")).1,
            ATOL,
            RTOL,
        );
        let (out, g) = vit.forward(occ).unwrap();
        assert_close(
            &format!("{case} vit transformer"),
            &vec(&out),
            &c.raw(&format!("{case}/int/vit_transformer_out")).1,
            ATOL,
            RTOL,
        );
        assert_close(
            &format!("{case} vit global"),
            &vec(&g),
            &c.raw(&format!("{case}/int/vit_global")).1,
            ATOL,
            RTOL,
        );
    }
    let raw_bps: Tensor<4> = c.tensor("in/object_bps");
    let input = DitInput::new(x, t)
        .text(&text)
        .x_start(c.motion("in/x_start"))
        .bps(raw_bps.reshape([b, 12]));
    let out = model.forward(&input, Some(&scene), f.uncond).unwrap();
    let want = c.raw(&format!("{case}/out/x1_hat")).1;
    let err = assert_close(
        &format!("{case} x1_hat"),
        &to_released(&out),
        &want,
        ATOL,
        RTOL,
    );
    let max = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    eprintln!("{case}: x1_hat max error {err:.2e} (max |ref| {max:.2e})");
}

/// The fixture's model on `path` (`None`: the host path, where this CPU does not run it).
fn load_on(file: &str, hidden: usize, path: Execution) -> Option<OnPath> {
    OnPath::new(load(file, hidden), path)
}

#[test]
fn scene_forwards_match_reference() {
    for path in PATHS {
        scene_forwards_match_reference_on(path);
    }
}

fn scene_forwards_match_reference_on(path: Execution) {
    let c = Cases::open("C_scene_dit", "cases.safetensors");
    let Some(model) = load_on("weights.safetensors", 16, path) else {
        return;
    };
    let all = ALL;
    check_case(&model, &c, "c0_full", &all);
    check_case(
        &model,
        &c,
        "c1_uncond",
        &Flags {
            uncond: true,
            ..all
        },
    );
    check_case(&model, &c, "c2_no_occ", &Flags { occ: false, ..all });
    check_case(
        &model,
        &c,
        "c3_no_scene_points",
        &Flags {
            points: false,
            ..all
        },
    );
    check_case(
        &model,
        &c,
        "c4_no_point_mask",
        &Flags { mask: false, ..all },
    );
    let same = load_on("weights_hs_eq_d.safetensors", 32, path).unwrap();
    assert!(same.scene_encoder.as_ref().unwrap().input_proj.is_none());
    check_case(&same, &c, "c6_hs_eq_d", &all);
}

#[test]
fn scene_cfg_matches_reference() {
    for path in PATHS {
        scene_cfg_matches_reference_on(path);
    }
}

fn scene_cfg_matches_reference_on(path: Execution) {
    let c = Cases::open("C_scene_dit", "cases.safetensors");
    let Some(model) = load_on("weights.safetensors", 16, path) else {
        return;
    };
    let f = ALL;
    let scene = model.encode_scene(&scene_inputs(&c, &f)).unwrap();
    let x = c.motion("in/x");
    let b = x.dims()[0];
    let emb: Tensor<3> = c.tensor("in/t5_emb");
    let mask: Tensor<2> = c.tensor("in/t5_mask");
    let text = model
        .encode_text(emb.clone(), Some(mask.clone()), false)
        .unwrap();
    let uncond = model.encode_text(emb, Some(mask), true).unwrap();
    let raw_bps: Tensor<4> = c.tensor("in/object_bps");
    let input = DitInput::new(x, c.raw("in/t").1)
        .text(&text)
        .x_start(c.motion("in/x_start"))
        .bps(raw_bps.reshape([b, 12]));
    let scales = c.raw("in/scale").1;
    let out = model
        .forward_cfg(&input, Some(&uncond), Some(&scene), &scales)
        .unwrap();
    assert_close(
        "c5 x1_hat",
        &to_released(&out),
        &c.raw("c5_cfg_per_sample/out/x1_hat").1,
        ATOL,
        RTOL,
    );
}

#[test]
fn scene_host_forward_matches_burn_path_off_the_fixture_cases() {
    // Inputs the fixtures do not cover, host forward against the all-burn path: CFG with no
    // text at all (the passes differ only in the global token), CFG with scene tokens but no
    // occupancy grid (so no global token: the first self-attention is shared) and no
    // unconditional text, and a scene encoded for another batch (an error on both paths).
    let c = Cases::open("C_scene_dit", "cases.safetensors");
    let Some(host) = load_on("weights.safetensors", 16, Execution::Host) else {
        return;
    };
    let burn = load_on("weights.safetensors", 16, Execution::Burn).unwrap();
    let all = ALL;
    let x = c.motion("in/x");
    let b = x.dims()[0];
    let t = c.raw("in/t").1;
    let raw_bps: Tensor<4> = c.tensor("in/object_bps");
    let bps = raw_bps.reshape([b, 12]);
    let base = DitInput::new(x.clone(), t.clone())
        .x_start(c.motion("in/x_start"))
        .bps(bps);
    let run = |m: &OnPath, f: &Flags, with_text: bool| {
        let scene = m.encode_scene(&scene_inputs(&c, f)).unwrap();
        let text = m
            .encode_text(c.tensor("in/t5_emb"), Some(c.tensor("in/t5_mask")), false)
            .unwrap();
        let input = if with_text {
            base.clone().text(&text)
        } else {
            base.clone()
        };
        to_released(
            &m.forward_cfg(&input, None, Some(&scene), &[2.5, 1.5])
                .unwrap(),
        )
    };
    let no_occ = Flags { occ: false, ..all };
    for (name, f, with_text) in [
        ("no text, global token", &all, false),
        ("scene tokens, no global token", &no_occ, true),
    ] {
        let (a, z) = (run(&host, f, with_text), run(&burn, f, with_text));
        let err = assert_close(name, &a, &z, ATOL, RTOL);
        eprintln!("{name}: host vs burn {err:.2e}");
    }
    // The fixture's scene (batch 2) for one sample.
    let one = DitInput::new(x.clone().narrow(0, 0, 1), t[..1].to_vec());
    for m in [&host, &burn] {
        let scene = m.encode_scene(&scene_inputs(&c, &all)).unwrap();
        let e = m.forward_cfg(&one, None, Some(&scene), &[2.5]).unwrap_err();
        assert!(e.to_string().contains("scene"), "{e}");
    }
}

/// The scene model converts a velocity network's output to `x̂₁` on both paths, in the one
/// place the base model does: host and burn agree for both prediction targets, and the
/// velocity output is the closed form `(1 − (1 − σ)t)·out + (1 − σ)·x` of the same head.
#[test]
fn scene_forwards_agree_on_both_paths_for_both_prediction_targets() {
    use flowhoi_flow::dit::Prediction;
    let c = Cases::open("C_scene_dit", "cases.safetensors");
    let x = c.motion("in/x");
    let b = x.dims()[0];
    let t = c.raw("in/t").1;
    let raw_bps: Tensor<4> = c.tensor("in/object_bps");
    let sigma_min = 1e-4;
    let velocity = Prediction::Velocity { sigma_min };
    let mut outs = Vec::new();
    for prediction in [Prediction::X1, velocity] {
        let mut per_path = Vec::new();
        for path in PATHS {
            let mut m = load("weights.safetensors", 16);
            m.trunk.prediction = prediction;
            let Some(m) = OnPath::new(m, path) else {
                return;
            };
            let scene = m.encode_scene(&scene_inputs(&c, &ALL)).unwrap();
            let text = m
                .encode_text(c.tensor("in/t5_emb"), Some(c.tensor("in/t5_mask")), false)
                .unwrap();
            let input = DitInput::new(x.clone(), t.clone())
                .text(&text)
                .x_start(c.motion("in/x_start"))
                .bps(raw_bps.clone().reshape([b, 12]));
            let single = to_released(&m.forward(&input, Some(&scene), false).unwrap());
            let guided = to_released(
                &m.forward_cfg(&input, None, Some(&scene), &[2.5, 1.5])
                    .unwrap(),
            );
            per_path.push((single, guided));
        }
        let (h, z) = (&per_path[0], &per_path[1]);
        let e1 = assert_close("single pass, host vs burn", &h.0, &z.0, ATOL, RTOL);
        let e2 = assert_close("CFG, host vs burn", &h.1, &z.1, ATOL, RTOL);
        eprintln!("{prediction:?}: host vs burn {e1:.2e} (one pass), {e2:.2e} (CFG)");
        outs.push(per_path.swap_remove(0).0);
    }
    // The velocity model's x̂₁ from the X1 model's raw head output (the same weights).
    let xr = to_released(&x);
    let k = (1.0 - sigma_min) as f32;
    let per = xr.len() / b;
    let want: Vec<f32> = outs[0]
        .iter()
        .zip(&xr)
        .enumerate()
        .map(|(i, (o, xv))| (1.0 - k * t[i / per]) * o + k * xv)
        .collect();
    assert_close("velocity closed form", &outs[1], &want, ATOL, RTOL);
}

/// The compiled scene model against the burn scene model on random configurations: widths,
/// heads, layers, frames, batch, with and without scene points (with and without a point
/// mask, `H_s` equal to `D` or not), occupancy grid (so global token), text, BPS and pose
/// condition, both prediction targets, the conditional and unconditional single pass and CFG
/// with random per-sample scales. Random weights and inputs, seeded. Within the fixtures'
/// tolerance.
#[test]
fn host_and_burn_scene_models_agree_on_random_configurations() {
    use flowhoi_flow::dit::{DitConfig, Prediction};
    if !Execution::host_available() {
        return; // Only the burn path runs here.
    }
    let dev = device();
    let mut rng = Rng(0x9e37_79b9);
    let (mut cases, mut differ) = (0, 0);
    for case in 0..16u32 {
        let heads = [1, 2][rng.pick(2)];
        let latent = heads * [8, 16][rng.pick(2)];
        let frames = 4 + rng.pick(6);
        let pose = rng.pick(2) == 0;
        let base = DitConfig {
            n_feats: 117,
            latent_dim: latent,
            ff_size: latent * (1 + rng.pick(2)),
            layers: 1 + rng.pick(2),
            heads,
            text_dim: 16,
            use_pose_cond: pose,
            pose_cond_type: PoseCondType::Full,
            grasp_frame: 1 + rng.pick(frames - 1),
            use_bps: rng.pick(2) == 0,
            bps_dim: 12,
            bps_hidden: 8,
            bps_encoder_hidden: 16,
        };
        let fusion = (rng.pick(3) != 0).then(|| FusionConfig {
            spatial_dim: 6,
            semantic_dim: 5,
            hidden_dim: [latent, 12][rng.pick(2)],
            xyz_freqs: 2,
            xyz_enc_dim: 4,
            latents: 2 + rng.pick(3),
            perceiver_layers: 1 + rng.pick(2),
            perceiver_heads: heads,
        });
        let vit = (rng.pick(3) != 0).then_some(VitConfig {
            image_size: 4,
            patch_size: 2,
            channels: 2,
            dim: 8,
            depth: 1,
            heads: 2,
            dim_head: 4,
            mlp_dim: 8,
        });
        let config = SceneConfig { base, fusion, vit };
        let prediction = if rng.pick(2) == 0 {
            Prediction::X1
        } else {
            Prediction::Velocity { sigma_min: 1e-4 }
        };
        let mut model = SceneHoiDit::from_weights(&config, WeightMap::random(case), &dev).unwrap();
        model.trunk.prediction = prediction;
        let host = model.compile_host().unwrap();
        let batch = 1 + rng.pick(3);
        let t3 = |v: Vec<f32>, d: [usize; 3]| Tensor::<3>::from_data(TensorData::new(v, d), &dev);
        let mut scene_in = SceneInputs::default();
        if let Some(f) = &config.fusion {
            let n = 3 + rng.pick(8);
            scene_in.spatial = Some(t3(rng.values(batch * n * 6), [batch, n, f.spatial_dim]));
            scene_in.semantic = Some(t3(rng.values(batch * n * 5), [batch, n, f.semantic_dim]));
            scene_in.coords = Some(t3(rng.values(batch * n * 3), [batch, n, 3]));
            if rng.pick(2) == 0 {
                // Every sample keeps its first point and drops about a third of the rest.
                let keep: Vec<f32> = (0..batch * n)
                    .map(|i| f32::from(i % n == 0 || rng.pick(3) != 0))
                    .collect();
                let keep = Tensor::<2>::from_data(TensorData::new(keep, [batch, n]), &dev);
                scene_in.mask = Some(keep.equal_elem(1.0));
            }
        }
        if config.vit.is_some() {
            let occ: Vec<f32> = rng
                .values(batch * 2 * 16)
                .iter()
                .map(|v| f32::from(*v > 0.3))
                .collect();
            let occ = Tensor::<4>::from_data(TensorData::new(occ, [batch, 2, 4, 4]), &dev);
            scene_in.occupancy = Some(occ);
        }
        let scene = model.encode_scene(&scene_in).unwrap();
        let host_scene = host.prepare_scene(&scene).unwrap();
        let tokens = 2 + rng.pick(5);
        let emb = t3(rng.values(batch * tokens * 16), [batch, tokens, 16]);
        let mask: Vec<f32> = (0..batch)
            .flat_map(|_| {
                let real = 1 + rng.pick(tokens);
                (0..tokens).map(move |j| f32::from(j < real))
            })
            .collect();
        let mask = Tensor::<2>::from_data(TensorData::new(mask, [batch, tokens]), &dev);
        let text = model
            .encode_text(emb.clone(), Some(mask.clone()), false)
            .unwrap();
        let uncond = model.encode_text(emb, Some(mask), true).unwrap();
        let (ht, hu) = (
            host.prepare_text(&text).unwrap(),
            host.prepare_text(&uncond).unwrap(),
        );
        let x = t3(rng.values(batch * frames * 117), [batch, frames, 117]);
        let t: Vec<f32> = rng.values(batch).iter().map(|v| (v + 1.0) * 0.45).collect();
        let mut input = DitInput::new(x.clone(), t);
        if pose {
            input = input.x_start(t3(rng.values(batch * frames * 117), [batch, frames, 117]));
        }
        if config.base.use_bps {
            let bps =
                Tensor::<2>::from_data(TensorData::new(rng.values(batch * 12), [batch, 12]), &dev);
            input = input.bps(bps);
        }
        let with_text = rng.pick(3) != 0;
        let burn_input = if with_text {
            input.clone().text(&text)
        } else {
            input.clone()
        };
        let host_input = input.with_text(with_text.then_some(&ht));
        let mode = rng.pick(3);
        let scales: Vec<f32> = rng.values(batch).iter().map(|v| 1.5 + v).collect();
        let (a, b) = match mode {
            0 | 1 => {
                let uncond_pass = mode == 1;
                (
                    host.forward(&host_input, Some(&host_scene), uncond_pass),
                    model.forward(&burn_input, Some(&scene), uncond_pass),
                )
            }
            _ => (
                host.forward_cfg(
                    &host_input,
                    with_text.then_some(&hu),
                    Some(&host_scene),
                    &scales,
                ),
                model.forward_cfg(
                    &burn_input,
                    with_text.then_some(&uncond),
                    Some(&scene),
                    &scales,
                ),
            ),
        };
        let (a, b) = (to_released(&a.unwrap()), to_released(&b.unwrap()));
        let what = format!(
            "case {case}: {config:?}, {prediction:?}, batch {batch}, text {with_text}, mode {mode}"
        );
        let err = assert_close(&what, &a, &b, ATOL, RTOL);
        assert!(err.is_finite(), "{what}");
        differ += usize::from(a != b);
        cases += 1;
    }
    assert_eq!(cases, 16);
    assert!(differ > 0, "the host model never ran");
    eprintln!("{differ} of {cases} scene cases differ in rounding");
}

#[test]
fn vit_on_the_released_grid_matches_reference() {
    let c = Cases::open("C_scene_dit", "vit_realgrid_cases.safetensors");
    let w = WeightMap::from_safetensors(
        fixture_dir("C_scene_dit").join("vit_realgrid_weights.safetensors"),
    )
    .unwrap();
    let v = VitConfig {
        depth: 1,
        dim: 16,
        heads: 2,
        mlp_dim: 24,
        ..VitConfig::released()
    };
    let vit = OccupancyVit::from_weights(&v, 32, w, "embed_scene_global.vit", &device()).unwrap();
    let occ: Tensor<4> = c.tensor("in/occ_map");
    assert_close(
        "patches",
        &vec(&vit.patch_tokens(occ.clone()).unwrap()),
        &c.raw("int/vit_patch_tokens").1,
        ATOL,
        RTOL,
    );
    let (out, g) = vit.forward(occ).unwrap();
    assert_close(
        "transformer",
        &vec(&out),
        &c.raw("int/vit_transformer_out").1,
        ATOL,
        RTOL,
    );
    assert_close("global", &vec(&g), &c.raw("out/global_token").1, ATOL, RTOL);
}

#[test]
fn scene_checkpoint_round_trips_and_bad_inputs_are_errors() {
    let model = load("weights.safetensors", 16);
    let w = model.to_weights("round trip").unwrap();
    let orig = WeightMap::from_safetensors(fixture_dir("C_scene_dit").join("weights.safetensors"))
        .unwrap();
    let mut got: Vec<&str> = w.keys().collect();
    let mut want: Vec<&str> = orig.keys().collect();
    got.sort_unstable();
    want.sort_unstable();
    assert_eq!(got, want);
    for k in want {
        assert_eq!(w.get(k).unwrap(), orig.get(k).unwrap(), "{k}");
    }
    // A wrong width of the point features is a shape error, not a panic.
    let c = Cases::open("C_scene_dit", "cases.safetensors");
    let mut s = scene_inputs(&c, &ALL);
    s.spatial = Some(Tensor::zeros([2, 7, 11], &device()));
    assert!(model.encode_scene(&s).is_err());
    let mut s2 = SceneInputs {
        occupancy: Some(Tensor::zeros([2, 3, 8, 9], &device())),
        ..SceneInputs::default()
    };
    assert!(model.encode_scene(&s2).is_err());
    s2.occupancy = None;
    s2.mask = Some(Tensor::<2, Bool>::empty([2, 7], &device()));
    assert!(model.encode_scene(&s2).unwrap().tokens().is_none());
    // A checkpoint without the ViT, loaded as a model with one, lists the missing keys.
    let mut cfg = config(16);
    cfg.vit = None;
    let w = WeightMap::from_safetensors(fixture_dir("C_scene_dit").join("weights.safetensors"))
        .unwrap();
    let e = SceneHoiDit::from_weights(&cfg, w, &device()).unwrap_err();
    assert!(
        e.to_string().contains("embed_scene_global.vit.cls_token"),
        "{e}"
    );
}

/// A room of splats: floor, a wall, a table top and a box on it, coloured by part.
fn room_splats(n: usize) -> flowhoi_scene_tokens::ply::GaussianSplats {
    let mut rng = flowhoi_hoi_repr::numpy_rng::LegacyRandomState::new(9);
    let mut s = flowhoi_scene_tokens::ply::GaussianSplats::default();
    for i in 0..n {
        let (u, v) = (rng.uniform(0.0, 1.0) as f32, rng.uniform(0.0, 1.0) as f32);
        let (p, c) = match i % 4 {
            0 => ([2.0 * u - 1.0, 2.0 * v - 1.0, 0.0], [0.2, 0.2, 0.2]),
            1 => ([-1.0, 2.0 * u - 1.0, 1.5 * v], [0.8, 0.8, 0.7]),
            2 => ([0.8 * u - 0.4, 0.6 * v - 0.3, 0.72], [0.5, 0.3, 0.1]),
            _ => (
                [0.1 + 0.08 * u, 0.05 + 0.08 * v, 0.72 + 0.1 * u * v],
                [0.9, 0.1, 0.1],
            ),
        };
        s.positions.push(p);
        s.opacity_logits.push(2.0);
        s.log_scales.push([-5.0; 3]);
        s.rotations.push([1.0, 0.0, 0.0, 0.0]);
        s.sh_dc
            .push(c.map(|x: f32| (x - 0.5) / flowhoi_scene_tokens::ply::SH_C0));
    }
    s
}

#[test]
fn a_hot3d_style_scene_model_generates_from_a_ply_scene() {
    use flowhoi_flow::pipeline::{GenerationConfig, GenerationNoise, GenerationRequest, generate};
    use flowhoi_hoi_repr::normalize::Normalizer;
    use flowhoi_scene_tokens::features::{DESCRIPTOR_DIM, geometric_descriptor};
    use flowhoi_scene_tokens::fps::{Start, farthest_point_sampling};
    use flowhoi_scene_tokens::occupancy::{OccupancySpec, occupancy};
    use flowhoi_scene_tokens::ply::{Scene, read_ply, write_splats_ply};

    let dev = device();
    // The scene goes through a real 3DGS .ply file.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("room.ply");
    write_splats_ply(&path, &room_splats(20_000)).unwrap();
    let Scene::Splats(splats) = read_ply(&path).unwrap() else {
        panic!("not splats")
    };
    let n = 256;
    let idx = farthest_point_sampling(&splats.positions, n, Start::Seeded(0)).unwrap();
    let spatial = geometric_descriptor(&splats.positions, &idx, 0.05, 0.0).unwrap();
    let semantic: Vec<f32> = idx.iter().flat_map(|&i| splats.rgb(i).unwrap()).collect();
    let anchor = [0.1f32, 0.05, 0.72];
    let coords: Vec<f32> = idx
        .iter()
        .flat_map(|&i| {
            let p = splats.positions[i];
            [p[0] - anchor[0], p[1] - anchor[1], p[2] - anchor[2]]
        })
        .collect();
    let spec = OccupancySpec::centered([anchor[0], anchor[1], 0.0], [2.4, 2.4, 1.2]);
    let occ = occupancy(&splats.positions, &spec).unwrap();
    assert!(occ.iter().any(|&v| v > 0.0));

    // A small model of the HOT3D scene architecture (released ViT grid, descriptor + RGB
    // features), random weights.
    let mut config = config(16);
    config.base.text_dim = 64;
    config.base.bps_dim = 30;
    config.base.grasp_frame = 49;
    config.fusion = Some(FusionConfig {
        spatial_dim: DESCRIPTOR_DIM,
        semantic_dim: 3,
        ..config.fusion.unwrap()
    });
    config.vit = Some(VitConfig {
        dim: 16,
        depth: 1,
        heads: 2,
        mlp_dim: 24,
        ..VitConfig::released()
    });
    let model = SceneHoiDit::from_weights(&config, WeightMap::random(4), &dev).unwrap();
    let b = 2;
    let rep = |v: &[f32]| -> Vec<f32> { (0..b).flat_map(|_| v.to_vec()).collect() };
    let scene_in = SceneInputs {
        spatial: Some(Tensor::from_data(
            TensorData::new(rep(&spatial), [b, n, DESCRIPTOR_DIM]),
            &dev,
        )),
        semantic: Some(Tensor::from_data(
            TensorData::new(rep(&semantic), [b, n, 3]),
            &dev,
        )),
        coords: Some(Tensor::from_data(
            TensorData::new(rep(&coords), [b, n, 3]),
            &dev,
        )),
        mask: None,
        occupancy: Some(Tensor::from_data(
            TensorData::new(rep(&occ), [b, 24, 48, 48]),
            &dev,
        )),
    };
    let scene = model.encode_scene(&scene_in).unwrap();
    assert_eq!(scene.tokens().unwrap().dims(), [b, 4, 32]);
    assert!(scene.global().is_some());

    let mut gc = common::tiny(108, None, 49, 64, 30);
    gc.layers = 1;
    let grasp = flowhoi_flow::dit::HoiDit::from_weights(&gc, WeightMap::random(5), &dev).unwrap();
    let mut rng = flowhoi_hoi_repr::numpy_rng::LegacyRandomState::new(6);
    let mut randn = |shape: Vec<usize>, s: f64| {
        let k: usize = shape.iter().product();
        let v: Vec<f32> = (0..k).map(|_| (rng.standard_normal() * s) as f32).collect();
        TensorData::new(v, shape)
    };
    let emb: Tensor<3> = Tensor::from_data(randn(vec![b, 77, 64], 1.0), &dev);
    let gt = (
        grasp.encode_text(emb.clone(), None, false).unwrap(),
        grasp.encode_text(emb.clone(), None, true).unwrap(),
    );
    let it = (
        model.encode_text(emb.clone(), None, false).unwrap(),
        model.encode_text(emb, None, true).unwrap(),
    );
    let inter_t = Normalizer::new(&vec![0.0; 117], &vec![0.3; 117], (1.0, 0.0)).unwrap();
    let grasp_t = inter_t.subset(0..108).unwrap();
    let request = GenerationRequest {
        keyframes: flowhoi_flow::pipeline::Keyframes::Raw(Tensor::from_data(
            randn(vec![b, 2, 117], 0.3),
            &dev,
        )),
        grasp_text: (&gt.0, &gt.1),
        interaction_text: (&it.0, &it.1),
        bps: Tensor::from_data(randn(vec![b, 30], 0.05), &dev),
        interaction_guidance: None,
    };
    let generation = GenerationConfig {
        steps: 4,
        interaction_frames: 60,
        ..GenerationConfig::paper()
    };
    let noise = GenerationNoise::from_seed(1, b, 60, &dev);
    let run = || {
        generate(
            &grasp,
            flowhoi_flow::pipeline::InteractionModel::Scene(&model, &scene),
            &grasp_t,
            &inter_t,
            &generation,
            &request,
            &noise,
        )
        .unwrap()
    };
    let out = run();
    assert_eq!(out.interaction.len(), b);
    assert_eq!(out.interaction[0].frames(), 60);
    assert!(out.interaction[0].as_slice().iter().all(|v| v.is_finite()));
    assert_eq!(
        out.interaction[1].as_slice(),
        run().interaction[1].as_slice(),
        "deterministic"
    );
}

#[test]
fn perceiver_tokens_do_not_depend_on_point_order() {
    let c = Cases::open("C_scene_dit", "cases.safetensors");
    let model = load("weights.safetensors", 16);
    let f = Flags {
        uncond: false,
        occ: false,
        points: true,
        mask: true,
    };
    let s = scene_inputs(&c, &f);
    let base = model.encode_scene(&s).unwrap().tokens().unwrap().clone();
    // Reverse the points (and their mask) of both samples.
    let rev = |t: &Tensor<3>| t.clone().flip([1]);
    let permuted = SceneInputs {
        spatial: s.spatial.as_ref().map(rev),
        semantic: s.semantic.as_ref().map(rev),
        coords: s.coords.as_ref().map(rev),
        mask: s.mask.as_ref().map(|m| m.clone().flip([1])),
        occupancy: None,
    };
    let other = model
        .encode_scene(&permuted)
        .unwrap()
        .tokens()
        .unwrap()
        .clone();
    assert_close("permuted tokens", &vec(&other), &vec(&base), 1e-6, 1e-5);
    // Masked points do not matter at all: change them.
    let mut s2 = s.clone();
    let sp: Tensor<3> = s.spatial.clone().unwrap();
    let noise = Tensor::<3>::ones([1, 2, 12], &device()).mul_scalar(7.0);
    let b1 = sp.clone().slice([1..2, 5..7, 0..12]);
    s2.spatial = Some(sp.slice_assign([1..2, 5..7, 0..12], b1 + noise));
    let changed = model.encode_scene(&s2).unwrap().tokens().unwrap().clone();
    assert_close(
        "masked points ignored",
        &vec(&changed),
        &vec(&base),
        1e-6,
        1e-5,
    );
}
