#![no_main]
//! `cargo +nightly fuzz run manifest`: see `flowhoi_fuzz_targets::manifest`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::manifest(data));
