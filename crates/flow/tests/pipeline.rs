//! Two-stage generation end to end, from random weights, in both configurations.

use burn::tensor::{Tensor, TensorData};
use flowhoi_flow::dit::EncodedText;
use flowhoi_flow::dit::{DitConfig, HoiDit, PoseCondType};
use flowhoi_flow::pipeline::{
    GenerationConfig, GenerationNoise, GenerationRecorder, GenerationRequest, GenerationTrace,
    InpaintStyle, Keyframes, NoRecorder, Stage, TRANSITION_FRAME, generate, generate_recorded,
};
use flowhoi_flow::weights::WeightMap;
use flowhoi_hoi_repr::normalize::{Normalizer, Projection, ProjectionUse};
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

struct Setup {
    grasp: HoiDit,
    inter: HoiDit,
    grasp_t: Normalizer,
    inter_t: Normalizer,
    g_text: (EncodedText, EncodedText),
    i_text: (EncodedText, EncodedText),
    bps: Tensor<2>,
    raw: Tensor<3>,
}

/// Random models, statistics and inputs; with `projection`, the interaction transform
/// projects with a random matrix and a stored inverse that is exact to ~1e-4 only (as the
/// shipped one is).
fn setup(projection: bool) -> Setup {
    let dev = device();
    let grasp = HoiDit::from_weights(&tiny(108, false), WeightMap::random(1), &dev).unwrap();
    let inter = HoiDit::from_weights(&tiny(117, true), WeightMap::random(2), &dev).unwrap();
    let mut rng = LegacyRandomState::new(3);
    let mean: Vec<f64> = (0..117).map(|_| rng.standard_normal() * 0.1).collect();
    let std: Vec<f64> = (0..117).map(|_| 0.2 + rng.uniform(0.0, 0.5)).collect();
    let mut inter_t = Normalizer::new(&mean, &std, (1.0, 0.0)).unwrap();
    let grasp_t = inter_t.subset(0..108).unwrap();
    if projection {
        // A signed permutation scaled by 2 (exactly invertible), with the stored inverse
        // off by 1e-4 relative: the round trip then moves values visibly.
        let mut p = vec![0.0f32; 117 * 117];
        let mut inv = vec![0.0f32; 117 * 117];
        for i in 0..117 {
            let j = (i * 7 + 3) % 117;
            let sign = if i % 3 == 0 { -1.0 } else { 1.0 };
            p[i * 117 + j] = 2.0 * sign;
            inv[j * 117 + i] = 0.5 * sign * (1.0 + 1e-4 * ((i % 5) as f32 - 2.0));
        }
        inter_t = inter_t
            .with_projection(Projection::new(117, p, inv).unwrap())
            .unwrap();
    }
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
    let raw = randn(&mut rng, [B, 2, 117], 0.3);
    Setup {
        grasp,
        inter,
        grasp_t,
        inter_t,
        g_text,
        i_text,
        bps,
        raw,
    }
}

impl Setup {
    fn generate(
        &self,
        config: &GenerationConfig,
        keyframes: Keyframes,
        noise: &GenerationNoise,
        recorder: &mut dyn GenerationRecorder,
    ) -> flowhoi_flow::Result<flowhoi_flow::pipeline::GenerationOutput> {
        let request = GenerationRequest {
            keyframes,
            grasp_text: (&self.g_text.0, &self.g_text.1),
            interaction_text: (&self.i_text.0, &self.i_text.1),
            bps: self.bps.clone(),
            interaction_guidance: None,
        };
        let config = GenerationConfig {
            interaction_frames: T2,
            ..config.clone()
        };
        generate_recorded(
            &self.grasp,
            &self.inter,
            &self.grasp_t,
            &self.inter_t,
            &config,
            &request,
            noise,
            recorder,
        )
    }
}

fn run(config: &GenerationConfig, seed: u32) -> flowhoi_flow::pipeline::GenerationOutput {
    let s = setup(false);
    let noise = GenerationNoise::from_seed(seed, B, T2, &device());
    let config = GenerationConfig {
        interaction_frames: T2,
        ..config.clone()
    };
    let request = GenerationRequest {
        keyframes: Keyframes::RoundTripped(s.raw.clone()),
        grasp_text: (&s.g_text.0, &s.g_text.1),
        interaction_text: (&s.i_text.0, &s.i_text.1),
        bps: s.bps.clone(),
        interaction_guidance: None,
    };
    generate(
        &s.grasp, &s.inter, &s.grasp_t, &s.inter_t, &config, &request, &noise,
    )
    .unwrap()
}

fn values(t: &Tensor<3>) -> Vec<f32> {
    t.to_data().try_to_vec::<f32>().unwrap()
}

