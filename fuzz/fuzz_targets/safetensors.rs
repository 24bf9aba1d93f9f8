#![no_main]
//! `cargo +nightly fuzz run safetensors`: see `flowhoi_fuzz_targets::heavy::safetensors`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::heavy::safetensors(data));
