//! flowhoi-scene-tokens against the released code's primitive outputs.
#![allow(clippy::unwrap_used, missing_docs, unreachable_pub)]

use std::path::PathBuf;

use flowhoi_scene_tokens::fourier::fourier_features;
use safetensors::SafeTensors;

fn tensor(st: &SafeTensors<'_>, key: &str) -> Vec<f32> {
    let t = st.tensor(key).unwrap();
    t.data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

#[test]
fn fourier_features_match_reference() {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/flowhoi-official/F_primitives/primitives.safetensors");
    let bytes = std::fs::read(p).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let xyz = tensor(&st, "fourier/in/xyz");
    for nf in [3usize, 16] {
        let want = tensor(&st, &format!("fourier/nf{nf}/out/features"));
        let got = fourier_features(&xyz, nf).unwrap();
        assert_eq!(got.len(), want.len());
        let err = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(err <= 1e-6, "n_f {nf}: max error {err:e}");
    }
}
