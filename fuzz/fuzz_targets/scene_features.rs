#![no_main]
//! `cargo +nightly fuzz run scene_features`: see `flowhoi_fuzz_targets::scene_features`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::scene_features(data));
