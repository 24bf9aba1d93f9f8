use std::path::PathBuf;

use safetensors::{Dtype, SafeTensors};

pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

pub fn local_fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// The official primitives fixture, read once per call.
#[derive(Debug)]
pub struct Fixture {
    bytes: Vec<u8>,
}

impl Fixture {
    pub fn primitives() -> Fixture {
        let path = workspace_root()
            .join("tests/fixtures/flowhoi-official/F_primitives/primitives.safetensors");
        Fixture {
            bytes: std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
        }
    }

    /// A tensor as f64 values plus its shape, whatever its stored float dtype.
    pub fn get(&self, key: &str) -> (Vec<usize>, Vec<f64>) {
        let st = SafeTensors::deserialize(&self.bytes).unwrap();
        let t = st.tensor(key).unwrap_or_else(|e| panic!("{key}: {e}"));
        let data = t.data();
        let values: Vec<f64> = match t.dtype() {
            Dtype::F32 => data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                .collect(),
            Dtype::F64 => data
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            Dtype::U8 => data.iter().map(|&b| b as f64).collect(),
            other => panic!("{key}: unexpected dtype {other:?}"),
        };
        (t.shape().to_vec(), values)
    }

    pub fn f32(&self, key: &str) -> Vec<f32> {
        self.get(key).1.into_iter().map(|v| v as f32).collect()
    }
}

/// `max |a − b| ≤ atol + rtol · max |b|`, the fixture README's metric.
pub fn assert_close(what: &str, got: &[f32], want: &[f32], atol: f32, rtol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let max_ref = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let (i, err) = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .enumerate()
        .fold(
            (0, 0.0f32),
            |best, (i, e)| if e > best.1 { (i, e) } else { best },
        );
    assert!(
        err <= atol + rtol * max_ref,
        "{what}: max error {err:e} at {i} (got {}, want {}), allowed {:e}",
        got[i],
        want[i],
        atol + rtol * max_ref
    );
}
