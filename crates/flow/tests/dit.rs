//! HOIDiT single forwards against fixtures A (interaction layout) and B (grasp layout).

use burn::tensor::{Tensor, TensorData};
use flowhoi_flow::dit::{
    DitConfig, DitInput, Execution, HoiDit, HostDit, PoseCondType, timestep_embedding,
};
use flowhoi_flow::weights::WeightMap;

use crate::common::{self, Cases, Rng, assert_close, device, fixture_dir, to_released};

const ATOL: f32 = 1e-6;
const RTOL: f32 = 1e-5;

fn tiny(n_feats: usize, use_pose_cond: bool, pose: PoseCondType, grasp_frame: usize) -> DitConfig {
    common::tiny(
        n_feats,
        use_pose_cond.then_some(pose),
        grasp_frame,
        1024,
        12,
    )
}

fn load(dir: &str, file: &str, config: &DitConfig) -> HoiDit {
    let w = WeightMap::from_safetensors(fixture_dir(dir).join(file)).unwrap();
    HoiDit::from_weights(config, w, &device()).unwrap()
}

/// The model compiled for the host where this CPU runs the kernels (`None` elsewhere, and
/// under `FLOWHOI_KERNELS=off`, where only the burn path runs).
fn compiled(model: &HoiDit) -> Option<HostDit> {
    Execution::host_available().then(|| model.compile_host().unwrap())
}

/// Runs one released case on every path this machine has (burn, and the compiled host
/// model): `uncond`, whether `x_start` / mask / BPS are given, CFG scales.
fn run(
    model: &HoiDit,
    c: &Cases,
    uncond: bool,
    x_start: bool,
    mask: bool,
    bps: bool,
    scales: Option<Vec<f32>>,
) -> Vec<(Execution, Vec<f32>)> {
    let x = c.motion("in/x");
    let b = x.dims()[0];
    let t = c.raw("in/t").1;
    let emb: Tensor<3> = c.tensor("in/t5_emb");
    let m: Option<Tensor<2>> = if mask {
        Some(c.tensor("in/t5_mask"))
    } else {
        None
    };
    let text = model.encode_text(emb.clone(), m.clone(), uncond).unwrap();
    let u = model.encode_text(emb, m, true).unwrap();
    let mut input = DitInput::new(x, t).text(&text);
    if x_start {
        input = input.x_start(c.motion("in/x_start"));
    }
    if bps {
        let raw: Tensor<4> = c.tensor("in/object_bps");
        input = input.bps(raw.reshape([b, 12]));
    }
    let burn = match &scales {
        None => model.forward(&input).unwrap(),
        Some(s) => model.forward_cfg(&input, Some(&u), s).unwrap(),
    };
    let mut out = vec![(Execution::Burn, to_released(&burn))];
    if let Some(h) = compiled(model) {
        let (ht, hu) = (h.prepare_text(&text).unwrap(), h.prepare_text(&u).unwrap());
        let input = input.with_text(Some(&ht));
        let host = match &scales {
            None => h.forward(&input).unwrap(),
            Some(s) => h.forward_cfg(&input, Some(&hu), s).unwrap(),
        };
        out.push((Execution::Host, to_released(&host)));
    }
    out
}

/// Every path's output of a case against the fixture's.
fn check_case(name: &str, outputs: &[(Execution, Vec<f32>)], want: &[f32]) {
    for (path, got) in outputs {
        let err = assert_close(&format!("{name} ({path})"), got, want, ATOL, RTOL);
        eprintln!("{name} ({path}): max error {err:.2e}");
    }
}

#[test]
fn time_condition_matches_reference() {
    let c = Cases::open("A_base_dit", "cases.safetensors");
    let model = load(
        "A_base_dit",
        "weights.safetensors",
        &tiny(117, true, PoseCondType::Full, 3),
    );
    let t = c.raw("in/t").1;
    let got = model
        .time_condition(&t)
        .to_data()
        .try_to_vec::<f32>()
        .unwrap();
    assert_close("c", &got, &c.raw("a0_full/int/c").1, ATOL, RTOL);
    assert_eq!(timestep_embedding(&[0.25], 33).len(), 33);
}

