//! Integration tests of flowhoi-text against the tiny-T5 fixtures written by
//! `scripts/make_t5_fixtures.py` (transformers 5.27.1, tokenizers 0.23.3).

use std::path::PathBuf;

use burn::tensor::Device;
use flowhoi_kernels::weights::WeightMap;
use flowhoi_text::TextEncoder;
use flowhoi_text::t5::relative_position_bucket;
use flowhoi_text::{
    CachedOrOnline, Error, FeatureCache, T5Config, T5Encoder, T5TextEncoder, T5Tokenizer, Tokens,
};
use safetensors::SafeTensors;

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny-t5")
}

fn device() -> Device {
    Device::default()
}

fn prompts() -> Vec<String> {
    serde_json::from_str(&std::fs::read_to_string(dir().join("prompts.json")).unwrap()).unwrap()
}

struct Expected(Vec<u8>);

impl Expected {
    fn open() -> Self {
        Expected(std::fs::read(dir().join("expected.safetensors")).unwrap())
    }
    fn f32(&self, key: &str) -> (Vec<usize>, Vec<f32>) {
        let st = SafeTensors::deserialize(&self.0).unwrap();
        let t = st.tensor(key).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{key}");
        let v = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        (t.shape().to_vec(), v)
    }
    fn i64(&self, key: &str) -> (Vec<usize>, Vec<i64>) {
        let st = SafeTensors::deserialize(&self.0).unwrap();
        let t = st.tensor(key).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::I64, "{key}");
        let v = t
            .data()
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
            .collect();
        (t.shape().to_vec(), v)
    }
}

fn values<const D: usize>(t: &burn::tensor::Tensor<D>) -> Vec<f32> {
    flowhoi_kernels::weights::raw(t).unwrap().data
}

/// Asserts `|got − want| ≤ rel · max|want|` elementwise; returns the largest relative error.
fn assert_close(what: &str, got: &[f32], want: &[f32], rel: f32) -> f32 {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.1, "{what}: reference is degenerate");
    let mut worst = 0f32;
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let e = (g - w).abs() / scale;
        assert!(e <= rel, "{what}[{i}]: got {g}, want {w} (rel err {e:e})");
        worst = worst.max(e);
    }
    worst
}

fn encoder() -> T5TextEncoder {
    T5TextEncoder::from_dir(dir(), &device()).unwrap()
}

#[test]
fn tokenizer_matches_transformers_with_padding_and_truncation() {
    let tok = T5Tokenizer::from_file(dir().join("tokenizer.json"), 77).unwrap();
    let p = prompts();
    let refs: Vec<&str> = p.iter().map(String::as_str).collect();
    let batch = tok.encode_batch(&refs).unwrap();
    let e = Expected::open();
    let (shape, ids) = e.i64("padded.input_ids");
    let (_, mask) = e.i64("padded.attention_mask");
    assert_eq!(shape, vec![p.len(), 77]);
    let got: Vec<i64> = batch.ids().iter().map(|&i| i64::from(i)).collect();
    assert_eq!(got, ids);
    let got: Vec<i64> = batch.mask().iter().map(|&i| i64::from(i)).collect();
    assert_eq!(got, mask);
    // The long prompt is cut to 76 pieces plus </s> (id 1); the empty one is </s> alone.
    assert_eq!(batch.row(6)[76], 1);
    assert!(batch.row(6).iter().all(|&i| i != 0));
    assert_eq!(&batch.row(7)[..2], &[1, 0]);
    for (i, p) in refs.iter().enumerate() {
        let one = tok.encode_unpadded(p).unwrap();
        let (_, want) = e.i64(&format!("unpadded.{i}.input_ids"));
        let got: Vec<i64> = one.ids().iter().map(|&i| i64::from(i)).collect();
        assert_eq!(got, want, "prompt {i}");
    }
}

#[test]
fn relative_position_buckets_match_transformers() {
    let (_, want) = Expected::open().i64("buckets.bidirectional");
    let got: Vec<i64> = (-299..300)
        .map(|r| relative_position_bucket(r, 32, 128) as i64)
        .collect();
    assert_eq!(got, want);
}

#[test]
fn encoder_matches_transformers_padded_batch() {
    let t5 = encoder();
    let p = prompts();
    let refs: Vec<&str> = p.iter().map(String::as_str).collect();
    let out = t5.encode(&refs, &device()).unwrap();
    let e = Expected::open();
    let (shape, want) = e.f32("padded.hidden");
    assert_eq!(out.features.dims().to_vec(), shape);
    let worst = assert_close("padded hidden", &values(&out.features), &want, 1e-5);
    eprintln!("padded batch: max error {worst:e} of max|ref|");
    let (_, mask) = e.i64("padded.attention_mask");
    let mask: Vec<f32> = mask.iter().map(|&m| m as f32).collect();
    assert_eq!(values(&out.mask), mask);
}

