//! Host-CPU kernels for inference: a matrix product for constant weights, `y = x W (+ b)` with
//! `W` packed once, and the row-wise pieces of a transformer block around it.
//!
//! Inference multiplies the same weight matrices again and again by small activation
//! matrices (77 text tokens, 200 frames). A general GEMM re-packs `W` on every call and, for
//! so few rows, does not reach the machine's FMA peak; measured on a 2-core Zen 4 machine,
//! burn-flex's `gemm` gave 60–95 GFLOP/s on `[77, 1024] × [1024, 1024]` against PyTorch's
//! 145–240. [`PackedMatrix`] stores `W` in 32-column panels (`[k][32]`, 64-byte aligned), packs
//! the activations into 12-row tiles, and runs a register-tile kernel over them, panels split
//! across the rayon pool: one 12 × 32 tile with AVX-512, four 6 × 16 tiles with AVX2.
//!
//! Attention ([`attention_rows`], [`cross_attention_rows`]) runs each head's `Q Kᵀ` and `P V`
//! through the same tile kernel, with `Kᵀ` and `V` packed per head and the queries read in
//! place; [`norm_modulate_rows`] (layer norm with adaLN shift and scale) and
//! [`add_gated_rows`] (the gated residual) are single passes over row-major buffers, so that a
//! whole DiT block runs on host buffers without layout copies.
//!
//! The kernels need AVX-512F and FMA, or AVX2 and FMA (checked at run time,
//! [`PackedMatrix::available`], [`instruction_set`]); callers keep a portable path for other
//! CPUs and for GPU devices. The environment variable `FLOWHOI_KERNELS` (read once) narrows the
//! choice: `avx2` uses the AVX2 kernels on an AVX-512 machine, `off` turns the kernels off (the
//! portable path runs), anything else picks the widest the CPU has. Results equal the naive
//! product to `f32` rounding (the sum over `k` is accumulated in order, one FMA per term, in
//! blocks of 128 terms), and are the same, bit for bit, on both instruction sets.
//!
//! The crate also holds the host side of a checkpoint, [`weights::WeightMap`]: named `f32`
//! tensors in the released PyTorch layout, read from `.safetensors` or PyTorch `.pt` files,
//! with the bookkeeping that turns a checkpoint that does not match its model into an error
//! listing every missing, unexpected and mis-shaped key. `flowhoi-flow` (the HOIDiT) and
//! `flowhoi-text` (flan-t5) both build on it; neither depends on the other for it. With the
//! `burn` feature, `weights::tensor`, `weights::param`, `weights::raw` and
//! `is_host_cpu` bridge to burn tensors.
//!
//! Modules: [`isa`] (which instruction set runs), [`gemm`] (the packed product and its tile
//! kernel, written once over a per-ISA SIMD trait), [`epilogue`] (work fused into a
//! product's tasks), [`attention`], [`norm`], [`math`] (vectorisable `exp`, `erf`, GELU),
//! [`weights`].

#![deny(clippy::undocumented_unsafe_blocks)]
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

#[macro_use]
pub mod isa;
pub mod attention;
mod buffers;
pub mod epilogue;
mod error;
pub mod gemm;
pub mod math;
pub mod norm;
pub mod weights;
mod wide;

pub use attention::{
    AttentionShape, attention_rows, attention_rows_into, cross_attention_rows,
    cross_attention_rows_into,
};
pub use epilogue::{Activation, Finish, GatedResidual, NormModulate, Prepare};
pub use error::{Error, Result};
pub use gemm::PackedMatrix;
pub use isa::{Isa, instruction_set};
pub use math::{
    erf_f32, exp_f32, gated_rows, gelu_erf, gelu_erf_fused, gelu_tanh, map_in_place, tanh_f32,
};
pub use norm::{
    add_gated, add_gated_rows, norm_modulate_rows, norm_modulate_rows_into, rms_norm_rows,
};
#[cfg(feature = "burn")]
pub use weights::is_host_cpu;

#[cfg(test)]
mod tests;