/// Raw keyframes are round-tripped through the interaction transform, exactly as
/// `Normalizer::round_trip` does it; the recorder sees each stage's targets and steps.
#[test]
fn raw_keyframes_are_round_tripped_and_every_stage_is_recorded() {
    let s = setup(true);
    let noise = GenerationNoise::from_seed(5, B, T2, &device());
    let config = GenerationConfig::released();
    let mut raw_trace = GenerationTrace::default();
    let a = s
        .generate(
            &config,
            Keyframes::Raw(s.raw.clone()),
            &noise,
            &mut raw_trace,
        )
        .unwrap();
    let raw = values(&s.raw);
    let tripped = s.inter_t.round_trip(&raw).unwrap();
    let moved = raw
        .iter()
        .zip(&tripped)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        moved > 1e-5,
        "the round trip moved keyframes by only {moved}"
    );
    let pre = Tensor::from_data(TensorData::new(tripped.clone(), [B, 2, 117]), &device());
    let mut trace = GenerationTrace::default();
    let b = s
        .generate(&config, Keyframes::RoundTripped(pre), &noise, &mut trace)
        .unwrap();
    assert_eq!(a.interaction, b.interaction);
    let c = s
        .generate(
            &config,
            Keyframes::RoundTripped(s.raw.clone()),
            &noise,
            &mut NoRecorder,
        )
        .unwrap();
    assert_ne!(
        a.interaction, c.interaction,
        "the round trip changed nothing"
    );

    // The grasp stage's guidance target holds the round-tripped keyframes at frames 0, 49.
    let g = raw_trace.stage(Stage::Grasp);
    let (target, mask) = g.guidance.as_ref().unwrap();
    let (target, mask) = (values(target), values(mask));
    for smp in 0..B {
        for (fr, k) in [(0, 0), (TRANSITION_FRAME, 1)] {
            let at = (smp * 50 + fr) * 108;
            let kf = (smp * 2 + k) * 117;
            assert_eq!(&target[at..at + 108], &tripped[kf..kf + 108]);
            assert!(mask[at..at + 108].iter().all(|&m| m == 1.0));
        }
    }
    assert!(g.inpainting.is_empty() && g.clamp.is_none());
    for stage in [Stage::Grasp, Stage::Interaction] {
        let st = raw_trace.stage(stage);
        assert_eq!(st.steps.len(), config.steps);
        for (i, r) in st.steps.iter().enumerate() {
            assert_eq!(r.t, i as f32 / config.steps as f32);
        }
    }
    // The last step's output is the stage's sample.
    let last = raw_trace.stage(Stage::Interaction).steps.last().unwrap();
    let phys = s
        .inter_t
        .inverse(&values(&last.x_out), ProjectionUse::Default)
        .unwrap();
    assert!((phys[5] - a.interaction[0].as_slice()[5]).abs() < 1e-6);
    assert!(raw_trace.stage(Stage::Interaction).x_start.is_some());
}

/// Clean-target inpainting needs no inpainting noises; noised inpainting refuses to run
/// without them.
#[test]
fn inpainting_noises_are_needed_only_by_noised_inpainting() {
    let s = setup(false);
    let full = GenerationNoise::from_seed(9, B, T2, &device());
    let bare = GenerationNoise::new(full.grasp.clone(), full.interaction.clone());
    let kf = || Keyframes::RoundTripped(s.raw.clone());
    let paper = GenerationConfig::paper();
    let a = s.generate(&paper, kf(), &full, &mut NoRecorder).unwrap();
    let b = s.generate(&paper, kf(), &bare, &mut NoRecorder).unwrap();
    assert_eq!(a.interaction, b.interaction);
    let mut trace = GenerationTrace::default();
    s.generate(&paper, kf(), &bare, &mut trace).unwrap();
    let inter = trace.stage(Stage::Interaction);
    assert_eq!(inter.inpainting.len(), 1);
    assert_eq!(inter.clamp.as_ref().map(|c| c.0), Some(TRANSITION_FRAME));
    assert_eq!(trace.stage(Stage::Grasp).inpainting.len(), 2);
    let noised = GenerationConfig {
        inpainting: Some(InpaintStyle::Noised),
        ..paper
    };
    assert!(s.generate(&noised, kf(), &full, &mut NoRecorder).is_ok());
    match s.generate(&noised, kf(), &bare, &mut NoRecorder) {
        Err(flowhoi_flow::Error::InvalidConfig { reason }) => {
            assert!(reason.contains("noised inpainting"), "{reason}")
        }
        other => panic!("{other:?}"),
    }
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

/// Both stages on the compiled host models: the same sequences as the burn models (the
/// paper configuration, CFG 2.5 and inpainting, so both the guided and the stacked paths
/// run), to the sampler's accumulated rounding, the same on every run, and the path of each
/// stage reported.
#[test]
fn the_host_path_generates_what_the_burn_path_does_and_says_so() {
    use flowhoi_flow::dit::Execution;
    if !Execution::host_available() {
        return; // Only the burn path runs here.
    }
    let s = setup(false);
    let (gh, ih) = (
        s.grasp.compile_host().unwrap(),
        s.inter.compile_host().unwrap(),
    );
    let config = GenerationConfig {
        interaction_frames: T2,
        steps: 6,
        ..GenerationConfig::paper()
    };
    let noise = GenerationNoise::from_seed(9, B, T2, &device());
    let request = GenerationRequest {
        keyframes: Keyframes::RoundTripped(s.raw.clone()),
        grasp_text: (&s.g_text.0, &s.g_text.1),
        interaction_text: (&s.i_text.0, &s.i_text.1),
        bps: s.bps.clone(),
        interaction_guidance: None,
    };
    let (g, i) = (&s.grasp_t, &s.inter_t);
    let burn = generate(&s.grasp, &s.inter, g, i, &config, &request, &noise).unwrap();
    let host = generate(&gh, &ih, g, i, &config, &request, &noise).unwrap();
    let again = generate(&gh, &ih, g, i, &config, &request, &noise).unwrap();
    assert_eq!(burn.execution, [Execution::Burn; 2]);
    assert_eq!(host.execution, [Execution::Host; 2]);
    assert_eq!(host.interaction, again.interaction, "deterministic");
    let mut differ = false;
    for (h, b) in host.interaction.iter().zip(&burn.interaction) {
        differ |= h != b;
        common::assert_close("interaction", h.as_slice(), b.as_slice(), 1e-4, 1e-3);
    }
    assert!(differ, "the host path did not run");
    // Mixed: a host grasp stage and a burn interaction stage.
    let mixed = generate(&gh, &s.inter, g, i, &config, &request, &noise).unwrap();
    assert_eq!(mixed.execution, [Execution::Host, Execution::Burn]);
}
