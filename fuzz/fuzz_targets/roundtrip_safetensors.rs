#![no_main]
//! `cargo +nightly fuzz run roundtrip_safetensors`: see `flowhoi_fuzz_targets::heavy::roundtrip_safetensors`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::heavy::roundtrip_safetensors(data));
