use std::path::PathBuf;

use burn::tensor::{Device, Tensor, TensorData};
use flowhoi_flow::dit::{DitConfig, PoseCondType};
use safetensors::SafeTensors;

pub fn fixture_dir(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/flowhoi-official")
        .join(name)
}

pub fn device() -> Device {
    Device::default()
}

/// A fixture file's tensors.
#[derive(Debug)]
pub struct Cases {
    bytes: Vec<u8>,
}

impl Cases {
    pub fn open(dir: &str, file: &str) -> Cases {
        let p = fixture_dir(dir).join(file);
        Cases {
            bytes: std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
        }
    }

    pub fn raw(&self, key: &str) -> (Vec<usize>, Vec<f32>) {
        let st = SafeTensors::deserialize(&self.bytes).unwrap();
        let t = st.tensor(key).unwrap_or_else(|e| panic!("{key}: {e}"));
        let v = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        (t.shape().to_vec(), v)
    }

    /// Any stored dtype (f32, f64, u8) as f32.
    pub fn raw_any(&self, key: &str) -> (Vec<usize>, Vec<f32>) {
        let st = SafeTensors::deserialize(&self.bytes).unwrap();
        let t = st.tensor(key).unwrap_or_else(|e| panic!("{key}: {e}"));
        let v = match t.dtype() {
            safetensors::Dtype::U8 | safetensors::Dtype::BOOL => {
                t.data().iter().map(|&b| f32::from(b)).collect()
            }
            safetensors::Dtype::F64 => self.raw_f64(key).into_iter().map(|v| v as f32).collect(),
            _ => return self.raw(key),
        };
        (t.shape().to_vec(), v)
    }

    pub fn raw_f64(&self, key: &str) -> Vec<f64> {
        let st = SafeTensors::deserialize(&self.bytes).unwrap();
        let t = st.tensor(key).unwrap_or_else(|e| panic!("{key}: {e}"));
        t.data()
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect()
    }

    /// Like [`Cases::motion`] for any dtype.
    pub fn motion_any(&self, key: &str) -> Tensor<3> {
        let (s, v) = self.raw_any(key);
        let t: Tensor<4> = Tensor::from_data(TensorData::new(v, s.clone()), &device());
        t.reshape([s[0], s[1], s[3]]).swap_dims(1, 2)
    }

    pub fn tensor<const D: usize>(&self, key: &str) -> Tensor<D> {
        let (shape, v) = self.raw(key);
        Tensor::from_data(TensorData::new(v, shape), &device())
    }

    /// A `[B, F, 1, T]` motion tensor as batch-first, frame-major `[B, T, F]`.
    pub fn motion(&self, key: &str) -> Tensor<3> {
        let (s, v) = self.raw(key);
        let t: Tensor<4> = Tensor::from_data(TensorData::new(v, s.clone()), &device());
        t.reshape([s[0], s[1], s[3]]).swap_dims(1, 2)
    }
}

/// `[B, T, F]` back to the released `[B, F, 1, T]` layout, flattened.
pub fn to_released(x: &Tensor<3>) -> Vec<f32> {
    x.clone()
        .swap_dims(1, 2)
        .to_data()
        .try_to_vec::<f32>()
        .unwrap()
}

/// `max|a − b| ≤ atol + rtol·max|b|` (the fixture README's metric); returns the error.
pub fn assert_close(what: &str, got: &[f32], want: &[f32], atol: f32, rtol: f32) -> f32 {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let max_ref = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let err = got
        .iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        err.is_finite() && err <= atol + rtol * max_ref,
        "{what}: max error {err:e} (max |ref| {max_ref:e})"
    );
    err
}

/// The fixtures' tiny DiT (D 32, FF 64, 2 layers, 2 heads, BPS hidden 8).
pub fn tiny(
    n_feats: usize,
    pose: Option<PoseCondType>,
    grasp_frame: usize,
    text_dim: usize,
    bps_dim: usize,
) -> DitConfig {
    DitConfig {
        n_feats,
        latent_dim: 32,
        ff_size: 64,
        layers: 2,
        heads: 2,
        text_dim,
        use_pose_cond: pose.is_some(),
        pose_cond_type: pose.unwrap_or(PoseCondType::Full),
        grasp_frame,
        use_bps: true,
        bps_dim,
        bps_hidden: 8,
        bps_encoder_hidden: flowhoi_flow::dit::BPS_ENCODER_HIDDEN,
    }
}

/// xorshift64: seeded test cases that are the same on every run.
pub struct Rng(pub u64);

impl Rng {
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    /// Uniform in `0..n`.
    pub fn pick(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }

    /// `n` values uniform in [-1, 1).
    pub fn values(&mut self, n: usize) -> Vec<f32> {
        (0..n)
            .map(|_| (self.next() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0)
            .collect()
    }
}