#[test]
fn interaction_forwards_match_reference() {
    let c = Cases::open("A_base_dit", "cases.safetensors");
    let full = load(
        "A_base_dit",
        "weights.safetensors",
        &tiny(117, true, PoseCondType::Full, 3),
    );
    let grasp_type = load(
        "A_base_dit",
        "weights.safetensors",
        &tiny(117, true, PoseCondType::Grasp, 3),
    );
    let cases: [(&str, &HoiDit, bool, bool, bool, bool, Option<Vec<f32>>); 10] = [
        ("a0_full", &full, false, true, true, true, None),
        ("a1_uncond", &full, true, true, true, true, None),
        ("a2_no_t5_mask", &full, false, true, false, true, None),
        ("a3_no_x_start", &full, false, false, true, true, None),
        ("a4_no_bps", &full, false, true, true, false, None),
        ("a5_bps_list", &full, false, true, true, true, None),
        (
            "a6_pose_cond_grasp",
            &grasp_type,
            false,
            true,
            true,
            true,
            None,
        ),
        (
            "a7_cfg_per_sample",
            &full,
            false,
            true,
            true,
            true,
            Some(vec![1.0, 2.5]),
        ),
        (
            "a8_cfg_scalar",
            &full,
            false,
            true,
            true,
            true,
            Some(vec![2.5, 2.5]),
        ),
        (
            "a9_cfg_scale1",
            &full,
            false,
            true,
            true,
            true,
            Some(vec![1.0, 1.0]),
        ),
    ];
    for (name, model, uncond, xs, mask, bps, scales) in cases {
        let got = run(model, &c, uncond, xs, mask, bps, scales);
        check_case(name, &got, &c.raw(&format!("{name}/out/x1_hat")).1);
    }
}

#[test]
fn the_host_path_is_chosen_explicitly_and_refused_where_the_kernels_do_not_run() {
    let model = load(
        "A_base_dit",
        "weights.safetensors",
        &tiny(117, true, PoseCondType::Full, 3),
    );
    let dev = device();
    match model.compile_host() {
        Ok(h) => {
            assert!(Execution::host_available());
            assert_eq!(Execution::auto(&dev), Execution::Host);
            assert_eq!(h.config(), &model.config);
        }
        Err(e) => {
            // No AVX-512F/AVX2 here, or `FLOWHOI_KERNELS=off` (CI's portable run).
            assert!(matches!(e, flowhoi_flow::Error::HostUnavailable), "{e}");
            assert!(!Execution::host_available());
            assert_eq!(Execution::auto(&dev), Execution::Burn);
        }
    }
    for e in [Execution::Burn, Execution::Host] {
        assert_eq!(e.name().parse::<Execution>().unwrap(), e);
        let json = serde_json::to_string(&e).unwrap();
        assert_eq!(json, format!("\"{}\"", e.name()));
    }
    assert!("gpu".parse::<Execution>().is_err());
}

