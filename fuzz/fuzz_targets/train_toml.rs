#![no_main]
//! `cargo +nightly fuzz run train_toml`: see `flowhoi_fuzz_targets::heavy::train_toml`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::heavy::train_toml(data));
