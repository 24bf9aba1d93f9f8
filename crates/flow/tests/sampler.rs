//! The 5-step sampling chains of fixture D (the A model inside the CFG wrapper).

use burn::tensor::Tensor;
use flowhoi_flow::dit::{DitInput, EncodedText, HoiDit, PoseCondType};
use flowhoi_flow::sampler::{
    Constraints, EulerSampler, GuidanceLoss, InpaintPhase, Inpainting, KeyframeGuidance, XPredictor,
};
use flowhoi_flow::weights::WeightMap;

use crate::common::{self, Cases, assert_close, device, fixture_dir, to_released};

/// 1e-5 relative (of each tensor's max) and 1e-5 absolute on every step: the fixture README's
/// chain tolerance. Errors grow a little per step through the model, and the raw guidance
/// gradients are large (20-80) before the clamp.
const ATOL: f32 = 1e-5;
const RTOL: f32 = 1e-5;

struct Predictor<'a> {
    model: &'a HoiDit,
    text: &'a EncodedText,
    uncond: &'a EncodedText,
    x_start: Tensor<3>,
    bps: Tensor<2>,
    scales: Vec<f32>,
}

impl XPredictor for Predictor<'_> {
    fn predict_x1(&self, x: &Tensor<3>, t: &[f32]) -> flowhoi_flow::Result<Tensor<3>> {
        let input = DitInput::new(x.clone(), t.to_vec())
            .text(self.text)
            .x_start(self.x_start.clone())
            .bps(self.bps.clone());
        self.model
            .forward_cfg(&input, Some(self.uncond), &self.scales)
    }
}

#[test]
fn five_step_chains_match_reference() {
    let config = common::tiny(117, Some(PoseCondType::Full), 3, 1024, 12);
    let w =
        WeightMap::from_safetensors(fixture_dir("A_base_dit").join("weights.safetensors")).unwrap();
    let model = HoiDit::from_weights(&config, w, &device()).unwrap();
    let c = Cases::open("D_sampler_5step", "runs.safetensors");
    let emb: Tensor<3> = c.tensor("in/t5_emb");
    let mask: Tensor<2> = c.tensor("in/t5_mask");
    let text = model
        .encode_text(emb.clone(), Some(mask.clone()), false)
        .unwrap();
    let uncond = model.encode_text(emb, Some(mask), true).unwrap();
    let bps: Tensor<4> = c.tensor("in/object_bps");
    let f32s = |v: Vec<f32>| v;
    let mean: Vec<f32> = f32s(stats(&c, "in/mean"));
    let std: Vec<f32> = f32s(stats(&c, "in/std"));
    // Guidance target and mask are stored [B, T, 1, F]: already batch-first frame-major.
    let (gs, gt) = c.raw("in/guid_target");
    let target: Tensor<3> = Tensor::from_data(
        burn::tensor::TensorData::new(gt, [gs[0], gs[1], gs[3]]),
        &device(),
    );
    let (ms, gm) = c.raw_any("in/guid_mask");
    let gmask: Tensor<3> = Tensor::from_data(
        burn::tensor::TensorData::new(gm, [ms[0], ms[1], ms[3]]),
        &device(),
    );

    let runs = [
        ("d5_plain", 1.0, None, false),
        ("d5_guid_cfg1", 1.0, Some(GuidanceLoss::Mse), false),
        ("d5_guid_cfg2p5", 2.5, Some(GuidanceLoss::Mse), false),
        ("d5_inp_cfg1", 1.0, None, true),
        ("d5_guid_inp_cfg1", 1.0, Some(GuidanceLoss::Mse), true),
        ("d5_guid_inp_cfg2p5", 2.5, Some(GuidanceLoss::Mse), true),
        ("d5_guidL1_inp_cfg1", 1.0, Some(GuidanceLoss::L1), true),
    ];
    for (run, scale, loss, inpaint) in runs {
        let predictor = Predictor {
            model: &model,
            text: &text,
            uncond: &uncond,
            x_start: c.motion("in/x_start"),
            bps: bps.clone().reshape([2, 12]),
            scales: vec![scale; 2],
        };
        let guidance = loss.map(|loss| KeyframeGuidance {
            target: target.clone(),
            mask: gmask.clone(),
            mean: mean.clone(),
            std: std.clone(),
            scale: 10.0,
            loss,
            cut_frame: 6,
            stop_from: 0.98,
        });
        let inpainting = inpaint.then(|| Inpainting {
            first: (
                InpaintPhase {
                    target: c.motion("in/inp_target1"),
                    mask: c.motion_any("in/inp_mask1"),
                    noise: Some(c.motion(&format!("{run}/in/inpaint_noise1"))),
                },
                0.5,
            ),
            second: Some((
                InpaintPhase {
                    target: c.motion("in/inp_target2"),
                    mask: c.motion_any("in/inp_mask2"),
                    noise: Some(c.motion(&format!("{run}/in/inpaint_noise2"))),
                },
                0.8,
            )),
        });
        let mut steps = Vec::new();
        let out = EulerSampler::new(5, 1e-4)
            .unwrap()
            .sample_recorded(
                &predictor,
                c.motion("in/x0"),
                &Constraints {
                    guidance: guidance.as_ref(),
                    inpainting: inpainting.as_ref(),
                    clamp: None,
                    sample: None,
                },
                |r| steps.push(r),
            )
            .unwrap();
        let mut worst = 0.0f32;
        for (i, s) in steps.iter().enumerate() {
            let p = format!("{run}/step{i}");
            assert_eq!(
                s.t,
                c.raw(&format!("{p}/t")).1[0],
                "{p}: t must be bit-exact"
            );
            worst = worst.max(assert_close(
                &format!("{p}/x1_pred"),
                &to_released(&s.x1_pred),
                &c.raw(&format!("{p}/x1_pred")).1,
                ATOL,
                RTOL,
            ));
            if let Some(g) = &s.guidance_grad {
                worst = worst.max(assert_close(
                    &format!("{p}/grad"),
                    &to_released(g),
                    &c.raw(&format!("{p}/guidance_grad_raw")).1,
                    ATOL,
                    RTOL,
                ));
            }
            worst = worst.max(assert_close(
                &format!("{p}/x_out"),
                &to_released(&s.x_out),
                &c.raw(&format!("{p}/x_out")).1,
                ATOL,
                RTOL,
            ));
        }
        assert_close(
            &format!("{run}/x_final"),
            &to_released(&out),
            &c.raw(&format!("{run}/out/x_final")).1,
            ATOL,
            RTOL,
        );
        eprintln!("{run}: worst step error {worst:.2e}");
    }
}