#[test]
fn both_cpu_paths_match_transformers() {
    // The burn-op path and the host path with packed kernels (used by default where the CPU
    // has AVX-512F or AVX2) must both match the fixture.
    let c = T5Config::from_file(dir().join("config.json")).unwrap();
    let mut m =
        T5Encoder::from_safetensors(&c, dir().join("model.safetensors"), &device()).unwrap();
    let tok = T5Tokenizer::from_file(dir().join("tokenizer.json"), 77).unwrap();
    let p = prompts();
    let refs: Vec<&str> = p.iter().map(String::as_str).collect();
    let tokens = tok.encode_batch(&refs).unwrap();
    let (_, want) = Expected::open().f32("padded.hidden");
    let host = m.uses_cpu_kernels();
    let a = values(&m.forward(&tokens).unwrap());
    m.use_cpu_kernels(false).unwrap();
    assert!(!m.uses_cpu_kernels());
    let b = values(&m.forward(&tokens).unwrap());
    let wa = assert_close("default path", &a, &want, 1e-5);
    let wb = assert_close("burn path", &b, &want, 1e-5);
    eprintln!("host kernels in use by default: {host}; max errors {wa:e} / {wb:e}");
}

#[test]
fn encoder_matches_transformers_unpadded_prompts() {
    let t5 = encoder();
    let e = Expected::open();
    for i in 0..prompts().len() {
        let (_, ids) = e.i64(&format!("unpadded.{i}.input_ids"));
        let tokens = Tokens::single(ids.iter().map(|&v| v as u32).collect());
        let h = t5.model().forward(&tokens).unwrap();
        let (shape, want) = e.f32(&format!("unpadded.{i}.hidden"));
        assert_eq!(h.dims()[1..].to_vec(), shape);
        assert_close(&format!("unpadded {i}"), &values(&h), &want, 1e-5);
    }
}

#[test]
fn padding_leaves_real_tokens_unchanged() {
    // Invariant: with the mask, padded keys get zero attention, so each real token's state is
    // the unpadded one (to float rounding).
    let t5 = encoder();
    let tok = t5.tokenizer();
    let prompt = "Lift the alarm clock, then inspect it closely while turning it around.";
    let padded = t5
        .model()
        .forward(&tok.encode_batch(&[prompt]).unwrap())
        .unwrap();
    let one = tok.encode_unpadded(prompt).unwrap();
    let n = one.len();
    let alone = values(&t5.model().forward(&one).unwrap());
    let padded = values(&padded);
    assert_close("real tokens", &padded[..n * 64], &alone, 1e-5);
    // And without the mask they would differ: the test can fail.
    let ids = tok.encode_batch(&[prompt]).unwrap();
    let unmasked = Tokens::new(1, 77, ids.ids().to_vec(), vec![1; 77]).unwrap();
    let u = values(&t5.model().forward(&unmasked).unwrap());
    let diff = u[..n * 64]
        .iter()
        .zip(&alone)
        .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(diff > 1e-3, "attending to padding changed nothing ({diff})");
}

#[test]
fn weights_round_trip_through_hf_keys() {
    let t5 = encoder();
    let c = T5Config::from_file(dir().join("config.json")).unwrap();
    let w = t5.model().to_weights("round trip").unwrap();
    let back = T5Encoder::from_weights(&c, w, &device()).unwrap();
    let tokens = t5.tokenizer().encode_batch(&["pass the apple"]).unwrap();
    let a = values(&t5.model().forward(&tokens).unwrap());
    let b = values(&back.forward(&tokens).unwrap());
    assert_eq!(a, b);
}

#[test]
fn checkpoint_problems_are_listed_by_key() {
    let c = T5Config::from_file(dir().join("config.json")).unwrap();
    let t5 = encoder();
    let full = t5.model().to_weights("edited").unwrap();
    let mut w = WeightMap::new("edited");
    for k in full.keys() {
        if k == "encoder.block.1.layer.0.SelfAttention.k.weight" {
            continue;
        }
        let mut t = full.get(k).unwrap().clone();
        if k == "encoder.final_layer_norm.weight" {
            t.shape = vec![63];
            t.data.pop();
        }
        w.insert(k, t);
    }
    w.insert(
        "encoder.block.7.layer.0.layer_norm.weight",
        full.get("encoder.final_layer_norm.weight").unwrap().clone(),
    );
    // Decoder keys are skipped, not reported.
    w.insert(
        "decoder.block.0.layer.0.SelfAttention.q.weight",
        full.get("encoder.block.0.layer.0.SelfAttention.q.weight")
            .unwrap()
            .clone(),
    );
    let msg = T5Encoder::from_weights(&c, w, &device())
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("missing keys [encoder.block.1.layer.0.SelfAttention.k.weight]"),
        "{msg}"
    );
    assert!(
        msg.contains("unexpected keys [encoder.block.7.layer.0.layer_norm.weight]"),
        "{msg}"
    );
    assert!(
        msg.contains("encoder.final_layer_norm.weight: expected [64], got [63]"),
        "{msg}"
    );
}

