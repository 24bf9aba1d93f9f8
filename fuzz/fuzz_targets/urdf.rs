#![no_main]
//! `cargo +nightly fuzz run urdf`: see `flowhoi_fuzz_targets::urdf`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::urdf(data));
