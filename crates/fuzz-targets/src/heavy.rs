//! Targets of the formats read by the burn-backed crates (through the `flowhoi` facade):
//! checkpoints (`.safetensors`, `.pt`), `args.json`, `tokenizer.json`, the T5 `config.json`,
//! TOML training configs, init-state JSON and OBJ meshes.

use flowhoi::flow::dit::{DitConfig, ReleasedConfig};
use flowhoi::flow::weights::{RawTensor, WeightMap};
use flowhoi::generate::InitialState;
use flowhoi::text::{T5Config, T5Tokenizer};
use flowhoi::train::TrainConfig;

use crate::{file, raw_or_zip, scratch, shaped_floats};

/// What a loaded weight map promises: every tensor holds as many values as its shape.
fn check_weights(w: &WeightMap) {
    for (key, t) in w.iter() {
        let n = t.shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
        assert_eq!(n, Some(t.data.len()), "{key}: shape {:?}", t.shape);
    }
}

/// `.safetensors` checkpoints (converted releases, flowhoi-train's own checkpoints).
pub fn safetensors(data: &[u8]) {
    if let Ok(w) = WeightMap::from_safetensors_bytes("x.safetensors", data) {
        check_weights(&w);
    }
}

/// PyTorch checkpoints (`model000000300.pt`): the legacy container, or (mode byte even) a
/// `torch.save` zip built around the input: `archive/data.pkl` is the input up to its first
/// `0xFF`, `archive/data/0` the rest, so that mutations reach the pickle and the storage.
pub fn pt(data: &[u8]) {
    let Some(bytes) = raw_or_zip(data, |rest| {
        let (pickle, storage) = match rest.iter().position(|&b| b == 0xFF) {
            Some(i) => (&rest[..i], &rest[i + 1..]),
            None => (rest, &[][..]),
        };
        vec![
            ("archive/data.pkl", pickle),
            ("archive/data/0", storage),
            ("archive/version", b"3\n"),
        ]
    }) else {
        return;
    };
    let p = file("x.pt", &bytes);
    if let Ok(w) = WeightMap::from_pt(&p) {
        check_weights(&w);
    }
}

/// A released run's `args.json`, as `generate` reads it (either network, by its
/// `dit_version`, against a checkpoint without `text_proj`) and as the base config alone.
pub fn args_json(data: &[u8]) {
    let p = file("args.json", data);
    let _ = ReleasedConfig::from_released(&p, &WeightMap::new("none"));
    let _ = DitConfig::from_args_json(&p);
}

/// `tokenizer.json` (Hugging Face tokenizers), then a batch and a single prompt through it.
pub fn tokenizer(data: &[u8]) {
    const MAX: usize = 12;
    let Ok(t) = T5Tokenizer::from_bytes(data, MAX, "tokenizer.json") else {
        return;
    };
    let prompts = ["pick up the mug and drink", ""];
    if let Ok(tokens) = t.encode_batch(&prompts) {
        assert_eq!(tokens.batch(), prompts.len());
        assert!(
            tokens.len() <= MAX,
            "{} tokens past max_length {MAX}",
            tokens.len()
        );
        assert_eq!(tokens.ids().len(), tokens.batch() * tokens.len());
        assert_eq!(tokens.mask().len(), tokens.ids().len());
    }
    let _ = t.encode_unpadded("open the drawer");
}

/// The T5 encoder's `config.json`.
pub fn t5_config(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = T5Config::from_json(text);
    }
}

/// A TOML training config (`flowhoi train --config`). One that loads serialises and reads back
/// to the same config.
pub fn train_toml(data: &[u8]) {
    let p = file("train.toml", data);
    let Ok(c) = TrainConfig::from_file(&p) else {
        return;
    };
    let text = match c.to_toml() {
        Ok(t) => t,
        Err(e) => panic!("a loaded config does not serialise: {e}"),
    };
    let q = file("train_back.toml", text.as_bytes());
    match TrainConfig::from_file(&q) {
        Ok(back) => assert_eq!(back, c, "the config changed through to_toml:\n{text}"),
        Err(e) => panic!("a serialised config does not read back: {e}\n{text}"),
    }
}

/// An initial state (`generate --init state.json`), then its range checks.
pub fn init_state(data: &[u8]) {
    let p = file("init.json", data);
    if let Ok(s) = InitialState::from_json(&p) {
        assert!(s.frame0.iter().chain(&s.grasp).all(|v| v.is_finite()));
    }
}

/// OBJ object meshes (`--object x.obj`), in every unit.
pub fn obj(data: &[u8]) {
    use flowhoi::mesh::{MeshUnit, load_object_mesh_in};
    let p = file("x.obj", data);
    for unit in [MeshUnit::M, MeshUnit::Mm] {
        if let Ok(m) = load_object_mesh_in(&p, unit) {
            let n = m.vertices().len();
            assert!(
                m.faces().iter().flatten().all(|&i| (i as usize) < n),
                "face index past {n} vertices"
            );
            assert!(
                m.vertices()
                    .iter()
                    .all(|v| v.coords.iter().all(|c| c.is_finite())),
                "a loaded mesh has a non-finite vertex"
            );
        }
    }
}

/// `WeightMap::write_safetensors` then `from_safetensors`: the same keys, shapes and bits.
/// The input, split at its `0xFF` bytes, gives up to four tensors (see `shaped_floats`).
pub fn roundtrip_safetensors(data: &[u8]) {
    let mut w = WeightMap::new("fuzz");
    for (i, part) in data.split(|&b| b == 0xFF).take(4).enumerate() {
        let Some((shape, data)) = shaped_floats(part) else {
            continue;
        };
        w.insert(format!("blocks.{i}.weight"), RawTensor { shape, data });
    }
    let p = scratch().join("rt.safetensors");
    if w.write_safetensors(&p).is_err() {
        return;
    }
    let back = match WeightMap::from_safetensors(&p) {
        Ok(b) => b,
        Err(e) => panic!("a written .safetensors does not read back: {e}"),
    };
    assert_eq!(back.len(), w.len());
    for (key, t) in w.iter() {
        let Some(b) = back.get(key) else {
            panic!("{key} is missing after the round trip");
        };
        assert_eq!(b.shape, t.shape, "{key}");
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&b.data), bits(&t.data), "{key}");
    }
}