#[test]
fn bad_configs_and_files_get_typed_errors() {
    let base = std::fs::read_to_string(dir().join("config.json")).unwrap();
    let edit = |from: &str, to: &str| base.replace(from, to);
    for (text, needle) in [
        (
            edit("\"gated-gelu\"", "\"gated-tanh\""),
            "feed_forward_proj",
        ),
        (edit("\"d_model\": 64,", ""), "d_model"),
        (edit("\"num_heads\": 4", "\"num_heads\": 0"), "num_heads"),
        ("{ not json".to_string(), "key must be a string"),
    ] {
        match T5Config::from_json(&text) {
            Err(Error::Config { reason, .. }) => assert!(reason.contains(needle), "{reason}"),
            other => panic!("expected a config error for {needle}, got {other:?}"),
        }
    }
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("tokenizer.json");
    std::fs::write(&bad, b"{\"version\": \"1.0\", \"model\": 3}").unwrap();
    assert!(matches!(
        T5Tokenizer::from_file(&bad, 77),
        Err(Error::Tokenizer { .. })
    ));
    assert!(matches!(
        T5TextEncoder::from_dir(tmp.path(), &device()),
        Err(Error::Io { .. })
    ));
    // A truncated checkpoint.
    let bytes = std::fs::read(dir().join("model.safetensors")).unwrap();
    let cut = tmp.path().join("model.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let c = T5Config::from_file(dir().join("config.json")).unwrap();
    let e = T5Encoder::from_safetensors(&c, &cut, &device()).unwrap_err();
    assert!(e.to_string().contains("model.safetensors"), "{e}");
}

#[test]
fn bad_token_batches_are_rejected() {
    let t5 = encoder();
    let vocab = t5.model().config.vocab_size as u32;
    let e = t5
        .model()
        .forward(&Tokens::single(vec![5, vocab, 1]))
        .unwrap_err();
    assert!(e.to_string().contains("position 1"), "{e}");
    assert!(Tokens::new(1, 3, vec![1, 2, 3], vec![1, 2, 0]).is_err());
    assert!(Tokens::new(2, 3, vec![1, 2, 3], vec![1, 1, 1]).is_err());
    assert!(t5.model().forward(&Tokens::single(vec![])).is_err());
    assert!(t5.tokenizer().encode_batch(&[]).is_err());
}

#[test]
fn feature_cache_round_trips_and_feeds_the_encoder_trait() {
    let t5 = encoder();
    let dev = device();
    let p = [
        "pass the apple to the other hand",
        "Pick up the mug and drink from it.",
        "pass the apple to the other hand",
    ];
    let cache = FeatureCache::build(&t5, "tiny-t5", &p, 2, &dev).unwrap();
    assert_eq!(cache.len(), 2);
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("features.safetensors");
    cache.save(&path).unwrap();
    let back = FeatureCache::load(&path).unwrap();
    assert_eq!(back, cache);
    let online = t5.encode(&p, &dev).unwrap();
    let cached = TextEncoder::encode(&back, &p, &dev).unwrap();
    assert_eq!(values(&online.features), values(&cached.features));
    assert_eq!(values(&online.mask), values(&cached.mask));
    match TextEncoder::encode(&back, &["unseen prompt"], &dev) {
        Err(e @ Error::UnknownPrompt { .. }) => {
            assert!(e.to_string().contains("unseen prompt"), "{e}")
        }
        other => panic!("expected an unknown-prompt error, got {other:?}"),
    }
    // Cache when it holds the batch, online otherwise.
    let either = CachedOrOnline {
        cache: &back,
        online: &t5,
    };
    let mixed = either.encode(&["unseen prompt", p[0]], &dev).unwrap();
    assert_eq!(mixed.features.dims(), [2, 77, 64]);
    // A damaged file is a typed error, not a panic.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 10]).unwrap();
    assert!(matches!(
        FeatureCache::load(&path),
        Err(Error::Cache { .. })
    ));
}

#[test]
fn cache_rejects_bad_entries() {
    let mut c = FeatureCache::new(2, 2, "test");
    assert!(c.insert("a", vec![0.0; 3], vec![1.0, 0.0]).is_err());
    assert!(
        c.insert("a", vec![0.0, f32::NAN, 0.0, 0.0], vec![1.0, 0.0])
            .is_err()
    );
    assert!(c.insert("a", vec![0.0; 4], vec![1.0, 0.5]).is_err());
    assert!(c.insert("a", vec![0.0; 4], vec![1.0, 0.0]).is_ok());
}

#[test]
fn released_feature_file_loads() {
    let tok = T5Tokenizer::from_file(dir().join("tokenizer.json"), 77).unwrap();
    let cache =
        FeatureCache::load_released(dir().join("t5_features_grasp.pt"), Some(&tok)).unwrap();
    let p = prompts();
    assert_eq!(cache.len(), 3);
    let e = Expected::open();
    let (_, hidden) = e.f32("padded.hidden");
    let (_, mask) = e.i64("padded.attention_mask");
    for i in [0usize, 1, 3] {
        let (f, m) = cache.get(&p[i]).unwrap();
        assert_eq!(f, &hidden[i * 77 * 64..(i + 1) * 77 * 64]);
        let want: Vec<f32> = mask[i * 77..(i + 1) * 77]
            .iter()
            .map(|&v| v as f32)
            .collect();
        assert_eq!(m, want.as_slice());
    }
    assert_eq!(
        flowhoi_text::cache::released_feature_file(std::path::Path::new("data/texts_grasp")),
        "t5_features_grasp.pt"
    );
    assert_eq!(
        flowhoi_text::cache::released_feature_file(std::path::Path::new("data/hot3d_text")),
        "t5_features_simple.pt"
    );
}

/// Two malformed `tokenizer.json` files on which tokenizers 0.22 itself panics (found by the
/// `tokenizer` fuzz target; the fuzzer's inputs are under `fuzz/regressions/tokenizer/`) are
/// errors naming the file.
#[test]
fn malformed_tokenizer_files_are_errors_not_panics() {
    let cases: [&[u8]; 3] = [
        // A syntax error inside the decoder object.
        br#"{"decoder": {"type": "Fuse" 1}}"#,
        // A Precompiled normaliser whose charsmap is 3 bytes.
        br#"{"normalizer": {"type": "Precompiled", "precompiled_charsmap": "AAAA"}}"#,
        br#"{"normalizer": {"type": "Sequence", "normalizers": [{"type": "Precompiled", "precompiled_charsmap": "!"}]}}"#,
    ];
    for bytes in cases {
        let e = T5Tokenizer::from_bytes(bytes, 8, "bad/tokenizer.json").unwrap_err();
        assert!(e.to_string().contains("bad/tokenizer.json"), "{e}");
    }
    // Templates that tokenizers accepts from JSON (its builder would not) and whose encoding
    // then indexes a special token that is not there, sequence B of a single prompt, or more
    // ids than tokens.
    let posts = [
        r#"{"type": "TemplateProcessing", "single": [{"Sequence": {"id": "A", "type_id": 0}}, {"SpecialToken": {"id": "</x>", "type_id": 0}}], "pair": [], "special_tokens": {}}"#,
        r#"{"type": "Sequence", "processors": [{"type": "TemplateProcessing", "single": [{"Sequence": {"id": "B", "type_id": 0}}], "pair": [], "special_tokens": {}}]}"#,
        r#"{"type": "TemplateProcessing", "single": [{"Sequence": {"id": "A", "type_id": 0}}, {"SpecialToken": {"id": "</s>", "type_id": 0}}], "pair": [], "special_tokens": {"</s>": {"id": "</s>", "ids": [1, 2], "tokens": ["</s>"]}}}"#,
        // The fuzzer's second find: tokenizers does not check the tag of a post-processor.
        r#"{"type": "TemplateProcessinG", "single": [{"Sequence": {"id": "A", "type_id": 0}}, {"SpecialToken": {"id": "</x>", "type_id": 0}}], "pair": [], "special_tokens": {}}"#,
    ];
    for post in posts {
        let json = format!(
            r#"{{"version": "1.0", "truncation": null, "padding": null, "added_tokens": [], "normalizer": null,
            "pre_tokenizer": {{"type": "Whitespace"}}, "post_processor": {post}, "decoder": null,
            "model": {{"type": "WordLevel", "vocab": {{"<pad>": 0, "</s>": 1, "<unk>": 2, "mug": 3}}, "unk_token": "<unk>"}}}}"#
        );
        let e = T5Tokenizer::from_bytes(json.as_bytes(), 8, "bad/tokenizer.json").unwrap_err();
        assert!(e.to_string().contains("post_processor"), "{e}");
    }
    // The real file still loads through the same path.
    let t = T5Tokenizer::from_file(dir().join("tokenizer.json"), 8).unwrap();
    assert_eq!(t.encode_batch(&["pick up the mug"]).unwrap().len(), 8);
}