#[test]
fn host_model_matches_burn_model_off_the_fixture_cases() {
    // Inputs the fixtures do not cover: no text at all, CFG without an unconditional text
    // (the two halves differ in whether they attend to text), and a velocity network. The
    // compiled host model and the burn model must agree on each.
    let c = Cases::open("A_base_dit", "cases.safetensors");
    let config = tiny(117, true, PoseCondType::Full, 3);
    let burn = load("A_base_dit", "weights.safetensors", &config);
    let Some(host) = compiled(&burn) else {
        return; // Only the burn path runs here.
    };
    let x = c.motion("in/x");
    let t = c.raw("in/t").1;
    let emb: Tensor<3> = c.tensor("in/t5_emb");
    let mask: Tensor<2> = c.tensor("in/t5_mask");
    let text = burn
        .encode_text(emb.clone(), Some(mask.clone()), false)
        .unwrap();
    let uncond = burn.encode_text(emb, Some(mask), true).unwrap();
    let (ht, hu) = (
        host.prepare_text(&text).unwrap(),
        host.prepare_text(&uncond).unwrap(),
    );
    let plain = DitInput::new(x.clone(), t.clone()).x_start(c.motion("in/x_start"));
    let velocity = flowhoi_flow::dit::Prediction::Velocity { sigma_min: 1e-4 };
    let burn_v = burn.clone().with_prediction(velocity);
    let host_v = burn_v.compile_host().unwrap();
    let cases: [(&str, Tensor<3>, Tensor<3>); 3] = [
        (
            "no text",
            burn.forward(&plain).unwrap(),
            host.forward(&plain.clone().with_text(None)).unwrap(),
        ),
        (
            "CFG without unconditional text",
            burn.forward_cfg(&plain.clone().text(&text), None, &[2.5, 1.5])
                .unwrap(),
            host.forward_cfg(&plain.clone().with_text(Some(&ht)), None, &[2.5, 1.5])
                .unwrap(),
        ),
        (
            "velocity prediction, CFG",
            burn_v
                .forward_cfg(&plain.clone().text(&text), Some(&uncond), &[2.5, 2.5])
                .unwrap(),
            host_v
                .forward_cfg(&plain.clone().with_text(Some(&ht)), Some(&hu), &[2.5, 2.5])
                .unwrap(),
        ),
    ];
    for (name, a, b) in &cases {
        let err = assert_close(name, &to_released(b), &to_released(a), ATOL, RTOL);
        eprintln!("{name}: host vs burn {err:.2e}");
    }
    // A text prepared for another batch is a shape error, not a wrong answer.
    let one = DitInput::new(x.narrow(0, 0, 1), t[..1].to_vec()).text(&ht);
    assert!(host.forward(&one).is_err());
}

#[test]
fn grasp_forwards_match_reference() {
    let c = Cases::open("B_grasp_dit", "cases.safetensors");
    let with_pose = load(
        "B_grasp_dit",
        "weights.safetensors",
        &tiny(108, true, PoseCondType::Grasp, 49),
    );
    let no_pose = load(
        "B_grasp_dit",
        "weights_nopose.safetensors",
        &tiny(108, false, PoseCondType::Grasp, 49),
    );
    let cases: [(&str, &HoiDit, bool, bool, Option<Vec<f32>>); 6] = [
        ("b0_full", &with_pose, false, true, None),
        ("b1_no_x_start", &with_pose, false, false, None),
        ("b2_uncond", &with_pose, true, false, None),
        (
            "b3_cfg_per_sample",
            &with_pose,
            false,
            false,
            Some(vec![1.0, 2.5]),
        ),
        ("b4_nopose", &no_pose, false, false, None),
        ("b5_nopose_uncond", &no_pose, true, false, None),
    ];
    for (name, model, uncond, xs, scales) in cases {
        let got = run(model, &c, uncond, xs, true, true, scales);
        check_case(name, &got, &c.raw(&format!("{name}/out/x1_hat")).1);
    }
}

#[test]
fn checkpoint_round_trips_and_mismatches_are_listed() {
    let config = tiny(117, true, PoseCondType::Full, 3);
    let model = load("A_base_dit", "weights.safetensors", &config);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    model
        .to_weights("saved")
        .unwrap()
        .write_safetensors(&path)
        .unwrap();
    let original =
        WeightMap::from_safetensors(fixture_dir("A_base_dit").join("weights.safetensors")).unwrap();
    let saved = WeightMap::from_safetensors(&path).unwrap();
    assert_eq!(
        original.keys().collect::<Vec<_>>(),
        saved.keys().collect::<Vec<_>>()
    );
    for k in original.keys() {
        assert_eq!(original.get(k), saved.get(k), "{k}");
    }
    // The grasp fixture's weights do not fit the interaction configuration.
    let w =
        WeightMap::from_safetensors(fixture_dir("B_grasp_dit").join("weights_nopose.safetensors"))
            .unwrap();
    let e = HoiDit::from_weights(&config, w, &device())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("input_process.poseEmbedding.weight: expected [32, 242], got [32, 116]"),
        "{e}"
    );
    assert!(e.contains("output_process.poseFinal.linear.weight"), "{e}");
}

