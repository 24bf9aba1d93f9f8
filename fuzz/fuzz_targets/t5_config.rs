#![no_main]
//! `cargo +nightly fuzz run t5_config`: see `flowhoi_fuzz_targets::heavy::t5_config`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::heavy::t5_config(data));
