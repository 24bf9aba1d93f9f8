//! Named weight tensors in the released PyTorch layout (`flowhoi_kernels::weights`, re-exported
//! here): [`WeightMap`] with the bookkeeping of which keys the model used, so that a
//! checkpoint that does not match the model is an error listing every missing, unexpected and
//! mis-shaped key (spec §2.2, §7.3); [`tensor`], [`param`] and [`raw`] convert to and from
//! burn tensors.

pub use flowhoi_kernels::weights::{
    IGNORED_PREFIXES, RawTensor, WeightMap, param, raw, tensor, write_f32_safetensors,
};