#[test]
fn bps_encoder_width_is_an_option_that_defaults_to_the_released_512() {
    // A model card written before the option existed has no field: the released width.
    let mut json = serde_json::to_value(tiny(117, true, PoseCondType::Full, 3)).unwrap();
    json.as_object_mut().unwrap().remove("bps_encoder_hidden");
    let old: DitConfig = serde_json::from_value(json).unwrap();
    assert_eq!(
        old.bps_encoder_hidden,
        flowhoi_flow::dit::BPS_ENCODER_HIDDEN
    );

    let mut narrow = old.clone();
    narrow.bps_encoder_hidden = 16;
    let back: DitConfig = serde_json::from_str(&serde_json::to_string(&narrow).unwrap()).unwrap();
    assert_eq!(back, narrow);
    let model = HoiDit::from_weights(&narrow, WeightMap::random(5), &device()).unwrap();
    let w = model.to_weights("narrow").unwrap();
    assert_eq!(w.get("bps_encoder.0.weight").unwrap().shape, [16, 12]);
    assert_eq!(w.get("bps_encoder.2.weight").unwrap().shape, [8, 16]);
    // Those weights do not fit the released width, and the error names both tensors.
    let e = HoiDit::from_weights(&old, w, &device())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bps_encoder.0.weight: expected [512, 12], got [16, 12]")
            && e.contains("bps_encoder.2.weight"),
        "{e}"
    );
    narrow.bps_encoder_hidden = 0;
    assert!(narrow.validate().is_err());
}

/// Any [`TextEncoder`](flowhoi_flow::text::TextEncoder) conditions the DiT (here the hashed
/// encoder of `flowhoi-text`; flan-t5 and the feature cache implement the same trait), and a
/// width that is not the model's `text_dim` is a shape error naming the text features.
#[test]
fn the_dit_takes_any_text_encoder() {
    let enc = flowhoi_text::HashedTextEncoder::new(64, 77, 5);
    let dev = device();
    let mut c = DitConfig::flowhoi_grasp();
    (c.latent_dim, c.ff_size, c.layers, c.text_dim) = (32, 64, 1, 64);
    let dit = HoiDit::from_weights(&c, WeightMap::random(3), &dev).unwrap();
    let (cond, uncond) = dit
        .encode_prompts(&enc, &["pick up the mug"], &dev)
        .unwrap();
    assert_eq!(cond.tokens().dims(), [1, 77, 32]);
    assert!(cond.key_padding().is_some() && uncond.key_padding().is_some());
    c.text_dim = 128;
    let wide = HoiDit::from_weights(&c, WeightMap::random(3), &dev).unwrap();
    let e = wide
        .encode_prompts(&enc, &["pick up the mug"], &dev)
        .unwrap_err();
    assert!(e.to_string().contains("text features"), "{e}");
}