fn stats(c: &Cases, key: &str) -> Vec<f32> {
    c.raw_f64(key).into_iter().map(|v| v as f32).collect()
}

/// A [`SampleGuidance`] corrects `x̂₁` before the velocity is formed: with a predictor of
/// zeros and a constant correction `δ`, every step aims at `δ`, so the sample ends at `δ`
/// (up to `σ_min`); a correction that is off leaves the run bit for bit.
#[test]
fn sample_guidance_corrects_the_prediction_before_the_velocity() {
    use burn::tensor::Tensor;
    use flowhoi_flow::sampler::{Constraints, EulerSampler, SampleGuidance, XPredictor};
    #[derive(Debug)]
    struct Zeros;
    impl XPredictor for Zeros {
        fn predict_x1(&self, x: &Tensor<3>, _: &[f32]) -> flowhoi_flow::Result<Tensor<3>> {
            Ok(x.zeros_like())
        }
    }
    #[derive(Debug)]
    struct Constant(f32, f64);
    impl SampleGuidance for Constant {
        fn gradient(&self, x1: &Tensor<3>, t: f32) -> flowhoi_flow::Result<Option<Tensor<3>>> {
            Ok((f64::from(t) >= self.1).then(|| x1.ones_like().mul_scalar(self.0)))
        }
    }
    let device = Default::default();
    let x0 = Tensor::<3>::from_data(
        burn::tensor::TensorData::new(vec![0.3f32, -1.2, 2.0, 0.7, 0.1, -0.4], [1, 2, 3]),
        &device,
    );
    let sampler = EulerSampler::new(10, 1e-4).unwrap();
    let run = |g: Option<&dyn SampleGuidance>| -> Vec<f32> {
        let c = Constraints {
            sample: g,
            ..Constraints::default()
        };
        sampler
            .sample(&Zeros, x0.clone(), &c)
            .unwrap()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap()
    };
    let plain = run(None);
    let guided = run(Some(&Constant(0.25, 0.0)));
    for (p, g) in plain.iter().zip(&guided) {
        assert!(p.abs() < 1e-3 && (g - 0.25).abs() < 1e-3, "{p} {g}");
    }
    // Clamped to [−1, 1].
    for g in run(Some(&Constant(5.0, 0.0))) {
        assert!((g - 1.0).abs() < 1e-3, "{g}");
    }
    // Off (its window starts after the last step): the unguided run, bit for bit.
    assert_eq!(run(Some(&Constant(0.25, 2.0))), plain);
}
