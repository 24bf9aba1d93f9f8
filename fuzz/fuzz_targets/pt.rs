#![no_main]
//! `cargo +nightly fuzz run pt`: see `flowhoi_fuzz_targets::heavy::pt`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::heavy::pt(data));