/// The host-buffer forward against the all-burn path on random configurations: widths, heads,
/// layers, frames, batch, with and without text (padded), BPS and the pose condition (both
/// types), grasp and interaction widths, both prediction targets, plain forwards and CFG with
/// random per-sample scales. Random weights (`WeightMap::random`) and inputs, seeded: the
/// same cases on every run. Within the fixtures' tolerance.
#[test]
fn host_and_burn_paths_agree_on_random_configurations() {
    use flowhoi_flow::dit::Prediction;
    let dev = device();
    let mut rng = Rng(0x2545_f491);
    let (mut cases, mut differ) = (0, 0);
    for case in 0..24u32 {
        let heads = [1, 2, 4][rng.pick(3)];
        let latent = heads * [8, 12, 16][rng.pick(3)];
        let pose = [None, Some(PoseCondType::Full), Some(PoseCondType::Grasp)][rng.pick(3)];
        let frames = 4 + rng.pick(9);
        let n_feats = if pose.is_some() || rng.pick(2) == 0 {
            117
        } else {
            108
        };
        let text_dim = [0, 16, 24][rng.pick(3)];
        let config = DitConfig {
            n_feats,
            latent_dim: latent,
            ff_size: latent * [1, 2, 3][rng.pick(3)],
            layers: 1 + rng.pick(3),
            heads,
            text_dim: text_dim.max(8),
            use_pose_cond: pose.is_some(),
            pose_cond_type: pose.unwrap_or_default(),
            grasp_frame: 1 + rng.pick(frames - 1),
            use_bps: rng.pick(2) == 0,
            bps_dim: 12,
            bps_hidden: 8,
            bps_encoder_hidden: 16,
        };
        let prediction = if rng.pick(2) == 0 {
            Prediction::X1
        } else {
            Prediction::Velocity { sigma_min: 1e-4 }
        };
        let burn = HoiDit::from_weights(&config, WeightMap::random(case), &dev)
            .unwrap()
            .with_prediction(prediction);
        let Some(host) = compiled(&burn) else {
            return; // Only the burn path runs here.
        };
        let batch = 1 + rng.pick(3);
        let tensor3 =
            |v: Vec<f32>, d: [usize; 3]| Tensor::<3>::from_data(TensorData::new(v, d), &dev);
        let x = tensor3(
            rng.values(batch * frames * n_feats),
            [batch, frames, n_feats],
        );
        let x_start = tensor3(
            rng.values(batch * frames * n_feats),
            [batch, frames, n_feats],
        );
        let t: Vec<f32> = rng.values(batch).iter().map(|v| (v + 1.0) * 0.45).collect();
        let bps =
            Tensor::<2>::from_data(TensorData::new(rng.values(batch * 12), [batch, 12]), &dev);
        let tokens = 3 + rng.pick(6);
        let emb = tensor3(
            rng.values(batch * tokens * config.text_dim),
            [batch, tokens, config.text_dim],
        );
        // Each prompt has 1..=tokens real tokens, the rest padding.
        let mask: Vec<f32> = (0..batch)
            .flat_map(|_| {
                let real = 1 + rng.pick(tokens);
                (0..tokens).map(move |j| if j < real { 1.0 } else { 0.0 })
            })
            .collect();
        let mask = Tensor::<2>::from_data(TensorData::new(mask, [batch, tokens]), &dev);
        let with_text = text_dim > 0;
        let cfg = rng.pick(2) == 0;
        let scales: Vec<f32> = rng.values(batch).iter().map(|v| 1.5 + v).collect();
        let text = burn
            .encode_text(emb.clone(), Some(mask.clone()), false)
            .unwrap();
        let uncond = burn
            .encode_text(emb.clone(), Some(mask.clone()), true)
            .unwrap();
        let (ht, hu) = (
            host.prepare_text(&text).unwrap(),
            host.prepare_text(&uncond).unwrap(),
        );
        let mut input = DitInput::new(x.clone(), t.clone());
        if with_text {
            input = input.text(&text);
        }
        if config.use_pose_cond {
            input = input.x_start(x_start.clone());
        }
        if config.use_bps {
            input = input.bps(bps.clone());
        }
        let host_input = input.clone().with_text(with_text.then_some(&ht));
        let (a, b) = if cfg {
            (
                host.forward_cfg(&host_input, with_text.then_some(&hu), &scales),
                burn.forward_cfg(&input, with_text.then_some(&uncond), &scales),
            )
        } else {
            (host.forward(&host_input), burn.forward(&input))
        };
        let (a, b) = (to_released(&a.unwrap()), to_released(&b.unwrap()));
        let what = format!(
            "case {case}: {config:?}, {prediction:?}, batch {batch}, text {with_text}, cfg {cfg}"
        );
        let err = assert_close(&what, &a, &b, ATOL, RTOL);
        assert!(err.is_finite(), "{what}");
        differ += usize::from(a != b);
        cases += 1;
    }
    assert_eq!(cases, 24);
    // The two paths are different code: their outputs differ in the last bits (a test of
    // one path against itself would pass trivially).
    assert!(differ > 0, "the host model never ran");
    eprintln!(
        "host kernels: {:?}; {differ} of {cases} cases differ in rounding",
        flowhoi_flow::kernels::instruction_set()
    );
}
