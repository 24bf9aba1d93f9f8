//! Two-stage generation end to end, from random weights, in both configurations.

use burn::tensor::{Tensor, TensorData};
use flowhoi_flow::dit::{DitConfig, HoiDit, PoseCondType};
use flowhoi_flow::pipeline::{
    GenerationConfig, GenerationNoise, GenerationRequest, TRANSITION_FRAME, generate,
};
use flowhoi_flow::weights::WeightMap;
use flowhoi_hoi_repr::normalize::Normalizer;
use flowhoi_hoi_repr::numpy_rng::LegacyRandomState;

use crate::common::{self, device};

const B: usize = 2;
const T2: usize = 60;

fn tiny(n_feats: usize, pose: bool) -> DitConfig {
    common::tiny(n_feats, pose.then_some(PoseCondType::Full), 49, 64, 30)
}

fn randn(rng: &mut LegacyRandomState, shape: [usize; 3], s: f64) -> Tensor<3> {
    let n = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| (rng.standard_normal() * s) as f32).collect();
    Tensor::from_data(TensorData::new(v, shape), &device())
}

fn run(config: &GenerationConfig, seed: u32) -> flowhoi_flow::pipeline::GenerationOutput {
    let dev = device();
    let grasp = HoiDit::from_weights(&tiny(108, false), WeightMap::random(1), &dev).unwrap();
    let inter = HoiDit::from_weights(&tiny(117, true), WeightMap::random(2), &dev).unwrap();
    let mut rng = LegacyRandomState::new(3);
    let mean: Vec<f64> = (0..117).map(|_| rng.standard_normal() * 0.1).collect();
    let std: Vec<f64> = (0..117).map(|_| 0.2 + rng.uniform(0.0, 0.5)).collect();
    let inter_t = Normalizer::new(&mean, &std, (1.0, 0.0)).unwrap();
    let grasp_t = inter_t.subset(0..108).unwrap();
    let emb = randn(&mut rng, [B, 77, 64], 1.0);
    let g_text = (
        grasp.encode_text(emb.clone(), None, false).unwrap(),
        grasp.encode_text(emb.clone(), None, true).unwrap(),
    );
    let i_text = (
        inter.encode_text(emb.clone(), None, false).unwrap(),
        inter.encode_text(emb, None, true).unwrap(),
    );
    let bps: Tensor<2> = randn(&mut rng, [B, 1, 30], 0.05).reshape([B, 30]);
    let request = GenerationRequest {
        keyframes: randn(&mut rng, [B, 2, 117], 0.3),
        grasp_text: (&g_text.0, &g_text.1),
        interaction_text: (&i_text.0, &i_text.1),
        bps,
    };
    let mut config = config.clone();
    config.interaction_frames = T2;
    let noise = GenerationNoise::from_seed(seed, B, T2, &dev);
    generate(
        &grasp, &inter, &grasp_t, &inter_t, &config, &request, &noise,
    )
    .unwrap()
}

#[test]
fn released_configuration_generates_deterministically() {
    let a = run(&GenerationConfig::released(), 42);
    assert_eq!((a.grasp.len(), a.interaction.len()), (B, B));
    assert_eq!((a.grasp[0].frames(), a.grasp[0].dim()), (50, 108));
    assert_eq!(
        (a.interaction[1].frames(), a.interaction[1].dim()),
        (T2, 117)
    );
    let b = run(&GenerationConfig::released(), 42);
    assert_eq!(a.interaction, b.interaction, "same seed, same output");
    let c = run(&GenerationConfig::released(), 43);
    assert_ne!(a.interaction, c.interaction);
}

#[test]
fn paper_configuration_keeps_the_grasp_prefix_and_transition_state() {
    let out = run(&GenerationConfig::paper(), 7);
    for (g, i) in out.grasp.iter().zip(&out.interaction) {
        let gt = g.frame(TRANSITION_FRAME).unwrap();
        let it = i.frame(TRANSITION_FRAME).unwrap();
        // The clamp holds the transition frame at the grasp's last frame (orientations are
        // re-orthonormalised afterwards, so compare positions, PCA and distances).
        for r in [0..6, 6..30, 36..60, 66..108] {
            for k in r {
                let (a, b) = (gt.as_slice()[k], it.as_slice()[k]);
                assert!(
                    (a - b).abs() < 1e-4,
                    "dim {k}: grasp {a} vs interaction {b}"
                );
            }
        }
    }
}
